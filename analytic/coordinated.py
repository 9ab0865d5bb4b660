"""Exact bounds on team values under the shared draw, where the joint chain is out of reach.

Under ``coupling="coordinated"`` one uniform ``u`` per step moves every free robot (robot ``r``
goes straight iff ``u < p_r(s_r)``), so the robots' chains are coupled along the whole fence and
the long-run joint law does not factor. Three facts still hold (docs/model.md, "Bounds under the
shared draw"):

1. the process of any subset of the robots is itself a Markov chain (each robot's move depends
   only on its own state and the shared ``u``);
2. so the time-averaged (Cesàro) law of the joint chain from a start, projected onto a subset,
   is that subset's time-averaged law from the projected start, and the projection of its
   support is the subset's long-run support;
3. a segment's ppd and occupancy depend only on the robots that can sense or occupy it.

Cut the fence into consecutive *blocks* of segments, each small enough that the chain of the
robots that sense or occupy it (its *block chain*) can be built. Every block's own statistics are
then exact, and the whole fence's value is bounded by what those marginals allow:

``strong_avg`` = ``E[min_j g_j]``, ``g_j`` = ppd of segment ``j`` if unoccupied, else 1 (so the
    minimum is the state's strong value, and 1 where every segment is occupied, the value of
    :data:`analytic.objectives.EMPTY_VALUE`). With ``M_B = min_{j in B} g_j`` and
    ``F_B(v) = P(M_B < v)`` exact on block ``B``'s chain,
    ``E[min_j g_j] = int_0^1 P(M_B >= v for all B) dv`` and, for every ``v``, the Fréchet bounds
    ``max(0, 1 - sum_B F_B(v)) <= P(all M_B >= v) <= min_B (1 - F_B(v))`` give
    ``lower = int max(0, 1 - sum_B F_B) dv`` and ``upper = int min_B (1 - F_B) dv``. Both are
    integrals of step functions (exact sums). The lower bound is at least ``strong`` (every
    ``F_B`` is 0 below it) and the upper bound at most ``min_j E[g_j]``; with one block they meet.
``weak`` = ``E[X / (N - D)]``, ``X`` the sum of the unoccupied segments' ppd, ``D`` the number of
    occupied segments. Both split over blocks, ``X = sum_B X_B``, ``D = sum_B D_B``; every
    ``D_B`` lies between its least and largest value on its block chain's long-run support, so
    for the part of block ``B``: ``D = D_B + R_B`` with ``R_B`` between the sums of the other
    blocks' least and largest values (and ``D <= k``), and
    ``sum_B E[X_B / (N - D_B - Rmin_B)] <= weak <= sum_B E[X_B / (N - D_B - Rmax_B)]``, each
    term exact on ``B``'s chain. Where ``D`` cannot vary (disjoint territories) they meet.
``strong``, ``blind``
    exact by :func:`analytic.team.team_value` (segment by segment); returned as exact.
Teams whose reachable joint chain is small (``method="auto"``)
    the joint states reachable from the start under the shared draw, searched for up to
    :data:`REACHABLE_STATES` (rows of states, not product codes, so any k): robots following
    one table (a shared actor) move almost in lockstep even on territories of unequal length,
    and their chain stays small (84 states at k = 8 .. 64 on the benchmark's fences) while its
    product space has up to 1e73 states; the value on it is exact.
Deterministic policies (every straight-probability 0 or 1)
    the joint chain is one path into one cycle under any coupling: the value is the average
    of the exact state values (:class:`TeamStateValues`) around the cycle, returned as exact.

:func:`team_bounds` returns a :class:`ValueBounds`: the interval, labelled (``exact`` where the two
ends meet, or where the value itself was computable), with the number of blocks used.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

import analytic.team as team
from analytic.errors import ParameterError
from analytic.joint import _strides as joint_strides
from analytic.joint import closed_classes
from analytic.model import FenceModel, FloatArray, IntArray
from analytic.objective_registry import objective_spec
from analytic.objectives import (
    EMPTY_VALUE,
    Objective,
    sparse_stationary_distribution,
    team_objective,
)

__all__ = ["BLOCK_STATES", "EXACT_STATES", "MAX_CYCLE", "PAIR_STATES", "REACHABLE_STATES",
           "TeamStateValues", "ValueBounds", "beyond_joint_chain", "bound_blocks", "team_bounds"]

#: default most product-space states of one block chain (the robots sensing or occupying the
#: block's segments); larger blocks give tighter bounds at more cost
BLOCK_STATES = 20_000
#: default most product-space states of the chain of two neighbouring blocks (``strong_avg``)
PAIR_STATES = 60_000
#: ``method="auto"``: teams whose whole product space is at most this get the exact value
EXACT_STATES = 200_000
#: ``method="auto"``: the whole team's chain is built when at most this many joint states are
#: reachable from the start (found by a search that stops there)
REACHABLE_STATES = 50_000
#: deterministic policies: longest path to and around the joint cycle walked exactly
MAX_CYCLE = 100_000
#: two ends closer than this are reported as one exact value
_EXACT_TOL = 1e-12
_METHODS = ("auto", "bounds")
#: block chains' classes up to this size get GTH, larger ones a sparse solve
_DENSE_CLASS = 200


@dataclass(frozen=True)
class ValueBounds:
    """Exact bounds ``lower <= value <= upper`` on a team's long-run value, labelled.

    Attributes
    ----------
    objective : str
    lower, upper : float
        Exact bounds (no sampling error); equal when the value is known exactly.
    blocks : int
        Block chains the bounds were assembled from (0: the value itself was computed, by
        :func:`analytic.team.team_value`).
    """

    objective: str
    lower: float
    upper: float
    blocks: int = 0

    @property
    def exact(self) -> bool:
        """Whether the bounds meet (to 1e-12): the value is then known exactly."""
        return self.upper - self.lower <= _EXACT_TOL

    @property
    def width(self) -> float:
        """``upper - lower``."""
        return self.upper - self.lower

    @property
    def label(self) -> str:
        """``"exact"`` or ``"exact bounds"``: what the numbers are."""
        return "exact" if self.exact else "exact bounds"

    def describe(self, digits: int = 4) -> str:
        """``"0.6123 (exact)"`` or ``"between 0.5012 and 0.6423 (exact bounds)"``."""
        if self.exact:
            return f"{self.lower:.{digits}f} (exact)"
        return f"between {self.lower:.{digits}f} and {self.upper:.{digits}f} (exact bounds)"

    def __str__(self) -> str:
        return self.describe()

    def covers(self, value: float, tol: float = 0.0) -> bool:
        """Whether ``lower - tol <= value <= upper + tol``."""
        return bool(self.lower - tol <= value <= self.upper + tol)

    def to_json(self) -> dict[str, object]:
        """Plain values, with the label."""
        return {"objective": self.objective, "lower": self.lower, "upper": self.upper,
                "exact": self.exact, "kind": self.label, "blocks": self.blocks}


# ----------------------------------------------------------------------------- blocks
def _check_limit(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ParameterError(name, f"{name} must be an integer >= 1, got {value!r}")
    if value > team.JOINT_STATES_LIMIT:
        raise ParameterError(name, f"{name} must be at most {team.JOINT_STATES_LIMIT:.0e} "
                                   f"(analytic.team.JOINT_STATES_LIMIT), got {value!r}")
    return int(value)


def _segment_teams(model: FenceModel, robots: list[team._Robot]) -> list[tuple[int, ...]]:
    """For every segment, the robots that can sense or occupy it."""
    sensers = team._sensers(robots)
    occupiers = team._occupiers(model)
    return [tuple(sorted(set(s) | set(o))) for s, o in zip(sensers, occupiers, strict=True)]


Block = tuple[IntArray, tuple[int, ...]]


def bound_blocks(model: FenceModel, block_states: int = BLOCK_STATES) -> list[Block]:
    """The blocks :func:`team_bounds` cuts the fence into: ``(segments, robots)`` each.

    Consecutive segments join a block while the product space of the robots that sense or
    occupy them stays within ``block_states`` (checked up front; no chain is built).

    Parameters
    ----------
    model : FenceModel
    block_states : int
        Most product-space states of one block chain.

    Returns
    -------
    list of (int array of segments, tuple of robots)

    Raises
    ------
    ParameterError
        Naming ``block_states`` when one segment alone needs more (its robots and sizes named).
    """
    model = team._check_model(model)
    limit = _check_limit("block_states", block_states)
    robots = team._robot_chains(model, [np.full((d, 2), 0.5) for d in model.territory_lengths])
    return _blocks(model, robots, limit)


def _blocks(model: FenceModel, robots: list[team._Robot], limit: int) -> list[Block]:
    sizes = [robot.n for robot in robots]
    out: list[Block] = []
    segments: list[int] = []
    members: set[int] = set()
    for j, key in enumerate(_segment_teams(model, robots)):
        alone = math.prod(sizes[r] for r in key)
        if alone > limit:
            raise ParameterError(
                "block_states", f"block_states: segment {j} is sensed or occupied by robots "
                                f"{list(key)}, whose chain has up to {alone} states (product of "
                                f"{[sizes[r] for r in key]}), over block_states={limit}")
        joined = members | set(key)
        if segments and math.prod(sizes[r] for r in joined) > limit:
            out.append((np.asarray(segments, dtype=np.int64), tuple(sorted(members))))
            segments, joined = [], set(key)
        segments.append(j)
        members = joined
    if segments:
        out.append((np.asarray(segments, dtype=np.int64), tuple(sorted(members))))
    return out


# ----------------------------------------------------------------------------- block statistics
@dataclass
class _BlockLaw:
    """A chain's long-run law restricted to its support, and the statistics of its blocks."""

    weights: FloatArray      # (n,) long-run frequencies of the support states
    strong: FloatArray       # (n, b) per block: min over the block's segments of g_j
    free_ppd: FloatArray     # (n,) sum of the blocks' unoccupied segments' ppd
    occupied: IntArray       # (n,) occupied segments of the blocks
    shared: IntArray         # (n,) robots beyond the first on the blocks' segments (collisions)


def _block_law(model: FenceModel, robots: list[team._Robot], flat: tuple[int, ...],
               groups: Sequence[IntArray]) -> _BlockLaw:
    """The chain of the robots that sense or occupy the segments of ``groups`` (one block, or
    two neighbouring ones), from the projection of the start."""
    columns = np.concatenate(list(groups))
    teams = _segment_teams(model, robots)
    members = tuple(sorted({r for j in columns for r in teams[int(j)]}))
    sub = [robots[r] for r in members]
    team._check_joint_size([robot.n for robot in sub],
                           team._outcome_count(len(sub), model.coupling), len(columns),
                           f"the block chain of segments {columns[0]}-{columns[-1]}")
    chain = team._explore(sub, list(members), tuple(flat[r] for r in members), model.coupling)
    freq = _frequencies(chain)
    ppd, unoccupied = team._chain_ppd(model, robots, chain, columns, team._sensers(robots))
    keep = freq > 0.0
    g = np.where(unoccupied, np.clip(ppd, 0.0, 1.0), 1.0)[keep]
    states = chain.states[keep]
    on = np.stack([robots[r].segment[states[:, i]] for i, r in enumerate(members)], axis=1)
    counts = (on[:, :, None] == columns[None, None, :]).sum(axis=1)        # robots per segment
    edges = np.cumsum([0] + [group.size for group in groups])
    strong = np.stack([g[:, a:b].min(axis=1) for a, b in itertools.pairwise(edges)],
                      axis=1)
    return _BlockLaw(freq[keep] / freq[keep].sum(), strong,
                     np.where(unoccupied, ppd, 0.0)[keep].sum(axis=1),
                     (counts > 0).sum(axis=1).astype(np.int64),
                     np.maximum(counts - 1, 0).sum(axis=1).astype(np.int64))


def _frequencies(chain: team._Chain) -> FloatArray:
    """Long-run (Cesàro) frequencies of a block chain from its start, as
    :meth:`analytic.team._Chain.frequencies` computes them, but with every class above
    :data:`_DENSE_CLASS` states solved sparsely (GTH's O(n^3) dominated the bounds' time; the
    sparse system is the non-singular M-matrix one of
    :func:`analytic.objectives.sparse_stationary_distribution`)."""
    if len(chain.closed) == 1 or any(chain.start in comp for comp in chain.closed):
        comp = next((c for c in chain.closed if chain.start in c), chain.closed[0])
        freq = np.zeros(chain.codes.size)
        freq[comp] = sparse_stationary_distribution(chain.matrix[comp][:, comp], _DENSE_CLASS)
        return freq
    return chain.frequencies()  # absorption into several classes: team's own computation


def _below(values: FloatArray, weights: FloatArray, left: FloatArray) -> FloatArray:
    """``P(value <= left_i)`` for every cut ``left_i`` (the law of ``values`` by ``weights``)."""
    order = np.argsort(values, kind="stable")
    cdf = np.concatenate([[0.0], np.cumsum(weights[order])])
    out: FloatArray = cdf[np.searchsorted(values[order], left, side="right")]
    return out


def _strong_avg_bounds(laws: Sequence[_BlockLaw], pairs: Sequence[_BlockLaw]
                       ) -> tuple[float, float]:
    """Bounds on ``E[min_B M_B] = int_0^1 P(all M_B >= v) dv`` (step integrals).

    ``laws``: one chain per block (its ``strong`` has one column); ``pairs``: one chain per two
    neighbouring blocks (two columns), possibly empty. With pairs, the lower bound is Hunter's
    (Boole's minus the path tree of neighbouring pairs: ``P(union A_B) <= sum P(A_B) -
    sum P(A_B and A_B+1)``, ``A_B = {M_B < v}``) and the upper bound the least pair probability;
    without, Fréchet's (Boole's, and the least block probability).
    """
    cuts = np.unique(np.concatenate([np.array([0.0, 1.0])]
                                    + [law.strong.ravel() for law in (*laws, *pairs)]))
    cuts = cuts[(cuts >= 0.0) & (cuts <= 1.0)]
    left, steps = cuts[:-1], np.diff(cuts)
    # on (left_i, left_i + step_i]: P(M_B < v) = P(M_B <= left_i)
    union = np.zeros(left.size)
    least = np.ones(left.size)
    for law in laws:
        at = _below(law.strong[:, 0], law.weights, left)
        union += at
        least = np.minimum(least, 1.0 - at)
    for pair in pairs:
        union -= _below(pair.strong.max(axis=1), pair.weights, left)      # both below
        least = np.minimum(least, 1.0 - _below(pair.strong.min(axis=1), pair.weights, left))
    lower = float(steps @ np.clip(1.0 - union, 0.0, 1.0))
    upper = float(steps @ np.clip(least, 0.0, 1.0))
    return lower, upper


def _weak_bounds(laws: Sequence[_BlockLaw], n_segments: int, k: int) -> tuple[float, float]:
    """Bounds on ``E[X / (N - D)]`` block by block (see the module docstring).

    Given a state of block ``B``'s chain, ``D`` is known up to the other blocks: ``D = D_B +
    D_rest`` with ``D_rest`` between the sums of the other blocks' least and largest occupied
    counts, and ``D = k - C_B - C_rest`` (``C``: robots beyond the first on a segment, so
    ``D = k - C``) with ``C_rest`` between the sums of their least and largest collisions;
    both ranges hold, so their intersection does. The lower bound of each block is the larger
    of that range's and the tangent bound of the convex ``1 / (N - k + C)``, the upper bound the
    smaller of that range's and the chord bound over ``[C_B, C_B + max C_rest]`` (both need
    only ``E[C_rest]``, exact as a sum over the other blocks); it needs ``N > k``.
    """
    occ_min = np.array([int(law.occupied.min()) for law in laws])
    occ_max = np.array([int(law.occupied.max()) for law in laws])
    col_min = np.array([int(law.shared.min()) for law in laws])
    col_max = np.array([int(law.shared.max()) for law in laws])
    # E[C] is exact (C = sum_B C_B), so E[C_rest] = E[C] - E[C_B] is too
    mean_shared = np.array([float(law.weights @ law.shared) for law in laws])
    lower = upper = 0.0
    for b, law in enumerate(laws):
        # convexity of f(c) = 1 / (N - k + c): f(C_B + c) >= f(C_B) - c / (N - k + C_B)^2, so
        # E[X_B f(C)] >= E[X_B f(C_B)] - max(X_B / (N - k + C_B)^2) E[C_rest]
        free = n_segments - k + law.shared
        tangent = float(law.weights @ (law.free_ppd / free)) - float(
            (law.free_ppd / free ** 2).max()) * float(mean_shared.sum() - mean_shared[b])
        d_low = np.maximum(law.occupied + (occ_min.sum() - occ_min[b]),
                           k - law.shared - (col_max.sum() - col_max[b]))
        d_high = np.minimum(law.occupied + (occ_max.sum() - occ_max[b]),
                            k - law.shared - (col_min.sum() - col_min[b]))
        d_high = np.minimum(d_high, n_segments - 1)
        lower += max(tangent, float(law.weights @ (law.free_ppd / (n_segments - d_low))))
        ranged = float(law.weights @ (law.free_ppd / (n_segments - d_high)))
        # the chord of the convex f over [C_B, C_B + M], M the most C_rest can be:
        # f(C_B + c) <= f(C_B) - c (f(C_B) - f(C_B + M)) / M, so E[X_B f(C)] <=
        # E[X_B f(C_B)] - min(X_B (f(C_B) - f(C_B + M)) / M) E[C_rest]
        most = int(col_max.sum() - col_max[b])
        if most > 0:
            slope = (1.0 / free - 1.0 / (free + most)) / most
            chord = float(law.weights @ (law.free_ppd / free)) - float(
                (law.free_ppd * slope).min()) * float(mean_shared.sum() - mean_shared[b])
            ranged = min(ranged, chord)
        upper += ranged
    return lower, upper


# ----------------------------------------------------------------------------- the API
def team_bounds(model: FenceModel, policies: ArrayLike | Sequence[ArrayLike],
                objective: Objective | str, start: object = None, *, method: str = "auto",
                block_states: int = BLOCK_STATES, pairs: bool = True,
                pair_states: int = PAIR_STATES) -> ValueBounds:
    """Exact bounds on a team's long-run value, exact where it can be computed.

    Parameters
    ----------
    model : FenceModel
        Any coupling; the bounds are needed only for ``strong_avg`` and ``weak`` under
        ``coupling="coordinated"`` with overlapping territories, where the whole joint chain
        is out of reach. Everything else is returned exact (:func:`analytic.team.team_value`).
    policies : float, array_like (d, 2), or one (d_r, 2) per robot
        See :func:`analytic.team.team_policies`.
    objective : {"strong", "strong_avg", "weak", "blind"}
    start : sequence of k triples, optional
        The joint start (default every robot at ``(0, 0, 0)``).
    method : {"auto", "bounds"}
        ``"auto"``: the exact value where the team's product space has at most
        :data:`EXACT_STATES` states, the robots move in lockstep, or at most
        :data:`REACHABLE_STATES` joint states are reachable; else the bounds;
        ``"bounds"``: always the block bounds (tests compare them with the exact value).
    block_states : int
        Most product-space states of one block chain (default :data:`BLOCK_STATES`).
    pairs : bool
        ``strong_avg``: also build the chain of every two neighbouring blocks (each within
        :data:`analytic.team.JOINT_STATES_LIMIT`), for Hunter's lower bound and the pairs'
        upper bound (tighter, at more cost); False: Fréchet's bounds from the blocks alone.
    pair_states : int
        Most product-space states of one pair chain; pairs over it are left out (Hunter's bound
        holds for any forest of pairs, so the bounds stay exact, only less tight).

    Returns
    -------
    ValueBounds
        ``lower <= value <= upper``; ``.exact`` when they meet.

    Raises
    ------
    ParameterError
        Naming ``model``, ``policies``, ``objective`` (``patient`` is refused, as by
        :func:`analytic.team.team_value`), ``start``, ``method`` or ``block_states``; a segment
        whose own chain is over ``block_states`` is refused up front, before anything is built.
    """
    model = team._check_model(model)
    name = team_objective(objective, "team_bounds")
    if method not in _METHODS:
        raise ParameterError("method", f"method must be one of {_METHODS}, got {method!r}")
    limit = _check_limit("block_states", block_states)
    pair_limit = _check_limit("pair_states", pair_states)
    pols = team.team_policies(model, policies)
    joint = team.team_states(model, [(0, 0, 0)] * model.num_robots if start is None else start,
                             name="start")
    spec = objective_spec(name)
    sizes = [2 * d * max(model.tau, 1) for d in model.territory_lengths]
    needs_bounds = (model.coupling == "coordinated" and model.topology == "line"
                    and spec.segment_split != "min" and not _lockstep(model, pols, joint))
    if needs_bounds and name == "weak" and _disjoint(model):
        needs_bounds = False  # every state leaves N - k segments free: a sum over segments
    small = math.prod(sizes) <= EXACT_STATES
    if not needs_bounds or (method == "auto" and small):
        value = team.team_value(model, pols, name, joint)
        return ValueBounds(name, value, value, 0)
    robots = team._robot_chains(model, pols)
    blocks = _blocks(model, robots, limit)   # refused here, before any chain is built
    flat = tuple(team._section_of(model, r).state_index(*s) for r, s in enumerate(joint))
    cycle = _deterministic_cycle(robots, flat)
    if cycle is not None:  # one periodic orbit: its average is the value, exactly
        value = float(TeamStateValues(model, pols).values(cycle)[name].mean())
        return ValueBounds(name, value, value, 0)
    if method == "auto":
        reached = _reachable_value(model, robots, pols, flat, name, REACHABLE_STATES)
        if reached is not None:  # the whole team's chain is small after all: exact
            return ValueBounds(name, reached, reached, 0)
    if name == "weak":
        if model.num_segments <= model.num_robots:
            raise ParameterError("num_segments", f"num_segments: the weak bounds need more "
                                                 f"segments than robots, got N="
                                                 f"{model.num_segments}, k={model.num_robots}")
        laws = [_block_law(model, robots, flat, [columns]) for columns, _ in blocks]
        lower, upper = _weak_bounds(laws, model.num_segments, model.num_robots)
    else:
        lower, upper = _strong_avg_cut(model, robots, flat, blocks, pairs, pair_limit)
        if pairs:
            # large blocks tighten Fréchet's upper bound but may leave their pairs over
            # pair_states; blocks whose pairs fit tighten Hunter's lower bound: both hold, so
            # their intersection does
            fine = _blocks(model, robots, max(1, min(limit, math.isqrt(pair_limit))))
            if [b[1] for b in fine] != [b[1] for b in blocks]:
                low2, up2 = _strong_avg_cut(model, robots, flat, fine, pairs, pair_limit)
                lower, upper = max(lower, low2), min(upper, up2)
        # strong <= strong_avg always; the Fréchet lower bound already implies it (up to
        # rounding), taking the maximum keeps the interval consistent with team_value's strong
        lower = max(lower, team.team_value(model, pols, "strong", joint))
    if lower > upper:  # the two ends met: rounding only (a real inversion would be a bug)
        assert lower - upper < 1e-9, (lower, upper)
        lower = upper = 0.5 * (lower + upper)
    return ValueBounds(name, lower, upper, len(blocks))


def beyond_joint_chain(model: FenceModel, policies: ArrayLike | Sequence[ArrayLike],
                       objective: Objective | str) -> float | ValueBounds | None:
    """What is known of a value :func:`analytic.team.team_value` refused for its joint chain's
    size: under the shared draw the exact value where the chain reachable from the start is
    small, else the exact bounds (:func:`team_bounds`); None with independent draws or where
    the blocks themselves are too large (then nothing is known beyond the refusal)."""
    if model.coupling != "coordinated":
        return None
    try:
        bounds = team_bounds(model, policies, objective)
    except ParameterError:
        return None
    return float(bounds.lower) if bounds.exact else bounds


def _strong_avg_cut(model: FenceModel, robots: list[team._Robot], flat: tuple[int, ...],
                    blocks: list[Block], pairs: bool, pair_limit: int) -> tuple[float, float]:
    """:func:`_strong_avg_bounds` on one cut of the fence into blocks (and the pairs that fit)."""
    laws = [_block_law(model, robots, flat, [columns]) for columns, _ in blocks]
    sizes = [robot.n for robot in robots]
    twins = [_block_law(model, robots, flat, [first[0], second[0]])
             for first, second in itertools.pairwise(blocks) if pairs and math.prod(
                 sizes[r] for r in set(first[1]) | set(second[1])) <= pair_limit]
    return _strong_avg_bounds(laws, twins)


def _deterministic_cycle(robots: list[team._Robot], flat: tuple[int, ...]) -> IntArray | None:
    """Every policy deterministic (straight-probabilities 0 or 1): the joint chain is one path
    into one cycle, whatever the coupling; its cycle's joint states (C, k), or None (some
    choice random, or a cycle longer than :data:`MAX_CYCLE`)."""
    if not all(np.isin(robot.threshold, (0.0, 1.0)).all() for robot in robots):
        return None
    straight = [robot.threshold == 1.0 for robot in robots]
    seen: dict[tuple[int, ...], int] = {}
    path: list[tuple[int, ...]] = []
    state = flat
    while state not in seen:
        if len(path) > MAX_CYCLE:
            return None
        seen[state] = len(path)
        path.append(state)
        state = tuple(int(robot.straight_next[s] if go[s] else robot.turn_next[s])
                      for robot, go, s in zip(robots, straight, state, strict=True))
    return np.asarray(path[seen[state]:], dtype=np.int64)


def _rows_key(rows: IntArray) -> np.ndarray:
    """Joint states (n, k) as one sortable void value per row (no product code: k may be 64)."""
    packed = np.ascontiguousarray(rows, dtype=np.int16)
    return packed.view(np.dtype((np.void, 2 * packed.shape[1]))).ravel()


def _reachable_value(model: FenceModel, robots: list[team._Robot], pols: list[FloatArray],
                     flat: tuple[int, ...], name: str, limit: int) -> float | None:
    """The exact value on the whole team's chain, when the joint states reachable from the
    start under the shared draw number at most ``limit`` (None otherwise, found early).

    Robots that follow one policy (a shared actor) move almost in lockstep under one draw
    even on territories of unequal length, so their reachable joint chain stays small at any k
    (84 joint states for the benchmark's fences with one random table), while its product
    space has up to 1e73 states. States are kept as rows, not product codes."""
    k = len(robots)
    start = np.asarray(flat, dtype=np.int64)[None, :]
    seen = {bytes(_rows_key(start)[0]): 0}
    found = [start]
    frontier = start
    chunk = max(1, 4096 // (k + 1))
    while frontier.shape[0]:
        fresh = []
        for i in range(0, frontier.shape[0], chunk):
            succ, prob = team._outcomes(robots, frontier[i:i + chunk], "coordinated")
            nxt = succ[prob > 0.0]
            keys = _rows_key(nxt)
            _, first = np.unique(keys, return_index=True)
            for j in first:
                key = bytes(keys[j])
                if key not in seen:
                    seen[key] = len(seen)
                    fresh.append(nxt[j])
                    if len(seen) > limit:
                        return None
        frontier = np.array(fresh, dtype=np.int64).reshape(-1, k)
        found.append(frontier)
    states = np.concatenate(found)                       # row i has index i in ``seen``
    order = np.argsort(_rows_key(states), kind="stable")
    sorted_keys = _rows_key(states)[order]
    rows, cols, weights = [], [], []
    for i in range(0, states.shape[0], chunk):
        succ, prob = team._outcomes(robots, states[i:i + chunk], "coordinated")
        keep = prob > 0.0
        target = order[np.searchsorted(sorted_keys, _rows_key(succ[keep]))]
        rows.append(np.repeat(np.arange(i, i + succ.shape[0]), succ.shape[1])[keep.ravel()])
        cols.append(target)
        weights.append(prob[keep])
    n = states.shape[0]
    matrix = sp.csr_matrix((np.concatenate(weights), (np.concatenate(rows),
                                                      np.concatenate(cols))), shape=(n, n))
    matrix.sum_duplicates()
    chain = team._Chain(robots, list(range(k)), np.arange(n, dtype=np.int64), matrix, 0)
    chain.closed = closed_classes(matrix)
    freq = _frequencies(chain)
    values = TeamStateValues(model, pols).values(states)[name]
    return float(freq @ values)


def _disjoint(model: FenceModel) -> bool:
    ordered = sorted(model.territories)
    return all(ordered[i][1] < ordered[i + 1][0] for i in range(len(ordered) - 1))


def _lockstep(model: FenceModel, pols: list[FloatArray], joint: team.JointState) -> bool:
    """The shared draw with one policy, one local start and territories of equal length: the
    robots keep one local state, and :func:`analytic.team.team_value` is exact and cheap."""
    return (len(set(model.territory_lengths)) == 1 and len(set(joint)) == 1
            and all(np.array_equal(pols[0], p) for p in pols[1:]))


# ----------------------------------------------------------------------------- state values
class TeamStateValues:
    """The exact ppd and state values of any joint states of a team, without its joint chain.

    Segment ``j``'s ppd at a joint state depends only on the states of the robots that can
    sense ``j``: one small table per group of segments with the same sensers (their product
    space, under the model's coupling) serves every joint state. Monte Carlo estimators of the
    long-run values (the average state value along simulated patrols) read the values here.

    Parameters
    ----------
    model : FenceModel
        On the line.
    policies : float, array_like (d, 2), or one (d_r, 2) per robot
        See :func:`analytic.team.team_policies`.

    Raises
    ------
    ParameterError
        Naming ``model`` for the ring (its robots move in unison: the values are exact there),
        and a group of sensers over the limits of :mod:`analytic.team`.
    """

    def __init__(self, model: FenceModel, policies: ArrayLike | Sequence[ArrayLike]) -> None:
        model = team._check_model(model)
        if model.topology != "line":
            raise ParameterError("model", "model: state values by sensers are for the line "
                                          f"(on the ring the team is one chain), got "
                                          f"topology={model.topology!r}")
        self.model = model
        self._robots = team._robot_chains(model, team.team_policies(model, policies))
        self._groups: list[tuple[tuple[int, ...], IntArray, IntArray, FloatArray]] = []
        for sensers, columns in team._groups(team._sensers(self._robots)).items():
            if not sensers:
                continue  # nobody senses these segments: ppd 0
            table = team._segment_ppd(self._robots, model, sensers, columns)
            strides = joint_strides([self._robots[r].n for r in sensers])
            self._groups.append((sensers, columns, strides, table))

    def ppd(self, flat: ArrayLike) -> FloatArray:
        """ppd of every segment at joint states ``flat`` (B, k) of analytic flat states
        (:func:`analytic.model.flat_state`, positions within each territory); shape (B, N)."""
        states = np.asarray(flat, dtype=np.int64)
        if states.ndim != 2 or states.shape[1] != self.model.num_robots:
            raise ParameterError("flat", f"flat must have shape (B, {self.model.num_robots}), "
                                         f"got {states.shape}")
        out = np.zeros((states.shape[0], self.model.num_segments))
        for sensers, columns, strides, table in self._groups:
            out[:, columns] = table[states[:, list(sensers)] @ strides]
        return out

    def occupied(self, flat: ArrayLike) -> np.ndarray:
        """Whether each segment is occupied at joint states ``flat`` (B, k); bool (B, N)."""
        states = np.asarray(flat, dtype=np.int64)
        out = np.zeros((states.shape[0], self.model.num_segments), dtype=bool)
        rows = np.arange(states.shape[0])
        for r, robot in enumerate(self._robots):
            out[rows, robot.segment[states[:, r]]] = True
        return out

    def values(self, flat: ArrayLike) -> dict[str, FloatArray]:
        """The state values at joint states ``flat`` (B, k): ``strong`` (least ppd over the
        unoccupied segments, ``strong_avg``'s state value) and ``weak`` (their mean); both
        :data:`analytic.objectives.EMPTY_VALUE` where every segment is occupied."""
        ppd = self.ppd(flat)
        occupied = self.occupied(flat)
        free = (~occupied).sum(axis=1)
        strong = np.where(free > 0, np.where(occupied, np.inf, ppd).min(axis=1), EMPTY_VALUE)
        weak = np.where(free > 0, np.where(occupied, 0.0, ppd).sum(axis=1)
                        / np.maximum(free, 1), EMPTY_VALUE)
        return {"strong_avg": strong, "weak": weak}
