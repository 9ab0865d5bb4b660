"""Optimising a team whose robots share segments: FindP per robot, per-robot and joint policies.

docs/model.md, "Segments watched by several robots": with overlapping territories or sensing
beyond the robot's own segment, the ppd of a segment depends on several robots, and the team's
objective lives on the *joint* chain. This module optimises it.

``team_find_p``
    One constant straight-probability per robot (FindP per robot): a common grid, each robot's
    own one-robot FindP on its territory, then coordinate search with shrinking steps.
``optimize_team_policy``
    A per-state policy per robot (both couplings, every objective), never worse than FindP per
    robot, the sweep or each robot's one-robot optimum on its territory.
``optimize_joint_policy``
    Small teams (k = 2): each robot's straight-probability depends on the joint state (the
    robots see each other), with independent draws given that state.

How gradients are taken. The objective is differentiated exactly (torch float64, autograd)
through the joint chain: the miss-product recursion of the ppd (``t`` steps, every joint outcome
of a step weighted by its probability, which under the coordinated coupling is
``max(0, min_{r in G} p_r - max_{r not in G} p_r)`` for the set G of robots going straight) and
the long-run frequencies. Those come from a sparse LU solve with an adjoint solve for the
gradient, of the chain *restarted at its start with probability* ``RESTART`` per step: for every
policy that is a non-singular system whose solution is the Abel average of the frequencies from
the start, so policies under which parts of the joint space become unreachable (common under
the coordinated coupling, whose draws keep robots in step) need no special case. Minima are
soft (annealed temperature), the minimum over states weighted by those frequencies, so states
the policy does not reach fade out. Every candidate is then evaluated *exactly* (recurrent class
reachable from the start, exact long-run frequencies) on the same chain. The joint chain, its
exact values and the joint policies live in :mod:`analytic.joint` (this module re-exports
them). A team's value is :func:`analytic.team.team_value` (one public evaluator, which
decomposes the team and goes by structure); the optimisers' exact values on their own chain of
every allowed move are the same quantity, a private second computation that the tests check
against it (``joint_chain_value`` and ``team_coverage``, once public here, are deprecated
aliases of :func:`analytic.team.team_value` and :func:`analytic.team.team_average_ppd`).

Large teams of independent robots. When the draws are independent and the joint chain is over
this module's limit (:data:`MAX_JOINT_WORK`), :func:`team_find_p`, :func:`optimize_team_policy`
and :func:`team_fence_ppd` work by structure instead (:mod:`analytic.structured`: each
robot's phase laws and transfer matrices along the fence; k = 64 robots as well as 2). The
gradient stage then differentiates a relaxation of the
structured values (autograd through each robot's ppd recursion, its stationary law and the
transfer matrices; :class:`_StructuredRelaxation`: ``weak`` exact, ``strong_avg`` a softened
layer-cake integral, ``strong`` and ``blind`` soft minima), and every candidate is evaluated
exactly by :func:`analytic.team.team_value`. FindP per robot is then a common grid, each robot's
one-robot FindP and gradient ascent over one constant per robot (not the coordinate search of
the joint path), and the coordinate polish runs only where it needs at most
:data:`STRUCTURED_POLISH_BUDGET` exact evaluations.

With the paper's layout (equal disjoint sections, in-segment sensing) the team decomposes and the
one-robot tools are exact: :func:`team_find_p` and :func:`optimize_team_policy` then call
:func:`analytic.optimize.find_p` and :func:`analytic.optimize.optimize_policy` for every robot
(except ``strong_avg`` with independent robots, whose team value is not a one-robot value).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.linalg import splu

from analytic.errors import ParameterError
from analytic.joint import (
    MAX_JOINT_WORK,
    JointPolicyResult,
    Start,
    TeamLayout,
    _check_start,
    _check_work,
    _closed_frequencies,
    _Joint,
    _joint,
    _joint_policy_chain,
    _joint_q,
    _joint_state_triples,
    _objective_value,
    _outcome_probabilities,
    _policies,
    _ppd,
    _Robot,
    _robot,
    _straight_of,
    joint_policy_ppd,
    joint_policy_value,
    joint_policy_values,
    joint_states,
    team_layout,
)
from analytic.model import (
    FenceModel,
    FloatArray,
    check_int,
    flat_state,
    turn_axis,
)
from analytic.objective_registry import LongRun, StateValue, objective_spec
from analytic.objectives import Objective, team_objective

__all__ = [
    "MAX_JOINT_WORK",
    "RESTART",
    "JointPolicyResult",
    "TeamFindP",
    "TeamLayout",
    "TeamPolicyResult",
    "brute_force_grid",
    "embed_policies",
    "joint_policy_ppd",
    "joint_policy_value",
    "joint_policy_values",
    "joint_states",
    "optimize_joint_policy",
    "optimize_team_policy",
    "team_fence_ppd",
    "team_find_p",
    "team_layout",
]

#: restart probability per step of the relaxed frequencies (the gradient stage only)
RESTART = 1e-4


# ----------------------------------------------------------------------------- joint chain
# (the layout, the robots, the joint chain and its exact values live in analytic.joint)


def joint_work(model: FenceModel, start: object = None) -> tuple[int, int]:
    """(joint states reachable along every allowed move, float64 entries of one evaluation).

    Cheap next to an evaluation; the optimisers refuse above :data:`MAX_JOINT_WORK`. Teams
    of independent robots whose joint chain is over that limit are optimised by structure
    (:mod:`analytic.structured`, no joint chain): for them this is ``(prod_r n_r, 0)``, the
    joint chain's size and no joint work.
    """
    layout = team_layout(model)
    if _needs_structure(layout):
        states = 1
        for d in layout.lengths:
            states *= 2 * d * turn_axis(layout.tau)
        return states, 0
    joint = _joint(layout, _check_start(layout, start), allow_partial=True)
    return joint.n, joint.n * 2 ** layout.num_robots * layout.num_segments * layout.t


def _joint_chain_value(model: FenceModel, policies: object, objective: str,
                       start: object = None) -> float:
    """Exact team value of per-robot policies on this module's joint chain (every allowed move).

    The optimisers' own computation, kept private: the team's value is
    :func:`analytic.team.team_value` (sub-teams, lockstep, by structure), and this is a second,
    independent computation of the same quantity on the chain the optimisers differentiate
    (tests check the two agree). It never hands over to :func:`~analytic.team.team_value`, so
    where the joint chain is over this module's limit it refuses.

    Parameters
    ----------
    model : FenceModel
    policies : one (d_r, 2) array per robot, or one array (or number) for all
    objective : {"strong", "strong_avg", "weak", "blind"}
    start : one (pos, h, c) per robot, optional (default: every robot at (0, 0, 0))

    Returns
    -------
    float
        Over the recurrent class(es) reachable from the start, as docs/model.md defines it.

    Raises
    ------
    ParameterError
        ``num_robots`` where the joint chain is over this module's limit (independent robots
        over it are refused up front: :func:`analytic.team.team_value` computes their value
        by structure); ``start``, ``policies`` or ``objective`` for bad input.
    """
    layout = team_layout(model)
    objective = team_objective(objective, "joint_chain_value")
    state = _check_start(layout, start)
    if _needs_structure(layout):
        raise ParameterError(
            "num_robots", f"num_robots: the joint chain of k={layout.num_robots} independent "
                          f"robots on territories {list(layout.territories)} is over this "
                          f"module's limit (about {2 * MAX_JOINT_WORK:.0e} float64 entries); "
                          f"analytic.team.team_value computes their value by structure")
    joint = _joint(layout, state)
    q = _straight_of(joint, _policies(layout, policies))
    return _objective_value(joint, _outcome_probabilities(q, joint.in_g, layout.coupling),
                            objective)


def joint_chain_value(model: FenceModel, policies: object, objective: str,
                      start: object = None) -> float:
    """Deprecated: the team's value is :func:`analytic.team.team_value`.

    A thin alias kept for code written against earlier versions: it warns
    (``DeprecationWarning``) and returns ``team_value(model, policies, objective, start)``,
    reading ``policies`` (one (d_r, 2) array per robot, or one array or number for all) and
    ``start`` as it always did. Earlier it computed the value on the optimisers' joint chain,
    the same quantity (to rounding); that chain now only serves the optimisers.
    """
    import warnings

    from analytic.team import team_value

    warnings.warn("joint_chain_value is deprecated: use analytic.team_value (the same value)",
                  DeprecationWarning, stacklevel=2)
    layout = team_layout(model)
    state = _check_start(layout, start)
    return float(team_value(model, list(_policies(layout, policies)), objective, list(state)))


def team_coverage(model: FenceModel, policies: object, start: object = None) -> FloatArray:
    """Deprecated: the long-run average ppd of every segment is
    :func:`analytic.team.team_average_ppd` (or :func:`team_fence_ppd`'s ``"average"``).

    A thin alias kept for code written against earlier versions: it warns
    (``DeprecationWarning``) and returns ``team_average_ppd(model, policies, start)``, reading
    ``policies`` and ``start`` as it always did. Earlier it computed the same vector (to
    rounding) on the optimisers' joint chain.
    """
    import warnings

    from analytic.team import team_average_ppd

    warnings.warn("team_coverage is deprecated: use analytic.team_average_ppd (the same "
                  "vector)", DeprecationWarning, stacklevel=2)
    layout = team_layout(model)
    state = _check_start(layout, start)
    return team_average_ppd(model, list(_policies(layout, policies)), list(state))


# ----------------------------------------------------------------------------- relaxation
class _TorchTeam:
    """The differentiable team objective on a fixed joint state set (see the module doc)."""

    def __init__(self, joint: _Joint, objective: Objective) -> None:
        import torch

        self.torch = torch
        self.joint = joint
        self.objective = objective
        self.succ = torch.from_numpy(joint.succ)
        self.miss = torch.from_numpy(joint.miss)
        self.free = torch.from_numpy(joint.unoccupied)
        self.in_g = torch.from_numpy(joint.in_g)
        self.rows = np.repeat(np.arange(joint.n), joint.succ.shape[1])
        self.cols = joint.succ.ravel()

    def outcome(self, q: Any, coupling: str) -> Any:
        torch = self.torch
        in_g = self.in_g[None]
        qq = q[:, None, :]
        if coupling == "coordinated":
            low = torch.where(in_g, qq, torch.ones_like(qq)).amin(dim=2)
            high = torch.where(in_g, torch.zeros_like(qq), qq).amax(dim=2)
            return torch.relu(low - high)
        return torch.where(in_g, qq, 1.0 - qq).prod(dim=2)

    def value(self, prob: Any, temperature: float) -> Any:
        torch = self.torch
        g = _MissRecursion.apply(prob.reshape(-1), self)
        ppd = 1.0 - g
        pi = _Stationary.apply(prob.reshape(-1), self)
        spec = objective_spec(self.objective)
        if spec.long_run is LongRun.BLIND:
            return -temperature * torch.logsumexp(-(pi @ ppd) / temperature, dim=0)
        if spec.strong:
            masked = torch.where(self.free, ppd, torch.full_like(ppd, 10.0))
            values = -temperature * torch.logsumexp(-masked / temperature, dim=1)
        else:
            count = self.free.sum(dim=1).clamp_min(1)
            values = (ppd * self.free).sum(dim=1) / count
        if spec.long_run is LongRun.WORST_RECURRENT:
            weights = pi.clamp_min(1e-300)
            return -temperature * torch.logsumexp(-values / temperature + torch.log(weights),
                                                  dim=0)
        return pi @ values


class _MissRecursion:
    """E[product of per-step misses over t steps] of every joint state and segment, (n, N).

    Forward: ``g_0 = miss``, ``g_{s+1} = miss * (P g_s)`` with sparse P; backward: the adjoint
    recursion ``mu_s = P^T (miss * mu_{s+1})``, ``dL/dP_e += (miss * mu_{s+1})[row_e] .
    g_s[col_e]`` (scipy sparse products; autograd through a gather was 10x slower).
    """

    @staticmethod
    def apply(prob: Any, team: _TorchTeam) -> Any:
        import torch

        class _Fn(torch.autograd.Function):
            @staticmethod
            def forward(ctx: Any, p: Any) -> Any:
                n = team.joint.n
                values = p.detach().numpy()
                matrix = sp.csr_matrix((values, (team.rows, team.cols)), shape=(n, n))
                miss = team.joint.miss
                history = [miss]
                for _ in range(team.joint.layout.t - 1):
                    history.append(miss * (matrix @ history[-1]))
                ctx.matrix = matrix
                ctx.history = history
                return torch.from_numpy(history[-1].copy())

            @staticmethod
            def backward(ctx: Any, grad: Any) -> Any:
                miss = team.joint.miss
                mu = grad.detach().numpy()
                succ = team.joint.succ
                out = np.zeros(succ.shape)
                transposed = ctx.matrix.T.tocsr()
                for step in range(len(ctx.history) - 1, 0, -1):
                    weighted = miss * mu
                    out += np.einsum("nj,ngj->ng", weighted, ctx.history[step - 1][succ])
                    mu = transposed @ weighted
                return torch.from_numpy(out.reshape(-1))

        return _Fn.apply(prob)


class _Stationary:
    """Frequencies of the chain restarted at its start with probability RESTART per step.

    ``(I - (1 - e) P^T) pi = e * 1_start``: a sparse LU solve forward, its adjoint backward.
    """

    @staticmethod
    def apply(prob: Any, team: _TorchTeam) -> Any:
        import torch

        class _Fn(torch.autograd.Function):
            @staticmethod
            def forward(ctx: Any, p: Any) -> Any:
                n = team.joint.n
                values = p.detach().numpy()
                matrix = sp.csr_matrix((values, (team.rows, team.cols)), shape=(n, n))
                system = (sp.identity(n, format="csc") - (1 - RESTART) * matrix.T).tocsc()
                lu = splu(system)
                rhs = np.zeros(n)
                rhs[team.joint.start] = RESTART
                pi = lu.solve(rhs)
                ctx.lu = lu
                ctx.pi = pi
                return torch.from_numpy(pi)

            @staticmethod
            def backward(ctx: Any, grad: Any) -> Any:
                lam = ctx.lu.solve(grad.detach().numpy().astype(np.float64), trans="T")
                return torch.from_numpy((1 - RESTART) * lam[team.cols] * ctx.pi[team.rows])

        return _Fn.apply(prob)


def _ascend(team: _TorchTeam, make_q: Any, logits: FloatArray, coupling: str,
            iterations: int, learning_rate: float = 0.15) -> FloatArray:
    """Adam on logits with an annealed temperature; returns the final probabilities."""
    torch = team.torch
    theta = torch.tensor(logits, dtype=torch.float64, requires_grad=True)
    optimiser = torch.optim.Adam([theta], lr=learning_rate)
    hot, cold = 0.05, 2e-3
    for step in range(iterations):
        temperature = hot * (cold / hot) ** (step / max(iterations - 1, 1))
        optimiser.zero_grad()
        loss = -team.value(team.outcome(make_q(torch.sigmoid(theta)), coupling), temperature)
        loss.backward()
        optimiser.step()
    return torch.sigmoid(theta).detach().numpy().copy()


def _logit(p: FloatArray) -> FloatArray:
    clipped = np.clip(p, 0.02, 0.98)
    return np.log(clipped / (1 - clipped))


def _snaps(policy: FloatArray) -> list[FloatArray]:
    out = []
    for threshold in (0.02, 0.1, 0.25):
        snapped = policy.copy()
        snapped[snapped < threshold] = 0.0
        snapped[snapped > 1 - threshold] = 1.0
        out.append(snapped)
    return out


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class TeamFindP:
    """FindP per robot: the best constant straight-probability of each robot.

    Attributes
    ----------
    straight : tuple of float, one per robot
    value : float, the exact team value
    objective : str
    evaluations : int, policies evaluated exactly
    """

    straight: tuple[float, ...]
    value: float
    objective: str
    evaluations: int

    def policies(self, lengths: Sequence[int]) -> tuple[FloatArray, ...]:
        """The constant policies as (d_r, 2) arrays."""
        return tuple(np.full((d, 2), p) for p, d in zip(self.straight, lengths, strict=True))


@dataclass(frozen=True)
class TeamPolicyResult:
    """Result of :func:`optimize_team_policy`.

    Attributes
    ----------
    policies : tuple of ndarray, float64, shape (d_r, 2), one per robot
    value : float, the exact team value (``>= find_p.value``)
    objective, coupling : str
    find_p : TeamFindP, the baseline
    source : str, which stage produced the winner
    evaluations : int
    """

    policies: tuple[FloatArray, ...]
    value: float
    objective: str
    coupling: str
    find_p: TeamFindP
    source: str
    evaluations: int


# ----------------------------------------------------------------------------- FindP
def team_find_p(model: FenceModel, objective: str = "strong", start: object = None
                ) -> TeamFindP:
    """FindP per robot: one constant straight-probability per robot maximising the team value.

    The paper's layout decomposes: there :func:`analytic.optimize.find_p` of the section is
    exact for every robot. Otherwise: a common p on a grid of step 1/20, each robot's one-robot
    FindP on its own territory (in-segment detection), then coordinate search per robot with
    steps 1/20, 1/80, 1/320 and 1/1280, every candidate evaluated exactly.
    """
    layout = team_layout(model)
    objective = team_objective(objective, "team_find_p")
    state = _check_start(layout, start)
    if _decomposes(layout, objective, start):
        from analytic.optimize import find_p

        sec = layout.section(0)
        p, value = find_p(sec.d, sec.t, sec.tau, sec.p_d, objective, sec.topology)
        return TeamFindP((p,) * layout.num_robots, value, objective, 1)
    if _needs_structure(layout):
        return _structured_find_p(model, layout, objective, state)
    joint = _joint(layout, state)
    _check_work(joint, "team_find_p")
    lengths = layout.lengths
    count = 0

    def value_of(ps: Sequence[float]) -> float:
        nonlocal count
        count += 1
        q = _straight_of(joint, [np.full((d, 2), p) for p, d in zip(ps, lengths, strict=True)])
        return _objective_value(joint, _outcome_probabilities(q, joint.in_g, layout.coupling),
                                objective)

    k = layout.num_robots
    candidates: list[tuple[float, tuple[float, ...]]] = []
    for p in np.linspace(0.05, 1.0, 20):
        ps = (float(p),) * k
        candidates.append((value_of(ps), ps))
    own = tuple(_own_find_p(layout, r, objective) for r in range(k))
    candidates.append((value_of(own), own))
    best_value, best = max(candidates, key=lambda c: c[0])
    for step in (1 / 20, 1 / 80, 1 / 320, 1 / 1280):
        improved = True
        while improved:
            improved = False
            for r in range(k):
                for delta in (-step, step):
                    trial = list(best)
                    trial[r] = float(np.clip(best[r] + delta, 0.0, 1.0))
                    if trial[r] == best[r]:
                        continue
                    v = value_of(trial)
                    if v > best_value + 1e-13:
                        best_value, best, improved = v, tuple(trial), True
    return TeamFindP(tuple(best), best_value, objective, count)


def _own_find_p(layout: TeamLayout, robot: int, objective: Objective) -> float:
    from analytic.optimize import find_p

    sec = layout.section(robot)
    if sec.tau == 0 and sec.d < 2:
        return 1.0
    return find_p(sec.d, sec.t, sec.tau, sec.p_d, objective, sec.topology)[0]


def _decomposes(layout: TeamLayout, objective: str, start: object) -> bool:
    """The paper's layout from the default start: the one-robot tools are exact for the team."""
    return layout.is_partition and start is None and (
        layout.coupling == "coordinated" or objective_spec(objective).segment_split is not None)


# ----------------------------------------------------------------------------- per robot
def embed_policies(source: FenceModel, policies: Sequence[FloatArray], target: FenceModel
                   ) -> tuple[FloatArray, ...]:
    """Policies of ``source``'s territories carried over to ``target``'s larger ones.

    Each robot plays its ``source`` policy inside its old territory, turns where the old
    territory forced a turn, and outside it heads back (straight towards it, turn when facing
    away), so once inside it never leaves: after a transient, the patrol of ``source`` (its
    recurrent behaviour, not the phase between robots that its start gave it).

    Raises ParameterError unless every old territory lies inside the new one.
    """
    old = team_layout(source).territories
    new = team_layout(target).territories
    if len(old) != len(new):
        raise ParameterError("territories", f"territories: cannot embed {len(old)} robots "
                                            f"into {len(new)}")
    out = []
    for r, ((a, b), (lo, hi)) in enumerate(zip(old, new, strict=True)):
        if not lo <= a <= b <= hi:
            raise ParameterError("territories", f"territories: territory {a}-{b} of robot {r} "
                                                f"is not inside {lo}-{hi}")
        pol = np.asarray(policies[r], dtype=np.float64)
        x = np.arange(lo, hi + 1)
        new_pol = np.empty((hi - lo + 1, 2))
        new_pol[:, 0] = np.where(x < a, 1.0, 0.0)   # heading +: go on towards it, else turn
        new_pol[:, 1] = np.where(x > b, 1.0, 0.0)
        new_pol[a - lo:b - lo + 1] = pol
        new_pol[b - lo, 0] = 0.0  # the old ends were forced turns
        new_pol[a - lo, 1] = 0.0
        out.append(new_pol)
    return tuple(out)


def _gradient_starts(layout: Any, seeds: Any, exact: Any, candidates: list[Any], own: Any,
                     restarts: int, lengths: Sequence[int], seed: int) -> list[Any]:
    """Score the seeded policies into ``candidates``; the gradient stage's starting points:
    the best candidate so far, the best seeded one, each robot's own optimum, then random
    policies (seeded) up to ``restarts``."""
    seeded = [(exact(pols), "seeded", pols)
              for pols in (_policies(layout, list(extra)) for extra in seeds)]
    candidates.extend(seeded)
    rng = np.random.default_rng(seed)
    starts = [candidates[0][2], own]
    if seeded:
        starts.insert(1, max(seeded, key=lambda c: c[0])[2])
    while len(starts) < restarts:
        starts.append(tuple(rng.uniform(0.1, 0.9, size=(d, 2)) for d in lengths))
    return starts

def optimize_team_policy(model: FenceModel, objective: str = "strong", start: object = None,
                         *, seed: int = 0, restarts: int = 4, iterations: int = 150,
                         polish_sweeps: int = 1,
                         seeds: Sequence[Sequence[FloatArray]] = ()) -> TeamPolicyResult:
    """The best per-robot per-state policies found for the team (never worse than FindP).

    Candidates: FindP per robot, the sweep, each robot's one-robot optimum on its own
    territory (:func:`analytic.optimize.optimize_policy`, in-segment detection), and gradient
    ascent on the relaxed team objective (module doc) from ``restarts`` points (those
    candidates and random ones), each result also snapped to exact 0/1 entries at three
    thresholds, then an exact coordinate polish of the best. Every candidate is evaluated
    exactly; the best is returned. A heuristic: the
    result can depend on ``seed``.

    On the paper's layout (module doc) this is :func:`analytic.optimize.optimize_policy` of the
    section for every robot.

    Parameters
    ----------
    model : FenceModel
    objective : {"strong", "strong_avg", "weak", "blind"}
    start : one (pos, h, c) per robot, optional
    seed, restarts, iterations : the gradient stage (restarts >= 1, iterations >= 1)
    polish_sweeps : passes of the exact coordinate polish of the best candidate (each choice
        tried at 0, 0.5, 1 and its value +-0.1, +-0.02; kept where strictly better), >= 0
    seeds : more candidate policies (one (d_r, 2) per robot each), e.g. a smaller layout's
        optimum carried over by :func:`embed_policies`; evaluated, and the best of them also
        starts a gradient restart

    Returns
    -------
    TeamPolicyResult
    """
    layout = team_layout(model)
    objective = team_objective(objective, "optimize_team_policy")
    state = _check_start(layout, start)
    seed = check_int("seed", seed, 0)
    restarts = check_int("restarts", restarts, 1)
    iterations = check_int("iterations", iterations, 1)
    lengths = layout.lengths
    if _decomposes(layout, objective, start):
        from analytic.optimize import optimize_policy

        sec = layout.section(0)
        best = optimize_policy(sec.d, sec.t, sec.tau, sec.p_d, objective, sec.topology,
                               seed=seed)
        baseline = TeamFindP((best.find_p,) * layout.num_robots, best.find_p_value, objective, 1)
        return TeamPolicyResult(tuple(best.straight.copy() for _ in lengths), best.value,
                                objective, layout.coupling, baseline, best.source,
                                best.evaluations)
    if _needs_structure(layout):
        return _structured_team_policy(model, layout, objective, state, seed, restarts,
                                       iterations, check_int("polish_sweeps", polish_sweeps, 0),
                                       seeds)
    joint = _joint(layout, state)
    _check_work(joint, "optimize_team_policy")
    baseline = team_find_p(model, objective, start)
    evaluations = baseline.evaluations

    def exact(pols: Sequence[FloatArray]) -> float:
        nonlocal evaluations
        evaluations += 1
        q = _straight_of(joint, pols)
        return _objective_value(joint, _outcome_probabilities(q, joint.in_g, layout.coupling),
                                objective)

    candidates: list[tuple[float, str, tuple[FloatArray, ...]]] = [
        (baseline.value, "find_p", baseline.policies(lengths))]
    sweep = tuple(np.ones((d, 2)) for d in lengths)
    candidates.append((exact(sweep), "sweep", sweep))
    by_length: dict[int, FloatArray] = {}
    for r, d in enumerate(lengths):  # equal territories share their one-robot optimum
        if d not in by_length:
            by_length[d] = _own_optimum(layout, r, objective, seed)
    own = tuple(by_length[d].copy() for d in lengths)
    candidates.append((exact(own), "own_territory", own))
    starts = _gradient_starts(layout, seeds, exact, candidates, own, restarts, lengths, seed)
    team = _TorchTeam(joint, objective)
    offsets = np.cumsum([0] + [2 * d for d in lengths])
    torch = team.torch
    states = [torch.from_numpy(joint.states[:, r]) for r in range(layout.num_robots)]
    robots = joint.robots
    pos_h = [torch.from_numpy(rb.pos * 2 + rb.h) for rb in robots]
    choice = [torch.from_numpy(rb.choice) for rb in robots]

    def make_q(flat: Any) -> Any:
        cols = []
        for r in range(layout.num_robots):
            table = flat[offsets[r]:offsets[r + 1]]
            s = states[r]
            cols.append(torch.where(choice[r][s], table[pos_h[r][s]],
                                    torch.ones(s.shape, dtype=torch.float64)))
        return torch.stack(cols, dim=1)

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for begin in starts[:restarts]:
            flat = np.concatenate([p.reshape(-1) for p in begin])
            result = _ascend(team, make_q, _logit(flat), layout.coupling, iterations)
            for label, pol in [("gradient", result)] + [("snapped", s) for s in _snaps(result)]:
                split = tuple(pol[offsets[r]:offsets[r + 1]].reshape(d, 2)
                              for r, d in enumerate(lengths))
                candidates.append((exact(split), label, split))
    finally:
        torch.set_num_threads(threads)
    value, source, policies = max(candidates, key=lambda c: c[0])
    polished = _coordinate_polish(joint, policies, value, exact,
                                  check_int("polish_sweeps", polish_sweeps, 0))
    if polished[1] > value:
        policies, value, source = polished[0], polished[1], "polished"
    return TeamPolicyResult(tuple(p.copy() for p in policies), value, objective,
                            layout.coupling, baseline, source, evaluations)


def _coordinate_polish(joint: _Joint, policies: Sequence[FloatArray], value: float,
                       exact: Any, sweeps: int) -> tuple[tuple[FloatArray, ...], float]:
    """Each choice in turn at 0, 0.5, 1, +-0.1, +-0.02 of its value, kept if strictly better."""
    return _coordinate_polish_robots(joint.robots, policies, value, exact, sweeps)


def _coordinate_polish_robots(robots: Sequence[_Robot], policies: Sequence[FloatArray],
                              value: float, exact: Any, sweeps: int
                              ) -> tuple[tuple[FloatArray, ...], float]:
    """:func:`_coordinate_polish` over the choices of ``robots``."""
    best = [p.copy() for p in policies]
    slots = [(r, int(pos), int(h)) for r, rb in enumerate(robots)
             for pos in range(rb.d) for h in range(2) if _is_choice(rb, pos, h)]
    for _ in range(sweeps):
        improved = False
        for r, pos, h in slots:
            current = best[r][pos, h]
            for trial in (0.0, 0.5, 1.0, current - 0.1, current + 0.1, current - 0.02,
                          current + 0.02):
                trial = float(np.clip(trial, 0.0, 1.0))
                if trial == best[r][pos, h]:
                    continue
                candidate = [p.copy() for p in best]
                candidate[r][pos, h] = trial
                v = exact(candidate)
                if v > value + 1e-13:
                    best, value, improved = candidate, v, True
        if not improved:
            break
    return tuple(best), value


def _own_optimum(layout: TeamLayout, robot: int, objective: Objective, seed: int) -> FloatArray:
    from analytic.optimize import optimize_policy

    sec = layout.section(robot)
    return optimize_policy(sec.d, sec.t, sec.tau, sec.p_d, objective, sec.topology,
                           seed=seed, restarts=4, iterations=100, polish_sweeps=1).straight


# ----------------------------------------------------------------------------- large teams
#: levels of the relaxed layer-cake integral of ``strong_avg`` (structured path)
STRUCTURED_LEVELS = 64
#: most exact evaluations the coordinate polish of the structured path may spend
STRUCTURED_POLISH_BUDGET = 200


def _needs_structure(layout: TeamLayout) -> bool:
    """Independent draws on the line whose joint chain is over this module's limit: the
    optimisers work by structure (:mod:`analytic.structured`) instead.

    The estimate is the product of the robots' state counts (the reachable joint states are
    about half of it: the robots' period-2 phases), so it is decided without exploring.
    """
    if layout.coupling != "independent" or layout.topology != "line":
        return False
    sizes = [2 * d * turn_axis(layout.tau) for d in layout.lengths]
    work = 1
    for size in sizes:
        work *= size
    if work * 2 ** layout.num_robots * layout.num_segments * layout.t <= 2 * MAX_JOINT_WORK:
        return False
    return _window_states(layout) <= _window_limit()


def _window_limit() -> int:
    from analytic.structured import MAX_WINDOW_STATES

    return MAX_WINDOW_STATES


def _window_states(layout: TeamLayout) -> int:
    """Most joint states one transfer step of :mod:`analytic.structured` holds: the robots
    (in fence order) that can sense or enter one segment span ``w + 1`` consecutive robots."""
    order = sorted(range(layout.num_robots), key=lambda r: layout.territories[r])
    robots = [_robot(layout, r) for r in order]
    involved = np.stack([(rb.miss < 1.0).any(axis=0) for rb in robots])
    for i, rb in enumerate(robots):
        involved[i, rb.first + rb.pos] = True
    anyone = involved.any(axis=0)
    k = len(robots)
    first = np.argmax(involved, axis=0)[anyone]
    last = (k - 1 - np.argmax(involved[::-1], axis=0))[anyone]
    width = int((last - first).max()) if first.size else 0
    sizes = [rb.straight_next.size for rb in robots]
    most = 0
    for r in range(k):
        count = 1
        for i in range(max(0, r - width), r + 1):
            count *= sizes[i]
        most = max(most, count)
    return most


#: the (state value, aggregation) pairs :class:`_StructuredRelaxation` relaxes
_STRUCTURED_RELAXED = {(StateValue.STRONG, LongRun.WORST_RECURRENT),
                       (StateValue.STRONG, LongRun.AVERAGE),
                       (StateValue.WEAK, LongRun.AVERAGE), (None, LongRun.BLIND)}


class _StructuredRelaxation:
    """The relaxed objective of independent robots by structure, differentiable (torch).

    The exact values of :mod:`analytic.structured`, written in torch for per-robot logits:
    each robot's ppd table by the miss-product recursion over its own states (``t`` small
    matrix products), its phase laws from its stationary law (a dense solve) restricted to the
    phase supports (fixed for every policy strictly inside (0, 1): period 2), the local minima
    and sums of the transfer steps, then

    * ``weak`` exactly (the transfer over the count of occupied segments);
    * ``strong_avg`` as ``sum_g (v_max / G) P_soft(M >= v_g)`` at the midpoints ``v_g`` of ``G``
      (:data:`STRUCTURED_LEVELS`) levels below the largest value M attains, with the masks
      ``1{m_r >= v}`` softened to ``sigmoid((m_r - v) / (T v_max))``: the layer-cake integral
      of :mod:`analytic.structured`, whose gradient reaches the local minima;
    * ``strong`` and ``blind`` as soft minima (temperature T) of the exact quantities.

    Gradients are autograd's, through the transfer matrices (no finite differences); every
    candidate the optimiser keeps is then evaluated exactly by :func:`analytic.team.team_value`.
    """

    def __init__(self, model: FenceModel, layout: TeamLayout, objective: Objective,
                 start: Start) -> None:
        import torch

        import analytic.structured as structured
        from analytic.team import _fence_order

        spec = objective_spec(objective)
        if (spec.state_value, spec.long_run) not in _STRUCTURED_RELAXED:
            raise ParameterError(
                "objective", f"objective={spec.name!r}: the structured relaxation has the "
                             f"strong, strong_avg, weak and blind aggregations only")
        self.torch = torch
        self.objective = objective
        self.spec = spec
        self.t = layout.t
        k = layout.num_robots
        self.order = _fence_order(model)
        m = turn_axis(layout.tau)
        robots = [_robot(layout, r) for r in self.order]
        self.lengths = [rb.d for rb in robots]
        self.num_segments = layout.num_segments
        self.const: list[dict[str, Any]] = []
        senses = np.zeros((k, layout.num_segments), dtype=bool)
        occupies = np.zeros((k, layout.num_segments), dtype=bool)
        self.supports: list[NDArray[np.bool_]] = []
        for i, rb in enumerate(robots):
            n = rb.straight_next.size
            pos, h, c = start[self.order[i]]
            straight = np.where(rb.choice, 0.5, 1.0)
            _, support = structured.phase_laws(rb.straight_next, rb.turn_next, straight,
                                               flat_state(pos, h, c, m))
            if support.shape[0] != 2 or (support[0] & support[1]).any():
                raise ParameterError(
                    "start", f"start: robot {self.order[i]}'s chain is not of period 2 from "
                             f"{start[self.order[i]]}; the structured optimiser needs that")
            self.supports.append(support)
            cols = np.flatnonzero((rb.miss < 1.0).any(axis=0))
            senses[i, cols] = True
            occupies[i, rb.first + rb.pos] = True
            local = np.full(layout.num_segments, -1, dtype=np.int64)
            local[cols] = np.arange(cols.size)
            recurrent = np.flatnonzero(support.any(axis=0))
            eye = np.eye(n)
            self.const.append({
                "n": n, "cols": cols, "local": local,
                "straight": torch.from_numpy(eye[rb.straight_next]),
                "turn": torch.from_numpy(eye[rb.turn_next]),
                "choice": torch.from_numpy(rb.choice),
                "pos_h": torch.from_numpy(rb.pos * 2 + rb.h),
                "miss": torch.from_numpy(np.ascontiguousarray(rb.miss[:, cols])),
                "recurrent": torch.from_numpy(recurrent),
                "phase": [torch.from_numpy(support[phi][recurrent].astype(np.float64))
                          for phi in range(2)],
                "index": [torch.from_numpy(np.flatnonzero(support[phi])) for phi in range(2)],
            })
        involved = senses | occupies
        anyone = involved.any(axis=0)
        self.blank = bool((~anyone).any())
        first = np.where(anyone, np.argmax(involved, axis=0), 0)
        last = np.where(anyone, k - 1 - np.argmax(involved[::-1], axis=0), 0)
        self.width = int((last - first)[anyone].max()) if anyone.any() else 0
        sizes = [cst["n"] for cst in self.const]
        self.steps = [tuple(range(max(0, r - self.width), r + 1)) for r in range(k)]
        #: per step: (factors (robot, local columns, valid, view), occupancy mask, base shape)
        self.groups: list[list[tuple[list[tuple[int, Any, Any, list[int]]], Any, list[int]]]] = []
        self.occupied: list[NDArray[np.int64]] = []
        for r, step in enumerate(self.steps):
            columns = np.flatnonzero(anyone & (last == r))
            keys: dict[tuple[int, ...], list[int]] = {}
            for j in columns:
                keys.setdefault(tuple(np.flatnonzero(involved[:, j]).tolist()), []).append(int(j))
            groups = []
            count = np.zeros(tuple(sizes[i] for i in step), dtype=np.int64)
            for key, members in keys.items():
                cols_arr = np.asarray(members)
                base = [1] * len(step) + [cols_arr.size]
                here = np.zeros(base, dtype=bool)
                factors = []
                for i in key:
                    view = list(base)
                    view[step.index(i)] = sizes[i]
                    seg = robots[i].first + robots[i].pos
                    here = here | (seg[:, None] == cols_arr[None, :]).reshape(view)
                    local = self.const[i]["local"][cols_arr]
                    if (local >= 0).any():  # robot i senses some of these columns
                        factors.append((i, torch.from_numpy(np.maximum(local, 0)),
                                        torch.from_numpy((local >= 0).astype(np.float64)),
                                        view))
                count = count + here.sum(axis=-1)
                groups.append((factors, torch.from_numpy(here), base))
            self.groups.append(groups)
            self.occupied.append(count)

    def _drops(self, r: int) -> bool:
        return len(self.steps[r]) > self.width

    def value(self, theta: Sequence[Any], temperature: float) -> Any:
        """The relaxed objective of the logits ``theta`` (one (d_r, 2) tensor per robot, in
        the model's robot order)."""
        torch = self.torch
        tables, laws = [], []
        for i, cst in enumerate(self.const):
            p = torch.sigmoid(theta[self.order[i]]).reshape(-1)
            q = torch.where(cst["choice"], p[cst["pos_h"]], torch.ones(cst["n"],
                                                                       dtype=torch.float64))
            matrix = q[:, None] * cst["straight"] + (1.0 - q)[:, None] * cst["turn"]
            g = cst["miss"]
            for _ in range(self.t - 1):
                g = cst["miss"] * (matrix @ g)
            tables.append(1.0 - g)
            rec = cst["recurrent"]
            block = matrix[rec][:, rec]
            size = rec.numel()
            system = torch.cat([(block.T - torch.eye(size, dtype=torch.float64))[:-1],
                                torch.ones((1, size), dtype=torch.float64)])
            rhs = torch.zeros(size, dtype=torch.float64)
            rhs[-1] = 1.0
            pi = torch.linalg.solve(system, rhs)
            full = []
            for phi in range(2):
                weights = pi * cst["phase"][phi]
                law = torch.zeros(cst["n"], dtype=torch.float64)
                law = law.index_put((rec,), weights / weights.sum())
                full.append(law)
            laws.append(full)
        if self.spec.long_run is LongRun.BLIND:
            return self._blind(tables, laws, temperature)
        minima, sums = self._steps(tables)
        values = []
        for phi in range(2):
            index = [cst["index"][phi] for cst in self.const]
            law = [laws[i][phi][index[i]] for i in range(len(laws))]
            cut = [tuple(torch.as_tensor(a) for a in np.ix_(*(index[i].numpy() for i in step)))
                   for step in self.steps]
            local_min = [minima[r][cut[r]] for r in range(len(self.steps))]
            if self.spec.state_value is StateValue.WEAK:  # its time average
                local_sum = [sums[r][cut[r]] for r in range(len(self.steps))]
                occupied = [self.occupied[r][np.ix_(*(index[i].numpy() for i in step))]
                            for r, step in enumerate(self.steps)]
                values.append(self._weak(law, local_sum, occupied))
            elif self.spec.long_run is LongRun.AVERAGE:  # the strong value's time average
                values.append(self._strong_avg(law, local_min, temperature))
            else:
                flat = torch.cat([v.reshape(-1) for v in local_min])
                values.append(-temperature * torch.logsumexp(-flat / temperature, dim=0))
        if self.spec.long_run is LongRun.WORST_RECURRENT:
            both = torch.stack(values)
            return -temperature * torch.logsumexp(-both / temperature, dim=0)
        return 0.5 * (values[0] + values[1])

    def _steps(self, tables: list[Any]) -> tuple[list[Any], list[Any]]:
        torch = self.torch
        minima, sums = [], []
        sizes = [cst["n"] for cst in self.const]
        for r, step in enumerate(self.steps):
            shape = tuple(sizes[i] for i in step)
            low = torch.ones(shape, dtype=torch.float64)
            total = torch.zeros(shape, dtype=torch.float64)
            for factors, here, base in self.groups[r]:
                miss = torch.ones(base, dtype=torch.float64)
                for i, local, valid, view in factors:
                    caught = tables[i][:, local] * valid
                    miss = miss * (1.0 - caught).reshape(view)
                ppd = 1.0 - miss
                low = torch.minimum(low, torch.where(here, torch.ones_like(ppd), ppd).amin(-1))
                total = total + torch.where(here, torch.zeros_like(ppd), ppd).sum(-1)
            minima.append(low)
            sums.append(total)
        return minima, sums

    def _blind(self, tables: list[Any], laws: list[list[Any]], temperature: float) -> Any:
        torch = self.torch
        miss = torch.zeros(self.num_segments, dtype=torch.float64)
        for phi in range(2):
            here = torch.ones(self.num_segments, dtype=torch.float64)
            for i, cst in enumerate(self.const):
                part = laws[i][phi] @ (1.0 - tables[i])
                factor = torch.ones(self.num_segments, dtype=torch.float64)
                here = here * factor.index_put((torch.from_numpy(cst["cols"]),), part)
            miss = miss + 0.5 * here
        coverage = 1.0 - miss
        return -temperature * torch.logsumexp(-coverage / temperature, dim=0)

    def _weak(self, law: list[Any], local_sum: list[Any], occupied: list[Any]) -> Any:
        torch = self.torch
        k = len(law)
        mass = torch.zeros(k + 1, dtype=torch.float64)
        mass[0] = 1.0
        part = torch.zeros(k + 1, dtype=torch.float64)
        for r in range(k):
            a = mass[..., None] * law[r]
            b = part[..., None] * law[r] + a * local_sum[r][None]
            new_a = torch.zeros_like(a)
            new_b = torch.zeros_like(b)
            for o in np.unique(occupied[r]):
                o = int(o)
                keep = torch.from_numpy(occupied[r] == o)[None]
                zero = torch.zeros_like(a[:k + 1 - o])
                pad = [0, 0] * (a.dim() - 1) + [o, 0]
                new_a = new_a + torch.nn.functional.pad(torch.where(keep, a[:k + 1 - o], zero),
                                                        pad)
                new_b = new_b + torch.nn.functional.pad(torch.where(keep, b[:k + 1 - o], zero),
                                                        pad)
            if self._drops(r):
                new_a, new_b = new_a.sum(dim=1), new_b.sum(dim=1)
            mass, part = new_a, new_b
        by_mass = mass.reshape(k + 1, -1).sum(dim=1)
        by_part = part.reshape(k + 1, -1).sum(dim=1)
        free = torch.from_numpy((self.num_segments - np.arange(k + 1)).astype(np.float64))
        return torch.where(free > 0, by_part / free.clamp_min(1.0), by_mass).sum()

    def _strong_avg(self, law: list[Any], local_min: list[Any], temperature: float) -> Any:
        torch = self.torch
        if self.blank:
            return torch.zeros((), dtype=torch.float64)
        best = np.full((), np.inf)  # the largest M: a max-min pass on the exact minima
        for r, m in enumerate(local_min):
            comb = np.minimum(best[..., None], m.detach().numpy())
            best = comb.max(axis=0) if self._drops(r) else comb
        top = max(float(best.max()), 1e-12)
        levels = torch.from_numpy(top * (np.arange(STRUCTURED_LEVELS) + 0.5)
                                  / STRUCTURED_LEVELS)
        x = torch.ones(STRUCTURED_LEVELS, dtype=torch.float64)
        for r, m in enumerate(local_min):
            soft = torch.sigmoid((m[None] - levels.reshape((-1,) + (1,) * m.dim()))
                                 / (temperature * top))
            comb = x[..., None] * soft * law[r]
            x = comb.sum(dim=1) if self._drops(r) else comb
        return (top / STRUCTURED_LEVELS) * x.reshape(STRUCTURED_LEVELS, -1).sum()


def _structured_ascent(relaxation: _StructuredRelaxation, logits: Sequence[FloatArray],
                       iterations: int, tie: bool = False, learning_rate: float = 0.15
                       ) -> list[FloatArray]:
    """Adam on per-robot logits (``tie``: one logit per robot, broadcast), annealed T."""
    torch = relaxation.torch
    if not tie:
        params = [torch.tensor(x, dtype=torch.float64, requires_grad=True) for x in logits]

        def expand() -> list[Any]:
            return params
    else:
        params = [torch.tensor(float(np.mean(x)), dtype=torch.float64, requires_grad=True)
                  for x in logits]

        def expand() -> list[Any]:
            return [p.expand(x.shape) for p, x in zip(params, logits, strict=True)]
    optimiser = torch.optim.Adam(params, lr=learning_rate)
    hot, cold = 0.05, 2e-3
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small tensors: threads only contend (40x slower on 2 cores)
    try:
        for step in range(iterations):
            temperature = hot * (cold / hot) ** (step / max(iterations - 1, 1))
            optimiser.zero_grad()
            loss = -relaxation.value(expand(), temperature)
            loss.backward()
            optimiser.step()
    finally:
        torch.set_num_threads(threads)
    return [torch.sigmoid(p).detach().numpy().copy() for p in expand()]


def _structured_exact(model: FenceModel, objective: Objective, start: Start) -> Any:
    """The exact evaluator of the structured path (:func:`analytic.team.team_value`); a
    candidate whose periods it refuses (certain choices) scores minus infinity."""
    from analytic.team import team_value

    def exact(pols: Sequence[FloatArray]) -> float:
        try:
            return float(team_value(model, list(pols), objective, list(start)))
        except ParameterError:
            return -np.inf
    return exact


def _structured_find_p(model: FenceModel, layout: TeamLayout, objective: Objective,
                       start: Start, iterations: int = 100) -> TeamFindP:
    """FindP per robot by structure: a common p on a grid of step 1/20, each robot's
    one-robot FindP, then gradient ascent of the relaxed objective over one constant per
    robot from the best, every candidate exact."""
    exact = _structured_exact(model, objective, start)
    lengths = layout.lengths
    count = 0
    candidates: list[tuple[float, tuple[float, ...]]] = []

    def add(ps: Sequence[float]) -> None:
        nonlocal count
        count += 1
        pols = [np.full((d, 2), p) for p, d in zip(ps, lengths, strict=True)]
        candidates.append((exact(pols), tuple(float(p) for p in ps)))

    for p in np.linspace(0.05, 1.0, 20):
        add((float(p),) * layout.num_robots)
    own: dict[int, float] = {}  # territories of one length share their one-robot FindP
    for r, d in enumerate(lengths):
        if d not in own:
            own[d] = _own_find_p(layout, r, objective)
    add(tuple(own[d] for d in lengths))
    best = max(candidates, key=lambda c: c[0])[1]
    relaxation = _StructuredRelaxation(model, layout, objective, start)
    logits = [np.full((d, 2), float(_logit(np.array([p]))[0])) for p, d in zip(best, lengths,
                                                                            strict=True)]
    found = _structured_ascent(relaxation, logits, iterations, tie=True)
    add(tuple(float(p.reshape(-1)[0]) for p in found))
    value, straight = max(candidates, key=lambda c: c[0])
    return TeamFindP(straight, value, objective, count)


def _structured_team_policy(model: FenceModel, layout: TeamLayout, objective: Objective,
                            start: Start, seed: int, restarts: int, iterations: int,
                            polish_sweeps: int, seeds: Sequence[Sequence[FloatArray]]
                            ) -> TeamPolicyResult:
    """:func:`optimize_team_policy` by structure (independent draws, large teams)."""
    lengths = layout.lengths
    baseline = _structured_find_p(model, layout, objective, start)
    evaluations = baseline.evaluations
    base_exact = _structured_exact(model, objective, start)

    def exact(pols: Sequence[FloatArray]) -> float:
        nonlocal evaluations
        evaluations += 1
        return base_exact(pols)

    candidates: list[tuple[float, str, tuple[FloatArray, ...]]] = [
        (baseline.value, "find_p", baseline.policies(lengths))]
    sweep = tuple(np.ones((d, 2)) for d in lengths)
    candidates.append((exact(sweep), "sweep", sweep))
    by_length: dict[int, FloatArray] = {}
    for r, d in enumerate(lengths):
        if d not in by_length:
            by_length[d] = _own_optimum(layout, r, objective, seed)
    own = tuple(by_length[d].copy() for d in lengths)
    candidates.append((exact(own), "own_territory", own))
    starts = _gradient_starts(layout, seeds, exact, candidates, own, restarts, lengths, seed)
    relaxation = _StructuredRelaxation(model, layout, objective, start)
    offsets = np.cumsum([0] + [2 * d for d in lengths])
    for begin in starts[:restarts]:
        found = _structured_ascent(relaxation, [_logit(p) for p in begin], iterations)
        flat = np.concatenate([p.reshape(-1) for p in found])
        for label, pol in [("gradient", flat)] + [("snapped", s) for s in _snaps(flat)]:
            split = tuple(pol[offsets[r]:offsets[r + 1]].reshape(d, 2)
                          for r, d in enumerate(lengths))
            candidates.append((exact(split), label, split))
    value, source, policies = max(candidates, key=lambda c: c[0])
    robots = [_robot(layout, r) for r in range(layout.num_robots)]
    slots = sum(1 for rb in robots for pos in range(rb.d) for h in range(2)
                if _is_choice(rb, pos, h))
    if polish_sweeps and 7 * slots <= STRUCTURED_POLISH_BUDGET:
        polished = _coordinate_polish_robots(robots, policies, value, exact, polish_sweeps)
        if polished[1] > value:
            policies, value, source = polished[0], polished[1], "polished"
    return TeamPolicyResult(tuple(p.copy() for p in policies), value, objective,
                            layout.coupling, baseline, source, evaluations)


# ----------------------------------------------------------------------------- joint policy


def team_fence_ppd(model: FenceModel, policies: Any = None, *,
                   joint_policy: JointPolicyResult | FloatArray | None = None,
                   start: object = None) -> dict[str, FloatArray]:
    """Long-run average and worst ppd of every global segment under a team's policy.

    Exactly one of ``policies`` (one (d_r, 2) array per robot, or one array / number for all;
    drawn with the model's coupling) and ``joint_policy`` (an (n, k) table over
    :func:`joint_states`; independent draws given the joint state).

    Returns
    -------
    dict with ``"average"`` and ``"worst"``: ndarray, float64, shape (N,)
        ``sum_S pi(S) ppd_j(S)`` (what the blind intruder faces) and ``min over recurrent S of
        ppd_j(S)`` (occupied or not), S the joint states.
    """
    if (policies is None) == (joint_policy is None):
        raise ParameterError("policies", "give exactly one of policies and joint_policy")
    if joint_policy is not None:
        joint, prob = _joint_policy_chain(model, joint_policy, start)
    else:
        layout = team_layout(model)
        state = _check_start(layout, start)
        if _needs_structure(layout):
            return _structured_fence_ppd(model, _policies(layout, policies), state)
        joint = _joint(layout, state)
        q = _straight_of(joint, _policies(layout, policies))
        prob = _outcome_probabilities(q, joint.in_g, layout.coupling)
    reachable, closed, freq = _closed_frequencies(joint, prob)
    ppd = _ppd(joint, prob, reachable)
    return {"average": np.asarray(freq @ ppd, dtype=np.float64),
            "worst": np.asarray(ppd[closed].min(axis=0), dtype=np.float64)}


def _structured_fence_ppd(model: FenceModel, policies: Sequence[FloatArray], start: Start
                          ) -> dict[str, FloatArray]:
    """:func:`team_fence_ppd` by structure (independent robots, :mod:`analytic.structured`)."""
    import analytic.structured as structured
    from analytic.team import (
        _robot_chains,
        _section_of,
        _structured_inputs,
        team_policies,
    )

    robots = _robot_chains(model, team_policies(model, list(policies)))
    flat = tuple(_section_of(model, r).state_index(*s) for r, s in enumerate(start))
    structure, laws, supports = _structured_inputs(robots, model, flat)
    return {"average": structured.average_ppd(structure, laws, supports),
            "worst": structured.worst_ppd(structure, laws, supports)}


#: the joint-policy optimiser's team size limit (its parameters grow with the joint chain)
MAX_JOINT_ROBOTS = 2


def optimize_joint_policy(model: FenceModel, objective: str = "strong", start: object = None,
                          *, seed: int = 0, restarts: int = 3, iterations: int = 150,
                          per_robot: TeamPolicyResult | None = None,
                          seeds: Sequence[Sequence[FloatArray]] = ()) -> JointPolicyResult:
    """The best joint policy found for a small team (k = 2; robots that see each other).

    Each robot's straight-probability is a free parameter of every joint state; draws are
    independent given the joint state. Candidates: the best per-robot policies under
    independent draws (``per_robot``, computed when omitted) lifted to joint states, and
    gradient ascent on the relaxed objective from it and from random points, snapped; every
    candidate evaluated exactly. Never worse than ``per_robot``'s value when that was computed
    with independent draws.
    """
    layout = team_layout(model)
    objective = team_objective(objective, "optimize_joint_policy")
    if layout.num_robots > MAX_JOINT_ROBOTS:
        raise ParameterError("num_robots", f"num_robots={layout.num_robots}: the joint-policy "
                                           f"optimiser handles teams of at most "
                                           f"{MAX_JOINT_ROBOTS} robots")
    state = _check_start(layout, start)
    seed = check_int("seed", seed, 0)
    restarts = check_int("restarts", restarts, 1)
    iterations = check_int("iterations", iterations, 1)
    joint = _joint(layout, state)
    _check_work(joint, "optimize_joint_policy")
    if per_robot is None:
        independent = _with_coupling(model, "independent")
        per_robot = optimize_team_policy(independent, objective, start, seed=seed)
    evaluations = 0

    def exact(table: FloatArray) -> float:
        nonlocal evaluations
        evaluations += 1
        q = _joint_q(joint, table)
        return _objective_value(joint, _outcome_probabilities(q, joint.in_g, "independent"),
                                objective)

    lifted = _straight_of(joint, per_robot.policies)
    candidates = [(exact(lifted), "per_robot", lifted)]
    for extra in seeds:  # more per-robot policies, lifted to joint states
        table = _straight_of(joint, _policies(layout, list(extra)))
        candidates.append((exact(table), "seeded", table))
    team = _TorchTeam(joint, objective)
    torch = team.torch
    fixed = torch.from_numpy(~np.stack([rb.choice[joint.states[:, r]]
                                        for r, rb in enumerate(joint.robots)], axis=1))

    def make_q(q: Any) -> Any:
        return torch.where(fixed, torch.ones_like(q), q)

    rng = np.random.default_rng(seed)
    begins = [max(candidates, key=lambda c: c[0])[2]] + [
        rng.uniform(0.1, 0.9, size=lifted.shape) for _ in range(restarts - 1)]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for begin in begins:
            result = _ascend(team, make_q, _logit(begin), "independent", iterations)
            for label, table in [("gradient", result)] + [("snapped", s) for s in _snaps(result)]:
                candidates.append((exact(table), label, table))
    finally:
        torch.set_num_threads(threads)
    value, source, table = max(candidates, key=lambda c: c[0])
    return JointPolicyResult(_joint_state_triples(joint), _joint_q(joint, table), value,
                             objective, candidates[0][0], source, evaluations, layout.tau)


def _with_coupling(model: FenceModel, coupling: str) -> FenceModel:
    """The same model with another coupling (models without the field are coordinated)."""
    import dataclasses

    if getattr(model, "coupling", None) == coupling:
        return model
    return dataclasses.replace(model, coupling=coupling)  # type: ignore[arg-type]


def brute_force_grid(model: FenceModel, objective: str, grid: Sequence[float],
                     start: object = None) -> tuple[float, tuple[FloatArray, ...]]:
    """Best per-robot policy over every policy whose choices lie on ``grid`` (tiny cases).

    Enumerates ``len(grid) ** choices`` policies: for tests on tiny fences only.
    """
    layout = team_layout(model)
    objective = team_objective(objective, "brute_force_grid")
    joint = _joint(layout, _check_start(layout, start))
    slots = [(r, int(p), int(h)) for r, rb in enumerate(joint.robots)
             for p in range(rb.d) for h in range(2) if _is_choice(rb, p, h)]
    best_value, best = -1.0, tuple(np.ones((d, 2)) for d in layout.lengths)
    for values in itertools.product(grid, repeat=len(slots)):
        pols = [np.ones((d, 2)) for d in layout.lengths]
        for (r, p, h), v in zip(slots, values, strict=True):
            pols[r][p, h] = v
        q = _straight_of(joint, pols)
        v = _objective_value(joint, _outcome_probabilities(q, joint.in_g, layout.coupling),
                             objective)
        if v > best_value:
            best_value, best = v, tuple(pols)
    return best_value, best


def _is_choice(rb: _Robot, pos: int, h: int) -> bool:
    s = np.flatnonzero((rb.pos == pos) & (rb.h == h) & rb.choice)
    return bool(s.size)
