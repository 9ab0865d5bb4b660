"""Tests of the Monte Carlo validation report ``fence_patrol.reports.validation``.

Statistical checks use fixed seeds; their bounds derive from standard errors (score statistic
|z| < 4.5 per cell, a chi-square p-value above 1e-3), as stated where they are used.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from analytic.objectives import policy_value
from fence_env.batch import detection_counts
from fence_patrol.commands.validate import add_arguments, run
from fence_patrol.reports.validation import (
    ValidationResult,
    chi_square_sf,
    score_z,
    validate,
    wilson_interval,
)

SMALL = dict(d=5, t=7, tau=2, p_d=0.8, straight=0.45, n=4_000, chains=8, chain_steps=4_000)


@pytest.fixture(scope="module")
def small_result() -> ValidationResult:
    return validate(**SMALL, seed=2)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- statistics
def test_wilson_interval_known_value() -> None:
    # 5 of 10 at 95%: the textbook Wilson interval [0.2366, 0.7634].
    low, high = wilson_interval(5, 10, 0.95)
    assert math.isclose(float(low), 0.23659, abs_tol=1e-5)
    assert math.isclose(float(high), 0.76341, abs_tol=1e-5)


def test_wilson_interval_edges_and_symmetry() -> None:
    low, high = wilson_interval(np.array([0, 3, 10]), 10, 0.9)
    assert low[0] == 0.0 and high[2] == 1.0
    mirror_low, mirror_high = wilson_interval(np.array([10, 7, 0]), 10, 0.9)
    assert np.allclose(low, 1 - mirror_high) and np.allclose(high, 1 - mirror_low)
    with pytest.raises(ValueError, match="confidence"):
        wilson_interval(1, 2, 1.0)


@pytest.mark.parametrize("x", [0.01, 0.5, 1.0, 2.0, 5.0, 12.0, 40.0, 150.0])
def test_chi_square_sf_closed_forms(x: float) -> None:
    assert math.isclose(chi_square_sf(x, 1), math.erfc(math.sqrt(x / 2)), rel_tol=1e-9,
                        abs_tol=1e-300)
    assert math.isclose(chi_square_sf(x, 2), math.exp(-x / 2), rel_tol=1e-9, abs_tol=1e-300)
    assert math.isclose(chi_square_sf(x, 4), math.exp(-x / 2) * (1 + x / 2), rel_tol=1e-9,
                        abs_tol=1e-300)


def test_chi_square_sf_large_df_median() -> None:
    # the chi-square median is close to df (1 - 2 / (9 df))^3
    df = 300
    assert abs(chi_square_sf(df * (1 - 2 / (9 * df)) ** 3, df) - 0.5) < 2e-3
    assert chi_square_sf(0.0, 3) == 1.0 and chi_square_sf(math.inf, 3) == 0.0


def test_score_z_degenerate_cells() -> None:
    z = score_z([1.0, 0.99, 0.0, 0.5], [1.0, 1.0, 0.0, 0.4], 100)
    assert z[0] == 0.0 and z[1] == -math.inf and z[2] == 0.0
    assert math.isclose(z[3], 0.1 / math.sqrt(0.24 / 100))


# ----------------------------------------------------------------------------- validate()
def test_validate_summary_is_consistent(small_result: ValidationResult) -> None:
    r = small_result
    shape = (5, 2, 2, 5)
    assert r.exact.shape == r.estimate.shape == r.low.shape == r.z.shape == shape
    # the estimates are the batch simulator's counts for the same seed
    counts, weak = detection_counts(5, 7, 2, 0.8, 0.45, n=4_000, seed=2)
    assert np.array_equal(r.estimate, counts / 4_000)
    assert np.array_equal(r.weak_estimate, weak / 4_000)
    # z recomputed by hand; the largest |z| and its cell
    informative = (r.exact > 0) & (r.exact < 1)
    z = (r.estimate - r.exact) / np.sqrt(np.where(informative, r.exact * (1 - r.exact), 1)
                                         / 4_000)
    assert np.allclose(r.z[informative], z[informative])
    assert r.max_abs_z == pytest.approx(np.max(np.abs(r.z)))
    assert abs(r.z[r.max_abs_z_cell]) == pytest.approx(r.max_abs_z)
    # a Wilson interval covers the exact value exactly when |score z| <= z_critical
    inside = (r.low - 1e-12 <= r.exact) & (r.exact <= r.high + 1e-12)
    assert r.covered_share == pytest.approx(inside.mean())
    assert np.array_equal(inside[informative], np.abs(r.z[informative]) <= r.z_critical + 1e-9)
    # statistical sanity (|z| < 4.5 per cell: false alarm ~7e-6 per cell)
    assert r.max_abs_z < 4.5
    assert r.covered_share > 0.8


def test_validate_exact_values_come_from_analytic(small_result: ValidationResult) -> None:
    r = small_result
    for state in [(0, 0, 0), (3, 1, 1), (4, 1, 0)]:
        assert r.strong_exact[state] == pytest.approx(
            policy_value(5, 7, 2, 0.8, 0.45, "strong", start=state))
        assert r.weak_exact[state] == pytest.approx(
            policy_value(5, 7, 2, 0.8, 0.45, "weak", start=state))
    for objective, est in r.long_run.items():
        assert est.exact == pytest.approx(policy_value(5, 7, 2, 0.8, 0.45, objective))
        # long-run standard error from the spread between chains; bound 4.5 of them
        assert abs(est.z) < 4.5
        assert est.low <= est.estimate <= est.high


def test_validate_strong_value_is_the_argmin_cell(small_result: ValidationResult) -> None:
    r = small_result
    for pos, h, c in np.ndindex(r.strong_exact.shape):
        row = r.exact[pos, h, c].copy()
        row[pos] = np.inf
        j = int(np.argmin(row))
        assert r.strong_estimate[pos, h, c] == r.estimate[pos, h, c, j]


def test_validate_independent_cells_chi_square() -> None:
    # Independent cells: sum of z^2 over informative cells ~ chi-square; p-value > 1e-3.
    r = validate(d=4, t=6, tau=1, p_d=0.9, straight=np.linspace(0.2, 0.8, 8).reshape(4, 2),
                 topology="ring", n=5_000, chains=4, chain_steps=2_000, seed=8,
                 independent_cells=True)
    assert r.chi_square is not None and r.chi_square_df is not None
    assert r.chi_square == pytest.approx(float(np.sum(r.z[np.isfinite(r.z)] ** 2)))
    assert r.chi_square_p is not None and r.chi_square_p > 1e-3
    assert r.max_abs_z < 4.5


def test_validate_to_json_round_trip(small_result: ValidationResult) -> None:
    data = json.loads(small_result.to_json())
    assert data["command"] == "validate"
    assert data["summary"]["covered_share"] == pytest.approx(small_result.covered_share)
    assert np.allclose(np.array(data["cells"]["exact"]), small_result.exact)
    assert set(data["long_run"]) >= {"weak", "strong_avg", "strong"}
    back = ValidationResult.from_json(small_result.to_json())
    assert back.to_json() == small_result.to_json()  # every field
    np.testing.assert_array_equal(back.z, small_result.z)
    assert back.long_run == small_result.long_run
    with pytest.raises(ValueError, match="schema_version"):
        ValidationResult.from_dict({**data, "schema_version": 99})
    with pytest.raises(ValueError, match="not a validation document"):
        ValidationResult.from_dict({"schema_version": 1})


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [({"d": 1}, "d"), ({"t": 0}, "t"), ({"p_d": 0}, "p_d"), ({"confidence": 1.0}, "confidence"),
     ({"n": 0}, "n"), ({"chains": 1}, "chains"), ({"straight": [0.5, 0.5]}, "straight"),
     ({"seed": -2}, "seed"), ({"topology": "loop"}, "topology"),
     ({"independent_cells": 1}, "independent_cells")],
)
def test_validate_rejects_bad_input(kwargs: dict[str, object], name: str) -> None:
    args: dict[str, object] = {"d": 4, "t": 5, "n": 10, "chains": 2, "chain_steps": 10}
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        validate(**args)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- command line
def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(argv)


def test_run_prints_table_and_saves_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    plot = tmp_path / "sub" / "v.png"
    args = _parse(["--num-segments", "4", "--penetration-time", "5", "--n", "2000", "--chains",
                   "4", "--chain-steps", "2000", "--plot", str(plot), "--no-progress"])
    assert run(args) == 0
    out = capsys.readouterr().out
    assert "covered by their 95% interval" in out and "largest |z|" in out
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in plot.parent.iterdir()] == ["v.png"]  # no temp file left behind


def test_run_json_per_state_policy(capsys: pytest.CaptureFixture[str]) -> None:
    values = ",".join(["0.3", "0.7"] * 4)
    args = _parse(["--num-segments", "4", "--penetration-time", "5", "--p", values, "--n",
                   "1000", "--chains", "3", "--chain-steps", "500", "--json", "--seed", "3"])
    assert run(args) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["policy"] == [[0.3, 0.7]] * 4
    assert data["seed"] == 3 and data["n"] == 1000


def test_run_rejects_wrong_policy_length() -> None:
    args = _parse(["--num-segments", "4", "--p", "0.2,0.3,0.4"])
    with pytest.raises(ValueError, match="straight"):
        run(args)


def test_fence_patrol_cli_validate(capsys: pytest.CaptureFixture[str]) -> None:
    cli = pytest.importorskip("fence_patrol.cli")
    status = cli.main(["validate", "--num-segments", "4", "--penetration-time", "5", "--n", "500",
                       "--chains", "2", "--chain-steps", "200", "--json"])
    assert status == 0
    assert json.loads(capsys.readouterr().out)["model"]["d"] == 4
