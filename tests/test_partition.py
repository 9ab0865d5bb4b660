"""``fence-patrol partition`` and the fence-wide ppd figure (fence_patrol.reports.fence_plot).

Numbers are checked against analytic.team.team_value (an implementation independent of the
optimisers' evaluator) and today's one-robot optimiser on the paper's sections.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from analytic.model import FenceModel
from analytic.objectives import average_ppd, long_run_frequencies, policy_value
from analytic.optimize import optimize_policy
from analytic.ppd import ppd_table
from analytic.team import team_value
from fence_patrol.cli import main
from fence_patrol.reports.common import SCHEMA_VERSIONS
from fence_patrol.reports.fence_plot import fence_ppd_curves, fence_ppd_figure

#: a tiny fence of two robots: every layout and the joint policy run in seconds
TINY = ["partition", "--num-segments", "6", "--num-robots", "2", "--penetration-time", "4",
        "--max-overlap", "1", "--restarts", "1", "--iterations", "20", "--quiet"]


@pytest.mark.slow
def test_partition_every_layout(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = tmp_path / "price"
    assert main([*TINY, "--objective", "blind", "--json", "--out", str(out)]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["command"] == "partition"
    assert document["schema_version"] == SCHEMA_VERSIONS["cli"]
    names = [row["name"] for row in document["layouts"]]
    assert names == ["sections", "overlap 1", "whole fence", "joint"]
    rows = {row["name"]: row for row in document["layouts"]}
    # the sections are today's one-robot optimum
    one = optimize_policy(3, 4, 1, 0.9, "blind")
    assert rows["sections"]["value"] == pytest.approx(one.value, abs=1e-12)
    for name in ("sections", "overlap 1", "whole fence"):
        row = rows[name]
        model = FenceModel(6, 2, 1, 4, 0.9, territories=tuple(map(tuple, row["territories"])))
        policies = [np.asarray(p) for p in row["policies"]]
        assert row["team_value"] == pytest.approx(row["value"], abs=1e-12)
        assert team_value(model, policies, "blind") == pytest.approx(row["value"], abs=1e-12)
        assert row["value"] >= row["findp"] - 1e-12
        assert min(row["average_ppd"]) == pytest.approx(row["value"], abs=1e-12)  # blind
    # larger layouts start from the smaller optima carried over: never worse here
    assert rows["whole fence"]["value"] >= rows["sections"]["value"] - 1e-12
    assert rows["joint"]["team_value"] == pytest.approx(rows["joint"]["value"], abs=1e-12)
    assert rows["joint"]["value"] >= rows["whole fence"]["value"] - 1e-12 or \
        rows["joint"]["joint"]["start_value"] <= rows["joint"]["value"]
    written = sorted(p.name for p in out.iterdir())
    assert written == ["partition.json", "partition.md", "partition.png"]
    stored = json.loads((out / "partition.json").read_text())
    assert stored["schema_version"] == SCHEMA_VERSIONS["partition"]
    assert [r["name"] for r in stored["layouts"]] == names
    assert "| sections |" in (out / "partition.md").read_text()


def test_partition_json_schema_and_text(capsys: pytest.CaptureFixture[str],
                                        tmp_path: Path) -> None:
    out = tmp_path / "price"
    assert main([*TINY, "--no-joint", "--no-whole", "--objective", "strong", "--json", "--out",
                 str(out)]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["schema_version"] == SCHEMA_VERSIONS["cli"]
    assert document["command"] == "partition" and document["objective"] == "strong"
    assert set(document["model"]) >= {"num_segments", "num_robots", "sensing", "coupling"}
    rows = document["layouts"]
    assert [r["name"] for r in rows] == ["sections", "overlap 1"]
    for row in rows:
        assert set(row) >= {"territories", "status", "value", "findp", "findp_straight",
                            "team_value", "source", "policies", "average_ppd", "worst_ppd",
                            "joint_states", "work", "seconds"}
        model = FenceModel(6, 2, 1, 4, 0.9, territories=tuple(map(tuple, row["territories"])))
        assert team_value(model, [np.asarray(p) for p in row["policies"]], "strong") == \
            pytest.approx(row["value"], abs=1e-12)
        assert len(row["average_ppd"]) == 6
    stored = json.loads((out / "partition.json").read_text())
    assert stored["schema_version"] == SCHEMA_VERSIONS["partition"]
    assert stored["layouts"][1]["value"] == rows[1]["value"]
    assert main([*TINY, "--no-joint", "--no-whole", "--max-overlap", "0"]) == 0
    text = capsys.readouterr().out
    assert "Price of partition, objective strong_avg" in text  # the default
    assert "sections" in text and "overlap" not in text


@pytest.mark.parametrize(("argv", "flag"), [
    (["--num-segments", "7"], "--num-segments"),
    (["--sensing", "0:1.5"], "--sensing"),
    (["--sensing", "0:0.9", "--p-detect", "0.5"], "--p-detect"),
    (["--territories", "0-3,2-9"], "--territories"),
    (["--max-seconds", "1", "--iterations", "100000"], "--max-seconds"),
    (["--coupling", "both"], "--coupling"),
])
def test_partition_bad_input(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                             argv: list[str], flag: str) -> None:
    out = tmp_path / "never"
    assert main([*TINY, *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and flag in err
    assert not out.exists()


def test_fence_curves_on_the_sections_are_the_one_robot_ones() -> None:
    model = FenceModel(8, 2, 1, 5, 0.9)
    policy = np.full((4, 2), 0.6)
    curves = fence_ppd_curves(model, policy)
    one = average_ppd(long_run_frequencies(4, 1, policy), ppd_table(4, 5, 1, 0.9, policy))
    np.testing.assert_allclose(curves["average"], np.tile(one, 2), atol=1e-12)
    assert (curves["worst"] <= curves["average"] + 1e-12).all()
    assert curves["average"].min() == pytest.approx(
        policy_value(4, 5, 1, 0.9, policy, "blind"), abs=1e-12)


def test_fence_figure_marks_every_territory() -> None:
    model = FenceModel(10, 2, 1, 5, sensing={0: 0.9, 1: 0.5}, overlap=1)
    figure = fence_ppd_figure(model, {"constant": 0.7, "sweep": 1.0})
    ax = figure.axes[0]
    assert len(ax.lines) == 2 + model.num_robots + 1  # curves, territory bars, zero line
    bars = [line for line in ax.lines if line.get_linewidth() == 4]
    spans = sorted((round(line.get_xdata()[0] + 0.4), round(line.get_xdata()[1] - 0.4))
                   for line in bars)
    assert spans == [(0, 5), (4, 9)]
    with pytest.raises(ValueError, match="which"):
        fence_ppd_figure(model, {"x": 0.5}, which="median")
