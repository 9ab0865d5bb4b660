"""The analytic report: files written atomically, PNGs valid, numbers equal to the library's."""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import quick_optimize_policy

from analytic.objectives import long_run_frequencies, policy_value, recurrent_states
from analytic.optimize import find_p
from analytic.ppd import ppd_table
from fence_patrol.reports import analytic_report as report

D, T, TAU, P_D = 5, 7, 1, 0.85
OBJECTIVES = ("strong", "strong_avg", "weak")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> report.WrittenReport:
    out_dir = tmp_path_factory.mktemp("report") / "nested" / "out"
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(report, "optimize_policy", quick_optimize_policy)
        return report.write_report(out_dir, D, T, TAU, P_D, "line", objective="strong",
                                   seed=0, progress=False)


def png_size(data: bytes) -> tuple[int, int]:
    """Width and height from the IHDR chunk that must follow the signature."""
    assert data[:8] == PNG_SIGNATURE
    length, kind = struct.unpack(">I4s", data[8:16])
    assert kind == b"IHDR" and length == 13
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def test_files_written(written: report.WrittenReport) -> None:
    names = [path.name for path in written.files]
    assert sorted(names) == sorted([*report.FIGURE_FILES.values(), "report.json", "report.md"])
    assert names[-1] == "report.md"  # written last: its presence means the rest is complete
    for name in report.FIGURE_FILES.values():
        data = (written.out_dir / name).read_bytes()
        width, height = png_size(data)
        assert width >= 400 and height >= 300
        assert len(data) > 10_000  # a plot with axes, lines and text, not an empty canvas
    assert not [p for p in written.out_dir.iterdir() if p.name.endswith(".tmp")]


def test_markdown_links_every_figure(written: report.WrittenReport) -> None:
    text = (written.out_dir / "report.md").read_text()
    linked = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert sorted(linked) == sorted(report.FIGURE_FILES.values())
    assert f"d = {D} segments" in text and f"t = {T}" in text


def markdown_values_table(text: str) -> dict[str, list[str]]:
    """Rows of the 'Exact values' table: objective -> cells after the first."""
    rows: dict[str, list[str]] = {}
    section = text.split("## Exact values", 1)[1].split("##", 1)[0]
    for line in section.splitlines():
        match = re.match(r"\| `(\w+)` \| (.*) \|$", line)
        if match:
            rows[match.group(1)] = [cell.strip() for cell in match.group(2).split("|")]
    return rows


def test_markdown_numbers_match_library(written: report.WrittenReport) -> None:
    rows = markdown_values_table((written.out_dir / "report.md").read_text())
    assert set(rows) == set(OBJECTIVES)
    for objective in OBJECTIVES:
        sweep_value = policy_value(D, T, TAU, P_D, 1.0, objective)
        p, value = find_p(D, T, TAU, P_D, objective)
        optimised = quick_optimize_policy(D, T, TAU, P_D, objective, seed=0)
        assert rows[objective] == [f"{sweep_value:.6f}", f"{p:.6f}", f"{value:.6f}",
                                   f"{float(optimised.value):.6f}",
                                   f"{float(optimised.value) - value:+.6f}"]


def test_json_numbers_match_library(written: report.WrittenReport) -> None:
    document = json.loads((written.out_dir / "report.json").read_text())
    assert document["schema_version"] == report.REPORT_SCHEMA_VERSION
    assert document["model"] == {"d": D, "t": T, "tau": TAU, "p_d": P_D, "topology": "line"}
    values = document["values"]
    assert values == written.values
    for objective in OBJECTIVES:
        assert values["sweep"][objective] == policy_value(D, T, TAU, P_D, 1.0, objective)
        p, value = find_p(D, T, TAU, P_D, objective)
        assert values["findp"][objective] == {"p": p, "value": value}
        straight = np.array(values["optimized"][objective]["straight"])
        assert values["optimized"][objective]["value"] == pytest.approx(
            policy_value(D, T, TAU, P_D, straight, objective), abs=1e-9)
        assert values["optimized"][objective]["value"] >= value - 1e-12
    contrast = values["line_vs_ring"]
    assert contrast["p"] == values["findp"]["strong"]["p"]
    for topology in ("line", "ring"):
        for objective in OBJECTIVES:
            assert contrast["values"][topology][objective] == policy_value(
                D, T, TAU, P_D, contrast["p"], objective, topology)
    assert contrast["findp"]["ring"] == dict(zip(("p", "value"),
                                                 find_p(D, T, TAU, P_D, "strong", "ring"),
                                                 strict=True))


@pytest.mark.parametrize("topology", ["line", "ring"])
@pytest.mark.parametrize("tau", [1, 2])
def test_segment_curves_agree_with_objectives(topology: str, tau: int) -> None:
    rng = np.random.default_rng(11 + tau)
    d, t, p_d = 5, 8, 0.7
    for straight in (rng.uniform(0.05, 0.95, (d, 2)), np.ones((d, 2)), np.full((d, 2), 0.4)):
        table = ppd_table(d, t, tau, p_d, straight, topology)
        worst = report.segment_worst_case(table,
                                          recurrent_states(d, tau, straight, topology))
        # The strong objective is the min over recurrent states and unoccupied segments.
        assert np.nanmin(worst) == pytest.approx(
            policy_value(d, t, tau, p_d, straight, "strong", topology), abs=1e-12)
        frequencies = long_run_frequencies(d, tau, straight, topology)
        average = report.segment_long_run_average(table, frequencies)
        # weak = sum_s pi(s) mean_{j != pos} ppd_j(s)
        #      = sum_j P(j free) * average_j / (d - 1)
        free_share = np.array([1.0 - frequencies[j].sum() for j in range(d)])
        assert float(np.sum(free_share * average) / (d - 1)) == pytest.approx(
            policy_value(d, t, tau, p_d, straight, "weak", topology), abs=1e-12)


def test_ring_worst_case_is_flat_for_constant_p() -> None:
    d, t = 6, 9
    table = ppd_table(d, t, 1, 0.9, 0.7, "ring")
    worst = report.segment_worst_case(table, recurrent_states(d, 1, 0.7, "ring"))
    np.testing.assert_allclose(worst, worst[0], atol=1e-12)


def test_interrupted_write_leaves_old_files_and_no_temporaries(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, written: report.WrittenReport) -> None:
    # Reuse the computed analysis: only the writing is under test here.
    monkeypatch.setattr(report, "compute_report", lambda *args, **kwargs: written.data)
    out_dir = tmp_path / "rep"
    out_dir.mkdir()
    (out_dir / "report.md").write_text("previous report\n")

    def broken_atomic_write(path: Path, data: bytes) -> None:
        if path.name == "report.json":
            raise KeyboardInterrupt  # stands for Ctrl-C in the middle of writing
        original(path, data)

    original = report._atomic_write
    monkeypatch.setattr(report, "_atomic_write", broken_atomic_write)
    with pytest.raises(KeyboardInterrupt):
        report.write_report(out_dir, D, T, TAU, P_D, progress=False)
    assert (out_dir / "report.md").read_text() == "previous report\n"
    assert not [p for p in out_dir.iterdir() if p.name.endswith(".tmp")]


def test_atomic_write_cleans_up_on_failure(tmp_path: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "x.png"
    target.write_bytes(b"old")

    def failing_replace(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(report.os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        report._atomic_write(target, b"new")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["x.png"]


def test_bad_arguments_raise() -> None:
    with pytest.raises(ValueError, match="objective"):
        report.compute_report(3, 4, objective="median")
    with pytest.raises(ValueError, match="p_d"):
        report.compute_report(3, 4, p_d=0.0)


def test_report_shows_the_whole_fence_with_territories_and_sensing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, written: report.WrittenReport) -> None:
    from analytic.model import FenceModel
    from analytic.team import team_value

    monkeypatch.setattr(report, "compute_report", lambda *args, **kwargs: written.data)
    fence = FenceModel(2 * D, 2, TAU, T, sensing={0: P_D, 1: 0.5}, overlap=1)
    out = report.write_report(tmp_path / "fence", D, T, TAU, P_D, progress=False, fence=fence)
    names = {p.name for p in out.files}
    assert report.FENCE_FIGURE in names
    png_size((tmp_path / "fence" / report.FENCE_FIGURE).read_bytes())
    document = json.loads((tmp_path / "fence" / "report.json").read_text())
    entry = document["fence"]
    assert entry["territories"] == [[0, 5], [4, 9]] and entry["sensing"] == {"0": P_D, "1": 0.5}
    assert entry["team_values"]["sweep"]["strong"] == pytest.approx(
        team_value(fence, 1.0, "strong"), abs=1e-12)
    markdown = (tmp_path / "fence" / "report.md").read_text()
    assert "## The whole fence: territories and sensing" in markdown
    assert "r0: 0-5, r1: 4-9" in markdown and f"]({report.FENCE_FIGURE})" in markdown
    # the paper's layout adds nothing
    plain = report.write_report(tmp_path / "plain", D, T, TAU, P_D, progress=False,
                                fence=FenceModel(2 * D, 2, TAU, T, P_D))
    assert report.FENCE_FIGURE not in {p.name for p in plain.files}
