"""``fence-patrol validate``: Monte Carlo validation of the exact analysis."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math

import numpy as np

from agents.fence_args import FenceArgs, add_fence_arguments
from analytic.errors import ParameterError
from analytic.model import FenceModel, FloatArray
from fence_patrol.argtypes import (
    int_at_least,
    patience_list,
    positive_number,
    probability,
    probability_list,
)
from fence_patrol.commands.common import CliError, check_out_file
from fence_patrol.reports.validation import (
    DEFAULT_CHAIN_STEPS,
    DEFAULT_CHAINS,
    DEFAULT_D,
    DEFAULT_N,
    DEFAULT_P,
    DEFAULT_P_D,
    DEFAULT_T,
    DEFAULT_TAU,
    format_report,
    save_plot,
    validate,
)

HELP = "Monte Carlo validation against the exact ppd"
DESCRIPTION = ("Monte Carlo validation: simulate the patrol (fence_env.batch) and compare "
               "every ppd cell, state value and long-run objective with the exact analysis, "
               "with Wilson intervals. With --num-robots: a team on territories with sensing, "
               "its ppd cells and four objectives against analytic.team in both simulators.")

_positive_int = int_at_least(1)
_non_negative_int = int_at_least(0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fence-patrol validate``."""
    model = parser.add_argument_group("model (default: d=8, t=12, tau=1, p_d=0.9, line)")
    add_fence_arguments(
        parser, ("num_segments", "section_length", "penetration_time", "tau", "p_detect",
                 "topology"),
        group=model, section=True, defaults={"section_length": DEFAULT_D,
                                             "penetration_time": DEFAULT_T, "tau": DEFAULT_TAU,
                                             "p_detect": DEFAULT_P_D},
        parsers={"tau": _positive_int},  # the batch simulator's turns take a step at least
        help_text={"num_segments": f"N, segments of the fence; without --num-robots the one "
                                   f"section validated, d = N >= 2 (default: K * {DEFAULT_D})",
                   "section_length": "segments per section, >= 2",
                   "penetration_time": "penetration time in steps",
                   "tau": "steps a turn-around costs",
                   "p_detect": "detection probability per step, in (0, 1]"})
    parser.add_argument("--p", type=probability_list, default=(DEFAULT_P,), metavar="P",
                        help=f"straight-probability: one number (default {DEFAULT_P}) or 2*d "
                             "(d: the section's segments) comma-separated numbers p[pos, h] in "
                             "the order p[0,+1], p[0,-1], p[1,+1], ...")
    sim = parser.add_argument_group("simulation")
    sim.add_argument("--n", type=_positive_int, default=DEFAULT_N,
                     help=f"patrols per start state (default {DEFAULT_N:,})")
    sim.add_argument("--seed", type=_non_negative_int, default=0, help="seed (default 0)")
    sim.add_argument("--confidence", type=probability(low_open=True, high_open=True), default=0.95,
                     help="interval level (default 0.95)")
    sim.add_argument("--chains", type=_positive_int, default=DEFAULT_CHAINS,
                     help=f"long-run: independent patrols, >= 2 (default {DEFAULT_CHAINS})")
    sim.add_argument("--chain-steps", type=_positive_int, default=DEFAULT_CHAIN_STEPS,
                     help=f"long-run: arrival steps per patrol (default {DEFAULT_CHAIN_STEPS:,})")
    sim.add_argument("--burn-in", type=_non_negative_int, default=None,
                     help="long-run: steps before the first arrival (default 100*d*tau)")
    sim.add_argument("--objective", choices=("weak", "strong_avg", "strong", "patient"),
                     default=None,
                     help="long-run: report only this objective (default every one; "
                          "patient needs --patience)")
    sim.add_argument("--patience", type=patience_list, default=None, metavar="H[,H...]",
                     help="long-run: also validate the objective patient for each H (an "
                          "intruder that waits at most H steps for its best moment)")
    sim.add_argument("--independent-cells", action="store_true",
                     help="own patrols for every cell (d times the cost) and a chi-square test")
    out = parser.add_argument_group("output")
    out.add_argument("--plot", metavar="PATH", default=None, help="save a PNG plot to PATH")
    out.add_argument("--json", action="store_true",
                     help="print one JSON object instead of the table")
    out.add_argument("--cells", action="store_true", help="also print every cell")
    out.add_argument("--no-progress", action="store_true", help="never show a progress bar")
    team = parser.add_argument_group(
        "team (territories, sensing, couplings)",
        "given --num-robots, the whole fence of --num-segments is validated against "
        "analytic.team_ppd / team_value in both simulators (the batch one and the env's "
        "engine), with scores in standard errors; --n, --seed, --chains, --chain-steps and "
        "--burn-in as above (--chains >= 10)")
    add_fence_arguments(
        parser, ("num_robots", "territories", "overlap", "sensing", "coupling"),
        group=team, section=True,
        help_text={"num_robots": "K, robots; switches to the team validation",
                   "territories": "FIRST-LAST per robot, comma-separated (default: equal "
                                  "sections)",
                   "overlap": "extend the equal sections by this many segments at inner ends",
                   "sensing": "OFFSET:PROBABILITY pairs (default 0:P_D)"})
    team.add_argument("--samples", type=_positive_int, default=6,
                      help="joint start states for the cells (default 6)")
    team.add_argument("--engine-n", type=_positive_int, default=2_000,
                      help="engine patrols per cell (default 2,000)")
    team.add_argument("--z-limit", type=positive_number, default=5.5,
                      help="largest |z| that passes (default 5.5)")
    ray = parser.add_argument_group("distributed (Ray): the same result for the same seed")
    ray.add_argument("--address", default=None, metavar="ADDR",
                     help="run the shards as Ray tasks on this cluster (HOST:PORT or 'auto')")
    ray.add_argument("--ray-cpus", type=_positive_int, default=None, metavar="N",
                     help="run the shards as Ray tasks on a local Ray with N CPUs")


def run(args: argparse.Namespace) -> int:
    """Run a validation from parsed :func:`add_arguments` options; return the exit status.

    Bad values raise ``ValueError`` naming the argument (the ``fence-patrol`` CLI reports them).
    """
    if args.plot is not None:  # before the simulation, not after it
        check_out_file(args.plot, "--plot")
    fence = FenceArgs.from_namespace(args)
    if fence.num_robots is not None:
        return _run_team(args, fence)
    d = fence.section_length_value
    values = tuple(args.p)
    if len(values) == 1:
        straight: float | FloatArray = float(values[0])
    elif len(values) == 2 * d:
        straight = np.asarray(values, dtype=np.float64).reshape(d, 2)
    else:
        raise ParameterError(
            "straight", f"straight (--p) needs 1 or 2*d={2 * d} values, got {len(values)}")
    if args.objective == "patient" and not args.patience:
        raise ParameterError("patience", "--objective patient needs --patience H[,H...]")
    options = dict(d=d, t=fence.value("penetration_time"), tau=fence.value("tau"),
                   p_d=fence.value("p_detect"), straight=straight,
                   topology=fence.value("topology"), n=args.n, seed=args.seed,
                   confidence=args.confidence, chains=args.chains,
                   chain_steps=args.chain_steps, burn_in=args.burn_in,
                   independent_cells=args.independent_cells,
                   progress=False if args.no_progress else None)
    if args.patience:  # passed only when given, so a call without it is the one of before
        options["patience"] = tuple(args.patience)
    if args.address is not None or args.ray_cpus is not None:
        # Shards as Ray tasks on a cluster (or a local Ray); the same numbers as without Ray.
        from fence_patrol.experiments.distributed import validate_on_ray

        result = validate_on_ray(address=args.address, num_cpus=args.ray_cpus, **options)
    else:
        result = validate(**options)
    if args.objective is not None:
        kept = {key: est for key, est in result.long_run.items()
                if est.objective == args.objective}
        result = dataclasses.replace(result, long_run=kept)
    if args.plot:
        save_plot(result, args.plot)
    if args.json:
        payload = result.to_dict()
        payload["plot"] = str(args.plot) if args.plot else None
        print(json.dumps(payload, indent=2, allow_nan=False))
    else:
        print(format_report(result, cells=args.cells))
        if args.plot:
            print(f"plot: {args.plot}")
    return 0


#: most moves (joint states x outcomes of one step) the team validation's breadth-first search
#: of the joint chain may enumerate: each is a Python tuple (independent coupling has 2^K
#: outcomes a state; 3 robots on d = 8 enumerate 3.3e4)
TEAM_MOVES_LIMIT = 10**7


def check_team_size(model: FenceModel) -> None:
    """Refuse a team validation whose joint tables would not fit, from the numbers alone.

    Its joint chain has up to ``prod(2 * d_r * max(tau, 1))`` states, its target tables are
    indexed by ``(2 * max(d_r) * max(tau, 1)) ** K`` joint codes (times N segments), and its
    search enumerates every outcome of a step (K + 1 coordinated, 2^K independent).

    Raises
    ------
    ParameterError
        On ``num_robots``, with the estimate.
    """
    from analytic.team import JOINT_BYTES_LIMIT, JOINT_STATES_LIMIT

    k, width = model.num_robots, max(model.tau, 1)
    codes = (2 * max(model.territory_lengths) * width) ** k
    table = codes * (model.num_segments + 1)  # bytes: a bool per (code, segment) and per code
    states = math.prod(2 * d_r * width for d_r in model.territory_lengths)
    moves = states * (k + 1 if model.coupling == "coordinated" else 2 ** k)
    if codes > JOINT_STATES_LIMIT or table > JOINT_BYTES_LIMIT or moves > TEAM_MOVES_LIMIT:
        raise ParameterError(
            "num_robots", f"num_robots={k}: the team validation's joint chain has up to "
                          f"{states:.3g} states, its target tables {codes:.3g} joint codes x "
                          f"{model.num_segments} segments (about {_bytes(table)}) and its "
                          f"search {moves:.3g} moves ({model.coupling}); the limits are "
                          f"{JOINT_STATES_LIMIT:.0e} codes, {_bytes(JOINT_BYTES_LIMIT)} and "
                          f"{TEAM_MOVES_LIMIT:.0e} moves: fewer robots or shorter territories")


def _bytes(count: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if count < 1024:
            return f"{count:.1f} {unit}"
        count /= 1024
    return f"{count:.1f} PiB"


def _run_team(args: argparse.Namespace, fence: FenceArgs) -> int:
    """The team validation (``--num-robots`` given); exit status 1 when a check fails."""
    from fence_patrol.reports.team_validation import format_team_report, validate_team

    if args.plot is not None:
        raise CliError("--plot", "the team validation (--num-robots) draws no plot; leave "
                                 "--plot out")
    model = fence.to_model()
    check_team_size(model)  # before any table is built (389 TiB had been tried)
    values = tuple(args.p)
    if len(values) != 1:
        raise ParameterError("straight", f"straight (--p) takes one number in the team "
                                         f"validation, got {len(values)}")
    result = validate_team(model, float(values[0]), samples=args.samples, n=args.n,
                           engine_n=args.engine_n, chains=args.chains,
                           arrivals=args.chain_steps, burn_in=args.burn_in, seed=args.seed,
                           z_limit=args.z_limit)
    if args.json:
        print(json.dumps(result.to_dict(), indent=2, allow_nan=False))
    else:
        print(format_team_report(result))
    return 0 if result.passed else 1
