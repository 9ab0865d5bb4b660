"""The intruder as a learning agent: ``parallel_env(..., intruder="agent")``.

The agent ``intruder_0`` plays beside the robots. Its action is ``Discrete(N + 1)``: 0 waits,
``1 + g`` starts a penetration of global segment g. It runs one penetration at a time, with the
semantics of docs/model.md: an attack chosen while the robots are in joint state S at time r has its
time 0 at r (the state the intruder saw), stays in its segment during r .. r + t - 1, and at each
of those steps at which the section's robot is in the segment (time 0 included) it is detected
with probability p_d; undetected at r + t - 1, it completes its penetration.

Two views (``intruder_view``):

``"full"``
    the observing attacker of the ``strong`` objective. It sees every robot's state and may only
    attack a segment no robot occupies at its time 0 (occupied segments are masked). An attack
    ends when it is detected or completes; the next may start at that same time (its
    predecessor is resolved then; with the full view the caught one's segment is occupied).
``"blind"``
    the blind attacker of the ``blind`` objective. It never sees the robots and is not bound to
    unoccupied segments (it cannot see occupancy, so occupancy does not mask it; a robot in the
    segment at time 0 is a visit, as docs/model.md says). An attack keeps it busy for its whole
    window r .. r + t - 1 even when its intruder is caught earlier (the next may start at
    r + t - 1): if it learned *when* it was
    caught it would learn where a robot is, and its observation would no longer be blind. Its
    observation is then a function of its own past actions only.

On a shared fence (territories, ``overlap``, ``sensing``: docs/model.md's extension) the
same rules hold with the engine's structure instead of one robot per section: an attack on
segment g is masked (``"full"``) while any robot stands on g; at each step of its window every
robot whose sensing reaches g (its sensing probability for g in its state is positive) is one
independent detection trial with that probability; it counts in the infos and ``"section"``
rewards of every robot whose territory holds g.

Rounds of play also need a fair start: the robots start from the patrol's long-run state
frequencies by default (``patrol_start="stationary"``), each robot drawn independently, so that
an attacker that cannot see the robots faces the long-run frequencies at every attack. With
``patrol_start="fixed"`` they start at (0, +1, free) as the scripted-intruder env does.

An attack that could not finish before the episode is truncated is masked as well (time 0 at r
needs r + t - 1 <= max_cycles), so every attack started is resolved within its episode and the
success rate penetrations / attacks has no truncation bias. A masked action is a documented
no-op in the env: the intruder waits, and its info says ``refused = 1`` (PettingZoo's seed test
samples actions without the mask); :meth:`AttackCore.begin` raises ``ValueError`` instead when
``strict``.

:class:`AttackCore` holds this logic vectorised over the B fences of a
:class:`~fence_env.engine.FenceEngine` (used by the PettingZoo env with B = 1 and by the
attacker training with many fences), :class:`AdversarialFenceEnv` is the PettingZoo env.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from numpy.typing import ArrayLike, NDArray

from analytic.errors import CallOrderError, ParameterError
from analytic.model import FloatArray, IntArray, check_int, state_parts
from analytic.objectives import long_run_frequencies
from fence_env.engine import FenceEngine, IntruderRecord
from fence_env.patrol import AgentID, FencePatrolEnv, check_action_keys
from fence_env.render import render_frame

#: the name of the intruder agent
INTRUDER_AGENT: AgentID = "intruder_0"
#: what the intruder agent observes
INTRUDER_VIEWS: tuple[str, ...] = ("full", "blind")
#: how the robots start an episode of the intruder-agent env
PATROL_STARTS: tuple[str, ...] = ("stationary", "fixed")
#: the spaces of the intruder-agent env (see :class:`AdversarialFenceEnv`, "Layouts")
LAYOUTS: tuple[str, ...] = ("dict", "box", "padded")
#: action of the intruder agent that waits
WAIT = 0


def check_layout(layout: object) -> str:
    """``layout`` if it is one of :data:`LAYOUTS`, else :class:`ParameterError`."""
    if not isinstance(layout, str) or layout not in LAYOUTS:
        raise ParameterError("layout", f"layout must be one of {LAYOUTS}, got {layout!r}")
    return layout


def check_view(view: object) -> str:
    """``view`` if it is one of :data:`INTRUDER_VIEWS`, else :class:`ParameterError`."""
    if not isinstance(view, str) or view not in INTRUDER_VIEWS:
        raise ParameterError("intruder_view",
                             f"intruder_view must be one of {INTRUDER_VIEWS}, got {view!r}")
    return view


def observation_length(view: str, num_robots: int, robot_obs: int, t: int) -> int:
    """Length of the intruder's ``observation`` vector.

    ``"full"``: every robot's one-hot state (``num_robots * robot_obs``) and one flag, an attack
    under way. ``"blind"``: one-hot of the steps since its last attack ended, capped at t
    below (``t`` entries), and the same flag.
    """
    return num_robots * robot_obs + 1 if view == "full" else t + 1


@dataclass
class AttackOutcome:
    """What the intruder agent's attacks did in one step of every fence.

    Attributes
    ----------
    started : ndarray, bool, shape (B,)
        An attack began (its time 0 is the time before the step).
    detected, penetrated : ndarray, bool, shape (B,)
        The attack was detected / completed its penetration at this step.
    segment : ndarray, int64, shape (B,)
        Global segment of the current (or last) attack of each fence.
    """

    started: NDArray[np.bool_]
    detected: NDArray[np.bool_]
    penetrated: NDArray[np.bool_]
    segment: IntArray

    @property
    def reward(self) -> FloatArray:
        """The intruder's reward, +1 per penetration and -1 per detection, float64 (B,)."""
        return self.penetrated.astype(np.float64) - self.detected.astype(np.float64)


class AttackCore:
    """The intruder agent's attacks in each of the B fences of an engine.

    Parameters
    ----------
    engine : FenceEngine
        Its scripted intruders should be off (``attack_rate = 0``).
    view : {"full", "blind"}
    max_cycles : int or None
        Episode length; attacks that could not finish by then are masked. None: no limit.

    Attributes
    ----------
    active : ndarray, bool, (B,)
        An attack is under way (for the blind view: its window has not ended).
    segment, start, end : ndarray, int64, (B,)
        Segment and time 0 of the current or last attack; ``end`` is the time the last attack
        ended (0 before the first).
    caught : ndarray, bool, (B,)
        Blind view: the current attack's intruder was already detected (its window still runs).
    """

    def __init__(self, engine: FenceEngine, view: str, max_cycles: int | None) -> None:
        self.engine = engine
        self.view = check_view(view)
        self.max_cycles = None if max_cycles is None else check_int("max_cycles", max_cycles)
        b = engine.num_envs
        self.num_segments = engine.model.num_segments
        self.active = np.zeros(b, dtype=bool)
        self.caught = np.zeros(b, dtype=bool)
        self.segment: IntArray = np.zeros(b, dtype=np.int64)
        self.start: IntArray = np.zeros(b, dtype=np.int64)
        self.end: IntArray = np.zeros(b, dtype=np.int64)
        self.start_states: IntArray = np.zeros((b, engine.num_robots, 3), dtype=np.int64)
        self.refused = np.zeros(b, dtype=bool)
        self.observation_size = observation_length(view, engine.num_robots,
                                                   engine.observation_size, engine.t)

    def reset(self, rows: IntArray | None = None) -> None:
        """No attack under way, and the last one 'ended' at time 0, in ``rows`` (default all)."""
        sel: slice | IntArray = slice(None) if rows is None else rows
        self.active[sel] = False
        self.caught[sel] = False
        self.end[sel] = 0

    # ------------------------------------------------------------------ what the agent sees
    def masks(self) -> NDArray[np.bool_]:
        """Allowed actions, bool (B, N + 1): waiting always; attacks as the module says."""
        eng = self.engine
        b, n = eng.num_envs, self.num_segments
        mask = np.zeros((b, n + 1), dtype=bool)
        mask[:, WAIT] = True
        free = ~self.active
        if self.max_cycles is not None:
            free &= eng.time + (eng.t - 1) <= self.max_cycles
        if self.view == "full":
            occupied = np.zeros((b, n), dtype=bool)
            # each robot's global segment: its territory's first segment plus its position
            # (on the paper's layout the first segments are 0, d, 2d, ...)
            occupied[np.arange(b)[:, None], eng.first[None, :] + eng.pos] = True
            mask[:, 1:] = free[:, None] & ~occupied
        else:
            mask[:, 1:] = free[:, None]
        return mask

    def observations(self) -> NDArray[np.float32]:
        """The intruder's observation vector of each fence, float32 (B, observation_size)."""
        eng = self.engine
        b = eng.num_envs
        out = np.zeros((b, self.observation_size), dtype=np.float32)
        out[:, -1] = self.active
        if self.view == "full":
            out[:, :-1] = eng.observations().reshape(b, -1)
        else:
            since = np.minimum(eng.time - self.end, eng.t - 1)
            idle = ~self.active
            out[np.flatnonzero(idle), since[idle]] = 1.0
        return out

    # ------------------------------------------------------------------ dynamics
    def begin(self, action: ArrayLike, rng: np.random.Generator, strict: bool = True
              ) -> AttackOutcome:
        """Start the attacks chosen at the current time and run their time-0 checks.

        Parameters
        ----------
        action : int array_like, shape (B,)
            0 waits, 1 + g attacks global segment g; must be allowed by :meth:`masks`.
        rng : numpy.random.Generator
        strict : bool
            True: a masked action raises ``ValueError``; False: it waits instead (and
            :attr:`refused` marks the fences where that happened).

        Raises
        ------
        ValueError
            For an action outside 0..N, or (``strict``) one the mask forbids.
        """
        eng = self.engine
        b, n = eng.num_envs, self.num_segments
        act = np.asarray(action)
        if act.shape != (b,) or act.dtype.kind not in "iu" or act.min() < 0 or act.max() > n:
            raise ValueError(f"intruder actions must be {b} integers in 0..{n}, got {action!r}")
        act = act.astype(np.int64)
        allowed = self.masks()[np.arange(b), act]
        if strict and not allowed.all():
            bad = int(np.flatnonzero(~allowed)[0])
            why = ("an attack is under way" if self.active[bad] else
                   "the attack could not finish before the episode ends"
                   if self.max_cycles is not None
                   and eng.time[bad] + eng.t - 1 > self.max_cycles else
                   "a robot occupies that segment")
            raise ValueError(f"intruder action {int(act[bad])} is masked ({why}); "
                             f"see the observation's action_mask")
        self.refused = ~allowed
        act = np.where(allowed, act, WAIT)
        started = act > WAIT
        self.segment[started] = act[started] - 1
        self.start[started] = eng.time[started]
        self.active |= started
        self.caught[started] = False
        if eng.record and started.any():
            self.start_states[started] = eng.states()[started]
        return self._check(started, rng, started)

    def advance(self, rng: np.random.Generator) -> AttackOutcome:
        """Check the attacks under way at the engine's current time (call after it stepped)."""
        return self._check(self.active.copy(), rng, np.zeros(self.engine.num_envs, dtype=bool))

    def _check(self, rows: NDArray[np.bool_], rng: np.random.Generator,
               started: NDArray[np.bool_]) -> AttackOutcome:
        eng = self.engine
        now = eng.time
        detected = eng.detect(self.segment, rows & ~self.caught, rng)
        last = self.start + (eng.t - 1)
        penetrated = rows & ~self.caught & ~detected & (now >= last)
        if self.view == "full":
            finished = detected | penetrated
        else:  # the blind intruder stays busy for its whole window
            self.caught |= detected
            finished = rows & (now >= last)
        self.active &= ~finished
        self.end[finished] = now[finished]
        return AttackOutcome(started, detected, penetrated, self.segment.copy())


def combine(first: AttackOutcome, second: AttackOutcome) -> AttackOutcome:
    """The outcome of a step from its time-0 checks (``first``) and its later checks."""
    return AttackOutcome(first.started, first.detected | second.detected,
                         first.penetrated | second.penetrated, second.segment)


def stationary_starts(engine: FenceEngine, rng: np.random.Generator, count: int) -> IntArray:
    """Robot states drawn from the long-run frequencies of the engine's defender policy.

    Returns
    -------
    ndarray, int64, shape (count, k, 3)
        Independent draws, one per robot; frequencies of the patrol from (0, +1, free). On the
        engine's team paths (territories, sensing, a table per robot) each robot's own
        frequencies on its territory with its own table.
    """
    if engine.team:
        model = engine.model
        out = np.zeros((count, engine.num_robots, 3), dtype=np.int64)
        for r, (policy, d_r) in enumerate(zip(engine.defender_policies, engine.lengths,
                                              strict=True)):
            freq = long_run_frequencies(d_r, model.tau, policy, model.topology)
            flat = rng.choice(freq.size, size=count, p=freq.reshape(-1))
            out[:, r] = np.stack(state_parts(flat, model.tau), axis=-1)
        return out
    sec = engine.model.section
    freq = long_run_frequencies(sec.d, sec.tau, engine.defender_policy, sec.topology)
    flat = rng.choice(freq.size, size=(count, engine.num_robots), p=freq.reshape(-1))
    pos, h, c = state_parts(flat, sec.tau)  # the turn axis has max(tau, 1) entries
    return np.stack([pos, h, c], axis=-1).astype(np.int64)


class _RenderView:
    """The engine as the renderer sees it, with the intruder agent's attack as its one intruder."""

    def __init__(self, engine: FenceEngine, core: AttackCore, last: AttackOutcome) -> None:
        self._engine = engine
        seg = core.segment[:, None]
        self.intruder_segment = seg
        self.intruder_active = (core.active & ~core.caught)[:, None]
        self.last_detected = last.detected[:, None]
        self.last_penetrated = last.penetrated[:, None]

    def __getattr__(self, name: str) -> Any:
        return getattr(self._engine, name)


class AdversarialFenceEnv(FencePatrolEnv):
    """The fence-patrol env with the intruder as the agent ``intruder_0`` beside the robots.

    Made by ``fence_env.parallel_env(intruder="agent", intruder_view=..., ...)``; every other
    argument is that of :class:`~fence_env.patrol.FencePatrolEnv` (``attack_rate`` is not used:
    the agent decides when to attack). The semantics are in :mod:`fence_env.adversary`.

    ## Intruder action space

    ``Discrete(N + 1)``: 0 waits, ``1 + g`` starts a penetration of global segment g. A masked
    action is a no-op: the intruder waits and ``infos["intruder_0"]["refused"]`` is 1.

    ## Intruder observation

    A float32 vector of length L in [0, 1]:

    | view | vector | L |
    |---|---|---|
    | ``"full"`` | every robot's one-hot state, robot by robot; the flag | k (d + 2 + m) + 1 |
    | ``"blind"`` | one-hot of min(steps since its last attack ended, t - 1); the flag | t + 1 |

    with m = max(tau, 1). The robots' states are encoded as they see their own; the flag is 1.0
    while an attack is under way (the blind clock is all zeros then); before its first attack
    the blind clock counts from time 0.

    Its action mask, int8 (N + 1,): 1 for allowed actions; waiting is always allowed; attacks
    are masked while one is under way, when they could not finish before truncation, and
    (``"full"`` only) on segments a robot occupies.

    ## Layouts (``layout``)

    Where the observation and the masks go. Each mask is in exactly one place (a library that
    reads masks from both the observation and the info, as TorchRL's ``PettingZooWrapper``
    does, fails on a mask found in both).

    ``"dict"`` (default)
        the intruder observes ``Dict(observation=Box(L), action_mask=Box(N + 1, int8))``
        (PettingZoo's mask convention; RLlib, TorchRL with a group per role or per agent);
        a robot observes what it observes in the scripted-intruder env (``Box(d + 2 +
        max(tau, 1))``, with ``observe="team"`` its own block then every robot's: ``(k + 1)``
        times that), acts in ``Discrete(2)`` and finds its mask in its info.
    ``"box"``
        the intruder observes ``Box(L)`` and finds its mask in its info, as the robots do
        (SuperSuit's ``pad_observations_v0`` and ``pad_action_space_v0``, which take only Box
        and Discrete spaces; TorchRL).
    ``"padded"``
        identical spaces for every agent: ``Dict(observation=Box(M + 1),
        action_mask=Box(N + 1, int8))`` and ``Discrete(N + 1)``, masks in the observations
        (Tianshou's ``PettingZooEnv`` and TorchRL's ``ALL_IN_ONE_GROUP``, which need identical
        spaces).

    ``"padded"``: ``M = max(L, R)`` with R a robot's observation length above; every agent's
    ``observation`` is its own vector, zero-padded to M, then a role flag (1.0 for the intruder,
    0.0 for a robot). A robot's actions are 0 (straight) and 1 (turn); its mask is its 2-entry
    mask followed by N - 1 zeros, and an action 2..N is a no-op (straight, as SuperSuit's
    ``pad_action_space`` treats padded actions) with ``refused = 1`` in its info. Every agent's
    info has the same keys: ``detected``, ``penetrated``, ``TimeLimit.truncated``, ``started``,
    ``under_way``, ``refused`` (a robot's ``started`` and ``under_way`` are always 0: the robots
    are not told about attacks).

    ## Rewards (zero-sum)

    | event | intruder | robots, ``"team"`` | robots, ``"section"`` |
    |---|---|---|---|
    | penetration completed | +1 | -1 each | -1 to the section's robot |
    | intruder detected | -1 | +1 each | +1 to the section's robot |

    In ``"team"`` mode the intruder's reward is minus the team's (shared) reward. In
    ``"section"`` mode "the section's robot" is every robot whose territory holds the segment
    (as in the scripted-intruder env): on the paper's layout the intruder's reward is minus the
    sum of the robots'; where territories overlap each of their robots gets the full -1 / +1,
    and an attack on a segment of no territory concerns no robot.

    ## Starting state

    ``patrol_start="stationary"`` (default): every robot drawn independently from the long-run
    state frequencies of ``defender_policy`` (with territories: its own table's, on its own
    territory; under ``coupling="coordinated"`` the draws are independent all the same, a
    product of the robots' frequencies); ``"fixed"``: (0, +1, free). A ``"start"`` in
    ``reset(options=...)`` overrides both, as in the scripted-intruder env.

    ## Infos

    Fixed keys and shapes, as in the scripted-intruder env. Layouts ``"dict"`` and ``"box"``:
    ``infos["robot_r"]``: ``detected`` and ``penetrated`` (the agent's attack in section r, with
    territories in robot r's territory, was detected / completed at this step, 0 or 1),
    ``TimeLimit.truncated`` and the robot's ``action_mask``. ``infos["intruder_0"]``:
    ``detected``/``penetrated`` anywhere on the fence, ``TimeLimit.truncated``, ``started`` (an
    attack began), ``under_way`` (one is under way after the step) and ``refused`` (its action
    was masked), each 0 or 1, and with ``"box"`` its (N + 1,) ``action_mask``. ``"padded"``: see
    Layouts. The attack that finished at the last step, with the robots' states at its time 0,
    is in :attr:`finished_intruders` (a list of :class:`~fence_env.engine.IntruderRecord`);
    :meth:`action_mask` gives any agent's mask in every layout.
    """

    def __init__(self, *, intruder_view: str = "full", patrol_start: str = "stationary",
                 layout: str = "dict", attack_rate: float | None = None,
                 **kwargs: Any) -> None:
        del attack_rate  # the agent decides when to attack
        view = check_view(intruder_view)
        self.layout = check_layout(layout)
        if patrol_start not in PATROL_STARTS:
            raise ParameterError("patrol_start", f"patrol_start must be one of {PATROL_STARTS}, "
                                                 f"got {patrol_start!r}")
        kwargs.pop("intruder", None)
        super().__init__(intruder="random", attack_rate=0.0, **kwargs)
        self.intruder_view = view
        self.patrol_start = patrol_start
        self.core = AttackCore(self.engine, view, self.max_cycles)
        n = self.model.num_segments
        self.possible_agents = [*self.possible_agents, INTRUDER_AGENT]
        size = self.core.observation_size
        mask_space = spaces.Box(0, 1, (n + 1,), dtype=np.int8)
        observation_spaces: dict[AgentID, spaces.Space[Any]] = dict(self.observation_spaces)
        #: the length of a robot's observation: its own block, with observe="team" followed
        #: by every robot's (the scripted-intruder env's spaces)
        robot_size = int(self.observation_spaces[self.possible_agents[0]].shape[0])
        #: covers[g, r]: segment g lies in robot r's territory (who an attack on g concerns)
        self._covers = self.engine.covers
        if self.layout == "padded":
            self.padded_size = max(size, robot_size)
            padded = spaces.Dict({
                "observation": spaces.Box(0.0, 1.0, (self.padded_size + 1,), dtype=np.float32),
                "action_mask": mask_space})
            observation_spaces = dict.fromkeys(self.possible_agents, padded)
            self.action_spaces = dict.fromkeys(self.possible_agents, spaces.Discrete(n + 1))
        else:
            box = spaces.Box(0.0, 1.0, (size,), dtype=np.float32)
            observation_spaces[INTRUDER_AGENT] = (
                spaces.Dict({"observation": box, "action_mask": mask_space})
                if self.layout == "dict" else box)
            self.action_spaces[INTRUDER_AGENT] = spaces.Discrete(n + 1)
        self.observation_spaces = observation_spaces  # type: ignore[assignment]
        robots_state = int(np.prod(self.state_space.shape))
        self.state_space = spaces.Box(0.0, 1.0, (robots_state + 1,), dtype=np.float32)
        self._last = self._no_outcome()
        self._robots_refused = np.zeros(self.model.num_robots, dtype=bool)
        self.last_records: list[IntruderRecord] = []

    def _no_outcome(self) -> AttackOutcome:
        no = np.zeros(1, dtype=bool)
        return AttackOutcome(no, no.copy(), no.copy(), np.zeros(1, dtype=np.int64))

    @property
    def robots(self) -> list[AgentID]:
        """The robot agents, in order."""
        return [a for a in self.possible_agents if a != INTRUDER_AGENT]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[AgentID, Any], dict[AgentID, dict[str, Any]]]:
        if seed is not None or self._rng is None:
            self._rng, _ = seeding.np_random(seed)
        start = None if options is None else options.get("start")
        if start is None and self.patrol_start == "stationary":
            start = stationary_starts(self.engine, self._rng, 1)[0]
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"options must be a dict or None, got {options!r}")
        self.engine.reset(self._rng, start=start)
        self.core.reset()
        self._last = self._no_outcome()
        self._robots_refused[:] = False
        self.agents = self.possible_agents[:]
        self.num_cycles = 0
        if self.render_mode == "human":
            self.render()
        return self._observations(), self._all_infos(self._last, truncated=False)

    def step(self, actions: dict[AgentID, Any]) -> tuple[
            dict[AgentID, Any], dict[AgentID, float], dict[AgentID, bool],
            dict[AgentID, bool], dict[AgentID, dict[str, Any]]]:
        if not self.agents:
            raise CallOrderError("actions", "step() called on a finished episode; call reset() "
                                            "first")
        check_action_keys(actions, self.agents)
        raw = [actions[a] for a in self.robots]
        # padded: a robot's actions 2..N (its action space is the intruder's) are no-ops
        top = self.model.num_segments if self.layout == "padded" else 1
        try:
            valid = all(a == 0 or a == 1 or (top > 1 and int(a) == a and 1 < a <= top)
                        for a in raw)
        except (ValueError, TypeError):
            valid = False
        if not valid:
            allowed = "0 (straight) or 1 (turn)" + (f", or 2..{top} (no-ops)" if top > 1 else "")
            raise ValueError(f"robot actions must be {allowed}, got {actions!r}")
        self._robots_refused = np.array([not (a == 0 or a == 1) for a in raw], dtype=bool)
        turns = np.array([a == 1 for a in raw], dtype=bool).reshape(1, -1)
        attack = actions[INTRUDER_AGENT]
        try:
            attack_arr = np.asarray([attack]).reshape(1)
        except (ValueError, TypeError):
            raise ValueError(f"the intruder's action must be one integer, got {attack!r}"
                             ) from None
        rng = cast(np.random.Generator, self._rng)
        first = self.core.begin(attack_arr, rng, strict=False)
        self.engine.step(turns, rng)
        outcome = combine(first, self.core.advance(rng))
        self._last = outcome
        self.num_cycles += 1
        truncated = self.num_cycles >= self.max_cycles
        agents = self.agents
        rewards = self._rewards(outcome)
        observations = self._observations()
        infos = self._all_infos(outcome, truncated)
        terminations = dict.fromkeys(agents, False)
        truncations = dict.fromkeys(agents, truncated)
        if truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _rewards(self, outcome: AttackOutcome) -> dict[AgentID, float]:
        r = float(outcome.reward[0])
        k = self.model.num_robots
        robot_rewards = np.full(k, 0.0 - r) + 0.0  # + 0.0: no negative zeros
        if self.engine.reward_mode == "section":  # every robot whose territory holds it
            robot_rewards = np.where(self._covers[int(outcome.segment[0])], 0.0 - r, 0.0) + 0.0
        rewards = {agent: float(robot_rewards[i]) for i, agent in enumerate(self.robots)}
        rewards[INTRUDER_AGENT] = r
        return rewards

    def _record(self, outcome: AttackOutcome) -> list[IntruderRecord]:
        """The attack that finished at this step as the engine's record (empty list if none)."""
        det, pen = bool(outcome.detected[0]), bool(outcome.penetrated[0])
        if not (det or pen):
            return []
        seg = int(outcome.segment[0])
        now = int(self.engine.time[0])
        return [IntruderRecord(
            arrival_time=int(self.core.start[0]), segment=seg, robot=int(self.engine.owner(seg)),
            states=tuple((int(p), int(h), int(c))
                         for p, h, c in self.core.start_states[0].tolist()),
            detected=det, detection_time=now if det else None, end_time=now)]

    def _robot_vectors(self) -> list[NDArray[np.float32]]:
        """Every robot's observation vector, as the scripted-intruder env's: its own block, and
        with ``observe="team"`` every robot's block after it."""
        own = self.engine.observations()[0]
        if self.observe != "team":
            return list(own)
        team = own.reshape(-1)
        return [np.concatenate([own[r], team]) for r in range(own.shape[0])]

    def _robot_masks(self) -> NDArray[np.int8]:
        """Every robot's (2,) action mask now, int8 (k, 2)."""
        return np.asarray(self.action_masks(self.engine.state[0]), dtype=np.int8)

    def _observations(self, state: NDArray[np.int64] | None = None) -> dict[AgentID, Any]:
        robots = self._robot_vectors()
        mine = self.core.observations()[0]
        if self.layout == "padded":
            return {agent: {"observation": self._padded(vector, agent == INTRUDER_AGENT),
                            "action_mask": self.action_mask(agent)}
                    for agent, vector in zip(self.possible_agents, [*robots, mine],
                                             strict=True)}
        obs: dict[AgentID, Any] = {agent: robots[r] for r, agent in enumerate(self.robots)}
        obs[INTRUDER_AGENT] = ({"observation": mine, "action_mask": self.action_mask()}
                               if self.layout == "dict" else mine)
        return obs

    def _padded(self, vector: NDArray[np.float32], intruder: bool) -> NDArray[np.float32]:
        """``vector`` zero-padded to the padded length, then the role flag."""
        out = np.zeros(self.padded_size + 1, dtype=np.float32)
        out[:vector.size] = vector
        out[-1] = float(intruder)
        return out

    def _all_infos(self, outcome: AttackOutcome, truncated: bool
                   ) -> dict[AgentID, dict[str, Any]]:
        self.last_records = self._record(outcome)
        det, pen = int(outcome.detected[0]), int(outcome.penetrated[0])
        concerned = self._covers[int(outcome.segment[0])]  # (k,): territories holding it
        masks = self._robot_masks()
        padded = self.layout == "padded"
        infos: dict[AgentID, dict[str, Any]] = {}
        for r, agent in enumerate(self.robots):
            info: dict[str, Any] = {"detected": det if concerned[r] else 0,
                                    "penetrated": pen if concerned[r] else 0,
                                    "TimeLimit.truncated": truncated}
            if padded:  # the intruder's keys; the robots are not told about attacks
                info.update(started=0, under_way=0, refused=int(self._robots_refused[r]))
            else:
                info["action_mask"] = masks[r]
            infos[agent] = info
        mine: dict[str, Any] = {"detected": det, "penetrated": pen,
                                "TimeLimit.truncated": truncated}
        if self.layout == "box":
            mine["action_mask"] = self.action_mask()
        mine.update(started=int(outcome.started[0]), under_way=int(self.core.active[0]),
                    refused=int(self.core.refused[0]))
        infos[INTRUDER_AGENT] = mine
        return infos

    @property
    def finished_intruders(self) -> list[IntruderRecord]:
        """The agent's attack that finished at the last step, as a one-record list (or empty).

        Always available here (``record_intruders`` is not needed).
        """
        return list(self.last_records)

    def action_mask(self, agent: AgentID = INTRUDER_AGENT) -> NDArray[np.int8]:
        """The mask of ``agent`` now, int8, in every layout.

        The intruder: its allowed actions (N + 1,). A robot: the mask of its info, (2,), where
        1 marks an action worth choosing now (both are legal); with ``layout="padded"`` followed
        by N - 1 zeros, (N + 1,).
        """
        if agent == INTRUDER_AGENT:
            return self.core.masks()[0].astype(np.int8)
        if agent not in self.possible_agents:
            raise ValueError(f"agent must be one of {self.possible_agents}, got {agent!r}")
        mask = self._robot_masks()[self.robots.index(agent)]
        if self.layout == "padded":
            mask = np.concatenate([mask, np.zeros(self.model.num_segments - 1, dtype=np.int8)])
        return np.asarray(mask, dtype=np.int8)

    def render(self) -> str | NDArray[np.uint8] | None:
        view = _RenderView(self.engine, self.core, self._last)
        return render_frame(cast(FenceEngine, view), self.render_mode)

    def state(self) -> NDArray[np.float32]:
        """Every robot's observation concatenated, then 1.0 while an attack is under way."""
        return np.concatenate([super().state(),
                               np.asarray([self.core.active[0]], dtype=np.float32)])
