"""Compiled kernel of the IPPO / MAPPO trainer: every epoch and minibatch of a PPO update in one
call (:mod:`agents.training.marl`).

The torch path of :func:`agents.training.marl._train` runs, per minibatch, the networks on the
minibatch's distinct observations, autograd's backward pass, ``clip_grad_norm_`` and one
``torch.optim.Adam`` step: a few hundred small torch calls whose fixed costs are larger than
their arithmetic on these tiny networks. Here the same steps run as one compiled loop, float32
as torch computes them, on the same minibatches (the permutations still come from the
trainer's torch generator):

* the networks' inputs are one-hot (own states, robot indices), so the first layer sums the
  weight columns of an input's hot entries instead of multiplying by a dense row;
* each network runs once per distinct input of a minibatch, and the loss's gradient is summed
  per distinct input before the backward pass (the same sums as per sample);
* the loss is :func:`agents.training.marl.ppo_loss_parts` (TorchRL's ``ClipPPOLoss`` terms:
  clipped objective, entropy bonus, smooth L1 critic loss), the gradient its analytic one,
  including torch's rules at ties (``torch.minimum`` splits the gradient in half, ``clamp``
  passes it at the bounds);
* ``clip_grad_norm_(0.5)`` over every parameter, then Adam with torch's foreach formula;
* tanh is computed without a library call (:func:`_tanh`) and the layers' sums may be
  reordered by the compiler (``fastmath={"reassoc"}``), so that the loops vectorise: the
  results differ from torch's as float32 sums in another order do (the tests bound it).

The parameters are one flat float32 vector in ``loss.parameters()`` order (the actor's layers,
then the critic's); a network's layout holds one int64 row ``(weight offset, bias offset,
inputs, outputs)`` per Linear layer (a weight stored ``(outputs, inputs)`` row-major as torch
stores it; Tanh between the layers, none after the last). A network's inputs are given as
sparse rows ("entries"): ``ptr`` (E + 1,), ``col`` and ``val`` (the nonzero columns and values
of entry e are ``col[ptr[e]:ptr[e + 1]]``). Sample i's robot r reads actor entry
``actor_entry[i, r]`` (output columns: the two logits) and critic entry ``critic_entry[i, r]``
(one value; a centralised critic's entry is the joint state's, shared by the robots).
``tests/test_marl_fused.py`` checks the kernel's updates against the torch path's.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from analytic.model import FloatArray, IntArray


@njit(cache=True, error_model="numpy", inline="always")
def _tanh(x: float) -> float:
    """tanh in float64 arithmetic without a library call, so that loops over it vectorise.

    ``tanh|x| = -u / (2 + u)`` with ``u = expm1(-2|x|)``, found as ``expm1(z)``, ``z = -2|x| /
    32``, by Taylor's series to z^12 (|z| <= 0.625: truncation below 1e-12 relative) and
    five doublings ``expm1(2z) = expm1(z) (expm1(z) + 2)``: relative error about 1e-11, so the
    float32 result is the correctly rounded tanh (torch's own vectorised tanh is one ulp off
    at times). |x| is clamped to 10, past which float32's tanh is 1; NaN stays NaN. Written
    out (no loops) so that the compiler vectorises the loops calling it.
    """
    v = np.float64(x)
    z = min(abs(v), 10.0) * (-2.0 / 32.0)
    p = 1.0 / 479001600.0
    p = p * z + 1.0 / 39916800.0
    p = p * z + 1.0 / 3628800.0
    p = p * z + 1.0 / 362880.0
    p = p * z + 1.0 / 40320.0
    p = p * z + 1.0 / 5040.0
    p = p * z + 1.0 / 720.0
    p = p * z + 1.0 / 120.0
    p = p * z + 1.0 / 24.0
    p = p * z + 1.0 / 6.0
    p = p * z + 0.5
    p = p * z + 1.0
    u = p * z
    u = u * (u + 2.0)
    u = u * (u + 2.0)
    u = u * (u + 2.0)
    u = u * (u + 2.0)
    u = u * (u + 2.0)
    return math.copysign(-u / (2.0 + u), v)


@njit(cache=True, error_model="numpy")
def _widest(layout: IntArray) -> int:
    width = 1
    for layer in range(layout.shape[0]):
        width = max(width, layout[layer, 3])
    return width


@njit(cache=True, error_model="numpy", fastmath={"reassoc"})
def _forward(theta: np.ndarray, layout: IntArray, first_t: np.ndarray, ptr: IntArray,
             col: IntArray, val: np.ndarray, active: IntArray, count: int,
             acts: np.ndarray) -> None:
    """Outputs of the network for entries ``active[:count]``; ``acts[l, j]`` is layer l's
    output (after its tanh) for the j-th active entry. ``first_t`` is the first layer's weight
    transposed ``(inputs, outputs)``."""
    n_layers = layout.shape[0]
    b0, n_out0 = layout[0, 1], layout[0, 3]
    bias0 = theta[b0:b0 + n_out0]
    for j in range(count):  # row views: the compiler vectorises the loops over them
        e = active[j]
        out = acts[0, j]
        for o in range(n_out0):
            out[o] = bias0[o]
        for q in range(ptr[e], ptr[e + 1]):
            row, x = first_t[col[q]], val[q]
            for o in range(n_out0):
                out[o] += x * row[o]
        if n_layers > 1:
            for o in range(n_out0):
                out[o] = _tanh(out[o])
        for layer in range(1, n_layers):
            w, b, n_in, n_out = layout[layer, 0], layout[layer, 1], layout[layer, 2], \
                layout[layer, 3]
            below, here = acts[layer - 1, j], acts[layer, j]
            for o in range(n_out):
                weights = theta[w + o * n_in:w + (o + 1) * n_in]
                z = theta[b + o]
                for i in range(n_in):
                    z += weights[i] * below[i]
                here[o] = _tanh(z) if layer < n_layers - 1 else z


@njit(cache=True, error_model="numpy", fastmath={"reassoc"})
def _backward(theta: np.ndarray, layout: IntArray, ptr: IntArray, col: IntArray,
              val: np.ndarray, active: IntArray, count: int, acts: np.ndarray,
              grad_out: np.ndarray, grad: np.ndarray, first_grad_t: np.ndarray,
              buffers: np.ndarray) -> None:
    """Add to ``grad`` the parameter gradient of ``sum(grad_out * output)`` over the active
    entries (the first layer's weight gradient goes to ``first_grad_t``, transposed)."""
    n_layers = layout.shape[0]
    for j in range(count):  # row views, as in _forward
        cur = 0
        n_last = layout[n_layers - 1, 3]
        for o in range(n_last):
            buffers[0, o] = grad_out[j, o]
        for layer in range(n_layers - 1, 0, -1):
            w, b, n_in, n_out = layout[layer, 0], layout[layer, 1], layout[layer, 2], \
                layout[layer, 3]
            nxt = 1 - cur
            below, into, grad_in = acts[layer - 1, j], buffers[cur], buffers[nxt]
            for i in range(n_in):
                grad_in[i] = 0.0
            for o in range(n_out):
                g = into[o]
                grad[b + o] += g
                weights = theta[w + o * n_in:w + (o + 1) * n_in]
                grad_w = grad[w + o * n_in:w + (o + 1) * n_in]
                for i in range(n_in):
                    grad_w[i] += g * below[i]
                    grad_in[i] += g * weights[i]
            for i in range(n_in):  # through the tanh of the layer below
                a = below[i]
                grad_in[i] = grad_in[i] * (1.0 - a * a)
            cur = nxt
        b0, n_out0 = layout[0, 1], layout[0, 3]
        e = active[j]
        top = buffers[cur]
        grad_b = grad[b0:b0 + n_out0]
        for o in range(n_out0):
            grad_b[o] += top[o]
        for q in range(ptr[e], ptr[e + 1]):
            row, x = first_grad_t[col[q]], val[q]
            for o in range(n_out0):
                row[o] += x * top[o]


@njit(cache=True, error_model="numpy")
def _transpose_in(theta: np.ndarray, layout: IntArray, out: np.ndarray) -> None:
    w, n_in, n_out = layout[0, 0], layout[0, 2], layout[0, 3]
    for o in range(n_out):
        for i in range(n_in):
            out[i, o] = theta[w + o * n_in + i]


@njit(cache=True, error_model="numpy")
def _transpose_add(first_grad_t: np.ndarray, layout: IntArray, grad: np.ndarray) -> None:
    w, n_in, n_out = layout[0, 0], layout[0, 2], layout[0, 3]
    for o in range(n_out):
        for i in range(n_in):
            grad[w + o * n_in + i] += first_grad_t[i, o]


@njit(cache=True, error_model="numpy")
def _mark(entries: IntArray, order: IntArray, begin: int, end: int, stamp: IntArray,
          tag: int, local: IntArray, active: IntArray) -> int:
    """Number the distinct entries of the minibatch's samples (``local[e]``, ``active``)."""
    count = 0
    for j in range(begin, end):
        i = order[j]
        for r in range(entries.shape[1]):
            e = entries[i, r]
            if stamp[e] != tag:
                stamp[e] = tag
                local[e] = count
                active[count] = e
                count += 1
    return count


@njit(cache=True, error_model="numpy")
def update(theta: np.ndarray, adam_m: np.ndarray, adam_v: np.ndarray, steps: float,
           lr: float, beta1: float, beta2: float, adam_eps: float, max_grad_norm: float,
           actor_layout: IntArray, actor_ptr: IntArray, actor_col: IntArray,
           actor_val: np.ndarray, critic_layout: IntArray, critic_ptr: IntArray,
           critic_col: IntArray, critic_val: np.ndarray, actor_entry: IntArray,
           critic_entry: IntArray, action: IntArray, old_log_prob: np.ndarray,
           advantage: np.ndarray, value_target: np.ndarray, orders: IntArray,
           minibatch: int, clip_epsilon: float, ent_coef: float,
           normalize_advantage: bool) -> float:
    """Every epoch and minibatch of one PPO update, in place on ``theta`` and Adam's moments;
    returns Adam's step count (module doc for the arguments; per-sample arrays ``(n, k)``,
    ``orders`` ``(epochs, n)`` each epoch's permutation)."""
    f32 = np.float32
    k = actor_entry.shape[1]
    n_actor = actor_ptr.shape[0] - 1
    n_critic = critic_ptr.shape[0] - 1
    width = max(_widest(actor_layout), _widest(critic_layout))
    acts_a = np.zeros((actor_layout.shape[0], n_actor, width), dtype=np.float32)
    acts_c = np.zeros((critic_layout.shape[0], n_critic, width), dtype=np.float32)
    buffers = np.zeros((2, width), dtype=np.float32)
    first_a = np.zeros((actor_layout[0, 2], actor_layout[0, 3]), dtype=np.float32)
    first_c = np.zeros((critic_layout[0, 2], critic_layout[0, 3]), dtype=np.float32)
    grad_first_a = np.zeros_like(first_a)
    grad_first_c = np.zeros_like(first_c)
    stamp_a = np.full(n_actor, -1, dtype=np.int64)
    stamp_c = np.full(n_critic, -1, dtype=np.int64)
    local_a = np.zeros(n_actor, dtype=np.int64)
    local_c = np.zeros(n_critic, dtype=np.int64)
    active_a = np.zeros(n_actor, dtype=np.int64)
    active_c = np.zeros(n_critic, dtype=np.int64)
    log_p = np.zeros((n_actor, 2), dtype=np.float32)
    entropy = np.zeros(n_actor, dtype=np.float32)
    grad_logits = np.zeros((n_actor, 2), dtype=np.float32)
    grad_value = np.zeros((n_critic, 1), dtype=np.float32)
    grad = np.zeros(theta.shape[0], dtype=np.float32)
    normed = np.zeros(k, dtype=np.float32)
    # the clip range's log bounds, float32 as torch's clamp of a float32 tensor
    low, high = f32(math.log1p(-clip_epsilon)), f32(math.log1p(clip_epsilon))
    n = orders.shape[1]
    tag = 0
    # torch casts a Python scalar to float32 for a float32 tensor's arithmetic
    w1, b2, w2 = f32(1.0 - beta1), f32(beta2), f32(1.0 - beta2)
    eps32 = f32(adam_eps)
    resolution = 1e-6  # torch.finfo(torch.float).resolution
    for epoch in range(orders.shape[0]):
        order = orders[epoch]
        for begin in range(0, n, minibatch):
            end = min(begin + minibatch, n)
            m = end - begin
            total = m * k
            count_a = _mark(actor_entry, order, begin, end, stamp_a, tag, local_a, active_a)
            count_c = _mark(critic_entry, order, begin, end, stamp_c, tag, local_c, active_c)
            tag += 1
            _transpose_in(theta, actor_layout, first_a)
            _transpose_in(theta, critic_layout, first_c)
            _forward(theta, actor_layout, first_a, actor_ptr, actor_col, actor_val, active_a,
                     count_a, acts_a)
            _forward(theta, critic_layout, first_c, critic_ptr, critic_col, critic_val,
                     active_c, count_c, acts_c)
            last_a, last_c = actor_layout.shape[0] - 1, critic_layout.shape[0] - 1
            for j in range(count_a):  # log_softmax and the categorical's entropy
                z0, z1 = acts_a[last_a, j, 0], acts_a[last_a, j, 1]
                top = max(z0, z1)  # torch's order: (z - max) - log(sum(exp(z - max)))
                log_sum = f32(math.log(math.exp(z0 - top) + math.exp(z1 - top)))
                log_p[j, 0], log_p[j, 1] = (z0 - top) - log_sum, (z1 - top) - log_sum
                entropy[j] = -(math.exp(log_p[j, 0]) * log_p[j, 0]
                               + math.exp(log_p[j, 1]) * log_p[j, 1])
                grad_logits[j, 0] = 0.0
                grad_logits[j, 1] = 0.0
            for j in range(count_c):
                grad_value[j, 0] = 0.0
            mean, std = 0.0, 1.0
            normalise = normalize_advantage and total > 1
            if normalise:  # over the whole minibatch, every robot (unbiased deviation)
                acc = 0.0
                for jj in range(begin, end):
                    for r in range(k):
                        acc += advantage[order[jj], r]
                mean = acc / total
                acc = 0.0
                for jj in range(begin, end):
                    for r in range(k):
                        dev = advantage[order[jj], r] - mean
                        acc += dev * dev
                std = max(math.sqrt(acc / (total - 1)), resolution)
            inv = 1.0 / total
            for jj in range(begin, end):
                i = order[jj]
                for r in range(k):
                    adv = advantage[i, r]
                    normed[r] = f32((adv - f32(mean)) / f32(std)) if normalise else adv
                for r in range(k):
                    ja = local_a[actor_entry[i, r]]
                    a = action[i, r]
                    lw = log_p[ja, a] - old_log_prob[i, r]
                    adv = normed[r]
                    gain1 = math.exp(lw) * adv
                    inside = low <= lw <= high
                    gain2 = math.exp(min(max(lw, low), high)) * adv
                    if gain1 == gain2:  # torch.minimum: half the gradient to each
                        share1, share2 = 0.5, 0.5
                    elif gain1 < gain2:
                        share1, share2 = 1.0, 0.0
                    else:
                        share1, share2 = 0.0, 1.0
                    d_lw = -(share1 * gain1 + (share2 * gain2 if inside else 0.0)) * inv
                    h = entropy[ja]
                    for c in range(2):
                        p = math.exp(log_p[ja, c])
                        hot = 1.0 if c == a else 0.0
                        # objective through log_softmax; entropy bonus -ent_coef * mean(H)
                        grad_logits[ja, c] += d_lw * (hot - p) \
                            + ent_coef * inv * p * (log_p[ja, c] + h)
                    jc = local_c[critic_entry[i, r]]
                    diff = value_target[i, r] - acts_c[last_c, jc, 0]
                    slope = diff if abs(diff) < 1.0 else (1.0 if diff > 0 else -1.0)
                    grad_value[jc, 0] -= slope * inv  # smooth L1 (beta 1), mean
            grad[:] = 0.0
            grad_first_a[:] = 0.0
            grad_first_c[:] = 0.0
            _backward(theta, actor_layout, actor_ptr, actor_col, actor_val, active_a, count_a,
                      acts_a, grad_logits, grad, grad_first_a, buffers)
            _backward(theta, critic_layout, critic_ptr, critic_col, critic_val, active_c,
                      count_c, acts_c, grad_value, grad, grad_first_c, buffers)
            _transpose_add(grad_first_a, actor_layout, grad)
            _transpose_add(grad_first_c, critic_layout, grad)
            # clip_grad_norm_(0.5): the norm of every gradient together
            square = 0.0
            for q in range(grad.shape[0]):
                square += float(grad[q]) * float(grad[q])
            coef = f32(max_grad_norm) / (f32(math.sqrt(square)) + f32(1e-6))
            coef = coef if coef < 1.0 else f32(1.0)
            # Adam, as torch's foreach step computes it
            steps += 1.0
            step_size = f32(-(lr / (1.0 - beta1 ** steps)))
            root2 = f32(math.sqrt(1.0 - beta2 ** steps))
            for q in range(theta.shape[0]):
                g = grad[q] * coef
                adam_m[q] = adam_m[q] + w1 * (g - adam_m[q])
                adam_v[q] = adam_v[q] * b2 + w2 * g * g
                denom = f32(math.sqrt(adam_v[q])) / root2 + eps32
                theta[q] = theta[q] + step_size * adam_m[q] / denom
    return steps


def csr(rows: np.ndarray) -> tuple[IntArray, IntArray, FloatArray]:
    """Sparse rows ``(ptr, col, val)`` of a dense ``(E, D)`` input matrix (float32 values)."""
    entries, columns = np.nonzero(rows)
    ptr = np.zeros(rows.shape[0] + 1, dtype=np.int64)
    ptr[1:] = np.cumsum(np.bincount(entries, minlength=rows.shape[0]))
    return ptr, columns.astype(np.int64), rows[entries, columns].astype(np.float32)
