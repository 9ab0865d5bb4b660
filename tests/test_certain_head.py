"""The certain policy head: straight-probabilities that reach exactly 0 and 1, executed as read.

A network without hidden layers reads the one-hot position directly, so its weights set every
state's probability: large at the two ends (the softmax head gives 0.9997 there, the certain head
exactly 1), moderate in between. Sampling checks use fixed seeds and 5.5 binomial standard errors.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
import torch as th

import analytic
from agents.base import STRAIGHT, free_state_observations
from agents.learned import (
    CERTAINTY,
    LearnedPolicy,
    build_policy,
    certain_straight,
    extract_straight_table,
    load_policy,
    save_policy,
    set_initial_straight,
)
from analytic.errors import ParameterError
from analytic.model import SectionModel

SECTION = SectionModel(4, 6, 2, 0.9)
END_SOFTMAX = 0.9997  # the softmax probability at both ends
MIDDLE = 0.65  # the executed probability in the middle


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def _network(head: str) -> LearnedPolicy:
    policy = build_policy(SECTION, 8, 0, head)
    layer = policy.action_net
    assert isinstance(layer, th.nn.Linear)
    middle_softmax = CERTAINTY + MIDDLE * (1.0 - 2.0 * CERTAINTY)
    with th.no_grad():
        layer.weight.zero_()
        layer.bias.zero_()
        for pos in range(SECTION.d):  # the observation's first d entries: one-hot position
            end = pos in (0, SECTION.d - 1)
            layer.weight[STRAIGHT, pos] = _logit(END_SOFTMAX if end else middle_softmax)
    return LearnedPolicy(policy, SECTION)


def test_certain_table_has_exact_zero_and_one() -> None:
    certain = _network("certain").straight_table()
    softmax = _network("softmax").straight_table()
    ends = [(0, 0), (0, 1), (3, 0), (3, 1)]
    for pos, h in ends:
        assert certain[pos, h] == 1.0
        assert softmax[pos, h] == pytest.approx(END_SOFTMAX, abs=1e-6)
        assert softmax[pos, h] < 1.0
    assert certain[1:3] == pytest.approx(np.full((2, 2), MIDDLE), abs=1e-6)
    assert np.array_equal(certain_straight(np.array([0.0, CERTAINTY, 0.5, 1 - CERTAINTY, 1.0])),
                          np.array([0.0, 0.0, 0.5, 1.0, 1.0]))


def test_certain_table_scores_where_the_softmax_one_cannot() -> None:
    """The strong objective counts recurrent states: a probability of 0.9997 instead of 1 keeps
    a hopeless state recurrent and the value at 0; the certain head makes it transient."""
    certain = _network("certain").straight_table()
    softmax = _network("softmax").straight_table()
    assert analytic.policy_value(4, 6, 2, 0.9, softmax, "strong") == 0.0
    assert analytic.policy_value(4, 6, 2, 0.9, certain, "strong") > 0.1


def test_sampling_is_the_table() -> None:
    """LearnedPolicy.predict (the env's and the report's Monte Carlo) and the SB3 policy's own
    forward pass (what PPO's rollouts sample) draw straight with the table's probability."""
    learned = _network("certain")
    table = learned.straight_table()
    obs = free_state_observations(SECTION).reshape(-1, 8)
    draws = 4000
    th.manual_seed(0)
    batch = np.repeat(obs, draws, axis=0)
    predicted = learned.predict(batch)[0].reshape(-1, draws)
    with th.no_grad():
        actions, _, log_prob = learned.policy(th.as_tensor(batch))
    forward = actions.numpy().reshape(-1, draws)
    for sampled in (predicted, forward):
        share = (sampled == STRAIGHT).mean(axis=1)
        for q, got in zip(table.ravel(), share, strict=True):
            if q in (0.0, 1.0):
                assert got == q  # never the other action
            else:
                assert abs(got - q) <= 5.5 * math.sqrt(q * (1 - q) / draws)
    ends = np.isin(np.arange(obs.shape[0]) // 2, (0, SECTION.d - 1))
    assert np.all(log_prob.numpy().reshape(-1, draws)[ends] == 0.0)  # certain: log 1


def test_save_load_keeps_the_head(tmp_path: Path) -> None:
    learned = _network("certain")
    path = save_policy(learned.policy, tmp_path / "model.safetensors",
                       SECTION, hidden_size=8, num_layers=0)
    again = load_policy(path, SECTION)
    assert np.array_equal(extract_straight_table(again, SECTION), learned.straight_table())
    plain = _network("softmax")
    path = save_policy(plain.policy, tmp_path / "plain.safetensors",
                       SECTION, hidden_size=8, num_layers=0)
    assert type(load_policy(path, SECTION)).__name__ == "ActorCriticPolicy"


def test_initial_straight_is_the_executed_probability() -> None:
    policy = build_policy(SECTION, 8, 1, "certain")
    set_initial_straight(policy, 0.95)
    assert extract_straight_table(policy, SECTION) == pytest.approx(np.full((4, 2), 0.95),
                                                                    abs=1e-6)


def test_bad_head() -> None:
    with pytest.raises(ParameterError, match="policy_head"):
        build_policy(SECTION, 8, 1, "hard")
    with pytest.raises(ParameterError, match="certainty"):
        build_policy(SECTION, 8, 1, "certain", certainty=0.5)


@pytest.mark.parametrize(("algorithm", "head", "trainer"),
                         [("sb3-ppo", "certain", "sb3-ppo"), ("auto", "auto", "aggregated-ppo")])
def test_trainer_runs_the_certain_head_with_patient_strikes(tmp_path: Path, algorithm: str,
                                                            head: str, trainer: str) -> None:
    """train.py --policy-head certain --patience H (both trainers; auto resolves to aggregated
    PPO and the certain head): the run folder records both, the saved model is the certain
    head, the learned table is what it executes, and the run's value is ``patient`` at H."""
    import json

    from agents.training import patrol as train
    from analytic.objectives import policy_value

    args = train.parse_args([
        "--num-segments", "8", "--num-robots", "2", "--tau", "2", "--penetration-time", "5",
        "--p-detect", "0.8", "--intruder", "full_knowledge_timed", "--policy-head", head,
        "--certainty", "0.05", "--patience", "3", "--num-fences", "4", "--n-steps", "16",
        "--batch-size", "64", "--n-epochs", "1", "--total-timesteps", "256",
        "--algorithm", algorithm,
        "--no-progress-bar", "--no-evaluate", "--runs-dir", str(tmp_path), "--run-name", "r"])
    result = train.train(args)
    config = json.loads((result.run_dir / "config.json").read_text())["args"]
    assert config["policy_head"] == "certain" and config["patience"] == 3
    assert config["algorithm"] == trainer
    assert result.exact_value == pytest.approx(policy_value(
        4, 5, 2, 0.8, result.straight_table, "patient", patience=3), abs=1e-12)
    assert result.exact["patient"] == result.exact_value
    section = SectionModel(4, 5, 2, 0.8)
    loaded = load_policy(result.run_dir / "model.safetensors", section)
    assert type(loaded).__name__ == "CertainActorCriticPolicy"
    assert np.array_equal(extract_straight_table(loaded, section),
                          np.asarray(result.straight_table))
    with pytest.raises(ParameterError, match="patience"):
        train.check_args(train.Args(intruder="random", patience=3))
    with pytest.raises(ParameterError, match="policy_head"):
        train.check_args(train.Args(policy_head="hard"))
