"""``fence-patrol report``: the analytic report, Markdown with PNG figures."""

from __future__ import annotations

import argparse

from fence_patrol.argtypes import patience_list
from fence_patrol.commands.common import (
    add_model_arguments,
    add_objective_argument,
    add_output_arguments,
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
    add_model_arguments(parser)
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
    add_output_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Write the report to ``--out``; print the files written; return 0."""
    model = section(args)
    written = analytic_report.write_report(args.out, model.d, model.t, model.tau, model.p_d,
                                           model.topology, objective=args.objective,
                                           seed=args.seed, progress=not args.quiet,
                                           patience=args.patience or ())
    payload = {"model": model_json(args), "objective": args.objective,
               "out_dir": str(written.out_dir), "files": [str(f) for f in written.files],
               "values": written.values}
    emit(args, payload, "\n".join(f"wrote {path}" for path in written.files))
    return 0
