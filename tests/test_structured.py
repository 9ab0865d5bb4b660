"""analytic.structured: team values of independent robots by phase laws and transfer matrices.

Three kinds of evidence:

* the one-robot phase laws against the long-run frequencies of analytic.objectives and the
  transition matrix (they must average to the frequencies and be carried by P one phase on);
* the transfer matrices against a brute-force expectation over every joint state of the
  product laws, on random tables (windows of width 0, 1 and 3, random supports and phases);
* team_value by structure against the enumeration oracle of tests/test_team_oracle.py (written
  from docs/model.md alone) and against the joint-chain enumeration of analytic.team on every
  small team (k = 2, 3), and against Monte Carlo of the batch simulator on k = 8 robots, where
  the joint chain has 1.3e9 states and the enumeration refuses.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np
import pytest
from test_team_oracle import oracle_values

from analytic import structured
from analytic.errors import ParameterError
from analytic.model import (
    FenceModel,
    state_straight_probabilities,
    successor_indices,
    transition_matrix,
)
from analytic.objectives import long_run_frequencies
from analytic.team import (
    _robot_chains,
    _team_value,
    robot_ppd_table,
    team_average_ppd,
    team_patient_bounds,
    team_policies,
    team_value,
    team_values,
)
from fence_env.batch import stream_seeds
from fence_env.team_batch import _team_step, team_estimate_ppd, team_tables

#: structured against the oracles: the two compute the same sums in other orders and the
#: oracle's repeated squaring rounds at about 1e-13 per squaring (see test_team_oracle)
AGREE = 1e-9
OBJECTIVES = ("strong", "strong_avg", "weak", "blind")


# ----------------------------------------------------------------------------- phase laws
def _laws(d: int, tau: int, policy: np.ndarray, start: int) -> tuple[np.ndarray, np.ndarray]:
    straight_next, turn_next = successor_indices(d, tau)
    return structured.phase_laws(straight_next, turn_next,
                                 state_straight_probabilities(d, tau, policy), start)


@pytest.mark.parametrize("tau", [0, 1, 2])
def test_phase_laws_average_to_the_long_run_frequencies(tau: int) -> None:
    rng = np.random.default_rng(tau)
    d = 5
    m = max(tau, 1)
    inner = rng.uniform(0.1, 0.9, (d, 2))
    sweep = np.ones((d, 2))
    # two closed loops (positions 0-1 and 3-4) and a start between them: a transient start
    split = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 1.0], [1.0, 0.0], [0.0, 1.0]])
    for policy, start in ((inner, (0, 0, 0)), (inner, (3, 1, 0)), (sweep, (0, 0, 0)),
                          (sweep, (2, 1, 0)), (split, (2, 0, 0))):
        flat = (start[0] * 2 + start[1]) * m + start[2]
        laws, support = _laws(d, tau, policy, flat)
        matrix = transition_matrix(d, tau, policy)
        expected = long_run_frequencies(d, tau, policy, start=start).ravel()
        np.testing.assert_allclose(laws.mean(axis=0), expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(laws @ matrix, np.roll(laws, -1, axis=0), rtol=0,
                                   atol=1e-12)
        assert np.array_equal(support, laws > 0)
    # every straight-probability strictly inside (0, 1): period 2 (docs/model.md)
    assert _laws(d, tau, inner, 0)[0].shape[0] == 2
    # the deterministic sweep: one cycle through every position and heading
    assert _laws(d, tau, sweep, 0)[0].shape[0] == (2 * (d - 1) if tau == 0
                                                   else 2 * (d - 1) + 2 * tau)


def test_phase_laws_sparse_stationary_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """Closed classes above the dense (GTH) size get a sparse solve: force it, same laws."""
    rng = np.random.default_rng(8)
    policy = rng.uniform(0.1, 0.9, (6, 2))
    dense, _ = _laws(6, 2, policy, 3)
    monkeypatch.setattr(structured, "_DENSE_CLASS", 0)
    sparse, _ = _laws(6, 2, policy, 3)
    np.testing.assert_allclose(sparse, dense, rtol=0, atol=1e-12)


def test_phase_laws_refuse_bad_input() -> None:
    straight_next, turn_next = successor_indices(4, 1)
    p = state_straight_probabilities(4, 1, 0.5)
    with pytest.raises(ParameterError, match="start") as err:
        structured.phase_laws(straight_next, turn_next, p, 8)
    assert err.value.parameter == "start"
    with pytest.raises(ParameterError, match="straight must hold probabilities"):
        structured.phase_laws(straight_next, turn_next, p * 3, 0)
    with pytest.raises(ParameterError, match="turn_next must hold states"):
        structured.phase_laws(straight_next, turn_next + 100, p, 0)
    with pytest.raises(ParameterError, match="one entry per state"):
        structured.phase_laws(straight_next, turn_next, p[:-1], 0)


# ----------------------------------------------------------------------------- transfer algebra
def _brute(tables: Sequence[np.ndarray], segments: Sequence[np.ndarray],
           laws: Sequence[np.ndarray]) -> dict[str, float]:
    """The objectives by summing over every joint state of each phase's product law."""
    n_seg = tables[0].shape[1]
    phases = math.lcm(*(law.shape[0] for law in laws))
    out = {"strong": math.inf, "strong_avg": 0.0, "weak": 0.0}
    coverage = np.zeros(n_seg)
    for phi in range(phases):
        here = [law[phi % law.shape[0]] for law in laws]
        for joint in itertools.product(*(np.flatnonzero(h > 0) for h in here)):
            prob = math.prod(float(h[s]) for h, s in zip(here, joint, strict=True))
            miss = np.prod([1.0 - t[s] for t, s in zip(tables, joint, strict=True)], axis=0)
            ppd = 1.0 - miss
            occupied = np.zeros(n_seg, dtype=bool)
            occupied[[int(seg[s]) for seg, s in zip(segments, joint, strict=True)]] = True
            free = ~occupied
            strong = float(ppd[free].min()) if free.any() else 1.0
            weak = float(ppd[free].mean()) if free.any() else 1.0
            out["strong"] = min(out["strong"], strong)
            out["strong_avg"] += prob * strong / phases
            out["weak"] += prob * weak / phases
            coverage += prob * ppd / phases
    out["blind"] = float(coverage.min())
    return out


def _random_team(rng: np.random.Generator, sizes: Sequence[int], n_seg: int, reach: int
                 ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray],
                            list[np.ndarray]]:
    """Robot r stands in and senses segments near ``2 r`` (``reach`` sets the window width);
    random laws with 1 or 2 phases and some states off the support."""
    tables, segments, laws, supports = [], [], [], []
    for r, n in enumerate(sizes):
        lo, hi = max(0, 2 * r - reach), min(n_seg, 2 * r + reach + 2)
        table = np.zeros((n, n_seg))
        table[:, lo:hi] = rng.uniform(0.0, 1.0, (n, hi - lo)) * (rng.random((n, hi - lo)) < 0.8)
        table[0, lo] = 1.0  # certain detection: a value shared by many states
        seg = rng.integers(2 * r, min(n_seg, 2 * r + 2), size=n)
        period = int(rng.integers(1, 3))
        support = rng.random((period, n)) < 0.7
        support[:, 0] = True
        law = np.where(support, rng.uniform(0.1, 1.0, (period, n)), 0.0)
        tables.append(table)
        segments.append(seg)
        laws.append(law / law.sum(axis=1, keepdims=True))
        supports.append(support)
    return tables, segments, laws, supports


@pytest.mark.parametrize("reach", [0, 1, 3])
def test_transfer_matrices_equal_the_sum_over_joint_states(reach: int) -> None:
    rng = np.random.default_rng(reach)
    for trial in range(4):
        sizes = [int(s) for s in rng.integers(2, 4, size=4)]
        n_seg = 9 + trial % 2  # the last segment may be nobody's (then M = 0 everywhere)
        tables, segments, laws, supports = _random_team(rng, sizes, n_seg, reach)
        structure = structured.team_structure(tables, segments)
        assert structure.width == {0: 0, 1: 1, 3: 3}[reach]
        got = structured.team_values(structure, laws, supports)
        expected = _brute(tables, segments, laws)
        for objective in OBJECTIVES:
            assert abs(got[objective] - expected[objective]) <= 1e-12, (objective, trial)
        # every robot in one segment: nothing left to enter, the values are 1 by definition
    full = [np.full((2, 1), 0.5), np.full((2, 1), 0.25)]
    same = [np.zeros(2, dtype=np.int64), np.zeros(2, dtype=np.int64)]
    laws = [np.array([[0.5, 0.5]]), np.array([[1.0, 0.0], [0.0, 1.0]])]
    sups = [law > 0 for law in laws]
    values = structured.team_values(structured.team_structure(full, same), laws, sups)
    assert values["strong"] == values["strong_avg"] == values["weak"] == 1.0


def test_structure_refuses_wide_windows_and_bad_input(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(5)
    tables, segments, laws, supports = _random_team(rng, [3, 3, 3], 7, 3)
    monkeypatch.setattr(structured, "MAX_WINDOW_STATES", 20)
    with pytest.raises(ParameterError, match=r"27 states, over the limit of 20"):
        structured.team_structure(tables, segments)
    monkeypatch.undo()
    with pytest.raises(ParameterError, match=r"tables\[1\] must hold ppd values"):
        structured.team_structure([tables[0], tables[1] + 2.0, tables[2]], segments)
    with pytest.raises(ParameterError, match=r"segments\[0\] must give a segment"):
        structured.team_structure(tables, [segments[0] + 50, *segments[1:]])
    structure = structured.team_structure(tables, segments)
    with pytest.raises(ParameterError, match=r"laws\[0\] must be probability laws"):
        structured.team_values(structure, [2 * laws[0], *laws[1:]], supports)
    with pytest.raises(ParameterError, match="objectives must be among"):
        structured.team_values(structure, laws, supports, ["patient"])
    with pytest.raises(ParameterError, match=r"have 1155 phases in common") as err:
        structured.check_phases([3, 5, 7, 11])
    assert err.value.parameter == "policies"


# ----------------------------------------------------------------------------- small teams
def _policies(rng: np.random.Generator, territories: Sequence[tuple[int, int]],
              certain: float) -> list[np.ndarray]:
    """Random straight-probabilities; a share ``certain`` of them 0 or 1."""
    out = []
    for a, b in territories:
        p = rng.uniform(0.1, 0.9, (b - a + 1, 2))
        pick = rng.random(p.shape) < certain
        p[pick] = rng.integers(0, 2, p.shape)[pick]
        out.append(p)
    return out


def _start(rng: np.random.Generator, territories: Sequence[tuple[int, int]], tau: int
           ) -> list[tuple[int, int, int]]:
    return [(int(rng.integers(b - a + 1)), int(rng.integers(2)), int(rng.integers(max(tau, 1))))
            for a, b in territories]


#: the oracle's cases (overlap, sensing ahead and behind, a gap, unequal territories)
ORACLE_CASES = [
    (5, [(0, 2), (2, 4)], 1, 4, {0: 0.8}),
    (5, [(0, 3), (1, 4)], 0, 3, {0: 0.7, 1: 0.4}),
    pytest.param((5, [(0, 1), (2, 4)], 2, 3, {-1: 0.3, 0: 0.9, 1: 0.5}),
                 marks=pytest.mark.slow),  # 6 s of oracle
    (4, [(0, 1), (2, 3)], 2, 3, {-1: 0.3, 0: 0.9, 1: 0.5}),
    (5, [(0, 1), (1, 2), (2, 4)], 0, 3, {0: 0.6, -1: 0.3}),
    (6, [(0, 1), (4, 5)], 0, 4, {-1: 0.5, 0: 1.0}),
]


@pytest.mark.parametrize("certain", [0.0, 0.4])
@pytest.mark.parametrize("case", ORACLE_CASES)
def test_structured_values_match_the_enumeration_oracle(case: tuple, certain: float) -> None:
    """Straight-probabilities strictly inside (0, 1), and with 40% of them 0 or 1."""
    n, territories, tau, t, profile = case
    model = FenceModel(n, len(territories), tau, t, territories=tuple(territories),
                       sensing=profile, coupling="independent")
    rng = np.random.default_rng(n * 10 + tau + int(10 * certain))
    policies = _policies(rng, territories, certain)
    start = _start(rng, territories, tau)
    expected = oracle_values(n, territories, tau, t, profile, "independent", policies, start)
    pols = team_policies(model, policies)
    for objective in OBJECTIVES:
        got = _team_value(model, pols, objective, tuple(start), fast=True,  # type: ignore[arg-type]
                          method="structured")
        assert abs(got - expected[objective]) <= AGREE, (objective, got, expected)


#: more small teams against analytic.team's joint chain (itself checked against the oracle)
ENUMERATION_CASES = [
    (8, [(0, 4), (3, 7)], {0: 0.9, 1: 0.5}),              # overlap 2, sensing ahead
    (8, [(0, 2), (2, 4), (4, 7)], {-1: 0.4, 0: 0.8}),     # unequal, sensing behind
    (6, [(0, 2), (0, 2), (3, 5)], {0: 0.7, 2: 0.3}),      # two robots on one territory
    (9, [(0, 1), (3, 5), (6, 8)], {-2: 0.2, 0: 1.0, 1: 0.6}),  # a gap, sensing both ways
    (7, [(0, 6), (2, 4)], {0: 0.6, 1: 0.3}),              # nested territories
    (6, [(0, 2), (3, 5)], {0: 0.9}),                      # the paper's sections: width 0
    (9, [(0, 2), (3, 5), (6, 8)], {0: 0.8}),              # width 0 with a middle robot
]


@pytest.mark.parametrize("tau", [0, 1, 2])
@pytest.mark.parametrize("case", ENUMERATION_CASES)
def test_structured_values_match_the_joint_chain(case: tuple, tau: int) -> None:
    n, territories, profile = case
    model = FenceModel(n, len(territories), tau, 5, territories=tuple(territories),
                       sensing=profile, coupling="independent")
    rng = np.random.default_rng(len(territories) * 7 + tau + n)
    for certain in (0.0, 0.3, 1.0):
        pols = team_policies(model, _policies(rng, territories, certain))
        start = tuple(_start(rng, territories, tau))
        for objective in OBJECTIVES:
            got = _team_value(model, pols, objective, start, fast=True,  # type: ignore[arg-type]
                              method="structured")
            joint = _team_value(model, pols, objective, start, fast=True,  # type: ignore[arg-type]
                                method="enumeration")
            assert abs(got - joint) <= AGREE, (objective, certain, got, joint)


def test_team_value_uses_the_structure_and_falls_back() -> None:
    """Deterministic sweeps on territories of lengths 3, 4, 5: periods 6, 8, 10 (120 phases)
    by structure; lengths 7, 11, 13, 17 give 34034 phases: refused by structure, so
    team_value takes the joint chain (272272 states), and a refusal of both names both."""
    model = FenceModel(12, 3, 1, 4, territories=((0, 2), (3, 6), (7, 11)),
                       sensing={0: 0.9, 1: 0.4}, coupling="independent")
    sweeps = [np.ones((d, 2)) for d in model.territory_lengths]
    pols = team_policies(model, sweeps)
    start = ((0, 0, 0),) * 3
    for objective in OBJECTIVES:
        assert abs(_team_value(model, pols, objective, start, True, method="structured")  # type: ignore[arg-type]
                   - _team_value(model, pols, objective, start, True,  # type: ignore[arg-type]
                                 method="enumeration")) <= AGREE
    coverage = team_average_ppd(model, sweeps)
    assert abs(float(coverage.min()) - team_value(model, sweeps, "blind")) <= 1e-15
    long = FenceModel(48, 4, 1, 3, territories=((0, 6), (7, 17), (18, 30), (31, 47)),
                      coupling="independent")
    long_sweeps = [np.ones((d, 2)) for d in long.territory_lengths]
    with pytest.raises(ParameterError, match="34034 phases"):
        _team_value(long, team_policies(long, long_sweeps), "weak", ((0, 0, 0),) * 4, True,
                    method="structured")
    assert 0.0 <= team_value(long, long_sweeps, "blind") <= 1.0  # by the joint chains
    lengths = (7, 11, 13, 17, 19)
    firsts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    huge = FenceModel(int(sum(lengths)), 5, 1, 3, coupling="independent",
                      territories=tuple((int(a), int(a) + d - 1)
                                        for a, d in zip(firsts, lengths, strict=True)))
    with pytest.raises(ParameterError, match=r"joint chain of 5 robots.*by structure.*phases"):
        team_value(huge, [np.ones((d, 2)) for d in lengths], "strong_avg")
    with pytest.raises(ParameterError, match="patient") as err:
        team_value(model, 0.5, "patient")
    assert err.value.parameter == "objective"


# ----------------------------------------------------------------------------- a large team
def _sample_states(model: FenceModel, policies: list[np.ndarray], chains: int, burn_in: int,
                   samples: int, seed: int) -> np.ndarray:
    """Joint states (chains, samples, k, 3) of independent patrols stepped by the batch
    simulator's own rule (fence_env.team_batch), every robot starting at (0, 0, 0)."""
    tables = team_tables(model, policies)
    k = model.num_robots
    out = np.zeros((chains, samples, k, 3), dtype=np.int64)
    for i, rng in enumerate(stream_seeds(seed, 9, list(range(chains)))):
        pos, h, c = (np.zeros(k, dtype=np.int64) for _ in range(3))
        for step in range(burn_in + samples):
            rng = np.uint64(_team_step(pos, h, c, tables.p_eff, tables.straight_pos,
                                       tables.turn_pos, tables.span, model.tau, False, rng))
            if step >= burn_in:
                out[i, step - burn_in] = np.stack([pos, h, c], axis=1)
    return out


def test_large_team_matches_monte_carlo() -> None:
    """k = 8 robots, N = 40, overlap 1, sensing one segment ahead: the joint chain has
    up to 1.08e9 states, so only Monte Carlo can check the structured values.

    The batch simulator steps 64 independent patrols (fixed seed), and the exact ppd of
    every joint state it visits after a burn-in is averaged: the detection probability of
    an intruder given the state is that ppd, so averaging it instead of drawing the detection
    (Rao-Blackwell) estimates the same long-run values with less noise. Samples of one patrol
    are correlated, patrols are independent, so the standard error comes from the spread of
    the 64 patrols' means; 5.5 standard errors leave a chance below 1e-7 of a false alarm
    per comparison for a normal mean, and a wrong law or transfer would be off by far more.
    The per-state ppd itself is checked against the simulator's own detection counts.
    """
    model = FenceModel(40, 8, 1, 8, overlap=1, sensing={0: 0.9, 1: 0.5},
                       coupling="independent")
    rng = np.random.default_rng(2)
    policies = [rng.uniform(0.2, 0.8, (b - a + 1, 2)) for a, b in model.territories]
    with pytest.raises(ParameterError, match="joint chain"):
        _team_value(model, team_policies(model, policies), "strong_avg",
                    ((0, 0, 0),) * 8, True, method="enumeration")
    exact = {objective: team_value(model, policies, objective) for objective in OBJECTIVES}
    coverage = team_average_ppd(model, policies)
    states = _sample_states(model, policies, chains=64, burn_in=100, samples=300, seed=3)
    chains, samples, k, _ = states.shape
    robots = _robot_chains(model, team_policies(model, policies))
    m = max(model.tau, 1)
    miss = np.ones((chains, samples, model.num_segments))
    occupied = np.zeros((chains, samples, model.num_segments), dtype=bool)
    for r in range(k):
        flat = (states[:, :, r, 0] * 2 + states[:, :, r, 1]) * m + states[:, :, r, 2]
        miss *= 1.0 - robots[r].table[flat]
        seg = model.territories[r][0] + states[:, :, r, 0]
        np.put_along_axis(occupied, seg[..., None], True, axis=2)
    ppd = 1.0 - miss
    strong = np.where(occupied, np.inf, ppd).min(axis=2)
    weak = np.where(occupied, 0.0, ppd).sum(axis=2) / (~occupied).sum(axis=2)
    for objective, per_state in (("strong_avg", strong), ("weak", weak)):
        means = per_state.mean(axis=1)
        se = means.std(ddof=1) / np.sqrt(chains)
        assert abs(means.mean() - exact[objective]) <= 5.5 * se, (objective, means.mean(), se)
    means = ppd.mean(axis=1)                        # (chains, N)
    se = means.std(axis=0, ddof=1) / np.sqrt(chains)
    assert np.all(np.abs(means.mean(axis=0) - coverage) <= 5.5 * se + 1e-12)
    assert exact["blind"] == pytest.approx(float(coverage.min()), abs=1e-15)
    # every visited state after the burn-in is recurrent: none is below the strong value,
    # and the least visited one is close to it
    assert strong.min() >= exact["strong"] - 1e-12
    assert strong.min() <= exact["strong"] + 0.01
    assert exact["strong"] > 0.0
    # the one-robot tables the sampler used are the analytic ones
    np.testing.assert_array_equal(robots[3].table, robot_ppd_table(model, 3, policies[3]))
    # and the ppd of a visited joint state is what the batch simulator's own detections give
    # (binomial counts: standard error sqrt(ppd (1 - ppd) / n), 5.5 of them as above)
    picked = states[::16, 150]                       # (4, k, 3): one state of every 16th patrol
    patrols = 4000
    counts = team_estimate_ppd(model, policies, picked, patrols, seed=5)
    exact_ppd = ppd[::16, 150]
    se = np.sqrt(exact_ppd * (1.0 - exact_ppd) / patrols)
    assert np.all(np.abs(counts / patrols - exact_ppd) <= 5.5 * se + 1e-12)


# ----------------------------------------------------------------------------- the optimiser
def _large_fence(k: int = 6) -> FenceModel:
    """Independent robots whose joint chain is over analytic.team_optimize's limit."""
    return FenceModel(4 * k, k, 1, 6, overlap=1, sensing={0: 0.9, 1: 0.5},
                      coupling="independent")


def test_relaxation_is_the_exact_value_with_its_gradient() -> None:
    """The optimiser's differentiable objective (analytic.team_optimize) by structure: weak is
    the exact value and its autograd gradient the finite difference of it; blind and
    strong_avg are within their softening (a soft minimum at temperature T is at most
    T log(count) below the minimum; the layer-cake sum on G levels is within v_max / G)."""
    import torch

    from analytic import team_optimize as to

    model = _large_fence()
    assert to._needs_structure(to.team_layout(model))
    rng = np.random.default_rng(4)
    policies = [rng.uniform(0.2, 0.8, (b - a + 1, 2)) for a, b in model.territories]
    start = ((0, 0, 0),) * model.num_robots
    layout = to.team_layout(model)
    for objective, tolerance in (("weak", 1e-12), ("blind", 1e-4 * np.log(24) + 1e-12),
                                 ("strong_avg", 1.0 / to.STRUCTURED_LEVELS)):
        relaxation = to._StructuredRelaxation(model, layout, objective, start)  # type: ignore[arg-type]
        theta = [torch.tensor(np.log(p / (1 - p)), requires_grad=True) for p in policies]
        value = relaxation.value(theta, 1e-4)
        exact = team_value(model, policies, objective)
        assert abs(float(value.detach()) - exact) <= tolerance, (objective, float(value), exact)
        if objective == "weak":
            value.backward()
            grad = theta[2].grad.numpy()  # type: ignore[union-attr]
            step = 1e-6
            moved = [t.detach().clone() for t in theta]
            moved[2][1, 0] += step
            slope = (float(relaxation.value(moved, 1e-4)) - float(value.detach())) / step
            assert grad[1, 0] != 0.0
            assert abs(grad[1, 0] - slope) <= 1e-6 * max(1.0, abs(slope)) + 1e-8


def test_joint_chain_value_and_coverage_go_by_structure() -> None:
    # the deprecated aliases are team_value / team_average_ppd, which go by structure; the
    # optimisers' own joint-chain computation refuses this size rather than hand over
    from analytic import team_optimize as to

    model = _large_fence()
    policies = [np.full((b - a + 1, 2), 0.6) for a, b in model.territories]
    for objective in OBJECTIVES:
        with pytest.warns(DeprecationWarning):
            assert to.joint_chain_value(model, policies, objective) == \
                team_value(model, policies, objective)
    with pytest.warns(DeprecationWarning):
        np.testing.assert_array_equal(to.team_coverage(model, policies),
                                      team_average_ppd(model, policies))
    with pytest.raises(ParameterError, match="by structure"):
        to._joint_chain_value(model, policies, "strong")


@pytest.mark.slow
@pytest.mark.parametrize("objective", OBJECTIVES)
def test_team_optimiser_by_structure(objective: str) -> None:
    """optimize_team_policy on six independent robots (no joint chain): its value is the exact
    value of its policies, and it is no worse than FindP per robot and the sweep."""
    from analytic import team_optimize as to

    model = _large_fence()
    result = to.optimize_team_policy(model, objective, restarts=2, iterations=30)
    assert result.value == team_value(model, list(result.policies), objective)
    assert result.value >= result.find_p.value
    sweep = [np.ones((d, 2)) for d in model.territory_lengths]
    assert result.value >= team_value(model, sweep, objective)
    constants = result.find_p.policies(model.territory_lengths)
    assert result.find_p.value == team_value(model, list(constants), objective)


@pytest.mark.parametrize("case", ENUMERATION_CASES[:3])
def test_fence_curves_by_structure_match_the_joint_chain(case: tuple) -> None:
    """team_fence_ppd's average and worst ppd along the fence, by structure against the
    joint chain of analytic.team_optimize (forced by calling its private evaluator)."""
    from analytic import team_optimize as to

    n, territories, profile = case
    model = FenceModel(n, len(territories), 1, 5, territories=tuple(territories),
                       sensing=profile, coupling="independent")
    rng = np.random.default_rng(n)
    for certain in (0.0, 0.3):
        policies = _policies(rng, territories, certain)
        start = tuple(_start(rng, territories, 1))
        layout = to.team_layout(model)
        joint = to._joint(layout, start)
        prob = to._outcome_probabilities(to._straight_of(joint, policies), joint.in_g,
                                         "independent")
        reachable, closed, freq = to._closed_frequencies(joint, prob)
        ppd = to._ppd(joint, prob, reachable)
        curves = to._structured_fence_ppd(model, policies, start)
        np.testing.assert_allclose(curves["average"], freq @ ppd, rtol=0, atol=AGREE)
        np.testing.assert_allclose(curves["worst"], ppd[closed].min(axis=0), rtol=0,
                                   atol=AGREE)


def test_work_estimates_name_the_structured_path() -> None:
    """joint_work (the partition command's estimate): no joint work for a team optimised by
    structure; the whole fence for every robot (a window of all robots) stays on the joint
    chain and is reported by its size."""
    from analytic import team_optimize as to

    model = _large_fence()
    states, work = to.joint_work(model)
    assert work == 0 and states == math.prod(2 * d for d in model.territory_lengths)
    whole = FenceModel(24, 6, 1, 6, territories=((0, 23),) * 6, coupling="independent")
    assert not to._needs_structure(to.team_layout(whole))
    assert to.joint_work(whole)[1] > to.MAX_JOINT_WORK


def test_team_values_at_once_equal_one_call_each() -> None:
    """team_values builds the structure once; every value is team_value's (both couplings)."""
    for coupling in ("independent", "coordinated"):
        model = FenceModel(8, 2, 1, 5, territories=((0, 4), (3, 7)), sensing={0: 0.9, 1: 0.5},
                           coupling=coupling)  # type: ignore[arg-type]
        rng = np.random.default_rng(6)
        policies = [rng.uniform(0.2, 0.8, (5, 2)) for _ in range(2)]
        values = team_values(model, policies)
        assert set(values) == set(OBJECTIVES)
        for objective in OBJECTIVES:
            assert values[objective] == team_value(model, policies, objective)
    with pytest.raises(ParameterError, match="not available for teams") as err:
        team_values(model, policies, ["weak", "patient"])
    assert err.value.parameter == "objectives"


def test_patient_bounds_hold_the_one_section_value() -> None:
    """On the paper's layout with a shared draw the team is one section, whose patient value
    analytic.objectives computes exactly: the team's bounds hold it, and are tight at H = 0."""
    from analytic.objectives import policy_value

    model = FenceModel(10, 2, 1, 6, 0.9)
    policy = np.random.default_rng(3).uniform(0.2, 0.8, (5, 2))
    for patience in (0, 2, 8):
        bounds = team_patient_bounds(model, policy, patience)
        exact = policy_value(5, 6, 1, 0.9, policy, "patient", patience=patience)
        assert bounds["lower"] - 1e-12 <= exact <= bounds["upper"] + 1e-12
        assert bounds["exact"] == (patience == 0)
    assert abs(team_patient_bounds(model, policy, 0)["upper"]
               - policy_value(5, 6, 1, 0.9, policy, "patient", patience=0)) <= 1e-12
    large = _large_fence()
    bounds = team_patient_bounds(large, 0.5, 3)
    assert bounds["lower"] < bounds["upper"]
    with pytest.raises(ParameterError, match="patience"):
        team_patient_bounds(large, 0.5, -1)
