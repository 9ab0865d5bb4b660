"""Exact long-run values of a team of independent robots, by structure instead of enumeration.

docs/model.md, "Large teams: values by structure". Robots that draw independently and follow
per-robot policies are independent Markov chains started together. So:

* robot r's state at the times ``phi, phi + L_r, phi + 2 L_r, ...`` converges to a law
  ``nu_r^phi`` (``L_r`` the least common multiple of the periods of the closed classes it can
  reach; :func:`phase_laws`), and the long-run (Cesàro) law of the joint state is the average
  over the ``L = lcm_r L_r`` phases of the product laws ``prod_r nu_r^(phi mod L_r)``; its
  support is the set of recurrent joint states reachable from the joint start;
* ``ppd_j(S) = 1 - prod_r (1 - ppd^r_j(s_r))`` and whether j is occupied depend only on the
  robots that can sense or enter j. With the robots in fence order, every such set lies in a
  *window* of ``w + 1`` consecutive robots, and every objective is a sum over joint states of
  a product of one law per robot and one local factor per segment: a transfer matrix along
  the robots (:func:`team_values`), ``k`` steps over ``prod`` of ``w + 1`` robots' states
  instead of one sum over ``prod_r n_r`` joint states.

``strong``
    the least local value over the supports, phase by phase;
``strong_avg``
    ``E[M]`` for ``M(S) = min_j g_j(S)`` (``g_j`` the ppd of an unoccupied segment, 1 for an
    occupied one): ``E[M] = v_0 + sum_{i >= 1} (v_i - v_{i-1}) P(M >= v_i)`` over the sorted
    values ``v_0 < v_1 < ...`` that M attains (an entry of a step's local minima is one exactly
    when no other step forces a smaller value: a forward and a backward max-min pass); each
    ``P(M >= v)`` is the product of the steps' matrices masked to the entries ``>= v``;
``weak``
    ``E[X / (N - D)]`` with ``X`` the sum of the unoccupied segments' ppd and ``D`` the number
    of occupied segments, both sums of local terms: the transfer carries the distribution of
    ``D`` and, per value of ``D``, the partial expectation of ``X``;
``blind``
    the least long-run average ppd, segment by segment from the phase laws.

Sizes are refused up front (:class:`~analytic.errors.ParameterError`): more than
:data:`MAX_PHASES` phases or more than :data:`MAX_WINDOW_STATES` states in one window.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import breadth_first_order, connected_components, shortest_path
from scipy.sparse.linalg import spsolve

from analytic.errors import ParameterError
from analytic.objective_registry import (
    LongRun,
    StateValue,
    objective_spec,
    registered_objectives,
)
from analytic.objectives import (
    EMPTY_VALUE,
    sparse_stationary_distribution,
)

__all__ = ["MAX_PHASES", "MAX_WINDOW_STATES", "TeamStructure", "average_ppd", "check_phases",
           "phase_laws", "team_structure", "team_values", "worst_ppd"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: most phases (the least common multiple of the robots' periods) the values average over
MAX_PHASES = 1024
#: most joint states of the ``w + 1`` robots of one transfer step
MAX_WINDOW_STATES = 1 << 18
#: classes up to this size get their stationary law by GTH (dense), larger ones sparsely
_DENSE_CLASS = 400
#: float64 entries of one block of thresholds in the strong_avg transfer (32 MiB)
_BLOCK_ENTRIES = 1 << 22

VALUE_OBJECTIVES = ("strong", "strong_avg", "weak", "blind")
#: the computation of :func:`team_values` (named as the objective it was written for) for
#: each (state value, long-run aggregation) of :mod:`analytic.objective_registry`
_KINDS: dict[tuple[StateValue | None, LongRun], str] = {
    (StateValue.STRONG, LongRun.WORST_RECURRENT): "strong",
    (StateValue.STRONG, LongRun.AVERAGE): "strong_avg",
    (StateValue.WEAK, LongRun.AVERAGE): "weak",
    (None, LongRun.BLIND): "blind",
}


# ----------------------------------------------------------------------------- one robot
def _as_index_array(name: str, value: ArrayLike) -> IntArray:
    arr = np.asarray(value)
    if arr.ndim != 1 or arr.size == 0 or not np.issubdtype(arr.dtype, np.integer):
        raise ParameterError(name, f"{name} must be a non-empty 1-d integer array, got "
                                   f"{value!r}")
    return arr.astype(np.int64)


def _stationary(block: sp.csr_matrix) -> FloatArray:
    """Stationary law of an irreducible (possibly periodic) sparse stochastic block (GTH up
    to :data:`_DENSE_CLASS` states, read at each call)."""
    return sparse_stationary_distribution(block, _DENSE_CLASS)


def _period_and_levels(block: sp.csr_matrix) -> tuple[int, IntArray]:
    """Period of an irreducible block and each state's BFS level from state 0."""
    level = shortest_path(block, method="D", unweighted=True, directed=True, indices=0)
    level = np.asarray(level, dtype=np.int64)
    coo = block.tocoo()
    gaps = np.abs(level[coo.row] + 1 - level[coo.col])
    period = int(np.gcd.reduce(gaps)) if gaps.size else 1
    return max(period, 1), level


def phase_laws(straight_next: ArrayLike, turn_next: ArrayLike, straight: ArrayLike,
               start: int) -> tuple[FloatArray, BoolArray]:
    """Long-run law of one robot's state at each phase of its period.

    Parameters
    ----------
    straight_next, turn_next : int array_like, shape (n,)
        Flat successor of every state after going straight / turning
        (:func:`analytic.model.successor_indices`).
    straight : float array_like, shape (n,)
        Probability of going straight in every state, in [0, 1]
        (:func:`analytic.model.state_straight_probabilities`).
    start : int
        The flat start state.

    Returns
    -------
    laws : ndarray, float64, shape (L, n)
        ``laws[phi] = lim_m P(X_{phi + m L} = .)`` from ``start``; ``L`` is the least common
        multiple of the periods of the closed classes reachable from ``start`` (2 for every
        policy of this model whose straight-probabilities lie strictly between 0 and 1). Each
        row sums to 1, and their mean is the long-run (Cesàro) frequency.
    support : ndarray, bool, shape (L, n)
        ``laws > 0``, decided on the graph of the moves (not by rounding): the recurrent states
        the robot can be in at times ``phi mod L``.

    Raises
    ------
    ParameterError
        On arrays of the wrong shape or values, or a start that is not a state.
    """
    succ_s = _as_index_array("straight_next", straight_next)
    succ_t = _as_index_array("turn_next", turn_next)
    p = np.asarray(straight, dtype=np.float64)
    n = succ_s.size
    if succ_t.shape != (n,) or p.shape != (n,):
        raise ParameterError("straight", f"straight_next, turn_next and straight must have one "
                                         f"entry per state, got shapes {succ_s.shape}, "
                                         f"{succ_t.shape} and {p.shape}")
    for name, succ in (("straight_next", succ_s), ("turn_next", succ_t)):
        if succ.min() < 0 or succ.max() >= n:
            raise ParameterError(name, f"{name} must hold states 0..{n - 1}, got values "
                                       f"{int(succ.min())}..{int(succ.max())}")
    if not np.all((p >= 0.0) & (p <= 1.0)):
        raise ParameterError("straight", f"straight must hold probabilities in [0, 1], got "
                                         f"{p[~((p >= 0.0) & (p <= 1.0))][0]!r}")
    if not isinstance(start, int | np.integer) or not 0 <= int(start) < n:
        raise ParameterError("start", f"start must be a state 0..{n - 1}, got {start!r}")
    start = int(start)
    rows = np.concatenate([np.arange(n), np.arange(n)])
    cols = np.concatenate([succ_s, succ_t])
    prob = np.concatenate([p, 1.0 - p])
    keep = prob > 0.0
    matrix = sp.csr_matrix((prob[keep], (rows[keep], cols[keep])), shape=(n, n))
    matrix.sum_duplicates()

    reach = np.sort(breadth_first_order(matrix, start, directed=True,
                                        return_predecessors=False))
    sub = matrix[reach][:, reach].tocsr()
    count, label = connected_components(sub, directed=True, connection="strong")
    coo = sub.tocoo()
    leaving = np.zeros(count, dtype=bool)
    leaving[label[coo.row[label[coo.row] != label[coo.col]]]] = True
    classes: list[tuple[IntArray, int, IntArray]] = []  # (states, period, cyclic index)
    for lab in np.flatnonzero(~leaving):
        members = reach[label == lab]
        block = matrix[members][:, members].tocsr()
        period, level = _period_and_levels(block)
        classes.append((members, period, level % period))
    phases = math.lcm(*(period for _, period, _ in classes))
    recurrent = np.concatenate([members for members, _, _ in classes])
    transient = np.setdiff1d(reach, recurrent)

    # entering mass: (recurrent state, phase) at the step the robot first enters a closed class
    enter = np.zeros((n, phases))
    can_enter = np.zeros((n, phases), dtype=bool)
    if transient.size == 0 or not np.isin(start, transient):
        enter[start, 0] = 1.0
        can_enter[start, 0] = True
    else:
        # visits v(x, phi) to the transient states: v = delta + v Ptil with Ptil the moves
        # among transient states that also advance the phase by one (kron with a cyclic shift)
        shift = sp.csr_matrix(np.roll(np.eye(phases), 1, axis=1))
        p_tt = sp.kron(matrix[transient][:, transient], shift, format="csr")
        p_tr = sp.kron(matrix[transient][:, recurrent], shift, format="csr")
        first = int(np.searchsorted(transient, start)) * phases
        delta = np.zeros(transient.size * phases)
        delta[first] = 1.0
        system = (sp.identity(p_tt.shape[0], format="csr") - p_tt).T.tocsc()
        visits = np.clip(np.asarray(spsolve(system, delta)).ravel(), 0.0, None)
        seen = breadth_first_order(p_tt, first, directed=True, return_predecessors=False)
        hit = np.zeros(p_tt.shape[0])
        hit[seen] = 1.0
        enter[recurrent] = (p_tr.T @ visits).reshape(recurrent.size, phases)
        can_enter[recurrent] = (p_tr.T @ hit).reshape(recurrent.size, phases) > 0.0
        enter[~can_enter] = 0.0

    laws = np.zeros((phases, n))
    support = np.zeros((phases, n), dtype=bool)
    phi = np.arange(phases)
    for members, period, cyclic in classes:
        pi = _stationary(matrix[members][:, members].tocsr())
        sub_laws = np.zeros((period, members.size))
        for i in range(period):  # the law of P^period on cyclic subclass i
            inside = cyclic == i
            sub_laws[i, inside] = pi[inside] / pi[inside].sum()
        # mass entering y at phase phi is, at a later phase psi, in subclass
        # cyclic(y) + psi - phi (mod period): group it by that offset
        offset = (cyclic[:, None] - phi[None, :]) % period
        mass = np.bincount(offset.ravel(), enter[members].ravel(), minlength=period)
        reached = np.bincount(offset.ravel(), can_enter[members].ravel(), minlength=period) > 0
        for o in range(period):
            if not reached[o]:
                continue
            at = (o + phi) % period  # subclass at each phase psi
            laws[:, members] += mass[o] * sub_laws[at]
            support[:, members] |= sub_laws[at] > 0.0
    laws = np.where(support, laws, 0.0)
    laws /= laws.sum(axis=1, keepdims=True)
    return laws, support


# ----------------------------------------------------------------------------- the team
@dataclass(frozen=True)
class TeamStructure:
    """The local factors of a team, robot by robot along the fence (see :func:`team_structure`).

    Attributes
    ----------
    num_segments : int
        N.
    width : int
        w: every segment's sensers and occupiers lie among ``w + 1`` consecutive robots.
    tables : tuple of k float arrays, shape (n_r, N)
        Each robot's single-robot ppd of every segment from every state.
    steps : tuple of k tuples of robot indices
        The robots of step r: ``max(0, r - w) .. r``.
    minimum : tuple of k float arrays
        ``[step r]`` over the joint states of the step's robots (one axis per robot): the least
        ``g_j`` over the segments assigned to the step (1 where none is).
    unoccupied_ppd : tuple of k float arrays
        The sum of the ppd of the assigned segments that are unoccupied.
    occupied : tuple of k int arrays
        The number of assigned segments that are occupied.
    unwatched : int
        Segments no robot can sense or enter (ppd 0, never occupied).
    """

    num_segments: int
    width: int
    tables: tuple[FloatArray, ...]
    steps: tuple[tuple[int, ...], ...]
    minimum: tuple[FloatArray, ...]
    unoccupied_ppd: tuple[FloatArray, ...]
    occupied: tuple[IntArray, ...]
    unwatched: int


def team_structure(tables: Sequence[ArrayLike], segments: Sequence[ArrayLike]) -> TeamStructure:
    """The transfer-matrix factors of a team of robots listed in fence order.

    Robot r *can sense* segment j when its ppd of j is positive from some state and *can
    occupy* j when some state stands in j. Segment j is assigned to the step of the last robot
    that can sense or occupy it; its local value ``g_j`` is 1 where a robot stands in j (the
    full-knowledge intruder never picks it, and 1 is no smaller than any ppd) and
    ``1 - prod_r (1 - ppd^r_j(s_r))`` elsewhere. Segments that no robot can sense or occupy
    have ``g_j = 0`` always and are left out of the steps (:func:`team_values` counts them).

    Parameters
    ----------
    tables : sequence of k float array_like, shape (n_r, N)
        ``tables[r][s, j]``: robot r's single-robot ppd of segment j from state s, in [0, 1].
    segments : sequence of k int array_like, shape (n_r,)
        The segment each state of robot r stands in (0 .. N - 1).

    Returns
    -------
    TeamStructure

    Raises
    ------
    ParameterError
        On bad shapes or values, or when one step would hold more than
        :data:`MAX_WINDOW_STATES` joint states (the size and the robots are named).
    """
    if len(tables) == 0 or len(tables) != len(segments):
        raise ParameterError("tables", f"tables and segments must give one array per robot, "
                                       f"got {len(tables)} and {len(segments)}")
    tabs = tuple(np.asarray(t, dtype=np.float64) for t in tables)
    n_seg = tabs[0].shape[1] if tabs[0].ndim == 2 else -1
    segs = []
    for r, (table, seg) in enumerate(zip(tabs, segments, strict=True)):
        if table.ndim != 2 or table.shape[1] != n_seg or table.shape[0] == 0:
            raise ParameterError(f"tables[{r}]", f"tables[{r}] must have shape (n_r, N) with the "
                                                 f"N of tables[0], got {table.shape}")
        if not np.all((table >= 0.0) & (table <= 1.0)):
            raise ParameterError(f"tables[{r}]", f"tables[{r}] must hold ppd values in [0, 1]")
        s = _as_index_array(f"segments[{r}]", seg)
        if s.shape != (table.shape[0],) or s.min() < 0 or s.max() >= n_seg:
            raise ParameterError(f"segments[{r}]", f"segments[{r}] must give a segment "
                                                   f"0..{n_seg - 1} for each of the "
                                                   f"{table.shape[0]} states, got {seg!r}")
        segs.append(s)
    k = len(tabs)
    sizes = [t.shape[0] for t in tabs]
    senses = np.stack([(t > 0.0).any(axis=0) for t in tabs])            # (k, N)
    occupies = np.zeros((k, n_seg), dtype=bool)
    for r, s in enumerate(segs):
        occupies[r, s] = True
    involved = senses | occupies
    anyone = involved.any(axis=0)
    first = np.where(anyone, np.argmax(involved, axis=0), 0)
    last = np.where(anyone, k - 1 - np.argmax(involved[::-1], axis=0), 0)
    width = int((last - first)[anyone].max()) if anyone.any() else 0
    steps = tuple(tuple(range(max(0, r - width), r + 1)) for r in range(k))
    for step in steps:
        states = math.prod(sizes[i] for i in step)
        if states > MAX_WINDOW_STATES:
            raise ParameterError(
                "num_robots", f"num_robots: the structured values need the joint states of "
                              f"{len(step)} consecutive robots at once (robots {step[0]}.."
                              f"{step[-1]} can sense or enter one segment together): {states} "
                              f"states, over the limit of {MAX_WINDOW_STATES}")
    minimum, unocc, occ = [], [], []
    for r, step in enumerate(steps):
        shape = tuple(sizes[i] for i in step)
        low = np.ones(shape)
        total = np.zeros(shape)
        count = np.zeros(shape, dtype=np.int64)
        columns = np.flatnonzero(anyone & (last == r))
        keys: dict[tuple[int, ...], list[int]] = {}
        for j in columns:
            keys.setdefault(tuple(np.flatnonzero(involved[:, j]).tolist()), []).append(int(j))
        for key, cols in keys.items():
            # one group of segments with the same robots: arrays over those robots' axes only
            axes = [step.index(i) for i in key]
            cols_arr = np.asarray(cols)
            view = [1] * len(step) + [cols_arr.size]
            miss = np.ones([1] * len(step) + [cols_arr.size])
            here = np.zeros(miss.shape, dtype=bool)
            for i, axis in zip(key, axes, strict=True):
                view_i = list(view)
                view_i[axis] = sizes[i]
                miss = miss * (1.0 - tabs[i][:, cols_arr]).reshape(view_i)
                here = here | (segs[i][:, None] == cols_arr[None, :]).reshape(view_i)
            ppd = 1.0 - miss
            low = np.minimum(low, np.where(here, 1.0, ppd).min(axis=-1))
            total = total + np.where(here, 0.0, ppd).sum(axis=-1)
            count = count + here.sum(axis=-1)
        minimum.append(low)
        unocc.append(total)
        occ.append(count)
    return TeamStructure(n_seg, width, tabs, steps, tuple(minimum), tuple(unocc), tuple(occ),
                         int((~anyone).sum()))


def check_phases(periods: Sequence[int]) -> int:
    """The number of phases the values average over: the lcm of the robots' periods.

    Raises
    ------
    ParameterError
        Naming ``policies`` when it is over :data:`MAX_PHASES` (certain choices can give
        robots long periods, e.g. deterministic sweeps of territories of different lengths).
    """
    phases = math.lcm(*periods)
    if phases > MAX_PHASES:
        raise ParameterError(
            "policies", f"policies: the robots' periods {sorted(set(periods))} have {phases} "
                        f"phases in common (their least common multiple); the structured "
                        f"values average over every phase and stop at {MAX_PHASES}")
    return phases


def _check_laws(structure: TeamStructure, laws: Sequence[ArrayLike],
                supports: Sequence[ArrayLike]) -> tuple[list[FloatArray], list[BoolArray], int]:
    k = len(structure.tables)
    if len(laws) != k or len(supports) != k:
        raise ParameterError("laws", f"laws and supports must give one array per robot ({k}), "
                                     f"got {len(laws)} and {len(supports)}")
    out_laws, out_supports = [], []
    for r, (law, sup) in enumerate(zip(laws, supports, strict=True)):
        arr = np.asarray(law, dtype=np.float64)
        mask = np.asarray(sup, dtype=bool)
        n_r = structure.tables[r].shape[0]
        if arr.ndim != 2 or arr.shape[1] != n_r or arr.shape[0] == 0 or mask.shape != arr.shape:
            raise ParameterError(f"laws[{r}]", f"laws[{r}] and supports[{r}] must have shape "
                                               f"(L_r, {n_r}), got {arr.shape} and {mask.shape}")
        if np.any(arr < 0.0) or not np.allclose(arr.sum(axis=1), 1.0, rtol=0, atol=1e-9) \
                or np.any(arr[~mask] != 0.0) or not mask.any(axis=1).all():
            raise ParameterError(f"laws[{r}]", f"laws[{r}] must be probability laws (rows "
                                               f"summing to 1) that vanish off supports[{r}]")
        out_laws.append(arr)
        out_supports.append(mask)
    phases = check_phases([law.shape[0] for law in out_laws])
    return out_laws, out_supports, phases


@dataclass
class _Phase:
    """The factors of one phase restricted to the states each robot can be in then."""

    laws: list[FloatArray]
    minimum: list[FloatArray]
    unoccupied_ppd: list[FloatArray]
    occupied: list[IntArray]


def _phase(structure: TeamStructure, laws: list[FloatArray], supports: list[BoolArray],
           phi: int) -> _Phase:
    index = [np.flatnonzero(sup[phi % sup.shape[0]]) for sup in supports]
    here = [law[phi % law.shape[0]][idx] for law, idx in zip(laws, index, strict=True)]
    minimum, unocc, occ = [], [], []
    for r, step in enumerate(structure.steps):
        cut = np.ix_(*(index[i] for i in step))
        minimum.append(structure.minimum[r][cut])
        unocc.append(structure.unoccupied_ppd[r][cut])
        occ.append(structure.occupied[r][cut])
    return _Phase(here, minimum, unocc, occ)


def _drops(structure: TeamStructure, r: int) -> bool:
    """Whether step r's first robot leaves the window (it senses nothing further on)."""
    return len(structure.steps[r]) > structure.width


def _attained(structure: TeamStructure, phase: _Phase) -> FloatArray:
    """The values ``M = min_r minimum_r`` takes on supported joint states, sorted.

    An entry of step r is the value of M of some joint state exactly when it is no larger
    than the best (max-min) the steps before it allow at its robots' states and the best the
    steps after it allow: two bottleneck passes, one forward and one backward.
    """
    k = len(phase.laws)
    forward = [np.full((), np.inf)]  # [r]: before step r, over the window of robots before r
    for r in range(k):
        comb = np.minimum(forward[-1][..., None], phase.minimum[r])
        forward.append(comb.max(axis=0) if _drops(structure, r) else comb)
    backward = [np.full(forward[-1].shape, np.inf)]  # [0]: after the last step
    for r in range(k - 1, 0, -1):  # before step r, over the window after step r - 1
        after = backward[-1][None] if _drops(structure, r) else backward[-1]
        backward.append(np.minimum(phase.minimum[r], after).max(axis=-1))
    backward.reverse()  # [r]: after step r, over the window after step r
    values = []
    for r in range(k):
        after = backward[r][None] if _drops(structure, r) else backward[r]
        cap = np.minimum(forward[r][..., None], after)
        values.append(phase.minimum[r][phase.minimum[r] <= cap])
    return np.unique(np.concatenate(values))


def _at_least(structure: TeamStructure, phase: _Phase, levels: FloatArray) -> FloatArray:
    """``P(M >= v)`` for every v of ``levels`` (one transfer pass, levels as a batch axis)."""
    count = levels.size
    x = np.ones(count)
    for r in range(len(phase.laws)):
        local = phase.minimum[r]
        mask = (local[None] >= levels.reshape((-1,) + (1,) * local.ndim)).astype(np.float64)
        if local.ndim == 1 and _drops(structure, r):
            # a window of robot r alone (width 0): it is summed out at once
            x = x * (mask @ phase.laws[r])
            continue
        if _drops(structure, r):
            # sum over the first robot of the window: one contraction per level
            first, last = local.shape[0], local.shape[-1]
            rest = local.size // (first * last)
            x = np.einsum("tfr,tfru->tru", x.reshape(count, first, rest),
                          mask.reshape(count, first, rest, last))
            x = x.reshape((count, *local.shape[1:]))
        else:
            x = x[..., None] * mask
        x = x * phase.laws[r]
    out: FloatArray = x.reshape(count, -1).sum(axis=1)
    return out


def _strong_avg(structure: TeamStructure, phase: _Phase) -> float:
    values = _attained(structure, phase)
    low = float(values[0])  # M >= low on every joint state
    values = values[1:]
    if values.size == 0:
        return low
    widest = max(m.size for m in phase.minimum)
    block = max(1, _BLOCK_ENTRIES // widest)
    prob = np.concatenate([_at_least(structure, phase, values[i:i + block])
                           for i in range(0, values.size, block)])
    steps = np.diff(np.concatenate([[low], values]))
    # M >= low always; above it M > v_{i-1} exactly when M >= v_i (no value in between)
    return low + float(steps @ prob)


def _weak(structure: TeamStructure, phase: _Phase) -> float:
    k = len(phase.laws)
    mass = np.zeros(k + 1)      # [D]: no segment occupied yet
    mass[0] = 1.0
    part = np.zeros(k + 1)      # [D, ...]: E[X; D]
    for r in range(k):
        law = phase.laws[r]
        occ = phase.occupied[r]
        a = mass[..., None] * law
        b = part[..., None] * law + a * phase.unoccupied_ppd[r][None]
        new_a = np.zeros_like(a)
        new_b = np.zeros_like(b)
        for o in np.unique(occ):
            o = int(o)
            keep = (occ == o)[None]
            new_a[o:] += np.where(keep, a[:k + 1 - o], 0.0)
            new_b[o:] += np.where(keep, b[:k + 1 - o], 0.0)
        if _drops(structure, r):
            new_a, new_b = new_a.sum(axis=1), new_b.sum(axis=1)
        mass, part = new_a, new_b
    by_count_mass = mass.reshape(k + 1, -1).sum(axis=1)
    by_count = part.reshape(k + 1, -1).sum(axis=1)
    free = structure.num_segments - np.arange(k + 1)
    value = np.where(free > 0, by_count / np.maximum(free, 1), EMPTY_VALUE * by_count_mass)
    return float(value.sum())


def average_ppd(structure: TeamStructure, laws: Sequence[ArrayLike],
                supports: Sequence[ArrayLike]) -> FloatArray:
    """Long-run average ppd of every segment, ``sum_S pi(S) ppd_j(S)``.

    Parameters
    ----------
    structure : TeamStructure
    laws, supports : sequences of k arrays, shape (L_r, n_r)
        Each robot's :func:`phase_laws`.

    Returns
    -------
    ndarray, float64, shape (N,)
        ``1 - mean_phi prod_r (nu_r^phi @ (1 - table_r))[j]`` (0 where no robot senses j).
    """
    checked, _, phases = _check_laws(structure, laws, supports)
    miss = np.zeros(structure.num_segments)
    for phi in range(phases):
        here = np.ones(structure.num_segments)
        for law, table in zip(checked, structure.tables, strict=True):
            here *= law[phi % law.shape[0]] @ (1.0 - table)
        miss += here
    result: FloatArray = 1.0 - miss / phases
    return result


def worst_ppd(structure: TeamStructure, laws: Sequence[ArrayLike],
              supports: Sequence[ArrayLike]) -> FloatArray:
    """The least ppd of every segment over the recurrent joint states (occupied or not).

    The support of the long-run law is, phase by phase, the product of the robots' supports,
    so the least of ``1 - prod_r (1 - ppd^r_j(s_r))`` over it takes each robot's largest miss
    on its own.

    Parameters
    ----------
    structure : TeamStructure
    laws, supports : sequences of k arrays, shape (L_r, n_r)

    Returns
    -------
    ndarray, float64, shape (N,)
    """
    _, sups, phases = _check_laws(structure, laws, supports)
    worst = np.ones(structure.num_segments)
    for phi in range(phases):
        miss = np.ones(structure.num_segments)
        for sup, table in zip(sups, structure.tables, strict=True):
            miss *= (1.0 - table[sup[phi % sup.shape[0]]]).max(axis=0)
        worst = np.minimum(worst, 1.0 - miss)
    return worst


def team_values(structure: TeamStructure, laws: Sequence[ArrayLike],
                supports: Sequence[ArrayLike], objectives: Sequence[str] = VALUE_OBJECTIVES
                ) -> dict[str, float]:
    """The long-run objectives of docs/model.md for independent robots, by transfer matrices.

    Parameters
    ----------
    structure : TeamStructure
        :func:`team_structure` of the robots in fence order.
    laws, supports : sequences of k arrays, shape (L_r, n_r)
        Each robot's :func:`phase_laws` from its start.
    objectives : sequence of {"strong", "strong_avg", "weak", "blind"}

    Returns
    -------
    dict
        ``{objective: value}``, exactly the value on the team's joint chain (up to rounding).

    Raises
    ------
    ParameterError
        On an unknown objective, laws that do not fit the structure, or more than
        :data:`MAX_PHASES` phases.
    """
    # what each objective is computed from (its declared pieces, not its name)
    kinds: dict[str, str] = {}
    for objective in objectives:
        spec = objective_spec(objective) if objective in registered_objectives() else None
        kind = None if spec is None else _KINDS.get((spec.state_value, spec.long_run))
        if kind is None:
            raise ParameterError("objectives", f"objectives must be among {VALUE_OBJECTIVES} "
                                               f"or declared like one of them, got {objective!r}")
        kinds[objective] = kind
    checked, sups, phases = _check_laws(structure, laws, supports)
    found: dict[str, float] = {}
    if "blind" in kinds.values():
        found["blind"] = float(average_ppd(structure, checked, sups).min())
    wanted = [k for k in kinds.values() if k != "blind"]
    if not wanted:
        return _in_kind_order(kinds, found)
    # a segment nobody can sense or enter is always unoccupied with ppd 0: M = 0 everywhere
    blank = structure.unwatched > 0
    strong = math.inf
    strong_avg = 0.0
    weak = 0.0
    for phi in range(phases):
        phase = _phase(structure, checked, sups, phi)
        if "strong" in wanted:
            strong = min(strong, 0.0 if blank else min(float(m.min()) for m in phase.minimum))
        if "strong_avg" in wanted:
            strong_avg += 0.0 if blank else _strong_avg(structure, phase)
        if "weak" in wanted:
            weak += _weak(structure, phase)
    if "strong" in wanted:
        found["strong"] = strong
    if "strong_avg" in wanted:
        found["strong_avg"] = strong_avg / phases
    if "weak" in wanted:
        found["weak"] = weak / phases
    return _in_kind_order(kinds, found)


def _in_kind_order(kinds: dict[str, str], found: dict[str, float]) -> dict[str, float]:
    """``{objective: value}`` in the order the values were always given (blind, strong,
    strong_avg, weak), objectives of one kind in the order asked."""
    return {objective: found[kind] for order in ("blind", "strong", "strong_avg", "weak")
            for objective, kind in kinds.items() if kind == order}

