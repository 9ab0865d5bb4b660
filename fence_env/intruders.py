"""Intruder models: how an arriving intruder picks the segment it tries to cross.

Every intruder but the blind one chooses among the segments that no robot occupies at the moment
it chooses (docs/model.md, Intruders); the blind intruder never sees the robots and may pick any
segment (a robot standing in it is simply a visit at its time 0). The engine calls
:meth:`Intruder.bind` whenever the defenders' policy changes (with the exact ppd table of that
policy) and :meth:`Intruder.choose` for every fence in which an intruder arrives at the current
step. The protocol, its optional hooks and the base class are in :mod:`fence_env.intruder_base`;
the models are registered by name in :data:`INTRUDER_REGISTRY` at the end of this module.

Segments are *global* indices ``0..N-1``; robot ``r`` owns ``r*d .. r*d + d - 1``. A joint state is
an int array ``(k, 3)`` of ``(pos, h, c)`` rows, ``pos`` local to the robot's section.

Territories and sensing (a model that is not the paper's partition, ``model.is_partition``
False), or one table per robot: ``bind`` receives a tuple of k policies ``(d_r, 2)`` and an
empty table, ``pos`` is local to the robot's territory, and a segment is occupied when some
robot stands on it. The random intruder picks uniformly among the unoccupied segments of the
whole fence; the full-knowledge intruder picks by the team's exact ppd
(:func:`analytic.team_ppd` of the joint state, computed once per joint state it meets); the
timed one strikes where that ppd is at the team's ``strong`` value (infinite patience only);
the partial-knowledge and blind ones use the team's long-run average ppd. Under independent
draws these values come by structure (:mod:`analytic.structured`), exact for any team size.

A *joint policy* (robots that see each other: each robot's straight-probability read from the
whole joint state) has no per-robot table. ``set_joint_policy(states, straight)`` tells the
full-knowledge, timed, partial-knowledge and blind intruders the policy itself, and they use its
exact values on the joint chain (:func:`joint_knowledge`, the chain built once): the ppd of every
joint state, the ``strong`` value and the weakest recurrent joint states the timed intruder
strikes in, the long-run average ppd. The MARL trainer tells them after every update of a
team-observing run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from analytic.errors import ParameterError
from analytic.model import FenceModel, FloatArray, IntArray, SectionModel, turn_axis
from fence_env.intruder_base import (
    TIE_TOLERANCE,
    TIMED_TOLERANCE,
    Intruder,
    IntruderBase,
    IntruderHooks,
    IntruderRegistry,
    IntruderSpec,
    IntruderTraits,
    TeamValuesIntruder,
    WatchingIntruder,
    argmin_uniform,
    flat_states,
    intruder_traits,
    masked_state_table,
)

if TYPE_CHECKING:
    from analytic.objectives import PolicyChain

__all__ = [
    "INTRUDER_NAMES",
    "INTRUDER_REGISTRY",
    "TIE_TOLERANCE",
    "BlindIntruder",
    "FullKnowledgeIntruder",
    "FullKnowledgeTimedIntruder",
    "Intruder",
    "IntruderBase",
    "IntruderHooks",
    "IntruderRegistry",
    "IntruderSpec",
    "IntruderTraits",
    "JointKnowledge",
    "PartialKnowledgeIntruder",
    "RandomIntruder",
    "TeamValuesIntruder",
    "WatchingIntruder",
    "intruder_traits",
    "joint_knowledge",
    "make_intruder",
    "partial_knowledge_share",
    "register_intruder",
]

# the names these helpers had when they lived here (tests and benchmarks import some)
_BoundIntruder = IntruderBase
_argmin_uniform = argmin_uniform
_masked_state_table = masked_state_table
_flat_states = flat_states


class RandomIntruder(IntruderBase):
    """The paper's weak adversary: a segment uniformly at random among the unoccupied ones."""

    name = "random"
    #: it never reads the ppd table, so the engine does not build one (it may be large)
    uses_ppd = False
    team_models = True

    def choose(self, states: IntArray, rng: np.random.Generator) -> IntArray:
        model = self._require_model()
        if self.team:  # uniform over the unoccupied segments of the fence
            free = ~self._occupied(np.asarray(states, dtype=np.int64))
            keys = np.where(free, rng.random(free.shape), -1.0)
            choice = np.argmax(keys, axis=1).astype(np.int64)
            choice[~free.any(axis=1)] = -1
            return choice
        k, d = model.num_robots, model.section_length
        m = states.shape[0]
        if d == 1:  # every segment is occupied
            return np.full(m, -1, dtype=np.int64)
        # Every section has d - 1 free segments: a uniform section, then a uniform free one in it.
        draw = rng.integers(0, k * (d - 1), size=m)
        robot, rank = np.divmod(draw, d - 1)
        occupied = states[np.arange(m), robot, 0]
        local = rank + (rank >= occupied)
        return (robot * d + local).astype(np.int64)


class FullKnowledgeIntruder(IntruderBase):
    """The paper's strong adversary: sees the joint state, picks a segment of minimal ppd.

    ppd comes from the exact table of the defenders' policy; ties are broken uniformly at random.
    """

    name = "full_knowledge"
    team_models = True

    def _on_bind(self) -> None:
        assert self.model is not None and self.table is not None
        if self.team:
            #: joint state (flat tuple) -> the team's ppd of every segment
            self._team_cache: dict[tuple[int, ...], FloatArray] = {}
            #: the set_team_values entries as sorted codes, radix and values (or None)
            self._given: tuple[IntArray, IntArray, FloatArray] | None = None
            #: the paper's layout with a table per robot: each section's ppd is its robot's
            #: own (k, states, d), a lookup instead of analytic.team_ppd per joint state
            self._section_rows: FloatArray | None = None
            #: analytic.team_ppd vectorised over joint states (territories, sensing on the line)
            self._team_ppd: _TeamPpd | None = None
            if self.model.topology == "line" and not self.model.is_partition:
                self._team_ppd = _TeamPpd(self.model, self.policies)
            if self.model.is_partition:
                from analytic.ppd import ppd_table

                m = self.model
                self._section_rows = np.stack([masked_state_table(m, ppd_table(
                    m.section_length, m.penetration_time, m.tau, m.p_detect, q, m.topology))
                    for q in self.policies])
            return
        self._rows = masked_state_table(self.model, self.table)

    def fence_values(self, states: IntArray) -> FloatArray:
        """ppd of every segment given each joint state, ``inf`` at occupied segments.

        Parameters
        ----------
        states : ndarray, int, shape (m, k, 3)

        Returns
        -------
        ndarray, float64, shape (m, N)
        """
        model = self._require_model()
        if self.team:
            return self._team_values(np.asarray(states, dtype=np.int64))
        flat = flat_states(np.asarray(states, dtype=np.int64), model.tau)
        return self._rows[flat].reshape(flat.shape[0], model.num_segments)

    def set_team_values(self, states: IntArray, values: FloatArray) -> None:
        """Give the team's ppd in some joint states instead of computing it from the bound
        per-robot tables: for a joint policy (robots that see each other), whose ppd per joint
        state (:func:`analytic.team_optimize.joint_policy_ppd`) no per-robot table describes.
        Other joint states keep the per-robot computation; the next :meth:`bind` forgets them.

        Parameters
        ----------
        states : ndarray, int, shape (n, k, 3)
        values : ndarray, float64, shape (n, N)
        """
        model = self._require_model()
        states = np.asarray(states, dtype=np.int64)
        values = np.asarray(values, dtype=np.float64)
        if not self.team:
            raise ParameterError("states", "set_team_values is for territories or sensing "
                                           "(team models)")
        k, n_seg = model.num_robots, model.num_segments
        if states.ndim != 3 or states.shape[1:] != (k, 3) \
                or values.shape != (states.shape[0], n_seg):
            raise ParameterError("values", f"states (n, {k}, 3) and values (n, {n_seg}) "
                                           f"expected, got {states.shape} and {values.shape}")
        for joint, row in zip(states.reshape(states.shape[0], -1).tolist(), values,
                              strict=True):
            self._team_cache[tuple(joint)] = row.copy()
        self._given = self._given_lookup(model)

    def set_joint_policy(self, states: IntArray, straight: ArrayLike) -> JointKnowledge:
        """Know a joint policy exactly: its ppd in every joint state it is defined on
        (:func:`joint_knowledge`, given as by :meth:`set_team_values`); the next :meth:`bind`
        forgets it.

        Parameters
        ----------
        states : ndarray, int, shape (n, k, 3)
            The joint states of the policy (:func:`analytic.joint.joint_states`, every robot
            starting at ``(0, 0, 0)``).
        straight : array_like, shape (n, k)
            Each robot's straight-probability in each of them.

        Returns
        -------
        JointKnowledge
        """
        knowledge = _told_joint_policy(self, states, straight, None, average=False)
        self.set_team_values(knowledge.states, knowledge.ppd)
        return knowledge

    def _given_lookup(self, model: FenceModel) -> tuple[IntArray, IntArray, FloatArray] | None:
        """The given joint states as sorted codes (a joint state's flat states in base
        ``max_r 2 d_r width``), their rows and values, for vectorised lookups; None where the
        codes would not fit in int64 (the dictionary is used then)."""
        width = turn_axis(model.tau)
        base = 2 * max(model.territory_lengths) * width
        k = model.num_robots
        if base ** k >= 2 ** 62 or not self._team_cache:
            return None
        keys = np.array(list(self._team_cache), dtype=np.int64).reshape(-1, k, 3)
        radix = base ** np.arange(k, dtype=np.int64)
        codes = flat_states(keys, model.tau) @ radix
        order = np.argsort(codes)
        return codes[order], radix, np.stack(list(self._team_cache.values()))[order]

    def _team_values(self, states: IntArray) -> FloatArray:
        """Team models: ``analytic.team_ppd`` of each joint state (cached), inf where occupied."""
        from analytic.team import team_ppd

        model = self._require_model()
        out = np.empty((states.shape[0], model.num_segments))
        rows = self._section_rows
        if rows is not None:
            flat = flat_states(states, model.tau)  # (m, k)
            out[:] = rows[np.arange(model.num_robots)[None, :], flat].reshape(out.shape)
        fast = self._team_ppd
        if fast is not None:
            out[:] = fast(flat_states(states, model.tau))
        given = self._given if rows is not None or fast is not None else None
        if given is not None:  # the values set_team_values gave, looked up by code
            codes, radix, given_values = given
            code = flat_states(states, model.tau) @ radix
            where = np.minimum(np.searchsorted(codes, code), codes.size - 1)
            found = codes[where] == code
            out[found] = given_values[where[found]]
        for i, joint in enumerate(states.tolist() if (rows is None and fast is None)
                                  or (self._team_cache and given is None) else ()):
            key = tuple(v for row in joint for v in row)
            values = self._team_cache.get(key)
            if values is None and (rows is not None or fast is not None):
                continue
            if values is None:
                values = np.asarray(team_ppd(model, list(self.policies),
                                             [tuple(row) for row in joint]), dtype=np.float64)
                self._team_cache[key] = values
            out[i] = values
        out[self._occupied(states)] = np.inf
        return out

    def choose(self, states: IntArray, rng: np.random.Generator) -> IntArray:
        return argmin_uniform(self.fence_values(states), rng)


class _TeamPpd:
    """:func:`analytic.team.team_ppd` of many joint states at once (the line's team models).

    Built once per bound policy: each robot's single-robot ppd table, and for every group of
    segments sensed by several robots under the shared draw the ppd table on their product
    space (what ``team_ppd`` builds again for every joint state). A batch of joint states is
    then array lookups: ``1 - prod_r (1 - ppd^r_j(s_r))`` under independent draws, a row of
    the group's table under the shared one. The same numbers as ``team_ppd``
    (tests/test_marl_scale.py).
    """

    def __init__(self, model: FenceModel, policies: tuple[FloatArray, ...]) -> None:
        from analytic.team import (
            _groups,
            _robot_chains,
            _segment_ppd,
            _sensers,
            _strides,
            team_policies,
        )

        robots = _robot_chains(model, team_policies(model, list(policies)))
        self.num_segments = model.num_segments
        self.parts: list[tuple[IntArray, IntArray, list[FloatArray], FloatArray | None,
                               IntArray | None]] = []
        for sensers, columns in _groups(_sensers(robots)).items():
            if not sensers:
                continue
            who = np.asarray(sensers, dtype=np.int64)
            if len(sensers) == 1 or model.coupling == "independent":
                self.parts.append((who, columns, [robots[r].table[:, columns] for r in sensers],
                                   None, None))
                continue
            joint = _segment_ppd(robots, model, sensers, columns)
            self.parts.append((who, columns, [], joint, _strides([robots[r].n for r in sensers])))

    def __call__(self, flat: IntArray) -> FloatArray:
        """ppd ``(m, N)`` of the joint flat states ``flat`` ``(m, k)`` (occupied ones too)."""
        out = np.zeros((flat.shape[0], self.num_segments))
        for who, columns, tables, joint, strides in self.parts:
            if joint is None:
                if len(tables) == 1:
                    out[:, columns] = tables[0][flat[:, who[0]]]
                    continue
                miss = np.ones((flat.shape[0], columns.size))
                for r, table in zip(who.tolist(), tables, strict=True):
                    miss *= 1.0 - table[flat[:, r]]
                out[:, columns] = 1.0 - miss
                continue
            assert strides is not None
            out[:, columns] = joint[flat[:, who] @ strides]
        return out


@dataclass(frozen=True)
class JointKnowledge:
    """What the knowledge-based intruders know of a joint policy, exactly (docs/model.md).

    A joint policy gives each robot a straight-probability per joint state (the robots see
    each other), drawn independently given it; no per-robot table describes its ppd. These
    are its exact values on the joint chain (:mod:`analytic.joint`), the chain built once.

    Attributes
    ----------
    states : ndarray, int64, shape (n, k, 3)
        The joint states the policy is defined on (:func:`analytic.joint.joint_states`).
    ppd : ndarray, float64, shape (n, N)
        The team's ppd of every segment in every joint state (occupied ones included).
    recurrent : ndarray, bool, shape (n,)
        The joint states of the closed classes reachable from the start.
    strong : float
        The ``strong`` value: the least strong value over the recurrent joint states
        (:func:`analytic.joint.joint_policy_value` with ``"strong"``).
    average_ppd : ndarray, float64, shape (N,), or None
        ``sum_S pi(S) ppd_j(S)`` over the long-run frequencies (its minimum is the ``blind``
        value); None unless asked for (it needs the chain's stationary law, the costly part).
    frequencies : ndarray, float64, shape (n,), or None
        The long-run frequency ``pi(S)`` of every joint state from the start (0 at transient
        ones); None unless the average was asked for.
    """

    states: IntArray
    ppd: FloatArray
    recurrent: NDArray[np.bool_]
    strong: float
    average_ppd: FloatArray | None = None
    frequencies: FloatArray | None = None


def joint_knowledge(model: FenceModel, straight: ArrayLike, start: object = None,
                    average: bool = False) -> JointKnowledge:
    """The exact :class:`JointKnowledge` of a joint policy.

    Parameters
    ----------
    model : FenceModel
    straight : array_like, shape (n, k)
        Each robot's straight-probability in each joint state of
        :func:`analytic.joint.joint_states` for ``start`` (1 where it has no choice).
    start : sequence of k triples, optional
        The joint start (default every robot at ``(0, 0, 0)``).
    average : bool
        Also the long-run frequencies and the average ppd of every segment (the blind
        intruder's knowledge).

    Raises
    ------
    ParameterError
        Naming ``joint_policy`` for a table of another shape or not probabilities, or
        ``num_robots`` for a joint chain too large (:mod:`analytic.joint`).
    """
    # analytic.joint's chain, built once for all of these (its public functions each build
    # and solve it again)
    from analytic.joint import (
        _closed_frequencies,
        _joint_policy_chain,
        _joint_state_triples,
        _ppd,
    )

    joint, prob = _joint_policy_chain(model, straight, start)
    ppd = _ppd(joint, prob)
    mean: FloatArray | None = None
    law: FloatArray | None = None
    if average:
        reachable, closed, freq = _closed_frequencies(joint, prob)
        mean = freq @ ppd[reachable]
        law = np.zeros(joint.n)
        law[reachable] = freq
        recurrent = np.zeros(joint.n, dtype=bool)
        recurrent[reachable[closed]] = True
    else:
        recurrent = _recurrent_rows(joint.succ, prob, joint.start)
    strong_rows = np.where(joint.unoccupied, ppd, np.inf).min(axis=1)
    # every segment occupied: nothing to enter (analytic.joint counts such a state as 1)
    strong_rows = np.where(np.isfinite(strong_rows), strong_rows, 1.0)
    return JointKnowledge(_joint_state_triples(joint), ppd, recurrent,
                          float(strong_rows[recurrent].min()), mean, law)


def _recurrent_rows(succ: IntArray, prob: FloatArray, start: int) -> NDArray[np.bool_]:
    """The states of the closed classes reachable from ``start`` of the chain whose state i
    moves to ``succ[i, g]`` with probability ``prob[i, g]`` (no stationary law needed)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    n = succ.shape[0]
    keep = prob.ravel() > 0
    rows = np.repeat(np.arange(n), succ.shape[1])[keep]
    graph = sp.csr_matrix((np.ones(rows.size), (rows, succ.ravel()[keep])), shape=(n, n))
    reachable = np.sort(breadth_first_order(graph, start, directed=True,
                                            return_predecessors=False))
    sub = graph[reachable][:, reachable].tocoo()
    _, label = connected_components(sub, directed=True, connection="strong")
    leaving = np.unique(label[sub.row[label[sub.row] != label[sub.col]]])
    out = np.zeros(n, dtype=bool)
    out[reachable[~np.isin(label, leaving)]] = True
    return out


def _told_joint_policy(intruder: IntruderBase, states: IntArray, straight: ArrayLike,
                       start: object, average: bool) -> JointKnowledge:
    """The :func:`joint_knowledge` an intruder is told by ``set_joint_policy``, checked: a
    team model (territories, sensing or a table per robot) and ``states`` the policy's joint
    states from ``start``."""
    model = intruder._require_model()
    if not intruder.team:
        raise ParameterError("states", f"set_joint_policy is for territories, sensing or a "
                                       f"table per robot (team models); {intruder!r} is bound "
                                       f"on the paper's layout with one table")
    knowledge = joint_knowledge(model, straight, start, average=average)
    given = np.asarray(states, dtype=np.int64)
    if given.shape != knowledge.states.shape or not np.array_equal(given, knowledge.states):
        raise ParameterError("states", f"states must be the joint policy's joint states "
                                       f"(analytic.joint.joint_states from the start "
                                       f"{start or 'of every robot at (0, 0, 0)'}), shape "
                                       f"{knowledge.states.shape}; got shape {given.shape}")
    return knowledge


class _JointRows:
    """Membership of joint states ``(m, k, 3)`` in a set of them, vectorised (codes over the
    product of the robots' flat state counts, a set of tuples where those would overflow)."""

    def __init__(self, model: FenceModel, states: IntArray) -> None:
        self.tau = model.tau
        self.sizes = tuple(2 * d * turn_axis(model.tau) for d in model.territory_lengths)
        self.wide = float(np.prod(np.array(self.sizes, dtype=np.float64))) >= 2.0 ** 62
        flat = flat_states(states, model.tau)
        if self.wide:
            self.rows = {tuple(row) for row in flat.tolist()}
        else:
            self.codes = np.sort(np.ravel_multi_index(tuple(flat.T), self.sizes))

    def member(self, states: IntArray) -> NDArray[np.bool_]:
        """Which of ``states`` ``(m, k, 3)`` are in the set."""
        flat = flat_states(np.asarray(states, dtype=np.int64), self.tau)
        if self.wide:
            return np.array([tuple(row) in self.rows for row in flat.tolist()], dtype=bool)
        if not self.codes.size:
            return np.zeros(flat.shape[0], dtype=bool)
        code = np.ravel_multi_index(tuple(flat.T), self.sizes)
        where = np.minimum(np.searchsorted(self.codes, code), self.codes.size - 1)
        return np.asarray(self.codes[where] == code)


def recurrent_strong_values(section: SectionModel, policy: FloatArray, table: FloatArray,
                            start: tuple[int, int, int] = (0, 0, 0)
                            ) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Strong value of every section state, and which states are recurrent from ``start``.

    The states the timed intruder chooses among (and the training env's strike starts).

    Parameters
    ----------
    section : SectionModel
    policy : ndarray, float64, shape (d, 2)
        The patrol's straight-probabilities.
    table : ndarray, float64, shape (d, 2, m, d)
        Its ppd table (:func:`analytic.ppd.ppd_table`).
    start : tuple of int
        Start state ``(pos, h, c)`` of the patrol.

    Returns
    -------
    strong : ndarray, float64, shape (d, 2, m)
        ``inf`` where no segment is free (d = 1).
    recurrent : ndarray, bool, shape (d, 2, m)
    """
    from analytic.objectives import recurrent_states, state_values

    strong, _ = state_values(table)
    recurrent = np.asarray(recurrent_states(section.d, section.tau, policy, section.topology,
                                            start)).astype(bool)
    return np.asarray(strong, dtype=np.float64), recurrent


class FullKnowledgeTimedIntruder(FullKnowledgeIntruder):
    """Full knowledge, and it picks its moment: it strikes only at the patrol's weakest states.

    A joint state is weak when its strong value (min ppd over unoccupied segments) is within
    ``tolerance`` of the minimum strong value over the recurrent states of the patrol from
    ``start``; elsewhere :meth:`choose` returns -1 (the intruder waits, it does not arrive). When it
    strikes it picks the argmin like :class:`FullKnowledgeIntruder`.

    With a finite ``patience`` H it is the intruder of the objective ``"patient"`` instead: it
    arrives at a random moment (each step with the engine's ``attack_rate``), picks a section
    uniformly at random, watches that section's robot and strikes at the optimal stopping time
    within H steps: with h steps of patience left in state s it strikes when the strong value
    of s is at most the expected ``W_{h-1}`` of the next state
    (:func:`analytic.objectives.stopping_values`), and always once h = 0. The engine then calls
    :meth:`watch` every step (and :meth:`forget` at resets) instead of :meth:`choose`. The
    engine holds at most one new intruder per fence and step: when several watchers of one
    fence want to strike at the same step, the one that has waited longest strikes, the others
    wait one step more, and one whose patience is spent gives up (counted in
    :attr:`gave_up`; the detected share is then off by at most ``gave_up / watchers``).

    Parameters
    ----------
    tolerance : float
        Absolute slack on the strong value, >= 0.
    start : tuple of int, or one per robot
        Start state ``(pos, h, c)`` of the patrol whose recurrent states are used; with
        territories or sensing, one per robot may be given (default: every robot in ``start``
        at its territory's lower end).
    patience : int, optional
        H >= 0; None (default): infinite patience (the objective ``"strong"``).
    """

    name = "full_knowledge_timed"
    #: territories and sensing: infinite patience only (the threshold is the team's exact
    #: ``strong`` value, :func:`analytic.team_value`)
    team_models = True

    def __init__(self, tolerance: float = TIMED_TOLERANCE, start: ArrayLike = (0, 0, 0),
                 patience: int | None = None) -> None:
        super().__init__()
        if not (isinstance(tolerance, int | float) and tolerance >= 0.0):
            raise ValueError(f"tolerance must be a number >= 0, got {tolerance!r}")
        if patience is not None and (isinstance(patience, bool)
                                     or not isinstance(patience, int | np.integer)
                                     or patience < 0):
            raise ValueError(f"patience must be None or an integer >= 0, got {patience!r}")
        self.tolerance = float(tolerance)
        rows = np.asarray(start)
        one_state = rows.ndim == 1
        if one_state:
            rows = rows[None, :]
        if rows.ndim != 2 or rows.shape[1] != 3 or rows.shape[0] < 1 \
                or not np.issubdtype(rows.dtype, np.integer):
            raise ValueError(f"start must be one state (pos, h, c) or one per robot, "
                             f"got {start!r}")
        self.start: tuple[int, int, int] = (int(rows[0, 0]), int(rows[0, 1]), int(rows[0, 2]))
        #: every robot's start (team models): one row per robot, or None for ``start`` each
        self.joint_start: tuple[tuple[int, int, int], ...] | None = (
            None if one_state
            else tuple((int(a), int(b), int(c)) for a, b, c in rows.tolist()))
        self.patience: int | None = None if patience is None else int(patience)
        #: whether the engine must call :meth:`watch` every step (finite patience)
        self.watches = patience is not None
        self.threshold = np.inf
        #: the section states ``(pos, h, c)`` in which this intruder strikes, shape (n, 3)
        self.weak_states: IntArray = np.zeros((0, 3), dtype=np.int64)
        #: finite patience: ``[h, s]`` True where striking now is optimal with h steps left
        self.strike_table: NDArray[np.bool_] = np.zeros((0, 0), dtype=bool)
        #: watchers that struck / gave up (another watcher of their fence struck at their
        #: last moment)
        self.struck = 0
        self.gave_up = 0
        self._section = np.zeros((0, 0), dtype=np.int64)  # [fence, slot]: section, -1 = none
        self._arrival = np.zeros((0, 0), dtype=np.int64)  # [fence, slot]: arrival time
        #: a joint policy's weakest recurrent joint states (:meth:`set_joint_policy`), or None
        self._strike_rows: _JointRows | None = None

    def _on_bind(self) -> None:
        super()._on_bind()
        self._strike_rows = None  # a new policy: what set_joint_policy told is forgotten
        if self.team:
            self._bind_team()
            return
        assert self.model is not None and self.policy is not None and self.table is not None
        if self.joint_start is not None and len(set(self.joint_start)) > 1:
            raise ParameterError("start", f"start={list(self.joint_start)!r}: on the paper's "
                                          f"layout every section starts in one state")
        section = self.model.section
        strong, recurrent = recurrent_strong_values(section, self.policy, self.table,
                                                    self.start)
        values = strong[recurrent]
        finite = values[np.isfinite(values)]
        self.threshold = float(finite.min()) if finite.size else np.inf
        weak = recurrent & (strong <= self.threshold + self.tolerance)
        self.weak_states = np.argwhere(weak).astype(np.int64)
        if self.patience is not None:
            from analytic.model import state_straight_probabilities, successor_indices
            from analytic.objectives import stopping_values

            m = strong.ravel()
            straight_next, turn_next = successor_indices(section.d, section.tau,
                                                         section.topology)
            stops = stopping_values(m, straight_next, turn_next,
                                    state_straight_probabilities(section.d, section.tau,
                                                                 self.policy),
                                    self.patience, history=True)
            self.strike_table = stops >= m[None, :]  # W_h = m: striking now is optimal
            self.strike_table[0] = True

    def _bind_team(self) -> None:
        """Territories or sensing: strike where the team's least ppd is the team's ``strong``.

        The weakest moment is a joint state; its threshold is the exact ``strong`` value of the
        team started with every robot at :attr:`start` in its territory (the joint chain's
        recurrent states, :func:`analytic.team_value`). The per-robot strike states of the
        one-section case have no joint counterpart here, so :attr:`weak_states` stays empty.
        """
        from analytic.team import team_value

        model = self._require_model()
        if self.patience is not None:
            raise ParameterError(
                "patience", f"patience={self.patience!r}: the patient intruder needs the paper's "
                            f"layout (equal disjoint sections, sensing {{0: p_detect}}); on "
                            f"territories or with sensing the timed intruder has infinite "
                            f"patience (leave patience out)")
        start = (self.joint_start if self.joint_start is not None
                 else (self.start,) * model.num_robots)
        self.threshold = float(team_value(model, list(self.policies), "strong",
                                          start=list(start)))
        self.weak_states = np.zeros((0, 3), dtype=np.int64)

    def set_joint_policy(self, states: IntArray, straight: ArrayLike) -> JointKnowledge:
        """Know a joint policy exactly and strike at its weakest moments (team models).

        The intruder is told the joint policy's ppd in every joint state (as the
        full-knowledge one, :meth:`FullKnowledgeIntruder.set_joint_policy`); its threshold
        becomes the policy's exact ``strong`` value (:attr:`JointKnowledge.strong`, the
        least strong value over the recurrent joint states) and it strikes only in the
        recurrent joint states whose strong value is within :attr:`tolerance` of it, so every
        strike meets the ``strong`` value: the detected share of its strikes is the exact
        ``strong`` objective of the joint policy. The next :meth:`bind` forgets it.

        Parameters
        ----------
        states : ndarray, int, shape (n, k, 3)
            The joint states of the policy (:func:`analytic.joint.joint_states` from this
            intruder's start).
        straight : array_like, shape (n, k)
            Each robot's straight-probability in each of them.

        Returns
        -------
        JointKnowledge
        """
        model = self._require_model()
        start = (self.joint_start if self.joint_start is not None
                 else (self.start,) * model.num_robots)
        knowledge = _told_joint_policy(self, states, straight, list(start), average=False)
        self.set_team_values(knowledge.states, knowledge.ppd)
        self.threshold = knowledge.strong
        free = ~self._occupied(knowledge.states)
        strong = np.where(free, knowledge.ppd, np.inf).min(axis=1)
        weak = knowledge.recurrent & (strong <= self.threshold + self.tolerance)
        self._strike_rows = _JointRows(model, knowledge.states[weak])
        return knowledge

    def choose(self, states: IntArray, rng: np.random.Generator) -> IntArray:
        values = self.fence_values(states)
        choice = argmin_uniform(values, rng)
        strong = values.min(axis=1) if values.shape[1] else np.full(values.shape[0], np.inf)
        strikes = strong <= self.threshold + self.tolerance
        if self._strike_rows is not None:  # a joint policy: its weakest recurrent states only
            strikes &= self._strike_rows.member(states)
        choice[~strikes] = -1
        return choice

    # ------------------------------------------------------------------ finite patience
    def forget(self, fences: IntArray) -> None:
        """Drop the watchers of ``fences`` (the engine resets them)."""
        fences = np.asarray(fences, dtype=np.int64)
        if self._section.shape[0]:
            inside = fences[fences < self._section.shape[0]]
            self._section[inside] = -1

    def _grow(self, fences: IntArray) -> None:
        need = int(fences.max()) + 1 if fences.size else 0
        width = (self.patience or 0) + 1
        if need > self._section.shape[0]:
            extra = need - self._section.shape[0]
            self._section = np.vstack([self._section.reshape(-1, width),
                                       np.full((extra, width), -1, dtype=np.int64)])
            self._arrival = np.vstack([self._arrival.reshape(-1, width),
                                       np.zeros((extra, width), dtype=np.int64)])

    def watch(self, fences: IntArray, states: IntArray, arrived: NDArray[np.bool_],
              time: IntArray, rng: np.random.Generator) -> IntArray:
        """One step of the watchers (finite patience): who arrives, who strikes where.

        Parameters
        ----------
        fences : ndarray int64, shape (m,)
            The engine's fence indices of this call.
        states : ndarray int64, shape (m, k, 3)
            Their joint states now.
        arrived : ndarray bool, shape (m,)
            Where a new watcher arrives now.
        time : ndarray int64, shape (m,)
            The fences' times.

        Returns
        -------
        ndarray int64, shape (m,)
            Global segment of the watcher that strikes now, or -1.
        """
        model = self._require_model()
        if self.patience is None:
            raise RuntimeError("watch() is for an intruder with a finite patience")
        horizon = self.patience
        fences = np.asarray(fences, dtype=np.int64)
        time = np.asarray(time, dtype=np.int64)
        self._grow(fences)
        d, k = model.section_length, model.num_robots
        new = fences[arrived]
        if new.size:
            slot = time[arrived] % (horizon + 1)
            self._section[new, slot] = rng.integers(0, k, size=new.size)
            self._arrival[new, slot] = time[arrived]
        section = self._section[fences]  # (m, H + 1)
        waiting = section >= 0
        elapsed = time[:, None] - self._arrival[fences]
        flat = flat_states(np.asarray(states, dtype=np.int64), model.tau)  # (m, k)
        watched = np.take_along_axis(flat, np.maximum(section, 0), axis=1)  # (m, H + 1)
        left = np.clip(horizon - elapsed, 0, horizon)
        wants = waiting & self.strike_table[left, watched]
        out = np.full(fences.size, -1, dtype=np.int64)
        rows = np.flatnonzero(wants.any(axis=1))
        if rows.size:
            slot = np.argmax(np.where(wants[rows], elapsed[rows], -1), axis=1)  # the oldest
            robot = section[rows, slot]
            local = argmin_uniform(self._rows[watched[rows, slot]], rng)
            out[rows] = robot * d + local
            self._section[fences[rows], slot] = -1
            self.struck += rows.size
        # a watcher whose patience is spent and that did not strike gives up
        spent = (self._section[fences] >= 0) & (left == 0)
        self.gave_up += int(spent.sum())
        spent_rows, spent_slots = np.nonzero(spent)
        self._section[fences[spent_rows], spent_slots] = -1
        return out

    def __repr__(self) -> str:
        extra = "" if self.patience is None else f", patience={self.patience!r}"
        start = self.start if self.joint_start is None else list(self.joint_start)
        return (f"{type(self).__name__}(tolerance={self.tolerance!r}, start={start!r}"
                f"{extra})")


def _team_average(model: FenceModel, policies: tuple[FloatArray, ...],
                  start: tuple[int, int, int]) -> FloatArray:
    """The team's long-run average ppd of every segment, every robot starting at ``start``."""
    from analytic.team import team_average_ppd

    return np.asarray(team_average_ppd(model, list(policies), [start] * model.num_robots),
                      dtype=np.float64)


class _AverageKnowledgeIntruder(IntruderBase):
    """The intruders that choose by the long-run average ppd of every segment (partial
    knowledge, blind): how they are told a joint policy."""

    start: tuple[int, int, int]
    average_ppd: FloatArray

    def set_joint_policy(self, states: IntArray, straight: ArrayLike) -> JointKnowledge:
        """Know a joint policy exactly: its long-run average ppd of every segment on the
        joint chain (:attr:`JointKnowledge.average_ppd`, every robot at :attr:`start`), in
        place of the per-robot tables' (team models); its least entry is the joint policy's
        exact ``blind`` value. The next :meth:`bind` forgets it.

        Parameters
        ----------
        states : ndarray, int, shape (n, k, 3)
            The joint states of the policy (:func:`analytic.joint.joint_states`).
        straight : array_like, shape (n, k)

        Returns
        -------
        JointKnowledge
        """
        start = [self.start] * self._require_model().num_robots
        knowledge = _told_joint_policy(self, states, straight, start, average=True)
        assert knowledge.average_ppd is not None
        self.average_ppd = knowledge.average_ppd.copy()
        return knowledge

    def _policy_average(self) -> FloatArray:
        """The long-run average ppd of the bound policy from :attr:`start`: of every segment
        of the fence for a team (:func:`_team_average`), of the section's otherwise."""
        from analytic.objectives import average_ppd, long_run_frequencies

        if self.team:
            return _team_average(self._require_model(), self.policies, self.start)
        assert self.model is not None and self.policy is not None and self.table is not None
        sec = self.model.section
        freq = long_run_frequencies(sec.d, sec.tau, self.policy, sec.topology, self.start)
        return average_ppd(freq, self.table)


class PartialKnowledgeIntruder(_AverageKnowledgeIntruder):
    """Knows the policy but not the state: the unoccupied segment of minimal long-run average ppd.

    The average is over the long-run state frequencies of the patrol from ``start``
    (``analytic.objectives.long_run_frequencies``); ties are broken uniformly at random.
    """

    name = "partial_knowledge"
    #: territories and sensing: the team's long-run average (:func:`analytic.team_average_ppd`)
    team_models = True

    def __init__(self, start: tuple[int, int, int] = (0, 0, 0)) -> None:
        super().__init__()
        self.start: tuple[int, int, int] = (int(start[0]), int(start[1]), int(start[2]))
        self.average_ppd: FloatArray = np.zeros(0)

    def _on_bind(self) -> None:
        # a team: (N,), every segment of the fence, every robot at start
        self.average_ppd = self._policy_average()

    def choose(self, states: IntArray, rng: np.random.Generator) -> IntArray:
        model = self._require_model()
        if self.team:
            values = np.broadcast_to(self.average_ppd, (states.shape[0],
                                                        model.num_segments)).copy()
            values[self._occupied(states)] = np.inf
            return argmin_uniform(values, rng)
        k, d = model.num_robots, model.section_length
        m = states.shape[0]
        values = np.broadcast_to(self.average_ppd, (m, k, d)).copy()
        values[np.arange(m)[:, None], np.arange(k)[None, :], states[..., 0]] = np.inf
        return argmin_uniform(values.reshape(m, k * d), rng)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(start={self.start!r})"


class BlindIntruder(_AverageKnowledgeIntruder):
    """The game-theoretic attacker: knows the patrol's strategy, never sees the robots.

    It picks a segment of least long-run average ppd over *all* segments, occupied or not
    (docs/model.md: it is the one intruder not bound to unoccupied segments), ties uniformly at
    random; its detected share is the ``blind`` objective. The average is over the long-run
    state frequencies of the patrol from ``start``.

    Parameters
    ----------
    start : tuple of int
        Start state ``(pos, h, c)`` of the patrol whose long-run frequencies are used.
    values : array_like, shape (d,), optional
        The long-run detection probability of each position of a section, for a patrol the
        engine's straight-probability table does not describe (a patrol with memory, whose
        values come from ``analytic.game``). Equal values make the pick uniform over every
        segment of the fence, which measures each segment's detection rate.
    """

    name = "blind"
    #: territories and sensing: the team's long-run average (:func:`analytic.team_average_ppd`)
    team_models = True

    def __init__(self, start: tuple[int, int, int] = (0, 0, 0),
                 values: FloatArray | None = None) -> None:
        super().__init__()
        self.start: tuple[int, int, int] = (int(start[0]), int(start[1]), int(start[2]))
        self.values = None if values is None else np.array(values, dtype=np.float64)
        if self.values is not None and (self.values.ndim != 1 or not np.all(
                np.isfinite(self.values))):
            raise ValueError(f"values must be a finite 1-d array, got {values!r}")
        self.average_ppd: FloatArray = np.zeros(0)

    def _on_bind(self) -> None:
        if self.values is not None:
            if self.team:
                self._require_model()
                raise ParameterError("values", "values (a section's long-run detection "
                                               "probabilities) need the paper's layout")
            assert self.model is not None
            d = self.model.section.d
            if self.values.shape != (d,):
                raise ValueError(f"values must have shape ({d},), got {self.values.shape}")
            self.average_ppd = self.values.copy()
            return
        self.average_ppd = self._policy_average()

    def choose(self, states: IntArray, rng: np.random.Generator) -> IntArray:
        model = self._require_model()
        m = states.shape[0]
        row = self.average_ppd if self.team else np.tile(self.average_ppd, model.num_robots)
        values = np.broadcast_to(row, (m, model.num_segments))
        return argmin_uniform(np.array(values), rng)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(start={self.start!r})"


def partial_knowledge_share(chain: PolicyChain) -> float:
    """Exact long-run detected share of the partial-knowledge intruder against a policy.

    That intruder knows the policy, not the state, and picks the unoccupied segment of minimal
    long-run average ppd ``a_j = sum_s pi(s) ppd_j(s)``. Which segment that is depends on where
    the robot stands (it cannot pick the robot's own segment), so its detected share is
    ``sum_s pi(s) * mean_{j in J(s)} ppd_j(s)`` with ``J(s)`` the tied minimisers of ``a_j``
    over ``j != pos(s)``; not ``min_j a_j``: when the robot stands on the overall weakest
    segment the intruder must take another one, and the ppd it meets there is the one *given*
    the robot's current state.

    Parameters
    ----------
    chain : analytic.objectives.PolicyChain
        The policy's chain on one section (its frequencies and ppd table).

    Returns
    -------
    float
        The share for one section; also the coordinated team's, whose robots share one state.
    """
    d = chain.model.d
    if d == 1:
        return 1.0  # no free segment: nobody can enter (as analytic.objectives defines it)
    freq, table = chain.frequencies, chain.table  # (d, 2, tau), (d, 2, tau, d)
    # a_j with the robot's own segment excluded, for every robot position: (d, d)
    masked = np.where(np.eye(d, dtype=bool), np.inf, chain.average_ppd[None, :])
    lowest = masked.min(axis=1, keepdims=True)
    chosen = masked <= lowest + TIE_TOLERANCE  # (pos, j): tied minimisers J(pos)
    weights = chosen / chosen.sum(axis=1, keepdims=True)  # uniform over the ties
    per_state = np.einsum("phcj,pj->phc", table, weights)
    return float(np.sum(freq * per_state))


#: every intruder model by name. Adding one: its module (a subclass of
#: :class:`~fence_env.intruder_base.IntruderBase`) and one ``register_intruder`` line below.
INTRUDER_REGISTRY = IntruderRegistry()
#: add an :class:`~fence_env.intruder_base.IntruderSpec` to :data:`INTRUDER_REGISTRY`
register_intruder = INTRUDER_REGISTRY.register

register_intruder(IntruderSpec(
    RandomIntruder.name, RandomIntruder, objective="weak",
    description="arrives at a random moment and picks a segment at random"))
register_intruder(IntruderSpec(
    FullKnowledgeIntruder.name, FullKnowledgeIntruder, objective="strong_avg",
    description="sees the robots and attacks the weakest segment at a random moment"))
register_intruder(IntruderSpec(
    FullKnowledgeTimedIntruder.name, FullKnowledgeTimedIntruder, objective="strong",
    description="sees the robots and waits for the patrol's weakest moment"))
register_intruder(IntruderSpec(
    PartialKnowledgeIntruder.name, PartialKnowledgeIntruder, exact_value=partial_knowledge_share,
    description="knows the policy, not the robots' state, and attacks the segment weakest "
                "on long-run average, among the unoccupied ones"))
register_intruder(IntruderSpec(
    BlindIntruder.name, BlindIntruder, objective="blind",
    description="knows the policy, never the robots, and attacks a segment of least long-run "
                "average ppd (the game-theoretic attacker; occupied segments too)"))

#: the names of the built-in models (a snapshot taken at import; for the models registered
#: later too ask :data:`INTRUDER_REGISTRY`)
INTRUDER_NAMES: tuple[str, ...] = INTRUDER_REGISTRY.names()


def make_intruder(intruder: str | Intruder) -> Intruder:
    """An intruder object from a name of :data:`INTRUDER_REGISTRY` (objects pass through).

    Raises
    ------
    ValueError
        For an unknown name or an object without ``bind`` and ``choose``.
    """
    if isinstance(intruder, str):
        if intruder not in INTRUDER_REGISTRY:
            raise ValueError(f"intruder must be one of {INTRUDER_REGISTRY.names()} or an "
                             f"Intruder object, got {intruder!r}")
        return INTRUDER_REGISTRY.make(intruder)
    if not isinstance(intruder, Intruder):
        raise ValueError(f"intruder must be one of {INTRUDER_REGISTRY.names()} or an object "
                         f"with bind() and choose(), got {intruder!r}")
    return intruder
