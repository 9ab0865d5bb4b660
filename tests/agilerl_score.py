"""AgileRL's trained IPPO scored exactly by fence_env.score_policy (issue 32).

Run by ``make test-agilerl`` in AgileRL's own virtual environment (AgileRL 2.58 needs
pettingzoo < 1.27; the main venv has 1.27), so this file's name does not start with ``test_``:
the main suite does not collect it. See docs/marl/agilerl.md.

IPPO (the recipe of tests/agilerl_task.py: AgileRL's vector env, one actor for the group
``robot``) trains for a few collect-and-learn rounds against the env's random intruder; its
score through :func:`agents.adapters.agilerl_policy` is checked against what does not use the
adapter: the probabilities ``get_action`` reports for the actions it draws, the brute-force
oracle's values of the actor's tables (tests/test_team_oracle.py), and the detected share
measured on the env itself with the actions ``get_action`` draws.
"""

from __future__ import annotations

import copy
import types
from typing import Any

import numpy as np
import pytest

pytest.importorskip("agilerl")

import torch
from agilerl_task import ROBOTS, WithoutMasks, collect, make_ippo
from library_checks import env_detected_share, library_tables, oracle_of
from test_team_oracle import LONG_RUN

import fence_env
from agents.adapters import agilerl_policy
from analytic.errors import ParameterError
from analytic.model import FenceModel
from analytic.team import team_value
from fence_env import fence_patrol_v0, score_policy
from fence_env.scoring import env_observations

#: the fence of the recipe's robots (tests/agilerl_task.py), without the episode length
FENCE: dict[str, Any] = {k: v for k, v in ROBOTS.items() if k != "max_cycles"}
#: collect-and-learn rounds of 32 vector steps over 2 envs
ROUNDS = 4
#: Monte Carlo tolerance in standard errors: with the seeds fixed the check repeats its draws; a
#: correct adapter would fail it with probability below 1e-4 over seeds (normal tail of 4 SE)
Z = 4.0


@pytest.fixture(scope="module")
def algo() -> Any:
    """IPPO trained ROUNDS rounds on the robots' env (random intruder), seeded."""
    from agilerl.utils.utils import make_multi_agent_vect_envs

    torch.manual_seed(0)
    env = make_multi_agent_vect_envs(fence_env.parallel_env, num_envs=2,
                                     extra_wrappers=[WithoutMasks], **ROBOTS)
    try:
        trainer = make_ippo(env)
        for _ in range(ROUNDS):
            experiences, _, _ = collect(trainer, env, 32)
            trainer.learn(experiences)
    finally:
        env.close()
    return trainer


def _v(value: float | None) -> float:
    """A value of a score that must be there."""
    assert value is not None
    return float(value)


def _sampler(trainer: Any) -> Any:
    """Actions drawn by AgileRL's own ``get_action`` (no infos: no masks, as in training)."""
    def act(agent: str, observations: np.ndarray) -> np.ndarray:
        action, *_ = trainer.get_action(obs={agent: observations})
        return np.asarray(action[agent])

    return act


def test_trained_ippo_is_scored_exactly(algo: Any) -> None:
    env = fence_patrol_v0.parallel_env(**FENCE)
    policy = agilerl_policy(algo)
    score = score_policy(env, policy, references=False)
    assert score.exact and score.tables is not None
    # the probabilities are those get_action reports for the actions it draws
    tables = library_tables(env, policy)
    joint = np.zeros((8, 2), dtype=np.int64)
    joint[:, 0] = np.arange(8)  # every free state of robot 0 (tau = 1)
    obs = env_observations(env, joint)["robot_0"]
    torch.manual_seed(1)
    action, logp, _, _ = algo.get_action(obs={"robot_0": obs})
    drawn = policy("robot_0", obs)[np.arange(8), action["robot_0"]]
    np.testing.assert_allclose(drawn, np.exp(logp["robot_0"]), rtol=1e-6)  # float32 log_prob
    for mine, theirs in zip(score.tables, tables, strict=True):
        np.testing.assert_array_equal(mine, theirs)
    # the brute force of those tables (tests/test_team_oracle.py; its 1e-10 tolerance)
    oracle = oracle_of(env, tables)
    for objective, value in oracle.items():
        assert abs(_v(score.objectives[objective]) - value) <= LONG_RUN
    # and the env itself, get_action acting: the random intruder's detected share
    torch.manual_seed(0)
    measured = env_detected_share(FENCE, _sampler(algo), fences=40, burn=64, window=250,
                                  seed=0)
    weak = _v(score.objectives["weak"])
    assert abs(measured.share - weak) <= Z * measured.se, (measured, weak)
    print({name: round(float(v), 4) for name, v in score.by_intruder.items() if v is not None},
          f"measured {measured.share:.4f} +- {measured.se:.4f} ({measured.intruders} intruders)",
          f"straight-probabilities {min(t.min() for t in tables):.3f} to "
          f"{max(t.max() for t in tables):.3f}")


def test_an_actor_set_to_go_straight_is_scored_as_its_table(algo: Any) -> None:
    """Column 0 is straight: an actor whose logits layer is zeroed but for a bias of +2 on
    action 0 goes straight with probability 1 / (1 + e^-2) in every state."""
    trainer = copy.deepcopy(algo)
    head = [m for m in trainer.actors["robot"].head_net.modules()
            if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        head.weight.zero_()
        head.bias.copy_(torch.tensor([2.0, 0.0]))
    env = fence_patrol_v0.parallel_env(**FENCE)
    score = score_policy(env, agilerl_policy(trainer), references=False)
    straight = 1.0 / (1.0 + np.exp(-2.0))
    assert score.tables is not None
    for table in score.tables:
        np.testing.assert_allclose(table, straight, rtol=0, atol=1e-7)  # float32 logits
    model = FenceModel(8, 2, 1, 4, p_detect=0.9, coupling="independent")
    expected = team_value(model, [np.full((4, 2), straight)] * 2, "weak")
    assert abs(_v(score.objectives["weak"]) - expected) <= 1e-6


def test_what_is_not_a_stochastic_actor_is_named(algo: Any) -> None:
    with pytest.raises(ParameterError, match="algorithm must be an AgileRL"):
        agilerl_policy(torch.nn.Linear(2, 2))
    plain = types.SimpleNamespace(actors={"robot": torch.nn.Linear(9, 2)},
                                  preprocess_observation=algo.preprocess_observation,
                                  get_network_id=algo.get_network_id)
    env = fence_patrol_v0.parallel_env(**FENCE)
    obs = env.reset(seed=0)[0]["robot_0"][None, :]
    with pytest.raises(ParameterError, match="no action distribution"):
        agilerl_policy(plain)("robot_0", obs)
    with pytest.raises(ParameterError, match="no actor for 'intruder_0'"):
        agilerl_policy(algo)("intruder_0", obs)
