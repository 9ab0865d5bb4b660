"""Exact best-response intruders: their exact values, and their Monte Carlo success rates in
the intruder-agent env against the exact numbers."""

from __future__ import annotations

import numpy as np
import pytest

import fence_env
from agents.best_response import (
    BlindBestResponse,
    FullBestResponse,
    best_response,
    blind_value,
    clustered_rate,
    decode_full_observation,
    exact_value,
    measure_attacker,
    strong_value,
)
from analytic.model import DEFAULT_FENCE, FenceModel
from analytic.objectives import average_ppd, long_run_frequencies
from analytic.ppd import ppd_table
from fence_env.adversary import INTRUDER_AGENT

SMALL = FenceModel(num_segments=10, num_robots=2, tau=1, penetration_time=6, p_detect=0.8)


def test_published_values_of_the_sweep() -> None:
    # docs/model.md: for the default model the sweep's blind value is 0.793125, its strong value 0
    sec = DEFAULT_FENCE.section
    assert blind_value(sec, 1.0) == pytest.approx(0.793125, abs=1e-12)
    assert strong_value(sec, 1.0) == 0.0
    assert exact_value(sec, 1.0, "full") == 0.0


def test_blind_value_is_least_average_ppd() -> None:
    sec = SMALL.section
    table = np.linspace(0.2, 0.9, 2 * sec.d).reshape(sec.d, 2)
    freq = long_run_frequencies(sec.d, sec.tau, table)
    a = average_ppd(freq, ppd_table(sec.d, sec.t, sec.tau, sec.p_d, table, "line"))
    assert blind_value(sec, table) == pytest.approx(a.min(), abs=1e-12)
    assert BlindBestResponse(SMALL, table).segment == int(np.argmin(a))


@pytest.mark.parametrize("tau", [0, 1, 2])
def test_decode_full_observation_round_trip(tau: int) -> None:
    # tau = 0 (issue 21): a robot's vector has d + 2 + max(tau, 1) entries
    env = fence_env.parallel_env(intruder="agent", intruder_view="full", num_segments=12,
                                 num_robots=3, tau=tau, penetration_time=4)
    obs, _ = env.reset(seed=4)
    for _ in range(30):
        flat = decode_full_observation(obs[INTRUDER_AGENT]["observation"][None, :], env.model)
        assert flat.tolist() == [env.engine.state[0].tolist()]
        obs, *_ = env.step({**{a: 1 for a in env.robots}, INTRUDER_AGENT: 0})


@pytest.mark.parametrize("view", ["full", "blind"])
def test_best_response_plays_the_pettingzoo_env_without_masked_actions(view: str) -> None:
    env = fence_env.parallel_env(intruder="agent", intruder_view=view, num_segments=10,
                                 num_robots=2, penetration_time=6, defender_policy=0.6,
                                 max_cycles=300)
    attacker = best_response(env.model, 0.6, view)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=1)
    attacks = 0
    while env.agents:
        mine = obs[INTRUDER_AGENT]
        action = int(attacker.act(mine["observation"][None], mine["action_mask"][None] > 0,
                                  rng)[0])
        robots = {a: int(rng.random() >= 0.6) for a in env.robots}
        obs, _, _, _, infos = env.step({**robots, INTRUDER_AGENT: action})
        assert infos[INTRUDER_AGENT]["refused"] == 0
        attacks += infos[INTRUDER_AGENT]["started"]
    assert attacks > 5


@pytest.mark.parametrize("view", ["full", "blind"])
@pytest.mark.parametrize("straight", [1.0, 0.6])
def test_best_response_success_rate_matches_exact(view: str, straight: float) -> None:
    # Monte Carlo over 192 fences x 500 steps; tolerance: 4 clustered standard errors
    # (the interval's half-width / 1.96 * 4) plus a little for the exact ties.
    stats = measure_attacker(SMALL, straight, view, best_response(SMALL, straight, view),
                             num_envs=192, steps=500, seed=11)
    se = (stats.ci_high - stats.ci_low) / (2 * 1.96)
    assert stats.attacks > 1000
    assert abs(stats.success_rate - stats.exact_best) <= 4 * se + 1e-9
    assert stats.exact_best == pytest.approx(1 - exact_value(SMALL.section, straight, view))


def test_full_best_response_waits_for_the_weakest_state() -> None:
    attacker = FullBestResponse(SMALL, 0.6)
    waiting = best_response(SMALL, 0.6, "full")
    assert isinstance(waiting, FullBestResponse) and waiting.value == attacker.value
    # an attacker that strikes at once does worse than the one that waits
    class Eager:
        name = "eager"

        def act(self, observation: np.ndarray, mask: np.ndarray,
                rng: np.random.Generator) -> np.ndarray:
            flat = decode_full_observation(observation, SMALL)
            values = attacker._rows[flat].reshape(flat.shape[0], -1)
            seg = values.argmin(axis=1)
            return np.where(mask[np.arange(len(seg)), 1 + seg], 1 + seg, 0)

    eager = measure_attacker(SMALL, 0.6, "full", Eager(), num_envs=64, steps=300, seed=2)
    best = measure_attacker(SMALL, 0.6, "full", attacker, num_envs=64, steps=300, seed=2)
    assert eager.ci_high < best.ci_low


def test_clustered_rate() -> None:
    rate, se = clustered_rate([1, 2, 3], [2, 4, 6])
    assert rate == 0.5 and se == 0.0
    assert np.isnan(clustered_rate([0], [0])[0])
