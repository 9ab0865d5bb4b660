"""The game value V: the best detection any patrol guarantees against the blind intruder.

docs/model.md, "The game value": a patrol is any random process of robot states that obeys the
moves;the blind intruder knows that process, picks a segment ``j`` and a start time, and stays ``t``
steps (every visit detects with probability ``p_d``, occupied or not). Over a long horizon the
best patrol can be taken stationary, and then

    V = max over x   min over j   sum_w x_w (1 - (1 - p_d) ** visits_j(w))

over probability distributions ``x`` on the *windows* ``w = (s_0, .., s_{L-1})``, the walks of
``L`` states the moves allow, that are *shift-consistent*: for every walk ``u`` of ``L - 1``
states, the windows that begin with ``u`` carry the same total as those that end with ``u``.
``L = t`` (``L = 2`` when ``t = 1``: one step of history is needed for the process to be a
patrol at all; the objective then reads only the first state).

How it is solved (:func:`game_value`)
-------------------------------------
* **Flow formulation.** Shift-consistency is flow conservation in the graph whose nodes are the
  walks of ``L - 1`` states and whose edges are the windows (a de Bruijn-like graph of the
  moves): ``x`` is a unit circulation. The LP has one column per window and one conservation
  row per node, built as sparse matrices.
* **Only recurrent moves.** A stationary process never uses a move between two strongly
  connected components of the state graph (nor a state outside every cycle, such as "at the low
  end facing up" with tau = 0), so windows are the walks inside the components that have a cycle.
  Inside such a component every walk extends both ways, so no window has a node without inflow
  or outflow and nothing else needs pruning.
* **Symmetry.** The moves commute with the line's mirror ``(pos, h, c) -> (d-1-pos, 1-h, c)``
  (on the ring with every rotation and reflection). The LP is invariant under that group and
  concave-convex, so averaging an optimum over the group gives a symmetric optimum: one variable
  per orbit of windows, one conservation row per orbit of nodes, one coverage row per orbit of
  segments (about half the LP on the line, ``1 / (2d)`` of it on the ring).
* **Solver.** HiGHS through :func:`scipy.optimize.linprog` (``method="highs"``): it takes the
  sparse matrices as they are built, returns the duals (the intruder's optimal mixed strategy
  over segments comes from them), and scipy is already a dependency; calling ``highspy``
  directly would save only the model copy, which is small next to the solve (measured in
  ``benchmarks/bench_game.py``).

Larger sizes (:func:`game_value_bound`)
---------------------------------------
The number of windows grows like ``2 ** t``. For sizes beyond :data:`MAX_WINDOWS` the exact LP is
refused up front; :func:`game_value_bound` solves the LP over shorter windows ``L < t`` with a
linear *over*-estimate of each detection probability, which bounds V from above (see its
docstring for the argument), and evaluates exactly the patrol its optimum defines (a Markov chain
on its last ``L - 1`` states) against attacks of length ``t``, which bounds V from below.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import dataclass

import highspy
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

from analytic.errors import ParameterError
from analytic.model import (
    FloatArray,
    IntArray,
    check_int,
    check_probability,
    check_tau,
    check_topology,
    flat_state,
    state_parts,
    successor_indices,
)

#: the exact LP is refused beyond this many windows (before symmetry): about 1.5 GB of work
#: arrays and minutes of HiGHS time at the limit (see docs/game.md for measured sizes)
MAX_WINDOWS = 3_000_000
#: default budget of game_value_bound's relaxed LP (windows of L < t states): seconds, not minutes
BOUND_WINDOWS = 50_000
#: the largest budget a caller may give (``max_windows``): the exact LP's arrays grow with it
WINDOWS_LIMIT = MAX_WINDOWS
#: states ``2 d max(tau, 1)`` of the LP's move graph (the memoryless patrols beside V need the
#: dense chain, analytic.objectives.CHAIN_STATES_LIMIT, as well)
GAME_STATES_LIMIT = 4096
#: penetration times beyond this are refused (windows grow like 2 ** t; the bounds' chains walk
#: t steps)
GAME_T_LIMIT = 100_000
SOLVER = "HiGHS dual simplex (highspy), presolve off"


# ----------------------------------------------------------------------------- the moves
def _check_args(d: object, t: object, tau: object, p_d: object, topology: object
                ) -> tuple[int, int, int, float, str]:
    d_int = check_int("d", d)
    t_int = check_int("t", t)
    tau_int = check_tau(tau, d_int)
    states = 2 * d_int * max(tau_int, 1)
    if states > GAME_STATES_LIMIT:  # checked from the numbers, before any array exists
        raise ParameterError("d", f"d={d_int}, tau={tau_int}: {states} states (2 d max(tau, 1)), "
                                  f"more than the game's limit of {GAME_STATES_LIMIT}")
    if t_int > GAME_T_LIMIT:
        raise ParameterError("t", f"t={t_int}: more than the game's limit of {GAME_T_LIMIT}")
    p = check_probability("p_d", p_d, allow_zero=False)
    topo = check_topology(topology)
    return d_int, t_int, tau_int, p, topo


def _check_budget(max_windows: object) -> int:
    budget = check_int("max_windows", max_windows)
    if budget > WINDOWS_LIMIT:
        raise ParameterError("max_windows", f"max_windows={budget}: more than the limit of "
                                            f"{WINDOWS_LIMIT} windows (the LP's arrays grow "
                                            f"with it: about 1.5 GB at the limit)")
    return budget


def moves(d: int, tau: int, topology: str = "line") -> tuple[IntArray, IntArray]:
    """Successor of every flat state after going straight / turning (docs/model.md's moves).

    The one definition is :func:`analytic.model.successor_indices`; this names it for the LP.

    Parameters
    ----------
    d, tau : int
        ``tau = 0`` is the free-turn rule (a turn moves one segment the other way in the same
        step); states are then ``(pos, h)`` with the flat index ``pos * 2 + h``.
    topology : {"line", "ring"}

    Returns
    -------
    straight_next, turn_next : int64 arrays, shape (2 * d * max(tau, 1),)
        Equal where the state has no choice.
    """
    return successor_indices(d, tau, topology)


def _state_positions(d: int, tau: int) -> IntArray:
    return np.arange(2 * d * max(tau, 1), dtype=np.int64) // (2 * max(tau, 1))


Profile = tuple[tuple[int, float], ...]


def sensing_profile(sensing: object, p_d: float = 1.0) -> Profile:
    """Validate a sensing profile ``{offset: probability}`` (or pairs) and normalise it.

    ``None`` is the model's in-segment profile ``{0: p_d}``. Entries of probability 0 are
    dropped; offsets are integers (positive: ahead in the robot's heading, negative: behind).

    Returns
    -------
    tuple of (offset, probability) pairs, sorted by offset
    """
    if sensing is None:
        return ((0, float(p_d)),)
    items: object = sensing.items() if isinstance(sensing, dict) else sensing
    try:
        pairs = [(key, value) for key, value in items]  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise ParameterError("sensing", f"sensing must be a dict {{offset: probability}} or "
                                        f"(offset, probability) pairs, got {sensing!r}") from None
    profile: dict[int, float] = {}
    for key, value in pairs:
        if isinstance(key, bool) or not isinstance(key, int | np.integer):
            raise ParameterError("sensing", f"sensing offsets must be integers, got {key!r} "
                                            f"in {sensing!r}")
        if int(key) in profile:
            raise ParameterError("sensing", f"sensing offset {int(key)} given twice in "
                                            f"{sensing!r}")
        profile[int(key)] = check_probability("sensing", value)
    result = tuple(sorted((k, v) for k, v in profile.items() if v > 0.0))
    if not result:
        raise ParameterError("sensing", f"sensing must detect somewhere (some probability > 0), "
                                        f"got {sensing!r}")
    return result


def _is_in_segment(profile: Profile) -> bool:
    """True for the paper's profile ``{0: p_d}``: then visits are counted (today's numbers)."""
    return len(profile) == 1 and profile[0][0] == 0


def miss_table(d: int, tau: int, profile: Profile, topology: str = "line") -> FloatArray:
    """Per-step miss probability of every segment from every state of one robot.

    Parameters
    ----------
    d, tau : int
    profile : sensing profile (:func:`sensing_profile`)
    topology : {"line", "ring"}
        On the ring the offset is taken modulo ``d`` into ``-d/2 < delta <= d/2``.

    Returns
    -------
    ndarray, float64, shape (2 * d * max(tau, 1), d)
        ``1 - sense[delta]`` with ``delta = (j - pos) * heading``.
    """
    width = max(tau, 1)
    idx = np.arange(2 * d * width, dtype=np.int64)
    pos, h, _ = state_parts(idx, width)
    direction = 1 - 2 * h
    delta = (np.arange(d)[None, :] - pos[:, None]) * direction[:, None]
    if topology == "ring":
        delta = np.mod(delta, d)
        delta = np.where(delta > d // 2, delta - d, delta)
    miss = np.ones(delta.shape)
    for offset, probability in profile:
        miss[delta == offset] = 1.0 - probability
    return miss


@dataclass(frozen=True)
class MoveGraph:
    """The moves as a graph: up to K successors per state, and the graph's symmetries.

    Attributes
    ----------
    successors : ndarray, int64, shape (S, K)
        Successor states, -1 where there is none. A walk is identified by its first state and
        the slot taken at every step.
    positions : ndarray, int64, shape (S,)
        Segment of each state.
    num_segments : int
    group : list of (state permutation (S,), slot permutation (K,), segment permutation (d,))
        Symmetries of the moves: ``successors[perm[s], slots[k]] == perm[successors[s, k]]``.
    """

    successors: IntArray
    positions: IntArray
    num_segments: int
    group: list[tuple[IntArray, IntArray, IntArray]]


def _symmetries(d: int, tau: int, topology: str) -> list[tuple[IntArray, IntArray, IntArray]]:
    """The moves' symmetry group: mirror (line), rotations and reflections (ring)."""
    width = max(tau, 1)
    idx = np.arange(2 * d * width, dtype=np.int64)
    pos, h, c = state_parts(idx, width)
    segments = np.arange(d, dtype=np.int64)
    slots = np.arange(2, dtype=np.int64)  # straight / turn: kept by every symmetry
    group = []
    shifts = [0] if topology == "line" else list(range(d))
    for shift in shifts:
        for mirrored in (False, True):
            if not mirrored:
                new_pos, new_h, new_seg = (pos + shift) % d, h, (segments + shift) % d
            elif topology == "line":
                new_pos, new_h, new_seg = d - 1 - pos, 1 - h, d - 1 - segments
            else:
                new_pos, new_h, new_seg = (shift - pos) % d, 1 - h, (shift - segments) % d
            group.append((flat_state(new_pos, new_h, c, width).astype(np.int64), slots,
                          new_seg.astype(np.int64)))
    return group


def _recurrent(successors: IntArray) -> IntArray:
    """Keep only moves a stationary process can use: inside a strongly connected component
    with a cycle (moves between components, and states on no cycle, carry no stationary flow).
    Duplicate successors of a state (no choice) are kept once, in the first slot."""
    n, k = successors.shape
    succ = successors.copy()
    for slot in range(1, k):
        dup = (succ[:, [slot]] == succ[:, :slot]).any(axis=1)
        succ[dup, slot] = -1
    ok = succ >= 0
    rows = np.repeat(np.arange(n), k)[ok.ravel()]
    graph = sp.csr_matrix((np.ones(rows.size), (rows, succ[ok])), shape=(n, n))
    _, label = connected_components(graph, directed=True, connection="strong")
    sizes = np.bincount(label, minlength=n)
    self_loop = (succ == np.arange(n)[:, None]).any(axis=1)
    alive = (sizes[label] > 1) | self_loop
    same = ok & (label[np.where(ok, succ, 0)] == label[:, None]) & alive[:, None]
    return np.where(same, succ, -1)


def model_graph(d: int, tau: int = 1, topology: str = "line") -> MoveGraph:
    """The moves of docs/model.md (:func:`moves`) as a :class:`MoveGraph` with its symmetries."""
    straight, turn = moves(d, tau, topology)
    return MoveGraph(np.stack([straight, turn], axis=1), _state_positions(d, tau), d,
                     _symmetries(d, tau, topology))


def count_walks(graph: MoveGraph, length: int, limit: int | None = None) -> int:
    """Number of walks of ``length`` states along the recurrent moves of ``graph``.

    With ``limit``, the count stops as soon as it exceeds ``limit`` (it never decreases with
    ``length``) and returns a number above ``limit``, so a huge ``length`` costs nothing.
    """
    succ = _recurrent(graph.successors)
    alive = [bool(a) for a in np.asarray((succ >= 0).any(axis=1)).tolist()]
    walks = [int(a) for a in alive]
    rows = succ.tolist()
    if not any(alive[s] and sum(x >= 0 for x in row) > 1 for s, row in enumerate(rows)):
        return int(sum(walks))  # no choice anywhere: one walk per state, whatever the length
    for _ in range(length - 1):
        walks = [sum(walks[x] for x in row if x >= 0) if alive[s] else 0
                 for s, row in enumerate(rows)]
        if limit is not None and sum(walks) > limit:
            break
    return int(sum(walks))


def count_windows(d: int, t: int, tau: int = 1, topology: str = "line") -> int:
    """Number of windows (walks of ``max(t, 2)`` states along recurrent moves) of the exact LP.

    Cheap (a dynamic programme over states), so sizes can be refused before any work.
    """
    d, t, tau, _, topology = _check_args(d, t, tau, 1.0, topology)
    # exact up to the largest budget; beyond it some number above WINDOWS_LIMIT
    return count_walks(model_graph(d, tau, topology), max(t, 2), WINDOWS_LIMIT)


def _enumerate(succ: IntArray, length: int) -> tuple[NDArray[np.int32], NDArray[np.int8]]:
    """Every walk of ``length`` states: (states (W, length) int32, slots (W, length-1) int8)."""
    alive = (succ >= 0).any(axis=1)
    states = np.flatnonzero(alive).astype(np.int32)[:, None]
    slots = np.zeros((states.shape[0], 0), dtype=np.int8)
    for _ in range(length - 1):
        nxt = succ[states[:, -1]]  # (W, K)
        parts_s = []
        parts_k = []
        for slot in range(succ.shape[1]):
            ok = nxt[:, slot] >= 0
            parts_s.append(np.concatenate(
                [states[ok], nxt[ok, slot, None].astype(np.int32)], axis=1))
            parts_k.append(np.concatenate(
                [slots[ok], np.full((int(ok.sum()), 1), slot, dtype=np.int8)], axis=1))
        states = np.concatenate(parts_s)
        slots = np.concatenate(parts_k)
    return states, slots


def _encode(first: IntArray, slots: NDArray[np.int8], base: int) -> NDArray[np.int64]:
    """Exact integer key of walks given by first state and slot sequence (fits int64)."""
    key = first.astype(np.int64)
    for col in range(slots.shape[1]):
        key = key * base + slots[:, col]
    return key


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class MemoryChain:
    """A patrol with memory: a Markov chain on the robot's last ``L - 1`` states.

    Attributes
    ----------
    histories : ndarray, int64, shape (U, L - 1)
        Flat states of each history, oldest first.
    stationary : ndarray, float64, shape (U,)
        Long-run frequency of each history.
    next_state : ndarray, int64, shape (U, K)
        The states that may follow; -1 where there is none.
    next_probability : ndarray, float64, shape (U, K)
        Their probabilities (each row sums to 1).
    next_history : ndarray, int64, shape (U, K)
        Index of the history after each move; -1 where there is none.
    """

    histories: IntArray
    stationary: FloatArray
    next_state: IntArray
    next_probability: FloatArray
    next_history: IntArray

    def index(self) -> dict[tuple[int, ...], int]:
        """History (tuple of flat states) -> its row."""
        return {tuple(row): i for i, row in enumerate(self.histories.tolist())}


def _chain_from_windows(windows: IntArray, probabilities: FloatArray) -> MemoryChain:
    prefix = windows[:, :-1]
    suffix = windows[:, 1:]
    nodes, inverse = np.unique(np.concatenate([prefix, suffix]), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    m = windows.shape[0]
    pre, suf = inverse[:m], inverse[m:]
    u = nodes.shape[0]
    outflow = np.bincount(pre, weights=probabilities, minlength=u)
    width = int(np.bincount(pre, minlength=u).max()) if m else 1
    next_state = np.full((u, width), -1, dtype=np.int64)
    next_prob = np.zeros((u, width))
    next_hist = np.full((u, width), -1, dtype=np.int64)
    order = np.argsort(pre, kind="stable")
    # rank of each window among those leaving the same history
    first_of = np.searchsorted(pre[order], pre[order])
    rank = np.arange(m) - first_of
    rows = pre[order]
    next_state[rows, rank] = windows[order, -1]
    next_prob[rows, rank] = probabilities[order] / outflow[rows]
    next_hist[rows, rank] = suf[order]
    return MemoryChain(nodes.astype(np.int64), outflow / outflow.sum(), next_state, next_prob,
                       next_hist)


def chain_coverage(chain: MemoryChain, positions: IntArray, num_segments: int, t: int,
                   p_d: float, miss_per_state: FloatArray | None = None) -> FloatArray:
    """Exact detection probability of each segment for a blind attack of ``t`` steps.

    The attack starts at a random time of the stationary chain: the history at its time 0 holds
    its first ``L - 1`` steps, and the chain supplies the rest (any ``t >= 1``).

    Parameters
    ----------
    chain : MemoryChain
    positions : ndarray, int64, shape (S,)
        Segment of each flat state.
    num_segments : int
    t : int
    p_d : float
    miss_per_state : ndarray, float64, shape (S, num_segments), optional
        With a sensing profile: the miss probability of each segment in one step from each
        state (:func:`miss_table`); ``p_d`` and ``positions`` then only shape the arrays.

    Returns
    -------
    ndarray, float64, shape (num_segments,)
    """
    if miss_per_state is not None:
        return _sensed_chain_coverage(chain, np.asarray(miss_per_state, dtype=np.float64), t)
    positions = np.asarray(positions, dtype=np.int64)
    hist_pos = positions[chain.histories]  # (U, L-1)
    u, h_len = hist_pos.shape
    miss = 1.0 - p_d
    segments = np.arange(num_segments)
    covered = min(h_len, t)
    visits = (hist_pos[:, :covered, None] == segments).sum(axis=1)  # (U, d)
    # g[u, j] = E[miss ** (visits of j in the next r states after history u)]
    g = np.ones((u, num_segments))
    for _ in range(t - covered):
        new = np.zeros((u, num_segments))
        for slot in range(chain.next_state.shape[1]):
            ok = chain.next_history[:, slot] >= 0
            own = positions[chain.next_state[ok, slot]][:, None] == segments
            new[ok] += (chain.next_probability[ok, slot, None]
                        * g[chain.next_history[ok, slot]] * np.where(own, miss, 1.0))
        g = new
    return np.asarray(1.0 - chain.stationary @ ((miss ** visits) * g), dtype=np.float64)


def _sensed_chain_coverage(chain: MemoryChain, miss: FloatArray, t: int) -> FloatArray:
    """:func:`chain_coverage` with a per-state miss table (sensing profiles)."""
    u, h_len = chain.histories.shape
    covered = min(h_len, t)
    seen = np.prod(miss[chain.histories[:, :covered]], axis=1)  # (U, segments)
    g = np.ones((u, miss.shape[1]))
    for _ in range(t - covered):
        new = np.zeros_like(g)
        for slot in range(chain.next_state.shape[1]):
            ok = chain.next_history[:, slot] >= 0
            new[ok] += (chain.next_probability[ok, slot, None]
                        * g[chain.next_history[ok, slot]] * miss[chain.next_state[ok, slot]])
        g = new
    return np.asarray(1.0 - chain.stationary @ (seen * g), dtype=np.float64)


@dataclass(frozen=True)
class GameValue:
    """The exact game value and an optimal patrol (see :func:`game_value`).

    Attributes
    ----------
    d, t, tau, p_d, topology : the model
    value : float
        V, the detection probability the optimal patrol guarantees at every segment and time.
    windows : ndarray, int64, shape (M, L)
        The windows with positive probability (flat states ``(pos * 2 + h) * max(tau, 1) + c``).
    probabilities : ndarray, float64, shape (M,)
        Their probabilities under the symmetric optimum (sum 1).
    coverage : ndarray, float64, shape (d,)
        Detection probability of each segment under that patrol (all >= value).
    binding : ndarray, int64
        Segments whose coverage equals V (within 1e-7).
    attack : ndarray, float64, shape (d,)
        An optimal mixed strategy of the intruder over segments (the LP's duals): against it no
        patrol detects with probability above V.
    num_windows : int
        Windows of the full LP (before symmetry).
    num_variables, num_constraints : int
        Size of the LP actually solved.
    build_seconds, solve_seconds : float
        Wall time to build the LP and to solve it.
    solver : str
    """

    d: int
    t: int
    tau: int
    p_d: float
    topology: str
    value: float
    windows: IntArray
    probabilities: FloatArray
    coverage: FloatArray
    binding: IntArray
    attack: FloatArray
    num_windows: int
    num_variables: int
    num_constraints: int
    build_seconds: float
    solve_seconds: float
    solver: str = SOLVER
    #: the sensing profile, (offset, probability) pairs; ((0, p_d),) is the paper's model
    sensing: tuple[tuple[int, float], ...] = ()

    def memory_chain(self) -> MemoryChain:
        """The optimal patrol as a Markov chain on its last ``L - 1`` states."""
        return _chain_from_windows(self.windows, self.probabilities)

    def to_json(self) -> dict[str, object]:
        """Summary as plain Python values (no window lists)."""
        return {
            "d": self.d, "t": self.t, "tau": self.tau, "p_d": self.p_d,
            "topology": self.topology, "value": self.value,
            "coverage": self.coverage.tolist(), "binding": self.binding.tolist(),
            "attack": self.attack.tolist(), "support_windows": int(self.windows.shape[0]),
            "num_windows": self.num_windows, "num_variables": self.num_variables,
            "num_constraints": self.num_constraints, "build_seconds": self.build_seconds,
            "solve_seconds": self.solve_seconds, "solver": self.solver,
            "sensing": {str(k): v for k, v in (self.sensing or ((0, self.p_d),))},
        }


# ----------------------------------------------------------------------------- the LP
@dataclass
class _Lp:
    windows: NDArray[np.int32]  # (W, L) every window
    orbit_of: IntArray          # window -> orbit
    num_orbits: int
    orbit_size: FloatArray
    flow: sp.csr_matrix         # node orbits x window orbits
    cover: FloatArray           # segment orbits x window orbits
    segment_reps: IntArray
    segment_orbit: IntArray     # segment -> index into segment_reps


def _build(graph: MoveGraph, t: int, p_d: float, length: int, relaxed: bool,
           max_windows: int, miss_per_state: FloatArray | None = None) -> _Lp:
    succ = _recurrent(graph.successors)
    total = count_walks(graph, length, max_windows)
    if total > max_windows:
        raise ParameterError(
            "t", f"t={t} needs {total} windows of {length} states, more than the budget of "
                 f"{max_windows}; use game_value_bound for bounds")
    windows, slots = _enumerate(succ, length)
    base = succ.shape[1]
    canon = canon_pre = canon_suf = None
    for perm, slot_perm, _ in graph.group:
        mapped = slot_perm[slots].astype(np.int8)
        key = _encode(perm[windows[:, 0]], mapped, base)
        pre = _encode(perm[windows[:, 0]], mapped[:, :-1], base)
        suf = _encode(perm[windows[:, 1]], mapped[:, 1:], base)
        canon = key if canon is None else np.minimum(canon, key)
        canon_pre = pre if canon_pre is None else np.minimum(canon_pre, pre)
        canon_suf = suf if canon_suf is None else np.minimum(canon_suf, suf)
    assert canon is not None and canon_pre is not None and canon_suf is not None
    _, orbit_of = np.unique(canon, return_inverse=True)
    orbit_of = orbit_of.reshape(-1)
    num_orbits = int(orbit_of.max()) + 1
    orbit_size = np.bincount(orbit_of, minlength=num_orbits).astype(np.float64)
    nodes, node_of = np.unique(np.concatenate([canon_pre, canon_suf]), return_inverse=True)
    w = windows.shape[0]
    flow = sp.csr_matrix(
        (np.concatenate([np.ones(w), -np.ones(w)]),
         (node_of.reshape(-1), np.concatenate([orbit_of, orbit_of]))),
        shape=(nodes.size, num_orbits))
    flow.sum_duplicates()
    flow.eliminate_zeros()
    seg_canon = np.min(np.stack([g[2] for g in graph.group]), axis=0)
    segment_reps, segment_orbit = np.unique(seg_canon, return_inverse=True)
    pos = graph.positions[windows]  # (W, L)
    rows = []
    miss = 1.0 - p_d
    for j in segment_reps:
        if miss_per_state is not None:  # a sensing profile: products of per-step misses
            step_miss = miss_per_state[windows, j]  # (W, L)
            if not relaxed:
                coef = 1.0 - np.prod(step_miss[:, :t], axis=1)
            else:  # the same over-estimate with "detected at the last step" sensed
                coef = (1.0 - np.prod(step_miss, axis=1)
                        + (t - length) * (1.0 - step_miss[:, -1])
                        * np.prod(step_miss[:, :-1], axis=1))
            rows.append(np.bincount(orbit_of, weights=coef, minlength=num_orbits))
            continue
        here = pos == j
        if not relaxed:
            coef = 1.0 - miss ** here[:, :t].sum(axis=1)
        else:  # game_value_bound's over-estimate (see its docstring)
            coef = (1.0 - miss ** here.sum(axis=1)
                    + (t - length) * p_d * here[:, -1] * miss ** here[:, :-1].sum(axis=1))
        rows.append(np.bincount(orbit_of, weights=coef, minlength=num_orbits))
    return _Lp(windows, orbit_of, num_orbits, orbit_size, flow, np.stack(rows),
               segment_reps.astype(np.int64), segment_orbit.reshape(-1).astype(np.int64))


_HIGHS_LOCK = threading.Lock()
_HIGHS_BANNER_SHOWN = False


def _new_highs() -> highspy.Highs:
    """A silent HiGHS instance.

    HiGHS prints a banner to standard output when the first instance of a process is created,
    before any option can be set; that would corrupt a command's ``--json`` output, so the first
    construction runs with file descriptor 1 pointed at /dev/null.
    """
    global _HIGHS_BANNER_SHOWN
    with _HIGHS_LOCK:
        if not _HIGHS_BANNER_SHOWN:
            _HIGHS_BANNER_SHOWN = True
            try:
                sys.stdout.flush()
                saved = os.dup(1)
            except (OSError, ValueError, AttributeError):
                saved = -1
            if saved >= 0:
                devnull = os.open(os.devnull, os.O_WRONLY)
                try:
                    os.dup2(devnull, 1)
                    highs = highspy.Highs()
                finally:
                    os.dup2(saved, 1)
                    os.close(saved)
                    os.close(devnull)
            else:
                highs = highspy.Highs()
        else:
            highs = highspy.Highs()
    highs.setOptionValue("output_flag", False)
    return highs


def _run_interruptibly(highs: highspy.Highs) -> bool:
    """Run HiGHS in its own thread so that Ctrl-C stops it; return False if interrupted.

    ``highs.run()`` in the main thread holds the interrupt until the solve ends (seconds to
    minutes on large LPs). Here the main thread waits in short slices; on ``KeyboardInterrupt``
    it asks HiGHS to stop (the simplex checks a user-interrupt callback) and waits for the
    thread, so the caller learns of the interrupt within a fraction of a second.
    """
    highs.HandleUserInterrupt = True
    solver = highs.startSolve()
    try:
        while solver.is_alive():
            solver.join(0.05)
    except KeyboardInterrupt:
        highs.cancelSolve()
        solver.join()
        highs.HandleUserInterrupt = False  # drops the callbacks' reference to the instance
        return False
    return True


def _solve(lp: _Lp) -> tuple[float, FloatArray, FloatArray, float]:
    """Solve with HiGHS' dual simplex; return (value, y per orbit, duals per segment orbit, s).

    Presolve is off: on this LP (a circulation plus a handful of coverage rows) it took longer
    than the whole simplex solve (measured in benchmarks/bench_game.py).
    """
    n = lp.num_orbits
    k = lp.segment_reps.size
    rows_eq = lp.flow.shape[0] + 1
    matrix = sp.vstack([
        sp.hstack([lp.flow, sp.csr_matrix((lp.flow.shape[0], 1))]),
        sp.csr_matrix(np.concatenate([lp.orbit_size, [0.0]])[None, :]),
        sp.hstack([-sp.csr_matrix(lp.cover), sp.csr_matrix(np.ones((k, 1)))]),
    ]).tocsc()
    inf = highspy.kHighsInf
    cost = np.zeros(n + 1)
    cost[-1] = -1.0  # maximise V
    bound = np.zeros(rows_eq)
    bound[-1] = 1.0
    highs = _new_highs()
    highs.setOptionValue("presolve", "off")
    start = time.perf_counter()
    # the array form of passModel: the HighsLp attribute setters copy element by element
    highs.passModel(
        n + 1, rows_eq + k, int(matrix.nnz), int(highspy.MatrixFormat.kColwise),
        int(highspy.ObjSense.kMinimize), 0.0, cost,
        np.concatenate([np.zeros(n), [-inf]]), np.full(n + 1, inf),
        np.concatenate([bound, np.full(k, -inf)]), np.concatenate([bound, np.zeros(k)]),
        matrix.indptr.astype(np.int32), matrix.indices.astype(np.int32),
        matrix.data.astype(np.float64), np.zeros(n + 1, dtype=np.int32))
    if not _run_interruptibly(highs):
        # an instance still referenced (by this frame, through the traceback) when the
        # interpreter shuts down aborts the process: free it before raising the interrupt
        del highs
        raise KeyboardInterrupt
    seconds = time.perf_counter() - start
    status = highs.getModelStatus()
    if status != highspy.HighsModelStatus.kOptimal:  # pragma: no cover - always feasible
        raise RuntimeError(f"HiGHS did not solve the game LP: {highs.modelStatusToString(status)}")
    solution = highs.getSolution()
    x = np.asarray(solution.col_value, dtype=np.float64)
    duals = np.abs(np.asarray(solution.row_dual, dtype=np.float64)[rows_eq:])
    return float(x[-1]), x[:n], duals, seconds


def _window_distribution(lp: _Lp, y: FloatArray) -> tuple[IntArray, FloatArray]:
    prob = np.clip(y[lp.orbit_of], 0.0, None)
    keep = prob > 1e-13
    prob = prob[keep]
    return lp.windows[keep].astype(np.int64), prob / prob.sum()


def _attack(lp: _Lp, duals: FloatArray, d: int) -> FloatArray:
    counts = np.bincount(lp.segment_orbit, minlength=lp.segment_reps.size)
    attack = duals[lp.segment_orbit] / counts[lp.segment_orbit]
    total = attack.sum()
    return attack / total if total > 0 else np.full(d, 1.0 / d)


def _coverage(windows: IntArray, prob: FloatArray, positions: IntArray, d: int, t: int,
              p_d: float, miss_per_state: FloatArray | None = None) -> FloatArray:
    if miss_per_state is not None:
        seen = np.prod(miss_per_state[windows[:, :t]], axis=1)  # (W, d)
        return np.asarray(prob @ (1.0 - seen), dtype=np.float64)
    pos = positions[windows[:, :t]]
    visits = (pos[:, :, None] == np.arange(d)).sum(axis=1)
    return np.asarray(prob @ (1.0 - (1.0 - p_d) ** visits), dtype=np.float64)


def graph_game_value(graph: MoveGraph, t: int, p_d: float = 1.0,
                     max_windows: int = MAX_WINDOWS, miss_per_state: FloatArray | None = None
                     ) -> tuple[float, IntArray, FloatArray, FloatArray, FloatArray, _Lp,
                                float, float]:
    """The LP of :func:`game_value` for any move graph (used for the literature's lazy walk).

    ``miss_per_state`` (shape (S, segments)): per-step miss probabilities of a sensing profile
    (:func:`miss_table`); None counts visits with ``p_d``. It must be invariant under
    ``graph.group`` (the model's profiles are).
    """
    start = time.perf_counter()
    length = max(t, 2)
    lp = _build(graph, t, p_d, length, False, max_windows, miss_per_state)
    build = time.perf_counter() - start
    value, y, duals, solve = _solve(lp)
    windows, prob = _window_distribution(lp, y)
    coverage = _coverage(windows, prob, graph.positions, graph.num_segments, t, p_d,
                         miss_per_state)
    return value, windows, prob, coverage, _attack(lp, duals, graph.num_segments), lp, build, \
        solve


def game_value(d: int, t: int, tau: int = 1, p_d: float = 1.0, topology: str = "line",
               max_windows: int = MAX_WINDOWS, sensing: object = None) -> GameValue:
    """The game value V of docs/model.md by its linear programme, and an optimal patrol.

    Parameters
    ----------
    d : int
        Segments per section, >= 1 (>= 2 when ``tau = 0``).
    t : int
        Penetration time, >= 1.
    tau : int
        Turn cost, >= 0 (0: free turns).
    p_d : float
        Detection probability per step, in (0, 1].
    topology : {"line", "ring"}
    max_windows : int
        Refuse (:class:`~analytic.errors.ParameterError` naming ``t``) when the LP would have
        more windows than this (see :func:`count_windows`); :func:`game_value_bound` handles
        larger sizes.
    sensing : dict {offset: probability} or pairs, optional
        A sensing profile (docs/model.md, sensing): a window then detects segment ``j`` with
        probability ``1 - prod over its steps of (1 - sense[delta(step, j)])``. None (or
        ``{0: p_d}``) is the in-segment model, computed by counting visits as before. With a
        profile, ``p_d`` must be left at 1.0 or equal ``sensing[0]``.

    Returns
    -------
    GameValue

    Examples
    --------
    >>> round(game_value(8, 5, tau=0).value * 12, 9)
    5.0
    """
    d, t, tau, p_d, topology = _check_args(d, t, tau, p_d, topology)
    max_windows = _check_budget(max_windows)
    profile, p_d, miss = _game_sensing(sensing, p_d, d, tau, topology)
    graph = model_graph(d, tau, topology)
    value, windows, prob, coverage, attack, lp, build, solve = graph_game_value(
        graph, t, p_d, max_windows, miss)
    binding = np.flatnonzero(coverage <= value + 1e-7).astype(np.int64)
    return GameValue(d, t, tau, p_d, topology, value, windows, prob, coverage, binding, attack,
                     int(lp.windows.shape[0]), lp.num_orbits + 1,
                     lp.flow.shape[0] + 1 + lp.segment_reps.size, build, solve,
                     sensing=profile)


def _game_sensing(sensing: object, p_d: float, d: int, tau: int, topology: str
                  ) -> tuple[Profile, float, FloatArray | None]:
    """(profile, p_d to record, miss table or None for the in-segment count path)."""
    if sensing is None:
        return ((0, p_d),), p_d, None
    profile = sensing_profile(sensing)
    in_segment = dict(profile).get(0, 0.0)
    if p_d != 1.0 and p_d != in_segment:
        raise ParameterError("p_d", f"p_d={p_d} disagrees with sensing[0]={in_segment} of "
                                    f"sensing={sensing!r}")
    if _is_in_segment(profile):  # {0: p}: exactly the count path of p_d = p
        return profile, in_segment, None
    return profile, in_segment, miss_table(d, tau, profile, topology)


@dataclass(frozen=True)
class GameBound:
    """Bounds on V for sizes beyond the exact LP (see :func:`game_value_bound`).

    Attributes
    ----------
    upper : float
        An upper bound on V (the relaxed LP's value, capped at 1).
    lower : float
        The blind value of the patrol the relaxation defines (a Markov chain on its last
        ``window - 1`` states), evaluated exactly for attacks of ``t`` steps: a lower bound.
    window : int
        Window length L of the relaxation.
    chain : MemoryChain
        That patrol.
    coverage : ndarray, float64, shape (d,)
        Its exact detection probability per segment.
    num_windows, num_variables, num_constraints : int
    seconds : float
    """

    d: int
    t: int
    tau: int
    p_d: float
    topology: str
    upper: float
    lower: float
    window: int
    chain: MemoryChain
    coverage: FloatArray
    num_windows: int
    num_variables: int
    num_constraints: int
    seconds: float
    #: the sensing profile, as in :class:`GameValue`
    sensing: tuple[tuple[int, float], ...] = ()

    @property
    def gap(self) -> float:
        """upper - lower."""
        return self.upper - self.lower


def game_value_bound(d: int, t: int, tau: int = 1, p_d: float = 1.0, topology: str = "line",
                     window: int | None = None, max_windows: int = BOUND_WINDOWS,
                     sensing: object = None) -> GameBound:
    """Upper and lower bounds on V from an LP over windows of ``window <= t`` states.

    Why the relaxed value is an upper bound: take any stationary patrol and a segment j. The
    intruder is detected in steps ``0..t-1`` iff it is detected in ``0..L-1`` or first detected
    at some step ``i`` in ``L..t-1``. The latter implies "detected at ``i`` and not in the
    ``L - 1`` steps before", whose probability is, by stationarity, the same for every ``i``:
    ``E[p_d [s_{L-1} in j] (1 - p_d) ** (visits of j in 0..L-2)]``. So

        P(detected) <= E[1 - (1 - p_d) ** visits_j(0..L-1)]
                       + (t - L) E[p_d [s_{L-1} in j] (1 - p_d) ** visits_j(0..L-2)],

    a linear function of the distribution of the patrol's L-windows, which are shift-consistent.
    The max over shift-consistent distributions of the min over j of the right-hand side is
    therefore at least V. With ``L = t`` the second term vanishes: :func:`game_value`'s LP.

    The lower bound is exact: the optimal L-window distribution is a patrol (a Markov chain on
    its last ``L - 1`` states), and :func:`chain_coverage` computes its detection of t-step
    attacks.

    Parameters
    ----------
    window : int, optional
        L in ``2..max(t, 2)``; default: the largest whose LP fits ``max_windows``.
    sensing : optional
        A sensing profile, as in :func:`game_value` (the argument above holds with "detected
        at step i" meaning sensed at step i).
    """
    d, t, tau, p_d, topology = _check_args(d, t, tau, p_d, topology)
    max_windows = _check_budget(max_windows)
    profile, p_d, miss = _game_sensing(sensing, p_d, d, tau, topology)
    graph = model_graph(d, tau, topology)
    top = max(t, 2)
    if window is None:
        window = 2
        while window < top and count_walks(graph, window + 1, max_windows) <= max_windows:
            window += 1
    length = check_int("window", window, 2)
    if length > top:
        raise ParameterError("window", f"window must be in 2..{top}, got {length}")
    start = time.perf_counter()
    lp = _build(graph, t, p_d, length, length < t, max_windows, miss)
    value, y, _, _ = _solve(lp)
    windows, prob = _window_distribution(lp, y)
    chain = _chain_from_windows(windows, prob)
    coverage = chain_coverage(chain, graph.positions, d, t, p_d, miss)
    seconds = time.perf_counter() - start
    return GameBound(d, t, tau, p_d, topology, min(1.0, value), float(coverage.min()), length,
                     chain, coverage, int(lp.windows.shape[0]), lp.num_orbits + 1,
                     lp.flow.shape[0] + 1 + lp.segment_reps.size, seconds, sensing=profile)


def published_line_value(n: int, m: int) -> float | None:
    """Value of the line patrolling game where the literature's closed form is used here.

    Papadaki, Alpern, Lidbetter & Morton (2016), for a Patroller who may also stay put:
    ``1/n`` for ``m = 1``, ``m / (2(n - 1))`` for ``n <= m <= 2(n - 1)``, ``1`` for
    ``m >= 2(n - 1)`` (and ``n = 1``). ``None`` for ``1 < m < n``, where docs/game.md explains
    why this project does not use a formula.
    """
    n = check_int("n", n)
    m = check_int("m", m)
    if n == 1 or m >= 2 * (n - 1):
        return 1.0
    if m == 1:
        return 1.0 / n
    if m >= n:
        return m / (2.0 * (n - 1))
    return None


__all__ = [
    "BOUND_WINDOWS",
    "MAX_WINDOWS",
    "GameBound",
    "GameValue",
    "MemoryChain",
    "MoveGraph",
    "chain_coverage",
    "count_walks",
    "count_windows",
    "game_value",
    "game_value_bound",
    "graph_game_value",
    "miss_table",
    "model_graph",
    "moves",
    "published_line_value",
    "sensing_profile",
]
