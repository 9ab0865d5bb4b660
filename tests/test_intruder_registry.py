"""The intruder registry: a model defined here, registered with one line, runs everywhere.

The toy model below is the worked example of docs/development.md ("Adding an intruder"): a
module with the class, and one ``register_intruder`` line.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from agents.exact import all_intruder_values, exact_intruders, intruder_value
from analytic.errors import ParameterError
from analytic.model import FenceModel, IntArray, SectionModel
from analytic.objectives import model_value
from fence_env import fence_patrol_v0
from fence_env.engine import FenceEngine
from fence_env.intruder_base import (
    IntruderBase,
    IntruderHooks,
    IntruderSpec,
    WatchingIntruder,
    intruder_traits,
)
from fence_env.intruders import (
    INTRUDER_NAMES,
    INTRUDER_REGISTRY,
    FullKnowledgeTimedIntruder,
    RandomIntruder,
    make_intruder,
)
from fence_env.scoring import score_policy


class FirstFreeIntruder(IntruderBase):
    """Toy model: a uniformly random section, then a uniformly random free segment in it.

    On the paper's layout that is the random intruder's law (each section has d - 1 free
    segments), so its exact detected share is the ``weak`` objective.
    """

    name = "first_free"
    uses_ppd = False  # it never reads the ppd table: the engine builds none

    def choose(self, states: IntArray, rng: np.random.Generator) -> IntArray:
        model = self._require_model()
        k, d = model.num_robots, model.section_length
        m = states.shape[0]
        robot = rng.integers(0, k, size=m)
        rank = rng.integers(0, d - 1, size=m)  # among the d - 1 free segments of the section
        occupied = states[np.arange(m), robot, 0]
        return (robot * d + rank + (rank >= occupied)).astype(np.int64)


TOY = IntruderSpec(FirstFreeIntruder.name, FirstFreeIntruder, objective="weak",
                   description="a random section, then a random free segment in it")


@pytest.fixture
def toy() -> Iterator[IntruderSpec]:
    # the one registry line (here for the duration of a test, so other tests see the built-ins)
    with INTRUDER_REGISTRY.registered(TOY) as spec:
        yield spec


def test_the_built_in_models_keep_their_names_and_order() -> None:
    assert INTRUDER_NAMES == ("random", "full_knowledge", "full_knowledge_timed",
                              "partial_knowledge", "blind")
    assert INTRUDER_REGISTRY.objectives() == {"random": "weak", "full_knowledge": "strong_avg",
                                              "full_knowledge_timed": "strong",
                                              "blind": "blind"}
    assert exact_intruders() == INTRUDER_NAMES
    assert all(spec.description for spec in INTRUDER_REGISTRY)


def test_a_registered_toy_model_runs_in_the_env_and_is_scored_exactly(
        toy: IntruderSpec) -> None:
    assert "first_free" in INTRUDER_REGISTRY and isinstance(make_intruder("first_free"),
                                                            FirstFreeIntruder)
    env = fence_patrol_v0.parallel_env(num_segments=12, num_robots=3, tau=1,
                                       penetration_time=4, intruder="first_free",
                                       attack_rate=1.0, record_intruders=True, max_cycles=50)
    env.reset(seed=0)
    arrived = 0
    for _ in range(50):
        env.step(dict.fromkeys(env.agents, 0))
        for record in env.finished_intruders:
            robot, local = divmod(record["segment"], 4)
            # never a segment its section's robot stood on at the arrival
            assert record["states"][robot][0] != local
            arrived += 1
    assert arrived > 30  # one arrival per step, each finished within t = 4 steps
    section = SectionModel(4, 4, 1, 0.9)
    table = np.array([[0.7, 0.4], [0.5, 0.6], [0.3, 0.8], [0.9, 0.2]])
    assert intruder_value(section, table, "first_free") == pytest.approx(
        model_value(section, table, "weak"), abs=1e-12)
    values = all_intruder_values(section, table)
    assert values["first_free"] == pytest.approx(values["random"], abs=1e-12)
    # the env scorer takes the env's intruder's objective from the registry
    score = score_policy(env, lambda agent, obs: np.tile([0.7, 0.3], (len(obs), 1)),
                         references=False, estimate=False)
    assert score.objective == "weak"
    assert score.by_intruder["first_free"] == score.objectives["weak"]


def test_the_toy_models_simulated_share_is_its_objective(toy: IntruderSpec) -> None:
    """Monte Carlo: B independent fences, one arrival per step; the share of detected
    intruders is within 5 standard errors of the exact ``weak`` value (the error estimated
    from the spread of the per-fence shares, which are independent)."""
    model = FenceModel(12, 3, 1, 4, 0.9)
    table = np.array([[0.7, 0.4], [0.5, 0.6], [0.3, 0.8], [0.9, 0.2]])
    engine = FenceEngine(model, num_envs=64, intruder="first_free", attack_rate=1.0,
                         defender_policy=table)
    rng = np.random.default_rng(3)
    engine.reset(rng)
    detected = np.zeros(64)
    finished = np.zeros(64)
    for step in range(600):
        events = engine.step(engine.policy_turns(rng), rng)
        if step >= 100:  # after a burn-in towards the long-run frequencies
            detected += events.detected
            finished += events.detected + events.penetrated
    shares = detected / finished
    standard_error = shares.std(ddof=1) / np.sqrt(shares.size)
    exact = model_value(model.section, table, "weak")
    assert abs(shares.mean() - exact) < 5 * standard_error


def test_registering_twice_or_a_bad_spec_is_refused(toy: IntruderSpec) -> None:
    with pytest.raises(ParameterError, match="registered already") as err:
        INTRUDER_REGISTRY.register(TOY)
    assert err.value.parameter == "name"
    with pytest.raises(ParameterError, match="objective must be one of"):
        IntruderSpec("other", FirstFreeIntruder, objective="strongest")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="needs a patience"):
        IntruderSpec("other", FirstFreeIntruder, objective="patient")
    with pytest.raises(ParameterError, match="identifier"):
        IntruderSpec("two words", FirstFreeIntruder)
    with pytest.raises(ParameterError, match="first_free"):  # the names in the message
        INTRUDER_REGISTRY.spec("clever")
    with pytest.raises(ParameterError, match="declares name = 'first_free'"):
        INTRUDER_REGISTRY.register(IntruderSpec("renamed", FirstFreeIntruder))
    assert "renamed" not in INTRUDER_REGISTRY


def test_the_registration_ends_with_its_block() -> None:
    with INTRUDER_REGISTRY.registered(TOY):
        assert "first_free" in exact_intruders()
    assert "first_free" not in INTRUDER_REGISTRY
    with pytest.raises(ValueError, match="intruder must be one of"):
        make_intruder("first_free")


class Unscored(FirstFreeIntruder):
    name = "unscored"


def test_a_model_without_an_exact_share_is_not_scored() -> None:
    spec = IntruderSpec("unscored", Unscored)
    assert not spec.has_exact_value
    with INTRUDER_REGISTRY.registered(spec):
        assert "unscored" not in exact_intruders()
        assert "unscored" not in all_intruder_values(SectionModel(4, 4, 1, 0.9), 0.5)
        with pytest.raises(ValueError, match="intruder must be one of"):
            intruder_value(SectionModel(4, 4, 1, 0.9), 0.5, "unscored")


def test_traits_read_the_optional_hooks_with_their_defaults() -> None:
    class Plain:  # only the two required methods
        def bind(self, model: FenceModel, policy: np.ndarray, table: np.ndarray) -> None:
            pass

        def choose(self, states: np.ndarray, rng: np.random.Generator) -> np.ndarray:
            return np.full(states.shape[0], -1, dtype=np.int64)

    assert isinstance(RandomIntruder(), IntruderHooks) and not isinstance(Plain(), IntruderHooks)
    plain = intruder_traits(Plain())
    assert (plain.name, plain.uses_ppd, plain.team_models, plain.watches) == (
        None, True, False, False)
    random = intruder_traits(RandomIntruder())
    assert (random.name, random.uses_ppd, random.team_models) == ("random", False, True)
    patient = FullKnowledgeTimedIntruder(patience=3)
    assert intruder_traits(patient).watches and isinstance(patient, WatchingIntruder)
    assert not intruder_traits(FullKnowledgeTimedIntruder()).watches
    engine = FenceEngine(FenceModel(6, 2, 1, 3), intruder=Plain())
    assert engine.traits == plain
