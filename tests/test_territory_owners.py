"""Whom an intruder concerns comes from the territories, never from ``segment // d``.

On the fence below the territories overlap and differ in length (4, 4 and 2 segments, d = 4):
segment 6 lies in robot 2's territory only, while ``6 // 4`` names robot 1; segment 3 lies in
robots 0's and 1's.
"""

from __future__ import annotations

import numpy as np
import pytest

from analytic.model import FenceModel
from fence_env import fence_patrol_v0
from fence_env.engine import FenceEngine

TERRITORIES = ((0, 3), (2, 5), (5, 6))
FENCE = {"num_segments": 7, "num_robots": 3, "tau": 1, "penetration_time": 1,
         "p_detect": 1.0, "territories": TERRITORIES, "reward_mode": "section"}


class OnceIntruder:
    """Strikes segment ``segment`` at the first arrival after :meth:`arm`."""

    def __init__(self) -> None:
        self.segment = -1

    def arm(self, segment: int) -> None:
        self.segment = segment

    def bind(self, model: FenceModel, policy: np.ndarray, table: np.ndarray) -> None:
        pass

    def choose(self, states: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = np.full(states.shape[0], self.segment, dtype=np.int64)
        self.segment = -1
        return out


def test_owner_and_covers_follow_the_territories() -> None:
    engine = FenceEngine(FenceModel(7, 3, 1, 1, 1.0, territories=TERRITORIES))
    segments = np.arange(7)
    assert engine.owner(segments).tolist() == [0, 0, 0, 0, 1, 1, 2]
    assert (segments // engine.d).tolist() != engine.owner(segments).tolist()
    assert engine.covers[3].tolist() == [True, True, False]
    assert engine.covers[6].tolist() == [False, False, True]
    with pytest.raises(ValueError, match="read-only"):
        engine.covers[0, 2] = True
    paper = FenceEngine(FenceModel(12, 3, 1, 4, 0.9))  # the paper's sections: segment // d
    assert paper.owner(np.arange(12)).tolist() == (np.arange(12) // 4).tolist()
    assert np.array_equal(paper.covers, np.eye(3, dtype=bool)[np.arange(12) // 4])


@pytest.mark.parametrize(("segment", "concerned", "owner"), [
    (6, [0, 0, 1], 2),   # segment // d = 1 would credit robot 1
    (3, [1, 1, 0], 0),   # overlap: both robots whose territory holds it
])
def test_infos_rewards_and_records_credit_the_territories(segment: int, concerned: list[int],
                                                          owner: int) -> None:
    intruder = OnceIntruder()
    env = fence_patrol_v0.parallel_env(intruder=intruder, attack_rate=1.0,
                                       record_intruders=True, max_cycles=5, **FENCE)
    env.reset(seed=0)
    intruder.arm(segment)
    # every robot turns (in place for tau = 1 step): nobody reaches the segment at time 1,
    # so the intruder (t = 1) completes its penetration at once
    _, rewards, _, _, infos = env.step(dict.fromkeys(env.agents, 1))
    assert [infos[a]["penetrated"] for a in env.possible_agents] == concerned
    assert [infos[a]["detected"] for a in env.possible_agents] == [0, 0, 0]
    assert [rewards[a] for a in env.possible_agents] == [-float(c) for c in concerned]
    (record,) = env.finished_intruders
    assert (record["segment"], record["robot"], record["detected"]) == (segment, owner, False)


def test_the_intruder_agents_rewards_credit_the_territories() -> None:
    env = fence_patrol_v0.parallel_env(intruder="agent", patrol_start="fixed", max_cycles=5,
                                       **FENCE)
    env.reset(seed=0)
    actions = dict.fromkeys(env.agents, 1)
    actions["intruder_0"] = 1 + 6  # attack segment 6 (t = 1: resolved at once)
    _, rewards, _, _, infos = env.step(actions)
    assert infos["intruder_0"]["penetrated"] == 1
    assert [rewards[f"robot_{r}"] for r in range(3)] == [0.0, 0.0, -1.0]
    assert [infos[f"robot_{r}"]["penetrated"] for r in range(3)] == [0, 0, 1]
    assert env.finished_intruders[0]["robot"] == 2
