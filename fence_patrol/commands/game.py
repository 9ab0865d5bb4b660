"""``fence-patrol game``: the game value V against the blind intruder, and the price of memory.

V (:func:`analytic.game.game_value`) is the best detection probability any patrol -- with any
memory and randomisation -- guarantees against the blind intruder of docs/model.md. Next to it the
command prints the ``blind`` value of the memoryless patrols: the sweep, FindP's constant p
and the optimised per-state policy (the last two where the analytic layer has the ``blind``
objective), and the gap V minus the best of them: what memory is worth. Beyond the exact LP's
budget it prints bounds instead (:func:`analytic.game.game_value_bound`).
"""

from __future__ import annotations

import argparse
from typing import Any

from analytic import game as game_lp
from analytic import objectives, optimize
from fence_patrol.commands.common import (
    add_model_arguments,
    add_output_arguments,
    emit,
    format_table,
    model_json,
    model_line,
    positive_int,
    section,
)

HELP = "the game value V against the blind intruder (LP), next to memoryless patrols"
DESCRIPTION = ("The game value V: the best detection probability any patrol (with memory) "
               "guarantees against the blind intruder, who knows the patrol's strategy but "
               "not where the robots are and picks a segment and a start time. Solved as a "
               "linear programme over windows of t states with HiGHS. Prints V, the blind "
               "value of the sweep, FindP and the optimised per-state policy, and the gap "
               "(the price of having no memory).")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fence-patrol game``."""
    add_model_arguments(parser)
    parser.add_argument("--max-windows", type=positive_int, default=game_lp.MAX_WINDOWS,
                        metavar="N",
                        help="largest exact LP (windows of t states) to solve; beyond it, "
                             "bounds from shorter windows, whose LP gets at most "
                             f"{game_lp.BOUND_WINDOWS} windows (default {game_lp.MAX_WINDOWS})")
    parser.add_argument("--window", type=positive_int, default=None, metavar="L",
                        help="window length of the bounds (default: the largest that fits "
                             "--max-windows); implies bounds instead of the exact value")
    parser.add_argument("--no-optimize", action="store_true",
                        help="skip the per-state optimiser (the slowest part)")
    add_output_arguments(parser)


def _blind_value(d: int, t: int, tau: int, p_d: float, straight: Any, topology: str) -> float:
    return float(objectives.policy_value(d, t, tau, p_d, straight, "blind", topology))


def run(args: argparse.Namespace) -> int:
    """Print V and the memoryless blind values; return 0."""
    model = section(args)
    d, t, tau, p_d, topo = model.d, model.t, model.tau, model.p_d, model.topology
    exact = args.window is None and game_lp.count_windows(d, t, tau, topo) <= args.max_windows
    payload: dict[str, Any] = {"model": model_json(model)}
    if exact:
        result = game_lp.game_value(d, t, tau, p_d, topo, max_windows=args.max_windows)
        value: float = result.value
        payload["game"] = {"exact": True, "value": value, "binding": result.binding.tolist(),
                           "coverage": result.coverage.tolist(),
                           "attack": result.attack.tolist(),
                           "num_windows": result.num_windows,
                           "num_variables": result.num_variables,
                           "num_constraints": result.num_constraints,
                           "seconds": result.build_seconds + result.solve_seconds,
                           "solver": result.solver}
        head = (f"V = {value:.6f}  (exact LP: {result.num_windows} windows, "
                f"{result.num_variables} variables after symmetry, "
                f"{result.build_seconds + result.solve_seconds:.2f} s; binding segments "
                f"{', '.join(map(str, result.binding.tolist()))})")
        reference = value
    else:
        bound = game_lp.game_value_bound(d, t, tau, p_d, topo, window=args.window,
                                         max_windows=max(args.max_windows,
                                                         game_lp.BOUND_WINDOWS)
                                         if args.window is not None
                                         else min(args.max_windows, game_lp.BOUND_WINDOWS))
        payload["game"] = {"exact": False, "upper": bound.upper, "lower": bound.lower,
                           "window": bound.window, "num_windows": bound.num_windows,
                           "seconds": bound.seconds}
        head = (f"V <= {bound.upper:.6f}  (LP over windows of {bound.window} < t = {t} states, "
                f"{bound.seconds:.2f} s); the patrol with memory {bound.window - 1} it defines "
                f"has blind value {bound.lower:.6f}")
        reference = bound.upper
    rows: list[list[str]] = []
    memoryless: dict[str, float | None] = {}
    sweep = _blind_value(d, t, tau, p_d, 1.0, topo)
    memoryless["sweep"] = sweep
    if "blind" in objectives.OBJECTIVES:
        p, findp_value = optimize.find_p(d, t, tau, p_d, "blind", topo)
        memoryless["findp"] = float(findp_value)
        payload["findp_p"] = float(p)
        if not args.no_optimize:
            opt = optimize.optimize_policy(d, t, tau, p_d, "blind", topo, None, seed=0)
            memoryless["optimized"] = float(opt.value)
    for name in ("findp", "optimized"):
        memoryless.setdefault(name, None)
    known = [v for v in memoryless.values() if v is not None]
    best = max(known)
    payload["memoryless_blind"] = memoryless
    payload["gap"] = reference - best
    if not exact:
        lower = max(best, payload["game"]["lower"])
        payload["game"]["best_lower"] = lower
        head += (f"\nso V in [{lower:.6f}, {reference:.6f}] "
                 f"(gap {reference - lower:.6f} to the best patrol found)")
    for name, val in memoryless.items():
        shown = "n/a" if val is None else f"{val:.6f}"
        gap = "" if val is None else f"{reference - val:.6f}"
        rows.append([name, shown, gap])
    note = ""
    if memoryless["findp"] is None:
        note = ("\n(findp / optimized need the analytic layer's 'blind' objective, "
                "not available in this build)")
    text = (f"Game value against the blind intruder\n{model_line(model)}\n\n{head}\n\n"
            + format_table(["memoryless patrol", "blind value", "V - value"], rows,
                           left_columns=1)
            + f"\n\nprice of having no memory (V - best memoryless): {reference - best:.6f}"
            + note)
    emit(args, payload, text)
    return 0
