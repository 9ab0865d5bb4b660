"""The scenario suite: coverage of what users vary, stored reference values, the CLI listing."""

from __future__ import annotations

import json

import numpy as np
import pytest

from analytic.errors import ParameterError
from analytic.model import DEFAULT_FENCE
from analytic.objectives import policy_value
from analytic.optimize import best_optimized_policy, find_p
from fence_patrol.experiments import scenarios as sc

# Stored values are recomputed by the same deterministic code: equal to rounding (1e-9).
TOL = 1e-9


def test_the_suite_spans_what_users_vary() -> None:
    suite = sc.SCENARIOS
    assert len(suite) >= 12
    assert len({s.name for s in suite}) == len(suite)
    default = sc.get_scenario("default")
    assert default.model == DEFAULT_FENCE
    fig4 = sc.get_scenario("figure4").section
    assert (fig4.d, fig4.t) == (5, 5)
    sections = [s.section for s in suite]
    assert {1, 2, 3} <= {s.tau for s in sections}
    p_ds = {s.p_d for s in sections}
    assert min(p_ds) == 0.5 and max(p_ds) == 1.0 and len(p_ds) >= 4
    ds = {s.d for s in sections}
    assert min(ds) == 4 and max(ds) == 16
    ks = {s.num_robots for s in suite}
    assert min(ks) == 1 and max(ks) == 8
    assert any(s.topology == "ring" for s in suite)
    ts = [s.t for s in sections]
    assert max(ts) >= 2 * min(ts)


def _stored() -> dict:
    return json.loads(sc.REFERENCE_FILE.read_text())


def test_every_scenario_is_stored() -> None:
    # Else the sweep's report would run the optimiser (minutes per scenario) on first use.
    stored = _stored()
    assert stored["optimizer"] == sc.OPTIMIZER_SETTINGS
    assert [s.name for s in sc.SCENARIOS if s.name not in stored["scenarios"]] == []


def test_every_listed_intruder_has_a_positive_optimum() -> None:
    stored = _stored()["scenarios"]
    for scenario in sc.SCENARIOS:
        if scenario.name not in stored:
            continue  # test_every_scenario_is_stored reports it
        values = stored[scenario.name]["reference"]
        for intruder, objective in sc.INTRUDER_OBJECTIVE.items():
            positive = values["optimized"][objective] > 1e-12
            # an intruder is trained against exactly where a share of the optimum means something
            assert (intruder in scenario.intruders) == positive, (scenario.name, intruder)


@pytest.mark.parametrize("name", ["short_t", "tau3"])
def test_short_time_scenarios_defeat_every_constant_p(name: str) -> None:
    s = sc.get_scenario(name).section
    values = sc.reference_values(sc.get_scenario(name))
    assert values["findp"]["strong"] < 1e-12
    assert values["optimized"]["strong"] > 0.1
    _, recomputed = find_p(s.d, s.t, s.tau, s.p_d, "strong", s.topology)
    assert recomputed == pytest.approx(0.0, abs=TOL)


def test_every_stored_entry_matches_its_scenario_and_the_sweep_value() -> None:
    stored = _stored()
    for scenario in sc.SCENARIOS:
        if scenario.name not in stored["scenarios"]:
            continue  # test_every_scenario_is_stored reports it
        entry = stored["scenarios"][scenario.name]
        assert entry["section"] == scenario.section_dict(), scenario.name
        s = scenario.section
        for objective in sc.OBJECTIVES:
            sweep = policy_value(s.d, s.t, s.tau, s.p_d, 1.0, objective, s.topology)
            assert entry["reference"]["sweep"][objective] == pytest.approx(sweep, abs=TOL)
            ref = entry["reference"]
            # the optimiser never loses to FindP or the sweep (it starts from both)
            assert ref["optimized"][objective] >= max(ref["findp"][objective],
                                                      ref["sweep"][objective]) - TOL


@pytest.mark.parametrize("name", ["figure4", "d4"])
def test_stored_findp_values_recompute(name: str) -> None:
    scenario = sc.get_scenario(name)
    s = scenario.section
    values = sc.reference_values(scenario)
    for objective in sc.OBJECTIVES:
        _, value = find_p(s.d, s.t, s.tau, s.p_d, objective, s.topology)
        assert values["findp"][objective] == pytest.approx(value, abs=TOL)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["figure4", "d4"])
def test_stored_optimized_values_recompute(name: str) -> None:
    scenario = sc.get_scenario(name)
    s = scenario.section
    values = sc.reference_values(scenario)
    search = sc.OPTIMIZER_SETTINGS
    for objective in sc.OBJECTIVES:
        result = best_optimized_policy(s.d, s.t, s.tau, s.p_d, objective, s.topology, None,
                                       seeds=search["seeds"], settings=search["settings"])
        assert values["optimized"][objective] == pytest.approx(result.value, abs=TOL)


def test_parse_scenarios() -> None:
    assert [s.name for s in sc.parse_scenarios("default, tau2")] == ["default", "tau2"]
    assert len(sc.parse_scenarios("all")) == len(sc.SCENARIOS)
    with pytest.raises(ParameterError) as err:
        sc.parse_scenarios("default,nope")
    assert err.value.parameter == "scenarios" and "nope" in str(err.value)
    with pytest.raises(ParameterError):
        sc.parse_scenarios("default,default")
    with pytest.raises(ParameterError):
        sc.parse_scenarios(" , ")


def test_records_have_the_issue_schema() -> None:
    records = sc.scenario_records(sc.parse_scenarios("default,figure4,ring"))
    keys = {"name", "num_segments", "num_robots", "tau", "penetration_time", "p_detect",
            "topology", "intruders", "reference"}
    for record in records:
        assert keys <= set(record)
        assert set(record["reference"]) == {"sweep", "findp", "optimized"}
        for values in record["reference"].values():
            assert set(values) == {"weak", "strong_avg", "strong"}
    json.dumps(records, allow_nan=False)


def test_best_paper_baseline_is_the_best_of_sweep_findp_opp() -> None:
    scenario = sc.get_scenario("default")
    name, value = sc.best_paper_baseline(scenario, "full_knowledge")
    refs = sc.reference_values(scenario)
    assert value == max(refs[p]["strong_avg"] for p in ("sweep", "findp", "opp"))
    assert refs[name]["strong_avg"] == value


def test_cli_lists_the_suite_as_json(capsys: pytest.CaptureFixture[str]) -> None:
    from fence_patrol.cli import main

    assert main(["scenarios", "--json", "--scenarios", "figure4,d4"]) == 0
    records = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in records] == ["figure4", "d4"]
    assert records[0]["intruders"] == ["random", "full_knowledge"]
    assert records[1]["reference"]["optimized"]["strong"] == pytest.approx(
        sc.reference_values(sc.get_scenario("d4"))["optimized"]["strong"])
    assert main(["scenarios", "--scenarios", "d4"]) == 0
    assert "d4: N=12 k=3 d=4 t=6 tau=1 p_d=0.9 line" in capsys.readouterr().out
    assert main(["scenarios", "--scenarios", "nope"]) == 2
    assert "--scenarios" in capsys.readouterr().err


# ----------------------------------------------------------------------------- coupled suite
def test_the_coupled_suite_spans_overlap_sensing_teams_and_couplings() -> None:
    suite = sc.COUPLED_SCENARIOS
    assert len(suite) >= 6 and len({s.name for s in suite}) == len(suite)
    models = [s.model for s in suite]
    assert not any(m.is_partition for m in models)
    assert {1, 2} <= {s.overlap for s in suite}
    profiles = [m.sensing_profile for m in models]
    ahead = [p for p in profiles if max(p) >= 2]
    # a decaying profile ahead: probabilities fall with the distance
    assert any(all(p[o] > p[o + 1] for o in range(max(p))) for p in ahead)
    assert any(min(p) < 0 for p in profiles)  # sensing behind
    assert any(len(set(m.territory_lengths)) > 1 and s.territories is not None
               for s, m in zip(suite, models, strict=True))  # unequal territories
    assert {2, 3, 4} <= {m.num_robots for m in models}
    assert {m.coupling for m in models} == {"coordinated", "independent"}


def test_every_coupled_scenario_has_stored_references_for_its_fence() -> None:
    stored = json.loads(sc.COUPLED_REFERENCE_FILE.read_text())
    assert stored["optimizer"] == sc.COUPLED_OPTIMIZER_SETTINGS
    for scenario in sc.COUPLED_SCENARIOS:
        entry = stored["scenarios"][scenario.name]
        assert entry["key"] == scenario.key()
        for intruder in scenario.intruders:
            objective = sc.INTRUDER_OBJECTIVE[intruder]
            ref = entry["reference"]
            assert (ref["joint"][objective] is None) == (scenario.num_robots != 2)
            assert ref["independent"][objective] > 0
            if ref["joint"][objective] is not None:  # started from the independent optimum
                assert ref["joint"][objective] >= ref["independent"][objective] - TOL


@pytest.mark.parametrize("name", [s.name for s in sc.COUPLED_SCENARIOS
                                  if s.num_robots <= 3])
def test_stored_coupled_values_are_the_exact_values_of_their_policies(name: str) -> None:
    """Each stored reference is the exact value of its stored policy (independent checks:
    analytic.team.team_value for per-robot policies, the joint chain for joint ones)."""
    from analytic.team import team_value
    from analytic.team_optimize import joint_policy_value

    scenario = sc.get_coupled_scenario(name)
    entry = json.loads(sc.COUPLED_REFERENCE_FILE.read_text())["scenarios"][name]
    for intruder in scenario.intruders:
        objective = sc.INTRUDER_OBJECTIVE[intruder]
        models = {"independent": scenario.model_with(coupling="independent"),
                  "coordinated": scenario.model_with(coupling="coordinated"),
                  "sections": scenario.model_with(territories=None, overlap=0)}
        for policy, model in models.items():
            value = entry["reference"][policy][objective]
            tables = entry["policies"][policy][objective]
            if value is None:
                continue
            assert team_value(model, [np.array(t) for t in tables], objective) == \
                pytest.approx(value, abs=TOL)
        joint = entry["policies"]["joint"][objective]
        if joint is not None:
            assert joint_policy_value(scenario.model, np.array(joint), objective) == \
                pytest.approx(entry["reference"]["joint"][objective], abs=TOL)


def test_a_coupled_reference_is_recomputed() -> None:
    """The cheap part of one scenario's references, recomputed by the seeded optimiser."""
    from analytic.team_optimize import optimize_team_policy

    scenario = sc.get_coupled_scenario("c_behind_k3")
    stored = json.loads(sc.COUPLED_REFERENCE_FILE.read_text())["scenarios"][scenario.name]
    sections = scenario.model_with(territories=None, overlap=0)
    value = optimize_team_policy(sections, "strong_avg", **sc.COUPLED_OPTIMIZER_SETTINGS).value
    assert value == pytest.approx(stored["reference"]["sections"]["strong_avg"], abs=TOL)
