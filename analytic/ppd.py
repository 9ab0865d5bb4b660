"""Exact probability of penetration detection (ppd) for every start state and segment.

The quantity (MODEL.md): an intruder in segment ``j`` during steps ``0..t-1``; ``V_j`` the number
of those steps the robot spends in ``j``; ``ppd_j(s) = 1 - E_s[(1 - p_d) ** V_j]``.

Method: a backward recursion over time on ``G_r[s, j] = E[(1 - p_d) ** (visits to j in r..t-1)
| state s at time r]``, with ``G_r = 1`` for ``r >= t``. Only free states need to be carried:
a turn decided at time ``r`` keeps the robot in place for ``tau`` steps (``tau`` visits of its
own segment) and lands it free at ``r + tau``, so

    G_r[h, pos] = A_pos ( p G_{r+1}[h, pos + dir(h)] ) + A_pos^e ( q G_{r+tau}[1-h, pos] )

where ``A_pos`` multiplies the ``j = pos`` entry by ``1 - p_d`` and ``e = min(tau, t - r)``
(an outward end of a line has ``p = 0``: its forced turn is the same formula).
Each ``G_r`` is an array ``(2, d, d)`` (heading, position, target). Entry ``j`` of ``G_r`` depends
only on entry ``j`` of ``G_{r+1}`` and ``G_{r+tau}``, so the targets are split into blocks of a
few dozen columns and each block runs all ``t`` steps in a ring buffer of ``tau + 1`` arrays that
stays in cache. The hot loop is a compiled (numba) kernel: each row ``G_r[h, pos, block]`` is one
fused pass over two contiguous rows of earlier steps, then its one own-segment entry is fixed.
O(t * 2d * d) work, no temporaries, no gathers, the same floating-point operations as the
formula (no fast-math). Mid-turn states at time 0 follow from ``G_c`` of the free states: a robot
in ``(pos, h, c)`` stays in ``pos`` for ``c`` steps and is free in ``(pos, h, 0)`` at time ``c``.
The kernel is compiled on first use and cached on disk by numba (``cache=True``).
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike

from analytic.model import (
    FenceModel,
    FloatArray,
    IntArray,
    SectionModel,
    as_policy,
    check_state,
    check_topology,
    forced_turns,
)


def ppd_table(d: int, t: int, tau: int = 1, p_d: float = 1.0, straight: ArrayLike = 0.5,
              topology: str = "line") -> FloatArray:
    """ppd of every segment for every start state of one robot in its section.

    Parameters
    ----------
    d : int
        Segments per section, >= 1.
    t : int
        Penetration time, >= 1.
    tau : int
        Turn cost in steps, >= 1.
    p_d : float
        Detection probability per step, in (0, 1].
    straight : float or array_like, shape (d, 2)
        Straight-probability p(pos, h) of each free state (a scalar: the constant policy).
    topology : {"line", "ring"}

    Returns
    -------
    ndarray, float64, shape (d, 2, tau, d)
        ``[pos, h, c, j]`` is ppd_j for the start state ``(pos, h, c)``.
    """
    model = SectionModel(d, t, tau, p_d, check_topology(topology))  # validates
    policy = as_policy(straight, model.d)
    return _ppd(model, policy)


#: bytes of the ring buffer for one block of targets: about half of a core's L2 cache, so that
#: all t steps of a block run from cache (measured best on the development machine)
_BLOCK_BYTES = 1 << 20


def _target_block(d: int, tau: int) -> int:
    """Targets per block: a power of two in 8..64 (whole SIMD rows) whose buffer fits."""
    fits = _BLOCK_BYTES // ((tau + 1) * 2 * d * 8)
    block = 8
    while block * 2 <= min(fits, 64):
        block *= 2
    return min(block, d)


@numba.njit(cache=True, nogil=True)
def _ppd_kernel(p: FloatArray, ahead: IntArray, miss: float, t: int, tau: int, block: int,
                out: FloatArray) -> None:  # pragma: no cover - compiled
    """Run the recursion from ``G_t = 1`` down to ``G_0`` and write ``1 - G`` into ``out``.

    Targets evolve independently (entry ``j`` of ``G_r`` depends only on entry ``j`` of later
    steps), so the targets are done in blocks of ``block`` columns: the ``tau + 1`` arrays a
    block needs stay in cache for all ``t`` steps.

    Parameters
    ----------
    p : float64 (2, d)
        Straight-probability of free state ``(h, pos)``; 0 at the outward ends of a line.
    ahead : int64 (2, d)
        Position after going straight from ``(h, pos)``; -1 where there is none.
    out : float64 (d, 2, tau, d)
        Receives ppd ``[pos, h, c, j]``.
    """
    d = p.shape[1]
    slots = tau + 1
    # G_r of the current block lives in history[r % slots]: (h, pos, target in block)
    history = np.empty((slots, 2, d, block))
    for first in range(0, d, block):
        width = min(block, d - first)
        history[:] = 1.0
        for r in range(t - 1, -1, -1):
            now = r % slots
            nxt = (r + 1) % slots
            back = (r + tau) % slots
            turn_miss = miss ** min(tau, t - r)
            for h in range(2):
                for pos in range(d):
                    ps = p[h, pos]
                    qs = 1.0 - ps
                    k = pos - first  # the own-segment column, if it is in this block
                    npos = ahead[h, pos]
                    if npos >= 0 and ps != 0.0:
                        for jj in range(width):
                            history[now, h, pos, jj] = (ps * history[nxt, h, npos, jj]
                                                        + qs * history[back, 1 - h, pos, jj])
                        if 0 <= k < width:
                            history[now, h, pos, k] = (
                                miss * ps * history[nxt, h, npos, k]
                                + turn_miss * qs * history[back, 1 - h, pos, k])
                    else:  # no straight move: p = 0, or a forced turn at an outward end
                        for jj in range(width):
                            history[now, h, pos, jj] = qs * history[back, 1 - h, pos, jj]
                        if 0 <= k < width:
                            history[now, h, pos, k] = turn_miss * qs * history[back, 1 - h, pos, k]
        # start states: (pos, h, c) is c steps in place, then free (pos, h, 0) at time c
        for c in range(tau):
            slot = c % slots  # G_c; still all ones when c >= t
            own = miss ** min(c, t)
            for pos in range(d):
                k = pos - first
                for h in range(2):
                    for jj in range(width):
                        out[pos, h, c, first + jj] = 1.0 - history[slot, h, pos, jj]
                    if c > 0 and 0 <= k < width:
                        out[pos, h, c, pos] = 1.0 - history[slot, h, pos, k] * own


def _ppd(model: SectionModel, policy: FloatArray) -> FloatArray:
    """ppd for every start state and target, shape (d, 2, tau, d)."""
    d = model.d
    p = np.ascontiguousarray(policy.T)  # (2, d): p[h, pos]
    positions = np.arange(d)
    ahead = np.stack([positions + 1, positions - 1])
    if model.topology == "ring":
        ahead %= d
    else:
        # Outward ends of a line always turn: p = 0 there lets one formula serve every state.
        forced = forced_turns(d, model.topology).T  # (2, d)
        ahead[forced] = -1
        p[forced] = 0.0
    out = np.empty((d, 2, model.tau, d))
    _ppd_kernel(p, ahead, 1.0 - model.p_d, model.t, model.tau, _target_block(d, model.tau), out)
    return out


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
    table = ppd_table(sec.d, sec.t, sec.tau, sec.p_d, straight, sec.topology)
    return np.concatenate([table[int(p), int(h), int(c)] for p, h, c in rows])
