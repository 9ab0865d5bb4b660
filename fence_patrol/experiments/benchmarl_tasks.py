"""The scenario suites as BenchMARL tasks: one task per scenario, exact references beside them.

BenchMARL (``make test-benchmarl``, ``make benchmark-marl``; its own virtual environment, since
BenchMARL 1.5.2 needs ``torchrl < 0.12``) finds an environment through a ``TaskClass`` (how to
build the env, its groups and specs) and a ``Task`` enum naming its tasks. This module defines
both for the project's env: :class:`FencePatrolTaskClass`, and :data:`FencePatrolTask` with one
member per scenario of the paper's suite and of the coupled suite
(``FencePatrolTask.C_OVERLAP1``, ``FencePatrolTask.DEFAULT``, ...). A member's ``get_task()``
with no config takes the scenario's fence
(:func:`~fence_patrol.experiments.marl_tasks.scenario_env_config`), so no YAML file inside
BenchMARL's package is needed; ``get_task(config={...})`` changes some of its entries.

It imports BenchMARL at import time (BenchMARL pickles the task, so the classes must live at
module level): import it only in BenchMARL's venv.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

from benchmarl.environments.common import Task, TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase, PettingZooWrapper

from fence_env import fence_patrol_v0
from fence_patrol.experiments.marl_tasks import DEFAULT_MAX_CYCLES, scenario_env_config, task_names

__all__ = ["ENV_NAME", "FencePatrolTask", "FencePatrolTaskClass"]

#: BenchMARL's name of the environment (its ``env_name()``).
ENV_NAME = "fence_patrol"


class FencePatrolTaskClass(TaskClass):
    """The fence-patrol PettingZoo env as a BenchMARL task: one group ``"robot"``.

    ``config`` holds the keyword arguments of :func:`fence_env.fence_patrol_v0.parallel_env`
    (:func:`~fence_patrol.experiments.marl_tasks.scenario_env_config`); the info's
    ``action_mask`` becomes the group's action mask.
    """

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:
        config = copy.deepcopy(self.config)
        return lambda: PettingZooWrapper(fence_patrol_v0.parallel_env(**config),
                                         categorical_actions=True, device=device,
                                         seed=seed, return_state=True)

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return int(self.config.get("max_cycles", DEFAULT_MAX_CYCLES))

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return dict(env.group_map)

    def _only(self, env: EnvBase, keep: str) -> Composite | None:
        spec = env.observation_spec.clone()
        for group in self.group_map(env):
            for key in list(spec[group].keys()):
                if key != keep:
                    del spec[group][key]
            if spec[group].is_empty():
                del spec[group]
        if "state" in spec.keys():
            del spec["state"]
        return None if spec.is_empty() else spec

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = self._only(env, "observation")
        if spec is None:  # pragma: no cover - the env always observes
            raise RuntimeError("the fence-patrol env declared no observation")
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        return self._only(env, "info")

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return self._only(env, "action_mask")

    def state_spec(self, env: EnvBase) -> Composite | None:
        if "state" in env.observation_spec.keys():
            return Composite({"state": env.observation_spec["state"].clone()})
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec

    @staticmethod
    def env_name() -> str:
        return ENV_NAME


def _get_task(self: Any, config: dict[str, Any] | None = None) -> FencePatrolTaskClass:
    """The task of this member's scenario; ``config`` entries replace the scenario's."""
    merged = scenario_env_config(self.name.lower())
    merged.update(config or {})
    return FencePatrolTaskClass(name=self.name, config=merged)


def _task_enum() -> Any:
    # One member per scenario, built from the suites (an enum's members cannot be added later).
    namespace = type(Task).__prepare__("FencePatrolTask", (Task,))
    namespace["__module__"] = __name__
    namespace["__qualname__"] = "FencePatrolTask"
    namespace["__doc__"] = "The scenario suites' tasks, one member per scenario."
    for name in task_names():
        namespace[name.upper()] = None
    namespace["associated_class"] = staticmethod(lambda: FencePatrolTaskClass)
    namespace["get_task"] = _get_task
    return type(Task)("FencePatrolTask", (Task,), namespace)


#: The task enum BenchMARL expects (``FencePatrolTask.C_OVERLAP1.get_task()``).
FencePatrolTask = _task_enum()
