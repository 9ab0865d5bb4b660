"""Monte Carlo validation of the team's exact values (``fence-patrol validate --num-robots``).

Fixed seeds; the tolerance is 5.5 standard errors per check: the binomial SE of each ppd
cell, sqrt(p (1 - p) / n) (a correct implementation fails a cell with probability about 4e-8),
and for a long-run objective the SE of the mean of 20 independent patrols' shares (estimated
from their spread, so the score is a t statistic with 19 degrees of freedom: about 3e-5 per
check). The exact joint chain built inside the validation must also agree with
``team_value`` to 1e-9.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from analytic.model import FenceModel
from fence_patrol.reports.team_validation import (
    OBJECTIVES,
    TeamValidation,
    format_team_report,
    validate_team,
)

SIZES = dict(samples=3, n=6_000, engine_n=400, chains=20, arrivals=1_000)

MODELS = [
    # overlap, sensing ahead and behind, one shared draw
    pytest.param((FenceModel(8, 2, 1, 5, overlap=1, sensing={-1: 0.3, 0: 0.8, 1: 0.5}), 0.6),
                 id="overlap-sensing-coordinated"),
    # unequal territories, sensing two ahead, independent draws, tau = 2, one policy per robot
    pytest.param((FenceModel(7, 2, 2, 4, territories=[(0, 2), (2, 6)],
                             sensing={0: 0.9, 2: 0.4}, coupling="independent"), [0.5, 0.7]),
                 id="unequal-independent"),
    # the ring with free turns (tau = 0) and sensing behind and two ahead
    pytest.param((FenceModel(8, 2, 0, 4, topology="ring", sensing={-1: 0.4, 0: 0.9, 2: 0.3}),
                  0.6), id="ring-free-turns"),
]


@pytest.fixture(scope="module", params=MODELS)
def result(request: pytest.FixtureRequest) -> TeamValidation:
    model, policies = request.param
    return validate_team(model, policies, seed=3, **SIZES)  # type: ignore[arg-type]


def test_cells_and_objectives_within_5_5_standard_errors(result: TeamValidation) -> None:
    for which in ("batch", "engine"):
        assert np.abs(result.cell_z(which)).max() <= 5.5, which
    for name in OBJECTIVES:
        row = result.objectives[name]
        assert abs(row["batch_z"]) <= 5.5 and abs(row["engine_z"]) <= 5.5, (name, row)
        if 0.0 < row["exact"] < 1.0:
            assert 0.0 < row["batch_se"] < 0.05 and 0.0 < row["engine_se"] < 0.05
        else:  # a degenerate value (no intruder is ever or always caught) is met exactly
            assert row["batch"] == row["engine"] == row["exact"]
    assert result.passed
    assert "PASSED" in format_team_report(result)


def test_joint_chain_agrees_with_team_value(result: TeamValidation) -> None:
    for name in OBJECTIVES:
        row = result.objectives[name]
        assert abs(row["joint_chain"] - row["exact"]) < 1e-9, name


def test_a_wrong_exact_value_is_caught(result: TeamValidation) -> None:
    """The checks have power: exact values off by 0.05 fail (|z| far above 5.5)."""
    result.exact_cells = np.clip(result.exact_cells + 0.05, 0.0, 1.0)
    try:
        assert not result.passed
        assert np.abs(result.cell_z("batch")).max() > 10
    finally:
        result.exact_cells = np.clip(result.exact_cells - 0.05, 0.0, 1.0)


def test_cli_team_validation(capsys: pytest.CaptureFixture[str]) -> None:
    from fence_patrol import cli

    status = cli.main(["validate", "--num-robots", "2", "--num-segments", "6",
                       "--penetration-time", "3", "--overlap",
                       "1", "--sensing=-1:0.4,0:0.9", "--coupling", "independent",
                       "--samples", "2", "--n", "3000", "--engine-n", "300", "--chains", "12",
                       "--chain-steps", "400", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert status == 0 and out["passed"]
    assert out["model"]["territories"] == [[0, 3], [2, 5]]
    assert set(out["objectives"]) == set(OBJECTIVES)


def test_cli_team_bad_input_is_one_line_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    from fence_patrol import cli

    status = cli.main(["validate", "--num-robots", "2", "--num-segments", "6", "--territories",
                       "0-2,3-9"])
    err = capsys.readouterr().err.strip()
    assert status == 2 and "territories" in err and len(err.splitlines()) == 1
