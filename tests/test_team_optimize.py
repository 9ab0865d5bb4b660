"""Tests of analytic.team_optimize: FindP per robot, per-robot and joint-policy optimisers.

Oracles: today's one-robot optimisers on the paper's layout; analytic.team.team_value (an
independent implementation of the joint chain; the optimisers' own exact values,
``_joint_chain_value``, are checked against it) for every value reported; brute-force grids
over deterministic / gridded policies on tiny fences; finite differences for the gradients.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from analytic import team_optimize as to
from analytic.errors import ParameterError
from analytic.model import FenceModel
from analytic.objectives import policy_value
from analytic.optimize import find_p, optimize_policy
from analytic.team import team_value

OBJECTIVES = ("strong", "strong_avg", "weak", "blind")
#: a tiny overlapping fence: two robots on 0-2 and 2-4 (segment 2 shared), sensing ahead
TINY = dict(num_segments=5, num_robots=2, tau=1, penetration_time=4,
            territories=((0, 2), (2, 4)), sensing={0: 0.9, 1: 0.4})


def test_default_layout_agrees_with_the_one_robot_optimisers() -> None:
    model = FenceModel(8, 2, 1, 5, 0.9)
    for objective in ("strong", "weak"):
        team = to.optimize_team_policy(model, objective)
        one = optimize_policy(4, 5, 1, 0.9, objective)
        assert team.value == one.value
        for policy in team.policies:
            np.testing.assert_array_equal(policy, one.straight)
        best_p = find_p(4, 5, 1, 0.9, objective)[0]
        assert to.team_find_p(model, objective).straight == (best_p, best_p)
        # the general joint-chain evaluator gives the same number for that policy
        assert to._joint_chain_value(model, list(team.policies), objective) == pytest.approx(
            policy_value(4, 5, 1, 0.9, one.straight, objective), abs=1e-12)


@pytest.mark.parametrize("coupling", [
    "coordinated", pytest.param("independent", marks=pytest.mark.slow)])
def test_evaluator_matches_team_value(coupling: str) -> None:
    rng = np.random.default_rng(0)
    for model in (FenceModel(**TINY, coupling=coupling),
                  FenceModel(10, 2, 0, 6, 0.9, overlap=2, coupling=coupling),
                  FenceModel(9, 3, 2, 5, sensing={-1: 0.3, 0: 0.7},
                             territories=((0, 3), (2, 6), (5, 8)), coupling=coupling)):
        for objective in OBJECTIVES:
            pols = [rng.uniform(0.1, 0.9, (d, 2)) for d in model.territory_lengths]
            for policies in (pols, [np.round(p) for p in pols]):
                assert to._joint_chain_value(model, policies, objective) == pytest.approx(
                    team_value(model, policies, objective), abs=1e-12)


@pytest.mark.parametrize(("coupling", "objective"), [
    *(("coordinated", o) for o in OBJECTIVES),
    *(pytest.param("independent", o, marks=pytest.mark.slow) for o in OBJECTIVES)])
def test_optimiser_beats_findp_constants_and_a_deterministic_brute_force(
        coupling: str, objective: str) -> None:
    model = FenceModel(**TINY, coupling=coupling)
    result = to.optimize_team_policy(model, objective, restarts=3, iterations=60)
    assert result.value == pytest.approx(team_value(model, list(result.policies), objective),
                                         abs=1e-12)
    assert result.value >= result.find_p.value - 1e-12
    # FindP per robot is at least every constant pair of a grid of step 1/10
    grid = np.linspace(0.0, 1.0, 11)
    best_constant = max(to._joint_chain_value(model, [float(a), float(b)], objective)
                        for a, b in itertools.product(grid, grid))
    assert result.find_p.value >= best_constant - 1e-12
    # and the per-state optimum at least every deterministic policy (2^8 of them)
    brute, _ = to.brute_force_grid(model, objective, (0.0, 1.0))
    assert result.value >= brute - 1e-9


@pytest.mark.slow
def test_brute_force_on_a_half_grid_is_reached_or_beaten() -> None:
    model = FenceModel(**TINY)
    brute, _ = to.brute_force_grid(model, "blind", (0.0, 0.5, 1.0))
    result = to.optimize_team_policy(model, "blind", restarts=3, iterations=100)
    assert result.value >= brute - 1e-9


def test_joint_policy_beats_the_per_robot_start_and_is_evaluated_exactly() -> None:
    model = FenceModel(**TINY, coupling="independent")
    for objective in ("strong", "blind"):
        per_robot = to.optimize_team_policy(model, objective, restarts=1, iterations=30)
        joint = to.optimize_joint_policy(model, objective, restarts=2, iterations=40,
                                         per_robot=per_robot)
        assert joint.per_robot_value == pytest.approx(per_robot.value, abs=1e-12)
        assert joint.value >= per_robot.value - 1e-12
        assert joint.value == pytest.approx(to.joint_policy_value(model, joint, objective),
                                            abs=1e-12)
        assert joint.states.shape == (joint.straight.shape[0], 2, 3)
        # analytic.team's own joint-policy evaluator agrees
        from analytic.team import joint_policy_value
        assert joint_policy_value(model, joint.dense(model.territory_lengths), objective) == \
            pytest.approx(joint.value, abs=1e-12)
    with pytest.raises(ParameterError, match="num_robots"):
        to.optimize_joint_policy(FenceModel(6, 3, 1, 3, 0.9), "strong")


@pytest.mark.parametrize("tau", [1, 2])
def test_joint_policy_ppd_is_analytic_teams_in_every_joint_state(tau: int) -> None:
    """The ppd a full-knowledge intruder reads off a joint policy, on the reachable joint
    chain, against analytic.team.joint_policy_ppd (the product space, tested against the
    enumeration oracle) in every joint state."""
    from analytic.team import joint_policy_ppd as product_space_ppd

    model = FenceModel(**{**TINY, "tau": tau})
    states = to.joint_states(model)
    rng = np.random.default_rng(4)
    table = rng.uniform(0.0, 1.0, size=(states.shape[0], 2))
    table[rng.random(table.shape) < 0.2] = 1.0  # some certain choices too
    table[rng.random(table.shape) < 0.1] = 0.0
    ppd = to.joint_policy_ppd(model, table)
    assert ppd.shape == (states.shape[0], model.num_segments)
    m = max(tau, 1)
    sizes = [2 * d * m for d in model.territory_lengths]
    dense = np.ones((*sizes, 2))
    flat = (states[:, :, 0] * 2 + states[:, :, 1]) * m + states[:, :, 2]
    dense[tuple(flat.T)] = table
    for i in range(states.shape[0]):
        expected = product_space_ppd(model, dense, [tuple(row) for row in states[i]])
        np.testing.assert_allclose(ppd[i], expected, rtol=0, atol=1e-12)
    with pytest.raises(ParameterError, match="joint_policy"):
        to.joint_policy_ppd(model, table[:-1])
    # every objective from one solve of the chain: the per-objective values, bit for bit
    values = to.joint_policy_values(model, table, OBJECTIVES)
    assert values == {o: to.joint_policy_value(model, table, o) for o in OBJECTIVES}


def test_gradients_are_exact() -> None:
    """The sparse forward/adjoint pairs against central finite differences."""
    import torch

    model = FenceModel(**TINY)
    layout = to.team_layout(model)
    joint = to._joint(layout, to._check_start(layout, None))
    rng = np.random.default_rng(1)
    q0 = rng.uniform(0.2, 0.8, (joint.n, 2))
    direction = rng.normal(size=q0.shape)
    for objective in OBJECTIVES:
        team = to._TorchTeam(joint, objective)
        for coupling in ("independent", "coordinated"):
            q = torch.tensor(q0, requires_grad=True)
            team.value(team.outcome(q, coupling), 0.05).backward()
            assert q.grad is not None
            analytic = float((q.grad.numpy() * direction).sum())

            def f(x: np.ndarray, c: str = coupling, tm: to._TorchTeam = team) -> float:
                return float(tm.value(tm.outcome(torch.tensor(x), c), 0.05))

            eps = 1e-6
            numeric = (f(q0 + eps * direction) - f(q0 - eps * direction)) / (2 * eps)
            assert analytic == pytest.approx(numeric, rel=1e-5, abs=1e-8)


def test_embedding_the_sections_keeps_their_strong_value() -> None:
    sections = FenceModel(8, 2, 1, 6, 0.9)
    best = optimize_policy(4, 6, 1, 0.9, "strong")
    whole = FenceModel(8, 2, 1, 6, 0.9, territories=((0, 7), (0, 7)))
    embedded = to.embed_policies(sections, [best.straight] * 2, whole)
    assert team_value(whole, list(embedded), "strong") == pytest.approx(best.value, abs=1e-12)
    with pytest.raises(ParameterError, match="territories"):
        to.embed_policies(whole, list(embedded), sections)


def test_deprecated_aliases_warn_and_are_the_team_evaluators() -> None:
    model = FenceModel(**TINY)
    policies = [np.full((3, 2), 0.3), np.full((3, 2), 0.7)]
    for objective in OBJECTIVES:
        with pytest.warns(DeprecationWarning, match="team_value"):
            value = to.joint_chain_value(model, policies, objective)
        assert value == team_value(model, policies, objective)
        # and the optimisers' own computation is the same quantity
        assert to._joint_chain_value(model, policies, objective) == pytest.approx(value,
                                                                                  abs=1e-12)
    from analytic.team import team_average_ppd

    with pytest.warns(DeprecationWarning, match="team_average_ppd"):
        coverage = to.team_coverage(model, 0.5, start=[(1, 0, 0), (0, 1, 0)])
    np.testing.assert_array_equal(coverage, team_average_ppd(model, 0.5, [(1, 0, 0), (0, 1, 0)]))
    np.testing.assert_allclose(coverage, to.team_fence_ppd(
        model, 0.5, start=[(1, 0, 0), (0, 1, 0)])["average"], atol=1e-12)


def test_refusals() -> None:
    big = FenceModel(24, 3, 1, 12, 0.9, territories=((0, 23),) * 3)
    with pytest.raises(ParameterError, match="num_robots"):
        to.optimize_team_policy(big, "strong")
    huge = FenceModel(32, 4, 1, 12, 0.9, territories=((0, 31),) * 4)
    with pytest.raises(ParameterError, match="num_robots"):  # refused while enumerating
        to._joint_chain_value(huge, 0.5, "blind")
    states, work = to.joint_work(huge)  # a lower bound, for estimates
    assert work > 4 * to.MAX_JOINT_WORK and states > 0
    with pytest.raises(ParameterError, match="start"):
        to._joint_chain_value(FenceModel(**TINY), 0.5, "strong", start=[(0, 0, 0)])
    with pytest.raises(ParameterError, match="objective"):
        to.team_find_p(FenceModel(**TINY), "nope")


def test_team_fence_ppd_of_a_joint_policy_that_ignores_the_other_robot_is_the_per_robot_one(
) -> None:
    """A joint table that reads each robot's own row of per-robot tables is those tables
    (independent draws): the same ppd along the fence, average and worst."""
    model = FenceModel(**TINY, coupling="independent")
    rng = np.random.default_rng(7)
    tables = [rng.uniform(0.2, 0.95, size=(d, 2)) for d in model.territory_lengths]
    states = to.joint_states(model)
    lifted = np.stack([tables[r][states[:, r, 0], states[:, r, 1]] for r in range(2)], axis=1)
    per_robot = to.team_fence_ppd(model, tables)
    joint = to.team_fence_ppd(model, joint_policy=lifted)
    for name in ("average", "worst"):
        assert per_robot[name].shape == (model.num_segments,)
        np.testing.assert_allclose(joint[name], per_robot[name], rtol=0, atol=1e-12)
    assert (joint["worst"] <= joint["average"] + 1e-12).all()
    skewed = lifted.copy()
    skewed[states[:, 1, 0] == 0, 0] = 0.05  # robot 0 turns whenever robot 1 is at its start
    assert np.abs(to.team_fence_ppd(model, joint_policy=skewed)["average"]
                  - joint["average"]).max() > 1e-3
    with pytest.raises(ParameterError, match="exactly one"):
        to.team_fence_ppd(model, tables, joint_policy=lifted)


def test_the_joint_start_fixes_the_robots_phase_so_sections_can_score_more_than_territories(
) -> None:
    """Why the equal sections' optimum (0.2357 on c_overlap1) beats the best policies found on
    the overlapping territories (0.1571): the two layouts start the team in different classes
    of the joint chain. Every step flips (global position + heading + turn counter) mod 2 of a
    robot when tau = 1, so the robots' relative parity never changes under any policy; the
    territories' default start (robot 1 at global 5) has the other parity than the sections'
    (robot 1 at global 6). From the sections' start the embedded sections policy scores exactly
    the sections' value on the territories."""
    sections = FenceModel(12, 2, 1, 6, 0.9)
    territories = FenceModel(12, 2, 1, 6, 0.9, overlap=1)
    states = to.joint_states(territories)  # every joint state reachable from the default start
    first = np.array([a for a, _ in territories.territories])
    parity = (states[:, :, 0] + first + states[:, :, 1] + states[:, :, 2]) % 2
    assert np.unique((parity[:, 0] - parity[:, 1]) % 2).tolist() == [1]
    assert states.shape[0] == (2 * 7) ** 2 // 2  # half of the product space
    best = to.optimize_team_policy(sections, "strong_avg", restarts=1, iterations=30)
    embedded = to.embed_policies(sections, best.policies, territories)
    sections_start = [(0, 0, 0), (1, 0, 0)]  # robot 1 at global 6, its section's lower end
    assert team_value(territories, list(embedded), "strong_avg", start=sections_start) == \
        pytest.approx(best.value, abs=1e-12)
    assert team_value(territories, list(embedded), "strong_avg") < best.value - 0.05
