"""Tests of analytic.game: the game value V against the blind intruder by linear programming.

References used here, independent of the LP's own code path where possible:

* the published value of the line patrolling game (Papadaki, Alpern, Lidbetter & Morton,
  "Patrolling a border", Operations Research 64(6), 2016; Alpern, Morton & Papadaki,
  "Patrolling games", Operations Research 59(5), 2011): 1/n for m = 1, m / (2(n - 1)) for
  n <= m <= 2(n - 1), 1 for m >= 2(n - 1). Their Patroller may also *stay* at a node, ours
  always moves (docs/model.md, tau = 0), so the tests also solve the literature's own model (the
  "lazy" walk: stay or move to a neighbour) with the same LP machinery and compare;
* the ring, where V = min(1, t / d) for p_d = 1 (t steps visit at most t segments; the sweep
  around the ring visits t distinct ones);
* the facts of docs/model.md (d = 8, t = 5, tau = 0: 5/12; the default model: 0.793125);
* every memoryless policy's blind value, computed from ppd_table and long_run_frequencies
  (tau >= 1) or a stationary distribution solved here (tau = 0), is at most V.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from analytic.errors import ParameterError
from analytic.game import (
    MemoryChain,
    MoveGraph,
    chain_coverage,
    count_windows,
    game_value,
    game_value_bound,
    graph_game_value,
    model_graph,
    moves,
    published_line_value,
)
from analytic.objectives import long_run_frequencies
from analytic.ppd import ppd_table

EXACT = 1e-9
#: LPs with more windows than this go to the slow suite
FAST_WINDOWS = 40_000


def lazy_line(n: int) -> MoveGraph:
    """The literature's walk on a line of n nodes: move to a neighbour or stay."""
    pos = np.arange(n)
    succ = np.stack([np.where(pos > 0, pos - 1, -1), pos, np.where(pos < n - 1, pos + 1, -1)],
                    axis=1)
    group = [(pos.copy(), np.arange(3), pos.copy()), (n - 1 - pos, np.array([2, 1, 0]),
                                                      n - 1 - pos)]
    return MoveGraph(succ, pos, n, group)


def _cases(slow: bool) -> list[tuple[int, int]]:
    out = []
    for n in range(2, 9):
        for m in range(1, 2 * n):
            big = count_windows(n, m, 0) > FAST_WINDOWS
            if big == slow:
                out.append((n, m))
    return out


def _check_published(n: int, m: int) -> None:
    value = game_value(n, m, tau=0).value
    published = published_line_value(n, m)
    if m == 1 and n % 2 == 1:
        # Forced to move every step, a walk on a path alternates parity: node 0 is held only
        # via edge (0, 1) and so on, which caps the uniform occupation at 1 / (n + 1).
        assert value == pytest.approx(1.0 / (n + 1), abs=EXACT)
        lazy = graph_game_value(lazy_line(n), m)[0]
        assert lazy == pytest.approx(1.0 / n, abs=EXACT)  # the published value
    elif published is not None:
        assert value == pytest.approx(published, abs=EXACT)
    else:  # 1 < m < n: the literature's own model solved by the same LP
        lazy = graph_game_value(lazy_line(n), m)[0]
        assert value == pytest.approx(lazy, abs=EXACT)


@pytest.mark.parametrize(("n", "m"), _cases(slow=False))
def test_published_line_values(n: int, m: int) -> None:
    _check_published(n, m)


@pytest.mark.slow
@pytest.mark.parametrize(("n", "m"), _cases(slow=True))
def test_published_line_values_slow(n: int, m: int) -> None:
    _check_published(n, m)


@pytest.mark.parametrize(("n", "m"), [(3, 2), (4, 4), (5, 6), (6, 3), (8, 9)])
def test_lazy_walk_matches_published_regions(n: int, m: int) -> None:
    """The literature's model itself, solved by this LP, meets the formulas (a check of the
    LP machinery against the paper, independent of our moves)."""
    lazy = graph_game_value(lazy_line(n), m)[0]
    published = published_line_value(n, m)
    if published is not None:
        assert lazy == pytest.approx(published, abs=EXACT)
    assert lazy == pytest.approx(game_value(n, m, tau=0).value, abs=EXACT)


@pytest.mark.parametrize(("d", "t", "tau"), [(5, 3, 0), (6, 6, 0), (6, 8, 0), (5, 4, 1),
                                             (6, 7, 2), (7, 3, 1)])
def test_ring_value(d: int, t: int, tau: int) -> None:
    assert game_value(d, t, tau, 1.0, "ring").value == pytest.approx(min(1.0, t / d),
                                                                    abs=EXACT)


def test_model_facts() -> None:
    assert game_value(8, 5, tau=0).value == pytest.approx(5 / 12, abs=EXACT)
    assert game_value(8, 12, tau=1, p_d=0.9).value == pytest.approx(0.793125, abs=EXACT)


def test_sweep_is_optimal_in_default_model_but_not_for_free_turns() -> None:
    """docs/model.md: the sweep's blind value is V for the default model, 5/14 < 5/12 for
    d = 8, t = 5, tau = 0."""
    for d, t, tau, p_d, expected_v in ((8, 12, 1, 0.9, 0.793125), (8, 5, 0, 1.0, 5 / 12)):
        sweep = memoryless_blind_coverage(d, t, tau, p_d, np.ones((d, 2)), "line").min()
        v = game_value(d, t, tau, p_d).value
        assert v == pytest.approx(expected_v, abs=EXACT)
        if tau == 0:
            assert sweep == pytest.approx(5 / 14, abs=EXACT)
        else:
            assert sweep == pytest.approx(v, abs=EXACT)


# ----------------------------------------------------------------------------- memoryless
def _stationary(matrix: np.ndarray) -> np.ndarray:
    n = matrix.shape[0]
    system = np.vstack([matrix.T - np.eye(n), np.ones((1, n))])
    rhs = np.zeros(n + 1)
    rhs[-1] = 1.0
    return np.linalg.lstsq(system, rhs, rcond=None)[0]


def memoryless_chain(d: int, tau: int, policy: np.ndarray, topology: str) -> MemoryChain:
    """A per-state policy as a chain on one-state histories, on its recurrent states.

    For a policy with every p strictly inside (0, 1), or the sweep, the recurrent states form
    one closed class (the states on a cycle of the move graph), so its stationary distribution
    is the long-run frequency of docs/model.md from any start.
    """
    straight, turn = moves(d, tau, topology)
    n = straight.size
    width = max(tau, 1)
    p = np.asarray(policy, dtype=np.float64)
    pos, h = np.arange(n) // (2 * width), (np.arange(n) // width) % 2
    free = np.arange(n) % width == 0
    p_state = np.where(free, p[pos, h], 1.0)
    matrix = np.zeros((n, n))
    np.add.at(matrix, (np.arange(n), straight), p_state)
    np.add.at(matrix, (np.arange(n), turn), 1.0 - p_state)
    # recurrent states: reachable from (0, 0, 0)'s closed class; here, drop states with no
    # way back (the transient ones) by powering the reachability
    reach = (np.linalg.matrix_power(matrix + np.eye(n), n) > 0)
    recurrent = np.array([all(reach[j, i] for j in np.flatnonzero(reach[i])) for i in range(n)])
    keep = np.flatnonzero(recurrent & reach[0])
    sub = matrix[np.ix_(keep, keep)]
    pi = _stationary(sub)
    index = {int(s): i for i, s in enumerate(keep)}
    next_state = np.stack([straight[keep], turn[keep]], axis=1)
    prob = np.stack([p_state[keep], 1.0 - p_state[keep]], axis=1)
    same = straight[keep] == turn[keep]
    prob[same, 0], prob[same, 1] = 1.0, 0.0
    nxt_hist = np.array([[index.get(int(s), -1) for s in row] for row in next_state])
    nxt_hist[prob == 0.0] = -1
    next_state = np.where(prob > 0.0, next_state, -1)
    return MemoryChain(keep[:, None].astype(np.int64), pi, next_state, prob, nxt_hist)


def memoryless_blind_coverage(d: int, t: int, tau: int, p_d: float, policy: np.ndarray,
                              topology: str) -> np.ndarray:
    chain = memoryless_chain(d, tau, policy, topology)
    return chain_coverage(chain, model_graph(d, tau, topology).positions, d, t, p_d)


@pytest.mark.parametrize(("d", "t", "tau", "p_d"), [(5, 6, 1, 1.0), (6, 9, 2, 0.7),
                                                    (4, 5, 1, 0.5)])
def test_chain_coverage_of_a_policy_matches_ppd_table(d: int, t: int, tau: int,
                                                      p_d: float) -> None:
    """chain_coverage for a one-state memory equals the long-run average ppd of ppd_table."""
    rng = np.random.default_rng(3)
    policy = rng.uniform(0.1, 0.9, (d, 2))
    freq = long_run_frequencies(d, tau, policy, "line")
    table = ppd_table(d, t, tau, p_d, policy, "line")
    expected = np.tensordot(freq, table, axes=3)
    got = memoryless_blind_coverage(d, t, tau, p_d, policy, "line")
    np.testing.assert_allclose(got, expected, atol=1e-10)


@pytest.mark.parametrize(("d", "t", "tau", "p_d", "topology"),
                         [(8, 5, 0, 1.0, "line"), (6, 7, 0, 0.8, "line"), (5, 6, 1, 1.0, "line"),
                          (6, 8, 2, 0.9, "line"), (6, 4, 0, 1.0, "ring"), (5, 5, 1, 0.6, "ring")])
def test_every_memoryless_policy_is_at_most_v(d: int, t: int, tau: int, p_d: float,
                                              topology: str) -> None:
    v = game_value(d, t, tau, p_d, topology).value
    rng = np.random.default_rng(11)
    for _ in range(20):
        policy = rng.uniform(0.02, 0.98, (d, 2))
        blind = memoryless_blind_coverage(d, t, tau, p_d, policy, topology).min()
        assert blind <= v + EXACT


# ----------------------------------------------------------------------------- consistency
@pytest.mark.parametrize(("d", "t", "tau", "p_d"), [(8, 5, 0, 1.0), (6, 9, 1, 0.9),
                                                    (5, 7, 2, 0.6)])
def test_optimal_patrol_meets_v_everywhere(d: int, t: int, tau: int, p_d: float) -> None:
    game = game_value(d, t, tau, p_d)
    assert game.probabilities.sum() == pytest.approx(1.0)
    assert np.all(game.coverage >= game.value - 1e-9)
    assert game.binding.size >= 1
    # the patrol the windows define, a chain on its last t-1 states, has the same coverage
    chain = game.memory_chain()
    cover = chain_coverage(chain, model_graph(d, tau).positions, d, t, p_d)
    np.testing.assert_allclose(cover, game.coverage, atol=1e-9)
    # the intruder's mixed strategy holds every patrol to V; in particular the sweep
    assert game.attack.sum() == pytest.approx(1.0)
    assert set(np.flatnonzero(game.attack > 1e-9)) <= set(game.binding.tolist())
    sweep = memoryless_blind_coverage(d, t, tau, p_d, np.ones((d, 2)), "line")
    assert game.attack @ sweep <= game.value + 1e-9


def test_value_is_monotone_in_t_and_p_d() -> None:
    values = [game_value(6, t, 1, 0.8).value for t in range(1, 12)]
    assert all(b >= a - EXACT for a, b in itertools.pairwise(values))
    p_values = [game_value(6, 6, 0, p).value for p in (0.3, 0.6, 0.9, 1.0)]
    assert all(b >= a - EXACT for a, b in itertools.pairwise(p_values))


def test_symmetry_reduces_the_lp() -> None:
    game = game_value(8, 10, 1)
    assert game.num_variables - 1 <= game.num_windows // 2 + game.num_windows // 20


@pytest.mark.parametrize(("d", "t", "tau", "p_d"), [(8, 8, 1, 0.9), (6, 10, 0, 1.0)])
def test_bound_brackets_v(d: int, t: int, tau: int, p_d: float) -> None:
    v = game_value(d, t, tau, p_d).value
    for window in (2, 4, t - 2):
        bound = game_value_bound(d, t, tau, p_d, window=window)
        assert bound.lower <= v + EXACT <= bound.upper + 2 * EXACT
        assert bound.gap >= -EXACT
    exact = game_value_bound(d, t, tau, p_d, window=t)
    assert exact.upper == pytest.approx(v, abs=EXACT)
    assert exact.lower == pytest.approx(v, abs=1e-8)


def test_bad_input_and_budget() -> None:
    with pytest.raises(ParameterError) as err:
        game_value(0, 3)
    assert err.value.parameter == "d"
    with pytest.raises(ParameterError) as err:
        game_value(4, 3, tau=-1)
    assert err.value.parameter == "tau"
    with pytest.raises(ParameterError) as err:
        game_value(4, 3, p_d=0.0)
    assert err.value.parameter == "p_d"
    with pytest.raises(ParameterError) as err:
        game_value(1, 3, tau=0)
    assert err.value.parameter == "tau"
    with pytest.raises(ValueError, match="topology"):
        game_value(4, 3, topology="torus")
    with pytest.raises(ParameterError) as err:
        game_value(8, 30, 1)  # about 2**29 windows: refused before any work
    assert err.value.parameter == "t"
    with pytest.raises(ParameterError) as err:
        game_value_bound(6, 5, window=9)
    assert err.value.parameter == "window"


def test_count_windows_matches_enumeration() -> None:
    for d, t, tau, topo in ((5, 6, 0, "line"), (4, 7, 2, "line"), (5, 4, 1, "ring")):
        game = game_value(d, t, tau, 1.0, topo)
        assert game.num_windows == count_windows(d, t, tau, topo)


def test_a_memoryless_policy_reaches_v_for_free_turns() -> None:
    """d = 8, t = 5, tau = 0, p_d = 1: the per-state policy the optimiser found (rounded here to
    the fractions it hit) has blind value V = 5/12, so it is optimal among all patrols; only
    the sweep and FindP fall short (5/14). Computed by the stationary chain of this file."""
    a, b = 9 / 13, 2 / 3
    policy = np.array([[1, 0], [a, 1], [b, 1], [b, 1], [1, b], [1, b], [1, a], [0, 1]],
                      dtype=np.float64)
    blind = memoryless_blind_coverage(8, 5, 0, 1.0, policy, "line").min()
    assert blind == pytest.approx(5 / 12, abs=1e-9)
    assert blind == pytest.approx(game_value(8, 5, 0).value, abs=1e-9)


# ----------------------------------------------------------------------------- sensing
def brute_force_sensed_value(d: int, t: int, tau: int, profile: dict[int, float]) -> float:
    """The game LP built naively: every state sequence of length L = max(t, 2) that the moves
    allow is a window, shift-consistency over every (L-1)-sequence, detection straight from
    the sensing definition (no pruning, no symmetry, no shared code but the moves)."""
    from scipy.optimize import linprog

    straight, turn = moves(d, tau)
    width = max(tau, 1)
    states = range(2 * d * width)
    length = max(t, 2)
    windows = [w for w in itertools.product(states, repeat=length)
               if all(b in (straight[a], turn[a]) for a, b in itertools.pairwise(w))]

    def sensed(state: int, j: int) -> float:
        pos, h = divmod(state // width, 2)
        return profile.get((j - pos) * (1 - 2 * h), 0.0)

    coverage = np.array([[1.0 - np.prod([1.0 - sensed(s, j) for s in w[:t]]) for w in windows]
                         for j in range(d)])
    nodes = sorted({w[:-1] for w in windows} | {w[1:] for w in windows})
    row = {u: i for i, u in enumerate(nodes)}
    flow = np.zeros((len(nodes), len(windows)))
    for i, w in enumerate(windows):
        flow[row[w[:-1]], i] += 1.0
        flow[row[w[1:]], i] -= 1.0
    n = len(windows)
    a_eq = np.vstack([np.hstack([flow, np.zeros((len(nodes), 1))]),
                      np.concatenate([np.ones(n), [0.0]])[None, :]])
    b_eq = np.concatenate([np.zeros(len(nodes)), [1.0]])
    a_ub = np.hstack([-coverage, np.ones((d, 1))])
    cost = np.concatenate([np.zeros(n), [-1.0]])
    res = linprog(cost, A_ub=a_ub, b_ub=np.zeros(d), A_eq=a_eq, b_eq=b_eq,
                  bounds=[(0, None)] * n + [(None, None)], method="highs")
    assert res.status == 0
    return float(-res.fun)


@pytest.mark.parametrize(("d", "t", "tau"), [(3, 3, 1), (3, 2, 0), (4, 3, 1), (2, 3, 2)])
def test_sensed_game_value_matches_a_brute_force(d: int, t: int, tau: int) -> None:
    profile = {0: 0.7, 1: 0.4, -1: 0.2}
    got = game_value(d, t, tau, sensing=profile)
    assert got.value == pytest.approx(brute_force_sensed_value(d, t, tau, profile), abs=EXACT)
    assert got.coverage.min() == pytest.approx(got.value, abs=1e-7)
    assert got.p_d == 0.7 and dict(got.sensing) == profile


def test_in_segment_profile_gives_todays_values_exactly() -> None:
    for d, t, tau, p_d in [(8, 12, 1, 0.9), (5, 4, 0, 1.0), (4, 5, 2, 0.6)]:
        plain = game_value(d, t, tau, p_d)
        profiled = game_value(d, t, tau, sensing={0: p_d, 2: 0.0})
        assert profiled.value == plain.value
        np.testing.assert_array_equal(profiled.coverage, plain.coverage)
        # the general product path, forced, agrees to rounding
        from analytic.game import miss_table
        forced = graph_game_value(model_graph(d, tau), t, p_d,
                                  miss_per_state=miss_table(d, tau, ((0, p_d),)))[0]
        assert forced == pytest.approx(plain.value, abs=1e-12)
    bound = game_value_bound(8, 12, 1, 0.9, window=6)
    assert game_value_bound(8, 12, 1, sensing={0: 0.9}, window=6).upper == bound.upper


def test_sensing_ahead_helps_and_bounds_bracket() -> None:
    d, t = 6, 6
    plain = game_value(d, t, 1, 0.9).value
    ahead = game_value(d, t, 1, sensing={0: 0.9, 1: 0.5})
    assert ahead.value > plain + 1e-6
    bound = game_value_bound(d, t, 1, sensing={0: 0.9, 1: 0.5}, window=4)
    assert bound.lower - 1e-9 <= ahead.value <= bound.upper + 1e-9


def test_bad_sensing_is_refused() -> None:
    for bad in ({0: 1.5}, {"a": 0.5}, {0: 0.0}, 3):
        with pytest.raises(ParameterError, match="sensing"):
            game_value(4, 3, 1, sensing=bad)
    with pytest.raises(ParameterError, match="p_d"):
        game_value(4, 3, 1, 0.5, sensing={0: 0.9})
