"""`fence-patrol partition` under the shared draw at scale: the rows the optimisers cannot take
show their FindP-per-robot reference's exact bounds and Monte Carlo estimate, labelled."""

from __future__ import annotations

import dataclasses

import pytest

import analytic.coordinated
from analytic import FenceModel
from fence_patrol.reports.partition import (
    LayoutResult,
    PartitionResult,
    _reference_bounds,
    partition_notes,
    partition_rows,
)

Z = 5.5  # standard errors: the estimate against the exact bounds (fixed seed)


def _fence(coupling: str = "coordinated") -> FenceModel:
    return FenceModel(num_segments=40, num_robots=8, tau=1, penetration_time=5, p_detect=0.9,
                      coupling=coupling)  # type: ignore[arg-type]


def test_reference_bounds_of_a_row_out_of_reach(monkeypatch: pytest.MonkeyPatch) -> None:
    # these FindP constants keep the reachable joint chain small (the value is then exact);
    # without that search the row gets the block bounds and the estimate
    monkeypatch.setattr(analytic.coordinated, "REACHABLE_STATES", 1)
    found = _reference_bounds(_fence(), "overlap 1", "strong_avg", (1,), None)
    assert found is not None
    assert found["kind"] == "exact bounds" and not found["exact"]
    assert found["text"].startswith("between ") and found["text"].endswith("(exact bounds)")
    assert "(Monte Carlo estimate" in found["estimate_text"]
    assert found["estimate_text"].startswith("≈ ")
    estimate = found["estimate"]
    tol = Z * estimate["standard_error"]
    assert found["lower"] - tol <= estimate["value"] <= found["upper"] + tol
    assert len(found["straight"]) == 8


def test_reference_is_exact_where_its_chain_is_small() -> None:
    found = _reference_bounds(_fence(), "overlap 1", "strong_avg", (1,), None)
    assert found is not None and found["exact"] and "estimate" not in found
    assert found["text"].endswith("(exact)")


def test_deterministic_reference_is_exact() -> None:
    """The weak FindP of these territories is p = 1 (a deterministic sweep): one orbit, so
    its value is exact (and no estimate is made of it)."""
    found = _reference_bounds(_fence(), "overlap 1", "weak", (1,), None)
    assert found is not None and found["straight"] == [1.0] * 8
    assert found["exact"] and found["text"].endswith("(exact)") and "estimate" not in found


def test_no_reference_bounds_where_values_are_exact() -> None:
    assert _reference_bounds(_fence("independent"), "overlap 1", "weak", (1,), None) is None
    assert _reference_bounds(_fence(), "overlap 1", "strong", (1,), None) is None


def test_rows_and_notes_print_the_labels() -> None:
    bounds = {"reference": "FindP per robot (one-robot FindP on each territory)",
              "text": "between 0.0100 and 0.0700 (exact bounds)",
              "estimate_text": "≈ 0.0400 ± 0.0020 (Monte Carlo estimate, 95% CI, 32 patrols)"}
    row = LayoutResult("overlap 1", (), "not computed: too large", bounds=bounds)
    result = PartitionResult(_fence(), "strong_avg", [row])
    _, rows = partition_rows(result)
    assert rows[0][2] == "between 0.0100 and 0.0700 (exact bounds)"
    notes = partition_notes(result)
    assert notes[0] == "- overlap 1: not computed: too large"
    assert "between 0.0100 and 0.0700 (exact bounds), ≈ 0.0400 ± 0.0020 (Monte Carlo " \
           "estimate" in notes[1]
    plain = dataclasses.replace(row, bounds=None)
    assert partition_rows(PartitionResult(_fence(), "weak", [plain]))[1][0][2] == "-"
