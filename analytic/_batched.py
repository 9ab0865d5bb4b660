"""The batched exact engine of the optimiser and the certified search of FindP (private).

Many policies at once: the ppd recursion over flat states with numpy gathers (small sections)
or through :func:`analytic.ppd.ppd_of_model` one policy at a time (large sections), their state
values, and for constant policies the closed-form long-run frequencies, the certified Lipschitz
bounds and the branch-and-bound search of :func:`analytic.optimize.find_p`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from analytic.model import (
    FloatArray,
    SectionModel,
    check_state,
    check_topology,
    flat_state,
    forced_turns,
    inward_ends,
    state_parts,
    successor_indices,
    turn_axis,
)
from analytic.objective_registry import LongRun, ObjectiveSpec, objective_spec
from analytic.objectives import (
    Objective,
    check_objective,
    check_patience,
    model_value,
    state_values,
    stopping_values,
)
from analytic.ppd import check_table_size, ppd_of_model

#: accuracy in p that find_p guarantees for the location of the maximum
P_TOLERANCE = 1e-6
#: cells narrower than this are not bisected further by the certified search
_MIN_CELL = 0.2 * P_TOLERANCE
#: rounding slack when comparing bounds with values (the values are exact to ~1e-15)
_VALUE_SLACK = 1e-12
#: most cells the certified search keeps before it hands over to local refinement
_MAX_CELLS = 4096
#: above this many state-target-steps per policy, batches go through ppd_table one by one
#: (measured crossover: numpy gathers 9 us vs ppd_table 29 us per policy at d=8, t=12,
#: 348 us vs 46 us at d=24, t=30)
_GATHER_WORK_LIMIT = 2500
#: most state-target-steps of the reachability certificate of a flat 0 (booleans, cheap)
_REACH_WORK = 2_000_000_000
#: budget of float64 entries per batch of the vectorised recursion (memory, ~32 MB)
_BATCH_ENTRIES = 4_000_000


@dataclass(frozen=True)
class _Problem:
    model: SectionModel
    objective: Objective
    start: tuple[int, int, int] | None
    #: H of the objective "patient" (None for the others)
    patience: int | None = None

    @property
    def spec(self) -> ObjectiveSpec:
        """The objective's declared properties (:mod:`analytic.objective_registry`)."""
        return objective_spec(self.objective)

    @property
    def uses_frequencies(self) -> bool:
        """Whether the value is a long-run average (it depends on the state frequencies)."""
        return self.spec.uses_frequencies(at_state=self.start is not None)

    @property
    def start_index(self) -> int | None:
        """Flat index of the per-location start state (None for long-run values, and for an
        intruder that does not see the state, as the blind one)."""
        if self.start is None or not self.spec.sees_state:
            return None
        return self.model.state_index(*self.start)

    @property
    def patrol_start(self) -> tuple[int, int, int]:
        """Where the patrol starts for its recurrent states and frequencies."""
        if not self.spec.sees_state and self.start is not None:
            return self.start
        return (0, 0, 0)


def _problem(d: object, t: object, tau: object, p_d: object, objective: object,
             topology: object, start: object, patience: object = None) -> _Problem:
    model = SectionModel(d, t, tau, p_d, check_topology(topology))  # type: ignore[arg-type]
    return _problem_of(model, objective, start, patience)


def _problem_of(model: SectionModel, objective: object, start: object,
                patience: object = None) -> _Problem:
    check_table_size(model)  # every path builds at least one ppd table
    objective = check_objective(objective)
    horizon = check_patience(objective, patience)
    state = None if start is None else check_state("start", start, model.d, model.tau)
    return _Problem(model, objective, state, horizon)


def _patient_values(problem: _Problem, chain: _Chain, policies: FloatArray,
                    strong: FloatArray) -> FloatArray:
    """``W_H`` (B, n) of a batch of policies (B, d, 2) from their state values (B, n) (the
    strong values for "patient")."""
    assert problem.patience is not None  # _problem_of checks it for "patient"
    p = _straight_probabilities(chain, policies)
    return stopping_values(strong, chain.straight_next, chain.turn_next, p, problem.patience)


@dataclass(frozen=True)
class _Chain:
    """Static structure of the chain of one section: successors, occupancy, weights."""

    d: int
    tau: int
    straight_next: NDArray[np.int64]   # (n,)
    turn_next: NDArray[np.int64]       # (n,)
    free_pos: NDArray[np.int64]        # (n,) position of each flat state
    free_h: NDArray[np.int64]          # (n,) heading index
    is_free: NDArray[np.bool_]         # (n,) c == 0
    forced: NDArray[np.bool_]          # (n,) free and facing outward at a line end
    occupied: NDArray[np.bool_]        # (n, d) j == pos(s)
    #: mid-turn states whose turn was optional (their constant-p weight is 1 - p)
    optional_mid: NDArray[np.bool_] = field(repr=False)
    #: free states with a real choice (not forced, not an inward end with free turns)
    choice: NDArray[np.bool_] = field(repr=False)
    #: states recurrent under every constant p in (0, 1): all but the inward ends (tau = 0)
    interior_recurrent: NDArray[np.bool_] = field(repr=False)
    #: (policy graph, patrol start) -> (states in a reachable closed class, number of classes):
    #: an optimiser run evaluates thousands of policies on a few graphs
    closed_classes: dict[tuple[bytes, tuple[int, int, int]], tuple[NDArray[np.bool_], int]] = \
        field(default_factory=dict, repr=False, compare=False)

    @property
    def slots(self) -> int:
        """Length of the turn axis, ``max(tau, 1)``."""
        return turn_axis(self.tau)

    @property
    def n(self) -> int:
        return int(self.straight_next.size)


def _chain(d: int, tau: int, topology: str) -> _Chain:
    straight_next, turn_next = successor_indices(d, tau, topology)
    slots = turn_axis(tau)
    idx = np.arange(2 * d * slots)
    pos, h, c = state_parts(idx, tau)
    free = c == 0
    outward = free & forced_turns(d, topology)[pos, h]
    inward = free & inward_ends(d, tau, topology)[pos, h]
    # A mid-turn state (pos, h, c >= 1) comes from a turn of the free state (pos, 1 - h).
    source = flat_state(pos, 1 - h, 0, tau)
    optional_mid = (~free) & ~outward[source]
    occupied = pos[:, None] == np.arange(d)[None, :]
    # With free turns nothing enters an inward end: (0, +1) is only ever a start state.
    return _Chain(d, tau, straight_next, turn_next, pos, h, free, outward, occupied, optional_mid,
                  free & ~outward & ~inward, ~inward)


def _chain_of(model: SectionModel) -> _Chain:
    return _chain(model.d, model.tau, model.topology)


def _straight_probabilities(chain: _Chain, policies: FloatArray) -> FloatArray:
    """Per flat state straight-probability, (B, n): 1 mid-turn, 0 at forced turns."""
    p = policies[:, chain.free_pos, chain.free_h]
    p = np.where(chain.is_free[None, :], p, 1.0)
    return np.where(chain.forced[None, :], 0.0, p)


def _batched_ppd(model: SectionModel, chain: _Chain, policies: FloatArray) -> FloatArray:
    """ppd of every flat start state and segment for a batch of policies.

    Parameters
    ----------
    policies : ndarray, shape (B, d, 2)

    Returns
    -------
    ndarray, shape (B, n, d): ``[b, s, j]`` = ppd_j from flat state s under policy b.
    """
    batch = policies.shape[0]
    if chain.n * chain.d * model.t > _GATHER_WORK_LIMIT:
        # Large sections: the compiled single-policy engine beats whole-batch gathers.
        out = np.empty((batch, chain.n, chain.d))
        for b, policy in enumerate(policies):
            out[b] = ppd_of_model(model, policy).reshape(chain.n, chain.d)
        return out
    miss = 1.0 - model.p_d
    visit = np.where(chain.occupied, miss, 1.0)[None]  # (1, n, d)
    out = np.empty((batch, chain.n, chain.d))
    step = max(1, _BATCH_ENTRIES // (chain.n * chain.d))
    for lo in range(0, batch, step):
        p = _straight_probabilities(chain, policies[lo:lo + step])[:, :, None]
        g = visit * np.ones((p.shape[0], 1, 1))
        for _ in range(model.t - 1):
            # G_r = visit * (p G_{r+1}[straight] + (1 - p) G_{r+1}[turn])
            g = visit * (p * g[:, chain.straight_next] + (1.0 - p) * g[:, chain.turn_next])
        out[lo:lo + step] = 1.0 - g
    return out


def _batched_state_values(chain: _Chain, ppd: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Strong and weak values (B, n) from batched ppd (B, n, d) (:func:`state_values`)."""
    batch = ppd.shape[0]
    strong, weak = state_values(ppd.reshape(batch, chain.d, 2, chain.slots, chain.d))
    return strong.reshape(batch, chain.n), weak.reshape(batch, chain.n)


def _batched_reductions(model: SectionModel, chain: _Chain, policies: FloatArray,
                        frequencies: FloatArray | None = None
                        ) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    """Strong and weak values (B, n) and, given frequencies (B, n), average ppd (B, d).

    The ppd of at most :data:`_BATCH_ENTRIES` entries (or one policy's table, if larger) exist
    at a time: the batch is cut into chunks and each is reduced before the next is built.
    """
    batch = policies.shape[0]
    strong = np.empty((batch, chain.n))
    weak = np.empty((batch, chain.n))
    average = None if frequencies is None else np.empty((batch, chain.d))
    step = max(1, _BATCH_ENTRIES // (chain.n * chain.d))
    for lo in range(0, batch, step):
        ppd = _batched_ppd(model, chain, policies[lo:lo + step])
        strong[lo:lo + step], weak[lo:lo + step] = _batched_state_values(chain, ppd)
        if average is not None and frequencies is not None:
            average[lo:lo + step] = np.einsum("bn,bnd->bd", frequencies[lo:lo + step], ppd)
    return strong, weak, average


def _constant_frequencies(chain: _Chain, p: FloatArray) -> FloatArray:
    """Long-run frequencies (B, n) of constant policies p in (0, 1).

    Every recurrent free state has the same frequency; a mid-turn state has that frequency times
    the probability of the turn it belongs to (1 for a forced turn, 1 - p otherwise). With free
    turns the inward ends of a line are transient (frequency 0) and the rest uniform: each
    recurrent state's two predecessors bring it p and 1 - p of their mass, or 1 and 1 next to
    an end.
    """
    weights = np.where(chain.optional_mid[None, :], (1.0 - p)[:, None], 1.0)
    weights = weights * chain.interior_recurrent[None, :]
    return weights / weights.sum(axis=1, keepdims=True)


def _interior_constant_values(problem: _Problem, chain: _Chain, p: FloatArray) -> FloatArray:
    """The objective of constant policies p in (0, 1) (one closed class), shape (B,).

    Equals the objective for p in (0, 1); at p = 0 and p = 1 it is the continuous extension.
    """
    model = problem.model
    policies = np.broadcast_to(p[:, None, None], (p.size, model.d, 2)).astype(np.float64)
    freq = _constant_frequencies(chain, p)
    spec = problem.spec
    blind = spec.long_run is LongRun.BLIND
    strong, weak, average = _batched_reductions(model, chain, policies, freq if blind else None)
    if blind and average is not None:
        return average.min(axis=1)
    values = strong if spec.strong else weak
    if spec.takes_patience:
        values = _patient_values(problem, chain, policies, values)
    s = problem.start_index
    if s is not None:
        return values[:, s]
    if spec.long_run is LongRun.WORST_RECURRENT:
        return np.where(chain.interior_recurrent[None, :], values, np.inf).min(axis=1)
    return np.sum(freq * values, axis=1)


def _lipschitz(problem: _Problem, chain: _Chain, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Certified bound on |d objective / dp| over each cell [lo, hi] of (0, 1).

    Every state value is a polynomial of degree n <= t - 1 (a min or mean of ppd polynomials)
    with values in [0, 1] on [0, 1], so |v'(x)| <= min(n^2, n / (2 sqrt(x (1 - x)))) (Markov and
    Bernstein). A long-run average adds sum_s |pi_s'| / 2 <= K / F, where K counts the
    optional mid-turn states and F the other states (the closed-form frequencies above).
    For ``"patient"`` ``W_H(s)`` is the least, over the intruder's stopping rules (fixed maps
    from (steps left, state) to strike-or-wait and a segment), of a detection probability
    that is a polynomial of degree <= H + t - 1 with values in [0, 1] on all of [0, 1]: the
    same bounds hold with that degree.
    """
    degree = float(problem.model.t - 1 + (problem.patience or 0))
    far = np.where(np.abs(lo - 0.5) > np.abs(hi - 0.5), lo, hi)
    spread = far * (1.0 - far)
    bernstein = np.where(spread > 0.0, degree / (2.0 * np.sqrt(np.maximum(spread, 1e-300))),
                         np.inf)
    bound = np.minimum(degree * degree, bernstein)
    if problem.uses_frequencies:
        k_optional = float(chain.optional_mid.sum())
        bound = bound + k_optional / float(chain.n - k_optional)
    return bound


def _interior_strong_is_zero(problem: _Problem, chain: _Chain) -> bool:
    """Whether the strong objective is 0 for every constant p in (0, 1), by reachability.

    For p in (0, 1) both moves of every choice have positive probability, so ppd_j(s) > 0 if and
    only if position j can be reached from s within t - 1 steps in the graph of all moves (as
    p_d > 0). The strong objective is then 0 on (0, 1) when a counted state (every interior
    recurrent state, or the start) has an unoccupied segment out of reach: an exact, p-free
    certificate (a flat 0 would otherwise keep every cell of the branch and bound alive).
    """
    counts_min = problem.spec.max_min(at_state=problem.start_index is not None)
    if not counts_min or chain.d < 2 or problem.model.t * chain.n * chain.d > _REACH_WORK:
        return False
    reach = chain.occupied.copy()  # reach[s, j]: j visited within the steps so far
    for _ in range(problem.model.t - 1):
        wider = chain.occupied | reach[chain.straight_next] | reach[chain.turn_next]
        if np.array_equal(wider, reach):
            break
        reach = wider
    missing = ~reach & ~chain.occupied
    s = problem.start_index
    if s is not None:
        return bool(missing[s].any())
    return bool(missing[chain.interior_recurrent].any())


def _certified_candidates(problem: _Problem, chain: _Chain, floor: float
                          ) -> tuple[FloatArray, FloatArray]:
    """Points of (0, 1) holding the interior maximum to within P_TOLERANCE, with values.

    Branch and bound on cells of [0, 1]: a cell whose Lipschitz upper bound is below the best
    value seen (``floor`` included) cannot hold the maximum and is dropped; the others are
    bisected down to ``_MIN_CELL``, then each run of adjacent survivors is refined by a local
    grid that shrinks around its best point. A strong value that is 0 for every p in (0, 1)
    (a segment out of reach, :func:`_interior_strong_is_zero`) has no interior candidate.
    """
    if _interior_strong_is_zero(problem, chain):
        return np.empty(0), np.empty(0)
    edges = np.linspace(0.0, 1.0, 257)
    values = _interior_constant_values(problem, chain, edges)
    lo, hi = edges[:-1], edges[1:]
    f_lo, f_hi = values[:-1], values[1:]
    # The end points of the interior function are limits, not achievable: they bound but
    # do not count as found values.
    best = max(floor, float(values[1:-1].max()))
    while True:
        upper = 0.5 * (f_lo + f_hi + _lipschitz(problem, chain, lo, hi) * (hi - lo))
        keep = upper >= best - _VALUE_SLACK
        lo, hi, f_lo, f_hi = lo[keep], hi[keep], f_lo[keep], f_hi[keep]
        wide = (hi - lo) > _MIN_CELL
        if not wide.any() or lo.size > _MAX_CELLS:
            break
        mid = 0.5 * (lo[wide] + hi[wide])
        f_mid = _interior_constant_values(problem, chain, mid)
        best = max(best, float(f_mid.max()))
        lo = np.concatenate([lo[~wide], lo[wide], mid])
        hi = np.concatenate([hi[~wide], mid, hi[wide]])
        f_lo = np.concatenate([f_lo[~wide], f_lo[wide], f_mid])
        f_hi = np.concatenate([f_hi[~wide], f_mid, f_hi[wide]])
    if lo.size == 0:  # an end point beats every cell
        return np.empty(0), np.empty(0)
    order = np.argsort(lo)
    lo, hi, f_lo, f_hi = lo[order], hi[order], f_lo[order], f_hi[order]
    # Runs of adjacent surviving cells; refine around the best sample of each.
    breaks = np.nonzero(lo[1:] > hi[:-1])[0] + 1
    centres, widths = [], []
    for run in np.split(np.arange(lo.size), breaks):
        pts = np.concatenate([lo[run], hi[run]])
        vals = np.concatenate([f_lo[run], f_hi[run]])
        centres.append(float(pts[int(np.argmax(vals))]))
        widths.append(float(np.max(hi[run] - lo[run])))
    return _refine(problem, chain, np.asarray(centres), np.asarray(widths))


def _refine(problem: _Problem, chain: _Chain, centres: FloatArray, widths: FloatArray
            ) -> tuple[FloatArray, FloatArray]:
    """Local maximisation on [c - w, c + w] of each centre by a grid that shrinks 8x a round."""
    points = 17
    half = widths.copy()
    centre = centres.copy()
    tiny = 1e-13  # keep inside the open interval, where the interior formula is the objective
    while True:
        lo_edge = np.clip(centre - half, tiny, 1.0 - tiny)
        hi_edge = np.clip(centre + half, tiny, 1.0 - tiny)
        grid = lo_edge[:, None] + (hi_edge - lo_edge)[:, None] * np.linspace(0.0, 1.0, points)
        vals = _interior_constant_values(problem, chain, grid.ravel()).reshape(grid.shape)
        best_idx = np.argmax(vals, axis=1)
        centre = grid[np.arange(grid.shape[0]), best_idx]
        best_vals = vals[np.arange(grid.shape[0]), best_idx]
        step = (hi_edge - lo_edge) / (points - 1)
        if float(step.max()) < 1e-10:
            return centre, best_vals
        half = 2.0 * step


def _find_p(problem: _Problem, chain: _Chain) -> tuple[float, float]:
    model = problem.model

    def exact(p: float) -> float:
        return model_value(model, p, problem.objective, problem.start,
                           patience=problem.patience)

    ends = [(0.0, exact(0.0)), (1.0, exact(1.0))]
    floor = max(v for _, v in ends)
    points, _ = _certified_candidates(problem, chain, floor)
    candidates = ends + [(float(p), exact(float(p))) for p in points]
    # Highest value; among values equal to rounding, an end point, else the smallest p.
    top = max(v for _, v in candidates)
    tied = [(p, v) for p, v in candidates if v >= top - _VALUE_SLACK]
    return min(tied, key=lambda pv: (0.0 < pv[0] < 1.0, pv[0]))
