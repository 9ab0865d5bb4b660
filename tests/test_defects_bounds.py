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
