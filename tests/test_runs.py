"""Run folders: no code from them, nothing lost, every damaged file a one-line error (issue 7).

The hostile archives below are real Stable-Baselines3 zips in the part that matters: their
``data`` entry holds a ``:serialized:`` value, a base64 pickle whose unpickling creates a marker
file. ``test_the_hostile_zip_is_hostile`` shows that SB3's own ``PPO.load`` does run it; every
other test checks that this project's loaders refuse the same file and that no marker appears.
"""

from __future__ import annotations

import base64
import functools
import json
import os
import pickle
import shutil
import subprocess
import sys
import zipfile
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest
from conftest import process_gone

from agents.learned import LearnedPolicy, build_policy, load_policy, read_safetensors
from agents.runs import (
    CHECKPOINT,
    LOCK,
    check_run_name,
    create_run_dir,
    load_checkpoint,
    read_config,
)
from agents.training import patrol as train
from analytic import files
from analytic.errors import ParameterError
from analytic.model import FenceModel
from fence_patrol import cli
from fence_patrol.reports.evaluation import REPORT_WRITER

#: train.py's command line: the patrol PPO with the report writer
main = functools.partial(train.main, report=REPORT_WRITER)

TINY = ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "5",
        "--p-detect", "0.8", "--num-fences", "2", "--n-steps", "16", "--batch-size", "32",
        "--n-epochs", "1", "--max-cycles", "40", "--checkpoint-every", "64",
        "--no-progress-bar", "--no-evaluate", "--seed", "3"]
FENCE = FenceModel(8, 2, 1, 5, 0.8)
ROOT = Path(__file__).resolve().parents[1]


class _Marker:
    """Unpickling this creates the file ``path`` (``open(path, "w")``)."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self) -> tuple[Callable[..., Any], tuple[str, str]]:
        return (open, (self.path, "w"))


def hostile_zip(path: Path, marker: Path) -> Path:
    """An SB3-style zip whose ``data`` holds a pickle that creates ``marker`` when loaded."""
    payload = base64.b64encode(pickle.dumps(_Marker(marker))).decode()
    data = {"observation_space": {":type:": "<class 'x'>", ":serialized:": payload},
            "n_envs": 1}
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", json.dumps(data))
        archive.writestr("_stable_baselines3_version", "2.9.2")
    return path


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    runs = tmp_path_factory.mktemp("runs")
    assert main([*TINY, "--total-timesteps", "128", "--runs-dir", str(runs),
                       "--run-name", "ok"]) == 0
    return runs / "ok"


def _copy(run_dir: Path, tmp_path: Path, name: str = "copy") -> Path:
    target = tmp_path / name
    shutil.copytree(run_dir, target)
    return target


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    # the writer lock's file records the last writer that tried (agents.runs.LOCK)
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*") if p.name != LOCK}


def _one_line_exit_2(code: int, err: str, prog: str, needle: str) -> None:
    assert code == 2, err
    assert err.startswith(f"{prog}: error: ") and err.count("\n") == 1, err
    assert needle in err, err
    assert "Traceback" not in err


# ----------------------------------------------------------------------------- hostile zips
def test_the_hostile_zip_is_hostile(tmp_path: Path) -> None:
    """Control: SB3's PPO.load of the crafted file does run its pickle (in a subprocess)."""
    marker = tmp_path / "marker"
    archive = hostile_zip(tmp_path / "model.zip", marker)
    subprocess.run([sys.executable, "-c", "import sys\nfrom stable_baselines3 import PPO\n"
                    "try:\n    PPO.load(sys.argv[1])\nexcept Exception:\n    pass\n",
                    str(archive)], check=True, capture_output=True, timeout=120)
    assert marker.exists()


def test_loaders_refuse_zips_and_pickles(tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    section = FENCE.section
    archive = hostile_zip(tmp_path / "model.zip", marker)
    disguised = tmp_path / "model.safetensors"
    disguised.write_bytes(archive.read_bytes())
    pickled = tmp_path / "weights.safetensors"
    pickled.write_bytes(pickle.dumps(_Marker(marker)))
    for path in (archive, disguised):
        for load in (lambda p: LearnedPolicy.load(p, section), lambda p: load_policy(p, section),
                     lambda p: read_safetensors(p, "fence-patrol-policy/1"),
                     lambda p: load_checkpoint(p, section, build_policy(section, 4, 1),
                                               hidden_size=4, num_layers=1)):
            with pytest.raises(ParameterError, match="zip archive") as err:
                load(path)
            assert "\n" not in str(err.value)
    with pytest.raises(ParameterError, match="pickle"):
        load_policy(pickled, section)
    assert not marker.exists()


def test_evaluate_refuses_a_hostile_model_zip(run_dir: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    marker = tmp_path / "marker"
    folder = _copy(run_dir, tmp_path)
    (folder / "model.safetensors").unlink()
    hostile_zip(folder / "model.zip", marker)
    before = _snapshot(folder)
    code = cli.main(["evaluate", str(folder), "--quiet"])
    _one_line_exit_2(code, capsys.readouterr().err, "fence-patrol", "model.zip")
    assert not marker.exists()
    assert _snapshot(folder) == before


def test_resume_refuses_a_hostile_checkpoint_zip(run_dir: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    marker = tmp_path / "marker"
    folder = _copy(run_dir, tmp_path)
    (folder / CHECKPOINT).unlink()
    hostile_zip(folder / "checkpoint.zip", marker)
    before = _snapshot(folder)
    with pytest.raises(SystemExit) as stop:
        main(["--resume", str(folder), "--total-timesteps", "256"])
    _one_line_exit_2(int(stop.value.code or 0), capsys.readouterr().err, "train.py",
                     "checkpoint.zip")
    # a zip put where the checkpoint belongs is refused as well, through fence-patrol train
    hostile_zip(folder / CHECKPOINT, marker)
    before = _snapshot(folder)
    code = cli.main(["train", "--resume", str(folder), "--total-timesteps", "256"])
    _one_line_exit_2(code, capsys.readouterr().err, "fence-patrol", "zip archive")
    assert not marker.exists()
    assert _snapshot(folder) == before


def test_a_zip_beside_the_safetensors_is_never_opened(run_dir: Path, tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    folder = _copy(run_dir, tmp_path)
    hostile_zip(folder / "model.zip", marker)
    hostile_zip(folder / "checkpoint.zip", marker)
    assert main(["--resume", str(folder), "--total-timesteps", "192"]) == 0
    assert LearnedPolicy.load(folder / "model.safetensors", FENCE.section).straight_table() \
        .shape == (4, 2)
    assert not marker.exists()


# ----------------------------------------------------------------------------- damaged folders
def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: max(1, path.stat().st_size // 2)])


def _other_fence(folder: Path) -> None:
    # a checkpoint of another fence (d = 5) put into this run folder
    config = json.loads((folder / "config.json").read_text())
    other = FenceModel(10, 2, 1, 5, 0.8).section
    policy = build_policy(other, config["args"]["hidden_size"], config["args"]["num_layers"])
    from agents.runs import save_checkpoint

    save_checkpoint(folder / CHECKPOINT, policy, other, hidden_size=config["args"]["hidden_size"],
                    num_layers=config["args"]["num_layers"], timesteps=64, updates=1,
                    history=[])


DAMAGE: dict[str, tuple[Callable[[Path], None], str]] = {
    "config empty": (lambda f: (f / "config.json").write_text(""), "config.json: empty"),
    "config truncated": (lambda f: _truncate(f / "config.json"), "config.json: not valid JSON"),
    "config a list": (lambda f: (f / "config.json").write_text("[1, 2]"), "JSON object"),
    "config args wrong type": (
        lambda f: (f / "config.json").write_text(json.dumps(
            {**json.loads((f / "config.json").read_text()),
             "args": {**json.loads((f / "config.json").read_text())["args"],
                      "gamma": "high"}})), "gamma must be float"),
    "metrics truncated": (lambda f: _truncate(f / "metrics.json"), "metrics.json: not valid"),
    "metrics a number": (lambda f: (f / "metrics.json").write_text("3"), "JSON object"),
    "checkpoint empty": (lambda f: (f / CHECKPOINT).write_bytes(b""), "empty or truncated"),
    "checkpoint truncated": (lambda f: _truncate(f / CHECKPOINT), "checkpoint.safetensors"),
    "checkpoint garbage": (lambda f: (f / CHECKPOINT).write_bytes(os.urandom(4096)),
                           "checkpoint.safetensors"),
    "checkpoint missing": (lambda f: (f / CHECKPOINT).unlink(), "no such file"),
    "checkpoint of another fence": (_other_fence, "another fence"),
    "not a folder": (lambda f: (shutil.rmtree(f), f.write_text("x")), "not a folder"),
}


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_resume_of_a_damaged_folder_is_one_line_and_writes_nothing(
        damage: str, run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = _copy(run_dir, tmp_path)
    hurt, needle = DAMAGE[damage]
    hurt(folder)
    before = _snapshot(folder) if folder.is_dir() else None
    with pytest.raises(SystemExit) as stop:
        main(["--resume", str(folder), "--total-timesteps", "256"])
    _one_line_exit_2(int(stop.value.code or 0), capsys.readouterr().err, "train.py", needle)
    assert (_snapshot(folder) if folder.is_dir() else None) == before


@pytest.mark.parametrize("damage", ["config empty", "config truncated", "config a list",
                                    "metrics truncated", "not a folder"])
def test_evaluate_of_a_damaged_folder_is_one_line(damage: str, run_dir: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    folder = _copy(run_dir, tmp_path)
    hurt, needle = DAMAGE[damage]
    hurt(folder)
    code = cli.main(["evaluate", str(folder), "--quiet"])
    _one_line_exit_2(code, capsys.readouterr().err, "fence-patrol", needle)


def test_read_config_checks_the_section(tmp_path: Path) -> None:
    (tmp_path / "config.json").write_text(json.dumps({"args": {}, "section": {"d": -1}}))
    with pytest.raises(ParameterError, match="bad section") as err:
        read_config(tmp_path)
    assert err.value.parameter == "run_dir"


# ----------------------------------------------------------------------------- nothing lost
@pytest.mark.parametrize("name", ["", ".", "..", "a/b", "../x", "/abs", ".hidden", "-x", "a\\b",
                                  "a b", "x" * 201, "a\x00b"])
def test_run_names_that_leave_the_runs_folder_are_refused(name: str) -> None:
    with pytest.raises(ParameterError) as err:
        check_run_name(name)
    assert err.value.parameter == "run_name"


def test_generated_run_folders_are_unique_when_started_together(tmp_path: Path) -> None:
    with ThreadPoolExecutor(8) as pool:
        folders = list(pool.map(lambda _: create_run_dir(tmp_path, "", "same"), range(64)))
    assert len(set(folders)) == 64
    assert all(f.is_dir() and f.parent == tmp_path.resolve() for f in folders)


def test_an_existing_run_is_never_reused_without_resume(run_dir: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    before = _snapshot(run_dir)
    with pytest.raises(SystemExit) as stop:
        main([*TINY, "--total-timesteps", "128", "--runs-dir", str(run_dir.parent),
                    "--run-name", run_dir.name])
    _one_line_exit_2(int(stop.value.code or 0), capsys.readouterr().err, "train.py",
                     "--resume")
    assert _snapshot(run_dir) == before


def test_a_runs_dir_that_is_a_file_is_refused(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(SystemExit) as stop:
        main([*TINY, "--runs-dir", str(tmp_path / "file")])
    _one_line_exit_2(int(stop.value.code or 0), capsys.readouterr().err, "train.py",
                     "--runs-dir")


def test_a_failed_start_leaves_no_run_folder(tmp_path: Path) -> None:
    def fail(info: train.UpdateInfo) -> None:
        raise RuntimeError("stop at the first report")

    args = train.parse_args([*TINY, "--total-timesteps", "128", "--runs-dir",
                             str(tmp_path / "runs")])
    with pytest.raises(RuntimeError, match="first report"):
        train.train(args, on_update=fail)
    assert list((tmp_path / "runs").iterdir()) == []


@pytest.mark.parametrize("algorithm", ["sb3-ppo", "aggregated-ppo"])
def test_ctrl_c_keeps_a_resumable_checkpoint(tmp_path: Path, algorithm: str) -> None:
    seen: list[train.UpdateInfo] = []

    def interrupt(info: train.UpdateInfo) -> None:
        seen.append(info)
        if info.update == 2:
            raise KeyboardInterrupt

    args = train.parse_args([*TINY, "--total-timesteps", "100000", "--checkpoint-every",
                             "100000", "--runs-dir", str(tmp_path / "runs"), "--run-name", "r",
                             "--algorithm", algorithm])
    with pytest.raises(train.TrainingInterrupted) as stop:
        train.train(args, on_update=interrupt)
    folder = tmp_path / "runs" / "r"
    assert stop.value.run_dir == folder.resolve() and stop.value.checkpointed
    section = FENCE.section
    checkpoint = load_checkpoint(folder / CHECKPOINT, section, build_policy(section, 32, 1),
                                 hidden_size=32, num_layers=1)
    assert checkpoint.timesteps == seen[-1].timesteps and checkpoint.updates == 2
    # SB3's Adam moments travel with the weights; the aggregated trainer restarts them
    assert bool(checkpoint.optimizer) == (algorithm == "sb3-ppo")


def test_resume_requires_overwrite_to_replace_a_report(run_dir: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    folder = _copy(run_dir, tmp_path)
    (folder / "report.md").write_text("an earlier evaluation\n")
    before = _snapshot(folder)
    with pytest.raises(SystemExit) as stop:
        main(["--resume", str(folder), "--total-timesteps", "256"])
    _one_line_exit_2(int(stop.value.code or 0), capsys.readouterr().err, "train.py",
                     "--overwrite")
    assert _snapshot(folder) == before


def test_temporaries_of_a_killed_writer_are_removed_on_the_next_start(run_dir: Path,
                                                                     tmp_path: Path) -> None:
    folder = _copy(run_dir, tmp_path)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    stale = folder / f".checkpoint.safetensors.{dead}.{'0' * 32}.tmp"
    stale.write_bytes(b"half")
    mine = folder / f".metrics.json.{os.getpid()}.{'1' * 32}.tmp"
    mine.write_bytes(b"in progress")
    assert main(["--resume", str(folder), "--total-timesteps", "160"]) == 0
    assert not stale.exists() and mine.exists()


def test_atomic_writes_fsync_the_file_and_the_folder(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    synced: list[int] = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real(fd))[1])
    files.write_text_atomic(tmp_path / "a.txt", "x")
    assert len(synced) == 2  # the temporary file, then the folder holding the rename


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except FileNotFoundError:
        return []
    return [int(word) for word in text.split()]


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads /proc")
def test_ctrl_c_of_evaluate_ends_its_pool_at_once(run_dir: Path, tmp_path: Path) -> None:
    # Before: a SIGINT to `fence-patrol evaluate` (only the parent, as `kill -INT` sends it)
    # waited in the pool's shutdown for the workers' running optimiser jobs.
    import signal
    import time

    folder = _copy(run_dir, tmp_path)
    before = _snapshot(folder)
    script = ("import signal, sys\n"
              "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
              "from fence_patrol import cli\n"
              "sys.exit(cli.main(sys.argv[1:]))\n")
    argv = ["evaluate", str(folder), "--workers", "2", "--quiet",
            "--optimize-restarts", "64", "--optimize-iterations", "4000"]
    child = subprocess.Popen([sys.executable, "-c", script, *argv], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True,
                             env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        deadline = time.monotonic() + 60
        while len(_children(child.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        workers = _children(child.pid)
        assert len(workers) >= 2, "the pool never started"
        time.sleep(3.0)  # the workers are inside their jobs
        assert child.poll() is None, "finished before the interrupt"
        sent = time.monotonic()
        child.send_signal(signal.SIGINT)
        _, err = child.communicate(timeout=60)
        stopped = time.monotonic() - sent
        deadline = time.monotonic() + 10
        while not all(process_gone(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert all(process_gone(pid) for pid in workers), "pool workers outlived the command"
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == 130, err
    assert err.strip().startswith("fence-patrol: error: interrupted"), err
    assert "Traceback" not in err
    assert stopped < 5.0, f"took {stopped:.1f} s to stop"  # the jobs take far longer
    assert _snapshot(folder) == before  # nothing of the evaluation was written
