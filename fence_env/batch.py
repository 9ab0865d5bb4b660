"""Fast batch Monte Carlo simulation of one robot patrolling its section (numba kernels).

A team on territories with sensing profiles and either coupling (the model's keyword
arguments) is simulated by :mod:`fence_env.team_batch`, built on this module's generator and
step tables.

This module is an *independent* implementation of the stepping rule of ``docs/model.md`` (it
does not call :func:`analytic.model.next_position_heading` nor the ppd engine), so that agreement
of its estimates with :func:`analytic.ppd.ppd_table` is evidence that both are right.

Simulation conventions
----------------------
* A robot state is ``(pos, h, c)`` as in :mod:`analytic.model`; flat index
  ``s = (pos * 2 + h) * width + c`` with ``width = max(tau, 1)``. With free turns (``tau = 0``)
  a turn moves the robot one segment the new way in the same step, and it cannot turn at an
  inward-facing end of a line section (``p_eff = 1`` there).
* Random numbers come from a splitmix64 generator inlined in the kernels. Each independent stream
  (one per start state, per segment in the cell-independent mode, or per long-run chain) is
  seeded with a 64-bit word from ``numpy.random.SeedSequence(seed, spawn_key=...)``, so a run is
  reproducible for a given ``seed``, and a start state's estimate does not depend on which other
  states are simulated with it. (splitmix64 walks a Weyl sequence, so two streams of m draws
  overlap only if their random 64-bit starts fall within about m steps: probability ~ m / 2**64.)
* Uniform consumption (fixed, so that a reference stepper can replay it): in every *free* time
  step the robot draws one uniform ``u`` and goes straight iff ``u < p_eff(pos, h)``, where
  ``p_eff`` is the policy with 0 at the outward-facing ends of a line section (the forced turn);
  mid-turn steps draw nothing.
* The blind intruder (long-run mode) picks a segment of least long-run average ppd among all
  segments, occupied or not (docs/model.md), ties uniformly.
* Detection: an intruder in segment ``j`` during steps ``0..t-1`` with ``V_j`` robot visits is
  detected with probability ``1 - (1 - p_d) ** V_j``; the kernel draws one uniform per
  ``(patrol, j)`` after the patrol (none when ``p_d = 1``: detected iff ``V_j > 0``). Given the
  trajectory, independent per-visit detections with probability ``p_d`` give exactly this law,
  jointly over ``j``, so it is docs/model.md's model, with fewer draws.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Integral
from typing import ClassVar

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from analytic.model import (
    FloatArray,
    IntArray,
    as_policy,
    check_int,
    check_probability,
    check_state,
    check_tau,
    check_topology,
    flat_state,
    turn_axis,
)
from fence_env.intruder_base import TIE_TOLERANCE, TIMED_TOLERANCE

__all__ = [
    "LongRunCounts",
    "PatientCounts",
    "detection_counts",
    "estimate_ppd",
    "long_run_counts",
    "patient_counts",
    "replay_trajectory",
    "step_tables",
    "stream_seeds",
]

# splitmix64 constants (Steele, Lea & Flood 2014); 2**-53 maps the top 53 bits to [0, 1).
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_SHIFT_30 = np.uint64(30)
_SHIFT_27 = np.uint64(27)
_SHIFT_31 = np.uint64(31)
_SHIFT_11 = np.uint64(11)
_UNIT = 1.0 / 9007199254740992.0

# Stream families for SeedSequence spawn keys, so that no two uses share a stream.
_FAMILY_CELLS = 0
_FAMILY_SEGMENT = 1
_FAMILY_LONG_RUN = 2
_FAMILY_PATIENT = 3


# ----------------------------------------------------------------------------- seeding / inputs
def stream_seeds(seed: int, family: int, indices: ArrayLike) -> NDArray[np.uint64]:
    """64-bit splitmix seeds for independent streams, from ``numpy.random.SeedSequence``.

    Parameters
    ----------
    seed : int
        User seed, >= 0.
    family : int
        Which kind of stream (cells, per-segment cells, long-run chains).
    indices : array_like of int, shape (m,) or (m, k)
        One row of spawn-key entries per stream.

    Returns
    -------
    ndarray of uint64, shape (m,)
    """
    rows = np.atleast_1d(np.asarray(indices, dtype=np.int64))
    if rows.ndim == 1:
        rows = rows[:, None]
    out = np.empty(rows.shape[0], dtype=np.uint64)
    for i, row in enumerate(rows.tolist()):
        seq = np.random.SeedSequence(seed, spawn_key=(family, *row))
        out[i] = seq.generate_state(1, dtype=np.uint64)[0]
    return out


def _check_seed(seed: object) -> int:
    if isinstance(seed, bool) or not isinstance(seed, Integral | np.integer):
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    return check_int("seed", seed, 0)


def step_tables(d: int, straight: ArrayLike, topology: str = "line", tau: int = 1
                ) -> tuple[FloatArray, IntArray, IntArray]:
    """The kernel's encoding of the stepping rule.

    Parameters
    ----------
    d : int
        Segments per section.
    straight : float or array_like, shape (d, 2)
        Straight-probability of each free state ``[pos, h]``.
    topology : {"line", "ring"}
    tau : int
        Turn cost; 0 (free turns) changes where a turn leads and the inward ends.

    Returns
    -------
    p_eff : ndarray float64, shape (2, d)
        ``[h, pos]``: probability of going straight from the free state; 0 at the outward ends of
        a line section, where the turn is forced; with ``tau = 0`` 1 at the inward ends, where
        the robot cannot turn.
    straight_pos : ndarray int64, shape (2, d)
        ``[h, pos]``: the position after going straight (``pos + 1`` for ``h = 0``, ``pos - 1``
        for ``h = 1``, modulo d on the ring; unused where ``p_eff`` is 0).
    turn_pos : ndarray int64, shape (2, d)
        ``[h, pos]``: the position after turning: ``pos`` (the turn is spent in place), or with
        ``tau = 0`` one segment the other way (``pos - 1`` for ``h = 0``; modulo d on the ring).
    """
    policy = as_policy(straight, d)
    ring = check_topology(topology) == "ring"
    p_eff = policy.T.copy()
    pos = np.arange(d)
    straight_pos = np.stack([pos + 1, pos - 1])
    turn_pos = np.stack([pos, pos])
    if tau == 0:
        turn_pos = np.stack([pos - 1, pos + 1])
    if ring:
        straight_pos %= d
        turn_pos %= d
    else:
        p_eff[0, d - 1] = 0.0
        p_eff[1, 0] = 0.0
        if tau == 0:
            p_eff[0, 0] = 1.0
            p_eff[1, d - 1] = 1.0
        straight_pos = np.clip(straight_pos, 0, d - 1)
        turn_pos = np.clip(turn_pos, 0, d - 1)
    return p_eff, straight_pos.astype(np.int64), turn_pos.astype(np.int64)


def _flat_tables(d: int, straight: ArrayLike, topology: str, tau: int
                 ) -> tuple[FloatArray, IntArray, IntArray]:
    """:func:`step_tables` raveled to index ``h * d + pos``, as the kernels take them."""
    p_eff, straight_pos, turn_pos = step_tables(d, straight, topology, tau)
    return (np.ascontiguousarray(p_eff.ravel()), np.ascontiguousarray(straight_pos.ravel()),
            np.ascontiguousarray(turn_pos.ravel()))


def _detect_table(t: int, p_d: float) -> FloatArray:
    """``1 - (1 - p_d) ** V`` for ``V = 0..t``, shape (t + 1,)."""
    return 1.0 - (1.0 - p_d) ** np.arange(t + 1, dtype=np.float64)


def _check_common(d: object, t: object, tau: object, p_d: object, topology: object
                  ) -> tuple[int, int, int, float, str]:
    d_int = check_int("d", d)
    return (d_int, check_int("t", t), check_tau(tau, d_int),
            check_probability("p_d", p_d, allow_zero=False), check_topology(topology))


# ----------------------------------------------------------------------------- kernels
@njit(cache=True)
def next_uniform(state: np.uint64) -> tuple[np.uint64, float]:
    """One splitmix64 step: the new generator state and a uniform in [0, 1)."""
    state = state + _GOLDEN
    z = state
    z = (z ^ (z >> _SHIFT_30)) * _MIX1
    z = (z ^ (z >> _SHIFT_27)) * _MIX2
    z = z ^ (z >> _SHIFT_31)
    return state, float(z >> _SHIFT_11) * _UNIT


@njit(cache=True)
def _free_step(pos: int, h: int, u: float, p_flat: FloatArray, straight_flat: IntArray,
               turn_flat: IntArray, d: int, tau: int) -> tuple[int, int, int]:
    """Transition of a free state given its uniform: straight iff ``u < p_eff[h, pos]``.

    ``p_flat`` / ``straight_flat`` are the tables of :func:`step_tables` raveled (index
    ``h * d + pos``: 1-d indexing is about 20% faster here). Written as arithmetic on the 0/1
    decision rather than branches, so that the compiled loop does not mispredict on a random
    decision (about 25% faster than the branching form).
    """
    i = h * d + pos
    go = int(u < p_flat[i])
    turn = 1 - go
    new_pos = pos + go * (straight_flat[i] - pos) + turn * (turn_flat[i] - pos)
    new_h = h + turn * (1 - 2 * h)
    new_c = turn * max(tau - 1, 0)
    return new_pos, new_h, new_c


@njit(cache=True)
def _detection(rng: np.uint64, visits: int, certain: bool, detect: FloatArray
               ) -> tuple[np.uint64, bool]:
    """Whether an intruder whose segment the robot visited ``visits`` times is detected.

    ``certain`` (p_d = 1): iff it was visited, drawing nothing; else one uniform against
    ``detect[visits]`` (:func:`_detect_table`). Returns the new generator state too.
    """
    if certain:
        return rng, visits > 0
    rng, u = next_uniform(rng)
    return rng, u < detect[visits]


@njit(cache=True)
def _replay_kernel(p_flat: FloatArray, straight_flat: IntArray, turn_flat: IntArray, d: int,
                   tau: int, pos: int,
                   h: int,
                   c: int, uniforms: FloatArray, steps: int) -> tuple[IntArray, int]:
    """States at times 0..steps driven by a given uniform sequence; also uniforms consumed."""
    out = np.empty((steps + 1, 3), dtype=np.int64)
    out[0, 0], out[0, 1], out[0, 2] = pos, h, c
    used = 0
    for r in range(1, steps + 1):
        if c > 0:
            c -= 1
        else:
            pos, h, c = _free_step(pos, h, uniforms[used], p_flat, straight_flat, turn_flat, d, tau)
            used += 1
        out[r, 0], out[r, 1], out[r, 2] = pos, h, c
    return out, used


@njit(cache=True)
def _patrol_kernel(p_flat: FloatArray, straight_flat: IntArray, turn_flat: IntArray, d: int,
                   t: int, tau: int,
                   detect: FloatArray, certain: bool, pos0: int, h0: int, c0: int, n: int,
                   rng: np.uint64, only_segment: int) -> tuple[IntArray, int, np.uint64]:
    """Simulate ``n`` patrols of ``t`` time steps from one start state.

    Returns
    -------
    detected : int64 (d,)
        Patrols in which an intruder in segment j (steps 0..t-1) is detected; only entry
        ``only_segment`` is filled when it is >= 0.
    weak_detected : int
        Patrols in which a random intruder (uniform over the unoccupied segments j != pos0) is
        detected; counted only when ``only_segment < 0`` and d > 1.
    rng : the generator state afterwards.
    """
    detected = np.zeros(d, dtype=np.int64)
    visits = np.zeros(d, dtype=np.int64)
    weak_detected = 0
    seen = np.zeros(d, dtype=np.bool_)
    for _ in range(n):
        visits[:] = 0
        pos, h, c = pos0, h0, c0
        visits[pos] += 1
        for _r in range(1, t):
            if c > 0:
                c -= 1
            else:
                rng, u = next_uniform(rng)
                pos, h, c = _free_step(pos, h, u, p_flat, straight_flat, turn_flat, d, tau)
            visits[pos] += 1
        if only_segment >= 0:
            rng, hit = _detection(rng, visits[only_segment], certain, detect)
            if hit:
                detected[only_segment] += 1
            continue
        for j in range(d):
            rng, hit = _detection(rng, visits[j], certain, detect)
            seen[j] = hit
            detected[j] += np.int64(hit)
        if d > 1:
            rng, u = next_uniform(rng)
            target = int(u * (d - 1))
            if target >= pos0:
                target += 1
            if seen[target]:
                weak_detected += 1
    return detected, weak_detected, rng


@njit(cache=True)
def _long_run_kernel(p_flat: FloatArray, straight_flat: IntArray, turn_flat: IntArray, d: int,
                     t: int, tau: int, detect: FloatArray, certain: bool, pos0: int, h0: int,
                     c0: int, burn_in: int, steps: int, arrival_rate: float,
                     tie_targets: IntArray, tie_count: IntArray,
                     timed_states: NDArray[np.bool_], blind_targets: IntArray,
                     rng: np.uint64) -> IntArray:
    """One long patrol with intruders arriving at random moments after ``burn_in``.

    At each time ``r`` in ``[burn_in, burn_in + steps)`` intruders arrive with probability
    ``arrival_rate`` (every step when it is 1): one random (weak) intruder, uniform over the
    unoccupied segments; one full-knowledge intruder, uniform over ``tie_targets[s, :tie_count[s]]``
    (the argmin segments of the exact ppd in the current state s); and, when
    ``timed_states[s]``, one timed full-knowledge intruder choosing the same way; and one blind
    intruder, uniform over ``blind_targets`` (any segment, occupied or not). They do not
    interact with the robot. An intruder arriving at r is resolved after time r + t - 1 from the
    robot's visits to its segment in r..r+t-1, using running visit counts (O(1) per intruder).

    Returns
    -------
    int64 (8,): detected and arrived counts of the weak, full-knowledge, timed and blind
    intruders.
    """
    width = max(tau, 1)
    cum = np.zeros(d, dtype=np.int64)
    # ring buffers over arrival slots r % t, one row per intruder kind
    target = np.zeros((4, t), dtype=np.int64)
    snapshot = np.zeros((4, t), dtype=np.int64)
    active = np.zeros((4, t), dtype=np.bool_)
    totals = np.zeros(8, dtype=np.int64)
    pos, h, c = pos0, h0, c0
    end = burn_in + steps + t - 1
    for r in range(end):
        slot = r % t
        if burn_in <= r < burn_in + steps:
            arrive = True
            if arrival_rate < 1.0:
                rng, u = next_uniform(rng)
                arrive = u < arrival_rate
            if arrive:
                s = (pos * 2 + h) * width + c  # flat_state, inlined: numba
                rng, u = next_uniform(rng)
                j = int(u * (d - 1))
                if j >= pos:
                    j += 1
                target[0, slot] = j
                snapshot[0, slot] = cum[j]
                active[0, slot] = True
                rng, u = next_uniform(rng)
                j = tie_targets[s, int(u * tie_count[s])]
                target[1, slot] = j
                snapshot[1, slot] = cum[j]
                active[1, slot] = True
                if timed_states[s]:
                    rng, u = next_uniform(rng)
                    j = tie_targets[s, int(u * tie_count[s])]
                    target[2, slot] = j
                    snapshot[2, slot] = cum[j]
                    active[2, slot] = True
                rng, u = next_uniform(rng)
                j = blind_targets[int(u * blind_targets.size)]
                target[3, slot] = j
                snapshot[3, slot] = cum[j]
                active[3, slot] = True
        cum[pos] += 1
        # the intruders that arrived at r - t + 1 have now seen all their t steps
        done = (r + 1) % t
        for kind in range(4):
            if active[kind, done]:
                active[kind, done] = False
                v = cum[target[kind, done]] - snapshot[kind, done]
                rng, hit = _detection(rng, v, certain, detect)
                totals[2 * kind + 1] += 1
                if hit:
                    totals[2 * kind] += 1
        if c > 0:
            c -= 1
        else:
            rng, u = next_uniform(rng)
            pos, h, c = _free_step(pos, h, u, p_flat, straight_flat, turn_flat, d, tau)
    return totals


# ----------------------------------------------------------------------------- public API
def estimate_ppd(d: int, t: int, tau: int = 1, p_d: float = 1.0, straight: ArrayLike = 0.5,
                 start: tuple[int, int, int] = (0, 0, 0), n: int = 100_000, seed: int = 0,
                 topology: str = "line") -> FloatArray:
    """Monte Carlo ppd of every segment for a robot starting in ``start``.

    Parameters
    ----------
    d, t, tau : int
        Section length, penetration time (each >= 1), turn cost (>= 0; 0: free turns).
    p_d : float
        Per-step detection probability, in (0, 1].
    straight : float or array_like, shape (d, 2)
        Policy: straight-probability of each free state ``[pos, h]``.
    start : (pos, heading index, c)
        The robot's state at time 0.
    n : int
        Simulated patrols, >= 1 (each gives one intruder per segment).
    seed : int
        Seed, >= 0; equal seeds give equal results.
    topology : {"line", "ring"}

    Returns
    -------
    ndarray float64, shape (d,)
        Detected fraction of the n intruders at each segment j; an unbiased estimate of
        ``ppd_table(...)[start][j]`` with standard error ``sqrt(ppd (1 - ppd) / n)``.
    """
    d, t, tau, p_d, topology = _check_common(d, t, tau, p_d, topology)
    pos, h, c = check_state("start", start, d, tau)
    n = check_int("n", n)
    seed = _check_seed(seed)
    counts = _counts_for_state(d, t, tau, p_d, straight, topology, (pos, h, c), n, seed, False)
    return counts[0].astype(np.float64) / n


def _counts_for_state(d: int, t: int, tau: int, p_d: float, straight: ArrayLike,
                      topology: str, state: tuple[int, int, int], n: int, seed: int,
                      independent_cells: bool) -> tuple[IntArray, int]:
    """Detection counts (d,) and weak count for one validated start state."""
    p_flat, straight_flat, turn_flat = _flat_tables(d, straight, topology, tau)
    detect = _detect_table(t, p_d)
    certain = p_d == 1.0
    pos, h, c = state
    flat = flat_state(pos, h, c, tau)
    # The compiled kernel does not see Ctrl-C: run it in chunks of about 2e7 steps (tens of
    # ms), continuing the same random stream, so the counts are those of one call.
    chunk = max(1, _KERNEL_CHUNK_STEPS // (t + d))

    def patrols(rng: np.uint64, only_segment: int) -> tuple[IntArray, int]:
        total = np.zeros(d, dtype=np.int64)
        weak_total = 0
        for first in range(0, n, chunk):
            part, weak_part, state = _patrol_kernel(p_flat, straight_flat, turn_flat, d, t, tau,
                                                    detect, certain, pos, h, c,
                                                    min(chunk, n - first), rng, only_segment)
            # numba hands the uint64 state back as a Python int; passed on as one it would be
            # typed int64 (an OverflowError from 2**63, and int64 + uint64 arithmetic in the
            # generator below it), so it goes back in as the uint64 it is.
            rng = _as_state(state)
            total += part
            weak_total += int(weak_part)
        return total, weak_total

    if not independent_cells:
        counts, weak = patrols(stream_seeds(seed, _FAMILY_CELLS, [flat])[0], -1)
        return counts, int(weak)
    rngs = stream_seeds(seed, _FAMILY_SEGMENT, [[flat, j] for j in range(d)])
    counts = np.zeros(d, dtype=np.int64)
    for j in range(d):
        counts[j] = patrols(rngs[j], j)[0][j]
    return counts, -1


#: robot-steps per call of the compiled patrol kernel (Python sees Ctrl-C between calls)
_KERNEL_CHUNK_STEPS = 20_000_000


def _as_state(state: object) -> np.uint64:
    """A generator state returned by a kernel, as the ``np.uint64`` the kernels are typed for.

    Raises
    ------
    TypeError
        If ``state`` is not an integer in ``[0, 2**64)`` (a kernel returned something else).
    """
    if isinstance(state, np.uint64):
        return state
    if isinstance(state, bool) or not isinstance(state, Integral | np.integer) \
            or not 0 <= int(state) < 2**64:
        raise TypeError(f"a generator state must be an integer in [0, 2**64), got {state!r}")
    return np.uint64(int(state))


def detection_counts(d: int, t: int, tau: int = 1, p_d: float = 1.0,
                     straight: ArrayLike = 0.5, n: int = 100_000, seed: int = 0,
                     topology: str = "line", independent_cells: bool = False,
                     progress: bool = False, states: Sequence[tuple[int, int, int]] | None = None
                     ) -> tuple[IntArray, IntArray]:
    """Detection counts for every start state and segment, ``n`` patrols per start state.

    Parameters
    ----------
    d, t, tau, p_d, straight, n, seed, topology
        As in :func:`estimate_ppd`.
    independent_cells : bool
        False (default): the n patrols of a start state give one intruder per segment each, so
        cells of one start state are correlated (each is still Binomial(n, ppd)). True: every
        (start state, segment) cell gets its own n patrols, so all cells are independent (what a
        chi-square over cells needs), at d times the cost.
    progress : bool
        Show a tqdm progress bar over start states.
    states : sequence of (pos, h, c), optional
        Simulate only these start states (a shard); the others keep counts 0 and weak counts
        -1. Each start state has its own random stream, so shards of one seed add up to the
        full result exactly.

    Returns
    -------
    counts : ndarray int64, shape (d, 2, max(tau, 1), d)
        ``[pos, h, c, j]``: detected intruders among n; ``counts / n`` estimates ``ppd_table``,
        and with the same seed ``counts[start] / n == estimate_ppd(..., start=start)``.
    weak_counts : ndarray int64, shape (d, 2, max(tau, 1))
        Random intruders (one per patrol, uniform over j != pos) detected among n; estimates the
        weak value at each state. -1 everywhere when ``independent_cells`` or d == 1.
    """
    d, t, tau, p_d, topology = _check_common(d, t, tau, p_d, topology)
    n = check_int("n", n)
    seed = _check_seed(seed)
    as_policy(straight, d)
    width = turn_axis(tau)
    counts = np.zeros((d, 2, width, d), dtype=np.int64)
    weak = np.full((d, 2, width), -1, dtype=np.int64)
    if states is None:
        states = [(pos, h, c) for pos in range(d) for h in range(2) for c in range(width)]
    else:
        states = [check_state("states", state, d, tau) for state in states]
    iterator: object = states
    if progress:
        from tqdm import tqdm
        iterator = tqdm(states, desc="ppd cells", unit="state")
    for pos, h, c in iterator:  # type: ignore[attr-defined]
        cell_counts, weak_count = _counts_for_state(d, t, tau, p_d, straight, topology,
                                                    (pos, h, c), n, seed, independent_cells)
        counts[pos, h, c] = cell_counts
        if d > 1 and not independent_cells:
            weak[pos, h, c] = weak_count
    return counts, weak


@dataclass(frozen=True)
class LongRunCounts:
    """Detected / arrived intruders of one long-run simulation, per chain.

    Attributes
    ----------
    detected, arrived : ndarray int64, shape (4, chains)
        Rows: ``weak`` (random intruder), ``strong_avg`` (full knowledge, random moment),
        ``strong`` (full knowledge, only in the patrol's weakest states), ``blind`` (knows the
        policy, not the state; any segment of least long-run average ppd).
    """

    detected: IntArray
    arrived: IntArray

    KINDS: ClassVar[tuple[str, ...]] = ("weak", "strong_avg", "strong", "blind")

    def share(self, kind: str) -> tuple[float, float]:
        """Detected share of one intruder kind and its standard error.

        The standard error is the ratio estimator's, from the spread between independent
        chains (intruders within a chain are correlated through the shared trajectory).
        """
        row = self.KINDS.index(kind)
        det = self.detected[row].astype(np.float64)
        arr = self.arrived[row].astype(np.float64)
        total = arr.sum()
        if total == 0:
            return float("nan"), float("nan")
        share = det.sum() / total
        chains = det.size
        if chains < 2:
            return float(share), float("nan")
        resid = det - share * arr
        se = np.sqrt((resid**2).sum() / (chains * (chains - 1))) / arr.mean()
        return float(share), float(se)


def _argmin_targets(exact: FloatArray, rel_tol: float = TIE_TOLERANCE
                    ) -> tuple[IntArray, IntArray, FloatArray]:
    """Unoccupied argmin segments of the exact ppd of every state.

    Returns tie_targets (S, d) (the first tie_count[s] entries used), tie_count (S,), and the
    strong value of each state (S,).
    """
    d, _, width, _ = exact.shape
    flat = exact.reshape(-1, d).copy()
    pos = np.repeat(np.arange(d), 2 * width)
    flat[np.arange(flat.shape[0]), pos] = np.inf  # the occupied segment is not a choice
    strong = flat.min(axis=1)
    ties = flat <= strong[:, None] + rel_tol * np.maximum(1.0, np.abs(strong[:, None]))
    targets = np.zeros_like(flat, dtype=np.int64)
    count = ties.sum(axis=1).astype(np.int64)
    for s in range(flat.shape[0]):
        idx = np.flatnonzero(ties[s])
        targets[s, : idx.size] = idx
    return targets, count, strong


def long_run_counts(d: int, t: int, tau: int = 1, p_d: float = 1.0, straight: ArrayLike = 0.5,
                    exact_ppd: ArrayLike | None = None, strong_threshold: float | None = None,
                    start: tuple[int, int, int] = (0, 0, 0), chains: int = 100,
                    steps: int = 100_000, burn_in: int | None = None,
                    arrival_rate: float = 1.0, seed: int = 0, topology: str = "line",
                    progress: bool = False, first_chain: int = 0,
                    blind_values: ArrayLike | None = None) -> LongRunCounts:
    """Intruders arriving at random moments of long patrols: detected shares per intruder kind.

    Parameters
    ----------
    d, t, tau, p_d, straight, topology
        As in :func:`estimate_ppd`; d >= 2 (an intruder needs an unoccupied segment).
    exact_ppd : array_like, shape (d, 2, max(tau, 1), d), optional
        The exact ppd table the full-knowledge intruders choose from (they know the policy and
        see the state, docs/model.md "Intruders"); computed with :func:`analytic.ppd.ppd_table` when
        omitted.
    strong_threshold : float, optional
        The timed intruder strikes in states whose strong value is <= this plus
        :data:`~fence_env.intruder_base.TIMED_TOLERANCE` (docs/model.md
        ``strong``: the minimum over recurrent states). Default: the minimum over all states.
    start : (pos, heading index, c)
        Start state of every chain.
    chains : int
        Independent patrols, >= 2 for a standard error.
    steps : int
        Arrival moments per chain after the burn-in.
    burn_in : int, optional
        Steps simulated before the first arrival; default ``100 * d * max(tau, 1)``.
    arrival_rate : float
        Probability that intruders arrive at a given step, in (0, 1]; 1 uses every step.
    seed : int
    progress : bool
        Show a tqdm progress bar over chains.
    first_chain : int
        Index of this call's first chain (a shard): chain ``i`` of the call uses the random
        stream of chain ``first_chain + i``, so shards of one seed concatenated in order are
        the full result exactly.

    blind_values : array_like, shape (d,), optional
        Long-run average ppd of each segment the blind intruder minimises; computed from the
        long-run frequencies from ``start`` when omitted.

    Returns
    -------
    LongRunCounts
        Its ``share("weak")`` / ``share("strong_avg")`` / ``share("strong")`` /
        ``share("blind")`` estimate docs/model.md's long-run objectives of the same names.
    """
    d, t, tau, p_d, topology = _check_common(d, t, tau, p_d, topology)
    if d < 2:
        raise ValueError(f"d must be >= 2 for intruders (one segment is occupied), got {d}")
    pos, h, c = check_state("start", start, d, tau)
    chains = check_int("chains", chains)
    steps = check_int("steps", steps)
    width = turn_axis(tau)
    burn_in = 100 * d * width if burn_in is None else check_int("burn_in", burn_in, 0)
    arrival_rate = check_probability("arrival_rate", arrival_rate, allow_zero=False)
    seed = _check_seed(seed)
    policy = as_policy(straight, d)
    if exact_ppd is None:
        from analytic.ppd import ppd_table
        exact = ppd_table(d, t, tau, p_d, policy, topology)
    else:
        exact = np.asarray(exact_ppd, dtype=np.float64)
        if exact.shape != (d, 2, width, d):
            raise ValueError(f"exact_ppd must have shape {(d, 2, width, d)}, got {exact.shape}")
    targets, count, strong = _argmin_targets(exact)
    if blind_values is None:
        from analytic.objectives import average_ppd, long_run_frequencies
        blind = average_ppd(long_run_frequencies(d, tau, policy, topology, (pos, h, c)), exact)
    else:
        blind = np.asarray(blind_values, dtype=np.float64)
        if blind.shape != (d,):
            raise ValueError(f"blind_values must have shape ({d},), got {blind.shape}")
    lowest = float(blind.min())
    blind_targets = np.flatnonzero(
        blind <= lowest + TIE_TOLERANCE * max(1.0, abs(lowest))).astype(np.int64)
    threshold = float(strong.min()) if strong_threshold is None else float(strong_threshold)
    timed = strong <= threshold + TIMED_TOLERANCE
    p_flat, straight_flat, turn_flat = _flat_tables(d, policy, topology, tau)
    detect = _detect_table(t, p_d)
    first_chain = check_int("first_chain", first_chain, 0)
    rngs = stream_seeds(seed, _FAMILY_LONG_RUN, np.arange(first_chain, first_chain + chains))
    detected = np.zeros((4, chains), dtype=np.int64)
    arrived = np.zeros((4, chains), dtype=np.int64)
    iterator: object = range(chains)
    if progress:
        from tqdm import tqdm
        iterator = tqdm(range(chains), desc="long-run chains", unit="chain")
    for i in iterator:  # type: ignore[attr-defined]
        totals = _long_run_kernel(p_flat, straight_flat, turn_flat, d, t, tau, detect,
                                  p_d == 1.0, pos, h, c, burn_in, steps, arrival_rate, targets,
                                  count, timed, blind_targets, rngs[i])
        detected[:, i] = totals[0::2]
        arrived[:, i] = totals[1::2]
    return LongRunCounts(detected, arrived)


@njit(cache=True)
def _patient_kernel(p_flat: FloatArray, straight_flat: IntArray, turn_flat: IntArray, d: int,
                    t: int, tau: int, detect: FloatArray, certain: bool, pos0: int, h0: int,
                    c0: int, burn_in: int, steps: int, arrival_rate: float,
                    tie_targets: IntArray, tie_count: IntArray, strike: NDArray[np.bool_],
                    rng: np.uint64) -> IntArray:
    """One long patrol watched by patient intruders (optimal stopping within H steps).

    At each time ``a`` in ``[burn_in, burn_in + steps)`` an intruder arrives with probability
    ``arrival_rate`` and starts to watch. At time ``a + k`` (k = 0..H, H = strike.shape[0] - 1)
    it strikes if ``strike[H - k, s]`` (``strike[0]`` is all True: its patience is spent);
    then it picks an argmin segment of the current state like the full-knowledge intruder.
    Watchers striking at the same time share the segment drawn and the detection outcome
    (each counts as one intruder: the share is unbiased, its standard error comes from the
    spread between chains).

    Returns
    -------
    int64 (2,): detected and arrived intruders.
    """
    width = max(tau, 1)
    horizon = strike.shape[0] - 1
    waiting = np.zeros(horizon + 1, dtype=np.int64)  # watchers by arrival time % (H + 1)
    cum = np.zeros(d, dtype=np.int64)
    target = np.zeros(t, dtype=np.int64)
    snapshot = np.zeros(t, dtype=np.int64)
    weight = np.zeros(t, dtype=np.int64)
    totals = np.zeros(2, dtype=np.int64)
    pos, h, c = pos0, h0, c0
    last_arrival = burn_in + steps
    end = last_arrival + horizon + t - 1
    for r in range(end):
        slot = r % t
        weight[slot] = 0
        s = (pos * 2 + h) * width + c  # flat_state, inlined: numba
        if burn_in <= r < last_arrival:
            arrive = True
            if arrival_rate < 1.0:
                rng, u = next_uniform(rng)
                arrive = u < arrival_rate
            if arrive:
                waiting[r % (horizon + 1)] += 1
        strikers = 0
        for k in range(horizon + 1):
            a = r - k
            if a < burn_in or a >= last_arrival:
                continue
            w = a % (horizon + 1)
            if waiting[w] > 0 and strike[horizon - k, s]:
                strikers += waiting[w]
                waiting[w] = 0
        if strikers > 0:
            rng, u = next_uniform(rng)
            j = tie_targets[s, int(u * tie_count[s])]
            target[slot] = j
            snapshot[slot] = cum[j]
            weight[slot] = strikers
        cum[pos] += 1
        done = (r + 1) % t
        if weight[done] > 0:
            v = cum[target[done]] - snapshot[done]
            rng, hit = _detection(rng, v, certain, detect)
            totals[1] += weight[done]
            if hit:
                totals[0] += weight[done]
            weight[done] = 0
        if c > 0:
            c -= 1
        else:
            rng, u = next_uniform(rng)
            pos, h, c = _free_step(pos, h, u, p_flat, straight_flat, turn_flat, d, tau)
    return totals


@dataclass(frozen=True)
class PatientCounts:
    """Detected / arrived patient intruders of one long-run simulation, per chain.

    Attributes
    ----------
    patience : int
    detected, arrived : ndarray int64, shape (chains,)
    """

    patience: int
    detected: IntArray
    arrived: IntArray

    def share(self) -> tuple[float, float]:
        """Detected share and its standard error (ratio estimator over the chains)."""
        counts = LongRunCounts(self.detected[None, :], self.arrived[None, :])
        row = LongRunCounts.KINDS[0]
        return counts.share(row)


def patient_counts(d: int, t: int, tau: int = 1, p_d: float = 1.0, straight: ArrayLike = 0.5,
                   patience: int = 0, exact_ppd: ArrayLike | None = None,
                   start: tuple[int, int, int] = (0, 0, 0), chains: int = 100,
                   steps: int = 100_000, burn_in: int | None = None,
                   arrival_rate: float = 1.0, seed: int = 0, topology: str = "line",
                   first_chain: int = 0) -> PatientCounts:
    """Patient intruders (the objective ``"patient"``) arriving at random moments of long patrols.

    Each intruder arrives at a random moment after the burn-in, watches the robot and strikes at
    the optimal stopping time within ``patience`` steps: with h steps of patience left in state
    s it strikes when the strong value m(s) is at most the expected ``W_{h-1}`` of the next
    state (:func:`analytic.objectives.stopping_values`, which the intruder knows, as the
    full-knowledge intruder knows the exact ppd), and always when h = 0. Its detected share
    estimates ``policy_value(..., "patient", patience=patience)``.

    Parameters
    ----------
    d, t, tau, p_d, straight, topology, exact_ppd, start, chains, steps, burn_in,
    arrival_rate, seed, first_chain
        As in :func:`long_run_counts` (its own random streams: another family of seeds).
    patience : int
        H >= 0.

    Returns
    -------
    PatientCounts
    """
    from analytic.model import state_straight_probabilities, successor_indices
    from analytic.objectives import state_values, stopping_values

    d, t, tau, p_d, topology = _check_common(d, t, tau, p_d, topology)
    if d < 2:
        raise ValueError(f"d must be >= 2 for intruders (one segment is occupied), got {d}")
    pos, h, c = check_state("start", start, d, tau)
    patience = check_int("patience", patience, 0)
    chains = check_int("chains", chains)
    steps = check_int("steps", steps)
    width = turn_axis(tau)
    burn_in = 100 * d * width if burn_in is None else check_int("burn_in", burn_in, 0)
    arrival_rate = check_probability("arrival_rate", arrival_rate, allow_zero=False)
    seed = _check_seed(seed)
    policy = as_policy(straight, d)
    if exact_ppd is None:
        from analytic.ppd import ppd_table
        exact = ppd_table(d, t, tau, p_d, policy, topology)
    else:
        exact = np.asarray(exact_ppd, dtype=np.float64)
        if exact.shape != (d, 2, width, d):
            raise ValueError(f"exact_ppd must have shape {(d, 2, width, d)}, got {exact.shape}")
    targets, count, _ = _argmin_targets(exact)
    strong = state_values(exact)[0].ravel()
    straight_next, turn_next = successor_indices(d, tau, topology)
    stops = stopping_values(strong, straight_next, turn_next,
                            state_straight_probabilities(d, tau, policy), patience,
                            history=True)
    strike = np.ascontiguousarray(stops >= strong[None, :])  # W_h = m: striking now is best
    p_flat, straight_flat, turn_flat = _flat_tables(d, policy, topology, tau)
    detect = _detect_table(t, p_d)
    first_chain = check_int("first_chain", first_chain, 0)
    rngs = stream_seeds(seed, _FAMILY_PATIENT, np.arange(first_chain, first_chain + chains))
    detected = np.zeros(chains, dtype=np.int64)
    arrived = np.zeros(chains, dtype=np.int64)
    for i in range(chains):
        totals = _patient_kernel(p_flat, straight_flat, turn_flat, d, t, tau, detect,
                                 p_d == 1.0, pos, h, c, burn_in, steps, arrival_rate, targets,
                                 count, strike, rngs[i])
        detected[i], arrived[i] = totals[0], totals[1]
    return PatientCounts(patience, detected, arrived)


def replay_trajectory(d: int, tau: int, straight: ArrayLike, start: tuple[int, int, int],
                      uniforms: ArrayLike, steps: int, topology: str = "line"
                      ) -> tuple[IntArray, int]:
    """States of the kernel's stepping driven by given uniforms (for testing the kernel).

    Parameters
    ----------
    uniforms : array_like of float, shape (m,)
        Consumed one per free step, in order; must be at least as long as the free steps.
    steps : int
        Time steps to advance.

    Returns
    -------
    states : ndarray int64, shape (steps + 1, 3)
        ``(pos, h, c)`` at times 0..steps.
    used : int
        Uniforms consumed.
    """
    d = check_int("d", d)
    tau = check_tau(tau, d)
    steps = check_int("steps", steps, 0)
    pos, h, c = check_state("start", start, d, tau)
    u = np.asarray(uniforms, dtype=np.float64)
    if u.ndim != 1 or u.size < steps:
        raise ValueError(f"uniforms must be a 1-d array of at least steps={steps} values, "
                         f"got shape {u.shape}")
    p_flat, straight_flat, turn_flat = _flat_tables(d, straight, topology, tau)
    states, used = _replay_kernel(p_flat, straight_flat, turn_flat, d, tau, pos, h, c, u,
                                  steps)
    return states, int(used)
