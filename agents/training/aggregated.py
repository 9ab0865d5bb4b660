"""PPO that evaluates the network once per distinct observation: the aggregated trainer.

A robot observes only its own state, and a section has few states (16 free states on the
default fence), while a PPO update sees thousands of samples. PPO's loss depends on a sample
only through its observation, action, advantage, old log-probability and return, and within one
rollout the old log-probability is the same for every sample of one (observation, action): the
policy does not change while it collects. So the loss of a minibatch is a weighted sum over
groups, computed with one network call on the distinct observations:

* clipped surrogate: ``min(A r, A clip(r))`` is ``A min(r, clip(r))`` for ``A > 0`` and
  ``A max(r, clip(r))`` for ``A < 0``, with ``r`` the ratio of the sample's (observation,
  action). Per (observation, action, sign of the normalised advantage) the sum of the
  normalised advantages and the count give the exact sum over the samples;
* value loss: ``sum_i (R_i - V(s_i))^2 = sum_s n_s (V(s) - mean_s R)^2 + sum_s ss_s``, with
  ``ss_s`` the squared deviations of the returns around their mean at ``s`` (a constant);
* entropy: ``n_s`` times the entropy at ``s``.

Everything else is Stable-Baselines3's PPO (``train.py``'s ``sb3-ppo``, the formula the tests
check this one against): the same
network class (:func:`agents.learned.build_policy`, so :class:`agents.learned.LearnedPolicy`,
:func:`agents.learned.extract_straight_table` and the ``.safetensors`` files work on its weights
unchanged), the same rollouts (:class:`agents.vec_env.FenceVecEnv`, the engine SB3 trains on),
the same GAE with bootstrapped truncations, per-minibatch advantage normalisation, Adam with
``eps = 1e-5``, gradient-norm clipping at 0.5, the linear learning-rate decay, the same
minibatches (a random permutation of the rollout per epoch). Actions are sampled from the
rollout policy's table of probabilities (one network call per rollout: the policy is fixed while
it collects), so a step costs the engine and a table lookup.

After every update the exact value of the read-off table against every intruder model is
computed, the knowledge-based intruders are told the table (``refresh_every``), and an
:class:`agents.training.UpdateInfo` is passed to ``on_update``, as in ``train.py``.

The module loads torch only inside :func:`train_aggregated`. Command line:
``python -m agents.training.aggregated --help``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

from agents.base import STRAIGHT
from agents.training.base import (
    ADAM_EPS,
    ADV_EPS,
    EPISODES,
    LOG_ZERO,
    MAX_GRAD_NORM,
    SCOPES,
    UpdateInfo,
)
from analytic.errors import ParameterError
from analytic.model import DEFAULT_FENCE, FenceModel, FloatArray, IntArray, SectionModel

if TYPE_CHECKING:
    import torch as th
    from stable_baselines3.common.policies import ActorCriticPolicy

__all__ = ["DEVICES", "AggregatedBatch", "AggregatedPPOConfig", "AggregatedResult",
           "aggregate_minibatch", "aggregated_loss", "gae", "main", "train_aggregated"]

#: where the network may run
DEVICES: tuple[str, ...] = ("cpu", "cuda", "auto")
#: how the gradient steps are computed: a hand-written float64 backward pass, in numpy (one
#: minibatch per call: the readable reference) or compiled with numba (a whole update per
#: call, the same steps: CPU only; on the tiny network per-call overhead dominates), torch
#: autograd (any device), or auto: numba on the CPU, torch on a GPU
ENGINES: tuple[str, ...] = ("auto", "numba", "numpy", "torch")
# MAX_GRAD_NORM, LOG_ZERO, ADAM_EPS, ADV_EPS: SB3's PPO constants, agents.training.base's
# (imported above; the fused kernels read them there)


@dataclass
class AggregatedPPOConfig:
    """Settings of one aggregated-PPO run (the CLI has one flag per field).

    The fence, intruder, environment and PPO fields mean what ``train.py``'s do, and default
    to its values except three, tuned for time to quality on the default fence against the
    full-knowledge intruder (docs/results/trainer-speed.md, Time to quality): ``num_fences`` 64 (192
    sub-environments: the engine's per-step cost is mostly fixed, so twice the robots per step
    halve its cost per sample), ``batch_size`` 3072 (the same 4 minibatches x 10 epochs per
    update of twice the samples: with aggregation a minibatch costs the same at any size) and
    ``learning_rate`` 3e-3 (at 1e-3 these larger updates left the sweep later or not at all).

    Against certainty lock-in (the timed intruder, issue 34; :func:`lock_in_settings` gives
    train.py's choice, off here by default):

    * ``keep_best``: return the policy of the best exact value seen at any update (the
      project's fitness; every update's table is scored exactly anyway), not the last one;
    * ``members``: restarts, one after another, each with an equal share of
      ``total_timesteps`` and the run's seed, its own network and its own schedules (learning
      rate, strike temperature, curriculum): each is exactly the run of that budget and seed
      on its own up to its first change of phase (so a restart without phases reproduces the
      run without restarts, seed by seed; a phase's environment is seeded from the run's
      step count, so after a phase change a later member draws other episodes than it would
      alone). They need ``keep_best``: the run returns the best of all by exact value. The
      last ``plain_members`` of them train without the curriculum;
    * ``curriculum_patience`` H >= 0 (strike episodes at infinite patience only; -1: none):
      the first ``curriculum_fraction`` of each (curriculum) member's share trains on patient
      strikes at H, the rest on the run's strikes at infinite patience; ``curriculum_restore``
      starts the second phase from the best policy the member has seen (with fresh Adam
      moments). The run's value is ``strong`` throughout;
    * ``member_patience``: the patience of each restart's patient phase, one entry per member
      (-1: that member trains on strikes at infinite patience only), in place of the rule of
      ``curriculum_patience`` and ``plain_members`` (which it needs at their defaults, -1 and
      0); empty: that rule. It lets a patient restart follow a plain one, so adding a restart
      at the end leaves the earlier ones exactly as they were. ``member_fraction`` (empty:
      ``curriculum_fraction`` for every member) gives each member's patient share. With a
      finite ``patience`` the patient phase ladders up to it (the member's last phase is the
      run's own H);
    * ``member_ladder`` L (one per member, empty: 1): the patient phase in L equal rungs at
      H, 2H, 4H, ... (a patience ladder), each from where the last left the table; a ladder's
      strike phase restarts from the member's best (``curriculum_restore``) only where that
      has a positive value (a best of 0 is the member's first table);
    * ``member_init`` (one per member, empty: ``init_straight`` for all): each restart's
      initial straight-probability (0: SB3's start), or -1: the run's best policy so far (an
      elite restart, with its own random streams).

    A resumed run continues the member and phase its step count is in; the best policy of the
    parts before the resume is not in the checkpoint (keeping starts again at the resume).
    """

    num_segments: int = DEFAULT_FENCE.num_segments
    num_robots: int = DEFAULT_FENCE.num_robots
    tau: int = DEFAULT_FENCE.tau
    penetration_time: int = DEFAULT_FENCE.penetration_time
    p_detect: float = DEFAULT_FENCE.p_detect
    topology: str = "line"
    intruder: str = "full_knowledge"
    attack_rate: float = 1.0
    reward_mode: str = "section"
    intruder_scope: str = "section"
    episodes: str = "arrivals"
    strike_temperature: float = 0.05
    num_fences: int = 64
    max_cycles: int = 512
    total_timesteps: int = 1_000_000
    learning_rate: float = 3e-3
    anneal_lr: bool = True
    n_steps: int = 64
    batch_size: int = 3072
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    init_straight: float = 0.95
    policy_head: str = "softmax"
    certainty: float = 0.01
    certainty_warmup: float = 0.0
    patience: int = -1
    curriculum_patience: int = -1
    curriculum_fraction: float = 0.5
    curriculum_restore: bool = False
    keep_best: bool = False
    members: int = 1
    plain_members: int = 0
    hidden_size: int = 32
    num_layers: int = 1
    seed: int = 1
    device: str = "cpu"
    engine: str = "auto"
    torch_threads: int = 1
    refresh_every: int = 1
    member_patience: tuple[int, ...] = ()
    member_fraction: tuple[float, ...] = ()
    member_ladder: tuple[int, ...] = ()
    member_init: tuple[float, ...] = ()

    def model(self) -> FenceModel:
        from agents.fence_args import fence_from
        from analytic.model import check_topology

        return fence_from(self, topology=check_topology(self.topology))


@dataclass(frozen=True)
class AggregatedResult:
    """What :func:`train_aggregated` returns: the trained network and its curve."""

    policy: ActorCriticPolicy
    section: SectionModel
    exact_value: float
    exact: dict[str, float]
    straight_table: list[list[float]]
    timesteps: int
    updates: int
    wall_seconds: float
    history: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class AggregatedStart:
    """Where a resumed run continues: its network (weights loaded), steps, updates and curve.

    Adam's moments are not kept in a checkpoint: a resumed run restarts them (its first steps
    are bias-corrected as at the start).
    """

    policy: ActorCriticPolicy
    timesteps: int = 0
    updates: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)


#: called with (policy, timesteps, updates, history) to write a checkpoint
SaveCheckpoint = Callable[["ActorCriticPolicy", int, int, list[dict[str, Any]]], None]


@dataclass(frozen=True)
class AggregatedBatch:
    """One minibatch grouped by (state, action, sign of normalised advantage).

    Attributes
    ----------
    state, action : ndarray, int64, shape (g,)
        The group's flat state index and action.
    adv_sum : ndarray, float64, shape (g,)
        Sum of the group's normalised advantages (positive or negative by the group's sign).
    count : ndarray, float64, shape (g,)
    old_log_prob : ndarray, float64, shape (g,)
        The rollout policy's log-probability of the group's action in its state.
    value_state, value_count, value_mean : ndarray, shape (v,)
        Per state present: its index, samples and mean return.
    value_const : float
        Sum over the states of the returns' squared deviations from their state's mean.
    size : int
        Samples in the minibatch (the losses are means over them).
    """

    state: IntArray
    action: IntArray
    adv_sum: FloatArray
    count: FloatArray
    old_log_prob: FloatArray
    value_state: IntArray
    value_count: FloatArray
    value_mean: FloatArray
    value_const: float
    size: int


def gae(rewards: NDArray[np.floating[Any]], values: NDArray[np.floating[Any]],
        episode_starts: NDArray[np.floating[Any]], last_values: NDArray[np.floating[Any]],
        last_dones: NDArray[np.floating[Any]], gamma: float, gae_lambda: float
        ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Advantages and returns exactly as SB3's ``RolloutBuffer.compute_returns_and_advantage``.

    Parameters
    ----------
    rewards, values, episode_starts : ndarray, shape (n_steps, n_envs)
        Rewards (truncations already bootstrapped with ``gamma * V(terminal)``), the rollout
        policy's values, and whether each step's observation began an episode.
    last_values, last_dones : ndarray, shape (n_envs,)
        Value of the observation after the last step and whether that step ended an episode.

    Returns
    -------
    advantages, returns : ndarray, float32, shape (n_steps, n_envs)
    """
    n_steps = rewards.shape[0]
    advantages = np.zeros_like(rewards, dtype=np.float32)
    last = np.zeros(rewards.shape[1], dtype=np.float32)
    for step in reversed(range(n_steps)):
        if step == n_steps - 1:
            non_terminal = 1.0 - last_dones.astype(np.float32)
            next_values = last_values
        else:
            non_terminal = 1.0 - episode_starts[step + 1]
            next_values = values[step + 1]
        delta = rewards[step] + gamma * next_values * non_terminal - values[step]
        last = delta + gamma * gae_lambda * non_terminal * last
        advantages[step] = last
    return advantages, (advantages + values).astype(np.float32)


def aggregate_minibatch(states: IntArray, actions: IntArray,
                        advantages: NDArray[np.floating[Any]],
                        returns: NDArray[np.floating[Any]], old_log_prob_table: FloatArray,
                        num_states: int, normalize: bool = True) -> AggregatedBatch:
    """Group one minibatch of samples for :func:`aggregated_loss`.

    Parameters
    ----------
    states, actions : ndarray, int, shape (n,)
    advantages, returns : ndarray, shape (n,)
        The GAE advantages (normalised here as SB3 does per minibatch, mean 0 and unbiased
        standard deviation 1, when ``normalize`` and ``n > 1``) and returns.
    old_log_prob_table : ndarray, shape (num_states, 2)
        The rollout policy's log-probabilities (float32 values, as SB3 stores them).
    num_states : int

    Returns
    -------
    AggregatedBatch
    """
    n = int(states.shape[0])
    adv = np.asarray(advantages, dtype=np.float32)
    if normalize and n > 1:
        # float32 as torch does it in SB3's loss
        adv = (adv - adv.mean(dtype=np.float32)) / (adv.std(ddof=1, dtype=np.float32)
                                                    + np.float32(ADV_EPS))
    positive = adv > 0
    key = (states * 2 + actions) * 2 + positive
    size = num_states * 4
    count = np.bincount(key, minlength=size)
    present = np.flatnonzero(count)
    adv_sum = np.bincount(key, weights=adv.astype(np.float64),
                          minlength=size)[present].astype(np.float64)
    group_state, rest = np.divmod(present, 4)
    group_action = rest // 2
    ret = np.asarray(returns, dtype=np.float64)
    v_count = np.bincount(states, minlength=num_states)
    v_states = np.flatnonzero(v_count)
    v_sum = np.bincount(states, weights=ret, minlength=num_states)[v_states]
    v_n = v_count[v_states].astype(np.float64)
    v_mean = v_sum / v_n
    dev = ret - (np.bincount(states, weights=ret, minlength=num_states)
                 / np.maximum(v_count, 1))[states]
    return AggregatedBatch(
        state=group_state, action=group_action, adv_sum=adv_sum,
        count=count[present].astype(np.float64),
        old_log_prob=np.asarray(old_log_prob_table, dtype=np.float64)[group_state,
                                                                      group_action],
        value_state=v_states, value_count=v_n, value_mean=v_mean,
        value_const=float(np.dot(dev, dev)), size=n)


def network_outputs(policy: ActorCriticPolicy, obs: th.Tensor
                    ) -> tuple[th.Tensor, th.Tensor]:
    """Log-probabilities ``(S, 2)`` and values ``(S,)`` of the network on ``obs`` (S rows)."""
    import torch as th

    from agents.learned import policy_head_of

    # (the features extractor itself: SB3's extract_features would cast the input to float32)
    latent_pi, latent_vf = policy.mlp_extractor(policy.features_extractor(obs))
    values = policy.value_net(latent_vf).flatten()
    if policy_head_of(policy)[0] == "certain":  # the policy's own (normalised) distribution
        categorical = cast("th.distributions.Categorical",
                           policy._get_action_dist_from_latent(latent_pi).distribution)
        return categorical.logits, values
    return th.log_softmax(policy.action_net(latent_pi), dim=-1), values


def aggregated_loss(policy: ActorCriticPolicy, obs_table: th.Tensor, batch: AggregatedBatch,
                    clip_range: float, ent_coef: float, vf_coef: float) -> th.Tensor:
    """SB3's PPO loss of the minibatch ``batch`` stands for, from one network call.

    ``policy_loss + ent_coef * entropy_loss + vf_coef * value_loss`` with the per-sample means
    of SB3's ``PPO.train`` (no value clipping), as weighted sums over the groups.

    Parameters
    ----------
    policy : ActorCriticPolicy
    obs_table : Tensor, shape (S, obs_dim)
        The observation of every flat state, on the policy's device.
    batch : AggregatedBatch
    """
    import torch as th

    device = obs_table.device
    log_probs, values = network_outputs(policy, obs_table)

    def tensor(a: NDArray[Any], dtype: th.dtype = obs_table.dtype) -> th.Tensor:
        return th.as_tensor(a, dtype=dtype, device=device)

    state, action = tensor(batch.state, th.long), tensor(batch.action, th.long)
    log_prob = log_probs[state, action]
    ratio = th.exp(log_prob - tensor(batch.old_log_prob))
    adv_sum = tensor(batch.adv_sum)
    surrogate = th.min(adv_sum * ratio, adv_sum * th.clamp(ratio, 1 - clip_range,
                                                           1 + clip_range))
    n = float(batch.size)
    policy_loss = -surrogate.sum() / n
    v_state = tensor(batch.value_state, th.long)
    v_count = tensor(batch.value_count)
    value_loss = ((v_count * (values[v_state] - tensor(batch.value_mean)) ** 2).sum()
                  + batch.value_const) / n
    entropy = -(log_probs.exp() * log_probs).sum(dim=-1)
    entropy_loss = -(v_count * entropy[v_state]).sum() / n
    return policy_loss + ent_coef * entropy_loss + vf_coef * value_loss


# ----------------------------------------------------------------------------- backends
class _Layers:
    """The tanh MLP of an SB3 actor-critic policy as float64 numpy arrays (its state_dict)."""

    def __init__(self, policy: ActorCriticPolicy) -> None:
        import torch as th

        for net in (policy.mlp_extractor.policy_net, policy.mlp_extractor.value_net):
            for module in net:
                if not isinstance(module, th.nn.Linear | th.nn.Tanh):
                    raise ParameterError("engine", f"the numpy engine needs a tanh MLP, got "
                                                   f"{type(module).__name__}")
        from agents.learned import policy_head_of

        self.head, self.certainty = policy_head_of(policy)
        self.names = list(policy.state_dict())
        self.params = [t.detach().cpu().numpy().astype(np.float64)
                       for t in policy.state_dict().values()]
        pi = [n for n in self.names if n.startswith("mlp_extractor.policy_net.")]
        vf = [n for n in self.names if n.startswith("mlp_extractor.value_net.")]
        where = {n: i for i, n in enumerate(self.names)}
        # (weight index, bias index) per linear layer, hidden layers first
        self.pi = [(where[w], where[b]) for w, b in zip(pi[::2], pi[1::2], strict=True)]
        self.vf = [(where[w], where[b]) for w, b in zip(vf[::2], vf[1::2], strict=True)]
        self.pi.append((where["action_net.weight"], where["action_net.bias"]))
        self.vf.append((where["value_net.weight"], where["value_net.bias"]))

    def _forward(self, x: FloatArray, layers: list[tuple[int, int]]
                 ) -> tuple[FloatArray, list[FloatArray]]:
        """Output and every layer's input (for the backward pass)."""
        inputs = []
        a = x
        for depth, (w, b) in enumerate(layers):
            inputs.append(a)
            a = a @ self.params[w].T + self.params[b]
            if depth < len(layers) - 1:
                a = np.tanh(a)
        return a, inputs

    def _backward(self, grad_out: FloatArray, inputs: list[FloatArray],
                  layers: list[tuple[int, int]], grads: list[FloatArray]) -> None:
        g = grad_out
        for depth in range(len(layers) - 1, -1, -1):
            w, b = layers[depth]
            a = inputs[depth]
            grads[w] += g.T @ a
            grads[b] += g.sum(axis=0)
            if depth:  # a = tanh(z) of the layer below
                g = (g @ self.params[w]) * (1.0 - a * a)

    def _log_probs(self, logits: FloatArray) -> FloatArray:
        """The head's log-probabilities (S, 2) of the actor's logits (S, 2)."""
        if self.head == "certain":  # agents.learned.certain_policy_class, log 0 as there
            q = self._certain(logits)[0]
            probs = np.empty_like(logits)
            probs[:, STRAIGHT], probs[:, 1 - STRAIGHT] = q, 1.0 - q
            with np.errstate(divide="ignore"):
                return np.where(probs > 0.0, np.log(probs), LOG_ZERO)
        shifted = logits - logits.max(axis=1, keepdims=True)
        return shifted - np.log(np.exp(shifted).sum(axis=1, keepdims=True))

    def _certain(self, logits: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The certain head's executed straight-probability q, the softmax one p, and where
        q is strictly between 0 and 1 (the only place it has a gradient)."""
        from agents.learned import certain_straight

        gap = logits[:, STRAIGHT] - logits[:, 1 - STRAIGHT]
        p = 0.5 * (1.0 + np.tanh(0.5 * gap))  # the sigmoid, without overflow
        q = certain_straight(p, self.certainty)
        return q, p, (q > 0.0) & (q < 1.0)

    def outputs(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Log-probabilities (S, 2) and values (S,)."""
        logits, _ = self._forward(x, self.pi)
        values, _ = self._forward(x, self.vf)
        return self._log_probs(logits), values[:, 0]

    def loss_and_grad(self, x: FloatArray, batch: AggregatedBatch, clip_range: float,
                      ent_coef: float, vf_coef: float) -> tuple[float, list[FloatArray]]:
        """:func:`aggregated_loss` and its gradient by hand (backpropagation in float64)."""
        logits, pi_inputs = self._forward(x, self.pi)
        values, vf_inputs = self._forward(x, self.vf)
        values = values[:, 0]
        log_probs = self._log_probs(logits)
        probs = np.exp(log_probs)
        n = float(batch.size)
        # clipped surrogate; a group's sign decides which side of the clip is kept
        ratio = np.exp(log_probs[batch.state, batch.action] - batch.old_log_prob)
        clipped = np.clip(ratio, 1.0 - clip_range, 1.0 + clip_range)
        surrogate = np.minimum(batch.adv_sum * ratio, batch.adv_sum * clipped)
        active = np.where(batch.adv_sum > 0, ratio <= 1.0 + clip_range,
                          ratio >= 1.0 - clip_range)
        grad_logp = np.zeros_like(log_probs)
        np.add.at(grad_logp, (batch.state, batch.action),
                  np.where(active, -batch.adv_sum * ratio / n, 0.0))
        # entropy bonus: d H / d logit_j = -p_j (log p_j + H)
        entropy = -(probs * log_probs).sum(axis=1)
        v_state, v_count = batch.value_state, batch.value_count
        ent_weight = np.zeros(log_probs.shape[0])
        ent_weight[v_state] = v_count / n
        if self.head == "certain":
            grad_logits = self._certain_backward(logits, grad_logp, ent_coef * ent_weight)
        else:
            grad_logits = grad_logp - probs * grad_logp.sum(axis=1, keepdims=True)
            grad_logits += ent_coef * ent_weight[:, None] * probs * (log_probs
                                                                      + entropy[:, None])
        diff = values[v_state] - batch.value_mean
        grad_values = np.zeros_like(values)
        grad_values[v_state] = vf_coef * 2.0 * v_count * diff / n
        loss = (-surrogate.sum() / n - ent_coef * float(np.dot(ent_weight, entropy))
                + vf_coef * (float(np.dot(v_count, diff * diff)) + batch.value_const) / n)
        grads = [np.zeros_like(p) for p in self.params]
        self._backward(grad_logits, pi_inputs, self.pi, grads)
        self._backward(grad_values[:, None], vf_inputs, self.vf, grads)
        return float(loss), grads

    def _certain_backward(self, logits: FloatArray, grad_logp: FloatArray,
                          ent_weight: FloatArray) -> FloatArray:
        """The loss's gradient in the logits under the certain head, from its gradient in the
        log-probabilities and the entropy bonus's weights ``ent_coef * n_s / n``.

        With ``q`` the executed straight-probability, ``d log q / dq = 1 / q``,
        ``d log(1 - q) / dq = -1 / (1 - q)``, ``d(-H) / dq = log(q / (1 - q))``; ``dq / dp`` is
        ``1 / (1 - 2 eps)`` where q is strictly inside (0, 1) and 0 where clipped, and the
        softmax ``p = sigmoid(l_straight - l_turn)`` has ``dp / dl = +-p (1 - p)``.
        """
        q, p, inside = self._certain(logits)
        safe = np.where(inside, q, 0.5)
        grad_q = (grad_logp[:, STRAIGHT] / safe - grad_logp[:, 1 - STRAIGHT] / (1.0 - safe)
                  + ent_weight * np.log(safe / (1.0 - safe)))
        grad_p = np.where(inside, grad_q / (1.0 - 2.0 * self.certainty), 0.0)
        grad_gap = grad_p * p * (1.0 - p)
        grad_logits = np.zeros_like(logits)
        grad_logits[:, STRAIGHT] = grad_gap
        grad_logits[:, 1 - STRAIGHT] = -grad_gap
        return grad_logits

    def write(self, policy: ActorCriticPolicy) -> None:
        """Copy the weights into ``policy`` (float32, as the network stores them)."""
        import torch as th

        with th.no_grad():
            state = policy.state_dict()
            for name, value in zip(self.names, self.params, strict=True):
                state[name].copy_(th.as_tensor(value, dtype=state[name].dtype))


class _NumpyEngine:
    """Aggregated PPO steps in numpy: hand-written backward pass, SB3's clipping and Adam."""

    def __init__(self, policy: ActorCriticPolicy, obs_table: NDArray[np.float32]) -> None:
        self.policy = policy
        self.net = _Layers(policy)
        self.x = obs_table.astype(np.float64)
        self.m = [np.zeros_like(p) for p in self.net.params]
        self.v = [np.zeros_like(p) for p in self.net.params]
        self.steps = 0

    def tables(self) -> tuple[FloatArray, FloatArray]:
        return self.net.outputs(self.x)

    def step(self, batch: AggregatedBatch, lr: float, clip_range: float, ent_coef: float,
             vf_coef: float) -> float:
        loss, grads = self.net.loss_and_grad(self.x, batch, clip_range, ent_coef, vf_coef)
        total = math.sqrt(sum(float(np.vdot(g, g)) for g in grads))
        scale = min(1.0, MAX_GRAD_NORM / (total + 1e-6))  # torch's clip_grad_norm_
        # torch.optim.Adam (betas 0.9, 0.999; no weight decay)
        self.steps += 1
        beta1, beta2 = 0.9, 0.999
        bias1, bias2 = 1.0 - beta1 ** self.steps, 1.0 - beta2 ** self.steps
        for p, g, m, v in zip(self.net.params, grads, self.m, self.v, strict=True):
            g = g * scale
            m *= beta1
            m += (1.0 - beta1) * g
            v *= beta2
            v += (1.0 - beta2) * g * g
            p -= (lr / bias1) * m / (np.sqrt(v) / math.sqrt(bias2) + ADAM_EPS)
        return loss

    def sync(self) -> None:
        self.net.write(self.policy)

    def reload(self) -> None:
        """Take the policy's weights (loaded into it) and start Adam afresh."""
        _read_weights(self.net, self.policy)
        for m, v in zip(self.m, self.v, strict=True):
            m[...] = 0.0
            v[...] = 0.0
        self.steps = 0


def _read_weights(net: _Layers, policy: ActorCriticPolicy) -> None:
    """Copy ``policy``'s weights into ``net``'s float64 arrays in place (the numba engine's
    arrays are views of its flat vector, which this updates too)."""
    for array, value in zip(net.params, policy.state_dict().values(), strict=True):
        array[...] = value.detach().cpu().numpy().astype(np.float64)


class _NumbaEngine:
    """The numpy engine's steps compiled: a whole update per call (:mod:`agents.training._fused`).

    The parameters are one flat float64 vector in the ``state_dict``'s order (the layers'
    arrays are views of it), so the gradient clipping and Adam run over all of them at once.
    """

    def __init__(self, policy: ActorCriticPolicy, obs_table: NDArray[np.float32]) -> None:
        net = _Layers(policy)
        self.policy, self.net = policy, net
        sizes = [p.size for p in net.params]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.theta = np.concatenate([p.reshape(-1) for p in net.params]).astype(np.float64)
        net.params = [self.theta[lo:hi].reshape(p.shape) for lo, hi, p in
                      zip(offsets[:-1], offsets[1:], net.params, strict=True)]
        self.offsets = offsets

        def layout(layers: list[tuple[int, int]]) -> IntArray:
            return np.array([[offsets[w], offsets[b], net.params[w].shape[1],
                              net.params[w].shape[0]] for w, b in layers], dtype=np.int64)

        self.pi_layout, self.vf_layout = layout(net.pi), layout(net.vf)
        self.x = np.ascontiguousarray(obs_table, dtype=np.float64)
        self.m = np.zeros_like(self.theta)
        self.v = np.zeros_like(self.theta)
        self.steps = 0

    @property
    def certain(self) -> bool:
        return self.net.head == "certain"

    @property
    def certainty(self) -> float:
        return float(self.net.certainty)

    def tables(self) -> tuple[FloatArray, FloatArray]:
        from agents.training import _fused

        return cast("tuple[FloatArray, FloatArray]", _fused.outputs(
            self.x, self.theta, self.pi_layout, self.vf_layout, self.certain, self.certainty))

    def update(self, states: IntArray, actions: IntArray, advantages: NDArray[np.float32],
               returns: NDArray[np.floating[Any]], orders: IntArray, batch_size: int,
               old_log_prob: FloatArray, lr: float, clip_range: float, ent_coef: float,
               vf_coef: float) -> None:
        """Every epoch and minibatch of one update (``orders``: one permutation per epoch)."""
        from agents.training import _fused

        self.steps = int(_fused.update(
            self.x, self.theta, self.pi_layout, self.vf_layout, self.m, self.v, self.steps,
            np.ascontiguousarray(states, dtype=np.int64),
            np.ascontiguousarray(actions, dtype=np.int64),
            np.ascontiguousarray(advantages, dtype=np.float32),
            np.ascontiguousarray(returns, dtype=np.float64), orders, batch_size,
            np.ascontiguousarray(old_log_prob, dtype=np.float64), lr, clip_range, ent_coef,
            vf_coef, self.certain, self.certainty))

    def sync(self) -> None:
        self.net.write(self.policy)

    def reload(self) -> None:
        """Take the policy's weights (loaded into it) and start Adam afresh."""
        _read_weights(self.net, self.policy)
        self.m[...] = 0.0
        self.v[...] = 0.0
        self.steps = 0


class _TorchEngine:
    """Aggregated PPO steps with torch autograd on ``device`` (cpu or cuda)."""

    def __init__(self, policy: ActorCriticPolicy, obs_table: NDArray[np.float32],
                 device: str) -> None:
        import torch as th

        self.policy = policy.to(device)
        self.obs = th.as_tensor(obs_table, device=device)
        self.optimizer = th.optim.Adam(policy.parameters(), lr=1e-3, eps=ADAM_EPS)

    def tables(self) -> tuple[FloatArray, FloatArray]:
        import torch as th

        with th.no_grad():
            log_probs, values = network_outputs(self.policy, self.obs)
        return (log_probs.cpu().numpy().astype(np.float64),
                values.cpu().numpy().astype(np.float64))

    def step(self, batch: AggregatedBatch, lr: float, clip_range: float, ent_coef: float,
             vf_coef: float) -> float:
        import torch as th

        for group in self.optimizer.param_groups:
            group["lr"] = lr
        loss = aggregated_loss(self.policy, self.obs, batch, clip_range, ent_coef, vf_coef)
        self.optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(self.policy.parameters(), MAX_GRAD_NORM)
        self.optimizer.step()
        return float(loss.detach())

    def sync(self) -> None:
        pass

    def reload(self) -> None:
        """The policy is this engine's network: only Adam starts afresh."""
        import torch as th

        self.optimizer = th.optim.Adam(self.policy.parameters(), lr=1e-3, eps=ADAM_EPS)


# ----------------------------------------------------------------------------- checks
def check_config(config: AggregatedPPOConfig) -> FenceModel:
    """Check the settings; return the fence. Raises :class:`ParameterError` naming a field."""
    from agents.exact import INTRUDERS
    from agents.learned import check_architecture, check_policy_head
    from fence_env.engine import REWARD_MODES

    def positive_int(name: str, high: int) -> None:
        value = getattr(config, name)
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= high:
            raise ParameterError(name, f"{name} must be an integer in [1, {high}], "
                                       f"got {value!r}")

    for name, most in (("num_fences", 65_536), ("max_cycles", 10**9),
                       ("total_timesteps", 10**11), ("n_steps", 1 << 20),
                       ("batch_size", 1 << 24), ("n_epochs", 1000), ("torch_threads", 256),
                       ("refresh_every", 10**9)):
        positive_int(name, most)
    if isinstance(config.seed, bool) or not isinstance(config.seed, int) \
            or not 0 <= config.seed < 2**32:
        raise ParameterError("seed", f"seed must be an integer in [0, 2**32 - 1], "
                                     f"got {config.seed!r}")
    bounds: tuple[tuple[str, float, float, bool], ...] = (("learning_rate", 0.0, 1.0, True),
                                      ("gamma", 0.0, 1.0, False),
                                      ("gae_lambda", 0.0, 1.0, False),
                                      ("clip_range", 0.0, 10.0, True),
                                      ("ent_coef", 0.0, 1e3, False),
                                      ("vf_coef", 0.0, 1e3, False),
                                      ("attack_rate", 0.0, 1.0, True),
                                      ("strike_temperature", 0.0, 1e3, False),
                                      ("certainty_warmup", 0.0, 1.0, False),
                                      ("curriculum_fraction", 0.0, 1.0, False))
    for name, low, high, open_low in bounds:
        number = getattr(config, name)
        ok = isinstance(number, int | float) and not isinstance(number, bool) \
            and math.isfinite(number) and (number > low if open_low else number >= low) \
            and number <= high
        if not ok:
            bracket = "(" if open_low else "["
            raise ParameterError(name, f"{name} must be a number in {bracket}{low:g}, "
                                       f"{high:g}], got {number!r}")
    if not (config.init_straight == 0.0 or 0.0 < config.init_straight < 1.0):
        raise ParameterError("init_straight", f"init_straight must be in (0, 1) (or 0: SB3's "
                                              f"initialisation), got {config.init_straight!r}")
    if config.intruder not in INTRUDERS:
        raise ParameterError("intruder", f"intruder must be one of {INTRUDERS}, got "
                                         f"{config.intruder!r}")
    if config.reward_mode not in REWARD_MODES:
        raise ParameterError("reward_mode", f"reward_mode must be one of {REWARD_MODES}, got "
                                            f"{config.reward_mode!r}")
    if config.intruder_scope not in SCOPES:
        raise ParameterError("intruder_scope", f"intruder_scope must be one of {SCOPES}, got "
                                               f"{config.intruder_scope!r}")
    if config.episodes not in EPISODES:
        raise ParameterError("episodes", f"episodes must be one of {EPISODES}, got "
                                         f"{config.episodes!r}")
    if config.device not in DEVICES:
        raise ParameterError("device", f"device must be one of {DEVICES}, got "
                                       f"{config.device!r}")
    if config.engine not in ENGINES:
        raise ParameterError("engine", f"engine must be one of {ENGINES}, got "
                                       f"{config.engine!r}")
    if config.engine in ("numpy", "numba") and config.device == "cuda":
        raise ParameterError("device", f"device 'cuda' needs engine 'torch' (the "
                                       f"{config.engine} engine runs on the CPU)")
    check_architecture(config.hidden_size, config.num_layers)
    check_policy_head(config.policy_head, config.certainty)
    if isinstance(config.patience, bool) or not isinstance(config.patience, int) \
            or not -1 <= config.patience <= 10**6:
        raise ParameterError("patience", f"patience must be an integer in [-1, 1000000] (-1: "
                                         f"the strike at time 0), got {config.patience!r}")
    if config.patience >= 0 and (config.episodes != "strike"
                                 or config.intruder != "full_knowledge_timed"):
        raise ParameterError("patience", f"patience={config.patience} applies to strike "
                                         f"episodes against full_knowledge_timed only, got "
                                         f"episodes={config.episodes!r}, intruder="
                                         f"{config.intruder!r}")
    for name in ("keep_best", "curriculum_restore"):
        if not isinstance(getattr(config, name), bool):
            raise ParameterError(name, f"{name} must be a bool, got {getattr(config, name)!r}")
    positive_int("members", 64)
    plain = config.plain_members
    if isinstance(plain, bool) or not isinstance(plain, int) or not 0 <= plain <= config.members:
        raise ParameterError("plain_members", f"plain_members must be an integer in [0, members "
                                              f"= {config.members}], got {plain!r}")
    if config.members > 1 and not config.keep_best:
        raise ParameterError("members", f"members={config.members} restarts need keep_best "
                                        f"(the run returns the best of them by exact value)")
    h = config.curriculum_patience
    if isinstance(h, bool) or not isinstance(h, int) or not -1 <= h <= 10**6:
        raise ParameterError("curriculum_patience", f"curriculum_patience must be an integer in "
                                                    f"[-1, 1000000] (-1: no curriculum), got "
                                                    f"{h!r}")
    if h >= 0 and (config.episodes != "strike" or config.patience >= 0):
        raise ParameterError("curriculum_patience", f"curriculum_patience={h} is a first phase "
                                                    f"of patient strikes before strikes at "
                                                    f"infinite patience: it needs "
                                                    f"episodes='strike' and patience=-1, got "
                                                    f"episodes={config.episodes!r}, patience="
                                                    f"{config.patience!r}")
    check_member_patience(config)
    try:
        return config.model()
    except ParameterError:
        raise
    except ValueError as err:
        raise ParameterError("num_segments", str(err)) from None


def check_member_patience(config: AggregatedPPOConfig) -> None:
    """``member_patience``: empty, or one integer in [-1, 1000000] per member, in strike
    episodes at infinite patience, with ``curriculum_patience`` and ``plain_members`` left at
    their defaults (the two ways of saying which member is patient are exclusive)."""
    spec = config.member_patience
    if not isinstance(spec, tuple | list):
        raise ParameterError("member_patience", f"member_patience must be a tuple of integers, "
                                                f"got {spec!r}")
    inits = config.member_init
    if not isinstance(inits, tuple | list) or (inits and (
            len(inits) != config.members or any(
                isinstance(p, bool) or not isinstance(p, int | float)
                or not (p in (0.0, -1.0) or 0.0 < p < 1.0) for p in inits))):
        raise ParameterError("member_init", f"member_init must be empty or hold one number in "
                                            f"(0, 1) (or 0: SB3's initialisation) per member "
                                            f"(members = {config.members}), got {inits!r}")
    if not spec:
        if config.member_ladder:
            raise ParameterError("member_ladder", f"member_ladder={config.member_ladder!r} "
                                                  f"needs member_patience")
        if config.member_fraction:
            raise ParameterError("member_fraction", f"member_fraction="
                                                    f"{config.member_fraction!r} needs "
                                                    f"member_patience")
        return
    if len(spec) != config.members or any(
            isinstance(h, bool) or not isinstance(h, int) or not -1 <= h <= 10**6
            for h in spec):
        raise ParameterError("member_patience", f"member_patience must hold one integer in "
                                                f"[-1, 1000000] per member (members = "
                                                f"{config.members}), got {tuple(spec)!r}")
    if config.episodes != "strike":
        raise ParameterError("member_patience", f"member_patience={tuple(spec)!r} gives patient "
                                                f"phases before the run's own strikes: it needs "
                                                f"episodes='strike', got episodes="
                                                f"{config.episodes!r}")
    fractions = config.member_fraction
    if not isinstance(fractions, tuple | list) or (fractions and (
            len(fractions) != config.members or any(
                isinstance(f, bool) or not isinstance(f, int | float) or not math.isfinite(f)
                or not 0.0 <= f <= 1.0 for f in fractions))):
        raise ParameterError("member_fraction", f"member_fraction must be empty or hold one "
                                                f"number in [0, 1] per member (members = "
                                                f"{config.members}), got {fractions!r}")
    ladder = config.member_ladder
    if not isinstance(ladder, tuple | list) or (ladder and (
            len(ladder) != config.members or any(
                isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 16
                for n in ladder))):
        raise ParameterError("member_ladder", f"member_ladder must be empty or hold one integer "
                                              f"in [1, 16] per member (members = "
                                              f"{config.members}), got {ladder!r}")
    if config.curriculum_patience >= 0 or config.plain_members:
        raise ParameterError("member_patience", f"member_patience={tuple(spec)!r} replaces "
                                                f"curriculum_patience and plain_members: leave "
                                                f"them at -1 and 0, got "
                                                f"{config.curriculum_patience} and "
                                                f"{config.plain_members}")


def resolve_device(device: str) -> str:
    """``"auto"``: cuda when torch sees a GPU, else cpu; ``"cuda"`` without one is an error."""
    import torch as th

    if device == "auto":
        return "cuda" if th.cuda.is_available() else "cpu"
    if device == "cuda" and not th.cuda.is_available():
        raise ParameterError("device", "device 'cuda': torch sees no CUDA GPU here")
    return device


class _ObservationIndex:
    """Flat state index of every robot of the env (the row of the network's input table).

    The engine keeps every robot's flat state ``(pos * 2 + h) * max(tau, 1) + c``, the row
    order of :func:`agents.base.state_observations`, so the observation of sub-environment
    ``i`` is ``table[states()[i]]`` (checked in tests/test_aggregated_ppo.py), and
    :meth:`agents.vec_env.FenceVecEnv.step_states` gives the states before a truncation's reset.
    """

    def __init__(self, section: SectionModel, venv: Any) -> None:
        from agents.base import state_observations

        self.table = state_observations(section)  # (S, obs_dim), row s = state s
        self.venv = venv

    def states(self) -> IntArray:
        return np.asarray(self.venv.engine.state, dtype=np.int64).reshape(-1)


# ----------------------------------------------------------------------------- training
#: the patient phase's share of the first restart's budget in train.py's defaults (issue 34:
#: 1, the whole restart; tau3 seeds 0-2: 93.1, 96.1, 95.9% with 0.5, 93.1, 96.1, 96.9% with 1,
#: the d = 6, tau = 3 fence seed 0: 92.7% and 97.4%; but tau3 seed 3: 80.9% and 28.9%)
LOCK_IN_CURRICULUM_FRACTION = 1.0
#: the third restart of train.py's defaults (where tau >= LOCK_IN_THIRD_TAU): patient strikes
#: at H = LOCK_IN_LATE_PATIENCE * d for LOCK_IN_LATE_FRACTION of its share, then strikes at
#: infinite patience from its best policy (issue 34; the d = 6, tau = 3 fence, seeds 2-4,
#: whole share at H = 4d: 99.7, 93.8, 96.0%, at 2d: 93.8, 93.1, 94.3%; seed 3 with 0.6 and
#: the restore: 99.4%)
LOCK_IN_LATE_PATIENCE = 4
LOCK_IN_LATE_FRACTION = 0.6
#: the least turn cost that gets the third restart (tau = 2: on (N 12, k 2, t 8, p_d 0.75) it
#: left the median at 87.1%, on (8, 2, 6, 0.8) the first two were at 99.9% already)
LOCK_IN_THIRD_TAU = 3


#: the patience ladders of train.py's defaults (issue 34), restarts after the earlier ones:
#: patient strikes at H = d, 2d, 4d, ... (LOCK_IN_LADDER_RUNGS rungs in equal parts of
#: LOCK_IN_LADDER_FRACTION of the share), then strikes at infinite patience from the restart's
#: best policy where that has a positive value; one ladder per start of LOCK_IN_LADDER_INITS:
#: p = 0.95, SB3's near-uniform start (0) and three times the run's best policy so far (-1,
#: elite restarts, each from the best of all before it). The d = 6, tau = 2 fence (N 12, t 8,
#: p_d 0.75), train.py, seeds 0-4: 87.1% -> 94.4% median with the first two ladders, 95.3%
#: with one elite; the d = 12, tau = 3 fence (N 36, t 15): 71.3% with one elite, 83.8% with
#: three (seed 3: 54.5, 66.6, 68.0% after one, two, three; docs/results/timed-turns.md)
LOCK_IN_LADDER_RUNGS = 5
LOCK_IN_LADDER_FRACTION = 0.8
LOCK_IN_LADDER_INITS: tuple[float, ...] = (0.95, 0.0, -1.0, -1.0, -1.0)
#: at a finite patience H: a second restart from SB3's near-uniform start after the plain run
#: (from p = 0.95): each start wins on some scenario (medians of 5 seeds, the better of the
#: two per seed: short_t at H = d 96.7%, at 4d 95.3%; d16 at 4d 98.4%; docs/results/timed.md)
LOCK_IN_FINITE_INIT = 0.0


def lock_in_settings(episodes: str, patience: int, tau: int, section_length: int,
                     init_straight: float = 0.0) -> dict[str, Any]:
    """train.py's settings against certainty lock-in (the timed intruder, issue 34).

    In strike episodes the best policy seen is kept (``keep_best``: the exact value of every
    update's table, ``strong`` or at a finite patience ``patient``, is computed anyway, so
    keeping costs a copy of the weights). Restarts (``members``) train one after another,
    each exactly the run of its budget and seed on its own, so a restart added at the end
    leaves the earlier ones as they were and the run is never below them, seed by seed.

    At infinite patience where turns cost 2 steps or more:

    * the first trains on patient strikes at ``H = d`` for its whole budget: that objective
      is a mean over arrival states, so PPO's noisy gradient points somewhere, where the
      minimum over recurrent states locks each seed into its first pattern of certain choices
      (docs/results/timed.md); its iterates pass through tables of high ``strong`` value,
      which keeping catches;
    * the second trains on strikes at infinite patience: on some fences (``short_t``) that is
      the better learner;
    * where ``tau >= LOCK_IN_THIRD_TAU`` a third trains on patient strikes at
      ``H = LOCK_IN_LATE_PATIENCE * d`` for ``LOCK_IN_LATE_FRACTION`` of its budget, then on
      strikes at infinite patience from its own best policy (``curriculum_restore``): the
      ``strong`` optima there need several choices exactly certain at once (no turn near
      either end: one such entry at 0.99 and the value is 0), and only a patient intruder
      pays for making the states those turns lead to rarer, the longer it waits the more;
    * then one **patience ladder** per entry of :data:`LOCK_IN_LADDER_INITS`: patient strikes
      at ``H = d, 2d, 4d, ...`` (:data:`LOCK_IN_LADDER_RUNGS` rungs over
      :data:`LOCK_IN_LADDER_FRACTION` of its budget), then strikes from its best. A short
      patience gives a dense signal (many detections per update) but pays little for making
      rare states unreachable; each doubling pays more for it, from where the last rung left
      the table. The ladders start from p = 0.95, from SB3's start and (the last three) from
      the run's best policy so far: which pattern of certain choices a ladder ends in is
      settled by noise, so the population of starts, selected by the exact value, is the
      search, and each elite ladder is a step of a hill climb on the exact value.

    At a finite patience H: the plain run (patient strikes at H from ``init_straight``,
    p = 0.95 in train.py), then the same from SB3's near-uniform start
    (:data:`LOCK_IN_FINITE_INIT`): on a long section the near-uniform start locks some seeds
    at 0 (``d16``), where turns are expensive it is the better start on most (``short_t``).

    With ``tau = 1`` at infinite patience the training itself is unchanged (its sweep is at
    98-100% of the optimum). Empty (the fields' defaults) for arrival episodes.
    ``init_straight`` is the run's own start (0: SB3's), the restarts' before the ladders and
    the first at a finite patience.
    """
    if episodes != "strike":
        return {}
    settings: dict[str, Any] = {"keep_best": True}
    members = lock_in_members(episodes, patience, tau)
    if patience >= 0:
        settings.update(members=members, member_init=(init_straight, LOCK_IN_FINITE_INIT))
        return settings
    if members == 1:
        return settings
    # the restarts of the previous defaults first, exactly as they trained (so never below
    # them, seed by seed)
    early_h: tuple[int, ...] = (section_length, -1)
    early_f: tuple[float, ...] = (LOCK_IN_CURRICULUM_FRACTION, 1.0)
    if tau >= LOCK_IN_THIRD_TAU:
        early_h += (LOCK_IN_LATE_PATIENCE * section_length,)
        early_f += (LOCK_IN_LATE_FRACTION,)
    ladders = len(LOCK_IN_LADDER_INITS)
    settings.update(members=members, curriculum_restore=True,
                    member_patience=early_h + (section_length,) * ladders,
                    member_fraction=early_f + (LOCK_IN_LADDER_FRACTION,) * ladders,
                    member_ladder=(1,) * len(early_h) + (LOCK_IN_LADDER_RUNGS,) * ladders,
                    member_init=(init_straight,) * len(early_h) + LOCK_IN_LADDER_INITS)
    return settings


def lock_in_members(episodes: str, patience: int, tau: int) -> int:
    """The restarts of :func:`lock_in_settings` against the timed intruder: at infinite
    patience 3 + the ladders where ``tau >= LOCK_IN_THIRD_TAU``, 2 + the ladders where turns
    cost 2 steps, else 1; at a finite patience 2 (two starts). train.py's default budget is
    per restart."""
    if episodes != "strike":
        return 1
    if patience >= 0:
        return 2
    if tau < 2:
        return 1
    return (3 if tau >= LOCK_IN_THIRD_TAU else 2) + len(LOCK_IN_LADDER_INITS)


def lock_in_record(config: AggregatedPPOConfig) -> dict[str, Any]:
    """The anti-lock-in settings a run trains with (``config.json``'s ``lock_in``)."""
    return {name: getattr(config, name) for name in LOCK_IN_FIELDS}


#: the fields of the mechanisms against certainty lock-in (measured in issue 34)
LOCK_IN_FIELDS: tuple[str, ...] = ("keep_best", "members", "plain_members",
                                   "curriculum_patience", "curriculum_fraction",
                                   "curriculum_restore", "member_patience", "member_fraction",
                                   "member_ladder", "member_init")


def train_aggregated(config: AggregatedPPOConfig,
                     on_update: Callable[[UpdateInfo], None] | None = None,
                     run_dir: Path | None = None, start: AggregatedStart | None = None,
                     save: SaveCheckpoint | None = None,
                     checkpoint_every: int = 0) -> AggregatedResult:
    """Train one shared patrol policy with aggregated PPO; reproducible for one seed.

    Parameters
    ----------
    config : AggregatedPPOConfig
    on_update : callable, optional
        Called with an :class:`UpdateInfo` before the first update and after every one.
    run_dir : Path, optional
        Reported as ``UpdateInfo.run_dir`` (this function writes nothing; the CLI saves the
        policy). Default: the current folder.
    start : AggregatedStart, optional
        Continue a stopped run (``config.total_timesteps`` counts the whole run; the random
        streams start from ``seed + timesteps``, as ``train.py``'s resumed parts do).
    save : callable, optional
        Writes a checkpoint: called every ``checkpoint_every`` robot-steps (0: never) and when
        an exception (Ctrl-C, or one raised by ``on_update``) stops training after progress.

    Returns
    -------
    AggregatedResult
    """
    import torch as th

    model = check_config(config)
    threads = th.get_num_threads()
    th.set_num_threads(config.torch_threads)
    try:
        return _train(config, model, on_update, (run_dir or Path()).resolve(), start, save,
                      checkpoint_every)
    finally:
        th.set_num_threads(threads)


def _train(config: AggregatedPPOConfig, model: FenceModel,
           on_update: Callable[[UpdateInfo], None] | None, run_dir: Path,
           start: AggregatedStart | None, save: SaveCheckpoint | None,
           checkpoint_every: int) -> AggregatedResult:
    import torch as th

    from agents.exact import all_intruder_values, trained_value
    from agents.learned import build_policy, extract_straight_table, set_initial_straight
    from agents.vec_env import FenceVecEnv

    start_time = time.perf_counter()
    section = model.section
    device = resolve_device(config.device)
    timesteps = start.timesteps if start is not None else 0
    updates = start.updates if start is not None else 0
    history: list[dict[str, Any]] = list(start.history) if start is not None else []
    patience = None if config.patience < 0 else config.patience
    # restarts: ``members`` trainings one after another, each of an equal share of the budget
    # and from the run's seed, with its own network and schedules: each is the run that budget
    # and seed would be on its own (whole rollouts until its share is spent, so member m
    # begins at m * stride). With keep_best the run returns the best policy of all by its
    # exact value. The last ``plain_members`` train without the curriculum.
    share = config.total_timesteps / config.members
    rollout = config.num_fences * model.num_robots * config.n_steps
    stride = (math.ceil(share / rollout) * rollout if config.members > 1
              else config.total_timesteps)
    end_all = config.members * stride

    def member_of(at: int) -> int:
        return min(config.members - 1, int(at // stride))

    def progress(at: int) -> float:
        """How far into its member's share of the budget the run is, in [0, 1]."""
        return min(1.0, max(0.0, (at - member_of(at) * stride) / share))

    # each member's patient phase (None: strikes at infinite patience throughout)
    member_h: list[int | None] = (
        [None if h < 0 else int(h) for h in config.member_patience] if config.member_patience
        else [config.curriculum_patience if m < config.members - config.plain_members
              and config.curriculum_patience >= 0 else None for m in range(config.members)])
    # (member_patience also ladders up to a finite patience: its last phase is the run's H)
    curriculum = config.episodes == "strike" and (
        (config.curriculum_patience >= 0 and patience is None)
        or any(h >= 0 for h in config.member_patience))

    def phase_patience(at: int) -> int | None:
        """The strikes' patience: a curriculum member's first phase waits at most its
        patience (curriculum_patience, or its entry of member_patience: a mean over arrival
        states, whose gradient points somewhere), then the run's own."""
        member = member_of(at)
        h = member_h[member]
        fraction = (config.member_fraction[member] if config.member_fraction
                    else config.curriculum_fraction)
        if curriculum and h is not None and progress(at) < fraction:
            # a ladder of L rungs: equal parts of the patient phase at H, 2H, 4H, ...
            rungs = ladder_of(member)
            return h * 2 ** min(rungs - 1, int(progress(at) * rungs / fraction))
        return patience

    def ladder_of(member: int) -> int:
        return config.member_ladder[member] if config.member_ladder else 1

    def make_venv(strike_patience: int | None, seed: int, defender: Any = 0.5
                  ) -> FenceVecEnv:
        venv = FenceVecEnv(model, num_fences=config.num_fences, intruder=config.intruder,
                           attack_rate=config.attack_rate, max_cycles=config.max_cycles,
                           defender_policy=defender, reward_mode=config.reward_mode,
                           intruder_scope=config.intruder_scope, seed=seed,
                           episodes=config.episodes,
                           strike_temperature=config.strike_temperature,
                           patience=strike_patience)
        venv.seed(seed)
        venv.reset()
        return venv

    def new_policy(member: int) -> ActorCriticPolicy:
        policy = build_policy(section, config.hidden_size, config.num_layers,
                              config.policy_head, config.certainty)
        init = config.member_init[member] if config.member_init else config.init_straight
        if init > 0:  # 0: SB3's initialisation (about 0.5 everywhere); < 0: the elite's
            set_initial_straight(policy, init)
        return policy

    def new_engine(policy: ActorCriticPolicy) -> _NumbaEngine | _NumpyEngine | _TorchEngine:
        if config.engine == "numba" or (config.engine == "auto" and device == "cpu"):
            return _NumbaEngine(policy, index.table)
        if config.engine == "numpy":
            return _NumpyEngine(policy, index.table)
        return _TorchEngine(policy, index.table, device)

    seed = (config.seed + timesteps) % 2**32  # a resumed part gets a fresh stream
    th.manual_seed(seed)
    rng = np.random.default_rng(seed)
    member = member_of(timesteps)
    venv_patience = phase_patience(timesteps)
    venv = make_venv(venv_patience, seed)
    policy = start.policy if start is not None else new_policy(member)
    index = _ObservationIndex(section, venv)
    engine = new_engine(policy)
    num_states = index.table.shape[0]
    n_envs, n_steps = venv.num_envs, config.n_steps
    batch_size = min(config.batch_size, n_steps * n_envs)
    done_before = timesteps

    def warm_certainty() -> None:
        """The certain head's threshold at this point of the run: it rises linearly from 0
        (the softmax probability itself) to ``certainty`` over the first ``certainty_warmup``
        of the budget, so that no choice is locked at exactly 0 or 1 (where it gets no
        gradient and no samples of the other action) before the policy has explored."""
        if config.policy_head != "certain" or not config.certainty_warmup:
            return
        certainty = config.certainty * min(1.0, progress(timesteps) / config.certainty_warmup)
        policy.certainty = certainty  # type: ignore[assignment]  # the read-off table's
        if isinstance(engine, _NumpyEngine | _NumbaEngine):
            engine.net.certainty = certainty

    best: dict[str, Any] = {"value": -math.inf}
    # the best policy of the current member (curriculum_restore starts a member's strike phase
    # from it: each member stays the run of its budget and seed on its own)
    own: dict[str, Any] = {"value": -math.inf}

    def point(refresh: bool) -> UpdateInfo:
        engine.sync()
        table = extract_straight_table(policy, section)
        stats = venv.pop_reward_stats()
        values = all_intruder_values(section, table, patience)
        if refresh:
            venv.set_defender_policy(table)
        info = UpdateInfo(run_dir=run_dir, update=updates, timesteps=timesteps,
                          exact_value=trained_value(values, config.intruder, patience),
                          mean_reward=float(stats["mean_reward"]),
                          straight_table=table.tolist(), intruder=config.intruder,
                          exact=dict(values))
        if not (history and history[-1].get("timesteps") == timesteps):
            # (a resumed run starts where its curve ended: no second point for that step)
            entry = {"timesteps": timesteps, "update": updates, **stats,
                     **{f"exact_{name}": value for name, value in values.items()}}
            if curriculum:  # the patience of the strikes the last update trained on
                entry["strike_patience"] = -1 if venv_patience is None else venv_patience
            if config.members > 1:
                entry["member"] = member
            history.append(entry)
        if config.keep_best and info.exact_value > best["value"]:
            # the best policy seen, by its exact value (the project's fitness)
            best.update(value=info.exact_value, info=info, timesteps=timesteps,
                        weights={k: v.detach().clone() for k, v in
                                 policy.state_dict().items()})
        if config.curriculum_restore and info.exact_value > own["value"]:
            own.update(value=info.exact_value, info=info,
                       weights={k: v.detach().clone() for k, v in
                                policy.state_dict().items()})
        if on_update is not None:
            on_update(info)
        return info

    last_states = index.states()
    last_starts = np.ones(n_envs, dtype=np.float32)
    next_save = (timesteps // checkpoint_every + 1) * checkpoint_every if checkpoint_every \
        else None
    try:
        warm_certainty()
        info = point(refresh=True)
        while timesteps < end_all:
            if member_of(timesteps) != member:
                # the next restart: what a fresh run of the run's seed does at its start
                member = member_of(timesteps)
                elite = bool(config.member_init) and config.member_init[member] < 0
                # (an elite restart draws its own streams: from the same policy, the run's
                # seed would repeat the last elite restart where that kept no better one)
                seed = (config.seed + (member if elite else 0)) % 2**32
                th.manual_seed(seed)
                rng = np.random.default_rng(seed)
                venv_patience = phase_patience(timesteps)
                venv = make_venv(venv_patience, seed)
                policy = new_policy(member)
                if elite and "weights" in best:
                    # an elite restart: from the run's best policy so far (by exact value)
                    policy.load_state_dict(best["weights"])
                own.clear()
                own["value"] = -math.inf
                index.venv = venv
                engine = new_engine(policy)
                last_states = index.states()
                last_starts = np.ones(n_envs, dtype=np.float32)
                warm_certainty()
                info = point(refresh=True)
            elif phase_patience(timesteps) != venv_patience:  # the curriculum's next phase
                venv_patience = phase_patience(timesteps)
                # a ladder's next rung continues where the last ended; its strike phase
                # restarts from the member's best only where that is positive (a best of 0
                # is the member's first table)
                restore = venv_patience == patience and (ladder_of(member) == 1
                                                         or own["value"] > 0.0)
                if config.curriculum_restore and "weights" in own and restore:
                    # the next phase starts from the member's best policy (by exact value)
                    policy.load_state_dict(own["weights"])
                    engine.reload()
                    info = own["info"]
                venv = make_venv(venv_patience, (seed + timesteps) % 2**32,
                                 info.straight_table)
                index.venv = venv
                last_states = index.states()
                last_starts = np.ones(n_envs, dtype=np.float32)
            if config.episodes == "strike":  # anneal the strike starts to the hard minimum
                venv.strike_temperature = config.strike_temperature * max(
                    0.0, 1.0 - progress(timesteps))
            log_prob_table, value_table = engine.tables()
            straight = np.exp(log_prob_table[:, 0])
            states = np.zeros((n_steps, n_envs), dtype=np.int64)
            actions = np.zeros((n_steps, n_envs), dtype=np.int64)
            rewards = np.zeros((n_steps, n_envs), dtype=np.float32)
            starts = np.zeros((n_steps, n_envs), dtype=np.float32)
            dones = np.zeros(n_envs, dtype=bool)
            for step in range(n_steps):
                action = (rng.random(n_envs) >= straight[last_states]).astype(np.int64)
                reward, dones, truncated_states = venv.step_states(action)
                timesteps += n_envs
                states[step], actions[step], rewards[step] = last_states, action, reward
                if truncated_states is not None:  # bootstrap from the truncated state's value
                    rewards[step] += np.float32(config.gamma) * value_table[truncated_states]
                starts[step] = last_starts
                last_states = index.states()
                last_starts = dones.astype(np.float32)
            values = value_table[states]
            advantages, returns = gae(rewards, values, starts, value_table[last_states],
                                      dones.astype(np.float32), config.gamma, config.gae_lambda)
            # SB3's LinearSchedule: 0 once the last rollout has run past the budget (of this
            # member: a rollout that ends past a member's share is its last)
            progress_remaining = 1.0 - progress(timesteps) if member_of(timesteps) == member \
                else 0.0
            lr = config.learning_rate * progress_remaining if config.anneal_lr \
                else config.learning_rate
            # SB3 flattens (n_steps, n_envs) env-major; the permutation makes the order moot.
            flat_states, flat_actions = states.T.reshape(-1), actions.T.reshape(-1)
            flat_adv, flat_ret = advantages.T.reshape(-1), returns.T.reshape(-1)
            total = flat_states.size
            if isinstance(engine, _NumbaEngine):  # the same permutations, one call
                orders = np.stack([rng.permutation(total) for _ in range(config.n_epochs)])
                engine.update(flat_states, flat_actions, flat_adv, flat_ret, orders,
                              batch_size, log_prob_table, lr, config.clip_range,
                              config.ent_coef, config.vf_coef)
            else:
                for _epoch in range(config.n_epochs):
                    order = rng.permutation(total)
                    for begin in range(0, total, batch_size):
                        pick = order[begin:begin + batch_size]
                        batch = aggregate_minibatch(flat_states[pick], flat_actions[pick],
                                                    flat_adv[pick], flat_ret[pick],
                                                    log_prob_table, num_states)
                        engine.step(batch, lr, config.clip_range, config.ent_coef,
                                    config.vf_coef)
            updates += 1
            last_update = timesteps >= end_all
            warm_certainty()
            info = point(refresh=last_update or updates % config.refresh_every == 0)
            if save is not None and next_save is not None and timesteps >= next_save:
                engine.sync()
                save(policy, timesteps, updates, history)
                next_save += checkpoint_every
    except BaseException:
        if save is not None and timesteps > done_before:  # keep what was learned
            engine.sync()
            save(policy, timesteps, updates, history)
        raise
    engine.sync()
    if config.keep_best and best["value"] > info.exact_value:
        policy.load_state_dict(best["weights"])
        info = best["info"]
    policy.set_training_mode(False)
    return AggregatedResult(policy=policy, section=section, exact_value=info.exact_value,
                            exact=info.exact, straight_table=info.straight_table,
                            timesteps=timesteps, updates=updates,
                            wall_seconds=time.perf_counter() - start_time, history=history)


# ----------------------------------------------------------------------------- command line
def _int_tuple(text: str) -> tuple[int, ...]:
    """``"6,-1,24"`` as ``(6, -1, 24)``; empty text: ``()``."""
    try:
        return tuple(int(part) for part in text.split(",")) if text.strip() else ()
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}"
                                         ) from None


def _float_tuple(text: str) -> tuple[float, ...]:
    """``"1,1,0.6"`` as ``(1.0, 1.0, 0.6)``; empty text: ``()``."""
    try:
        return tuple(float(part) for part in text.split(",")) if text.strip() else ()
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}"
                                         ) from None


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m agents.training.aggregated",
        description="Train a patrol policy with aggregated PPO (one network call per distinct "
                    "observation); print its exact values and optionally save it.")
    for f in dataclasses.fields(AggregatedPPOConfig):
        name = "--" + f.name.replace("_", "-")
        if isinstance(f.default, bool):
            parser.add_argument(name, dest=f.name, action=argparse.BooleanOptionalAction,
                                default=f.default, help=f"(default: {f.default!r})")
        elif isinstance(f.default, tuple):  # comma-separated numbers
            floats = ("member_fraction", "member_init")
            numbers = _float_tuple if f.name in floats else _int_tuple
            parser.add_argument(name, dest=f.name, type=numbers, default=f.default,
                                metavar=f.name.upper(), help=f"comma-separated numbers "
                                                             f"(default: {f.default!r})")
        else:
            kind = type(f.default)
            parser.add_argument(name, dest=f.name, type=kind, default=f.default,
                                metavar=f.name.upper(), help=f"(default: {f.default!r})")
    parser.add_argument("--save", default="", metavar="PATH",
                        help="write the trained policy to this .safetensors file")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; one line and exit status 2 for a bad setting."""
    parser = _parser()
    ns = vars(parser.parse_args(argv))
    save = ns.pop("save")
    config = AggregatedPPOConfig(**ns)
    try:
        result = train_aggregated(config)
    except ParameterError as err:
        parser.exit(2, f"{parser.prog}: error: argument --{err.parameter.replace('_', '-')}: "
                       f"{err}\n")
    if save:
        from agents.learned import save_policy

        save_policy(result.policy, save, result.section, hidden_size=config.hidden_size,
                    num_layers=config.num_layers)
    print(json.dumps({"exact_value": result.exact_value, "exact": result.exact,
                      "timesteps": result.timesteps, "updates": result.updates,
                      "wall_seconds": round(result.wall_seconds, 2)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
