"""The paper's phantom-variable polynomials (its Algorithms 1 and 2) as a second, independent path.

The paper tags every visit of segment ``j`` with a phantom variable ``f_j``: the probability mass
of a robot's paths, collected per power of ``f_j``, is the polynomial

    G_j(f) = sum_m P(V_j = m) f^m = E[f ** V_j],

the generating function of ``V_j``, the number of time steps ``0..t-1`` the robot spends in ``j``
(docs/model.md: time 0 counts). So the coefficients of ``G_j`` are the distribution of ``V_j``
and, for any detection probability, ``ppd_j = 1 - G_j(1 - p_d)``.

This module builds those coefficients the way Algorithm 1 fills its matrix ``M``: forward in time
from each start state separately (a few start states run side by side as a batch whose passes do
not interact), over the *full* state space ``(pos, h, c)`` (mid-turn states included),
pulling each state's mass from its predecessors (``M[r, s] = sum of weight * M[r - 1, s']``), with
one extra axis per target segment for the power of ``f_j``. It shares only the transition rule
(:func:`analytic.model.successor_indices`) with :mod:`analytic.ppd`, whose backward recursion on
expectations it is meant to check. Cost: O(t * states * d * t) per start state, so it is for
validation and small sections, not for the large tables.

Public functions
----------------
visit_distribution_table
    ``P(V_j = m)`` for every start state, target and count.
ppd_from_visits
    ppd from a visit distribution, by the generating function or by the paper's Equation 1.
conditional_visit_probabilities
    The ``w_j^y`` of Equation 1 read as conditional probabilities.
polynomial_ppd_table
    Same shape and meaning as :func:`analytic.ppd.ppd_table`.
ppd_polynomials
    For a constant policy, each ppd of one start state as an exact polynomial in ``p``.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import Polynomial
from numpy.typing import ArrayLike

from analytic.errors import ParameterError
from analytic.model import (
    FloatArray,
    IntArray,
    SectionModel,
    as_policy,
    check_probability,
    check_state,
    check_topology,
    flat_state,
    successor_indices,
    turn_axis,
)

#: at most this many float64 entries in one forward block (start states x targets x states x counts)
_BLOCK_ENTRIES = 1 << 21
#: how far a visit distribution may be from summing to 1 and still be accepted (float rounding)
_SUM_TOLERANCE = 1e-9

PPD_METHODS: tuple[str, ...] = ("generating", "equation1")
#: most float64 entries of a result or working array of this module (2 GiB)
ENTRIES_LIMIT = 1 << 28


def _check_entries(name: str, entries: int, what: str) -> None:
    """Refuse work whose array would hold more than :data:`ENTRIES_LIMIT` float64 entries."""
    if entries > ENTRIES_LIMIT:
        raise ParameterError(
            name, f"{name}: {what} would hold {entries:.3g} float64 entries "
                  f"({8 * entries / 2**30:.1f} GiB), over the limit of {ENTRIES_LIMIT} "
                  f"(2 GiB); this path is for validation, use analytic.ppd_table")


# ----------------------------------------------------------------------------- transitions
def _predecessors(d: int, tau: int, topology: str,
                  straight_prob: FloatArray) -> tuple[IntArray, FloatArray]:
    """Incoming edges of every flat state, padded to the largest in-degree.

    Parameters
    ----------
    straight_prob : float64 (2 d tau,)
        Straight-probability used by each state (ignored where the move is forced).

    Returns
    -------
    sources : int64 (K, 2 d tau)
        ``sources[k, s]`` is the k-th predecessor of ``s`` (0 as padding).
    weights : float64 (K, 2 d tau)
        One-step probability of that edge (0 as padding).
    """
    straight_next, turn_next = successor_indices(d, tau, topology)
    n = straight_next.size
    forced = straight_next == turn_next  # mid-turn or an outward end: one successor
    src = np.concatenate([np.arange(n), np.flatnonzero(~forced)])
    dst = np.concatenate([straight_next, turn_next[~forced]])
    weight = np.concatenate([np.where(forced, 1.0, straight_prob), 1.0 - straight_prob[~forced]])
    order = np.argsort(dst, kind="stable")
    src, dst, weight = src[order], dst[order], weight[order]
    in_degree = np.bincount(dst, minlength=n)
    width = max(int(in_degree.max()), 1)
    rank = np.arange(dst.size) - np.repeat(np.cumsum(in_degree) - in_degree, in_degree)
    sources = np.zeros((width, n), dtype=np.int64)
    weights = np.zeros((width, n))
    sources[rank, dst] = src
    weights[rank, dst] = weight
    return sources, weights


def _state_straight_prob(policy: FloatArray, d: int, tau: int) -> FloatArray:
    """Straight-probability of each flat state ``(pos * 2 + h) * m + c``, ``m = max(tau, 1)``."""
    return np.repeat(policy.reshape(2 * d), turn_axis(tau))


# ----------------------------------------------------------------------------- distributions
def visit_distribution_table(d: int, t: int, tau: int = 1, straight: ArrayLike = 0.5,
                             topology: str = "line") -> FloatArray:
    """Distribution of the visit count ``V_j`` for every start state and target segment.

    Parameters
    ----------
    d : int
        Segments per section, >= 1.
    t : int
        Penetration time (the visits at times ``0..t-1`` count), >= 1.
    tau : int
        Turn cost in steps, >= 1.
    straight : float or array_like, shape (d, 2)
        Straight-probability of each free state (a scalar: the constant policy).
    topology : {"line", "ring"}

    Returns
    -------
    ndarray, float64, shape (d, 2, max(tau, 1), d, t + 1)
        ``[pos, h, c, j, m]`` is ``P(V_j = m)`` for a robot starting in ``(pos, h, c)``: the
        coefficient of ``f_j ** m`` in the paper's polynomial for segment ``j``.
    """
    model = SectionModel(d, t, tau, 1.0, check_topology(topology))
    policy = as_policy(straight, model.d)
    d, t, tau = model.d, model.t, model.tau
    slots = model.turn_axis
    n = 2 * d * slots
    _check_entries("d", n * d * (t + 1), f"the visit distributions (d={d}, t={t})")
    sources, weights = _predecessors(d, tau, model.topology,
                                     _state_straight_prob(policy, d, tau))
    counts = t + 1
    block = max(1, _BLOCK_ENTRIES // (d * n * counts))
    result = np.empty((n, d, counts))
    for first in range(0, n, block):
        starts = np.arange(first, min(first + block, n))
        result[starts] = _forward_block(starts, sources, weights, d, slots, t)
    return result.reshape(d, 2, slots, d, counts)


def _forward_block(starts: IntArray, sources: IntArray, weights: FloatArray,
                   d: int, tau: int, t: int) -> FloatArray:
    """Forward recursion for a block of start states (``tau``: the length of the turn axis).

    ``mass[b, j, s, m]`` is the probability that the robot started in ``starts[b]`` is in state
    ``s`` at the current time having been in segment ``j`` exactly ``m`` times so far.

    Returns
    -------
    float64 (len(starts), d, t + 1): ``P(V_j = m)`` per start.
    """
    n = 2 * d * tau
    per_pos = 2 * tau  # states of one position are contiguous in the flat index
    diag = np.arange(d)
    mass = np.zeros((starts.size, d, n, t + 1))
    start_pos = starts // per_pos
    # time 0: in the start state, one visit of its own segment and none of the others
    mass[np.arange(starts.size), :, starts, 0] = 1.0
    mass[np.arange(starts.size), start_pos, starts, 0] = 0.0
    mass[np.arange(starts.size), start_pos, starts, 1] = 1.0
    for _ in range(1, t):
        # pull from predecessors (Algorithm 1, lines 7-11, for any policy and tau)
        pulled = weights[0][None, None, :, None] * mass[:, :, sources[0], :]
        for k in range(1, sources.shape[0]):
            pulled += weights[k][None, None, :, None] * mass[:, :, sources[k], :]
        # multiply by f_j where the new state is in segment j: shift the count axis by one
        by_pos = pulled.reshape(starts.size, d, d, per_pos, t + 1)
        here = by_pos[:, diag, diag]  # (block, d, 2 tau, t + 1), a copy
        here[..., 1:] = here[..., :-1]
        here[..., 0] = 0.0
        by_pos[:, diag, diag] = here
        mass = pulled
    distribution: FloatArray = mass.sum(axis=2)
    return distribution


# ----------------------------------------------------------------------------- ppd from visits
def _check_distribution(dist: ArrayLike) -> FloatArray:
    """Validate a visit distribution (last axis: m = 0..T) and return it as float64."""
    if isinstance(dist, bool | np.bool_) or (isinstance(dist, np.ndarray)
                                             and dist.dtype == np.bool_):
        raise ValueError(f"dist must be an array of probabilities, got a boolean {dist!r}")
    try:
        arr = np.asarray(dist, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"dist must be an array of probabilities, got {dist!r}") from None
    if arr.ndim < 1 or arr.shape[-1] < 1:
        raise ValueError(f"dist must have a last axis m = 0..T of length >= 1, "
                         f"got shape {arr.shape}")
    # computed distributions may stray from [0, 1] by rounding; NaN fails both comparisons
    bad = ~((arr >= -_SUM_TOLERANCE) & (arr <= 1.0 + _SUM_TOLERANCE))
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"dist must hold probabilities in [0, 1], got {arr[idx]!r} at {idx}")
    total = arr.sum(axis=-1)
    off = np.abs(total - 1.0) > _SUM_TOLERANCE
    if off.any():
        idx = tuple(int(i) for i in np.argwhere(off)[0])
        raise ValueError(f"dist must sum to 1 over its last axis, got {total[idx]!r} at {idx}")
    return arr


def conditional_visit_probabilities(dist: ArrayLike) -> FloatArray:
    """The paper's ``w^y`` read as ``P(V >= y | V >= y - 1)``, for ``y = 1..T``.

    Parameters
    ----------
    dist : array_like, shape (..., T + 1)
        ``P(V = m)`` for ``m = 0..T``.

    Returns
    -------
    ndarray, float64, shape (..., T)
        ``[..., y - 1]`` is ``w^y``; 0 where ``P(V >= y - 1) = 0`` (that term never counts).
    """
    arr = _check_distribution(dist)
    # tail[..., y] = P(V >= y), y = 0..T
    tail = np.flip(np.cumsum(np.flip(arr, axis=-1), axis=-1), axis=-1)
    numerator, denominator = tail[..., 1:], tail[..., :-1]
    safe = np.where(denominator > 0.0, denominator, 1.0)
    w: FloatArray = np.where(denominator > 0.0, np.minimum(numerator / safe, 1.0), 0.0)
    return w


def ppd_from_visits(dist: ArrayLike, p_d: float, method: str = "generating") -> FloatArray:
    """ppd from the distribution of the visit count.

    Parameters
    ----------
    dist : array_like, shape (..., T + 1)
        ``P(V = m)`` for ``m = 0..T`` (e.g. :func:`visit_distribution_table`).
    p_d : float
        Detection probability per visit, in (0, 1].
    method : {"generating", "equation1"}
        ``"generating"``: ``1 - sum_m P(V = m) (1 - p_d) ** m`` (docs/model.md), by Horner's rule.
        ``"equation1"``: the paper's Equation 1,
        ``w^1 p_d + w^1 (1 - p_d) {w^2 p_d + w^2 (1 - p_d) {... {w^T p_d}}}``, with ``w^y``
        from :func:`conditional_visit_probabilities`. Both are the probability that some visit
        detects: ``sum_y P(V >= y) (1 - p_d) ** (y - 1) p_d``; they agree to rounding.

    Returns
    -------
    ndarray, float64, shape (...)
    """
    detect = check_probability("p_d", p_d, allow_zero=False)
    if method not in PPD_METHODS:
        raise ValueError(f"method must be one of {PPD_METHODS}, got {method!r}")
    arr = _check_distribution(dist)
    miss = 1.0 - detect
    if method == "generating":
        value = np.zeros(arr.shape[:-1])
        for m in range(arr.shape[-1] - 1, -1, -1):
            value = value * miss + arr[..., m]
        result: FloatArray = 1.0 - value
        return result
    w = conditional_visit_probabilities(arr)
    nested = np.zeros(arr.shape[:-1])
    for y in range(w.shape[-1] - 1, -1, -1):
        nested = w[..., y] * (detect + miss * nested)
    return nested


def polynomial_ppd_table(d: int, t: int, tau: int = 1, p_d: float = 1.0,
                         straight: ArrayLike = 0.5, topology: str = "line") -> FloatArray:
    """ppd of every segment for every start state, by the phantom-variable polynomials.

    Same parameters, shape and meaning as :func:`analytic.ppd.ppd_table`:
    ``[pos, h, c, j] = 1 - G_j(1 - p_d)`` with ``G_j`` from :func:`visit_distribution_table`.

    Returns
    -------
    ndarray, float64, shape (d, 2, max(tau, 1), d)
    """
    SectionModel(d, t, tau, p_d, check_topology(topology))  # validates before the work
    dist = visit_distribution_table(d, t, tau, straight, topology)
    return ppd_from_visits(dist, p_d)


# ----------------------------------------------------------------------------- exact polynomials
def ppd_polynomials(d: int, t: int, start: tuple[int, int, int], tau: int = 1,
                    p_d: float = 1.0, topology: str = "line") -> list[Polynomial]:
    """ppd of each segment as an exact polynomial in the constant straight-probability ``p``.

    The same forward recursion as :func:`visit_distribution_table` for one start state, but each
    probability is carried as power-basis coefficients in ``p`` (going straight multiplies by
    ``p``, turning by ``1 - p``, a forced move by 1). The paper's Figure 4 example is
    ``ppd_polynomials(5, 5, (3, 0, 0))``. Coefficients are integer combinations (times powers of
    ``1 - p_d``), exact in float64 while they stay below 2**53, i.e. for t up to about 50.

    Parameters
    ----------
    d, t, tau, p_d, topology
        As in :func:`analytic.ppd.ppd_table`.
    start : (pos, h, c)
        Start state.

    Returns
    -------
    list of numpy.polynomial.Polynomial, length d
        Entry ``j`` is ``ppd_j(p)`` for the start state, of degree <= t - 1.
    """
    model = SectionModel(d, t, tau, p_d, check_topology(topology))
    d, t, tau = model.d, model.t, model.tau
    pos0, h0, c0 = check_state("start", start, d, tau)
    slots = model.turn_axis
    n = 2 * d * slots
    _check_entries("t", d * n * (t + 1) * t, f"the polynomial coefficients (d={d}, t={t})")
    per_pos = 2 * slots
    straight_next, turn_next = successor_indices(d, tau, model.topology)
    forced = straight_next == turn_next
    choice = np.flatnonzero(~forced)
    degree = t  # coefficients of p^0 .. p^(t - 1)
    diag = np.arange(d)
    # coeff[j, s, m, k]: coefficient of p^k in P(state s now, m visits of j so far)
    coeff = np.zeros((d, n, t + 1, degree))
    s0 = flat_state(pos0, h0, c0, tau)
    coeff[:, s0, 0, 0] = 1.0
    coeff[pos0, s0, 0, 0] = 0.0
    coeff[pos0, s0, 1, 0] = 1.0
    for _ in range(1, t):
        moved = np.zeros_like(coeff)
        into = moved.swapaxes(0, 1)  # view (state, target, m, k): scatter along the state axis
        source = coeff.swapaxes(0, 1)
        forced_src = np.flatnonzero(forced)
        np.add.at(into, straight_next[forced_src], source[forced_src])
        times_p = np.zeros((choice.size, d, t + 1, degree))
        times_p[..., 1:] = source[choice, ..., :-1]
        np.add.at(into, straight_next[choice], times_p)
        np.add.at(into, turn_next[choice], source[choice] - times_p)
        by_pos = moved.reshape(d, d, per_pos, t + 1, degree)
        here = by_pos[diag, diag]
        here[:, :, 1:] = here[:, :, :-1]
        here[:, :, 0] = 0.0
        by_pos[diag, diag] = here
        coeff = moved
    per_count = coeff.sum(axis=1)  # (d, t + 1, degree)
    miss_powers = (1.0 - model.p_d) ** np.arange(t + 1)
    miss_poly = np.einsum("jmk,m->jk", per_count, miss_powers)
    polys = []
    for j in range(d):
        coefficients = 0.0 - miss_poly[j]  # 0.0 - x: no negative zeros
        coefficients[0] += 1.0
        polys.append(Polynomial(coefficients).trim(tol=0))
    return polys

