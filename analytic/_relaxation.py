"""The differentiable relaxation of the optimiser: torch float64, soft minimum, Adam (private).

torch is imported only when this module's objects are built (the package does not need it to
load).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from analytic._batched import _Chain, _Problem
from analytic.model import (
    FloatArray,
)
from analytic.objective_registry import LongRun
from analytic.objectives import stationary_on_classes


class _TorchObjective:
    """Differentiable (torch float64) objective of a batch of policies, with a soft minimum.

    The same backward recursion as the exact engine, written over flat states with gathers so
    that autograd gives exact gradients. ``recurrent`` (B, n) says which states count (a
    fixed graph, so fixed recurrent states); frequencies are the stationary distribution of
    that one closed class: their values by GTH (:func:`analytic.objectives.stationary_on_classes`,
    accurate however close to reducible the chain is), their derivatives by the balance
    equations' linear system (the implicit function theorem on the same equations).
    """

    def __init__(self, problem: _Problem, chain: _Chain) -> None:
        import torch

        self.torch = torch
        self.problem = problem
        self.chain = chain
        model = problem.model
        self.straight_next = torch.as_tensor(chain.straight_next)
        self.turn_next = torch.as_tensor(chain.turn_next)
        self.occupied = torch.as_tensor(chain.occupied)
        # float64 throughout (torch.where with Python scalars would round 1 - p_d to float32)
        self.visit = torch.where(self.occupied,
                                 torch.tensor(1.0 - model.p_d, dtype=torch.float64),
                                 torch.tensor(1.0, dtype=torch.float64))
        self.free_pos = torch.as_tensor(chain.free_pos)
        self.free_h = torch.as_tensor(chain.free_h)
        self.is_free = torch.as_tensor(chain.is_free)
        self.forced = torch.as_tensor(chain.forced)
        n = chain.n
        eye = torch.eye(n, dtype=torch.float64)
        self.onehot_straight = eye[self.straight_next]  # (n, n): row s has a 1 at its successor
        self.onehot_turn = eye[self.turn_next]
        self.eye = eye

    def straight_probabilities(self, policies: Any) -> Any:
        torch = self.torch
        p = policies[:, self.free_pos, self.free_h]
        p = torch.where(self.is_free[None], p, torch.ones_like(p))
        return torch.where(self.forced[None], torch.zeros_like(p), p)

    def ppd_of(self, p: Any) -> Any:
        """ppd (B, n, d) from per-state straight-probabilities (B, n): the recursion of
        :func:`analytic._batched._batched_ppd` in torch (tested equal to it)."""
        p_col = p[:, :, None]
        g = self.visit[None].expand(p_col.shape[0], -1, -1)
        for _ in range(self.problem.model.t - 1):
            g = self.visit * (p_col * g[:, self.straight_next]
                              + (1.0 - p_col) * g[:, self.turn_next])
        return 1.0 - g

    def __call__(self, policies: Any, temperature: float, recurrent: Any,
                 rare_fade: Any = None) -> Any:
        """Smoothed objective (B,) of policies (B, d, 2); ``recurrent`` is bool (B, n).

        ``rare_fade`` (bool (B,), "strong" only): let states fade out of the soft minimum as
        their long-run frequency pi_s goes to 0 (log-weight log min(1, r pi_s), r the number
        of counted states). A relaxation of "recurrent": it lets the gradient discover that a
        weak state can be made transient, which only an exact 0/1 choice then achieves.
        """
        torch = self.torch
        model = self.problem.model
        p = self.straight_probabilities(policies)
        p_col = p[:, :, None]
        ppd = self.ppd_of(p)  # (B, n, d)
        unoccupied = ~self.occupied[None]
        neg_inf = torch.tensor(-torch.inf, dtype=torch.float64)
        scaled = torch.where(unoccupied, -ppd / temperature, neg_inf)
        soft_strong = -temperature * torch.logsumexp(scaled, dim=2)  # (B, n)
        weak = torch.where(unoccupied, ppd, torch.zeros_like(ppd)).sum(dim=2) / (model.d - 1)
        spec = self.problem.spec
        values = soft_strong if spec.strong else weak
        if spec.takes_patience:
            values = self.stopping(p, values)
        s = self.problem.start_index
        if s is not None:
            return values[:, s]
        rec = torch.as_tensor(recurrent)
        if spec.long_run is LongRun.BLIND:
            freq = self.frequencies(p, rec)
            average = torch.einsum("bn,bnd->bd", freq, ppd)
            return -temperature * torch.logsumexp(-average / temperature, dim=1)
        if spec.long_run is LongRun.WORST_RECURRENT and not spec.strong:
            # the soft minimum over the recurrent states of their (weak) values
            return -temperature * torch.logsumexp(
                torch.where(rec, -values / temperature, neg_inf), dim=1)
        if spec.long_run is LongRun.WORST_RECURRENT:
            if rare_fade is not None:
                freq = self.frequencies(p, rec)
                counted = rec.sum(dim=1, keepdim=True).to(torch.float64)
                log_weight = torch.log((freq * counted).clamp(min=1e-300, max=1.0))
                fade = torch.as_tensor(rare_fade)[:, None]
                scaled = scaled + torch.where(fade, log_weight, 0.0)[:, :, None]
            flat = torch.where(rec[:, :, None] & unoccupied, scaled,
                               neg_inf).reshape(p_col.shape[0], -1)
            return -temperature * torch.logsumexp(flat, dim=1)
        freq = self.frequencies(p, rec)
        return (freq * values).sum(dim=1)

    def stopping(self, p: Any, strong: Any) -> Any:
        """``W_H`` (B, n) of the objective "patient" from per-state straight-probabilities and
        (soft) state values (B, n), the strong ones for "patient":
        :func:`analytic.objectives.stopping_values` in torch.

        ``torch.minimum`` passes the gradient through the branch that attains the minimum
        (strike now or watch on), the subgradient of the exact recursion.
        """
        torch = self.torch
        w = strong
        for _ in range(self.problem.patience or 0):
            w = torch.minimum(strong, p * w[:, self.straight_next]
                              + (1.0 - p) * w[:, self.turn_next])
        return w

    def frequencies(self, p: Any, recurrent: Any) -> Any:
        """Stationary distribution (B, n) on the closed class ``recurrent`` (B, n)."""
        torch = self.torch
        rec = recurrent
        p_col = p[:, :, None]
        matrix = p_col * self.onehot_straight + (1.0 - p_col) * self.onehot_turn
        system = matrix.transpose(1, 2) - self.eye
        batch, n = rec.shape
        # Off the class: pi_s = 0. One balance equation of the class (its last state, which is
        # implied by the others) becomes the normalisation.
        system = torch.where(rec[:, :, None], system, self.eye[None].expand(batch, -1, -1))
        last = n - 1 - torch.argmax(rec.flip(1).to(torch.int64), dim=1)
        norm_row = rec.to(torch.float64)
        is_last = torch.arange(n)[None, :] == last[:, None]
        system = torch.where(is_last[:, :, None], norm_row[:, None, :], system)
        rhs = is_last.to(torch.float64)[:, :, None]
        solved = torch.linalg.solve(system, rhs)[:, :, 0]
        # values from GTH, gradient from the solve: the solve loses digits on nearly reducible
        # chains (turn probabilities of 1e-6), GTH does not
        exact = stationary_on_classes(matrix.detach().numpy(), rec.numpy())
        return torch.as_tensor(exact) + (solved - solved.detach())


def _mirror(policies: FloatArray, topology: str) -> FloatArray:
    """The reflected policies (B, d, 2): position pos heading h <-> its mirror image."""
    d = policies.shape[1]
    pos = np.arange(d)
    image = d - 1 - pos if topology == "line" else (-pos) % d
    return policies[:, image][:, :, ::-1].copy()


def _snap(policies: FloatArray, threshold: float) -> FloatArray:
    out = policies.copy()
    out[out < threshold] = 0.0
    out[out > 1.0 - threshold] = 1.0
    return out


def _gradient_ascent(engine: _TorchObjective, logits: FloatArray, frozen: NDArray[np.bool_],
                     frozen_values: FloatArray, recurrent: NDArray[np.bool_], iterations: int,
                     temperatures: tuple[float, float], learning_rate: float,
                     rare_fade: NDArray[np.bool_] | None = None) -> FloatArray:
    """Adam on the soft objective from a batch of logits (B, d, 2); returns policies (B, d, 2).

    Entries marked ``frozen`` keep ``frozen_values`` (exact 0/1 choices, which fix the graph);
    the others are sigmoid(logit), clamped away from 0 and 1 so that the graph stays fixed.
    The temperature of the soft minimum falls geometrically from the first to the second value.
    """
    torch = engine.torch
    theta = torch.tensor(logits, dtype=torch.float64, requires_grad=True)
    fixed = torch.as_tensor(frozen)
    fixed_vals = torch.as_tensor(frozen_values, dtype=torch.float64)
    rec = torch.as_tensor(recurrent)
    fade = None if rare_fade is None else torch.as_tensor(rare_fade)
    hot, cold = temperatures
    limit = 12.0
    # Adam, written out: torch.optim would import torch._dynamo (seconds) for nothing.
    beta1, beta2, adam_eps = 0.9, 0.999, 1e-8
    first = torch.zeros_like(theta)
    second = torch.zeros_like(theta)
    for it in range(iterations):
        temperature = hot * (cold / hot) ** (it / max(1, iterations - 1))
        policies = torch.where(fixed, fixed_vals, torch.sigmoid(theta.clamp(-limit, limit)))
        loss = -engine(policies, temperature, rec, fade).sum()
        (grad,) = torch.autograd.grad(loss, theta)
        with torch.no_grad():
            first.mul_(beta1).add_(grad, alpha=1.0 - beta1)
            second.mul_(beta2).addcmul_(grad, grad, value=1.0 - beta2)
            corr1 = 1.0 - beta1 ** (it + 1)
            corr2 = 1.0 - beta2 ** (it + 1)
            theta -= learning_rate * (first / corr1) / ((second / corr2).sqrt() + adam_eps)
    with torch.no_grad():
        policies = torch.where(fixed, fixed_vals, torch.sigmoid(theta.clamp(-limit, limit)))
    return np.asarray(policies.numpy(), dtype=np.float64)


def _logit(p: FloatArray) -> FloatArray:
    clipped = np.clip(p, 1e-4, 1.0 - 1e-4)
    return np.log(clipped / (1.0 - clipped))
