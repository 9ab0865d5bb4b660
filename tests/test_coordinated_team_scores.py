"""The MARL trainer's exact scores on coordinated teams beyond the joint chain (k = 8)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.training.marl import TEAM_INTRUDERS, team_scores
from analytic import FenceModel
from analytic.coordinated import team_bounds
from analytic.errors import ParameterError
from analytic.team import team_value


def _model(coupling: str) -> FenceModel:
    return FenceModel(num_segments=40, num_robots=8, tau=1, penetration_time=10, p_detect=0.9,
                      overlap=1, coupling=coupling)


def test_one_table_for_all_is_scored_exactly_beyond_the_joint_chain() -> None:
    """team_value refuses strong_avg here; the reachable chain of one shared table is small,
    so team_scores gives the exact value team_bounds finds, and team_value's for the rest."""
    model = _model("coordinated")
    table = np.random.default_rng(3).uniform(0.1, 0.9, (max(model.territory_lengths), 2))
    tables = [table[:d] for d in model.territory_lengths]
    with pytest.raises(ParameterError, match="joint chain of 8 robots"):
        team_value(model, tables, "strong_avg")
    scores = team_scores(model, tables)
    for name, objective in TEAM_INTRUDERS.items():
        if objective in ("strong_avg", "weak"):
            bounds = team_bounds(model, tables, objective)
            assert bounds.exact
            assert scores[name] == bounds.lower
        else:
            assert scores[name] == float(team_value(model, tables, objective))


def test_only_bounds_refuse_naming_them_and_the_way_out() -> None:
    model = _model("coordinated")
    rng = np.random.default_rng(0)
    tables = [rng.uniform(0.1, 0.9, (d, 2)) for d in model.territory_lengths]
    with pytest.raises(ParameterError, match=r"exact bounds.*--coupling independent"):
        team_scores(model, tables)


def test_independent_draws_need_no_fallback() -> None:
    model = _model("independent")
    rng = np.random.default_rng(0)
    tables = [rng.uniform(0.1, 0.9, (d, 2)) for d in model.territory_lengths]
    scores = team_scores(model, tables)
    assert all(0.0 <= v <= 1.0 for v in scores.values())
