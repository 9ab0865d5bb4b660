"""Choosing a patrol policy: FindP (best constant p), the table OpP, per-state optimisation.

``find_p``
    The constant straight-probability p maximising an objective of :mod:`analytic.objectives`,
    globally on [0, 1]. On the open interval every state is recurrent and each ppd is a
    polynomial in p of degree at most ``t - 1`` with values in [0, 1]; the long-run frequencies of
    a constant policy have a closed form (weight 1 on every free state and on the mid-turn states
    of forced turns, ``1 - p`` on those of optional turns, normalised). Bernstein's and Markov's
    inequalities then bound the slope of the objective on any sub-interval, which certifies
    which grid cells cannot hold the maximum. Surviving cells are bisected, then refined by a
    shrinking local grid. p = 0 and p = 1, where the recurrent states change, are evaluated
    separately with the exact engine.
``opp_table``
    The paper's table OpP (its Algorithm 3): the best constant p for every free start state.
``optimize_policy``
    The best per-state policy found (see its docstring for the method).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from analytic.model import (
    FloatArray,
    SectionModel,
    check_int,
    check_state,
    check_topology,
    forced_turns,
    state_parts,
    successor_indices,
)
from analytic.objectives import (
    check_objective,
    long_run_frequencies,
    policy_value,
    reachable_closed_classes,
    state_values,
)
from analytic.ppd import ppd_table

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
#: distinct graphs whose best candidate gets the exact polish in optimize_policy
_ROUNDING_GRIDS = 64  # stage 5 tries the grids 1/2 .. 1/64
_POLISHED_GRAPHS = 3
#: budget of float64 entries per batch of the vectorised recursion (memory, ~32 MB)
_BATCH_ENTRIES = 4_000_000


# ----------------------------------------------------------------------------- validation
@dataclass(frozen=True)
class _Problem:
    model: SectionModel
    objective: str
    start: tuple[int, int, int] | None


def _problem(d: object, t: object, tau: object, p_d: object, objective: object,
             topology: object, start: object) -> _Problem:
    model = SectionModel(d, t, tau, p_d, check_topology(topology))  # type: ignore[arg-type]
    objective = check_objective(objective)
    state = None if start is None else check_state("start", start, model.d, model.tau)
    return _Problem(model, str(objective), state)


# ----------------------------------------------------------------------------- batched engine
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

    @property
    def n(self) -> int:
        return int(self.straight_next.size)


def _chain(d: int, tau: int, topology: str) -> _Chain:
    straight_next, turn_next = successor_indices(d, tau, topology)
    idx = np.arange(2 * d * tau)
    pos, h, c = state_parts(idx, tau)
    free = c == 0
    outward = free & forced_turns(d, topology)[pos, h]
    # A mid-turn state (pos, h, c >= 1) comes from a turn of the free state (pos, 1 - h).
    source = (pos * 2 + (1 - h)) * tau
    optional_mid = (~free) & ~outward[source]
    occupied = pos[:, None] == np.arange(d)[None, :]
    return _Chain(d, tau, straight_next, turn_next, pos, h, free, outward, occupied, optional_mid)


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
        return np.stack([ppd_table(model.d, model.t, model.tau, model.p_d, policy,
                                   model.topology).reshape(chain.n, chain.d)
                         for policy in policies]) if batch else np.empty((0, chain.n, chain.d))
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
    strong, weak = state_values(ppd.reshape(batch, chain.d, 2, chain.tau, chain.d))
    return strong.reshape(batch, chain.n), weak.reshape(batch, chain.n)


def _constant_frequencies(chain: _Chain, p: FloatArray) -> FloatArray:
    """Long-run frequencies (B, n) of constant policies p in (0, 1) (every state recurrent).

    Every free state has the same frequency; a mid-turn state has that frequency times the
    probability of the turn it belongs to (1 for a forced turn, 1 - p otherwise).
    """
    weights = np.where(chain.optional_mid[None, :], (1.0 - p)[:, None], 1.0)
    return weights / weights.sum(axis=1, keepdims=True)


def _interior_constant_values(problem: _Problem, chain: _Chain, p: FloatArray) -> FloatArray:
    """The objective of constant policies as if every state were recurrent, shape (B,).

    Equals the objective for p in (0, 1); at p = 0 and p = 1 it is the continuous extension.
    """
    model = problem.model
    policies = np.broadcast_to(p[:, None, None], (p.size, model.d, 2)).astype(np.float64)
    strong, weak = _batched_state_values(chain, _batched_ppd(model, chain, policies))
    if problem.start is not None:
        pos, h, c = problem.start
        s = (pos * 2 + h) * model.tau + c
        return (weak if problem.objective == "weak" else strong)[:, s]
    if problem.objective == "strong":
        return strong.min(axis=1)
    values = weak if problem.objective == "weak" else strong
    return np.sum(_constant_frequencies(chain, p) * values, axis=1)


def _lipschitz(problem: _Problem, chain: _Chain, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Certified bound on |d objective / dp| over each cell [lo, hi] of (0, 1).

    Every state value is a polynomial of degree n <= t - 1 (a min or mean of ppd polynomials)
    with values in [0, 1] on [0, 1], so |v'(x)| <= min(n^2, n / (2 sqrt(x (1 - x)))) (Markov and
    Bernstein). A long-run average adds sum_s |pi_s'| / 2 <= K / F, where K counts the
    optional mid-turn states and F the other states (the closed-form frequencies above).
    """
    degree = float(problem.model.t - 1)
    far = np.where(np.abs(lo - 0.5) > np.abs(hi - 0.5), lo, hi)
    spread = far * (1.0 - far)
    bernstein = np.where(spread > 0.0, degree / (2.0 * np.sqrt(np.maximum(spread, 1e-300))),
                         np.inf)
    bound = np.minimum(degree * degree, bernstein)
    if problem.start is None and problem.objective != "strong":
        k_optional = float(chain.optional_mid.sum())
        bound = bound + k_optional / float(chain.n - k_optional)
    return bound


def _certified_candidates(problem: _Problem, chain: _Chain, floor: float
                          ) -> tuple[FloatArray, FloatArray]:
    """Points of (0, 1) holding the interior maximum to within P_TOLERANCE, with values.

    Branch and bound on cells of [0, 1]: a cell whose Lipschitz upper bound is below the best
    value seen (``floor`` included) cannot hold the maximum and is dropped; the others are
    bisected down to ``_MIN_CELL``, then each run of adjacent survivors is refined by a local
    grid that shrinks around its best point.
    """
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


# ----------------------------------------------------------------------------- find_p / OpP
def _find_p(problem: _Problem, chain: _Chain) -> tuple[float, float]:
    model = problem.model

    def exact(p: float) -> float:
        return policy_value(model.d, model.t, model.tau, model.p_d, p, problem.objective,
                            model.topology, problem.start)

    ends = [(0.0, exact(0.0)), (1.0, exact(1.0))]
    floor = max(v for _, v in ends)
    points, _ = _certified_candidates(problem, chain, floor)
    candidates = ends + [(float(p), exact(float(p))) for p in points]
    # Highest value; among values equal to rounding, an end point, else the smallest p.
    top = max(v for _, v in candidates)
    tied = [(p, v) for p, v in candidates if v >= top - _VALUE_SLACK]
    return min(tied, key=lambda pv: (0.0 < pv[0] < 1.0, pv[0]))


def find_p(d: int, t: int, tau: int = 1, p_d: float = 1.0, objective: str = "strong",
           topology: str = "line", start: tuple[int, int, int] | None = None
           ) -> tuple[float, float]:
    """FindP: the constant straight-probability maximising an objective, globally.

    Parameters
    ----------
    d, t, tau : int
        Segments per section, penetration time, turn cost (each >= 1).
    p_d : float
        Detection probability per step, in (0, 1].
    objective : {"strong", "strong_avg", "weak"}
        As in :func:`analytic.objectives.policy_value`.
    topology : {"line", "ring"}
    start : (pos, h, c), optional
        None: the long-run objective from ``(0, 0, 0)``; a state: the value at that state
        (one entry of the table OpP).

    Returns
    -------
    p : float
        The maximiser, within 1e-6 of the true one (values equal to 1e-12: an end point 0 or 1
        if one of them is among them, else the smallest such p).
    value : float
        Its exact objective value (:func:`analytic.objectives.policy_value`).
    """
    problem = _problem(d, t, tau, p_d, objective, topology, start)
    chain = _chain(problem.model.d, problem.model.tau, problem.model.topology)
    return _find_p(problem, chain)


def opp_table(d: int, t: int, tau: int = 1, p_d: float = 1.0, objective: str = "strong",
              topology: str = "line") -> tuple[FloatArray, FloatArray]:
    """The paper's table OpP: the best constant p at every free start state.

    Parameters
    ----------
    d, t, tau, p_d, objective, topology
        As in :func:`find_p`.

    Returns
    -------
    best_p, value : ndarray, float64, shape (d, 2)
        ``[pos, h]``: :func:`find_p` with ``start=(pos, h, 0)``.
    """
    base = _problem(d, t, tau, p_d, objective, topology, None)
    model = base.model
    chain = _chain(model.d, model.tau, model.topology)
    best_p = np.empty((model.d, 2))
    value = np.empty((model.d, 2))
    for pos in range(model.d):
        for h in range(2):
            problem = _Problem(model, base.objective, (pos, h, 0))
            best_p[pos, h], value[pos, h] = _find_p(problem, chain)
    return best_p, value


# ----------------------------------------------------------------------------- exact batches
def _structure_keys(chain: _Chain, policies: FloatArray) -> list[bytes]:
    """Per policy (B, d, 2): which choices are exactly 0, exactly 1 or between (its graph)."""
    p = policies[:, chain.free_pos[chain.is_free], chain.free_h[chain.is_free]]
    code = np.where(p <= 0.0, 0, np.where(p >= 1.0, 2, 1)).astype(np.int8)
    code[:, chain.forced[chain.is_free]] = 3
    return [row.tobytes() for row in code]


def _structure_key(chain: _Chain, policy: FloatArray) -> bytes:
    """:func:`_structure_keys` of one policy (d, 2)."""
    return _structure_keys(chain, policy[None])[0]


def _exact_values(problem: _Problem, chain: _Chain, policies: FloatArray) -> FloatArray:
    """Exact objective of a batch of policies (B, d, 2) -> (B,), with recurrence handled.

    Policies that share a graph (the same entries at 0, at 1 and in between) share their
    recurrent states, so recurrence is worked out once per graph; long-run frequencies are
    then one batched linear solve per graph on its closed class (or the general Cesàro
    computation when more than one closed class is reachable).
    """
    model = problem.model
    strong, weak = _batched_state_values(chain, _batched_ppd(model, chain, policies))
    if problem.start is not None:
        pos, h, c = problem.start
        s = (pos * 2 + h) * model.tau + c
        return (weak if problem.objective == "weak" else strong)[:, s].copy()
    values = weak if problem.objective == "weak" else strong
    out = np.empty(policies.shape[0])
    groups: dict[bytes, list[int]] = {}
    for b, key in enumerate(_structure_keys(chain, policies)):
        groups.setdefault(key, []).append(b)
    for members in groups.values():
        idx = np.asarray(members)
        classes = reachable_closed_classes(model.d, model.tau, policies[members[0]],
                                           model.topology)
        mask = np.zeros(chain.n, dtype=bool)
        for comp in classes:
            mask[comp] = True
        if problem.objective == "strong":
            out[idx] = np.where(mask[None, :], values[idx], np.inf).min(axis=1)
            continue
        if len(classes) == 1:
            freq = _class_frequencies(chain, policies[idx], mask)
        else:  # several closed classes reachable: the general Cesàro computation
            freq = np.stack([long_run_frequencies(model.d, model.tau, policies[b],
                                                  model.topology).ravel() for b in members])
        out[idx] = np.sum(freq * values[idx], axis=1)
    return out


def _class_frequencies(chain: _Chain, policies: FloatArray, mask: NDArray[np.bool_]
                       ) -> FloatArray:
    """Stationary distributions (B, n) of a batch sharing one closed class ``mask``."""
    members = np.nonzero(mask)[0]
    p = _straight_probabilities(chain, policies)[:, members]  # (B, r)
    position = -np.ones(chain.n, dtype=np.int64)
    position[members] = np.arange(members.size)
    nxt_s = position[chain.straight_next[members]]
    nxt_t = position[chain.turn_next[members]]
    r = members.size
    batch = policies.shape[0]
    matrix = np.zeros((batch, r, r))
    rows = np.arange(r)
    # rows are distinct, so each fancy-indexed += touches every entry at most once
    matrix[:, rows, nxt_s] += p
    matrix[:, rows, nxt_t] += 1.0 - p
    system = np.transpose(matrix, (0, 2, 1)) - np.eye(r)[None]
    system[:, -1, :] = 1.0
    rhs = np.zeros((batch, r, 1))
    rhs[:, -1, 0] = 1.0
    pi = np.linalg.solve(system, rhs)[:, :, 0]
    freq = np.zeros((batch, chain.n))
    freq[:, members] = np.clip(pi, 0.0, None)
    return freq / freq.sum(axis=1, keepdims=True)


# ----------------------------------------------------------------------------- torch engine
class _TorchObjective:
    """Differentiable (torch float64) objective of a batch of policies, with a soft minimum.

    The same backward recursion as the exact engine, written over flat states with gathers so
    that autograd gives exact gradients. ``recurrent`` (B, n) says which states count (a
    fixed graph, so fixed recurrent states); frequencies are the stationary distribution of
    that one closed class, solved as a linear system.
    """

    def __init__(self, problem: _Problem, chain: _Chain) -> None:
        import torch

        self.torch = torch
        self.problem = problem
        self.chain = chain
        model = problem.model
        self.straight_next = torch.as_tensor(chain.straight_next)
        self.turn_next = torch.as_tensor(chain.turn_next)
        self.occupied = torch.as_tensor(chain.occupied)
        self.visit = torch.where(self.occupied, 1.0 - model.p_d, 1.0).to(torch.float64)
        self.free_pos = torch.as_tensor(chain.free_pos)
        self.free_h = torch.as_tensor(chain.free_h)
        self.is_free = torch.as_tensor(chain.is_free)
        self.forced = torch.as_tensor(chain.forced)
        n = chain.n
        eye = torch.eye(n, dtype=torch.float64)
        self.onehot_straight = eye[self.straight_next]  # (n, n): row s has a 1 at its successor
        self.onehot_turn = eye[self.turn_next]
        self.eye = eye

    def straight_probabilities(self, policies: Any) -> Any:
        torch = self.torch
        p = policies[:, self.free_pos, self.free_h]
        p = torch.where(self.is_free[None], p, torch.ones_like(p))
        return torch.where(self.forced[None], torch.zeros_like(p), p)

    def __call__(self, policies: Any, temperature: float, recurrent: Any,
                 rare_fade: Any = None) -> Any:
        """Smoothed objective (B,) of policies (B, d, 2); ``recurrent`` is bool (B, n).

        ``rare_fade`` (bool (B,), "strong" only): let states fade out of the soft minimum as
        their long-run frequency pi_s goes to 0 (log-weight log min(1, r pi_s), r the number
        of counted states). A relaxation of "recurrent": it lets the gradient discover that a
        weak state can be made transient, which only an exact 0/1 choice then achieves.
        """
        torch = self.torch
        model = self.problem.model
        p = self.straight_probabilities(policies)
        p_col = p[:, :, None]
        g = self.visit[None].expand(p_col.shape[0], -1, -1)
        for _ in range(model.t - 1):
            g = self.visit * (p_col * g[:, self.straight_next]
                              + (1.0 - p_col) * g[:, self.turn_next])
        ppd = 1.0 - g  # (B, n, d)
        unoccupied = ~self.occupied[None]
        neg_inf = torch.tensor(-torch.inf, dtype=torch.float64)
        scaled = torch.where(unoccupied, -ppd / temperature, neg_inf)
        soft_strong = -temperature * torch.logsumexp(scaled, dim=2)  # (B, n)
        weak = torch.where(unoccupied, ppd, torch.zeros_like(ppd)).sum(dim=2) / (model.d - 1)
        start = self.problem.start
        if start is not None:
            s = (start[0] * 2 + start[1]) * model.tau + start[2]
            return (weak if self.problem.objective == "weak" else soft_strong)[:, s]
        rec = torch.as_tensor(recurrent)
        if self.problem.objective == "strong":
            if rare_fade is not None:
                freq = self.frequencies(p, rec)
                counted = rec.sum(dim=1, keepdim=True).to(torch.float64)
                log_weight = torch.log((freq * counted).clamp(min=1e-300, max=1.0))
                fade = torch.as_tensor(rare_fade)[:, None]
                scaled = scaled + torch.where(fade, log_weight, 0.0)[:, :, None]
            flat = torch.where(rec[:, :, None] & unoccupied, scaled,
                               neg_inf).reshape(p_col.shape[0], -1)
            return -temperature * torch.logsumexp(flat, dim=1)
        freq = self.frequencies(p, rec)
        values = weak if self.problem.objective == "weak" else soft_strong
        return (freq * values).sum(dim=1)

    def frequencies(self, p: Any, recurrent: Any) -> Any:
        """Stationary distribution (B, n) on the closed class ``recurrent`` (B, n)."""
        torch = self.torch
        rec = recurrent
        p_col = p[:, :, None]
        matrix = p_col * self.onehot_straight + (1.0 - p_col) * self.onehot_turn
        system = matrix.transpose(1, 2) - self.eye
        batch, n = rec.shape
        # Off the class: pi_s = 0. One balance equation of the class (its last state, which is
        # implied by the others) becomes the normalisation.
        system = torch.where(rec[:, :, None], system, self.eye[None].expand(batch, -1, -1))
        last = n - 1 - torch.argmax(rec.flip(1).to(torch.int64), dim=1)
        norm_row = rec.to(torch.float64)
        is_last = torch.arange(n)[None, :] == last[:, None]
        system = torch.where(is_last[:, :, None], norm_row[:, None, :], system)
        rhs = is_last.to(torch.float64)[:, :, None]
        return torch.linalg.solve(system, rhs)[:, :, 0]


def _mirror(policies: FloatArray, topology: str) -> FloatArray:
    """The reflected policies (B, d, 2): position pos heading h <-> its mirror image."""
    d = policies.shape[1]
    pos = np.arange(d)
    image = d - 1 - pos if topology == "line" else (-pos) % d
    return policies[:, image][:, :, ::-1].copy()


def _snap(policies: FloatArray, threshold: float) -> FloatArray:
    out = policies.copy()
    out[out < threshold] = 0.0
    out[out > 1.0 - threshold] = 1.0
    return out


def _recurrent_masks(problem: _Problem, chain: _Chain, policies: FloatArray
                     ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Recurrent states (B, n) of each policy and whether it has a single closed class (B,)."""
    model = problem.model
    masks = np.zeros((policies.shape[0], chain.n), dtype=bool)
    single = np.zeros(policies.shape[0], dtype=bool)
    cache: dict[bytes, tuple[NDArray[np.bool_], bool]] = {}
    for b in range(policies.shape[0]):
        key = _structure_key(chain, policies[b])
        if key not in cache:
            classes = reachable_closed_classes(model.d, model.tau, policies[b], model.topology)
            mask = np.zeros(chain.n, dtype=bool)
            for comp in classes:
                mask[comp] = True
            cache[key] = (mask, len(classes) == 1)
        masks[b], single[b] = cache[key]
    return masks, single


def _gradient_ascent(engine: _TorchObjective, logits: FloatArray, frozen: NDArray[np.bool_],
                     frozen_values: FloatArray, recurrent: NDArray[np.bool_], iterations: int,
                     temperatures: tuple[float, float], learning_rate: float,
                     rare_fade: NDArray[np.bool_] | None = None) -> FloatArray:
    """Adam on the soft objective from a batch of logits (B, d, 2); returns policies (B, d, 2).

    Entries marked ``frozen`` keep ``frozen_values`` (exact 0/1 choices, which fix the graph);
    the others are sigmoid(logit), clamped away from 0 and 1 so that the graph stays fixed.
    The temperature of the soft minimum falls geometrically from the first to the second value.
    """
    torch = engine.torch
    theta = torch.tensor(logits, dtype=torch.float64, requires_grad=True)
    fixed = torch.as_tensor(frozen)
    fixed_vals = torch.as_tensor(frozen_values, dtype=torch.float64)
    rec = torch.as_tensor(recurrent)
    fade = None if rare_fade is None else torch.as_tensor(rare_fade)
    hot, cold = temperatures
    limit = 12.0
    # Adam, written out: torch.optim would import torch._dynamo (seconds) for nothing.
    beta1, beta2, adam_eps = 0.9, 0.999, 1e-8
    first = torch.zeros_like(theta)
    second = torch.zeros_like(theta)
    for it in range(iterations):
        temperature = hot * (cold / hot) ** (it / max(1, iterations - 1))
        policies = torch.where(fixed, fixed_vals, torch.sigmoid(theta.clamp(-limit, limit)))
        loss = -engine(policies, temperature, rec, fade).sum()
        (grad,) = torch.autograd.grad(loss, theta)
        with torch.no_grad():
            first.mul_(beta1).add_(grad, alpha=1.0 - beta1)
            second.mul_(beta2).addcmul_(grad, grad, value=1.0 - beta2)
            corr1 = 1.0 - beta1 ** (it + 1)
            corr2 = 1.0 - beta2 ** (it + 1)
            theta -= learning_rate * (first / corr1) / ((second / corr2).sqrt() + adam_eps)
    with torch.no_grad():
        policies = torch.where(fixed, fixed_vals, torch.sigmoid(theta.clamp(-limit, limit)))
    return np.asarray(policies.numpy(), dtype=np.float64)


def _logit(p: FloatArray) -> FloatArray:
    clipped = np.clip(p, 1e-4, 1.0 - 1e-4)
    return np.log(clipped / (1.0 - clipped))


# ----------------------------------------------------------------------------- exact polish
def _choice_entries(chain: _Chain) -> list[tuple[int, int]]:
    """(pos, h) of the free states that have a choice (not a forced turn)."""
    keep = chain.is_free & ~chain.forced
    return [(int(p), int(h)) for p, h in zip(chain.free_pos[keep], chain.free_h[keep],
                                             strict=True)]


def _coordinate_polish(problem: _Problem, chain: _Chain, policy: FloatArray, value: float,
                       sweeps: int) -> tuple[FloatArray, float, int]:
    """Coordinate-wise exact maximisation: for each choice, 0, 1 and a shrinking local grid.

    Returns the improved policy, its exact value and the number of exact evaluations.
    """
    entries = _choice_entries(chain)
    coarse = np.linspace(0.0, 1.0, 33)
    evaluations = 0
    for _ in range(sweeps):
        improved = False
        for pos, h in entries:
            trial = np.repeat(policy[None], coarse.size, axis=0)
            trial[:, pos, h] = coarse
            vals = _exact_values(problem, chain, trial)
            evaluations += coarse.size
            best = int(np.argmax(vals))
            x, v = float(coarse[best]), float(vals[best])
            half = coarse[1] - coarse[0]
            while half > 1e-10:  # shrink around the best value (inside (0, 1) too)
                grid = np.clip(x + half * np.linspace(-1.0, 1.0, 17), 0.0, 1.0)
                trial = np.repeat(policy[None], grid.size, axis=0)
                trial[:, pos, h] = grid
                vals = _exact_values(problem, chain, trial)
                evaluations += grid.size
                k = int(np.argmax(vals))
                if vals[k] > v:
                    x, v = float(grid[k]), float(vals[k])
                half /= 8.0
            if v > value + _VALUE_SLACK:
                policy = policy.copy()
                policy[pos, h] = x
                value = v
                improved = True
        if not improved:
            break
    return policy, value, evaluations


# ----------------------------------------------------------------------------- max-min polish
def _project_simplex(w: FloatArray) -> FloatArray:
    """Euclidean projection onto the probability simplex (sort-based)."""
    u = np.sort(w)[::-1]
    cumulative = np.cumsum(u) - 1.0
    k = np.arange(1, w.size + 1)
    rho = int(np.nonzero(u - cumulative / k > 0)[0][-1])
    return np.maximum(w - cumulative[rho] / (rho + 1.0), 0.0)


def _min_norm_in_hull(gradients: FloatArray, iterations: int = 80) -> FloatArray:
    """The point of least norm in the convex hull of the rows of ``gradients`` (m, k).

    It is the steepest common ascent direction of a max-min: moving along it raises every
    function whose gradient is a row, at rate at least its squared norm. Accelerated projected
    gradient on the simplex weights.
    """
    m = gradients.shape[0]
    if m == 1:
        return gradients[0].copy()
    gram = gradients @ gradients.T
    lipschitz = 2.0 * float(np.linalg.eigvalsh(gram)[-1]) + 1e-300
    w = np.full(m, 1.0 / m)
    y, momentum = w.copy(), 1.0
    for _ in range(iterations):
        w_next = _project_simplex(y - (2.0 * gram @ y) / lipschitz)
        momentum_next = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * momentum * momentum))
        y = w_next + ((momentum - 1.0) / momentum_next) * (w_next - w)
        converged = float(np.abs(w_next - w).max()) < 1e-9
        w, momentum = w_next, momentum_next
        if converged:
            break
    return np.asarray(w @ gradients, dtype=np.float64)


def _pieces(problem: _Problem, chain: _Chain, policy: FloatArray, entries: list[tuple[int, int]],
            recurrent: NDArray[np.bool_]) -> tuple[FloatArray, FloatArray]:
    """The ppd polynomials whose minimum is the strong objective, and their exact Jacobian.

    Forward-mode differentiation of the backward recursion: alongside ``G`` it carries
    ``dG / dx_e`` for every choice e, ``dG_r = visit * (dp (G[straight] - G[turn])
    + p dG[straight] + (1 - p) dG[turn])``.

    Returns
    -------
    values : (m,) ppd_j(s) for the counted states s (recurrent, or the start) and j != pos(s)
    jacobian : (m, k) derivatives in the k choices ``entries``
    """
    model = problem.model
    p = _straight_probabilities(chain, policy[None])[0]  # (n,)
    flat_of_entry = np.asarray([(pos * 2 + h) * model.tau for pos, h in entries])
    dp = np.zeros((len(entries), chain.n))
    dp[np.arange(len(entries)), flat_of_entry] = 1.0
    visit = np.where(chain.occupied, 1.0 - model.p_d, 1.0)
    g = visit.copy()
    dg = np.zeros((len(entries), chain.n, chain.d))
    sn, tn = chain.straight_next, chain.turn_next
    p_col = p[:, None]
    for _ in range(model.t - 1):
        g_s, g_t = g[sn], g[tn]
        dg = visit * (dp[:, :, None] * (g_s - g_t) + p_col * dg[:, sn] + (1.0 - p_col) * dg[:, tn])
        g = visit * (p_col * g_s + (1.0 - p_col) * g_t)
    if problem.start is not None:
        s = (problem.start[0] * 2 + problem.start[1]) * model.tau + problem.start[2]
        states = np.asarray([s])
    else:
        states = np.nonzero(recurrent)[0]
    keep = ~chain.occupied[states]
    values = (1.0 - g[states])[keep]
    jacobian = -dg[:, states][:, keep].T
    return values, jacobian


def _maxmin_polish(problem: _Problem, chain: _Chain, policy: FloatArray, value: float,
                   rounds: int = 60
                   ) -> tuple[FloatArray, float, int]:
    """Exact ascent of the strong objective (a minimum of polynomials) on its active set.

    Each round takes the choices strictly between 0 and 1, the polynomials within ``eps`` of
    the minimum (for several ``eps``), the least-norm point of the hull of their gradients (a
    direction that raises them all), and a line search along it evaluated exactly; the best
    step is kept. Joint moves of several choices pass the kinks where coordinate-wise search
    stalls. Returns the policy, its exact value and the number of exact evaluations.
    """
    evaluations = 0
    steps = 2.0 ** -np.arange(0, 36)
    for _ in range(rounds):
        entries = [(pos, h) for pos, h in _choice_entries(chain) if 0.0 < policy[pos, h] < 1.0]
        if not entries:
            break
        recurrent, _ = _recurrent_masks(problem, chain, policy[None])
        vals, jac = _pieces(problem, chain, policy, entries, recurrent[0])
        low = float(vals.min())
        rows = np.asarray([e[0] for e in entries])
        cols = np.asarray([e[1] for e in entries])
        trials = []
        for eps in (1e-2, 1e-4, 1e-7):
            direction = _min_norm_in_hull(jac[vals <= low + eps])
            norm = float(np.linalg.norm(direction))
            if norm < 1e-12:
                continue
            unit = direction / norm
            for step in steps:
                trial = policy.copy()
                trial[rows, cols] = np.clip(policy[rows, cols] + step * unit, 0.0, 1.0)
                trials.append(trial)
        if not trials:
            break
        batch = np.stack(trials)
        trial_values = _exact_values(problem, chain, batch)
        evaluations += batch.shape[0]
        best = int(np.argmax(trial_values))
        if trial_values[best] <= value + _VALUE_SLACK:
            break
        gain = float(trial_values[best]) - value
        policy, value = batch[best], float(trial_values[best])
        if gain < 1e-11:
            break
    return policy, value, evaluations


# ----------------------------------------------------------------------------- optimize_policy
@dataclass(frozen=True)
class OptimizedPolicy:
    """Result of :func:`optimize_policy`.

    Attributes
    ----------
    straight : ndarray, float64, shape (d, 2)
        The per-state straight-probabilities. The model ignores the entries of forced turns
        (outward-facing line ends); they are set to 0 here, since the robot always turns there.
    value : float
        Its exact value (:func:`analytic.objectives.policy_value`).
    objective : str
    find_p : float
        FindP's constant p for the same problem (the baseline).
    find_p_value : float
        Its value; ``value >= find_p_value`` always.
    source : str
        Which stage produced the winner: ``"find_p"``, ``"sweep"``, ``"gradient"``,
        ``"snapped"`` or ``"polished"``.
    evaluations : int
        Policies evaluated exactly.
    """

    straight: FloatArray
    value: float
    objective: str
    find_p: float
    find_p_value: float
    source: str
    evaluations: int

    @property
    def improvement(self) -> float:
        """``value - find_p_value`` (>= 0)."""
        return self.value - self.find_p_value


def _initial_logits(problem: _Problem, best_p: float, restarts: int,
                    rng: np.random.Generator) -> FloatArray:
    """Restart points: FindP, near-sweep, random, their mirror images, FindP plus noise."""
    d = problem.model.d
    starts = [np.full((d, 2), best_p), np.full((d, 2), 0.95)]
    randoms = rng.uniform(0.05, 0.95, size=(max(1, restarts // 2), d, 2))
    mirrored = _mirror(randoms, problem.model.topology)
    for a, b in zip(randoms, mirrored, strict=True):
        starts.extend([a, b])
    while len(starts) < restarts:
        starts.append(np.clip(best_p + rng.normal(0.0, 0.15, size=(d, 2)), 0.02, 0.98))
    return _logit(np.stack(starts[:restarts]))


def optimize_policy(d: int, t: int, tau: int = 1, p_d: float = 1.0, objective: str = "strong",
                    topology: str = "line", start: tuple[int, int, int] | None = None, *,
                    seed: int = 0, restarts: int = 16, iterations: int = 300,
                    polish_sweeps: int = 4) -> OptimizedPolicy:
    """The best per-state policy found for an objective (never worse than FindP).

    Method (the objective is a max-min of polynomials in the 2d choices, with kinks, and for
    ``"strong"`` it also depends on which states are recurrent, which only exact 0/1 choices
    change):

    1. FindP's constant policy and the deterministic sweep are the baseline candidates.
    2. Gradient ascent (torch float64, exact gradients by autograd) on a soft minimum whose
       temperature is annealed, over the logits of the choices, from ``restarts`` starting
       points (FindP, near-sweep, random and their mirror images, FindP plus noise), with every
       state counted as recurrent; for ``"strong"`` half of them let rarely visited states fade
       out of the soft minimum (a relaxation of transience).
    3. Each result is snapped at several thresholds (entries near 0 or 1 set exactly), which can
       make weak states transient; the best distinct graphs, and their mirror-symmetrised
       versions, are optimised again at lower temperature with the 0/1 entries frozen and only
       their recurrent states counted.
    4. The best candidates of three distinct graphs get an exact polish: for ``"strong"``, ascent
       along the least-norm point of the hull of the gradients of the nearly-active ppd
       polynomials (joint moves that pass the kinks), and for every objective a coordinate-wise
       search (0, 1 and a shrinking grid for each choice), evaluated by the exact numpy engine.
    5. The best policy rounded to the grids of step 1/n, n = 2..64, kept where strictly better
       (an optimum on a kink is often a simple fraction the polish only approaches).

    Every candidate is evaluated exactly; the best is returned with its value recomputed by
    :func:`analytic.objectives.policy_value`. It is a heuristic: with ``tau > 1`` in particular
    the result can depend on ``seed``.

    Parameters
    ----------
    d, t, tau, p_d, objective, topology, start
        As in :func:`find_p`.
    seed : int
        Seeds the random restarts (the result is reproducible for a given seed).
    restarts : int
        Gradient-ascent starting points, >= 2.
    iterations : int
        Adam steps of the first gradient stage, >= 1.
    polish_sweeps : int
        Most passes of the coordinate polish over all choices, >= 0.

    Returns
    -------
    OptimizedPolicy
    """
    problem = _problem(d, t, tau, p_d, objective, topology, start)
    seed = check_int("seed", seed, 0)
    restarts = check_int("restarts", restarts, 2)
    iterations = check_int("iterations", iterations, 1)
    polish_sweeps = check_int("polish_sweeps", polish_sweeps, 0)
    model = problem.model
    chain = _chain(model.d, model.tau, model.topology)
    best_p, best_p_value = _find_p(problem, chain)
    baseline = np.full((model.d, 2), best_p)
    candidates: list[tuple[float, str, FloatArray]] = [(best_p_value, "find_p", baseline)]
    sweep = np.ones((model.d, 2))
    candidates.append((float(_exact_values(problem, chain, sweep[None])[0]), "sweep", sweep))
    evaluations = 1
    if model.d > 1 and model.t > 1:
        evaluations += _search(problem, chain, best_p, candidates, seed, restarts, iterations,
                               polish_sweeps)
    # Highest value first; among equal values keep the earlier (simpler) candidate.
    _, source, straight = max(candidates, key=lambda c: c[0])
    straight = straight.copy()
    straight[chain.free_pos[chain.forced], chain.free_h[chain.forced]] = 0.0  # ignored there
    exact = policy_value(model.d, model.t, model.tau, model.p_d, straight, problem.objective,
                         model.topology, problem.start)
    if exact < best_p_value:  # pragma: no cover - the batched and exact engines agree
        straight, exact, source = baseline, best_p_value, "find_p"
    return OptimizedPolicy(straight=straight, value=exact, objective=problem.objective,
                           find_p=best_p, find_p_value=best_p_value, source=source,
                           evaluations=evaluations)


def _refine_graphs(problem: _Problem, chain: _Chain, engine: _TorchObjective,
                   seeds: FloatArray, candidates: list[tuple[float, str, FloatArray]],
                   iterations: int) -> int:
    """Gradient ascent with each seed's exact 0/1 entries frozen and its recurrent states only.

    Appends the results (and their snapped versions) to ``candidates``; returns evaluations.
    """
    frozen = (seeds <= 0.0) | (seeds >= 1.0)
    masks, single = _recurrent_masks(problem, chain, seeds)
    if problem.start is None and problem.objective != "strong":
        seeds, frozen, masks = seeds[single], frozen[single], masks[single]
    if not seeds.shape[0]:
        return 0
    refined = _gradient_ascent(engine, _logit(seeds), frozen, seeds, masks, iterations,
                               (5e-3, 2e-4), 0.02)
    refined = np.concatenate([refined] + [_snap(refined, th) for th in (0.01, 0.05)])
    values = _exact_values(problem, chain, refined)
    for v, pol in zip(values, refined, strict=True):
        candidates.append((float(v), "gradient", pol))
    return int(refined.shape[0])


def _search(problem: _Problem, chain: _Chain, best_p: float,
            candidates: list[tuple[float, str, FloatArray]], seed: int, restarts: int,
            iterations: int, polish_sweeps: int) -> int:
    """Stages 2-4 of :func:`optimize_policy`; appends to ``candidates``, returns evaluations."""
    import torch

    # Small tensors: intra-op threads only add contention (measured 20x slower on 2 busy cores).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _search_single_thread(problem, chain, best_p, candidates, seed, restarts,
                                     iterations, polish_sweeps)
    finally:
        torch.set_num_threads(threads)


def _search_single_thread(problem: _Problem, chain: _Chain, best_p: float,
                          candidates: list[tuple[float, str, FloatArray]], seed: int,
                          restarts: int, iterations: int, polish_sweeps: int) -> int:
    rng = np.random.default_rng(seed)
    engine = _TorchObjective(problem, chain)
    hot = (0.05, 1e-3)
    logits = _initial_logits(problem, best_p, restarts, rng)
    everything = np.ones((logits.shape[0], chain.n), dtype=bool)
    nothing = np.zeros(logits.shape, dtype=bool)
    fading = None
    if problem.start is None and problem.objective == "strong":
        fading = np.arange(logits.shape[0]) % 2 == 1  # every other restart
    ascended = _gradient_ascent(engine, logits, nothing, np.zeros(logits.shape), everything,
                                iterations, hot, 0.08, fading)
    pool = [ascended] + [_snap(ascended, th) for th in (0.01, 0.05, 0.15, 0.3)]
    batch = np.concatenate(pool)
    values = _exact_values(problem, chain, batch)
    evaluations = batch.shape[0]
    labels = ["gradient"] * restarts + ["snapped"] * (batch.shape[0] - restarts)
    for v, label, pol in zip(values, labels, batch, strict=True):
        candidates.append((float(v), label, pol))
    # Stage 3: re-optimise the best distinct graphs with their exact 0/1 entries frozen.
    order = np.argsort(-values, kind="stable")
    chosen: list[int] = []
    seen: set[bytes] = set()
    for i in order:
        key = _structure_key(chain, batch[i])
        if key not in seen:
            seen.add(key)
            chosen.append(int(i))
        if len(chosen) == max(2, restarts // 4):
            break
    # The problem is mirror-symmetric (start aside): also try the symmetrised seeds.
    seeds = batch[chosen]
    symmetric = 0.5 * (seeds + _mirror(seeds, problem.model.topology))
    evaluations += _refine_graphs(problem, chain, engine, np.concatenate([seeds, symmetric]),
                                  candidates, max(50, iterations // 2))
    # Stage 4: exact polish of the best candidates of distinct graphs: joint max-min steps
    # (they pass kinks), coordinate-wise search (it reaches 0/1 choices), max-min again.
    max_min = problem.objective == "strong" or (problem.start is not None
                                                and problem.objective == "strong_avg")
    ranked = sorted(candidates, key=lambda c: -c[0])
    polished_graphs: set[bytes] = set()
    for value, _, policy in ranked:
        if len(polished_graphs) == _POLISHED_GRAPHS or polish_sweeps == 0:
            break
        key = _structure_key(chain, policy)
        if key in polished_graphs:
            continue
        polished_graphs.add(key)
        new_policy, new_value = policy, value
        if max_min:
            new_policy, new_value, count = _maxmin_polish(problem, chain, new_policy, new_value)
            evaluations += count
        new_policy, new_value, count = _coordinate_polish(problem, chain, new_policy, new_value,
                                                          polish_sweeps)
        evaluations += count
        if max_min:
            new_policy, new_value, count = _maxmin_polish(problem, chain, new_policy, new_value)
            evaluations += count
        if new_value > value:
            candidates.append((new_value, "polished", new_policy))
    # Stage 5: a max-min optimum sits on a kink that the polish approaches but does not hit
    # (0.5036 where 0.5 is exact, 0.523810 where 11/21 is); the best policy rounded to the
    # grids of step 1/n often lands on it. A rounding replaces the best only if strictly better.
    best_policy = max(candidates, key=lambda c: c[0])[2]
    rounded = np.stack([np.round(best_policy * n) / n for n in range(2, _ROUNDING_GRIDS + 1)])
    values = _exact_values(problem, chain, rounded)
    evaluations += rounded.shape[0]
    for v, pol in zip(values, rounded, strict=True):
        candidates.append((float(v), "rounded", pol))
    return evaluations
