"""IPPO / MAPPO at scale: the aggregated loss, the table-driven rollout, the vectorised team ppd
of the knowledge-based intruder, and a shared actor with index features on 16 robots."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("torchrl", minversion="0.15")

from agents.training.marl import (
    GROUP,
    MarlArgs,
    TeamObservations,
    _network_probs,
    _OwnPolicy,
    _Rollout,
    build_modules,
    ppo_loss_parts,
    read_tables,
    team_scores,
    train_marl,
)
from analytic.model import FenceModel
from analytic.team import team_ppd
from fence_env.intruders import FullKnowledgeIntruder, _flat_states, _TeamPpd

FENCE = FenceModel(12, 2, 1, 6, 0.9, overlap=1)


def _randomised(args: MarlArgs, model: FenceModel, observe: TeamObservations,
                seed: int) -> tuple[Any, Any]:
    """Actor and critic moved away from their constant start (every weight matters)."""
    import torch

    torch.manual_seed(seed)
    actor, critic = build_modules(args, model, observe.size)
    with torch.no_grad():
        for value in (*actor.parameters(), *critic.parameters()):
            value.add_(0.5 * torch.randn_like(value))
    return actor, critic


def _valid_states(model: FenceModel, n: int, rng: np.random.Generator) -> np.ndarray:
    """Random flat joint states ``(n, k)``, each robot inside its own territory."""
    width = max(model.tau, 1)
    cols = [(rng.integers(0, d, n) * 2 + rng.integers(0, 2, n)) * width
            + rng.integers(0, width, n) for d in model.territory_lengths]
    return np.stack(cols, axis=1).astype(np.int64)


@pytest.mark.parametrize(("algorithm", "observe", "sharing", "head"), [
    ("mappo", "own", "shared", "softmax"), ("ippo", "own", "per-robot", "softmax"),
    ("mappo", "team", "shared", "softmax"), ("ippo", "team", "shared", "softmax"),
    ("mappo", "own", "shared", "certain")])
def test_aggregated_loss_equals_torchrls_clip_ppo_loss(algorithm: str, observe: str,
                                                       sharing: str, head: str) -> None:
    """ppo_loss_parts (each network once per distinct observation) gives ClipPPOLoss's three
    terms and their gradients on the same samples, to float32 rounding."""
    import torch
    from tensordict import TensorDict
    from torchrl.objectives import ClipPPOLoss

    model = FenceModel(12, 2, 1, 6, 0.9, territories=((0, 4), (3, 11)))  # index features
    args = MarlArgs(algorithm=algorithm, observe=observe, policy_sharing=sharing,
                    hidden_size=16, ent_coef=0.05, policy_head=head, certainty=0.2)
    obs = TeamObservations(model, observe)
    actor, critic = _randomised(args, model, obs, seed=1)
    rng = np.random.default_rng(2)
    n, k = 96, model.num_robots
    states = _valid_states(model, 24, rng)[rng.integers(0, 24, n)]  # repeats: aggregation
    data = TensorDict({
        (GROUP, "observation"): torch.as_tensor(obs(states)),
        (GROUP, "action"): torch.as_tensor(rng.integers(0, 2, (n, k))),
        (GROUP, "action_log_prob"): torch.as_tensor(
            np.log(rng.uniform(0.2, 0.9, (n, k))).astype(np.float32)),
        "advantage": torch.as_tensor(rng.normal(size=(n, k, 1)).astype(np.float32)),
        "value_target": torch.as_tensor(rng.normal(size=(n, k, 1)).astype(np.float32)),
    }, batch_size=[n])
    reference = ClipPPOLoss(actor_network=actor, critic_network=critic,
                            clip_epsilon=args.clip_epsilon, entropy_coeff=args.ent_coef,
                            normalize_advantage=True)
    reference.set_keys(action=(GROUP, "action"), sample_log_prob=(GROUP, "action_log_prob"),
                       value=(GROUP, "state_value"))
    params = list(reference.parameters())
    names = ("loss_objective", "loss_critic", "loss_entropy")
    with pytest.warns(UserWarning):  # TorchRL's note on multi-agent advantage shapes
        expected = reference(data.clone())
    (expected[names[0]] + expected[names[1]] + expected[names[2]]).backward()
    expected_grads = [p.grad.clone() for p in params]
    for p in params:
        p.grad = None
    rollout = _Rollout.of(args, obs, states, data.reshape(n, 1))
    batch = rollout.select(torch.arange(n))
    # the aggregation is real: fewer network rows than samples x robots
    assert batch.actor_rows.shape[0] < n
    got = ppo_loss_parts(args, actor.module[0].module, critic.module, batch)
    (got[names[0]] + got[names[1]] + got[names[2]]).backward()
    for name in names:
        want = float(expected[name].detach())
        assert float(got[name].detach()) == pytest.approx(want, rel=1e-5, abs=1e-7)
    for p, grad in zip(params, expected_grads, strict=True):
        torch.testing.assert_close(p.grad, grad, rtol=1e-4, atol=1e-6)
        assert float(grad.abs().sum()) > 0  # every parameter is reached by the loss


@pytest.mark.parametrize("sharing", ["shared", "per-robot"])
def test_own_policy_table_is_the_network_on_each_state(sharing: str) -> None:
    """The rollout's lookup table gives what the actor gives on the observations, and its
    read-off tables are read_tables'."""
    model = FenceModel(12, 2, 2, 6, 0.9, territories=((0, 4), (3, 11)))  # tau 2: turn phases
    args = MarlArgs(policy_sharing=sharing, hidden_size=16)
    obs = TeamObservations(model, "own")
    actor, _ = _randomised(args, model, obs, seed=4)
    network = actor.module[0].module
    policy = _OwnPolicy(network, obs)
    states = _valid_states(model, 40, np.random.default_rng(5))
    np.testing.assert_allclose(policy.probs(states), _network_probs(network, obs(states)),
                               atol=1e-6)
    for got, want in zip(policy.tables(), read_tables(actor, obs), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-6)
    assert not np.allclose(policy.tables()[0][:, 0], policy.tables()[0][0, 0])  # not constant


@pytest.mark.parametrize("fence", [
    {"overlap": 1}, {"overlap": 2, "coupling": "independent"},
    {"sensing": {-1: 0.4, 0: 0.9}, "tau": 2},
    {"sensing": {0: 0.9, 1: 0.5, 2: 0.2}, "coupling": "independent", "tau": 2},
    {"territories": ((0, 4), (3, 8), (7, 11)), "coupling": "independent"}])
def test_vectorised_team_ppd_equals_team_ppd(fence: dict[str, object]) -> None:
    """The intruder's batch lookups are analytic.team_ppd, state by state (exactly)."""
    fields = dict(fence)
    tau = int(fields.pop("tau", 1))  # type: ignore[call-overload]
    model = FenceModel(12, 3, tau, 6, 0.9, **fields)  # type: ignore[arg-type]
    rng = np.random.default_rng(6)
    policies = tuple(rng.uniform(0.05, 0.95, (d, 2)) for d in model.territory_lengths)
    fast = _TeamPpd(model, policies)
    width = max(tau, 1)
    states = np.stack([np.stack([rng.integers(0, d, 30), rng.integers(0, 2, 30),
                                 rng.integers(0, width, 30)], axis=1)
                       for d in model.territory_lengths], axis=1)  # (30, k, 3)
    got = fast(_flat_states(states, tau))
    for i in range(states.shape[0]):
        want = team_ppd(model, list(policies), [tuple(s) for s in states[i].tolist()])
        np.testing.assert_allclose(got[i], want, rtol=0, atol=1e-15)


def test_shared_actor_with_index_trains_sixteen_robots_end_to_end() -> None:
    """A tiny k = 16 run (overlap 1, independent draws, own observations, one shared actor
    that reads the robot's index): it moves the policy, the robots' tables differ, and the
    team is scored exactly by structure."""
    model = FenceModel(96, 16, 1, 6, 0.9, overlap=1, coupling="independent")
    args = MarlArgs(algorithm="mappo", observe="own", policy_sharing="shared",
                    total_steps=16 * 2 * 8 * 2, num_fences=2, rollout_steps=8, epochs=2,
                    minibatches=2, hidden_size=16, learning_rate=0.01, anneal_lr=False, seed=3)
    obs = TeamObservations(model, "own")
    assert obs.with_index and obs.size == obs.own_size + 16  # end territories are shorter
    result = train_marl(args, model)
    tables = result.tables
    assert tables is not None and len(tables) == 16
    assert [t.shape[0] for t in tables] == list(model.territory_lengths)
    assert not all(np.allclose(tables[1], t) for t in tables[2:])  # the index tells them apart
    assert not np.allclose(tables[1], 0.95, atol=1e-3)  # trained away from the start
    scores = team_scores(model, tables)
    assert all(0.0 <= value <= 1.0 for value in scores.values())
    assert scores["full_knowledge"] > 0.0


def test_given_team_values_override_only_their_joint_states() -> None:
    """set_team_values' rows are looked up by code; every other joint state keeps the
    vectorised team ppd of the bound per-robot tables."""
    from fence_env.engine import FenceEngine

    model = FenceModel(12, 2, 2, 6, 0.9, overlap=1)
    rng = np.random.default_rng(8)
    policies = [rng.uniform(0.1, 0.9, (d, 2)) for d in model.territory_lengths]
    engine = FenceEngine(model, num_envs=2, intruder="full_knowledge", reward_mode="team")
    engine.set_defender_policy(policies)
    intruder = engine.intruder
    assert isinstance(intruder, FullKnowledgeIntruder)
    states = np.stack([np.stack([rng.integers(0, d, 40), rng.integers(0, 2, 40),
                                 rng.integers(0, 2, 40)], axis=1)
                       for d in model.territory_lengths], axis=1)
    states = np.unique(states, axis=0)
    before = intruder.fence_values(states)
    given = rng.uniform(0.0, 1.0, (5, model.num_segments))
    intruder.set_team_values(states[:5], given)
    after = intruder.fence_values(states)
    free = np.isfinite(after[:5])
    np.testing.assert_array_equal(after[:5][free], given[free])
    np.testing.assert_array_equal(after[5:], before[5:])
    assert not np.allclose(after[:5][free], before[:5][free])


@pytest.mark.parametrize(("algorithm", "sharing", "head"), [
    ("mappo", "shared", "softmax"), ("ippo", "shared", "certain"), ("mappo", "per-robot",
                                                                    "softmax")])
def test_direct_network_is_the_network(algorithm: str, sharing: str, head: str) -> None:
    """direct_network computes the actor's and critic's outputs exactly, and its gradients
    reach the networks' own parameters."""
    import torch

    from agents.training.marl import direct_network

    args = MarlArgs(algorithm=algorithm, policy_sharing=sharing, policy_head=head,
                    hidden_size=16, num_layers=2)
    obs = TeamObservations(FENCE, "own")
    actor, critic = _randomised(args, FENCE, obs, seed=9)
    x = torch.as_tensor(obs(_valid_states(FENCE, 30, np.random.default_rng(10))))
    for network in (actor.module[0].module, critic.module):
        fast = direct_network(network)
        assert (fast is network) == (sharing == "per-robot" and network is actor.module[0].module)
        torch.testing.assert_close(fast(x), network(x), rtol=0, atol=0)
        fast(x).sum().backward()
        grads = [p.grad.clone() for p in network.parameters()]
        network.zero_grad()
        network(x).sum().backward()
        for p, grad in zip(network.parameters(), grads, strict=True):
            torch.testing.assert_close(p.grad, grad)
        network.zero_grad()
