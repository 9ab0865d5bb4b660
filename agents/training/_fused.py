"""Compiled kernels of the aggregated trainer's numba engine: a whole PPO update in one call.

:class:`agents.training.aggregated._NumpyEngine` is the readable reference: per minibatch it
groups the samples (:func:`agents.training.aggregated.aggregate_minibatch`), runs the hand-written
float64 forward and backward pass of the tanh MLP and takes one Adam step, some hundred small
numpy calls each. On the default network a call costs more than its arithmetic, so here the
same steps run as one compiled loop over the epochs and minibatches of an update (the
permutations still come from the trainer's numpy generator, so both engines see the same
minibatches). ``tests/test_aggregated_ppo.py`` checks that this engine's loss and gradient of a
batch equal SB3's per-sample ones and that its updates follow the numpy engine's.

The network is a flat float64 parameter vector (the policy's ``state_dict`` order) and, per
network (actor, critic), a layout of int64 rows ``(weight offset, bias offset, inputs,
outputs)``, hidden layers first and the head last; a weight is stored ``(outputs, inputs)``
row-major as torch stores it. Groups are dense: ``count[s, a, g]`` and ``adv_sum[s, a, g]``
with ``g = 1`` for the samples of positive normalised advantage.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from agents.base import STRAIGHT
from agents.training.base import ADAM_EPS, ADV_EPS, LOG_ZERO, MAX_GRAD_NORM
from analytic.model import FloatArray, IntArray

TURN_INDEX = 1 - STRAIGHT


@njit(cache=True)
def _forward(x: FloatArray, theta: FloatArray, layout: IntArray, acts: FloatArray) -> None:
    """Run one network; ``acts[l]`` is the input of layer ``l``, ``acts[L]`` the output."""
    n_layers = layout.shape[0]
    rows = x.shape[0]
    for s in range(rows):
        for i in range(x.shape[1]):
            acts[0, s, i] = x[s, i]
    for layer in range(n_layers):
        w, b, n_in, n_out = layout[layer, 0], layout[layer, 1], layout[layer, 2], \
            layout[layer, 3]
        for s in range(rows):
            for o in range(n_out):
                z = theta[b + o]
                base = w + o * n_in
                for i in range(n_in):
                    z += acts[layer, s, i] * theta[base + i]
                acts[layer + 1, s, o] = math.tanh(z) if layer < n_layers - 1 else z


@njit(cache=True)
def _backward(theta: FloatArray, layout: IntArray, acts: FloatArray, grad_out: FloatArray,
              grad: FloatArray, buffers: FloatArray) -> None:
    """Accumulate into ``grad`` the parameter gradient of ``sum(grad_out * output)``."""
    n_layers = layout.shape[0]
    rows = grad_out.shape[0]
    cur = 0
    for s in range(rows):
        for o in range(grad_out.shape[1]):
            buffers[0, s, o] = grad_out[s, o]
    for layer in range(n_layers - 1, -1, -1):
        w, b, n_in, n_out = layout[layer, 0], layout[layer, 1], layout[layer, 2], \
            layout[layer, 3]
        for s in range(rows):
            for o in range(n_out):
                g = buffers[cur, s, o]
                grad[b + o] += g
                base = w + o * n_in
                for i in range(n_in):
                    grad[base + i] += g * acts[layer, s, i]
        if layer:  # through the tanh of the layer below
            nxt = 1 - cur
            for s in range(rows):
                for i in range(n_in):
                    acc = 0.0
                    for o in range(n_out):
                        acc += buffers[cur, s, o] * theta[w + o * n_in + i]
                    a = acts[layer, s, i]
                    buffers[nxt, s, i] = acc * (1.0 - a * a)
            cur = nxt


@njit(cache=True)
def _log_probs(logits: FloatArray, certain: bool, certainty: float, log_probs: FloatArray,
               probs: FloatArray, straight_softmax: FloatArray) -> None:
    """The head's log-probabilities and probabilities (S, 2) from the actor's logits."""
    for s in range(logits.shape[0]):
        if certain:
            gap = logits[s, STRAIGHT] - logits[s, TURN_INDEX]
            p = 0.5 * (1.0 + math.tanh(0.5 * gap))
            q = min(1.0, max(0.0, (p - certainty) / (1.0 - 2.0 * certainty)))
            straight_softmax[s] = p
            probs[s, STRAIGHT], probs[s, TURN_INDEX] = q, 1.0 - q
            for j in range(2):
                log_probs[s, j] = math.log(probs[s, j]) if probs[s, j] > 0.0 else LOG_ZERO
        else:
            top = max(logits[s, 0], logits[s, 1])
            total = math.exp(logits[s, 0] - top) + math.exp(logits[s, 1] - top)
            for j in range(2):
                log_probs[s, j] = logits[s, j] - top - math.log(total)
                probs[s, j] = math.exp(log_probs[s, j])


@njit(cache=True)
def outputs(x: FloatArray, theta: FloatArray, pi_layout: IntArray, vf_layout: IntArray,
            certain: bool, certainty: float) -> tuple[FloatArray, FloatArray]:
    """Log-probabilities (S, 2) and values (S,) of the network on every state."""
    rows = x.shape[0]
    acts_pi, acts_vf, _ = _buffers(x, pi_layout, vf_layout)
    _forward(x, theta, pi_layout, acts_pi)
    _forward(x, theta, vf_layout, acts_vf)
    log_probs = np.empty((rows, 2))
    probs = np.empty((rows, 2))
    _log_probs(acts_pi[-1, :, :2], certain, certainty, log_probs, probs, np.empty(rows))
    return log_probs, acts_vf[-1, :, 0].copy()


@njit(cache=True)
def _buffers(x: FloatArray, pi_layout: IntArray, vf_layout: IntArray
             ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Work arrays: both networks' layer inputs and the backward pass's two gradient rows."""
    width = x.shape[1]
    for layout in (pi_layout, vf_layout):
        for layer in range(layout.shape[0]):
            width = max(width, layout[layer, 3])
    rows = x.shape[0]
    return (np.zeros((pi_layout.shape[0] + 1, rows, width)),
            np.zeros((vf_layout.shape[0] + 1, rows, width)), np.zeros((2, rows, width)))


@njit(cache=True)
def loss_and_grad(x: FloatArray, theta: FloatArray, pi_layout: IntArray, vf_layout: IntArray,
                  count: FloatArray, adv_sum: FloatArray, old_log_prob: FloatArray,
                  v_count: FloatArray, v_mean: FloatArray, value_const: float, n: float,
                  clip_range: float, ent_coef: float, vf_coef: float, certain: bool,
                  certainty: float, grad: FloatArray) -> float:
    """The aggregated PPO loss of one minibatch of dense groups; its gradient into ``grad``.

    ``count``, ``adv_sum`` (S, 2, 2): per (state, action, positive advantage) the samples and
    their normalised advantages' sum; ``old_log_prob`` (S, 2) the rollout policy's table;
    ``v_count``, ``v_mean`` (S,) the samples and mean return per state; ``n`` the minibatch's
    samples. ``grad`` is overwritten.
    """
    acts_pi, acts_vf, buffers = _buffers(x, pi_layout, vf_layout)
    return _loss_and_grad(x, theta, pi_layout, vf_layout, count, adv_sum, old_log_prob,
                          v_count, v_mean, value_const, n, clip_range, ent_coef, vf_coef,
                          certain, certainty, grad, acts_pi, acts_vf, buffers)


@njit(cache=True)
def _loss_and_grad(x: FloatArray, theta: FloatArray, pi_layout: IntArray, vf_layout: IntArray,
                   count: FloatArray, adv_sum: FloatArray, old_log_prob: FloatArray,
                   v_count: FloatArray, v_mean: FloatArray, value_const: float, n: float,
                   clip_range: float, ent_coef: float, vf_coef: float, certain: bool,
                   certainty: float, grad: FloatArray, acts_pi: FloatArray,
                   acts_vf: FloatArray, buffers: FloatArray) -> float:
    rows = x.shape[0]
    _forward(x, theta, pi_layout, acts_pi)
    _forward(x, theta, vf_layout, acts_vf)
    logits = acts_pi[-1, :, :2]
    log_probs = np.empty((rows, 2))
    probs = np.empty((rows, 2))
    straight_softmax = np.empty(rows)
    _log_probs(logits, certain, certainty, log_probs, probs, straight_softmax)
    grad_logp = np.zeros((rows, 2))
    loss = 0.0
    for s in range(rows):
        for a in range(2):
            for g in range(2):
                if count[s, a, g] == 0.0:
                    continue
                total = adv_sum[s, a, g]
                ratio = math.exp(log_probs[s, a] - old_log_prob[s, a])
                clipped = min(max(ratio, 1.0 - clip_range), 1.0 + clip_range)
                loss -= min(total * ratio, total * clipped) / n
                active = ratio <= 1.0 + clip_range if total > 0 else ratio >= 1.0 - clip_range
                if active:
                    grad_logp[s, a] += -total * ratio / n
    grad_logits = np.zeros((rows, 2))
    grad_values = np.zeros((rows, 1))
    for s in range(rows):
        entropy = -(probs[s, 0] * log_probs[s, 0] + probs[s, 1] * log_probs[s, 1])
        ent_weight = v_count[s] / n
        loss -= ent_coef * ent_weight * entropy
        if certain:
            q = probs[s, STRAIGHT]
            p = straight_softmax[s]
            if 0.0 < q < 1.0:  # elsewhere the clipped head has no gradient
                grad_q = (grad_logp[s, STRAIGHT] / q - grad_logp[s, TURN_INDEX] / (1.0 - q)
                          + ent_coef * ent_weight * math.log(q / (1.0 - q)))
                grad_gap = grad_q / (1.0 - 2.0 * certainty) * p * (1.0 - p)
                grad_logits[s, STRAIGHT] = grad_gap
                grad_logits[s, TURN_INDEX] = -grad_gap
        else:
            summed = grad_logp[s, 0] + grad_logp[s, 1]
            for j in range(2):
                grad_logits[s, j] = (grad_logp[s, j] - probs[s, j] * summed
                                     + ent_coef * ent_weight * probs[s, j]
                                     * (log_probs[s, j] + entropy))
        if v_count[s] > 0.0:
            diff = acts_vf[-1, s, 0] - v_mean[s]
            grad_values[s, 0] = vf_coef * 2.0 * v_count[s] * diff / n
            loss += vf_coef * v_count[s] * diff * diff / n
    loss += vf_coef * value_const / n
    grad[:] = 0.0
    _backward(theta, pi_layout, acts_pi, grad_logits, grad, buffers)
    _backward(theta, vf_layout, acts_vf, grad_values, grad, buffers)
    return loss


@njit(cache=True)
def adam_step(theta: FloatArray, grad: FloatArray, adam_m: FloatArray, adam_v: FloatArray,
              steps: int, lr: float) -> int:
    """torch's ``clip_grad_norm_`` at 0.5, then one ``torch.optim.Adam`` step; returns steps."""
    total = 0.0
    for i in range(grad.shape[0]):
        total += grad[i] * grad[i]
    scale = min(1.0, MAX_GRAD_NORM / (math.sqrt(total) + 1e-6))
    steps += 1
    bias1, bias2 = 1.0 - 0.9 ** steps, 1.0 - 0.999 ** steps
    root2 = math.sqrt(bias2)
    for i in range(theta.shape[0]):
        g = grad[i] * scale
        adam_m[i] = adam_m[i] * 0.9 + 0.1 * g
        adam_v[i] = adam_v[i] * 0.999 + 0.001 * g * g
        theta[i] -= (lr / bias1) * adam_m[i] / (math.sqrt(adam_v[i]) / root2 + ADAM_EPS)
    return steps


@njit(cache=True)
def update(x: FloatArray, theta: FloatArray, pi_layout: IntArray, vf_layout: IntArray,
           adam_m: FloatArray, adam_v: FloatArray, steps: int, states: IntArray,
           actions: IntArray, advantages: NDArray[np.float32], returns: FloatArray,
           orders: IntArray, batch_size: int, old_log_prob: FloatArray, lr: float,
           clip_range: float, ent_coef: float, vf_coef: float, certain: bool,
           certainty: float) -> int:
    """Every epoch and minibatch of one PPO update; returns Adam's step count.

    ``states``, ``actions`` (int64), ``advantages`` (float32), ``returns`` (float64), shape
    (total,): the rollout's samples; ``orders`` (epochs, total): each epoch's permutation.
    Advantages are normalised per minibatch as SB3 does (mean 0, unbiased standard deviation 1,
    float32), when it holds more than one sample.
    """
    rows = x.shape[0]
    acts_pi, acts_vf, buffers = _buffers(x, pi_layout, vf_layout)
    grad = np.zeros(theta.shape[0])
    count = np.zeros((rows, 2, 2))
    adv_sum = np.zeros((rows, 2, 2))
    v_count = np.zeros(rows)
    v_sum = np.zeros(rows)
    v_mean = np.zeros(rows)
    total = orders.shape[1]
    for epoch in range(orders.shape[0]):
        for begin in range(0, total, batch_size):
            end = min(begin + batch_size, total)
            n = end - begin
            mean32 = np.float32(0.0)
            std32 = np.float32(1.0)
            if n > 1:
                acc = 0.0
                for j in range(begin, end):
                    acc += advantages[orders[epoch, j]]
                mean = acc / n
                acc = 0.0
                for j in range(begin, end):
                    dev = advantages[orders[epoch, j]] - mean
                    acc += dev * dev
                mean32 = np.float32(mean)
                std32 = np.float32(math.sqrt(acc / (n - 1))) + np.float32(ADV_EPS)
            count[:] = 0.0
            adv_sum[:] = 0.0
            v_count[:] = 0.0
            v_sum[:] = 0.0
            for j in range(begin, end):
                i = orders[epoch, j]
                adv = advantages[i]
                if n > 1:
                    adv = (adv - mean32) / std32
                g = 1 if adv > 0 else 0
                s = states[i]
                count[s, actions[i], g] += 1.0
                adv_sum[s, actions[i], g] += adv
                v_count[s] += 1.0
                v_sum[s] += returns[i]
            for s in range(rows):
                v_mean[s] = v_sum[s] / v_count[s] if v_count[s] > 0.0 else 0.0
            _loss_and_grad(x, theta, pi_layout, vf_layout, count, adv_sum, old_log_prob,
                           v_count, v_mean, 0.0, float(n), clip_range, ent_coef, vf_coef,
                           certain, certainty, grad, acts_pi, acts_vf, buffers)
            steps = adam_step(theta, grad, adam_m, adam_v, steps, lr)
    return steps
