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
Each ``G_r`` is an array ``(2, d, d)`` (heading, position, target), and the ``tau + 1`` arrays the
recursion needs live in one ring buffer. The hot loop is a compiled (numba) kernel over time
steps that writes each row ``G_r[h, pos, :]`` in one fused pass over two contiguous rows of
earlier steps, then fixes the one diagonal entry: O(t * 2d * d) work, no temporaries, no
gathers, same floating-point operations as the formula. Mid-turn states at time 0 follow from
``G_c`` of the free states: a robot in ``(pos, h, c)`` stays in ``pos`` for ``c`` steps and is
free in ``(pos, h, 0)`` at time ``c``.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike

from analytic.model import (
    FenceModel,
    FloatArray,
    SectionModel,
    as_policy,
    check_state,
    check_topology,
)


def checked_policy(straight: ArrayLike, d: int, name: str = "straight") -> FloatArray:
    """:func:`analytic.model.as_policy`, also rejecting booleans (``True`` is not a probability).

    Parameters
    ----------
    straight : float or array_like, shape (d, 2)
    d : int
        Segments per section (already validated).

    Returns
    -------
    ndarray, float64, shape (d, 2)
    """
    if straight is None:
        raise ValueError(f"{name} must be a probability or an array of shape ({d}, 2), got None")
    if isinstance(straight, bool | np.bool_):
        raise ValueError(f"{name} must be a probability, got the boolean {straight!r}")
    if isinstance(straight, np.ndarray) and straight.dtype == np.bool_:
        raise ValueError(f"{name} must hold probabilities, got a boolean array {straight!r}")
    if isinstance(straight, list | tuple):
        try:
            np.asarray(straight, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number or an array of shape ({d}, 2), "
                             f"got {straight!r}") from None
        items = np.asarray(straight, dtype=object).ravel().tolist()
        if any(isinstance(x, bool | np.bool_) for x in items):
            raise ValueError(f"{name} must hold probabilities, got booleans in {straight!r}")
    return as_policy(straight, d, name)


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
    policy = checked_policy(straight, model.d)
    g0 = _expected_miss(model, policy)
    np.subtract(1.0, g0, out=g0)
    return g0


@numba.njit(cache=True, nogil=True)
def _backward_kernel(p: FloatArray, miss: float, t: int, tau: int, ring: bool,
                     history: FloatArray) -> None:  # pragma: no cover - compiled
    """Run the recursion from ``G_t = 1`` down to ``G_0`` in place.

    Parameters
    ----------
    p : float64 (2, d)
        Straight-probability of free state ``(h, pos)``; 0 at the outward ends of a line.
    history : float64 (tau + 1, 2, d, d), all ones on entry
        Ring buffer: ``G_r`` is stored in slot ``r % (tau + 1)``. On exit slot ``c % (tau + 1)``
        holds ``G_c`` for ``c = 0..tau-1`` (ones where ``c >= t``).
    """
    d = p.shape[1]
    slots = tau + 1
    for r in range(t - 1, -1, -1):
        new = history[r % slots]
        nxt = history[(r + 1) % slots]
        back = history[(r + tau) % slots]
        turn_miss = miss ** min(tau, t - r)
        for h in range(2):
            step = 1 if h == 0 else -1
            for pos in range(d):
                ps = p[h, pos]
                qs = 1.0 - ps
                row = new[h, pos]
                turned = back[1 - h, pos]
                npos = pos + step
                if ring:
                    npos = npos % d
                if 0 <= npos < d and ps != 0.0:
                    ahead = nxt[h, npos]
                    for j in range(d):
                        row[j] = ps * ahead[j] + qs * turned[j]
                    row[pos] = miss * ps * ahead[pos] + turn_miss * qs * turned[pos]
                else:  # no straight move (p = 0, or a forced turn at an outward end)
                    for j in range(d):
                        row[j] = qs * turned[j]
                    row[pos] = turn_miss * qs * turned[pos]


def _expected_miss(model: SectionModel, policy: FloatArray) -> FloatArray:
    """``E[(1-p_d)^V_j]`` for every start state, shape (d, 2, tau, d)."""
    d, t, tau = model.d, model.t, model.tau
    miss = 1.0 - model.p_d
    ring = model.topology == "ring"
    p = np.ascontiguousarray(policy.T)  # (2, d): p[h, pos]
    # Outward ends of a line always turn: p = 0 there lets one formula serve every free state.
    if not ring:
        p[0, d - 1] = 0.0
        p[1, 0] = 0.0
    history = np.ones((tau + 1, 2, d, d))
    _backward_kernel(p, miss, t, tau, ring, history)
    result = np.empty((d, 2, tau, d))
    diag = np.arange(d)
    for c in range(tau):
        # G_c for c >= t stays all ones in its slot: nothing after time t - 1 counts.
        result[:, :, c, :] = history[c % (tau + 1)].transpose(1, 0, 2)
        if c:
            result[diag, :, c, diag] *= miss ** min(c, t)
    return result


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
