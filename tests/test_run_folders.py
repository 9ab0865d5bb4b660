"""Run folders under concurrency, crashes, divergence and hostile edits (issue 22).

One tiny real run folder is trained once per session (128 robot-steps, a few seconds); every
test works on a copy. The property test at the end drives random corruptions of that folder
(truncation, deep nesting, wrong types, NaN, links) through ``fence-patrol evaluate`` and
``train.py --resume``: each must end in one line on stderr, exit status 2, and the folder
unchanged. Those corruptions are all refused before any work, so the examples are fast; a
larger number of them runs under ``@pytest.mark.slow``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import train
from agents.learned import build_policy, read_safetensors, safetensors_bytes, section_metadata
from agents.runs import (
    CHECKPOINT,
    CHECKPOINT_FORMAT,
    LOCK,
    METRICS,
    MODEL,
    DivergenceError,
    load_checkpoint,
    lock_run_dir,
    network_parameters,
    read_metrics,
    save_checkpoint,
    unlock_run_dir,
)
from analytic import files
from analytic.errors import ParameterError
from analytic.model import FenceModel
from fence_patrol import cli

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "5",
        "--p-detect", "0.8", "--num-fences", "2", "--n-steps", "16", "--batch-size", "32",
        "--n-epochs", "1", "--max-cycles", "40", "--checkpoint-every", "64",
        "--no-progress-bar", "--no-evaluate", "--seed", "3", "--algorithm", "sb3-ppo"]
SECTION = FenceModel(8, 2, 1, 5, 0.8).section


def tiny_run(factory: pytest.TempPathFactory) -> Path:
    """A tiny SB3 run folder (128 robot-steps), trained once per module that asks for it."""
    runs = factory.mktemp("runs")
    assert train.main([*TINY, "--total-timesteps", "128", "--runs-dir", str(runs),
                       "--run-name", "ok"]) == 0
    return runs / "ok"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_run(tmp_path_factory)


def _copy(run_dir: Path, tmp_path: Path, name: str = "copy") -> Path:
    target = tmp_path / name
    shutil.copytree(run_dir, target, symlinks=True)
    return target


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """Every entry's size and mtime (links not followed); the lock file records writers."""
    return {str(p.relative_to(folder)): (p.lstat().st_size, p.lstat().st_mtime_ns)
            for p in folder.rglob("*") if p.name != LOCK}


def _resume(folder: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        code = train.main(["--resume", str(folder), "--total-timesteps", "256"])
    except SystemExit as stop:
        code = int(stop.code or 0)
    return code, capsys.readouterr().err


def _evaluate(folder: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = cli.main(["evaluate", str(folder), "--quiet", "--overwrite"])
    return code, capsys.readouterr().err


def _one_line_exit_2(code: int, err: str, needle: str = "") -> None:
    assert code == 2, err
    assert err.count("\n") == 1 and ": error: " in err, err
    assert "Traceback" not in err
    assert needle in err, err


# ----------------------------------------------------------------------------- one writer
def test_a_second_writer_is_refused_naming_the_holder(run_dir: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    folder = _copy(run_dir, tmp_path)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys\nfrom agents.runs import lock_run_dir\n"
         "lock_run_dir(sys.argv[1], 'train.py --resume (the first)')\n"
         "print('held', flush=True)\nsys.stdin.read()\n", str(folder)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        before = _snapshot(folder)
        for run in (_resume, _evaluate):
            code, err = run(folder, capsys)
            _one_line_exit_2(code, err, f"in use by another writer (pid {holder.pid} on host")
            assert "the first" in err
        assert _snapshot(folder) == before
    finally:
        holder.communicate("", timeout=60)
    # the holder is gone (its lock with it): the folder is free again
    lock_run_dir(folder, "test")
    unlock_run_dir(folder)


@pytest.mark.slow
def test_two_resumes_at_once_one_is_refused(run_dir: Path, tmp_path: Path) -> None:
    """Two real ``train.py --resume`` of one folder started together: one trains, the other
    is refused at once (before: both exited 0 and the last writer discarded the other's steps).
    """
    folder = _copy(run_dir, tmp_path)
    command = [sys.executable, str(ROOT / "train.py"), "--resume", str(folder),
               "--total-timesteps", "8192"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    children = [subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True, env=env) for _ in range(2)]
    results = [child.communicate(timeout=300) for child in children]
    codes = sorted(child.returncode for child in children)
    assert codes == [0, 2], results
    refused = next(err for child, (_, err) in zip(children, results, strict=True)
                   if child.returncode == 2)
    assert "in use by another writer" in refused and refused.count("\n") == 1
    checkpoint = load_checkpoint(folder / CHECKPOINT, SECTION, build_policy(SECTION, 32, 1),
                                 hidden_size=32, num_layers=1)
    assert checkpoint.timesteps >= 8192


# ----------------------------------------------------------------------------- divergence
def test_a_diverged_network_never_replaces_the_last_good_checkpoint(tmp_path: Path) -> None:
    import torch as th

    policy = build_policy(SECTION, 4, 1)
    path = tmp_path / CHECKPOINT
    save_checkpoint(path, policy, SECTION, hidden_size=4, num_layers=1, timesteps=64,
                    updates=1, history=[])
    good = path.read_bytes()
    with th.no_grad():
        next(iter(policy.parameters())).fill_(float("nan"))
    with pytest.raises(DivergenceError, match=r"NaN or infinity.*last good one is kept"):
        save_checkpoint(path, policy, SECTION, hidden_size=4, num_layers=1, timesteps=128,
                        updates=2, history=[])
    assert path.read_bytes() == good
    assert [p.name for p in tmp_path.iterdir()] == [CHECKPOINT]


def test_training_that_diverges_stops_with_one_line_and_keeps_a_resumable_checkpoint(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import torch as th
    from stable_baselines3 import PPO

    real_train = PPO.train
    calls = {"n": 0}

    def poisoned(self: Any) -> None:  # the 4th update leaves NaN weights
        real_train(self)
        calls["n"] += 1
        if calls["n"] == 4:
            with th.no_grad():
                next(iter(self.policy.parameters())).fill_(float("nan"))

    monkeypatch.setattr(PPO, "train", poisoned)
    runs = tmp_path / "runs"
    with pytest.raises(SystemExit) as stop:
        train.main([*TINY, "--total-timesteps", "100000", "--runs-dir", str(runs),
                    "--run-name", "r"])
    err = capsys.readouterr().err
    _one_line_exit_2(int(stop.value.code or 0), err, "training diverged")
    folder = runs / "r"
    assert not (folder / MODEL).exists()  # the run never finished
    checkpoint = load_checkpoint(folder / CHECKPOINT, SECTION, build_policy(SECTION, 32, 1),
                                 hidden_size=32, num_layers=1)
    assert 0 < checkpoint.timesteps < 100000


def test_a_checkpoint_with_a_negative_second_moment_is_refused(
        run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = _copy(run_dir, tmp_path)
    tensors, metadata = read_safetensors(folder / CHECKPOINT, CHECKPOINT_FORMAT)
    name = next(k for k in tensors if k.endswith("exp_avg_sq"))
    tensors[name] = -tensors[name].abs() - 1.0
    (folder / CHECKPOINT).write_bytes(safetensors_bytes(tensors, metadata))
    before = _snapshot(folder)
    code, err = _resume(folder, capsys)
    _one_line_exit_2(code, err, "negative exp_avg_sq")
    assert _snapshot(folder) == before


# ----------------------------------------------------------------------------- all or nothing
def test_a_failure_in_the_final_update_changes_nothing(
        run_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """A full disk while metrics.json is written: model and checkpoint are not replaced
    (before: a new model beside a stale checkpoint and metrics)."""
    folder = _copy(run_dir, tmp_path)
    # (the checkpoint is replaced during training, as always: a resumable newer state)
    before = {name: (folder / name).read_bytes() for name in (MODEL, METRICS)}
    from agents import runs  # the run lifecycle's commit writes metrics.json

    real = runs.write_json

    def full_disk(path: str | Path, data: Any) -> Path:
        if Path(path).name == METRICS:
            raise OSError(28, "No space left on device", str(path))
        return real(path, data)

    monkeypatch.setattr(runs, "write_json", full_disk)
    code, err = _resume(folder, capsys)
    _one_line_exit_2(code, err, "No space left on device")
    assert {name: (folder / name).read_bytes() for name in before} == before
    assert not [p for p in folder.iterdir() if ".tmp" in p.name]
    load_checkpoint(folder / CHECKPOINT, SECTION, build_policy(SECTION, 32, 1), hidden_size=32,
                    num_layers=1)


def test_an_update_interrupted_after_its_commit_is_finished_by_the_next_writer(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "a").write_text("old a")
    (tmp_path / "b").write_text("old b")
    (tmp_path / "c").write_text("old c")
    real = os.replace
    done: list[str] = []

    def crash_after_one(source: Any, target: Any) -> None:
        if Path(target).name in ("a", "b") and done:
            raise KeyboardInterrupt  # the process dies between two renames
        real(source, target)
        if Path(target).name in ("a", "b"):
            done.append(str(target))

    monkeypatch.setattr(os, "replace", crash_after_one)
    with pytest.raises(KeyboardInterrupt), files.folder_update(tmp_path) as update:
        files.write_text_atomic(tmp_path / "a", "new a")
        files.write_text_atomic(tmp_path / "b", "new b")
        update.remove("c")
    monkeypatch.setattr(os, "replace", real)
    assert (tmp_path / "a").read_text() == "new a" and (tmp_path / "b").read_text() == "old b"
    assert files.remove_stale_temporaries(tmp_path) == []  # the journal protects the staged file
    assert files.finish_interrupted_update(tmp_path, ("c",))  # "c": a name its updates remove
    assert (tmp_path / "b").read_text() == "new b" and not (tmp_path / "c").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b"]


def test_a_failure_before_the_commit_leaves_the_folder_as_it_was(tmp_path: Path) -> None:
    (tmp_path / "a").write_text("old a")
    with pytest.raises(RuntimeError), files.folder_update(tmp_path) as update:
        files.write_text_atomic(tmp_path / "a", "new a")
        files.write_text_atomic(tmp_path / "new", "x")
        update.remove("a")
        raise RuntimeError("nested 900 deep")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a"]
    assert (tmp_path / "a").read_text() == "old a"


def test_a_hostile_journal_is_refused_and_changes_nothing(tmp_path: Path) -> None:
    (tmp_path / "x").write_text("keep")
    (tmp_path / files.JOURNAL).write_text(json.dumps(
        {"format": "fence-patrol-update/1", "renames": [["x", "../escape"]], "removals": []}))
    with pytest.raises(ValueError, match="not a journal"):
        files.finish_interrupted_update(tmp_path)
    assert (tmp_path / "x").read_text() == "keep"


# ----------------------------------------------------------------------------- links
def test_a_linked_tb_folder_is_refused(run_dir: Path, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Before: TensorBoard wrote through a ``tb`` link, outside the run folder."""
    folder = _copy(run_dir, tmp_path)
    outside = tmp_path / "outside"
    outside.mkdir()
    shutil.rmtree(folder / "tb")
    (folder / "tb").symlink_to(outside)
    before = _snapshot(folder)
    for run in (_resume, _evaluate):
        code, err = run(folder, capsys)
        _one_line_exit_2(code, err, "symbolic link")
    assert list(outside.iterdir()) == []
    assert _snapshot(folder) == before


def test_the_lock_file_is_never_followed(run_dir: Path, tmp_path: Path) -> None:
    folder = _copy(run_dir, tmp_path)
    target = tmp_path / "victim"
    target.write_text("keep")
    (folder / LOCK).unlink()
    (folder / LOCK).symlink_to(target)
    with pytest.raises(ParameterError, match="symbolic link"):
        lock_run_dir(folder, "test")
    assert target.read_text() == "keep"


# ----------------------------------------------------------------------------- memory, messages
def test_a_tiny_file_claiming_a_huge_network_is_refused_before_building_it(
        tmp_path: Path) -> None:
    """Before: 252 s and 1.5 GB to build a 4096 x 8 network for a 4 KB file."""
    from agents.learned import POLICY_FORMAT, load_policy

    policy = build_policy(SECTION, 4, 1)
    metadata = {"format": POLICY_FORMAT, "hidden_size": "4096", "num_layers": "8",
                **section_metadata(SECTION)}
    path = tmp_path / "model.safetensors"
    path.write_bytes(safetensors_bytes(policy.state_dict(), metadata))
    assert path.stat().st_size < 8192
    with pytest.raises(ParameterError, match=r"cannot hold the 8 x 4096 network"):
        load_policy(path, SECTION)
    # the count is the network's own
    assert network_parameters(SECTION, 32, 2) == sum(
        t.numel() for t in build_policy(SECTION, 32, 2).state_dict().values())
    assert network_parameters(SECTION, 4, 0) == sum(
        t.numel() for t in build_policy(SECTION, 4, 0).state_dict().values())


def test_a_deeply_nested_safetensors_header_is_one_error(tmp_path: Path) -> None:
    header = b'{"__metadata__": {"format": "x"}, "a": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    path = tmp_path / "m.safetensors"
    path.write_bytes(len(header).to_bytes(8, "little") + header)
    with pytest.raises(ParameterError, match="bad header"):
        read_safetensors(path, "x")


def test_a_huge_metrics_file_is_refused_before_reading(tmp_path: Path) -> None:
    """Before: a 255 MB metrics.json took 6.8 GB and ended in MemoryError."""
    with open(tmp_path / METRICS, "wb") as stream:
        stream.truncate(255 << 20)  # sparse: costs no disk
    with pytest.raises(ParameterError, match="more than the"):
        read_metrics(tmp_path)


def _edit_json(path: Path, edit: Callable[[dict[str, Any]], None]) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


MESSAGES: dict[str, tuple[str, Callable[[dict[str, Any]], None], str]] = {
    "config without intruder": ("config.json", lambda c: c["args"].pop("intruder"),
                                "'intruder' is missing"),
    "config without reward_mode": ("config.json", lambda c: c["args"].pop("reward_mode"),
                                   "'reward_mode' is missing"),
    "config asking 1e12 Monte Carlo steps": (
        "config.json", lambda c: c["args"].update(mc_fences=10**6, mc_steps=10**6),
        "at most 1000000000"),
    "metrics training a list": (METRICS, lambda m: m.update(training=[]),
                                "'training' must be an object"),
    "metrics history of an empty point": (METRICS, lambda m: m["training"].update(history=[{}]),
                                          "history[0]"),
    "metrics history with a string": (
        METRICS, lambda m: m["training"]["history"][0].update(mean_reward="x"),
        "history[0]['mean_reward'] must be a number"),
    "metrics cached table of the wrong shape": (
        METRICS, lambda m: m.update(evaluation={"baseline_cache": {
            "key": {"section": {"d": 4}}, "tables": {"sweep": [[1.0, 1.0]]}}}),
        "baseline_cache is damaged"),
}


@pytest.mark.parametrize("case", sorted(MESSAGES))
def test_damaged_settings_and_metrics_are_one_line_naming_the_file(
        case: str, run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = _copy(run_dir, tmp_path)
    name, edit, needle = MESSAGES[case]
    _edit_json(folder / name, edit)
    before = _snapshot(folder)
    for run in (_evaluate, _resume):
        code, err = run(folder, capsys)
        _one_line_exit_2(code, err, needle)
        assert name in err and "--p" not in err
    assert _snapshot(folder) == before


def test_nan_in_metrics_is_refused_naming_the_file(run_dir: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    folder = _copy(run_dir, tmp_path)
    text = (folder / METRICS).read_text()
    (folder / METRICS).write_text(text.replace('"timesteps": 128', '"timesteps": NaN', 1))
    code, err = _evaluate(folder, capsys)
    _one_line_exit_2(code, err, "metrics.json: not valid JSON")
    assert "NaN" in err


def test_an_unwritable_runs_dir_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    """/proc refuses mkdir even to root (before: an OSError traceback from train.py)."""
    with pytest.raises(SystemExit) as stop:
        train.main([*TINY, "--total-timesteps", "128", "--runs-dir", "/proc/fence-patrol-runs"])
    # refused before any work, naming the flag (the probe of check_runs_dir_writable)
    _one_line_exit_2(int(stop.value.code or 0), capsys.readouterr().err,
                     "argument --runs-dir: runs_dir '/proc/fence-patrol-runs': nothing can be "
                     "created in '/proc'")


# ----------------------------------------------------------------------------- property test
def _corrupt_json(folder: Path, name: str, data: st.DataObject) -> None:
    path = folder / name
    text = path.read_text()
    kind = data.draw(st.sampled_from(["truncate", "nest", "wrong type", "nan"]), label="kind")
    if kind == "truncate":  # always drops the closing brace
        cut = data.draw(st.integers(0, len(text.rstrip()) - 1), label="cut")
        path.write_text(text[:cut])
        return
    document = json.loads(text)
    if name == "config.json":
        holder = document["args"]
        key = data.draw(st.sampled_from(["num_segments", "num_robots", "penetration_time",
                                         "p_detect", "intruder", "reward_mode", "seed",
                                         "mc_fences", "mc_steps"]), label="key")
    else:
        holder = document["training"]
        key = data.draw(st.sampled_from(["history", "timesteps"]), label="key")
    if kind == "nest":
        depth = data.draw(st.integers(65, 100_000), label="depth")
        path.write_text(text.replace(f'"{key}": ', f'"{key}": ' + "[" * depth + "0"
                                     + "]" * depth + ", \"_x\": ", 1))
        return
    if kind == "nan":
        holder[key] = float("nan")
        path.write_text(json.dumps(document))  # Python writes NaN; strict JSON has none
        return
    wrong = data.draw(st.sampled_from(["x", True, None, [1], {"a": 1}, 1.5]), label="value")
    if key in ("p_detect",) and wrong == 1.5:
        wrong = "0.8"
    if key == "history" and wrong == [1]:
        wrong = [{"timesteps": "x"}]
    if key == "timesteps" and wrong in (None, 1.5):
        wrong = "128"
    holder[key] = wrong
    path.write_text(json.dumps(document))


def _corrupt_link(folder: Path, outside: Path, data: st.DataObject) -> None:
    name = data.draw(st.sampled_from(["tb", "tb/PPO_1", "config.json", "metrics.json",
                                      "extra"]), label="link")
    target = folder / name
    if target.is_dir():
        shutil.rmtree(target)
    elif target.exists():
        shutil.copy(target, outside / target.name)
        target.unlink()
    target.symlink_to(outside / target.name if (outside / target.name).exists() else outside)


def _corrupt_tensors(folder: Path, name: str, data: st.DataObject) -> None:
    path = folder / name
    raw = path.read_bytes()
    cut = data.draw(st.integers(0, len(raw) - 1), label="cut")
    path.write_bytes(raw[:cut])


def _check_corruption(run_dir: Path, tmp_path: Path, data: st.DataObject,
                      capsys: pytest.CaptureFixture[str]) -> None:
    work = tmp_path / f"case{len(list(tmp_path.iterdir()))}"
    work.mkdir()
    folder = _copy(run_dir, work)
    outside = work / "outside"
    outside.mkdir()
    command = data.draw(st.sampled_from(["evaluate", "resume"]), label="command")
    targets = ["config.json", "metrics.json", "link",
               MODEL if command == "evaluate" else CHECKPOINT]
    target = data.draw(st.sampled_from(targets), label="target")
    if target == "link":
        _corrupt_link(folder, outside, data)
    elif target.endswith(".json"):
        _corrupt_json(folder, target, data)
    else:
        _corrupt_tensors(folder, target, data)
    before = _snapshot(folder)
    outside_before = _snapshot(outside)
    code, err = (_evaluate if command == "evaluate" else _resume)(folder, capsys)
    _one_line_exit_2(code, err)
    assert _snapshot(folder) == before
    assert _snapshot(outside) == outside_before
    shutil.rmtree(work)


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_random_corruptions_are_one_line_and_change_nothing(
        run_dir: Path, tmp_path: Path, data: st.DataObject,
        capsys: pytest.CaptureFixture[str]) -> None:
    _check_corruption(run_dir, tmp_path, data, capsys)


@pytest.mark.slow
@settings(max_examples=400, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_random_corruptions_many(run_dir: Path, tmp_path: Path, data: st.DataObject,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    _check_corruption(run_dir, tmp_path, data, capsys)


def test_evaluate_caps_the_monte_carlo_product_of_its_flags(
        run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = _copy(run_dir, tmp_path)
    before = _snapshot(folder)
    code = cli.main(["evaluate", str(folder), "--quiet", "--mc-fences", "1000000",
                     "--mc-steps", "1000000"])
    _one_line_exit_2(code, capsys.readouterr().err, "argument --mc-steps: ")
    assert _snapshot(folder) == before
