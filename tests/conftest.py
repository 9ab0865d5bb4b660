"""Helpers and fixtures shared by the test files.

Helpers are imported by name (``from conftest import random_policy``): pytest puts this folder
on ``sys.path`` (the default ``prepend`` import mode).
"""

from __future__ import annotations

import itertools
import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agents.ray_token import token_file

# the real one, taken before any test stands a quick one in for it
from analytic.optimize import optimize_policy as _optimize_policy

_OWN_INDUCTOR_CACHE: list[str] = []


def pytest_configure(config: pytest.Config) -> None:
    """torch's inductor makes ``/tmp/torchinductor_<user>`` when TorchRL's modules are imported;
    the tests give it a temporary folder of their own (removed at the end), so that they leave
    no folder in /tmp. xdist workers inherit the controller's."""
    if "TORCHINDUCTOR_CACHE_DIR" not in os.environ:
        import tempfile

        folder = tempfile.mkdtemp(prefix="fence-patrol-tests-inductor-")
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = folder
        _OWN_INDUCTOR_CACHE.append(folder)


def pytest_unconfigure(config: pytest.Config) -> None:
    import shutil

    for folder in _OWN_INDUCTOR_CACHE:
        shutil.rmtree(folder, ignore_errors=True)
        os.environ.pop("TORCHINDUCTOR_CACHE_DIR", None)


@pytest.fixture(autouse=True, scope="session")
def _ray_token_outside_home(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """A Ray token file in a temporary folder for every Ray the tests start.

    Ray 2.60 writes ``~/.ray/auth_token`` for a new local cluster unless it is given a token;
    the project's own starters give one (``fence_patrol.experiments.sweep.ray_session``,
    ``agents.training.rllib``), and tests that start ``ray.cluster_utils.Cluster`` themselves
    get this one, so that the tests write nothing under the home folder.
    """
    if "RAY_AUTH_TOKEN_PATH" in os.environ or "RAY_AUTH_TOKEN" in os.environ:
        yield
        return
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token_file(tmp_path_factory.mktemp("ray-token")))
    try:
        yield
    finally:
        os.environ.pop("RAY_AUTH_TOKEN_PATH", None)


def random_policy(rng: np.random.Generator, d: int) -> np.ndarray:
    """A per-state policy (d, 2) with some exact 0/1 entries (deterministic states)."""
    policy = rng.uniform(size=(d, 2))
    pure = rng.uniform(size=(d, 2)) < 0.3
    policy[pure] = rng.integers(0, 2, size=int(pure.sum()))
    return policy


def all_states(d: int, tau: int) -> list[tuple[int, int, int]]:
    """Every robot state ``(pos, h, c)`` of a section (``c < max(tau, 1)``)."""
    return list(itertools.product(range(d), range(2), range(max(tau, 1))))


def chi2_quantile_999(df: int) -> float:
    """0.999 quantile of chi-square(df), Wilson-Hilferty approximation (no scipy needed)."""
    z = 3.0902
    a = 2.0 / (9.0 * df)
    return df * (1.0 - a + z * math.sqrt(a)) ** 3


def quick_optimize_policy(*args: Any, **kwargs: Any) -> Any:
    """``optimize_policy`` with a small search budget (the default takes seconds per call):
    tests that use it check that a caller shows what the optimiser returns, not the optimiser."""
    return _optimize_policy(*args, restarts=2, iterations=40, polish_sweeps=1, **kwargs)


@pytest.fixture
def quick_optimizer(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every caller of ``optimize_policy`` (the CLI, the analytic report) gets the quick one."""
    import analytic.optimize
    from fence_patrol.reports import analytic_report

    monkeypatch.setattr(analytic.optimize, "optimize_policy", quick_optimize_policy)
    monkeypatch.setattr(analytic_report, "optimize_policy", quick_optimize_policy)


def process_gone(pid: int) -> bool:
    """Whether process ``pid`` has exited (no ``/proc`` entry, or a zombie waiting to be reaped)."""
    from pathlib import Path

    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat.rsplit(")", 1)[-1].split()[0] == "Z"


@pytest.fixture
def empty_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """HOME an empty folder (Ray and Tune must write nothing there) and TMPDIR a short one,
    removed afterwards: Ray reads TMPDIR for its temp dir, whose Unix socket paths must fit in
    107 bytes, so it cannot be inside tmp_path."""
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    short = tempfile.mkdtemp(prefix="fpt-", dir="/tmp")
    monkeypatch.setenv("TMPDIR", short)
    yield home
    shutil.rmtree(short, ignore_errors=True)
