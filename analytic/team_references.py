"""The exact references of a team: the one source of the numbers every team report prints.

For a fence and one objective, the best team policies the optimisers of
:mod:`analytic.team_optimize` find (heuristics, seeded; each reference is the exact value of a
policy found):

``sections``
    the best per-robot policies on the paper's equal disjoint sections, with the fence's
    sensing and coupling (None where N is not divisible by k);
``independent``
    the best per-robot policies under independent draws (each robot on its own);
``coordinated``
    the same under the shared draw (one uniform per step, the ``coordinated`` coupling);
``joint``
    the best joint policy (robots that see each other; teams of two, else None).

The team report of ``train.py`` (:func:`agents.evaluation.team_references`, which calls
:func:`team_references`), :func:`fence_env.score_policy` and the coupled suite's stored
references (the same calls with :data:`TEAM_OPTIMIZE`) print these numbers. The ``sections``
row of ``fence-patrol partition`` (its default settings are these) is the same call too.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from analytic.errors import ParameterError
from analytic.model import FenceModel
from analytic.objective_registry import objective_spec
from analytic.objectives import check_objective

__all__ = ["TEAM_OPTIMIZE", "TeamReferences", "team_references"]

#: the team optimisers' settings of the references (those of the coupled scenarios' too)
TEAM_OPTIMIZE: dict[str, int] = {"seed": 0, "restarts": 2, "iterations": 60}


@dataclass(frozen=True)
class TeamReferences:
    """The references of one fence and objective (module doc); None where not defined."""

    objective: str
    independent: float
    coordinated: float
    joint: float | None
    sections: float | None
    settings: dict[str, int] = field(default_factory=lambda: dict(TEAM_OPTIMIZE))

    @property
    def best(self) -> float:
        """The largest reference: the best team found under any of the four."""
        return max(v for v in (self.independent, self.coordinated, self.joint, self.sections)
                   if v is not None)

    def as_dict(self) -> dict[str, float | None]:
        """``{"independent", "coordinated", "joint", "sections"}`` -> value (or None)."""
        return {"independent": self.independent, "coordinated": self.coordinated,
                "joint": self.joint, "sections": self.sections}


def team_references(model: FenceModel, objective: str,
                    settings: dict[str, int] | None = None) -> TeamReferences:
    """The exact references of a fence for one objective (module doc).

    Parameters
    ----------
    model : FenceModel
        The line (the optimisers' territories belong to it).
    objective : {"strong", "strong_avg", "weak", "blind"}
    settings : dict, optional
        ``seed``, ``restarts``, ``iterations`` of the optimisers (default :data:`TEAM_OPTIMIZE`).

    Returns
    -------
    TeamReferences
    """
    from analytic.team_optimize import (
        embed_policies,
        optimize_joint_policy,
        optimize_team_policy,
    )

    objective = str(check_objective(objective))
    if not objective_spec(objective).for_teams:
        raise ParameterError("objective", f"objective: the team optimisers have no {objective!r} "
                                          f"objective; choose strong, strong_avg, weak or blind")

    def coupled(coupling: str) -> FenceModel:
        return dataclasses.replace(model, coupling=coupling)  # type: ignore[arg-type]

    opts: dict[str, Any] = dict(settings or TEAM_OPTIMIZE)
    seeds: list[Any] = []
    sections_value: float | None = None
    if model.num_segments % model.num_robots == 0:
        # the equal sections' optimum carried into the territories is a candidate (each robot
        # can keep to its section), as fence-patrol partition does
        sections = dataclasses.replace(model, territories=None,  # type: ignore[arg-type]
                                       overlap=0)
        best = optimize_team_policy(sections, objective, **opts)
        sections_value = float(best.value)
        try:
            seeds = [embed_policies(sections, best.policies, model)]
        except ParameterError:  # a section does not fit inside its robot's territory
            seeds = []
    independent = optimize_team_policy(coupled("independent"), objective, seeds=seeds, **opts)
    coordinated = optimize_team_policy(coupled("coordinated"), objective, seeds=seeds, **opts)
    joint = optimize_joint_policy(model, objective, per_robot=independent, seeds=seeds,
                                  **opts).value if model.num_robots == 2 else None
    return TeamReferences(objective, float(independent.value), float(coordinated.value),
                          None if joint is None else float(joint), sections_value,
                          dict(opts))
