"""Batch Monte Carlo simulation of a team on territories with sensing (numba kernels).

The team counterpart of :mod:`fence_env.batch` (the model of docs/model.md, "Segments watched
by several robots"), and like it an *independent* implementation of the stepping rule (its own
:func:`fence_env.batch.step_tables`, not :func:`analytic.model.next_position_heading`), so that its
agreement with :func:`analytic.team_ppd` and :func:`analytic.team_value` is evidence for both.

Conventions
-----------
* Robot r has territory ``[first_r, first_r + d_r - 1]``, local states ``(pos, h, c)`` with the
  flat index ``(pos * 2 + h) * width + c`` (``width = max(tau, 1)``) padded to the longest
  territory ``D``; a joint state's code is ``sum_r flat_r * S**r`` with ``S = 2 D width``.
* Decisions: every free robot compares a uniform with its ``p_eff`` (the policy, 0 at an
  outward-facing end of a line territory, with ``tau = 0`` 1 at an inward end). ``coordinated``:
  one uniform per time step shared by every free robot; ``independent``: one per free robot,
  in robot order. Mid-turn robots draw nothing.
* Sensing: a robot at fence segment x with heading h senses segment j with probability
  ``sense[(j - x) * h]`` (on the ring the offset taken into ``-N/2 < delta <= N/2``).
* Detection of an intruder in segment j during steps 0..t-1: given the trajectory, the
  independent (robot, step) trials miss with probability ``prod (1 - sense)``; the kernel draws
  one uniform per (patrol, j) against ``1 - prod`` after the patrol, which is the same law.
* Streams: splitmix64 seeded from ``numpy.random.SeedSequence(seed, spawn_key=...)`` as in
  :mod:`fence_env.batch` (one stream per start state, per long-run chain).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from analytic.model import FenceModel, FloatArray, IntArray, flat_state, turn_axis
from fence_env.batch import next_uniform, step_tables, stream_seeds
from fence_env.engine import team_policies

__all__ = ["TeamLongRun", "TeamTables", "team_estimate_ppd", "team_long_run", "team_tables"]

_FAMILY_TEAM_CELLS = 3
_FAMILY_TEAM_LONG_RUN = 4


@dataclass(frozen=True)
class TeamTables:
    """The kernels' encoding of a team model and its policies (see the module docstring)."""

    p_eff: FloatArray        # (k, 2 D): [r, h * D + pos]
    straight_pos: IntArray   # (k, 2 D)
    turn_pos: IntArray       # (k, 2 D)
    first: IntArray          # (k,)
    lengths: IntArray        # (k,)
    sense: FloatArray        # (2 N - 1,): sense[delta + N - 1]
    width: int
    span: int                # D, the longest territory
    ring: bool
    coordinated: bool

    @property
    def states_per_robot(self) -> int:
        """S = 2 D width, the flat states of one robot (padded)."""
        return 2 * self.span * self.width


def team_tables(model: FenceModel, policies: ArrayLike | list[ArrayLike],
                coupling: str | None = None) -> TeamTables:
    """:class:`TeamTables` of ``model`` with ``policies`` (a constant, one (d, 2) table for
    territories of equal length, or one (d_r, 2) table per robot); ``coupling`` defaults to the
    model's."""
    lengths = model.territory_lengths
    tables = team_policies(policies, lengths, "policies")
    span = max(lengths)
    k, n = model.num_robots, model.num_segments
    p_eff = np.zeros((k, 2 * span))
    straight_pos = np.zeros((k, 2 * span), dtype=np.int64)
    turn_pos = np.zeros((k, 2 * span), dtype=np.int64)
    for r, (table, d_r) in enumerate(zip(tables, lengths, strict=True)):
        pe, sp, tp = step_tables(d_r, table, model.topology, model.tau)
        for h in (0, 1):
            p_eff[r, h * span:h * span + d_r] = pe[h]
            straight_pos[r, h * span:h * span + d_r] = sp[h]
            turn_pos[r, h * span:h * span + d_r] = tp[h]
    sense = np.zeros(2 * n - 1)
    for offset, probability in model.sensing_profile.items():
        sense[offset + n - 1] = probability
    coupling = model.coupling if coupling is None else coupling
    return TeamTables(p_eff, straight_pos, turn_pos,
                      np.array([a for a, _ in model.territories], dtype=np.int64),
                      np.array(lengths, dtype=np.int64), sense, turn_axis(model.tau), span,
                      model.topology == "ring", coupling == "coordinated")


@njit(cache=True)
def _team_step(pos: IntArray, h: IntArray, c: IntArray, p_eff: FloatArray,
               straight_pos: IntArray, turn_pos: IntArray, span: int, tau: int,
               coordinated: bool, rng: np.uint64) -> np.uint64:
    """Move every robot one step in place (arrays of length k); return the generator state."""
    k = pos.shape[0]
    shared = -1.0
    for r in range(k):
        if c[r] > 0:
            c[r] -= 1
            continue
        if coordinated:
            if shared < 0.0:
                rng, shared = next_uniform(rng)
            u = shared
        else:
            rng, u = next_uniform(rng)
        i = h[r] * span + pos[r]
        if u < p_eff[r, i]:
            pos[r] = straight_pos[r, i]
        else:
            pos[r] = turn_pos[r, i]
            h[r] = 1 - h[r]
            c[r] = max(tau - 1, 0)
    return rng


@njit(cache=True)
def _sense_miss(miss: FloatArray, pos: IntArray, h: IntArray, first: IntArray,
                sense: FloatArray, n: int, ring: bool) -> None:
    """Multiply ``miss[j]`` by every robot's chance of not sensing segment j this step."""
    k = pos.shape[0]
    half = (n - 1) // 2
    for r in range(k):
        x = first[r] + pos[r]
        sign = 1 if h[r] == 0 else -1
        for j in range(n):
            delta = (j - x) * sign
            if ring:
                delta = (delta + half) % n - half
            p = sense[delta + n - 1]
            if p > 0.0:
                miss[j] *= 1.0 - p


@njit(cache=True)
def _cells_kernel(p_eff: FloatArray, straight_pos: IntArray, turn_pos: IntArray,
                  first: IntArray, sense: FloatArray, span: int, tau: int, t: int, n: int,
                  ring: bool, coordinated: bool, start: IntArray, patrols: int,
                  rng: np.uint64) -> IntArray:
    """Detections (N,) of one intruder per segment in ``patrols`` patrols from joint ``start``."""
    k = start.shape[0]
    detected = np.zeros(n, dtype=np.int64)
    pos = np.empty(k, dtype=np.int64)
    h = np.empty(k, dtype=np.int64)
    c = np.empty(k, dtype=np.int64)
    miss = np.empty(n)
    for _ in range(patrols):
        for r in range(k):
            pos[r], h[r], c[r] = start[r, 0], start[r, 1], start[r, 2]
        miss[:] = 1.0
        _sense_miss(miss, pos, h, first, sense, n, ring)
        for _step in range(1, t):
            rng = _team_step(pos, h, c, p_eff, straight_pos, turn_pos, span, tau, coordinated,
                             rng)
            _sense_miss(miss, pos, h, first, sense, n, ring)
        for j in range(n):
            rng, u = next_uniform(rng)
            if u < 1.0 - miss[j]:
                detected[j] += 1
    return detected


def team_estimate_ppd(model: FenceModel, policies: ArrayLike | list[ArrayLike],
                      starts: ArrayLike, n: int, seed: int = 0) -> IntArray:
    """Detection counts of one intruder per segment, ``n`` patrols per joint start state.

    Parameters
    ----------
    model : FenceModel
    policies : float, array_like (d, 2), or a list of k arrays (d_r, 2)
    starts : array_like of int, shape (m, k, 3)
        Joint start states ``(pos, h, c)`` per robot, pos local to its territory.
    n : int
        Patrols per start state.
    seed : int

    Returns
    -------
    ndarray, int64, shape (m, N)
        ``counts / n`` estimates ``analytic.team_ppd(model, policies, starts[i])`` with
        standard error ``sqrt(ppd (1 - ppd) / n)``.
    """
    tables = team_tables(model, policies)
    arr = np.asarray(starts, dtype=np.int64)
    if arr.ndim != 3 or arr.shape[1:] != (model.num_robots, 3):
        raise ValueError(f"starts must have shape (m, {model.num_robots}, 3), got {arr.shape}")
    width = tables.width
    codes = [[int(v) for v in flat_state(row[:, 0], row[:, 1], row[:, 2], width)] for row in arr]
    rngs = stream_seeds(seed, _FAMILY_TEAM_CELLS, codes)
    out = np.zeros((arr.shape[0], model.num_segments), dtype=np.int64)
    for i, start in enumerate(arr):
        out[i] = _cells_kernel(tables.p_eff, tables.straight_pos, tables.turn_pos, tables.first,
                               tables.sense, tables.span, model.tau, model.penetration_time,
                               model.num_segments, tables.ring, tables.coordinated,
                               np.ascontiguousarray(start), int(n), rngs[i])
    return out


@njit(cache=True)
def _long_run_kernel(p_eff: FloatArray, straight_pos: IntArray, turn_pos: IntArray,
                     first: IntArray, sense: FloatArray, span: int, width: int, tau: int, t: int,
                     n: int, ring: bool, coordinated: bool, start: IntArray, burn_in: int,
                     arrivals: int, strong_targets: NDArray[np.bool_],
                     weak_states: NDArray[np.bool_], blind_targets: NDArray[np.bool_],
                     rng: np.uint64) -> tuple[IntArray, IntArray, np.uint64]:
    """One chain: detections and intruders of the four kinds (strong_avg, weak, strong, blind).

    ``strong_targets[code, j]``: segment j is an unoccupied argmin of the exact team ppd at the
    joint state ``code``; ``weak_states[code]``: the timed intruder strikes there;
    ``blind_targets[j]``: the blind intruder's argmin set. Ties are broken uniformly.
    """
    k = start.shape[0]
    states_per_robot = 2 * span * width
    steps = arrivals + t - 1
    pos = np.empty(k, dtype=np.int64)
    h = np.empty(k, dtype=np.int64)
    c = np.empty(k, dtype=np.int64)
    for r in range(k):
        pos[r], h[r], c[r] = start[r, 0], start[r, 1], start[r, 2]
    for _ in range(burn_in):
        rng = _team_step(pos, h, c, p_eff, straight_pos, turn_pos, span, tau, coordinated, rng)
    # the trajectory's miss factors: miss[r, j] for the state at step r of the recorded part
    miss = np.ones((steps, n))
    codes = np.empty(steps, dtype=np.int64)
    occupied = np.zeros((steps, n), dtype=np.bool_)
    for step in range(steps):
        if step > 0:
            rng = _team_step(pos, h, c, p_eff, straight_pos, turn_pos, span, tau, coordinated,
                             rng)
        _sense_miss(miss[step], pos, h, first, sense, n, ring)
        code = 0
        scale = 1
        for r in range(k):
            code += ((pos[r] * 2 + h[r]) * width + c[r]) * scale  # flat_state (numba)
            scale *= states_per_robot
            occupied[step, first[r] + pos[r]] = True
        codes[step] = code
    detected = np.zeros(4, dtype=np.int64)
    intruders = np.zeros(4, dtype=np.int64)
    candidates = np.empty(n, dtype=np.int64)
    for arrival in range(arrivals):
        code = codes[arrival]
        for kind in range(4):
            if kind == 2 and not weak_states[code]:
                continue
            count = 0
            for j in range(n):
                if kind == 0 or kind == 2:
                    ok = strong_targets[code, j]
                elif kind == 1:
                    ok = not occupied[arrival, j]
                else:
                    ok = blind_targets[j]
                if ok:
                    candidates[count] = j
                    count += 1
            if count == 0:
                continue
            rng, u = next_uniform(rng)
            j = candidates[min(int(u * count), count - 1)]
            survive = 1.0
            for step in range(arrival, arrival + t):
                survive *= miss[step, j]
            rng, u = next_uniform(rng)
            intruders[kind] += 1
            if u < 1.0 - survive:
                detected[kind] += 1
    return detected, intruders, rng


#: the long-run intruder kinds, in the kernel's order
LONG_RUN_KINDS: tuple[str, ...] = ("strong_avg", "weak", "strong", "blind")


@dataclass(frozen=True)
class TeamLongRun:
    """Detections and intruders per chain and kind, int64 arrays (chains, 4) in
    :data:`LONG_RUN_KINDS` order."""

    detected: IntArray
    intruders: IntArray

    def share(self, kind: str) -> tuple[float, float]:
        """Pooled detected share of ``kind`` and its standard error from the spread of the
        chains' shares (intruders of one chain are correlated; the chains are independent)."""
        col = LONG_RUN_KINDS.index(kind)
        det, total = self.detected[:, col].astype(np.float64), self.intruders[:, col]
        keep = total > 0
        shares = det[keep] / total[keep]
        estimate = float(det.sum() / max(total.sum(), 1))
        se = float(shares.std(ddof=1) / np.sqrt(shares.size)) if shares.size > 1 else np.inf
        return estimate, se


def team_long_run(model: FenceModel, policies: ArrayLike | list[ArrayLike],
                  strong_targets: NDArray[np.bool_], weak_states: NDArray[np.bool_],
                  blind_targets: NDArray[np.bool_], chains: int, arrivals: int, burn_in: int,
                  seed: int = 0, start: ArrayLike | None = None) -> TeamLongRun:
    """Long independent patrols from the joint ``start`` (default: every robot at (0, 0, 0));
    after ``burn_in`` steps one intruder of each kind arrives at each of ``arrivals`` steps.

    Parameters
    ----------
    strong_targets : bool array (S**k, N)
        The full-knowledge intruder's choice set per joint state code.
    weak_states : bool array (S**k,)
        Joint states in which the timed (``strong``) intruder strikes.
    blind_targets : bool array (N,)
    """
    tables = team_tables(model, policies)
    k = model.num_robots
    first = np.zeros((k, 3), dtype=np.int64) if start is None else np.asarray(start,
                                                                              dtype=np.int64)
    rngs = stream_seeds(seed, _FAMILY_TEAM_LONG_RUN, list(range(chains)))
    detected = np.zeros((chains, 4), dtype=np.int64)
    intruders = np.zeros((chains, 4), dtype=np.int64)
    for i in range(chains):
        detected[i], intruders[i], _ = _long_run_kernel(
            tables.p_eff, tables.straight_pos, tables.turn_pos, tables.first, tables.sense,
            tables.span, tables.width, model.tau, model.penetration_time, model.num_segments,
            tables.ring, tables.coordinated, first, int(burn_in), int(arrivals),
            np.ascontiguousarray(strong_targets), np.ascontiguousarray(weak_states),
            np.ascontiguousarray(blind_targets), rngs[i])
    return TeamLongRun(detected, intruders)
