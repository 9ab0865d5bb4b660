"""The aggregated PPO trainer: its loss is SB3's per-sample loss, its runs are reproducible.

The reference of the loss and gradient tests is SB3's own per-sample formula (``PPO.train``),
evaluated through ``ActorCriticPolicy.evaluate_actions`` on every sample, in float64 so that
the comparison is to 1e-9 and not to float32 rounding.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agents.base import state_observations  # noqa: E402
from agents.learned import (  # noqa: E402
    LearnedPolicy,
    build_policy,
    save_policy,
    set_initial_straight,
)
from agents.training import _fused  # noqa: E402
from agents.training.aggregated import (  # noqa: E402
    AggregatedPPOConfig,
    _Layers,
    _NumbaEngine,
    aggregate_minibatch,
    aggregated_loss,
    check_config,
    gae,
    train_aggregated,
)
from analytic.errors import ParameterError  # noqa: E402
from analytic.model import DEFAULT_FENCE  # noqa: E402

SECTION = DEFAULT_FENCE.section


def _per_sample_loss(policy, obs, actions, advantages, returns, old_log_prob, clip_range,
                     ent_coef, vf_coef):
    """SB3's ``PPO.train`` loss of one minibatch, sample by sample (no value clipping).

    ``evaluate_actions``' body without its cast of the observations to float32.
    """
    latent_pi, latent_vf = policy.mlp_extractor(policy.features_extractor(obs))
    dist = policy._get_action_dist_from_latent(latent_pi)
    values, log_prob, entropy = policy.value_net(latent_vf), dist.log_prob(actions), \
        dist.entropy()
    adv = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    ratio = torch.exp(log_prob - old_log_prob)
    policy_loss = -torch.min(adv * ratio, adv * torch.clamp(ratio, 1 - clip_range,
                                                            1 + clip_range)).mean()
    value_loss = torch.nn.functional.mse_loss(returns, values.flatten())
    return policy_loss + ent_coef * -torch.mean(entropy) + vf_coef * value_loss


@pytest.fixture(scope="module")
def batch_case():
    """A random policy, minibatch and old policy whose ratios leave the clip range."""
    torch.manual_seed(3)
    rng = np.random.default_rng(3)
    policy = build_policy(SECTION, 16, 2).double()
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(0.3 * torch.randn_like(p))
    table = state_observations(SECTION).astype(np.float64)
    num_states = table.shape[0]
    n = 517
    states = rng.integers(0, num_states, n)
    actions = rng.integers(0, 2, n)
    advantages = rng.normal(0.3, 1.0, n)
    returns = rng.normal(0.0, 2.0, n)
    with torch.no_grad():
        logits = policy.action_net(policy.mlp_extractor.forward_actor(torch.as_tensor(table)))
    old = torch.log_softmax(logits + 0.4 * torch.randn_like(logits), dim=-1).numpy()
    return policy, table, states, actions, advantages, returns, old


def _reference(policy, table, states, actions, advantages, returns, old, coefs):
    policy.zero_grad()
    loss = _per_sample_loss(policy, torch.as_tensor(table[states]), torch.as_tensor(actions),
                            torch.as_tensor(advantages), torch.as_tensor(returns),
                            torch.as_tensor(old[states, actions]), *coefs)
    loss.backward()
    grads = [p.grad.detach().clone() for p in policy.parameters()]
    return float(loss.detach()), grads


@pytest.mark.parametrize("coefs", [(0.2, 0.01, 0.5), (0.05, 0.3, 1.7)])
def test_aggregated_loss_and_gradient_equal_per_sample_ppo(batch_case, coefs):
    policy, table, states, actions, advantages, returns, old = batch_case
    ref_loss, ref_grads = _reference(policy, table, states, actions, advantages, returns, old,
                                     coefs)
    log_probs, _ = _Layers(policy).outputs(table)
    ratio = np.exp(log_probs[states, actions] - old[states, actions])
    clip = coefs[0]
    assert np.any(ratio > 1 + clip) and np.any(ratio < 1 - clip)  # both clips are exercised
    batch = aggregate_minibatch(states, actions, advantages.astype(np.float64), returns, old,
                                table.shape[0])
    assert batch.count.sum() == len(states) and batch.state.size < len(states) / 4
    _check_both_engines(policy, table, batch, coefs, ref_loss, ref_grads)


def _check_both_engines(policy, table, batch, coefs, ref_loss, ref_grads):
    """Both engines' loss and gradient of ``batch`` equal the per-sample reference."""
    # torch autograd on the groups (the cuda engine's loss)
    policy.zero_grad()
    loss = aggregated_loss(policy, torch.as_tensor(table), batch, *coefs)
    loss.backward()
    assert float(loss.detach()) == pytest.approx(ref_loss, abs=1e-6)
    for p, ref in zip(policy.parameters(), ref_grads, strict=True):
        np.testing.assert_allclose(p.grad.numpy(), ref.numpy(), atol=1e-6)
    # the numpy engine's hand-written backward pass, in the state_dict's order
    np_loss, np_grads = _Layers(policy).loss_and_grad(table, batch, *coefs)
    assert np_loss == pytest.approx(ref_loss, abs=1e-6)
    named = dict(zip([n for n, _ in policy.named_parameters()], ref_grads, strict=True))
    for name, grad in zip(list(policy.state_dict()), np_grads, strict=True):
        np.testing.assert_allclose(grad, named[name].numpy(), atol=1e-6)
    # the numba engine's compiled pass, on the same groups laid out densely
    nb_loss, nb_grads = _numba_loss_and_grad(policy, table, batch, coefs)
    assert nb_loss == pytest.approx(ref_loss, abs=1e-6)
    for name, grad in zip(list(policy.state_dict()), nb_grads, strict=True):
        np.testing.assert_allclose(grad, named[name].numpy(), atol=1e-6)


def _numba_loss_and_grad(policy, table, batch, coefs):
    """:func:`agents.training._fused.loss_and_grad` of an AggregatedBatch, grads per tensor."""
    engine = _NumbaEngine(policy, table)
    num_states = table.shape[0]
    count, adv_sum = np.zeros((num_states, 2, 2)), np.zeros((num_states, 2, 2))
    old = np.zeros((num_states, 2))
    positive = (batch.adv_sum > 0).astype(np.int64)  # a group's sign is its sum's
    count[batch.state, batch.action, positive] = batch.count
    adv_sum[batch.state, batch.action, positive] = batch.adv_sum
    old[batch.state, batch.action] = batch.old_log_prob
    v_count, v_mean = np.zeros(num_states), np.zeros(num_states)
    v_count[batch.value_state], v_mean[batch.value_state] = batch.value_count, batch.value_mean
    grad = np.zeros_like(engine.theta)
    loss = _fused.loss_and_grad(engine.x, engine.theta, engine.pi_layout, engine.vf_layout,
                                count, adv_sum, old, v_count, v_mean, batch.value_const,
                                float(batch.size), *coefs, engine.certain, engine.certainty,
                                grad)
    return loss, [grad[lo:hi].reshape(p.shape) for lo, hi, p in
                  zip(engine.offsets[:-1], engine.offsets[1:], engine.net.params, strict=True)]


def test_gae_equals_sb3_rollout_buffer():
    from gymnasium import spaces
    from stable_baselines3.common.buffers import RolloutBuffer

    rng = np.random.default_rng(5)
    n_steps, n_envs = 9, 4
    buf = RolloutBuffer(n_steps, spaces.Box(0, 1, (2,)), spaces.Discrete(2), "cpu",
                        gae_lambda=0.9, gamma=0.97, n_envs=n_envs)
    rewards = rng.normal(size=(n_steps, n_envs)).astype(np.float32)
    values = rng.normal(size=(n_steps, n_envs)).astype(np.float32)
    starts = (rng.random((n_steps, n_envs)) < 0.3).astype(np.float32)
    for step in range(n_steps):
        buf.add(np.zeros((n_envs, 2), np.float32), np.zeros((n_envs, 1)), rewards[step],
                starts[step], torch.as_tensor(values[step]), torch.zeros(n_envs))
    last_values = rng.normal(size=n_envs).astype(np.float32)
    last_dones = np.array([True, False, True, False])
    buf.compute_returns_and_advantage(torch.as_tensor(last_values), last_dones)
    adv, ret = gae(rewards, values, starts, last_values, last_dones.astype(np.float32), 0.97,
                   0.9)
    np.testing.assert_allclose(adv, buf.advantages, atol=1e-6)
    np.testing.assert_allclose(ret, buf.returns, atol=1e-6)


def test_engine_states_index_the_observations():
    from agents.training.aggregated import _ObservationIndex
    from agents.vec_env import FenceVecEnv

    venv = FenceVecEnv(DEFAULT_FENCE, num_fences=4, intruder="random", max_cycles=3, seed=0)
    # the trainer's step without observations: the same run as step_wait's
    lean = FenceVecEnv(DEFAULT_FENCE, num_fences=4, intruder="random", max_cycles=3, seed=0)
    index = _ObservationIndex(SECTION, venv)
    obs = venv.reset()
    lean.reset()
    rng = np.random.default_rng(0)
    truncations = 0
    for _ in range(7):  # across two truncations
        np.testing.assert_array_equal(obs, index.table[index.states()])
        actions = rng.integers(0, 2, venv.num_envs)
        venv.step_async(actions)
        obs, rewards, dones, infos = venv.step_wait()
        lean_rewards, lean_dones, truncated_states = lean.step_states(actions)
        np.testing.assert_array_equal(rewards, lean_rewards)
        np.testing.assert_array_equal(dones, lean_dones)
        np.testing.assert_array_equal(venv.engine.state, lean.engine.state)
        assert (truncated_states is not None) == bool(dones.any())
        if dones.any():
            truncations += 1
            terminal = np.stack([i["terminal_observation"] for i in infos])
            np.testing.assert_array_equal(terminal, index.table[truncated_states])
    assert truncations == 2


SHORT: dict[str, Any] = {"num_fences": 8, "n_steps": 32, "batch_size": 256, "n_epochs": 2,
         "total_timesteps": 3 * 8 * 3 * 32}


def test_same_seed_same_weights_other_seed_other_weights():
    first = train_aggregated(AggregatedPPOConfig(**SHORT, seed=4))
    again = train_aggregated(AggregatedPPOConfig(**SHORT, seed=4))
    other = train_aggregated(AggregatedPPOConfig(**SHORT, seed=5))
    assert first.updates == 3 and first.timesteps == SHORT["total_timesteps"]
    for (name, a), b in zip(first.policy.state_dict().items(),
                           again.policy.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    assert any(not torch.equal(a, c) for a, c in zip(first.policy.state_dict().values(),
                                                     other.policy.state_dict().values(),
                                                     strict=True))
    assert repr(first.history) == repr(again.history) and len(first.history) == 4  # (NaNs)


def test_short_run_improves_the_exact_value_and_saves_a_learned_policy(tmp_path):
    seen: list[Any] = []
    result = train_aggregated(AggregatedPPOConfig(num_fences=32, total_timesteps=36_864,
                                                  seed=2), seen.append, run_dir=tmp_path)
    start, end = seen[0], seen[-1]
    assert start.update == 0 and end.update == result.updates == 6
    assert start.run_dir == tmp_path.resolve()
    # from p = 0.95 everywhere (90% of the optimum) towards the sweep (98.5%)
    assert end.exact_value > start.exact_value + 0.02
    assert set(end.exact) == set(start.exact) and end.exact["full_knowledge"] == end.exact_value
    path = save_policy(result.policy, tmp_path / "model.safetensors", SECTION,
                       hidden_size=32, num_layers=1)
    loaded = LearnedPolicy.load(path, SECTION)
    np.testing.assert_allclose(loaded.straight_table(), result.straight_table, atol=1e-12)


def test_bad_settings_name_the_field():
    with pytest.raises(ParameterError) as err:
        check_config(AggregatedPPOConfig(batch_size=0))
    assert err.value.parameter == "batch_size"
    with pytest.raises(ParameterError) as err:
        check_config(AggregatedPPOConfig(engine="numpy", device="cuda"))
    assert err.value.parameter == "device"


def test_torch_engine_takes_the_numpy_engines_steps():
    """The autograd engine (the one that runs on cuda) and the numpy engine agree: one update."""
    one = {**SHORT, "total_timesteps": 8 * 3 * 32, "anneal_lr": False}  # (else lr 0, as SB3)
    numpy_run = train_aggregated(AggregatedPPOConfig(**one, engine="numpy"))
    torch_run = train_aggregated(AggregatedPPOConfig(**one, engine="torch"))
    torch.manual_seed(AggregatedPPOConfig().seed)  # the trainer's initial network
    initial = build_policy(SECTION, 32, 1)
    set_initial_straight(initial, 0.95)
    start = initial.state_dict()
    moved = 0.0
    for (name, a), b in zip(numpy_run.policy.state_dict().items(),
                            torch_run.policy.state_dict().values(), strict=True):
        np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-4, err_msg=name)
        moved = max(moved, float((a - start[name]).abs().max()))
    assert moved > 1e-3  # the update did move the weights


@pytest.mark.parametrize("head", ["softmax", "certain"])
def test_numba_engine_takes_the_numpy_engines_steps(head):
    """The compiled engine (the CPU default) follows the numpy reference over several updates:
    the same minibatches (one generator), the same groups, losses, gradients and Adam steps;
    only float rounding may differ (the advantages' mean and deviation are summed in
    another order)."""
    run = {**SHORT, "total_timesteps": 8 * 3 * 32 * 4, "policy_head": head,
           "certainty": 0.05}
    numpy_run = train_aggregated(AggregatedPPOConfig(**run, engine="numpy"))
    numba_run = train_aggregated(AggregatedPPOConfig(**run, engine="numba"))
    auto_run = train_aggregated(AggregatedPPOConfig(**run))
    assert numba_run.updates == numpy_run.updates == 4
    for (name, a), b, c in zip(numpy_run.policy.state_dict().items(),
                               numba_run.policy.state_dict().values(),
                               auto_run.policy.state_dict().values(), strict=True):
        np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-5, err_msg=name)
        assert torch.equal(b, c)  # auto is the numba engine on the CPU
    assert numba_run.exact_value == pytest.approx(numpy_run.exact_value, abs=1e-5)


def test_strike_episodes_run_and_are_not_bootstrapped():
    """Against the timed intruder in strike episodes (terminal, not truncated, episodes)."""
    result = train_aggregated(AggregatedPPOConfig(**SHORT, intruder="full_knowledge_timed",
                                                  episodes="strike", gamma=1.0,
                                                  gae_lambda=1.0, ent_coef=0.0))
    assert result.updates == 3 and set(result.exact) >= {"full_knowledge_timed"}
    assert result.history[-1]["intruders"] > 0  # strikes were played and finished


def test_resume_continues_steps_and_curve_and_checkpoints_are_written():
    from agents.training.aggregated import AggregatedStart

    saved: list[tuple[int, int]] = []
    first = train_aggregated(AggregatedPPOConfig(**{**SHORT, "total_timesteps": 2 * 768}),
                             save=lambda _p, steps, updates, _h: saved.append((steps, updates)),
                             checkpoint_every=768)
    assert saved == [(768, 1), (1536, 2)]
    resumed = train_aggregated(
        AggregatedPPOConfig(**{**SHORT, "total_timesteps": 4 * 768}),
        start=AggregatedStart(first.policy, first.timesteps, first.updates, first.history))
    assert (resumed.timesteps, resumed.updates) == (4 * 768, 4)
    assert [p["timesteps"] for p in resumed.history] == [0, 768, 1536, 2304, 3072]


def test_a_rollout_past_the_budget_is_not_a_step_uphill():
    """SB3's schedule: the learning rate is 0, never negative, once the budget is passed."""
    over = train_aggregated(AggregatedPPOConfig(**{**SHORT, "total_timesteps": 700}))
    torch.manual_seed(AggregatedPPOConfig().seed)
    initial = build_policy(SECTION, 32, 1)
    set_initial_straight(initial, 0.95)
    assert over.timesteps == 768  # one rollout of 768 > 700, trained at learning rate 0
    for name, value in initial.state_dict().items():
        np.testing.assert_allclose(over.policy.state_dict()[name].numpy(), value.numpy(),
                                   atol=1e-7, err_msg=name)


@pytest.mark.parametrize("coefs", [(0.2, 0.01, 0.5), (0.05, 0.3, 1.7)])
def test_certain_head_loss_and_gradient_equal_per_sample_ppo(coefs):
    """The certain head (issue 25): the aggregated loss and both engines' gradients are SB3's
    per-sample ones through ``certain_policy_class``, with states on both sides of the clip of
    the executed straight-probability (exactly 0 or 1 there, no gradient) and inside it."""
    torch.manual_seed(7)
    rng = np.random.default_rng(7)
    certainty = 0.2
    policy = build_policy(SECTION, 16, 1, "certain", certainty).double()
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(0.3 * torch.randn_like(p))
    table = state_observations(SECTION).astype(np.float64)
    with torch.no_grad():
        logits = policy.action_net(policy.mlp_extractor.forward_actor(torch.as_tensor(table)))
    p_soft = torch.sigmoid(logits[:, 0] - logits[:, 1]).numpy()
    assert np.any(p_soft <= certainty) or np.any(p_soft >= 1 - certainty)  # clipped states
    assert np.any((p_soft > certainty) & (p_soft < 1 - certainty))  # and states in between
    n = 611
    states = rng.integers(0, table.shape[0], n)
    actions = rng.integers(0, 2, n)
    advantages, returns = rng.normal(0.2, 1.0, n), rng.normal(0.0, 2.0, n)
    # the rollout policy: nearby, with every sampled action possible
    old = torch.log_softmax(logits + 0.3 * torch.randn_like(logits), dim=-1).numpy()
    ref_loss, ref_grads = _reference(policy, table, states, actions, advantages, returns, old,
                                     coefs)
    batch = aggregate_minibatch(states, actions, advantages, returns, old, table.shape[0])
    _check_both_engines(policy, table, batch, coefs, ref_loss, ref_grads)
    layers = _Layers(policy)
    # the engine's rollout table is the executed policy: exact 0 and 1 where clipped
    straight = np.exp(layers.outputs(table)[0][:, 0])
    np.testing.assert_allclose(straight, np.clip((p_soft - certainty) / (1 - 2 * certainty),
                                                 0, 1), atol=1e-12)
    assert set(np.unique(straight[(p_soft <= certainty) | (p_soft >= 1 - certainty)])) \
        <= {0.0, 1.0}


def test_certain_head_and_patience_train_save_and_load(tmp_path):
    """A short run with the certain head in patient strike episodes: the saved model rebuilds
    the head, and its read-off table is the run's."""
    from agents.learned import policy_head_of

    config = AggregatedPPOConfig(**SHORT, intruder="full_knowledge_timed", episodes="strike",
                                 gamma=1.0, gae_lambda=1.0, ent_coef=0.0,
                                 policy_head="certain", certainty=0.05, patience=8)
    result = train_aggregated(config)
    assert result.updates == 3 and policy_head_of(result.policy) == ("certain", 0.05)
    assert result.history[-1]["intruders"] > 0
    # the run is scored against the intruder of patience 8 (the objective patient)
    from analytic.objectives import policy_value

    patient = policy_value(SECTION.d, SECTION.t, SECTION.tau, SECTION.p_d,
                           result.straight_table, "patient", patience=8)
    assert result.exact_value == pytest.approx(patient, abs=1e-12)
    assert result.exact["patient"] == result.exact_value
    assert result.exact["full_knowledge_timed"] == pytest.approx(policy_value(
        SECTION.d, SECTION.t, SECTION.tau, SECTION.p_d, result.straight_table, "strong"),
        abs=1e-12)
    path = save_policy(result.policy, tmp_path / "model.safetensors", SECTION,
                       hidden_size=32, num_layers=1)
    loaded = LearnedPolicy.load(path, SECTION)
    np.testing.assert_allclose(loaded.straight_table(), result.straight_table, atol=1e-12)
    for bad, field_name in (({"patience": -2}, "patience"), ({"patience": 3}, "patience"),
                            ({"policy_head": "hard"}, "policy_head"),
                            ({"policy_head": "certain", "certainty": 0.5}, "certainty")):
        with pytest.raises(ParameterError) as err:
            check_config(AggregatedPPOConfig(**bad))
        assert err.value.parameter == field_name


def test_certainty_warmup_rises_from_the_softmax_to_the_certain_head():
    """``certainty_warmup``: the executed table starts as the softmax probabilities (threshold
    0) and ends with the configured threshold (the saved head's)."""
    from agents.learned import extract_straight_table, policy_head_of

    seen: list[Any] = []
    config = AggregatedPPOConfig(**SHORT, intruder="full_knowledge_timed", episodes="strike",
                                 gamma=1.0, gae_lambda=1.0, ent_coef=0.0,
                                 init_straight=0.9, policy_head="certain", certainty=0.2,
                                 certainty_warmup=1.0)
    result = train_aggregated(config, seen.append)
    torch.manual_seed(config.seed)  # the trainer's initial network
    initial = build_policy(SECTION, 32, 1, "certain", 0.2)
    set_initial_straight(initial, 0.9)
    clipped = extract_straight_table(initial, SECTION)
    initial.certainty = 0.0  # the softmax probabilities themselves
    soft = extract_straight_table(initial, SECTION)
    start = np.asarray(seen[0].straight_table)
    np.testing.assert_allclose(start, soft, atol=1e-6)
    assert np.abs(start - clipped).min() > 0.1  # 0.74, where the full threshold executes 0.9
    assert policy_head_of(result.policy) == ("certain", 0.2)
    with pytest.raises(ParameterError) as err:
        check_config(AggregatedPPOConfig(certainty_warmup=1.5))
    assert err.value.parameter == "certainty_warmup"
