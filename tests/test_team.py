"""analytic.team on the paper's layout (today's numbers), its limits and its bad input."""

from __future__ import annotations

import numpy as np
import pytest

from analytic.errors import ParameterError
from analytic.model import FenceModel
from analytic.objectives import OBJECTIVES, policy_value
from analytic.ppd import fence_ppd, ppd_table
from analytic.team import (
    _team_value,
    joint_policy_ppd,
    joint_policy_value,
    robot_ppd_table,
    team_policies,
    team_ppd,
    team_states,
    team_value,
)
from fence_patrol.experiments.scenarios import SCENARIOS

EXACT = 1e-12


@pytest.mark.parametrize("scenario", SCENARIOS, ids=lambda s: s.name)
def test_default_layout_keeps_todays_values(scenario: object) -> None:
    """Over the scenario suite: team_value is policy_value (the lockstep shortcut bit for bit,
    the joint machinery to 1e-12), team_ppd is fence_ppd, robot_ppd_table is ppd_table."""
    model = scenario.model  # type: ignore[attr-defined]
    s = model.section
    rng = np.random.default_rng(len(scenario.name))  # type: ignore[attr-defined]
    start = [(0, 0, 0)] * model.num_robots
    for policy in (np.ones((s.d, 2)), rng.uniform(0.05, 0.95, (s.d, 2))):
        pols = team_policies(model, policy)
        for objective in OBJECTIVES:
            expected = policy_value(s.d, s.t, s.tau, s.p_d, policy, objective, s.topology)
            assert team_value(model, policy, objective) == expected
            general = objective != "strong_avg" or model.num_robots <= 3
            if general:  # strong_avg on the team's joint chain: small teams only
                got = _team_value(model, pols, objective, team_states(model, start), fast=False)
                assert abs(got - expected) <= EXACT, (objective, got, expected)
    policy = rng.uniform(0.05, 0.95, (s.d, 2))
    states = [(int(rng.integers(s.d)), int(rng.integers(2)), int(rng.integers(s.turn_axis)))
              for _ in range(model.num_robots)]
    if s.topology == "ring":
        states = [states[0]] * model.num_robots
    np.testing.assert_allclose(team_ppd(model, policy, states), fence_ppd(model, policy, states),
                               rtol=0, atol=EXACT)
    table = robot_ppd_table(model, model.num_robots - 1, policy)
    own = slice(model.num_segments - s.d, model.num_segments)
    reference = ppd_table(s.d, s.t, s.tau, s.p_d, policy, s.topology).reshape(-1, s.d)
    np.testing.assert_allclose(table[:, own], reference, rtol=0, atol=EXACT)
    assert not table[:, :model.num_segments - s.d].any()


def test_independent_draws_are_the_product_formula() -> None:
    model = FenceModel(9, 2, 2, 6, territories=((0, 5), (3, 8)), sensing={0: 0.8, 1: 0.3},
                       coupling="independent")
    rng = np.random.default_rng(5)
    policies = [rng.uniform(0.1, 0.9, (6, 2)), rng.uniform(0.1, 0.9, (6, 2))]
    tables = [robot_ppd_table(model, r, policies[r]) for r in range(2)]
    states = [(2, 1, 1), (4, 0, 0)]
    flat = [(pos * 2 + h) * 2 + c for pos, h, c in states]
    expected = 1 - (1 - tables[0][flat[0]]) * (1 - tables[1][flat[1]])
    np.testing.assert_allclose(team_ppd(model, policies, states), expected, rtol=0, atol=EXACT)
    coordinated = FenceModel(9, 2, 2, 6, territories=((0, 5), (3, 8)), sensing={0: 0.8, 1: 0.3})
    shared = team_ppd(coordinated, policies, states)
    # only the segments both robots can sense differ between the couplings
    np.testing.assert_allclose(shared[:2], expected[:2], rtol=0, atol=EXACT)
    assert np.abs(shared - expected).max() > 1e-6


def test_eight_robots_with_overlap_are_exact_where_they_decompose() -> None:
    """k = 8 with overlap 1: strong and blind by sub-team (pairs of neighbours); strong_avg
    needs the whole joint chain and is refused up front with the estimate."""
    model = FenceModel(64, 8, 1, 12, overlap=1, sensing={-1: 0.2, 0: 0.9, 1: 0.5})
    policies = [np.full((d, 2), 0.6) for d in model.territory_lengths]
    strong = team_value(model, policies, "strong")
    blind = team_value(model, policies, "blind")
    assert 0.0 < strong < blind < 1.0
    with pytest.raises(ParameterError, match=r"up to 2\.07e\+10 states") as err:
        team_value(model, policies, "strong_avg")
    assert err.value.parameter == "num_robots"


@pytest.mark.parametrize(("call", "parameter", "pattern"), [
    (lambda m: team_ppd(m, 0.5, [(0, 0, 0)]), "states", r"one \(pos, h, c\) per robot"),
    (lambda m: team_ppd(m, 0.5, [(0, 0, 0), (5, 0, 0)]), "states[1]", r"0 <= pos < 5"),
    (lambda m: team_ppd(m, np.full((4, 2), 0.5), [(0, 0, 0)] * 2), "policies",
     r"equal length"),
    (lambda m: team_ppd(m, [0.5, 1.5], [(0, 0, 0)] * 2), "policies[1]", r"1\.5"),
    (lambda m: team_ppd(m, [0.5], [(0, 0, 0)] * 2), "policies", r"one \(d_r, 2\) array"),
    (lambda m: team_value(m, 0.5, "fast"), "objective", r"'fast'"),
    (lambda m: team_value(m, 0.5, "weak", [(0, 2, 0)] * 2), "start[0]", r"\(0, 2, 0\)"),
    (lambda m: robot_ppd_table(m, 2, 0.5), "robot", r"robot must be < num_robots=2, got 2"),
    (lambda m: robot_ppd_table(m, 0, np.full((3, 2), 0.5)), "policy", r"\(4, 2\)"),
    (lambda m: team_ppd("m", 0.5, []), "model", r"FenceModel"),
    (lambda m: joint_policy_ppd(m, np.full((8, 8, 2), 0.5), [(0, 0, 0)] * 2), "joint_policy",
     r"shape \(8, 10, 2\)"),
    (lambda m: joint_policy_value(m, np.full((8, 10, 2), 1.5), "weak"), "joint_policy",
     r"1\.5 at \(0, 0, 0\)"),
    (lambda m: joint_policy_value(m, np.full((8, 10, 2), 0.5), "x"), "objective", r"'x'"),
])
def test_bad_input(call: object, parameter: str, pattern: str) -> None:
    model = FenceModel(9, 2, 1, 4, territories=((0, 3), (4, 8)))
    with pytest.raises(ParameterError, match=pattern) as err:
        call(model)  # type: ignore[operator]
    assert err.value.parameter == parameter


def test_ring_moves_in_unison() -> None:
    model = FenceModel(12, 3, 1, 5, topology="ring", sensing={0: 0.9, 1: 0.4})
    with pytest.raises(ParameterError, match="unison") as err:
        team_ppd(model, 0.5, [(0, 0, 0), (1, 0, 0), (0, 0, 0)])
    assert err.value.parameter == "states"
    with pytest.raises(ParameterError, match="unison"):
        team_value(model, [0.5, 0.6, 0.5], "weak")
    # the ring with one segment ahead: every robot's segment ahead is the next robot's
    ppd = team_ppd(model, 0.5, [(1, 0, 0)] * 3)
    np.testing.assert_allclose(ppd[[1, 5, 9]], ppd[1])
    assert 0 < team_value(model, 0.5, "strong") <= team_value(model, 0.5, "weak") <= 1


@pytest.mark.parametrize(("tau", "coupling"), [(1, "coordinated"), (2, "independent"),
                                               (0, "independent")])
def test_team_average_ppd_on_sections_is_the_one_robot_average(tau: int, coupling: str) -> None:
    # an independent path: analytic.objectives' long-run frequencies and average_ppd per section
    from analytic.objectives import average_ppd, long_run_frequencies
    from analytic.ppd import ppd_table
    from analytic.team import team_average_ppd

    model = FenceModel(10, 2, tau, 6, 0.8, coupling=coupling)
    policy = np.random.default_rng(tau).uniform(0.2, 0.9, size=(5, 2))
    one = average_ppd(long_run_frequencies(5, tau, policy, "line", (0, 0, 0)),
                      ppd_table(5, 6, tau, 0.8, policy))
    np.testing.assert_allclose(team_average_ppd(model, policy), np.tile(one, 2), atol=1e-12)
