"""``train.py --algorithm sb3-ppo``: Stable-Baselines3's PPO, one policy
shared by every robot, each robot a sub-environment of :class:`agents.vec_env.FenceVecEnv`.

:class:`SB3PPO` is the trainer registered as ``sb3-ppo`` (by :mod:`agents.training.patrol`,
one line); :func:`_train` is its training loop into the run folder (through
:class:`agents.runs.RunLifecycle`), then the section report. Stable-Baselines3 and torch are
imported inside the loop only, so that ``train.py --help`` does not load them.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from agents.runs import CHECKPOINT, MODEL, TENSORBOARD, RunLifecycle, env_name, run_config
from agents.training.automatic import discounting, exploration, patience_of, ppo_step_settings
from agents.training.base import (
    SB3_STEP_SETTINGS,
    Plan,
    TrainResult,
    UpdateInfo,
    episode_kind,
    fence_of,
)
from agents.training.settings import Args
from agents.training.single_policy import (
    SinglePolicyTrainer,
    _commit_run,
    _evaluate,
    _ppo_settings,
    seed_everything,
)

if TYPE_CHECKING:
    from concurrent.futures import Executor

    from agents.evaluation import PendingBaselines, ReportWriter

__all__ = ["SB3PPO"]

def _coupled(args: Args) -> bool:
    """Whether the run's fence is not the paper's layout (False for a bad model setting, which
    check_args names)."""
    try:
        return not fence_of(args).is_partition
    except (ValueError, TypeError):
        return False


def _sb3_team_settings(args: Args) -> Args:
    """What ``--algorithm auto`` on a coupled ring (SB3's shared table: the MARL trainers
    train on the line) sets for it: intruders on the whole fence, team rewards, and arrival
    episodes for the timed intruder (strike episodes play one section)."""
    args = dataclasses.replace(args, intruder_scope="fence", reward_mode="team")
    if args.intruder == "full_knowledge_timed":
        args = dataclasses.replace(args, timed_episodes="arrivals")
    return args


class SB3PPO(SinglePolicyTrainer):
    """Stable-Baselines3's PPO: one shared policy, each robot a
    sub-environment (:func:`_train`)."""

    name = "sb3-ppo"
    summary = "Stable-Baselines3's PPO, one policy shared by every robot"
    learning_rate, batch_size = SB3_STEP_SETTINGS

    def auto_settings(self, args: Args) -> Args:
        """On a coupled fence (a ring with sensing: the MARL trainers train on the line)
        :func:`_sb3_team_settings`."""
        return _sb3_team_settings(args) if _coupled(args) else args

    def loop(self, plan: Plan, on_update: Callable[[UpdateInfo], None] | None,
             pool: Executor | None, baselines: PendingBaselines | None,
             report: ReportWriter | None) -> TrainResult:
        """:func:`_train`."""
        return _train(plan, on_update, pool, baselines, report)


def _train(plan: Plan, on_update: Callable[[UpdateInfo], None] | None,
           pool: Executor | None = None, baselines: PendingBaselines | None = None,
           report: ReportWriter | None = None) -> TrainResult:
    from stable_baselines3 import PPO
    from stable_baselines3.common.utils import LinearSchedule

    from agents.callbacks import Checkpointer, ProgressBar, StrikeAnnealer, UpdateReporter
    from agents.exact import all_intruder_values, trained_value
    from agents.learned import (
        certain_policy_class,
        extract_straight_table,
        save_policy,
        set_initial_straight,
    )
    from agents.runs import apply_checkpoint, save_checkpoint
    from agents.vec_env import FenceVecEnv

    args = plan.args
    fence = fence_of(args)
    section = fence.section
    checkpoint = plan.checkpoint
    done = checkpoint.timesteps if checkpoint is not None else 0
    updates = checkpoint.updates if checkpoint is not None else 0
    history: list[dict[str, Any]] = list(checkpoint.history) if checkpoint is not None else []
    # A resumed part gets a fresh, reproducible stream.
    seed = (args.seed + done) % 2**32
    seed_everything(seed)
    episodes = episode_kind(args)
    venv = FenceVecEnv(fence, num_fences=args.num_fences, intruder=args.intruder,
                       attack_rate=args.attack_rate, max_cycles=args.max_cycles,
                       defender_policy=0.5, reward_mode=args.reward_mode,
                       intruder_scope=args.intruder_scope, seed=seed,
                       episodes=episodes,
                       strike_temperature=args.strike_temperature,
                       patience=None if args.patience < 0 else args.patience)
    gamma, gae_lambda = discounting(args)
    ent_coef, init_straight = exploration(args)
    learning_rate, batch_size = ppo_step_settings(args)
    lr: Any = LinearSchedule(learning_rate, 0.0, 1.0) if args.anneal_lr else learning_rate
    arch = [args.hidden_size] * args.num_layers
    # issue 25: the policy head (SB3's own class for the default softmax head)
    policy_class: Any = "MlpPolicy"
    policy_kwargs: dict[str, Any] = {"net_arch": {"pi": arch, "vf": list(arch)}}
    if args.policy_head == "certain":
        policy_class = certain_policy_class()
        policy_kwargs["certainty"] = args.certainty
    model = PPO(policy_class, venv, learning_rate=lr, n_steps=args.n_steps,
                batch_size=min(batch_size, args.n_steps * venv.num_envs),
                n_epochs=args.n_epochs, gamma=gamma, gae_lambda=gae_lambda,
                clip_range=args.clip_range, ent_coef=ent_coef, vf_coef=args.vf_coef,
                policy_kwargs=policy_kwargs, seed=seed, device="cpu", verbose=0)
    if checkpoint is not None:
        apply_checkpoint(checkpoint, model.policy)
        model.num_timesteps = done
    elif init_straight is not None:
        set_initial_straight(model.policy, init_straight)
    # Everything is checked and built: only now is anything written (agents.runs.RunLifecycle).
    with RunLifecycle.start(args.runs_dir, args.run_name,
                            f"{env_name(args)}__{args.intruder}__{args.seed}",
                            resume=plan.run_dir, checkpoint_every=args.checkpoint_every) as run:
        run_dir = run.run_dir
        model.tensorboard_log = str(run_dir / TENSORBOARD)

        def write_checkpoint(current: Any) -> None:
            save_checkpoint(run_dir / CHECKPOINT, current.policy, section,
                            hidden_size=args.hidden_size, num_layers=args.num_layers,
                            timesteps=int(current.num_timesteps), updates=reporter.updates,
                            history=history)

        def save(current: Any) -> None:
            run.checkpoint(lambda: write_checkpoint(current))

        def keep_what_was_learned() -> None:
            if model.num_timesteps > done:  # resumable
                save(model)

        reporter = UpdateReporter(venv, section, args.intruder, run_dir, history,
                                  refresh_every=args.refresh_every, updates_done=updates,
                                  on_update=on_update, patience=patience_of(args))
        callbacks: list[Any] = [reporter, Checkpointer(run.schedule, save)]
        if episodes == "strike":
            callbacks.insert(0, StrikeAnnealer(venv, args.strike_temperature,
                                               args.total_timesteps))
        if args.progress_bar:
            callbacks.append(ProgressBar(args.total_timesteps, f"PPO vs {args.intruder}",
                                         reporter))
        remaining = args.total_timesteps - model.num_timesteps
        start = time.time()
        run.write_config(run_config(dataclasses.asdict(args), env=env_name(args),
                                    section=section, choices=plan.choices, gamma=gamma,
                                    gae_lambda=gae_lambda, ppo=_ppo_settings(args)))
        if remaining > 0:
            with run.training(on_stop=keep_what_was_learned):
                model.learn(remaining, callback=callbacks, tb_log_name="PPO",
                            reset_num_timesteps=checkpoint is None, progress_bar=False)
        elapsed = time.time() - start
        table = extract_straight_table(model.policy, section)
        if fence.is_partition:
            exact = all_intruder_values(section, table, patience_of(args))
        else:  # the shared table on every robot, scored on the team's chain
            from agents.training.marl import team_scores

            exact = team_scores(fence, [table] * fence.num_robots)

        def write_model() -> None:
            save_policy(model.policy, run_dir / MODEL, section, hidden_size=args.hidden_size,
                        num_layers=args.num_layers)
            write_checkpoint(model)

        _commit_run(run, plan, args, write_model, {
            "exact": dict(exact),  # the final policy's (on a coupled fence: the team's)
            "timesteps": int(model.num_timesteps), "resumed_from": done,
            "updates": reporter.updates, "wall_seconds_this_session": elapsed,
            "num_envs": venv.num_envs, "history": history})
        evaluation = run.hand_over(
            lambda folder: _evaluate(folder, args, pool, baselines, report)) \
            if args.evaluate else None
    return TrainResult(run_dir=run_dir,
                       exact_value=trained_value(exact, args.intruder, patience_of(args)),
                       straight_table=table.tolist(), config=dataclasses.asdict(args),
                       timesteps=int(model.num_timesteps), exact=dict(exact),
                       evaluation=evaluation)
