"""The intruder agent (``parallel_env(intruder="agent")``): PettingZoo's tests, masks, the
model's semantics, zero-sum rewards."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import chi2_quantile_999
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, render_test

import fence_env
from analytic.model import FenceModel
from analytic.ppd import ppd_table
from fence_env.adversary import INTRUDER_AGENT, AttackCore
from fence_env.engine import FenceEngine

VIEWS = ("full", "blind")


def make(view: str, **kwargs: object) -> fence_env.FencePatrolEnv:
    return fence_env.parallel_env(intruder="agent", intruder_view=view, **kwargs)


def robots_straight(env: fence_env.FencePatrolEnv, attack: int = 0) -> dict[str, int]:
    return {**{a: 0 for a in env.possible_agents if a != INTRUDER_AGENT}, INTRUDER_AGENT: attack}


@pytest.mark.parametrize("view", VIEWS)
def test_pettingzoo_parallel_api(view: str) -> None:
    parallel_api_test(make(view, max_cycles=80), num_cycles=300)


@pytest.mark.parametrize("layout", ["box", "padded"])
def test_pettingzoo_tests_pass_in_the_other_layouts(layout: str) -> None:
    # the default layout ("dict") has the tests above, for both views
    view = "full" if layout == "padded" else "blind"
    parallel_api_test(make(view, layout=layout, max_cycles=60), num_cycles=120)
    parallel_seed_test(lambda: make(view, layout=layout, max_cycles=60), num_cycles=100)
    api_test(fence_env.env(intruder="agent", intruder_view=view, layout=layout,
                           max_cycles=40), num_cycles=60)


@pytest.mark.parametrize("view", VIEWS)
def test_pettingzoo_seed(view: str) -> None:
    parallel_seed_test(lambda: make(view, max_cycles=80), num_cycles=200)


@pytest.mark.parametrize("view", VIEWS)
def test_pettingzoo_aec_api_and_render(view: str) -> None:
    api_test(fence_env.env(intruder="agent", intruder_view=view, max_cycles=60), num_cycles=100)

    def factory(render_mode: str | None = None) -> object:
        return fence_env.env(intruder="agent", intruder_view=view, render_mode=render_mode,
                             max_cycles=30)

    render_test(factory)


def test_spaces_and_agents() -> None:
    env = make("full", num_segments=24, num_robots=3, tau=1, penetration_time=12)
    assert env.possible_agents == ["robot_0", "robot_1", "robot_2", INTRUDER_AGENT]
    assert env.action_space(INTRUDER_AGENT).n == 25
    assert env.observation_space(INTRUDER_AGENT)["observation"].shape == (3 * 11 + 1,)
    blind = make("blind", num_segments=24, num_robots=3, tau=1, penetration_time=12)
    assert blind.observation_space(INTRUDER_AGENT)["observation"].shape == (13,)
    obs, _ = env.reset(seed=0)
    assert env.observation_space(INTRUDER_AGENT).contains(obs[INTRUDER_AGENT])
    assert env.state().shape == env.state_space.shape


def test_view_needs_agent_and_bad_view() -> None:
    with pytest.raises(ValueError, match="intruder_view"):
        fence_env.parallel_env(intruder_view="full")
    with pytest.raises(ValueError, match="intruder_view"):
        make("sideways")
    with pytest.raises(ValueError, match="layout"):
        fence_env.parallel_env(layout="box")
    with pytest.raises(ValueError, match=r"layout must be one of .* got 'flat'"):
        make("full", layout="flat")


@pytest.mark.parametrize("view", VIEWS)
def test_each_layout_puts_each_mask_in_one_place(view: str) -> None:
    # Issue 21: the intruder's mask was in its observation and in its info, and TorchRL's
    # PettingZooWrapper fails on a mask found in both. Here every agent's mask is in exactly
    # one of the two, and equals env.action_mask(agent).
    rng = np.random.default_rng(5)
    for layout in ("dict", "box", "padded"):
        env = make(view, num_segments=8, num_robots=2, tau=1, penetration_time=3,
                   layout=layout, max_cycles=40)
        obs, infos = env.reset(seed=1)
        for _ in range(40):
            for agent in env.possible_agents:
                space = env.observation_space(agent)
                assert space.contains(obs[agent]), (layout, agent)
                in_obs = isinstance(obs[agent], dict) and "action_mask" in obs[agent]
                in_info = "action_mask" in infos[agent]
                assert in_obs != in_info, (layout, agent)
                mask = obs[agent]["action_mask"] if in_obs else infos[agent]["action_mask"]
                np.testing.assert_array_equal(mask, env.action_mask(agent))
                assert mask.dtype == np.int8
                expect_in_obs = layout == "padded" or (layout == "dict"
                                                        and agent == INTRUDER_AGENT)
                assert in_obs == expect_in_obs, (layout, agent)
            actions = {a: int(rng.choice(np.flatnonzero(env.action_mask(a))))
                       for a in env.possible_agents}
            obs, _, _, truncations, infos = env.step(actions)
            assert infos[INTRUDER_AGENT]["refused"] == 0
            if any(truncations.values()):
                break


def test_padded_layout_identical_spaces_role_flag_and_robot_no_ops() -> None:
    env = make("full", num_segments=8, num_robots=2, tau=1, penetration_time=3,
               layout="padded", patrol_start="fixed")
    agents = env.possible_agents
    assert all(env.observation_space(a) == env.observation_space(INTRUDER_AGENT)
               for a in agents)
    assert all(env.action_space(a) == env.action_space(INTRUDER_AGENT) for a in agents)
    robot_size, intruder_size = env.engine.observation_size, env.core.observation_size
    assert intruder_size > robot_size
    assert env.observation_space("robot_0")["observation"].shape == (intruder_size + 1,)
    obs, infos = env.reset(seed=0)
    assert len({tuple(sorted(infos[a])) for a in agents}) == 1  # the same info keys
    robot = obs["robot_0"]["observation"]
    np.testing.assert_array_equal(robot[:robot_size], env.engine.observations()[0, 0])
    assert not robot[robot_size:].any()  # padding and the role flag 0.0
    mine = obs[INTRUDER_AGENT]["observation"]
    np.testing.assert_array_equal(mine[:-1], env.core.observations()[0])
    assert mine[-1] == 1.0
    # (0, +1, free): both robot actions worth choosing, the padded ones masked
    assert obs["robot_0"]["action_mask"].tolist() == [1, 1] + [0] * 7
    # a robot's padded action (2..N) is a no-op: straight, with refused = 1
    twin = make("full", num_segments=8, num_robots=2, tau=1, penetration_time=3,
                layout="padded", patrol_start="fixed")
    twin.reset(seed=0)
    *_, infos = env.step({"robot_0": 5, "robot_1": 1, INTRUDER_AGENT: 0})
    *_, twin_infos = twin.step({"robot_0": 0, "robot_1": 1, INTRUDER_AGENT: 0})
    assert env.engine.states().tolist() == twin.engine.states().tolist()
    assert (infos["robot_0"]["refused"], infos["robot_1"]["refused"]) == (1, 0)
    assert twin_infos["robot_0"]["refused"] == 0
    with pytest.raises(ValueError, match=r"robot actions must be .*2\.\.8"):
        env.step({"robot_0": 9, "robot_1": 0, INTRUDER_AGENT: 0})
    unpadded = make("full", num_segments=8, num_robots=2, tau=1, penetration_time=3)
    unpadded.reset(seed=0)
    with pytest.raises(ValueError, match="robot actions must be 0 \\(straight\\) or 1"):
        unpadded.step({"robot_0": 2, "robot_1": 0, INTRUDER_AGENT: 0})


def test_full_view_masks_occupied_segments_and_attacks_under_way() -> None:
    env = make("full", num_segments=8, num_robots=2, penetration_time=3, patrol_start="fixed")
    obs, _ = env.reset(seed=0)
    mask = obs[INTRUDER_AGENT]["action_mask"]
    # both robots at position 0 of their sections: segments 0 and 4 occupied
    assert mask.tolist() == [1, 0, 1, 1, 1, 0, 1, 1, 1]
    obs, *_ = env.step(robots_straight(env, 1 + 3))
    assert obs[INTRUDER_AGENT]["action_mask"].tolist() == [1] + [0] * 8
    assert obs[INTRUDER_AGENT]["observation"][-1] == 1.0
    assert obs[INTRUDER_AGENT]["observation"][-1] == 1.0


def test_blind_view_is_not_masked_by_occupancy_and_sees_only_its_clock() -> None:
    env = make("blind", num_segments=8, num_robots=1, penetration_time=4, p_detect=1.0,
               patrol_start="fixed")
    obs, _ = env.reset(seed=0)
    assert obs[INTRUDER_AGENT]["action_mask"].all()
    # attack the robot's own segment 0 at time 0: a visit, detected at once
    obs, rewards, *_ , infos = env.step(robots_straight(env, 1))
    assert infos[INTRUDER_AGENT]["detected"] == 1 and rewards[INTRUDER_AGENT] == -1.0
    assert rewards["robot_0"] == 1.0
    # ... but the blind intruder stays busy for its whole window 0..3
    for _ in range(2):
        assert obs[INTRUDER_AGENT]["action_mask"].tolist() == [1] + [0] * 8
        assert obs[INTRUDER_AGENT]["observation"].tolist() == [0, 0, 0, 0, 1]
        obs, rewards, *_ = env.step(robots_straight(env))
        assert rewards[INTRUDER_AGENT] == 0.0
    # time 3: the window has ended, the next may start now; the clock restarts at 0
    assert obs[INTRUDER_AGENT]["action_mask"].all()
    assert obs[INTRUDER_AGENT]["observation"].tolist() == [1, 0, 0, 0, 0]
    for _ in range(5):
        obs, *_ = env.step(robots_straight(env))
    assert obs[INTRUDER_AGENT]["observation"].tolist() == [0, 0, 0, 1, 0]  # capped at t - 1


def test_sweep_detection_time_full_view() -> None:
    # one robot sweeping d = 8 from (0, +1, free), p_d = 1: at segment 5 at time 5
    env = make("full", num_segments=8, num_robots=1, penetration_time=12, p_detect=1.0,
               patrol_start="fixed", defender_policy=1.0)
    env.reset(seed=0)
    for step in range(1, 6):
        _, rewards, *_ , infos = env.step(robots_straight(env, 1 + 5 if step == 1 else 0))
        assert infos[INTRUDER_AGENT]["detected"] == (1 if step == 5 else 0)
    assert rewards[INTRUDER_AGENT] == -1.0
    record = env.finished_intruders[0]
    assert record["arrival_time"] == 0 and record["end_time"] == 5


def test_penetration_completes_at_last_step() -> None:
    # t = 3, segment 6 is out of reach of a robot at 0 by time 2
    env = make("full", num_segments=8, num_robots=1, penetration_time=3, p_detect=1.0,
               patrol_start="fixed", reward_mode="section")
    env.reset(seed=0)
    env.step(robots_straight(env, 1 + 6))
    _, rewards, *_ , infos = env.step(robots_straight(env))
    assert infos[INTRUDER_AGENT]["penetrated"] == 1 and rewards == {"robot_0": -1.0,
                                                                     INTRUDER_AGENT: 1.0}


def test_truncation_masks_attacks_that_cannot_finish() -> None:
    env = make("full", num_segments=8, num_robots=1, penetration_time=4, max_cycles=6,
               patrol_start="fixed")
    obs, _ = env.reset(seed=0)
    allowed = []
    for _ in range(6):
        allowed.append(bool(obs[INTRUDER_AGENT]["action_mask"][1:].any()))
        obs, *_ = env.step(robots_straight(env))
    assert allowed == [True, True, True, True, False, False]  # time r needs r + 3 <= 6


def test_masked_action_is_a_no_op_in_the_env_and_an_error_in_the_core() -> None:
    env = make("full", num_segments=8, num_robots=1, patrol_start="fixed")
    env.reset(seed=0)
    *_ , infos = env.step(robots_straight(env, 1))  # segment 0: occupied
    assert infos[INTRUDER_AGENT]["refused"] == 1 and infos[INTRUDER_AGENT]["started"] == 0
    core = AttackCore(env.engine, "full", None)
    with pytest.raises(ValueError, match="masked"):
        core.begin(np.array([1 + int(env.engine.pos[0, 0])]), np.random.default_rng(0))
    with pytest.raises(ValueError, match="intruder actions"):
        core.begin(np.array([99]), np.random.default_rng(0))


@pytest.mark.parametrize("mode", ["team", "section"])
def test_rewards_are_zero_sum(mode: str) -> None:
    env = make("full", num_segments=12, num_robots=3, penetration_time=4, reward_mode=mode,
               max_cycles=400)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    events = 0
    while env.agents:
        mask = obs[INTRUDER_AGENT]["action_mask"].astype(bool)
        attack = int(rng.choice(np.flatnonzero(mask)))
        actions = {a: int(rng.integers(2)) for a in env.robots}
        obs, rewards, *_ = env.step({**actions, INTRUDER_AGENT: attack})
        robot_sum = sum(rewards[a] for a in env.robots)
        if rewards[INTRUDER_AGENT] != 0.0:
            events += 1
        if mode == "section":
            assert robot_sum == -rewards[INTRUDER_AGENT]
        else:
            assert all(rewards[a] == -rewards[INTRUDER_AGENT] for a in env.robots)
    assert events > 20


@pytest.mark.parametrize("view", VIEWS)
def test_detection_frequency_matches_exact_ppd(view: str) -> None:
    # One attack in each of n fences from a fixed state (the core the env runs, B = n); the
    # detected share must match ppd_j(s). The blind view may attack the robot's own segment.
    # Tolerance: 4 standard errors of a binomial share with n = 20000 (fixed seed).
    d, t, p_d, p, n = 6, 5, 0.7, 0.6, 20000
    j = 4 if view == "full" else 1
    exact = ppd_table(d, t, 1, p_d, np.full((d, 2), p), "line")[1, 0, 0, j]
    model = FenceModel(d, 1, 1, t, p_d)
    engine = FenceEngine(model, num_envs=n, attack_rate=0.0, defender_policy=p)
    core = AttackCore(engine, view, None)
    rng = np.random.default_rng(7)
    engine.reset(rng, start=(1, 0, 0))
    core.reset()
    outcome = core.begin(np.full(n, 1 + j), rng)
    detected = outcome.detected.copy()
    penetrated = outcome.penetrated.copy()
    for _ in range(t - 1):
        engine.step(engine.policy_turns(rng), rng)
        step = core.advance(rng)
        assert not (detected & step.detected).any()  # detected at most once
        detected |= step.detected
        penetrated |= step.penetrated
    assert (detected ^ penetrated).all()  # every attack resolved exactly once
    assert not core.active.any()
    se = np.sqrt(exact * (1 - exact) / n)
    assert abs(detected.mean() - exact) < 4 * se


@pytest.mark.parametrize("view", VIEWS)
def test_unknown_or_missing_agents_are_errors(view: str) -> None:
    env = make(view, num_segments=8, num_robots=2, tau=1, penetration_time=4)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="unknown: \\['robot_9'\\]"):
        env.step({**robots_straight(env), "robot_9": 0})
    actions = robots_straight(env)
    del actions["robot_1"]
    with pytest.raises(ValueError, match="missing: \\['robot_1'\\]"):
        env.step(actions)
    env.step(robots_straight(env))  # the refused calls changed nothing


@pytest.mark.parametrize("tau", [0, 1, 2, 3])
def test_stationary_start_law_matches_long_run_frequencies(tau: int) -> None:
    # Issue 21: at tau = 0 every start was (0, +1, free). The start of each robot is drawn from
    # the long-run frequencies of the patrol: a chi-square test of 20,000 draws (fixed seed) at
    # the 0.999 quantile, and states of zero frequency never drawn.
    from analytic.objectives import long_run_frequencies
    from fence_env.adversary import stationary_starts

    env = make("full", num_segments=8, num_robots=2, tau=tau, penetration_time=4,
               defender_policy=0.6)
    sec = env.model.section
    freq = long_run_frequencies(sec.d, sec.tau, 0.6, sec.topology)
    starts = stationary_starts(env.engine, np.random.default_rng(11), 10000).reshape(-1, 3)
    counts = np.zeros_like(freq)
    np.add.at(counts, (starts[:, 0], starts[:, 1], starts[:, 2]), 1)
    n = starts.shape[0]
    assert counts[freq == 0].sum() == 0
    expected = n * freq[freq > 0]
    assert expected.min() > 5  # the chi-square approximation holds
    stat = float(((counts[freq > 0] - expected) ** 2 / expected).sum())
    assert stat < chi2_quantile_999(expected.size - 1), stat
    # ... and through the env's reset: the first robot's start over 300 seeds takes every state
    # of the law (each has frequency >= 0.023 here, so each is missed in 300 draws with
    # probability < 1e-3).
    seen = set()
    for seed in range(300):
        env.reset(seed=seed)
        seen.add(tuple(int(x) for x in env.engine.states()[0, 0]))
    support = {tuple(int(i) for i in s) for s in np.argwhere(freq > 0)}
    assert seen == support
