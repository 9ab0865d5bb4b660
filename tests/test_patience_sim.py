"""The patient intruder simulated: the batch simulator, the engine's intruder, validate, the CLI.

Statistical checks use fixed seeds and a tolerance of 5.5 standard errors (the standard error
from the spread between independent chains or fences, as the ratio estimator of
``fence_env.batch.LongRunCounts.share``), so a correct simulator fails them with probability
below 1e-7.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import analytic
from analytic.model import FenceModel
from fence_env.batch import patient_counts
from fence_env.engine import FenceEngine
from fence_env.intruders import FullKnowledgeTimedIntruder
from fence_patrol.cli import main
from fence_patrol.reports.validation import patient_key, validate

Z_LIMIT = 5.5


@pytest.mark.parametrize(("d", "t", "tau", "p_d", "patience", "seed"), [
    (8, 12, 1, 0.9, 4, 0),
    (5, 7, 2, 0.8, 3, 1),
    (4, 5, 0, 0.7, 2, 2),
    (6, 8, 3, 1.0, 12, 3),
])
def test_batch_patient_share_matches_exact(d: int, t: int, tau: int, p_d: float,
                                           patience: int, seed: int) -> None:
    policy = np.random.default_rng(seed).uniform(0.3, 0.95, size=(d, 2))
    counts = patient_counts(d, t, tau, p_d, policy, patience, chains=10, steps=8000,
                            seed=seed)
    share, se = counts.share()
    exact = analytic.policy_value(d, t, tau, p_d, policy, "patient", patience=patience)
    assert se > 0.0
    assert abs(share - exact) <= Z_LIMIT * se
    # the patient intruder does measurably better than one striking on arrival
    if patience >= 3:
        average = analytic.policy_value(d, t, tau, p_d, policy, "strong_avg")
        assert exact < average - 6 * se


def test_engine_patient_intruder_matches_exact() -> None:
    """The env's timed intruder with patience H: its detected share among the watchers that
    strike is the objective (within 5.5 SE, widened by the share of watchers that gave up
    because another of their fence struck at their last moment: each changes the share by at
    most 1 / watchers)."""
    d, t, tau, p_d, patience = 5, 7, 1, 0.85, 3
    policy = np.random.default_rng(7).uniform(0.3, 0.95, size=(d, 2))
    model = FenceModel(d, 1, tau, t, p_d)
    intruder = FullKnowledgeTimedIntruder(patience=patience)
    fences = 300
    engine = FenceEngine(model, num_envs=fences, intruder=intruder, attack_rate=0.05,
                         defender_policy=policy)
    rng = np.random.default_rng(11)
    engine.reset(rng)
    detected = np.zeros(fences)
    finished = np.zeros(fences)
    for step in range(2500):
        result = engine.step(engine.policy_turns(rng), rng)
        if step >= 200:  # burn-in: the start state is forgotten
            detected += result.detected
            finished += result.detected + result.penetrated
    share = detected.sum() / finished.sum()
    resid = detected - share * finished
    se = np.sqrt((resid ** 2).sum() / (fences * (fences - 1))) / finished.mean()
    exact = analytic.policy_value(d, t, tau, p_d, policy, "patient", patience=patience)
    slack = intruder.gave_up / max(1, intruder.struck + intruder.gave_up)
    assert intruder.gave_up < 0.02 * intruder.struck
    assert abs(share - exact) <= Z_LIMIT * se + slack
    average = analytic.policy_value(d, t, tau, p_d, policy, "strong_avg")
    assert exact < average - Z_LIMIT * se - slack  # and it is not the impatient intruder


def test_watchers_strike_when_the_stopping_rule_says() -> None:
    """One fence, a watcher at time 0: it strikes at the first step where the table says so
    (or when its patience is spent), in an argmin segment of that state."""
    d, t, tau, patience = 6, 8, 1, 4
    policy = np.random.default_rng(3).uniform(0.3, 0.95, size=(d, 2))
    model = FenceModel(d, 1, tau, t, 0.9)
    intruder = FullKnowledgeTimedIntruder(patience=patience)
    engine = FenceEngine(model, num_envs=1, intruder=intruder, attack_rate=0.0,
                         defender_policy=policy, record=True)
    table = analytic.ppd_table(d, t, tau, 0.9, policy)
    strong, _ = analytic.state_values(table)
    rng = np.random.default_rng(5)
    for _ in range(30):
        engine.attack_rate = 1.0
        engine.reset(rng)
        engine.attack_rate = 0.0
        for elapsed in range(patience + 1):
            state = engine.states()[0, 0]
            flat = (state[0] * 2 + state[1]) * max(tau, 1) + state[2]
            should = bool(intruder.strike_table[patience - elapsed, flat])
            struck = bool(engine.intruder_active[0].any())
            assert struck == should
            if struck:
                slot = int(np.flatnonzero(engine.intruder_active[0])[0])
                segment = int(engine.intruder_segment[0, slot])
                assert table[tuple(state)][segment] == pytest.approx(strong[tuple(state)])
                break
            engine.step(engine.policy_turns(rng), rng)
        else:
            pytest.fail("the watcher never struck")


def test_infinite_patience_is_todays_intruder() -> None:
    intruder = FullKnowledgeTimedIntruder()
    assert intruder.patience is None and not intruder.watches
    with pytest.raises(ValueError, match="patience"):
        FullKnowledgeTimedIntruder(patience=-1)


def test_validate_reports_patient_rows() -> None:
    result = validate(d=4, t=5, tau=1, p_d=0.9, straight=0.7, n=200, chains=4,
                      chain_steps=3000, patience=(0, 2))
    for horizon in (0, 2):
        est = result.long_run[patient_key(horizon)]
        assert est.patience == horizon and est.objective == "patient"
        assert abs(est.estimate - est.exact) <= Z_LIMIT * est.se
    assert result.long_run[patient_key(0)].exact == pytest.approx(
        result.long_run["strong_avg"].exact, abs=1e-15)
    again = type(result).from_json(result.to_json())
    assert again.long_run[patient_key(2)] == result.long_run[patient_key(2)]


def test_cli_patience(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["findp", "--num-segments", "4", "--penetration-time", "5", "--objective",
                 "patient", "--patience", "2", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    _, value = analytic.find_p(4, 5, 1, 0.9, "patient", patience=2)
    assert payload["patience"] == 2 and payload["value"] == pytest.approx(value)
    for argv in (["findp", "--objective", "patient"],
                 ["findp", "--objective", "weak", "--patience", "3"],
                 ["validate", "--objective", "patient"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "--patience" in err and len(err.strip().splitlines()) == 1


def test_patient_strike_episodes_score_the_objective() -> None:
    """Strike episodes with patience H: one watcher per robot arrives at a long-run random
    state, strikes at its optimal moment, and its outcome is the episode's return. With the
    defender following the intruder's table, the detected share of episodes is the objective
    (independent episodes: binomial standard error)."""
    pytest.importorskip("stable_baselines3")
    from agents.base import STRAIGHT, TURN
    from agents.vec_env import FenceVecEnv

    d, t, tau, p_d, patience = 5, 7, 2, 0.85, 3
    policy = np.random.default_rng(9).uniform(0.3, 0.95, size=(d, 2))
    model = FenceModel(2 * d, 2, tau, t, p_d)
    env = FenceVecEnv(model, num_fences=200, intruder="full_knowledge_timed",
                      episodes="strike", defender_policy=policy, patience=patience, seed=4)
    assert env.max_cycles == patience + t - 1
    env.reset()
    rng = np.random.default_rng(8)
    returns: list[float] = []
    for _ in range(10):
        for _ in range(env.max_cycles):
            turns = env.engine.policy_turns(rng).reshape(-1)
            _, _, dones, infos = env.step(np.where(turns, TURN, STRAIGHT))
        assert dones.all()
        returns.extend(info["episode"]["r"] for info in infos)
    outcomes = np.asarray(returns)
    assert set(np.unique(outcomes)) <= {-1.0, 1.0}  # exactly one intruder per episode
    share = float(np.mean(outcomes > 0))
    exact = analytic.policy_value(d, t, tau, p_d, policy, "patient", patience=patience)
    se = np.sqrt(exact * (1 - exact) / outcomes.size)
    assert abs(share - exact) <= Z_LIMIT * se
    with pytest.raises(analytic.errors.ParameterError, match="patience"):
        FenceVecEnv(model, num_fences=2, intruder="full_knowledge_timed", patience=2)


def test_report_profiles_carry_a_column_per_patience() -> None:
    from analytic.model import SectionModel
    from fence_patrol.reports.analytic_report import _profile, patient_column

    section = SectionModel(5, 7, 1, 0.9)
    profile = _profile(section, "p = 0.7", np.full((5, 2), 0.7), (0, 4))
    for horizon in (0, 4):
        assert profile.values[patient_column(horizon)] == analytic.policy_value(
            5, 7, 1, 0.9, 0.7, "patient", patience=horizon)
    # no patience: the columns of before
    assert set(_profile(section, "x", np.full((5, 2), 0.7)).values) == {
        "strong", "strong_avg", "weak"}
