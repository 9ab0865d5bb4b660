"""``train.py --algorithm aggregated-ppo``: the trainer glue of aggregated PPO
(:mod:`agents.training.aggregated`, PPO with the network evaluated once per distinct
observation) on ``train.py``'s run folder.

:class:`AggregatedPPO` is the trainer registered as ``aggregated-ppo`` (by
:mod:`agents.training.patrol`, one line); :func:`aggregated_config` builds its
:class:`~agents.training.aggregated.AggregatedPPOConfig` from ``train.py``'s settings and
:func:`_train_aggregated` runs :func:`~agents.training.aggregated.train_aggregated` into the run
folder (through :class:`agents.runs.RunLifecycle`), then the section report. The trainer itself
(and torch) is imported inside these functions only, so that ``train.py --help`` does not load
them.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from agents.runs import CHECKPOINT, MODEL, TENSORBOARD, RunLifecycle, env_name, run_config
from agents.training.automatic import discounting, exploration, ppo_step_settings
from agents.training.base import Plan, TrainResult, UpdateInfo, episode_kind, fence_of
from agents.training.settings import Args
from agents.training.single_policy import (
    SinglePolicyTrainer,
    _commit_run,
    _evaluate,
    _ppo_settings,
)
from analytic.errors import ParameterError

if TYPE_CHECKING:
    from concurrent.futures import Executor

    from agents.evaluation import PendingBaselines, ReportWriter
    from analytic.model import FenceModel

__all__ = ["AGGREGATED_MANY_ROBOTS_SUB_ENVIRONMENTS", "AGGREGATED_MAX_FENCES",
           "AGGREGATED_ONE_ROBOT_FENCES", "AGGREGATED_SUB_ENVIRONMENTS", "AggregatedPPO",
           "aggregated_config"]

#: the settings of train.py (:class:`Args`' fields): those AggregatedPPOConfig shares are taken
#: by name (:func:`aggregated_config`)
_ARGS_FIELDS = frozenset(f.name for f in dataclasses.fields(Args))

#: sub-environments aggregated PPO's ``--num-fences 0`` aims at (its engine cost per step is
#: mostly fixed, so more robots per step are cheaper per sample) ...
AGGREGATED_SUB_ENVIRONMENTS = 192
#: ... with at most this many fences (so at most 64 x n_steps intruder outcomes per update)
AGGREGATED_MAX_FENCES = 64
#: ... except with one robot (more, smaller updates per budget: ``figure4``, ``k1``, ``d16``
#: ended higher with 32 fences than with 64, docs/results/aggregated.md) ...
AGGREGATED_ONE_ROBOT_FENCES = 32
#: ... and with four robots or more, which aim at this many sub-environments (``k8``: 16
#: fences ended higher than 24, 32 or 48)
AGGREGATED_MANY_ROBOTS_SUB_ENVIRONMENTS = 128


class AggregatedPPO(SinglePolicyTrainer):
    """The same PPO with the network evaluated once per distinct observation
    (:mod:`agents.training.aggregated`, :func:`_train_aggregated`); its settings are an
    :class:`~agents.training.aggregated.AggregatedPPOConfig` (:func:`aggregated_config`).

    Its learning rate and minibatch size were tuned on the default fence
    (docs/results/aggregated.md).
    """

    name = "aggregated-ppo"
    summary = "PPO with the network evaluated once per distinct observation"
    learning_rate, batch_size = 3e-3, 3072

    def settings_of(self, args: Args) -> Any:
        """:func:`aggregated_config`."""
        return aggregated_config(args)

    def kernels(self, args: Args) -> tuple[str, ...]:
        """Its fused CPU update (on a GPU it steps with torch) and the report's."""
        import torch

        fused = () if torch.cuda.is_available() else _AGGREGATED_KERNELS
        return (*fused, *super().kernels(args))

    def num_fences(self, num_robots: int, episodes: str) -> int:
        """In arrival episodes :data:`AGGREGATED_SUB_ENVIRONMENTS` sub-environments with the
        caps of :func:`~agents.training.patrol.default_num_fences`; strike episodes as every
        trainer."""
        if episodes == "strike":
            return super().num_fences(num_robots, episodes)
        if num_robots == 1:
            return AGGREGATED_ONE_ROBOT_FENCES
        if num_robots >= 4:
            return max(1, math.ceil(AGGREGATED_MANY_ROBOTS_SUB_ENVIRONMENTS / num_robots))
        return min(AGGREGATED_MAX_FENCES, math.ceil(AGGREGATED_SUB_ENVIRONMENTS / num_robots))

    def budget(self, args: Args, fence: FenceModel) -> int:
        """The default budget per restart of the timed intruder's lock-in (issue 34)."""
        from agents.training.aggregated import lock_in_members

        members = lock_in_members(episode_kind(args), args.patience, args.tau)
        return super().budget(args, fence) * members

    def check(self, args: Args, fence: FenceModel) -> None:
        """The paper's layout only."""
        super().check(args, fence)
        if args.algorithm == "aggregated-ppo" and not fence.is_partition:
            raise ParameterError("algorithm", "algorithm aggregated-ppo trains the paper's "
                                              "layout only (equal sections, in-segment "
                                              "detection); use sb3-ppo, ippo or mappo with "
                                              "territories or sensing")

    def loop(self, plan: Plan, on_update: Callable[[UpdateInfo], None] | None,
             pool: Executor | None, baselines: PendingBaselines | None,
             report: ReportWriter | None) -> TrainResult:
        """:func:`_train_aggregated`."""
        return _train_aggregated(plan, on_update, pool, baselines, report)


def aggregated_config(args: Args) -> Any:
    """The :class:`agents.training.aggregated.AggregatedPPOConfig` of a prepared run
    (``prepare(args).args``): every field the config shares with :class:`Args` taken from the
    run's settings, the automatic ones resolved as train.py trains them, the episode kind and
    the timed intruder's lock-in settings (:func:`~agents.training.aggregated.lock_in_settings`)
    added."""
    from agents.training.aggregated import AggregatedPPOConfig, lock_in_settings

    gamma, gae_lambda = discounting(args)
    ent_coef, init_straight = exploration(args)
    learning_rate, batch_size = ppo_step_settings(args)
    shared = {f.name: getattr(args, f.name) for f in dataclasses.fields(AggregatedPPOConfig)
              if f.name in _ARGS_FIELDS}
    shared.update(episodes=episode_kind(args), learning_rate=learning_rate,
                  batch_size=batch_size, gamma=gamma, gae_lambda=gae_lambda,
                  ent_coef=ent_coef, init_straight=init_straight or 0.0)  # 0: SB3's init
    # issue 34: the timed intruder's curriculum over patience and best-policy keeping
    shared.update(lock_in_settings(episode_kind(args), args.patience, args.tau,
                                   fence_of(args).section.d, shared["init_straight"]))
    return AggregatedPPOConfig(**shared)


def _train_aggregated(plan: Plan, on_update: Callable[[UpdateInfo], None] | None,
                      pool: Executor | None = None, baselines: PendingBaselines | None = None,
                      report: ReportWriter | None = None) -> TrainResult:
    """:func:`~agents.training.sb3_ppo._train` with :mod:`agents.training.aggregated`
    (``--algorithm aggregated-ppo``).

    The same run folder as the SB3 path (config, checkpoints, TensorBoard scalars of the exact
    values, model, metrics, the evaluation); a resumed run continues from the checkpoint's
    network with fresh Adam moments.
    """
    from stable_baselines3.common.logger import configure

    from agents.learned import build_policy, save_policy
    from agents.runs import apply_checkpoint, save_checkpoint
    from agents.training.aggregated import AggregatedStart, lock_in_record, train_aggregated

    args = plan.args
    fence = fence_of(args)
    section = fence.section
    checkpoint = plan.checkpoint
    done = checkpoint.timesteps if checkpoint is not None else 0
    config = aggregated_config(args)
    start = None
    if checkpoint is not None:
        policy = build_policy(section, args.hidden_size, args.num_layers, args.policy_head,
                              args.certainty)
        apply_checkpoint(checkpoint, policy)
        start = AggregatedStart(policy, checkpoint.timesteps, checkpoint.updates,
                                list(checkpoint.history))
    with RunLifecycle.start(args.runs_dir, args.run_name,
                            f"{env_name(args)}__{args.intruder}__{args.seed}",
                            resume=plan.run_dir, checkpoint_every=args.checkpoint_every) as run:
        run_dir = run.run_dir

        def write_checkpoint(policy: Any, timesteps: int, updates: int,
                             history: list[dict[str, Any]]) -> None:
            save_checkpoint(run_dir / CHECKPOINT, policy, section,
                            hidden_size=args.hidden_size, num_layers=args.num_layers,
                            timesteps=timesteps, updates=updates, history=history)

        def save(policy: Any, timesteps: int, updates: int,
                 history: list[dict[str, Any]]) -> None:
            run.checkpoint(lambda: write_checkpoint(policy, timesteps, updates, history))

        logger = configure(str(run_dir / TENSORBOARD / "AggregatedPPO_1"), ["tensorboard"])
        bar: Any = None
        if args.progress_bar:
            from tqdm import tqdm

            bar = tqdm(total=args.total_timesteps, initial=done, unit="step", unit_scale=True,
                       desc=f"aggregated PPO vs {args.intruder}", file=sys.stderr,
                       dynamic_ncols=True)

        def point(info: UpdateInfo) -> None:
            for name, value in info.exact.items():
                logger.record(f"exact/{name}", value)
            if math.isfinite(info.mean_reward):
                logger.record("rollout/mean_reward_per_step", info.mean_reward)
            logger.dump(info.timesteps)
            if bar is not None:
                bar.update(info.timesteps - bar.n)
                bar.set_postfix(exact=f"{info.exact_value:.3f}", refresh=False)
            if on_update is not None:
                on_update(info)

        begin = time.time()
        try:
            run.write_config(run_config(dataclasses.asdict(args), env=env_name(args),
                                        section=section, choices=plan.choices,
                                        gamma=config.gamma, gae_lambda=config.gae_lambda,
                                        ppo=_ppo_settings(args),
                                        lock_in=lock_in_record(config)))
            # train_aggregated writes the checkpoint itself when it stops (save), every
            # checkpoint_every robot-steps counted by its loop
            with run.training():
                result = train_aggregated(config, point, run_dir, start, save,
                                          args.checkpoint_every)
        finally:
            logger.close()
            if bar is not None:
                bar.close()
        elapsed = time.time() - begin

        def write_model() -> None:
            save_policy(result.policy, run_dir / MODEL, section, hidden_size=args.hidden_size,
                        num_layers=args.num_layers)
            write_checkpoint(result.policy, result.timesteps, result.updates, result.history)

        _commit_run(run, plan, args, write_model, {
            "exact": dict(result.exact),  # the final (or kept best) policy's
            "timesteps": result.timesteps, "resumed_from": done, "updates": result.updates,
            "wall_seconds_this_session": elapsed,
            "num_envs": args.num_fences * args.num_robots, "history": result.history})
        evaluation = run.hand_over(
            lambda folder: _evaluate(folder, args, pool, baselines, report)) \
            if args.evaluate else None
    return TrainResult(run_dir=run_dir, exact_value=result.exact_value,
                       straight_table=result.straight_table, config=dataclasses.asdict(args),
                       timesteps=result.timesteps, exact=dict(result.exact),
                       evaluation=evaluation)


#: its fused CPU update's numba kernels (compiled on a first call: the first-run note counts
#: them, :meth:`AggregatedPPO.kernels`)
_AGGREGATED_KERNELS = ("agents.training._fused.update", "agents.training._fused.outputs")
