"""Property tests of train.py's argument checks (issue 7.3): success or one line, exit 2.

Hypothesis draws arbitrary values for every flag (huge and negative integers, NaN, infinities,
arbitrary text) and runs ``main([... , "--dry-run"])``, which checks everything and
trains nothing. The outcome must be exit status 0 with the settings as JSON, or exit status 2
with exactly one line ``train.py: error: ...`` on stderr; never a traceback, and nothing is
written (the runs folder is not even created).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import json
import math
import tempfile
import typing
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.training import patrol as train
from analytic.errors import ParameterError
from fence_patrol.reports.evaluation import REPORT_WRITER

#: train.py's command line: the patrol PPO with the report writer
main = functools.partial(train.main, report=REPORT_WRITER)

FIELDS = {f.name: f for f in dataclasses.fields(train.Args)}
TYPES = typing.get_type_hints(train.Args)
#: flags drawn by the tests (runs_dir and resume are set by the test itself)
DRAWN = [name for name in FIELDS if name not in ("runs_dir", "resume")]

_ints = st.one_of(st.integers(-3, 40), st.integers(-(10**12), 10**12),
                  st.sampled_from([0, 1, 2**31, 2**63, 10**9, 100_000_000]))
_floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.floats(0.0, 1.0), st.sampled_from([0.0, 1.0, 1e-3, -0.0, 1e300]))
_texts = st.one_of(st.text(max_size=12), st.sampled_from(
    ["random", "full_knowledge", "all", "section", "team", "fence", "..", ".", "a/b", "ok_1"]))


def _value(name: str) -> st.SearchStrategy[Any]:
    kind = TYPES[name]
    if kind is bool:
        return st.booleans()
    if kind is int:
        return st.one_of(_ints, _texts)  # text: argparse must refuse a non-integer
    if kind is float:
        return st.one_of(_floats, _ints, _texts)
    return _texts


def _argv(values: dict[str, Any]) -> list[str]:
    argv: list[str] = []
    for name, value in values.items():
        flag = train.flag(name)
        if isinstance(value, bool) and TYPES[name] is bool:
            argv.append(flag if value else "--no-" + flag[2:])
        else:
            text = repr(value) if isinstance(value, float) else str(value)
            argv.append(f"{flag}={text}")  # '=' keeps a value starting with '-' a value
    return argv


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as stop:
            code = stop.code if isinstance(stop.code, int) else 1
    return code, out.getvalue(), err.getvalue()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sets(st.sampled_from(DRAWN), max_size=6)
       .flatmap(lambda keys: st.fixed_dictionaries({k: _value(k) for k in sorted(keys)})))
def test_dry_run_succeeds_or_fails_with_one_line(values: dict[str, Any]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp) / "runs"
        code, out, err = _run([*_argv(values), "--runs-dir", str(runs), "--dry-run"])
        assert "Traceback" not in err
        if code == 0:
            settings_list = json.loads(out)
            assert isinstance(settings_list, list) and settings_list
            for name, value in values.items():
                if isinstance(value, float) and math.isfinite(value) and TYPES[name] is float:
                    assert settings_list[0][name] == value
        else:
            assert code == 2, (values, err)
            assert err.startswith("train.py: error: ") and err.count("\n") == 1, err
        assert not runs.exists()  # a dry run writes nothing


@settings(max_examples=200, deadline=None)
@given(st.fixed_dictionaries({}, optional={name: (_floats if TYPES[name] is float else _ints)
                                           for name in DRAWN if TYPES[name] in (int, float)}))
def test_check_args_raises_only_parameter_errors_naming_a_field(values: dict[str, Any]) -> None:
    args = train.Args(**{k: (float(v) if TYPES[k] is float else v) for k, v in values.items()})
    try:
        train.check_args(args)
    except ParameterError as err:
        assert err.parameter in FIELDS, err.parameter
        assert "\n" not in str(err)
    else:  # accepted: every float is finite and every bound holds
        for name in values:
            value = getattr(args, name)
            assert not (isinstance(value, float) and not math.isfinite(value))
            if name in train.LIMITS:
                low, high = train.LIMITS[name]
                assert low <= value <= high


@settings(max_examples=50, deadline=None)
@given(st.text(max_size=30))
def test_resume_of_arbitrary_paths_is_one_line(path: str) -> None:
    code, _out, err = _run(["--resume", path or ".", "--dry-run"])
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
