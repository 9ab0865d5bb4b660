"""The Monte Carlo estimate of coordinated team values (agents.coordinated_estimate): against
the exact value where it can be computed, and inside the exact bounds where it cannot.

Tolerances: 5.5 standard errors of the estimate (the between-patrol standard error, patrols
being independent), with fixed seeds, as issue 35 asks of the Monte Carlo checks."""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np
import pytest

from agents.coordinated_estimate import ValueEstimate, coordinated_estimate
from analytic import FenceModel
from analytic.coordinated import team_bounds
from analytic.errors import ParameterError
from analytic.team import team_value

Z = 5.5


def _small() -> tuple[FenceModel, list[np.ndarray]]:
    model = FenceModel(num_segments=12, num_robots=3, tau=1, penetration_time=5, p_detect=0.9,
                       overlap=1, coupling="coordinated")
    rng = np.random.default_rng(1)
    return model, [rng.uniform(0.2, 0.9, (d, 2)) for d in model.territory_lengths]


def _large(coupling: Literal["coordinated", "independent"]) -> FenceModel:
    return FenceModel(num_segments=40, num_robots=8, tau=1, penetration_time=5, p_detect=0.9,
                      overlap=1, coupling=coupling)


@pytest.mark.parametrize("coupling", ["coordinated", "independent"])
@pytest.mark.parametrize("objective", ["strong_avg", "weak"])
def test_estimate_agrees_with_the_exact_value(
        objective: str, coupling: Literal["coordinated", "independent"]) -> None:
    model, pols = _small()
    model = dataclasses.replace(model, coupling=coupling)
    exact = team_value(model, pols, objective)
    estimate = coordinated_estimate(model, pols, objective, patrols=64, steps=800, seed=11)
    assert estimate.standard_error > 0.0
    assert abs(estimate.value - exact) <= Z * estimate.standard_error, (estimate, exact)


@pytest.mark.parametrize("objective", ["strong_avg", "weak"])
def test_estimate_at_scale_lies_within_the_exact_bounds(objective: str) -> None:
    """k = 8 under the shared draw: the exact value is refused, the bounds are exact, and the
    estimate must lie within them up to its sampling error."""
    model = _large("coordinated")
    rng = np.random.default_rng(0)  # one table per robot: the joint chain is large
    pols = [rng.uniform(0.3, 0.9, (d, 2)) for d in model.territory_lengths]
    bounds = team_bounds(model, pols, objective)
    assert not bounds.exact
    estimate = coordinated_estimate(model, pols, objective, patrols=48, steps=600, seed=5)
    assert bounds.covers(estimate.value, tol=Z * estimate.standard_error), (bounds, estimate)
    if objective == "strong_avg":  # here the estimate is the informative one
        assert 2 * estimate.half_width < bounds.width


def test_estimate_at_scale_agrees_with_the_structured_value() -> None:
    """k = 8 with independent draws, where the value is exact by structure."""
    model = _large("independent")
    exact = team_value(model, 0.6, "weak")
    estimate = coordinated_estimate(model, 0.6, "weak", patrols=48, steps=600, seed=6)
    assert abs(estimate.value - exact) <= Z * estimate.standard_error


def test_estimate_is_labelled() -> None:
    estimate = ValueEstimate("weak", 0.5, 0.01, 64, 100, 10)
    assert estimate.describe(2) == "≈ 0.50 ± 0.02 (Monte Carlo estimate, 95% CI, 64 patrols)"
    assert estimate.to_json()["estimate"] is True
    assert estimate.label == "Monte Carlo estimate"


@pytest.mark.parametrize("kwargs,parameter", [
    ({"objective": "strong"}, "objective"), ({"patrols": 1}, "patrols"),
    ({"steps": 0}, "steps"), ({"burn_in": -1}, "burn_in"), ({"policies": "x"}, "policies"),
    ({"policies": 1.0}, "policies")])
def test_bad_input_is_refused(kwargs: dict[str, object], parameter: str) -> None:
    model, _ = _small()
    call: dict[str, object] = {"policies": 0.5, "objective": "weak", "steps": 5}
    call.update(kwargs)
    with pytest.raises(ParameterError) as info:
        coordinated_estimate(model, **call)  # type: ignore[arg-type]
    assert info.value.parameter == parameter


def _k8_env() -> object:
    from fence_env import fence_patrol_v0

    return fence_patrol_v0.parallel_env(num_segments=40, num_robots=8, overlap=1, tau=1,
                                        coupling="coordinated", penetration_time=5,
                                        p_detect=0.9, intruder="full_knowledge")


def test_score_policy_is_exact_where_the_reachable_chain_is_small() -> None:
    """One policy for every robot on the k = 8 fence under the shared draw, where team_value
    refuses: the reachable joint chain is small, so score_policy's values are exact (floats,
    not estimates), team_bounds' exact value."""
    from fence_env.scoring import score_policy

    def policy(agent: str, observations: np.ndarray) -> np.ndarray:
        return np.tile([0.6, 0.4], (observations.shape[0], 1))

    score = score_policy(_k8_env(), policy, draws="env", references=False)  # type: ignore[arg-type]
    for objective in ("strong_avg", "weak"):
        value = score.objectives[objective]
        assert type(value) is float
        bounds = team_bounds(score.model, list(score.tables or ()), objective)
        assert bounds.exact and value == bounds.lower


def test_score_policy_estimates_lie_within_the_exact_bounds() -> None:
    """fence_env.score_policy's own Monte Carlo (the engine with its intruders: an
    implementation independent of this estimator) on the k = 8 fence under the shared draw,
    one policy per robot (its reachable joint chain is large): labelled estimates, within
    team_bounds up to 5.5 of their standard errors (the 95% interval / 2 / 1.96), and the
    bounds named in the notes."""
    from fence_env.scoring import Estimate, score_policy

    def policy(agent: str, observations: np.ndarray) -> np.ndarray:
        p = 0.3 + 0.05 * int(agent.rsplit("_", 1)[-1])  # another table for every robot
        return np.tile([p, 1.0 - p], (observations.shape[0], 1))

    score = score_policy(_k8_env(), policy, draws="env", references=False,  # type: ignore[arg-type]
                         mc_fences=64, mc_steps=100, seed=2)
    for objective in ("strong_avg", "weak"):
        estimate = score.objectives[objective]
        assert isinstance(estimate, Estimate)  # labelled as an estimate, not an exact value
        bounds = team_bounds(score.model, list(score.tables or ()), objective)
        assert not bounds.exact
        se = (estimate.high - estimate.low) / (2 * 1.959963984540054)
        assert bounds.covers(float(estimate), tol=Z * se), (objective, bounds, estimate)
        assert any(note.startswith(objective) and "(exact bounds)" in note
                   for note in score.notes), score.notes
