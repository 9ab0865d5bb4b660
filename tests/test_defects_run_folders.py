"""Issue 37's run-folder defects (items 3, 4, 5, 10, 11 and 13), each shown by a test that
failed before its fix.

One tiny SB3 run folder is trained once for the module (128 robot-steps, a few seconds);
tests that change a folder work on a copy of it.
"""

from __future__ import annotations

import json
import os
import pickle
import struct
import uuid
from pathlib import Path

import pytest
from test_run_folders import SECTION, TINY, _copy, tiny_run

import train
from agents.learned import (
    POLICY_FORMAT,
    file_format,
    read_safetensors,
    safetensors_bytes,
)
from agents.runs import CHECKPOINT, LOCK, MODEL, check_network_fits, check_no_links
from analytic import files
from analytic.errors import ParameterError


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_run(tmp_path_factory)


def _resume_refused(folder: Path, capsys: pytest.CaptureFixture[str], dry_run: bool) -> str:
    """``train.py --resume FOLDER`` (with ``--dry-run`` or not): exit 2 and one line, returned."""
    with pytest.raises(SystemExit) as stop:
        train.main(["--resume", str(folder), "--total-timesteps", "256",
                    *(["--dry-run"] if dry_run else [])])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and err.count("\n") == 1, err
    return err


def _snapshot(folder: Path) -> dict[str, tuple[bytes, int]]:
    """Every file's bytes and mtime, the lock file included (a dry run writes nothing)."""
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"",
                                         p.lstat().st_mtime_ns)
            for p in sorted(folder.rglob("*"))}


# ----------------------------------------------------------------------------- item 5
def _with_header_length_byte(data: bytes, first: int) -> bytes:
    """``data`` (a safetensors file) with its header padded by spaces (the format allows
    trailing spaces) so that the header length's first, least significant, byte is ``first``.
    """
    (length,) = struct.unpack("<Q", data[:8])
    header = data[8:8 + length].rstrip(b" ")
    padded = len(header) + (first - len(header)) % 256
    return struct.pack("<Q", padded) + header + b" " * (padded - len(header)) + data[8 + length:]


def test_a_safetensors_file_is_read_whatever_the_first_byte_of_its_header_length(
        tmp_path: Path) -> None:
    """Before: a header length whose first byte was 0x80 was refused as a pickle."""
    import torch

    data = safetensors_bytes({"w": torch.arange(3.0)}, {"format": POLICY_FORMAT})
    path = tmp_path / "model.safetensors"
    for first in range(256):
        path.write_bytes(_with_header_length_byte(data, first))
        assert path.read_bytes()[0] == first
        assert file_format(path.read_bytes()) == "safetensors", first
        tensors, metadata = read_safetensors(path, POLICY_FORMAT)
        assert tensors["w"].tolist() == [0.0, 1.0, 2.0] and metadata["format"] == POLICY_FORMAT


def test_the_network_size_check_reads_a_header_length_starting_with_0x80(
        tmp_path: Path) -> None:
    """Before: check_network_fits skipped such a file as a pickle (no size check)."""
    import torch

    data = safetensors_bytes({"w": torch.zeros(1)}, {"format": POLICY_FORMAT})
    path = tmp_path / CHECKPOINT
    path.write_bytes(_with_header_length_byte(data, 0x80))
    with pytest.raises(ParameterError, match="cannot hold the 1 x 64 network"):
        check_network_fits(path, SECTION, 64, 1)


@pytest.mark.parametrize("protocol", range(2, pickle.HIGHEST_PROTOCOL + 1))
def test_a_pickle_is_still_refused_as_a_pickle(tmp_path: Path, protocol: int) -> None:
    path = tmp_path / MODEL
    path.write_bytes(pickle.dumps({"w": list(range(100))}, protocol=protocol))
    assert file_format(path.read_bytes()) == "pickle"
    with pytest.raises(ParameterError, match="a pickle"):
        read_safetensors(path, POLICY_FORMAT)


def test_a_zip_is_refused_as_a_zip(tmp_path: Path) -> None:
    path = tmp_path / "model.bin"
    path.write_bytes(b"PK\x03\x04" + bytes(100))
    assert file_format(path.read_bytes()) == "zip"
    with pytest.raises(ParameterError, match="a zip archive"):
        read_safetensors(path, POLICY_FORMAT)


# ----------------------------------------------------------------------------- item 11
def _temporary(folder: Path, pid: int | str) -> Path:
    path = folder / f".metrics.json.{pid}.{uuid.uuid4().hex}.tmp"
    path.write_text("left by someone")
    return path


@pytest.mark.parametrize("pid", ["99999999999999999999", 4294967296, 2**63, 0])
def test_a_temporary_with_an_impossible_pid_is_left_alone(tmp_path: Path,
                                                          pid: int | str) -> None:
    """Before: OverflowError from os.kill for a huge pid; pid 0 counted as alive (and a
    temporary that no process of ours can have written is not ours to remove)."""
    path = _temporary(tmp_path, pid)
    assert files.remove_stale_temporaries(tmp_path) == []
    assert path.read_text() == "left by someone"


def test_a_stale_temporary_of_a_finished_process_is_still_removed(tmp_path: Path) -> None:
    import subprocess
    import sys

    child = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                           capture_output=True, text=True, check=True)
    path = _temporary(tmp_path, int(child.stdout))
    assert files.remove_stale_temporaries(tmp_path) == [path]


def test_evaluate_resume_and_dry_run_ignore_a_temporary_with_an_overflowing_pid(
        run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from agents.evaluation import open_run
    from agents.runs import lock_run_dir, unlock_run_dir

    folder = _copy(run_dir, tmp_path)
    stray = _temporary(folder, "99999999999999999999")
    huge = _temporary(folder, 4294967296)
    assert train.main(["--resume", str(folder), "--total-timesteps", "256", "--dry-run"]) == 0
    assert train.main(["--resume", str(folder), "--total-timesteps", "256"]) == 0
    # what fence-patrol evaluate does before its work: lock (which cleans) and open the run
    lock_run_dir(folder, "fence-patrol evaluate")
    try:
        assert open_run(folder).config["args"]["num_segments"] == 8
    finally:
        unlock_run_dir(folder)
    assert stray.read_text() == huge.read_text() == "left by someone"
    capsys.readouterr()


# ----------------------------------------------------------------------------- item 4
def test_reaching_the_link_scan_limit_is_a_refusal(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """Before: the scan stopped at its limit and reported no links."""
    for index in range(12):
        (tmp_path / f"f{index}").write_text("x")
    (tmp_path / "zz_link").symlink_to(tmp_path / "f0")
    monkeypatch.setattr(files, "MAX_SCAN_ENTRIES", 5)
    with pytest.raises(files.FileLimitError, match="more than 5 entries"):
        files.links_in(tmp_path)
    with pytest.raises(ParameterError, match="more than 5 entries"):
        check_no_links(tmp_path)
    monkeypatch.setattr(files, "MAX_SCAN_ENTRIES", 13)
    assert files.links_in(tmp_path) == [tmp_path / "zz_link"]  # 13 entries: within the limit


# ----------------------------------------------------------------------------- item 3
def _write_journal(folder: Path, renames: list[list[str]], removals: list[str]) -> None:
    (folder / files.JOURNAL).write_text(json.dumps(
        {"format": "fence-patrol-update/1", "renames": renames, "removals": removals}))


def _dead_pid() -> int:
    import subprocess
    import sys

    child = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                           capture_output=True, text=True, check=True)
    return int(child.stdout)


def test_a_journal_removing_the_runs_own_files_is_refused_and_changes_nothing(
        run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Before: ``--resume RUN --dry-run`` replayed it and deleted the checkpoint and config."""
    folder = _copy(run_dir, tmp_path)
    _write_journal(folder, [], [CHECKPOINT, "config.json", MODEL])
    before = _snapshot(folder)
    for dry_run in (True, False):
        err = _resume_refused(folder, capsys, dry_run)
        assert f"names {CHECKPOINT!r} for removal" in err and files.JOURNAL in err, err
        if dry_run:  # the real run creates the lock file it takes; a dry run writes nothing
            assert _snapshot(folder) == before
    assert (folder / CHECKPOINT).read_bytes() == before[CHECKPOINT][0]
    assert (folder / "config.json").read_bytes() == before["config.json"][0]


def test_a_journal_renaming_a_temporary_onto_another_file_is_refused(tmp_path: Path) -> None:
    staged = f".report.md.{_dead_pid()}.{uuid.uuid4().hex}.tmp"
    (tmp_path / staged).write_text("forged")
    (tmp_path / "config.json").write_text("keep")
    _write_journal(tmp_path, [[staged, "config.json"]], [])
    with pytest.raises(ValueError, match="not of a temporary file onto its own target"):
        files.finish_interrupted_update(tmp_path)
    assert (tmp_path / "config.json").read_text() == "keep"


def test_a_journal_of_this_project_is_still_replayed(tmp_path: Path) -> None:
    """Renames of its temporaries, removals of the listed names and temporaries."""
    staged = f".metrics.json.{_dead_pid()}.{uuid.uuid4().hex}.tmp"
    leftover = f".model.safetensors.{_dead_pid()}.{uuid.uuid4().hex}.tmp"
    for name, text in ((staged, "new"), ("metrics.json", "old"), ("report.md", "old report"),
                       (leftover, "x")):
        (tmp_path / name).write_text(text)
    _write_journal(tmp_path, [[staged, "metrics.json"]], ["report.md", leftover])
    assert files.finish_interrupted_update(tmp_path, ("report.md", "report.html"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]
    assert (tmp_path / "metrics.json").read_text() == "new"


def test_a_dry_run_writes_nothing(run_dir: Path, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    """Before: a dry run rewrote the lock file, removed stale temporaries and replayed the
    journal of an interrupted update. Every file's bytes and mtime are compared."""
    folder = _copy(run_dir, tmp_path)
    (folder / LOCK).write_text("a note of an earlier writer\n")
    stale = _temporary(folder, _dead_pid())
    staged = f".metrics.json.{_dead_pid()}.{uuid.uuid4().hex}.tmp"
    (folder / staged).write_bytes((folder / "metrics.json").read_bytes())
    _write_journal(folder, [[staged, "metrics.json"]], ["report.md"])
    before = _snapshot(folder)
    assert {LOCK, stale.name, staged, files.JOURNAL} <= set(before)
    assert train.main(["--resume", str(folder), "--total-timesteps", "256", "--dry-run"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["total_timesteps"] == 256
    assert _snapshot(folder) == before
    # the real run still finishes the update and cleans up
    assert train.main(["--resume", str(folder), "--total-timesteps", "256"]) == 0
    assert not stale.exists() and not (folder / staged).exists()
    assert not (folder / files.JOURNAL).exists()
    capsys.readouterr()


def test_a_dry_run_refuses_a_folder_another_writer_holds(run_dir: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    import fcntl

    folder = _copy(run_dir, tmp_path)
    (folder / LOCK).write_text('{"pid": 1, "host": "h", "command": "the first", '
                               '"since": "now"}\n')
    fd = os.open(folder / LOCK, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as another writer's lock_run_dir
        before = _snapshot(folder)
        with pytest.raises(SystemExit) as stop:
            train.main(["--resume", str(folder), "--dry-run"])
        assert stop.value.code == 2
        assert "in use by another writer (pid 1 on host h, the first" in capsys.readouterr().err
        assert _snapshot(folder) == before
    finally:
        os.close(fd)


# ----------------------------------------------------------------------------- item 13
#: a coupled fence small enough for a few seconds of MAPPO (k=2, overlap 1)
COUPLED = ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "4",
           "--num-fences", "4", "--n-steps", "8", "--batch-size", "32",
           "--n-epochs", "1", "--hidden-size", "8", "--no-progress-bar", "--seed", "2",
           "--no-evaluate", "--overlap", "1"]


@pytest.fixture(scope="module")
def mappo_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("torchrl")
    runs = tmp_path_factory.mktemp("marl")
    assert train.main([*COUPLED, "--algorithm", "mappo", "--observe", "own",
                       "--total-timesteps", "128", "--runs-dir", str(runs),
                       "--run-name", "mappo"]) == 0
    return runs / "mappo"


def _edit_marl_checkpoint(folder: Path, **changes: str) -> Path:
    from agents.training.marl import MARL_CHECKPOINT, MARL_CHECKPOINT_FORMAT

    path = folder / MARL_CHECKPOINT
    tensors, meta = read_safetensors(path, MARL_CHECKPOINT_FORMAT)
    path.write_bytes(safetensors_bytes(tensors, {**meta, **changes}))
    return path


def _history_point(**values: object) -> str:
    return json.dumps([{"update": 1, "timesteps": 64, "exact_value": 0.5, **values}])


MARL_DAMAGE: dict[str, tuple[dict[str, str], str]] = {
    "history nested 200,000 deep": ({"history": "[" * 200_000 + "]" * 200_000},
                                    "'history' metadata is nested more than 8 levels deep"),
    "NaN in the history": ({"history": _history_point(exact_value=float("nan"))},
                           "'history' metadata is not strict JSON"),
    "a string in the history": ({"history": _history_point(exact_value="high")},
                                "history[0]['exact_value'] must be a number"),
    "negative iterations": ({"iterations": "-3"}, "iterations must be a count >= 0"),
    "param_groups nested deep": ({"param_groups": "[" * 5000 + "]" * 5000},
                                 "'param_groups' metadata is nested"),
    "param_groups without params": ({"param_groups": json.dumps([{"lr": 0.001}])},
                                    "bad 'param_groups' metadata"),
}


@pytest.mark.parametrize("damage", sorted(MARL_DAMAGE))
def test_a_damaged_marl_checkpoint_is_refused_by_the_dry_run_naming_the_file(
        mappo_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        damage: str) -> None:
    """Before: RecursionError (deep nesting), or NaN / negative iterations passed --dry-run
    and failed once the whole budget had trained."""
    folder = _copy(mappo_run, tmp_path)
    changes, needle = MARL_DAMAGE[damage]
    path = _edit_marl_checkpoint(folder, **changes)
    before = _snapshot(folder)
    for dry_run in (True, False):
        err = _resume_refused(folder, capsys, dry_run)
        assert str(path) in err and needle in err, err
    # the lock file records each writer that tried (a MARL run folder has one since its
    # trainer uses the run lifecycle's lock, as the others do)
    assert all(_snapshot(folder)[name] == before[name] for name in before if name != LOCK)


def test_a_marl_checkpoint_whose_tensors_do_not_fit_is_refused(
        mappo_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import torch

    from agents.training.marl import MARL_CHECKPOINT, MARL_CHECKPOINT_FORMAT

    folder = _copy(mappo_run, tmp_path)
    path = folder / MARL_CHECKPOINT
    tensors, meta = read_safetensors(path, MARL_CHECKPOINT_FORMAT)
    name = next(k for k in tensors if k.startswith("actor."))
    tensors[name] = torch.zeros(3, 3)
    path.write_bytes(safetensors_bytes(tensors, meta))
    with pytest.raises(SystemExit):
        train.main(["--resume", str(folder), "--dry-run"])
    err = capsys.readouterr().err
    assert f"{path} (actor): tensor {name[len('actor.'):]!r} has shape (3, 3)" in err, err


def test_an_intact_marl_checkpoint_still_resumes(mappo_run: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    folder = _copy(mappo_run, tmp_path)
    assert train.main(["--resume", str(folder), "--total-timesteps", "256"]) == 0
    metrics = json.loads((folder / "metrics.json").read_text())
    assert [p["update"] for p in metrics["training"]["history"]] == [1, 2, 3, 4]
    capsys.readouterr()


# ----------------------------------------------------------------------------- item 10
@pytest.fixture
def quick_references(monkeypatch: pytest.MonkeyPatch) -> dict[str, float | None]:
    """The team optimisers' references, fixed (they take 20-30 s on a loaded machine): these
    tests check that evaluate measures the run's own team and writes the team report, not
    the optimisers (tests/test_team_optimize.py checks those)."""
    import agents.evaluation

    refs: dict[str, float | None] = {"independent": 0.5, "coordinated": 0.55, "joint": 0.6}
    monkeypatch.setattr(agents.evaluation, "team_references", lambda *a, **k: dict(refs))
    return refs


def _evaluate(folder: Path, *extra: str) -> int:
    from fence_patrol import cli

    return cli.main(["evaluate", str(folder), "--quiet", *extra])


@pytest.mark.usefixtures("quick_references")
def test_evaluate_reads_a_mappo_run_as_a_team(mappo_run: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """Before: "has no model.safetensors (training not finished? ...)"."""
    folder = _copy(mappo_run, tmp_path)
    assert _evaluate(folder) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    metrics = json.loads((folder / "metrics.json").read_text())
    team = metrics["team_evaluation"]
    # the learned values are the team's exact scores the trainer stored for the same actor
    assert team["learned"] == pytest.approx(metrics["team_scores"]["exact"], abs=1e-9)
    assert team["algorithm"] == "mappo" and team["model"]["territories"] == [[0, 4], [3, 7]]
    assert "# Team evaluation: copy" in (folder / "report.md").read_text()
    assert "of the best independent optimum" in out
    # evaluated once: a second evaluation is refused without --overwrite, changing nothing
    before = _snapshot(folder)
    assert _evaluate(folder) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert _evaluate(folder, "--overwrite", "--mc-fences", "4") == 2  # named as the section's
    assert "--mc-fences applies to the section evaluation" in capsys.readouterr().err
    assert {k: v for k, v in _snapshot(folder).items() if k != LOCK} == \
        {k: v for k, v in before.items() if k != LOCK}  # the lock file records each writer


@pytest.mark.usefixtures("quick_references")
def test_evaluate_reads_an_sb3_run_on_a_coupled_fence_as_a_team(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Before: "model.safetensors: trained for another fence (d=5, ...), not this one (d=4,
    ...)": the run's own model measured on the paper's section of N and k."""
    import numpy as np

    from agents.learned import LearnedPolicy
    from agents.training import patrol
    from agents.training.marl import team_scores

    flags = [*COUPLED, "--algorithm", "sb3-ppo", "--intruder-scope", "fence",
             "--reward-mode", "team", "--runs-dir", str(tmp_path), "--run-name", "sb3",
             "--total-timesteps", "128"]
    assert train.main(flags) == 0
    folder = tmp_path / "sb3"
    assert _evaluate(folder) == 0, capsys.readouterr().err
    team = json.loads((folder / "metrics.json").read_text())["team_evaluation"]
    model = patrol._fence(patrol.parse_args(flags))
    table = LearnedPolicy.load(folder / MODEL, model.robot_section(0)).straight_table()
    assert team["learned"] == pytest.approx(team_scores(model, [np.asarray(table)] * 2),
                                            abs=1e-12)
    assert team["algorithm"] == "sb3-ppo" and team["observe"] == "own"
    assert (folder / "report.html").is_file()
    capsys.readouterr()


@pytest.mark.parametrize(("flags", "kind"), [
    (["--algorithm", "sb3-ppo"], "section"),
    (["--algorithm", "aggregated-ppo"], "section"),
    (["--algorithm", "ippo"], "team"),
    (["--algorithm", "mappo"], "team"),
    (["--algorithm", "sb3-ppo", "--overlap", "1", "--intruder-scope", "fence",
      "--reward-mode", "team"], "team"),
    (["--algorithm", "mappo", "--territories", "0-3,2-7"], "team"),
])
def test_every_kind_of_run_folder_has_its_evaluation(flags: list[str], kind: str) -> None:
    """What each trainer's config.json is evaluated as (the paper's section, or a team)."""
    import dataclasses

    from agents.runs import run_kind
    from agents.training import patrol

    args = patrol.parse_args([*TINY[:8], *flags])
    assert run_kind({"args": dataclasses.asdict(args)}) == kind


@pytest.mark.slow  # trains a team-observing IPPO run (about 20 s on a loaded machine)
@pytest.mark.usefixtures("quick_references")
def test_evaluate_reads_a_team_observing_ippo_run_on_the_papers_fence(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A joint policy (every robot sees the team) on equal sections: scored on the joint
    chain, as its trainer scored it."""
    pytest.importorskip("torchrl")
    flags = [*COUPLED[:-2], "--algorithm", "ippo", "--observe", "team", "--runs-dir",
             str(tmp_path), "--run-name", "ippo", "--total-timesteps", "128"]
    assert train.main(flags) == 0
    folder = tmp_path / "ippo"
    assert _evaluate(folder) == 0, capsys.readouterr().err
    metrics = json.loads((folder / "metrics.json").read_text())
    team = metrics["team_evaluation"]
    assert team["observe"] == "team" and team["policies"] is None
    assert team["learned"] == pytest.approx(metrics["team_scores"]["exact"], abs=1e-9)
    assert team["coordination"]["independent"] == 0.5  # the references it was handed
    capsys.readouterr()


def test_a_config_naming_an_unknown_intruder_is_refused(run_dir: Path, tmp_path: Path) -> None:
    """Before: evaluate wrote a report for the intruder 'x' (found by test_run_folders'
    random corruptions)."""
    from agents.runs import read_config

    folder = _copy(run_dir, tmp_path)
    config = json.loads((folder / "config.json").read_text())
    config["args"]["intruder"] = "x"
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(ParameterError, match="intruder must be one of"):
        read_config(folder)


def test_a_marl_config_with_an_unknown_setting_is_one_line() -> None:
    from agents.runs import run_kind

    with pytest.raises(ParameterError, match="bad settings of this mappo run"):
        run_kind({"args": {"algorithm": "mappo", "bogus": 1}})
    assert run_kind({"args": {"algorithm": "sb3-ppo", "bogus": 1}}) == "section"
