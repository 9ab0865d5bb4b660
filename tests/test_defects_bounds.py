"""Issue 37, items 12, 14-17: errors that survive a worker, bounds checked before any work,
messages that name the right flag, and values no longer accepted silently.

Two property tests generalise the review's classes: every ``--out``-like flag of every
``fence-patrol`` subcommand (and of ``train.py``) is checked before any work starts, and every
size bound is checked before allocation (the :class:`analytic.model.FenceModel` constructor
included). "Before any work" is observed by standing in for the command's first expensive call
with one that fails the test; "before allocation" by tracemalloc's peak (it sees numpy's
buffers) and the wall time.
"""

from __future__ import annotations

import pickle
import time
import tracemalloc
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analytic.errors import CallOrderError, ParameterError
from analytic.model import MAX_ROBOTS
from fence_patrol.cli import main


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    code = main(list(argv))
    return code, capsys.readouterr().err


# ----------------------------------------------------------------------------- item 12
@pytest.mark.parametrize("error", [ParameterError("d", "d must be >= 1, got 0"),
                                   CallOrderError("action", "step() called before reset()")])
def test_parameter_errors_survive_pickling(error: ParameterError) -> None:
    # a worker process sends its exception back pickled: before, unpickling raised TypeError
    # ("__init__() missing 1 required positional argument: 'message'") -> BrokenProcessPool
    copy = pickle.loads(pickle.dumps(error))
    assert type(copy) is type(error)
    assert copy.parameter == error.parameter and str(copy) == str(error)
    assert isinstance(copy, ValueError)


def _refuse(*args: object, **kwargs: object) -> None:
    raise AssertionError("the work started before the bad value was refused")


def _raise_in_worker(parameter: str) -> None:
    raise ParameterError(parameter, f"{parameter} is bad")


def test_a_parameter_error_in_a_worker_arrives_as_itself() -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork")) as pool:
        future = pool.submit(_raise_in_worker, "restarts")
        with pytest.raises(ParameterError, match="restarts is bad") as info:
            future.result(timeout=60)  # before: BrokenProcessPool
    assert info.value.parameter == "restarts"


@pytest.mark.parametrize(("argv", "flag", "needle"), [
    (["--seeds", "99999999999999999999"], "--seeds", "4294967295"),
    (["--train-option", "resume=/etc"], "--train-option", "set by the sweep"),
    (["--train-option", "bogus=1"], "--train-option", "'bogus' is not a train.py setting"),
    (["--train-option", "learning_rate=7"], "--train-option", "learning_rate"),
])
def test_sweep_checks_every_trial_before_ray_starts(
        argv: list[str], flag: str, needle: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    from fence_patrol.experiments import sweep

    monkeypatch.setattr(sweep, "run_sweep", _refuse)
    out = tmp_path / "sweep"
    code, err = _cli(capsys, "sweep", "--scenarios", "d4", "--out", str(out), *argv)
    assert code == 2 and err.startswith(f"fence-patrol: error: argument {flag}: "), err
    assert needle in err and err.count("\n") == 1, err
    assert not out.exists()


def _fake_run(monkeypatch: pytest.MonkeyPatch, folder: Path) -> None:
    """A run folder as :func:`agents.evaluation.load_run` reads it, without training one."""
    import dataclasses
    import json

    from agents import evaluation
    from agents.training import patrol
    from analytic.model import FenceModel

    saved = dataclasses.asdict(patrol.Args(num_segments=32, num_robots=2, penetration_time=24,
                                           p_detect=0.8))
    section = {"d": 16, "t": 24, "tau": 1, "p_d": 0.8, "topology": "line"}
    config = {"args": saved, "section": section}
    (folder / "config.json").write_text(json.dumps(config))
    monkeypatch.setattr(evaluation, "load_run", lambda run_dir: (
        Path(run_dir), config, FenceModel(32, 2, 1, 24, 0.8)))


def test_evaluate_sizes_the_optimiser_before_its_pool(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    from fence_patrol.reports import evaluation as report

    _fake_run(monkeypatch, tmp_path)
    monkeypatch.setattr(report, "report_executor", _refuse)
    # before: the pool's worker met them after ~30 s and the message blamed --d
    for restarts, needle in (("1000000", "[2, 4096]"),  # train.py's bound, at parse time
                             ("4096", "GiB")):  # within it, but too large for d=16, t=24
        code, err = _cli(capsys, "evaluate", str(tmp_path), "--optimize-restarts", restarts)
        assert code == 2, err
        assert err.startswith("fence-patrol: error: argument --optimize-restarts: "), err
        assert needle in err and err.count("\n") == 1, err


# ----------------------------------------------------------------------------- item 14
HUGE = "99999999999999999999"


@pytest.mark.parametrize("argv", [
    ["findp", "--objective", "patient", "--patience", HUGE],  # before: ran without end
    ["findp", "--objective", "patient", "--patience", "100000"],  # before: past 40 s
    ["validate", "--patience", HUGE],  # before: OverflowError
    ["optimize", "--objective", "patient", "--patience", "1000000000"],  # before: blamed --d
    ["report", "--patience", "20000", "--quiet"],
])
def test_patience_is_bounded_up_front_with_the_reason(
        argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from analytic.objectives import MAX_PATIENCE

    start = time.perf_counter()
    out = ["--out", str(tmp_path / "r")] if argv[0] == "report" else []
    code, err = _cli(capsys, *argv, *out)
    assert time.perf_counter() - start < 5
    assert code == 2 and err.startswith("fence-patrol: error: argument --patience: "), err
    assert f"<= {MAX_PATIENCE}" in err and "work and memory grow with H" in err, err
    assert err.count("\n") == 1


def test_patience_bound_is_the_same_in_the_library_and_train_py() -> None:
    from agents.training import patrol
    from analytic.objectives import MAX_PATIENCE, check_patience, stopping_values

    assert check_patience("patient", MAX_PATIENCE) == MAX_PATIENCE
    for call in (lambda: check_patience("patient", MAX_PATIENCE + 1),
                 lambda: stopping_values([0.5, 0.5], [1, 0], [0, 1], [0.5, 0.5], 10**12)):
        with pytest.raises(ParameterError, match="work and memory grow") as info:
            call()
        assert info.value.parameter == "patience"
    # train.py's timed intruder: before, 10**6 passed --dry-run and reached 4.1 GB past 90 s
    args = patrol.Args(intruder="full_knowledge_timed", patience=10**6)
    with pytest.raises(ParameterError, match=f"<= {MAX_PATIENCE}") as info:
        patrol.check_args(args)
    assert info.value.parameter == "patience"
    assert patrol.LIMITS["patience"][1] == MAX_PATIENCE


# ----------------------------------------------------------------------------- item 16 and the
# property: every --out-like flag of every subcommand (and train.py) is checked before any work
#: what makes a flag --out-like: it names a place the command writes
OUT_LIKE_DESTS = frozenset({"out", "plot", "runs_dir"})
TABLE = {"env": {"num_segments": 8, "num_robots": 2, "penetration_time": 5},
         "tables": [[[0.5, 0.5]] * 4] * 2}
#: (command, flag) -> (the other arguments it needs, module and name of its first expensive
#: call, which a stand-in replaces, and whether the flag names a folder or a file)
OUT_FLAGS: dict[tuple[str, str], tuple[list[str], str, str, bool]] = {
    ("report", "--out"): (["--quiet"], "fence_patrol.reports.analytic_report", "write_report",
                          True),
    ("partition", "--out"): (["--quiet"], "fence_patrol.reports.partition",
                             "price_of_partition", True),
    ("validate", "--plot"): (["--no-progress"], "fence_patrol.commands.validate", "validate",
                             False),
    ("adversary", "--out"): ([], "fence_patrol.reports.exploitability", "run_exploitability",
                             True),
    ("sweep", "--out"): (["--scenarios", "d4"], "fence_patrol.experiments.sweep", "run_sweep",
                         True),
    ("score", "--out"): (["TABLE"], "fence_env.scoring", "score_policy", True),
    ("rollout", "--out"): (["TABLE"], "fence_patrol.commands.rollout", "rollout", True),
    ("train", "--runs-dir"): (["--total-timesteps", "64", "--no-evaluate"],
                              "agents.training.patrol", "train_plan", True),
}


def _subcommands() -> Iterator[tuple[str, Any]]:
    import argparse

    from fence_patrol.cli import build_parser

    parser = build_parser()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            yield from action.choices.items()


def test_the_table_of_out_flags_is_every_out_flag() -> None:
    found = {(name, action.option_strings[-1]) for name, sub in _subcommands()
             for action in sub._actions
             if action.dest in OUT_LIKE_DESTS and action.option_strings}
    assert found == set(OUT_FLAGS)  # a new --out-like flag gets a row (and so this check)


def _bad_places(tmp_path: Path, folder: bool) -> list[str]:
    a_file = tmp_path / "a_file"
    a_file.write_text("mine\n")
    a_folder = tmp_path / "a_folder"
    a_folder.mkdir()
    wrong_kind = a_file if folder else a_folder  # a file where a folder is needed, or not
    return ["", str(wrong_kind), str(a_file / "below"), "/proc/fence-patrol-nowhere/x"]


@pytest.mark.parametrize(("command", "flag"), sorted(OUT_FLAGS))
def test_every_out_flag_is_checked_before_any_work(
        command: str, flag: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib
    import json

    from agents.training import patrol

    extra, module, name, folder = OUT_FLAGS[(command, flag)]
    monkeypatch.setattr(importlib.import_module(module), name, _refuse)
    monkeypatch.chdir(tmp_path)  # a relative path that slipped through lands here, not in /work
    table = tmp_path / "table.json"
    table.write_text(json.dumps(TABLE))
    extra = [str(table) if arg == "TABLE" else arg for arg in extra]
    for place in _bad_places(tmp_path, folder):
        before = sorted(p.name for p in tmp_path.iterdir())
        code, err = _cli(capsys, command, *extra, f"{flag}={place}")
        assert code == 2, (place, err)
        assert err.startswith(f"fence-patrol: error: argument {flag}: "), (place, err)
        assert err.count("\n") == 1, err
        assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing was written
        if command == "train":  # and train.py, whose flags these are
            with pytest.raises(SystemExit) as stop:
                patrol.main([*extra, f"{flag}={place}"])
            assert stop.value.code == 2
            assert f"argument {flag}: " in capsys.readouterr().err


@pytest.mark.parametrize(("argv", "flag", "needle"), [
    # before: --d and --max-seconds were blamed, or the layout was "not computed" after work
    (["optimize", "--objective", "patient", "--patience", "1000000000"], "--patience", "<="),
    (["partition", "--max-overlap", "100000"], "--max-overlap", "at most 8"),
    (["partition", "--overlap", "100"], "--overlap", "at most 8"),
    # before: penetration_time was blamed after 25 s
    (["adversary", "--out", "OUT", "--mc-fences", "100000000"], "--mc-fences", "at most"),
    (["adversary", "--out", "OUT", "--mc-steps", "100000000"], "--mc-steps", "at most"),
    (["adversary", "--out", "OUT", "--mc-steps", "1000000", "--mc-fences", "10000"],
     "--mc-steps", "robot-steps"),
])
def test_the_right_flag_is_blamed_before_the_work(
        argv: list[str], flag: str, needle: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    from fence_patrol.reports import exploitability, partition

    monkeypatch.setattr(partition, "price_of_partition", _refuse)
    monkeypatch.setattr(exploitability, "run_exploitability", _refuse)
    start = time.perf_counter()
    code, err = _cli(capsys, *[str(tmp_path / "adv") if a == "OUT" else a for a in argv])
    assert code == 2 and err.startswith(f"fence-patrol: error: argument {flag}: "), err
    assert needle in err and err.count("\n") == 1, err
    assert time.perf_counter() - start < 5


def test_partition_names_the_fence_flag_of_a_section_too_long(
        capsys: pytest.CaptureFixture[str]) -> None:
    # the estimate is price_of_partition's own (from the numbers); before, it named no flag
    start = time.perf_counter()
    code, err = _cli(capsys, "partition", "--num-segments", "100000000", "--num-robots", "1",
                     "--no-joint", "--quiet")
    assert code == 2 and err.startswith("fence-patrol: error: argument --num-segments: "), err
    assert "PiB" in err and time.perf_counter() - start < 5



# ----------------------------------------------------------------------------- item 15 and the
# property: every size bound is checked before allocation, in the FenceModel constructor too
def _peak(call: Callable[[], object]) -> tuple[BaseException | None, int, float]:
    """What ``call`` raised (None if nothing), its tracemalloc peak and its wall time."""
    tracemalloc.start()
    start = time.perf_counter()
    raised: BaseException | None = None
    try:
        call()
    except ValueError as err:
        raised = err
    finally:
        seconds = time.perf_counter() - start
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return raised, peak, seconds


@settings(max_examples=40, deadline=None, derandomize=True)
@given(segments=st.integers(1, 10**15),
       robots=st.one_of(st.integers(1, 64), st.integers(MAX_ROBOTS + 1, 10**15)),
       tau=st.one_of(st.integers(0, 8), st.integers(10**6, 10**15)),
       t=st.integers(1, 10**15), overlap=st.one_of(st.just(0), st.integers(1, 10**15)))
def test_the_model_constructor_is_bounded_before_it_allocates(
        segments: int, robots: int, tau: int, t: int, overlap: int) -> None:
    from analytic.model import MODEL_BYTES_PER_ROBOT, FenceModel

    raised, peak, seconds = _peak(lambda: FenceModel(segments, robots, tau, t, overlap=overlap))
    # a refusal is from the numbers; an accepted model holds ~MODEL_BYTES_PER_ROBOT a robot
    assert raised is None or isinstance(raised, ParameterError)
    assert peak < 4 * 2**20 + 4 * MODEL_BYTES_PER_ROBOT * min(robots, MAX_ROBOTS)
    assert seconds < 1.0
    if robots > MAX_ROBOTS:
        assert isinstance(raised, ParameterError) and raised.parameter == "num_robots"
        assert "GiB" in str(raised)  # the estimate


@pytest.mark.parametrize(("call", "parameter"), [
    # before: 52 s and 14 GB of territories
    (lambda: __import__("analytic.model").model.FenceModel(10**8, 10**8), "num_robots"),
    (lambda: __import__("fence_env.fence_patrol_v0").fence_patrol_v0.parallel_env(
        num_segments=10**8, num_robots=10**8), "num_robots"),
    (lambda: __import__("fence_env.gym_env").gym_env.FencePatrolGymEnv(
        num_segments=10**8, num_robots=10**8), "num_robots"),
    # under the model's bound but over the engine's: before, 8 s of territories first
    (lambda: __import__("fence_env.fence_patrol_v0").fence_patrol_v0.parallel_env(
        num_segments=2**20, num_robots=2**20), "num_robots"),
])
def test_envs_are_refused_before_their_territories(call: Callable[[], object],
                                                   parameter: str) -> None:
    raised, peak, seconds = _peak(call)
    assert isinstance(raised, ParameterError) and raised.parameter == parameter, raised
    assert peak < 16 * 2**20 and seconds < 1.0


@pytest.mark.parametrize("argv", [
    # before: tried to allocate 389 TiB
    ["--num-robots", "12", "--num-segments", "48", "--overlap", "1", "--n", "1"],
    # before: grew past 2.6 GB enumerating 2^24 outcomes a state
    ["--num-robots", "24", "--num-segments", "48", "--coupling", "independent", "--n", "1"],
])
def test_team_validation_is_sized_before_it_allocates(
        argv: list[str], capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    from fence_patrol.reports import team_validation

    monkeypatch.setattr(team_validation, "validate_team", _refuse)
    code, err = _cli(capsys, "validate", *argv)
    assert code == 2 and err.startswith("fence-patrol: error: argument --num-robots: "), err
    assert "states" in err and "limits are" in err and err.count("\n") == 1, err


def test_team_validation_size_check_passes_what_the_docs_run() -> None:
    from analytic.model import FenceModel
    from fence_patrol.commands.validate import check_team_size

    # docs/validation.md's team examples stay accepted
    check_team_size(FenceModel(8, 2, 1, 5, overlap=1, sensing={-1: 0.3, 0: 0.8, 1: 0.5}))
    check_team_size(FenceModel(10, 3, 2, 4, territories=((0, 2), (2, 6), (6, 9)),
                               sensing={0: 0.9, 2: 0.4}, coupling="independent"))


def test_evaluate_caps_its_workers(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _cli(capsys, "evaluate", str(tmp_path), "--workers", "100000")
    assert code == 2 and "argument --workers: " in err and "256" in err, err  # train.py's cap


# ----------------------------------------------------------------------------- item 17
@pytest.mark.parametrize("value", ["nan", "-1", "0", "inf"])
def test_validate_refuses_a_z_limit_that_passes_or_fails_everything(
        value: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _cli(capsys, "validate", "--num-robots", "2", "--num-segments", "6",
                     "--z-limit", value)
    assert code == 2 and "argument --z-limit: must be a finite number > 0" in err, err


def test_train_py_refuses_an_empty_resume_and_a_batch_larger_than_the_rollout(
        capsys: pytest.CaptureFixture[str]) -> None:
    from agents.training import patrol

    for argv, flag in ((["--resume", ""], "--resume"),  # before: a fresh run
                       (["--batch-size", "100000", "--num-fences", "2"], "--batch-size")):
        with pytest.raises(SystemExit) as stop:
            patrol.main([*argv, "--dry-run"])
        err = capsys.readouterr().err
        assert stop.value.code == 2 and f"argument {flag}: " in err, err
    # the rollout itself is a valid minibatch: 2 fences x 3 robots x 64 steps
    assert patrol.main(["--batch-size", "384", "--num-fences", "2", "--dry-run"]) == 0


def test_the_gym_env_refuses_a_step_after_truncation() -> None:
    from fence_env.gym_env import FencePatrolGymEnv

    env = FencePatrolGymEnv(max_cycles=3)
    env.reset(seed=0)
    truncated = False
    for _ in range(3):
        *_, truncated, _info = env.step(0)
    assert truncated
    with pytest.raises(CallOrderError, match="truncated") as info:
        env.step(0)  # before: stepped on, as docs/reliability.md promised it would not
    assert info.value.parameter == "action" and isinstance(info.value, RuntimeError)
    env.reset(seed=1)
    env.step(0)  # a reset starts the next episode
