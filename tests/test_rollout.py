"""``fence-patrol rollout RUN_DIR``: the animation, the still and the trace of a trained team.

One tiny SB3 run (128 robot-steps, :func:`test_run_folders.tiny_run`) and one tiny MAPPO run
(team observations on an overlapping fence) are trained once per module; every test writes
into its own ``tmp_path``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from test_run_folders import tiny_run

from agents.training import patrol
from fence_patrol import cli
from fence_patrol.reports.rollout import GIF, PNG, TRACE

MAPPO = ["--num-segments", "6", "--num-robots", "2", "--penetration-time", "3",
         "--algorithm", "mappo", "--observe", "team", "--overlap", "1", "--num-fences", "2",
         "--n-steps", "4", "--batch-size", "8", "--n-epochs", "1", "--hidden-size", "4",
         "--total-timesteps", "16", "--no-progress-bar", "--no-evaluate", "--seed", "1"]


@pytest.fixture(scope="module")
def sb3_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_run(tmp_path_factory)


@pytest.fixture(scope="module")
def mappo_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("torchrl", minversion="0.15")
    root = tmp_path_factory.mktemp("marl")
    result = patrol.train(patrol.parse_args([*MAPPO, "--runs-dir", str(root),
                                             "--run-name", "mappo"]))
    return Path(result.run_dir)


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(["rollout", *argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _parse(line: str) -> tuple[list[tuple[int, str]], list[list[int]]]:
    """(robot segment and heading character per robot, [arrived, detected, penetrated])."""
    robots_part, rest = line.split(" robots ")[1].split(" arrived ")
    robots = [(int(item.split(":")[1][:-1]), item[-1]) for item in robots_part.split()]
    lists = [rest.split(" detected ")[0], *rest.split(" detected ")[1].split(" penetrated ")]
    return robots, [[int(v) for v in part.strip("[]").split(",") if v] for part in lists]


def _check_trace(lines: list[str], territories: tuple[tuple[int, int], ...],
                 penetration_time: int) -> None:
    """What any trace of the fence must satisfy: robots in their territories moving at most
    one segment a step, and every intruder that ends had arrived at its segment within the
    penetration time."""
    arrivals: list[tuple[int, int]] = []
    previous: list[tuple[int, str]] | None = None
    for t, line in enumerate(lines):
        robots, (arrived, detected, penetrated) = _parse(line)
        arrivals += [(t, seg) for seg in arrived]
        for (seg, char), (low, high) in zip(robots, territories, strict=True):
            assert low <= seg <= high and char in "<>{}", line
        if previous is not None:
            assert all(abs(a[0] - b[0]) <= 1 for a, b in zip(robots, previous, strict=True))
        previous = robots
        for seg in detected + penetrated:
            assert any(seg == s and t - penetration_time < a <= t for a, s in arrivals), line
        for seg in penetrated:  # a penetration ends exactly t steps after its arrival
            assert (t - penetration_time + 1, seg) in arrivals, line


def test_gif_has_a_frame_per_time_and_the_trace_a_line(
        sb3_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "roll"
    code, stdout, err = _cli(capsys, str(sb3_run), "--out", str(out), "--steps", "12",
                             "--seed", "5", "--fps", "5")
    assert code == 0, err
    with Image.open(out / GIF) as gif:
        assert getattr(gif, "n_frames", 1) == 13  # the start, then every step
        assert gif.info["duration"] == 200  # 5 frames per second (GIF: in 10 ms units)
    with Image.open(out / PNG) as png:
        assert png.size[0] >= 480
    lines = (out / TRACE).read_text().splitlines()
    assert len(lines) == 13
    assert [line.split()[0] for line in lines] == [f"t={t}" for t in range(13)]
    assert all(" robots 0:" in line and " 1:" in line and " arrived [" in line
               and " detected [" in line and " penetrated [" in line for line in lines)
    _check_trace(lines, territories=((0, 3), (4, 7)), penetration_time=5)
    assert any(_parse(line)[1][2] for line in lines)  # seed 5: penetrations were checked too
    assert "wrote" in stdout and str(out / GIF) in stdout
    # nothing else was left in the folder (no temporaries), and the run folder is untouched
    assert sorted(p.name for p in out.iterdir()) == sorted([GIF, PNG, TRACE])
    assert not (sb3_run / "rollout").exists()


def test_trace_is_the_same_for_a_seed_and_differs_across_seeds(
        sb3_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    traces = []
    for name, seed in (("a", "3"), ("b", "3"), ("c", "4")):
        assert _cli(capsys, str(sb3_run), "--out", str(tmp_path / name), "--steps", "20",
                    "--seed", seed)[0] == 0
        traces.append((tmp_path / name / TRACE).read_text())
    assert traces[0] == traces[1]
    assert traces[0] != traces[2]  # 20 steps of arrivals: two seeds agreeing is negligible


def test_default_out_is_in_the_run_folder_and_overwrite_is_asked(
        sb3_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    shutil.copytree(sb3_run, run)
    assert _cli(capsys, str(run), "--steps", "3")[0] == 0
    first = (run / "rollout" / TRACE).read_text()
    assert len(first.splitlines()) == 4
    code, _, err = _cli(capsys, str(run), "--steps", "5")
    assert code == 2
    assert err.startswith("fence-patrol: error: argument --overwrite: ") and err.count("\n") == 1
    assert (run / "rollout" / TRACE).read_text() == first  # refused before any work
    assert _cli(capsys, str(run), "--steps", "5", "--overwrite")[0] == 0
    assert len((run / "rollout" / TRACE).read_text().splitlines()) == 6


@pytest.mark.parametrize(("flags", "flag"), [
    (["--steps", "0"], "--steps"),
    (["--steps", "2001"], "--steps"),
    (["--steps", "1.5"], "--steps"),
    (["--seed", "-1"], "--seed"),
    (["--fps", "0"], "--fps"),
    (["--fps", "51"], "--fps"),
])
def test_bad_flags_are_one_line_naming_the_flag(
        sb3_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        flags: list[str], flag: str) -> None:
    code, _, err = _cli(capsys, str(sb3_run), "--out", str(tmp_path / "o"), *flags)
    assert code == 2
    assert err.startswith(f"fence-patrol: error: argument {flag}: ") and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_bad_run_folder_and_out_are_one_line(
        sb3_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _cli(capsys, str(tmp_path / "missing"), "--out", str(tmp_path / "o"))
    assert code == 2 and err.count("\n") == 1 and "run_dir" in err
    a_file = tmp_path / "a_file"
    a_file.write_text("mine\n")
    code, _, err = _cli(capsys, str(sb3_run), "--out", str(a_file))
    assert code == 2
    assert err.startswith("fence-patrol: error: argument --out: ") and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_a_pickle_is_never_opened(sb3_run: Path, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    shutil.copytree(sb3_run, run)
    (run / "model.safetensors").unlink()
    (run / "model.zip").write_bytes(b"not opened")
    code, _, err = _cli(capsys, str(run), "--out", str(tmp_path / "o"))
    assert code == 2 and err.count("\n") == 1
    assert not (tmp_path / "o").exists()  # nothing written when the team cannot be loaded


def test_mappo_team_rolls_out(mappo_run: Path, tmp_path: Path,
                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "m"
    code, _, err = _cli(capsys, str(mappo_run), "--out", str(out), "--steps", "6")
    assert code == 0, err
    with Image.open(out / GIF) as gif:
        assert getattr(gif, "n_frames", 1) == 7
    lines = (out / TRACE).read_text().splitlines()
    assert len(lines) == 7
    # overlapping territories 0-3 and 2-5: every robot stays in its own
    _check_trace(lines, territories=((0, 3), (2, 5)), penetration_time=3)


def test_still_section_reads_only_a_plain_png(sb3_run: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    from fence_patrol.reports.common import html_page
    from fence_patrol.reports.rollout import still_section

    run = tmp_path / "run"
    shutil.copytree(sb3_run, run)
    assert still_section(run) == ([], {})  # no rollout yet: the report is unchanged
    assert _cli(capsys, str(run), "--steps", "2")[0] == 0
    lines, images = still_section(run)
    assert "![the team on the fence](rollout/rollout.png)" in lines
    assert images == {"rollout/rollout.png": (run / "rollout" / PNG).read_bytes()}
    page = html_page("x", "\n".join(lines), images)
    assert 'src="data:image/png;base64,' in page and 'src="rollout/' not in page
    (run / "rollout" / PNG).write_bytes(b"GIF89a not a png")
    assert still_section(run) == ([], {})
    (run / "rollout" / PNG).unlink()
    (run / "rollout" / PNG).symlink_to(sb3_run / "config.json")
    assert still_section(run) == ([], {})  # a link is never followed into a report


def test_team_report_embeds_the_still(mappo_run: Path, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    shutil.copytree(mappo_run, run)
    assert _cli(capsys, str(run), "--steps", "3")[0] == 0
    assert cli.main(["evaluate", str(run), "--overwrite", "--quiet"]) == 0
    assert "![the team on the fence](rollout/rollout.png)" in (run / "report.md").read_text()
    html = (run / "report.html").read_text()
    assert 'src="rollout/' not in html and html.count("data:image/png;base64,") >= 2


def test_frames_over_the_memory_budget_are_refused_before_the_play(
        sb3_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    from fence_patrol.reports import rollout

    # the tiny fence's frames are 480 x 150 pixels: a budget of 10 of them
    monkeypatch.setattr(rollout, "MAX_FRAME_BYTES", 10 * 480 * 150)
    code, _, err = _cli(capsys, str(sb3_run), "--out", str(tmp_path / "o"), "--steps", "10")
    assert code == 2
    assert err.startswith("fence-patrol: error: argument --steps: ") and err.count("\n") == 1
    assert "at most 9 steps here" in err
    assert not (tmp_path / "o").exists()
    assert _cli(capsys, str(sb3_run), "--out", str(tmp_path / "o"), "--steps", "9")[0] == 0


def test_the_longest_rollout_fits_the_frame_budget_on_any_fence() -> None:
    from fence_patrol.reports import rollout

    for segments in (1, 8, 24, 25, 50, 400):
        fig, _, _ = rollout._figure(np.zeros((64, 24 * segments, 3), dtype=np.uint8))
        assert (rollout.MAX_STEPS + 1) * rollout._frame_pixels(fig) <= rollout.MAX_FRAME_BYTES


def test_mp4_needs_ffmpeg(sb3_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                          monkeypatch: pytest.MonkeyPatch) -> None:
    from fence_patrol.reports import rollout

    if rollout.ffmpeg_available():  # where ffmpeg is installed, the MP4 is written too
        assert _cli(capsys, str(sb3_run), "--out", str(tmp_path / "v"), "--steps", "3",
                    "--mp4")[0] == 0
        assert (tmp_path / "v" / rollout.MP4).stat().st_size > 0
    monkeypatch.setattr(rollout, "ffmpeg_available", lambda: False)
    code, _, err = _cli(capsys, str(sb3_run), "--out", str(tmp_path / "o"), "--mp4")
    assert code == 2
    assert err.startswith("fence-patrol: error: argument --mp4: ") and err.count("\n") == 1
    assert not (tmp_path / "o").exists()
