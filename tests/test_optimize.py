"""Tests of analytic.optimize: FindP, the table OpP and per-state policy optimisation.

References built here, independent of the optimiser: an oracle for the objective of a constant
policy from ppd_table and the left null vector of analytic.model.transition_matrix, fine grids
over p, and brute force over a coarse per-state grid.
"""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

from analytic._batched import _batched_ppd, _chain, _constant_frequencies, _lipschitz, _problem
from analytic._exact_batch import _exact_values
from analytic.errors import ParameterError
from analytic.model import transition_matrix
from analytic.objectives import OBJECTIVES, long_run_frequencies, policy_value
from analytic.optimize import best_optimized_policy, find_p, opp_table, optimize_policy
from analytic.ppd import ppd_table

EXACT = 1e-12


def interior_oracle(d: int, t: int, tau: int, p_d: float, topology: str, ps: np.ndarray,
                    start: tuple[int, int, int] | None) -> dict[str, np.ndarray]:
    """Objective of constant policies p in (0, 1), where every state is recurrent.

    ppd from ppd_table, frequencies from the left null vector of transition_matrix (one
    normalisation row replacing a balance equation), values as min / mean over j != pos.
    """
    tables = np.stack([ppd_table(d, t, tau, p_d, float(p), topology) for p in ps])
    own = np.eye(d, dtype=bool)[None, :, None, None, :]  # [., pos, ., ., j]
    if d > 1:
        strong = np.where(own, np.inf, tables).min(axis=4)
        weak = np.where(own, 0.0, tables).sum(axis=4) / (d - 1)
    else:
        strong = weak = np.ones(tables.shape[:4])
    n = 2 * d * max(tau, 1)
    systems = np.stack([transition_matrix(d, tau, float(p), topology).T - np.eye(n)
                        for p in ps])
    systems[:, -1, :] = 1.0
    rhs = np.zeros((ps.size, n, 1))
    rhs[:, -1, 0] = 1.0
    freq = np.linalg.solve(systems, rhs)[:, :, 0].reshape(strong.shape)
    # blind: least long-run average ppd over all segments (no occupancy rule)
    blind = np.einsum("bphc,bphcj->bj", freq, tables).min(axis=1)
    if start is not None:
        at = (slice(None), *start)
        return {"strong": strong[at], "strong_avg": strong[at], "weak": weak[at],
                "blind": blind}
    # recurrent: positive frequency (with free turns the inward ends of a line are transient)
    recurrent = freq > 1e-14
    return {"strong": np.where(recurrent, strong, np.inf).reshape(ps.size, -1).min(axis=1),
            "strong_avg": np.sum(freq * strong, axis=(1, 2, 3)),
            "weak": np.sum(freq * weak, axis=(1, 2, 3)), "blind": blind}


def check_find_p_against_grids(d: int, t: int, tau: int, p_d: float, topology: str,
                               start: tuple[int, int, int] | None) -> None:
    grid = np.linspace(0.0, 1.0, 10001)[1:-1]  # step 1e-4
    values = interior_oracle(d, t, tau, p_d, topology, grid, start)
    for objective in OBJECTIVES:
        p_best, v_best = find_p(d, t, tau, p_d, objective, topology, start)
        ends = [policy_value(d, t, tau, p_d, x, objective, topology, start) for x in (0.0, 1.0)]
        assert v_best >= max(float(values[objective].max()), *ends) - EXACT
        assert v_best == pytest.approx(
            policy_value(d, t, tau, p_d, p_best, objective, topology, start), abs=EXACT)
        if not 0.0 < p_best < 1.0:
            continue
        # Dense local grid (step 2e-8) around the answer: nothing better, and its own best
        # point lies within 1e-6 of p_best unless the function is flat in between.
        local = np.clip(p_best + np.linspace(-1e-5, 1e-5, 1001), 1e-15, 1.0 - 1e-15)
        local_values = interior_oracle(d, t, tau, p_d, topology, local, start)[objective]
        assert v_best >= float(local_values.max()) - EXACT
        q = float(local[int(np.argmax(local_values))])
        if abs(q - p_best) > 1e-6:
            between = (local >= min(q, p_best)) & (local <= max(q, p_best))
            assert float(np.ptp(local_values[between])) < 1e-10


# ----------------------------------------------------------------------------- find_p
def test_find_p_model_md_strong_fact() -> None:
    p_best, value = find_p(5, 8, 1, 1.0, "strong")
    assert value == pytest.approx(0.378, abs=1e-3)
    assert 0.0 < p_best < 1.0
    assert policy_value(5, 8, 1, 1.0, 1.0, "strong") == pytest.approx(0.0, abs=EXACT)


def test_find_p_model_md_d5_t8_against_grids() -> None:
    check_find_p_against_grids(5, 8, 1, 1.0, "line", None)


def test_weak_sweep_beats_every_constant_p_below_one() -> None:
    p_best, value = find_p(5, 8, 1, 1.0, "weak")
    assert p_best == 1.0
    assert value == pytest.approx(0.95, abs=EXACT)
    ps = np.concatenate([np.linspace(0.0, 0.999, 1000), 1.0 - np.logspace(-3, -9, 13)])
    weak = [policy_value(5, 8, 1, 1.0, float(p), "weak") for p in ps]
    assert max(weak) < 0.95


@pytest.mark.parametrize("case", range(6))
def test_find_p_against_fine_grid_on_random_cases(case: int) -> None:
    rng = np.random.default_rng(100 + case)
    d = int(rng.integers(2, 5))
    t = int(rng.integers(3, 8))
    tau = int(rng.integers(1, 3)) if case < 4 else 0  # cases 4, 5: free turns
    p_d = float(rng.choice([1.0, 0.6]))
    topology = ("line", "ring")[case % 2]
    start = None if case % 4 < 2 else (int(rng.integers(0, d)), int(rng.integers(0, 2)), 0)
    check_find_p_against_grids(d, t, tau, p_d, topology, start)


def test_find_p_end_points_are_exact() -> None:
    # tau = 2, p = 1 makes the interior mid-turn states transient: the sweep's strong value
    # jumps above the limit of the interior formula, and find_p must see it.
    p_best, value = find_p(5, 10, 2, 1.0, "strong")
    assert value >= policy_value(5, 10, 2, 1.0, 1.0, "strong") - EXACT
    near_one = interior_oracle(5, 10, 2, 1.0, "line", np.asarray([1.0 - 1e-9]), None)
    assert policy_value(5, 10, 2, 1.0, 1.0, "strong") > near_one["strong"][0] + 0.1
    assert p_best == 1.0


def test_lipschitz_bound_holds() -> None:
    # The certificate: on every cell, |f(b) - f(a)| <= L(cell) * (b - a).
    for d, t, tau, objective, start in [(4, 7, 2, "strong_avg", None), (5, 8, 1, "strong", None),
                                        (3, 6, 3, "weak", None), (4, 9, 1, "weak", (1, 0, 0)),
                                        (4, 7, 2, "blind", None), (5, 8, 0, "weak", None),
                                        (5, 8, 0, "blind", None)]:
        problem = _problem(d, t, tau, 0.8, objective, "line", start)
        chain = _chain(d, tau, "line")
        edges = np.linspace(0.0, 1.0, 4001)[1:-1]
        values = interior_oracle(d, t, tau, 0.8, "line", edges, start)[objective]
        slopes = np.abs(np.diff(values)) / np.diff(edges)
        bound = _lipschitz(problem, chain, edges[:-1], edges[1:])
        assert np.all(slopes <= bound * (1.0 + 1e-9) + 1e-9)


def test_constant_frequencies_closed_form() -> None:
    for tau, topology in [(1, "line"), (3, "line"), (2, "ring"), (0, "line"), (0, "ring")]:
        chain = _chain(5, tau, topology)
        ps = np.asarray([0.1, 0.5, 0.93])
        closed = _constant_frequencies(chain, ps)
        for p, row in zip(ps, closed, strict=True):
            exact = long_run_frequencies(5, tau, float(p), topology).ravel()
            np.testing.assert_allclose(row, exact, atol=1e-12)


# ----------------------------------------------------------------------------- opp_table
def test_opp_table_entries_and_mirror_symmetry() -> None:
    d, t = 5, 6
    for objective in ("strong", "weak"):
        best_p, value = opp_table(d, t, 1, 0.9, objective)
        assert best_p.shape == value.shape == (d, 2)
        for pos in range(d):
            # heading 1 at pos is the mirror image of heading 0 at d - 1 - pos
            assert value[pos, 1] == pytest.approx(value[d - 1 - pos, 0], abs=EXACT)
            assert best_p[pos, 1] == pytest.approx(best_p[d - 1 - pos, 0], abs=1e-6)
        for pos, h in [(1, 0), (3, 1)]:
            p_single, v_single = find_p(d, t, 1, 0.9, objective, start=(pos, h, 0))
            assert (best_p[pos, h], value[pos, h]) == (p_single, v_single)
            grid = np.linspace(0.0, 1.0, 2001)
            at_state = [policy_value(d, t, 1, 0.9, float(p), objective, start=(pos, h, 0))
                        for p in grid]
            assert value[pos, h] >= max(at_state) - EXACT


# ----------------------------------------------------------------------------- engines
def test_batched_engine_matches_ppd_table() -> None:
    rng = np.random.default_rng(7)
    for d, t, tau, topology in [(5, 8, 1, "line"), (4, 6, 3, "ring"), (1, 4, 2, "line"),
                                (5, 8, 0, "line"), (4, 7, 0, "ring"), (30, 12, 0, "line")]:
        policies = rng.random((3, d, 2))
        problem = _problem(d, t, tau, 0.7, "strong", topology, None)
        batched = _batched_ppd(problem.model, _chain(d, tau, topology), policies)
        for b in range(3):
            np.testing.assert_allclose(batched[b].reshape(d, 2, max(tau, 1), d),
                                       ppd_table(d, t, tau, 0.7, policies[b], topology),
                                       atol=1e-14)


def test_exact_batches_match_policy_value() -> None:
    rng = np.random.default_rng(8)
    for d, tau, topology in [(4, 1, "line"), (3, 2, "line"), (4, 2, "ring"), (4, 0, "line"),
                             (3, 0, "ring")]:
        policies = rng.choice([0.0, 0.4, 1.0], size=(12, d, 2))
        policies[0] = rng.random((d, 2))
        for objective in OBJECTIVES:
            problem = _problem(d, 6, tau, 0.8, objective, topology, None)
            batched = _exact_values(problem, _chain(d, tau, topology), policies)
            exact = [policy_value(d, 6, tau, 0.8, x, objective, topology) for x in policies]
            np.testing.assert_allclose(batched, exact, atol=1e-11)


def test_exact_batches_with_two_closed_classes() -> None:
    # Ring of 4 that always turns at positions 1 and 3: from (0, 0, 0) the patrol ends up
    # trapped at 1 or at 3, which takes the batched engine's general (Cesàro) path.
    policies = np.full((3, 4, 2), 0.5)
    policies[:, [1, 3], :] = 0.0
    policies[1, 0, :] = [0.2, 0.9]
    policies[2, 0, :] = [0.7, 0.1]
    for objective in OBJECTIVES:
        problem = _problem(4, 5, 1, 0.8, objective, "ring", None)
        batched = _exact_values(problem, _chain(4, 1, "ring"), policies)
        exact = [policy_value(4, 5, 1, 0.8, x, objective, "ring") for x in policies]
        np.testing.assert_allclose(batched, exact, atol=1e-12)


# ----------------------------------------------------------------------------- optimize_policy
def test_optimize_policy_finds_the_model_md_improvement() -> None:
    result = optimize_policy(5, 8, 1, 1.0, "strong", seed=0)
    assert result.straight.shape == (5, 2)
    assert result.find_p_value == pytest.approx(0.378, abs=1e-3)
    assert result.value >= 0.5 - 1e-12  # docs/model.md: per-state policies reach at least 0.5
    assert result.value == policy_value(5, 8, 1, 1.0, result.straight, "strong")
    assert result.improvement > 0.1


def test_optimize_policy_is_reproducible_and_never_below_find_p() -> None:
    first = optimize_policy(3, 5, 2, 0.8, "strong_avg", seed=3, restarts=4, iterations=60)
    second = optimize_policy(3, 5, 2, 0.8, "strong_avg", seed=3, restarts=4, iterations=60)
    np.testing.assert_array_equal(first.straight, second.straight)
    assert first.value == second.value
    assert first.value >= first.find_p_value
    assert first.objective == "strong_avg"


def coarse_brute_force(d: int, t: int, tau: int, p_d: float, topology: str, objective: str,
                       start: tuple[int, int, int] | None) -> float:
    """Max over {0, .25, .5, .75, 1} for every choice (forced-turn entries don't matter)."""
    choices = [(pos, h) for pos in range(d) for h in range(2)
               if topology == "ring" or not ((pos == d - 1 and h == 0) or (pos == 0 and h == 1))]
    best = -1.0
    for combo in itertools.product([0.0, 0.25, 0.5, 0.75, 1.0], repeat=len(choices)):
        policy = np.zeros((d, 2))
        for (pos, h), value in zip(choices, combo, strict=True):
            policy[pos, h] = value
        best = max(best, policy_value(d, t, tau, p_d, policy, objective, topology, start))
    return best


@pytest.mark.parametrize(("d", "t", "tau", "p_d", "topology", "start"), [
    (3, 5, 1, 1.0, "line", None),
    (2, 5, 2, 0.7, "ring", None),
    (3, 4, 1, 0.8, "line", (1, 0, 0)),
])
def test_optimize_policy_beats_coarse_brute_force(d: int, t: int, tau: int, p_d: float,
                                                  topology: str,
                                                  start: tuple[int, int, int] | None) -> None:
    for objective in OBJECTIVES:
        brute = coarse_brute_force(d, t, tau, p_d, topology, objective, start)
        result = optimize_policy(d, t, tau, p_d, objective, topology, start, restarts=8,
                                 iterations=150)
        assert result.value >= brute - 1e-9
        assert result.value >= result.find_p_value


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(("name", "value"), [
    ("d", 0), ("t", 0), ("t", 1.5), ("tau", -1), ("p_d", 0.0), ("p_d", 2.0),
    ("p_d", float("nan")), ("objective", "mean"), ("topology", "tree"),
    ("start", (9, 0, 0)), ("start", (0, 0, 3)),
])
def test_bad_input_raises_value_error(name: str, value: object) -> None:
    args: dict[str, object] = {"d": 4, "t": 5, "tau": 1, "p_d": 0.9, "objective": "strong",
                               "topology": "line"}
    args[name] = value
    with pytest.raises(ValueError, match=name):
        find_p(**args)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=name):
        optimize_policy(**args)  # type: ignore[arg-type]
    if name != "start":
        with pytest.raises(ValueError, match=name):
            opp_table(**args)  # type: ignore[arg-type]


@pytest.mark.parametrize(("name", "value"), [("seed", -1), ("restarts", 1), ("iterations", 0),
                                             ("polish_sweeps", -1), ("seed", 1.5)])
def test_optimize_policy_rejects_bad_options(name: str, value: object) -> None:
    with pytest.raises(ValueError, match=name):
        optimize_policy(4, 5, **{name: value})  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- slow
@pytest.mark.slow
@pytest.mark.parametrize("objective", OBJECTIVES)
def test_default_model_optimises_quickly(objective: str) -> None:
    started = time.process_time()
    result = optimize_policy(8, 12, 1, 0.9, objective)
    assert time.process_time() - started < 30.0
    assert result.value >= result.find_p_value
    assert result.value == policy_value(8, 12, 1, 0.9, result.straight, objective)


def test_figure_4_per_location_weak_needs_a_per_state_policy() -> None:
    # The paper's Figure 4 (d = t = 5, robot at pos 3 heading +1): the best constant p is the
    # sweep (mean ppd over the unoccupied segments rises on [0, 1], value 0.5 at p = 1), while
    # turning once reaches segments 2, 1, 0: 3 of the 4 unoccupied ones, the most possible in
    # 5 steps, since segment 4 lies the other way.
    p, value = find_p(5, 5, 1, 1.0, "weak", start=(3, 0, 0))
    assert (p, value) == (pytest.approx(1.0, abs=1e-6), pytest.approx(0.5, abs=1e-12))
    best = optimize_policy(5, 5, 1, 1.0, "weak", start=(3, 0, 0), seed=0)
    assert best.value == pytest.approx(0.75, abs=1e-12)
    assert best.straight[3, 0] == 0.0  # it turns at the start state


# ----------------------------------------------------------------------------- tau = 0, blind
def test_torch_recursion_equals_the_batched_one() -> None:
    """One ppd recursion: the relaxation's torch version against the numpy batched engine (and
    so against ppd_table) on random cases, free turns included."""
    import torch

    from analytic._relaxation import _TorchObjective

    rng = np.random.default_rng(17)
    for d, t, tau, topology in [(4, 6, 1, "line"), (5, 7, 0, "line"), (4, 5, 2, "ring"),
                                (3, 9, 0, "ring")]:
        policies = rng.random((4, d, 2))
        problem = _problem(d, t, tau, 0.65, "weak", topology, None)
        chain = _chain(d, tau, topology)
        engine = _TorchObjective(problem, chain)
        p = engine.straight_probabilities(torch.as_tensor(policies))
        np.testing.assert_allclose(engine.ppd_of(p).numpy(),
                                   _batched_ppd(problem.model, chain, policies),
                                   rtol=0, atol=1e-14)


def test_blind_optimum_respects_the_game_value() -> None:
    """docs/model.md: no per-state policy beats V. d = 8, t = 5, tau = 0, p_d = 1: the sweep has
    5/14 and V = 5/12; the default model's sweep already reaches V = 0.793125."""
    _, value = find_p(8, 5, 0, 1.0, "blind")
    assert value >= 5 / 14 - EXACT
    result = optimize_policy(8, 5, 0, 1.0, "blind", restarts=4, iterations=60)
    assert 5 / 14 - EXACT <= result.value <= 5 / 12 + 1e-9
    assert result.value == pytest.approx(policy_value(8, 5, 0, 1.0, result.straight, "blind"),
                                         abs=EXACT)
    assert result.straight[0, 0] == 1.0 and result.straight[7, 1] == 1.0  # inward ends
    _, default_value = find_p(8, 12, 1, 0.9, "blind")
    assert default_value == pytest.approx(0.793125, abs=1e-12)


@pytest.mark.parametrize("objective", ["strong_avg", "weak"])
def test_free_turns_optimize_never_below_find_p(objective: str) -> None:
    result = optimize_policy(5, 6, 0, 0.8, objective, restarts=4, iterations=60)
    assert result.value >= result.find_p_value - EXACT
    assert result.value == pytest.approx(
        policy_value(5, 6, 0, 0.8, result.straight, objective), abs=EXACT)


def test_flat_zero_certificate_agrees_with_values() -> None:
    """The reachability certificate of a strong value that is 0 on (0, 1) holds exactly when the
    interior values are 0 on a grid (both topologies, free turns included)."""
    from analytic._batched import _interior_constant_values, _interior_strong_is_zero

    grid = np.linspace(0.01, 0.99, 25)
    for d, t, tau, topology, start in [(6, 5, 1, "line", None), (6, 6, 1, "line", None),
                                       (5, 8, 1, "line", None), (8, 5, 0, "line", None),
                                       (8, 8, 0, "line", None), (7, 4, 1, "ring", None),
                                       (7, 7, 0, "ring", None), (6, 4, 1, "line", (2, 0, 0))]:
        problem = _problem(d, t, tau, 0.7, "strong", topology, start)
        chain = _chain(d, tau, topology)
        flat = _interior_strong_is_zero(problem, chain)
        values = _interior_constant_values(problem, chain, grid)
        assert flat == bool(np.all(values == 0.0)), (d, t, tau, topology, start)
    assert _interior_strong_is_zero(_problem(500, 12, 1, 0.9, "strong", "line", None),
                                    _chain(500, 1, "line"))


def test_best_optimized_policy_is_the_best_of_its_runs() -> None:
    # (d 6, t 8, tau 2, p_d 0.75): seeds 0 and 1 of (8, 150) found 0.1063, seed 2 0.1209
    # (issue 34's reference search), so the best of several runs is above one of them
    d, t, tau, p_d = 6, 8, 2, 0.75
    runs = [optimize_policy(d, t, tau, p_d, "strong", seed=s, restarts=8, iterations=150)
            for s in (0, 1, 2)]
    best = best_optimized_policy(d, t, tau, p_d, "strong", seeds=(0, 1, 2), settings=((8, 150),))
    assert best.value == pytest.approx(max(r.value for r in runs), abs=1e-12)
    assert best.value > min(r.value for r in runs) + 1e-3
    assert policy_value(d, t, tau, p_d, best.straight, "strong") == pytest.approx(best.value,
                                                                                 abs=1e-12)


@pytest.mark.parametrize(("kwargs", "parameter"), [
    ({"seeds": ()}, "seeds"), ({"seeds": (-1,)}, "seeds"), ({"settings": ()}, "settings"),
    ({"settings": ((8,),)}, "settings")])
def test_best_optimized_policy_refuses_bad_search(kwargs: dict, parameter: str) -> None:
    with pytest.raises(ParameterError) as err:
        best_optimized_policy(4, 6, 1, 0.9, "strong", **kwargs)
    assert err.value.parameter == parameter
