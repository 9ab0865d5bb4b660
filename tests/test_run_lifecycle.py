"""The one run lifecycle of every trainer (agents.runs.RunLifecycle, CheckpointSchedule)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from agents import runs
from agents.runs import (
    CONFIG,
    LOCK,
    METRICS,
    REPORT_FILES,
    CheckpointSchedule,
    RunLifecycle,
    run_metrics,
)
from agents.training.base import TrainingInterrupted
from analytic.errors import ParameterError


class _Clock:
    """A clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


# ----------------------------------------------------------------------------- the schedule
def test_a_schedule_by_steps_keeps_the_multiples_of_a_resumed_run() -> None:
    schedule = CheckpointSchedule(every_steps=100)
    schedule.start(250)  # a run resumed at 250 steps: next at 300, 400, ...
    assert [s for s in (260, 299, 300, 350, 399, 400, 401) if schedule.due(s)] == [300, 400]


def test_a_schedule_by_seconds_is_due_once_per_interval() -> None:
    clock = _Clock()
    schedule = CheckpointSchedule(every_seconds=30.0, clock=clock)
    schedule.start(0)
    clock.now += 29.0
    assert not schedule.due(10)
    clock.now += 1.0
    assert schedule.due(20)  # 30 s after the start
    assert not schedule.due(30)  # the next one is 30 s from now
    clock.now += 30.0
    assert schedule.due(40)


def test_a_schedule_of_both_measures_is_due_at_whichever_comes_first() -> None:
    clock = _Clock()
    schedule = CheckpointSchedule(every_steps=1000, every_seconds=60.0, clock=clock)
    schedule.start(0)
    assert schedule.due(1000) and not schedule.due(1500)
    clock.now += 60.0
    assert schedule.due(1600) and not schedule.due(1700)
    assert schedule.due(2000)  # the step point did not move with the time one


def test_a_schedule_of_zero_is_never_due() -> None:
    schedule = CheckpointSchedule()
    schedule.start(0)
    assert not any(schedule.due(steps) for steps in (0, 1, 10**9))


@pytest.mark.parametrize(("kwargs", "name"), [({"every_steps": -1}, "checkpoint_every"),
                                              ({"every_steps": 1.5}, "checkpoint_every"),
                                              ({"every_steps": True}, "checkpoint_every"),
                                              ({"every_seconds": -2.0}, "checkpoint_seconds"),
                                              ({"every_seconds": float("nan")},
                                               "checkpoint_seconds")])
def test_a_bad_schedule_names_its_setting(kwargs: dict[str, Any], name: str) -> None:
    with pytest.raises(ParameterError, match=name) as caught:
        CheckpointSchedule(**kwargs)
    assert caught.value.parameter == name


# ----------------------------------------------------------------------------- the session
def _start(runs_dir: Path, name: str = "r", **kwargs: Any) -> RunLifecycle:
    return RunLifecycle.start(runs_dir, name, "prefix", **kwargs)


def test_a_new_session_is_locked_and_released(tmp_path: Path) -> None:
    with _start(tmp_path) as run:
        assert run.created and run.run_dir == (tmp_path / "r").resolve()
        assert (run.run_dir / LOCK).is_file()
        assert str(run.run_dir) in runs._HELD  # this process holds the writer lock
    assert str(run.run_dir) not in runs._HELD


def test_a_session_that_fails_before_saving_leaves_no_folder(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="no model"), _start(tmp_path) as run:
        run.write_config({"args": {}})
        raise RuntimeError("no model")
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_in_training_is_training_interrupted_and_keeps_a_checkpoint(
        tmp_path: Path) -> None:
    saved: list[str] = []
    with pytest.raises(TrainingInterrupted) as stop, _start(tmp_path) as run:
        def keep() -> None:
            run.checkpoint(lambda: (run.run_dir / "checkpoint.safetensors").write_text("x"))
            saved.append("on stop")

        with run.training(on_stop=keep):
            raise KeyboardInterrupt
    assert stop.value.run_dir == (tmp_path / "r").resolve() and stop.value.checkpointed
    assert saved == ["on stop"] and (tmp_path / "r" / "checkpoint.safetensors").is_file()


def test_ctrl_c_before_a_checkpoint_is_not_resumable_and_leaves_nothing(
        tmp_path: Path) -> None:
    with pytest.raises(TrainingInterrupted) as stop, _start(tmp_path) as run, run.training():
        raise KeyboardInterrupt
    assert not stop.value.checkpointed and list(tmp_path.iterdir()) == []


def test_a_failure_other_than_ctrl_c_passes_through_training(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="diverged"), _start(tmp_path) as run, run.training():
        raise ValueError("diverged")


def test_commit_writes_metrics_and_removes_the_old_report_at_once(tmp_path: Path) -> None:
    folder = tmp_path / "r"
    with _start(tmp_path) as run:
        run.write_config({"args": {"seed": 1}})
        for name in REPORT_FILES:
            (folder / name).write_text("the report of the model replaced")
        with pytest.raises(RuntimeError, match="hand_over before commit"):
            run.hand_over(lambda path: None)

        def write_files() -> None:
            runs.write_json(folder / "final.json", {"weights": [1, 2]})

        run.commit(write_files, run_metrics({"evaluation": {"old": 1}, "team_evaluation": 2,
                                             "kept": 3}, {"seed": 1}, {"timesteps": 64}))
        assert run.hand_over(lambda path: path) == folder.resolve()
    assert json.loads((folder / METRICS).read_text()) == {
        "kept": 3, "config": {"seed": 1}, "training": {"timesteps": 64}}
    assert json.loads((folder / CONFIG).read_text()) == {"args": {"seed": 1}}
    assert not any((folder / name).exists() for name in REPORT_FILES)


def test_a_failed_commit_changes_nothing_and_keeps_the_folder(tmp_path: Path) -> None:
    folder = tmp_path / "r"
    with pytest.raises(OSError, match="No space"), _start(tmp_path) as run:
        (folder / "report.md").write_text("old report")

        def write_files() -> None:
            runs.write_json(folder / "final.json", {"weights": [1]})
            raise OSError(28, "No space left on device")

        run.commit(write_files, {"training": {}})
    assert sorted(p.name for p in folder.iterdir()) == [LOCK, "report.md"]


def test_a_resumed_session_cleans_the_folder_and_keeps_it_on_failure(tmp_path: Path) -> None:
    folder = tmp_path / "old"
    folder.mkdir()
    import subprocess

    gone = subprocess.Popen(["true"])  # a process that has finished: its pid names no writer
    gone.wait()
    stale = folder / f".metrics.json.{gone.pid}.{'ab' * 16}.tmp"  # a killed writer's temporary
    stale.write_text("half")
    with pytest.raises(RuntimeError), RunLifecycle.start(tmp_path, "", "p", resume=folder) as run:
        assert not run.created and not stale.exists()
        raise RuntimeError("a failure after the resume started")
    assert folder.is_dir()
    # Ctrl-C before its first checkpoint: still resumable (from the checkpoint it began with)
    with pytest.raises(TrainingInterrupted) as stop, \
            RunLifecycle.start(tmp_path, "", "p", resume=folder) as run, run.training():
        raise KeyboardInterrupt
    assert stop.value.checkpointed and folder.is_dir()


# ----------------------------------------------------------------------------- every trainer
TINY = ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "5",
        "--p-detect", "0.8", "--num-fences", "2", "--n-steps", "16", "--batch-size", "32",
        "--n-epochs", "1", "--max-cycles", "40", "--no-progress-bar", "--no-evaluate",
        "--seed", "3", "--total-timesteps", "128"]
MARL = ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "4",
        "--overlap", "1", "--num-fences", "4", "--n-steps", "8", "--batch-size", "32",
        "--n-epochs", "1", "--hidden-size", "8", "--no-progress-bar", "--seed", "2",
        "--no-evaluate", "--total-timesteps", "128", "--algorithm", "mappo", "--observe", "own"]
#: what config.json and metrics.json's training hold for every trainer
CONFIG_KEYS = {"args", "env", "section", "choices", "discounting"}
TRAINING_KEYS = {"exact", "timesteps", "resumed_from", "updates", "wall_seconds_this_session",
                 "num_envs", "history"}


@pytest.mark.slow
def test_every_trainer_writes_the_same_files(tmp_path: Path) -> None:
    pytest.importorskip("torchrl", minversion="0.15")
    from agents.training import patrol

    flags = {"sb3-ppo": [*TINY, "--algorithm", "sb3-ppo"],
             "aggregated-ppo": [*TINY, "--algorithm", "aggregated-ppo"], "mappo": MARL}
    for algorithm, argv in flags.items():
        assert patrol.main([*argv, "--runs-dir", str(tmp_path), "--run-name", algorithm]) == 0
        folder = tmp_path / algorithm
        config = json.loads((folder / CONFIG).read_text())
        metrics = json.loads((folder / METRICS).read_text())
        assert CONFIG_KEYS <= set(config), algorithm
        gamma, gae_lambda = config["discounting"]["gamma"], config["discounting"]["gae_lambda"]
        assert 0.0 < gamma <= 1.0 and 0.0 < gae_lambda <= 1.0, algorithm
        assert TRAINING_KEYS <= set(metrics["training"]), algorithm
        assert metrics["training"]["timesteps"] >= 128, algorithm
        assert (folder / LOCK).is_file() and (folder / "tb").is_dir(), algorithm
