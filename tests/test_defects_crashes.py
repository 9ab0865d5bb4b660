"""Regression tests of issue 37's crashes on valid input (items 6, 7 and 8).

6. A Monte Carlo call longer than one kernel chunk carried the generator state between chunks
   as a Python int (OverflowError from 2**63, and different numbers below it): a chunked call
   must give exactly the counts of one call.
7. A team of k robots on equal sections handed a per-robot stack of tables to code that takes
   one table.
8. The two-sided adversary env on a shared fence (overlap, sensing, unequal territories).
"""

from __future__ import annotations

import numpy as np
import pytest

from fence_env import batch

# A chunk of 13 robot-steps holds one patrol of t + d = 13 steps: every patrol is its own
# kernel call, so the generator state crosses the Python boundary n - 1 times.
SMALL_CHUNK = 13
SEEDS = range(12)


def _unchunked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(batch, "_KERNEL_CHUNK_STEPS", 10**12)


def _chunked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(batch, "_KERNEL_CHUNK_STEPS", SMALL_CHUNK)


# ----------------------------------------------------------------------------- item 6
@pytest.mark.parametrize("seed", SEEDS)
def test_chunked_estimate_is_one_call(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    kwargs = dict(d=5, t=8, tau=1, p_d=0.7, straight=0.6, start=(2, 1, 0), n=40, seed=seed)
    _unchunked(monkeypatch)
    whole = batch.estimate_ppd(**kwargs)  # type: ignore[arg-type]
    _chunked(monkeypatch)
    chunked = batch.estimate_ppd(**kwargs)  # type: ignore[arg-type]
    np.testing.assert_array_equal(chunked, whole)


@pytest.mark.parametrize("independent_cells", [False, True])
def test_chunked_detection_counts_are_one_call(monkeypatch: pytest.MonkeyPatch,
                                               independent_cells: bool) -> None:
    kwargs = dict(d=4, t=9, tau=2, p_d=0.8, straight=0.55, n=25, seed=7,
                  independent_cells=independent_cells)
    _unchunked(monkeypatch)
    whole = batch.detection_counts(**kwargs)  # type: ignore[arg-type]
    _chunked(monkeypatch)
    chunked = batch.detection_counts(**kwargs)  # type: ignore[arg-type]
    np.testing.assert_array_equal(chunked[0], whole[0])
    np.testing.assert_array_equal(chunked[1], whole[1])


def test_kernel_only_ever_sees_a_uint64_state(monkeypatch: pytest.MonkeyPatch) -> None:
    # every seed of SEEDS either crashed or compiled an int64-state variant before the fix
    _chunked(monkeypatch)
    for seed in SEEDS:
        batch.estimate_ppd(3, 5, n=6, seed=seed)
    rng_types = {str(sig[12]) for sig in batch._patrol_kernel.signatures}
    assert rng_types == {"uint64"}, rng_types


def test_state_conversion_rejects_what_is_no_state() -> None:
    assert batch._as_state(2**64 - 1) == np.uint64(2**64 - 1)
    assert isinstance(batch._as_state(2**63), np.uint64)
    for bad in (-1, 2**64, 1.5, True):
        with pytest.raises(TypeError, match="generator state"):
            batch._as_state(bad)


def test_validate_over_one_chunk(monkeypatch: pytest.MonkeyPatch) -> None:
    from fence_patrol.reports.validation import validate

    kwargs = dict(d=3, t=4, tau=1, p_d=1.0, straight=0.5, n=30, seed=3, chains=2,
                  chain_steps=50, progress=False)
    _unchunked(monkeypatch)
    whole = validate(**kwargs)  # type: ignore[arg-type]
    _chunked(monkeypatch)
    chunked = validate(**kwargs)  # type: ignore[arg-type]
    np.testing.assert_array_equal(chunked.estimate, whole.estimate)
    np.testing.assert_array_equal(chunked.weak_estimate, whole.weak_estimate)
