"""The joint chain of a team over every move a policy may make, and joint policies on it.

The exact evaluator of the team optimisers (:mod:`analytic.team_optimize`) and of *joint
policies* (each robot's straight-probability read from the whole joint state, independent
draws given it), shared with :mod:`analytic.team`; it imports nothing from either, so the
team modules depend on it one way.

A team's joint state is one flat robot state (:func:`analytic.model.flat_state`) per robot; a
*joint code* is their C-order index over the product space (robot 0 most significant). The
joint states a policy is defined on are those reachable from the start along every allowed
move (:func:`joint_states`), sorted by code, and a joint policy is an array ``(n, k)`` over
them (:class:`JointPolicyResult.straight`): the one encoding. The older product-space array
``(n_0, ..., n_{k-1}, k)`` is still accepted and read at those states (:func:`joint_table`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import splu

from analytic.errors import ParameterError
from analytic.model import (
    FenceModel,
    FloatArray,
    IntArray,
    SectionModel,
    as_policy,
    choice_states,
    flat_state,
    state_parts,
    successor_indices,
    turn_axis,
)
from analytic.objective_registry import LongRun, objective_spec
from analytic.objectives import Objective, team_objective

__all__ = ["MAX_JOINT_WORK", "JointPolicyResult", "TeamLayout", "closed_classes",
           "joint_policy_ppd", "joint_policy_ppd_at", "joint_policy_value", "joint_policy_values",
           "joint_states", "joint_table", "reachable_codes", "team_layout"]


def reachable_codes(start: int, successors: Callable[[IntArray], IntArray],
                    stop: Callable[[IntArray], bool] | None = None) -> IntArray:
    """The codes reachable from ``start``, sorted: the one breadth-first search of joint chains.

    Parameters
    ----------
    start : int
        The start code.
    successors : callable
        Codes of a frontier (sorted int array) -> the codes they lead to (any shape; repeats
        allowed). It may record the edges it sees (it is called once per frontier, in order).
    stop : callable, optional
        Called with the codes seen so far after each frontier; True ends the search there (a
        partial set) and it may raise instead.

    Returns
    -------
    ndarray, int64, sorted
    """
    seen = np.array([start], dtype=np.int64)
    frontier = seen
    while frontier.size:
        frontier = np.setdiff1d(np.unique(successors(frontier)), seen, assume_unique=True)
        seen = np.union1d(seen, frontier)
        if stop is not None and stop(seen):
            break
    return seen


def closed_classes(matrix: sp.spmatrix) -> list[IntArray]:
    """The closed classes of a chain: the strongly connected components that no edge of
    ``matrix`` (its transitions of positive probability) leaves, each as sorted state indices,
    in the order of scipy's component labels. The one computation of every joint chain's
    recurrent classes (:mod:`analytic.team`, :mod:`analytic.coordinated` and this module)."""
    count, labels = connected_components(matrix, directed=True, connection="strong")
    coo = matrix.tocoo()
    leaves = labels[coo.row] != labels[coo.col]
    is_open = np.zeros(count, dtype=bool)
    is_open[labels[coo.row[leaves]]] = True
    return [np.flatnonzero(labels == lab) for lab in range(count) if not is_open[lab]]


def product_sizes(model: FenceModel) -> tuple[int, ...]:
    """Flat states of each robot, ``2 * d_r * max(tau, 1)``: the product space's axes."""
    return tuple(2 * d * turn_axis(model.tau) for d in model.territory_lengths)


def check_product_policy(model: FenceModel, joint_policy: ArrayLike) -> FloatArray:
    """Validate a product-space joint policy; returns it as ``(prod n_r, k)`` by joint code.

    Raises
    ------
    ParameterError
        Naming ``joint_policy``: not an array of shape ``(n_0, ..., n_{k-1}, k)`` or not
        probabilities.
    """
    sizes = product_sizes(model)
    shape = (*sizes, model.num_robots)
    try:
        arr = np.asarray(joint_policy, dtype=np.float64)
    except (ValueError, TypeError):
        raise ParameterError(
            "joint_policy", f"joint_policy must be an array of shape {shape} of probabilities, "
                            f"got {joint_policy!r}") from None
    if arr.shape != shape:
        raise ParameterError(
            "joint_policy", f"joint_policy must have shape {shape} (each robot's flat state, "
                            f"then the robot), got shape {arr.shape}")
    bad = ~((arr >= 0.0) & (arr <= 1.0))
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ParameterError(
            "joint_policy", f"joint_policy must hold probabilities in [0, 1], got "
                            f"{float(arr[idx])!r} at {idx}")
    return np.ascontiguousarray(arr.reshape(-1, model.num_robots))


def joint_table(model: FenceModel, joint: _Joint,
                joint_policy: JointPolicyResult | ArrayLike) -> FloatArray:
    """A joint policy as the array ``(n, k)`` over ``joint``'s states, checked.

    Parameters
    ----------
    joint_policy : JointPolicyResult or array_like
        Shape ``(n, k)`` over the joint states (the one encoding), or the product-space array
        ``(n_0, ..., n_{k-1}, k)``, read at the joint states (an array of shape ``(n, k)`` is
        taken as the first: for one robot whose every state is reachable both are the same).

    Raises
    ------
    ParameterError
        Naming ``joint_policy``: another shape, or not probabilities.
    """
    k = joint.layout.num_robots
    if isinstance(joint_policy, JointPolicyResult):
        table = joint_policy.straight
    else:
        table = np.asarray(joint_policy, dtype=np.float64)
        if table.shape != (joint.n, k) and table.ndim == k + 1:
            codes = joint.states @ _strides([rb.n for rb in joint.robots])
            return check_product_policy(model, table)[codes]
    if table.shape != (joint.n, k) or not ((table >= 0) & (table <= 1)).all():
        raise ParameterError("joint_policy", f"joint_policy must be probabilities of shape "
                                             f"({joint.n}, {k}), got {table.shape}")
    return table


def _strides(sizes: Sequence[int]) -> IntArray:
    """C-order strides of joint codes over robots of ``sizes`` flat states."""
    strides = np.ones(len(sizes), dtype=np.int64)
    for i in range(len(sizes) - 2, -1, -1):
        strides[i] = strides[i + 1] * sizes[i + 1]
    return strides


#: most float64 entries of one differentiable evaluation (joint states x outcomes x segments
#: x t): autograd keeps every step of the recursion (160 MB)
MAX_JOINT_WORK = 20_000_000


Start = tuple[tuple[int, int, int], ...]


@dataclass(frozen=True)
class TeamLayout:
    """What the team optimisers read off a :class:`~analytic.model.FenceModel`.

    Attributes
    ----------
    num_segments, tau, t, topology : the fence
    territories : ((first, last), ...) global segments of each robot, inclusive
    sensing : ((offset, probability), ...) the sensing profile
    coupling : ``"coordinated"`` or ``"independent"``
    is_partition : the paper's layout (equal disjoint sections, profile ``{0: p_d}``)
    """

    num_segments: int
    tau: int
    t: int
    topology: str
    territories: tuple[tuple[int, int], ...]
    sensing: tuple[tuple[int, float], ...]
    coupling: str
    is_partition: bool

    @property
    def num_robots(self) -> int:
        return len(self.territories)

    @property
    def lengths(self) -> tuple[int, ...]:
        return tuple(b - a + 1 for a, b in self.territories)

    def section(self, robot: int) -> SectionModel:
        """The one-robot model of a territory (in-segment detection ``sensing[0]``)."""
        p_d = dict(self.sensing).get(0, 0.0)
        return SectionModel(self.lengths[robot], self.t, self.tau, p_d if p_d > 0 else 1.0,
                            self.topology)  # type: ignore[arg-type]


def team_layout(model: FenceModel) -> TeamLayout:
    """Read territories, sensing and coupling off a model (defaults where it has none)."""
    n, k = model.num_segments, model.num_robots
    territories = getattr(model, "territories", None)
    if territories is None:
        d = n // k
        territories = tuple((r * d, r * d + d - 1) for r in range(k))
    territories = tuple((int(a), int(b)) for a, b in territories)
    profile: Any = getattr(model, "sensing_profile", None)
    if profile is None:
        profile = {0: model.p_detect}
    sensing = tuple(sorted((int(o), float(p)) for o, p in dict(profile).items() if p > 0))
    coupling = str(getattr(model, "coupling", "coordinated"))
    partition = getattr(model, "is_partition", None)
    if partition is None:
        d = n // k
        partition = (territories == tuple((r * d, r * d + d - 1) for r in range(k))
                     and len(sensing) == 1 and sensing[0][0] == 0)
    return TeamLayout(n, model.tau, model.penetration_time, model.topology, territories,
                      sensing, coupling, bool(partition))


def _check_start(layout: TeamLayout, start: object) -> Start:
    k = layout.num_robots
    if start is None:
        return ((0, 0, 0),) * k
    if not isinstance(start, Sequence) or len(start) != k:
        raise ParameterError("start", f"start must hold one (pos, h, c) per robot ({k}), "
                                      f"got {start!r}")
    out = []
    for r, state in enumerate(start):
        if not isinstance(state, Sequence) or len(state) != 3:
            raise ParameterError("start", f"start[{r}] must be (pos, h, c), got {state!r}")
        pos, h, c = (int(x) for x in state)
        if not (0 <= pos < layout.lengths[r] and h in (0, 1)
                and 0 <= c < turn_axis(layout.tau)):
            raise ParameterError("start", f"start[{r}]={state!r} is not a state of robot {r} "
                                          f"(territory of {layout.lengths[r]} segments)")
        out.append((pos, h, c))
    return tuple(out)


def _policies(layout: TeamLayout, policies: object) -> tuple[FloatArray, ...]:
    """One validated (d_r, 2) array per robot (a single array or number is shared)."""
    k = layout.num_robots
    if isinstance(policies, list | tuple) and len(policies) == k and all(
            isinstance(p, np.ndarray | float | int) for p in policies):
        return tuple(as_policy(p, d, f"policies[{r}]")
                     for r, (p, d) in enumerate(zip(policies, layout.lengths, strict=True)))
    if len(set(layout.lengths)) != 1 and np.ndim(policies) != 0:  # type: ignore[arg-type]
        raise ParameterError("policies", f"territories of lengths {layout.lengths} need one "
                                         f"policy per robot, got one array")
    return tuple(as_policy(policies, d, "policies") for d in layout.lengths)  # type: ignore


def _no_policy() -> FloatArray:
    return np.zeros(0)


@dataclass
class _Robot:
    """One robot's chain as every joint computation needs it (flat states, :func:`flat_state`).

    The moves and sensing come from the robot's territory; ``threshold`` and ``table`` belong
    to one per-robot policy and are filled only by the evaluators of per-robot policies
    (:func:`analytic.team._robot_chains`); a chain of every allowed move leaves them empty.
    """

    d: int
    first: int                  # the territory's first global segment
    straight_next: IntArray
    turn_next: IntArray
    pos: IntArray
    h: IntArray
    choice: NDArray[np.bool_]   # (n,) free state with a real choice
    miss: FloatArray            # (n, N) per-step miss of every global segment
    threshold: FloatArray = field(default_factory=_no_policy)  # (n,) straight-probability
    table: FloatArray = field(default_factory=_no_policy)      # (n, N) single-robot ppd
    segment: IntArray = field(init=False, repr=False)          # (n,) global segment

    def __post_init__(self) -> None:
        self.segment = self.first + self.pos

    @property
    def n(self) -> int:
        """Number of flat states, ``2 * d * max(tau, 1)``."""
        return int(self.straight_next.size)


def _robot(layout: TeamLayout, r: int) -> _Robot:
    a, b = layout.territories[r]
    d = b - a + 1
    m = turn_axis(layout.tau)
    straight_next, turn_next = successor_indices(d, layout.tau, layout.topology)
    idx = np.arange(2 * d * m)
    pos, h, c = state_parts(idx, layout.tau)
    choice = (c == 0) & choice_states(d, layout.tau, layout.topology)[pos, h]
    n_seg = layout.num_segments
    delta = (np.arange(n_seg)[None, :] - (a + pos)[:, None]) * (1 - 2 * h)[:, None]
    if layout.topology == "ring":
        delta = np.mod(delta, n_seg)
        delta = np.where(delta > n_seg // 2, delta - n_seg, delta)
    miss = np.ones(delta.shape)
    for offset, probability in layout.sensing:
        miss[delta == offset] = 1.0 - probability
    return _Robot(d, a, straight_next, turn_next, pos, h, choice, miss)


@dataclass
class _Joint:
    """The joint states reachable from a start along every move any policy allows."""

    layout: TeamLayout
    robots: list[_Robot]
    states: IntArray        # (n, k) local state of each robot
    succ: IntArray          # (n, 2^k) joint successor for each set G (bit r: robot r straight)
    start: int
    miss: FloatArray        # (n, N) per-step joint miss (product over robots)
    unoccupied: NDArray[np.bool_]  # (n, N)
    in_g: NDArray[np.bool_] = field(repr=False)  # (2^k, k)

    @property
    def n(self) -> int:
        return int(self.states.shape[0])


def _joint(layout: TeamLayout, start: Start, allow_partial: bool = False) -> _Joint:
    """The joint chain from ``start``; refused (ParameterError) when the enumeration passes
    4 x :data:`MAX_JOINT_WORK` entries, unless ``allow_partial`` (then its states are a lower
    bound, for size estimates only)."""
    robots = [_robot(layout, r) for r in range(layout.num_robots)]
    k = len(robots)
    sizes = np.array([rb.straight_next.size for rb in robots], dtype=np.int64)
    strides = np.concatenate([np.cumprod(sizes[::-1])[::-1][1:], [1]]).astype(np.int64)
    in_g = np.array([[(g >> r) & 1 == 1 for r in range(k)] for g in range(2 ** k)])
    m = turn_axis(layout.tau)
    first = sum(flat_state(p, h, c, m) * int(strides[r]) for r, (p, h, c) in enumerate(start))

    def successors(codes: IntArray) -> IntArray:
        local = (codes[:, None] // strides[None, :]) % sizes[None, :]
        out = np.zeros((codes.size, 2 ** k), dtype=np.int64)
        for r, rb in enumerate(robots):
            nxt = np.where(in_g[None, :, r], rb.straight_next[local[:, r]][:, None],
                           rb.turn_next[local[:, r]][:, None])
            out += nxt * strides[r]
        return out

    def too_many(seen: IntArray) -> bool:
        if seen.size * 2 ** k * layout.num_segments * layout.t <= 4 * MAX_JOINT_WORK:
            return False
        if not allow_partial:
            raise ParameterError(
                "num_robots", f"num_robots: the joint chain of k={k} robots on territories "
                              f"{list(layout.territories)} has over {seen.size} reachable "
                              f"joint states, more than this module evaluates (about "
                              f"{4 * MAX_JOINT_WORK:.0e} float64 entries)")
        return True  # a lower bound is enough for an estimate

    codes = reachable_codes(first, successors, too_many)
    succ = np.searchsorted(codes, successors(codes))
    local = (codes[:, None] // strides[None, :]) % sizes[None, :]
    miss = np.ones((codes.size, layout.num_segments))
    occupied = np.zeros((codes.size, layout.num_segments), dtype=bool)
    rows = np.arange(codes.size)
    for r, rb in enumerate(robots):
        miss *= rb.miss[local[:, r]]
        occupied[rows, rb.first + rb.pos[local[:, r]]] = True
    start_index = int(np.searchsorted(codes, first))
    return _Joint(layout, robots, local, succ, start_index, miss, ~occupied, in_g)


def _check_work(joint: _Joint, what: str) -> None:
    layout = joint.layout
    work = joint.n * 2 ** layout.num_robots * layout.num_segments * layout.t
    if work > MAX_JOINT_WORK:
        raise ParameterError(
            "num_robots", f"num_robots: {what}: the joint chain of k={layout.num_robots} robots on "
                          f"territories {list(layout.territories)} has at least {joint.n} "
                          f"reachable joint states; one differentiable evaluation would hold "
                          f"about {work:.2e} float64 entries (states x 2^k outcomes x N x t), "
                          f"over the limit of {MAX_JOINT_WORK:.0e}; use a smaller team, "
                          f"shorter territories or a shorter penetration time")


def _straight_of(joint: _Joint, policies: Sequence[FloatArray]) -> FloatArray:
    """(n, k) straight-probability of each robot in each joint state (1 without a choice)."""
    out = np.ones((joint.n, len(joint.robots)))
    for r, rb in enumerate(joint.robots):
        s = joint.states[:, r]
        out[:, r] = np.where(rb.choice[s], policies[r][rb.pos[s], rb.h[s]], 1.0)
    return out


def _outcome_probabilities(q: FloatArray, in_g: NDArray[np.bool_], coupling: str) -> FloatArray:
    """(n, 2^k) probability that exactly the robots of G go straight (numpy, exact)."""
    if coupling == "coordinated":
        low = np.where(in_g[None], q[:, None, :], 1.0).min(axis=2)
        high = np.where(in_g[None], 0.0, q[:, None, :]).max(axis=2)
        return np.maximum(low - high, 0.0)
    return np.prod(np.where(in_g[None], q[:, None, :], 1.0 - q[:, None, :]), axis=2)


def _ppd(joint: _Joint, prob: FloatArray, rows: IntArray | None = None) -> FloatArray:
    """(n, N) exact joint ppd by the miss-product recursion (rows: states to keep, closed)."""
    succ = joint.succ
    miss = joint.miss
    if rows is not None:
        remap = np.full(joint.n, -1, dtype=np.int64)
        remap[rows] = np.arange(rows.size)
        succ, prob, miss = remap[succ[rows]], prob[rows], miss[rows]
        succ = np.where(prob > 0, succ, 0)
    g = miss.copy()
    for _ in range(joint.layout.t - 1):
        g = miss * np.einsum("ng,ngj->nj", prob, g[succ])
    return 1.0 - g


def _closed_frequencies(joint: _Joint, prob: FloatArray
                        ) -> tuple[IntArray, NDArray[np.bool_], FloatArray]:
    """Reachable states, which of them are recurrent, and exact long-run frequencies."""
    n = joint.n
    rows = np.repeat(np.arange(n), prob.shape[1])
    cols = joint.succ.ravel()
    keep = prob.ravel() > 0
    matrix = sp.csr_matrix((prob.ravel()[keep], (rows[keep], cols[keep])), shape=(n, n))
    # reachable from the start along the moves of positive probability (the one search)
    pattern = (matrix > 0).astype(np.int8).tocsr()
    reachable = reachable_codes(joint.start, lambda frontier: pattern[frontier].indices)
    sub = matrix[reachable][:, reachable].tocsr()
    comps = closed_classes(sub)
    owner = np.full(reachable.size, -1)
    for index, comp in enumerate(comps):
        owner[comp] = index
    closed = owner >= 0
    # long-run frequencies: each closed class's stationary law times its absorption probability
    freq = np.zeros(reachable.size)
    start_local = int(np.searchsorted(reachable, joint.start))
    transient = np.flatnonzero(~closed)
    absorb: dict[int, float] = {}
    if closed[start_local]:
        absorb[int(owner[start_local])] = 1.0
    else:
        t_index = np.full(reachable.size, -1)
        t_index[transient] = np.arange(transient.size)
        q_tt = sub[transient][:, transient]
        system = (sp.identity(transient.size, format="csc") - q_tt).tocsc()
        lu = splu(system)
        for index, comp in enumerate(comps):
            rhs = np.asarray(sub[transient][:, comp].sum(axis=1)).ravel()
            absorb[index] = float(lu.solve(rhs)[t_index[start_local]])
    for index, weight in absorb.items():
        members = comps[index]
        if weight <= 0:
            continue
        block = sub[members][:, members]
        size = members.size
        system = (block.T - sp.identity(size)).tolil()
        system[0, :] = np.ones(size)
        rhs = np.zeros(size)
        rhs[0] = 1.0
        pi = splu(system.tocsc()).solve(rhs) if size > 1 else np.ones(1)
        freq[members] = weight * np.clip(pi, 0.0, None)
    return reachable, closed, freq / freq.sum()


def _objective_value(joint: _Joint, prob: FloatArray, objective: Objective) -> float:
    return _objective_values(joint, prob, (objective,))[0]


def _objective_values(joint: _Joint, prob: FloatArray, objectives: Sequence[Objective]
                      ) -> list[float]:
    """The chain's value under each objective; its frequencies and ppd are solved once."""
    reachable, closed, freq = _closed_frequencies(joint, prob)
    ppd = _ppd(joint, prob, reachable)
    free = joint.unoccupied[reachable]
    strong = np.where(free, ppd, np.inf).min(axis=1)
    strong = np.where(np.isfinite(strong), strong, 1.0)  # every segment occupied
    values = []
    for objective in objectives:
        spec = objective_spec(objective)
        if spec.long_run is LongRun.BLIND:
            values.append(float((freq @ ppd).min()))
            continue
        if spec.strong:
            chosen = strong
        else:
            count = free.sum(axis=1)
            chosen = np.where(count > 0, (ppd * free).sum(axis=1) / np.maximum(count, 1), 1.0)
        if spec.long_run is LongRun.WORST_RECURRENT:
            values.append(float(chosen[closed].min()))
        else:
            values.append(float(freq @ chosen))
    return values


@dataclass(frozen=True)
class JointPolicyResult:
    """Result of :func:`optimize_joint_policy`.

    Attributes
    ----------
    states : ndarray, int64, shape (n, k, 3)
        The joint states the policy is defined on (every joint state reachable from the start
        along any move), each a ``(pos, h, c)`` per robot.
    straight : ndarray, float64, shape (n, k)
        Each robot's straight-probability in each joint state (1 where it has no choice).
    value : float, the exact team value
    objective : str
    per_robot_value : float
        The per-robot policies it started from, lifted to joint states, under independent
        draws (their value under the coordinated coupling may differ)
    source : str
    evaluations : int
    """

    states: IntArray
    straight: FloatArray
    value: float
    objective: str
    per_robot_value: float
    source: str
    evaluations: int
    tau: int = 1

    def dense(self, lengths: Sequence[int]) -> FloatArray:
        """The policy over the product space, the older encoding (:func:`joint_table`).

        Returns
        -------
        ndarray, float64, shape (n_0, ..., n_{k-1}, k)
            ``[s_0, ..., s_{k-1}, r]`` with flat robot states ``(pos * 2 + h) * max(tau, 1) + c``
            (``lengths``: the territories' d_r); 1 at joint states the policy does not cover
            (unreachable from its start).
        """
        m = turn_axis(self.tau)
        sizes = [2 * d * m for d in lengths]
        out = np.ones((*sizes, len(sizes)))
        flat = flat_state(self.states[:, :, 0], self.states[:, :, 1], self.states[:, :, 2], m)
        out[tuple(flat.T)] = self.straight
        return out


def joint_policy_value(model: FenceModel, joint_policy: JointPolicyResult | ArrayLike,
                       objective: str, start: object = None) -> float:
    """Exact team value of a joint policy (straight-probabilities per joint state and robot).

    ``joint_policy``: a :class:`JointPolicyResult`, an array (n, k) over the joint states of
    :func:`joint_states` for the same start, or the product-space array
    ``(n_0, ..., n_{k-1}, k)`` (:func:`joint_table`); draws are independent given the joint
    state.
    """
    objective = team_objective(objective, "joint_policy_value")
    joint, prob = _joint_policy_chain(model, joint_policy, start)
    return _objective_value(joint, prob, objective)


def joint_policy_values(model: FenceModel, joint_policy: JointPolicyResult | ArrayLike,
                        objectives: Sequence[str], start: object = None) -> dict[str, float]:
    """:func:`joint_policy_value` under several objectives, the joint chain solved once."""
    checked = [team_objective(objective, "joint_policy_values", "objectives")
               for objective in objectives]
    joint, prob = _joint_policy_chain(model, joint_policy, start)
    return dict(zip(checked, _objective_values(joint, prob, checked), strict=True))


def joint_policy_ppd(model: FenceModel, joint_policy: JointPolicyResult | ArrayLike,
                     start: object = None) -> FloatArray:
    """Exact ppd of every segment in every joint state under a joint policy.

    What a full-knowledge intruder facing a joint policy reads: row i is the probability that
    an intrusion starting at joint state i in each segment is detected (occupied segments
    included; the intruder does not choose them). Draws are independent given the joint state,
    as in :func:`joint_policy_value`.

    Parameters
    ----------
    joint_policy : JointPolicyResult or ndarray, shape (n, k) or (n_0, ..., n_{k-1}, k)
        Over the joint states of :func:`joint_states` for the same start (or over the product
        space, :func:`joint_table`).

    Returns
    -------
    ndarray, float64, shape (n, N)
    """
    joint, prob = _joint_policy_chain(model, joint_policy, start)
    return _ppd(joint, prob)


def _joint_policy_chain(model: FenceModel, joint_policy: JointPolicyResult | ArrayLike,
                        start: object) -> tuple[_Joint, FloatArray]:
    """The joint chain of a joint policy and its outcome probabilities (n, 2^k), checked."""
    layout = team_layout(model)
    joint = _joint(layout, _check_start(layout, start))
    q = _joint_q(joint, joint_table(model, joint, joint_policy))
    return joint, _outcome_probabilities(q, joint.in_g, "independent")


def _joint_q(joint: _Joint, table: FloatArray) -> FloatArray:
    q = table.copy()
    for r, rb in enumerate(joint.robots):
        q[~rb.choice[joint.states[:, r]], r] = 1.0
    return q


def joint_states(model: FenceModel, start: object = None) -> IntArray:
    """The joint states a joint policy is defined on: shape (n, k, 3), ``(pos, h, c)`` each."""
    layout = team_layout(model)
    return _joint_state_triples(_joint(layout, _check_start(layout, start)))


def _joint_state_triples(joint: _Joint) -> IntArray:
    m = turn_axis(joint.layout.tau)
    pos, h, c = state_parts(joint.states, m)
    return np.stack([pos, h, c], axis=2).astype(np.int64)



def joint_policy_ppd_at(model: FenceModel, joint_policy: JointPolicyResult | ArrayLike,
                        states: object) -> FloatArray:
    """ppd of every segment from one joint state ``states`` under a joint policy, shape (N,).

    A product-space policy (:func:`joint_table`) is read on the chain from ``states``; a
    policy ``(n, k)`` is over :func:`joint_states` from the default start, which must reach
    ``states``.
    """
    layout = team_layout(model)
    here = _check_start(layout, states)
    arr = None if isinstance(joint_policy, JointPolicyResult) else np.asarray(joint_policy)
    product = arr is not None and arr.ndim == layout.num_robots + 1
    joint = _joint(layout, here if product else _check_start(layout, None))
    table = joint_table(model, joint, joint_policy)
    prob = _outcome_probabilities(_joint_q(joint, table), joint.in_g, "independent")
    m = turn_axis(layout.tau)
    code = int(sum(flat_state(p, h, c, m) * int(s) for (p, h, c), s
                   in zip(here, _strides([rb.n for rb in joint.robots]), strict=True)))
    codes = joint.states @ _strides([rb.n for rb in joint.robots])
    row = int(np.searchsorted(codes, code))
    if row >= codes.size or codes[row] != code:
        raise ParameterError("states", f"states={states!r}: the joint policy's states (reachable "
                                       f"from every robot at (0, 0, 0)) do not include it")
    return np.array(_ppd(joint, prob)[row])
