"""``fence-patrol evaluate RUN_DIR``: the evaluation report of a training run."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from agents.evaluation import DEFAULT_MC_FENCES, DEFAULT_OPTIMIZE_SEED, DEFAULT_REPORT_WORKERS
from agents.exact import INTRUDERS
from agents.runs import (
    MAX_MONTE_CARLO_STEPS,
    TEAM_ALGORITHMS,
    lock_run_dir,
    read_config,
    run_kind,
    unlock_run_dir,
)
from agents.training.patrol import LIMITS
from fence_patrol.argtypes import int_at_least, int_in
from fence_patrol.commands.common import CliError
from fence_patrol.reports.evaluation import evaluate_run, percent

HELP = "evaluation report of a training run: evaluate RUN_DIR"
DESCRIPTION = ("The learned policy of a run folder next to the sweep, FindP, OpP and the "
               "optimised policy: exact values and Monte Carlo estimates for every intruder; "
               "writes report.md, report.html, eval_*.png and metrics.json's evaluation. "
               "Every run folder train.py writes is evaluated: a shared policy (sb3-ppo, "
               "aggregated-ppo) on the paper's layout as above; an ippo or mappo run, or a "
               "shared policy on a coupled fence (territories, overlap, sensing, independent "
               "draws), as a team: its exact values on the whole fence and the value of "
               "coordination (the report train.py --evaluate writes for a MARL run; "
               "metrics.json's team_evaluation). The Monte Carlo and optimiser flags apply to "
               "the section evaluation only.")

_positive_int = int_at_least(1)
#: most worker processes: train.py's bound of its --report-workers
MAX_WORKERS = LIMITS["report_workers"][1]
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
    parser.add_argument("--optimize-restarts", type=int_in(*LIMITS["optimize_restarts"]),
                        default=None,
                        help="restarts of optimize_policy, >= 2 (default: the run's)")
    parser.add_argument("--optimize-iterations", type=int_in(*LIMITS["optimize_iterations"]),
                        default=None,
                        help="gradient iterations of optimize_policy (default: the run's)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the run's existing report (without it an evaluated run "
                             "is refused, so nothing measured earlier is lost)")
    parser.add_argument("--workers", type=int_in(1, MAX_WORKERS),
                        default=DEFAULT_REPORT_WORKERS,
                        help="processes for the optimiser and the baselines' Monte Carlo runs "
                             "(1: none; the numbers do not depend on it) (default: "
                             "%(default)s)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Evaluate ``args.run_dir``; print where the report is and the headline numbers."""
    if args.mc_fences is not None and args.mc_steps is not None \
            and args.mc_fences * args.mc_steps > MAX_MONTE_CARLO_STEPS:
        raise CliError("--mc-steps", f"--mc-fences x --mc-steps = {args.mc_fences} x "
                                     f"{args.mc_steps}; at most {MAX_MONTE_CARLO_STEPS} "
                                     f"robot-steps per estimate")
    if Path(args.run_dir).is_dir():  # one writer at a time (evaluate_run names a bad folder)
        lock_run_dir(args.run_dir, "fence-patrol evaluate")
    try:
        config = read_config(args.run_dir, "run_dir")
        if run_kind(config) == "team":
            return _evaluate_team_run(args, config)
        evaluation = evaluate_run(args.run_dir, mc_fences=args.mc_fences,
                                  mc_steps=args.mc_steps, seed=args.seed,
                                  optimize_seed=args.optimize_seed,
                                  optimize_restarts=args.optimize_restarts,
                                  optimize_iterations=args.optimize_iterations,
                                  progress=not args.quiet, overwrite=args.overwrite,
                                  workers=args.workers)
    finally:
        unlock_run_dir(args.run_dir)
    path = Path(args.run_dir)
    share = evaluation["learned_share_of_optimum"]
    print(f"wrote {path / 'report.md'}, {path / 'report.html'}, {path / 'metrics.json'}")
    for intr in INTRUDERS:
        learned = evaluation["policies"]["learned"]["exact"][intr]
        best = evaluation["optimum"][intr]
        print(f"{intr:>22}: learned {learned:.4f} = {percent(share[intr])} of "
              f"{best['value']:.4f} ({best['policy']})")
    return 0


#: flags of the section evaluation (sweep, FindP, OpP, optimiser, Monte Carlo), not of a team's
_SECTION_FLAGS = ("mc_fences", "mc_steps", "seed", "optimize_restarts", "optimize_iterations")


def _evaluate_team_run(args: argparse.Namespace, config: dict[str, Any]) -> int:
    """The team evaluation of an ippo / mappo run, or of a shared policy on a coupled fence.

    The same evaluation and report as ``train.py --evaluate`` of a MARL run
    (:func:`agents.evaluation.evaluate_team`, ``report.md`` / ``report.html`` by the report
    writer's ``write_team``, ``metrics.json``'s ``team_evaluation``), all of the folder's
    files replaced in one update. The learned exact values are the team's on its joint chain
    (:func:`agents.training.marl.team_scores` or ``joint_scores``). The caller holds the lock.
    """
    import numpy as np

    from agents.evaluation import evaluate_team
    from agents.runs import METRICS, MODEL, REPORT_FILES, read_metrics, write_json
    from agents.training.marl import (
        _model_json,
        joint_flat_states,
        joint_scores,
        load_actor,
        read_joint_table,
        read_tables,
        team_scores,
    )
    from analytic.errors import ParameterError
    from analytic.files import folder_update
    from fence_patrol.reports.evaluation import REPORT_WRITER

    path = Path(args.run_dir)
    settings = config["args"]
    algorithm = str(settings.get("algorithm", "sb3-ppo"))
    given = [name for name in _SECTION_FLAGS if getattr(args, name, None) is not None]
    if given:
        flag = "--" + given[0].replace("_", "-")
        raise CliError(flag, f"{flag} applies to the section evaluation; {path} is a team run "
                             f"({algorithm} on N={settings['num_segments']}, "
                             f"k={settings['num_robots']}), evaluated exactly on its joint chain")
    metrics = read_metrics(path, "run_dir") or {}
    existing = [name for name in REPORT_FILES if (path / name).exists()]
    if (existing or "team_evaluation" in metrics) and not args.overwrite:
        what = path / existing[0] if existing else f"{path / METRICS}'s team_evaluation"
        raise ParameterError("overwrite", f"{what} exists; pass --overwrite to replace it (or "
                                          f"copy the run folder first to keep both)")
    policies: list[Any] | None = None
    joint_table = None
    if algorithm in TEAM_ALGORITHMS:
        actor, observations, model = load_actor(path)
        observe = observations.observe
        if observe == "team":
            joint_table = read_joint_table(actor, observations, joint_flat_states(model))
            exact = joint_scores(model, joint_table)
        else:
            tables = read_tables(actor, observations)
            exact = team_scores(model, tables)
            policies = [t.tolist() for t in tables]
    else:  # one shared policy on every robot of a coupled fence (equal territories)
        from agents.learned import LearnedPolicy
        from agents.runs import refuse_legacy_files
        from agents.training.patrol import Args, _fence

        refuse_legacy_files(path, MODEL, "run_dir")
        if not (path / MODEL).is_file():
            raise ParameterError("run_dir", f"run_dir {str(path)!r} has no {MODEL} (training "
                                            f"not finished? resume it with train.py --resume)")
        model = _fence(Args.from_saved(settings))
        table = LearnedPolicy.load(path / MODEL, model.robot_section(0)).straight_table()
        tables = [np.asarray(table)] * model.num_robots
        exact = team_scores(model, tables)
        policies = [t.tolist() for t in tables]
        observe = "own"
    intruder = str(settings["intruder"])
    evaluation = evaluate_team(model, exact, algorithm=algorithm, observe=observe,
                               intruder=intruder, model_json=_model_json(model),
                               policies=policies, joint_policy=joint_table)
    # the curve of team values a MARL trainer records; an SB3 curve holds section values of
    # robot 0's territory, not the team's, and is left out of the team report
    history = [point for point in metrics.get("training", {}).get("history", [])
               if "exact_value" in point]
    with folder_update(path):  # metrics.json and the report: all or none
        metrics["team_evaluation"] = evaluation.to_json()
        write_json(path / METRICS, metrics)
        REPORT_WRITER.write_team(path, evaluation, history)
    coordination = evaluation.coordination
    print(f"wrote {path / 'report.md'}, {path / 'report.html'}, {path / METRICS}")
    for name, value in evaluation.learned.items():
        print(f"{name:>22}: learned {value:.4f} (exact, the whole fence)")
    if coordination.share_of_independent is not None:
        print(f"{'headline':>22}: {percent(coordination.share_of_independent)} of the best "
              f"independent optimum {coordination.independent:.4f} ({coordination.objective}, "
              f"against {intruder})")
    return 0
