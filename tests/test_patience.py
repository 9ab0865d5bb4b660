"""The objective "patient" (an intruder that waits at most H steps) against an oracle written here.

The oracle does not use the engine: ppd comes from test_ppd's path enumeration of docs/model.md's
transition table, long-run frequencies from a least-squares solve of the balance equations of a
transition matrix built from the same stepping rule, and the intruder's value from optimal
stopping over the *tree of enumerated paths* (backward induction over path prefixes, so it does
not assume that the best stopping rule looks only at the current state).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from test_ppd import model_step, oracle_ppd

import analytic
from analytic.errors import ParameterError

EXACT = 1e-12


# ----------------------------------------------------------------------------- the oracle
def _decisions(state: tuple[int, int, int], d: int, tau: int, ring: bool, policy: np.ndarray
               ) -> list[tuple[tuple[int, int, int], float]]:
    """Successors of a state with their probabilities (docs/model.md)."""
    pos, h, c = state
    outward = not ring and ((pos == d - 1 and h == 0) or (pos == 0 and h == 1))
    inward = not ring and tau == 0 and ((pos == 0 and h == 0) or (pos == d - 1 and h == 1))
    if c > 0 or outward or inward:
        return [(model_step(pos, h, c, False, d, tau, ring), 1.0)]
    p = float(policy[pos, h])
    return [(model_step(pos, h, c, False, d, tau, ring), p),
            (model_step(pos, h, c, True, d, tau, ring), 1.0 - p)]


def _states(d: int, tau: int) -> list[tuple[int, int, int]]:
    return list(itertools.product(range(d), range(2), range(max(tau, 1))))


def oracle_frequencies(d: int, tau: int, policy: np.ndarray, ring: bool) -> dict:
    """Stationary distribution (the chain has one closed class in the cases used here)."""
    states = _states(d, tau)
    index = {s: i for i, s in enumerate(states)}
    n = len(states)
    matrix = np.zeros((n, n))
    for s in states:
        for nxt, prob in _decisions(s, d, tau, ring, policy):
            matrix[index[s], index[nxt]] += prob
    system = np.vstack([matrix.T - np.eye(n), np.ones((1, n))])
    rhs = np.zeros(n + 1)
    rhs[-1] = 1.0
    pi = np.linalg.lstsq(system, rhs, rcond=None)[0]
    return {s: float(pi[index[s]]) for s in states}


def oracle_stopping(d: int, tau: int, policy: np.ndarray, ring: bool, strong: dict,
                    start: tuple[int, int, int], patience: int) -> float:
    """Best expected strong value over stopping rules that may use the whole path so far."""
    # every path of `patience` steps from start, as (probability, states)
    paths: list[tuple[float, tuple]] = [(1.0, (start,))]
    for _ in range(patience):
        paths = [(prob * q, (*states, nxt)) for prob, states in paths
                 for nxt, q in _decisions(states[-1], d, tau, ring, policy) if q > 0.0]

    def value(prefix: tuple) -> float:
        now = strong[prefix[-1]]
        if len(prefix) == patience + 1:
            return now
        # the children of this prefix, with their conditional probabilities
        children: dict[tuple, float] = {}
        total = 0.0
        for prob, states in paths:
            if states[:len(prefix)] == prefix:
                child = states[:len(prefix) + 1]
                children[child] = children.get(child, 0.0) + prob
                total += prob
        watch = sum(w / total * value(child) for child, w in children.items())
        return min(now, watch)

    return value((start,))


def oracle_patient(d: int, t: int, tau: int, p_d: float, policy: np.ndarray, topology: str,
                   patience: int) -> tuple[float, dict]:
    ring = topology == "ring"
    ppd = oracle_ppd(d, t, tau, p_d, policy, topology)
    strong = {s: float(min(ppd[s][j] for j in range(d) if j != s[0])) for s in _states(d, tau)}
    pi = oracle_frequencies(d, tau, policy, ring)
    per_state = {s: oracle_stopping(d, tau, policy, ring, strong, s, patience)
                 for s in _states(d, tau)}
    return sum(pi[s] * per_state[s] for s in per_state), per_state


def _cases() -> list[tuple[int, int, int, float, str, int]]:
    rng = np.random.default_rng(25)
    cases = []
    for d, t, tau in itertools.product((2, 3, 4), (1, 2, 3, 4), (0, 1, 2)):
        if (d, t) in ((4, 4),) and tau == 2:
            continue
        topology = "ring" if rng.uniform() < 0.3 else "line"
        p_d = 1.0 if rng.uniform() < 0.3 else float(rng.uniform(0.3, 1.0))
        cases.append((d, t, tau, p_d, topology, int(rng.integers(0, 5))))
    return cases


# ----------------------------------------------------------------------------- the tests
@pytest.mark.parametrize(("d", "t", "tau", "p_d", "topology", "patience"), _cases())
def test_patient_matches_brute_force_stopping(d: int, t: int, tau: int, p_d: float,
                                              topology: str, patience: int) -> None:
    rng = np.random.default_rng(d * 100 + t * 10 + tau)
    policy = rng.uniform(0.1, 0.9, size=(d, 2))
    expected, per_state = oracle_patient(d, t, tau, p_d, policy, topology, patience)
    got = analytic.policy_value(d, t, tau, p_d, policy, "patient", topology, patience=patience)
    assert got == pytest.approx(expected, abs=EXACT)
    for state, value in per_state.items():  # the per-location view: W_H at the state
        at = analytic.policy_value(d, t, tau, p_d, policy, "patient", topology, start=state,
                                   patience=patience)
        assert at == pytest.approx(value, abs=EXACT)


@pytest.mark.parametrize("patience", [0, 1, 2, 3, 4])
def test_patient_sweep_matches_brute_force(patience: int) -> None:
    """The deterministic sweep (a periodic chain) on d=4, t=3, tau=1."""
    d, t, tau, p_d = 4, 3, 1, 0.8
    policy = np.ones((d, 2))
    expected, _ = oracle_patient(d, t, tau, p_d, policy, "line", patience)
    got = analytic.policy_value(d, t, tau, p_d, policy, "patient", patience=patience)
    assert got == pytest.approx(expected, abs=EXACT)


def test_zero_patience_is_strong_avg_exactly() -> None:
    rng = np.random.default_rng(0)
    for d, t, tau in ((8, 12, 1), (5, 7, 3), (4, 6, 0)):
        policy = rng.uniform(0.05, 0.95, size=(d, 2))
        patient = analytic.policy_value(d, t, tau, 0.9, policy, "patient", patience=0)
        assert patient == analytic.policy_value(d, t, tau, 0.9, policy, "strong_avg")


def test_long_patience_converges_to_strong_and_is_monotone() -> None:
    """Aperiodic (all p in (0, 1)): W_H falls with H and reaches the strong value."""
    policy = np.random.default_rng(1).uniform(0.2, 0.8, size=(8, 2))
    values = [analytic.policy_value(8, 12, 1, 0.9, policy, "patient", patience=h)
              for h in (0, 1, 2, 4, 8, 32, 128, 4000)]
    assert all(a >= b - 1e-15 for a, b in itertools.pairwise(values))
    strong = analytic.policy_value(8, 12, 1, 0.9, policy, "strong")
    assert values[-1] == pytest.approx(strong, abs=1e-12)
    assert values[0] > strong + 0.01  # the limit is not reached at once


def test_periodic_sweep_reaches_strong_in_one_period() -> None:
    """The sweep's chain is a cycle of 2(d - 1) + 2 tau states: a patience of one period
    lets the intruder wait for the weakest state of the cycle."""
    d, t, tau = 6, 8, 1
    period = 2 * (d - 1) + 2 * tau
    strong = analytic.policy_value(d, t, tau, 0.9, 1.0, "strong")
    assert analytic.policy_value(d, t, tau, 0.9, 1.0, "patient", patience=period) == strong


def test_patience_errors() -> None:
    with pytest.raises(ParameterError, match="patience"):
        analytic.policy_value(4, 5, 1, 0.9, 0.5, "strong", patience=2)
    with pytest.raises(ParameterError, match="patience"):
        analytic.policy_value(4, 5, 1, 0.9, 0.5, "patient")
    for bad in (-1, 1.5, "3", True):
        with pytest.raises(ParameterError, match="patience"):
            analytic.policy_value(4, 5, 1, 0.9, 0.5, "patient", patience=bad)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="patience"):
        analytic.find_p(4, 5, 1, 0.9, "weak", patience=1)
    with pytest.raises(ParameterError, match="patience"):
        analytic.optimize_policy(4, 5, 1, 0.9, "patient")


# ----------------------------------------------------------------------------- optimisers
def test_find_p_patient_is_the_best_constant_on_a_grid() -> None:
    d, t, tau, p_d, patience = 6, 8, 1, 0.9, 3
    p, value = analytic.find_p(d, t, tau, p_d, "patient", patience=patience)
    assert value == pytest.approx(
        analytic.policy_value(d, t, tau, p_d, p, "patient", patience=patience), abs=1e-15)
    grid = np.linspace(0.0, 1.0, 201)
    best = max(analytic.policy_value(d, t, tau, p_d, q, "patient", patience=patience)
               for q in grid)
    assert value >= best - 1e-12


def test_optimize_patient_sits_between_strong_and_strong_avg_optima() -> None:
    d, t, tau, p_d = 5, 7, 1, 0.9
    def optimise(objective: str, patience: int | None = None) -> analytic.OptimizedPolicy:
        return analytic.optimize_policy(d, t, tau, p_d, objective, patience=patience,
                                        restarts=4, iterations=80, polish_sweeps=2)

    result = optimise("patient", 2)
    assert result.patience == 2
    assert result.value >= result.find_p_value
    assert result.value == pytest.approx(
        analytic.policy_value(d, t, tau, p_d, result.straight, "patient", patience=2),
        abs=1e-15)
    strong = optimise("strong")
    # the strong optimum is a candidate for every patience (W_H >= the strong value)
    assert result.value >= strong.value - 1e-6
    average = optimise("strong_avg")
    assert result.value <= average.value + 1e-9


def test_relaxation_gradient_of_patient_matches_finite_differences() -> None:
    """The torch objective at a tiny temperature is the exact value, and autograd's gradient
    is its derivative (central differences of the exact engine, away from ties)."""
    import torch

    from analytic._batched import _chain_of, _problem
    from analytic._relaxation import _TorchObjective

    d, t, tau, p_d, patience = 5, 6, 1, 0.85, 3
    problem = _problem(d, t, tau, p_d, "patient", "line", None, patience)
    chain = _chain_of(problem.model)
    engine = _TorchObjective(problem, chain)
    policy = np.random.default_rng(3).uniform(0.2, 0.8, size=(d, 2))
    theta = torch.tensor(policy[None], dtype=torch.float64, requires_grad=True)
    recurrent = torch.as_tensor(chain.interior_recurrent[None])
    value = engine(theta, 1e-9, recurrent)
    exact = analytic.policy_value(d, t, tau, p_d, policy, "patient", patience=patience)
    assert float(value.detach()) == pytest.approx(exact, abs=1e-9)
    (grad,) = torch.autograd.grad(value.sum(), theta)
    step = 1e-6
    for pos, h in [(1, 0), (2, 1), (3, 0)]:
        up, down = policy.copy(), policy.copy()
        up[pos, h] += step
        down[pos, h] -= step
        numeric = (analytic.policy_value(d, t, tau, p_d, up, "patient", patience=patience)
                   - analytic.policy_value(d, t, tau, p_d, down, "patient",
                                           patience=patience)) / (2 * step)
        assert float(grad[0, pos, h]) == pytest.approx(numeric, abs=1e-6)
