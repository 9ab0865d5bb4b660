"""Single-agent Gymnasium env: the coordinated team of the paper, one decision for all robots.

Registered as ``"FencePatrol-v0"`` (``gymnasium.make("FencePatrol-v0")``, and
``gymnasium.make_vec("FencePatrol-v0", num_envs=B)`` for :class:`FencePatrolVectorEnv`) when
:mod:`fence_env` is imported. The documentation is the docstring of :class:`FencePatrolGymEnv`.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import ArrayLike, NDArray

from analytic.errors import CallOrderError, ParameterError
from analytic.model import DEFAULT_FENCE, DEFAULT_STRAIGHT, FloatArray, check_int
from fence_env.engine import DEFAULT_ATTACK_RATE, EngineStep, FenceEngine, IntruderRecord
from fence_env.intruders import Intruder
from fence_env.patrol import (
    MAX_CYCLES,
    ActionMasks,
    action_value,
    check_seed,
    env_model,
    start_option,
)
from fence_env.render import RENDER_FPS, RENDER_MODES, check_render_mode, render_frame

GYM_ENV_ID = "FencePatrol-v0"


class FencePatrolGymEnv(gymnasium.Env[NDArray[np.float32], np.int64]):
    """The coordinated team: k robots on a fence of N segments move on one shared decision.

    ## Description

    The fence, robots and intruders of :class:`fence_env.patrol.FencePatrolEnv` (docs/model.md),
    with a single agent: each step one action is applied to every robot, as in the paper's
    coordinated
    patrol (the robots start in the same state of their sections, so they move in unison).

    ## Action Space

    ``Discrete(2)``: 0 every robot goes straight, 1 every free robot turns around (ignored
    mid-turn; a robot facing out at an end of its section turns anyway).

    ## Observation Space

    ``Box(0, 1, (k * (d + 2 + max(tau, 1)),), float32)``: robot 0's encoded state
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

    The same keys at reset and at every step, fixed-shape numeric values:
    ``"detected"``, ``"penetrated"`` (int: intruders detected / that completed their penetration
    at this step, anywhere on the fence), ``"TimeLimit.truncated"`` (bool: cut off at
    ``max_cycles`` at this step) and ``"action_mask"`` (int8 (2,): ``[1, 1]`` where the two
    actions lead to different states of the team, else only the one action that describes the
    move: ``[1, 0]`` when every robot is mid-turn, ``[0, 1]`` when every robot is at a forced
    turn). The per-intruder records are behind ``record_intruders=True``: read
    :attr:`finished_intruders` after a reset or step.

    ## Vector environment

    ``gymnasium.make_vec("FencePatrol-v0", num_envs=B)`` builds :class:`FencePatrolVectorEnv`,
    B fences stepped together by one :class:`fence_env.engine.FenceEngine` (next-step
    autoreset, infos as arrays of shape (B, ...) with the ``_key`` masks of Gymnasium).

    ## Arguments

    ```python
    import gymnasium
    import fence_env  # registers the id
    env = gymnasium.make("FencePatrol-v0", num_segments=24, num_robots=3, penetration_time=12,
                         p_detect=0.9, intruder="random", max_cycles=500)
    ```

    ``num_segments``, ``num_robots``, ``tau``, ``penetration_time``, ``p_detect``, ``intruder``,
    ``attack_rate``, ``max_cycles``, ``render_mode``, ``defender_policy``, ``topology`` and
    ``record_intruders``, and the keyword-only ``territories``, ``overlap``, ``sensing`` and
    ``coupling``, as in :class:`fence_env.patrol.FencePatrolEnv` (with territories each
    robot's block has the longest territory's length). The registered id
    also sets ``max_episode_steps`` = 500 (Gymnasium's ``TimeLimit``), the default
    ``max_cycles``: through ``gymnasium.make`` an episode ends at the smaller of the two, so
    for longer episodes pass both (``max_cycles=n, max_episode_steps=n``); the info's
    ``"TimeLimit.truncated"`` reports the env's own ``max_cycles``. ``step`` before the first
    ``reset`` is an error.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012 (Gymnasium convention: a class attribute)
        "render_modes": list(RENDER_MODES),
        "render_fps": RENDER_FPS,
    }

    def __init__(self, num_segments: int = DEFAULT_FENCE.num_segments,
                 num_robots: int = DEFAULT_FENCE.num_robots, tau: int = DEFAULT_FENCE.tau,
                 penetration_time: int = DEFAULT_FENCE.penetration_time,
                 p_detect: float | None = None, intruder: str | Intruder = "random",
                 attack_rate: float = DEFAULT_ATTACK_RATE,
                 max_cycles: int = MAX_CYCLES, render_mode: str | None = None,
                 defender_policy: ArrayLike = DEFAULT_STRAIGHT, topology: str = "line",
                 record_intruders: bool = False, *, territories: Any = None, overlap: int = 0,
                 sensing: Any = None, coupling: str = "coordinated") -> None:
        model = env_model(num_segments, num_robots, tau, penetration_time, p_detect, topology,
                          territories, overlap, sensing, coupling)
        self.max_cycles = check_int("max_cycles", max_cycles)
        self.render_mode = check_render_mode(render_mode)
        self.record_intruders = check_bool("record_intruders", record_intruders)
        self.model = model
        self.engine = FenceEngine(model, num_envs=1, intruder=intruder, attack_rate=attack_rate,
                                  defender_policy=defender_policy, reward_mode="team",
                                  record=self.record_intruders)
        size = model.num_robots * self.engine.observation_size
        self.observation_space = spaces.Box(0.0, 1.0, (size,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self.num_cycles = 0
        self._started = False
        self._ended = False  # truncated: the next step needs a reset first
        self._team = self.engine.team
        self._masks = ActionMasks(model, self._team)
        self._finished: list[IntruderRecord] = []

    @property
    def defender_policy(self) -> FloatArray:
        """The (d, 2) straight-probability table the intruders assume (a copy)."""
        return self.engine.defender_policy.copy()

    def set_defender_policy(self, table: ArrayLike) -> None:
        """Tell the knowledge-based intruders the team's policy, a (d, 2) table or a constant."""
        self.engine.set_defender_policy(table)

    @property
    def finished_intruders(self) -> list[IntruderRecord]:
        """Records of the intruders that finished at the last reset or step.

        Only with ``record_intruders=True``; sorted by arrival time.
        """
        if not self.record_intruders:
            raise RuntimeError("finished_intruders needs the env to be made with "
                               "record_intruders=True")
        return list(self._finished)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        start = start_option(options)
        super().reset(seed=check_seed(seed))
        events = self.engine.reset(self.np_random, start=start)
        self.num_cycles = 0
        self._started = True
        self._ended = False
        if self.render_mode == "human":
            self.render()
        return self._observation(), self._info(events, truncated=False)

    def step(self, action: Any) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool,
                                         dict[str, Any]]:
        if not self._started:
            raise CallOrderError("action", "step() called before reset(); call reset() first")
        if self._ended:  # as docs/reliability.md promises (it stepped on before)
            raise CallOrderError("action", f"step() called after the episode was truncated at "
                                           f"max_cycles={self.max_cycles}; call reset() first")
        turn = np.full((1, self.model.num_robots), action_value("action", action))
        events = self.engine.step(turn, self.np_random)
        self.num_cycles += 1
        reward = float(events.detected[0] - events.penetrated[0])
        truncated = self.num_cycles >= self.max_cycles
        self._ended = truncated
        if self.render_mode == "human":
            self.render()
        return self._observation(), reward, False, truncated, self._info(events, truncated)

    def _observation(self) -> NDArray[np.float32]:
        return self.engine.observations()[0].reshape(-1)

    def _info(self, events: EngineStep, truncated: bool) -> dict[str, Any]:
        if self.record_intruders:
            self._finished = list(events.records[0]) if events.records is not None else []
        return {"detected": int(events.detected[0]), "penetrated": int(events.penetrated[0]),
                "TimeLimit.truncated": truncated,
                "action_mask": team_action_masks(self._robot_masks())[0]}

    def _robot_masks(self) -> NDArray[np.int8]:
        """Every robot's action mask, int8 (B, k, 2)."""
        return self._masks(self.engine.state)

    def render(self) -> str | NDArray[np.uint8] | None:
        return render_frame(self.engine, self.render_mode)


class FencePatrolVectorEnv(VectorEnv[NDArray[np.float32], NDArray[np.int64], NDArray[Any]]):
    """B coordinated teams stepped together: the vector form of :class:`FencePatrolGymEnv`.

    One :class:`fence_env.engine.FenceEngine` with ``num_envs`` fences; sub-environment b is
    fence b. Every fence behaves as a :class:`FencePatrolGymEnv` with the same arguments
    (with ``num_envs=1`` and the same seed it gives the very same trajectory as
    ``gymnasium.vector.SyncVectorEnv`` over one such env). Autoreset: next step (the step after
    a fence's truncation resets it, ignoring its action, with reward 0). Infos: each key of
    the single env as an array of shape (B, ...), with Gymnasium's ``"_key"`` mask (all True).
    The parameters other than the two below are those of :class:`FencePatrolGymEnv`
    (``render_mode`` must be None, ``record_intruders`` False).

    Parameters
    ----------
    num_envs : int
        B, the number of fences.
    max_episode_steps : int, optional
        Set by ``gymnasium.make_vec`` from the registration; the episode length when
        ``max_cycles`` is not given.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012 (Gymnasium convention: a class attribute)
        "render_modes": [],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None,
                 num_segments: int = DEFAULT_FENCE.num_segments,
                 num_robots: int = DEFAULT_FENCE.num_robots, tau: int = DEFAULT_FENCE.tau,
                 penetration_time: int = DEFAULT_FENCE.penetration_time,
                 p_detect: float | None = None, intruder: str | Intruder = "random",
                 attack_rate: float = DEFAULT_ATTACK_RATE,
                 max_cycles: int | None = None, render_mode: str | None = None,
                 defender_policy: ArrayLike = DEFAULT_STRAIGHT, topology: str = "line", *,
                 territories: Any = None, overlap: int = 0, sensing: Any = None,
                 coupling: str = "coordinated") -> None:
        if render_mode is not None:
            raise ParameterError("render_mode", f"render_mode must be None for the vector env, "
                                                f"got {render_mode!r}")
        model = env_model(num_segments, num_robots, tau, penetration_time, p_detect, topology,
                          territories, overlap, sensing, coupling)
        self.num_envs = check_int("num_envs", num_envs)
        if max_cycles is None:
            max_cycles = MAX_CYCLES if max_episode_steps is None else max_episode_steps
        self.max_cycles = check_int("max_cycles", max_cycles)
        self.render_mode = None
        self.model = model
        self.engine = FenceEngine(model, num_envs=self.num_envs, intruder=intruder,
                                  attack_rate=attack_rate, defender_policy=defender_policy,
                                  reward_mode="team", record=False)
        size = model.num_robots * self.engine.observation_size
        self.single_observation_space = spaces.Box(0.0, 1.0, (size,), dtype=np.float32)
        self.single_action_space = spaces.Discrete(2)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.num_cycles = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._started = False
        self._team = self.engine.team
        self._masks = ActionMasks(model, self._team)

    def set_defender_policy(self, table: ArrayLike) -> None:
        """Tell the knowledge-based intruders the teams' policy, a (d, 2) table or a constant."""
        self.engine.set_defender_policy(table)

    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None
              ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        if isinstance(seed, list):  # one engine, one generator
            raise ParameterError("seed", f"seed must be one integer or None (all fences share "
                                         f"one generator), got {seed!r}")
        seed = check_seed(seed)
        start = start_option(options)
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        events = self.engine.reset(self.np_random, start=start)
        self.num_cycles[:] = 0
        self._autoreset[:] = False
        self._started = True
        return self._observations(), self._infos(events, np.zeros(self.num_envs, dtype=bool))

    def step(self, actions: ArrayLike) -> tuple[NDArray[np.float32], NDArray[np.float64],
                                                NDArray[np.bool_], NDArray[np.bool_],
                                                dict[str, Any]]:
        if not self._started:
            raise CallOrderError("actions", "step() called before reset(); call reset() first")
        arr = np.asarray(actions)
        if arr.shape != (self.num_envs,) or arr.dtype.kind not in "iub" \
                or not np.isin(arr, (0, 1)).all():
            raise ParameterError("actions", f"actions must be an integer array of shape "
                                            f"({self.num_envs},) with values 0 (straight) or "
                                            f"1 (turn), got {actions!r}")
        if self._autoreset.any():
            # Every fence is truncated at the same step (one shared episode clock), so the
            # autoreset restarts all of them, ignoring the actions; reward 0.
            events = self.engine.reset(self.np_random)
            rewards = np.zeros(self.num_envs)
            self.num_cycles[:] = 0
        else:
            turn = np.broadcast_to((arr == 1)[:, None], self.engine.state.shape)
            events = self.engine.step(turn, self.np_random)
            rewards = (events.detected - events.penetrated).astype(np.float64)
            self.num_cycles += 1
        truncated = self.num_cycles >= self.max_cycles
        self._autoreset = truncated.copy()
        return (self._observations(), rewards, np.zeros(self.num_envs, dtype=bool), truncated,
                self._infos(events, truncated))

    def _observations(self) -> NDArray[np.float32]:
        return self.engine.observations().reshape(self.num_envs, -1)

    def _robot_masks(self) -> NDArray[np.int8]:
        """Every robot's action mask, int8 (B, k, 2)."""
        return self._masks(self.engine.state)

    def _infos(self, events: EngineStep, truncated: NDArray[np.bool_]) -> dict[str, Any]:
        ones = np.ones(self.num_envs, dtype=bool)
        values = {"detected": events.detected.astype(np.int64),
                  "penetrated": events.penetrated.astype(np.int64),
                  "TimeLimit.truncated": truncated.copy(),
                  "action_mask": team_action_masks(self._robot_masks())}
        infos: dict[str, Any] = {}
        for key, value in values.items():
            infos[key] = value
            infos[f"_{key}"] = ones.copy()
        return infos


def check_bool(name: str, value: object) -> bool:
    """``value`` as a bool, or a :class:`ParameterError` naming ``name``."""
    if not isinstance(value, bool | np.bool_):
        raise ParameterError(name, f"{name} must be a bool, got {value!r}")
    return bool(value)


def team_action_masks(robot_masks: NDArray[np.int8]) -> NDArray[np.int8]:
    """The action mask of each coordinated team from its robots' masks.

    Parameters
    ----------
    robot_masks : ndarray, int8, shape (B, k, 2)

    Returns
    -------
    ndarray, int8, shape (B, 2)
        ``[1, 1]`` if some robot has a choice (the two actions then differ for the team);
        ``[0, 1]`` if every robot is at a forced turn; else ``[1, 0]``.
    """
    masks = np.asarray(robot_masks, dtype=bool)
    choice = np.any(np.all(masks, axis=2), axis=1)
    forced = np.all(masks[..., 1], axis=1) & ~choice
    out = np.zeros((robot_masks.shape[0], 2), dtype=np.int8)
    out[choice] = 1
    out[forced, 1] = 1
    out[~choice & ~forced, 0] = 1
    return out


def register_gym_env() -> None:
    """Register :data:`GYM_ENV_ID` with Gymnasium (once): the single env with a 500-step
    ``TimeLimit`` and the vector entry point :class:`FencePatrolVectorEnv`."""
    if GYM_ENV_ID not in gymnasium.registry:
        gymnasium.register(id=GYM_ENV_ID, entry_point="fence_env.gym_env:FencePatrolGymEnv",
                           vector_entry_point="fence_env.gym_env:FencePatrolVectorEnv",
                           max_episode_steps=MAX_CYCLES)
