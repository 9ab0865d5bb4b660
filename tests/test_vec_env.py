"""The SB3 VecEnv over the engine: attribute and method access with indices, through wrappers."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecMonitor

from agents.vec_env import FenceVecEnv
from analytic.errors import ParameterError
from analytic.model import FenceModel

FENCE = FenceModel(8, 2, 1, 4, 0.9)


def test_set_attr_honours_indices() -> None:
    env = FenceVecEnv(FENCE, num_fences=3, max_cycles=9, seed=0)  # 6 sub-environments
    env.set_attr("max_cycles", 11)
    assert env.get_attr("max_cycles") == [11] * 6
    env.set_attr("max_cycles", 12, indices=range(6))
    assert env.get_attr("max_cycles", indices=[1, 4]) == [12, 12]
    with pytest.raises(ParameterError, match="select all 6") as err:
        env.set_attr("max_cycles", 13, indices=[0, 1])
    assert err.value.parameter == "indices"
    assert env.max_cycles == 12  # nothing was set
    for bad in (6, [-1], ["0"], 1.5, True):
        with pytest.raises(ParameterError, match="indices"):
            env.get_attr("max_cycles", indices=bad)  # type: ignore[arg-type]


def test_env_method_reaches_the_env_through_wrappers() -> None:
    env = FenceVecEnv(FENCE, num_fences=2, intruder="full_knowledge", attack_rate=1.0,
                      max_cycles=20, seed=1)
    wrapped = VecMonitor(env)
    table = np.linspace(0.2, 0.9, 8).reshape(4, 2)
    assert wrapped.env_method("set_defender_policy", table) == [None] * 4
    np.testing.assert_array_equal(env.engine.defender_policy, table)
    wrapped.reset()
    for _ in range(20):
        wrapped.step(np.zeros(4, dtype=np.int64))
    stats = wrapped.env_method("pop_reward_stats")
    assert len(stats) == 4 and stats[0] is stats[3]
    assert stats[0]["robot_steps"] == 80 and stats[0]["intruders"] > 0
    with pytest.raises(ParameterError, match="select all 4"):
        wrapped.env_method("set_defender_policy", 0.5, indices=[2])
    with pytest.raises(ParameterError, match="not a method"):
        env.env_method("max_cycles")


@pytest.mark.parametrize("reward_mode", ["section", "team"])
def test_centred_rewards_subtract_the_running_mean_outcome(reward_mode: str) -> None:
    # Two envs on the same seed and actions see the same intruders (centring changes rewards
    # only). At every step the two rewards differ by the mean before the step times the
    # intruders credited to each robot; in section mode each finished intruder is credited to
    # exactly one robot, in team mode to every robot of its fence.
    kwargs = {"num_fences": 4, "intruder": "full_knowledge", "attack_rate": 0.7,
              "max_cycles": 500, "reward_mode": reward_mode, "seed": 3}
    plain = FenceVecEnv(FENCE, **kwargs)  # type: ignore[arg-type]
    centred = FenceVecEnv(FENCE, reward_centering=True, centering_window=20,
                          **kwargs)  # type: ignore[arg-type]
    plain.reset()
    centred.reset()
    rng = np.random.default_rng(0)
    outcomes: list[float] = []
    mean = 0.0
    for _ in range(120):
        actions = rng.integers(0, 2, size=plain.num_envs)
        before = centred.outcome_mean
        _, raw, _, _ = plain.step(actions)
        _, shifted, _, _ = centred.step(actions)
        credited = (raw - shifted) / before if before else np.zeros_like(raw)
        step = centred.engine  # both engines are in the same state (no episode ends)
        detected = int(np.sum(step.last_detected))
        penetrated = int(np.sum(step.last_penetrated))
        finished = detected + penetrated
        if before:
            np.testing.assert_allclose(credited, np.round(credited), atol=1e-4)
            per_fence = credited.reshape(4, 2)
            if reward_mode == "section":
                assert per_fence.sum() == pytest.approx(finished, abs=1e-3)
            else:
                assert np.all(per_fence == per_fence[:, :1])
        if finished:
            outcomes.append((detected - penetrated) / finished)
            mean += min(1.0, finished / 20) * (outcomes[-1] - mean)
        assert centred.outcome_mean == pytest.approx(mean)
    assert len(outcomes) > 20 and centred.outcome_mean != 0.0
    # the statistics stay those of the plain rewards
    assert centred.pop_reward_stats() == plain.pop_reward_stats()
    with pytest.raises(ValueError, match="reward_centering"):
        FenceVecEnv(FENCE, reward_centering="yes")  # type: ignore[arg-type]


STRIKE_FENCE = FenceModel(12, 2, 2, 6, 0.9)  # d = 6, tau = 2, t = 6
STRIKE_TABLE = np.array([[0.3, 0.9], [0.95, 0.8], [0.6, 0.99], [0.99, 0.6], [0.8, 0.95],
                         [0.9, 0.3]])


def _table_actions(env: FenceVecEnv, table: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Actions of the table policy for every sub-environment (turn with 1 - p)."""
    states = env.engine.states().reshape(-1, 3)
    straight = table[states[:, 0], states[:, 1]]
    return (rng.random(len(states)) >= straight).astype(np.int64)


def test_strike_starts_are_the_timed_intruders_states_at_temperature_zero() -> None:
    from fence_env.intruders import FullKnowledgeTimedIntruder

    env = FenceVecEnv(STRIKE_FENCE, num_fences=50, intruder="full_knowledge_timed",
                      episodes="strike", strike_temperature=0.0, seed=4)
    assert env.num_envs == 100  # 50 fences x 2 robots, each robot its own section
    env.set_defender_policy(STRIKE_TABLE)
    reference = FullKnowledgeTimedIntruder()
    reference.bind(FenceModel(6, 1, 2, 6, 0.9), STRIKE_TABLE, env.engine.ppd)
    weak = {tuple(s) for s in reference.weak_states}
    assert weak
    weights = env.strike_weights()
    chosen = {tuple(s) for s, w in zip(env.strike_states(), weights, strict=True) if w > 0}
    assert chosen == weak
    env.reset()
    assert {tuple(s) for s in env.engine.states().reshape(-1, 3)} <= weak
    assert env.engine.intruder_active.any(axis=1).all()  # every robot has its intruder


def test_strike_weights_are_a_soft_minimum_over_the_recurrent_states() -> None:
    from analytic.objectives import recurrent_states, state_values
    from analytic.ppd import ppd_table

    env = FenceVecEnv(STRIKE_FENCE, num_fences=2, intruder="full_knowledge_timed",
                      episodes="strike", strike_temperature=0.05, seed=0)
    env.set_defender_policy(STRIKE_TABLE)
    strong, _ = state_values(ppd_table(6, 6, 2, 0.9, STRIKE_TABLE))
    recurrent = np.asarray(recurrent_states(6, 2, STRIKE_TABLE)).astype(bool)
    states = env.strike_states()
    assert {tuple(s) for s in states} == {tuple(s) for s in np.argwhere(recurrent)}
    values = strong[tuple(states.T)]
    expected = np.exp(-(values - values.min()) / 0.05)
    np.testing.assert_allclose(env.strike_weights(), expected / expected.sum(), rtol=1e-12)
    env.strike_temperature = 1e6  # nearly uniform
    np.testing.assert_allclose(env.strike_weights(), 1 / len(states), rtol=1e-4)
    for bad in (-0.1, float("nan"), float("inf"), True, "0.1"):
        with pytest.raises(ValueError, match="strike_temperature"):
            env.strike_temperature = bad  # type: ignore[assignment]


def test_a_strike_episode_ends_after_t_minus_1_steps_with_one_outcome() -> None:
    env = FenceVecEnv(STRIKE_FENCE, num_fences=40, intruder="full_knowledge_timed",
                      episodes="strike", strike_temperature=0.1, seed=2)
    env.set_defender_policy(STRIKE_TABLE)
    rng = np.random.default_rng(3)
    env.reset()
    for _episode in range(3):
        returns = np.zeros(env.num_envs)
        outcomes = np.zeros(env.num_envs)
        for step in range(1, 6):  # t - 1 = 5 steps
            _obs, rewards, dones, infos = env.step(_table_actions(env, STRIKE_TABLE, rng))
            returns += rewards
            outcomes += np.abs(rewards)
            assert dones.all() == (step == 5) and dones.any() == (step == 5)
        assert np.all(outcomes == 1) and set(np.unique(returns)) <= {-1.0, 1.0}
        assert all("terminal_observation" in i and "TimeLimit.truncated" not in i
                   for i in infos)  # terminal: nothing to bootstrap


def test_strikes_detect_at_the_weakest_states_exact_value() -> None:
    """Monte Carlo of strikes at temperature 0 against the exact strong value of the patrol.

    d = 6, t = 10, tau = 2 (strong value 0.093). Seeded; the tolerance is 4 standard errors of
    a share over the 6,000 strikes.
    """
    from analytic.objectives import policy_value

    fence = FenceModel(6, 1, 2, 10, 0.9)
    env = FenceVecEnv(fence, num_fences=2000, intruder="full_knowledge_timed",
                      episodes="strike", strike_temperature=0.0, seed=11)
    env.set_defender_policy(STRIKE_TABLE)
    rng = np.random.default_rng(12)
    env.reset()
    detected = total = 0
    for _episode in range(3):
        returns = np.zeros(env.num_envs)
        for _step in range(9):  # t - 1 steps
            _obs, rewards, _dones, _infos = env.step(_table_actions(env, STRIKE_TABLE, rng))
            returns += rewards
        detected += int(np.sum(returns > 0))
        total += env.num_envs
    exact = policy_value(6, 10, 2, 0.9, STRIKE_TABLE, "strong")
    assert exact > 0.05
    share = detected / total
    se = np.sqrt(exact * (1 - exact) / total)
    assert abs(share - exact) < 4 * se, (share, exact, se)


def test_strike_episodes_check_their_arguments() -> None:
    for bad in ({"intruder": "full_knowledge"}, {"intruder": "full_knowledge_timed",
                                                 "intruder_scope": "fence"}):
        with pytest.raises(ValueError, match="episodes='strike' needs"):
            FenceVecEnv(STRIKE_FENCE, episodes="strike", **bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="episodes must be one of"):
        FenceVecEnv(STRIKE_FENCE, episodes="bursts")
    with pytest.raises(ValueError, match="strike_temperature"):
        FenceVecEnv(STRIKE_FENCE, intruder="full_knowledge_timed", episodes="strike",
                    strike_temperature=-1.0)
    # arrival episodes start at (0, 0, 0), as before
    plain = FenceVecEnv(STRIKE_FENCE, num_fences=5, intruder="full_knowledge_timed", seed=4)
    plain.set_defender_policy(STRIKE_TABLE)
    plain.reset()
    assert not plain.engine.states().any()
