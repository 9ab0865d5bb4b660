"""Long-run objectives of a patrol policy: recurrent states, long-run frequencies, values.

docs/model.md, "Objectives": for a policy and a robot state ``s`` the *strong value* is the smallest
ppd over the segments the robot does not occupy, the *weak value* their mean. A patrol runs from
a start state (default ``(0, 0, 0)``: position 0, heading +1, free). Three long-run objectives:

``"strong"``
    the minimum strong value over the *recurrent* states (a full-knowledge intruder that waits
    for the weakest state the patrol keeps returning to);
``"strong_avg"``
    the long-run (time-average) mean of the strong value (full knowledge, random arrival);
``"weak"``
    the long-run mean of the weak value (random intruder, random arrival);
``"blind"``
    the least long-run average ppd over all segments, ``min_j sum_s pi(s) ppd_j(s)`` (the blind
    intruder: it knows the policy, never sees the robot and is not bound to unoccupied
    segments);
``"patient"`` (with ``patience=H``, an integer >= 0)
    a full-knowledge intruder that arrives at a random moment and then waits at most H steps
    for a good moment: optimal stopping on the strong values, ``W_0 = m``, ``W_h(s) =
    min(m(s), sum_s' P(s, s') W_{h-1}(s'))`` (m the strong value), and the value is
    ``sum_s pi(s) W_H(s)``. H = 0 is ``"strong_avg"``; as H grows it falls to ``"strong"``
    (the intruder reaches the weakest state of the class it watches with probability 1).

With an explicit ``start`` the value is the one at that state instead (the paper's per-location
view of its Algorithm 3): the strong value for ``"strong"`` and ``"strong_avg"``, the weak value
for ``"weak"``, ``W_H`` at that state for ``"patient"`` (the intruder arrives there). The blind
intruder never sees the state, so for ``"blind"`` the ``start`` is only where the patrol starts:
its long-run frequencies are those from ``start``.

Recurrent states are those of the closed communicating classes reachable from the start in the
graph of positive-probability transitions. Long-run frequencies are Cesàro limits: each reachable
closed class contributes its (unique) stationary distribution weighted by the probability of
being absorbed into it; this is right also for periodic classes such as the deterministic sweep.
Stationary distributions are computed by the GTH algorithm (Grassmann, Taksar and Heyman, 1985),
which uses no subtraction and so stays accurate on nearly reducible chains (straight
probabilities of 1e-5 and below, as the optimiser produces).

Each objective is declared once, in :mod:`analytic.objective_registry`, by the pieces it is
computed from (which state value a strike is worth, how the long run aggregates it); the code
below reads those, never the name, so a registered objective is accepted everywhere.

:class:`PolicyChain` holds one policy of one model and computes its ppd table, closed classes,
long-run frequencies and values once, on first use; the functions below are thin wrappers.

A section of one segment (``d = 1``) leaves no segment unoccupied: an intruder can never enter,
so both values are defined as 1 (the empty minimum/mean read as "always detected").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.linalg import spsolve

from analytic.errors import ParameterError
from analytic.model import (
    FloatArray,
    SectionModel,
    as_policy,
    check_int,
    check_state,
    check_tau,
    check_topology,
    flat_state,
    state_straight_probabilities,
    successor_indices,
    transition_matrix,
)
from analytic.objective_registry import (
    LongRun,
    ObjectiveSpec,
    objective_spec,
    registered_objectives,
)
from analytic.ppd import check_table_size, ppd_of_model

#: the names of the built-in objectives of docs/model.md (each declared, with its
#: properties, in :mod:`analytic.objective_registry`; more can be registered there)
Objective = Literal["strong", "strong_avg", "weak", "blind", "patient"]
#: the objectives that need no parameter (a report can compute each of them for any policy)
OBJECTIVES: tuple[Objective, ...] = ("strong", "strong_avg", "weak", "blind")
#: the objective of the intruder with finite patience; it needs ``patience=H``
PATIENT: Objective = "patient"
#: every objective name :func:`check_objective` accepts
ALL_OBJECTIVES: tuple[Objective, ...] = (*OBJECTIVES, PATIENT)
#: value of a state that leaves no segment unoccupied (d = 1)
EMPTY_VALUE = 1.0
#: most states of a chain whose dense transition matrix the chain functions build (128 MiB)
CHAIN_STATES_LIMIT = 4096
#: largest patience H of the objective ``patient`` anywhere in the project (the analytic
#: functions, every command line, train.py's patient intruder): see :data:`PATIENCE_REASON`
MAX_PATIENCE = 10_000
#: why H is bounded, for the messages that refuse a larger one
PATIENCE_REASON = (
    "each step of patience is one more value iteration over every state (and one more row of "
    "the patient intruder's strike table), so work and memory grow with H (findp: 8 s at "
    "H = 10,000, past 40 s at 100,000); an intruder that waits without limit is the "
    "objective strong")

BoolArray = NDArray[np.bool_]


# ----------------------------------------------------------------------------- validation
def check_objective(objective: object) -> Objective:
    """Return the name of a registered objective, else raise ``ParameterError``.

    Every built-in name (:data:`ALL_OBJECTIVES`) and every name added by
    :func:`analytic.objective_registry.register_objective` is accepted; the evaluators read
    its properties with :func:`analytic.objective_registry.objective_spec`.
    """
    return objective_spec(objective).name  # type: ignore[return-value]


def team_objective(objective: object, function: str, name: str = "objective") -> Objective:
    """The name of an objective the team evaluators compute, else a ``ParameterError``.

    Parameters
    ----------
    objective : object
        The name (or spec) a caller passed.
    function : str
        The function asking, for the message.
    name : str
        The argument to name in the refusal (``"objectives"`` for a list of them).

    Raises
    ------
    ParameterError
        Naming ``objective`` for an unregistered name, and ``name`` for an objective the
        teams do not have (:attr:`ObjectiveSpec.for_teams`: optimal stopping on the joint
        chain does not decompose along the fence).
    """
    spec = objective_spec(objective)
    if spec.for_teams:
        return spec.name  # type: ignore[return-value]
    names = [f"{n!r}" for n in registered_objectives() if objective_spec(n).for_teams]
    listed = f"{', '.join(names[:-1])} and {names[-1]}" if len(names) > 1 else names[0]
    if name == "objective":
        raise ParameterError(
            name, f"objective={spec.name!r}: {function} computes {listed} (the {spec.name} "
                  f"intruder is not available for teams)")
    raise ParameterError(
        name, f"{name}: {spec.name!r} is not available for teams (team values are {listed})")


def long_run_value(spec: ObjectiveSpec, strong: FloatArray, weak: FloatArray,
                   recurrent: Callable[[], NDArray[np.bool_] | NDArray[np.int64]],
                   frequencies: Callable[[], FloatArray]) -> float:
    """A chain's long-run value from its state values, for an objective that sees the state.

    Parameters
    ----------
    spec : ObjectiveSpec
        Aggregation :attr:`LongRun.WORST_RECURRENT` or :attr:`LongRun.AVERAGE` (the blind
        one needs the segments' average ppd, the stopping one a patience: their callers
        compute them).
    strong, weak : ndarray, shape (n,)
        The strong and weak value of every state of the chain.
    recurrent : callable
        Returns the recurrent states (a mask or indices); called only when needed.
    frequencies : callable
        Returns the long-run frequencies, shape (n,); called only when needed.

    Returns
    -------
    float
        ``values[recurrent].min()`` or ``frequencies @ values``.
    """
    values = strong if spec.strong else weak
    if spec.long_run is LongRun.WORST_RECURRENT:
        return float(values[recurrent()].min())
    if spec.long_run is LongRun.AVERAGE:
        return float(frequencies() @ values)
    raise ParameterError("objective", f"objective={spec.name!r}: its aggregation "
                                      f"{spec.long_run.value!r} is not a reduction of state "
                                      f"values alone")


def check_patience(objective: Objective | str | ObjectiveSpec, patience: object) -> int | None:
    """The patience of an objective: an int >= 0 for ``"patient"`` (an objective that takes a
    patience), None for the others.

    Raises
    ------
    ParameterError
        Naming ``patience``: missing for ``"patient"``, given for another objective, or not an
        integer >= 0.
    """
    spec = objective_spec(objective)
    if not spec.takes_patience:
        if patience is not None:
            raise ParameterError(
                "patience", f"patience={patience!r} is only for the objective 'patient', "
                            f"not {spec.name!r}")
        return None
    if patience is None:
        raise ParameterError("patience", f"the objective {spec.name!r} needs patience=H "
                                         f"(an integer >= 0: the steps the intruder may wait)")
    if isinstance(patience, float | np.floating) and not float(patience).is_integer():
        raise ParameterError("patience", f"patience must be an integer >= 0, got {patience!r}")
    return check_patience_bound(check_int("patience", patience, 0))


def check_patience_bound(patience: int, name: str = "patience") -> int:
    """``patience`` if it is at most :data:`MAX_PATIENCE`, else a ParameterError on ``name``
    that gives :data:`PATIENCE_REASON`."""
    if patience > MAX_PATIENCE:
        raise ParameterError(name, f"{name} must be <= {MAX_PATIENCE}, got {patience}: "
                                   f"{PATIENCE_REASON}")
    return patience


def check_chain_size(model: SectionModel) -> None:
    """Refuse chains over :data:`CHAIN_STATES_LIMIT` states (ParameterError on ``d``)."""
    if model.num_states > CHAIN_STATES_LIMIT:
        raise ParameterError(
            "d", f"d={model.d}: the chain has {model.num_states} states; its dense transition "
                 f"matrix would take {8 * model.num_states ** 2 / 2 ** 20:.0f} MiB, over the "
                 f"limit of {CHAIN_STATES_LIMIT} states")


def _check_chain_args(d: object, tau: object, topology: object, start: object
                      ) -> tuple[int, int, str, tuple[int, int, int]]:
    d_int = check_int("d", d)
    tau_int = check_tau(tau, d_int)
    topo = check_topology(topology)
    state = (0, 0, 0) if start is None else check_state("start", start, d_int, tau_int)
    return d_int, tau_int, topo, state


# ----------------------------------------------------------------------------- the chain
def _edges(d: int, tau: int, policy: FloatArray, topology: str
           ) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray]:
    """Successors and straight-probability of every flat state (1 where there is no choice)."""
    straight_next, turn_next = successor_indices(d, tau, topology)
    p_straight = state_straight_probabilities(d, tau, policy)
    # A forced turn has both successors equal; its probability mass is 1 either way.
    return straight_next, turn_next, p_straight


def _adjacency(straight_next: NDArray[np.int64], turn_next: NDArray[np.int64],
               p_straight: FloatArray) -> list[list[int]]:
    """Positive-probability successors of every state (out-degree 1 or 2)."""
    out: list[list[int]] = []
    for s in range(straight_next.size):
        succ: list[int] = []
        if p_straight[s] > 0.0:
            succ.append(int(straight_next[s]))
        if p_straight[s] < 1.0 and int(turn_next[s]) not in succ:
            succ.append(int(turn_next[s]))
        out.append(succ)
    return out


def _reachable(adjacency: list[list[int]], start: int) -> list[int]:
    seen = {start}
    stack = [start]
    while stack:
        s = stack.pop()
        for nxt in adjacency[s]:
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    return sorted(seen)


def _strong_components(adjacency: list[list[int]], nodes: list[int]) -> list[list[int]]:
    """Tarjan's strongly connected components of the subgraph on ``nodes`` (iterative)."""
    index_of: dict[int, int] = {}
    low: dict[int, int] = {}
    on_stack: set[int] = set()
    stack: list[int] = []
    components: list[list[int]] = []
    counter = 0
    for root in nodes:
        if root in index_of:
            continue
        work: list[tuple[int, int]] = [(root, 0)]
        while work:
            v, child = work.pop()
            if child == 0:
                index_of[v] = low[v] = counter
                counter += 1
                stack.append(v)
                on_stack.add(v)
            recurse = False
            succ = adjacency[v]
            while child < len(succ):
                w = succ[child]
                child += 1
                if w not in index_of:
                    work.append((v, child))
                    work.append((w, 0))
                    recurse = True
                    break
                if w in on_stack:
                    low[v] = min(low[v], index_of[w])
            if recurse:
                continue
            if low[v] == index_of[v]:
                comp: list[int] = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                components.append(sorted(comp))
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[v])
    return components


def _closed_classes(adjacency: list[list[int]], start: int) -> tuple[list[int], list[list[int]]]:
    """Reachable states and the closed classes among them."""
    reachable = _reachable(adjacency, start)
    closed = []
    for comp in _strong_components(adjacency, reachable):
        members = set(comp)
        if all(w in members for v in comp for w in adjacency[v]):
            closed.append(comp)
    return reachable, closed


def stationary_distribution(matrix: ArrayLike) -> FloatArray:
    """Stationary distribution of an irreducible (possibly periodic) stochastic matrix, by GTH.

    The Grassmann-Taksar-Heyman algorithm: Gaussian elimination written with sums of
    non-negative numbers only (the pivot is the row sum off the diagonal, not ``1 - p_kk``), so
    the relative error of every entry stays at rounding level however close to reducible the
    chain is. O(n^3) work.

    Parameters
    ----------
    matrix : array_like, shape (..., n, n)
        Row-stochastic and irreducible; leading axes are a batch of matrices.

    Returns
    -------
    ndarray, float64, shape (..., n)
        Non-negative, summing to 1.
    """
    a = np.array(matrix, dtype=np.float64, copy=True)
    if a.ndim < 2 or a.shape[-1] != a.shape[-2]:
        raise ValueError(f"matrix must be square, got shape {a.shape}")
    n = a.shape[-1]
    for k in range(n - 1, 0, -1):
        scale = a[..., k, :k].sum(axis=-1)
        if not np.all(scale > 0.0):
            raise ValueError(f"matrix must be irreducible: state {k} has no path back")
        a[..., :k, k] /= scale[..., None]
        a[..., :k, :k] += a[..., :k, k, None] * a[..., None, k, :k]
    pi = np.zeros(a.shape[:-1])
    pi[..., 0] = 1.0
    for k in range(1, n):
        pi[..., k] = np.einsum("...i,...i->...", pi[..., :k], a[..., :k, k])
    result: FloatArray = pi / pi.sum(axis=-1, keepdims=True)
    return result


def sparse_stationary_distribution(block: sp.spmatrix, dense_limit: int) -> FloatArray:
    """Stationary distribution of an irreducible (possibly periodic) sparse stochastic matrix.

    Up to ``dense_limit`` states by GTH (:func:`stationary_distribution`, no subtraction);
    above, by a sparse direct solve of ``pi (I - P) = 0`` with ``pi_0 = 1``: for an irreducible
    chain the other ``n - 1`` balance equations are a non-singular M-matrix system that stays
    as sparse as P (no dense normalisation row, which would fill the factors in).

    Parameters
    ----------
    block : scipy sparse matrix, shape (n, n)
        Row-stochastic and irreducible.
    dense_limit : int
        Most states solved densely.

    Returns
    -------
    ndarray, float64, shape (n,)
    """
    n = block.shape[0]
    if n <= dense_limit:
        return stationary_distribution(block.toarray())
    system = (sp.identity(n, format="csr") - block).T.tocsc()
    rhs = -system[1:, 0].toarray().ravel()
    pi = np.concatenate([[1.0], np.asarray(spsolve(system[1:, 1:], rhs))])
    pi = np.clip(pi, 0.0, None)
    result: FloatArray = pi / pi.sum()
    return result


def stationary_on_classes(matrix: ArrayLike, members: ArrayLike) -> FloatArray:
    """Stationary distributions of a batch of chains, each on one closed class, by GTH.

    Parameters
    ----------
    matrix : array_like, shape (B, n, n)
        Row-stochastic matrices.
    members : array_like of bool, shape (B, n)
        For each matrix, a closed irreducible class (no probability leaves it).

    Returns
    -------
    ndarray, float64, shape (B, n)
        Zero off the class; on it the stationary distribution of the class, by
        :func:`stationary_distribution`.

    Notes
    -----
    The class of each chain is moved to the front and every state off it is sent to the
    class's first state; the chain stays closed on the class, so GTH eliminates the states off
    it without touching the class's numbers and gives them zero mass.
    """
    a = np.asarray(matrix, dtype=np.float64)
    inside = np.asarray(members, dtype=bool)
    if a.ndim != 3 or a.shape[1] != a.shape[2] or inside.shape != a.shape[:2]:
        raise ValueError(f"matrix must be (B, n, n) and members (B, n), got {a.shape} and "
                         f"{inside.shape}")
    if not np.all(inside.any(axis=1)):
        raise ValueError("members: every chain needs a non-empty class")
    order = np.argsort(~inside, axis=1, kind="stable")  # class first, in index order
    rows = np.take_along_axis(a, order[:, :, None], axis=1)
    permuted = np.take_along_axis(rows, order[:, None, :], axis=2)
    outside = ~np.take_along_axis(inside, order, axis=1)
    redirect = np.zeros_like(permuted[0])
    redirect[:, 0] = 1.0
    permuted = np.where(outside[:, :, None], redirect[None], permuted)
    pi_sorted = stationary_distribution(permuted)
    pi = np.zeros_like(pi_sorted)
    np.put_along_axis(pi, order, pi_sorted, axis=1)
    result: FloatArray = np.where(inside, pi, 0.0)
    return result


def _chain_from(d: int, tau: int, policy: FloatArray, topology: str,
                start: tuple[int, int, int]
                ) -> tuple[tuple[NDArray[np.int64], NDArray[np.int64], FloatArray], int,
                           list[int], list[list[int]]]:
    """The chain of a validated policy seen from ``start``.

    Returns its :func:`_edges`, the flat index of ``start``, the states reachable from it and
    the closed classes among them (:func:`_closed_classes`).
    """
    edges = _edges(d, tau, policy, topology)
    start_index = flat_state(start[0], start[1], start[2], tau)
    reachable, closed = _closed_classes(_adjacency(*edges), start_index)
    return edges, start_index, reachable, closed


def reachable_closed_classes(d: int, tau: int, policy: FloatArray, topology: str,
                             start: tuple[int, int, int] = (0, 0, 0)) -> list[NDArray[np.int64]]:
    """Closed classes (flat state indices, sorted) reachable from ``start``; inputs pre-validated.

    Parameters
    ----------
    policy : ndarray, shape (d, 2)
        A validated policy.

    Returns
    -------
    list of int arrays, one per closed class (at least one).
    """
    _, _, _, closed = _chain_from(d, tau, policy, topology, start)
    return [np.asarray(comp, dtype=np.int64) for comp in closed]


def _frequencies(d: int, tau: int, policy: FloatArray, topology: str,
                 start: tuple[int, int, int]) -> FloatArray:
    """Flat long-run (Cesàro) frequencies of a validated policy from ``start``."""
    _, start_index, reachable, closed = _chain_from(d, tau, policy, topology, start)
    matrix = transition_matrix(d, tau, policy, topology)
    n = matrix.shape[0]
    in_closed = np.zeros(n, dtype=bool)
    for comp in closed:
        in_closed[comp] = True
    transient = [s for s in reachable if not in_closed[s]]
    weights = np.zeros(len(closed))
    if len(closed) == 1:
        weights[0] = 1.0  # one class reachable: it absorbs everything
    else:
        # Absorption probabilities a_C(s) solve (I - Q) a_C = R_C on the transient states.
        trans = np.asarray(transient)
        q_block = matrix[np.ix_(trans, trans)]
        r_block = np.stack([matrix[np.ix_(trans, np.asarray(comp))].sum(axis=1)
                            for comp in closed], axis=1)
        absorb = np.linalg.solve(np.eye(trans.size) - q_block, r_block)
        row = int(np.searchsorted(trans, start_index))
        weights = np.clip(absorb[row], 0.0, None)
        weights /= weights.sum()
    freq = np.zeros(n)
    for weight, comp in zip(weights, closed, strict=True):
        members = np.asarray(comp)
        freq[members] += weight * stationary_distribution(matrix[np.ix_(members, members)])
    return freq


# ----------------------------------------------------------------------------- the policy chain
@dataclass(frozen=True)
class PolicyChain:
    """One policy of one section model, with everything the objectives need, computed once.

    Each attribute below is computed on first use and kept, so a report or an optimiser that
    asks for several objectives of one policy builds its ppd table and solves its chain once.

    Parameters
    ----------
    model : SectionModel
    straight : float or array_like, shape (d, 2)
        The policy (validated; stored as a float64 array (d, 2)).
    start : (pos, h, c)
        Where the patrol starts; default ``(0, 0, 0)``.

    Attributes
    ----------
    table : ndarray (d, 2, m, d), ``m = max(tau, 1)``
        The ppd table (:func:`analytic.ppd.ppd_table`).
    closed_classes : list of int arrays
        Closed classes reachable from ``start`` (flat state indices).
    recurrent : bool ndarray (d, 2, m)
    frequencies : ndarray (d, 2, m)
        Long-run (Cesàro) frequencies from ``start``.
    state_values : (strong, weak), each ndarray (d, 2, m)
    average_ppd : ndarray (d,)
        ``sum_s pi(s) ppd_j(s)`` for every segment j.
    """

    model: SectionModel
    straight: FloatArray
    start: tuple[int, int, int] = (0, 0, 0)
    _cache: dict[str, object] = field(default_factory=dict, init=False, repr=False,
                                      compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.model, SectionModel):
            raise ParameterError("model", f"model must be a SectionModel, got {self.model!r}")
        object.__setattr__(self, "straight", as_policy(self.straight, self.model.d))
        object.__setattr__(self, "start",
                           check_state("start", self.start, self.model.d, self.model.tau))

    @cached_property
    def table(self) -> FloatArray:
        check_table_size(self.model)
        return ppd_of_model(self.model, self.straight)

    @cached_property
    def closed_classes(self) -> list[NDArray[np.int64]]:
        m = self.model
        _, _, _, closed = _chain_from(m.d, m.tau, self.straight, m.topology, self.start)
        return [np.asarray(comp, dtype=np.int64) for comp in closed]

    @cached_property
    def recurrent(self) -> BoolArray:
        mask = np.zeros(self.model.num_states, dtype=bool)
        for comp in self.closed_classes:
            mask[comp] = True
        return mask.reshape(self.model.d, 2, self.model.turn_axis)

    @cached_property
    def frequencies(self) -> FloatArray:
        m = self.model
        check_chain_size(m)
        flat = _frequencies(m.d, m.tau, self.straight, m.topology, self.start)
        return flat.reshape(m.d, 2, m.turn_axis)

    @cached_property
    def state_values(self) -> tuple[FloatArray, FloatArray]:
        return state_values(self.table)

    @cached_property
    def average_ppd(self) -> FloatArray:
        return average_ppd(self.frequencies, self.table)

    def patient_values(self, patience: int, objective: Objective | str | ObjectiveSpec = PATIENT
                       ) -> FloatArray:
        """``W_H`` of every state (:func:`stopping_values`), shape (d, 2, m); cached per H.

        The stopping runs on the state values of ``objective`` (the strong values for
        ``"patient"``)."""
        patience = check_patience_bound(check_int("patience", patience, 0))
        spec = objective_spec(objective)
        key = f"{spec.name}:{patience}"
        cached = self._cache.get(key)
        if cached is None:
            m = self.model
            straight_next, turn_next, p_straight = _edges(m.d, m.tau, self.straight,
                                                          m.topology)
            values = self._values(spec)
            cached = stopping_values(values.ravel(), straight_next, turn_next, p_straight,
                                     patience).reshape(values.shape)
            self._cache[key] = cached
        return cached  # type: ignore[return-value]

    def value(self, objective: Objective | str | ObjectiveSpec,
              at: tuple[int, int, int] | None = None, *, patience: int | None = None) -> float:
        """The policy's value under an objective of docs/model.md.

        Parameters
        ----------
        objective : {"strong", "strong_avg", "weak", "blind", "patient"}
        at : (pos, h, c), optional
            The per-location view: the strong value (``"strong"``, ``"strong_avg"``), the
            weak value (``"weak"``) or ``W_H`` (``"patient"``) at this state. Not for
            ``"blind"``, whose intruder does not see the state (give the chain a ``start``
            instead).
        patience : int, optional
            H >= 0; required for ``"patient"``, refused for the others.
        """
        spec = objective_spec(objective)
        patience = check_patience(spec, patience)
        if spec.takes_patience:
            assert patience is not None  # check_patience
            values = self.patient_values(patience, spec)
            if at is not None:
                return float(values[check_state("at", at, self.model.d, self.model.tau)])
            return float(np.sum(self.frequencies * values))
        if at is not None:
            if not spec.sees_state:
                raise ParameterError(
                    "at", f"at: the {spec.name} intruder does not see the state; give the "
                          f"chain a start instead")
            state = check_state("at", at, self.model.d, self.model.tau)
            return float(self._values(spec)[state])
        if spec.long_run is LongRun.BLIND:
            return float(self.average_ppd.min())
        values = self._values(spec)
        if spec.long_run is LongRun.WORST_RECURRENT:
            return float(values[self.recurrent].min())
        return float(np.sum(self.frequencies * values))

    def _values(self, spec: ObjectiveSpec) -> FloatArray:
        """The state values (d, 2, m) an objective strikes by: strong or weak."""
        strong, weak = self.state_values
        return strong if spec.strong else weak


# ----------------------------------------------------------------------------- public API
def recurrent_states(d: int, tau: int = 1, straight: ArrayLike = 0.5, topology: str = "line",
                     start: tuple[int, int, int] | None = None) -> BoolArray:
    """States of the closed classes reachable from ``start`` under a policy.

    Parameters
    ----------
    d : int
        Segments per section, >= 1 (>= 2 when ``tau = 0``).
    tau : int
        Turn cost in steps, >= 0 (0: free turns).
    straight : float or array_like, shape (d, 2)
        Straight-probability of every free state (a scalar: the constant policy).
    topology : {"line", "ring"}
    start : (pos, h, c), optional
        Start state; default ``(0, 0, 0)``.

    Returns
    -------
    ndarray of bool, shape (d, 2, max(tau, 1))
        True for every recurrent state reachable from ``start``.
    """
    d, tau, topology, state = _check_chain_args(d, tau, topology, start)
    chain = PolicyChain(SectionModel(d, 1, tau, 1.0, topology),  # type: ignore[arg-type]
                        as_policy(straight, d), state)
    return chain.recurrent


def long_run_frequencies(d: int, tau: int = 1, straight: ArrayLike = 0.5,
                         topology: str = "line",
                         start: tuple[int, int, int] | None = None) -> FloatArray:
    """Time-average (Cesàro) state frequencies of the patrol started at ``start``.

    Each closed class reachable from ``start`` contributes its stationary distribution (GTH),
    weighted by the probability that the chain is absorbed into it. Periodic classes (the
    deterministic sweep) are handled: their stationary distribution is the time average.

    Parameters
    ----------
    d, tau, straight, topology, start
        As in :func:`recurrent_states`.

    Returns
    -------
    ndarray, float64, shape (d, 2, max(tau, 1))
        Non-negative, summing to 1; zero on transient and unreachable states.

    Raises
    ------
    ParameterError
        For bad input, and for chains over :data:`CHAIN_STATES_LIMIT` states.
    """
    d, tau, topology, state = _check_chain_args(d, tau, topology, start)
    chain = PolicyChain(SectionModel(d, 1, tau, 1.0, topology),  # type: ignore[arg-type]
                        as_policy(straight, d), state)
    return chain.frequencies


def state_values(table: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Strong and weak value of every state from a ppd table.

    Parameters
    ----------
    table : array_like, shape (..., d, 2, m, d)
        ``[pos, h, c, j]`` = ppd of segment j from start state (pos, h, c), as
        :func:`analytic.ppd.ppd_table` returns (``m = max(tau, 1)``); leading axes (e.g. a
        batch of policies) are kept.

    Returns
    -------
    strong, weak : ndarray, float64, shape (..., d, 2, m)
        Minimum / mean of ppd over the unoccupied segments ``j != pos``. With ``d = 1`` there is
        none; both are then :data:`EMPTY_VALUE` (= 1: no intruder can enter).
    """
    arr = np.asarray(table, dtype=np.float64)
    if (arr.ndim < 4 or arr.shape[-3] != 2 or arr.shape[-1] != arr.shape[-4]
            or arr.shape[-4] < 1):
        raise ValueError(f"table must have shape (d, 2, tau, d), got shape {arr.shape}")
    d = arr.shape[-1]
    if d == 1:
        ones = np.full(arr.shape[:-1], EMPTY_VALUE)
        return ones, ones.copy()
    occupied = np.eye(d, dtype=bool)[:, None, None, :]  # [pos, ., ., j]: j == pos
    strong = np.where(occupied, np.inf, arr).min(axis=-1)
    weak = np.where(occupied, 0.0, arr).sum(axis=-1) / (d - 1)
    return strong, weak


def average_ppd(frequencies: ArrayLike, table: ArrayLike) -> FloatArray:
    """Long-run average ppd of every segment, ``a_j = sum_s pi(s) ppd_j(s)``.

    Parameters
    ----------
    frequencies : array_like, shape (d, 2, m)
        State frequencies, e.g. :func:`long_run_frequencies`.
    table : array_like, shape (d, 2, m, d)
        A ppd table (:func:`analytic.ppd.ppd_table`) of the same policy.

    Returns
    -------
    ndarray, float64, shape (d,)
    """
    freq = np.asarray(frequencies, dtype=np.float64)
    arr = np.asarray(table, dtype=np.float64)
    if arr.ndim != 4 or freq.shape != arr.shape[:3]:
        raise ValueError(f"frequencies must have shape (d, 2, tau) matching table (d, 2, tau, d), "
                         f"got {freq.shape} and {arr.shape}")
    return np.tensordot(freq, arr, axes=3)


def stopping_values(strong: ArrayLike, straight_next: ArrayLike, turn_next: ArrayLike,
                    p_straight: ArrayLike, patience: int, *, history: bool = False
                    ) -> FloatArray:
    """Optimal-stopping values of an intruder that may wait up to ``patience`` steps.

    ``W_0 = m`` and ``W_h(s) = min(m(s), p(s) W_{h-1}(straight(s)) + (1 - p(s))
    W_{h-1}(turn(s)))``: with h steps of patience left, strike now (value m(s), the strong value)
    or watch one more step. The iteration stops early at an exact fixed point (then every larger
    h gives the same values).

    Parameters
    ----------
    strong : array_like, shape (..., n)
        Strong value m of every flat state; leading axes are a batch of policies.
    straight_next, turn_next : array_like of int, shape (n,)
        Flat successor after going straight / turning (:func:`analytic.model.successor_indices`).
    p_straight : array_like, shape (..., n)
        Probability of the straight successor (1 mid-turn; where both coincide it does not
        matter).
    patience : int
        H >= 0.
    history : bool
        Return every ``W_h``, h = 0..H, instead of ``W_H`` only.

    Returns
    -------
    ndarray, float64, shape (..., n), or (H + 1, ..., n) with ``history``
    """
    m = np.asarray(strong, dtype=np.float64)
    sn = np.asarray(straight_next, dtype=np.int64)
    tn = np.asarray(turn_next, dtype=np.int64)
    p = np.asarray(p_straight, dtype=np.float64)
    patience = check_patience_bound(check_int("patience", patience, 0))
    w = m.copy()
    out = [w] if history else []
    for h in range(patience):
        nxt = np.minimum(m, p * w[..., sn] + (1.0 - p) * w[..., tn])
        if np.array_equal(nxt, w):  # a fixed point: W_h = W_{h-1} for every larger h
            if history:
                out.extend([w] * (patience - h))
            break
        w = nxt
        if history:
            out.append(w)
    if history:
        return np.stack(out)
    return w


def policy_value(d: int, t: int, tau: int, p_d: float, straight: ArrayLike, objective: str,
                 topology: str = "line", start: tuple[int, int, int] | None = None, *,
                 patience: int | None = None) -> float:
    """Value of a policy under one of the objectives of docs/model.md.

    Parameters
    ----------
    d, t : int
        Segments per section (>= 2 when ``tau = 0``), penetration time (each >= 1).
    tau : int
        Turn cost, >= 0 (0: free turns).
    p_d : float
        Detection probability per step, in (0, 1].
    straight : float or array_like, shape (d, 2)
        The policy.
    objective : {"strong", "strong_avg", "weak", "blind", "patient"}
    topology : {"line", "ring"}
    start : (pos, h, c), optional
        None: the long-run objective of the patrol started at ``(0, 0, 0)``. A state: the value
        at that state (strong value for ``"strong"``/``"strong_avg"``, weak value for
        ``"weak"``, ``W_H`` for ``"patient"``); for ``"blind"`` the long-run value of the
        patrol started there.
    patience : int, optional
        H >= 0, the steps the intruder of ``"patient"`` may wait; required for ``"patient"``
        and refused for every other objective.

    Returns
    -------
    float
    """
    model = SectionModel(d, t, tau, p_d, check_topology(topology))
    objective = check_objective(objective)
    check_patience(objective, patience)
    return model_value(model, straight, objective, start, patience=patience)


def model_value(model: SectionModel, straight: ArrayLike,
                objective: Objective | str | ObjectiveSpec,
                start: tuple[int, int, int] | None = None, *,
                patience: int | None = None) -> float:
    """:func:`policy_value` for a model object (the internal entry point)."""
    spec = objective_spec(objective)
    patience = check_patience(spec, patience)
    state = None if start is None else check_state("start", start, model.d, model.tau)
    straight = as_policy(straight, model.d)
    if not spec.sees_state:  # the start is only where the patrol starts
        return PolicyChain(model, straight, (0, 0, 0) if state is None else state).value(spec)
    return PolicyChain(model, straight).value(spec, state, patience=patience)
