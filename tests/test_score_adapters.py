"""agents.adapters: score_policy on the project's own trained actors and on the libraries'.

Done-when of issue 32: the score of a run's actor equals, number for number, what the run
reported (tiny budgets: aggregated PPO, SB3 on the paper's layout and on a coupled fence,
IPPO with own observations, MAPPO with team observations); every library adapter gives the
probabilities the library's actor samples from (checked against the library's own call).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agents.adapters import run_env, run_policy, sb3_policy, table_policy, torch_module_policy
from agents.training import patrol
from analytic.team import team_value
from fence_env import fence_patrol_v0, score_policy
from fence_env.scoring import OBJECTIVES, env_observations
from fence_patrol.cli import main as cli

#: the four intruders every trainer reports
REPORTED = ("random", "full_knowledge", "full_knowledge_timed", "blind")
BASE = ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "4",
        "--num-fences", "4", "--n-steps", "8", "--batch-size", "32", "--n-epochs", "1",
        "--hidden-size", "8", "--no-progress-bar", "--seed", "2", "--no-evaluate"]
RUNS = {
    "aggregated": ["--algorithm", "aggregated-ppo", "--total-timesteps", "256",
                   "--p-detect", "0.8"],
    "sb3": ["--algorithm", "sb3-ppo", "--total-timesteps", "128", "--p-detect", "0.8"],
    "sb3_coupled": ["--algorithm", "sb3-ppo", "--total-timesteps", "128", "--overlap", "1",
                    "--intruder-scope", "fence", "--reward-mode", "team",
                    "--intruder", "random"],
    "ippo": ["--algorithm", "ippo", "--observe", "own", "--policy-sharing", "per-robot",
             "--territories", "0-3,2-7", "--coupling", "independent",
             "--sensing", "0:0.9,1:0.3", "--intruder", "random", "--total-timesteps", "128"],
    "mappo": ["--algorithm", "mappo", "--observe", "team", "--overlap", "1",
              "--sensing=-1:0.3,0:0.9", "--total-timesteps", "128"],
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, dict[str, float]]]:
    """Each trainer's tiny run: its folder and the exact values it reported."""
    pytest.importorskip("torchrl", minversion="0.15")
    root = tmp_path_factory.mktemp("runs")
    out = {}
    for name, flags in RUNS.items():
        args = patrol.parse_args([*BASE, *flags, "--runs-dir", str(root), "--run-name", name])
        result = patrol.train(args)
        out[name] = (Path(result.run_dir), dict(result.exact))
    return out


@pytest.mark.parametrize("name", list(RUNS))
def test_score_of_a_trained_actor_is_what_its_run_reported(
        runs: dict[str, tuple[Path, dict[str, float]]], name: str) -> None:
    run_dir, reported = runs[name]
    env = fence_patrol_v0.parallel_env(**run_env(run_dir))
    # the trainers sample with the fence's coupling; a team-observing policy is a joint one
    # (independent draws given the joint state), which is what draws="env" means for it too
    draws = "independent" if name == "mappo" else "env"
    score = score_policy(env, run_policy(run_dir, env), draws=draws, references=False)
    assert score.observe == ("team" if name == "mappo" else "own")
    for intruder in REPORTED:
        assert score.by_intruder[intruder] == reported[intruder], intruder
    metrics = json.loads((run_dir / "metrics.json").read_text())
    if "team_scores" in metrics:  # the MARL runs store theirs
        assert metrics["team_scores"]["exact"] == {k: score.by_intruder[k] for k in
                                                   metrics["team_scores"]["exact"]}


@pytest.mark.slow  # the references: the team optimisers take about 10 s here
def test_cli_scores_a_run_folder_and_writes_its_report(
        runs: dict[str, tuple[Path, dict[str, float]]], tmp_path: Path,
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil

    import analytic.team_references as refs

    # quick references (the optimisers' settings only change how good they are)
    monkeypatch.setattr(refs, "TEAM_OPTIMIZE", {"seed": 0, "restarts": 1, "iterations": 2})
    run_dir = tmp_path / "ippo"
    shutil.copytree(runs["ippo"][0], run_dir)
    reported = runs["ippo"][1]
    flags = ["score", str(run_dir), "--json", "--mc-fences", "40", "--mc-steps", "40"]
    assert cli(flags) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["schema_version"] == 1 and doc["exact"] is True and doc["draws"] == "env"
    assert {k: doc["by_intruder"][k] for k in REPORTED} == {k: reported[k] for k in REPORTED}
    # written into the run folder, as fence-patrol evaluate writes its report
    assert sorted(Path(p).name for p in doc["files"]) == ["report.html", "report.md",
                                                          "score.json", "team_fence_ppd.png"]
    assert all(Path(p).parent == run_dir for p in doc["files"])
    stored = json.loads((run_dir / "score.json").read_text())
    assert stored["by_intruder"] == doc["by_intruder"] and "monte_carlo_check" in stored
    assert cli(flags) == 2  # an existing report is not replaced without --overwrite
    assert "--overwrite" in capsys.readouterr().err


def test_cli_refuses_what_could_run_code(runs: dict[str, tuple[Path, dict[str, float]]],
                                         tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    import shutil

    folder = tmp_path / "old"
    shutil.copytree(runs["sb3"][0], folder)
    (folder / "model.safetensors").unlink()  # an old run folder: only SB3's zip
    (folder / "model.zip").write_bytes(b"PK\x03\x04")
    assert cli(["score", str(folder), "--no-references"]) == 2
    assert "model.zip" in capsys.readouterr().err  # refused without being opened
    pickle = tmp_path / "policy.pkl"
    pickle.write_bytes(b"\x80\x04K\x01.")
    assert cli(["score", str(pickle), "--no-references"]) == 2
    assert "not JSON" in capsys.readouterr().err


def test_cli_scores_a_table_file_and_a_joint_table(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    env_kwargs = {"num_segments": 6, "num_robots": 2, "penetration_time": 3, "overlap": 1,
                  "sensing": {"0": 0.9, "1": 0.3}, "coupling": "independent"}
    tables = [np.linspace(0.2, 0.9, 8).reshape(4, 2), np.full((4, 2), 0.6)]
    source = tmp_path / "tables.json"
    source.write_text(json.dumps({"env": env_kwargs, "tables": [t.tolist() for t in tables]}))
    assert cli(["score", str(source), "--no-references", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    env = fence_patrol_v0.parallel_env(num_segments=6, num_robots=2, penetration_time=3,
                                       overlap=1, sensing={0: 0.9, 1: 0.3},
                                       coupling="independent")
    model = env.unwrapped.model
    for objective in OBJECTIVES:
        assert doc["objectives"][objective] == team_value(model, tables, objective)
    # the same policy as a joint table of team observations
    team_env = fence_patrol_v0.parallel_env(**{**env_kwargs, "sensing": {0: 0.9, 1: 0.3}},
                                            observe="team")
    joint = score_policy(team_env, _team_of(team_env, tables), references=False)
    assert joint.joint_states is not None and joint.joint_table is not None
    source.write_text(json.dumps({"env": {**env_kwargs, "observe": "team"},
                                  "joint_states": joint.joint_states.tolist(),
                                  "joint_table": joint.joint_table.tolist()}))
    assert cli(["score", str(source), "--no-references", "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["objectives"] == pytest.approx(doc["objectives"], abs=1e-12)
    # a table with a value outside [0, 1]: one line naming the source
    source.write_text(json.dumps({"env": env_kwargs, "tables": [[[2.0, 0.5]] * 4] * 2}))
    assert cli(["score", str(source), "--no-references"]) == 2
    assert "source" in capsys.readouterr().err


def _team_of(env: Any, tables: list[np.ndarray]) -> Any:
    own = table_policy(fence_patrol_v0.parallel_env(
        num_segments=6, num_robots=2, penetration_time=3, overlap=1, sensing={0: 0.9, 1: 0.3},
        coupling="independent"), tables)
    size = env.unwrapped.engine.observation_size

    def policy(agent: str, obs: np.ndarray) -> np.ndarray:
        return own(agent, obs[:, :size])  # the robot's own block: a per-robot policy

    return policy


@pytest.mark.slow  # the references: the team optimisers take about 10 s here
def test_cli_writes_the_report_once(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    import analytic.team_references as refs

    monkeypatch.setattr(refs, "TEAM_OPTIMIZE", {"seed": 0, "restarts": 1, "iterations": 2})
    source = tmp_path / "tables.json"
    source.write_text(json.dumps({"env": {"num_segments": 4, "num_robots": 2,
                                          "penetration_time": 3},
                                  "tables": [[[0.8, 0.8], [0.8, 0.8]]] * 2}))
    out = tmp_path / "out"
    flags = ["score", str(source), "--out", str(out), "--mc-fences", "40", "--mc-steps", "40"]
    assert cli(flags) == 0
    printed = capsys.readouterr().out
    assert "share of the best" in printed and "wrote" in printed
    names = sorted(p.name for p in out.iterdir())
    assert names == ["report.html", "report.md", "score.json", "team_fence_ppd.png"]
    text = (out / "report.md").read_text()
    assert "Monte Carlo check" in text and "## The value of coordination" in text
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert cli(flags) == 2  # an existing report is not replaced
    assert "--overwrite" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


# ----------------------------------------------------------------------------- libraries
SMALL = {"num_segments": 6, "num_robots": 2, "penetration_time": 3, "attack_rate": 0.5}


def _all_states(env: Any) -> dict[str, np.ndarray]:
    """Every robot's observation in every own state (the other robot at state 0)."""
    model = env.unwrapped.model
    n = 2 * model.territory_lengths[0] * max(model.tau, 1)
    out = {}
    for r in range(model.num_robots):
        joint = np.zeros((n, model.num_robots), dtype=np.int64)
        joint[:, r] = np.arange(n)
        out[f"robot_{r}"] = env_observations(env, joint)[f"robot_{r}"]
    return out


def test_torch_module_adapter() -> None:
    import torch

    torch.manual_seed(0)
    env = fence_patrol_v0.parallel_env(**SMALL)
    size = env.unwrapped.engine.observation_size
    net = torch.nn.Sequential(torch.nn.Linear(size, 8), torch.nn.Tanh(), torch.nn.Linear(8, 2))
    policy = torch_module_policy(net)
    obs = _all_states(env)["robot_0"]
    expected = torch.softmax(net(torch.as_tensor(obs)).double(), -1).detach().numpy()
    np.testing.assert_allclose(policy("robot_0", obs), expected, rtol=0, atol=1e-12)
    # the env's draws here: the library-independent draws are tests/test_score_policy.py's
    score = score_policy(env, policy, draws="env", references=False)
    tables = [expected[:, 0].reshape(3, 2)] * 2
    for objective in OBJECTIVES:
        assert score.objectives[objective] == pytest.approx(
            team_value(env.unwrapped.model, tables, objective), abs=1e-12)


def test_sb3_on_the_supersuit_stack_is_scored_as_its_table() -> None:
    pytest.importorskip("supersuit")
    from stable_baselines3 import PPO

    from agents.learned import extract_straight_table
    from agents.supersuit_sb3 import supersuit_vec_env

    venv = supersuit_vec_env(2, max_cycles=20, **SMALL)
    model = PPO("MlpPolicy", venv, seed=0, n_steps=16, batch_size=32, n_epochs=1,
                policy_kwargs={"net_arch": [8]})
    model.learn(64)
    env = fence_patrol_v0.parallel_env(**SMALL)
    score = score_policy(env, sb3_policy(model), draws="env", references=False)
    table = extract_straight_table(model.policy, env.unwrapped.model.section)
    assert score.tables is not None
    np.testing.assert_array_equal(score.tables[0], table)  # tau = 1: the same batch of rows
    assert score.objectives["strong_avg"] == team_value(env.unwrapped.model, [table, table],
                                                        "strong_avg")


def test_torchrl_actor_adapter_gives_the_probabilities_it_samples() -> None:
    pytest.importorskip("torchrl", minversion="0.15")
    import torch
    from tensordict.nn import TensorDictModule
    from torch.distributions import Categorical
    from torchrl.envs import PettingZooWrapper
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor

    from agents.adapters import torchrl_policy

    torch.manual_seed(1)
    wrapped = PettingZooWrapper(fence_patrol_v0.parallel_env(**SMALL), seed=0)
    size = wrapped.observation_spec["robot", "observation"].shape[-1]
    net = MultiAgentMLP(n_agent_inputs=size, n_agent_outputs=2, n_agents=2, centralized=False,
                        share_params=False, depth=1, num_cells=8)
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=[("robot", "observation")],
                         out_keys=[("robot", "logits")]),
        in_keys={"logits": ("robot", "logits")}, out_keys=[("robot", "action")],
        distribution_class=Categorical)
    td = wrapped.rollout(6, actor)
    policy = torchrl_policy(actor)
    for r in range(2):
        obs = td["robot", "observation"][:, r].numpy()
        with torch.no_grad():
            expected = torch.softmax(actor.module[0](td.clone())["robot", "logits"][:, r]
                                     .double(), -1).numpy()
        np.testing.assert_allclose(policy(f"robot_{r}", obs), expected, atol=1e-6)
    score = score_policy(fence_patrol_v0.parallel_env(**SMALL), policy, draws="env",
                         references=False)
    assert score.exact and score.tables is not None
    assert not np.allclose(score.tables[0], score.tables[1])  # per-robot parameters


def test_tianshou_policy_adapter() -> None:
    pytest.importorskip("tianshou")
    import torch
    from tianshou.algorithm.modelfree.reinforce import DiscreteActorPolicy
    from tianshou.data import Batch
    from tianshou.utils.net.common import Net
    from tianshou.utils.net.discrete import DiscreteActor

    from agents.adapters import tianshou_policy

    torch.manual_seed(2)
    env = fence_patrol_v0.parallel_env(**SMALL)
    space = env.observation_space("robot_0")
    actor = DiscreteActor(preprocess_net=Net(state_shape=env.unwrapped.engine.observation_size,
                                             hidden_sizes=[8]),
                          action_shape=2)
    policy = DiscreteActorPolicy(actor=actor, action_space=env.action_space("robot_0"),
                                 observation_space=space)
    adapter = tianshou_policy(policy)
    obs = _all_states(env)["robot_0"]
    with torch.no_grad():
        expected = policy(Batch(obs=obs, info=Batch())).dist.probs.double().numpy()
    np.testing.assert_allclose(adapter("robot_0", obs), expected, atol=1e-12)
    score = score_policy(env, adapter, draws="env", references=False)
    assert score.exact and score.tables is not None
    np.testing.assert_allclose(score.tables[0], expected[::1, 0].reshape(3, 2), atol=1e-12)


@pytest.mark.slow  # the team optimisers, four times
def test_references_are_the_team_reports(monkeypatch: pytest.MonkeyPatch) -> None:
    """One source: score_policy's references are analytic.team_references', which the team
    report (agents.evaluation.team_references) prints, and the sections reference is the
    sections row of fence-patrol partition with the same optimiser settings."""
    from agents.evaluation import team_references as report_references
    from analytic.team_references import team_references
    from fence_patrol.reports.partition import price_of_partition

    settings = {"seed": 0, "restarts": 1, "iterations": 3}
    env = fence_patrol_v0.parallel_env(num_segments=4, num_robots=2, penetration_time=3,
                                       overlap=1)
    policy = table_policy(env, [np.full((3, 2), 0.7)] * 2)
    score = score_policy(env, policy, objective="strong_avg", reference_settings=settings)
    model = env.unwrapped.model
    references = score.references
    assert references == team_references(model, "strong_avg", settings).as_dict()
    reported = report_references(model, "strong_avg", settings)
    assert {k: references[k] for k in reported} == reported
    sections = price_of_partition(model, "strong_avg", overlaps=(), whole=False, joint=False,
                                  seed=0, restarts=1, iterations=3)
    assert references["sections"] == sections.row("sections").value
    best = max(v for v in references.values() if v is not None)
    share = score.share
    assert share is not None and share["best"] == pytest.approx(
        float(score.objectives["strong_avg"] or 0.0) / best)
