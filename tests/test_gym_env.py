"""The single-agent Gymnasium env (coordinated team): registration, env checker, behaviour."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import fence_env
from fence_env.gym_env import FencePatrolGymEnv


@pytest.mark.parametrize("kwargs", [
    {},
    {"num_segments": 10, "num_robots": 2, "tau": 2, "penetration_time": 6, "p_detect": 0.6,
     "intruder": "full_knowledge_timed", "attack_rate": 0.5},
    {"num_segments": 8, "num_robots": 2, "intruder": "partial_knowledge", "topology": "ring"},
])
def test_gymnasium_env_checker(kwargs: dict, capsys: pytest.CaptureFixture[str]) -> None:
    env = gymnasium.make(fence_env.GYM_ENV_ID, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker reports problems as warnings too
        check_env(env.unwrapped)
    env.close()
    capsys.readouterr()  # the checker renders in "human" mode, which prints


def test_one_decision_moves_every_robot() -> None:
    env = gymnasium.make("FencePatrol-v0", num_segments=12, num_robots=3, tau=2,
                         penetration_time=4, attack_rate=0.3)
    obs, _ = env.reset(seed=0)
    size = 4 + 2 + 2
    assert obs.shape == (3 * size,) and obs.dtype == np.float32
    rng = np.random.default_rng(0)
    for _ in range(50):
        obs, *_ = env.step(int(rng.integers(2)))
        blocks = obs.reshape(3, size)
        # Same start state and the same decision: the robots move in unison.
        assert (blocks == blocks[0]).all()
    # From different start states the same decision still applies to each robot.
    obs, _ = env.reset(options={"start": [[0, 0, 0], [1, 1, 0], [3, 0, 1]]})
    obs, *_ = env.step(1)
    expected = fence_env.encode_observation([0, 1, 3], [1, 0, 0], [1, 1, 0], 4, 2)
    np.testing.assert_array_equal(obs.reshape(3, size), expected)


def test_reward_is_detections_minus_penetrations_and_truncation() -> None:
    env = FencePatrolGymEnv(num_segments=6, num_robots=2, penetration_time=3, p_detect=0.8,
                            attack_rate=0.7, max_cycles=300)
    env.reset(seed=4)
    total_records = 0
    for step in range(300):
        _, reward, terminated, truncated, info = env.step(step % 3 == 0)
        records = info["intruders"]
        detected = sum(rec["detected"] for rec in records)
        assert info["detected"] == detected
        assert info["penetrated"] == len(records) - detected
        assert reward == detected - (len(records) - detected)
        assert terminated is False
        assert truncated is (step == 299)
        total_records += len(records)
    assert total_records > 100


def test_set_defender_policy() -> None:
    env = FencePatrolGymEnv(num_segments=8, num_robots=2, intruder="full_knowledge")
    table = np.linspace(0.1, 0.8, 8).reshape(4, 2)
    env.set_defender_policy(table)
    np.testing.assert_array_equal(env.defender_policy, table)
    with pytest.raises(ValueError, match="defender_policy"):
        env.set_defender_policy(np.ones((3, 2)))


def test_render_frames() -> None:
    env = FencePatrolGymEnv(num_segments=8, num_robots=2, render_mode="ansi")
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, str) and frame[1] == ">" and frame[6] == ">"  # "|>...|>...| t=0 ..."
    env = FencePatrolGymEnv(num_segments=8, num_robots=2, render_mode="rgb_array")
    env.reset(seed=0)
    image = env.render()
    assert isinstance(image, np.ndarray) and image.shape == (64, 24 * 8, 3)


def test_bad_arguments_and_actions() -> None:
    for kwargs, name in (({"num_segments": 7, "num_robots": 2}, "num_segments"),
                         ({"max_cycles": 0}, "max_cycles"),
                         ({"render_mode": "window"}, "render_mode"),
                         ({"intruder": "clever"}, "intruder"),
                         ({"attack_rate": -1}, "attack_rate")):
        with pytest.raises(ValueError, match=name):
            FencePatrolGymEnv(**kwargs)
    with pytest.raises(ValueError, match="p_detect"):
        gymnasium.make("FencePatrol-v0", p_detect=0.0)
    env = FencePatrolGymEnv()
    env.reset(seed=0)
    for action in (2, -1, np.array([0, 1])):
        with pytest.raises(ValueError, match="action"):
            env.step(action)
