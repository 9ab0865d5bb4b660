"""fence_env.score_policy: exact scores of table policies against analytic and a brute force.

The oracle is tests/test_team_oracle.py's enumeration of the dense joint chain (written from
docs/model.md alone); the scorer reads a policy off the env's observations, so agreement checks
the observation layout, the read-off and the value path together. Tolerances: 1e-10 against the
oracle (its lazy-chain squaring rounds at about 1e-13 per squaring, as there); exact equality
against analytic.team_value / joint_policy_values, which compute the same sums.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_team_oracle import LONG_RUN, oracle_values

from agents.adapters import table_policy
from analytic.errors import ParameterError
from analytic.model import FenceModel
from analytic.team import team_value
from analytic.team_optimize import joint_policy_values
from fence_env import fence_patrol_v0, score_policy
from fence_env.scoring import (
    INTRUDER_OBJECTIVES,
    OBJECTIVES,
    Estimate,
    decode_observations,
    env_observations,
    read_tables,
)

#: (N, territories, tau, t, sensing): tau 0-2, sensing ahead and behind, unequal territories
Case = tuple[int, tuple[tuple[int, int], ...], int, int, dict[int, float]]
CASES: list[Case] = [
    (5, ((0, 2), (2, 4)), 1, 4, {0: 0.8}),
    (5, ((0, 3), (1, 4)), 0, 4, {0: 0.7, 1: 0.4}),
    (5, ((0, 1), (2, 4)), 2, 5, {-1: 0.3, 0: 0.9, 1: 0.5}),
    (6, ((0, 2), (2, 3), (3, 5)), 1, 3, {0: 0.6, 1: 0.3}),
]
#: the three-robot case's oracle takes seconds: slow suite
PARAMS = [*CASES[:3], pytest.param(*CASES[3], marks=pytest.mark.slow)]


def _v(value: float | None) -> float:
    """A value of a score that must be there."""
    assert value is not None
    return float(value)


def _env(n: int, territories: Any, tau: int, t: int, sensing: dict[int, float],
         coupling: str, observe: str = "own", aec: bool = False) -> Any:
    make = fence_patrol_v0.env if aec else fence_patrol_v0.parallel_env
    return make(num_segments=n, num_robots=len(territories), tau=tau, penetration_time=t,
                territories=territories, sensing=sensing, coupling=coupling, observe=observe)


def _tables(territories: Any, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(0.15, 0.85, size=(b - a + 1, 2)) for a, b in territories]


# ----------------------------------------------------------------------------- observations
@pytest.mark.parametrize("kwargs", [
    {"num_segments": 6, "num_robots": 2, "tau": 2, "penetration_time": 3},
    {"num_segments": 7, "num_robots": 2, "tau": 0, "penetration_time": 3,
     "territories": ((0, 2), (2, 6)), "observe": "team"},
    {"num_segments": 6, "num_robots": 2, "penetration_time": 3, "intruder": "agent",
     "layout": "padded"},
    {"num_segments": 6, "num_robots": 2, "penetration_time": 3, "intruder": "agent"},
])
def test_observations_are_those_the_env_emits(kwargs: dict[str, Any]) -> None:
    env = fence_patrol_v0.parallel_env(**kwargs)
    k, tau = kwargs["num_robots"], kwargs.get("tau", 1)
    model = env.unwrapped.model
    rng = np.random.default_rng(0)
    for _ in range(5):
        start = np.array([[rng.integers(d), rng.integers(2), rng.integers(max(tau, 1))]
                          for d in model.territory_lengths])
        emitted, _ = env.reset(seed=0, options={"start": start})
        flat = ((start[:, 0] * 2 + start[:, 1]) * max(tau, 1) + start[:, 2])[None, :]
        mine = env_observations(env, flat)
        for r in range(k):
            got = emitted[f"robot_{r}"]
            got = got["observation"] if isinstance(got, dict) else got
            np.testing.assert_array_equal(mine[f"robot_{r}"][0], got)
            decoded = decode_observations(env, got[None, :])
            expected = flat[0] if decoded.ndim == 2 else flat[0, r]
            np.testing.assert_array_equal(decoded[0], expected)


# ----------------------------------------------------------------------------- own tables
@pytest.mark.parametrize(("n", "territories", "tau", "t", "sensing"), PARAMS)
@pytest.mark.parametrize("coupling", ["coordinated", "independent"])
def test_table_policies_score_exactly(n: int, territories: Any, tau: int, t: int,
                                      sensing: dict[int, float], coupling: str) -> None:
    env = _env(n, territories, tau, t, sensing, coupling)
    tables = _tables(territories, 3)
    policy = table_policy(env, tables)
    model = env.unwrapped.model
    start = [(0, 0, 0)] * len(territories)
    for draws, drawn in (("independent", "independent"), ("env", coupling)):
        score = score_policy(env, policy, draws=draws, references=False)
        assert score.exact and score.observe == "own"
        for table, mine in zip(tables, score.tables or (), strict=True):
            np.testing.assert_array_equal(mine, table)
        valued = FenceModel(n, len(territories), tau, t, territories=territories,
                            sensing=sensing, coupling=drawn)  # type: ignore[arg-type]
        for objective in OBJECTIVES:
            assert score.objectives[objective] == team_value(valued, tables, objective)
        assert score.by_intruder == {name: score.objectives[obj]
                                     for name, obj in INTRUDER_OBJECTIVES.items()}
    # the oracle for the env's own draws (both couplings over the parametrisation)
    oracle = oracle_values(n, territories, tau, t, sensing, coupling, tables, start)
    for objective in OBJECTIVES:
        assert abs(_v(score.objectives[objective]) - oracle[objective]) <= LONG_RUN
    assert model.coupling == coupling  # the env is not changed


def test_aec_env_scores_as_the_parallel_one() -> None:
    case = CASES[2]
    tables = _tables(case[1], 4)
    scores = [score_policy(env, table_policy(env, tables), references=False).objectives
              for env in (_env(*case, "independent"), _env(*case, "independent", aec=True))]
    assert scores[0] == scores[1]


def test_deterministic_policy_gives_actions() -> None:
    n, territories, tau, t, sensing = CASES[0]
    env = _env(n, territories, tau, t, sensing, "independent")
    rng = np.random.default_rng(5)
    tables = [rng.integers(0, 2, size=(b - a + 1, 2)).astype(float) for a, b in territories]
    probabilities = table_policy(env, tables)

    def actions(agent: str, obs: np.ndarray) -> np.ndarray:
        return (probabilities(agent, obs)[:, 0] < 0.5).astype(np.int64)  # 1 = turn

    score = score_policy(env, actions, references=False)
    oracle = oracle_values(n, territories, tau, t, sensing, "independent", tables,
                           [(0, 0, 0)] * 2)
    for objective in OBJECTIVES:
        assert abs(_v(score.objectives[objective]) - oracle[objective]) <= LONG_RUN


# ----------------------------------------------------------------------------- team
def test_team_observations_score_a_joint_policy_exactly() -> None:
    n, territories, tau, t, sensing = 5, ((0, 2), (1, 4)), 1, 4, {0: 0.8, 1: 0.4}
    env = _env(n, territories, tau, t, sensing, "coordinated", observe="team")
    rng = np.random.default_rng(9)
    sizes = [2 * (b - a + 1) for a, b in territories]
    dense = rng.uniform(0.1, 0.9, size=(*sizes, 2))

    def policy(agent: str, obs: np.ndarray) -> np.ndarray:
        joint = decode_observations(env, obs)  # (M, 2) flat states
        p = dense[joint[:, 0], joint[:, 1], int(agent[-1])]
        return np.stack([p, 1 - p], axis=1)

    score = score_policy(env, policy, references=False)
    assert score.joint_table is not None and score.joint_states is not None
    model = env.unwrapped.model
    expected = joint_policy_values(model, score.joint_table, list(OBJECTIVES))
    assert score.objectives == expected

    def straight(r: int, joint: tuple) -> float:
        flat = [(pos * 2 + h) + c for pos, h, c in joint]
        return float(dense[flat[0], flat[1], r])

    oracle = oracle_values(n, list(territories), tau, t, sensing, "independent",
                           straight,  # type: ignore[arg-type]  # the oracle's joint form
                           [(0, 0, 0), (0, 0, 0)])
    for objective in OBJECTIVES:
        assert abs(_v(score.objectives[objective]) - oracle[objective]) <= LONG_RUN
    # a joint table listed in a file scores the same (the CLI's path)
    listed = table_policy(env, joint_states=score.joint_states, joint_table=score.joint_table)
    assert score_policy(env, listed, references=False).objectives == score.objectives
    with pytest.raises(ParameterError, match="draws"):
        score_policy(env, policy, draws="env", references=False)


# ----------------------------------------------------------------------------- one section
def test_paper_layout_under_the_shared_draw_is_the_section_value() -> None:
    from agents.exact import all_intruder_values

    env = fence_patrol_v0.parallel_env(num_segments=12, num_robots=2, tau=2,
                                       penetration_time=6, p_detect=0.8)
    table = _tables(((0, 5),), 11)[0]
    score = score_policy(env, table_policy(env, [table, table]), draws="env", patience=4,
                         references=False)
    section = env.unwrapped.model.section
    expected = all_intruder_values(section, table, patience=4)
    for name in ("random", "full_knowledge", "full_knowledge_timed", "blind", "patient"):
        assert score.by_intruder[name] == expected[name], name
    # independent draws: strong_avg is the team's (the robots are not in step), the others
    # decompose by section
    independent = score_policy(env, table_policy(env, [table, table]), references=False)
    assert independent.objectives["weak"] == pytest.approx(score.objectives["weak"], abs=1e-12)
    assert _v(independent.objectives["strong_avg"]) < _v(score.objectives["strong_avg"])
    with pytest.raises(ParameterError, match="patience"):
        score_policy(env, table_policy(env, [table, table]), patience=4, references=False)


# ----------------------------------------------------------------------------- hostile
def _small() -> Any:
    return fence_patrol_v0.parallel_env(num_segments=6, num_robots=2, penetration_time=3)


@pytest.mark.parametrize(("policy", "match"), [
    (lambda a, o: np.full((len(o), 2), np.nan), "probabilities in"),
    (lambda a, o: np.ones((len(o), 3)) / 3, "shape"),
    (lambda a, o: np.tile([1.5, -0.5], (len(o), 1)), "probabilities in"),
    (lambda a, o: np.tile([0.7, 0.7], (len(o), 1)), "summing to 1"),
    (lambda a, o: 1 / 0, "ZeroDivisionError"),
    (lambda a, o: np.array(["x"] * len(o)), "dtype"),
    (lambda a, o: [object()] * len(o), "dtype"),
    (lambda a, o: np.full(len(o), 0.3), "actions 0"),
    (lambda a, o: np.full(len(o) + 1, 1), "shape"),
    (lambda a, o: None, "dtype"),
])
def test_hostile_policies_get_one_clear_error(policy: Any, match: str, tmp_path: Path) -> None:
    before = sorted(tmp_path.iterdir())
    with pytest.raises(ValueError, match=match) as err:
        score_policy(_small(), policy, references=False)
    assert "policy" in str(err.value)
    assert sorted(tmp_path.iterdir()) == before


def test_slow_policy_is_refused() -> None:
    def slow(agent: str, obs: np.ndarray) -> np.ndarray:
        time.sleep(0.05)
        return np.tile([0.5, 0.5], (len(obs), 1))

    with pytest.raises(ValueError, match="time_limit"):
        score_policy(_small(), slow, time_limit=0.01, references=False)


def test_bad_arguments_are_named() -> None:
    ok = table_policy(_small(), [np.full((3, 2), 0.5)] * 2)
    with pytest.raises(ValueError, match="env"):
        score_policy(object(), ok)
    with pytest.raises(ValueError, match="draws"):
        score_policy(_small(), ok, draws="shared")
    with pytest.raises(ValueError, match="batch_size"):
        score_policy(_small(), ok, batch_size=0)


def test_small_batches_ask_every_observation_once_per_robot() -> None:
    env = _small()
    seen: dict[str, list[int]] = {}

    def policy(agent: str, obs: np.ndarray) -> np.ndarray:
        seen.setdefault(agent, []).append(len(obs))
        return np.tile([0.6, 0.4], (len(obs), 1))

    score_policy(env, policy, batch_size=5, references=False)
    assert seen == {"robot_0": [5, 1], "robot_1": [5, 1]}  # 2 d tau = 6 states each


# ----------------------------------------------------------------------------- out of reach
def test_out_of_reach_is_estimated_and_marked(monkeypatch: pytest.MonkeyPatch) -> None:
    import analytic.team

    # two robots on overlapping territories under the shared draw, one table each: weak and
    # strong_avg need the whole team's joint chain (196 states); with the limit lowered to 100
    # it is refused up front, as a large team's is
    env = fence_patrol_v0.parallel_env(num_segments=12, num_robots=2, penetration_time=5,
                                       overlap=1)
    tables = [np.full((7, 2), 0.8), np.full((7, 2), 0.6)]
    policy = table_policy(env, tables)
    exact = score_policy(env, policy, draws="env", references=False)
    monkeypatch.setattr(analytic.team, "JOINT_STATES_LIMIT", 100)
    with pytest.raises(ValueError, match="joint chain"):
        score_policy(env, policy, draws="env", estimate=False, references=False)
    score = score_policy(env, policy, draws="env", references=False, mc_fences=400,
                         mc_steps=400)
    assert not score.exact and score.fence_ppd is None
    value = score.objectives["weak"]
    assert isinstance(value, Estimate) and value.low <= value <= value.high
    # a 95% interval (between-fence standard error), fixed seed: it holds the exact value
    assert value.covers(_v(exact.objectives["weak"]))
    assert score.to_json()["objectives"]["weak"]["estimate"] is True
    # the full-knowledge intruder needs the team's ppd, refused by the same limit: no value,
    # and a note that says so (never a silent number)
    assert score.objectives["strong_avg"] is None
    assert any(note.startswith("strong_avg: no estimate") for note in score.notes)
    # strong and blind of the shared segments need the pair's chain, refused as well
    assert all(score.objectives[name] is not None or any(n.startswith(name) for n in score.notes)
               for name in OBJECTIVES)
    assert "estimate" in repr(score.objectives["weak"])
    assert any("out of reach" in note for note in score.notes)


def test_team_observations_out_of_reach_are_refused_with_the_estimate() -> None:
    env = fence_patrol_v0.parallel_env(num_segments=24, num_robots=4, penetration_time=12,
                                       observe="team")
    asked = []

    def policy(agent: str, obs: np.ndarray) -> np.ndarray:
        asked.append(len(obs))
        return np.tile([0.9, 0.1], (len(obs), 1))

    with pytest.raises(ValueError, match="joint states"):
        score_policy(env, policy, estimate=False, references=False)
    assert asked == []  # refused before the policy was asked anything
    score = score_policy(env, policy, references=False, mc_fences=20, mc_steps=30)
    assert isinstance(score.objectives["weak"], Estimate) and score.objectives["strong"] is None


# ----------------------------------------------------------------------------- outputs
def test_to_json_is_plain_and_the_monte_carlo_check_covers() -> None:
    n, territories, tau, t, sensing = CASES[0]
    env = _env(n, territories, tau, t, sensing, "independent")
    score = score_policy(env, table_policy(env, _tables(territories, 1)), references=False)
    doc = json.loads(json.dumps(score.to_json(), allow_nan=False))
    assert doc["objectives"] == pytest.approx(score.objectives)
    assert doc["exact"] is True and doc["references"] is None
    check = score.monte_carlo_check(fences=300, steps=200, seed=2)
    # 95% intervals (between-fence standard errors): with a fixed seed each covers its value
    assert check["random"].covers(_v(score.objectives["weak"]))
    assert check["full_knowledge"].covers(_v(score.objectives["strong_avg"]))
    assert score.fence_ppd is not None and len(score.fence_ppd["average"]) == n
    assert math.isfinite(float(check["random"]))
    # an estimate without intruders is NaN, and its JSON form says null (no NaN in JSON)
    empty = Estimate(math.nan, math.nan, math.nan, 0, 3).to_json()
    assert empty["value"] is None and empty["estimate"] is True


def test_read_tables_is_the_read_off_of_the_score() -> None:
    """read_tables gives the tables score_policy scores (probabilities and actions alike)."""
    env = fence_patrol_v0.parallel_env(num_segments=9, num_robots=2, penetration_time=4,
                                       territories=[(0, 4), (3, 8)], tau=2)
    rng = np.random.default_rng(3)
    tables = [rng.uniform(0.1, 0.9, (5, 2)), rng.uniform(0.1, 0.9, (6, 2))]
    policy = table_policy(env, tables)
    read = read_tables(env, policy)
    score = score_policy(env, policy, references=False, estimate=False)
    assert score.tables is not None
    for got, want, scored in zip(read, tables, score.tables, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-12)
        np.testing.assert_allclose(got, scored, atol=0)

    def turn_everywhere(agent: str, observations: np.ndarray) -> np.ndarray:
        return np.ones(observations.shape[0], dtype=np.int64)  # action 1: turn

    assert all(np.all(t == 0.0) for t in read_tables(env, turn_everywhere))
    team = fence_patrol_v0.parallel_env(num_segments=10, num_robots=2, penetration_time=4,
                                        overlap=1, observe="team")
    with pytest.raises(ParameterError, match="observe"):
        read_tables(team, policy)
