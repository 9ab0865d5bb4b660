"""The ``fence-patrol`` command line: outputs agree with the library, bad input exits 2.

Small models throughout (d = 4, t = 6) so that every subcommand runs in well under a second.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import quick_optimize_policy

from analytic.errors import ParameterError
from analytic.objectives import policy_value, state_values
from analytic.optimize import find_p, opp_table
from analytic.ppd import ppd_table
from fence_patrol import cli

D, T, TAU, P_D = 4, 6, 1, 0.8
DEFAULT_P_D = cli.DEFAULT_P_D
SMALL = ["--num-segments", str(D), "--penetration-time", str(T), "--p-detect", str(P_D)]
#: an even smaller model for the report, which runs three optimisations
TINY = ["--num-segments", "2", "--penetration-time", "3"]
MODEL_KEYS = {"d", "t", "tau", "p_d", "topology"}


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def run_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, Any]:
    code, out, err = run_cli(capsys, *argv, "--json")
    assert code == 0, err
    document = json.loads(out)
    assert document["schema_version"] == cli.SCHEMA_VERSION
    assert document["command"] == argv[0]
    return document


def console_script() -> list[str]:
    """``python -m fence_patrol.cli``: this checkout's code (an installed ``fence-patrol`` may
    be another checkout's); :func:`test_entry_point` checks what the script runs."""
    return [sys.executable, "-m", "fence_patrol.cli"]


def test_entry_point() -> None:
    pyproject = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    assert 'fence-patrol = "fence_patrol.cli:main"' in pyproject


def run_process(*argv: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*console_script(), *argv], capture_output=True, text=True,
                          timeout=600, cwd=cwd, env={**os.environ, "PYTHONWARNINGS": "ignore"},
                          check=False)


# ----------------------------------------------------------------------------- ppd
def test_ppd_json_every_free_state_matches_library(capsys: pytest.CaptureFixture[str]) -> None:
    doc = run_json(capsys, "ppd", *SMALL, "--p", "0.3")
    assert set(doc) == {"schema_version", "command", "model", "policy", "states", "ppd",
                        "strong", "weak"}
    assert doc["model"] == {"d": D, "t": T, "tau": TAU, "p_d": P_D, "topology": "line"}
    assert doc["policy"] == {"kind": "constant", "straight": np.full((D, 2), 0.3).tolist()}
    table = ppd_table(D, T, TAU, P_D, 0.3)
    strong, weak = state_values(table)
    expected_states = [[pos, h, 0] for pos in range(D) for h in (0, 1)]
    assert doc["states"] == expected_states
    for state, row, s_value, w_value in zip(doc["states"], doc["ppd"], doc["strong"],
                                            doc["weak"], strict=True):
        np.testing.assert_allclose(row, table[tuple(state)], rtol=0, atol=1e-15)
        assert s_value == pytest.approx(strong[tuple(state)], abs=1e-15)
        assert w_value == pytest.approx(weak[tuple(state)], abs=1e-15)


def test_ppd_per_state_policy_ring_tau2_all_states(capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(3)
    policy = rng.uniform(0, 1, (D, 2))
    values = ",".join(repr(float(v)) for v in policy.ravel())
    doc = run_json(capsys, "ppd", *SMALL, "--tau", "2", "--topology", "ring", "--p", values,
                   "--all-states")
    assert doc["policy"]["kind"] == "per_state"
    np.testing.assert_array_equal(doc["policy"]["straight"], policy)
    table = ppd_table(D, T, 2, P_D, policy, "ring")
    assert len(doc["states"]) == 2 * D * 2
    assert {tuple(s) for s in doc["states"]} == {(p, h, c) for p in range(D) for h in (0, 1)
                                                 for c in (0, 1)}
    for state, row in zip(doc["states"], doc["ppd"], strict=True):
        np.testing.assert_allclose(row, table[tuple(state)], rtol=0, atol=1e-15)


def test_ppd_start_state_and_text_table(capsys: pytest.CaptureFixture[str]) -> None:
    doc = run_json(capsys, "ppd", *SMALL, "--start", "2,1,0")
    assert doc["states"] == [[2, 1, 0]]
    table = ppd_table(D, T, TAU, P_D, cli.DEFAULT_P)
    np.testing.assert_allclose(doc["ppd"][0], table[2, 1, 0], atol=1e-15)

    code, out, _ = run_cli(capsys, "ppd", *SMALL, "--start", "2,1")
    assert code == 0
    lines = out.strip().splitlines()
    header = next(line for line in lines if line.split()[:3] == ["pos", "head", "c"])
    assert header.split()[3:] == [*(f"j={j}" for j in range(D)), "strong", "weak"]
    row = lines[-1].split()
    assert row[:3] == ["2", "-1", "0"]
    assert [float(v) for v in row[3:3 + D]] == pytest.approx(table[2, 1, 0], abs=5e-5)


def test_default_model_is_the_documented_one(capsys: pytest.CaptureFixture[str]) -> None:
    doc = run_json(capsys, "ppd", "--start", "0,0,0")
    assert doc["model"] == {"d": 8, "t": 12, "tau": 1, "p_d": 0.9, "topology": "line"}
    code, out, _ = run_cli(capsys, "ppd", "--help")
    assert code == 0
    assert "d=8, t=12, tau=1, p_d=0.9" in out


# ----------------------------------------------------------------------------- findp, optimize
@pytest.mark.parametrize("objective", ["strong", "strong_avg", "weak"])
def test_findp_json_matches_library(capsys: pytest.CaptureFixture[str], objective: str) -> None:
    doc = run_json(capsys, "findp", *SMALL, "--objective", objective)
    assert set(doc) == {"schema_version", "command", "model", "objective", "start", "p",
                        "value"}
    assert doc["start"] is None
    p, value = find_p(D, T, TAU, P_D, objective)
    assert (doc["p"], doc["value"]) == (p, value)


def test_findp_start_and_opp(capsys: pytest.CaptureFixture[str]) -> None:
    doc = run_json(capsys, "findp", *SMALL, "--start", "1,0,0", "--objective", "weak")
    assert doc["start"] == [1, 0, 0]
    assert (doc["p"], doc["value"]) == find_p(D, T, TAU, P_D, "weak", start=(1, 0, 0))

    doc = run_json(capsys, "findp", *SMALL, "--opp")
    best_p, best_value = opp_table(D, T, TAU, P_D, "strong")
    np.testing.assert_array_equal(doc["opp"]["p"], best_p)
    np.testing.assert_array_equal(doc["opp"]["value"], best_value)

    code, out, err = run_cli(capsys, "findp", *SMALL)
    assert code == 0 and not err
    p, value = find_p(D, T, TAU, P_D, "strong")
    assert out.strip().splitlines()[-1].split() == ["strong", f"{p:.6f}", f"{value:.6f}"]


@pytest.mark.usefixtures("quick_optimizer")
def test_optimize_json_matches_library(capsys: pytest.CaptureFixture[str]) -> None:
    doc = run_json(capsys, "optimize", *SMALL, "--objective", "strong", "--seed", "1")
    assert set(doc) == {"schema_version", "command", "model", "objective", "start", "seed",
                        "straight", "value", "findp"}
    result = quick_optimize_policy(D, T, TAU, P_D, "strong", seed=1)
    np.testing.assert_array_equal(doc["straight"], result.straight)
    assert doc["value"] == pytest.approx(float(result.value), abs=1e-12)
    # The reported value is the exact value of the reported table.
    assert doc["value"] == pytest.approx(
        policy_value(D, T, TAU, P_D, np.array(doc["straight"]), "strong"), abs=1e-9)
    p, value = find_p(D, T, TAU, P_D, "strong")
    assert doc["findp"] == {"p": p, "value": value}
    assert doc["value"] >= value - 1e-12


def test_optimize_search_reports_the_best_of_its_runs(capsys: pytest.CaptureFixture[str],
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    import analytic.optimize as optimize_module

    calls: list[tuple[int, int, int]] = []

    def small(*args: Any, seed: int = 0, restarts: int = 16, iterations: int = 300,
              **kwargs: Any) -> Any:
        calls.append((seed, restarts, iterations))  # the search's grid, at a small budget
        return quick_optimize_policy(*args, seed=seed, **kwargs)

    monkeypatch.setattr(optimize_module, "optimize_policy", small)
    doc = run_json(capsys, "optimize", *SMALL, "--objective", "strong", "--seed", "2",
                   "--search")
    seeds = [2, 3, 4, 5]
    assert doc["search"] == {"seeds": seeds,
                             "settings": [list(p) for p in optimize_module.SEARCH_SETTINGS]}
    assert calls == [(s, r, i) for s in seeds for r, i in optimize_module.SEARCH_SETTINGS]
    best = max(quick_optimize_policy(D, T, TAU, P_D, "strong", seed=s).value for s in seeds)
    assert doc["value"] == pytest.approx(float(best), abs=1e-12)
    assert doc["value"] == pytest.approx(
        policy_value(D, T, TAU, P_D, np.array(doc["straight"]), "strong"), abs=1e-9)


@pytest.mark.usefixtures("quick_optimizer")
def test_optimize_text_table(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(capsys, "optimize", *SMALL, "--objective", "weak")
    assert code == 0
    rows = [line.split() for line in out.splitlines() if line.split()[:1] in
            [[str(pos)] for pos in range(D)]]
    assert len(rows) == D
    assert rows[D - 1][1] == "forced" and rows[0][2] == "forced"  # outward ends turn
    assert "FindP constant p=" in out and "gain" in out


# ----------------------------------------------------------------------------- report
@pytest.mark.usefixtures("quick_optimizer")
def test_report_subcommand_json(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out_dir = tmp_path / "rep"
    doc = run_json(capsys, "report", *TINY, "--out", str(out_dir), "--quiet")
    assert set(doc) == {"schema_version", "command", "model", "objective", "out_dir", "files",
                        "values"}
    names = sorted(Path(f).name for f in doc["files"])
    assert names == sorted(["report.md", "report.json", *cli_report_figures()])
    for path in doc["files"]:
        assert Path(path).stat().st_size > 0
    assert doc["values"]["findp"]["strong"]["p"] == find_p(2, 3, 1, DEFAULT_P_D, "strong")[0]


def cli_report_figures() -> list[str]:
    from fence_patrol.reports.analytic_report import FIGURE_FILES

    return list(FIGURE_FILES.values())


def test_free_turns_and_one_row(capsys: pytest.CaptureFixture[str]) -> None:
    """``--tau 0`` (free turns) and ``ppd --start`` (one row, no table)."""
    code, out, _ = run_cli(capsys, "ppd", "--num-segments", "4", "--penetration-time", "3",
                           "--tau", "0", "--p-detect", "1", "--p", "1", "--start", "1,0,0",
                           "--json")
    assert code == 0
    doc = json.loads(out)
    assert doc["ppd"] == [[0.0, 1.0, 1.0, 1.0]] and doc["strong"] == [0.0]
    code, out, _ = run_cli(capsys, "findp", "--num-segments", "8", "--penetration-time", "5",
                           "--tau", "0", "--p-detect", "1", "--objective", "blind", "--json")
    assert code == 0
    assert json.loads(out)["value"] == pytest.approx(5 / 14, abs=1e-12)


# ----------------------------------------------------------------------------- bad input
BAD_INPUTS: list[tuple[list[str], str]] = [
    (["ppd", "--num-segments", "0"], "--num-segments"),
    (["ppd", "--num-segments", "two"], "--num-segments"),
    (["ppd", "--d", "0"], "--d"),  # a value that does not parse: argparse's line, no note
    (["ppd", "--d", "two"], "--d"),
    (["findp", "--t", "0"], "--penetration-time/--t"),  # the alias named with it
    (["findp", "--penetration-time", "1.5"], "--penetration-time/--t"),
    (["optimize", "--tau", "-1"], "--tau"),
    (["ppd", "--num-segments", "1", "--tau", "0"], "--tau"),  # free turns need d >= 2
    (["ppd", "--tau", "0", "--start", "0,0,1"], "--start"),
    (["ppd", "--p-detect", "0"], "--p-detect/--p-d"),
    (["ppd", "--p-d", "1.5"], "--p-detect/--p-d"),
    (["findp", "--p-detect", "nan"], "--p-detect/--p-d"),
    (["ppd", "--p", "-0.1"], "--p"),
    (["ppd", "--p", "1.01"], "--p"),
    (["ppd", "--p", "nan"], "--p"),
    (["ppd", "--p", "inf"], "--p"),
    (["ppd", "--num-segments", "3", "--p", "0.1,0.2,0.3"], "--p"),
    (["ppd", "--p", "0.5,,0.5"], "--p"),
    (["ppd", "--start", "1,2,0"], "--start"),
    (["ppd", "--start", "1;0;0"], "--start"),
    (["ppd", "--start", "1,0,0,0"], "--start"),
    (["ppd", "--start", "-1,0,0"], "--start"),
    (["findp", "--num-segments", "4", "--start", "4,0,0"], "--start"),
    (["optimize", "--tau", "2", "--start", "0,0,2"], "--start"),
    (["findp", "--objective", "average"], "--objective"),
    (["ppd", "--topology", "circle"], "--topology"),
    (["optimize", "--seed", "-3"], "--seed"),
    (["findp", "--start", "0,0,0", "--opp"], "--opp"),
]


@pytest.mark.parametrize(("argv", "argument"), BAD_INPUTS,
                         ids=[" ".join(argv) for argv, _ in BAD_INPUTS])
def test_bad_input_one_line_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str],
                                   argument: str) -> None:
    code, out, err = run_cli(capsys, *argv)
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1, err
    assert err.startswith(f"fence-patrol: error: argument {argument}: "), err


#: command lines whose old spellings parse and whose error comes after parsing, the flag the
#: error names (the canonical one: the notes already gave it), and the notes before it
OLD_SPELLING_ERRORS: list[tuple[list[str], str, list[str]]] = [
    (["ppd", "--d", "1", "--tau", "0"], "--tau", ["--d 1"]),
    (["ppd", "--d", "1000000"], "--num-segments", ["--d 1000000"]),
    (["findp", "--d", "4", "--t", "5", "--start", "4,0,0"], "--start", ["--d 4", "--t"]),
    (["optimize", "--p-d", "0.5", "--start", "0,0,2"], "--start", ["--p-d"]),
    (["game", "--t", "1000000000000000000"], "--penetration-time", ["--t"]),
    (["report", "--d", "3", "--num-segments", "7", "--num-robots", "2", "--quiet"], "--d",
     ["--d 3"]),
    (["validate", "--d", "3", "--p-d", "0.5", "--p", "0.1,0.2"], "--p", ["--d 3", "--p-d"]),
]


def _note(old: str, prog: str) -> str:
    """The deprecation note of ``old`` (``--d D`` with its value) on ``fence-patrol PROG``."""
    flag, _, value = old.partition(" ")
    advice = {"--t": "--penetration-time (the same setting)",
              "--p-d": "--p-detect (the same setting)",
              "--d": f"--num-segments {value} on one robot, or --num-segments K*{value} "
                     f"--num-robots K (the same setting)"}[flag]
    return f"fence-patrol {prog}: note: {flag} is deprecated, use {advice}"


@pytest.mark.parametrize(("argv", "argument", "old"), OLD_SPELLING_ERRORS,
                         ids=[" ".join(argv) for argv, _, _ in OLD_SPELLING_ERRORS])
def test_old_spellings_note_then_one_error_line(capsys: pytest.CaptureFixture[str],
                                                argv: list[str], argument: str,
                                                old: list[str], tmp_path: Path) -> None:
    """The contract of an error with old spellings: each old spelling's note as it is parsed,
    then the one error line, last, exit status 2, nothing on stdout."""
    if argv[0] == "report":
        argv = [*argv, "--out", str(tmp_path / "rep")]
    code, out, err = run_cli(capsys, *argv)
    assert code == 2 and out == ""
    *notes, error = err.splitlines()
    assert notes == [_note(o, argv[0]) for o in old]
    assert error.startswith(f"fence-patrol: error: argument {argument}: "), err
    assert not (tmp_path / "rep").exists()


def test_missing_command_and_unknown_flag(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in ([], ["ppd", "--bogus"], ["frobnicate"]):
        code, _, err = run_cli(capsys, *argv)
        assert code == 2 and err.count("\n") == 1 and err.startswith("fence-patrol: error: ")


def test_library_value_error_is_one_line(capsys: pytest.CaptureFixture[str],
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    import analytic.optimize

    def failing_find_p(*args: object, **kwargs: object) -> tuple[float, float]:
        raise ParameterError("p_d", "p_d must be in (0, 1], got\nsomething odd")

    monkeypatch.setattr(analytic.optimize, "find_p", failing_find_p)
    code, out, err = run_cli(capsys, "findp", *SMALL)
    assert code == 2 and out == ""
    assert err == ("fence-patrol: error: argument --p-detect: p_d must be in (0, 1], got "
                   "something odd\n")


@pytest.mark.usefixtures("quick_optimizer")
def test_unwritable_out_dir_is_one_line(capsys: pytest.CaptureFixture[str],
                                        tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    code, out, err = run_cli(capsys, "report", *TINY, "--quiet", "--out", str(blocker / "rep"))
    # refused before the work (issue 22), as a bad flag: exit status 2
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("fence-patrol: error: argument --out: "), err


# ----------------------------------------------------------------------------- subcommands
def test_every_subcommand_module_is_called_directly(capsys: pytest.CaptureFixture[str],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    seen: dict[str, Any] = {}
    for name in ("validate", "evaluate"):
        fake = types.SimpleNamespace(HELP=f"fake {name}", DESCRIPTION="fake")

        def add_arguments(parser: Any) -> None:
            parser.add_argument("run_dir", nargs="?")
            parser.add_argument("--n", type=int, default=1)

        def run(args: Any, name: str = name) -> int:
            seen[name] = {k: v for k, v in vars(args).items() if k in ("run_dir", "n")}
            return 7

        fake.add_arguments = add_arguments
        fake.run = run
        monkeypatch.setitem(cli.COMMANDS, name, fake)
    assert cli.main(["validate", "--n", "5"]) == 7
    assert seen["validate"] == {"run_dir": None, "n": 5}
    assert cli.main(["evaluate", "runs/x", "--n", "2"]) == 7
    assert seen["evaluate"] == {"run_dir": "runs/x", "n": 2}
    code, _, err = run_cli(capsys, "validate", "--n", "x")
    assert code == 2 and err.startswith("fence-patrol: error: argument --n: ")


def test_cli_imports_no_module_by_name() -> None:
    source = Path(cli.__file__).read_text(encoding="utf-8")
    assert "importlib" not in source and "__import__" not in source


# ----------------------------------------------------------------------------- subprocess
def test_console_script_subcommands() -> None:
    ppd = run_process("ppd", *SMALL, "--p", "0.6", "--start", "0,0,0", "--json")
    assert ppd.returncode == 0, ppd.stderr
    np.testing.assert_allclose(json.loads(ppd.stdout)["ppd"][0],
                               ppd_table(D, T, TAU, P_D, 0.6)[0, 0, 0], atol=1e-15)
    findp = run_process("findp", *SMALL, "--objective", "strong_avg", "--json")
    assert findp.returncode == 0, findp.stderr
    assert json.loads(findp.stdout)["p"] == find_p(D, T, TAU, P_D, "strong_avg")[0]
    optimize = run_process("optimize", *TINY)
    assert optimize.returncode == 0 and "optimised per-state" in optimize.stdout
    help_text = run_process("--help")
    assert help_text.returncode == 0
    for command in ("ppd", "findp", "optimize", "report", "validate", "evaluate"):
        assert command in help_text.stdout


QUICK_MAIN = """
import sys
from functools import partial
import analytic.optimize
from fence_patrol.reports import analytic_report
from fence_patrol.cli import main
quick = partial(analytic.optimize.optimize_policy, restarts=2, iterations=40, polish_sweeps=1)
analytic.optimize.optimize_policy = analytic_report.optimize_policy = quick
sys.exit(main(sys.argv[1:]))
"""


def test_report_in_a_subprocess_relative_out(tmp_path: Path) -> None:
    # A separate process running main() (the optimiser's budget cut as in quick_optimizer:
    # the default spends seconds per objective); --out is taken relative to the cwd.
    report = subprocess.run([sys.executable, "-c", QUICK_MAIN, "report", *TINY, "--out", "rep"],
                            capture_output=True, text=True, timeout=600, cwd=tmp_path,
                            check=False)
    assert report.returncode == 0, report.stderr
    assert report.stdout.splitlines()[-1] == "wrote rep/report.md"
    assert "report: 100%" in report.stderr  # the progress bar goes to stderr
    assert (tmp_path / "rep" / "report.md").stat().st_size > 0


def test_console_script_bad_input_no_traceback() -> None:
    result = run_process("findp", "--num-segments", "4", "--start", "9,0,0")
    assert result.returncode == 2
    assert result.stdout == ""
    assert result.stderr.splitlines() == [
        "fence-patrol: error: argument --start: position must be < d=4, got 9 in '9,0,0'"]


# ----------------------------------------------------------------------------- help and defaults
#: "default: X" or "default X" up to ")" or ";" (not "the default budget", "torch's default;")
_DEFAULT_STATEMENT = re.compile(r"\bdefault(?::\s*|\s+(?!budget))([^);]*)")


def _stated(value: str) -> str:
    """A default as the help states it (up to a ';'), a number's thousands separators dropped."""
    text = value.split(";")[0].strip().strip("'")
    return text.replace(",", "") if re.fullmatch(r"\d{1,3}(,\d{3})+", text) else text


def _as_stated(default: object) -> str:
    if isinstance(default, list | tuple):
        return ",".join(str(item) for item in default) if len(default) > 1 else str(default[0])
    return str(default)


def _help_texts() -> list[tuple[str, str, object, str]]:
    """(command, flag, actual default, help with %(default)s expanded) of every option."""
    import argparse
    import dataclasses

    from agents.training import patrol

    train_defaults = {f.name: f.default for f in dataclasses.fields(patrol.Args)}
    parsers = {"train.py": patrol.build_parser("train.py")}
    sub = next(a for a in cli.build_parser()._actions
               if isinstance(a, argparse._SubParsersAction))
    parsers.update(sub.choices)
    rows = []
    for command, parser in parsers.items():
        formatter = parser._get_formatter()
        for action in parser._actions:
            if not action.option_strings or action.help in (None, argparse.SUPPRESS) \
                    or action.dest == "help":
                continue
            default = action.default
            if default is argparse.SUPPRESS:  # train's flags: the dataclass holds the default
                default = train_defaults.get(action.dest, argparse.SUPPRESS)
            text = " ".join(formatter._expand_help(action).split())
            rows.append((command, action.option_strings[0], default, text))
    return rows


def test_every_help_states_the_actual_default_once() -> None:
    import argparse

    from agents.training import patrol

    train_defaults = {name: field.default for name, field in
                      patrol.Args.__dataclass_fields__.items()}
    rows = _help_texts()
    assert len(rows) > 80 and {command for command, *_ in rows} >= {"train.py", "train",
                                                                   "evaluate", "validate"}
    for command, flag, default, text in rows:
        statements = _DEFAULT_STATEMENT.findall(text)
        where = f"{command} {flag}: {text!r}"
        assert len(statements) <= 1, where  # each default printed once
        if default in (None, False, argparse.SUPPRESS) or default == []:
            # no value to state; a number said to be train.py's is the trainer's default
            dest = flag.lstrip("-").replace("-", "_")
            claims = " ".join(text for text in statements if "train.py" in text)
            for number in re.findall(r"\b\d[\d,]*\b", claims):
                assert dest in train_defaults, where
                assert int(number.replace(",", "")) == train_defaults[dest], where
            continue
        assert len(statements) == 1, where
        stated, actual = _stated(statements[0]), _as_stated(default)
        if re.fullmatch(r"[\d.e+-]+", stated) and not isinstance(default, str):
            assert float(stated) == float(actual), where
        else:
            assert stated == actual, where
