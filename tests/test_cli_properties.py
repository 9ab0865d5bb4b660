"""Property tests of the ``fence-patrol`` command line: any argument values give a result or one
line on stderr with exit status 2, never a traceback; NaN and infinities are refused where a
finite number is meant; JSON output holds no NaN.

Sizes are drawn small (d, t, n, ... at most a few dozen) so that every example runs in well
under a second; the numbers of examples are small here and larger under the ``slow`` marker.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from conftest import quick_optimize_policy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fence_patrol import cli

FAST = settings(max_examples=15, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])
SLOW = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@contextlib.contextmanager
def quick_optimizer() -> Iterator[None]:
    import analytic.optimize
    from fence_patrol.reports import analytic_report

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(analytic.optimize, "optimize_policy", quick_optimize_policy)
        patch.setattr(analytic_report, "optimize_policy", quick_optimize_policy)
        yield


def _no_constant(text: str) -> float:
    raise AssertionError(f"JSON output holds {text}")


def run(argv: list[str]) -> tuple[int, str, str]:
    """``cli.main(argv)`` with stdout and stderr captured; any exception fails the test."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, out.getvalue(), err.getvalue()


#: a deprecation note of an old spelling (--d, --t, --p-d), written as the flag is parsed
NOTE = re.compile(r"fence-patrol \w+: note: --(d|t|p-d) is deprecated, use --\S+")


def check(argv: list[str]) -> tuple[int, str, str]:
    """Success (status 0; with --json one JSON object without NaN), or a one-line error, 2;
    before the error line only the deprecation notes of old spellings in ``argv``."""
    code, out, err = run(argv)
    if code == 0:
        if "--json" in argv:
            json.loads(out, parse_constant=_no_constant)
        return code, out, err
    assert code == 2, (argv, code, err)
    assert out == "", (argv, out)
    *notes, last = err.splitlines() or [""]
    assert last.startswith("fence-patrol: error: ") and err.endswith("\n"), (argv, err)
    old = sum(arg in ("--d", "--t", "--p-d") for arg in argv)
    assert len(notes) <= old and all(NOTE.match(note) for note in notes), (argv, err)
    assert "Traceback" not in err
    return code, out, err


# ----------------------------------------------------------------------------- values
def integers(low: int, high: int) -> st.SearchStrategy[str]:
    return st.integers(low, high).map(str)


NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["nan", "inf", "-inf", "NaN", "1e400", "-0", "0.5", "1", "0", "1.0000001"]),
)
JUNK = st.one_of(st.text(max_size=6), st.sampled_from(["", " ", "1,2", "--d", "1_0", "0x3"]))


def value(good: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
    """Mostly plausible values, sometimes numbers of any kind or junk."""
    return st.one_of(good, good, NUMBERS, JUNK)


def probabilities(count: int) -> st.SearchStrategy[str]:
    one = st.one_of(st.floats(0, 1).map(repr), NUMBERS)
    return st.lists(one, min_size=1, max_size=count).map(",".join)


def start_state() -> st.SearchStrategy[str]:
    return st.tuples(st.integers(-1, 6), st.integers(-1, 2), st.integers(-1, 2)).map(
        lambda s: ",".join(map(str, s)))


MODEL_FLAGS: dict[str, st.SearchStrategy[str]] = {
    "--num-segments": value(integers(-1, 6)),
    "--penetration-time": value(integers(-1, 8)),
    "--tau": value(integers(-1, 2)),
    "--p-detect": value(st.floats(0, 1).map(repr)),
    "--topology": value(st.sampled_from(["line", "ring"])),
}
#: the deprecated spellings, drawn besides the canonical ones in one property test
OLD_MODEL_FLAGS: dict[str, st.SearchStrategy[str]] = {
    "--d": MODEL_FLAGS["--num-segments"], "--t": MODEL_FLAGS["--penetration-time"],
    "--p-d": MODEL_FLAGS["--p-detect"], "--num-robots": value(integers(-1, 3))}


def argv_for(command: str, flags: dict[str, st.SearchStrategy[str]],
             switches: tuple[str, ...] = ("--json",),
             positional: st.SearchStrategy[list[str]] | None = None
             ) -> st.SearchStrategy[list[str]]:
    """``[command, *positional, --flag value ..., switches ...]`` with a random subset."""

    @st.composite
    def build(draw: Callable[..., object]) -> list[str]:
        argv = [command]
        if positional is not None:
            argv += draw(positional)  # type: ignore[operator]
        chosen = draw(st.lists(st.sampled_from(sorted(flags)), unique=True))
        for flag in chosen:  # type: ignore[attr-defined]
            argv += [flag, draw(flags[flag])]  # type: ignore[list-item]
        argv += [s for s in switches if draw(st.booleans())]
        return argv

    return build()


PPD = argv_for("ppd", {**MODEL_FLAGS, "--p": probabilities(12), "--start": value(start_state())},
               ("--json", "--all-states"))
FINDP = argv_for("findp", {**MODEL_FLAGS, "--objective": value(st.sampled_from(
    ["strong", "strong_avg", "weak"])), "--start": value(start_state())}, ("--json", "--opp"))
OPTIMIZE = argv_for("optimize", {**MODEL_FLAGS, "--seed": value(integers(-1, 5)),
                                 "--start": value(start_state())}, ("--json",))
VALIDATE = argv_for("validate", {
    **MODEL_FLAGS, "--p": probabilities(12), "--n": value(integers(-1, 60)),
    "--seed": value(integers(-1, 5)), "--confidence": value(st.floats(0, 1).map(repr)),
    "--chains": value(integers(-1, 4)), "--chain-steps": value(integers(-1, 60)),
    "--burn-in": value(integers(-1, 20))}, ("--json", "--no-progress", "--cells"))


def _small_model(argv: list[str]) -> bool:
    """Whether the d and t of argv are small enough for the optimiser to be quick."""
    def get(flag: str, default: int) -> int:
        values = [argv[i + 1] for i in range(1, len(argv) - 1) if argv[i] == flag]
        text = values[-1] if values else str(default)
        return int(text) if text.strip().lstrip("+-").isdigit() else 0

    return get("--num-segments", 8) <= 4 and get("--penetration-time", 12) <= 6


# ----------------------------------------------------------------------------- properties
@FAST
@given(PPD)
def test_ppd_any_arguments(argv: list[str]) -> None:
    check(argv)


@FAST
@given(FINDP)
def test_findp_any_arguments(argv: list[str]) -> None:
    check(argv)


@FAST
@given(OPTIMIZE)
def test_optimize_any_arguments(argv: list[str]) -> None:
    if not _small_model(argv):
        argv = [*argv, "--num-segments", "3", "--penetration-time", "4"]  # a later flag wins:
        # keep the optimiser quick
    with quick_optimizer():
        check(argv)


@FAST
@given(VALIDATE)
def test_validate_any_arguments(argv: list[str]) -> None:
    check(argv)


@FAST
@given(argv_for("ppd", {**MODEL_FLAGS, **OLD_MODEL_FLAGS, "--start": value(start_state())},
                ("--json",)))
def test_old_and_canonical_spellings_mixed(argv: list[str]) -> None:
    """Old spellings drawn with the canonical ones (``--d`` against ``--num-segments`` too):
    a result or the one error line, after their notes only."""
    check(argv)


@FAST
@given(st.lists(JUNK, max_size=3),
       st.lists(st.sampled_from(["--mc-fences", "--mc-steps", "--seed", "--optimize-seed",
                                 "--optimize-restarts", "--optimize-iterations"]), max_size=3),
       st.lists(NUMBERS, min_size=3, max_size=3))
def test_evaluate_any_arguments(run_dirs: list[str], flags: list[str],
                                numbers: list[str]) -> None:
    # run folders that do not exist (or are not run folders): one line, exit 2
    argv = ["evaluate", *(f"/nonexistent/{d}" for d in run_dirs[:1])]
    for flag, number in zip(flags, numbers, strict=False):
        argv += [flag, number]
    code, _, _ = check([*argv, "--quiet"])
    assert code == 2


@FAST
@given(st.lists(st.one_of(JUNK, st.sampled_from(["ppd", "--json", "-h", "report"])),
                max_size=4))
def test_any_command_line(argv: list[str]) -> None:
    if "-h" in argv or "--help" in argv:
        return  # help prints and exits 0
    if argv[:1] == ["report"]:
        return  # writes files: covered by test_report_bad_values
    check(argv)


@pytest.mark.parametrize(("command", "flag"), [
    ("ppd", "--p-d"), ("ppd", "--p"), ("findp", "--p-d"), ("validate", "--p-d"),
    ("validate", "--p"), ("validate", "--confidence"), ("ppd", "--d"), ("findp", "--t"),
    ("validate", "--n"), ("ppd", "--p-detect"), ("ppd", "--num-segments"),
    ("findp", "--penetration-time"), ("validate", "--p-detect")])
@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "NaN", "1e400"])
def test_non_finite_numbers_are_refused(command: str, flag: str, bad: str) -> None:
    code, _, err = check([command, flag, bad])
    # argparse names every spelling of the option: "--p-detect/--p-d"
    assert code == 2 and re.search(rf"argument (?:\S+/)?{re.escape(flag)}(?:/\S+)?: ", err), err


@pytest.mark.parametrize("argv", [
    ["report", "--d", "0"], ["report", "--p-d", "nan"], ["report", "--tau", "x"],
    ["report", "--objective", "best"], ["report", "--seed", "-1"]])
def test_report_bad_values(argv: list[str], tmp_path: Path) -> None:
    code, _, err = check([*argv, "--out", str(tmp_path / "rep"), "--quiet"])
    assert code == 2 and "argument --" in err
    assert not (tmp_path / "rep").exists()


def test_json_output_has_no_nan(tmp_path: Path) -> None:
    # d = 1: no unoccupied segment, values that could be NaN come out as null or numbers
    code, out, _ = check(["ppd", "--num-segments", "1", "--penetration-time", "2", "--json"])
    assert code == 0
    json.loads(out, parse_constant=_no_constant)


# ----------------------------------------------------------------------------- slow variants
@pytest.mark.slow
@SLOW
@given(st.one_of(PPD, FINDP, VALIDATE))
def test_many_command_lines(argv: list[str]) -> None:
    check(argv)


@pytest.mark.slow
@SLOW
@given(OPTIMIZE)
def test_many_optimize_command_lines(argv: list[str]) -> None:
    if not _small_model(argv):
        argv = [*argv, "--num-segments", "3", "--penetration-time", "4"]
    with quick_optimizer():
        check(argv)


def test_too_large_a_table_is_refused_up_front() -> None:
    # the analytic core refuses a table over its memory budget before allocating it
    code, _, err = check(["ppd", "--num-segments", "1000000"])
    assert code == 2 and err.startswith("fence-patrol: error: argument --num-segments: ")
