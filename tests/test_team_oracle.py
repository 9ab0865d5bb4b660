"""analytic.team against a brute force written here from docs/model.md alone.

The oracle does not use analytic.model, analytic.ppd or analytic.team: it steps each robot by
the model's transition tables, enumerates every joint decision sequence of a tiny team for t
steps (a shared uniform: the intervals between the sorted thresholds, each tested at its
midpoint; independent draws: every combination of straight and turn) and multiplies the miss
probabilities of every (robot, step). For the objectives it builds the dense joint transition
matrix over the whole product space, finds the closed classes reachable from the start by
reachability, and takes the long-run (Cesàro) frequencies as the limit of the powers of the
lazy chain ``(I + P) / 2`` (same time averages, no periodicity), by repeated squaring.

Tolerances: ppd 1e-12 (the same sums in another order); objectives 1e-10 (the repeated
squaring of the lazy chain converges geometrically and rounds at about 1e-13 per squaring).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import pytest

from analytic.model import FenceModel
from analytic.objectives import policy_value
from analytic.team import (
    _robot_chains,
    _section_of,
    _team_value,
    _value_by_segments,
    _value_on_team_chain,
    joint_policy_ppd,
    joint_policy_value,
    robot_ppd_table,
    team_policies,
    team_ppd,
    team_value,
)

Triple = tuple[int, int, int]
EXACT = 1e-12
LONG_RUN = 1e-10


# ----------------------------------------------------------------------------- the oracle
def step(state: Triple, turn: bool, d: int, tau: int) -> Triple:
    """One step of one robot on a line of d positions (docs/model.md's tables)."""
    pos, h, c = state
    if c > 0:
        return pos, h, c - 1
    outward = (pos == d - 1 and h == 0) or (pos == 0 and h == 1)
    inward = (pos == 0 and h == 0) or (pos == d - 1 and h == 1)
    direction = 1 if h == 0 else -1
    if tau == 0:
        if outward or (turn and not inward):
            return pos - direction, 1 - h, 0
        return pos + direction, h, 0
    if outward or turn:
        return pos, 1 - h, tau - 1
    return pos + direction, h, 0


def decides(state: Triple, d: int, tau: int) -> bool:
    """Whether the robot has a choice: free, not facing out, (tau = 0) not facing in."""
    pos, h, c = state
    if c > 0 or (pos == d - 1 and h == 0) or (pos == 0 and h == 1):
        return False
    return not (tau == 0 and ((pos == 0 and h == 0) or (pos == d - 1 and h == 1)))


def joint_moves(states: Sequence[Triple], policies: Sequence[np.ndarray],
                lengths: Sequence[int], tau: int, coupling: str
                ) -> list[tuple[float, tuple[Triple, ...]]]:
    """Every outcome of one joint step: (probability, next joint state)."""
    deciding = [r for r, s in enumerate(states) if decides(s, lengths[r], tau)]
    if callable(policies):  # a joint policy: (robot, joint state) -> straight-probability
        p = {r: float(policies(r, tuple(states))) for r in deciding}
    else:
        p = {r: float(policies[r][states[r][0], states[r][1]]) for r in deciding}
    outcomes: list[tuple[float, dict[int, bool]]] = []
    if coupling == "coordinated":
        cuts = sorted({0.0, 1.0, *p.values()})
        for low, high in itertools.pairwise(cuts):
            mid = 0.5 * (low + high)
            outcomes.append((high - low, {r: mid >= p[r] for r in deciding}))  # turn iff u >= p
    else:
        for turns in itertools.product((False, True), repeat=len(deciding)):
            prob = 1.0
            for r, turn in zip(deciding, turns, strict=True):
                prob *= (1.0 - p[r]) if turn else p[r]
            outcomes.append((prob, dict(zip(deciding, turns, strict=True))))
    out = []
    for prob, turns in outcomes:
        if prob > 0.0:
            nxt = tuple(step(s, turns.get(r, False), lengths[r], tau)
                        for r, s in enumerate(states))
            out.append((prob, nxt))
    return out


def miss_now(states: Sequence[Triple], firsts: Sequence[int], profile: dict[int, float],
             n: int) -> np.ndarray:
    """Probability that no robot detects in one step, for every segment j."""
    miss = np.ones(n)
    for (pos, h, _), first in zip(states, firsts, strict=True):
        x = first + pos
        direction = 1 if h == 0 else -1
        for j in range(n):
            miss[j] *= 1.0 - profile.get((j - x) * direction, 0.0)
    return miss


def oracle_ppd(n: int, territories: Sequence[tuple[int, int]], tau: int, t: int,
               profile: dict[int, float], coupling: str, policies: Sequence[np.ndarray],
               start: Sequence[Triple]) -> np.ndarray:
    """ppd of every segment, enumerating every joint path of t steps from ``start``."""
    lengths = [b - a + 1 for a, b in territories]
    firsts = [a for a, _ in territories]
    total = np.zeros(n)

    def walk(states: tuple[Triple, ...], prob: float, miss: np.ndarray, time: int) -> None:
        miss = miss * miss_now(states, firsts, profile, n)
        if time == t - 1:
            total[:] += prob * miss
            return
        for weight, nxt in joint_moves(states, policies, lengths, tau, coupling):
            walk(nxt, prob * weight, miss, time + 1)

    walk(tuple(start), 1.0, np.ones(n), 0)
    return 1.0 - total


def oracle_values(n: int, territories: Sequence[tuple[int, int]], tau: int, t: int,
                  profile: dict[int, float], coupling: str, policies: Sequence[np.ndarray],
                  start: Sequence[Triple]) -> dict[str, float]:
    """The four objectives on the dense joint chain of the whole product space."""
    lengths = [b - a + 1 for a, b in territories]
    firsts = [a for a, _ in territories]
    m = max(tau, 1)
    singles = [[(pos, h, c) for pos in range(d) for h in range(2) for c in range(m)]
               for d in lengths]
    joint = list(itertools.product(*singles))
    index = {s: i for i, s in enumerate(joint)}
    size = len(joint)
    matrix = np.zeros((size, size))
    for i, s in enumerate(joint):
        for prob, nxt in joint_moves(s, policies, lengths, tau, coupling):
            matrix[i, index[nxt]] += prob
    edges = [set(np.flatnonzero(matrix[i] > 0.0).tolist()) for i in range(size)]

    def reach(i: int) -> set[int]:
        seen, stack = {i}, [i]
        while stack:
            for w in edges[stack.pop()]:
                if w not in seen:
                    seen.add(w)
                    stack.append(w)
        return seen

    origin = index[tuple(start)]
    reachable = reach(origin)
    recurrent = [i for i in reachable if all(i in reach(w) for w in reach(i))]
    lazy = 0.5 * (np.eye(size) + matrix)
    for _ in range(60):  # (I + P) / 2 to the power 2**60; rows renormalised against drift
        lazy = lazy @ lazy
        lazy /= lazy.sum(axis=1, keepdims=True)
    freq = lazy[origin]
    strong = np.zeros(size)
    weak = np.zeros(size)
    ppd = np.zeros((size, n))
    for i in reachable:
        ppd[i] = oracle_ppd(n, territories, tau, t, profile, coupling, policies, joint[i])
        occupied = {firsts[r] + joint[i][r][0] for r in range(len(lengths))}
        free = [j for j in range(n) if j not in occupied]
        strong[i] = min(ppd[i, free]) if free else 1.0
        weak[i] = float(np.mean(ppd[i, free])) if free else 1.0
    return {"strong": float(strong[recurrent].min()), "strong_avg": float(freq @ strong),
            "weak": float(freq @ weak), "blind": float((freq @ ppd).min())}


# ----------------------------------------------------------------------------- cases
#: (N, territories, tau, t, profile): tiny teams, territories of <= 4 segments
CASES = [
    (5, [(0, 2), (2, 4)], 1, 4, {0: 0.8}),
    (5, [(0, 3), (1, 4)], 0, 4, {0: 0.7, 1: 0.4}),
    (5, [(0, 1), (2, 4)], 2, 5, {-1: 0.3, 0: 0.9, 1: 0.5}),
    (6, [(0, 2), (2, 3), (3, 5)], 1, 3, {0: 0.6, 1: 0.3}),
    (5, [(0, 2), (2, 4)], 2, 4, {1: 0.6}),         # sensing only ahead, no offset 0
    (6, [(0, 1), (4, 5)], 0, 5, {-1: 0.5, 0: 1.0}),  # a gap the robots only see into
]
SLOW_CASES = [
    (6, [(0, 3), (2, 5)], 2, 5, {-1: 0.2, 0: 0.9, 1: 0.4}),
    (6, [(0, 2), (1, 3), (3, 5)], 0, 4, {0: 0.8, 1: 0.3}),
    (7, [(0, 2), (2, 4), (4, 6)], 2, 4, {-1: 0.4, 1: 0.5}),
    (4, [(0, 3), (0, 3)], 1, 5, {0: 0.9}),
]


def _policies(territories: Sequence[tuple[int, int]], seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(0.15, 0.85, size=(b - a + 1, 2)) for a, b in territories]


def _model(n: int, territories: Sequence[tuple[int, int]], tau: int, t: int,
           profile: dict[int, float], coupling: str) -> FenceModel:
    return FenceModel(n, len(territories), tau, t, territories=tuple(territories),
                      sensing=profile, coupling=coupling)  # type: ignore[arg-type]


def _check_ppd(case: tuple, coupling: str, seed: int) -> None:
    n, territories, tau, t, profile = case
    model = _model(n, territories, tau, t, profile, coupling)
    policies = _policies(territories, seed)
    rng = np.random.default_rng(seed + 1)
    for _ in range(3):
        start = [(int(rng.integers(b - a + 1)), int(rng.integers(2)),
                  int(rng.integers(max(tau, 1)))) for a, b in territories]
        expected = oracle_ppd(n, territories, tau, t, profile, coupling, policies, start)
        np.testing.assert_allclose(team_ppd(model, policies, start), expected, rtol=0,
                                   atol=EXACT)


@pytest.mark.parametrize("coupling", ["coordinated", "independent"])
@pytest.mark.parametrize("case", CASES)
def test_team_ppd_matches_enumeration(case: tuple, coupling: str) -> None:
    _check_ppd(case, coupling, seed=len(case[1]) * 10 + case[2])


@pytest.mark.slow
@pytest.mark.parametrize("coupling", ["coordinated", "independent"])
@pytest.mark.parametrize("case", SLOW_CASES)
def test_team_ppd_matches_enumeration_more(case: tuple, coupling: str) -> None:
    _check_ppd(case, coupling, seed=7)


def test_robot_table_matches_one_robot_enumeration() -> None:
    """Each row of robot_ppd_table is the oracle of that robot alone."""
    n, territories, tau, t, profile = 6, [(1, 4), (0, 5)], 2, 5, {-1: 0.3, 0: 0.8, 2: 0.5}
    model = _model(n, territories, tau, t, profile, "coordinated")
    policies = _policies(territories, 3)
    table = robot_ppd_table(model, 0, policies[0])
    for s, (pos, h, c) in enumerate((pos, h, c) for pos in range(4) for h in range(2)
                                    for c in range(2)):
        expected = oracle_ppd(n, territories[:1], tau, t, profile, "coordinated",
                              policies[:1], [(pos, h, c)])
        np.testing.assert_allclose(table[s], expected, rtol=0, atol=EXACT)


#: objectives: product spaces of at most a few hundred joint states
VALUE_CASES = [
    (5, [(0, 2), (2, 4)], 1, 4, {0: 0.8}),
    (5, [(0, 3), (1, 4)], 0, 3, {0: 0.7, 1: 0.4}),
    (5, [(0, 1), (2, 4)], 2, 3, {-1: 0.3, 0: 0.9, 1: 0.5}),
    (5, [(0, 1), (1, 2), (2, 4)], 0, 3, {0: 0.6, -1: 0.3}),
]


def _check_values(case: tuple, coupling: str, policies: list[np.ndarray],
                  start: list[Triple]) -> None:
    n, territories, tau, t, profile = case
    model = _model(n, territories, tau, t, profile, coupling)
    expected = oracle_values(n, territories, tau, t, profile, coupling, policies, start)
    for objective, value in expected.items():
        got = team_value(model, policies, objective, start)
        assert abs(got - value) <= LONG_RUN, (objective, got, value)


@pytest.mark.parametrize("coupling", ["coordinated", "independent"])
@pytest.mark.parametrize("case", VALUE_CASES)
def test_objectives_match_the_joint_chain(case: tuple, coupling: str) -> None:
    territories = case[1]
    _check_values(case, coupling, _policies(territories, 11),
                  [(0, 0, 0)] * len(territories))


@pytest.mark.parametrize("coupling", ["coordinated", "independent"])
def test_objectives_with_deterministic_states_and_periodic_classes(coupling: str) -> None:
    """Straight-probabilities of 0 and 1 (several closed classes, transient starts) and the
    sweep started out of phase: the joint recurrent class depends on the start."""
    case = (5, [(0, 2), (2, 4)], 1, 4, {0: 0.8, 1: 0.5})
    sweep = [np.ones((3, 2)), np.ones((3, 2))]
    for start in ([(0, 0, 0), (0, 0, 0)], [(0, 0, 0), (1, 0, 0)], [(2, 1, 0), (0, 0, 0)]):
        _check_values(case, coupling, sweep, start)
    mixed = [np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 1.0]]),
             np.array([[1.0, 1.0], [0.3, 0.0], [1.0, 0.0]])]
    _check_values(case, coupling, mixed, [(1, 0, 0), (1, 1, 0)])


@pytest.mark.slow
@pytest.mark.parametrize("coupling", ["coordinated", "independent"])
def test_objectives_match_the_joint_chain_more(coupling: str) -> None:
    for case in [(6, [(0, 3), (2, 5)], 2, 4, {-1: 0.2, 0: 0.9, 1: 0.4}),
                 (5, [(0, 2), (1, 3), (2, 4)], 1, 3, {0: 0.8, 1: 0.3})]:
        _check_values(case, coupling, _policies(case[1], 5), [(0, 0, 0)] * len(case[1]))


@pytest.mark.parametrize("coupling", ["coordinated", "independent"])
def test_sub_team_paths_equal_the_whole_joint_chain(coupling: str) -> None:
    """strong, blind and (disjoint) weak by sub-team against the team's joint chain."""
    for territories, profile in [(((0, 3), (3, 6), (6, 9)), {0: 0.8, 1: 0.4}),
                                 (((0, 2), (3, 5), (6, 9)), {-1: 0.5, 0: 0.7, 1: 0.3})]:
        model = FenceModel(10, 3, 1, 6, territories=territories, sensing=profile,
                           coupling=coupling)  # type: ignore[arg-type]
        pols = team_policies(model, _policies(territories, 2))
        robots = _robot_chains(model, pols)
        flat = tuple(_section_of(model, r).state_index(0, 0, 0) for r in range(3))
        disjoint = territories[0][1] < territories[1][0]
        for objective in ("strong", "blind", "weak") if disjoint else ("strong", "blind"):
            by_segment = _value_by_segments(model, robots, objective, flat)  # type: ignore[arg-type]
            whole = _value_on_team_chain(model, robots, objective, flat)  # type: ignore[arg-type]
            assert abs(by_segment - whole) <= EXACT, (objective, by_segment, whole)


def test_general_path_reproduces_the_one_robot_values() -> None:
    """The paper's layout through the joint machinery (no lockstep shortcut) and with
    independent draws: strong, weak and blind are the one-robot values."""
    policy = _policies([(0, 3)], 4)[0]
    for tau in (0, 1, 2):
        for coupling in ("coordinated", "independent"):
            model = FenceModel(8, 2, tau, 5, 0.8, coupling=coupling)  # type: ignore[arg-type]
            pols = team_policies(model, policy)
            for objective in ("strong", "weak", "blind"):
                got = _team_value(model, pols, objective, ((0, 0, 0), (0, 0, 0)),  # type: ignore[arg-type]
                                  fast=False)
                assert abs(got - policy_value(4, 5, tau, 0.8, policy, objective)) <= EXACT


def test_sparse_stationary_path_matches(monkeypatch: pytest.MonkeyPatch) -> None:
    """Closed classes above the GTH size go through the sparse solve: force it on a small case."""
    import analytic.team
    monkeypatch.setattr(analytic.team, "_DENSE_CLASS", 0)
    case = VALUE_CASES[1]
    for coupling in ("coordinated", "independent"):
        _check_values(case, coupling, _policies(case[1], 11), [(0, 0, 0)] * len(case[1]))


def test_joint_policies_match_the_enumeration() -> None:
    """A joint policy (each robot's straight-probability read from the joint state, independent
    draws given it) against the oracle; and the product of per-robot policies is the
    independent coupling."""
    n, territories, tau, t, profile = 5, [(0, 2), (1, 4)], 1, 4, {0: 0.8, 1: 0.4}
    sizes = [2 * (b - a + 1) * max(tau, 1) for a, b in territories]
    rng = np.random.default_rng(9)
    table = rng.uniform(0.1, 0.9, size=(*sizes, 2))

    def straight(r: int, joint: tuple[Triple, ...]) -> float:
        flat = [(pos * 2 + h) * max(tau, 1) + c for pos, h, c in joint]
        return float(table[flat[0], flat[1], r])

    model = _model(n, territories, tau, t, profile, "coordinated")  # coupling not used
    for start in ([(0, 0, 0), (0, 0, 0)], [(2, 1, 0), (1, 0, 0)]):
        expected = oracle_ppd(n, territories, tau, t, profile, "independent",
                              straight, start)  # type: ignore[arg-type]
        np.testing.assert_allclose(joint_policy_ppd(model, table, start), expected, rtol=0,
                                   atol=EXACT)
    expected_values = oracle_values(n, territories, tau, t, profile, "independent",
                                    straight, [(0, 0, 0), (0, 0, 0)])  # type: ignore[arg-type]
    for objective, value in expected_values.items():
        assert abs(joint_policy_value(model, table, objective) - value) <= LONG_RUN
    policies = _policies(territories, 8)
    product = np.zeros((*sizes, 2))
    for s0, s1 in itertools.product(range(sizes[0]), range(sizes[1])):
        product[s0, s1, 0] = policies[0][s0 // 2, s0 % 2]
        product[s0, s1, 1] = policies[1][s1 // 2, s1 % 2]
    independent = _model(n, territories, tau, t, profile, "independent")
    for objective in ("strong", "strong_avg", "weak", "blind"):
        assert abs(joint_policy_value(model, product, objective)
                   - team_value(independent, policies, objective)) <= EXACT
