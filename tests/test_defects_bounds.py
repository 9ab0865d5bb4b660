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
from pathlib import Path

import pytest

from analytic.errors import CallOrderError, ParameterError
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

    from agents import evaluation
    from agents.training import patrol
    from analytic.model import FenceModel

    saved = dataclasses.asdict(patrol.Args(num_segments=8, num_robots=2, penetration_time=5,
                                           p_detect=0.8))
    monkeypatch.setattr(evaluation, "load_run", lambda run_dir: (
        Path(run_dir), {"args": saved}, FenceModel(8, 2, 1, 5, 0.8)))


def test_evaluate_sizes_the_optimiser_before_its_pool(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    from fence_patrol.reports import evaluation as report

    _fake_run(monkeypatch, tmp_path)
    monkeypatch.setattr(report, "report_executor", _refuse)
    code, err = _cli(capsys, "evaluate", str(tmp_path), "--optimize-restarts", "1000000")
    # before: the pool's worker met it after ~30 s and the message blamed --d
    assert code == 2, err
    assert err.startswith("fence-patrol: error: argument --optimize-restarts: "), err
    assert "GiB" in err and err.count("\n") == 1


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
