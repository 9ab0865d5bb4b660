"""``fence-patrol report``: the analytic report, Markdown with PNG figures."""

from __future__ import annotations

import argparse
from typing import Any

from analytic.errors import ParameterError
from analytic.model import FenceModel
from fence_patrol import argtypes
from fence_patrol.commands.common import (
    CliError,
    add_model_arguments,
    add_objective_argument,
    add_output_arguments,
    emit,
    model_json,
    non_negative_int,
    positive_int,
    section,
)
from fence_patrol.reports import analytic_report

DEFAULT_REPORT_DIR = "reports/analytic"
HELP = "write a Markdown report with PNG figures"
DESCRIPTION = ("Write DIR/report.md, DIR/report.json and PNG figures: the exact values of "
               "the sweep, FindP and the optimised policy for every objective, the ppd "
               "heatmap, ppd along the section and the line-versus-ring contrast.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fence-patrol report``."""
    add_model_arguments(parser)
    add_objective_argument(parser, "the objective whose FindP / optimised policies the "
                                   "figures show")
    parser.add_argument("--out", default=DEFAULT_REPORT_DIR, metavar="DIR",
                        help=f"output folder (default {DEFAULT_REPORT_DIR})")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="seed of the optimiser's restarts (default 0)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    fence = parser.add_argument_group(
        "the whole fence (any of these adds a part on territories and sensing; the fence has "
        "N = K * d segments)")
    fence.add_argument("--num-robots", type=positive_int, default=None, metavar="K",
                       help="robots (default 1 with the options below)")
    fence.add_argument("--territories", type=argtypes.territories, default=None,
                       metavar="A-B,...", help="each robot's first-last global segments")
    fence.add_argument("--overlap", type=argtypes.overlap, default=None, metavar="O",
                       help="the equal sections extended by O segments at each inner end")
    fence.add_argument("--sensing", type=argtypes.sensing_profile, default=None,
                       metavar="OFF:P,...", help="sensing profile, e.g. 0:0.9,1:0.5")
    fence.add_argument("--coupling", type=argtypes.coupling, default=None,
                       help="coordinated (default) or independent")
    add_output_arguments(parser)


def _fence(args: argparse.Namespace) -> FenceModel | None:
    """The whole fence when any fence option is given (the section's d, t, tau, topology)."""
    given = [args.num_robots, args.territories, args.overlap, args.sensing, args.coupling]
    if all(value is None for value in given):
        return None
    k = args.num_robots or 1
    kwargs: dict[str, Any] = {"territories": args.territories, "overlap": args.overlap or 0,
                              "coupling": args.coupling or "coordinated"}
    if args.sensing is not None:
        kwargs["sensing"] = args.sensing
    else:
        kwargs["p_detect"] = args.p_d
    try:
        return FenceModel(k * args.d, k, args.tau, args.t, topology=args.topology, **kwargs)
    except ParameterError as err:
        flag = {"num_robots": "--num-robots", "num_segments": "--num-robots",
                "p_detect": "--p-d"}.get(err.parameter, f"--{err.parameter.split('[')[0]}")
        raise CliError(flag, str(err)) from None


def run(args: argparse.Namespace) -> int:
    """Write the report to ``--out``; print the files written; return 0."""
    model = section(args)
    fence = _fence(args)
    written = analytic_report.write_report(args.out, model.d, model.t, model.tau, model.p_d,
                                           model.topology, objective=args.objective,
                                           seed=args.seed, progress=not args.quiet,
                                           fence=fence)
    payload = {"model": model_json(args), "objective": args.objective,
               "out_dir": str(written.out_dir), "files": [str(f) for f in written.files],
               "values": written.values}
    emit(args, payload, "\n".join(f"wrote {path}" for path in written.files))
    return 0
