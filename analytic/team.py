"""Exact ppd and long-run values of a team whose segments may be watched by several robots.

docs/model.md, "Territories, sensing and teams": robot ``r`` patrols its territory
``[a_r, b_r]`` with the one-robot moves; a robot at fence segment ``x`` with heading ``h``
senses segment ``j`` at offset ``(j - x) * h`` with the probability its sensing profile gives;
every (robot, step) is an independent trial, so for a joint start state ``S``

    ppd_j(S) = 1 - E_S[ prod over steps 0..t-1 and robots r of (1 - sense_r(step, j)) ].

Three layers, each built on the one below:

:func:`robot_ppd_table`
    one robot's ppd of every global segment from every one of its states: the backward
    recursion of :mod:`analytic.ppd` with a *miss factor* per (heading, position, target) in
    place of the one own-segment factor. A profile of a few offsets touches a few targets per
    state, so each row of the recursion is the plain fused pass of the in-segment kernel plus a
    handful of corrected entries (see :func:`_sensing_steps`).
:func:`team_ppd`
    ``ppd_j`` depends only on the robots that can sense ``j`` (its *sensers*). Independent draws:
    the product formula ``1 - prod_r (1 - ppd^r_j(s_r))``. A shared uniform (coordinated): the
    sensers' joint process is itself a Markov chain (each robot's move depends on its own state
    and the shared ``u``), so the recursion runs on the sensers' product space only, with at
    most ``K + 1`` outcomes per joint step (``K`` sensers: ``u`` falls between two of their
    sorted thresholds).
:func:`team_value`
    the objectives over the joint chain reachable from the joint start. ``strong``, ``blind``
    and (territories pairwise disjoint) ``weak`` are computed segment by segment on the chain of
    the robots that can sense or occupy the segment (see :func:`team_value` for why that is
    exact); ``strong_avg`` and ``weak`` with overlapping territories need the whole team's
    joint chain. Every one-robot chain has period 2, so the joint recurrent states are those of
    the closed classes reachable from the joint start, found on the joint graph itself (never a
    product of one-robot classes); long-run frequencies are time averages (Cesàro limits).
    With independent draws (per-robot policies) every objective is computed by structure
    instead (:mod:`analytic.structured`: phase laws and transfer matrices, no joint chain).
:func:`joint_policy_value`, :func:`joint_policy_ppd`
    joint policies (a robot's move read from the whole joint state) on the line, by the one
    joint-policy evaluator of :mod:`analytic.joint` (which also holds the robots' chains,
    ``_Robot``, and the breadth-first search every joint chain is built with).

The structure of an objective (how it splits over segments, which state value it strikes by)
is read from its declaration (:mod:`analytic.objective_registry`), never from its name.

Sizes: product spaces over :data:`JOINT_STATES_LIMIT` states or estimates over
:data:`JOINT_BYTES_LIMIT` bytes are refused up front with the estimate (``ParameterError``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numba
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.linalg import spsolve

import analytic.joint as joint_chain
import analytic.structured as structured
from analytic.errors import ParameterError
from analytic.joint import (
    JointPolicyResult,
    _Robot,
    _strides,
    closed_classes,
    joint_policy_ppd_at,
    reachable_codes,
)
from analytic.model import (
    FenceModel,
    FloatArray,
    IntArray,
    SectionModel,
    as_policy,
    check_state,
    choice_states,
    state_parts,
    state_straight_probabilities,
    successor_indices,
)
from analytic.objective_registry import LongRun, objective_spec
from analytic.objectives import (
    EMPTY_VALUE,
    Objective,
    PolicyChain,
    check_patience,
    long_run_value,
    sparse_stationary_distribution,
    team_objective,
)
from analytic.ppd import (
    _CHUNK_STEPS,  # compiled calls as short as analytic.ppd's, so Ctrl-C is honoured
    _CHUNK_WORK,
    TABLE_BYTES_LIMIT,
    WORK_LIMIT,
    _format_bytes,
    _kernel_inputs,
    _target_block,
)

__all__ = ["JOINT_BYTES_LIMIT", "JOINT_STATES_LIMIT", "joint_policy_ppd", "joint_policy_value",
           "robot_ppd_table", "team_average_ppd", "team_patient_bounds", "team_policies",
           "team_ppd", "team_states", "team_value", "team_values"]

#: most joint states of a product space the team functions build (its chain or ppd table)
JOINT_STATES_LIMIT = 10**7
#: most bytes the arrays of one joint computation may take (estimated up front)
JOINT_BYTES_LIMIT = 2 << 30
#: classes up to this size get their stationary distribution by GTH (dense, no subtraction);
#: larger ones by a sparse direct solve
_DENSE_CLASS = 1500

JointState = tuple[tuple[int, int, int], ...]


# ----------------------------------------------------------------------------- validation
def _check_model(model: object) -> FenceModel:
    if not isinstance(model, FenceModel):
        raise ParameterError("model", f"model must be a FenceModel, got {model!r}")
    return model


def team_policies(model: FenceModel, policies: ArrayLike | Sequence[ArrayLike]
                  ) -> list[FloatArray]:
    """Validate the team's policies: one ``(d_r, 2)`` array per robot.

    Parameters
    ----------
    model : FenceModel
    policies : float, array_like (d, 2), or a sequence of k of them
        A scalar or one ``(d, 2)`` array is every robot's policy (an array only when the
        territories have equal length); otherwise one per robot (a scalar each, or ``(d_r, 2)``).

    Returns
    -------
    list of k float64 arrays, shape (d_r, 2)
    """
    model = _check_model(model)
    lengths = model.territory_lengths
    k = model.num_robots
    if isinstance(policies, str) or policies is None:
        raise ParameterError(
            "policies", f"policies must be one (d_r, 2) array per robot ({k} robots, lengths "
                        f"{lengths}), or one policy for all, got {policies!r}")
    try:
        arr: NDArray[np.float64] | None = np.asarray(policies, dtype=np.float64)
    except (ValueError, TypeError):  # ragged: one array per robot of different lengths
        arr = None
    if arr is not None and arr.ndim in (0, 2):  # one policy for every robot
        if arr.ndim == 2 and len(set(lengths)) != 1:
            raise ParameterError(
                "policies", f"policies: one (d, 2) array for every robot needs territories of "
                            f"equal length, got lengths {lengths}; give one policy per robot")
        return [as_policy(policies, d_r, name="policies") for d_r in lengths]  # type: ignore[arg-type]
    if not isinstance(policies, Sequence | np.ndarray) or len(policies) != k:
        raise ParameterError(
            "policies", f"policies must be one (d_r, 2) array per robot ({k} robots, lengths "
                        f"{lengths}), or one policy for all, got {policies!r}")
    return [as_policy(policy, d_r, name=f"policies[{r}]")
            for r, (policy, d_r) in enumerate(zip(policies, lengths, strict=True))]


def team_states(model: FenceModel, states: object, name: str = "states") -> JointState:
    """Validate a joint state: one ``(pos, h, c)`` per robot, ``pos`` within its territory."""
    model = _check_model(model)
    k = model.num_robots
    if isinstance(states, str) or not isinstance(states, Sequence | np.ndarray) \
            or len(states) != k:
        raise ParameterError(
            name, f"{name} must be one (pos, h, c) per robot ({k} robots), got {states!r}")
    out = tuple(check_state(f"{name}[{r}]", state, d_r, model.tau)
                for r, (state, d_r) in enumerate(zip(states, model.territory_lengths,
                                                     strict=True)))
    if model.topology == "ring" and len(set(out)) > 1:
        raise ParameterError(
            name, f"{name}: on the ring the robots move in unison, so every robot has the same "
                  f"state; got {out}")
    return out


# ----------------------------------------------------------------------------- sensing
def sensing_window(model: FenceModel, robot: int) -> tuple[int, int]:
    """Global segments ``lo .. hi - 1`` robot ``robot`` can sense from its territory."""
    if model.topology == "ring":
        return 0, model.num_segments
    first, last = model.territories[robot]
    offsets = [off for off, _ in model.sensing_profile.items()]
    reach = max(abs(off) for off in offsets)
    return max(0, first - reach), min(model.num_segments, last + reach + 1)


def _miss_factors(model: FenceModel, robot: int, lo: int, hi: int,
                  team: bool = False) -> FloatArray:
    """``miss[h, pos, j - lo]``: the probability that robot ``robot`` in free state
    ``(pos, h)`` does not detect an intruder in global segment ``j`` in one step.

    With ``team`` (the ring, whose robots move in unison, robot ``r`` at ``r * d + pos``) the
    factor is the product over every robot: the chain of one robot then carries the team.
    """
    n = model.num_segments
    d = model.territory_lengths[robot]
    miss = np.ones((2, d, hi - lo))
    positions = np.arange(d)
    for source in (range(model.num_robots) if team else [robot]):
        x = model.territories[source][0] + positions
        for h, direction in ((0, 1), (1, -1)):
            for offset, probability in model.sensing_profile.items():
                j = x + offset * direction
                if model.topology == "ring":
                    j %= n
                inside = (lo <= j) & (j < hi)
                # one (source, offset, heading) hits each (pos, j) at most once
                miss[h, positions[inside], j[inside] - lo] *= 1.0 - probability
    return miss


def _fix_lists(miss: FloatArray, tau: int) -> tuple[IntArray, IntArray, FloatArray, FloatArray]:
    """The corrected entries of each kernel row (see :func:`_sensing_steps`).

    Row ``(h, pos)`` needs a correction at every target its state senses (factor ``now``) and,
    when a turn spends steps in place (``tau >= 2``), at every target the mid-turn state
    ``(pos, 1 - h, c > 0)`` senses (factor ``turn``, raised to the number of mid-turn steps).
    """
    turned = miss[::-1] if tau >= 2 else np.ones_like(miss)  # [h] -> the factor of heading 1-h
    sensed = (miss < 1.0) | (turned < 1.0)
    count = sensed.sum(axis=2).astype(np.int64)
    most = max(1, int(count.max()))
    cols = np.argsort(~sensed, axis=2, kind="stable")[:, :, :most]  # sensed columns first
    valid = np.arange(most)[None, None, :] < count[:, :, None]
    now = np.where(valid, np.take_along_axis(miss, cols, axis=2), 1.0)
    turn = np.where(valid, np.take_along_axis(turned, cols, axis=2), 1.0)
    return count, np.ascontiguousarray(cols, dtype=np.int64), now, turn


@numba.njit(cache=True, nogil=True)
def _sensing_steps(p: FloatArray, ahead: IntArray, behind: IntArray, t: int, slots: int,
                   first: int, width: int, r_high: int, r_low: int, history: FloatArray,
                   fix_count: IntArray, fix_col: IntArray, fix_now: FloatArray,
                   fix_turn: FloatArray) -> None:  # pragma: no cover - compiled
    """One block of targets of the recursion with a sensing profile, ``G_{r_high}`` down to
    ``G_{r_low}`` (ring buffer and inputs as :func:`analytic.ppd._ppd_steps`).

    ``G_r[h, pos, j] = m_now (p G_{r+1}[h, ahead, j] + q m_turn^e G_{r+slots}[1-h, behind, j])``
    with ``m_now`` the miss factor of ``(pos, h)`` at ``j``, ``m_turn`` that of the mid-turn
    state ``(pos, 1-h, c > 0)`` and ``e = min(slots - 1, t - r - 1)`` its steps before time
    ``t``. Each row is first the fused pass without factors (every target a state does not
    sense), then its ``fix_count[h, pos]`` sensed targets ``fix_col`` are recomputed.
    """
    d = p.shape[1]
    ring = slots + 1
    for r in range(r_high - 1, r_low - 1, -1):
        now = r % ring
        nxt = (r + 1) % ring
        back = (r + slots) % ring
        e = min(slots - 1, t - r - 1)
        for h in range(2):
            for pos in range(d):
                ps = p[h, pos]
                qs = 1.0 - ps
                npos = ahead[h, pos]
                bpos = behind[h, pos]
                straight = npos >= 0 and ps != 0.0
                if straight:
                    for jj in range(width):
                        history[now, h, pos, jj] = (ps * history[nxt, h, npos, jj]
                                                    + qs * history[back, 1 - h, bpos, jj])
                else:
                    for jj in range(width):
                        history[now, h, pos, jj] = qs * history[back, 1 - h, bpos, jj]
                for f in range(fix_count[h, pos]):
                    k = fix_col[h, pos, f] - first
                    if 0 <= k < width:
                        turned = qs * fix_turn[h, pos, f] ** e * history[back, 1 - h, bpos, k]
                        if straight:
                            turned += ps * history[nxt, h, npos, k]
                        history[now, h, pos, k] = fix_now[h, pos, f] * turned


def _section_of(model: FenceModel, robot: int) -> SectionModel:
    # the section model carries the moves only (its p_d is unused here)
    return SectionModel(model.territory_lengths[robot], model.penetration_time, model.tau, 1.0,
                        model.topology)


def _robot_window_table(model: FenceModel, robot: int, policy: FloatArray,
                        team: bool = False) -> tuple[FloatArray, int, int]:
    """ppd of robot ``robot`` from each of its flat states for the targets it can sense.

    Returns ``(table, lo, hi)``, ``table`` of shape (n_states_r, hi - lo) for the global
    segments ``lo .. hi - 1`` (every other segment has ppd 0).
    """
    section = _section_of(model, robot)
    d, t, slots = section.d, section.t, section.turn_axis
    lo, hi = (0, model.num_segments) if team else sensing_window(model, robot)
    width_all = hi - lo
    work = t * 2 * d * width_all
    if work > WORK_LIMIT:
        raise ParameterError(
            "penetration_time", f"penetration_time={t}: robot {robot}'s ppd recursion would take "
                                f"about {work:.2e} state-target updates, over the limit of "
                                f"{WORK_LIMIT:.0e}")
    miss = _miss_factors(model, robot, lo, hi, team)
    fix_count, fix_col, fix_now, fix_turn = _fix_lists(miss, model.tau)
    p, ahead, behind = _kernel_inputs(section, policy)
    block = _target_block(d, slots)
    history = np.empty((slots + 1, 2, d, block))
    steps_per_call = max(1, min(_CHUNK_STEPS, _CHUNK_WORK // (2 * d * block)))
    out = np.empty((d, 2, slots, width_all))
    for first in range(0, width_all, block):
        width = min(block, width_all - first)
        history[:] = 1.0
        r = t
        while r > 0:
            low = max(0, r - steps_per_call)
            _sensing_steps(p, ahead, behind, t, slots, first, width, r, low, history,
                           fix_count, fix_col, fix_now, fix_turn)
            r = low
        cols = slice(first, first + width)
        for c in range(slots):
            g = history[c % (slots + 1)][:, :, :width].transpose(1, 0, 2)  # (d, 2, width)
            if c == 0:
                out[:, :, 0, cols] = 1.0 - g
                continue
            # (pos, h, c > 0): c steps in place sensing with heading h, then free at time c
            factor = miss[:, :, cols].transpose(1, 0, 2) ** min(c, t)
            out[:, :, c, cols] = 1.0 - factor * g
    return out.reshape(d * 2 * slots, width_all), lo, hi


def robot_ppd_table(model: FenceModel, robot: int, policy: ArrayLike) -> FloatArray:
    """The single-robot ppd of every global segment from every state of robot ``robot``.

    Robot ``robot`` alone, with its territory, its moves and the model's sensing profile
    (targets are global segments; sensing crosses the territory's ends). On the ring the
    robot is at ``r * d + pos`` of its section taken as a cycle (the team's relabelled view:
    the robots move in unison, and :func:`team_ppd` combines them).

    Parameters
    ----------
    model : FenceModel
    robot : int
        0 .. k-1.
    policy : float or array_like, shape (d_r, 2)
        The robot's straight-probabilities.

    Returns
    -------
    ndarray, float64, shape (2 * d_r * max(tau, 1), N)
        ``[s, j]``: ppd of global segment j from flat state ``s = (pos * 2 + h) * m + c``.
        With the profile ``{0: p_d}`` this is ``analytic.ppd.ppd_table`` in the robot's own
        territory and 0 elsewhere.
    """
    return _robot_table(model, robot, policy, team=False)


def _robot_table(model: FenceModel, robot: int, policy: ArrayLike, team: bool) -> FloatArray:
    """:func:`robot_ppd_table`; with ``team`` (the ring) the chain carries every robot's sensing."""
    model = _check_model(model)
    r = model._check_robot(robot)
    d_r = model.territory_lengths[r]
    n_states = 2 * d_r * max(model.tau, 1)
    size = 8 * n_states * model.num_segments
    if size > TABLE_BYTES_LIMIT:
        raise ParameterError(
            "num_segments", f"robot {r}'s ppd table ({n_states}, {model.num_segments}) would "
                            f"take {_format_bytes(size)}, over the limit of "
                            f"{_format_bytes(TABLE_BYTES_LIMIT)}")
    window, lo, hi = _robot_window_table(model, r, as_policy(policy, d_r, name="policy"), team)
    out = np.zeros((n_states, model.num_segments))
    out[:, lo:hi] = window
    return out


# ----------------------------------------------------------------------------- joint chains
def _robot_chains(model: FenceModel, policies: list[FloatArray]) -> list[_Robot]:
    robots = []
    n_seg = model.num_segments
    for r, policy in enumerate(policies):
        d_r = model.territory_lengths[r]
        straight_next, turn_next = successor_indices(d_r, model.tau, model.topology)
        threshold = state_straight_probabilities(d_r, model.tau, policy)
        pos, h, c = state_parts(np.arange(straight_next.size), model.tau)
        choice = (c == 0) & choice_states(d_r, model.tau, model.topology)[pos, h]
        window, lo, hi = _robot_window_table(model, r, policy)
        miss_free = _miss_factors(model, r, lo, hi)  # (2, d, W)
        miss = np.ones((straight_next.size, n_seg))
        miss[:, lo:hi] = miss_free[h, pos]
        table = np.zeros((straight_next.size, n_seg))
        table[:, lo:hi] = window
        # threshold: the straight-probability, 1 mid-turn (forced moves: either is right)
        robots.append(_Robot(d_r, model.territories[r][0], straight_next, turn_next, pos, h,
                             choice, miss, threshold, table))
    return robots


def _outcomes(robots: list[_Robot], states: IntArray, coupling: str
              ) -> tuple[IntArray, FloatArray]:
    """Successor states and probabilities of a batch of joint states.

    Parameters
    ----------
    states : int array (B, K)
        Each row one flat state per robot of ``robots``.

    Returns
    -------
    successors : int array (B, O, K)
    probabilities : float array (B, O)
        ``O = K + 1`` with a shared uniform (``u`` falls between two sorted thresholds),
        ``2 ** K`` with independent draws; outcomes of probability 0 are kept with weight 0.
    """
    batch, k = states.shape
    theta = np.stack([robot.threshold[states[:, i]] for i, robot in enumerate(robots)], axis=1)
    straight_next = np.stack([robot.straight_next[states[:, i]] for i, robot in enumerate(robots)],
                             axis=1)
    turn_next = np.stack([robot.turn_next[states[:, i]] for i, robot in enumerate(robots)], axis=1)
    if coupling == "coordinated":
        edges = np.sort(theta, axis=1)
        lower = np.concatenate([np.zeros((batch, 1)), edges], axis=1)   # (B, K+1)
        upper = np.concatenate([edges, np.ones((batch, 1))], axis=1)
        prob = upper - lower
        # u in [lower_i, upper_i): robot r goes straight iff u < theta_r, i.e. theta_r >= upper_i
        goes = theta[:, None, :] >= upper[:, :, None]                   # (B, K+1, K)
    else:
        goes = np.array(list(itertools.product((True, False), repeat=k)), dtype=bool)
        goes = np.broadcast_to(goes[None], (batch, 2 ** k, k))
        prob = np.prod(np.where(goes, theta[:, None, :], 1.0 - theta[:, None, :]), axis=2)
    succ = np.where(goes, straight_next[:, None, :], turn_next[:, None, :])
    return succ, prob


def _decode(codes: IntArray, sizes: Sequence[int]) -> IntArray:
    """Joint codes (C order over the robots) -> states (B, K)."""
    strides = _strides(sizes)
    return (codes[:, None] // strides[None, :]) % np.asarray(sizes)[None, :]


def _check_joint_size(sizes: Sequence[int], outcomes: int, columns: int, what: str) -> int:
    """Refuse a product space over the limits; returns its number of states."""
    count = math.prod(sizes)
    size = count * (outcomes * 16 + 8 * (columns + 4))
    if count > JOINT_STATES_LIMIT or size > JOINT_BYTES_LIMIT:
        raise ParameterError(
            "num_robots", f"{what}: the joint chain of {len(sizes)} robots has up to {count:.3g} "
                          f"states (product of {list(sizes)}) and would take about "
                          f"{_format_bytes(size)}; the limits are {JOINT_STATES_LIMIT:.0e} "
                          f"states and {_format_bytes(JOINT_BYTES_LIMIT)}")
    return count


def _joint_ppd(robots: list[_Robot], columns: IntArray, coupling: str, t: int) -> FloatArray:
    """ppd of the given global segments from every joint state of ``robots`` (product space).

    Coordinated draws: the backward recursion ``G_r = M * (P G_{r+1})`` on the product space,
    ``P`` the sparse joint transition (at most K + 1 entries a row), ``M`` the joint one-step
    miss factor. Independent draws: the product formula.

    Returns
    -------
    ndarray (prod n_r, len(columns)), C order over the robots.
    """
    sizes = [robot.n for robot in robots]
    count = math.prod(sizes)
    if len(robots) == 1:
        return robots[0].table[:, columns]
    if coupling == "independent":
        miss = np.ones((1, len(columns)))
        for robot in robots:
            miss = (miss[:, None, :] * (1.0 - robot.table[:, columns])[None, :, :]).reshape(
                -1, len(columns))
        return 1.0 - miss
    states = _decode(np.arange(count, dtype=np.int64), sizes)
    succ, prob = _outcomes(robots, states, coupling)
    codes = succ @ _strides(sizes)                                    # (n, O)
    rows = np.repeat(np.arange(count), codes.shape[1])
    matrix = sp.csr_matrix((prob.ravel(), (rows, codes.ravel())), shape=(count, count))
    step_miss = np.ones((count, len(columns)))
    for i, robot in enumerate(robots):
        step_miss *= robot.miss[states[:, i]][:, columns]
    g = np.ones((count, len(columns)))
    for _ in range(t):
        g = step_miss * (matrix @ g)
    result: FloatArray = 1.0 - g
    return result


@dataclass
class _Chain:
    """The joint chain of some robots reachable from a joint start (states as joint codes)."""

    robots: list[_Robot]
    members: list[int]
    codes: IntArray          # reachable joint codes, sorted
    matrix: sp.csr_matrix    # transitions among them
    start: int               # row of the start
    closed: list[IntArray] = field(default_factory=list)

    @property
    def states(self) -> IntArray:
        return _decode(self.codes, [robot.n for robot in self.robots])

    def recurrent(self) -> NDArray[np.bool_]:
        mask = np.zeros(self.codes.size, dtype=bool)
        for comp in self.closed:
            mask[comp] = True
        return mask

    def frequencies(self) -> FloatArray:
        """Time-average (Cesàro) frequencies from the start: each reachable closed class its
        stationary distribution, weighted by the probability of being absorbed into it."""
        n = self.codes.size
        weights = np.zeros(len(self.closed))
        label = np.full(n, -1)
        for index, comp in enumerate(self.closed):
            label[comp] = index
        if len(self.closed) == 1:
            weights[0] = 1.0
        elif label[self.start] >= 0:
            weights[label[self.start]] = 1.0
        else:
            transient = np.flatnonzero(label < 0)
            q_block = self.matrix[transient][:, transient]
            into = self.matrix[transient]
            r_block = np.stack([np.asarray(into[:, comp].sum(axis=1)).ravel()
                                for comp in self.closed], axis=1)
            system = sp.identity(transient.size, format="csc") - q_block.tocsc()
            absorb = spsolve(system, r_block)
            absorb = np.asarray(absorb).reshape(transient.size, len(self.closed))
            row = int(np.searchsorted(transient, self.start))
            weights = np.clip(absorb[row], 0.0, None)
            weights /= weights.sum()
        freq = np.zeros(n)
        for weight, comp in zip(weights, self.closed, strict=True):
            if weight > 0.0:
                freq[comp] += weight * _stationary(self.matrix[comp][:, comp])
        return freq


def _stationary(block: sp.csr_matrix) -> FloatArray:
    """Stationary distribution of an irreducible (possibly periodic) sparse chain (GTH up to
    :data:`_DENSE_CLASS` states, read at each call)."""
    return sparse_stationary_distribution(block, _DENSE_CLASS)


def _explore(robots: list[_Robot], members: list[int], start: tuple[int, ...],
             coupling: str) -> _Chain:
    """The joint chain of ``robots`` from ``start`` (flat states) along the moves of positive
    probability under their policies (:func:`analytic.joint.reachable_codes`)."""
    sizes = [robot.n for robot in robots]
    strides = _strides(sizes)
    start_code = int(np.dot(np.asarray(start, dtype=np.int64), strides))
    sources: list[IntArray] = []
    targets: list[IntArray] = []
    weights: list[FloatArray] = []

    def successors(frontier: IntArray) -> IntArray:
        """The positive-probability successors of a frontier; its edges are kept."""
        succ, prob = _outcomes(robots, _decode(frontier, sizes), coupling)
        codes = succ @ strides                                         # (B, O)
        keep = prob > 0.0
        sources.append(np.repeat(frontier, codes.shape[1])[keep.ravel()])
        targets.append(codes[keep])
        weights.append(prob[keep])
        kept: IntArray = codes[keep]
        return kept

    seen = reachable_codes(start_code, successors)
    src = np.concatenate(sources)
    dst = np.concatenate(targets)
    n = seen.size
    matrix = sp.csr_matrix((np.concatenate(weights),
                            (np.searchsorted(seen, src), np.searchsorted(seen, dst))),
                           shape=(n, n))
    matrix.sum_duplicates()
    chain = _Chain(robots, members, seen, matrix, int(np.searchsorted(seen, start_code)))
    chain.closed = closed_classes(matrix)
    return chain


# ----------------------------------------------------------------------------- team structure
def _sensers(robots: list[_Robot]) -> list[tuple[int, ...]]:
    """For every global segment, the robots that can sense it from some state."""
    can = np.stack([(robot.miss < 1.0).any(axis=0) for robot in robots])  # (k, N)
    return [tuple(int(r) for r in np.flatnonzero(can[:, j])) for j in range(can.shape[1])]


def _occupiers(model: FenceModel) -> list[tuple[int, ...]]:
    """For every global segment, the robots whose territory holds it."""
    return [tuple(r for r, (a, b) in enumerate(model.territories) if a <= j <= b)
            for j in range(model.num_segments)]


def _groups(keys: list[tuple[int, ...]]) -> dict[tuple[int, ...], IntArray]:
    out: dict[tuple[int, ...], list[int]] = {}
    for j, key in enumerate(keys):
        out.setdefault(key, []).append(j)
    return {key: np.asarray(cols, dtype=np.int64) for key, cols in out.items()}


def _outcome_count(k: int, coupling: str) -> int:
    return k + 1 if coupling == "coordinated" else 2 ** k


def _segment_ppd(robots: list[_Robot], model: FenceModel, sensers: tuple[int, ...],
                 columns: IntArray) -> FloatArray:
    """ppd of ``columns`` over the product space of ``sensers`` (refused over the limits)."""
    sub = [robots[r] for r in sensers]
    _check_joint_size([robot.n for robot in sub], _outcome_count(len(sub), model.coupling),
                      len(columns), f"the ppd of segments {columns.tolist()}")
    return _joint_ppd(sub, columns, model.coupling, model.penetration_time)


def team_ppd(model: FenceModel, policies: ArrayLike | Sequence[ArrayLike],
             states: object) -> FloatArray:
    """ppd of every global segment for the team in one joint state.

    Parameters
    ----------
    model : FenceModel
    policies : float, array_like (d, 2), or one (d_r, 2) per robot
        See :func:`team_policies`.
    states : sequence of k triples ``(pos, h, c)``
        Each robot's state, ``pos`` within its territory (on the ring all equal: unison).

    Returns
    -------
    ndarray, float64, shape (N,)
        ``1 - prod_r (1 - ppd^r_j(s_r))`` with independent draws; with a shared uniform the
        exact value on the joint chain of the robots that can sense ``j``.
    """
    model = _check_model(model)
    pols = team_policies(model, policies)
    joint = team_states(model, states)
    if model.topology == "ring":
        pols = _unison_policy(model, pols)
        table = _robot_table(model, 0, pols[0], team=True)
        section = _section_of(model, 0)
        return np.array(table[section.state_index(*joint[0])])
    robots = _robot_chains(model, pols)
    flat = [_section_of(model, r).state_index(*s) for r, s in enumerate(joint)]
    out = np.zeros(model.num_segments)
    for sensers, columns in _groups(_sensers(robots)).items():
        if not sensers:
            continue
        if len(sensers) == 1:
            out[columns] = robots[sensers[0]].table[flat[sensers[0]], columns]
            continue
        if model.coupling == "independent":
            miss = np.ones(len(columns))
            for r in sensers:
                miss *= 1.0 - robots[r].table[flat[r], columns]
            out[columns] = 1.0 - miss
            continue
        table = _segment_ppd(robots, model, sensers, columns)
        code = int(np.dot([flat[r] for r in sensers],
                          _strides([robots[r].n for r in sensers])))
        out[columns] = table[code]
    return out


def _unison_policy(model: FenceModel, policies: list[FloatArray]) -> list[FloatArray]:
    if any(not np.array_equal(policies[0], policy) for policy in policies[1:]):
        raise ParameterError(
            "policies", "policies: on the ring the robots move in unison and follow one policy; "
                        "got different policies")
    return policies


# ----------------------------------------------------------------------------- values
def team_value(model: FenceModel, policies: ArrayLike | Sequence[ArrayLike],
               objective: Objective | str, start: object = None) -> float:
    """Long-run value of the team's policies under an objective of docs/model.md.

    Parameters
    ----------
    model : FenceModel
    policies : float, array_like (d, 2), or one (d_r, 2) per robot
        See :func:`team_policies`.
    objective : {"strong", "strong_avg", "weak", "blind"}
    start : sequence of k triples, optional
        The joint start; default every robot at ``(0, 0, 0)`` (its territory's lower end,
        facing in). The value is the long-run one of the patrol started there.

    Returns
    -------
    float

    Notes
    -----
    How each objective is computed:

    * independent draws on the line (per-robot policies): every objective by structure,
      :mod:`analytic.structured` (each robot's phase laws and transfer matrices along the
      fence, docs/model.md "Large teams: values by structure"), exact and without the joint
      chain, so for k = 64 robots as for 2; only where that refuses (more than
      :data:`analytic.structured.MAX_PHASES` phases, or robots sensing one segment spread
      over a window of more than :data:`analytic.structured.MAX_WINDOW_STATES` states) the
      joint chains below, and a refusal of both names both sizes;
    * the paper's layout (:attr:`FenceModel.is_partition`) with a shared uniform, one policy
      and one start state for every robot: the robots move in lockstep, every section sees the
      same state, and the value is the one-robot value of :class:`analytic.objectives.PolicyChain`
      (so today's numbers, bit for bit); with territories of equal length (any layout) the
      same lockstep makes the team one chain carrying every robot's sensing;
    * ``strong``: ``min over segments j of min over the recurrent states of the chain of the
      robots that can sense or occupy j`` (its *sub-team*). Exact because the sub-team's chain is
      Markov and the projection of the joint chain's reachable closed classes onto the sub-team
      is the set of the sub-team's reachable closed classes (a closed class of the sub-team is
      visited for ever once entered, and a joint closed class projects onto the one the sub-team
      ends in);
    * ``blind``: ``min_j sum_S pi(S) ppd_j(S)`` needs only the sub-team's long-run frequencies
      (the marginal of the joint time average is the sub-team's time average);
    * ``weak`` with pairwise disjoint territories: every joint state leaves ``N - k`` segments
      unoccupied, so the mean is a sum over segments, each on its sub-team's chain;
    * ``strong_avg``, and ``weak`` with overlapping territories: the whole team's joint chain
      (refused over :data:`JOINT_STATES_LIMIT` states, with the estimate).

    The objective ``"patient"`` is refused (it needs a patience and a joint stopping problem);
    :func:`team_patient_bounds` gives exact bounds on it.
    """
    model = _check_model(model)
    objective = team_objective(objective, "team_value")
    pols = team_policies(model, policies)
    joint = team_states(model, [(0, 0, 0)] * model.num_robots if start is None else start,
                        name="start")
    return _team_value(model, pols, objective, joint, fast=True)


def team_values(model: FenceModel, policies: ArrayLike | Sequence[ArrayLike],
                objectives: Sequence[str] = ("strong", "strong_avg", "weak", "blind"),
                start: object = None) -> dict[str, float]:
    """:func:`team_value` under several objectives at once.

    With independent draws on the line the robots' ppd tables, phase laws and transfer
    structure are built once for all of them (:mod:`analytic.structured`); otherwise this is
    one :func:`team_value` per objective.

    Parameters
    ----------
    model, policies, start
        As in :func:`team_value`.
    objectives : sequence of {"strong", "strong_avg", "weak", "blind"}

    Returns
    -------
    dict
        ``{objective: value}``, each equal to ``team_value(model, policies, objective, start)``.
    """
    model = _check_model(model)
    checked = [team_objective(objective, "team_values", "objectives") for objective in objectives]
    pols = team_policies(model, policies)
    joint = team_states(model, [(0, 0, 0)] * model.num_robots if start is None else start,
                        name="start")
    if model.coupling == "independent" and model.topology == "line":
        robots = _robot_chains(model, pols)
        flat = tuple(_section_of(model, r).state_index(*s) for r, s in enumerate(joint))
        try:
            return _structured_values(robots, model, flat, checked)
        except ParameterError:
            pass  # refused by structure: each objective on its own path below
    return {objective: _team_value(model, pols, objective, joint, fast=True)
            for objective in checked}


def team_patient_bounds(model: FenceModel, policies: ArrayLike | Sequence[ArrayLike],
                        patience: int, start: object = None) -> dict[str, float | bool]:
    """Exact bounds on the team value against the patient intruder (docs/model.md).

    The patient intruder arrives at a random moment and may wait up to ``patience`` steps for
    a weak joint state, stopping optimally on the joint chain: that stopping problem does not
    decompose along the fence, so teams get bounds, not the value. Striking at once is one of
    its rules, so its value is at most ``strong_avg``; whatever it does it strikes at a
    recurrent joint state, so its value is at least ``strong``. With ``patience = 0`` it
    strikes at once and the value is ``strong_avg``.

    Parameters
    ----------
    model, policies, start
        As in :func:`team_value`.
    patience : int >= 0

    Returns
    -------
    dict
        ``{"lower": strong, "upper": strong_avg, "exact": patience == 0}`` (bounds, labelled).
    """
    horizon = check_patience("patient", patience)
    values = team_values(model, policies, ("strong", "strong_avg"), start)
    return {"lower": values["strong"], "upper": values["strong_avg"], "exact": horizon == 0}


def _team_value(model: FenceModel, pols: list[FloatArray], objective: Objective,
                joint: JointState, fast: bool, method: str = "auto") -> float:
    """:func:`team_value` on validated input; ``fast=False`` skips the lockstep shortcut
    (tests use it to check the general path against the one-robot values). ``method``, for
    independent draws on the line: ``"auto"`` (by structure, the joint chain where that
    refuses), ``"structured"`` or ``"enumeration"`` (the joint chain; tests compare them)."""
    lockstep = (model.is_partition and model.coupling == "coordinated"
                and all(np.array_equal(pols[0], p) for p in pols[1:])
                and len(set(joint)) == 1)
    if model.topology == "ring":
        pols = _unison_policy(model, pols)
        if model.is_partition:
            return PolicyChain(model.section, pols[0], joint[0]).value(objective)
        return _ring_value(model, pols[0], objective, joint[0])
    if fast and lockstep:
        return PolicyChain(model.section, pols[0], joint[0]).value(objective)
    if fast and (model.coupling == "coordinated" and len(set(model.territory_lengths)) == 1
                 and all(np.array_equal(pols[0], p) for p in pols[1:]) and len(set(joint)) == 1):
        # one shared draw, one policy, one local start, equal lengths: the robots keep the
        # same local state for ever, so the team is one chain carrying every robot's sensing
        return _lockstep_value(model, pols[0], objective, joint[0])
    robots = _robot_chains(model, pols)
    flat = tuple(_section_of(model, r).state_index(*s) for r, s in enumerate(joint))
    refused: ParameterError | None = None
    if model.coupling == "independent" and method in ("auto", "structured"):
        try:
            return _structured_values(robots, model, flat, (objective,))[objective]
        except ParameterError as err:  # too wide a window or too many phases
            if method == "structured":
                raise
            refused = err
    ordered = sorted(model.territories)
    disjoint = all(ordered[i][1] < ordered[i + 1][0] for i in range(len(ordered) - 1))
    split = objective_spec(objective).segment_split
    try:
        if split == "min" or (split == "sum" and disjoint):
            return _value_by_segments(model, robots, objective, flat)
        return _value_on_team_chain(model, robots, objective, flat)
    except ParameterError as err:
        if refused is None:
            raise
        raise ParameterError(err.parameter, f"{err} (and by structure: {refused})") from err


def _fence_order(model: FenceModel) -> list[int]:
    """Robots sorted by territory: the order the transfer matrices run along the fence."""
    return sorted(range(model.num_robots), key=lambda r: model.territories[r])


def _structured_inputs(robots: list[_Robot], model: FenceModel, flat: tuple[int, ...]
                       ) -> tuple[structured.TeamStructure, list[FloatArray],
                                  list[NDArray[np.bool_]]]:
    """The transfer-matrix structure and each robot's phase laws, robots in fence order."""
    order = _fence_order(model)
    laws, supports = [], []
    for r in order:
        robot = robots[r]
        law, support = structured.phase_laws(robot.straight_next, robot.turn_next,
                                             robot.threshold, flat[r])
        laws.append(law)
        supports.append(support)
    # the phases are counted before the structure is built (cheaper, and refused first)
    structured.check_phases([law.shape[0] for law in laws])
    structure = structured.team_structure([robots[r].table for r in order],
                                          [robots[r].segment for r in order])
    return structure, laws, supports


def _structured_values(robots: list[_Robot], model: FenceModel, flat: tuple[int, ...],
                       objectives: Sequence[str]) -> dict[str, float]:
    """Independent draws: the objectives by :mod:`analytic.structured` (no joint chain)."""
    structure, laws, supports = _structured_inputs(robots, model, flat)
    return structured.team_values(structure, laws, supports, objectives)


def team_average_ppd(model: FenceModel, policies: ArrayLike | Sequence[ArrayLike],
                     start: object = None) -> FloatArray:
    """Long-run average ppd of every segment: ``sum_S pi(S) ppd_j(S)``, shape ``(N,)``.

    ``pi`` is the time average of the team's joint chain from ``start`` (default every robot
    at ``(0, 0, 0)``); each segment needs only its sub-team's chain (the robots that can sense
    or occupy it), as for the ``blind`` objective of :func:`team_value`, which is the minimum
    of this vector. The blind and partial-knowledge intruders choose by it.

    Parameters
    ----------
    model : FenceModel
    policies : float, array_like (d, 2), or one (d_r, 2) per robot
    start : sequence of k triples, optional

    Returns
    -------
    ndarray, float64, shape (N,)
    """
    model = _check_model(model)
    pols = team_policies(model, policies)
    joint = team_states(model, [(0, 0, 0)] * model.num_robots if start is None else start,
                        name="start")
    robots = _robot_chains(model, pols)
    flat = tuple(_section_of(model, r).state_index(*state) for r, state in enumerate(joint))
    if model.coupling == "independent" and model.topology == "line":
        try:  # by structure: the phase laws of each robot, no joint chain
            structure, laws, supports = _structured_inputs(robots, model, flat)
            return structured.average_ppd(structure, laws, supports)
        except ParameterError:
            pass  # too many phases or too wide a window: the sub-team chains below
    out = np.zeros(model.num_segments)  # segments nobody senses or enters keep ppd 0
    for columns, chain, ppd, _ in _sub_team_chains(model, robots, flat, "the average ppd"):
        if chain is not None:
            out[columns] = chain.frequencies() @ ppd
    return out


def _sub_team_chains(model: FenceModel, robots: list[_Robot], flat: tuple[int, ...], what: str
                     ) -> Iterator[tuple[IntArray, _Chain | None, FloatArray,
                                         NDArray[np.bool_]]]:
    """Segments grouped by their sub-team (the robots that can sense or occupy them).

    Yields ``(columns, chain, ppd, unoccupied)`` per group: the sub-team's chain from its part
    of ``flat`` and :func:`_chain_ppd` of the columns on it; ``chain`` is None (and the arrays
    empty) for segments nobody senses or enters. ``what`` names the computation in the size
    refusal.
    """
    sensers = _sensers(robots)
    occupiers = _occupiers(model)
    keys = [tuple(sorted(set(s) | set(o))) for s, o in zip(sensers, occupiers, strict=True)]
    for team, columns in _groups(keys).items():
        if not team:
            yield columns, None, np.zeros((0, 0)), np.zeros((0, 0), dtype=bool)
            continue
        sub = [robots[r] for r in team]
        _check_joint_size([robot.n for robot in sub], _outcome_count(len(sub), model.coupling),
                          len(columns), f"{what} of segments {columns.tolist()}")
        chain = _explore(sub, list(team), tuple(flat[r] for r in team), model.coupling)
        ppd, unoccupied = _chain_ppd(model, robots, chain, columns, sensers)
        yield columns, chain, ppd, unoccupied


def _value_by_segments(model: FenceModel, robots: list[_Robot], objective: Objective,
                       flat: tuple[int, ...]) -> float:
    """An objective that splits over segments (``strong``, ``blind`` and, with disjoint
    territories, ``weak``: :attr:`ObjectiveSpec.segment_split`), sub-team by sub-team."""
    spec = objective_spec(objective)
    best = math.inf
    weak_sum = 0.0
    for _, chain, ppd, unoccupied in _sub_team_chains(model, robots, flat,
                                                      f"the {objective} value"):
        if chain is None:  # nobody senses or enters these segments: ppd 0, never occupied
            best = min(best, 0.0)
            continue
        if spec.long_run is LongRun.WORST_RECURRENT:  # the worst recurrent strong value
            rec = chain.recurrent()
            values = np.where(unoccupied[rec], ppd[rec], np.inf)
            if values.size and np.isfinite(values).any():
                best = min(best, float(values.min()))
            continue
        freq = chain.frequencies()
        if spec.long_run is LongRun.BLIND:
            best = min(best, float((freq @ ppd).min()))
        else:  # the time-averaged weak value: a sum over segments
            weak_sum += float(freq @ np.where(unoccupied, ppd, 0.0).sum(axis=1))
    if spec.segment_split == "sum":
        free = model.num_segments - model.num_robots
        return weak_sum / free if free > 0 else EMPTY_VALUE
    return best if math.isfinite(best) else EMPTY_VALUE


def _chain_ppd(model: FenceModel, robots: list[_Robot], chain: _Chain, columns: IntArray,
               sensers: list[tuple[int, ...]]) -> tuple[FloatArray, NDArray[np.bool_]]:
    """ppd of ``columns`` and their occupancy at every reachable state of ``chain``.

    Each column's ppd comes from the product-space table of its sensers (a subset of the
    chain's robots), indexed by the projection of the chain's states.
    """
    states = chain.states  # (n, K), columns in chain.members order
    where = {r: i for i, r in enumerate(chain.members)}
    ppd = np.zeros((chain.codes.size, len(columns)))
    col_sensers = [sensers[int(j)] for j in columns]
    for group, local in _groups(col_sensers).items():
        if not group:
            continue
        table = _segment_ppd(robots, model, group, columns[local])
        code = states[:, [where[r] for r in group]] @ _strides([robots[r].n for r in group])
        ppd[:, local] = table[code]
    segments = np.stack([robots[r].segment[states[:, i]] for i, r in enumerate(chain.members)],
                        axis=1)  # (n, K)
    occupied = (segments[:, :, None] == columns[None, None, :]).any(axis=1)
    return ppd, ~occupied


def _value_on_team_chain(model: FenceModel, robots: list[_Robot], objective: Objective,
                         flat: tuple[int, ...]) -> float:
    """Any objective on the whole team's joint chain (``strong_avg``; ``weak`` with overlap)."""
    members = list(range(model.num_robots))
    _check_joint_size([robot.n for robot in robots],
                      _outcome_count(len(robots), model.coupling), 4,
                      f"the {objective} value")
    chain = _explore(robots, members, flat, model.coupling)
    sensers = _sensers(robots)
    n = chain.codes.size
    strong = np.full(n, np.inf)
    weak = np.zeros(n)
    blind = np.zeros(model.num_segments)
    freq = chain.frequencies()
    all_columns = np.arange(model.num_segments)
    # column groups one at a time keep the memory at a few arrays of n
    for _, local in _groups(sensers).items():
        columns = all_columns[local]
        ppd, unoccupied = _chain_ppd(model, robots, chain, columns, sensers)
        strong = np.minimum(strong, np.where(unoccupied, ppd, np.inf).min(axis=1))
        weak += np.where(unoccupied, ppd, 0.0).sum(axis=1)
        blind[columns] = freq @ ppd
    spec = objective_spec(objective)
    if spec.long_run is LongRun.BLIND:
        return float(blind.min())
    states = chain.states
    segments = np.stack([robots[r].segment[states[:, r]] for r in members], axis=1)
    ordered = np.sort(segments, axis=1)
    distinct = 1 + (np.diff(ordered, axis=1) != 0).sum(axis=1)
    free = model.num_segments - distinct
    strong = np.where(np.isfinite(strong), strong, EMPTY_VALUE)
    weak = np.where(free > 0, weak / np.maximum(free, 1), EMPTY_VALUE)
    return long_run_value(spec, strong, weak, chain.recurrent, lambda: freq)


def _ring_value(model: FenceModel, policy: FloatArray, objective: Objective,
                start: tuple[int, int, int]) -> float:
    """The ring with a sensing profile: one chain (the robots move in unison) whose miss
    factors are the whole team's; robot ``r`` occupies ``r * d + pos``."""
    return _lockstep_value(model, policy, objective, start)


def _lockstep_value(model: FenceModel, policy: FloatArray, objective: Objective,
                    start: tuple[int, int, int]) -> float:
    """A team whose robots keep one local state (the ring's unison; on the line a shared
    draw with one policy, one local start and territories of equal length): one chain whose
    miss factors are every robot's; robot ``r`` occupies its territory's ``a_r + pos``."""
    section = _section_of(model, 0)
    table = _robot_table(model, 0, policy, team=True)  # (n_states, N)
    chain = PolicyChain(section, policy, start)
    pos, _, _ = state_parts(np.arange(section.num_states), model.tau)
    occupied = np.zeros((section.num_states, model.num_segments), dtype=bool)
    for r in range(model.num_robots):
        occupied[np.arange(section.num_states), model.territories[r][0] + pos] = True
    free = (~occupied).sum(axis=1)  # robots of equal territories share their segment
    strong = np.where(free > 0, np.where(occupied, np.inf, table).min(axis=1), EMPTY_VALUE)
    weak = np.where(free > 0, np.where(occupied, 0.0, table).sum(axis=1) / np.maximum(free, 1),
                    EMPTY_VALUE)
    spec = objective_spec(objective)
    if spec.long_run is LongRun.BLIND:
        return float((chain.frequencies.ravel() @ table).min())
    return long_run_value(spec, strong, weak, lambda: chain.recurrent.ravel(),
                          lambda: chain.frequencies.ravel())


# ----------------------------------------------------------------------------- joint policies
def _line_only(model: FenceModel) -> None:
    if model.topology == "ring":
        raise ParameterError(
            "topology", "topology: joint policies are for the line (the ring's robots move in "
                        "unison)")


def joint_policy_ppd(model: FenceModel, joint_policy: ArrayLike | JointPolicyResult,
                     states: object) -> FloatArray:
    """ppd of every global segment from one joint state under a joint policy.

    A *joint policy* gives each robot a straight-probability that depends on the whole joint
    state (robots that see each other); given the joint state the robots draw independently
    (``model.coupling`` is not used). Computed by the one joint-policy evaluator,
    :func:`analytic.joint.joint_policy_ppd_at`.

    Parameters
    ----------
    model : FenceModel
        The line.
    joint_policy : JointPolicyResult or array_like
        Shape ``(n, k)`` over :func:`analytic.joint.joint_states` (from every robot at
        ``(0, 0, 0)``), or the product-space array ``(n_0, ..., n_{k-1}, k)``:
        ``[s_0, ..., s_{k-1}, r]`` is robot r's straight-probability in the joint state of flat
        states ``s_r`` (:func:`analytic.model.flat_state`; it matters only where robot r has a
        choice).
    states : sequence of k triples ``(pos, h, c)``

    Returns
    -------
    ndarray, float64, shape (N,)
    """
    model = _check_model(model)
    _line_only(model)
    team_states(model, states)  # the team's own checks and messages
    return joint_policy_ppd_at(model, joint_policy, states)


def joint_policy_value(model: FenceModel, joint_policy: ArrayLike | JointPolicyResult,
                       objective: Objective | str, start: object = None) -> float:
    """Long-run value of a joint policy (see :func:`joint_policy_ppd`) on the team's joint
    chain from ``start`` (default every robot at ``(0, 0, 0)``); the objectives of
    :func:`team_value`. The whole joint chain is used (a robot's move depends on every
    robot's state, so no sub-team is Markov on its own): the one joint-policy evaluator,
    :func:`analytic.joint.joint_policy_value`, on the line."""
    model = _check_model(model)
    _line_only(model)
    objective = team_objective(objective, "joint_policy_value")
    if start is not None:
        team_states(model, start, name="start")
    return joint_chain.joint_policy_value(model, joint_policy, objective, start)
