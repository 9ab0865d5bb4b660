"""Exact probability of penetration detection (ppd) for every start state and segment.

The quantity (MODEL.md): an intruder in segment ``j`` during steps ``0..t-1``; ``V_j`` the number
of those steps the robot spends in ``j``; ``ppd_j(s) = 1 - E_s[(1 - p_d) ** V_j]``.

Method: a backward recursion over time on ``G_r[s, j] = E[(1 - p_d) ** (visits to j in r..t-1)
| state s at time r]``, with ``G_r = 1`` for ``r >= t``. Only free states need to be carried:
a turn decided at time ``r`` keeps the robot in place for ``tau`` steps (``tau`` visits of its
own segment) and lands it free at ``r + tau``, so

    G_r[pos, h] = A_pos ( p G_{r+1}[pos + dir(h), h] ) + A_pos^e ( q G_{r+tau}[pos, 1-h] )

where ``A_pos`` multiplies the ``j = pos`` entry by ``1 - p_d`` and ``e = min(tau, t - r)``.
Successors are neighbouring rows, so each step is a few whole-array slice operations over
(2, d, d): no gathers, no per-state loop. Mid-turn states at time 0 follow from ``G_c`` of the
free states.
"""

from __future__ import annotations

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
    g0 = _expected_miss(model, policy)
    return 1.0 - g0


def _expected_miss(model: SectionModel, policy: FloatArray) -> FloatArray:
    """``E[(1-p_d)^V_j]`` for every start state, shape (d, 2, tau, d)."""
    d, t, tau = model.d, model.t, model.tau
    miss = 1.0 - model.p_d
    ring = model.topology == "ring"
    p = policy.T.copy()  # (2, d): p[h, pos]
    # Outward ends of a line always turn: set p = 0 there so one formula serves every state.
    if not ring:
        p[0, d - 1] = 0.0
        p[1, 0] = 0.0
    q = 1.0 - p
    p_col = p[:, :, None]
    q_col = q[:, :, None]
    # Straight successor rows of free state (h, pos): pos+1 for h=0, pos-1 for h=1.
    up = np.roll(np.arange(d), -1)
    down = np.roll(np.arange(d), 1)
    diag = np.arange(d)

    # history[k] holds G_{r+k} for k = 0..tau (G_r being computed into history[0]).
    ones = np.ones((2, d, d))
    history = [ones.copy() for _ in range(tau + 1)]
    scratch = np.empty((2, d, d))
    step_miss = np.ones(t + tau + 1)  # (1-p_d) ** min(tau, t - r) for each r
    for r in range(t):
        step_miss[r] = miss ** min(tau, t - r)

    for r in range(t - 1, -1, -1):
        nxt = history[1]          # G_{r+1}
        back = history[tau]       # G_{r+tau}
        new = history[0]
        # Diagonal (own segment) terms before the bulk update overwrites nothing they need.
        s_diag0 = nxt[0, up, diag] if ring else np.append(nxt[0, diag[1:], diag[:-1]], 0.0)
        s_diag1 = nxt[1, down, diag] if ring else np.insert(nxt[1, diag[:-1], diag[1:]], 0, 0.0)
        t_diag0 = back[1, diag, diag]
        t_diag1 = back[0, diag, diag]
        # Bulk: new = p * straight + q * turned, with straight a shifted view.
        np.multiply(q_col[0], back[1], out=new[0])
        np.multiply(q_col[1], back[0], out=new[1])
        if ring:
            new[0] += p_col[0] * nxt[0, up]
            new[1] += p_col[1] * nxt[1, down]
        else:
            head, tail = scratch[0, : d - 1], scratch[1, : d - 1]
            np.multiply(p_col[0, : d - 1], nxt[0, 1:], out=head)
            np.add(new[0, : d - 1], head, out=new[0, : d - 1])
            np.multiply(p_col[1, 1:], nxt[1, : d - 1], out=tail)
            np.add(new[1, 1:], tail, out=new[1, 1:])
        em = step_miss[r]
        new[0, diag, diag] = miss * p[0] * s_diag0 + em * q[0] * t_diag0
        new[1, diag, diag] = miss * p[1] * s_diag1 + em * q[1] * t_diag1
        # rotate: G_r becomes history[0]; shift the others one slot later.
        history = [history[tau], *history[:tau]]
    # After the loop, G_0 is history[1], G_c is history[1 + c].
    result = np.empty((d, 2, tau, d))
    for c in range(tau):
        g_c = history[1 + c] if c < t else ones
        block = g_c.transpose(1, 0, 2).copy()  # (pos, h, j)
        if c:
            block[diag, :, diag] *= miss ** min(c, t)
        result[:, :, c, :] = block
    return result


def first_arrival_table(d: int, t: int, tau: int = 1, straight: ArrayLike = 0.5,
                        topology: str = "line") -> FloatArray:
    """Probability that the robot is in segment j at some time 0..t-1 (ppd with p_d = 1)."""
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
    sec = model.section
    arr = np.asarray(states)
    if arr.shape != (model.num_robots, 3):
        raise ValueError(f"states must have shape ({model.num_robots}, 3), got {arr.shape}")
    for r, row in enumerate(arr.tolist()):
        check_state(f"states[{r}]", row, sec.d, sec.tau)
    table = ppd_table(sec.d, sec.t, sec.tau, sec.p_d, straight, sec.topology)
    return np.concatenate([table[p, h, c] for p, h, c in arr.tolist()])
