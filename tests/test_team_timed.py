"""The timed and blind intruders told a joint policy (team observations) use its exact values.

A joint policy (each robot's straight-probability read from the whole joint state) has no
per-robot table; ``set_joint_policy`` tells the knowledge-based intruders the policy itself, and
they use :func:`fence_env.intruders.joint_knowledge`, checked here against the exact joint
evaluator (:mod:`analytic.joint`), against a Monte Carlo of the engine, and inside the MARL
trainer (the threshold it trained against is the exact value it reports).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from analytic.errors import ParameterError
from analytic.joint import joint_policy_ppd, joint_policy_value, joint_states
from analytic.model import FenceModel, flat_state
from analytic.team import team_value
from fence_env.engine import FenceEngine
from fence_env.intruders import (
    BlindIntruder,
    FullKnowledgeTimedIntruder,
    PartialKnowledgeIntruder,
    joint_knowledge,
)

#: k = 2 on 8 segments, overlap 1 (territories of 5 segments), t = 8: 50 joint states
OVERLAP = FenceModel(8, 2, 1, 8, 0.9, overlap=1)
#: k = 3, sensing one segment ahead, independent draws
AHEAD_K3 = FenceModel(9, 3, 1, 6, 0.9, sensing={0: 0.9, 1: 0.5}, coupling="independent")


def _joint_policy(model: FenceModel, seed: int, certain: float = 0.3) -> np.ndarray:
    """A joint policy with a share ``certain`` of its entries exactly 0 or 1 (so some joint
    states can be transient)."""
    rng = np.random.default_rng(seed)
    n = joint_states(model).shape[0]
    q = rng.uniform(0.1, 0.9, size=(n, model.num_robots))
    mask = rng.random(q.shape) < certain
    q[mask] = rng.integers(0, 2, size=int(mask.sum()))
    return q


def _bound(model: FenceModel, intruder: str, num_envs: int = 1) -> FenceEngine:
    """An engine bound with some per-robot tables (the constant patrol), as the trainer binds
    the mean tables before it tells the joint policy."""
    engine = FenceEngine(model, num_envs=num_envs, intruder=intruder, reward_mode="team")
    engine.set_defender_policy([np.full((d, 2), 0.8) for d in model.territory_lengths])
    return engine


def _free(model: FenceModel, states: np.ndarray) -> np.ndarray:
    """(n, N): the segments no robot stands on in each joint state."""
    first = np.array([a for a, _ in model.territories])
    free = np.ones((states.shape[0], model.num_segments), dtype=bool)
    free[np.arange(states.shape[0])[:, None], first[None, :] + states[:, :, 0]] = False
    return free


def _timed(engine: FenceEngine) -> FullKnowledgeTimedIntruder:
    assert isinstance(engine.intruder, FullKnowledgeTimedIntruder)
    return engine.intruder


@pytest.mark.parametrize(("model", "seed"), [(OVERLAP, 3), (OVERLAP, 4), (OVERLAP, 5),
                                             (AHEAD_K3, 0), (AHEAD_K3, 1)])
def test_joint_knowledge_is_the_exact_joint_evaluator(model: FenceModel, seed: int) -> None:
    q = _joint_policy(model, seed)
    fast = joint_knowledge(model, q)
    full = joint_knowledge(model, q, average=True)
    np.testing.assert_array_equal(fast.states, joint_states(model))
    np.testing.assert_allclose(fast.ppd, joint_policy_ppd(model, q), rtol=0, atol=1e-12)
    # the recurrent states without the stationary law are those with it
    np.testing.assert_array_equal(fast.recurrent, full.recurrent)
    assert fast.average_ppd is None and full.average_ppd is not None
    assert fast.strong == pytest.approx(joint_policy_value(model, q, "strong"), abs=1e-12)
    assert full.average_ppd.min() == pytest.approx(joint_policy_value(model, q, "blind"),
                                                   abs=1e-12)
    assert full.frequencies is not None and fast.frequencies is None
    assert full.frequencies.sum() == pytest.approx(1.0, abs=1e-12)
    assert (full.frequencies[~full.recurrent] == 0).all()  # transient: never in the long run
    # strong_avg is the long-run average of the strong value: the same law
    strong_rows = np.where(_free(model, full.states), full.ppd, np.inf).min(axis=1)
    strong_rows = np.where(np.isfinite(strong_rows), strong_rows, 1.0)
    assert full.frequencies @ strong_rows == pytest.approx(
        joint_policy_value(model, q, "strong_avg"), abs=1e-12)


def test_some_joint_policies_leave_transient_states() -> None:
    """The cases above include a policy whose certain choices leave joint states out of the
    closed classes (so the recurrence test is not vacuous)."""
    assert not joint_knowledge(OVERLAP, _joint_policy(OVERLAP, 4)).recurrent.all()


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_timed_intruder_strikes_only_at_the_joint_policys_weakest_recurrent_states(
        seed: int) -> None:
    model = OVERLAP
    q = _joint_policy(model, seed)
    intruder = _timed(_bound(model, "full_knowledge_timed"))
    per_robot_threshold = intruder.threshold
    states = joint_states(model)
    knowledge = intruder.set_joint_policy(states, q)
    exact = joint_policy_value(model, q, "strong")
    assert intruder.threshold == pytest.approx(exact, abs=1e-12)
    assert abs(per_robot_threshold - exact) > 1e-3  # the per-robot tables' would be wrong
    choice = intruder.choose(states, np.random.default_rng(0))
    struck = choice >= 0
    assert struck.any()
    assert knowledge.recurrent[struck].all()
    # every strike meets the strong value exactly: the ppd of the chosen segment
    met = knowledge.ppd[np.flatnonzero(struck), choice[struck]]
    np.testing.assert_allclose(met, exact, rtol=0, atol=intruder.tolerance + 1e-12)
    # and every recurrent state at the strong value is struck
    free = _free(model, states)
    weakest = np.where(free, knowledge.ppd, np.inf).min(axis=1) <= exact + intruder.tolerance
    np.testing.assert_array_equal(struck, weakest & knowledge.recurrent)


def test_a_transient_weak_state_is_not_struck() -> None:
    """Seed 4 leaves two joint states transient; the timed intruder of a joint policy waits
    there even where their strong value is lower (the objective is over recurrent states)."""
    q = _joint_policy(OVERLAP, 4)
    engine = _bound(OVERLAP, "full_knowledge_timed")
    states = joint_states(OVERLAP)
    knowledge = _timed(engine).set_joint_policy(states, q)
    transient = np.flatnonzero(~knowledge.recurrent)
    choice = _timed(engine).choose(states[transient], np.random.default_rng(1))
    assert (choice == -1).all()


def test_a_new_bind_forgets_the_joint_policy() -> None:
    q = _joint_policy(OVERLAP, 3)
    engine = _bound(OVERLAP, "full_knowledge_timed")
    states = joint_states(OVERLAP)
    _timed(engine).set_joint_policy(states, q)
    engine.set_defender_policy([np.full((d, 2), 0.6) for d in OVERLAP.territory_lengths])
    assert _timed(engine).threshold == pytest.approx(
        team_value(OVERLAP, 0.6, "strong"), abs=1e-12)


@pytest.mark.parametrize("name", ["blind", "partial_knowledge"])
def test_average_intruders_told_a_joint_policy_use_its_long_run_average(name: str) -> None:
    model = AHEAD_K3
    q = _joint_policy(model, 1)
    engine = _bound(model, name)
    intruder = engine.intruder
    assert isinstance(intruder, BlindIntruder | PartialKnowledgeIntruder)
    states = joint_states(model)
    knowledge = intruder.set_joint_policy(states, q)
    assert knowledge.average_ppd is not None
    np.testing.assert_array_equal(intruder.average_ppd, knowledge.average_ppd)
    assert intruder.average_ppd.min() == pytest.approx(joint_policy_value(model, q, "blind"),
                                                       abs=1e-12)
    if name == "blind":  # it picks a segment of least long-run average ppd, occupied or not
        picks = intruder.choose(states[:20], np.random.default_rng(0))
        np.testing.assert_allclose(knowledge.average_ppd[picks], knowledge.average_ppd.min(),
                                   rtol=0, atol=1e-12)


def test_set_joint_policy_refuses_other_states_and_the_papers_layout() -> None:
    q = _joint_policy(OVERLAP, 3)
    engine = _bound(OVERLAP, "full_knowledge_timed")
    with pytest.raises(ParameterError, match="states must be the joint policy's"):
        _timed(engine).set_joint_policy(joint_states(OVERLAP)[::-1], q)  # another order
    paper = FenceEngine(FenceModel(8, 2, 1, 8, 0.9), num_envs=1,
                        intruder="full_knowledge_timed", reward_mode="team")
    with pytest.raises(ParameterError, match="team models"):
        _timed(paper).set_joint_policy(joint_states(paper.model), q)


def test_engine_monte_carlo_detects_at_the_joint_strong_value() -> None:
    """The engine run with a joint policy (independent draws given the joint state) against
    the timed intruder told it: the detected share of its strikes is the exact ``strong``
    value. Fixed seed; tolerance 4 standard errors of the ratio estimate, the standard error
    from the per-fence counts (fences are independent; intruders within a fence need not
    be)."""
    model = OVERLAP
    rng = np.random.default_rng(11)
    states = joint_states(model)
    q = rng.uniform(0.3, 0.95, size=(states.shape[0], model.num_robots))
    b = 256
    engine = FenceEngine(model, num_envs=b, intruder="full_knowledge_timed",
                         attack_rate=0.5, reward_mode="team")
    engine.set_defender_policy([np.full((d, 2), 0.8) for d in model.territory_lengths])
    exact = _timed(engine).set_joint_policy(states, q).strong
    assert exact > 0.1  # a value with something to detect
    sizes = tuple(2 * d for d in model.territory_lengths)  # flat states per robot (tau 1)
    row_of = np.full(int(np.prod(sizes)), -1, dtype=np.int64)
    flat = flat_state(states[..., 0], states[..., 1], states[..., 2], model.tau)
    row_of[np.ravel_multi_index(tuple(flat.T), sizes)] = np.arange(states.shape[0])
    detected = np.zeros(b)
    finished = np.zeros(b)
    engine.reset(rng)
    for _ in range(600):
        now = engine.states()
        code = np.ravel_multi_index(tuple(flat_state(now[..., 0], now[..., 1], now[..., 2],
                                                     model.tau).reshape(-1, 2).T), sizes)
        straight = q[row_of[code]]
        step = engine.step(rng.random((b, model.num_robots)) >= straight, rng)
        detected += step.detected
        finished += step.detected + step.penetrated
    total = finished.sum()
    assert total > 1000
    share = detected.sum() / total
    se = np.sqrt(np.sum((detected - share * finished) ** 2)) / total
    assert abs(share - exact) <= 4 * se, (share, exact, se)


def test_trained_joint_policys_intruder_threshold_is_the_reported_exact_value() -> None:
    """Inside the trainer: after the last update the timed intruder's threshold is the exact
    ``strong`` value of the learned joint table, the number the trainer reports."""
    pytest.importorskip("torchrl", minversion="0.15")
    from agents.training.marl import (
        MarlArgs,
        joint_flat_states,
        joint_scores,
        read_joint_table,
        train_marl,
    )

    model = FenceModel(8, 2, 1, 6, 0.9, overlap=1, sensing={0: 0.9, 1: 0.5})
    engines: list[FenceEngine] = []

    def factory(fence: FenceModel, num_fences: int, intruder: str,
                attack_rate: float) -> FenceEngine:
        engines.append(FenceEngine(fence, num_envs=num_fences, intruder=intruder,
                                   attack_rate=attack_rate, reward_mode="team"))
        return engines[-1]

    args = MarlArgs(observe="team", intruder="full_knowledge_timed", total_steps=2 * 8 * 16 * 2,
                    num_fences=8, rollout_steps=16, epochs=1, minibatches=2, hidden_size=16,
                    seed=3)
    result = train_marl(args, model, engine_factory=factory)
    table = read_joint_table(result.actor, result.observations, joint_flat_states(model))
    reported = joint_scores(model, table)["full_knowledge_timed"]
    assert reported > 0.0
    assert _timed(engines[0]).threshold == pytest.approx(reported, abs=1e-9)
    assert reported == pytest.approx(joint_policy_value(model, table, "strong"), abs=1e-12)


def test_timed_intruder_of_own_observations_at_scale_is_the_structured_value() -> None:
    """Own observations under independent draws (per-robot tables) on k = 16 robots: the
    timed intruder's threshold and the blind intruder's least average are the structured exact
    values (no joint chain, no mean tables)."""
    k = 16
    model = FenceModel(6 * k, k, 1, 8, 0.9, overlap=1, coupling="independent")
    rng = np.random.default_rng(0)
    tables = [rng.uniform(0.3, 0.95, size=(d, 2)) for d in model.territory_lengths]
    timed = FenceEngine(model, num_envs=2, intruder="full_knowledge_timed", reward_mode="team")
    timed.set_defender_policy(tables)
    assert _timed(timed).threshold == team_value(model, tables, "strong")
    assert _timed(timed).threshold > 0.0
    blind = FenceEngine(model, num_envs=2, intruder="blind", reward_mode="team")
    blind.set_defender_policy(tables)
    assert isinstance(blind.intruder, BlindIntruder)
    assert blind.intruder.average_ppd.min() == pytest.approx(
        team_value(model, tables, "blind"), abs=1e-12)


def test_train_py_timed_run_with_team_observations_reports_the_exact_value(
        tmp_path: Path) -> None:
    """A train.py run against the timed intruder with team observations: metrics.json's
    exact value is the joint chain's value of the saved actor's joint table."""
    pytest.importorskip("torchrl", minversion="0.15")
    from agents.training import patrol
    from agents.training.marl import joint_flat_states, load_actor, read_joint_table

    flags = ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "6",
             "--overlap", "1", "--sensing", "0:0.9,1:0.5", "--algorithm", "mappo",
             "--observe", "team", "--intruder", "full_knowledge_timed", "--timed-episodes",
             "arrivals", "--no-evaluate", "--no-progress-bar", "--runs-dir", str(tmp_path),
             "--run-name", "timed", "--total-timesteps", "128"]
    assert patrol.main(flags) == 0
    import json

    metrics = json.loads((tmp_path / "timed" / "metrics.json").read_text())
    actor, observe, model = load_actor(tmp_path / "timed")
    table = read_joint_table(actor, observe, joint_flat_states(model))
    assert metrics["team_scores"]["exact"]["full_knowledge_timed"] == pytest.approx(
        joint_policy_value(model, table, "strong"), abs=1e-12)
