"""The PettingZoo env in the MARL libraries of docs/marl/ (issue 12): each recipe, tested.

Versions tested: TorchRL 0.15.0, Tianshou 2.1.0, SuperSuit 3.11 with Stable-Baselines3 2.9
(BenchMARL 1.5.2 needs torchrl < 0.12 and runs in its own virtual environment:
``make test-benchmarl``, tests/benchmarl_task.py). Each library is optional: its tests are
skipped where it is not installed.
"""

from __future__ import annotations

import numpy as np
import pytest

from fence_env import fence_patrol_v0

SMALL = {"num_segments": 12, "num_robots": 3, "penetration_time": 6, "attack_rate": 0.3}


# ----------------------------------------------------------------------------- TorchRL
def test_torchrl_wrapper_rollout_500_steps_with_intruders_finishing() -> None:
    pytest.importorskip("torchrl", minversion="0.15")
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(fence_patrol_v0.parallel_env(), return_state=True, seed=0)
    assert env.group_map == {"robot": ["robot_0", "robot_1", "robot_2"]}
    check_env_specs(env)
    td = env.rollout(500, break_when_any_done=False)
    assert td.batch_size == (500,)
    info = td["next", "robot", "info"]
    finished = int((info["detected"] + info["penetrated"]).sum())
    # The default env: 0.1 arrivals per step, so about 50 in 500 steps (sd about 7); this run
    # (seed 0) finishes 42, and 20 is more than 4 sd below the mean.
    assert finished > 20
    assert bool(td["next", "truncated"][-1]) and not bool(td["next", "truncated"][:-1].any())
    assert bool(info["TimeLimit.truncated"][-1].all())
    # The mask comes from the infos; the random actions of the rollout respect it.
    mask = td["robot", "action_mask"]
    action = td["robot", "action"]
    assert mask.shape == (500, 3, 2)
    assert bool(mask.gather(-1, action.unsqueeze(-1)).all())
    assert bool((mask.sum(-1) == 1).any())  # forced turns / mid-turn steps occur


def test_torchrl_serial_env() -> None:
    pytest.importorskip("torchrl", minversion="0.15")
    from torchrl.envs import PettingZooWrapper, SerialEnv

    def make() -> PettingZooWrapper:
        return PettingZooWrapper(fence_patrol_v0.parallel_env(max_cycles=100, **SMALL))

    envs = SerialEnv(2, make)
    envs.set_seed(0)
    td = envs.rollout(250, break_when_any_done=False)  # two episodes each, autoreset
    assert td.batch_size == (2, 250)
    info = td["next", "robot", "info"]
    assert int((info["detected"] + info["penetrated"]).sum()) > 50
    assert int(td["next", "truncated"].sum()) == 2 * 2
    envs.close()


# ----------------------------------------------------------------------------- Tianshou
def test_tianshou_collector_over_two_envs() -> None:
    pytest.importorskip("tianshou", minversion="2.1")
    from tianshou.algorithm import (
        MARLRandomDiscreteMaskedOffPolicyAlgorithm,
        MultiAgentOffPolicyAlgorithm,
    )
    from tianshou.data import Collector, VectorReplayBuffer
    from tianshou.env import DummyVectorEnv, PettingZooEnv

    def make() -> PettingZooEnv:
        return PettingZooEnv(fence_patrol_v0.env(max_cycles=50, **SMALL))

    envs = DummyVectorEnv([make, make])
    probe = make()
    algorithm = MultiAgentOffPolicyAlgorithm(
        algorithms=[MARLRandomDiscreteMaskedOffPolicyAlgorithm(probe.action_space)
                    for _ in probe.agents],
        env=probe)
    buffer = VectorReplayBuffer(2000, len(envs))
    collector = Collector(algorithm, envs, buffer)
    envs.seed([0, 1])
    collector.reset()
    stats = collector.collect(n_step=600)  # AEC steps: 3 per parallel step
    assert stats.n_collected_steps == 600 and stats.n_collected_episodes == 4
    data, _ = buffer.sample(0)
    assert data.info.detected.shape == (600,)
    assert int(data.info.detected.sum() + data.info.penetrated.sum()) > 20
    assert int(data.info["TimeLimit.truncated"].sum()) > 0


# ----------------------------------------------------------------------------- SuperSuit + SB3
def test_supersuit_sb3_seeding_and_truncation() -> None:
    supersuit = pytest.importorskip("supersuit")
    from stable_baselines3 import PPO

    from agents.supersuit_sb3 import supersuit_vec_env

    # What goes wrong without the wrapper (SuperSuit 3.11): PPO(seed=...) and truncation.
    raw = supersuit.concat_vec_envs_v1(
        supersuit.pettingzoo_env_to_vec_env_v1(fence_patrol_v0.parallel_env(**SMALL)), 2,
        num_cpus=0, base_class="stable_baselines3")
    with pytest.raises(AttributeError, match="seed"):
        PPO("MlpPolicy", raw, seed=0)

    def run(seed: int) -> tuple[np.ndarray, list[bool]]:
        venv = supersuit_vec_env(2, max_cycles=10, **SMALL)
        model = PPO("MlpPolicy", venv, seed=seed, n_steps=10, batch_size=30, n_epochs=1)
        obs = venv.reset()
        rewards, truncated = [], []
        for _ in range(10):
            action, _ = model.predict(obs)
            obs, reward, done, infos = venv.step(action)
            rewards.append(reward)
            truncated.append(bool(done.all()) and all(i["TimeLimit.truncated"] for i in infos)
                             and all("terminal_observation" in i for i in infos))
        return np.array(rewards), truncated

    first, truncated = run(3)
    assert truncated == [False] * 9 + [True]  # the cut-off reaches SB3 as a truncation
    again, _ = run(3)
    np.testing.assert_array_equal(first, again)  # reproducible
    assert not np.array_equal(first[:, :3], first[:, 3:])  # the two copies differ


def test_supersuit_pitfalls() -> None:
    """The two SuperSuit traps the docs warn about."""
    supersuit = pytest.importorskip("supersuit")
    # An env reset before wrapping: the copies replay the same draws.
    env = fence_patrol_v0.parallel_env(max_cycles=30, **SMALL)
    env.reset(seed=0)
    venv = supersuit.concat_vec_envs_v1(supersuit.pettingzoo_env_to_vec_env_v1(env), 2,
                                        num_cpus=0, base_class="stable_baselines3")
    venv.reset()
    rewards = np.array([venv.step(np.zeros(6, dtype=np.int64))[1] for _ in range(29)])
    assert np.abs(rewards).sum() > 0
    np.testing.assert_array_equal(rewards[:, :3], rewards[:, 3:])
    # black_death_v3 never ends a truncated episode (it ANDs terminations with truncations):
    # the next step reaches the finished env.
    dead = supersuit.pettingzoo_env_to_vec_env_v1(
        supersuit.black_death_v3(fence_patrol_v0.parallel_env(max_cycles=3, **SMALL)))
    dead.reset(seed=0)
    for _ in range(3):
        dead.step(np.zeros(3, dtype=np.int64))
    with pytest.raises(RuntimeError, match="reset"):
        dead.step(np.zeros(3, dtype=np.int64))


# ----------------------------------------------------------------------------- the team options
#: territories, sensing and the team observation (issue 23), each through every client library
TEAM_OPTIONS = [
    pytest.param({"overlap": 1}, id="overlap"),
    pytest.param({"sensing": {-1: 0.3, 0: 0.9, 1: 0.5}}, id="sensing"),
    pytest.param({"observe": "team", "overlap": 1, "intruder": "full_knowledge",
                  "coupling": "independent"}, id="observe-team"),
]


@pytest.mark.parametrize("options", TEAM_OPTIONS)
def test_torchrl_with_team_options(options: dict[str, object]) -> None:
    pytest.importorskip("torchrl", minversion="0.15")
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(fence_patrol_v0.parallel_env(max_cycles=60, **SMALL, **options),
                            return_state=True, seed=0)
    check_env_specs(env)
    td = env.rollout(60, break_when_any_done=False)
    size = env.observation_spec["robot", "observation"].shape[-1]
    assert td["robot", "observation"].shape == (60, 3, size)
    info = td["next", "robot", "info"]
    # attack rate 0.3 for 60 steps: about 18 arrivals, most finished; 3 is far below
    assert int((info["detected"] + info["penetrated"]).sum()) > 3


@pytest.mark.parametrize("options", TEAM_OPTIONS)
def test_tianshou_with_team_options(options: dict[str, object]) -> None:
    pytest.importorskip("tianshou", minversion="2.1")
    from tianshou.algorithm import (
        MARLRandomDiscreteMaskedOffPolicyAlgorithm,
        MultiAgentOffPolicyAlgorithm,
    )
    from tianshou.data import Collector, VectorReplayBuffer
    from tianshou.env import DummyVectorEnv, PettingZooEnv

    def make() -> PettingZooEnv:
        return PettingZooEnv(fence_patrol_v0.env(max_cycles=20, **SMALL, **options))

    envs = DummyVectorEnv([make, make])
    probe = make()
    algorithm = MultiAgentOffPolicyAlgorithm(
        algorithms=[MARLRandomDiscreteMaskedOffPolicyAlgorithm(probe.action_space)
                    for _ in probe.agents], env=probe)
    collector = Collector(algorithm, envs, VectorReplayBuffer(500, len(envs)))
    envs.seed([0, 1])
    collector.reset()
    stats = collector.collect(n_step=120)  # AEC steps: 3 per parallel step, episodes of 20
    assert stats.n_collected_steps == 120 and stats.n_collected_episodes == 2


@pytest.mark.parametrize("options", TEAM_OPTIONS)
def test_supersuit_sb3_with_team_options(options: dict[str, object]) -> None:
    pytest.importorskip("supersuit")
    from stable_baselines3 import PPO

    from agents.supersuit_sb3 import supersuit_vec_env

    venv = supersuit_vec_env(2, max_cycles=10, **SMALL, **options)
    model = PPO("MlpPolicy", venv, seed=0, n_steps=10, batch_size=30, n_epochs=1)
    obs = venv.reset()
    assert obs.shape == (6, venv.observation_space.shape[0])
    dones = []
    for _ in range(10):
        action, _ = model.predict(obs)
        obs, _, done, _ = venv.step(action)
        dones.append(bool(done.all()))
    assert dones == [False] * 9 + [True]
