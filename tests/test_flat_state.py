"""The one flat-state layout: :func:`analytic.model.flat_state` and its inverse."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from analytic import flat_state, state_parts
from analytic.model import SectionModel, successor_indices


@pytest.mark.parametrize("d,tau", [(1, 1), (3, 0), (4, 1), (5, 3)])
def test_flat_state_is_the_c_order_of_the_state_array(d: int, tau: int) -> None:
    width = max(tau, 1)
    # the layout is the C order of an array (d, 2, width): index k of np.ndindex is state k
    for expected, (pos, h, c) in enumerate(np.ndindex(d, 2, width)):
        assert flat_state(pos, h, c, tau) == expected
        assert isinstance(flat_state(pos, h, c, tau), int)
        assert tuple(int(v) for v in state_parts(expected, tau)) == (pos, h, c)


def test_flat_state_vectorised_round_trip_and_width_argument() -> None:
    d, tau = 6, 3
    index = np.arange(2 * d * tau, dtype=np.int64).reshape(4, 9)
    pos, h, c = state_parts(index, tau)
    assert pos.shape == index.shape
    np.testing.assert_array_equal(flat_state(pos, h, c, tau), index)
    # broadcasting: scalar heading and turn phase against an array of positions
    np.testing.assert_array_equal(flat_state(np.arange(d), 1, 0, tau), (np.arange(d) * 2 + 1) * 3)
    # a width max(tau, 1) gives the same index as the turn cost (free turns: width 1)
    assert flat_state(2, 1, 0, 0) == flat_state(2, 1, 0, 1) == 5


def test_section_model_and_successors_use_the_layout() -> None:
    model = SectionModel(d=4, t=2, tau=2)
    for pos, h, c in itertools.product(range(4), range(2), range(2)):
        s = model.state_index(pos, h, c)
        assert s == (pos * 2 + h) * 2 + c
        assert model.state_of(s) == (pos, h, c)
    straight_next, _ = successor_indices(4, 2)
    # (0, +1, free) goes straight to (1, +1, free)
    assert straight_next[flat_state(0, 0, 0, 2)] == flat_state(1, 0, 0, 2)
