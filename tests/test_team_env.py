"""The envs and the engine with territories, sensing, couplings and observe="team" (issue 23).

The statistical agreement of the engine with the exact team ppd is in
tests/test_team_validation.py; here: the API checkers, shapes, and the rules of the model that
hold on every trajectory.
"""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import api_test, parallel_api_test, render_test

import fence_env
from analytic.errors import ParameterError
from analytic.model import FenceModel
from fence_env.engine import FenceEngine
from fence_env.gym_env import FencePatrolGymEnv

SMALL = {"num_segments": 12, "num_robots": 3, "penetration_time": 5, "attack_rate": 0.5}
OPTIONS = [
    pytest.param({"overlap": 1}, id="overlap"),
    pytest.param({"sensing": {-2: 0.2, 0: 0.9, 1: 0.5}}, id="sensing"),
    pytest.param({"territories": [(0, 2), (3, 8), (7, 11)], "intruder": "full_knowledge",
                  "coupling": "independent", "defender_policy": [0.5, 0.7, 0.6]},
                 id="unequal"),
    pytest.param({"observe": "team", "overlap": 1, "intruder": "full_knowledge"},
                 id="observe-team"),
    pytest.param({"topology": "ring", "sensing": {-1: 0.5, 0: 1.0}}, id="ring-sensing"),
]


@pytest.mark.parametrize("options", OPTIONS)
def test_pettingzoo_api_tests_pass(options: dict[str, object]) -> None:
    parallel_api_test(fence_env.parallel_env(max_cycles=50, **SMALL, **options), num_cycles=60)
    api_test(fence_env.env(max_cycles=50, **SMALL, **options), num_cycles=20)


@pytest.mark.parametrize("options", [p for p in OPTIONS if "observe" not in p.values[0]])
def test_gymnasium_checker_passes(options: dict[str, object]) -> None:
    kwargs = {key: value for key, value in options.items() if key != "defender_policy"}
    check_env(FencePatrolGymEnv(max_cycles=50, **SMALL, **kwargs), skip_render_check=True)
    vec = gymnasium.make_vec("FencePatrol-v0", num_envs=3, **SMALL, **kwargs)
    obs, _ = vec.reset(seed=0)
    obs, *_ = vec.step(np.array([0, 1, 0]))
    assert obs.shape == (3, vec.single_observation_space.shape[0])
    vec.close()


def test_team_observation_is_own_block_then_every_robot() -> None:
    env = fence_env.parallel_env(observe="team", overlap=1, **SMALL)
    size = env.engine.observation_size
    assert env.observation_space("robot_0").shape == ((3 + 1) * size,)
    obs, _ = env.reset(seed=0, options={"start": [[0, 0, 0], [3, 1, 0], [2, 0, 0]]})
    for _ in range(7):
        obs, *_ = env.step({agent: 0 for agent in env.agents})
        own = fence_env.parallel_env(overlap=1, **SMALL)
        state = env.state()
        for r, agent in enumerate(env.possible_agents):
            np.testing.assert_array_equal(obs[agent][:size], state[r * size:(r + 1) * size])
            np.testing.assert_array_equal(obs[agent][size:], state)
            assert obs[agent].dtype == np.float32
            assert own.observation_space(agent).shape == (size,)


def test_overlapping_robots_share_a_segment_and_never_block() -> None:
    model = FenceModel(8, 2, 1, 4, 0.9, territories=[(0, 5), (2, 7)])
    engine = FenceEngine(model, num_envs=1, attack_rate=0.0)
    rng = np.random.default_rng(0)
    # robot 0 at segment 3 facing +, robot 1 at segment 2 + 1 = 3 facing +: the same segment
    engine.reset(rng, start=[[3, 0, 0], [1, 0, 0]])
    assert engine.first[0] + engine.pos[0, 0] == engine.first[1] + engine.pos[0, 1] == 3
    engine.step([[False, False]], rng)
    assert engine.pos.tolist() == [[4, 2]]  # both moved on: nobody waits for the other
    for _ in range(30):  # and each stays in its own territory
        engine.step(rng.random((1, 2)) < 0.3, rng)
        assert 0 <= engine.pos[0, 0] <= 5 and 0 <= engine.pos[0, 1] <= 5


def test_random_intruder_avoids_occupied_segments_and_reaches_gaps() -> None:
    # a gap (segments 4, 5) that no territory covers: sensed ahead, never entered
    model = FenceModel(10, 2, 1, 3, territories=[(0, 3), (6, 9)], sensing={0: 0.9, 1: 0.5})
    engine = FenceEngine(model, num_envs=200, intruder="random", attack_rate=1.0, record=True)
    rng = np.random.default_rng(1)
    chosen = set()
    engine.reset(rng)
    for _ in range(40):
        events = engine.step(engine.policy_turns(rng), rng)
        assert events.records is not None
        for records in events.records:
            for record in records:
                occupied = {model.territories[r][0] + s[0] for r, s in enumerate(record["states"])}
                assert record["segment"] not in occupied
                chosen.add(record["segment"])
    assert {4, 5} <= chosen and chosen <= set(range(10))


def test_coordinated_coupling_shares_one_draw() -> None:
    model = FenceModel(8, 2, 1, 4, 0.9, overlap=1, coupling="coordinated")
    engine = FenceEngine(model, num_envs=500, attack_rate=0.0, defender_policy=0.5)
    rng = np.random.default_rng(2)
    engine.reset(rng, start=[[2, 0, 0], [3, 0, 0]])  # both free, both with a choice
    turns = engine.policy_turns(rng)
    assert turns.shape == (500, 2) and np.array_equal(turns[:, 0], turns[:, 1])
    assert 0.4 < turns[:, 0].mean() < 0.6  # p = 0.5: about half turn
    independent = engine.policy_turns(rng, coordinated=False)
    assert not np.array_equal(independent[:, 0], independent[:, 1])
    # the paper's layout keeps its one draw per robot unless told otherwise
    paper = FenceEngine(FenceModel(8, 2, 1, 4, 0.9), num_envs=500, attack_rate=0.0)
    paper.reset(rng, start=[[2, 0, 0], [3, 0, 0]])
    turns = paper.policy_turns(rng)
    assert not np.array_equal(turns[:, 0], turns[:, 1])


def test_unequal_territories_masks_and_policies() -> None:
    env = fence_env.parallel_env(territories=[(0, 2), (3, 8), (7, 11)], **SMALL)
    # robot 0's territory has 3 positions: pos 2 facing + is its forced turn
    _, infos = env.reset(seed=0, options={"start": [[2, 0, 0], [2, 0, 0], [2, 0, 0]]})
    assert infos["robot_0"]["action_mask"].tolist() == [0, 1]
    assert infos["robot_1"]["action_mask"].tolist() == [1, 1]
    with pytest.raises(ValueError, match="start"):
        env.reset(options={"start": [[3, 0, 0], [0, 0, 0], [0, 0, 0]]})  # pos 3 outside d_0 = 3
    with pytest.raises(ParameterError, match="defender_policy"):
        fence_env.parallel_env(territories=[(0, 2), (3, 8), (7, 11)],
                               defender_policy=np.full((4, 2), 0.5), **SMALL)
    tables = [np.full((3, 2), 0.2), np.full((6, 2), 0.8), np.full((5, 2), 0.5)]
    env = fence_env.parallel_env(territories=[(0, 2), (3, 8), (7, 11)], defender_policy=tables,
                                 **SMALL)
    assert [p.shape for p in env.engine.defender_policies] == [(3, 2), (6, 2), (5, 2)]


def test_team_options_are_seeded() -> None:
    def run(seed: int) -> list[float]:
        env = fence_env.parallel_env(overlap=1, sensing={-1: 0.4, 0: 0.8}, observe="team",
                                     intruder="full_knowledge", **SMALL)
        env.reset(seed=seed)
        actions = np.random.default_rng(0).integers(0, 2, size=(40, 3)).tolist()
        out = []
        for row in actions:
            _, rewards, *_ = env.step(dict(zip(env.agents, row, strict=True)))
            out.append(sum(rewards.values()))
        return out

    assert run(4) == run(4)
    assert run(4) != run(5)


def test_bad_team_arguments_are_named() -> None:
    with pytest.raises(ParameterError, match="observe"):
        fence_env.parallel_env(observe="everyone")
    from fence_env.intruders import BlindIntruder

    with pytest.raises(ParameterError, match="values"):  # a section's values on territories
        fence_env.parallel_env(overlap=1, intruder=BlindIntruder(values=[0.5] * 8))
    with pytest.raises(ParameterError, match="p_detect"):
        fence_env.parallel_env(sensing={0: 0.5}, p_detect=0.9)
    assert fence_env.parallel_env(sensing={0: 0.5, 1: 0.2}).model.p_detect == 0.5
    assert fence_env.parallel_env().model.p_detect == 0.9  # the envs' default is unchanged


def test_render_places_robots_on_their_territories() -> None:
    env = fence_env.parallel_env(num_segments=8, num_robots=2, territories=[(0, 4), (3, 7)],
                                 render_mode="ansi", attack_rate=0.0)
    env.reset(seed=0, options={"start": [[4, 1, 0], [0, 0, 0]]})
    frame = env.render()
    assert isinstance(frame, str)
    # cuts at every territory start / end (0, 3, 5, 8): robot 0 at 4 facing -, robot 1 at 3
    assert frame.startswith("|...|><|...|")
    render_test(lambda render_mode=None: fence_env.env(num_segments=8, num_robots=2, overlap=1,
                                                       render_mode=render_mode))
    image = fence_env.parallel_env(num_segments=8, num_robots=2, overlap=1,
                                   render_mode="rgb_array")
    image.reset(seed=0)
    assert image.render().shape == (64, 24 * 8, 3)


def test_sb3_vec_env_runs_team_models_with_fence_intruders() -> None:
    pytest.importorskip("stable_baselines3")
    from agents.vec_env import FenceVecEnv

    model = FenceModel(12, 3, 1, 5, 0.9, overlap=1)
    with pytest.raises(ParameterError, match="intruder_scope"):
        FenceVecEnv(model, num_fences=2)  # the default scope is one intruder per section
    env = FenceVecEnv(model, num_fences=2, intruder="full_knowledge", intruder_scope="fence",
                      reward_mode="team", seed=0)
    obs = env.reset()
    assert obs.shape == (6, env.engine.observation_size)
    obs, rewards, dones, _ = env.step(np.zeros(6, dtype=np.int64))
    assert rewards.shape == dones.shape == (6,)


def test_timed_intruder_on_territories_strikes_only_at_the_team_strong_value() -> None:
    # issue 23: the full-knowledge intruders choose by the team's ppd; the timed one strikes in
    # the joint states whose least ppd is the team's exact strong value (its detected share is
    # checked against team_value within 5.5 standard errors in tests/test_team_validation.py)
    from analytic.team import team_ppd, team_value
    from fence_env.intruders import FullKnowledgeTimedIntruder

    model = FenceModel(12, 3, 1, 5, 0.9, overlap=1, coupling="independent")
    policies = [np.full((d, 2), q) for d, q in zip((5, 6, 5), (0.6, 0.7, 0.8), strict=True)]
    engine = FenceEngine(model, num_envs=4, intruder="full_knowledge_timed", attack_rate=1.0,
                         defender_policy=policies)
    intruder = engine.intruder
    assert isinstance(intruder, FullKnowledgeTimedIntruder)
    assert intruder.threshold == pytest.approx(team_value(model, policies, "strong"), abs=1e-12)
    rng = np.random.default_rng(0)
    engine.reset(rng)
    struck = waited = 0
    for _ in range(200):
        states = engine.states()
        choice = intruder.choose(states, rng)
        for joint, target in zip(states.tolist(), choice.tolist(), strict=True):
            ppd = team_ppd(model, policies, [tuple(row) for row in joint])
            occupied = {a + row[0] for (a, _), row in zip(model.territories, joint, strict=True)}
            least = min(v for j, v in enumerate(ppd) if j not in occupied)
            if target < 0:
                waited += 1
                assert least > intruder.threshold + intruder.tolerance
            else:
                struck += 1
                assert target not in occupied and ppd[target] == pytest.approx(least, abs=1e-12)
                assert least <= intruder.threshold + intruder.tolerance
        engine.step(engine.policy_turns(rng), rng)
    assert struck > 0 and waited > 0  # both branches were seen
    with pytest.raises(ParameterError, match="patience"):
        FenceEngine(model, num_envs=1, intruder=FullKnowledgeTimedIntruder(patience=4),
                    defender_policy=policies)


@pytest.mark.parametrize("options", [
    pytest.param({"overlap": 1}, id="overlap"),
    pytest.param({"sensing": {0: 0.9, 1: 0.5}, "coupling": "independent"}, id="sensing"),
])
def test_blind_intruder_on_territories_meets_the_team_blind_value(
        options: dict[str, object]) -> None:
    # The blind intruder picks a segment of least long-run average team ppd
    # (analytic.team_average_ppd); its detected share over long patrols is the blind value.
    # Fixed seed; tolerance 5.5 standard errors of the independent fences' shares.
    from analytic.team import team_average_ppd, team_value
    from fence_patrol.reports.team_validation import _engine_long_run

    model = FenceModel(8, 2, 1, 4, 0.9, **options)  # type: ignore[arg-type]
    policies = [np.full((d, 2), q) for d, q in
                zip([b - a + 1 for a, b in model.territories], (0.6, 0.8), strict=True)]
    average = team_average_ppd(model, policies)
    assert average.min() == pytest.approx(team_value(model, policies, "blind"), abs=1e-12)
    start = np.zeros((2, 3), dtype=np.int64)
    share, se = _engine_long_run(model, policies, "blind", "blind", chains=40, arrivals=1500,
                                 burn_in=50, seed=11, start=start)
    assert 0.0 < se < 0.05
    assert abs(share - average.min()) <= 5.5 * se, (share, average.min(), se)


def test_partial_knowledge_intruder_on_territories_takes_the_least_free_average() -> None:
    from analytic.team import team_average_ppd

    model = FenceModel(12, 3, 1, 5, 0.9, overlap=1)
    engine = FenceEngine(model, num_envs=6, intruder="partial_knowledge", attack_rate=1.0,
                         defender_policy=0.7)
    average = team_average_ppd(model, 0.7)
    rng = np.random.default_rng(3)
    engine.reset(rng)
    for _ in range(30):
        states = engine.states()
        choice = engine.intruder.choose(states, rng)
        for joint, target in zip(states.tolist(), choice.tolist(), strict=True):
            occupied = {a + row[0] for (a, _), row in zip(model.territories, joint, strict=True)}
            free = [average[j] for j in range(model.num_segments) if j not in occupied]
            assert target not in occupied and average[target] == pytest.approx(min(free))
        engine.step(engine.policy_turns(rng), rng)
