"""The fence-patrol PettingZoo environment class, :class:`FencePatrolEnv`.

The constructors PettingZoo users call (``parallel_env``, ``raw_env``, ``env``) are in
:mod:`fence_env.fence_patrol_v0`, the environment's versioned module. The documentation is the
docstring of :class:`FencePatrolEnv`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from numpy.typing import ArrayLike, NDArray
from pettingzoo import ParallelEnv

from analytic.errors import CallOrderError, ParameterError
from analytic.model import (
    DEFAULT_FENCE,
    DEFAULT_STRAIGHT,
    FenceModel,
    FloatArray,
    check_int,
    state_parts,
    successor_indices,
)
from fence_env.engine import (
    DEFAULT_ATTACK_RATE,
    EngineStep,
    FenceEngine,
    IntruderRecord,
    check_team_size,
)
from fence_env.intruders import Intruder
from fence_env.render import RENDER_FPS, RENDER_MODES, check_render_mode, render_frame

AgentID = str

#: the keys of every agent's info, at reset and at every step (fixed-shape numeric values)
INFO_KEYS: tuple[str, ...] = ("detected", "penetrated", "TimeLimit.truncated", "action_mask")


def start_option(options: dict[str, Any] | None) -> Any:
    """The ``"start"`` entry of ``reset(options=...)`` (None without one); other keys ignored."""
    if options is None:
        return None
    if not isinstance(options, dict):
        raise ParameterError("options", f"options must be a dict or None, got {options!r}")
    return options.get("start")


def check_seed(seed: object) -> int | None:
    """``seed`` as a non-negative int or None, else a :class:`ParameterError` (Gymnasium's
    seeding would raise its own error type)."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ParameterError("seed", f"seed must be a non-negative integer or None, "
                                     f"got {seed!r}")
    return int(seed)


#: what each robot observes: ``"own"`` its own state, ``"team"`` its own and every robot's
OBSERVE_MODES: tuple[str, ...] = ("own", "team")

#: ``p_detect`` of the envs when neither it nor a sensing profile is given
DEFAULT_P_DETECT = DEFAULT_FENCE.p_detect
#: the default episode length (``max_cycles``) of every env (and the registered ids')
MAX_CYCLES = 500


def env_model(num_segments: int, num_robots: int, tau: int, penetration_time: int,
              p_detect: float | None, topology: str, territories: Any = None, overlap: int = 0,
              sensing: Any = None, coupling: str = "coordinated") -> FenceModel:
    """The :class:`FenceModel` of the envs' arguments.

    ``p_detect=None``: 0.9 without a sensing profile, the profile's offset-0 entry with one.
    """
    # the robots' part of the engine's estimate, from the number: the model's territories
    # alone took 8 s for 2**20 robots before the engine refused them
    check_team_size(num_robots)
    if p_detect is None and sensing is None:
        p_detect = DEFAULT_P_DETECT
    extra: dict[str, Any] = {}
    if p_detect is not None:
        extra["p_detect"] = p_detect
    return FenceModel(num_segments, num_robots, tau, penetration_time, topology=topology,  # type: ignore[arg-type]
                      territories=territories, overlap=overlap, sensing=sensing,
                      coupling=coupling, **extra)  # type: ignore[arg-type]


def robot_action_masks(model: FenceModel) -> NDArray[np.int8]:
    """:func:`action_mask_table` of every robot on its own territory, padded to the longest.

    Returns
    -------
    ndarray, int8, shape (k, 2 * max(d_r) * max(tau, 1), 2)
        ``[r, s, a]``; rows of states robot r cannot be in (pos >= d_r) are ``[1, 1]``.
    """
    lengths = model.territory_lengths
    width = max(model.tau, 1)
    out = np.ones((model.num_robots, 2 * max(lengths) * width, 2), dtype=np.int8)
    for r, d_r in enumerate(lengths):
        # the robot's moves as a fence of its own (every movement field carried)
        section = dataclasses.replace(model, num_segments=d_r, num_robots=1,
                                      territories=None, overlap=0,  # type: ignore[arg-type]
                                      sensing=None, p_detect=1.0, coupling="coordinated")
        out[r, :2 * d_r * width] = action_mask_table(section)
    return out


def action_mask_table(model: FenceModel) -> NDArray[np.int8]:
    """The action mask of every flat robot state: which actions are worth choosing.

    Both actions are allowed in a free state where they lead to different states. Where they
    lead to the same state (mid-turn, a forced turn at an outward end) only one is marked:
    action 1 (turn) if that state is a turn (the heading flips), else action 0 (straight).

    Returns
    -------
    ndarray, int8, shape (2 * d * max(tau, 1), 2)
        ``[s, a]`` is 1 where action a is allowed in flat state s.
    """
    d, tau = model.section_length, model.tau
    straight_next, turn_next = successor_indices(d, tau, model.topology)
    phases = max(tau, 1)  # tau = 0 keeps a turn axis of length 1 (docs/model.md)
    _, heading, _ = state_parts(np.arange(straight_next.size), phases)
    _, heading_next, _ = state_parts(straight_next, phases)
    same = straight_next == turn_next
    flips = heading_next != heading
    mask = np.ones((straight_next.size, 2), dtype=np.int8)
    mask[same & flips, 0] = 0
    mask[same & ~flips, 1] = 0
    return mask


class ActionMasks:
    """Every robot's action mask in its flat state (:func:`action_mask_table` of its section,
    or with territories :func:`robot_action_masks` of its own territory).

    Parameters
    ----------
    model : FenceModel
    per_robot : bool
        One table per robot (the engine's team code paths: territories of their own), else
        the one table of the paper's equal sections.
    """

    def __init__(self, model: FenceModel, per_robot: bool) -> None:
        self.per_robot = bool(per_robot)
        #: ``[s, a]`` (one table) or ``[r, s, a]`` (one per robot), int8
        self.table = robot_action_masks(model) if self.per_robot else action_mask_table(model)
        self._robots = np.arange(model.num_robots)

    def __call__(self, state: NDArray[np.int64]) -> NDArray[np.int8]:
        """The masks of flat robot states ``state`` (..., k): int8 (..., k, 2)."""
        if self.per_robot:
            return self.table[self._robots, state]
        return self.table.take(state, axis=0)


def action_value(name: str, action: object) -> bool:
    """One robot's action (0 or 1, a Python/numpy integer or a one-element array) as a bool.

    Raises
    ------
    ParameterError
        Naming ``name`` and saying what was expected.
    """
    arr = np.asarray(action) if not isinstance(action, int | np.integer) else None
    if arr is None:
        value = int(action)  # type: ignore[call-overload]
    elif arr.size == 1 and arr.dtype.kind in "iub":
        value = int(arr.reshape(-1)[0])
    else:
        shape = getattr(arr, "shape", None)
        raise ParameterError(name, f"{name} must be 0 (straight) or 1 (turn): an integer or a "
                                   f"one-element integer array, got {action!r} (shape {shape})")
    if value not in (0, 1):
        raise ParameterError(name, f"{name} must be 0 (straight) or 1 (turn), got {action!r}")
    return value == 1



def check_action_keys(actions: object, agents: list[AgentID]) -> None:
    """Raise ``ParameterError`` unless ``actions`` is a dict with exactly the keys ``agents``."""
    if not isinstance(actions, dict):
        raise ParameterError("actions", f"actions must be a dict with an action for every "
                                        f"agent in {agents}, got {actions!r}")
    unknown = [agent for agent in actions if agent not in agents]
    missing = [agent for agent in agents if agent not in actions]
    if unknown or missing:
        raise ParameterError("actions", f"actions must have exactly the keys {agents}; "
                                        f"unknown: {unknown}, missing: {missing}")

class FencePatrolEnv(ParallelEnv[AgentID, NDArray[np.float32], int]):
    """k robots patrol an open fence of N segments against intruders.

    ## Description

    The model of Agmon, Kraus & Kaminka, "Multi-Robot Fence Patrol in Adversarial Domains", as
    fixed by the project's model page, docs/model.md. The fence has ``num_segments`` N segments
    cut into ``num_robots`` k sections of d = N / k; robot ``robot_r`` patrols section r (global
    segments
    r*d .. r*d + d - 1) only. Its state is (pos, heading, c): position in its section, heading +1
    or -1, and c, the steps of an ongoing turn still to spend in place. Each step a free robot
    goes straight or turns around; a turn costs ``tau`` steps in place, and a robot facing out at
    an end of its section turns whatever it chose. With ``tau = 0`` turns are free: a robot that
    turns moves one segment the other way in the same step (docs/model.md).

    Each step, with probability ``attack_rate``, an intruder arrives (several may be under way
    at once). Its model (``intruder``) picks a segment no robot occupies, and it stays there for
    ``penetration_time`` t steps (its times 0..t-1, the arrival step included) unless detected:
    at each of those steps at which a robot is in its segment the robot detects it with
    probability ``p_detect``. Robots do not observe intruders. Event order: see
    :mod:`fence_env.engine`.

    ## Action Space

    ``Discrete(2)`` per robot:

    | value | action |
    |---|---|
    | 0 | go straight |
    | 1 | turn around (ignored mid-turn; forced when facing out at an end of the section) |

    ## Observation Space

    ``Box(0, 1, (d + 2 + max(tau, 1),), float32)`` per robot, the robot's own state one-hot encoded
    (:func:`fence_env.engine.encode_observation`):

    | index | meaning |
    |---|---|
    | 0 .. d-1 | position in the robot's section |
    | d, d+1 | heading +1, heading -1 |
    | d+2 .. d+1+max(tau, 1) | turn phase c = 0 (free), 1, .., tau-1 (one entry if tau = 0) |

    With territories, d is the longest territory's length D = max(d_r) (so every robot's space
    is the same; a robot's position is within its own territory). With ``observe="team"`` each
    robot observes ``Box(0, 1, ((k + 1) * (D + 2 + max(tau, 1)),), float32)``: its own block,
    then robot 0's, robot 1's, ... (the blocks of :meth:`state`).

    ## Rewards

    | event | ``reward_mode="team"`` | ``reward_mode="section"`` |
    |---|---|---|
    | an intruder is detected | +1 to every robot | +1 to the robot of its section |
    | an intruder completes its penetration | -1 to every robot | -1 to the robot of its section |
    | otherwise | 0 | 0 |

    ## Starting State

    Every robot at position 0 of its section, heading +1, free, unless
    ``reset(options={"start": s})`` gives one state (pos, h, c) for all robots or a (k, 3)
    array, one per robot (h: 0 means +1, 1 means -1). Intruders may arrive at time 0.

    ## Episode End

    No termination (the patrol goes on); truncation of every robot after ``max_cycles`` steps.

    ## Infos

    Every agent's info has the same keys with values of a fixed shape, at reset and at every
    step, so that libraries that batch infos (TorchRL, Tianshou, SuperSuit) can stack them:

    | key | value |
    |---|---|
    | ``"detected"`` | int: intruders of the robot's section detected at this step |
    | ``"penetrated"`` | int: intruders of its section that completed their penetration now |
    | ``"TimeLimit.truncated"`` | bool: the episode was cut off at ``max_cycles`` at this step |
    | ``"action_mask"`` | int8 array (2,): 1 where the action is worth choosing now |

    The action mask is ``[1, 1]`` in a free state where the two actions lead to different
    states. Where they lead to the same state only one is marked: ``[1, 0]`` mid-turn (turning
    is ignored), ``[0, 1]`` at a forced turn (facing out at an end). Any action stays legal;
    the mask only says that the other one would change nothing.

    The per-intruder records (arrival time, segment, every robot's state at arrival, detection
    time, ...) are not in the infos, as their number changes from step to step. Pass
    ``record_intruders=True`` and read :attr:`finished_intruders` after a reset or step: the
    :class:`fence_env.engine.IntruderRecord` of every intruder of the fence that finished then.

    ## Arguments

    ```python
    from fence_env import fence_patrol_v0
    env = fence_patrol_v0.parallel_env(num_segments=24, num_robots=3, tau=1,
                                       penetration_time=12, p_detect=0.9,
                                       intruder="full_knowledge", attack_rate=0.1,
                                       max_cycles=500, defender_policy=0.5, reward_mode="team")
    ```

    - ``num_segments`` N, ``num_robots`` k (N divisible by k), ``tau`` (>= 0),
      ``penetration_time`` t (>= 1), ``p_detect`` (in (0, 1]), ``topology`` ("line", or "ring"
      for the closed perimeter);
    - ``intruder``: a name of :data:`fence_env.intruders.INTRUDER_REGISTRY`: ``"random"``
      (uniform over unoccupied segments), ``"full_knowledge"`` (sees the robots, picks a
      segment of minimal exact ppd), ``"full_knowledge_timed"`` (also waits for the patrol's
      weakest states), ``"partial_knowledge"`` (minimal long-run average ppd), ``"blind"``
      (never sees the robots: least long-run average ppd over every segment); or an object
      implementing :class:`fence_env.intruder_base.Intruder`;
    - ``attack_rate``: arrival probability per step, in [0, 1];
    - ``max_cycles``: steps per episode (>= 1);
    - ``render_mode``: None, ``"human"`` (prints the text frame), ``"ansi"`` (returns it) or
      ``"rgb_array"`` (returns an image, uint8 (64, 24 N, 3));
    - ``defender_policy``: the robots' straight-probability table (d, 2) (or a constant) that
      the knowledge-based intruders assume; change it between episodes with
      :meth:`set_defender_policy`;
    - ``reward_mode``: ``"team"`` or ``"section"``;
    - ``record_intruders``: keep the per-intruder records (:attr:`finished_intruders`);
    - keyword only, the model's extension (docs/model.md, segments watched by several robots):
      ``territories`` (one ``(first, last)`` pair of global segments per robot; unequal,
      overlapping, with gaps), ``overlap`` (the equal sections grown at their inner ends),
      ``sensing`` (``{offset: probability}`` along the robot's heading; ``p_detect`` defaults
      to its offset 0, else to 0.9), ``coupling`` (``"coordinated"``: one shared draw per
      step in :meth:`fence_env.engine.FenceEngine.policy_turns`, or ``"independent"``) and
      ``observe`` (``"own"`` or ``"team"``). Robots never block each other; every (robot,
      step) is an independent sensing trial; an intruder counts in the infos and the
      ``"section"`` rewards of every robot whose territory holds its segment. Every built-in
      intruder handles these models (the full-knowledge ones by :func:`analytic.team_ppd`, the
      timed one with infinite patience only: :mod:`fence_env.intruders`).

    Seeding: only through ``reset(seed=...)``. Keys of ``options`` other than ``"start"`` are
    ignored. ``step`` takes a dict with an action for every live agent and no other key.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012 (PettingZoo convention: a class attribute)
        "name": "fence_patrol_v0",
        "render_modes": list(RENDER_MODES),
        "is_parallelizable": True,
        "render_fps": RENDER_FPS,
    }

    def __init__(self, num_segments: int = DEFAULT_FENCE.num_segments,
                 num_robots: int = DEFAULT_FENCE.num_robots, tau: int = DEFAULT_FENCE.tau,
                 penetration_time: int = DEFAULT_FENCE.penetration_time,
                 p_detect: float | None = None, intruder: str | Intruder = "random",
                 attack_rate: float = DEFAULT_ATTACK_RATE,
                 max_cycles: int = MAX_CYCLES, render_mode: str | None = None,
                 defender_policy: ArrayLike = DEFAULT_STRAIGHT, reward_mode: str = "team",
                 topology: str = "line", record_intruders: bool = False, *,
                 territories: Any = None, overlap: int = 0, sensing: Any = None,
                 coupling: str = "coordinated", observe: str = "own") -> None:
        model = env_model(num_segments, num_robots, tau, penetration_time, p_detect, topology,
                          territories, overlap, sensing, coupling)
        if observe not in OBSERVE_MODES:
            raise ParameterError("observe", f"observe must be one of {OBSERVE_MODES}, "
                                            f"got {observe!r}")
        self.observe = observe
        self.max_cycles = check_int("max_cycles", max_cycles)
        self.render_mode = check_render_mode(render_mode)
        if not isinstance(record_intruders, bool | np.bool_):
            raise ParameterError("record_intruders", f"record_intruders must be a bool, "
                                                     f"got {record_intruders!r}")
        self.record_intruders = bool(record_intruders)
        self.model = model
        self.engine = FenceEngine(model, num_envs=1, intruder=intruder, attack_rate=attack_rate,
                                  defender_policy=defender_policy, reward_mode=reward_mode,
                                  record=self.record_intruders)
        k, d = model.num_robots, self.engine.d
        self.possible_agents: list[AgentID] = [f"robot_{r}" for r in range(k)]
        self.agents: list[AgentID] = []
        size = self.engine.observation_size
        obs_size = size * (k + 1) if observe == "team" else size
        self.observation_spaces = {
            agent: spaces.Box(0.0, 1.0, (obs_size,), dtype=np.float32)
            for agent in self.possible_agents}
        self.action_spaces = {agent: spaces.Discrete(2) for agent in self.possible_agents}
        self.state_space = spaces.Box(0.0, 1.0, (k * size,), dtype=np.float32)
        self.num_cycles = 0
        self._rng: np.random.Generator | None = None
        self.team = self.engine.team
        #: every robot's action mask in its state (the infos' ``action_mask``)
        self.action_masks = ActionMasks(model, self.team)
        self._finished: list[IntruderRecord] = []
        self.d = d

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: AgentID) -> spaces.Space[Any]:
        return self.observation_spaces[agent]

    def action_space(self, agent: AgentID) -> spaces.Space[Any]:
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ policy
    @property
    def defender_policy(self) -> FloatArray:
        """The (d, 2) straight-probability table the intruders assume (a copy); with one table
        per robot see :attr:`defender_policies`."""
        return self.engine.defender_policy.copy()

    @property
    def defender_policies(self) -> tuple[FloatArray, ...]:
        """One (d_r, 2) straight-probability table per robot (copies)."""
        return tuple(table.copy() for table in self.engine.defender_policies)

    def set_defender_policy(self, table: ArrayLike) -> None:
        """Tell the knowledge-based intruders the robots' policy (takes effect at the next
        arrival; usually called between episodes).

        Parameters
        ----------
        table : float, array_like of shape (d, 2), or one (d_r, 2) table per robot
            Straight-probability of every free state (pos, heading index); with territories
            of unequal length one table (or constant) per robot.
        """
        self.engine.set_defender_policy(table)

    @property
    def finished_intruders(self) -> list[IntruderRecord]:
        """Records of the intruders that finished at the last reset or step (whole fence).

        Only with ``record_intruders=True``; sorted by arrival time.
        """
        if not self.record_intruders:
            raise RuntimeError("finished_intruders needs the env to be made with "
                               "record_intruders=True")
        return list(self._finished)

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[AgentID, NDArray[np.float32]], dict[AgentID, dict[str, Any]]]:
        seed = check_seed(seed)
        start = start_option(options)
        if seed is not None or self._rng is None:
            self._rng, _ = seeding.np_random(seed)
        events = self.engine.reset(self._rng, start=start)
        self.agents = self.possible_agents[:]
        self.num_cycles = 0
        if self.render_mode == "human":
            self.render()
        return self._observations(), self._infos(events, truncated=False)

    def step(self, actions: dict[AgentID, Any]) -> tuple[
            dict[AgentID, NDArray[np.float32]], dict[AgentID, float], dict[AgentID, bool],
            dict[AgentID, bool], dict[AgentID, dict[str, Any]]]:
        if not self.agents:
            raise CallOrderError("actions", "step() called before reset() or on a finished "
                                            "episode; call reset() first")
        turn = self._turns(actions)
        assert self._rng is not None  # set by reset
        events = self.engine.step_one(turn, self._rng)
        self.num_cycles += 1
        truncated = self.num_cycles >= self.max_cycles
        agents = self.agents
        state = self.engine.state[0]
        observations = self._observations(state)
        if events.finished:  # rewards may be non-zero
            rewards = dict(zip(agents, events.rewards[0].tolist(), strict=True))
        else:
            rewards = dict.fromkeys(agents, 0.0)
        terminations = dict.fromkeys(agents, False)
        truncations = dict.fromkeys(agents, truncated)
        infos = self._infos(events, truncated, state)
        if truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _turns(self, actions: dict[AgentID, Any]) -> list[bool]:
        """The k turn decisions of an action dict, validated."""
        agents = self.agents
        # Fast path: a dict of exactly the live agents holding Python ints 0 / 1.
        if type(actions) is dict and len(actions) == len(agents):
            try:
                values = [actions[agent] for agent in agents]
            except KeyError:
                values = None
            if values is not None:
                turns = []
                for v in values:
                    if type(v) is not int or not (v == 0 or v == 1):
                        break
                    turns.append(v == 1)
                else:
                    return turns
                return [action_value(f"actions[{agent!r}]", v)
                        for agent, v in zip(agents, values, strict=True)]
        check_action_keys(actions, agents)
        return [action_value(f"actions[{agent!r}]", actions[agent]) for agent in agents]

    def _observations(self, state: NDArray[np.int64] | None = None
                      ) -> dict[AgentID, NDArray[np.float32]]:
        """Every robot's observation; ``state``: the fence's flat robot states, if at hand."""
        obs = self.engine.observations_of(self.engine.state[0] if state is None else state)
        if self.observe == "team":  # own block, then every robot's block
            team = obs.reshape(-1)
            return {agent: np.concatenate([obs[r], team])
                    for r, agent in enumerate(self.possible_agents)}
        return dict(zip(self.possible_agents, obs, strict=True))

    def _infos(self, events: EngineStep, truncated: bool,
               state: NDArray[np.int64] | None = None) -> dict[AgentID, dict[str, Any]]:
        engine = self.engine
        k = self.model.num_robots
        if events.finished:
            # counted by every robot whose territory holds the intruder's segment (on the
            # paper's layout: the robot of its section)
            by_robot = engine.robot_outcomes(0)
            detected, penetrated = by_robot[0].tolist(), by_robot[1].tolist()
        else:
            detected = penetrated = [0] * k
        if self.record_intruders:
            self._finished = list(events.records[0]) if events.records is not None else []
        masks = self.action_masks(engine.state[0] if state is None else state)
        return {agent: {"detected": det, "penetrated": pen, "TimeLimit.truncated": truncated,
                        "action_mask": mask}
                for agent, det, pen, mask in zip(self.possible_agents, detected, penetrated,
                                                 masks, strict=True)}

    def render(self) -> str | NDArray[np.uint8] | None:
        return render_frame(self.engine, self.render_mode)

    def close(self) -> None:
        """Nothing to release (no window)."""

    def state(self) -> NDArray[np.float32]:
        """Global state: every robot's observation, concatenated (float32, k * obs. length)."""
        return self.engine.observations()[0].reshape(-1)

    def __str__(self) -> str:
        return str(self.metadata["name"])
