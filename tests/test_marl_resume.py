"""IPPO / MAPPO runs in the run lifecycle: periodic checkpoints, Ctrl-C, and ``--resume`` of a
run stopped half-way (agents.runs.RunLifecycle, agents.training.marl.train_marl_plan)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("torchrl", minversion="0.15")

from agents.learned import read_safetensors
from agents.runs import CONFIG, LOCK, MARL_CHECKPOINT, METRICS
from agents.training import patrol
from agents.training.base import TrainingInterrupted, UpdateInfo
from agents.training.marl import MARL_CHECKPOINT_FORMAT

#: a coupled fence (k = 2, overlap 1) small enough for a second of training: 4 fences x 2
#: robots x 8 rollout steps = 64 robot-steps per iteration, 4 iterations in 256
COUPLED = ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "4",
           "--overlap", "1", "--num-fences", "4", "--n-steps", "8", "--batch-size", "32",
           "--n-epochs", "1", "--hidden-size", "8", "--no-progress-bar", "--seed", "2",
           "--no-evaluate", "--algorithm", "mappo", "--observe", "own"]
PER_ITERATION = 64
BUDGET = 4 * PER_ITERATION


def _flags(runs: Path, name: str, *extra: str) -> list[str]:
    return [*COUPLED, "--total-timesteps", str(BUDGET), "--runs-dir", str(runs),
            "--run-name", name, *extra]


def _checkpoint_meta(folder: Path) -> dict[str, str]:
    _, meta = read_safetensors(folder / MARL_CHECKPOINT, MARL_CHECKPOINT_FORMAT)
    return meta


def _metrics(folder: Path) -> dict[str, Any]:
    return json.loads((folder / METRICS).read_text())


def _stop_at(update: int, seen: list[UpdateInfo]) -> Any:
    def on_update(info: UpdateInfo) -> None:
        seen.append(info)
        if info.update == update:
            raise KeyboardInterrupt

    return on_update


def test_a_marl_run_stopped_half_way_resumes_and_finishes_its_budget(tmp_path: Path) -> None:
    seen: list[UpdateInfo] = []
    args = patrol.parse_args(_flags(tmp_path, "r", "--checkpoint-every", "100000"))
    with pytest.raises(TrainingInterrupted) as stop:
        patrol.train(args, on_update=_stop_at(2, seen))
    folder = tmp_path / "r"
    assert stop.value.run_dir == folder.resolve() and stop.value.checkpointed
    meta = _checkpoint_meta(folder)  # written on Ctrl-C: the state after update 2
    assert meta["iterations"] == "2" and meta["robot_steps"] == str(2 * PER_ITERATION)
    assert [p["update"] for p in json.loads(meta["history"])] == [1, 2]
    assert not (folder / METRICS).exists()  # the run never finished
    # --resume with no budget given: the run's own, so the total is the one asked at start
    assert patrol.main(["--resume", str(folder)]) == 0
    metrics = _metrics(folder)
    history = metrics["training"]["history"]
    assert [p["update"] for p in history] == [1, 2, 3, 4]
    assert [p["timesteps"] for p in history] == [64, 128, 192, 256]
    assert metrics["training"]["timesteps"] == BUDGET
    assert metrics["training"]["resumed_from"] == 2 * PER_ITERATION
    assert metrics["training"]["exact"] == metrics["team_scores"]["exact"]
    assert _checkpoint_meta(folder)["iterations"] == "4"


def test_periodic_checkpoints_are_written_while_a_marl_run_trains(tmp_path: Path) -> None:
    """--checkpoint-every 128: after updates 2 and 4, each read back as the run goes on."""
    folder = tmp_path / "p"
    iterations: dict[int, str | None] = {}

    def watch(info: UpdateInfo) -> None:  # called after the checkpoint of that update
        path = folder / MARL_CHECKPOINT
        iterations[info.update] = _checkpoint_meta(folder)["iterations"] if path.exists() \
            else None

    args = patrol.parse_args(_flags(tmp_path, "p", "--checkpoint-every", "128"))
    patrol.train(args, on_update=watch)
    assert iterations == {1: None, 2: "2", 3: "2", 4: "4"}


@pytest.mark.parametrize("fused", [False, True])
def test_ctrl_c_mid_iteration_saves_the_last_finished_iteration(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fused: bool) -> None:
    """A Ctrl-C inside the third iteration's PPO epochs (the networks half-updated) saves the
    state after the second: the checkpoint's actor is the one update 2 reported, not the
    live one. Both update paths: torch's minibatch loop (interrupted at the third iteration's
    second minibatch) and the compiled one (interrupted right after it moved the networks)."""
    import agents.training.marl as marl

    after: dict[int, dict[str, Any]] = {}  # the actor's tensors after each update
    live: list[Any] = []
    real_loss, real_train = marl.ppo_loss_parts, marl.train_marl
    real_fused = marl._FusedUpdate.update
    calls = {"n": 0}

    def loss_parts(*args: Any, **kwargs: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 2 * 2 + 2:  # 2 minibatches an iteration: the third's second one
            raise KeyboardInterrupt
        return real_loss(*args, **kwargs)

    def fused_update(*args: Any, **kwargs: Any) -> None:
        real_fused(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 3:  # the third iteration's update
            raise KeyboardInterrupt

    def train_marl(settings: Any, model: Any, on_update: Any = None, **kwargs: Any) -> Any:
        def keep(update: Any) -> None:
            after[update.iteration] = {k: v.detach().clone()
                                       for k, v in update.actor.state_dict().items()}
            live[:] = [update.actor]
            on_update(update)

        return real_train(settings, model, on_update=keep, **kwargs)

    monkeypatch.setattr(marl, "FUSED_UPDATE", fused)
    monkeypatch.setattr(marl, "ppo_loss_parts", loss_parts)
    monkeypatch.setattr(marl._FusedUpdate, "update", fused_update)
    monkeypatch.setattr(marl, "train_marl", train_marl)
    args = patrol.parse_args(_flags(tmp_path, "m", "--checkpoint-every", "100000"))
    with pytest.raises(TrainingInterrupted) as stop:
        patrol.train(args)
    assert calls["n"] == (3 if fused else 2 * 2 + 2)  # the path asked for ran
    assert stop.value.checkpointed and sorted(after) == [1, 2]
    tensors, meta = read_safetensors(tmp_path / "m" / MARL_CHECKPOINT, MARL_CHECKPOINT_FORMAT)
    assert meta["iterations"] == "2"
    saved = {k[len("actor."):]: v for k, v in tensors.items() if k.startswith("actor.")}
    assert saved.keys() == after[2].keys()
    for name, value in after[2].items():
        np.testing.assert_array_equal(saved[name].numpy(), value.numpy())
    # the third iteration's first minibatch had moved the live network on
    moved = [name for name, value in live[0].state_dict().items()
             if not np.array_equal(value.detach().numpy(), after[2][name].numpy())]
    assert moved


@pytest.mark.parametrize("fused", [False, True])
def test_ctrl_c_before_the_first_iteration_leaves_no_marl_folder(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fused: bool) -> None:
    import agents.training.marl as marl

    def interrupted(*args: Any, **kwargs: Any) -> Any:
        raise KeyboardInterrupt

    monkeypatch.setattr(marl, "FUSED_UPDATE", fused)
    monkeypatch.setattr(marl, "ppo_loss_parts", interrupted)  # torch's update path
    monkeypatch.setattr(marl._FusedUpdate, "update", interrupted)  # the compiled one
    args = patrol.parse_args(_flags(tmp_path / "runs", "x", "--checkpoint-every", "64"))
    with pytest.raises(TrainingInterrupted) as stop:
        patrol.train(args)
    assert not stop.value.checkpointed
    assert list((tmp_path / "runs").iterdir()) == []


def test_a_marl_folder_of_the_earlier_layout_still_resumes(tmp_path: Path) -> None:
    """A folder as the MARL trainer wrote it before the run lifecycle: no writer lock file,
    config.json without discounting / choices, metrics.json's training without exact,
    resumed_from and num_envs, and no team_evaluation; --resume continues it."""
    folder = tmp_path / "old"
    assert patrol.main(_flags(tmp_path, "old", "--total-timesteps", "128")) == 0
    config = json.loads((folder / CONFIG).read_text())
    old_config = {key: config[key] for key in ("args", "env", "algorithm", "marl", "model",
                                               "section")}
    (folder / CONFIG).write_text(json.dumps(old_config))
    metrics = _metrics(folder)
    metrics["training"] = {key: metrics["training"][key] for key in
                           ("algorithm", "timesteps", "updates", "wall_seconds_this_session",
                            "history")}
    (folder / METRICS).write_text(json.dumps(metrics))
    (folder / LOCK).unlink()
    assert patrol.main(["--resume", str(folder), "--total-timesteps", "256"]) == 0
    resumed = _metrics(folder)
    assert [p["update"] for p in resumed["training"]["history"]] == [1, 2, 3, 4]
    assert resumed["training"]["resumed_from"] == 128
    assert set(json.loads((folder / CONFIG).read_text())) >= {"discounting", "choices"}


@pytest.mark.slow
def test_sigint_of_a_marl_run_on_the_command_line_resumes_from_its_checkpoint(
        tmp_path: Path) -> None:
    """``kill -INT`` of ``train.py --algorithm mappo`` once a checkpoint exists: exit 130, the
    line naming ``--resume``, and the resumed run finishes the budget it was started with."""
    import os
    import signal
    import subprocess
    import sys
    import time

    root = Path(__file__).resolve().parents[1]
    folder = tmp_path / "cli"
    budget = 4000 * PER_ITERATION  # far more than runs before the interrupt
    argv = [*COUPLED, "--total-timesteps", str(budget), "--checkpoint-every",
            str(PER_ITERATION), "--runs-dir", str(tmp_path), "--run-name", "cli"]
    child = subprocess.Popen([sys.executable, str(root / "train.py"), *argv],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env={**os.environ, "PYTHONPATH": str(root)})
    try:
        deadline = time.monotonic() + 120
        while not (folder / MARL_CHECKPOINT).exists() and time.monotonic() < deadline:
            assert child.poll() is None, child.communicate()
            time.sleep(0.1)
        assert (folder / MARL_CHECKPOINT).exists(), "no checkpoint within 120 s"
        child.send_signal(signal.SIGINT)
        _, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == 130, err
    assert f"interrupted; continue with --resume {folder}" in err, err
    done = int(_checkpoint_meta(folder)["iterations"])
    assert 1 <= done < 4000
    # resumed with a smaller budget so that the test stays short: it trains on from `done`
    assert patrol.main(["--resume", str(folder), "--total-timesteps",
                        str((done + 1) * PER_ITERATION)]) == 0
    history = _metrics(folder)["training"]["history"]
    assert [p["update"] for p in history] == list(range(1, done + 2))
