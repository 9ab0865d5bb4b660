"""The fence-patrol simulation engine, vectorised over B independent fences.

The PettingZoo env runs it with ``num_envs = 1``; a training VecEnv runs many fences at once.
Robots move by :func:`analytic.model.next_position_heading` (the one shared transition rule);
intruders arrive, are checked and finish as follows.

Event order (fixed). At :meth:`FenceEngine.reset` (time 0) and after every transition to time r:

1. with probability ``attack_rate`` an intruder arrives (at most one per step; several may be
   under way at once). Its model picks a segment given the robots' states at r (or declines, -1);
   its time 0 is r;
2. every active intruder whose window ``arrival .. arrival + t - 1`` includes r, the newcomer
   included (docs/model.md counts time 0), is checked: a robot in its segment detects it with
   probability ``p_d``, independently per step; an intruder still undetected at its last step
   ``arrival + t - 1`` completes its penetration.

Checking the newcomer in the same pass as the others is the same as checking the others first:
the choice of a segment does not depend on the checks. An intruder stays at most t steps and
at most one arrives per step, so it lives in slot ``arrival % t`` of an array of t slots.

Rewards of a step are the events at the time it leads to: +1 per detection and -1 per completed
penetration, to every robot (``reward_mode="team"``) or only to the robot owning the intruder's
section (``"section"``). Events at time 0 are returned by :meth:`FenceEngine.reset`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, TypedDict, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from analytic.errors import ParameterError
from analytic.model import (
    DEFAULT_STRAIGHT,
    FenceModel,
    FloatArray,
    IntArray,
    as_policy,
    check_probability,
    flat_state,
    next_position_heading,
    state_parts,
    turn_axis,
)
from analytic.ppd import ppd_table
from fence_env.intruders import Intruder, WatchingIntruder, intruder_traits, make_intruder

RewardMode = Literal["team", "section"]
REWARD_MODES: tuple[str, ...] = ("team", "section")


class IntruderRecord(TypedDict):
    """One finished intruder (plain Python values, so records compare with ``==``)."""

    arrival_time: int
    segment: int          # global segment
    robot: int            # the robot owning the segment's section
    states: tuple[tuple[int, int, int], ...]  # every robot's (pos, h, c) at arrival
    detected: bool
    detection_time: int | None  # time of detection, None if it penetrated
    end_time: int         # detection time, or arrival + t - 1 for a penetration


@dataclass(frozen=True)
class EngineStep:
    """The public record of one time step's events in every fence (what :meth:`FenceEngine.step`
    and :meth:`FenceEngine.reset` return).

    The envs build their rewards, infos and intruder records from it and from the engine's
    public state, never from its private tables: :attr:`FenceEngine.state` (and ``pos``,
    ``heading``, ``phase``, ``time``), :meth:`FenceEngine.observations_of` of a fence's robot
    states, :meth:`FenceEngine.robot_outcomes` (this step's intruders counted per robot whose
    territory holds them), :attr:`FenceEngine.covers` / :meth:`FenceEngine.owner` (whom a
    segment concerns) and :meth:`FenceEngine.detect` (an intruder agent's detection checks).
    The arrays may be shared and read-only (a quiet step of a one-fence engine returns the
    same zero arrays): copy before writing.

    Attributes
    ----------
    rewards : ndarray, float64, shape (B, k)
    detected : ndarray, int64, shape (B,)
        Intruders detected at this step.
    penetrated : ndarray, int64, shape (B,)
        Intruders that completed their penetration at this step.
    records : list of B lists of IntruderRecord, or None
        Intruders finished at this step, per fence (only with ``record=True``).
    credited : ndarray, int64, shape (B, k), or None
        Intruders finished at this step whose outcome is in each robot's reward (every one of
        the fence's with ``reward_mode="team"``, those of its section with ``"section"``).
    finished : bool
        Whether some intruder finished at this step (in some fence); False: every count and
        reward is 0, and the envs skip reading them.
    """

    rewards: FloatArray
    detected: IntArray
    penetrated: IntArray
    records: list[list[IntruderRecord]] | None = field(default=None)
    credited: IntArray | None = field(default=None)
    finished: bool = False


#: probability that an intruder arrives at a fence per step, unless given (engine and envs)
DEFAULT_ATTACK_RATE = 0.1

#: bytes per GiB (the size messages)
GIB = 1 << 30

#: largest observation table (states x observation length) the engine tabulates
OBS_TABLE_ENTRIES = 1 << 22

#: memory budget of one engine's arrays (not counting an intruder's ppd table, which
#: :func:`analytic.ppd.ppd_table` bounds itself); larger fences are refused up front
ENGINE_BYTES = 1 << 30


def engine_bytes(model: FenceModel, num_envs: int, record: bool,
                 uses_ppd: bool = True) -> dict[str, int]:
    """Bytes the engine's arrays take, by the parameter that drives each part.

    Returns
    -------
    dict
        ``"penetration_time"``: the B x t intruder slots; ``"num_segments"``: the per-state
        tables (2 d max(tau, 1) states, with an intruder's ppd rows) and one step's
        observations (B k (d + 2 + tau)); ``"num_robots"``: the per-robot Python objects.
    """
    d, k, t = max(model.territory_lengths), model.num_robots, model.penetration_time
    states = 2 * d * max(model.tau, 1)
    slots = num_envs * t * (5 * 8 + 3 + (k * 3 * 8 if record else 0))
    # per state: the engine's tables at their peak while they are built (measured: 2.6 GB for
    # d = 8, tau = 10**6, 1.6e7 states) and, for an intruder that reads it, its ppd row (8 d)
    per_state = _STATE_BYTES + (8 * d if uses_ppd else 0)
    tables = states * per_state + num_envs * k * observation_size(d, model.tau) * 4 * 2
    if not model.is_partition:  # the per-robot sensing table (k, S, N)
        tables += k * states * model.num_segments * 8
    robots = k * _ROBOT_BYTES
    return {"penetration_time": slots, "num_segments": tables, "num_robots": robots}


#: peak bytes per state (pos * 2 + h) * width + c of the engine's tables
_STATE_BYTES = 160
#: Python objects per robot of the PettingZoo envs (spaces, names, dict entries): measured
#: 1.3 GB for a million robots
_ROBOT_BYTES = 1400


def check_team_size(num_robots: object) -> None:
    """Refuse a team whose robots alone (:data:`_ROBOT_BYTES` each) exceed
    :data:`ENGINE_BYTES`, before anything is built for them (non-integers pass: the model
    validates them).

    Raises
    ------
    ParameterError
        Naming ``num_robots``, with the estimate.
    """
    if isinstance(num_robots, int | np.integer) and not isinstance(num_robots, bool) \
            and num_robots * _ROBOT_BYTES > ENGINE_BYTES:
        raise ParameterError("num_robots", f"num_robots: the simulation would need about "
                                           f"{num_robots * _ROBOT_BYTES / GIB:.3g} GiB for "
                                           f"{num_robots} robots alone; the limit is "
                                           f"{ENGINE_BYTES / GIB:.3g} GiB")


def check_engine_size(model: FenceModel, num_envs: int, record: bool,
                      uses_ppd: bool = True) -> None:
    """Refuse an engine whose arrays would exceed :data:`ENGINE_BYTES`.

    Raises
    ------
    ParameterError
        Naming the parameter that drives the larger part, with the estimate.
    """
    parts = engine_bytes(model, num_envs, record, uses_ppd)
    total = sum(parts.values())
    if total > ENGINE_BYTES:
        name = max(parts, key=lambda key: parts[key])
        raise ParameterError(name, f"{name}: the simulation would need about "
                                   f"{total / GIB:.3g} GiB (N = {model.num_segments}, "
                                   f"k = {model.num_robots}, tau = {model.tau}, "
                                   f"t = {model.penetration_time}, {num_envs} fences); "
                                   f"the limit is {ENGINE_BYTES / GIB:.3g} GiB")


def team_policies(straight: ArrayLike | Sequence[ArrayLike], lengths: Sequence[int],
                  name: str = "straight") -> tuple[FloatArray, ...]:
    """One validated (d_r, 2) straight-probability table per robot.

    Parameters
    ----------
    straight : float, array_like of shape (d, 2), or a sequence of k arrays (d_r, 2)
        A constant, one table for every robot (territories of equal length), or one per robot
        (with territories of unequal length also one constant per robot).
    lengths : sequence of int
        The territory lengths d_r.

    Raises
    ------
    ParameterError
        Naming ``name``, for a table of the wrong shape or a value outside [0, 1].
    """
    k = len(lengths)
    per_robot = isinstance(straight, list | tuple) and len(straight) == k and (
        all(np.ndim(item) == 2 for item in straight)
        or (len(set(lengths)) != 1 and all(np.ndim(item) == 0 for item in straight)))
    if per_robot:
        items = list(straight)  # type: ignore[arg-type]  # a list or tuple (per_robot)
        return tuple(as_policy(item, d_r, f"{name}[{r}]")
                     for r, (item, d_r) in enumerate(zip(items, lengths, strict=True)))
    arr = np.asarray(straight) if not isinstance(straight, list | tuple) else None
    if (arr is None or arr.ndim != 0) and len(set(lengths)) != 1:
        raise ParameterError(name, f"{name} must be a number or one (d_r, 2) table per robot "
                                   f"for territories of lengths {tuple(lengths)}, got {straight!r}")
    return tuple(as_policy(straight, d_r, name) for d_r in lengths)  # type: ignore[arg-type]


def _per_robot_tables(straight: object, k: int) -> bool:
    """Whether ``straight`` is one (d_r, 2) table per robot: a list or tuple of k tables, or
    an array of shape (k, d, 2) (what :func:`team_policies` reads as one per robot)."""
    if isinstance(straight, np.ndarray):
        return straight.ndim == 3 and straight.shape[0] == k
    return isinstance(straight, list | tuple) and len(straight) == k and all(
        np.ndim(item) == 2 for item in straight)


def observation_size(d: int, tau: int) -> int:
    """Length of an observation vector, ``d + 2 + max(tau, 1)``.

    With free turns (``tau = 0``) the turn-phase block keeps its one entry ("free", always
    1), like the turn axis of the state arrays (docs/model.md).
    """
    return d + 2 + turn_axis(tau)


def encode_observation(pos: ArrayLike, h: ArrayLike, c: ArrayLike, d: int,
                       tau: int) -> NDArray[np.float32]:
    """One robot's state as a float32 vector (pure; vectorised over leading dimensions).

    Layout, length ``d + 2 + max(tau, 1)``:

    ======================  =============================================
    index                   meaning
    ======================  =============================================
    ``0 .. d-1``            one-hot position in the robot's section
    ``d, d+1``              one-hot heading index (``d``: +1, ``d+1``: -1)
    ``d+2 ..``              one-hot turn phase c (``d+2``: free, c = 0), max(tau, 1) entries
    ======================  =============================================

    Parameters
    ----------
    pos, h, c : int array_like, same shape S
        States (pos in 0..d-1, h in {0, 1}, c in 0..max(tau, 1)-1); not validated.
    d, tau : int

    Returns
    -------
    ndarray, float32, shape S + (d + 2 + max(tau, 1),)
    """
    pos_a, h_a, c_a = np.broadcast_arrays(np.asarray(pos, dtype=np.int64),
                                          np.asarray(h, dtype=np.int64),
                                          np.asarray(c, dtype=np.int64))
    out = np.zeros((*pos_a.shape, observation_size(d, tau)), dtype=np.float32)
    np.put_along_axis(out, pos_a[..., None], 1.0, axis=-1)
    np.put_along_axis(out, (d + h_a)[..., None], 1.0, axis=-1)
    np.put_along_axis(out, (d + 2 + c_a)[..., None], 1.0, axis=-1)
    return out


def territory_covers(model: FenceModel) -> NDArray[np.bool_]:
    """``covers[j, r]``: global segment j lies in robot r's territory, bool (N, k).

    On the paper's layout each segment lies in one section (``j // d``); territories may
    overlap (a segment in several) or leave gaps (in none).
    """
    covers = np.zeros((model.num_segments, model.num_robots), dtype=bool)
    for r, (first, last) in enumerate(model.territories):
        covers[first:last + 1, r] = True
    return covers


def territory_owners(model: FenceModel) -> IntArray:
    """The robot credited with an intruder in each segment (its record's ``robot``): the first
    whose territory holds it, -1 for a segment of no territory; int64 (N,).

    Memory O(N): on the paper's layout the sections in order, else one slice per territory.
    """
    k = model.num_robots
    if model.is_partition:  # equal disjoint sections in order, covering the fence
        return np.repeat(np.arange(k, dtype=np.int64), model.section_length)
    owner = np.full(model.num_segments, -1, dtype=np.int64)
    for r in range(k - 1, -1, -1):  # the first robot whose territory holds a segment wins
        first, last = model.territories[r]
        owner[first:last + 1] = r
    return owner


class FenceEngine:
    """B independent fences, each with k robots and its own intruders.

    Parameters
    ----------
    model : FenceModel
        N, k, tau, t, p_d and topology; with territories or sensing (``model.is_partition``
        False) every robot moves on its own territory and every (robot, step) with a positive
        sensing probability for an intruder's segment is an independent detection trial
        (docs/model.md); ``model.coupling`` is how :meth:`policy_turns` draws.
    num_envs : int
        B, the number of independent fences.
    intruder : str or Intruder
        A name of :data:`fence_env.intruders.INTRUDER_REGISTRY` (``"random"``,
        ``"full_knowledge"``, ``"full_knowledge_timed"``, ``"partial_knowledge"``, ``"blind"``,
        ...), or an object with ``bind`` and ``choose`` (:mod:`fence_env.intruder_base`).
    attack_rate : float
        Probability that an intruder arrives at a time step, in [0, 1].
    defender_policy : float or array_like, shape (d, 2)
        Straight-probabilities the knowledge-based intruders assume (and :meth:`policy_turns`
        samples from); also one (d_r, 2) table (with territories: or constant) per robot, on
        the paper's layout too (:meth:`set_defender_policy`).
    reward_mode : {"team", "section"}
    record : bool
        Keep each intruder's arrival states and return records of finished intruders.

    Attributes
    ----------
    state : ndarray, int64, shape (B, k)
        Every robot's flat state ``(pos * 2 + h) * max(tau, 1) + c``.
    pos, heading, phase : ndarray, int64, shape (B, k)
        Read-only copies of its parts; ``heading`` is the heading index (0: +1), ``phase`` is c.
    time : ndarray, int64, shape (B,)
        Time of each fence since its last reset.
    intruder_active : ndarray, bool, shape (B, t)
        Slot ``r % t`` holds the intruder that arrived at time r.
    intruder_segment, intruder_arrival : ndarray, int64, shape (B, t)
        Global segment and arrival time of each slot (stale where inactive).
    last_detected, last_penetrated : ndarray, bool, shape (B, t)
        Slots whose intruder was detected / completed at the last events.
    """

    def __init__(self, model: FenceModel, *, num_envs: int = 1,
                 intruder: str | Intruder = "random", attack_rate: float = DEFAULT_ATTACK_RATE,
                 defender_policy: ArrayLike = DEFAULT_STRAIGHT, reward_mode: str = "team",
                 record: bool = False) -> None:
        if not isinstance(model, FenceModel):
            raise ValueError(f"model must be a FenceModel, got {model!r}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) \
                or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if reward_mode not in REWARD_MODES:
            raise ValueError(f"reward_mode must be one of {REWARD_MODES}, got {reward_mode!r}")
        self.model = model
        self.num_envs = int(num_envs)
        self.num_robots = model.num_robots
        #: False for the paper's layout (equal disjoint sections, profile {0: p_d}): the
        #: original code paths; True for territories / sensing (docs/model.md)
        self.team = not model.is_partition
        #: the robots' territory lengths d_r; ``d`` is the longest (the state tables' size)
        self.lengths: tuple[int, ...] = model.territory_lengths
        self.first: IntArray = np.array([a for a, _ in model.territories], dtype=np.int64)
        self.d = max(self.lengths)
        self.t = model.penetration_time
        self.tau = model.tau
        #: length of the turn axis, max(tau, 1): tau = 0 (free turns) keeps one free phase
        self.width = turn_axis(model.tau)
        self.p_d = model.p_detect
        self.topology = model.topology
        self.attack_rate = check_probability("attack_rate", attack_rate)
        self.reward_mode: RewardMode = reward_mode  # type: ignore[assignment]
        self.record = bool(record)
        self.intruder: Intruder = make_intruder(intruder)
        #: the intruder's optional hooks (:func:`fence_env.intruder_base.intruder_traits`)
        self.traits = intruder_traits(self.intruder)
        check_engine_size(model, self.num_envs, self.record, self.traits.uses_ppd)
        # whom an intruder in each segment concerns, from the model's territories (never
        # segment // d, which overlapping or unequal territories get wrong): the robot credited
        # (N,), and every robot whose territory holds it (dense (N, k), built on the team code
        # paths, else on first use of :attr:`covers`: k N bytes are too many for large teams)
        self._owner_of = territory_owners(model)
        self._owner_of.flags.writeable = False
        self._covers: NDArray[np.bool_] | None = None

        b, k, t = self.num_envs, self.num_robots, self.t
        #: flat state (pos * 2 + h) * width + c of every robot, shape (B, k)
        self.state: IntArray = np.zeros((b, k), dtype=np.int64)
        self.time: IntArray = np.zeros(b, dtype=np.int64)
        self.intruder_active = np.zeros((b, t), dtype=bool)
        self.intruder_segment: IntArray = np.zeros((b, t), dtype=np.int64)
        self.intruder_arrival: IntArray = np.zeros((b, t), dtype=np.int64)
        self.intruder_states: IntArray = np.zeros((b, t, k, 3) if self.record else (0,),
                                                  dtype=np.int64)
        self.last_detected = np.zeros((b, t), dtype=bool)
        # Per slot: flat index fence * k + robot into pos, position in the section, last step.
        self._slot_robot: IntArray = np.zeros((b, t), dtype=np.int64)
        self._slot_local: IntArray = np.zeros((b, t), dtype=np.int64)
        self._slot_last: IntArray = np.zeros((b, t), dtype=np.int64)
        self.last_penetrated = np.zeros((b, t), dtype=bool)
        self._last_marked = False  # whether last_detected / last_penetrated may hold a True
        self._fences = np.arange(b)
        self._robot_ids = np.arange(k)
        # One fence (the PettingZoo and Gymnasium envs): its events run on Python scalars
        # (:meth:`_events_one`), with the same random draws as the vectorised path; ``_live``
        # mirrors the fence's active slots, slot -> (robot, position in its section, last step).
        # (an intruder with watchers, finite patience, is asked every step: vectorised path)
        self._scalar = b == 1 and not self.team and not self.traits.watches
        self._live: dict[int, tuple[int, int, int]] = {}
        self._zeros = (np.zeros((1, k)), np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64),
                       np.zeros((1, k), dtype=np.int64))
        for arr in self._zeros:
            arr.flags.writeable = False
        # the record of a quiet step of a one-fence engine (immutable: one for every such step)
        self._quiet_step = EngineStep(self._zeros[0], self._zeros[1], self._zeros[2], None,
                                      self._zeros[3])
        # Per flat state (pos * 2 + h) * width + c: its parts, its observation, and its successor
        # after going straight / turning, tabulated once from the shared transition rule.
        flat = np.arange(2 * self.d * self.width)
        p, h, c = state_parts(flat, self.tau)
        self._pos_of, self._heading_of, self._phase_of = p, h, c
        self._pos_list: list[int] = p.tolist()
        self._state_rows: IntArray = np.stack([p, h, c], axis=-1)  # (S, 3): (pos, h, c)
        # The table of every state's observation has S * (d + 2 + max(tau, 1)) entries; past
        # OBS_TABLE_ENTRIES the observations are encoded at each call instead.
        self._obs_table: NDArray[np.float32] | None = None
        if flat.size * self.observation_size <= OBS_TABLE_ENTRIES:
            self._obs_table = encode_observation(p, h, c, self.d, self.tau)
        successors = []
        for turn in (False, True):
            p2, h2, c2 = next_position_heading(p, h, c, np.full(flat.shape, turn), self.d,
                                               self.tau, self.topology)
            successors.append(flat_state(p2, h2, c2, self.width))
        self._successor = np.stack(successors)  # (2, S): [turn, state]
        self._successor_list: list[list[int]] = self._successor.tolist()
        self._straight_of = np.zeros(flat.shape)  # defender straight-probability per state
        if self.team:
            self._team_tables(flat, p, h, c)
        self.defender_policy: FloatArray = np.full((self.d, 2), np.nan)
        #: one (d_r, 2) straight-probability table per robot (the intruders' assumption)
        self.defender_policies: tuple[FloatArray, ...] = ()
        self.ppd: FloatArray = np.zeros((0, 2, self.width, 0))  # built by set_defender_policy
        self.set_defender_policy(defender_policy)

    def _team_tables(self, flat: IntArray, p: IntArray, h: IntArray, c: IntArray) -> None:
        """Per-robot tables of a model with territories or sensing (``team``).

        ``_successor_team[turn, r, s]``: robot r's next flat state on its own d_r positions
        (states with pos >= d_r are never reached; they map to 0); ``_sense[r, s, j]``: the
        probability that robot r in flat state s senses global segment j in one step;
        ``_global_pos[r, s]``: the fence segment robot r stands on.
        """
        model, k, n = self.model, self.num_robots, self.model.num_segments
        succ = np.zeros((2, k, flat.size), dtype=np.int64)
        for r, d_r in enumerate(self.lengths):
            valid = p < d_r
            for turn in (False, True):
                p2, h2, c2 = next_position_heading(p[valid], h[valid], c[valid],
                                                   np.full(int(valid.sum()), turn), d_r,
                                                   self.tau, self.topology)
                succ[int(turn), r, valid] = flat_state(p2, h2, c2, self.width)
        self._successor_team = succ
        self._global_pos: IntArray = self.first[:, None] + p[None, :]  # (k, S)
        sign = np.where(h == 0, 1, -1)
        delta = (np.arange(n)[None, None, :] - self._global_pos[:, :, None]) * sign[None, :, None]
        if self.topology == "ring":  # -N/2 < delta <= N/2
            half = (n - 1) // 2
            delta = (delta + half) % n - half
        sense = np.zeros(delta.shape)
        for offset, probability in model.sensing_profile.items():
            sense[delta == offset] = probability
        self._sense: FloatArray = sense  # (k, S, N)
        self._covers = territory_covers(model)
        self._covers.flags.writeable = False

    # ------------------------------------------------------------------ configuration
    @property
    def observation_size(self) -> int:
        return observation_size(self.d, self.tau)

    def owner(self, segment: ArrayLike) -> IntArray:
        """The robot credited with an intruder in each global segment: the first robot whose
        territory holds it (on the paper's layout the owner of its section), -1 for none.
        """
        return self._owner_of[np.asarray(segment, dtype=np.int64)]

    @property
    def covers(self) -> NDArray[np.bool_]:
        """``covers[j, r]``: global segment j lies in robot r's territory, bool (N, k)
        (read-only). Whom an intruder in j concerns: its ``"section"`` rewards and the envs'
        per-robot infos count it for every such robot."""
        if self._covers is None:
            self._covers = territory_covers(self.model)
            self._covers.flags.writeable = False
        return self._covers

    def set_defender_policy(self, straight: ArrayLike) -> None:
        """Set the defenders' policy the intruders know; recompute its ppd table if it changed
        (only for an intruder that uses it: ``uses_ppd``, True unless the intruder says False).

        Parameters
        ----------
        straight : float, array_like of shape (d, 2), or a sequence of k tables (d_r, 2)
            One table for every robot, or one per robot. On the paper's layout, tables of
            their own per robot (even equal ones) move the engine to the team code paths for
            good (:meth:`_enter_team_paths`): the paper's paths know one table only.
        """
        if not self.team and _per_robot_tables(straight, self.num_robots):
            self._enter_team_paths()
        if self.team:
            if isinstance(straight, np.ndarray) and straight.ndim == 3:
                straight = list(straight)
            self._set_team_policy(straight)
            return
        policy = as_policy(straight, self.d, "defender_policy")
        if np.array_equal(policy, self.defender_policy):
            return
        # The ppd table can be large (d * 2 * tau * d entries); intruders that declare
        # ``uses_ppd = False`` (the random one) get an empty table instead.
        if self.traits.uses_ppd:
            self.ppd = ppd_table(self.d, self.t, self.tau, self.p_d, policy, self.topology)
        else:
            self.ppd = np.zeros((0, 2, self.ppd.shape[2], 0))
        self.defender_policy = policy
        self.defender_policies = (policy,) * self.num_robots
        self._straight_of = policy[self._pos_of, self._heading_of]
        self.intruder.bind(self.model, policy, self.ppd)

    def _enter_team_paths(self) -> None:
        """Run the paper's layout on the team code paths (territories that happen to be equal
        disjoint sections), so that every robot can have a table of its own.

        The two paths describe the same patrol; the team path draws :meth:`policy_turns` as
        ``model.coupling`` says, as the exact team analysis does. Intruders under way stay (both
        paths keep their slots in ``intruder_active`` / ``intruder_segment`` / ``_slot_last``).

        Raises
        ------
        ParameterError
            Naming ``defender_policy`` when the intruder does not declare ``team_models``
            (it knows one table only) or the per-robot sensing table would not fit
            :data:`ENGINE_BYTES`.
        """
        if not self.traits.team_models:
            raise ParameterError("defender_policy", (
                f"defender_policy: one table per robot needs an intruder that handles the team "
                f"code paths (team_models); {self.intruder!r} knows one table for every robot"))
        parts = engine_bytes(self.model, self.num_envs, self.record, self.traits.uses_ppd)
        sense = self.num_robots * self._pos_of.size * self.model.num_segments * 8
        if sum(parts.values()) + sense > ENGINE_BYTES:
            raise ParameterError("defender_policy", (
                f"defender_policy: one table per robot needs the team code paths, whose "
                f"sensing table takes {sense / GIB:.2f} GiB for k={self.num_robots} robots on "
                f"N={self.model.num_segments} segments; over the budget of "
                f"{ENGINE_BYTES / GIB:.0f} GiB: give one table for every robot"))
        flat = np.arange(self._pos_of.size)
        self._team_tables(flat, self._pos_of, self._heading_of, self._phase_of)
        self.team = True
        self._scalar = False
        self._live.clear()
        self.ppd = np.zeros((0, 2, self.width, 0))

    def _set_team_policy(self, straight: ArrayLike) -> None:
        """:meth:`set_defender_policy` of a model with territories or sensing.

        ``straight``: a constant, one (d, 2) table when the territories have equal length, or a
        sequence of k tables of shape (d_r, 2). The intruder is bound with the tuple of tables
        and an empty ppd table (it computes the team's ppd itself).
        """
        policies = team_policies(straight, self.lengths, "defender_policy")
        if len(policies) == len(self.defender_policies) and all(
                np.array_equal(a, b) for a, b in zip(policies, self.defender_policies,
                                                     strict=True)):
            return
        self.defender_policies = policies
        if len(set(self.lengths)) == 1:
            self.defender_policy = policies[0] if all(
                np.array_equal(policies[0], q) for q in policies) else np.stack(policies)
        straight_of = np.zeros((self.num_robots, self._pos_of.size))
        for r, (policy, d_r) in enumerate(zip(policies, self.lengths, strict=True)):
            valid = self._pos_of < d_r
            straight_of[r, valid] = policy[self._pos_of[valid], self._heading_of[valid]]
        self._straight_of = straight_of  # type: ignore[assignment]  # (k, S) for team models
        self.ppd = np.zeros((0, 2, self.width, 0))
        self.intruder.bind(self.model, policies, self.ppd)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ state
    @staticmethod
    def _read_only(arr: IntArray) -> IntArray:
        arr.flags.writeable = False
        return arr

    @property
    def pos(self) -> IntArray:
        """Position of every robot in its section, int64 (B, k) (a read-only copy)."""
        return self._read_only(self._pos_of[self.state])

    @property
    def heading(self) -> IntArray:
        """Heading index of every robot (0: +1, 1: -1), int64 (B, k) (a read-only copy)."""
        return self._read_only(self._heading_of[self.state])

    @property
    def phase(self) -> IntArray:
        """Turn phase c of every robot (0: free), int64 (B, k) (a read-only copy)."""
        return self._read_only(self._phase_of[self.state])

    def states(self) -> IntArray:
        """Joint states, int64 array (B, k, 3) of (pos, h, c)."""
        return self._states_of(self.state)

    def _states_of(self, flat: IntArray) -> IntArray:
        return self._state_rows[flat]

    def observations(self) -> NDArray[np.float32]:
        """Every robot's observation, float32 array (B, k, d + 2 + width) (a new array)."""
        return self.observations_of(self.state)

    def observations_of(self, flat: IntArray) -> NDArray[np.float32]:
        """The observations of flat robot states (:attr:`state`'s encoding), any shape S.

        Parameters
        ----------
        flat : ndarray, int64, shape S
            Flat states, e.g. ``state[0]`` (one fence's robots) or ``state`` itself.

        Returns
        -------
        ndarray, float32, shape S + (d + 2 + max(tau, 1),)
            A new array (:func:`encode_observation` of each state's parts; tabulated once
            per engine where the table fits :data:`OBS_TABLE_ENTRIES`).
        """
        if self._obs_table is not None:
            return self._obs_table.take(flat, axis=0)
        return encode_observation(self._pos_of[flat], self._heading_of[flat],
                                  self._phase_of[flat], self.d, self.tau)

    def robot_outcomes(self, fence: int = 0) -> tuple[IntArray, IntArray]:
        """Intruders detected / that completed their penetration at the last events of
        ``fence``, counted for every robot whose territory holds their segment (:attr:`covers`;
        on the paper's layout: the robot of their section).

        Returns
        -------
        detected, penetrated : ndarray, int64, shape (k,)
        """
        segment = self.intruder_segment[fence]
        if not self.team:  # one robot per segment: count by owner (no dense covers)
            owner, k = self._owner_of[segment], self.num_robots
            return (np.bincount(owner[self.last_detected[fence]], minlength=k),
                    np.bincount(owner[self.last_penetrated[fence]], minlength=k))
        covers = self.covers[segment]  # (t, k)
        return (covers[self.last_detected[fence]].sum(axis=0, dtype=np.int64),
                covers[self.last_penetrated[fence]].sum(axis=0, dtype=np.int64))

    def detect(self, segment: IntArray, rows: NDArray[np.bool_],
               rng: np.random.Generator) -> NDArray[np.bool_]:
        """Detection checks now of one intruder per fence (an intruder agent's attack).

        The engine's own rule (docs/model.md): on the paper's layout the robot of the
        segment's section detects it with probability ``p_d`` when it stands on it (one draw
        per fence where it does, none when ``p_d = 1``); on the team code paths every robot
        whose sensing probability for the segment is positive in its state now is one
        independent trial (drawn in (fence, robot) order).

        Parameters
        ----------
        segment : ndarray, int64, shape (B,)
            Global segment of each fence's intruder.
        rows : ndarray, bool, shape (B,)
            The fences whose intruder is checked.
        rng : numpy.random.Generator

        Returns
        -------
        ndarray, bool, shape (B,)
        """
        b = self.num_envs
        if self.team:
            probability = self._sense[self._robot_ids[None, :], self.state,
                                      segment[:, None]]  # (B, k)
            trial = rows[:, None] & (probability > 0.0)
            hit = np.zeros(trial.shape, dtype=bool)
            n_trials = int(np.count_nonzero(trial))
            if n_trials:
                hit[trial] = rng.random(n_trials) < probability[trial]
            return np.asarray(hit.any(axis=1), dtype=bool)
        robot = self._owner_of[segment]
        local = segment - self.first[robot]
        present = rows & (self._pos_of[self.state[np.arange(b), robot]] == local)
        detected = present.copy()
        if self.p_d < 1.0 and present.any():
            detected[present] = rng.random(int(present.sum())) < self.p_d
        return detected

    def _start_states(self, start: ArrayLike | None, count: int) -> IntArray:
        """Validated start states broadcast to (count, k, 3)."""
        k = self.num_robots
        if start is None:
            return np.zeros((count, k, 3), dtype=np.int64)
        arr = np.asarray(start)
        integral = arr.dtype.kind in "iu" or (arr.dtype.kind == "f"
                                              and bool(np.all(arr == np.round(arr))))
        if not integral:
            raise ValueError(f"start must hold integer states (pos, h, c), got {start!r}")
        arr = arr.astype(np.int64)
        if arr.shape not in ((3,), (k, 3), (count, k, 3)):
            raise ValueError(f"start must have shape (3,), ({k}, 3) or ({count}, {k}, 3), "
                             f"got shape {arr.shape}")
        limit = np.array(self.lengths, dtype=np.int64)
        if arr.ndim == 1:  # one state for every robot: it must fit the shortest territory
            limit = limit.min()
        bad = ((arr[..., 0] < 0) | (arr[..., 0] >= limit) | (arr[..., 1] < 0)
               | (arr[..., 1] > 1) | (arr[..., 2] < 0) | (arr[..., 2] >= self.width))
        if np.any(bad):
            row = arr.reshape(-1, 3)[np.flatnonzero(bad.reshape(-1))[0]]
            bound = self.d if not self.team else f"d_r {self.lengths}"
            raise ValueError(f"start states must satisfy 0 <= pos < {bound}, heading index in "
                             f"(0, 1), 0 <= c < {self.width}; got "
                             f"{tuple(int(v) for v in row)}")
        return np.broadcast_to(arr, (count, k, 3))

    def reset(self, rng: np.random.Generator, start: ArrayLike | None = None,
              envs: ArrayLike | None = None) -> EngineStep:
        """Put robots in their start states at time 0, clear intruders, run the time-0 events.

        Parameters
        ----------
        rng : numpy.random.Generator
        start : array_like of int, shape (3,), (k, 3) or (m, k, 3), optional
            One state for every robot, one per robot, or one per robot of each reset fence.
            Default (0, 0, 0): each robot at the low end of its section facing in.
        envs : array_like, optional
            Indices (or a bool mask of shape (B,)) of the fences to reset; default all.

        Returns
        -------
        EngineStep
            Events at time 0 (rows of fences not reset are zero / empty).
        """
        rows = self._fences if envs is None else np.asarray(envs)
        if rows.dtype == bool:
            if rows.shape != (self.num_envs,):
                raise ValueError(f"envs mask must have shape ({self.num_envs},), "
                                 f"got {rows.shape}")
            rows = np.flatnonzero(rows)
        rows = rows.astype(np.int64).reshape(-1)
        if rows.size and (rows.min() < 0 or rows.max() >= self.num_envs):
            raise ValueError(f"envs must be fence indices in 0..{self.num_envs - 1}, got {envs!r}")
        states = self._start_states(start, rows.size)
        self.state[rows] = flat_state(states[..., 0], states[..., 1], states[..., 2], self.width)
        self.time[rows] = 0
        if self.traits.watches:  # an intruder with watchers (patience)
            cast(WatchingIntruder, self.intruder).forget(rows)
        self.intruder_active[rows] = False
        self.last_detected[rows] = False
        self.last_penetrated[rows] = False
        if self._scalar:
            if rows.size:
                self._live.clear()
                return self._events_one(rng)
        return self._events(rng, rows)

    # ------------------------------------------------------------------ dynamics
    def policy_turns(self, rng: np.random.Generator, coordinated: bool | None = None
                     ) -> NDArray[np.bool_]:
        """Sample turn decisions from the defender policy (for baselines and tests).

        Parameters
        ----------
        rng : numpy.random.Generator
        coordinated : bool, optional
            One shared uniform draw per fence compared with every robot's p (the paper's
            coordinated team), instead of one draw per robot. Default: the model's
            ``coupling`` for a model with territories or sensing; one draw per robot for the
            paper's layout (as before the coupling existed: there it changes no robot's law).

        Returns
        -------
        ndarray, bool, shape (B, k)
        """
        if coordinated is None:
            coordinated = self.team and self.model.coupling == "coordinated"
        shape = (self.num_envs, 1) if coordinated else (self.num_envs, self.num_robots)
        if self.team:
            return rng.random(shape) >= self._straight_of[self._robot_ids, self.state]
        return rng.random(shape) >= self._straight_of[self.state]

    def step(self, turn: ArrayLike, rng: np.random.Generator) -> EngineStep:
        """Move every robot one time step, then run the events at the new time.

        Parameters
        ----------
        turn : bool array_like, shape broadcastable to (B, k)
            True: turn around (ignored mid-turn, forced at an outward end).
        rng : numpy.random.Generator

        Returns
        -------
        EngineStep
        """
        turn_arr = np.asarray(turn, dtype=bool)
        if turn_arr.shape != self.state.shape:
            try:
                turn_arr = np.broadcast_to(turn_arr, self.state.shape)
            except ValueError:
                raise ValueError(f"turn must have a shape broadcastable to {self.state.shape}, "
                                 f"got {turn_arr.shape}") from None
        if self.team:
            self.state = self._successor_team[turn_arr.view(np.uint8), self._robot_ids,
                                              self.state]
        else:
            self.state = self._successor[turn_arr.view(np.uint8), self.state]
        self.time += 1
        if self._scalar:
            return self._events_one(rng)
        return self._events(rng, None)

    def step_one(self, turn: list[bool], rng: np.random.Generator) -> EngineStep:
        """:meth:`step` of a one-fence engine from a list of k Python bools (not validated).

        The envs' step path: the same moves and draws as ``step(np.array([turn]), rng)``, on
        Python scalars (a list in, no temporary arrays).
        """
        if not self._scalar:
            if self.num_envs != 1:
                raise RuntimeError("step_one needs an engine of one fence (num_envs=1)")
            return self.step(np.array([turn], dtype=bool), rng)
        successor = self._successor_list
        row = [successor[go][s] for go, s in zip(turn, self.state[0].tolist(), strict=True)]
        self.state = np.array([row], dtype=np.int64)
        self.time[0] += 1
        return self._events_one(rng, row)

    def _events_one(self, rng: np.random.Generator, row: list[int] | None = None
                    ) -> EngineStep:
        """:meth:`_events` of a one-fence engine, on Python scalars.

        The same draws in the same order as the vectorised path (``rng.random()`` is the draw
        of ``rng.random(1)``; the present intruders draw their detections one by one in slot
        order, as ``rng.random(n_present)`` fills them), so a seed gives the same run.
        """
        rate = self.attack_rate
        if rate > 0.0 and (rate >= 1.0 or rng.random() < rate):
            self._arrive_one(rng)
        live = self._live
        if not live:
            return self._quiet_one()
        state = self.state[0].tolist() if row is None else row
        pos_of = self._pos_list
        now = int(self.time[0])
        p_d = self.p_d
        hits: list[int] = []
        misses: list[int] = []
        for slot in (live if len(live) == 1 else sorted(live)):
            robot, local, last = live[slot]
            if pos_of[state[robot]] == local and (p_d >= 1.0 or rng.random() < p_d):
                hits.append(slot)
            elif last == now:
                misses.append(slot)
        if not hits and not misses:
            return self._quiet_one()
        t, k = self.t, self.num_robots
        detected = np.zeros((1, t), dtype=bool)
        penetrated = np.zeros((1, t), dtype=bool)
        detected[0, hits] = True
        penetrated[0, misses] = True
        finished = detected | penetrated
        self.intruder_active[0, hits] = False
        self.intruder_active[0, misses] = False
        self.last_detected[:] = detected
        self.last_penetrated[:] = penetrated
        self._last_marked = True
        for slot in hits + misses:
            del live[slot]
        n_det, n_pen = len(hits), len(misses)
        if self.reward_mode == "team":
            rewards = np.full((1, k), float(n_det - n_pen))
            credited = np.full((1, k), n_det + n_pen, dtype=np.int64)
        else:
            rewards = np.zeros((1, k))
            credited = np.zeros((1, k), dtype=np.int64)
            owner = self._owner_of
            for slot, outcome in [(s, 1.0) for s in hits] + [(s, -1.0) for s in misses]:
                robot = int(owner[self.intruder_segment[0, slot]])
                rewards[0, robot] += outcome
                credited[0, robot] += 1
        records = (self._records(self._fences, finished, detected, self.time)
                   if self.record else None)
        return EngineStep(rewards, np.array([n_det], dtype=np.int64),
                          np.array([n_pen], dtype=np.int64), records, credited, finished=True)

    def _events(self, rng: np.random.Generator, rows: IntArray | None) -> EngineStep:
        """Arrival, then detection checks and completions, at the current time of ``rows``."""
        b, k = self.num_envs, self.num_robots
        sel: slice | IntArray = slice(None) if rows is None else rows
        row_ids = self._fences if rows is None else rows
        m = row_ids.size

        # (1) arrival
        if self.traits.watches:
            # an intruder with finite patience: watchers arrive, and are asked every step
            arrived = np.zeros(m, dtype=bool)
            if self.attack_rate > 0.0 and m:
                arrived = (np.ones(m, dtype=bool) if self.attack_rate >= 1.0
                           else rng.random(m) < self.attack_rate)
            if m:
                states = self._states_of(self.state[row_ids])
                segment = np.asarray(cast(WatchingIntruder, self.intruder).watch(
                    row_ids, states, arrived, self.time[row_ids], rng))
                self._place(row_ids, segment, states)
        elif self.attack_rate > 0.0 and m:
            if self.attack_rate >= 1.0:
                arriving = row_ids
            else:
                arriving = row_ids[rng.random(m) < self.attack_rate]
            if arriving.size:
                self._arrive(arriving, rng)

        # (2) checks of every intruder present at the current time
        active = self.intruder_active[sel]
        if not active.any():  # nothing to check: the common case with few intruders
            return self._quiet(sel)
        if self.team:
            detected = self._sensed(rng, sel, active)
        else:
            robot_pos = self._pos_of[self.state.reshape(-1)[self._slot_robot[sel]]]  # (m, t)
            present = active & (robot_pos == self._slot_local[sel])
            detected = present
            if self.p_d < 1.0:
                n_present = np.count_nonzero(present)
                if n_present:
                    detected = present.copy()
                    detected[present] = rng.random(n_present) < self.p_d
        now = self.time[sel]
        penetrated = (self._slot_last[sel] == now[:, None]) & active & ~detected
        finished = detected | penetrated
        if not finished.any():  # intruders under way, none finished
            return self._quiet(sel)
        self.intruder_active[sel] = active & ~finished
        self.last_detected[sel] = detected
        self.last_penetrated[sel] = penetrated
        self._last_marked = True

        count_detected = detected.sum(axis=1)
        count_penetrated = penetrated.sum(axis=1)
        rewards_rows = np.empty((m, k))
        credited_rows = np.empty((m, k), dtype=np.int64)
        if self.reward_mode == "team":
            rewards_rows[:] = (count_detected - count_penetrated)[:, None]
            credited_rows[:] = (count_detected + count_penetrated)[:, None]
        else:
            outcome = detected.astype(np.int64) - penetrated  # (m, t)
            if self.team:
                owned = self.covers[self.intruder_segment[sel]]  # (m, t, k)
                rewards_rows[:] = (outcome[:, :, None] * owned).sum(axis=1)
                credited_rows[:] = (finished[:, :, None] & owned).sum(axis=1)
            else:  # one owner per intruder: count the finished ones per (fence, robot)
                row, slot = np.nonzero(finished)
                owner = row * k + self._owner_of[self.intruder_segment[sel][row, slot]]
                rewards_rows[:] = np.bincount(owner, weights=outcome[row, slot],
                                              minlength=m * k).reshape(m, k)
                credited_rows[:] = np.bincount(owner, minlength=m * k).reshape(m, k)
        if rows is None:
            rewards, credited = rewards_rows, credited_rows
            n_det, n_pen = count_detected, count_penetrated
        else:
            rewards = np.zeros((b, k))
            credited = np.zeros((b, k), dtype=np.int64)
            n_det = np.zeros(b, dtype=np.int64)
            n_pen = np.zeros(b, dtype=np.int64)
            rewards[rows] = rewards_rows
            credited[rows] = credited_rows
            n_det[rows] = count_detected
            n_pen[rows] = count_penetrated
        records = self._records(row_ids, finished, detected, now) if self.record else None
        return EngineStep(rewards, n_det.astype(np.int64), n_pen.astype(np.int64), records,
                          credited, finished=True)

    def _sensed(self, rng: np.random.Generator, sel: slice | IntArray,
                active: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """Detections of a model with sensing: every (robot, intruder) pair with a positive
        probability this step is one independent trial (drawn in (fence, slot, robot) order).

        Returns
        -------
        ndarray, bool, shape (m, t)
        """
        states = self.state[sel]  # (m, k)
        probability = self._sense[self._robot_ids[None, None, :], states[:, None, :],
                                  self.intruder_segment[sel][:, :, None]]  # (m, t, k)
        trial = active[:, :, None] & (probability > 0.0)
        n_trials = np.count_nonzero(trial)
        if not n_trials:
            return np.zeros(active.shape, dtype=bool)
        hit = np.zeros(trial.shape, dtype=bool)
        hit[trial] = rng.random(n_trials) < probability[trial]
        return np.asarray(hit.any(axis=2), dtype=bool)

    def _quiet(self, sel: slice | IntArray) -> EngineStep:
        """The outcome of events in which no intruder finished."""
        b = self.num_envs
        if self._last_marked:  # clear the marks of the last events only when there are some
            self.last_detected[sel] = False
            self.last_penetrated[sel] = False
            self._last_marked = not isinstance(sel, slice)  # other fences may still be marked
        records: list[list[IntruderRecord]] | None = (
            [[] for _ in range(b)] if self.record else None)
        zeros = np.zeros(b, dtype=np.int64)
        return EngineStep(np.zeros((b, self.num_robots)), zeros, zeros.copy(), records,
                          np.zeros((b, self.num_robots), dtype=np.int64))

    def _quiet_one(self) -> EngineStep:
        """:meth:`_quiet` of a one-fence engine: shared read-only zero arrays."""
        if self._last_marked:
            self.last_detected[:] = False
            self.last_penetrated[:] = False
            self._last_marked = False
        if self.record:
            zeros = self._zeros
            return EngineStep(zeros[0], zeros[1], zeros[2], [[]], zeros[3])
        return self._quiet_step

    def _arrive(self, arriving: IntArray, rng: np.random.Generator) -> None:
        """Ask the intruder model for a segment in each fence of ``arriving``; fill the slots."""
        states = self._states_of(self.state[arriving])
        segment = np.asarray(self.intruder.choose(states, rng))
        self._place(arriving, segment, states)

    def _place(self, arriving: IntArray, segment: IntArray, states: IntArray) -> None:
        """Start the intruders an intruder model chose (``-1``: none) in fences ``arriving``."""
        n_seg = self.model.num_segments
        shaped = segment.shape == arriving.shape and segment.dtype.kind in "iu"
        lowest, highest = (int(segment.min()), int(segment.max())) if shaped and segment.size \
            else (0, -1)
        if not shaped or lowest < -1 or highest >= n_seg:
            raise ValueError(f"intruder.choose must return {arriving.size} integer segments in "
                             f"-1..{n_seg - 1}, got {segment!r}")
        if highest < 0:  # nobody strikes now
            return
        strike = segment >= 0
        fences = arriving[strike]
        chosen = segment[strike].astype(np.int64)
        arrival = self.time[fences]
        slot = arrival % self.t
        if self.team:  # the partition's (robot, position) has no meaning here
            robot, local = np.zeros_like(chosen), np.zeros_like(chosen)
        else:  # one section per robot
            robot = self._owner_of[chosen]
            local = chosen - self.first[robot]
        self.intruder_active[fences, slot] = True
        self.intruder_segment[fences, slot] = chosen
        self.intruder_arrival[fences, slot] = arrival
        self._slot_robot[fences, slot] = fences * self.num_robots + robot
        self._slot_local[fences, slot] = local
        self._slot_last[fences, slot] = arrival + (self.t - 1)
        if self.record:
            self.intruder_states[fences, slot] = states[strike]

    def _arrive_one(self, rng: np.random.Generator) -> None:
        """:meth:`_arrive` of a one-fence engine, on Python scalars."""
        states = self._state_rows[self.state]  # (1, k, 3)
        segment = np.asarray(self.intruder.choose(states, rng))
        n_seg = self.model.num_segments
        chosen = int(segment[0]) if segment.shape == (1,) and segment.dtype.kind in "iu" else -2
        if not -1 <= chosen < n_seg:
            raise ValueError(f"intruder.choose must return 1 integer segments in "
                             f"-1..{n_seg - 1}, got {segment!r}")
        if chosen < 0:  # nobody strikes now
            return
        t = self.t
        arrival = int(self.time[0])
        slot = arrival % t
        robot = int(self._owner_of[chosen])
        local = chosen - int(self.first[robot])
        self.intruder_active[0, slot] = True
        self.intruder_segment[0, slot] = chosen
        self.intruder_arrival[0, slot] = arrival
        self._slot_robot[0, slot] = robot
        self._slot_local[0, slot] = local
        self._slot_last[0, slot] = arrival + (t - 1)
        if self.record:
            self.intruder_states[0, slot] = states[0]
        self._live[slot] = (robot, local, arrival + t - 1)

    def _records(self, row_ids: IntArray, finished: NDArray[np.bool_],
                 detected: NDArray[np.bool_], now: IntArray) -> list[list[IntruderRecord]]:
        out: list[list[IntruderRecord]] = [[] for _ in range(self.num_envs)]
        for i, slot in zip(*np.nonzero(finished), strict=True):
            fence = int(row_ids[i])
            segment = int(self.intruder_segment[fence, slot])
            hit = bool(detected[i, slot])
            states = tuple((int(p), int(h), int(c))
                           for p, h, c in self.intruder_states[fence, slot].tolist())
            out[fence].append(IntruderRecord(
                arrival_time=int(self.intruder_arrival[fence, slot]),
                segment=segment,
                robot=int(self._owner_of[segment]),
                states=states,
                detected=hit,
                detection_time=int(now[i]) if hit else None,
                end_time=int(now[i]),
            ))
        for fence_records in out:
            fence_records.sort(key=lambda rec: rec["arrival_time"])
        return out
