"""``fence-patrol report``: the analytic report, Markdown with PNG figures."""

from __future__ import annotations

import argparse

from agents.fence_args import FENCE_FLAGS, FenceArgs, add_fence_arguments, flag_of
from analytic.errors import ParameterError
from analytic.model import FenceModel
from fence_patrol.argtypes import patience_list
from fence_patrol.commands.common import (
    CliError,
    add_model_arguments,
    add_objective_argument,
    add_output_arguments,
    check_out_folder,
    emit,
    model_json,
    non_negative_int,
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
    add_model_arguments(parser, help_text={
        "num_robots": "K, robots: with --num-robots the report adds a part on the whole fence "
                      "of N = K * d segments (default 1 with the options below)"})
    add_objective_argument(parser, "the objective whose FindP / optimised policies the "
                                   "figures show")
    parser.add_argument("--out", default=DEFAULT_REPORT_DIR, metavar="DIR",
                        help=f"output folder (default {DEFAULT_REPORT_DIR})")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="seed of the optimiser's restarts (default 0)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    parser.add_argument("--patience", type=patience_list, default=None, metavar="H[,H...]",
                        help="add a column of the objective patient (an intruder that waits "
                             "at most H steps for its best moment) for each H to the table of "
                             "every policy under every objective")
    fence = parser.add_argument_group(
        "the whole fence (any of these adds a part on territories and sensing; the fence has "
        "N = K * d segments)")
    add_fence_arguments(parser, ("territories", "overlap", "sensing", "coupling"), group=fence,
                        section=True)
    add_output_arguments(parser)


#: the flags that add the part on the whole fence
_FENCE_PART: tuple[str, ...] = ("num_robots", "territories", "overlap", "sensing", "coupling")


def _fence(args: argparse.Namespace) -> FenceModel | None:
    """The whole fence when any fence option is given (the section's d, t, tau, topology)."""
    flags = FenceArgs.from_namespace(args)
    if not set(_FENCE_PART) & set(flags.given()):
        return None
    try:
        return flags.to_model()
    except ParameterError as err:
        # N = K * d here: a fence too short for its robots is theirs to change
        name = err.parameter.split("[")[0]
        flag = "--num-robots" if name == "num_segments" else flag_of(name) \
            if name in FENCE_FLAGS else f"--{name}"
        raise CliError(flag, str(err)) from None


def run(args: argparse.Namespace) -> int:
    """Write the report to ``--out``; print the files written; return 0."""
    check_out_folder(args.out)  # before the work, not after it
    model = section(args)
    fence = _fence(args)
    written = analytic_report.write_report(args.out, model.d, model.t, model.tau, model.p_d,
                                           model.topology, objective=args.objective,
                                           seed=args.seed, progress=not args.quiet,
                                           fence=fence, patience=args.patience or ())
    payload = {"model": model_json(model), "objective": args.objective,
               "out_dir": str(written.out_dir), "files": [str(f) for f in written.files],
               "values": written.values}
    emit(args, payload, "\n".join(f"wrote {path}" for path in written.files))
    return 0
