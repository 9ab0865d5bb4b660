"""The engine's public step record and lookups, which the envs read instead of its privates."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from analytic.model import FenceModel
from fence_env.engine import EngineStep, FenceEngine, encode_observation

OVERLAP = FenceModel(7, 3, 1, 3, 0.8, territories=((0, 3), (2, 5), (5, 6)))
PAPER = FenceModel(12, 3, 1, 3, 0.8)


def test_the_step_record_is_frozen() -> None:
    engine = FenceEngine(PAPER)
    events = engine.reset(np.random.default_rng(0))
    assert isinstance(events, EngineStep)
    with pytest.raises(dataclasses.FrozenInstanceError):
        events.finished = True  # type: ignore[misc]


@pytest.mark.parametrize("model", [PAPER, OVERLAP], ids=["paper", "territories"])
@pytest.mark.parametrize("fences", [1, 4])
def test_finished_and_robot_outcomes_agree_with_the_records(model: FenceModel,
                                                            fences: int) -> None:
    engine = FenceEngine(model, num_envs=fences, attack_rate=0.6, record=True)
    rng = np.random.default_rng(1)
    engine.reset(rng)
    finished_steps = 0
    for _ in range(300):
        events = engine.step(engine.policy_turns(rng), rng)
        count = int(events.detected.sum() + events.penetrated.sum())
        assert events.finished == (count > 0)
        finished_steps += events.finished
        assert events.records is not None
        for fence in range(fences):
            detected, penetrated = engine.robot_outcomes(fence)
            want_det, want_pen = np.zeros(3, dtype=np.int64), np.zeros(3, dtype=np.int64)
            for record in events.records[fence]:
                concerned = engine.covers[record["segment"]]
                (want_det if record["detected"] else want_pen)[concerned] += 1
                assert record["robot"] == int(engine.owner(record["segment"]))
            if events.finished:
                assert detected.tolist() == want_det.tolist()
                assert penetrated.tolist() == want_pen.tolist()
    assert finished_steps > 50  # the check saw many steps with finished intruders


@pytest.mark.parametrize("model", [PAPER, OVERLAP], ids=["paper", "territories"])
def test_observations_of_flat_states(model: FenceModel) -> None:
    engine = FenceEngine(model, num_envs=2)
    engine.reset(np.random.default_rng(0), start=[[1, 1, 0], [0, 0, 0], [1, 0, 0]])
    assert np.array_equal(engine.observations_of(engine.state), engine.observations())
    assert np.array_equal(engine.observations_of(engine.state[0]),
                          encode_observation(engine.pos[0], engine.heading[0], engine.phase[0],
                                             engine.d, model.tau))


def test_detect_checks_the_robot_on_the_segment() -> None:
    model = FenceModel(12, 3, 1, 3, 1.0)  # p_d = 1: no draw decides
    engine = FenceEngine(model, num_envs=3)
    engine.reset(np.random.default_rng(0), start=[2, 0, 0])  # robots on segments 2, 6, 10
    rng = np.random.default_rng(0)
    segment = np.array([2, 7, 10])
    assert engine.detect(segment, np.ones(3, dtype=bool), rng).tolist() == [True, False, True]
    assert engine.detect(segment, np.array([False, True, True]), rng).tolist() == [
        False, False, True]
    sensing = FenceModel(12, 3, 1, 3, territories=((0, 3), (4, 7), (8, 11)),
                         sensing={0: 1.0, 1: 1.0})  # also the segment ahead
    team = FenceEngine(sensing, num_envs=3)
    team.reset(rng, start=[2, 0, 0])  # on 2, 6, 10 facing +1: they sense 3, 7, 11 too
    assert team.detect(np.array([3, 7, 5]), np.ones(3, dtype=bool), rng).tolist() == [
        True, True, False]
