"""Strike episodes of the MARL trainer against the timed intruder (team observations).

Each episode starts at a recurrent joint state drawn by a softmin over its strong value, the
intruder striking at once at the state's weakest free segment; its return is 1 exactly when
the strike is detected, so its mean from one state is that state's exact ppd there.
"""

from __future__ import annotations

import numpy as np
import pytest

from analytic.errors import ParameterError
from analytic.model import FenceModel
from fence_env.intruders import JointKnowledge

pytest.importorskip("torchrl", minversion="0.15")

from agents.training.marl import (
    MarlArgs,
    TeamObservations,
    _bind_joint,
    _default_engine,
    _JointStates,
    _Strikes,
)

#: k = 2 on 8 segments, sensing one segment ahead at 0.5, t = 6
AHEAD = FenceModel(8, 2, 1, 6, 0.9, sensing={0: 0.9, 1: 0.5})


def _strikes(model: FenceModel, fences: int, temperature: float, seed: int
             ) -> tuple[_Strikes, np.ndarray, dict[tuple[int, ...], int], JointKnowledge]:
    """A bound engine of ``fences`` fences told a random joint policy, its strike episodes,
    the policy and the lookup of a joint state's row by its flat codes."""
    joint = _JointStates.of(model)
    policy = np.random.default_rng(seed).uniform(0.1, 0.9, size=(joint.flat.shape[0],
                                                                 model.num_robots))
    engine = _default_engine(model, fences, "full_knowledge_timed", 0.0)
    _, knowledge = _bind_joint(engine, TeamObservations(model, "team"), joint, policy)
    assert knowledge is not None
    strikes = _Strikes(engine, joint, temperature)
    strikes.plan(knowledge, engine.intruder.fence_values(joint.triples))  # type: ignore[attr-defined]
    rows = {tuple(int(v) for v in row): i for i, row in enumerate(joint.flat)}
    return strikes, policy, rows, knowledge


def test_episodes_start_at_the_drawn_recurrent_states_in_softmin_proportion() -> None:
    strikes, _, rows, knowledge = _strikes(AHEAD, 4000, 0.05, seed=0)
    rng = np.random.default_rng(1)
    strikes.start(np.arange(4000), rng)
    state_rows = np.array([rows[tuple(int(v) for v in row)] for row in strikes.engine.state])
    assert np.array_equal(state_rows, strikes.start_rows)  # the robots stand where drawn
    drawn = set(strikes.rows[strikes.weights > 0].tolist())
    assert set(state_rows.tolist()) <= drawn
    assert knowledge.recurrent[state_rows].all()
    # each start state's share is its softmin weight within 4 binomial standard errors
    share = np.bincount(np.searchsorted(strikes.rows, state_rows),
                        minlength=strikes.rows.size) / 4000
    error = np.sqrt(strikes.weights * (1 - strikes.weights) / 4000)
    assert np.all(np.abs(share - strikes.weights) <= 4 * error + 1e-12)
    assert len(drawn) > 1  # a positive temperature spreads the starts


def test_temperature_zero_starts_at_the_strong_value_only() -> None:
    strikes, _, _, knowledge = _strikes(AHEAD, 64, 0.0, seed=2)
    values = strikes.engine.intruder.fence_values(  # type: ignore[attr-defined]
        strikes.joint.triples).min(axis=1)
    strikes.start(np.arange(64), np.random.default_rng(0))
    assert np.allclose(values[strikes.start_rows], knowledge.strong, atol=1e-12)
    assert np.allclose(values[strikes.rows[strikes.weights > 0]], knowledge.strong, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 3])
def test_mean_return_from_one_state_is_its_exact_ppd(seed: int) -> None:
    fences = 6000
    strikes, policy, rows, knowledge = _strikes(AHEAD, fences, 0.05, seed=seed)
    start = int(strikes.rows[np.argmax(strikes.weights)])
    rng = np.random.default_rng(seed + 10)
    strikes.start(np.arange(fences), rng, rows=np.full(fences, start))
    engine = strikes.engine
    alive = np.ones(fences, dtype=bool)
    detected = np.zeros(fences, dtype=bool)
    moves = 0
    while alive.any():
        here = np.array([rows[tuple(int(v) for v in row)] for row in engine.state])
        turn = rng.random((fences, AHEAD.num_robots)) >= policy[here]  # independent draws
        engine.step(turn, rng)
        hit, over = strikes.after_move(rng)
        detected |= alive & hit
        alive &= ~over
        moves += 1
    assert moves <= AHEAD.penetration_time - 1  # t checks: the start state and t - 1 moves
    exact = knowledge.ppd[start, strikes.best[start]]
    # binomial standard error of the mean return; 4 of them
    error = np.sqrt(exact * (1 - exact) / fences)
    assert abs(detected.mean() - exact) <= 4 * error
    assert 0.05 < exact < 0.95  # a strike whose outcome is uncertain (the check can fail)


def test_strike_episodes_are_for_team_observations_against_the_timed_intruder() -> None:
    MarlArgs(observe="team", intruder="full_knowledge_timed", episodes="strike")
    with pytest.raises(ParameterError, match="episodes"):
        MarlArgs(observe="own", intruder="full_knowledge_timed", episodes="strike")
    with pytest.raises(ParameterError, match="episodes"):
        MarlArgs(observe="team", intruder="full_knowledge", episodes="strike")
    with pytest.raises(ParameterError, match="episodes"):
        MarlArgs(episodes="often")
    with pytest.raises(ParameterError, match="strike_temperature"):
        MarlArgs(strike_temperature=-1.0)


def test_train_py_runs_strike_episodes_undiscounted(tmp_path: object) -> None:
    """train.py with --timed-episodes strike: the run records strike episodes at gamma 1 and
    lambda 1, rewards are strike outcomes (a mean in [0, 1]) and its exact value is kept."""
    import json
    from pathlib import Path

    from agents.training import patrol

    folder = Path(str(tmp_path))
    flags = ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "6",
             "--sensing", "0:0.9,1:0.5", "--algorithm", "mappo", "--observe", "team",
             "--intruder", "full_knowledge_timed", "--timed-episodes", "strike",
             "--no-evaluate", "--no-progress-bar", "--runs-dir", str(folder),
             "--run-name", "strike", "--total-timesteps", "512", "--n-steps", "16",
             "--num-fences", "8"]
    assert patrol.main(flags) == 0
    config = json.loads((folder / "strike" / "config.json").read_text())
    assert config["marl"]["episodes"] == "strike"
    assert config["marl"]["gamma"] == 1.0 and config["marl"]["gae_lambda"] == 1.0
    metrics = json.loads((folder / "strike" / "metrics.json").read_text())
    rewards = [point["mean_reward"] for point in metrics["training"]["history"]]
    assert all(0.0 <= r <= 1.0 for r in rewards) and max(rewards) > 0.0
    assert "keep_best" in metrics["training"]


@pytest.mark.parametrize(("episodes", "observe"), [("strike", "team"), ("arrivals", "own")])
def test_observe_auto_observes_the_team_against_the_timed_intruder_with_strikes(
        episodes: str, observe: str) -> None:
    """Measured better (docs/results/teams.md): team observations with strike episodes; with
    arrival episodes own ones stay."""
    from agents.training import patrol
    from agents.training.marl import marl_args

    args = patrol.parse_args(["--num-segments", "8", "--num-robots", "2", "--overlap", "1",
                              "--algorithm", "mappo", "--intruder", "full_knowledge_timed",
                              "--timed-episodes", episodes])
    plan = patrol.prepare(args)
    assert plan.args.observe == observe
    settings = marl_args(plan.args, patrol._fence(plan.args))
    assert settings.episodes == ("strike" if observe == "team" else "arrivals")
