"""Regression tests of issue 37's crashes on valid input (items 6, 7 and 8).

6. A Monte Carlo call longer than one kernel chunk carried the generator state between chunks
   as a Python int (OverflowError from 2**63, and different numbers below it): a chunked call
   must give exactly the counts of one call.
7. A team of k robots on equal sections handed a per-robot stack of tables to code that takes
   one table.
8. The two-sided adversary env on a shared fence (overlap, sensing, unequal territories).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from analytic.model import FenceModel
from fence_env import batch
from fence_env.engine import FenceEngine

# A chunk of 13 robot-steps holds one patrol of t + d = 13 steps: every patrol is its own
# kernel call, so the generator state crosses the Python boundary n - 1 times.
SMALL_CHUNK = 13
SEEDS = range(12)


def _unchunked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(batch, "_KERNEL_CHUNK_STEPS", 10**12)


def _chunked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(batch, "_KERNEL_CHUNK_STEPS", SMALL_CHUNK)


# ----------------------------------------------------------------------------- item 6
@pytest.mark.parametrize("seed", SEEDS)
def test_chunked_estimate_is_one_call(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    kwargs = dict(d=5, t=8, tau=1, p_d=0.7, straight=0.6, start=(2, 1, 0), n=40, seed=seed)
    _unchunked(monkeypatch)
    whole = batch.estimate_ppd(**kwargs)  # type: ignore[arg-type]
    _chunked(monkeypatch)
    chunked = batch.estimate_ppd(**kwargs)  # type: ignore[arg-type]
    np.testing.assert_array_equal(chunked, whole)


@pytest.mark.parametrize("independent_cells", [False, True])
def test_chunked_detection_counts_are_one_call(monkeypatch: pytest.MonkeyPatch,
                                               independent_cells: bool) -> None:
    kwargs = dict(d=4, t=9, tau=2, p_d=0.8, straight=0.55, n=25, seed=7,
                  independent_cells=independent_cells)
    _unchunked(monkeypatch)
    whole = batch.detection_counts(**kwargs)  # type: ignore[arg-type]
    _chunked(monkeypatch)
    chunked = batch.detection_counts(**kwargs)  # type: ignore[arg-type]
    np.testing.assert_array_equal(chunked[0], whole[0])
    np.testing.assert_array_equal(chunked[1], whole[1])


def test_kernel_only_ever_sees_a_uint64_state(monkeypatch: pytest.MonkeyPatch) -> None:
    # every seed of SEEDS either crashed or compiled an int64-state variant before the fix
    _chunked(monkeypatch)
    for seed in SEEDS:
        batch.estimate_ppd(3, 5, n=6, seed=seed)
    rng_types = {str(sig[12]) for sig in batch._patrol_kernel.signatures}
    assert rng_types == {"uint64"}, rng_types


def test_state_conversion_rejects_what_is_no_state() -> None:
    assert batch._as_state(2**64 - 1) == np.uint64(2**64 - 1)
    assert isinstance(batch._as_state(2**63), np.uint64)
    for bad in (-1, 2**64, 1.5, True):
        with pytest.raises(TypeError, match="generator state"):
            batch._as_state(bad)


def test_validate_over_one_chunk(monkeypatch: pytest.MonkeyPatch) -> None:
    from fence_patrol.reports.validation import validate

    kwargs = dict(d=3, t=4, tau=1, p_d=1.0, straight=0.5, n=30, seed=3, chains=2,
                  chain_steps=50, progress=False)
    _unchunked(monkeypatch)
    whole = validate(**kwargs)  # type: ignore[arg-type]
    _chunked(monkeypatch)
    chunked = validate(**kwargs)  # type: ignore[arg-type]
    np.testing.assert_array_equal(chunked.estimate, whole.estimate)
    np.testing.assert_array_equal(chunked.weak_estimate, whole.weak_estimate)


# ----------------------------------------------------------------------------- item 7
#: a training budget of two PPO iterations of 4 fences x 8 steps
TINY_MARL = {"num_fences": 4, "rollout_steps": 8, "epochs": 1, "minibatches": 1,
             "hidden_size": 8}

#: (model, observe, policy sharing): equal sections for k = 2..5 (where a per-robot stack of
#: tables met the paper's one-table path) and unequal territories
MARL_CASES = [
    pytest.param(FenceModel(24, 3, 1, 6, 0.9), "own", "per-robot", id="k3-equal-own"),
    pytest.param(FenceModel(24, 3, 1, 6, 0.9), "team", "shared", id="k3-equal-team"),
    pytest.param(FenceModel(8, 2, 1, 5, 0.9), "own", "per-robot", id="k2-equal-own"),
    pytest.param(FenceModel(8, 2, 1, 5, 0.9), "team", "per-robot", id="k2-equal-team"),
    pytest.param(FenceModel(12, 4, 1, 4, 0.9), "own", "per-robot", id="k4-equal-own"),
    pytest.param(FenceModel(15, 5, 1, 4, 0.9), "own", "per-robot", id="k5-equal-own"),
    pytest.param(FenceModel(12, 3, 1, 4, 0.9, territories=((0, 2), (3, 8), (9, 11))), "own",
                 "per-robot", id="k3-unequal-own"),
]


@pytest.mark.parametrize(("model", "observe", "sharing"), MARL_CASES)
@pytest.mark.parametrize("intruder", ["full_knowledge", "full_knowledge_timed"])
def test_marl_trains_per_robot_tables_on_equal_sections(model: FenceModel, observe: str,
                                                         sharing: str, intruder: str) -> None:
    pytest.importorskip("torchrl")
    from agents.training.marl import MarlArgs, train_marl

    k = model.num_robots
    args = MarlArgs(algorithm="mappo" if observe == "team" else "ippo", observe=observe,
                    policy_sharing=sharing, intruder=intruder,
                    total_steps=2 * 4 * 8 * k, **TINY_MARL)  # type: ignore[arg-type]
    result = train_marl(args, model)
    assert result.iterations == 2
    if observe == "own":
        assert result.tables is not None and len(result.tables) == k
        for table, d_r in zip(result.tables, model.territory_lengths, strict=True):
            assert table.shape == (d_r, 2)


def test_engine_takes_a_table_per_robot_on_equal_sections() -> None:
    from analytic.team import team_ppd

    model = FenceModel(12, 3, 1, 5, 0.8)
    rng = np.random.default_rng(4)
    tables = [rng.uniform(0.2, 0.9, (4, 2)) for _ in range(3)]
    engine = FenceEngine(model, num_envs=6, intruder="full_knowledge", attack_rate=0.5,
                         defender_policy=tables)
    assert engine.team
    for mine, given in zip(engine.defender_policies, tables, strict=True):
        np.testing.assert_array_equal(mine, given)
    engine.reset(rng)
    for _ in range(20):
        engine.step(engine.policy_turns(rng), rng)
    # the intruder's per-section lookup is the team's exact ppd, inf where a robot stands
    states = engine.states()
    values = engine.intruder.fence_values(states)  # type: ignore[attr-defined]
    for row, joint in zip(values, states.tolist(), strict=True):
        exact = np.asarray(team_ppd(model, tables, [tuple(s) for s in joint]))
        occupied = [4 * r + joint[r][0] for r in range(3)]
        assert np.all(np.isinf(row[occupied]))
        free = np.setdiff1d(np.arange(12), occupied)
        np.testing.assert_allclose(row[free], exact[free], rtol=1e-12, atol=1e-14)


def test_one_table_for_every_robot_keeps_the_papers_path() -> None:
    engine = FenceEngine(FenceModel(12, 3, 1, 5, 0.8), defender_policy=np.full((4, 2), 0.6))
    assert not engine.team
    with pytest.raises(ValueError, match=r"defender_policy\[1\]"):
        engine.set_defender_policy([np.full((4, 2), 0.6), np.full((3, 2), 0.6),
                                    np.full((4, 2), 0.6)])


@pytest.mark.parametrize("k", [2, 3])
def test_team_validation_on_equal_sections(k: int) -> None:
    from fence_patrol.reports.team_validation import validate_team

    model = FenceModel(4 * k, k, 1, 4, 0.9)
    result = validate_team(model, 0.6, seed=1, samples=2, n=2_000, engine_n=200, chains=10,
                           arrivals=300)
    assert result.passed, result.to_dict()


# ----------------------------------------------------------------------------- item 8
#: the two-sided game on a shared fence: 2 robots on 8 segments
GAME = {"intruder": "agent", "num_segments": 8, "num_robots": 2, "penetration_time": 4,
        "max_cycles": 30}
SHARED_FENCES = [
    pytest.param({"overlap": 1}, id="overlap"),
    pytest.param({"sensing": {-1: 0.3, 0: 0.9, 1: 0.5}}, id="sensing-behind-ahead"),
    pytest.param({"territories": [(0, 2), (3, 7)]}, id="unequal"),
    pytest.param({"territories": [(0, 4), (3, 7)], "sensing": {0: 0.8, 2: 0.4},
                  "coupling": "independent"}, id="unequal-overlap-sensing-ahead"),
    pytest.param({"topology": "ring", "sensing": {-1: 0.4, 0: 0.9}}, id="ring-sensing"),
]
OBSERVE = ["own", "team"]
LAYOUTS = ["dict", "box", "padded"]


def _game(options: dict[str, object], **extra: object) -> Any:
    from fence_env import fence_patrol_v0

    return fence_patrol_v0.parallel_env(**{**GAME, **options, **extra})


@pytest.mark.parametrize("options", SHARED_FENCES)
@pytest.mark.parametrize("observe", OBSERVE)
@pytest.mark.parametrize("layout", LAYOUTS)
def test_adversary_on_a_shared_fence_passes_the_parallel_api_test(
        options: dict[str, object], observe: str, layout: str) -> None:
    from pettingzoo.test import parallel_api_test

    env = _game(options, observe=observe, layout=layout)
    parallel_api_test(env, num_cycles=40)
    observations, _ = env.reset(seed=3)
    for agent, value in observations.items():  # the spaces declared are the ones returned
        assert env.observation_space(agent).contains(value), agent


@pytest.mark.parametrize("options", SHARED_FENCES[:4])
@pytest.mark.parametrize("observe", OBSERVE)
@pytest.mark.parametrize(("layout", "group_map"), [("dict", None), ("box", None),
                                                   ("padded", "ALL_IN_ONE_GROUP")])
def test_adversary_on_a_shared_fence_meets_torchrl_specs(
        options: dict[str, object], observe: str, layout: str, group_map: str | None) -> None:
    pytest.importorskip("torchrl", minversion="0.15")
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import MarlGroupMapType, check_env_specs

    groups = None if group_map is None else getattr(MarlGroupMapType, group_map)
    env = PettingZooWrapper(_game(options, observe=observe, layout=layout), group_map=groups,
                            return_state=True, seed=0)
    check_env_specs(env)
    td = env.rollout(30, break_when_any_done=False)
    assert td.batch_size == (30,)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_team_view_robots_see_their_block_then_the_team(layout: str) -> None:
    env = _game({"overlap": 1}, observe="team", layout=layout)
    observations, _ = env.reset(seed=5, options={"start": [[1, 0, 0], [3, 1, 0]]})
    size = env.engine.observation_size
    blocks = env.engine.observations()[0]  # (k, size): every robot's own block
    for r in range(2):
        vector = observations[f"robot_{r}"]
        if layout == "padded":
            vector = vector["observation"][:3 * size]
        np.testing.assert_array_equal(vector[:size], blocks[r])
        np.testing.assert_array_equal(vector[size:3 * size], blocks.reshape(-1))


def test_full_view_masks_every_robots_global_segment() -> None:
    env = _game({"territories": [(0, 2), (3, 7)]}, patrol_start="fixed")
    env.reset(seed=0, options={"start": [[2, 1, 0], [1, 0, 0]]})
    mask = env.action_mask()
    # robot 0 stands on global 0 + 2, robot 1 on global 3 + 1
    assert [g for g in range(8) if not mask[1 + g]] == [2, 4]


def test_sensing_ahead_detects_an_attack_on_a_free_segment() -> None:
    env = _game({"sensing": {0: 1.0, 1: 1.0}}, patrol_start="fixed")
    env.reset(seed=0, options={"start": [[0, 0, 0], [0, 0, 0]]})
    # segment 1 is free; robot 0 at 0 heading +1 senses it for sure at time 0
    _, rewards, _, _, infos = env.step({"robot_0": 0, "robot_1": 0, "intruder_0": 1 + 1})
    assert infos["intruder_0"]["detected"] == 1 and rewards["intruder_0"] == -1.0
    assert infos["robot_0"]["detected"] == 1 and infos["robot_1"]["detected"] == 0


def test_an_attack_on_an_overlap_counts_for_both_robots() -> None:
    # t = 2: robot 0 (global 0, heading +1) and robot 1 (global 7, heading -1) cannot reach
    # segment 3, which both territories hold: it completes for sure at time 1
    env = _game({"territories": [(0, 4), (3, 7)]}, patrol_start="fixed", penetration_time=2,
                reward_mode="section")
    env.reset(seed=0, options={"start": [[0, 0, 0], [4, 1, 0]]})
    _, rewards, _, _, infos = env.step({"robot_0": 0, "robot_1": 0, "intruder_0": 1 + 3})
    assert infos["intruder_0"]["penetrated"] == 1 and rewards["intruder_0"] == 1.0
    assert rewards["robot_0"] == rewards["robot_1"] == -1.0
    assert infos["robot_0"]["penetrated"] == infos["robot_1"]["penetrated"] == 1
    assert env.finished_intruders[0]["robot"] == 0  # the first robot whose territory holds it


def test_stationary_starts_keep_each_robot_in_its_territory() -> None:
    env = _game({"territories": [(0, 2), (3, 7)]})
    seen: list[set[int]] = [set(), set()]
    for seed in range(60):
        env.reset(seed=seed)
        for r, (pos, _, _) in enumerate(env.engine.states()[0].tolist()):
            seen[r].add(pos)
    assert seen[0] == {0, 1, 2} and seen[1] == {0, 1, 2, 3, 4}


@pytest.mark.parametrize(("options", "start", "segment"), [
    ({"overlap": 1, "sensing": {-1: 0.3, 0: 0.8, 1: 0.5}}, [[0, 0, 0], [2, 1, 0]], 3),
    ({"territories": [(0, 3), (5, 9)], "num_segments": 10, "sensing": {0: 0.9, 1: 0.5}},
     [[0, 0, 0], [0, 0, 0]], 4),
])
def test_attack_detection_rate_is_the_teams_exact_ppd(options: dict[str, object],
                                                      start: list[list[int]],
                                                      segment: int) -> None:
    from analytic.team import team_ppd

    t, n = 4, 1000
    env = _game(options, patrol_start="fixed", defender_policy=0.6, max_cycles=t - 1)
    model = env.model
    exact = float(team_ppd(model, list(env.engine.defender_policies),
                           [tuple(s) for s in start])[segment])
    rng = np.random.default_rng(11)
    caught = 0
    env.reset(seed=0)
    for _ in range(n):
        env.reset(options={"start": start})
        for step in range(t - 1):
            turns = env.engine.policy_turns(rng)[0]  # the robots follow the model's coupling
            actions: dict[str, int] = {f"robot_{r}": int(turns[r]) for r in range(2)}
            actions["intruder_0"] = 1 + segment if step == 0 else 0
            infos = env.step(actions)[4]
            caught += infos["intruder_0"]["detected"]
    # binomial standard error of n attacks; 4.5 of them: a false alarm about 7e-6
    se = np.sqrt(exact * (1 - exact) / n)
    assert 0.05 < exact < 0.95
    assert abs(caught / n - exact) <= 4.5 * se, (caught / n, exact)


def test_a_table_per_robot_too_large_for_the_team_paths_is_refused() -> None:
    # k = 128 robots of d = 64: the (k, S, N) sensing table would take 1 GiB; refused before
    # it is allocated, naming the argument, and the engine keeps the paper's path
    model = FenceModel(128 * 64, 128, 1, 4, 0.9)
    engine = FenceEngine(model, intruder="random")
    with pytest.raises(ValueError, match=r"defender_policy.*GiB"):
        engine.set_defender_policy([np.full((64, 2), 0.5)] * 128)
    assert not engine.team


def test_a_table_per_robot_needs_an_intruder_that_knows_several() -> None:
    from agents.vec_env import SectionIntruder

    engine = FenceEngine(FenceModel(8, 2, 1, 4, 0.9), intruder=SectionIntruder("random"))
    with pytest.raises(ValueError, match=r"defender_policy.*team_models"):
        engine.set_defender_policy([np.full((4, 2), 0.5), np.full((4, 2), 0.7)])
    assert not engine.team


def test_cli_team_validation_on_equal_sections(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from fence_patrol import cli

    status = cli.main(["validate", "--num-robots", "3", "--num-segments", "12",
                       "--penetration-time", "4",
                       "--samples", "2", "--n", "2000", "--engine-n", "200", "--chains", "10",
                       "--chain-steps", "300", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert status == 0 and out["passed"]
    assert out["model"]["territories"] == [[0, 3], [4, 7], [8, 11]]
