"""What the single-policy trainers of ``train.py`` share (``sb3-ppo``,
:mod:`agents.training.sb3_ppo`; ``aggregated-ppo``, :mod:`agents.training.aggregated_trainer`).

One policy for every robot, each robot a sub-environment: :class:`SinglePolicyTrainer` (their
checks, their plan, the session around their training loop) and the pieces of a session both
loops use: the run's PPO record of ``config.json`` (:func:`_ppo_settings`), the final update of
the folder (:func:`_commit_run`), the section report started beside training
(:func:`_start_report`) and run at the end (:func:`_evaluate`). It imports nothing of the
command line (:mod:`agents.training.patrol`, which re-exports these names), nor torch at
import.
"""

from __future__ import annotations

import dataclasses
import random
from abc import abstractmethod
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from agents.evaluation import DEFAULT_OPTIMIZE_SEED
from agents.runs import (
    CHECKPOINT,
    REPORT_FILES,
    RunLifecycle,
    check_network_fits,
    read_metrics,
    refuse_legacy_files,
    run_metrics,
)
from agents.training.automatic import discounting, exploration, ppo_step_settings
from agents.training.base import BaseTrainer, Plan, TrainResult, UpdateInfo, fence_of
from agents.training.settings import Args
from analytic.errors import ParameterError

if TYPE_CHECKING:
    from concurrent.futures import Executor

    from agents.evaluation import Evaluation, PendingBaselines, ReportWriter
    from analytic.model import FenceModel, SectionModel

__all__ = ["REPORT_OPTIMIZE_SEED", "RESOLVED_MARK", "SinglePolicyTrainer", "seed_everything"]

#: seed of the report's optimiser (its tables do not depend on the training seed)
REPORT_OPTIMIZE_SEED = DEFAULT_OPTIMIZE_SEED


#: the key of config.json's ``ppo`` record saying that its ``args`` hold the resolved settings
#: (runs of earlier versions saved 0 / -1 for "automatic" there)
RESOLVED_MARK = "args_resolved"


def seed_everything(seed: int) -> None:
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 (SB3 and torch helpers use the legacy global)
    torch.manual_seed(seed)


def _check_sb3_team(args: Args, model: FenceModel) -> None:
    """The SB3 shared-policy path on territories or sensing: what it needs, named."""
    if args.observe not in ("own", "auto") or args.policy_sharing not in ("shared", "auto"):
        raise ParameterError("observe" if args.observe not in ("own", "auto")
                             else "policy_sharing", (
            f"--algorithm sb3-ppo trains one shared policy on own observations; --observe "
            f"{args.observe} --policy-sharing {args.policy_sharing} need --algorithm ippo or "
            f"mappo"))
    if model.is_partition:
        return
    if len(set(model.territory_lengths)) > 1:
        raise ParameterError("territories", (
            f"--algorithm sb3-ppo shares one (d, 2) table; territories of lengths "
            f"{list(model.territory_lengths)} differ: use --algorithm ippo or mappo"))
    auto = args.algorithm == "auto"  # prepare sets what it needs (_sb3_team_settings)
    if not auto and (args.intruder_scope != "fence" or args.reward_mode != "team"):
        raise ParameterError("intruder_scope", (
            f"--algorithm sb3-ppo on territories or sensing needs --intruder-scope fence and "
            f"--reward-mode team (a segment is watched by several robots), got "
            f"{args.intruder_scope!r} and {args.reward_mode!r}"))
    if not auto and args.intruder == "full_knowledge_timed" and args.timed_episodes == "strike":
        raise ParameterError("timed_episodes", "strike episodes need the paper's layout; pass "
                                               "--timed-episodes arrivals")
    if args.intruder == "partial_knowledge":
        raise ParameterError("intruder", "partial_knowledge has no exact team value; choose "
                                         "another --intruder")


class SinglePolicyTrainer(BaseTrainer):
    """What the single-policy trainers share (one policy for every robot, each robot a
    sub-environment; the section report on the paper's layout): their checks, their plan (a
    resumed run continues from the SB3-format checkpoint) and the session around their
    training loop (the report's pool started first, torch's threads set, the evaluation)."""

    def kernels(self, args: Args) -> tuple[str, ...]:
        """The section report's Monte Carlo kernels (with ``--evaluate``)."""
        return _REPORT_KERNELS if args.evaluate else ()

    def resolve(self, args: Args, fence: FenceModel) -> Args:
        """The budget, and PPO's automatic settings as :func:`discounting`,
        :func:`exploration` and :func:`ppo_step_settings` give them (an automatic minibatch
        at most one rollout, as PPO would cut it down)."""
        args = super().resolve(args, fence)
        gamma, gae_lambda = discounting(args)
        ent_coef, init_straight = exploration(args)
        learning_rate, batch_size = ppo_step_settings(args)
        if args.batch_size is None and args.num_fences:
            batch_size = min(batch_size, args.n_steps * args.num_fences * fence.num_robots)
        return dataclasses.replace(args, gamma=gamma, gae_lambda=gae_lambda, ent_coef=ent_coef,
                                   init_straight=init_straight, learning_rate=learning_rate,
                                   batch_size=batch_size)

    def check(self, args: Args, fence: FenceModel) -> None:
        """One shared table on own observations (:func:`_check_sb3_team`)."""
        _check_sb3_team(args, fence)

    def plan(self, args: Args) -> Plan:
        """The budget resolved and, for ``--resume``, the run folder's checkpoint read."""
        if args.observe == "auto":  # one policy on own observations (_check_sb3_team)
            args = dataclasses.replace(args, observe="own")
        if not args.resume:
            if args.run_name:
                target = Path(args.runs_dir) / args.run_name
                if target.exists():
                    raise ParameterError("run_name", (
                        f"run folder {str(target)!r} exists; continue it with --resume {target} "
                        f"or choose another --run-name"))
            return Plan(args, None)
        from agents.learned import build_policy
        from agents.runs import load_checkpoint

        run_dir = Path(args.resume).resolve()
        refuse_legacy_files(run_dir, CHECKPOINT, "resume")
        metrics = read_metrics(run_dir, "resume")
        existing = [name for name in REPORT_FILES if (run_dir / name).exists()]
        if existing and not args.overwrite:
            raise ParameterError("overwrite", (
                f"{run_dir / existing[0]} exists: resuming replaces the model that report "
                f"describes; pass --overwrite to let the resumed run replace (or, with "
                f"--no-evaluate, remove) the report"))
        section = fence_of(args).section
        check_network_fits(run_dir / CHECKPOINT, section, args.hidden_size, args.num_layers,
                           "resume")
        fresh = build_policy(section, args.hidden_size, args.num_layers, args.policy_head,
                             args.certainty)
        checkpoint = load_checkpoint(run_dir / CHECKPOINT, section, fresh,
                                     hidden_size=args.hidden_size, num_layers=args.num_layers)
        return Plan(args, run_dir, checkpoint, metrics)

    def train(self, plan: Plan, on_update: Callable[[UpdateInfo], None] | None = None,
              report: ReportWriter | None = None) -> TrainResult:
        """The session: the report's baselines started while it trains, then :meth:`loop`."""
        args = plan.args
        if not fence_of(args).is_partition:  # the section report measures one section, not a team
            args = dataclasses.replace(args, evaluate=False)
            plan = dataclasses.replace(plan, args=args)
        # The report's baselines do not depend on the policy: its pool makes them while PPO
        # trains (started before torch and SB3 are imported here, so the workers start up
        # meanwhile).
        pool, baselines = _start_report(args, fence_of(args).section, plan.metrics) \
            if args.evaluate else (None, None)
        try:
            import torch

            threads = torch.get_num_threads()
            torch.set_num_threads(args.torch_threads)
            try:
                return self.loop(plan, on_update, pool, baselines, report)
            finally:
                torch.set_num_threads(threads)
        except BaseException:
            if pool is not None:
                from agents.evaluation import stop_executor

                stop_executor(pool)  # a stopped run needs no report
            raise
        finally:
            if pool is not None:
                pool.shutdown(cancel_futures=True)

    @abstractmethod
    def loop(self, plan: Plan, on_update: Callable[[UpdateInfo], None] | None,
             pool: Executor | None, baselines: PendingBaselines | None,
             report: ReportWriter | None) -> TrainResult:
        """The training loop of ``plan`` into its run folder, then the evaluation."""


def _ppo_settings(args: Args) -> dict[str, Any]:
    """The PPO settings a single-policy run trains with, every automatic one resolved (as the
    prepared args hold them), and :data:`RESOLVED_MARK`: config.json's args are resolved."""
    gamma, gae_lambda = discounting(args)
    ent_coef, init_straight = exploration(args)
    learning_rate, batch_size = ppo_step_settings(args)
    return {"learning_rate": learning_rate, "batch_size": batch_size, "gamma": gamma,
            "gae_lambda": gae_lambda, "ent_coef": ent_coef, "init_straight": init_straight,
            "total_timesteps": args.total_timesteps, "num_fences": args.num_fences,
            RESOLVED_MARK: True}


def _commit_run(run: RunLifecycle, plan: Plan, args: Args, write_model: Callable[[], None],
                training: dict[str, Any]) -> None:
    """The end of a single-policy session as one update of the folder
    (:meth:`agents.runs.RunLifecycle.commit`): the model and checkpoint (``write_model``), the
    old report's removal and ``metrics.json``, all of them or none."""
    run.commit(write_model, run_metrics(plan.metrics, dataclasses.asdict(args), training))


def _start_report(args: Args, section: SectionModel, metrics: dict[str, Any] | None
                  ) -> tuple[Executor | None, PendingBaselines | None]:
    """The report's worker pool and its baselines, started (``(None, None)`` for 1 worker).

    A resumed run's ``metrics`` may hold the baselines' tables from its earlier report; they
    are reused when made with the same settings, as ``fence-patrol evaluate`` does.
    """
    from agents.evaluation import report_executor, start_baselines

    pool = report_executor(args.report_workers)
    if pool is None:  # no pool: the evaluation makes them itself, after training
        return None, None
    cached = ((metrics or {}).get("evaluation") or {}).get("baseline_cache")
    return pool, start_baselines(section, REPORT_OPTIMIZE_SEED, args.optimize_restarts,
                                 args.optimize_iterations, pool, cached)


def _evaluate(run_dir: Path, args: Args, pool: Executor | None = None,
              baselines: PendingBaselines | None = None,
              report: ReportWriter | None = None) -> Evaluation:
    """Evaluate the run just trained (:mod:`agents.evaluation`) and let ``report`` write it."""
    from agents.evaluation import evaluate_open_run, open_run, progress_bar, run_steps

    run = open_run(run_dir, overwrite=True, mc_fences=args.mc_fences, mc_steps=args.mc_steps,
                   seed=args.seed, optimize_seed=REPORT_OPTIMIZE_SEED,
                   optimize_restarts=args.optimize_restarts,
                   optimize_iterations=args.optimize_iterations)
    steps = run_steps() + (report.steps if report is not None else 0)
    bar = progress_bar("evaluate", steps) if args.progress_bar else None
    try:
        result = evaluate_open_run(run, executor=pool, baselines=baselines, progress=bar)
        if report is not None:
            report(result, pool, bar)
    finally:
        if bar is not None:
            bar.close()
    return result.evaluation


#: the section report's Monte Carlo kernels (numba, compiled on a first call: the first-run
#: note counts them, :meth:`SinglePolicyTrainer.kernels`)
_REPORT_KERNELS = ("fence_env.batch._patrol_kernel", "fence_env.batch._long_run_kernel",
                   "fence_env.batch._replay_kernel")
