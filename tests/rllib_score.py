"""RLlib's trained ``RLModule`` scored exactly by fence_env.score_policy (issue 32).

Run by ``make test-rllib`` in RLlib's own virtual environment (RLlib 2.60 needs gymnasium
1.2.2; the main venv has 1.4), so this file's name does not start with ``test_``: the main suite
does not collect it. See docs/marl/rllib.md.

PPO on RLlib's new API stack trains the robots' shared module for two iterations; its score
through :func:`agents.adapters.rllib_policy` is checked against what does not use the adapter:
the tables of RLlib's own action distribution in every state and the brute-force oracle's values
of them (tests/test_team_oracle.py), and the detected share measured on the env itself with
the actions RLlib's own sampler (its ``GetActions`` connector) draws.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import gymnasium
import numpy as np
import pytest

pytestmark = pytest.mark.rllib

if gymnasium.__version__ != "1.2.2":
    pytest.skip("RLlib 2.60 runs with gymnasium 1.2.2 (make test-rllib)", allow_module_level=True)
pytest.importorskip("ray.rllib")

import torch  # noqa: E402
from library_checks import env_detected_share, library_tables, oracle_of  # noqa: E402
from test_team_oracle import LONG_RUN  # noqa: E402

from agents.adapters import rllib_policy  # noqa: E402
from agents.training.rllib import ROBOT_POLICY, build_config, ray_scratch  # noqa: E402
from analytic.errors import ParameterError  # noqa: E402
from analytic.model import FenceModel  # noqa: E402
from analytic.team import team_value  # noqa: E402
from fence_env import fence_patrol_v0, score_policy  # noqa: E402
from fence_env.scoring import env_observations  # noqa: E402

#: the recipe's fence (docs/marl/rllib.md): the robots against the env's random intruder
FENCE: dict[str, Any] = {"num_segments": 8, "num_robots": 2, "penetration_time": 4,
                         "attack_rate": 0.5}
ITERATIONS = 2
#: Monte Carlo tolerance in standard errors: with the seed fixed the check repeats its draws; a
#: correct adapter would fail it with probability below 1e-4 over seeds (normal tail of 4 SE)
Z = 4.0


@pytest.fixture(scope="module")
def algo(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """RLlib's PPO (the project's robot module set-up) trained ITERATIONS iterations of 1,000
    steps on FENCE, in this process (no remote env runner), seeded; Ray's files in a temporary
    folder (and HOME one too: Ray and Tune must write nothing there)."""
    import ray
    import ray.tune.trainable.trainable as trainable_module

    run_dir = tmp_path_factory.mktemp("rllib")
    with pytest.MonkeyPatch.context() as patch, ray_scratch(run_dir) as tmp:
        patch.setenv("HOME", str(run_dir))
        patch.setenv("RAY_TMPDIR", str(tmp))
        patch.setattr(trainable_module, "DEFAULT_STORAGE_PATH", str(run_dir / "ray_results"))
        ray.init(num_cpus=2, include_dashboard=False, _temp_dir=str(tmp), log_to_driver=False)
        try:
            config = build_config("robots", {**FENCE, "max_cycles": 100}, num_env_runners=0,
                                  train_batch_size=1000, seed=0)
            trainer = config.build_algo()
            for _ in range(ITERATIONS):
                trainer.train()
            yield trainer
            trainer.stop()
        finally:
            ray.shutdown()
    assert not os.path.exists(tmp)  # Ray's short scratch folder went with it


def _v(value: float | None) -> float:
    """A value of a score that must be there."""
    assert value is not None
    return float(value)


def _rllib_probs(module: Any) -> Any:
    """RLlib's own exploration distribution of ``module``: its ``TorchCategorical``'s probs."""
    def probs(agent: str, observations: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            out = module.forward_exploration({"obs": torch.as_tensor(observations)})
            dist = module.get_exploration_action_dist_cls().from_logits(
                out["action_dist_inputs"].double())
            return dist._dist.probs.numpy()  # torch's Categorical inside it

    return probs


def _rllib_sampler(module: Any, *, explore: bool = True) -> Any:
    """Actions drawn by RLlib's own module-to-env piece (``GetActions``), as its env runners
    draw them: the module's forward pass, then the connector samples from its distribution."""
    from ray.rllib.connectors.module_to_env import GetActions
    from ray.rllib.env.single_agent_episode import SingleAgentEpisode

    connector = GetActions()

    def act(agent: str, observations: np.ndarray) -> np.ndarray:
        batch = {"obs": torch.as_tensor(observations)}
        with torch.no_grad():
            out = (module.forward_exploration if explore else module.forward_inference)(batch)
            out = connector(rl_module=module, batch=dict(out), episodes=[SingleAgentEpisode()],
                            explore=explore)
        return out["actions"].numpy()

    return act


def test_trained_module_is_scored_exactly(algo: Any) -> None:
    module = algo.get_module(ROBOT_POLICY)
    env = fence_patrol_v0.parallel_env(**FENCE)
    score = score_policy(env, rllib_policy(module), references=False)
    assert score.exact and score.tables is not None
    # the read-off is RLlib's own distribution, state by state
    tables = library_tables(env, _rllib_probs(module))
    for mine, theirs in zip(score.tables, tables, strict=True):
        np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-12)
    # the brute force of those tables (tests/test_team_oracle.py; its 1e-10 tolerance)
    oracle = oracle_of(env, tables)
    for objective, value in oracle.items():
        assert abs(_v(score.objectives[objective]) - value) <= LONG_RUN
    # and the env itself, RLlib's sampler acting: the random intruder's detected share
    torch.manual_seed(0)
    measured = env_detected_share(FENCE, _rllib_sampler(module), fences=40, burn=64,
                                  window=250, seed=0)
    weak = _v(score.objectives["weak"])
    assert abs(measured.share - weak) <= Z * measured.se, (measured, weak)
    print({name: round(float(v), 4) for name, v in score.by_intruder.items() if v is not None},
          f"measured {measured.share:.4f} +- {measured.se:.4f} ({measured.intruders} intruders)",
          f"straight-probabilities {min(t.min() for t in tables):.3f} to "
          f"{max(t.max() for t in tables):.3f}")


def test_the_env_runners_module_acts_as_the_learners(algo: Any) -> None:
    """What the adapter reads (the local env runner's module, ``algo.get_module``) acts as the
    module the learner trained: RLlib synced the actor after the last update (only the actor:
    the env runner's module is inference-only, its value branch is not kept in step)."""
    learner = algo.learner_group._learner.module[ROBOT_POLICY]
    env = fence_patrol_v0.parallel_env(**FENCE)
    obs = env_observations(env, np.arange(8)[:, None].repeat(2, axis=1))["robot_0"]
    assert obs.shape[0] == 8  # every free state of robot 0 (tau = 1: c is 0)
    np.testing.assert_array_equal(rllib_policy(algo.get_module(ROBOT_POLICY))("robot_0", obs),
                                  rllib_policy(learner)("robot_0", obs))


def test_greedy_module_is_scored_as_rllibs_evaluation(algo: Any) -> None:
    """``explore=False``: the actions RLlib's evaluation takes (the argmax), a deterministic
    policy, scored as its 0/1 table."""
    module = algo.get_module(ROBOT_POLICY)
    env = fence_patrol_v0.parallel_env(**FENCE)
    greedy = rllib_policy(module, explore=False)
    score = score_policy(env, greedy, references=False)
    act = _rllib_sampler(module, explore=False)
    tables = library_tables(env, lambda agent, obs: np.eye(2)[act(agent, obs)])
    assert score.tables is not None
    for mine, theirs in zip(score.tables, tables, strict=True):
        np.testing.assert_array_equal(mine, theirs)
    model = FenceModel(8, 2, 1, 4, p_detect=0.9, coupling="independent")
    for objective, value in score.objectives.items():
        assert value == team_value(model, tables, objective)


def test_a_module_set_to_go_straight_is_scored_as_its_table(algo: Any) -> None:
    """Column 0 is straight: a module whose logits head is zeroed but for a bias of +2 on
    action 0 goes straight with probability 1 / (1 + e^-2) in every state, and scores as that
    constant table."""
    import copy

    module = copy.deepcopy(algo.get_module(ROBOT_POLICY))
    head = [m for m in module.pi.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        head.weight.zero_()
        head.bias.copy_(torch.tensor([2.0, 0.0]))
    env = fence_patrol_v0.parallel_env(**FENCE)
    score = score_policy(env, rllib_policy(module), references=False)
    straight = 1.0 / (1.0 + np.exp(-2.0))
    assert score.tables is not None
    for table in score.tables:
        np.testing.assert_allclose(table, straight, rtol=0, atol=1e-7)  # float32 logits
    model = FenceModel(8, 2, 1, 4, p_detect=0.9, coupling="independent")
    expected = team_value(model, [np.full((4, 2), straight)] * 2, "weak")
    assert abs(_v(score.objectives["weak"]) - expected) <= 1e-6


def test_multi_module_finds_the_robots_module_and_names_a_bad_mapping(algo: Any) -> None:
    multi = algo.env_runner.module  # the MultiRLModule of the run
    env = fence_patrol_v0.parallel_env(**FENCE)
    obs = env.reset(seed=0)[0]["robot_0"][None, :]
    single = rllib_policy(multi[ROBOT_POLICY])("robot_0", obs)
    np.testing.assert_array_equal(rllib_policy(multi)("robot_0", obs), single)
    mapped = rllib_policy(multi, module_of=lambda agent: ROBOT_POLICY)
    np.testing.assert_array_equal(mapped("robot_1", obs), single)
    with pytest.raises(ParameterError, match=r"module_of.*'nobody'"):
        rllib_policy(multi, module_of=lambda agent: "nobody")("robot_0", obs)


def test_score_policy_names_the_output_of_a_module_that_fails(algo: Any) -> None:
    """A module that cannot read the env's observations (a wrong preprocess) gets the
    scorer's one error, which names the policy."""
    module = algo.get_module(ROBOT_POLICY)
    env = fence_patrol_v0.parallel_env(**FENCE)
    bad = rllib_policy(module, preprocess=lambda obs: obs[:, :3])
    with pytest.raises(ValueError, match="policy"):
        score_policy(env, bad, references=False)

