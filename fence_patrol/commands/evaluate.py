"""``fence-patrol evaluate RUN_DIR``: the evaluation report of a training run."""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.evaluation import DEFAULT_MC_FENCES, DEFAULT_OPTIMIZE_SEED, DEFAULT_REPORT_WORKERS
from agents.exact import INTRUDERS
from fence_patrol.argtypes import int_at_least
from fence_patrol.reports.evaluation import evaluate_run, percent

HELP = "evaluation report of a training run: evaluate RUN_DIR"
DESCRIPTION = ("The learned policy of a run folder next to the sweep, FindP, OpP and the "
               "optimised policy: exact values and Monte Carlo estimates for every intruder; "
               "writes report.md, report.html, eval_*.png and metrics.json's evaluation.")

_positive_int = int_at_least(1)
_non_negative_int = int_at_least(0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fence-patrol evaluate``."""
    parser.add_argument("run_dir", help="a run folder written by train.py")
    parser.add_argument("--mc-fences", type=_positive_int, default=None,
                        help="fences per Monte Carlo estimate (default: the run's, which is "
                             f"{DEFAULT_MC_FENCES} unless train.py was given another)")
    parser.add_argument("--mc-steps", type=_positive_int, default=None,
                        help="arrival window in steps per estimate (default: the run's)")
    parser.add_argument("--seed", type=_non_negative_int, default=None,
                        help="seed of the Monte Carlo runs (default: the run's own seed, so "
                             "the numbers of its training report are repeated)")
    parser.add_argument("--optimize-seed", type=_non_negative_int,
                        default=DEFAULT_OPTIMIZE_SEED,
                        help="seed of optimize_policy's restarts (default: %(default)s)")
    parser.add_argument("--optimize-restarts", type=int_at_least(2), default=None,
                        help="restarts of optimize_policy, >= 2 (default: the run's)")
    parser.add_argument("--optimize-iterations", type=_positive_int, default=None,
                        help="gradient iterations of optimize_policy (default: the run's)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the run's existing report (without it an evaluated run "
                             "is refused, so nothing measured earlier is lost)")
    parser.add_argument("--workers", type=_positive_int, default=DEFAULT_REPORT_WORKERS,
                        help="processes for the optimiser and the baselines' Monte Carlo runs "
                             "(1: none; the numbers do not depend on it) (default: "
                             "%(default)s)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Evaluate ``args.run_dir``; print where the report is and the headline numbers."""
    evaluation = evaluate_run(args.run_dir, mc_fences=args.mc_fences, mc_steps=args.mc_steps,
                              seed=args.seed, optimize_seed=args.optimize_seed,
                              optimize_restarts=args.optimize_restarts,
                              optimize_iterations=args.optimize_iterations,
                              progress=not args.quiet, overwrite=args.overwrite,
                              workers=args.workers)
    path = Path(args.run_dir)
    share = evaluation["learned_share_of_optimum"]
    print(f"wrote {path / 'report.md'}, {path / 'report.html'}, {path / 'metrics.json'}")
    for intr in INTRUDERS:
        learned = evaluation["policies"]["learned"]["exact"][intr]
        best = evaluation["optimum"][intr]
        print(f"{intr:>22}: learned {learned:.4f} = {percent(share[intr])} of "
              f"{best['value']:.4f} ({best['policy']})")
    return 0
