"""Patient strikes in the MARL trainer's strike episodes (team observations, timed intruder).

A patient intruder arrives at a joint state drawn from the joint policy's long-run
frequencies, watches at most H moves and strikes at its optimal stopping time (``W_0 = m``,
``W_h = min(m, E W_{h-1}(next))`` on the joint chain); the strike then runs as an ordinary
strike episode, so an episode's mean return is the exact patient value ``sum_S pi(S) W_H(S)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from analytic.errors import ParameterError
from analytic.model import FenceModel
from fence_env.intruders import JointKnowledge, joint_knowledge

pytest.importorskip("torchrl", minversion="0.15")

from agents.training import marl
from agents.training.marl import (
    MarlArgs,
    TeamObservations,
    _bind_joint,
    _default_engine,
    _JointStates,
    _Strikes,
    joint_stopping_values,
    patient_schedule,
)

#: k = 2 on 8 segments, sensing one segment ahead at 0.5, t = 6 (as the strike tests')
AHEAD = FenceModel(8, 2, 1, 6, 0.9, sensing={0: 0.9, 1: 0.5})
#: the smallest team: k = 2 on 6 segments, t = 4
TINY = FenceModel(6, 2, 1, 4, 0.9)


def _chain(model: FenceModel, straight: np.ndarray) -> tuple[Any, np.ndarray]:
    from analytic.joint import _joint_policy_chain

    return _joint_policy_chain(model, straight, None)


def _strong(knowledge: JointKnowledge, model: FenceModel) -> np.ndarray:
    """The strong value of every joint state: the least ppd over its free segments."""
    occupied = np.zeros(knowledge.ppd.shape, dtype=bool)
    for r in range(model.num_robots):
        pos = knowledge.states[:, r, 0]
        occupied[np.arange(pos.size), model.territories[r][0] + pos] = True  # lower end + pos
    strong = np.where(occupied, np.inf, knowledge.ppd).min(axis=1)
    return np.where(np.isfinite(strong), strong, 1.0)


def _patient(model: FenceModel, fences: int, patience: int, seed: int
             ) -> tuple[_Strikes, np.ndarray, JointKnowledge]:
    """Strike episodes at patience H on a bound engine told a random joint policy."""
    joint = _JointStates.of(model)
    policy = np.random.default_rng(seed).uniform(0.1, 0.9, size=(joint.flat.shape[0],
                                                                 model.num_robots))
    engine = _default_engine(model, fences, "full_knowledge_timed", 0.0)
    _, knowledge = _bind_joint(engine, TeamObservations(model, "team"), joint, policy)
    assert knowledge is not None
    strikes = _Strikes(engine, joint, 0.05)
    strikes.patience = patience
    strikes.plan(knowledge, engine.intruder.fence_values(joint.triples),  # type: ignore[attr-defined]
                 policy)
    return strikes, policy, knowledge


def test_stopping_values_match_a_search_over_every_path() -> None:
    """``W_H`` by the recursion over the joint chain equals the best stopping rule found by
    following every path of H moves from each joint state (a tree search, memo-free)."""
    joint = _JointStates.of(TINY)
    policy = np.random.default_rng(4).uniform(0.05, 0.95, size=(joint.flat.shape[0], 2))
    chain, prob = _chain(TINY, policy)
    strong = _strong(joint_knowledge(TINY, policy), TINY)
    patience = 3
    values, strike = joint_stopping_values(strong, chain.succ, prob, patience)

    def best(state: int, left: int) -> float:
        if left == 0:
            return float(strong[state])
        watch = sum(p * best(int(s), left - 1)
                    for s, p in zip(chain.succ[state], prob[state], strict=True) if p > 0)
        return min(float(strong[state]), watch)

    for state in range(0, chain.n, 7):
        assert values[patience, state] == pytest.approx(best(state, patience), abs=1e-12)
    assert strike[0].all()
    assert np.array_equal(strike[patience], values[patience] >= strong)
    assert (values[patience] < strong - 1e-6).any()  # some states are worth waiting in
    assert np.all(np.diff(values, axis=0) <= 1e-15)  # more patience, never a better state


def test_one_robot_team_has_the_section_patient_values() -> None:
    """On a one-robot team the joint chain is the section's chain: ``W_H`` is
    :meth:`analytic.objectives.PolicyChain.patient_values` state by state."""
    from analytic.objectives import PolicyChain

    model = FenceModel(6, 1, 2, 5, 0.8)
    joint = _JointStates.of(model)
    rng = np.random.default_rng(2)
    table = rng.uniform(0.1, 0.9, size=(6, 2))
    triples = joint.triples[:, 0]
    policy = table[triples[:, 0], triples[:, 1]][:, None]
    chain, prob = _chain(model, policy)
    strong = _strong(joint_knowledge(model, policy), model)
    section = PolicyChain(model.section, table)
    for patience in (1, 4, 12):
        values, _ = joint_stopping_values(strong, chain.succ, prob, patience)
        exact = section.patient_values(patience)[triples[:, 0], triples[:, 1], triples[:, 2]]
        assert np.allclose(values[patience], exact, atol=1e-12)


def test_a_watching_intruder_strikes_exactly_when_its_stopping_rule_says() -> None:
    fences, patience = 3000, 4
    strikes, policy, _ = _patient(AHEAD, fences, patience, seed=1)
    rng = np.random.default_rng(5)
    strikes.start(np.arange(fences), rng)
    first = strikes.left < 0
    # at the arrival, with H steps left: strike where strike_now[H] says so
    assert np.array_equal(first, strikes.strike_now[patience, strikes.start_rows])
    assert first.any() and not first.all()  # both choices occur
    engine, waited = strikes.engine, np.zeros(fences, dtype=np.int64)
    alive = np.ones(fences, dtype=bool)
    saw_wait = saw_strike = False
    while alive.any():
        before = strikes.left.copy()
        rows = strikes.row_of(engine.state)
        engine.step(rng.random((fences, 2)) >= policy[rows], rng)
        _, over = strikes.after_move(rng)
        watched = alive & (before >= 0)
        after = strikes.row_of(engine.state)
        struck = watched & (strikes.left < 0)
        # a watcher with h - 1 steps left decides by strike_now[h - 1] in the new state
        rule = strikes.strike_now[np.maximum(before - 1, 0), after]
        assert np.array_equal(struck, watched & rule)
        assert np.all(strikes.segment[struck] == strikes.best[after[struck]])
        saw_wait |= bool((watched & ~rule).any())
        saw_strike |= bool(struck.any())
        waited += watched
        alive &= ~over
    assert saw_wait and saw_strike
    assert waited.max() <= patience  # it strikes once its patience is spent


def test_patient_detection_share_is_the_exact_patient_value() -> None:
    """The share of patient episodes detected is ``sum_S pi(S) W_H(S)`` (the long-run law
    from :func:`fence_env.intruders.joint_knowledge`) within 4 binomial standard errors."""
    fences, patience = 6000, 5
    strikes, policy, _ = _patient(AHEAD, fences, patience, seed=3)
    rng = np.random.default_rng(11)
    strikes.start(np.arange(fences), rng)
    engine = strikes.engine
    alive = np.ones(fences, dtype=bool)
    detected = np.zeros(fences, dtype=bool)
    while alive.any():
        rows = strikes.row_of(engine.state)
        engine.step(rng.random((fences, 2)) >= policy[rows], rng)
        hit, over = strikes.after_move(rng)
        detected |= alive & hit
        alive &= ~over
    average = joint_knowledge(AHEAD, policy, average=True)
    assert average.frequencies is not None
    chain, prob = _chain(AHEAD, policy)
    values, _ = joint_stopping_values(_strong(average, AHEAD), chain.succ, prob, patience)
    exact = float(average.frequencies @ values[patience])
    error = np.sqrt(exact * (1 - exact) / fences)  # binomial standard error of the share
    assert abs(detected.mean() - exact) <= 4 * error
    # the watching is worth something: the value of an intruder striking on arrival is above
    assert float(average.frequencies @ values[0]) > exact + 8 * error


def test_schedule_ladders_then_strikes_at_infinite_patience() -> None:
    args = MarlArgs(observe="team", intruder="full_knowledge_timed", episodes="strike",
                    patient_share=0.5, patient_rungs=3)
    patience = patient_schedule(args, AHEAD, 12)  # H = N // k = 4
    assert [patience(i) for i in range(12)] == [4, 4, 8, 8, 16, 16] + [None] * 6
    off = patient_schedule(MarlArgs(), AHEAD, 12)
    assert all(off(i) is None for i in range(12))
    given = patient_schedule(dataclass_replace(args, patient_patience=2, patient_rungs=1),
                             AHEAD, 10)
    assert [given(i) for i in range(10)] == [2] * 5 + [None] * 5


def dataclass_replace(args: MarlArgs, **changes: Any) -> MarlArgs:
    import dataclasses

    return dataclasses.replace(args, **changes)


def test_patient_settings_are_checked() -> None:
    team: dict[str, Any] = {"observe": "team", "intruder": "full_knowledge_timed",
                            "episodes": "strike"}
    for name, value in (("patient_share", 1.5), ("patient_share", float("nan")),
                        ("patient_patience", -2), ("patient_rungs", 0),
                        ("patient_rungs", 2.0)):
        with pytest.raises(ParameterError, match=name):
            MarlArgs(**{**team, "patient_share": 0.5, name: value})
    with pytest.raises(ParameterError, match="patient_share"):
        MarlArgs(patient_share=0.5)  # arrival episodes have no strikes to be patient in
    with pytest.raises(ParameterError, match="patient_rungs"):
        MarlArgs(**team, patient_share=0.5, patient_patience=1000, patient_rungs=12)


class _TodaysStrikes(_Strikes):
    """The strike episodes as they were before patient strikes (a reference written for
    this test): start and check exactly as then."""

    def start(self, fences: Any, rng: np.random.Generator, rows: Any = None) -> None:
        if rows is None:
            rows = self.rows[rng.choice(self.rows.size, size=fences.size, p=self.weights)]
        self.engine.reset(rng, start=self.joint.triples[rows], envs=fences)
        self.start_rows[fences] = rows
        self.segment[fences] = self.best[rows]
        self.done_checks[fences] = 1
        mask = np.zeros(self.engine.num_envs, dtype=bool)
        mask[fences] = True
        self.pending[fences] = self.engine.detect(self.segment, mask, rng)[fences]

    def after_move(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        every = np.ones(self.engine.num_envs, dtype=bool)
        detected = self.engine.detect(self.segment, every, rng) | self.pending
        self.pending[:] = False
        self.done_checks += 1
        return detected, detected | (self.done_checks >= self.checks)


def _run(args: MarlArgs) -> tuple[np.ndarray, list[float]]:
    result = marl.train_marl(args, AHEAD)
    joint = _JointStates.of(AHEAD)
    table = marl.read_joint_table(result.actor, result.observations, joint.flat)
    return table, [update.mean_reward for update in result.history]


def test_the_phase_off_reproduces_the_strike_episodes_of_before(
        monkeypatch: pytest.MonkeyPatch) -> None:
    args = MarlArgs(observe="team", intruder="full_knowledge_timed", episodes="strike",
                    algorithm="mappo", total_steps=4 * 8 * 2 * 16, num_fences=8,
                    rollout_steps=16, gamma=1.0, gae_lambda=1.0, seed=3)
    table, rewards = _run(args)
    with monkeypatch.context() as patch:
        patch.setattr(marl, "_Strikes", _TodaysStrikes)
        before, before_rewards = _run(args)
    assert np.array_equal(table, before) and rewards == before_rewards
    patient, patient_rewards = _run(dataclass_replace(args, patient_share=0.5))
    assert patient_rewards != rewards  # the phase on: other episodes
    assert patient.shape == table.shape
