"""Issue 37's defects that publish false results or crash on valid input (items 1, 2, 9, 19).

* 1: a run's cached baseline tables (``metrics.json``'s ``evaluation.baseline_cache``) never
  decide a published number: each cached table is checked before use, a cache that fails is
  made again, and a share above 100% of an optimum that the report itself beats is refused;
* 2: a sweep re-scores every trial from its stored table and checks every field it reads;
* 9: ``fence-patrol scenarios`` runs the coupled scenarios, and its help and its error agree;
* 19: Ctrl-C of ``fence-patrol sweep`` stops it within about a second, leaving no process.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import train
from agents import baselines as baseline_module
from agents import evaluation as compute
from agents.base import TablePolicy
from agents.training import patrol
from analytic.model import FenceModel, SectionModel
from fence_patrol import cli

# ----------------------------------------------------------------------------- 1: the cache
#: a tiny run: 8 segments, 2 robots (sections of 4), the optimiser and Monte Carlo kept small
TINY_RUN = ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "5",
            "--p-detect", "0.8", "--num-fences", "2", "--n-steps", "16", "--batch-size", "32",
            "--n-epochs", "1", "--max-cycles", "40", "--checkpoint-every", "64",
            "--no-progress-bar", "--no-evaluate", "--seed", "3", "--algorithm", "sb3-ppo",
            "--mc-fences", "4", "--mc-steps", "4", "--optimize-restarts", "2",
            "--optimize-iterations", "5", "--total-timesteps", "128"]
SECTION = FenceModel(8, 2, 1, 5, 0.8).section
#: the run's optimiser settings (TINY_RUN) and the report's optimiser seed
OPTIMIZE = (0, 2, 5)


@pytest.fixture(autouse=True)
def _own_baseline_memo(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every test starts with no baseline tables remembered from an earlier one."""
    monkeypatch.setattr(compute, "_BASELINE_MEMO", [])


@pytest.fixture(scope="module")
def evaluated_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny run folder, trained and evaluated once (its cache made by this code)."""
    runs = tmp_path_factory.mktemp("runs")
    assert train.main([*TINY_RUN, "--runs-dir", str(runs), "--run-name", "ok"]) == 0
    folder = runs / "ok"
    assert cli.main(["evaluate", str(folder), "--quiet", "--workers", "1"]) == 0
    return folder


def _copy(folder: Path, tmp_path: Path) -> Path:
    target = tmp_path / "copy"
    shutil.copytree(folder, target, symlinks=True)
    return target


def _metrics(folder: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((folder / "metrics.json").read_text())
    return data


def _forge(folder: Path, tables: dict[str, Any]) -> None:
    """Replace cached tables in ``folder``'s metrics.json, as a hand edit would."""
    metrics = _metrics(folder)
    metrics["evaluation"]["baseline_cache"]["tables"].update(tables)
    (folder / "metrics.json").write_text(json.dumps(metrics))


@functools.cache
def _honest_cache() -> str:
    """The cache entry this code makes for SECTION (as JSON text: a fresh copy each time)."""
    memo = list(compute._BASELINE_MEMO)
    _made, cache = compute.start_baselines(SECTION, *OPTIMIZE).result()
    compute._BASELINE_MEMO[:] = memo  # the next call reads the entry
    return json.dumps(cache)


def _cache(tables: dict[str, Any] | None = None) -> dict[str, Any]:
    """A cache entry for SECTION made by this code, with ``tables`` replaced."""
    cache: dict[str, Any] = json.loads(_honest_cache())
    cache["tables"].update(tables or {})
    return cache


def _tables(pending: compute.PendingBaselines) -> dict[str, list[list[float]]]:
    return pending.result()[1]["tables"]


def _no_optimiser(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("the optimiser ran")

    monkeypatch.setattr(baseline_module, "optimized_policy", refuse)


def test_a_genuine_cache_is_used_without_running_the_optimiser(
        monkeypatch: pytest.MonkeyPatch) -> None:
    cache = _cache()
    _no_optimiser(monkeypatch)
    pending = compute.start_baselines(SECTION, *OPTIMIZE, cached=cache)
    assert pending.cached
    assert _tables(pending) == cache["tables"]


@pytest.mark.parametrize("name,table", [
    ("optimized_weak", 0.5),             # a weak policy in the optimum's place (issue 37)
    ("optimized_strong_avg", 1.0),       # the sweep: no better than a baseline
    ("optimized_blind", "perturbed"),    # near the optimum, but one entry can be improved
    ("findp_weak", 0.3),                 # a deterministic baseline edited
    ("sweep", 0.9),
    ("opp_strong", 0.5),
])
def test_an_edited_cached_table_is_made_again(name: str, table: float | str) -> None:
    honest = _cache()
    if table == "perturbed":
        forged = np.asarray(honest["tables"][name])
        forged[1, 0] = max(0.0, forged[1, 0] - 0.3)
        value: Any = forged.tolist()
    else:
        value = np.full((SECTION.d, 2), table).tolist()
    pending = compute.start_baselines(SECTION, *OPTIMIZE, cached=_cache({name: value}))
    assert not pending.cached
    assert _tables(pending) == honest["tables"]


def test_a_cache_with_other_names_is_made_again() -> None:
    honest = _cache()
    tables = dict(honest["tables"])
    tables.pop("optimized_strong")
    cache = {"key": honest["key"], "tables": tables}
    pending = compute.start_baselines(SECTION, *OPTIMIZE, cached=cache)
    assert not pending.cached and _tables(pending) == honest["tables"]


def test_the_memo_keeps_only_tables_made_here(monkeypatch: pytest.MonkeyPatch) -> None:
    # tables read from a file are never remembered as if this process had made them
    cache = _cache()
    compute.start_baselines(SECTION, *OPTIMIZE, cached=cache).result()
    assert compute._BASELINE_MEMO == []


def _shares(folder: Path) -> dict[str, float]:
    shares: dict[str, float] = _metrics(folder)["evaluation"]["learned_share_of_optimum"]
    return shares


@pytest.mark.slow  # a run folder trained and evaluated: tens of seconds
def test_evaluate_overwrite_never_reports_a_forged_optimum(
        evaluated_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # issue 37: metrics.json's optimised tables replaced by a weak policy gave "274.4% of the
    # optimum" with exit 0; the cache is checked, made again, and the numbers are the honest
    # ones (the same settings and seeds as the first evaluation)
    folder = _copy(evaluated_run, tmp_path)
    weak = np.full((SECTION.d, 2), 0.5).tolist()
    _forge(folder, {f"optimized_{obj}": weak for obj in ("weak", "strong_avg", "strong",
                                                         "blind")})
    assert cli.main(["evaluate", str(folder), "--quiet", "--overwrite", "--workers", "1"]) == 0
    capsys.readouterr()
    assert _shares(folder) == pytest.approx(_shares(evaluated_run), abs=1e-12)
    assert _metrics(folder)["evaluation"]["baseline_cache"] == \
        _metrics(evaluated_run)["evaluation"]["baseline_cache"]


@pytest.mark.slow  # a run folder trained and evaluated: tens of seconds
def test_resume_never_reuses_a_forged_cache(evaluated_run: Path, tmp_path: Path) -> None:
    # train.py --resume starts the report's baselines from the run's cache
    folder = _copy(evaluated_run, tmp_path)
    _forge(folder, {"optimized_weak": np.full((SECTION.d, 2), 0.5).tolist()})
    plan = patrol.prepare(patrol.parse_args(["--resume", str(folder), "--total-timesteps",
                                           "256", "--overwrite", "--report-workers", "2"]))
    pool, pending = patrol._start_report(plan.args, SECTION, plan.metrics)
    assert pool is not None and pending is not None
    try:
        assert not pending.cached
        made = pending.result()[1]["tables"]
    finally:
        compute.stop_executor(pool)
    assert made == _metrics(evaluated_run)["evaluation"]["baseline_cache"]["tables"]


@pytest.mark.slow  # a run folder trained and evaluated: tens of seconds
def test_a_share_above_an_optimum_the_report_beats_is_refused(
        evaluated_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    # an optimiser that returns a poor table (here: always turn) is beaten by the learned
    # policy; its "optimum" is no optimum, so no share of it is published and nothing written
    folder = _copy(evaluated_run, tmp_path)
    metrics = _metrics(folder)
    metrics.pop("evaluation")
    (folder / "metrics.json").write_text(json.dumps(metrics))
    for name in ("report.md", "report.html"):
        (folder / name).unlink()
    before = {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}

    def poor(section: SectionModel, objective: str, *args: object,
             **kwargs: object) -> TablePolicy:
        return TablePolicy(f"optimized_{objective}", section, 0.0)

    monkeypatch.setattr(baseline_module, "optimized_policy", poor)
    code = cli.main(["evaluate", str(folder), "--quiet", "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and "--optimize-restarts" in err and "beats" in err, err
    after = {p.name: p.read_bytes() for p in folder.iterdir()
             if p.is_file() and p.name != ".writer.lock"}
    assert after == {k: v for k, v in before.items() if k != ".writer.lock"}


def test_a_beaten_optimum_is_found_within_the_tolerance() -> None:
    # the optimiser is a heuristic: the learned policy may meet it, and pass it by less than
    # the tolerance (a rounding matter), but not by more; an optimum of 0 is beaten by any
    # value above it
    def optimum(value: float) -> dict[str, compute.Optimum]:
        return {"random": compute.Optimum("optimized_weak", value)}

    slack = 1 + compute.SHARE_TOLERANCE
    assert compute.beaten_optimum({"random": 0.5 * (1 + compute.SHARE_TOLERANCE / 2)},
                                  optimum(0.5)) is None
    assert compute.beaten_optimum({"random": 0.5}, optimum(0.5)) is None
    found = compute.beaten_optimum({"random": 0.5 * slack * 1.01}, optimum(0.5))
    assert found is not None and "optimized_weak" in found and "beats" in found
    assert compute.beaten_optimum({"random": 1e-3}, optimum(0.0)) is not None
    # partial_knowledge has no optimiser: its optimum is the best baseline, which may be beaten
    assert compute.beaten_optimum({"partial_knowledge": 0.9},
                                  {"partial_knowledge": compute.Optimum("sweep", 0.5)}) is None


# ----------------------------------------------------------------------------- 2: trial.json
#: a toy trial (no Ray, milliseconds): d4 against the random intruder, 3 updates
TOY_TRIAL = {"scenario": "d4", "intruder": "random", "seed": 0}
TOY_FLAGS = ["--scenarios", "d4", "--intruders", "random", "--seeds", "0", "--trainer", "toy",
             "--total-timesteps", "3000", "--no-progress"]


def _toy_sweep(tmp_path: Path) -> tuple[Path, Path]:
    """A sweep folder whose one trial is finished (run without Ray); its run folder."""
    from fence_patrol.experiments import sweep

    out = tmp_path / "sw"
    settings = sweep.SweepSettings(out=str(out), total_timesteps=3000, trainer="toy")
    sweep.run_trial(dict(TOY_TRIAL), settings)
    (out / sweep.MANIFEST).write_text("{}")  # marks the folder as a sweep's
    return out, out / "runs" / "d4__random__0"


def _edit_trial(run_dir: Path, **fields: Any) -> None:
    record = json.loads((run_dir / "trial.json").read_text())
    record.update(fields)
    (run_dir / "trial.json").write_text(json.dumps(record))


def _sweep_cli(out: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = cli.main(["sweep", *TOY_FLAGS, "--out", str(out)])
    return code, capsys.readouterr().err


def test_an_honest_trial_is_summarised_with_its_rescored_share(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from analytic.objectives import model_value
    from fence_patrol.experiments import scenarios as sc

    out, _run_dir = _toy_sweep(tmp_path)
    code, err = _sweep_cli(out, capsys)
    assert code == 0, err
    (run,) = json.loads((out / "summary.json").read_text())["runs"]
    section = sc.get_scenario("d4").section
    value = model_value(section, np.asarray(run["learned_table"]), "weak")
    assert run["learned_value"] == pytest.approx(value, abs=1e-12)
    assert run["share"] == pytest.approx(value / run["optimum_value"], abs=1e-12)
    assert 0.0 < run["share"] <= 1.0


@pytest.mark.parametrize("fields,needle", [
    ({"learned_value": 5.0}, "learned_value"),          # issue 37: 244.3% in the summary
    ({"learned_value": 0.1}, "learned_value"),          # a plausible number, not the table's
    ({"learned_value": "high"}, "learned_value"),        # a traceback before
    ({"learned_value": None}, "learned_value"),
    ({"learned_table": [[2.0, 0.5]] * 4}, "learned_table"),
    ({"learned_table": [[0.5, 0.5]] * 3}, "learned_table"),
    ({"learned_table": "table"}, "learned_table"),
    ({"timesteps": -1}, "timesteps"),
    ({"timesteps": "many"}, "timesteps"),
    ({"wall_seconds": "slow"}, "wall_seconds"),
    ({"seed": 7}, "seed"),
    ({"intruder": "full_knowledge"}, "intruder"),
    ({"objective": "strong"}, "objective"),
    ({"hostname": 3}, "hostname"),
])
def test_an_edited_trial_file_is_one_error_naming_it_and_the_field(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], fields: dict[str, Any],
        needle: str) -> None:
    out, run_dir = _toy_sweep(tmp_path)
    _edit_trial(run_dir, **fields)
    code, err = _sweep_cli(out, capsys)
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert str(run_dir / "trial.json") in err and needle in err, err
    assert not (out / "summary.json").exists()


@pytest.mark.parametrize("line", ["[1, 2]", '"text"', '{"timesteps": "x", "exact_value": 0.5}',
                                  '{"timesteps": 1000, "exact_value": 7}',
                                  '{"timesteps": 1000}', "{\"timesteps\": 1000, "
                                                         "\"exact_value\": NaN}"])
def test_a_bad_curve_line_is_one_error_naming_the_file_and_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], line: str) -> None:
    out, run_dir = _toy_sweep(tmp_path)
    with (run_dir / "curve.jsonl").open("a") as stream:
        stream.write(line + "\n")
    code, err = _sweep_cli(out, capsys)
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{run_dir / 'curve.jsonl'}, line 4" in err, err


def test_a_curve_line_cut_short_is_still_skipped(tmp_path: Path) -> None:
    # an interruption can cut the last line written; that one is not an edit
    from fence_patrol.experiments import sweep

    _out, run_dir = _toy_sweep(tmp_path)
    with (run_dir / "curve.jsonl").open("a") as stream:
        stream.write('{"update": 4, "timest')
    assert [p["timesteps"] for p in sweep.read_curve(run_dir)] == [1000, 2000, 3000]


# ----------------------------------------------------------------------------- 9: scenarios
def _names_after(text: str, marker: str) -> set[str]:
    """Scenario names listed in ``text`` after ``marker`` (words of letters, digits, _)."""
    import re

    tail = " ".join(text.split(marker, 1)[1].split())
    return set(re.findall(r"\b[a-z][a-z0-9_]*\d*\b", tail))


def test_scenarios_prints_a_coupled_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    # issue 37: KeyError 'sweep' (the text output knew only one-section references)
    from fence_patrol.experiments import scenarios as sc

    assert cli.main(["scenarios", "--scenarios", "c_overlap1,default"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    refs = sc.coupled_reference_values(sc.get_coupled_scenario("c_overlap1"))
    assert out.startswith("c_overlap1: N=12 k=2 ")
    for policy, values in refs.items():
        for objective, value in values.items():
            shown = "n/a" if value is None else f"{value:.6f}"
            assert f"{objective}={shown}" in out.split(f"    {policy:<11}", 1)[1].split("\n")[0]
    assert "\ndefault: N=24 k=3 " in out


def test_scenarios_prints_every_coupled_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    from fence_patrol.experiments import scenarios as sc

    assert cli.main(["scenarios", "--scenarios", "coupled"]) == 0
    out = capsys.readouterr().out
    heads = [line.split(":", 1)[0] for line in out.splitlines() if not line.startswith(" ")]
    assert heads == [s.name for s in sc.COUPLED_SCENARIOS]


def test_scenarios_help_and_error_list_the_same_names(
        capsys: pytest.CaptureFixture[str]) -> None:
    from fence_patrol.experiments import scenarios as sc

    every = {s.name for s in sc.SCENARIOS} | {s.name for s in sc.COUPLED_SCENARIOS}
    assert cli.main(["scenarios", "--help"]) == 0
    helped = capsys.readouterr().out
    assert cli.main(["scenarios", "--scenarios", "nowhere"]) == 2
    err = capsys.readouterr().err
    assert every <= _names_after(helped, "--scenarios A,B"), helped
    assert every <= _names_after(err, "'nowhere'"), err
    listed_help = _names_after(helped, "--scenarios A,B") & (every | {"all", "coupled"})
    listed_err = _names_after(err, "'nowhere'") & (every | {"all", "coupled"})
    assert listed_help == listed_err


# ----------------------------------------------------------------------------- 19: Ctrl-C
#: Ctrl-C of a running sweep must end it about as fast as the other commands: measured 2.1 s
#: on the shared 2-core machine under a load of 15 (11.4 s before), about 1 s when quiet;
#: before, 4.3 to 7.4 s on a quiet machine. The bound leaves room for a loaded machine.
SWEEP_STOP_SECONDS = 3.0


@pytest.mark.slow  # a local Ray starts (10-30 s on the shared machine)
@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="SIGINT to a child needs POSIX")
def test_ctrl_c_of_a_running_sweep_ends_within_seconds(tmp_path: Path,
                                                        empty_home: Path) -> None:
    import subprocess
    import sys
    import time

    from test_sweep import _assert_one_line_and_gone, _clean_up, _home_files, _interrupt

    out = tmp_path / "sw"
    argv = ["sweep", "--scenarios", "d4", "--intruders", "random", "--seeds", "0",
            "--total-timesteps", "30000", "--trainer", "toy", "--train-option", "sleep=1.0",
            "--num-cpus", "1", "--out", str(out), "--no-progress"]
    # the program itself (python -m), with Python's SIGINT handler: a test runner's worker
    # may run with SIGINT ignored, which the child would inherit
    child = subprocess.Popen(
        [sys.executable, "-m", "fence_patrol.cli", *argv], text=True,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])},
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    def a_trial_running(family: dict[int, str]) -> bool:
        return any(p.stat().st_size for p in out.glob("runs/*/curve.jsonl"))

    seen: dict[int, str] = {}
    try:
        seen, err, elapsed = _interrupt(child, a_trial_running, time.monotonic() + 180)
        _assert_one_line_and_gone(child, err, seen)
        assert "0 of 1 trials finished" in err, err
        assert elapsed < SWEEP_STOP_SECONDS, f"{elapsed:.2f} s after SIGINT"
    finally:
        _clean_up(child, seen)
    assert _home_files(empty_home) == []
