"""The scenario suites as MARL tasks: every scenario's env is the scenario's fence."""

from __future__ import annotations

import json

import pytest

from analytic.errors import ParameterError
from fence_env import fence_patrol_v0
from fence_patrol.experiments.marl_tasks import scenario_env_config, task_names
from fence_patrol.experiments.scenarios import COUPLED_SCENARIOS, SCENARIOS, any_scenario


def test_the_tasks_are_both_suites_in_order() -> None:
    assert task_names() == tuple(s.name for s in (*SCENARIOS, *COUPLED_SCENARIOS))


@pytest.mark.parametrize("name", task_names())
def test_each_task_builds_the_scenarios_fence(name: str) -> None:
    config = scenario_env_config(name, observe="team", max_cycles=9)
    json.dumps(config)  # BenchMARL stores task configs; they must be plain data
    env = fence_patrol_v0.parallel_env(**config)
    assert env.unwrapped.model == any_scenario(name).model
    assert env.unwrapped.observe == "team"
    assert env.unwrapped.max_cycles == 9
    assert config["intruder"] == any_scenario(name).intruders[0]


def test_a_bad_intruder_names_the_argument() -> None:
    with pytest.raises(ParameterError, match="intruder"):
        scenario_env_config("c_overlap1", intruder="psychic")
    with pytest.raises(ParameterError, match="scenario"):
        scenario_env_config("no_such_fence")
