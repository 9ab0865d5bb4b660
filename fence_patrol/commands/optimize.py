"""``fence-patrol optimize``: the best per-state policy found, next to FindP."""

from __future__ import annotations

import argparse

import numpy as np

from analytic import optimize
from fence_patrol.commands.common import (
    add_model_arguments,
    add_objective_argument,
    add_output_arguments,
    add_start_argument,
    checked_patience,
    checked_start,
    emit,
    format_table,
    model_json,
    model_line,
    non_negative_int,
    policy_table_text,
    section,
    where,
)

HELP = "best per-state policy p[pos, h], next to FindP"
DESCRIPTION = ("Optimise a per-state policy (a straight-probability for every free state "
               "(pos, h)) for the objective; prints it next to FindP's constant policy.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fence-patrol optimize``."""
    add_model_arguments(parser)
    add_objective_argument(parser, "what the policy maximises", patient=True)
    add_start_argument(parser, "maximise the value at this state instead of the long-run "
                               "objective.")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="seed of the optimiser's restarts (default 0)")
    runs = len(optimize.SEARCH_SEEDS) * len(optimize.SEARCH_SETTINGS)
    settings = " and ".join(f"{r} x {i}" for r, i in optimize.SEARCH_SETTINGS)
    parser.add_argument("--search", action="store_true",
                        help=f"the best of {runs} optimiser runs (seeds SEED.."
                             f"SEED+{max(optimize.SEARCH_SEEDS)}, each with {settings} "
                             f"restarts x iterations; analytic.best_optimized_policy): about "
                             f"{runs} times slower, and where turns are expensive it can find "
                             f"a much better policy than one run")
    add_output_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Print the optimised policy next to FindP; return 0."""
    model = section(args)
    start = checked_start(args, model)
    patience = checked_patience(args)
    # Looked up on the module at call time, so that a caller may substitute a cheaper search.
    search = bool(getattr(args, "search", False))
    if search:
        seeds = [args.seed + offset for offset in optimize.SEARCH_SEEDS]
        result = optimize.best_optimized_policy(model.d, model.t, model.tau, model.p_d,
                                                args.objective, model.topology, start,
                                                seeds=seeds, patience=patience)
    elif patience is None:  # the call of every objective without a parameter, as before
        result = optimize.optimize_policy(model.d, model.t, model.tau, model.p_d,
                                          args.objective, model.topology, start, seed=args.seed)
    else:
        result = optimize.optimize_policy(model.d, model.t, model.tau, model.p_d,
                                          args.objective, model.topology, start, seed=args.seed,
                                          patience=patience)
    straight = np.asarray(result.straight, dtype=np.float64)
    p, findp_value = optimize.find_p(model.d, model.t, model.tau, model.p_d, args.objective,
                                     model.topology, start, patience=patience)
    value = float(result.value)
    extra: dict[str, object] = {} if patience is None else {"patience": patience}
    if search:
        extra["search"] = {"seeds": seeds,
                           "settings": [list(pair) for pair in optimize.SEARCH_SETTINGS]}
    payload = {"model": model_json(model), "objective": args.objective, **extra,
               "start": list(start) if start is not None else None, "seed": args.seed,
               "straight": straight.tolist(), "value": value,
               "findp": {"p": float(p), "value": float(findp_value)}}
    summary = format_table(
        ["policy", "value"],
        [["optimised per-state", f"{value:.6f}"],
         [f"FindP constant p={p:.6f}", f"{findp_value:.6f}"],
         ["gain", f"{value - findp_value:+.6f}"]], left_columns=1)
    how = f", best of {len(seeds) * len(optimize.SEARCH_SETTINGS)} runs" if search else ""
    text = (f"Optimised per-state policy, objective {args.objective} ({where(start)}{how})\n"
            f"{model_line(model)}; p(h) = straight-probability in free state (pos, heading h)\n\n"
            f"{policy_table_text(straight, model.topology)}\n\n{summary}")
    emit(args, payload, text)
    return 0
