"""Objectives are declared in one registry (analytic.objective_registry): a toy one, added by
one line, gets exact values through the public API, and wrong names are refused."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from analytic import (
    FenceModel,
    find_p,
    policy_value,
    ppd_table,
    recurrent_states,
    state_values,
    team_ppd,
    team_value,
    team_values,
)
from analytic.errors import ParameterError
from analytic.objective_registry import (
    LongRun,
    ObjectiveSpec,
    StateValue,
    objective_spec,
    register_objective,
    registered_objectives,
    unregister_objective,
)
from analytic.objectives import ALL_OBJECTIVES
from analytic.team_optimize import _joint_chain_value, joint_states

TOY = "weak_worst"


@pytest.fixture
def toy() -> Iterator[ObjectiveSpec]:
    """A random-segment intruder that waits for the recurrent state of least mean ppd."""
    spec = register_objective(ObjectiveSpec(TOY, StateValue.WEAK, LongRun.WORST_RECURRENT))
    yield spec
    unregister_objective(TOY)  # the registry is global: leave it as the other tests expect


def test_built_in_objectives_are_registered_with_their_properties() -> None:
    assert registered_objectives()[:len(ALL_OBJECTIVES)] == ALL_OBJECTIVES
    assert objective_spec("strong").long_run is LongRun.WORST_RECURRENT
    assert objective_spec("strong_avg").state_value is StateValue.STRONG
    assert objective_spec("weak").segment_split == "sum"
    assert objective_spec("blind").segment_split == "min"
    assert not objective_spec("blind").sees_state
    assert objective_spec("patient").takes_patience
    assert not objective_spec("patient").for_teams
    assert objective_spec("strong_avg").segment_split is None


def test_toy_objective_on_one_section_is_exact(toy: ObjectiveSpec) -> None:
    d, t, tau, p_d = 5, 4, 1, 0.8
    rng = np.random.default_rng(3)
    policy = rng.uniform(0.1, 0.9, (d, 2))
    policy[2] = (1.0, 0.0)  # 0/1 entries: some states become transient
    # by hand from the public pieces: weak value of every state, least over the recurrent ones
    _, weak = state_values(ppd_table(d, t, tau, p_d, policy))
    recurrent = recurrent_states(d, tau, policy)
    assert not recurrent.all()  # the minimum is over a proper subset of the states
    assert policy_value(d, t, tau, p_d, policy, TOY) == float(weak[recurrent].min())
    # the per-location view is the weak value of the state, as for "weak"
    assert policy_value(d, t, tau, p_d, policy, TOY, start=(1, 1, 0)) == float(weak[1, 1, 0])
    assert policy_value(d, t, tau, p_d, policy, TOY, start=(1, 1, 0)) == \
        policy_value(d, t, tau, p_d, policy, "weak", start=(1, 1, 0))
    # the weakest recurrent state is no better than the long-run average of the weak value
    assert policy_value(d, t, tau, p_d, policy, TOY) < policy_value(d, t, tau, p_d, policy, "weak")
    # the optimiser takes it too: FindP's value is the objective at its p
    p, value = find_p(d, t, tau, p_d, TOY)
    assert value == pytest.approx(policy_value(d, t, tau, p_d, p, TOY), abs=1e-12)
    with pytest.raises(ParameterError, match="patience=3 is only for") as err:
        policy_value(d, t, tau, p_d, policy, TOY, patience=3)
    assert err.value.parameter == "patience"


def test_toy_objective_on_a_team_is_exact(toy: ObjectiveSpec) -> None:
    model = FenceModel(6, 2, tau=1, penetration_time=3, p_detect=0.9, coupling="independent")
    policies = [np.full((3, 2), 0.3), np.full((3, 2), 0.6)]
    states = joint_states(model)  # the joint states reachable from every robot at (0, 0, 0)
    first = [a for a, _ in model.territories]
    weak, strong = [], []
    for row in states:
        ppd = team_ppd(model, policies, [tuple(int(v) for v in s) for s in row])
        free = np.ones(model.num_segments, dtype=bool)
        free[[first[r] + int(row[r, 0]) for r in range(model.num_robots)]] = False
        weak.append(ppd[free].mean())
        strong.append(ppd[free].min())
    # with p in (0, 1) every reachable joint state is recurrent; "strong" (least strong
    # value over the recurrent states) checks that premise, the toy objective uses it
    assert team_value(model, policies, "strong") == pytest.approx(min(strong), abs=1e-14)
    expected = min(weak)
    assert team_value(model, policies, TOY) == pytest.approx(expected, abs=1e-14)
    # the other team evaluator (its own joint chain) and the several-objective call agree
    assert _joint_chain_value(model, policies, TOY) == pytest.approx(expected, abs=1e-14)
    assert team_values(model, policies, [TOY, "weak"])[TOY] == team_value(model, policies, TOY)


def test_wrong_names_and_specs_are_refused() -> None:
    with pytest.raises(ValueError, match=r"objective must be one of .*got 'strongest'") as err:
        policy_value(4, 3, 1, 1.0, 0.5, "strongest")
    assert err.value.parameter == "objective"  # type: ignore[attr-defined]
    with pytest.raises(ParameterError, match="objective must be one of"):
        team_value(FenceModel(4, 2), 0.5, 7)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="registered already"):
        register_objective(ObjectiveSpec("weak", StateValue.WEAK, LongRun.AVERAGE))
    with pytest.raises(ParameterError, match="built-in") as err:
        unregister_objective("strong")
    assert err.value.parameter == "name"
    with pytest.raises(ParameterError, match="only it has no state value"):
        ObjectiveSpec("odd", None, LongRun.AVERAGE)
    with pytest.raises(ParameterError, match="only it has no state value"):
        ObjectiveSpec("odd", StateValue.STRONG, LongRun.BLIND)
    with pytest.raises(ParameterError, match="not available for teams") as err:
        team_value(FenceModel(4, 2), 0.5, "patient")
    assert err.value.parameter == "objective"
    assert TOY not in registered_objectives()  # the fixture of the tests above cleaned up
