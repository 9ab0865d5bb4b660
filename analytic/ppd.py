"""Exact probability of penetration detection (ppd) for every start state and segment.

The quantity (docs/model.md): an intruder in segment ``j`` during steps ``0..t-1``; ``V_j`` the
number of those steps the robot spends in ``j``; ``ppd_j(s) = 1 - E_s[(1 - p_d) ** V_j]``.

Method: a backward recursion over time on ``G_r[s, j] = E[(1 - p_d) ** (visits to j in r..t-1)
| state s at time r]``, with ``G_r = 1`` for ``r >= t``. Only free states need to be carried:
a turn decided at time ``r`` keeps the robot in place for ``tau`` steps (``tau`` visits of its
own segment) and lands it free at ``r + tau``, so

    G_r[h, pos] = A_pos ( p G_{r+1}[h, pos + dir(h)] ) + A_pos^e ( q G_{r+tau}[1-h, pos] )

where ``A_pos`` multiplies the ``j = pos`` entry by ``1 - p_d`` and ``e = min(tau, t - r)``
(an outward end of a line has ``p = 0``: its forced turn is the same formula). With free turns
(``tau = 0``) a turn lands the robot free one segment the other way one step later: the same
formula with ``tau`` read as 1 and the turn's target ``G_{r+1}[1-h, pos - dir(h)]``.
Each ``G_r`` is an array ``(2, d, d)`` (heading, position, target). Entry ``j`` of ``G_r`` depends
only on entry ``j`` of ``G_{r+1}`` and ``G_{r+tau}``, so the targets are split into blocks of a
few dozen columns and each block runs all ``t`` steps in a ring buffer of ``tau + 1`` arrays that
stays in cache. The hot loop is a compiled (numba) kernel: each row ``G_r[h, pos, block]`` is one
fused pass over two contiguous rows of earlier steps, then its one own-segment entry is fixed.
O(t * 2d * d) work, no temporaries, no gathers, the same floating-point operations as the
formula (no fast-math). Mid-turn states at time 0 follow from ``G_c`` of the free states: a robot
in ``(pos, h, c)`` stays in ``pos`` for ``c`` steps and is free in ``(pos, h, 0)`` at time ``c``.
The kernel is compiled on first use and cached on disk by numba (``cache=True``). It runs in
chunks of about 20 ms of work, so that Ctrl-C (which a compiled loop does not see) stops a long
computation between chunks; tables over :data:`TABLE_BYTES_LIMIT` and work over
:data:`WORK_LIMIT` are refused up front with the estimate.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike

from analytic.errors import ParameterError
from analytic.model import (
    FenceModel,
    FloatArray,
    IntArray,
    SectionModel,
    as_policy,
    check_state,
    check_topology,
    forced_turns,
    inward_ends,
)

#: largest ppd table :func:`ppd_table` builds, in bytes (2 GiB); bigger ones are refused up front
TABLE_BYTES_LIMIT = 2 << 30
#: most state-target updates one call may do (about 10 minutes at the measured speed of about
#: 1e9 per second on one core); longer calls are refused up front with the estimate
WORK_LIMIT = 6 * 10**11
#: state-target updates per compiled call, so that Ctrl-C is honoured between calls (about
#: 20 ms of work: numba kernels do not see KeyboardInterrupt)
_CHUNK_WORK = 1 << 24
#: most time steps per compiled call (about 10 ms for d = 8 on the development machine)
_CHUNK_STEPS = 2048


def ppd_table(d: int, t: int, tau: int = 1, p_d: float = 1.0, straight: ArrayLike = 0.5,
              topology: str = "line") -> FloatArray:
    """ppd of every segment for every start state of one robot in its section.

    Parameters
    ----------
    d : int
        Segments per section, >= 1 (>= 2 when ``tau = 0``).
    t : int
        Penetration time, >= 1.
    tau : int
        Turn cost in steps, >= 0 (0: free turns).
    p_d : float
        Detection probability per step, in (0, 1].
    straight : float or array_like, shape (d, 2)
        Straight-probability p(pos, h) of each free state (a scalar: the constant policy).
    topology : {"line", "ring"}

    Returns
    -------
    ndarray, float64, shape (d, 2, max(tau, 1), d)
        ``[pos, h, c, j]`` is ppd_j for the start state ``(pos, h, c)``.

    Raises
    ------
    ParameterError
        For bad input, for a table over :data:`TABLE_BYTES_LIMIT` (parameter ``d``) and for work
        over :data:`WORK_LIMIT` (parameter ``t``); the message gives the estimate.
    """
    model = SectionModel(d, t, tau, p_d, check_topology(topology))  # validates
    return model_table(model, straight)


def model_table(model: SectionModel, straight: ArrayLike) -> FloatArray:
    """:func:`ppd_table` for a model object (the internal entry point: no rebuilt model).

    Checks the table's size and the policy; shape (d, 2, max(tau, 1), d).
    """
    check_table_size(model)
    return ppd_of_model(model, as_policy(straight, model.d))


def ppd_row(d: int, t: int, tau: int = 1, p_d: float = 1.0, straight: ArrayLike = 0.5,
            start: tuple[int, int, int] = (0, 0, 0), topology: str = "line") -> FloatArray:
    """ppd of every segment for one start state, without building the whole table.

    Same parameters as :func:`ppd_table` plus ``start = (pos, h, c)``. The work is that of the
    whole table (the recursion runs over every state), the memory only ``O(d * max(tau, 1) *
    64)`` floats beyond the result.

    Returns
    -------
    ndarray, float64, shape (d,)
        ``ppd_table(...)[pos, h, c]``, bit for bit.
    """
    model = SectionModel(d, t, tau, p_d, check_topology(topology))
    state = check_state("start", start, model.d, model.tau)
    policy = as_policy(straight, model.d)
    return ppd_of_model(model, policy, state)


def table_bytes(model: SectionModel) -> int:
    """Bytes of the ppd table of ``model``: ``8 * d * 2 * max(tau, 1) * d``."""
    return 8 * model.d * 2 * model.turn_axis * model.d


def table_work(model: SectionModel) -> int:
    """State-target updates of one ppd computation: ``t * 2 * d * d`` (the row as the table)."""
    return model.t * 2 * model.d * model.d


def _format_bytes(count: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if count < 1024 or unit == "PiB":
            return f"{count:.1f} {unit}"
        count /= 1024
    raise AssertionError("unreachable")  # pragma: no cover


def check_table_size(model: SectionModel) -> None:
    """Refuse a ppd table over :data:`TABLE_BYTES_LIMIT` bytes (ParameterError on ``d``)."""
    size = table_bytes(model)
    if size > TABLE_BYTES_LIMIT:
        raise ParameterError(
            "d", f"d={model.d}: the ppd table (d, 2, {model.turn_axis}, d) would take "
                 f"{_format_bytes(size)}, over the limit of {_format_bytes(TABLE_BYTES_LIMIT)}; "
                 f"ask for one start state's row instead (ppd_row)")


def check_work(model: SectionModel) -> None:
    """Refuse a ppd computation over :data:`WORK_LIMIT` updates (ParameterError on ``t``)."""
    work = table_work(model)
    if work > WORK_LIMIT:
        raise ParameterError(
            "t", f"t={model.t}, d={model.d}: the ppd recursion would take about "
                 f"{work:.2e} state-target updates (t * 2 * d * d), over the limit of "
                 f"{WORK_LIMIT:.0e} (about {work / 1e9 / 60:.0f} minutes at 1e9 per second)")


#: bytes of the ring buffer for one block of targets: about half of a core's L2 cache, so that
#: all t steps of a block run from cache (measured best on the development machine)
_BLOCK_BYTES = 1 << 20


def _target_block(d: int, slots: int) -> int:
    """Targets per block: a power of two in 8..64 (whole SIMD rows) whose buffer fits."""
    fits = _BLOCK_BYTES // ((slots + 1) * 2 * d * 8)
    block = 8
    while block * 2 <= min(fits, 64):
        block *= 2
    return min(block, d)


@numba.njit(cache=True, nogil=True)
def _ppd_steps(p: FloatArray, ahead: IntArray, behind: IntArray, miss: float, t: int,
               slots: int, first: int, width: int, r_high: int, r_low: int,
               history: FloatArray) -> None:  # pragma: no cover - compiled
    """Run the recursion of one block of targets from ``G_{r_high}`` down to ``G_{r_low}``.

    ``G_r`` lives in ``history[r % (slots + 1)]`` as ``(h, pos, target in block)``; the caller
    sets ``history`` to 1 before the first call of a block and calls again with the next lower
    range of steps (so that Python can take a KeyboardInterrupt between calls).

    Parameters
    ----------
    p : float64 (2, d)
        Straight-probability of free state ``(h, pos)``; 0 at the outward ends of a line, 1
        at its inward ends with free turns.
    ahead : int64 (2, d)
        Position after going straight from ``(h, pos)``; -1 where there is none.
    behind : int64 (2, d)
        Position of the free state a turn leads to (heading ``1 - h``): ``pos`` when a turn
        takes ``slots = tau`` steps in place, the neighbour the other way with free turns.
    slots : int
        ``max(tau, 1)``: the step ``r + slots`` at which a turn decided at ``r`` is free again.
    """
    d = p.shape[1]
    ring = slots + 1
    for r in range(r_high - 1, r_low - 1, -1):
        now = r % ring
        nxt = (r + 1) % ring
        back = (r + slots) % ring
        turn_miss = miss ** min(slots, t - r)
        for h in range(2):
            for pos in range(d):
                ps = p[h, pos]
                qs = 1.0 - ps
                k = pos - first  # the own-segment column, if it is in this block
                npos = ahead[h, pos]
                bpos = behind[h, pos]
                if npos >= 0 and ps != 0.0:
                    for jj in range(width):
                        history[now, h, pos, jj] = (ps * history[nxt, h, npos, jj]
                                                    + qs * history[back, 1 - h, bpos, jj])
                    if 0 <= k < width:
                        history[now, h, pos, k] = (
                            miss * ps * history[nxt, h, npos, k]
                            + turn_miss * qs * history[back, 1 - h, bpos, k])
                else:  # no straight move: p = 0, or a forced turn at an outward end
                    for jj in range(width):
                        history[now, h, pos, jj] = qs * history[back, 1 - h, bpos, jj]
                    if 0 <= k < width:
                        history[now, h, pos, k] = turn_miss * qs * history[back, 1 - h, bpos, k]


def _kernel_inputs(model: SectionModel, policy: FloatArray
                   ) -> tuple[FloatArray, IntArray, IntArray]:
    """``p``, ``ahead`` and ``behind`` of :func:`_ppd_steps` for a validated policy."""
    d = model.d
    p = np.ascontiguousarray(policy.T)  # (2, d): p[h, pos]
    positions = np.arange(d)
    ahead = np.stack([positions + 1, positions - 1])
    if model.tau == 0:  # free turns: a turn moves one segment the other way
        behind = np.stack([positions - 1, positions + 1])
    else:
        behind = np.stack([positions, positions])
    if model.topology == "ring":
        ahead %= d
        behind %= d
    else:
        # Outward ends of a line always turn: p = 0 there lets one formula serve every state;
        # with free turns the inward ends cannot turn (p = 1, and any valid turn target).
        forced = forced_turns(d, model.topology).T  # (2, d)
        inward = inward_ends(d, model.tau, model.topology).T
        ahead[forced] = -1
        p[forced] = 0.0
        p[inward] = 1.0
        behind = np.clip(behind, 0, d - 1)
    return p, ahead, behind


def ppd_of_model(model: SectionModel, policy: FloatArray,
                 start: tuple[int, int, int] | None = None) -> FloatArray:
    """ppd for every start state and target, shape (d, 2, max(tau, 1), d); inputs validated.

    With ``start`` only that state's row, shape (d,). Refuses work over :data:`WORK_LIMIT`;
    interruptible by Ctrl-C between compiled chunks of about 20 ms.
    """
    check_work(model)
    d, t, slots = model.d, model.t, model.turn_axis
    block = _target_block(d, slots)
    buffer = 8 * (slots + 1) * 2 * d * block  # the recursion's ring of max(tau, 1) + 1 steps
    if buffer > TABLE_BYTES_LIMIT:
        raise ParameterError(
            "tau", f"tau={model.tau}, d={d}: the ppd recursion keeps {slots + 1} steps of "
                   f"(2, d, {block}) floats, {_format_bytes(buffer)}, over the limit of "
                   f"{_format_bytes(TABLE_BYTES_LIMIT)}")
    p, ahead, behind = _kernel_inputs(model, policy)
    history = np.empty((slots + 1, 2, d, block))
    miss = 1.0 - model.p_d
    # small sections cost more per update (short rows): cap the steps per call as well
    steps_per_call = max(1, min(_CHUNK_STEPS, _CHUNK_WORK // (2 * d * block)))
    out = np.empty((d, 2, slots, d)) if start is None else np.empty(d)
    for first in range(0, d, block):
        width = min(block, d - first)
        history[:] = 1.0
        r = t
        while r > 0:
            low = max(0, r - steps_per_call)
            _ppd_steps(p, ahead, behind, miss, t, slots, first, width, r, low, history)
            r = low
        _write_start_states(model, history, first, width, out, start)
    return out


def _write_start_states(model: SectionModel, history: FloatArray, first: int, width: int,
                        out: FloatArray, start: tuple[int, int, int] | None) -> None:
    """Start states from ``G_c`` of the free states: ``(pos, h, c)`` stays ``c`` steps in
    ``pos`` (``c`` visits of its own segment), then is free in ``(pos, h, 0)`` at time ``c``."""
    d, t, slots = model.d, model.t, model.turn_axis
    ring = slots + 1
    miss = 1.0 - model.p_d
    columns = slice(first, first + width)
    own = np.arange(first, first + width)
    states = [start] if start is not None else [(pos, h, c) for c in range(slots)
                                                for pos in range(d) for h in range(2)]
    if start is None:
        for c in range(slots):
            g = history[c % ring]  # G_c: still all ones when c >= t
            out[:, :, c, columns] = 1.0 - g.transpose(1, 0, 2)[:, :, :width]
            if c > 0:
                factor = miss ** min(c, t)
                out[own, :, c, own] = 1.0 - history[c % ring][:, own, own - first].T * factor
        return
    pos, h, c = states[0]
    g = history[c % ring]
    out[columns] = 1.0 - g[h, pos, :width]
    if c > 0 and first <= pos < first + width:
        out[pos] = 1.0 - g[h, pos, pos - first] * miss ** min(c, t)


def first_arrival_table(d: int, t: int, tau: int = 1, straight: ArrayLike = 0.5,
                        topology: str = "line") -> FloatArray:
    """Probability that the robot is in segment j at some time 0..t-1 (ppd with p_d = 1).

    Returns
    -------
    ndarray, float64, shape (d, 2, tau, d), indexed like :func:`ppd_table`.
    """
    return ppd_table(d, t, tau, 1.0, straight, topology)


def fence_ppd(model: FenceModel, straight: ArrayLike,
              states: ArrayLike) -> FloatArray:
    """ppd of every segment along the whole fence, for robots in given states.

    Sections are disjoint, so segment ``j`` of section ``r`` is watched by robot ``r`` alone.

    Parameters
    ----------
    model : FenceModel
    straight : float or array_like, shape (d, 2)
        The policy every robot follows.
    states : array_like of int, shape (k, 3)
        Each robot's state ``(pos, h, c)``.

    Returns
    -------
    ndarray, float64, shape (N,)
    """
    if not isinstance(model, FenceModel):
        raise ValueError(f"model must be a FenceModel, got {model!r}")
    sec = model.section
    arr = np.asarray(states, dtype=object)
    if arr.shape != (model.num_robots, 3):
        raise ValueError(f"states must have shape ({model.num_robots}, 3), got {arr.shape}")
    rows = [tuple(row) for row in arr.tolist()]
    for r, row in enumerate(rows):
        check_state(f"states[{r}]", row, sec.d, sec.tau)
    table = model_table(sec, straight)
    return np.concatenate([table[int(p), int(h), int(c)] for p, h, c in rows])
