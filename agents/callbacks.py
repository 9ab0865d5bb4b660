"""The patrol PPO's SB3 callbacks: intruder refresh and exact values, checkpoints, progress.

* :class:`UpdateReporter` runs after every PPO update (and once before the first): it reads the
  policy's exact straight-probability table off the network, hands it to the knowledge-based
  intruders every ``refresh_every`` updates, logs its exact value against every intruder model
  (TensorBoard and the training curve) and passes an :class:`UpdateInfo` to a user callback
  (``agents.training.patrol.train(args, on_update=...)``; the Ray Tune sweep reports each
  update through it).
* :class:`Checkpointer` writes ``checkpoint.safetensors`` every ``checkpoint_every`` steps
  (the run lifecycle's :class:`agents.runs.CheckpointSchedule`).
* :class:`ProgressBar` is a tqdm bar over robot-steps.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from stable_baselines3.common.callbacks import BaseCallback

from agents.exact import all_intruder_values, trained_value
from agents.learned import extract_straight_table
from agents.training.base import UpdateInfo
from agents.vec_env import FenceVecEnv
from analytic.model import SectionModel

__all__ = ["Checkpointer", "ProgressBar", "Schedule", "StrikeAnnealer", "UpdateInfo",
           "UpdateReporter"]


class UpdateReporter(BaseCallback):
    """After every PPO update: exact value of the current table, refresh, curve, user callback.

    Parameters
    ----------
    venv : FenceVecEnv
        The training environment (its intruders are told the policy; its reward statistics
        are read).
    section : SectionModel
    intruder : str
        The intruder model trained against (its value is ``UpdateInfo.exact_value``).
    run_dir : Path
    history : list of dict
        The training curve; a point is appended at every refresh (and at start and end).
    refresh_every : int
        Updates between refreshes of the intruders' knowledge of the policy.
    updates_done : int
        Updates done before this session (a resumed run).
    on_update : callable, optional
        Called with an :class:`UpdateInfo` after every update (and once at the start).
    """

    def __init__(self, venv: FenceVecEnv, section: SectionModel, intruder: str, run_dir: Path,
                 history: list[dict[str, Any]], refresh_every: int = 1, updates_done: int = 0,
                 on_update: Callable[[UpdateInfo], None] | None = None,
                 patience: int | None = None) -> None:
        super().__init__()
        self.patience = patience
        self.venv = venv
        self.section = section
        self.intruder = intruder
        self.run_dir = run_dir
        self.history = history
        self.refresh_every = refresh_every
        self.updates = updates_done
        self.on_update = on_update
        self.rollouts = 0
        self.last: UpdateInfo | None = None

    def point(self, refresh: bool) -> UpdateInfo:
        """Read the table off the network; refresh the intruders and log if ``refresh``."""
        table = extract_straight_table(self.model.policy, self.section)  # type: ignore[arg-type]
        stats = self.venv.pop_reward_stats()
        values = all_intruder_values(self.section, table, self.patience)
        if refresh:
            self.venv.set_defender_policy(table)
        info = UpdateInfo(run_dir=self.run_dir, update=self.updates,
                          timesteps=int(self.model.num_timesteps),
                          exact_value=trained_value(values, self.intruder, self.patience),
                          mean_reward=float(stats["mean_reward"]), straight_table=table.tolist(),
                          intruder=self.intruder, exact=dict(values))
        if not (self.history and self.history[-1].get("timesteps") == info.timesteps):
            # (a resumed run starts where its curve ended: no second point for that step)
            self.history.append({"timesteps": info.timesteps, "update": info.update, **stats,
                                 **{f"exact_{name}": value for name, value in values.items()}})
        for name, value in values.items():
            self.logger.record(f"exact/{name}", value)
        if math.isfinite(info.mean_reward):
            self.logger.record("rollout/mean_reward_per_step", info.mean_reward)
        self.last = info
        if self.on_update is not None:
            self.on_update(info)
        return info

    def _on_training_start(self) -> None:
        self.point(refresh=True)

    def _on_rollout_start(self) -> None:
        if self.rollouts:  # a PPO update has just finished
            self.updates += 1
            self.point(refresh=self.updates % self.refresh_every == 0)
        self.rollouts += 1

    def _on_training_end(self) -> None:
        if self.rollouts:  # the last rollout's update has run
            self.updates += 1
        self.point(refresh=True)

    def _on_step(self) -> bool:
        return True


class StrikeAnnealer(BaseCallback):
    """Anneal the strike starts' temperature linearly from ``initial`` to 0 over the run.

    Set before every rollout from the steps done so far (a resumed run continues the schedule):
    at the end the starts are the timed intruder's own states, the hard minimum.

    Parameters
    ----------
    venv : FenceVecEnv
        A training environment with ``episodes="strike"``.
    initial : float
        Temperature at step 0, >= 0.
    total_timesteps : int
        Steps of the whole run (the temperature reaches 0 there).
    """

    def __init__(self, venv: FenceVecEnv, initial: float, total_timesteps: int) -> None:
        super().__init__()
        self.venv = venv
        self.initial = float(initial)
        self.total_timesteps = max(1, int(total_timesteps))

    def temperature(self, timesteps: int) -> float:
        """The temperature after ``timesteps`` steps."""
        return self.initial * max(0.0, 1.0 - timesteps / self.total_timesteps)

    def _on_training_start(self) -> None:
        self.venv.strike_temperature = self.temperature(int(self.model.num_timesteps))

    def _on_rollout_start(self) -> None:
        self.venv.strike_temperature = self.temperature(int(self.model.num_timesteps))

    def _on_step(self) -> bool:
        return True


class Schedule(Protocol):
    """When a checkpoint is due (:class:`agents.runs.CheckpointSchedule`, the run lifecycle's:
    robot-steps or wall-clock)."""

    def start(self, timesteps: int) -> None: ...

    def due(self, timesteps: int) -> bool: ...


class Checkpointer(BaseCallback):
    """Call ``save(model)`` (which writes the checkpoint) whenever ``schedule`` says one is due."""

    def __init__(self, schedule: Schedule, save: Callable[[Any], None]) -> None:
        super().__init__()
        self.schedule = schedule
        self.save = save

    def _on_training_start(self) -> None:
        self.schedule.start(self.model.num_timesteps)

    def _on_step(self) -> bool:
        if self.schedule.due(self.model.num_timesteps):
            self.save(self.model)
        return True


class ProgressBar(BaseCallback):
    """A tqdm bar over robot-steps, with the latest exact value (SB3's own bar needs rich)."""

    def __init__(self, total: int, description: str,
                 reporter: UpdateReporter | None = None) -> None:
        super().__init__()
        self.total = total
        self.description = description
        self.reporter = reporter
        self.bar: Any = None

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=self.total, initial=self.model.num_timesteps, unit="step",
                        unit_scale=True, desc=self.description, file=sys.stderr,
                        dynamic_ncols=True)

    def _on_step(self) -> bool:
        self.bar.update(self.model.num_timesteps - self.bar.n)
        if self.reporter is not None and self.reporter.last is not None:
            self.bar.set_postfix(exact=f"{self.reporter.last.exact_value:.3f}", refresh=False)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()
