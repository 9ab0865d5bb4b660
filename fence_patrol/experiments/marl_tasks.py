"""The scenario suites as MARL tasks: the env of each scenario, for any library.

:func:`scenario_env_config` gives the keyword arguments of
:func:`fence_env.fence_patrol_v0.parallel_env` that make a scenario of the paper's suite or of
the coupled suite; :mod:`fence_patrol.experiments.benchmarl_tasks` wraps them as BenchMARL tasks
(in BenchMARL's venv), and the scenario's exact references
(:func:`fence_patrol.experiments.scenarios.coupled_reference_values`) give the optimality gap of
whatever a library trains there (:func:`fence_env.score_policy`).
"""

from __future__ import annotations

from typing import Any

from analytic.errors import ParameterError
from fence_patrol.experiments.scenarios import (
    COUPLED_SCENARIOS,
    INTRUDER_OBJECTIVE,
    SCENARIOS,
    CoupledScenario,
    Scenario,
    any_scenario,
)

__all__ = ["DEFAULT_ATTACK_RATE", "DEFAULT_MAX_CYCLES", "scenario_env_config", "task_names"]

#: Episode length of a task (BenchMARL's ``max_steps``): a few penetration times.
DEFAULT_MAX_CYCLES = 100
#: Intruder arrivals per step in a task's env (the env's default is 0.1).
DEFAULT_ATTACK_RATE = 0.3


def task_names() -> tuple[str, ...]:
    """Every scenario of the two suites, in their order (the task enum's members, lower case)."""
    every: tuple[Scenario | CoupledScenario, ...] = (*SCENARIOS, *COUPLED_SCENARIOS)
    return tuple(s.name for s in every)


def scenario_env_config(name: str, *, intruder: str | None = None, observe: str = "own",
                        attack_rate: float = DEFAULT_ATTACK_RATE,
                        max_cycles: int = DEFAULT_MAX_CYCLES) -> dict[str, Any]:
    """The keyword arguments of :func:`fence_env.fence_patrol_v0.parallel_env` of a scenario.

    Parameters
    ----------
    name : str
        A scenario of the paper's suite or of the coupled suite.
    intruder : str, optional
        The env's intruder; default the scenario's first (the coupled suite's is
        ``full_knowledge``).
    observe : {"own", "team"}
    attack_rate : float
    max_cycles : int

    Returns
    -------
    dict
        JSON-able: fence fields, ``intruder``, ``observe``, ``attack_rate``, ``max_cycles``.
    """
    scenario: Scenario | CoupledScenario = any_scenario(name)
    chosen = scenario.intruders[0] if intruder is None else intruder
    if chosen not in INTRUDER_OBJECTIVE:
        raise ParameterError("intruder", f"intruder must be one of {tuple(INTRUDER_OBJECTIVE)}, "
                                         f"got {intruder!r}")
    config: dict[str, Any] = {
        "num_segments": scenario.num_segments, "num_robots": scenario.num_robots,
        "tau": scenario.tau, "penetration_time": scenario.penetration_time,
        "p_detect": scenario.p_detect, "intruder": chosen, "observe": observe,
        "attack_rate": attack_rate, "max_cycles": max_cycles}
    if isinstance(scenario, CoupledScenario):
        config["coupling"] = scenario.coupling
        if scenario.territories is not None:
            config["territories"] = [list(t) for t in scenario.territories]
        elif scenario.overlap:
            config["overlap"] = scenario.overlap
        if scenario.sensing is not None:
            config["sensing"] = {int(o): float(q) for o, q in scenario.sensing}
    else:
        config["topology"] = scenario.topology
    return config
