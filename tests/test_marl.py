"""IPPO / MAPPO (agents.training.marl): read-off, critics, seeding, train.py's team options."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torchrl", minversion="0.15")

from agents.training import patrol
from agents.training.marl import (
    ACTOR,
    MARL_CHECKPOINT,
    MarlArgs,
    TeamObservations,
    build_modules,
    joint_flat_states,
    joint_scores,
    load_actor,
    read_joint_table,
    read_tables,
    straight_probabilities,
    team_scores,
    train_marl,
)
from analytic.errors import ParameterError
from analytic.model import FenceModel

SMALL = FenceModel(12, 3, 1, 6, 0.9)
TINY_RUN = {"total_steps": 3 * 8 * 16 * 2, "num_fences": 8, "rollout_steps": 16, "epochs": 2,
            "minibatches": 2, "hidden_size": 16}


def test_start_is_the_constant_patrol() -> None:
    args = MarlArgs(init_straight=0.9, **TINY_RUN)
    observe = TeamObservations(SMALL, "own")
    actor, _ = build_modules(args, SMALL, observe.size)
    for table in read_tables(actor, observe):
        assert table.shape == (4, 2)
        np.testing.assert_allclose(table, 0.9, atol=1e-6)


@pytest.mark.parametrize("sharing", ["shared", "per-robot"])
def test_read_off_is_the_network_on_every_free_state(sharing: str) -> None:
    """The table holds exactly what the actor gives each robot in each free state."""
    import torch

    args = MarlArgs(policy_sharing=sharing, **TINY_RUN)
    observe = TeamObservations(SMALL, "own")
    actor, _ = build_modules(args, SMALL, observe.size)
    with torch.no_grad():  # move away from the constant start
        for value in actor.parameters():
            value.add_(torch.randn_like(value))
    tables = read_tables(actor, observe)
    rng = np.random.default_rng(3)
    joint = rng.integers(0, 4, (50, 3)) * 2 * 1 + rng.integers(0, 2, (50, 3))  # free states
    probs = straight_probabilities(actor, observe(joint))
    for r in range(3):
        pos, h = np.divmod(joint[:, r], 2)
        # float32 network: batches of other sizes round differently (a few ulp)
        np.testing.assert_allclose(tables[r][pos, h], probs[:, r], atol=1e-6)
    if sharing == "per-robot":
        assert not np.allclose(tables[0], tables[1])


def test_mappo_critic_is_centralised_ippo_is_not() -> None:
    import torch
    from tensordict import TensorDict

    observe = TeamObservations(SMALL, "own")
    obs = torch.as_tensor(observe(np.array([[0, 2, 4], [0, 2, 6]])))  # robot 2 differs
    values = {}
    for algorithm in ("ippo", "mappo"):
        _, critic = build_modules(MarlArgs(algorithm=algorithm, **TINY_RUN), SMALL, observe.size)
        td = critic(TensorDict({("robot", "observation"): obs}, batch_size=[2]))
        values[algorithm] = td["robot", "state_value"][..., 0].detach().numpy()
    # robot 0's observation is the same in both rows: only a centralised critic tells them apart
    assert values["ippo"][0, 0] == pytest.approx(values["ippo"][1, 0], abs=1e-7)
    assert abs(values["mappo"][0, 0] - values["mappo"][1, 0]) > 1e-6


def test_training_is_seeded_and_moves_the_policy() -> None:
    args = MarlArgs(seed=5, **TINY_RUN)
    first = train_marl(args, SMALL)
    second = train_marl(args, SMALL)
    assert first.tables is not None and second.tables is not None
    for a, b in zip(first.tables, second.tables, strict=True):
        np.testing.assert_array_equal(a, b)
    assert len(first.history) == 2
    assert not np.allclose(first.tables[0], 0.95, atol=1e-7)


def test_team_observations_carry_every_robot_and_the_index() -> None:
    observe = TeamObservations(SMALL, "team")
    assert observe.with_index
    obs = observe(np.array([[0, 2, 4]]))
    assert obs.shape == (1, 3, observe.size)
    # every robot sees the same team block; only the index block differs
    block = observe.own_size * 3
    np.testing.assert_array_equal(obs[0, 0, :block], obs[0, 2, :block])
    np.testing.assert_array_equal(obs[0, :, block:], np.eye(3))


def test_certain_head_reaches_exact_certainty_and_samples_as_its_table() -> None:
    """The certain head: start at init_straight; tables reach exactly 0 and 1; the actor's
    distribution (which PPO's loss scores) is the table (never the action of probability 0)."""
    import torch
    from tensordict import TensorDict

    from agents.learned import certain_straight

    args = MarlArgs(policy_head="certain", certainty=0.05, init_straight=0.9, **TINY_RUN)
    observe = TeamObservations(SMALL, "own")
    actor, _ = build_modules(args, SMALL, observe.size)
    for table in read_tables(actor, observe):
        np.testing.assert_allclose(table, 0.9, atol=1e-6)
    generator = torch.Generator().manual_seed(4)  # a draw giving all three kinds of state
    with torch.no_grad():  # push the network far from the start: some outputs saturate
        for name, value in actor.named_parameters():
            scale = 1.0 if name.endswith("bias") else 2.0
            value.add_(scale * torch.randn(value.shape, generator=generator))
    tables = np.concatenate([t.ravel() for t in read_tables(actor, observe)])
    assert (tables == 0.0).any() and (tables == 1.0).any()
    assert ((tables > 0.0) & (tables < 1.0)).any()
    # the stretch of the softmax probability: the same network without the head
    softmax_args = MarlArgs(policy_head="softmax", **TINY_RUN)
    plain, _ = build_modules(softmax_args, SMALL, observe.size)
    plain.module[0].module.load_state_dict(actor.module[0].module[0].state_dict())
    for ours, theirs in zip(read_tables(actor, observe), read_tables(plain, observe),
                            strict=True):
        np.testing.assert_allclose(ours, certain_straight(theirs, 0.05), atol=1e-6)
    joint = np.array([[s, s, s] for s in range(8)])  # every free own state (width 1)
    probs = straight_probabilities(actor, observe(joint))
    obs = torch.as_tensor(observe(np.repeat(joint, 400, axis=0)))
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    torch.manual_seed(0)
    with set_exploration_type(ExplorationType.RANDOM):  # the distribution PPO's loss scores
        td = actor(TensorDict({("robot", "observation"): obs}, batch_size=[obs.shape[0]]))
    straight = (td["robot", "action"] == 0).numpy().reshape(8, 400, 3).mean(axis=1)
    assert np.all(straight[probs == 1.0] == 1.0) and np.all(straight[probs == 0.0] == 0.0)
    # elsewhere the frequency is the table's probability (400 draws: 5 standard errors)
    inner = (probs > 0) & (probs < 1)
    se = np.sqrt(probs * (1 - probs) / 400)
    assert np.all(np.abs(straight - probs)[inner] <= 5 * se[inner] + 1e-9)


def test_certain_head_run_records_its_head_and_refuses_another_on_resume(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    flags = [*COUPLED, "--overlap", "1", "--algorithm", "mappo", "--observe", "own",
             "--policy-head", "certain",
             "--certainty", "0.02", "--runs-dir", str(tmp_path), "--run-name", "cert",
             "--total-timesteps", "128"]
    assert patrol.main(flags) == 0
    run_dir = tmp_path / "cert"
    metrics = _metrics(run_dir)
    assert metrics["config"]["policy_head"] == "certain"
    actor, observe, model = load_actor(run_dir)
    tables = read_tables(actor, observe)
    # the stored tables are the certain head's, and their exact score is the stored one
    for stored, table in zip(metrics["team_scores"]["tables"], tables, strict=True):
        np.testing.assert_allclose(np.array(stored), table, atol=1e-6)
    assert metrics["team_scores"]["exact"] == pytest.approx(team_scores(model, tables),
                                                            abs=1e-6)
    from agents.training.marl import _load_checkpoint

    args = patrol.parse_args([*flags[:-2], "--total-timesteps", "256"])
    args.policy_head, args.policy_sharing = "softmax", "shared"  # the run's, but the head
    with pytest.raises(ParameterError, match="policy_head='certain'"):
        _load_checkpoint(run_dir / MARL_CHECKPOINT, args)
    assert patrol.main(["--resume", str(run_dir), "--total-timesteps", "256"]) == 0
    assert _metrics(run_dir)["training"]["updates"] == 4


@pytest.mark.parametrize(("field", "value"), [("algorithm", "qmix"), ("observe", "all"),
                                              ("policy_sharing", "some"), ("total_steps", 0),
                                              ("init_straight", 1.0), ("gamma", 1.5),
                                              ("policy_head", "hard"), ("certainty", 0.5)])
def test_bad_settings_name_the_setting(field: str, value: object) -> None:
    with pytest.raises(ParameterError, match=field):
        MarlArgs(**{field: value})  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- train.py paths
#: a coupled fence small enough for a few seconds of training (k=2, overlap 1: 98 joint states)
COUPLED = ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "4",
           "--num-fences", "4", "--n-steps", "8", "--batch-size", "32",
           "--n-epochs", "1", "--hidden-size", "8", "--no-progress-bar", "--seed", "2",
           "--no-evaluate"]


def _metrics(run_dir: Path) -> dict:
    return json.loads((run_dir / "metrics.json").read_text())


@pytest.fixture(scope="module")
def ippo_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """IPPO, per-robot actors, unequal territories, independent draws, sensing ahead; resumed."""
    runs = tmp_path_factory.mktemp("marl")
    flags = [*COUPLED, "--algorithm", "ippo", "--observe", "own", "--policy-sharing", "per-robot",
             "--territories", "0-3,2-7", "--coupling", "independent", "--sensing", "0:0.9,1:0.3",
             "--intruder", "random", "--runs-dir", str(runs), "--run-name", "ippo"]
    assert patrol.main([*flags, "--total-timesteps", "128"]) == 0
    run_dir = runs / "ippo"
    assert _metrics(run_dir)["training"]["updates"] == 2
    assert patrol.main(["--resume", str(run_dir), "--total-timesteps", "256"]) == 0
    return run_dir


def test_ippo_run_folder_holds_data_only_and_exact_scores(ippo_run: Path) -> None:
    names = {p.name for p in ippo_run.iterdir()}
    assert {"config.json", "metrics.json", ACTOR, "critic.safetensors", MARL_CHECKPOINT} <= names
    assert not [n for n in names if n.endswith((".pkl", ".pt", ".zip"))]
    metrics = _metrics(ippo_run)
    history = metrics["training"]["history"]
    # the resumed run continues: updates 1..4, steps growing by fences x robots x rollout
    assert [p["update"] for p in history] == [1, 2, 3, 4]
    assert [p["timesteps"] for p in history] == [64, 128, 192, 256]
    model = patrol._fence(patrol.Args(**metrics["config"]))
    tables = [np.array(t) for t in metrics["team_scores"]["tables"]]
    assert [t.shape for t in tables] == [(4, 2), (6, 2)]
    # the stored score is the exact team value of the stored tables (every intruder)
    exact = team_scores(model, tables)
    assert metrics["team_scores"]["exact"] == pytest.approx(exact, abs=1e-12)
    assert {name: history[-1][f"exact_{name}"] for name in exact} == pytest.approx(exact,
                                                                                  abs=1e-12)


def test_mappo_team_observations_are_scored_on_the_joint_chain(tmp_path: Path) -> None:
    """The joint table read off the saved actor, scored exactly, is what metrics.json says."""
    flags = [*COUPLED, "--overlap", "1", "--algorithm", "mappo", "--observe", "team",
             "--sensing=-1:0.3,0:0.9", "--runs-dir", str(tmp_path), "--run-name", "team",
             "--total-timesteps", "128"]
    assert patrol.main(flags) == 0
    run_dir = tmp_path / "team"
    metrics = _metrics(run_dir)
    actor, observe, model = load_actor(run_dir)
    assert observe.observe == "team" and model.sensing == ((-1, 0.3), (0, 0.9))
    joint = joint_flat_states(model)
    exact = joint_scores(model, read_joint_table(actor, observe, joint))
    assert metrics["team_scores"]["exact"] == pytest.approx(exact, abs=1e-9)
    assert metrics["team_scores"]["tables"] == []


def test_sb3_ppo_on_a_coupled_fence_is_scored_on_the_team(tmp_path: Path) -> None:
    flags = [*COUPLED, "--overlap", "1", "--intruder-scope", "fence", "--reward-mode", "team",
             "--algorithm", "sb3-ppo", "--runs-dir", str(tmp_path), "--run-name", "sb3",
             "--total-timesteps", "128"]
    result = patrol.train(patrol.parse_args(flags))
    model = patrol._fence(patrol.parse_args(flags))
    table = np.array(result.straight_table)
    assert result.exact == pytest.approx(team_scores(model, [table, table]), abs=1e-12)
    assert result.evaluation is None  # the section report does not describe a team


@pytest.mark.parametrize(("flags", "message"), [
    (["--algorithm", "qmix"], "--algorithm: algorithm must be one of"),
    (["--algorithm", "ippo", "--observe", "all"], "--observe: observe must be one of"),
    (["--algorithm", "ippo", "--policy-sharing", "some"], "--policy-sharing: policy_sharing"),
    (["--algorithm", "sb3-ppo", "--observe", "team"],
     "--observe: --algorithm sb3-ppo trains one shared policy"),
    (["--algorithm", "sb3-ppo", "--num-robots", "2", "--overlap", "1"],
     "--intruder-scope: --algorithm sb3-ppo on territories or sensing"),
    (["--algorithm", "sb3-ppo", "--overlap", "1"],
     "--territories: --algorithm sb3-ppo shares one (d, 2) table"),
    (["--overlap", "1", "--intruder", "partial_knowledge"],
     "--intruder: --intruder partial_knowledge has no exact value for a team"),
    (["--territories", "0-9,8-x"], "--territories: territories must be FIRST-LAST"),
    (["--sensing", "0:2"], "--sensing: sensing must be OFFSET:PROBABILITY"),
    (["--algorithm", "ippo", "--intruder", "partial_knowledge"], "--intruder: --algorithm"),
    (["--algorithm", "mappo", "--observe", "team", "--num-segments", "48", "--num-robots", "4",
      "--overlap", "2"], "--observe: --observe team reads the policy off every reachable"),
])
def test_bad_team_flags_exit_2_naming_the_flag(flags: list[str], message: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        patrol.parse_args(flags)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


@pytest.mark.parametrize(("flags", "sharing"), [
    (["--coupling", "independent", "--observe", "own"], "per-robot"),
    (["--coupling", "coordinated", "--observe", "own"], "shared"),
    (["--coupling", "independent"], "shared"),  # observe auto: team here
    (["--coupling", "independent", "--observe", "team"], "shared"),
    (["--coupling", "independent", "--policy-sharing", "shared"], "shared"),
    (["--coupling", "coordinated", "--policy-sharing", "per-robot"], "per-robot"),
])
def test_policy_sharing_auto_is_resolved_and_recorded(flags: list[str], sharing: str) -> None:
    """The default ``auto``: one actor per robot under independent draws (own observations)."""
    args = patrol.parse_args([*COUPLED, "--overlap", "1", "--algorithm", "mappo", *flags])
    assert args.policy_sharing in ("auto", sharing)
    assert patrol.prepare(args).args.policy_sharing == sharing


@pytest.mark.parametrize(("flags", "observe"), [
    ([], "team"),  # k = 2, 12 x 12 joint states, full_knowledge
    (["--intruder", "random"], "team"),
    (["--intruder", "full_knowledge_timed", "--timed-episodes", "arrivals"], "own"),
    (["--intruder", "blind"], "team"),  # told the exact joint values; measured better
    (["--num-robots", "1"], "own"),
    # 4 robots on 24 segments, overlap 2: 16 x 20 x 20 x 16 = 102,400 joint states > 20,000
    (["--num-segments", "24", "--num-robots", "4", "--overlap", "2"], "own"),
    (["--observe", "own"], "own"),
    (["--num-segments", "24", "--num-robots", "4", "--overlap", "2", "--observe", "team"],
     "team"),
])
def test_observe_auto_is_resolved_and_recorded(flags: list[str], observe: str) -> None:
    """The default ``auto``: team observations for small teams against an exact intruder."""
    from agents.training.marl import AUTO_TEAM_JOINT_STATES, check_joint_size

    args = patrol.parse_args([*COUPLED, "--overlap", "1", "--algorithm", "mappo", *flags])
    plan = patrol.prepare(args)
    assert plan.args.observe == observe
    bound = check_joint_size(patrol._fence(plan.args))
    if "--observe" not in flags and args.num_robots > 1 and args.intruder == "full_knowledge":
        assert (bound <= AUTO_TEAM_JOINT_STATES) == (observe == "team")


def test_observe_auto_is_own_for_the_shared_sb3_policy() -> None:
    plan = patrol.prepare(patrol.parse_args(["--num-segments", "8", "--num-robots", "2",
                                             "--algorithm", "sb3-ppo"]))
    assert plan.args.observe == "own"


def test_team_observing_training_intruder_reads_the_joint_policys_exact_ppd() -> None:
    """A joint policy's full-knowledge training intruder: the exact ppd of every joint state
    (analytic.team_optimize.joint_policy_ppd), not the ppd of the mean per-robot tables."""
    import torch

    from agents.training.marl import _bind_intruder, _bind_policy, _JointStates, _mean_tables
    from analytic.team_optimize import joint_policy_ppd
    from fence_env.engine import FenceEngine

    model = FenceModel(8, 2, 1, 4, 0.9, overlap=1)
    observe = TeamObservations(model, "team")
    actor, _ = build_modules(MarlArgs(observe="team", **TINY_RUN), model, observe.size)
    generator = torch.Generator().manual_seed(2)
    with torch.no_grad():  # a joint policy that depends on the other robot's state
        for value in actor.parameters():
            value.add_(torch.randn(value.shape, generator=generator))
    joint = _JointStates.of(model)
    engine = FenceEngine(model, num_envs=2, intruder="full_knowledge", reward_mode="team")
    probs = read_joint_table(actor, observe, joint.flat)
    _bind_policy(engine, _mean_tables(observe, joint.flat, probs))  # the mean tables only
    triples = joint.triples
    approximate = engine.intruder.fence_values(triples)
    tables = _bind_intruder(engine, actor, observe, joint)
    for told, mean in zip(tables, _mean_tables(observe, joint.flat, probs), strict=True):
        np.testing.assert_array_equal(told, mean)
    exact = joint_policy_ppd(model, probs)
    occupied = np.isinf(approximate)
    np.testing.assert_allclose(engine.intruder.fence_values(triples)[~occupied],
                               exact[~occupied], rtol=0, atol=1e-12)
    assert np.abs(approximate[~occupied] - exact[~occupied]).max() > 1e-3  # it matters
    with pytest.raises(ParameterError, match="values"):
        engine.intruder.set_team_values(triples, exact[:, :-1])


def test_team_observing_runs_get_the_larger_default_budget() -> None:
    from agents.training.marl import TEAM_OBSERVING_STEPS, marl_args

    model = FenceModel(8, 2, 1, 4, 0.9, overlap=1)
    base = ["--num-segments", "8", "--num-robots", "2", "--overlap", "1", "--algorithm", "mappo"]
    assert marl_args(patrol.parse_args([*base, "--observe", "team"]), model).total_steps \
        == TEAM_OBSERVING_STEPS
    assert marl_args(patrol.parse_args(base), model).total_steps == TEAM_OBSERVING_STEPS  # auto
    assert marl_args(patrol.parse_args([*base, "--observe", "own"]), model).total_steps \
        == patrol.DEFAULT_TOTAL_TIMESTEPS
    given = patrol.parse_args([*base, "--observe", "team", "--total-timesteps", "5000"])
    assert marl_args(given, model).total_steps == 5000


def test_marl_trainer_meets_the_protocol() -> None:
    from agents.training.base import Trainer
    from agents.training.patrol import MARL_PPO  # moved from agents.training.marl (issue 36)

    assert isinstance(MARL_PPO, Trainer)


@pytest.mark.parametrize("observe", ["auto", "own"])
def test_fence_patrol_train_writes_the_team_report(tmp_path: Path, observe: str) -> None:
    """fence-patrol train --algorithm ippo: the report shows the value of coordination."""
    from fence_patrol.cli import main as cli_main

    flags = [*(f for f in COUPLED if f != "--no-evaluate"), "--observe", observe]
    assert cli_main(["train", *flags, "--algorithm", "ippo", "--overlap", "1",
                     "--runs-dir", str(tmp_path), "--run-name", "rep",
                     "--total-timesteps", "64"]) == 0
    run_dir = tmp_path / "rep"
    metrics = _metrics(run_dir)
    coordination = metrics["team_evaluation"]["coordination"]
    learned = metrics["team_scores"]["exact"]["full_knowledge"]
    assert coordination["learned"] == learned
    assert coordination["gap"] == pytest.approx(coordination["joint"]
                                                - coordination["independent"])
    # the joint optimiser starts from the independent optimum: never below it
    assert coordination["joint"] >= coordination["independent"] - 1e-12
    assert coordination["share_of_independent"] == pytest.approx(
        learned / coordination["independent"])
    text = (run_dir / "report.md").read_text()
    assert "## The value of coordination" in text and "learned / joint" in text
    assert (run_dir / "report.html").is_file()
    # the ppd along the whole fence (issue 23, item 8), of the learned joint policy (--observe
    # auto: team observations on this small team)
    assert "## ppd along the whole fence" in text and "(team_fence_ppd.png)" in text
    assert (run_dir / "team_fence_ppd.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    evaluation = metrics["team_evaluation"]
    actor, observations, model = load_actor(run_dir)
    from analytic.team_optimize import team_fence_ppd

    if observe == "own":
        assert evaluation["observe"] == "own"
        assert evaluation["policies"] == metrics["team_scores"]["tables"]
        curves = team_fence_ppd(model, read_tables(actor, observations))
    else:
        assert evaluation["observe"] == "team" and evaluation["policies"] is None
        curves = team_fence_ppd(model, joint_policy=read_joint_table(
            actor, observations, joint_flat_states(model)))
    for name in ("average", "worst"):
        np.testing.assert_allclose(evaluation["fence_ppd"][name], curves[name], atol=1e-6)
    assert "data:image/png;base64," in (run_dir / "report.html").read_text()


def test_intruder_all_runs_the_team_intruders(capsys: pytest.CaptureFixture[str]) -> None:
    assert patrol.main(["--algorithm", "ippo", "--intruder", "all", "--num-robots", "2",
                        "--overlap", "1", "--dry-run"]) == 0
    plans = json.loads(capsys.readouterr().out)
    assert [p["intruder"] for p in plans] == ["full_knowledge", "random",
                                              "full_knowledge_timed", "blind"]
