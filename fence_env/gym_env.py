"""Single-agent Gymnasium env: the coordinated team of the paper, one decision for all robots.

Registered as ``"FencePatrol-v0"`` (``gymnasium.make("FencePatrol-v0")``) when :mod:`fence_env`
is imported. The documentation is the docstring of :class:`FencePatrolGymEnv`.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from analytic.model import FenceModel, FloatArray, check_int
from fence_env.engine import EngineStep, FenceEngine, IntruderRecord
from fence_env.env import start_option
from fence_env.intruders import Intruder
from fence_env.render import RENDER_MODES, check_render_mode, render_frame

GYM_ENV_ID = "FencePatrol-v0"


class FencePatrolGymEnv(gymnasium.Env[NDArray[np.float32], np.int64]):
    """The coordinated team: k robots on a fence of N segments move on one shared decision.

    ## Description

    The fence, robots and intruders of :class:`fence_env.env.FencePatrolEnv` (MODEL.md), with a
    single agent: each step one action is applied to every robot, as in the paper's coordinated
    patrol (the robots start in the same state of their sections, so they move in unison).

    ## Action Space

    ``Discrete(2)``: 0 every robot goes straight, 1 every free robot turns around (ignored
    mid-turn; a robot facing out at an end of its section turns anyway).

    ## Observation Space

    ``Box(0, 1, (k * (d + 2 + tau),), float32)``: robot 0's encoded state
    (:func:`fence_env.engine.encode_observation`: one-hot position, one-hot heading, one-hot turn
    phase), then robot 1's, and so on.

    ## Rewards

    +1 for every intruder detected, -1 for every intruder that completes its penetration, anywhere
    on the fence; 0 otherwise.

    ## Starting State

    Every robot at position 0 of its section, heading +1, free; ``reset(options={"start": s})``
    sets one state (pos, h, c) for all robots or a (k, 3) array.

    ## Episode End

    No termination; truncation after ``max_cycles`` steps.

    ## Infos

    ``"intruders"``: records of the intruders finished at this step (see
    :class:`fence_env.engine.IntruderRecord`); ``"detected"``, ``"penetrated"``: their counts.

    ## Arguments

    ```python
    import gymnasium
    import fence_env  # registers the id
    env = gymnasium.make("FencePatrol-v0", num_segments=24, num_robots=3, penetration_time=12,
                         p_detect=0.9, intruder="random", max_cycles=500)
    ```

    ``num_segments``, ``num_robots``, ``tau``, ``penetration_time``, ``p_detect``, ``intruder``,
    ``attack_rate``, ``max_cycles``, ``render_mode``, ``defender_policy`` and ``topology`` as in
    :class:`fence_env.env.FencePatrolEnv`.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012 (Gymnasium convention: a class attribute)
        "render_modes": list(RENDER_MODES),
        "render_fps": 4,
    }

    def __init__(self, num_segments: int = 24, num_robots: int = 3, tau: int = 1,
                 penetration_time: int = 12, p_detect: float = 0.9,
                 intruder: str | Intruder = "random", attack_rate: float = 0.1,
                 max_cycles: int = 500, render_mode: str | None = None,
                 defender_policy: ArrayLike = 0.5, topology: str = "line") -> None:
        model = FenceModel(num_segments, num_robots, tau, penetration_time, p_detect,
                           topology)  # type: ignore[arg-type]
        self.max_cycles = check_int("max_cycles", max_cycles)
        self.render_mode = check_render_mode(render_mode)
        self.model = model
        self.engine = FenceEngine(model, num_envs=1, intruder=intruder, attack_rate=attack_rate,
                                  defender_policy=defender_policy, reward_mode="team",
                                  record=True)
        size = model.num_robots * self.engine.observation_size
        self.observation_space = spaces.Box(0.0, 1.0, (size,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self.num_cycles = 0

    @property
    def defender_policy(self) -> FloatArray:
        """The (d, 2) straight-probability table the intruders assume (a copy)."""
        return self.engine.defender_policy.copy()

    def set_defender_policy(self, table: ArrayLike) -> None:
        """Tell the knowledge-based intruders the team's policy, a (d, 2) table or a constant."""
        self.engine.set_defender_policy(table)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        events = self.engine.reset(self.np_random, start=start_option(options))
        self.num_cycles = 0
        if self.render_mode == "human":
            self.render()
        return self._observation(), self._info(events)

    def step(self, action: Any) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool,
                                         dict[str, Any]]:
        try:
            valid = action == 0 or action == 1
        except (ValueError, TypeError):
            valid = False
        if not valid:
            raise ValueError(f"action must be 0 (straight) or 1 (turn), got {action!r}")
        turn = np.full((1, self.model.num_robots), bool(action))
        events = self.engine.step(turn, self.np_random)
        self.num_cycles += 1
        reward = float(events.detected[0] - events.penetrated[0])
        truncated = self.num_cycles >= self.max_cycles
        if self.render_mode == "human":
            self.render()
        return self._observation(), reward, False, truncated, self._info(events)

    def _observation(self) -> NDArray[np.float32]:
        return self.engine.observations()[0].reshape(-1)

    @staticmethod
    def _info(events: EngineStep) -> dict[str, Any]:
        records: list[IntruderRecord] = list(events.records[0]) if events.records else []
        return {"intruders": records, "detected": int(events.detected[0]),
                "penetrated": int(events.penetrated[0])}

    def render(self) -> str | NDArray[np.uint8] | None:
        return render_frame(self.engine, self.render_mode)


def register_gym_env() -> None:
    """Register :data:`GYM_ENV_ID` with Gymnasium (once)."""
    if GYM_ENV_ID not in gymnasium.registry:
        gymnasium.register(id=GYM_ENV_ID, entry_point="fence_env.gym_env:FencePatrolGymEnv")
