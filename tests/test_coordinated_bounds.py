"""Exact bounds on coordinated team values (analytic.coordinated) against the enumeration
oracle (analytic.team.team_value on the whole joint chain), and the Monte Carlo estimate
(agents.coordinated_estimate) against both."""

from __future__ import annotations

import numpy as np
import pytest

import analytic.coordinated as coordinated
import analytic.team as team
from analytic import FenceModel
from analytic.coordinated import TeamStateValues, ValueBounds, bound_blocks, team_bounds
from analytic.errors import ParameterError
from analytic.team import team_ppd, team_value

TOL = 1e-12


def _model(k: int, n: int, **kw: object) -> FenceModel:
    settings: dict[str, object] = {"tau": 1, "penetration_time": 3, "p_detect": 0.9,
                                   "overlap": 1, "coupling": "coordinated"}
    settings.update(kw)
    return FenceModel(num_segments=n, num_robots=k, **settings)  # type: ignore[arg-type]


def _policies(model: FenceModel, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(0.15, 0.9, (d, 2)) for d in model.territory_lengths]


@pytest.mark.parametrize("objective", ["strong_avg", "weak"])
@pytest.mark.parametrize("k,n,t,block_states,pairs", [
    (3, 12, 3, 200, False), (3, 9, 3, 200, False), (3, 12, 4, 150, True),
    (4, 16, 3, 200, True), (4, 16, 3, 200, False), (4, 12, 5, 150, False)])
def test_bounds_hold_the_exact_value(objective: str, k: int, n: int, t: int, block_states: int,
                                     pairs: bool) -> None:
    model = _model(k, n, penetration_time=t)
    for seed in range(3 if k == 3 else 2):  # k = 4's joint chains take longer
        pols = _policies(model, seed)
        exact = team_value(model, pols, objective)
        bounds = team_bounds(model, pols, objective, method="bounds",
                             block_states=block_states, pairs=pairs)
        assert bounds.blocks >= 2  # the bounds are assembled, not the value computed
        assert bounds.lower - TOL <= exact <= bounds.upper + TOL, (seed, bounds, exact)
        # and they are not vacuous: within [0, 1] and below the trivial interval
        assert 0.0 <= bounds.lower <= bounds.upper <= 1.0


def test_some_bounds_are_strict() -> None:
    """The interval really is one on some fence (otherwise the test above proves little)."""
    model = _model(4, 16)
    widths = [team_bounds(model, _policies(model, s), "weak", method="bounds",
                          block_states=200, pairs=False).width for s in range(3)]
    assert max(widths) > 1e-3


@pytest.mark.parametrize("objective", ["strong_avg", "weak"])
def test_one_block_is_exact(objective: str) -> None:
    """With one block (its chain is the whole team's) the two ends meet at the exact value."""
    model = _model(3, 9, penetration_time=4)
    pols = _policies(model, 7)
    bounds = team_bounds(model, pols, objective, method="bounds", block_states=10**6)
    assert bounds.blocks == 1 and bounds.exact
    assert bounds.lower == pytest.approx(team_value(model, pols, objective), abs=TOL)
    assert bounds.upper == pytest.approx(team_value(model, pols, objective), abs=TOL)


def test_two_blocks_with_their_pair_are_exact() -> None:
    """Two blocks and the chain of both: inclusion-exclusion of two events is exact, so
    Hunter's lower bound and the pair's upper bound both equal strong_avg."""
    model = _model(3, 9, penetration_time=4)
    pols = _policies(model, 2)
    assert len(bound_blocks(model, 200)) == 2
    with_pair = team_bounds(model, pols, "strong_avg", method="bounds", block_states=200)
    alone = team_bounds(model, pols, "strong_avg", method="bounds", block_states=200,
                        pairs=False)
    exact = team_value(model, pols, "strong_avg")
    assert with_pair.exact and with_pair.lower == pytest.approx(exact, abs=TOL)
    assert alone.lower <= with_pair.lower + TOL and with_pair.upper <= alone.upper + TOL


def test_upper_bound_attained_where_one_segment_dominates() -> None:
    """A segment nobody senses well (p_detect small on the middle robot's territory end is not
    expressible, so: an unsensed gap) has g = 0 in every state: strong_avg = 0 = the upper
    bound min_B E[M_B] (attained), and the lower bound meets it."""
    model = FenceModel(num_segments=13, num_robots=3, tau=1, penetration_time=3, p_detect=0.9,
                       territories=((0, 4), (4, 8), (10, 12)), coupling="coordinated")
    pols = _policies(model, 1)
    bounds = team_bounds(model, pols, "strong_avg", method="bounds", block_states=200,
                         pairs=False)
    assert team_value(model, pols, "strong_avg") == pytest.approx(0.0, abs=TOL)
    assert bounds.upper == pytest.approx(0.0, abs=TOL) and bounds.exact


def test_upper_bound_attained_by_a_dominant_block() -> None:
    """Robot 1 patrols a long territory with a short penetration time, its far segments much
    weaker than anything elsewhere: the minimum over the fence is that block's minimum in every
    state, so strong_avg equals its block's E[M_B] = the Fréchet upper bound."""
    model = FenceModel(num_segments=16, num_robots=3, tau=1, penetration_time=2, p_detect=0.9,
                       territories=((0, 2), (2, 12), (12, 15)), coupling="coordinated")
    pols = [np.full((3, 2), 0.5), np.full((11, 2), 0.9), np.full((4, 2), 0.5)]
    bounds = team_bounds(model, pols, "strong_avg", method="bounds", block_states=600,
                         pairs=False)
    exact = team_value(model, pols, "strong_avg")
    assert bounds.blocks >= 2
    assert bounds.upper == pytest.approx(exact, abs=1e-12)


@pytest.mark.parametrize("objective", ["strong_avg", "weak"])
def test_deterministic_policies_are_exact_around_their_cycle(objective: str) -> None:
    """Straight-probabilities 0 or 1: one orbit, whose average is the exact value."""
    model = _model(4, 16, penetration_time=4)
    rng = np.random.default_rng(3)
    for pols in ([np.ones((d, 2)) for d in model.territory_lengths],
                 [(rng.random((d, 2)) < 0.7).astype(float) for d in model.territory_lengths]):
        bounds = team_bounds(model, pols, objective, method="bounds", block_states=200)
        assert bounds.exact and bounds.blocks == 0
        assert bounds.lower == pytest.approx(team_value(model, pols, objective), abs=TOL)


def test_weak_with_disjoint_territories_is_exact() -> None:
    model = FenceModel(num_segments=12, num_robots=3, tau=1, penetration_time=3, p_detect=0.9,
                       coupling="coordinated", sensing={0: 0.9, 1: 0.5})
    pols = _policies(model, 4)
    bounds = team_bounds(model, pols, "weak")
    assert bounds.exact and bounds.blocks == 0
    assert bounds.lower == pytest.approx(team_value(model, pols, "weak"), abs=TOL)


def test_auto_is_exact_for_small_teams_and_other_objectives() -> None:
    model = _model(3, 12)
    pols = _policies(model, 0)
    for objective in ("strong", "blind", "strong_avg", "weak"):
        bounds = team_bounds(model, pols, objective)
        assert bounds.exact and bounds.label == "exact"
        assert bounds.lower == pytest.approx(team_value(model, pols, objective), abs=TOL)


def test_large_team_gives_bounds_up_front() -> None:
    """The example of issue 35: team_value refuses, team_bounds answers with labelled bounds
    that contain the exact strong value below and are within [0, 1]."""
    model = FenceModel(num_segments=40, num_robots=8, tau=1, penetration_time=5, p_detect=0.9,
                       overlap=1, coupling="coordinated")
    pols = _policies(model, 0)  # one table per robot: their joint chain is large
    with pytest.raises(ParameterError, match="joint chain of 8 robots"):
        team_value(model, pols, "strong_avg")
    bounds = team_bounds(model, pols, "strong_avg")
    assert not bounds.exact and bounds.blocks >= 2
    assert team_value(model, pols, "strong") <= bounds.lower + TOL
    assert bounds.upper < 1.0
    text = bounds.describe()
    assert text.startswith("between ") and text.endswith("(exact bounds)")
    assert bounds.to_json()["kind"] == "exact bounds"


@pytest.mark.parametrize("k,n", [(3, 12), (4, 16), (3, 9)])
def test_reachable_chain_value_is_the_exact_value(k: int, n: int) -> None:
    """The whole team's chain built from the reachable joint states (rows, no product codes)
    gives team_value's numbers (one random table per robot: not lockstep)."""
    model = _model(k, n, penetration_time=4)
    pols = team.team_policies(model, _policies(model, k))
    robots = team._robot_chains(model, pols)
    for objective in ("strong_avg", "weak"):
        value = coordinated._reachable_value(model, robots, pols, (0,) * k, objective, 10**6)
        assert value == pytest.approx(team_value(model, pols, objective), abs=TOL)
    assert coordinated._reachable_value(model, robots, pols, (0,) * k, "weak", 5) is None


def _shared_table(model: FenceModel, seed: int) -> list[np.ndarray]:
    """One random table for every robot (a shared actor), cut to each territory's length."""
    table = np.random.default_rng(seed).uniform(0.1, 0.9, (max(model.territory_lengths), 2))
    return [table[:d] for d in model.territory_lengths]


def test_shared_table_is_exact_at_k8(monkeypatch: pytest.MonkeyPatch) -> None:
    """One table on territories of unequal length under the shared draw: the reachable joint
    chain is small although its product space has 1e9 states, so team_bounds is exact; the
    enumeration oracle, its up-front size check lifted, agrees, and the block bounds hold it."""
    model = _model(8, 40, penetration_time=10)
    pols = _shared_table(model, 8)
    found = {o: team_bounds(model, pols, o) for o in ("strong_avg", "weak")}
    blocks = {o: team_bounds(model, pols, o, method="bounds") for o in ("strong_avg", "weak")}
    monkeypatch.setattr(team, "_check_joint_size", lambda *args: 0)
    for objective, bounds in found.items():
        assert bounds.exact and bounds.blocks == 0
        exact = team_value(model, pols, objective)
        assert bounds.lower == pytest.approx(exact, abs=1e-10)
        assert blocks[objective].covers(exact, tol=TOL)


def test_shared_table_is_exact_at_k64() -> None:
    model = _model(64, 320, penetration_time=10)
    pols = _shared_table(model, 64)
    for objective in ("strong_avg", "weak"):
        bounds = team_bounds(model, pols, objective)
        assert bounds.exact
        assert team_bounds(model, pols, objective, method="bounds").covers(bounds.lower, TOL)


def test_value_bounds_labels() -> None:
    assert str(ValueBounds("weak", 0.25, 0.25)) == "0.2500 (exact)"
    assert ValueBounds("weak", 0.2, 0.3).describe(2) == "between 0.20 and 0.30 (exact bounds)"
    assert ValueBounds("weak", 0.2, 0.3).covers(0.25)
    assert not ValueBounds("weak", 0.2, 0.3).covers(0.31)


def test_state_values_match_team_ppd() -> None:
    model = _model(3, 12, sensing={0: 0.9, 1: 0.4})
    pols = _policies(model, 5)
    values = TeamStateValues(model, pols)
    joint = [(1, 0, 0), (0, 1, 0), (2, 0, 0)]
    flat = np.array([[model.robot_section(r).state_index(*s) for r, s in enumerate(joint)]])
    np.testing.assert_allclose(values.ppd(flat)[0], team_ppd(model, pols, joint), atol=1e-12)


@pytest.mark.parametrize("kwargs,parameter", [
    ({"objective": "patient"}, "objective"), ({"objective": "nope"}, "objective"),
    ({"method": "exact"}, "method"), ({"block_states": 0}, "block_states"),
    ({"block_states": 1.5}, "block_states"), ({"block_states": 10**9}, "block_states"),
    ({"block_states": 50}, "block_states"), ({"policies": "x"}, "policies"),
    ({"start": [(0, 0, 0)]}, "start")])
def test_bad_input_is_refused(kwargs: dict[str, object], parameter: str) -> None:
    model = _model(3, 12)
    call: dict[str, object] = {"policies": 0.5, "objective": "strong_avg", "method": "bounds"}
    call.update(kwargs)
    with pytest.raises(ParameterError) as info:
        team_bounds(model, **call)  # type: ignore[arg-type]
    assert info.value.parameter == parameter


def test_refusal_names_the_segment_and_size() -> None:
    with pytest.raises(ParameterError, match=r"segment \d+ is sensed or occupied by robots "
                                             r"\[0, 1\].*\d+ states"):
        bound_blocks(_model(3, 12), 50)
