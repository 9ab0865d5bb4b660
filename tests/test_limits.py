"""Bounded work in the analytic core (issue 7.4): refusals up front and Ctrl-C within a second.

The interrupt test runs a long ppd computation in a subprocess, sends SIGINT once the compiled
kernel is running and asserts that KeyboardInterrupt reaches Python within 1 s (the kernel runs
in chunks of about 10 ms; the margin is for a loaded machine) and that the process fails.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from analytic.errors import ParameterError
from analytic.objectives import long_run_frequencies
from analytic.optimize import find_p, optimize_policy
from analytic.ppd import TABLE_BYTES_LIMIT, WORK_LIMIT, ppd_row, ppd_table

ROOT = Path(__file__).resolve().parents[1]


def test_huge_table_is_refused_with_its_size() -> None:
    with pytest.raises(ParameterError, match=r"^d=1000000: the ppd table .* 14\.6 TiB") as info:
        ppd_table(1_000_000, 12, 1, 0.9, 0.5)
    assert info.value.parameter == "d"
    assert "limit of 2.0 GiB" in str(info.value)
    # with tau = 1 the largest table that fits has d = 11585 (docs/reliability.md)
    assert 16 * 11585**2 <= TABLE_BYTES_LIMIT < 16 * 11586**2


def test_huge_work_is_refused_with_its_estimate() -> None:
    with pytest.raises(ParameterError, match=r"^t=1000000000, d=100: .*2\.00e\+13") as info:
        ppd_table(100, 10**9, 1, 0.9, 0.5)
    assert info.value.parameter == "t"
    assert 10**9 * 2 * 100 * 100 > WORK_LIMIT
    with pytest.raises(ParameterError, match=r"^t="):
        ppd_row(100, 10**9, 1, 0.9, 0.5, (0, 0, 0))


def test_one_row_without_the_table() -> None:
    """A section whose table (d = 12000: 2.1 GiB) is refused still gives one start state's row."""
    with pytest.raises(ParameterError, match="GiB"):
        ppd_table(12_000, 3, 1, 1.0, 1.0)
    row = ppd_row(12_000, 3, 1, 1.0, 1.0, (5, 0, 0))
    expected = np.zeros(12_000)
    expected[[5, 6, 7]] = 1.0  # the sweep is at 5, 6, 7 at times 0, 1, 2
    np.testing.assert_array_equal(row, expected)


def test_chain_functions_and_optimiser_refuse_up_front() -> None:
    with pytest.raises(ParameterError, match="states") as info:
        long_run_frequencies(3000, 1, 0.5)
    assert info.value.parameter == "d"
    with pytest.raises(ParameterError, match="GiB"):
        find_p(20_000, 12, 1, 0.9, "strong")
    with pytest.raises(ParameterError, match=r"^d=300, t=60: the gradient stage") as info:
        optimize_policy(300, 60, 1, 0.9, "weak")
    assert info.value.parameter == "d"


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child needs POSIX")
def test_ctrl_c_stops_a_long_ppd_within_a_second() -> None:
    # The child reports when the interrupt reached Python (CLOCK_MONOTONIC is system-wide), so
    # the measured delay is the computation's, not the interpreter's shutdown on a busy machine.
    script = ("import signal, time\n"
              # a shell's background job starts with SIGINT ignored, and Python then keeps
              # ignoring it: restore the default so that the test means the same everywhere
              "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
              "from analytic.ppd import ppd_table\n"
              "ppd_table(8, 12, 1, 0.9, 0.5)\n"  # load the compiled kernel first
              "print('running', flush=True)\n"
              "try:\n"
              "    ppd_table(8, 10**8, 1, 0.9, 0.5)\n"  # minutes of work
              "except KeyboardInterrupt:\n"
              "    print('interrupted', time.monotonic(), flush=True)\n"
              "    raise\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "running"
        time.sleep(0.5)  # inside the long call
        sent = time.monotonic()
        child.send_signal(signal.SIGINT)
        out, stderr = child.communicate(timeout=60)  # never hangs the suite
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    line = out.split()
    assert "KeyboardInterrupt" in stderr
    assert child.returncode != 0
    assert line[0] == "interrupted"
    elapsed = float(line[1]) - sent
    assert 0.0 <= elapsed < 1.0, f"took {elapsed:.2f} s to stop"
    print(f"interrupt reached Python {elapsed * 1000:.0f} ms after SIGINT")


def test_polynomial_path_refuses_huge_arrays() -> None:
    from analytic.polynomial import polynomial_ppd_table, ppd_polynomials

    with pytest.raises(ParameterError, match=r"^d: the visit distributions .* GiB") as info:
        polynomial_ppd_table(1000, 1000, 1, 0.9, 0.5)
    assert info.value.parameter == "d"
    with pytest.raises(ParameterError, match=r"^t: the polynomial coefficients") as info:
        ppd_polynomials(8, 2000, (0, 0, 0))
    assert info.value.parameter == "t"


# ----------------------------------------------------------------------------- issue 22
def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    from fence_patrol import cli

    code = cli.main(list(argv))
    return code, capsys.readouterr().err


@pytest.mark.parametrize(("argv", "flag", "needle"), [
    # before: hung counting windows / minutes of work / GBs of memory / "array is too big"
    (["validate", "--n", "1000000000"], "--n", "robot-steps"),
    (["game", "--penetration-time", "1000000000000000000"], "--penetration-time", "limit"),
    (["game", "--num-segments", "5000"], "--num-segments", "states"),
    (["game", "--num-segments", "1000000000000000000"], "--num-segments", "states"),
    (["game", "--max-windows", "1000000000000000000"], "--max-windows", "limit"),
    (["findp", "--penetration-time", "1000000000"], "--penetration-time", "FindP's search"),
    (["findp", "--num-segments", "11000"], "--num-segments", "GiB"),
    (["ppd", "--num-segments", "1000000000000000000"], "--num-segments", "GiB"),
    (["ppd", "--tau", "100000000", "--start", "0,0,0"], "--tau", "GiB"),
])
def test_huge_requests_are_refused_up_front_naming_the_flag(
        argv: list[str], flag: str, needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    start = time.perf_counter()
    code, err = _cli(capsys, *argv)
    assert code == 2, err
    assert err.startswith(f"fence-patrol: error: argument {flag}: ") and err.count("\n") == 1
    assert needle in err, err
    assert time.perf_counter() - start < 10  # refused from the numbers, not after the work


def test_find_p_estimates_its_work_and_memory() -> None:
    from analytic.optimize import FINDP_TABLES

    with pytest.raises(ParameterError, match="FindP's search") as info:
        find_p(8, 10**9, 1, 0.9, "strong")
    assert info.value.parameter == "t"
    # 1e6 steps: about 5e11 updates, under the limit (it runs for minutes; Ctrl-C stops it)
    assert FINDP_TABLES * 10**6 * 2 * 8 * 8 <= WORK_LIMIT


def test_counting_windows_stops_at_the_budget() -> None:
    from analytic.game import GAME_T_LIMIT, WINDOWS_LIMIT, count_windows

    start = time.perf_counter()
    assert count_windows(8, GAME_T_LIMIT, 1) > WINDOWS_LIMIT  # before: hung
    assert count_windows(2, GAME_T_LIMIT, 1) >= 1
    assert time.perf_counter() - start < 5


def test_sweep_refuses_a_bad_address_and_a_foreign_out_before_anything(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "new"
    code, err = _cli(capsys, "sweep", "--scenarios", "d4", "--trainer", "toy", "--address",
                     "garbage", "--out", str(out))
    assert code == 2 and "argument --address: " in err and err.count("\n") == 1, err
    assert not out.exists()  # before: an empty out folder was left
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    code, err = _cli(capsys, "sweep", "--scenarios", "d4", "--trainer", "toy", "--out",
                     str(foreign))
    assert code == 2 and "argument --out: " in err and "not a sweep folder" in err, err
    assert [p.name for p in foreign.iterdir()] == ["notes.txt"]  # before: Ray's files in it


def test_report_refuses_a_file_as_out_before_the_work(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    from fence_patrol.reports import analytic_report

    def no_work(*args: object, **kwargs: object) -> None:
        raise AssertionError("the report's work started")

    monkeypatch.setattr(analytic_report, "write_report", no_work)
    target = tmp_path / "passwd"
    target.write_text("root:x:0:0\n")
    code, err = _cli(capsys, "report", "--out", str(target), "--quiet")
    assert code == 2 and "argument --out: " in err and "not a folder" in err, err
    assert target.read_text() == "root:x:0:0\n"


def test_env_sizes_are_refused_up_front() -> None:
    import tracemalloc

    from fence_env.fence_patrol_v0 import parallel_env

    # Refused from the numbers, before allocating: the peak of what numpy and Python allocate
    # (tracemalloc sees numpy's buffers) stays far below the gigabytes these would have taken.
    peaks = []
    for kwargs, parameter in ((dict(num_segments=10**6, num_robots=10**6), "num_robots"),
                              (dict(num_segments=24, num_robots=3, tau=10**6), "num_segments")):
        tracemalloc.start()
        try:
            with pytest.raises(ParameterError, match="GiB") as info:
                parallel_env(**kwargs)  # before: 142 s and 1.3 GB; 3.8 GB
            peaks.append(tracemalloc.get_traced_memory()[1])
        finally:
            tracemalloc.stop()
        assert info.value.parameter == parameter
    # A million robots' territories are themselves a few hundred MB of Python tuples (measured
    # 267 MiB); what is refused is the engine's arrays beyond the 1 GiB limit.
    assert peaks[0] < 2**30
    assert peaks[1] < 64 * 2**20


def test_env_misuse_is_a_value_error() -> None:
    from analytic.errors import CallOrderError
    from fence_env.fence_patrol_v0 import env, parallel_env

    aec = env()
    aec.reset(seed=0)
    with pytest.raises(ParameterError, match="not in its action space") as info:
        aec.step(5)  # before: AssertionError
    assert info.value.parameter == "action"
    par = parallel_env(max_cycles=1)
    par.reset(seed=0)
    par.step({agent: 0 for agent in par.possible_agents})
    with pytest.raises(ValueError, match="finished episode") as stop:
        par.step({agent: 0 for agent in par.possible_agents})  # before: RuntimeError only
    assert isinstance(stop.value, CallOrderError) and isinstance(stop.value, RuntimeError)


def _interrupt_cli(argv: list[str], wait: float) -> tuple[float, int, str]:
    """Run ``fence-patrol ARGV`` in a child, SIGINT it after ``wait`` s; return the delay
    from the signal to the child's own report of the exit, its status and its stderr."""
    script = ("import signal, sys, time\n"
              "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
              "from fence_patrol import cli\n"
              "print('running', flush=True)\n"
              "code = cli.main(sys.argv[1:])\n"
              "print('exited', time.monotonic(), flush=True)\n"
              "sys.exit(code)\n")
    child = subprocess.Popen([sys.executable, "-c", script, *argv], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True,
                             env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "running"
        time.sleep(wait)
        assert child.poll() is None, "finished before the interrupt"
        sent = time.monotonic()
        child.send_signal(signal.SIGINT)
        out, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    words = out.split()
    assert words[0] == "exited", (out, err)
    return float(words[1]) - sent, child.returncode, err


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child needs POSIX")
@pytest.mark.parametrize(("argv", "wait"), [
    # before: SIGINT ignored for 15 s and more (one compiled call per start state)
    (["validate", "--n", "30000000", "--no-progress"], 3.0),
    (["findp", "--penetration-time", "100000"], 3.0),
    (["optimize", "--num-segments", "40", "--penetration-time", "60"], 3.0),
    # inside HiGHS' simplex (about 40 s of LP): before, SIGINT waited for the whole solve, and
    # an interrupted solver left for shutdown aborted the process (status -6)
    (["game", "--num-segments", "40", "--penetration-time", "45", "--tau", "2", "--window",
      "16", "--no-optimize"], 8.0),
])
def test_ctrl_c_stops_a_long_command_within_a_second_in_one_line(argv: list[str],
                                                                 wait: float) -> None:
    elapsed, code, err = _interrupt_cli(argv, wait=wait)
    assert code == 130, err
    assert err.startswith("fence-patrol: error: interrupted") and err.count("\n") == 1, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert 0.0 <= elapsed < 1.0, f"took {elapsed:.2f} s to stop"


def test_an_interrupt_inside_a_compiled_kernel_is_one_line() -> None:
    """Ctrl-C while numba converts a kernel's result arrives as a SystemError caused by the
    KeyboardInterrupt (seen in the validate test above): it is the interrupt, exit 130; any
    other SystemError still propagates."""
    from fence_patrol import cli

    def interrupted() -> None:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as err:
            raise SystemError("returned a result with an exception set") from err

    assert cli._caused_by_interrupt(_raised(interrupted))
    assert not cli._caused_by_interrupt(SystemError("something else"))


def _raised(function: Callable[[], None]) -> BaseException:
    try:
        function()
    except BaseException as err:
        return err
    raise AssertionError("nothing was raised")
