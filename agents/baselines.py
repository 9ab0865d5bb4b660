"""Analytic baseline patrol policies, each a :class:`~agents.base.TablePolicy`.

* :func:`sweep_policy`: the deterministic sweep, ``p = 1`` everywhere (turn only at the ends);
* :func:`findp_policy`: the paper's constant policy, FindP's best constant ``p`` for an objective;
* :func:`paper_opp_policy`: the paper's per-location policy (its Algorithm 3): in free state
  ``(pos, h)`` the robot uses the constant ``p`` that is best *from that state*, the table OpP;
  the table is computed for both headings, which is OpP mirrored (``p[pos, 1] = p[d-1-pos, 0]``
  on the line);
* :func:`optimized_policy`: the best per-state policy ``optimize_policy`` finds for an objective.
"""

from __future__ import annotations

import re

from agents.base import TablePolicy
from analytic.model import SectionModel

#: the policy families of every report and evaluation: name or name + "_" + objective
#: (``optimized_strong``)
POLICY_NAMES: tuple[str, ...] = ("sweep", "findp", "opp", "optimized", "learned")

_OLD_POLICY_NAME = re.compile(r"^(findp|opp|optimi[sz]ed)\[(\w+)\]$|^(optimised)_(\w+)$")


def policy_name(name: str) -> str:
    """The one spelling of a policy name, also from older files.

    ``findp[strong]`` -> ``findp_strong``, ``optimized[weak]`` and ``optimised_weak`` ->
    ``optimized_weak``; names already spelled so are returned as they are.
    """
    match = _OLD_POLICY_NAME.match(name)
    if match is None:
        return name
    family, objective = (match.group(1), match.group(2)) if match.group(1) else (
        match.group(3), match.group(4))
    return f"{'optimized' if family.startswith('optimi') else family}_{objective}"


#: the long-run objectives a baseline is made for (FindP and the optimiser), one per intruder
OBJECTIVES: tuple[str, ...] = ("weak", "strong_avg", "strong", "blind")
#: The objectives the paper's per-location table is defined for (a value *at one state*).
OPP_OBJECTIVES: tuple[str, ...] = ("weak", "strong")


def _check_objective(objective: str, allowed: tuple[str, ...] = OBJECTIVES) -> str:
    if objective not in allowed:
        raise ValueError(f"objective must be one of {allowed}, got {objective!r}")
    return objective


def sweep_policy(section: SectionModel) -> TablePolicy:
    """The deterministic sweep: always straight, so it turns only at the section's ends."""
    return TablePolicy("sweep", section, 1.0)


def findp_policy(section: SectionModel, objective: str) -> TablePolicy:
    """The constant policy ``p = FindP`` maximising the long-run ``objective``."""
    from analytic.optimize import find_p

    _check_objective(objective)
    p, _value = find_p(section.d, section.t, section.tau, section.p_d, objective,
                       section.topology)
    return TablePolicy(f"findp_{objective}", section, float(p))


def paper_opp_policy(section: SectionModel, objective: str = "strong") -> TablePolicy:
    """The paper's per-location policy: the table OpP of Algorithm 3 for both headings.

    Parameters
    ----------
    section : SectionModel
    objective : {"strong", "weak", "strong_avg"}
        The value maximised at each state; ``"strong_avg"`` is a long-run objective with no
        per-location form and is treated as ``"strong"`` (the paper's strong adversary).
    """
    from analytic.optimize import opp_table

    _check_objective(objective)
    per_location = "strong" if objective == "strong_avg" else objective
    table, _values = opp_table(section.d, section.t, section.tau, section.p_d, per_location,
                               section.topology)
    return TablePolicy(f"opp_{per_location}", section, table)


def optimized_policy(section: SectionModel, objective: str, seed: int = 0,
                     restarts: int = 16, iterations: int = 300) -> TablePolicy:
    """The best per-state policy ``analytic.optimize.optimize_policy`` finds for ``objective``."""
    from analytic.optimize import optimize_policy

    _check_objective(objective)
    result = optimize_policy(section.d, section.t, section.tau, section.p_d, objective,
                             section.topology, None, seed=seed, restarts=restarts,
                             iterations=iterations)
    return TablePolicy(f"optimized_{objective}", section, result.straight)


#: one baseline: (family, objective) with family in sweep, findp, opp, optimized
BaselineSpec = tuple[str, str]


def baseline_specs() -> list[BaselineSpec]:
    """Every baseline of the report, in report order (see :func:`baseline_policies`)."""
    return ([("sweep", "")] + [("findp", o) for o in OBJECTIVES]
            + [("opp", o) for o in OPP_OBJECTIVES] + [("optimized", o) for o in OBJECTIVES])


def make_baseline(section: SectionModel, spec: BaselineSpec, seed: int = 0, restarts: int = 16,
                  iterations: int = 300) -> TablePolicy:
    """The baseline ``spec`` of :func:`baseline_specs` for ``section``."""
    family, objective = spec
    if family == "sweep":
        return sweep_policy(section)
    if family == "findp":
        return findp_policy(section, objective)
    if family == "opp":
        return paper_opp_policy(section, objective)
    if family == "optimized":
        return optimized_policy(section, objective, seed=seed, restarts=restarts,
                                iterations=iterations)
    raise ValueError(f"spec: unknown baseline family {family!r}")


def baseline_policies(section: SectionModel, seed: int = 0, restarts: int = 16,
                      iterations: int = 300) -> dict[str, TablePolicy]:
    """Every baseline of the report: sweep, FindP and optimised per objective, OpP per view.

    Returns
    -------
    dict
        Name -> policy, in report order.
    """
    policies = [make_baseline(section, spec, seed, restarts, iterations)
                for spec in baseline_specs()]
    return {pol.name: pol for pol in policies}
