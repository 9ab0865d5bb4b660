"""train.py --seeds: one run folder per seed, then one summary of their exact values and shares
(fence_patrol.experiments.seeds)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import train
from agents.training.patrol import MAX_SEEDS, SeedRun, parse_seeds
from analytic.errors import ParameterError
from fence_patrol.experiments.seeds import (
    SUMMARY_JSON,
    SUMMARY_MD,
    build_seeds_summary,
    render_markdown,
)

# tests/test_run_folders.py's TINY, without its --seed (128 robot-steps per run)
TINY = ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "5",
        "--p-detect", "0.8", "--num-fences", "2", "--n-steps", "16", "--batch-size", "32",
        "--n-epochs", "1", "--max-cycles", "40", "--checkpoint-every", "64",
        "--no-progress-bar", "--no-evaluate", "--algorithm", "sb3-ppo",
        "--total-timesteps", "128"]


def _json(path: Path) -> Any:
    return json.loads(path.read_text())


def _iqm(values: list[float]) -> float:
    """The IQM by hand: floor(n / 4) values dropped at each end (as rliable)."""
    ordered = sorted(values)
    cut = len(ordered) // 4
    return float(np.mean(ordered[cut:len(ordered) - cut]))


def test_two_seeds_write_two_runs_and_their_summary(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    runs = tmp_path / "runs"
    assert train.main([*TINY, "--runs-dir", str(runs), "--run-name", "r",
                       "--seeds", "0,1"]) == 0
    assert sorted(p.name for p in runs.iterdir()) == ["r__seed0", "r__seed1", "r__seeds"]
    metrics = {seed: _json(runs / f"r__seed{seed}" / "metrics.json") for seed in (0, 1)}
    assert [metrics[s]["config"]["seed"] for s in (0, 1)] == [0, 1]
    expected = [metrics[s]["training"]["exact"]["full_knowledge"] for s in (0, 1)]
    # the final policy's values are the training curve's last point (SB3, refresh every update)
    assert expected == [metrics[s]["training"]["history"][-1]["exact_full_knowledge"]
                        for s in (0, 1)]
    assert expected[0] != expected[1]  # two seeds, two policies
    summary = _json(runs / "r__seeds" / SUMMARY_JSON)
    (entry,) = summary["intruders"]
    assert entry["intruder"] == "full_knowledge" and entry["seeds"] == [0, 1]
    assert [r["value"] for r in entry["runs"]] == expected  # exactly, read not recomputed
    assert [r["share"] for r in entry["runs"]] == [None, None]  # --no-evaluate: no optimum
    assert entry["share"] is None
    value = entry["value"]
    assert value["n"] == 2
    assert value["median"] == pytest.approx(np.median(expected), abs=1e-15)
    assert value["iqm"] == pytest.approx(_iqm(expected), abs=1e-15)
    assert min(expected) - 1e-15 <= value["ci_low"] <= value["ci_high"] <= max(expected) + 1e-15
    text = (runs / "r__seeds" / SUMMARY_MD).read_text()
    assert f"{expected[0]:.6f}" in text and f"{expected[1]:.6f}" in text
    out = capsys.readouterr().out
    assert f"seeds summary: {runs / 'r__seeds' / SUMMARY_MD}" in out


def test_a_dry_run_lists_every_seed_and_writes_nothing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    runs = tmp_path / "runs"
    assert train.main([*TINY, "--runs-dir", str(runs), "--run-name", "r", "--seeds", "4,2,7",
                       "--intruder", "all", "--dry-run"]) == 0
    planned = json.loads(capsys.readouterr().out)
    assert len(planned) == 5 * 3  # every intruder x seed
    assert [p["seed"] for p in planned[:3]] == [4, 2, 7]
    assert planned[0]["run_name"] == "r__random__seed4"
    assert not runs.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("flags", "message"), [
    (["--seeds", ""], "comma-separated integers"),
    (["--seeds", "0,,1"], "comma-separated integers"),
    (["--seeds", "0,x"], "'x'"),
    (["--seeds", "1,2,1"], "distinct, got 1 twice"),
    (["--seeds=-1"], "got -1"),
    (["--seeds", ",".join(map(str, range(MAX_SEEDS + 1)))], f"at most {MAX_SEEDS} seeds"),
    (["--seeds", "0,1", "--seed", "3"], "--seed"),
    (["--seeds", "0,1", "--resume", "somewhere"], "--resume"),
])
def test_bad_seeds_are_one_line_naming_the_flag(
        flags: list[str], message: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        train.main([*TINY, "--runs-dir", str(tmp_path / "runs"), *flags])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "argument --seeds:" in err and message in err
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("flags", [["--workers", "2"], ["--seeds", "0", "--workers", "0"]])
def test_workers_needs_seeds_and_a_count(flags: list[str], tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        train.main([*TINY, "--runs-dir", str(tmp_path), *flags])
    assert stop.value.code == 2 and "argument --workers:" in capsys.readouterr().err


def test_an_existing_summary_folder_is_refused_before_training(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "r__seeds").mkdir()
    with pytest.raises(SystemExit):
        train.main([*TINY, "--runs-dir", str(tmp_path), "--run-name", "r", "--seeds", "0"])
    assert "argument --run-name:" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r__seeds"]  # nothing trained


def test_parse_seeds_keeps_the_order() -> None:
    assert parse_seeds(" 3, 0,10 ") == (3, 0, 10)
    with pytest.raises(ParameterError) as err:
        parse_seeds("0,2,0")
    assert err.value.parameter == "seeds"


def _run_folder(root: Path, name: str, metrics: dict[str, Any]) -> Path:
    folder = root / name
    folder.mkdir()
    (folder / "metrics.json").write_text(json.dumps(metrics))
    return folder


def test_summary_reads_the_report_s_share_and_a_team_s(tmp_path: Path) -> None:
    # evaluated one-section runs: the value and share their metrics.json hold
    values = [0.30, 0.41, 0.38, 0.40, 0.25]
    optimum = 0.42
    section = [SeedRun("full_knowledge", seed, _run_folder(tmp_path, f"s{seed}", {
        "config": {"seed": seed, "patience": -1},
        "evaluation": {"policies": {"learned": {"exact": {"full_knowledge": v}}},
                       "optimum": {"full_knowledge": {"policy": "optimized_strong_avg",
                                                      "value": optimum}},
                       # a share that is not value / optimum: the summary must copy, not divide
                       "learned_share_of_optimum": {"full_knowledge": v / optimum + 1e-3}}}))
        for seed, v in enumerate(values)]
    # a MAPPO team: its team_scores and the share of the best independent optimum
    team = [SeedRun("random", seed, _run_folder(tmp_path, f"t{seed}", {
        "config": {"seed": seed},
        "team_scores": {"exact": {"random": 0.5 + seed / 100}},
        "team_evaluation": {"coordination": {"share_of_independent": 1.0 + seed / 50}}}))
        for seed in range(2)]
    summary = build_seeds_summary([*section, *team])
    first, second = summary["intruders"]
    assert [r["value"] for r in first["runs"]] == values
    shares = [v / optimum + 1e-3 for v in values]
    assert [r["share"] for r in first["runs"]] == shares
    assert first["share_of"] == ["optimized_strong_avg"]
    # n = 5: IQM drops one value at each end, the mean of 0.30, 0.38, 0.40
    assert first["value"]["iqm"] == pytest.approx((0.30 + 0.38 + 0.40) / 3, abs=1e-12)
    assert first["value"]["median"] == pytest.approx(0.38, abs=1e-12)
    assert first["share"]["iqm"] == pytest.approx(_iqm(shares), abs=1e-12)
    assert first["share"]["ci_low"] <= first["share"]["iqm"] <= first["share"]["ci_high"]
    assert [r["value"] for r in second["runs"]] == [0.5, 0.51]
    assert [r["share"] for r in second["runs"]] == [1.0, 1.02]
    assert second["share_of"] == ["the best independent optimum"]
    text = render_markdown(summary)
    assert "## Trained against `full_knowledge`" in text and "## Trained against `random`" in text
    assert "| exact value | 0.380000 | 0.360000 |" in text  # median, IQM of the five
    assert f"{shares[0]:.2%}" in text


def test_a_run_without_its_value_is_named(tmp_path: Path) -> None:
    folder = _run_folder(tmp_path, "bare", {"config": {}, "training": {}})
    with pytest.raises(ParameterError, match="no exact value against blind") as err:
        build_seeds_summary([SeedRun("blind", 0, folder)])
    assert err.value.parameter == "run_dir"


def test_fence_patrol_train_takes_seeds_too(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    from fence_patrol import cli

    assert cli.main(["train", *TINY, "--runs-dir", str(tmp_path / "runs"), "--seeds", "5,6",
                     "--dry-run"]) == 0
    assert [p["seed"] for p in json.loads(capsys.readouterr().out)] == [5, 6]
    assert not (tmp_path / "runs").exists()
    assert cli.main(["train", *TINY, "--runs-dir", str(tmp_path / "runs"),
                     "--seeds", "5,5"]) == 2
    assert "--seeds" in capsys.readouterr().err


@pytest.mark.slow
def test_a_pool_of_workers_gives_the_numbers_of_the_sequence(tmp_path: Path) -> None:
    # the runs are seeded; spawned processes must train exactly what the sequence trains
    for workers in ("1", "2"):
        assert train.main([*TINY, "--runs-dir", str(tmp_path / workers), "--run-name", "w",
                           "--seeds", "0,1,2", "--workers", workers]) == 0
    one, two = (_json(tmp_path / w / "w__seeds" / SUMMARY_JSON)["intruders"][0]
                for w in ("1", "2"))
    assert [r["value"] for r in one["runs"]] == [r["value"] for r in two["runs"]]
    assert one["value"] == two["value"]
    assert sorted(p.name for p in (tmp_path / "2").iterdir()) == [
        "w__seed0", "w__seed1", "w__seed2", "w__seeds"]
