"""The compiled PPO update of IPPO / MAPPO (agents.training._marl_fused, marl._FusedUpdate):
the torch path's gradients, Adam steps and learning, and its GAE; MarlArgs' defaults."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

pytest.importorskip("torchrl", minversion="0.15")

from agents.training import marl
from agents.training.marl import (
    GROUP,
    MarlArgs,
    TeamObservations,
    _FusedUpdate,
    _Rollout,
    build_modules,
    joint_flat_states,
    ppo_loss_parts,
    read_joint_table,
    train_marl,
)
from agents.training.settings import Args
from analytic.model import FenceModel

#: a coupled fence with territories of different lengths (so the observations carry the
#: robot's index)
UNEQUAL = FenceModel(12, 2, 1, 6, 0.9, territories=((0, 4), (3, 11)))
COUPLED = FenceModel(12, 2, 1, 6, 0.9, overlap=1)
#: 3 iterations of 8 fences x 16 steps, 2 epochs of 2 minibatches: a second per run
TINY = {"num_fences": 8, "rollout_steps": 16, "epochs": 2, "minibatches": 2, "hidden_size": 16}


def _networks(args: MarlArgs, model: FenceModel, observe: TeamObservations) -> tuple[Any, ...]:
    """Actor, critic (moved away from their constant start), loss and Adam, as _train makes
    them."""
    import torch
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    torch.manual_seed(1)
    actor, critic = build_modules(args, model, observe.size)
    with torch.no_grad():
        for value in (*actor.parameters(), *critic.parameters()):
            value.add_(0.5 * torch.randn_like(value))
    loss = ClipPPOLoss(actor_network=actor, critic_network=critic,
                       clip_epsilon=args.clip_epsilon, entropy_coeff=args.ent_coef,
                       normalize_advantage=True)
    loss.set_keys(reward=(GROUP, "reward"), action=(GROUP, "action"),
                  sample_log_prob=(GROUP, "action_log_prob"), value=(GROUP, "state_value"),
                  done=(GROUP, "done"), terminated=(GROUP, "terminated"))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=args.gamma, lmbda=args.gae_lambda)
    optimiser = torch.optim.Adam(loss.parameters(), lr=args.learning_rate, foreach=True)
    return actor, critic, loss, optimiser


def _samples(model: FenceModel, observe: TeamObservations, n: int, seed: int) -> Any:
    """Random samples with repeated joint states, log-weights beyond the clip range and value
    errors on both sides of smooth L1's bend."""
    import torch
    from tensordict import TensorDict

    rng = np.random.default_rng(seed)
    k, width = model.num_robots, max(model.tau, 1)
    distinct = np.stack([(rng.integers(0, d, 24) * 2 + rng.integers(0, 2, 24)) * width
                         + rng.integers(0, width, 24) for d in model.territory_lengths], axis=1)
    states = distinct[rng.integers(0, 24, n)].astype(np.int64)
    data = TensorDict({
        (GROUP, "observation"): torch.as_tensor(observe(states)),
        (GROUP, "action"): torch.as_tensor(rng.integers(0, 2, (n, k))),
        (GROUP, "action_log_prob"): torch.as_tensor(
            np.log(rng.uniform(0.2, 0.9, (n, k))).astype(np.float32)),
        "advantage": torch.as_tensor(rng.normal(size=(n, k, 1)).astype(np.float32)),
        "value_target": torch.as_tensor(2 * rng.normal(size=(n, k, 1)).astype(np.float32)),
    }, batch_size=[n])
    return states, data


@pytest.mark.parametrize(("algorithm", "observe", "epochs", "minibatches", "normalize"), [
    ("mappo", "team", 1, 1, True), ("mappo", "own", 1, 1, True), ("ippo", "own", 1, 1, True),
    ("ippo", "team", 1, 1, True), ("mappo", "team", 2, 3, True), ("ippo", "own", 2, 3, True),
    ("mappo", "team", 2, 4, False)])  # 90 samples in 4: a last minibatch of 2
def test_fused_update_takes_the_torch_paths_steps(algorithm: str, observe: str, epochs: int,
                                                  minibatches: int, normalize: bool) -> None:
    """Per minibatch the kernel's gradient (Adam's first moment after one step is 0.1 x the
    clipped gradient), Adam's moments and the parameters after several steps are the torch
    path's (ppo_loss_parts, backward, clip_grad_norm_, Adam) to float32 rounding."""
    import torch

    args = MarlArgs(algorithm=algorithm, observe=observe, ent_coef=0.05, hidden_size=16,
                    learning_rate=1e-2, normalize_advantage=normalize)
    obs = TeamObservations(UNEQUAL, observe)
    n = 90
    states, data = _samples(UNEQUAL, obs, n, seed=2)
    orders = [torch.randperm(n, generator=torch.Generator().manual_seed(e))
              for e in range(epochs)]
    minibatch = n // minibatches
    # torch's path
    actor, critic, loss, optimiser = _networks(args, UNEQUAL, obs)
    params = list(loss.parameters())
    rollout = _Rollout.of(args, obs, states, data.reshape(n, 1))
    for order in orders:
        for first in range(0, n, minibatch):
            parts = ppo_loss_parts(args, marl.direct_network(actor.module[0].module),
                                   marl.direct_network(critic.module),
                                   rollout.select(order[first:first + minibatch]))
            optimiser.zero_grad()
            (parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]).backward()
            torch.nn.utils.clip_grad_norm_(params, 0.5, foreach=True)
            optimiser.step()
    want = optimiser.state_dict()["state"]
    # the kernel, from the same start
    actor2, critic2, loss2, optimiser2 = _networks(args, UNEQUAL, obs)
    starts = [p.detach().clone() for p in loss2.parameters()]
    fused = _FusedUpdate.of(args, obs, actor2, critic2, list(loss2.parameters()), optimiser2,
                            loss2)
    assert fused is not None
    fused.update(states, data.get((GROUP, "action")).numpy(),
                 data.get((GROUP, "action_log_prob")).numpy(), data, orders, minibatch)
    got = optimiser2.state_dict()["state"]
    assert sorted(got) == sorted(want)
    for index in want:
        steps = epochs * -(-n // minibatch)
        assert float(got[index]["step"]) == float(want[index]["step"]) == steps
        for key in ("exp_avg", "exp_avg_sq"):
            # float32 sums in another order: relative 1e-4 as for ppo_loss_parts' gradients,
            # and absolute 1e-5 of the tensor's largest (a component that nearly cancels
            # keeps the rounding of its terms)
            scale = float(want[index][key].abs().max())
            torch.testing.assert_close(got[index][key], want[index][key], rtol=1e-4,
                                       atol=1e-5 * scale)
        assert float(want[index]["exp_avg"].abs().sum()) > 0  # every parameter learns
    for mine, theirs, start in zip(loss2.parameters(), params, starts, strict=True):
        # Adam moves an element by about lr per step whatever its gradient's size, so a
        # component that nearly cancels can move by a fraction of lr more or less; a wrong
        # gradient would differ by up to 2 lr per step
        torch.testing.assert_close(mine.detach() - start, theirs.detach() - start, rtol=0,
                                   atol=0.02 * args.learning_rate)


def test_fused_gae_is_the_losss_estimator_on_every_sample() -> None:
    """The critic once per distinct joint state, then TorchRL's GAE told the values: the
    loss's own estimator's advantages and value targets (which runs the critic per sample)."""
    import torch
    from tensordict import TensorDict

    args = MarlArgs(algorithm="mappo", observe="team", hidden_size=16)
    obs = TeamObservations(COUPLED, "team")
    actor, critic, loss, optimiser = _networks(args, COUPLED, obs)
    b, horizon, k = 4, 16, COUPLED.num_robots
    rng = np.random.default_rng(3)
    flat = joint_flat_states(COUPLED)
    path = flat[rng.integers(0, flat.shape[0], b * (horizon + 1))].reshape(b, horizon + 1, k)
    states, next_states = path[:, :-1], path[:, 1:]
    done = np.zeros((b, horizon, 1), dtype=bool)
    done[:, 7] = True  # a truncation inside the rollout
    base = {
        ("next", GROUP, "reward"): torch.as_tensor(
            rng.uniform(size=(b, horizon, k, 1)).astype(np.float32)),
        ("next", GROUP, "done"): torch.as_tensor(np.repeat(done[..., None], k, axis=2)),
        ("next", GROUP, "terminated"): torch.zeros(b, horizon, k, 1, dtype=torch.bool),
        ("next", "done"): torch.as_tensor(done),
        ("next", "terminated"): torch.zeros(b, horizon, 1, dtype=torch.bool)}
    expected = TensorDict(dict(base), batch_size=[b, horizon])
    expected.set((GROUP, "observation"), torch.as_tensor(
        obs(states.reshape(-1, k)).reshape(b, horizon, k, obs.size)))
    expected.set(("next", GROUP, "observation"), torch.as_tensor(
        obs(next_states.reshape(-1, k)).reshape(b, horizon, k, obs.size)))
    with torch.no_grad():
        loss.value_estimator(expected, params=loss.critic_network_params,
                             target_params=loss.target_critic_network_params)
    fused = _FusedUpdate.of(args, obs, actor, critic, list(loss.parameters()), optimiser, loss)
    assert fused is not None
    got = TensorDict(dict(base), batch_size=[b, horizon])
    fused.estimate(got, states, next_states)
    for key in ("advantage", "value_target"):
        torch.testing.assert_close(got.get(key), expected.get(key), rtol=1e-6, atol=1e-6)
        assert float(expected.get(key).abs().sum()) > 0


@pytest.mark.parametrize(("algorithm", "observe"), [("mappo", "team"), ("mappo", "own"),
                                                    ("ippo", "own")])
def test_fused_training_learns_what_the_torch_path_learns(
        monkeypatch: pytest.MonkeyPatch, algorithm: str, observe: str) -> None:
    """Same seed, both update paths: the read-off tables after 3 iterations agree to float32
    rounding (the rollouts, permutations and Adam steps are the same; measured: at most
    1.2e-7 apart, while the tables moved by 0.03 to 0.06 from their start)."""
    args = MarlArgs(algorithm=algorithm, observe=observe, policy_sharing="shared",
                    total_steps=3 * 8 * 16 * 2, seed=4, learning_rate=1e-2,
                    **TINY)  # type: ignore[arg-type]
    tables = {}
    for fused in (True, False):
        monkeypatch.setattr(marl, "FUSED_UPDATE", fused)
        result = train_marl(args, COUPLED)
        assert result.iterations == 3
        if observe == "team":
            tables[fused] = read_joint_table(result.actor, result.observations,
                                             joint_flat_states(COUPLED))
        else:
            assert result.tables is not None
            tables[fused] = np.concatenate([t.ravel() for t in result.tables])
    np.testing.assert_allclose(tables[True], tables[False], rtol=0, atol=1e-5)
    # the policy moved away from its constant start: the comparison has something to compare
    assert np.abs(tables[False] - args.init_straight).max() > 1e-2


def test_the_fused_path_applies_only_where_it_computes_the_same_update() -> None:
    """One shared actor with the softmax head: fused; one actor per robot (TorchRL's vmap) or
    the certain head: the torch path."""
    obs = TeamObservations(COUPLED, "own")
    for changes, applies in (({}, True), ({"policy_sharing": "per-robot"}, False),
                             ({"policy_head": "certain"}, False)):
        args = dataclasses.replace(MarlArgs(hidden_size=8), **changes)  # type: ignore[arg-type]
        actor, critic, loss, optimiser = _networks(args, COUPLED, obs)
        fused = _FusedUpdate.of(args, obs, actor, critic, list(loss.parameters()), optimiser,
                                loss)
        assert (fused is not None) == applies, changes


def test_marl_args_defaults_are_train_pys() -> None:
    """MarlArgs' certainty is train.py's (--certainty 0.05; issue 36: one settings home), and
    the command line's MARL settings carry it."""
    from agents.training.patrol import _fence, parse_args

    assert MarlArgs().certainty == Args().certainty == 0.05
    args = parse_args(["--algorithm", "mappo", "--num-segments", "12", "--num-robots", "2",
                       "--overlap", "1"])
    assert marl.marl_args(args, _fence(args)).certainty == MarlArgs().certainty
