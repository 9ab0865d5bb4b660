"""Tests of agents/: policy tables, baselines, exact extraction, the SB3 VecEnv, exact values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from agents.base import STRAIGHT, TURN, ObservationDecoder, PatrolPolicy, TablePolicy
from agents.baselines import (
    findp_policy,
    optimized_policy,
    paper_opp_policy,
    sweep_policy,
)
from agents.evaluation import monte_carlo_share, ratio_estimate
from agents.exact import intruder_value, partial_knowledge_value
from agents.learned import LearnedPolicy, extract_straight_table
from agents.vec_env import FenceVecEnv, SectionIntruder
from analytic.model import FenceModel, SectionModel, next_position_heading
from analytic.objectives import long_run_frequencies, policy_value
from analytic.optimize import find_p, optimize_policy
from analytic.ppd import ppd_table
from fence_env.engine import encode_observation

torch.set_num_threads(1)

SMALL = SectionModel(4, 5, 1, 0.8)
SMALL_FENCE = FenceModel(8, 2, 1, 5, 0.8)


# ----------------------------------------------------------------------------- TablePolicy
@pytest.mark.parametrize("tau", [1, 3])
def test_decoder_recovers_every_state(tau: int) -> None:
    section = SectionModel(5, 4, tau, 0.9)
    idx = np.arange(section.num_states)
    c = idx % tau
    pos, h = np.divmod(idx // tau, 2)
    obs = encode_observation(pos, h, c, section.d, tau)
    decoded = ObservationDecoder(section)(obs[::-1])
    np.testing.assert_array_equal(decoded, idx[::-1])
    with pytest.raises(ValueError, match="observation"):
        ObservationDecoder(section)(np.full(obs.shape[1], 0.5))


def test_table_policy_samples_its_table() -> None:
    section = SectionModel(4, 5, 2, 0.9)
    table = np.array([[0.2, 0.9], [0.5, 0.1], [0.7, 0.3], [1.0, 0.0]])
    policy = TablePolicy("t", section, table, seed=3)
    assert isinstance(policy, PatrolPolicy)
    n = 20_000
    for pos, h in [(0, 0), (1, 1), (2, 0)]:
        obs = np.repeat(encode_observation(pos, h, 0, 4, 2)[None], n, axis=0)
        actions, state = policy.predict(obs)
        assert state is None
        share = float(np.mean(actions == STRAIGHT))
        se = math.sqrt(table[pos, h] * (1 - table[pos, h]) / n)
        assert abs(share - table[pos, h]) <= 4.5 * se  # 4.5 standard errors, fixed seed
    # mid-turn: the action is ignored by the dynamics; the policy says straight
    mid, _ = policy.predict(encode_observation(1, 0, 1, 4, 2))
    assert int(mid) == STRAIGHT
    det, _ = policy.predict(encode_observation([0, 1], [0, 1], [0, 0], 4, 2), deterministic=True)
    np.testing.assert_array_equal(det, [TURN, TURN])


# ----------------------------------------------------------------------------- baselines
def test_baseline_tables_match_their_definitions() -> None:
    s = SMALL
    np.testing.assert_array_equal(sweep_policy(s).straight_table(), np.ones((4, 2)))
    for objective in ("weak", "strong_avg", "strong"):
        p, _ = find_p(s.d, s.t, s.tau, s.p_d, objective)
        np.testing.assert_allclose(findp_policy(s, objective).straight_table(), np.full((4, 2), p))
    opp = paper_opp_policy(s, "strong").straight_table()
    for pos in range(s.d):
        for h in range(2):
            p, _ = find_p(s.d, s.t, s.tau, s.p_d, "strong", start=(pos, h, 0))
            assert opp[pos, h] == pytest.approx(p, abs=1e-9)
    # the table for heading -1 is the mirror image of the one for heading +1
    np.testing.assert_allclose(opp[:, 1], opp[::-1, 0], atol=2e-6)
    result = optimize_policy(s.d, s.t, s.tau, s.p_d, "strong", seed=0, restarts=2, iterations=20)
    table = optimized_policy(s, "strong", seed=0, restarts=2, iterations=20).straight_table()
    np.testing.assert_allclose(table, result.straight)
    assert policy_value(s.d, s.t, s.tau, s.p_d, table, "strong") == pytest.approx(result.value)
    with pytest.raises(ValueError, match="objective"):
        findp_policy(s, "best")


# ----------------------------------------------------------------------------- learned
def _ppo(env: FenceVecEnv, arch: list[int]):  # type: ignore[no-untyped-def]
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", env, n_steps=8, batch_size=16, n_epochs=1, seed=0, device="cpu",
               policy_kwargs={"net_arch": {"pi": arch, "vf": [8]}})


def test_extraction_recovers_a_known_table() -> None:
    """With no hidden layer the straight logit is linear in the one-hot observation."""
    env = FenceVecEnv(SMALL_FENCE, num_fences=2, seed=0)
    model = _ppo(env, [])
    d = SMALL_FENCE.section_length
    pos_weight = np.array([-1.5, 0.3, 2.0, 0.7])
    head_weight = np.array([0.4, -0.9])
    with torch.no_grad():
        net = model.policy.action_net
        net.weight.zero_()
        net.bias.zero_()
        net.weight[STRAIGHT, :d] = torch.as_tensor(pos_weight)
        net.weight[STRAIGHT, d:d + 2] = torch.as_tensor(head_weight)
    expected = 1.0 / (1.0 + np.exp(-(pos_weight[:, None] + head_weight[None, :])))
    table = extract_straight_table(model.policy, SMALL_FENCE.section)
    np.testing.assert_allclose(table, expected, atol=1e-6)
    learned = LearnedPolicy(model, SMALL_FENCE.section)
    np.testing.assert_allclose(learned.straight_table(), expected, atol=1e-6)
    # The network, sampled through the environment, realises exactly that table's value.
    for intruder in ("random", "full_knowledge"):
        est = monte_carlo_share(SMALL_FENCE, learned, intruder, fences=300, steps=60, seed=1)
        exact = intruder_value(SMALL_FENCE.section, table, intruder)
        se = (est.high - est.low) / (2 * 1.96)
        assert abs(est.estimate - exact) <= 4.5 * se + 1e-9  # 4.5 standard errors, fixed seed


# ----------------------------------------------------------------------------- VecEnv
def test_vec_env_layout_truncation_and_bootstrap_info() -> None:
    fence = FenceModel(12, 3, 2, 6, 0.9)
    env = FenceVecEnv(fence, num_fences=5, intruder="random", max_cycles=7, seed=4)
    assert env.num_envs == 15
    obs = env.reset()
    assert obs.shape == (15, fence.section_length + 2 + 2) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs, env.engine.observations().reshape(15, -1))
    straight = np.full(15, STRAIGHT)
    pos = np.zeros(15, dtype=np.int64)
    h = np.zeros(15, dtype=np.int64)
    c = np.zeros(15, dtype=np.int64)
    for step in range(1, 8):
        pos, h, c = next_position_heading(pos, h, c, np.zeros(15, bool), 4, 2)
        obs, rewards, dones, infos = env.step(straight)
        assert rewards.shape == (15,)
        if step < 7:
            assert not dones.any() and all(not info for info in infos)
            np.testing.assert_array_equal(obs, encode_observation(pos, h, c, 4, 2))
    assert dones.all()
    for i, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        np.testing.assert_array_equal(info["terminal_observation"],
                                      encode_observation(pos[i], h[i], c[i], 4, 2))
        assert info["episode"]["l"] == 7
    # after the truncation the next episode starts at (0, 0, 0)
    np.testing.assert_array_equal(obs, encode_observation(np.zeros(15, int), 0, 0, 4, 2))


def test_vec_env_seeding_is_reproducible() -> None:
    def rollout(seed: int) -> np.ndarray:
        env = FenceVecEnv(SMALL_FENCE, num_fences=4, intruder="full_knowledge", max_cycles=50)
        env.seed(seed)
        env.reset()
        rng = np.random.default_rng(0)
        out = [env.step(rng.integers(0, 2, env.num_envs))[1] for _ in range(40)]
        return np.array(out)

    np.testing.assert_array_equal(rollout(11), rollout(11))
    assert not np.array_equal(rollout(11), rollout(12))


def test_vec_env_section_reward_and_section_intruder() -> None:
    fence = FenceModel(12, 3, 1, 4, 1.0)
    env = FenceVecEnv(fence, num_fences=64, intruder="full_knowledge", attack_rate=1.0,
                      reward_mode="section", intruder_scope="section", seed=0)
    intr = env.engine.intruder
    assert isinstance(intr, SectionIntruder)
    rng = np.random.default_rng(5)
    states = np.stack([rng.integers(0, 4, (200, 3)), rng.integers(0, 2, (200, 3)),
                       np.zeros((200, 3), int)], axis=-1)
    segment = intr.choose(states, rng)
    table = ppd_table(4, 4, 1, 1.0, 0.5)
    for row, seg in zip(states, segment, strict=True):
        robot, local = divmod(int(seg), 4)
        p, hh, cc = row[robot]
        assert local != p
        free = [j for j in range(4) if j != p]
        assert table[p, hh, cc, local] == pytest.approx(min(table[p, hh, cc, j] for j in free))
    sections = segment // 4
    assert set(np.unique(sections)) == {0, 1, 2}
    with pytest.raises(ValueError, match="intruder_scope"):
        FenceVecEnv(fence, intruder_scope="world")


# ----------------------------------------------------------------------------- exact values
def test_partial_knowledge_value_matches_simulation_and_differs_from_min_average() -> None:
    section = SectionModel(5, 6, 1, 0.9)
    fence = FenceModel(5, 1, 1, 6, 0.9)
    table = np.array([[0.9, 0.6], [0.8, 0.7], [0.5, 0.9], [0.6, 0.4], [0.3, 0.8]])
    exact = partial_knowledge_value(section, table)
    est = monte_carlo_share(fence, TablePolicy("p", section, table, seed=2), "partial_knowledge",
                            fences=600, steps=80, seed=3)
    se = (est.high - est.low) / (2 * 1.96)
    assert abs(est.estimate - exact) <= 4.5 * se  # 4.5 standard errors, fixed seed
    freq = long_run_frequencies(5, 1, table)
    average = np.tensordot(freq, ppd_table(5, 6, 1, 0.9, table), axes=3)
    assert abs(exact - average.min()) > 10 * se  # the naive formula is measurably wrong here


def test_intruder_value_uses_the_models_objectives() -> None:
    s = SMALL
    table = np.full((4, 2), 0.7)
    for intruder, objective in [("random", "weak"), ("full_knowledge", "strong_avg"),
                                ("full_knowledge_timed", "strong")]:
        assert intruder_value(s, table, intruder) == pytest.approx(
            policy_value(s.d, s.t, s.tau, s.p_d, table, objective))
    with pytest.raises(ValueError, match="intruder"):
        intruder_value(s, table, "ghost")


@pytest.mark.parametrize(("d", "tau", "topology"), [(1, 1, "line"), (4, 0, "line"),
                                                   (5, 2, "line"), (6, 1, "ring")])
def test_all_intruder_values_on_one_chain_are_each_intruders_value(d: int, tau: int,
                                                                  topology: str) -> None:
    """all_intruder_values solves one chain for every intruder: the same numbers as asking
    for each intruder on its own (bit for bit: the same arithmetic)."""
    from agents.exact import INTRUDERS, all_intruder_values

    section = SectionModel(d, 5, tau, 0.8, topology)
    rng = np.random.default_rng(d + tau)
    table = rng.uniform(0.1, 1.0, size=(d, 2))
    table[rng.random(table.shape) < 0.25] = 1.0
    values = all_intruder_values(section, table)
    assert list(values) == list(INTRUDERS)
    for name in INTRUDERS:
        assert values[name] == intruder_value(section, table, name)


def test_ratio_estimate_between_fence_interval() -> None:
    detected = np.array([3, 5, 0, 2])
    finished = np.array([4, 6, 2, 4])
    est = ratio_estimate(detected, finished)
    share = 10 / 16
    resid = detected - share * finished
    se = math.sqrt(4 / 3 * float(np.sum(resid**2))) / 16
    assert est.estimate == pytest.approx(share)
    assert est.low == pytest.approx(share - 1.959963984540054 * se)
    assert est.high == pytest.approx(share + 1.959963984540054 * se)
    assert (est.intruders, est.detected, est.fences) == (16, 10, 4)
