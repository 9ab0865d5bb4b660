"""Sweeps on Ray Tune: trial planning, one trial without Ray, a tiny local sweep (2 CPUs), Ctrl-C
during Ray's start, and (slow) a two-node cluster, a killed sweep resumed and Ctrl-C of running
trials with the same command resuming.

Every test that starts Ray points HOME at an empty folder and checks it is still empty at the
end: nothing of Ray, Tune or the trainer may be written under the home folder.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import pytest
from conftest import process_gone

from analytic.errors import ParameterError
from fence_patrol.experiments import scenarios as sc
from fence_patrol.experiments import sweep
from fence_patrol.reports import sweep as report_sweep

ROOT = Path(__file__).resolve().parents[1]


def _home_files(home: Path) -> list[str]:
    return sorted(str(p.relative_to(home)) for p in home.rglob("*"))


def test_plan_trials() -> None:
    suite = sc.parse_scenarios("default,figure4")
    trials = sweep.plan_trials(suite, None, [0, 1])
    # figure4 has no timed intruder (its strong optimum is 0)
    assert len(trials) == 2 * 3 + 2 * 2
    assert trials[0].name == "default__random__0"
    only = sweep.plan_trials(suite, ["full_knowledge_timed"], [3])
    assert [t.name for t in only] == ["default__full_knowledge_timed__3"]
    with pytest.raises(ParameterError) as err:
        sweep.plan_trials(suite, ["nobody"], [0])
    assert err.value.parameter == "intruders"
    with pytest.raises(ParameterError) as err:
        sweep.plan_trials(suite, None, [0, 0])
    assert err.value.parameter == "seeds"
    with pytest.raises(ParameterError):
        sweep.plan_trials(sc.parse_scenarios("figure4"), ["full_knowledge_timed"], [0])


def test_one_trial_without_ray_is_skipped_when_done(tmp_path: Path) -> None:
    settings = sweep.SweepSettings(out=str(tmp_path), total_timesteps=3000, trainer="toy")
    config = {"scenario": "d4", "intruder": "random", "seed": 0}
    record = sweep.run_trial(config, settings)
    run_dir = tmp_path / "runs" / "d4__random__0"
    assert Path(record["run_dir"]) == run_dir and run_dir.is_absolute()
    assert json.loads((run_dir / "trial.json").read_text())["learned_value"] == \
        record["learned_value"]
    curve = sweep.read_curve(run_dir)
    assert [p["timesteps"] for p in curve] == [1000, 2000, 3000]
    assert curve[-1]["exact_value"] == record["learned_value"]
    stamp = (run_dir / "trial.json").stat().st_mtime_ns
    again = sweep.run_trial(config, settings)
    assert again == record and (run_dir / "trial.json").stat().st_mtime_ns == stamp
    # another budget is another trial: not taken for done
    other = sweep.SweepSettings(out=str(tmp_path), total_timesteps=4000, trainer="toy")
    assert sweep.finished_result(run_dir, other) is None


def test_a_patience_rule_trains_and_scores_the_patient_intruder(tmp_path: Path) -> None:
    """``--patience 4d`` (issue 25): a timed trial trains with H = 4 d of its scenario, is scored
    by ``patient`` at that H against the best policy found for it, and a finished trial at
    another patience is not taken for done."""
    from analytic.objectives import policy_value

    settings = sweep.SweepSettings(out=str(tmp_path), total_timesteps=2000, trainer="toy",
                                   patience="4d")
    config = {"scenario": "d4", "intruder": "full_knowledge_timed", "seed": 0}
    record = sweep.run_trial(config, settings)
    assert record["patience"] == 16 and record["objective"] == "patient (H=16)"
    # the toy's last constant p is 0.9; its value is the patient objective at H = 16
    section = sc.get_scenario("d4").section
    assert section.d == 4
    assert record["learned_value"] == pytest.approx(
        policy_value(section.d, section.t, section.tau, section.p_d, 0.9, "patient",
                     patience=16), abs=1e-12)
    run_dir = tmp_path / "runs" / "d4__full_knowledge_timed__0"
    assert sweep.finished_result(run_dir, settings) is not None
    for other in ("", "d"):
        assert sweep.finished_result(run_dir, sweep.SweepSettings(
            out=str(tmp_path), total_timesteps=2000, trainer="toy", patience=other)) is None
    summary = sweep.build_summary(tmp_path, [sweep.TrialSpec("d4", "full_knowledge_timed", 0)],
                                  settings)
    entry = summary["aggregate"][0]
    refs = sc.patient_reference_values(sc.get_scenario("d4"), 16)
    assert entry["objective"] == "patient (H=16)" and entry["patience"] == 16
    assert entry["optimum_value"] == refs["optimized"]
    assert entry["median"] == pytest.approx(record["learned_value"] / refs["optimized"])
    # the best found for H is at least the strong optimum measured at H (it is a candidate)
    strong_table = sc.reference_entry(sc.get_scenario("d4"))["optimized_straight"]["strong"]
    assert refs["optimized"] >= policy_value(section.d, section.t, section.tau, section.p_d,
                                             strong_table, "patient", patience=16) - 1e-12
    assert entry["best_baseline_value"] == max(refs[p] for p in ("sweep", "findp", "opp"))
    report_sweep.write_report(tmp_path, summary)
    text = (tmp_path / "report.md").read_text()
    assert "Patience `4d`" in text and "| patient (H=16) |" in text


def test_a_run_folder_of_another_patience_is_not_resumed(tmp_path: Path) -> None:
    """A checkpoint trained against another patience is not continued for the trial (it would
    be scored against an intruder it did not train against); the same patience is."""
    from agents.runs import CHECKPOINT, CONFIG

    (tmp_path / CHECKPOINT).write_bytes(b"x")
    (tmp_path / CONFIG).write_text(json.dumps({"args": {"patience": 8}}))
    assert sweep._resumable(tmp_path, 8)
    assert not sweep._resumable(tmp_path, None) and not sweep._resumable(tmp_path, 32)
    (tmp_path / CONFIG).write_text(json.dumps({"args": {}}))  # made before --patience
    assert sweep._resumable(tmp_path, None) and not sweep._resumable(tmp_path, 8)


@pytest.mark.parametrize(("rule", "d", "patience"), [("", 8, None), ("0", 8, 0), ("16", 4, 16),
                                                     ("d", 8, 8), ("4d", 6, 24)])
def test_patience_rules(rule: str, d: int, patience: int | None) -> None:
    assert sc.resolve_patience(rule, d) == patience


@pytest.mark.parametrize("rule", ["-1", "0d", "d4", "x", "1.5", True])
def test_bad_patience_rules_name_the_argument(rule: object) -> None:
    with pytest.raises(ParameterError) as err:
        sc.check_patience_rule(rule)
    assert err.value.parameter == "patience"


def test_a_patience_needs_a_timed_trial(tmp_path: Path) -> None:
    with pytest.raises(ParameterError) as err:
        sweep.run_sweep(sc.parse_scenarios("d4"), ["random"], [0], tmp_path / "sw",
                        trainer="toy", patience="d", progress=False)
    assert err.value.parameter == "patience" and not (tmp_path / "sw").exists()


def test_report_of_a_sweep_with_unfinished_tasks(tmp_path: Path) -> None:
    # An interrupted sweep writes its report with tasks whose runs never ran (this crashed the
    # shares figure once).
    settings = sweep.SweepSettings(out=str(tmp_path), total_timesteps=2000, trainer="toy")
    sweep.run_trial({"scenario": "d4", "intruder": "random", "seed": 0}, settings)
    trials = [sweep.TrialSpec("d4", "random", 0), sweep.TrialSpec("d4", "random", 1),
              sweep.TrialSpec("default", "random", 0)]
    summary = sweep.build_summary(tmp_path, trials, settings)
    assert [r["status"] for r in summary["runs"]] == ["finished", "missing", "missing"]
    assert [(a["scenario"], a["n"]) for a in summary["aggregate"]][:2] == [("d4", 1),
                                                                         ("default", 0)]
    written = {path.name for path in report_sweep.write_report(tmp_path, summary)}
    assert {"report.md", "sweep_shares.png", "sweep_curves.png"} <= written
    assert "| default | random | 0/1 |" in (tmp_path / "report.md").read_text()



def test_report_of_a_sweep_without_a_finished_run_warns_nothing(tmp_path: Path) -> None:
    # Ctrl-C before the first trial finished: the report once printed matplotlib's "No artists
    # with labels found to put in legend" to stderr after the one-line interrupt message.
    import warnings

    settings = sweep.SweepSettings(out=str(tmp_path), total_timesteps=2000, trainer="toy")
    summary = sweep.build_summary(tmp_path, [sweep.TrialSpec("d4", "random", 0)], settings)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        written = {path.name for path in report_sweep.write_report(tmp_path, summary)}
    assert {"report.md", "sweep_profiles.png"} <= written


def _finished_trials(out: Path) -> dict[str, int]:
    """``{trial folder: mtime of its trial.json}`` of the sweep's finished trials."""
    return {p.parent.name: p.stat().st_mtime_ns for p in out.glob("runs/*/trial.json")}


def _check_resumed(out: Path, second: subprocess.CompletedProcess[str], total: int,
                   done_first: dict[str, int], home: Path) -> None:
    """The re-run of an interrupted sweep finished every trial, ran none of ``done_first``
    again, and wrote nothing under the home folder."""
    assert second.returncode == 0, second.stderr
    summary = _check_summary(out, total)
    assert sum(r["status"] == "finished" for r in summary["runs"]) == total
    for name, stamp in done_first.items():  # finished trials were not run again
        assert (out / "runs" / name / "trial.json").stat().st_mtime_ns == stamp
    assert _home_files(home) == []


def _check_summary(out: Path, expected_runs: int) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    assert summary["schema_version"] == sweep.SUMMARY_SCHEMA_VERSION
    assert summary["engine"]["name"] == "ray" and summary["engine"]["version"].startswith("2.60")
    assert len(summary["runs"]) == expected_runs
    run_keys = {"scenario", "intruder", "seed", "run_dir", "status", "section", "learned_table",
                "learned_value", "optimum_value", "share"}
    for run in summary["runs"]:
        assert run_keys <= set(run)
        assert set(run["section"]) == {"d", "t", "tau", "p_d", "topology"}
        assert Path(run["run_dir"]).is_absolute()
        assert Path(run["run_dir"]).resolve().is_relative_to(out.resolve())
        assert run["status"] == "finished"
        assert len(run["learned_table"]) == run["section"]["d"]
        assert run["share"] == pytest.approx(run["learned_value"] / run["optimum_value"])
    for entry in summary["aggregate"]:
        assert {"scenario", "intruder", "n", "mean", "median", "iqm", "ci_low",
                "ci_high"} <= set(entry)
    for name in ("report.md", "report.html", *("sweep_shares.png", "sweep_profiles.png",
                                               "sweep_curves.png")):
        assert (out / name).stat().st_size > 0
    return summary


def test_tiny_sweep_on_local_ray(tmp_path: Path, empty_home: Path) -> None:
    # Two PPO trials (train.py) of two updates each: 4 fences x 3 robots x 64 steps = 768
    # robot-steps per update.
    out = tmp_path / "sw"
    summary = sweep.run_sweep(sc.parse_scenarios("d4"), ["random", "full_knowledge"], [0], out,
                              total_timesteps=1536, num_cpus=2,
                              train_options={"num_fences": 4}, progress=False)
    _check_summary(out, 2)
    assert (out / "ray_results").is_dir() and (out / "sweep.json").is_file()
    assert summary["aggregate"][0]["n"] == 1
    for run in summary["runs"]:
        # every PPO update reached Tune's callback: the initial point and two updates
        assert [p[0] for p in run["curve"]] == [0, 768, 1536]
        config = json.loads((Path(run["run_dir"]) / "config.json").read_text())
        assert config["args"]["intruder"] == run["intruder"]
    assert _home_files(empty_home) == []
    import ray

    assert not ray.is_initialized()
    # out/ray is too long for Ray's sockets here: the /tmp/fpray-* folder used instead is gone
    temp_dir = json.loads((out / "sweep.json").read_text())["ray"]["temp_dir"]
    assert Path(temp_dir).name.startswith("fpray-") and not Path(temp_dir).exists()


@pytest.mark.slow
def test_sweep_over_a_two_node_cluster(tmp_path: Path, empty_home: Path) -> None:
    import ray
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    try:
        cluster.add_node(num_cpus=1)
        ray.init(address=cluster.address)
        cluster.wait_for_nodes()
        out = tmp_path / "sw"
        # sleeps keep both CPUs busy at once, so the scheduler must use the second node
        sweep.run_sweep(sc.parse_scenarios("d4,figure4"), ["random", "full_knowledge"], [0],
                        out, total_timesteps=3000, trainer="toy",
                        train_options={"sleep": 1.0}, progress=False)
        summary = _check_summary(out, 4)
        nodes = {r["node_id"] for r in summary["runs"]}
        assert {n["NodeID"] for n in ray.nodes() if n["Alive"]} == nodes
        assert len(nodes) == 2
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert _home_files(empty_home) == []


@pytest.mark.slow
def test_an_interrupted_sweep_resumes(tmp_path: Path, empty_home: Path) -> None:
    out = tmp_path / "sw"
    cmd = [sys.executable, "-m", "fence_patrol.cli", "sweep", "--scenarios", "d4",
           "--intruders", "random,full_knowledge", "--seeds", "0,1", "--total-timesteps",
           "3000", "--trainer", "toy", "--train-option", "sleep=1.5", "--num-cpus", "1",
           "--out", str(out), "--no-progress"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    first = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             start_new_session=True)
    deadline = time.monotonic() + 240
    try:
        while not list(out.glob("runs/*/trial.json")):
            assert first.poll() is None, first.stderr.read() if first.stderr else ""
            assert time.monotonic() < deadline, "no trial finished in time"
            time.sleep(0.5)
    finally:
        os.killpg(first.pid, 9)  # the whole sweep (driver and Ray) stops at once
        first.wait()
        # a killed sweep cannot remove the /tmp/fpray-* folder its Ray used (out/ray is too
        # long here): the test does
        killed = json.loads((out / "sweep.json").read_text())["ray"]["temp_dir"]
        if not Path(killed).is_relative_to(out):
            shutil.rmtree(killed, ignore_errors=True)
    done_first = _finished_trials(out)
    assert 1 <= len(done_first) < 4
    second = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    _check_resumed(out, second, 4, done_first, empty_home)


@pytest.mark.parametrize("fails", [False, True])
def test_ray_session_removes_the_short_temp_dir_it_made(tmp_path: Path, fails: bool,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    # Issue 21: `make test` left /tmp/fpray-* folders behind (every local sweep whose out/ray
    # is too long for Ray's sockets, as a test's tmp_path is). Ray itself is not started here.
    import ray

    if ray.is_initialized():
        pytest.skip("a Ray is already running in this process")
    started: list[Path] = []
    monkeypatch.setattr(sweep, "_init_local", lambda num_cpus, temp_dir: started.append(temp_dir))
    out = tmp_path / ("long-" * 10)
    assert len(str(out / "ray")) > sweep._MAX_TEMP_DIR
    with pytest.raises(RuntimeError) if fails else contextlib.nullcontext():
        with sweep.ray_session(out) as info:
            temp_dir = Path(info["temp_dir"])
            assert temp_dir.name.startswith("fpray-") and temp_dir.is_dir()
            (temp_dir / "session_x").mkdir()  # what Ray writes there
            if fails:
                raise RuntimeError("the sweep failed")
    assert started == [temp_dir]
    try:
        assert temp_dir.exists() == fails  # kept with its logs only after an error
    finally:
        shutil.rmtree(temp_dir, ignore_errors=True)
    # a temp dir inside out (short enough) is the sweep's own and stays
    short_out = Path(tempfile.mkdtemp(prefix="fpt-", dir="/tmp"))
    try:
        with sweep.ray_session(short_out) as info:
            assert info["temp_dir"] == str(short_out / "ray")
        assert (short_out / "ray").is_dir()
    finally:
        shutil.rmtree(short_out, ignore_errors=True)


def test_a_coupled_trial_and_its_value_of_coordination(tmp_path: Path) -> None:
    """A coupled scenario trains with MAPPO; the summary and report hold the coordination."""
    settings = sweep.SweepSettings(
        out=str(tmp_path), total_timesteps=128, trainer="train",
        train_options={"num_fences": 4, "n_steps": 8, "batch_size": 32, "n_epochs": 1,
                       "hidden_size": 8})
    record = sweep.run_trial({"scenario": "c_ahead", "intruder": "full_knowledge", "seed": 0},
                             settings)
    config = json.loads((Path(record["run_dir"]) / "config.json").read_text())["args"]
    assert config["algorithm"] == "mappo" and config["sensing"] == "0:0.9,1:0.5,2:0.2"
    summary = sweep.build_summary(tmp_path, [sweep.TrialSpec("c_ahead", "full_knowledge", 0)],
                                  settings)
    (entry,) = summary["aggregate"]
    refs = sc.coupled_reference_values(sc.get_coupled_scenario("c_ahead"))
    c = entry["coordination"]
    assert c["independent"] == refs["independent"]["strong_avg"] == entry["optimum_value"]
    assert c["joint"] == refs["joint"]["strong_avg"]
    assert c["gap"] == pytest.approx(c["joint"] - c["independent"])
    assert c["learned"] == pytest.approx(record["learned_value"])
    assert summary["runs"][0]["share"] == pytest.approx(record["learned_value"]
                                                        / c["independent"])
    report_sweep.write_report(tmp_path, summary)
    assert "## The value of coordination (coupled scenarios)" in \
        (tmp_path / "report.md").read_text()


# ----------------------------------------------------------------------------- Ctrl-C (issue 22)
# The child restores Python's SIGINT handler: a shell's background job, and so possibly the
# test runner's worker, starts with SIGINT ignored, which the child would inherit.
_CLI_CHILD = ("import signal, sys\n"
              "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
              "from fence_patrol import cli\n"
              "sys.exit(cli.main(sys.argv[1:]))\n")
# what Ray prints once at every start of a local Ray (not about the interrupt)
_RAY_TOKEN_NOTICE = "Token authentication is enabled for this Ray cluster"


def _processes() -> dict[int, tuple[int, int, str]]:
    """Every live process: pid -> (parent pid, session id, command line)."""
    table: dict[int, tuple[int, int, str]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if fields[0] != "Z":
            table[int(entry.name)] = (int(fields[1]), int(fields[3]), command)
    return table


def _family(pid: int) -> dict[int, str]:
    """The live processes of ``pid``'s session and its descendants (pid -> command line)."""
    table = _processes()
    found = {p: row[2] for p, row in table.items() if row[1] == pid}
    grew = True
    while grew:
        grew = False
        for p, row in table.items():
            if p not in found and row[0] in found:
                found[p] = row[2]
                grew = True
    return found


def _sweep_child(argv: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", _CLI_CHILD, *argv], text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)


def _interrupt(child: subprocess.Popen[str], ready: Callable[[dict[int, str]], bool],
               deadline: float) -> tuple[dict[int, str], str, float]:
    """Wait until ``ready(family)``, SIGINT the child's process group (a terminal's Ctrl-C);
    return the processes seen before the signal, the child's stderr and the seconds to exit."""
    seen: dict[int, str] = {}
    while True:
        family = _family(child.pid)
        seen.update(family)
        if ready(family):
            break
        assert child.poll() is None, child.communicate()[1]
        assert time.monotonic() < deadline, "not ready in time"
        time.sleep(0.02)
    sent = time.monotonic()
    os.killpg(child.pid, signal.SIGINT)
    _, err = child.communicate(timeout=120)
    return seen, err, time.monotonic() - sent


def _assert_one_line_and_gone(child: subprocess.Popen[str], err: str,
                              seen: dict[int, str]) -> None:
    assert child.returncode == 130, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert [line for line in lines if _RAY_TOKEN_NOTICE not in line] == [lines[-1]], err
    assert lines[-1].startswith("fence-patrol: error: interrupted (Ctrl-C)"), err
    assert "Traceback" not in err
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and (_family(child.pid)
                                           or not all(process_gone(p) for p in seen)):
        time.sleep(0.2)
    left = {p: c for p, c in seen.items() if not process_gone(p)} | _family(child.pid)
    assert not left, f"processes outlived the sweep: {left}"


def _ray_temp_dirs(commands: Iterable[str]) -> set[Path]:
    """The /tmp/fpray-* folders that the Ray processes' command lines name."""
    return {Path(m) for c in commands for m in re.findall(r"/tmp/fpray-[A-Za-z0-9_]+", c)}


def _clean_up(child: subprocess.Popen[str], seen: dict[int, str]) -> None:
    """Whatever a failing sweep left: its processes (by pid) and its Ray temp folder."""
    if child.poll() is None:
        os.killpg(child.pid, signal.SIGKILL)
        child.wait()
    for pid in seen:
        if not process_gone(pid):
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
    for folder in _ray_temp_dirs(seen.values()):
        shutil.rmtree(folder, ignore_errors=True)


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child needs POSIX")
def test_ctrl_c_during_ray_init_is_one_line_and_leaves_no_process(tmp_path: Path,
                                                                  empty_home: Path) -> None:
    """Ctrl-C once the raylet runs, inside ``ray.init``: before, status 130 but Ray's dashboard
    and runtime-env agents kept running, and the /tmp/fpray-* folder was left."""
    out = tmp_path / "sw"
    child = _sweep_child(["sweep", "--scenarios", "d4", "--seeds", "0", "--trainer", "toy",
                          "--num-cpus", "1", "--out", str(out), "--no-progress"])
    seen: dict[int, str] = {}
    try:
        seen, err, _ = _interrupt(
            child, lambda family: any("/raylet" in c.split(" ", 1)[0] for c in family.values()),
            time.monotonic() + 60)
        _assert_one_line_and_gone(child, err, seen)
        manifest = json.loads((out / "sweep.json").read_text())
        assert manifest["ray"] is None and manifest["experiments"] == {}  # inside ray.init
        temp_dirs = _ray_temp_dirs(seen.values())
        assert temp_dirs and not any(folder.exists() for folder in temp_dirs)
        assert not list(out.glob("runs/*"))
    finally:
        _clean_up(child, seen)
    assert _home_files(empty_home) == []


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child needs POSIX")
def test_ctrl_c_of_a_running_sweep_is_one_line_and_the_same_command_resumes(
        tmp_path: Path, empty_home: Path) -> None:
    """Ctrl-C once a trial finished and the next runs: before, Tune's warnings and status 1."""
    out = tmp_path / "sw"
    argv = ["sweep", "--scenarios", "d4", "--intruders", "random", "--seeds", "0,1,2",
            "--total-timesteps", "2000", "--trainer", "toy", "--train-option", "sleep=1.0",
            "--num-cpus", "1", "--out", str(out), "--no-progress"]

    def a_trial_done_and_one_running(family: dict[int, str]) -> bool:
        started = {p.parent for p in out.glob("runs/*/config.json")}
        done = {p.parent for p in out.glob("runs/*/trial.json")}
        return bool(done) and bool(started - done)

    child = _sweep_child(argv)
    seen: dict[int, str] = {}
    try:
        seen, err, elapsed = _interrupt(child, a_trial_done_and_one_running,
                                        time.monotonic() + 120)
        _assert_one_line_and_gone(child, err, seen)
        assert "continue" in err  # the line says how to go on
        temp_dirs = _ray_temp_dirs(seen.values())
        assert temp_dirs and not any(folder.exists() for folder in temp_dirs)
    finally:
        _clean_up(child, seen)
    print(f"exit {elapsed:.1f} s after SIGINT")
    done_first = _finished_trials(out)
    assert 1 <= len(done_first) < 3
    from ray import tune

    assert tune.Tuner.can_restore(str(out / "ray_results" / "sweep"))  # Tune's state saved
    second = subprocess.run([sys.executable, "-m", "fence_patrol.cli", *argv], text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True,
                            timeout=300)
    _check_resumed(out, second, 3, done_first, empty_home)
