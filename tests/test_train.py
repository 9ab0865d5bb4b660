"""End-to-end tests of train.py and the evaluation report on a tiny budget."""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.training import patrol as train
from analytic.errors import ParameterError
from fence_patrol.reports.evaluation import REPORT_WRITER

#: train.py's command line: the patrol PPO with the report writer
main = functools.partial(train.main, report=REPORT_WRITER)

ROOT = Path(__file__).resolve().parents[1]

TINY = ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "5",
        "--p-detect", "0.8", "--num-fences", "4", "--n-steps", "16", "--batch-size", "64",
        "--n-epochs", "1", "--max-cycles", "40", "--checkpoint-every", "256",
        "--mc-fences", "40", "--mc-steps", "20", "--optimize-restarts", "2",
        "--optimize-iterations", "5", "--no-progress-bar", "--seed", "3"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    runs = tmp_path_factory.mktemp("runs")
    assert main([*TINY, "--total-timesteps", "512", "--runs-dir", str(runs),
                       "--run-name", "tiny", "--no-evaluate"]) == 0
    run_dir = runs / "tiny"
    first = json.loads((run_dir / "metrics.json").read_text())["training"]
    assert first["timesteps"] >= 512
    # resume: the step count continues in the same folder, then the report is written
    assert main(["--resume", str(run_dir), "--total-timesteps", "1024",
                       "--evaluate"]) == 0
    return run_dir


def test_run_folder_has_every_file(tiny_run: Path) -> None:
    for name in ("config.json", "model.safetensors", "checkpoint.safetensors", "metrics.json",
                 "report.md", "report.html", "eval_ppd.png", "eval_tables.png",
                 "eval_training.png", "eval_mc.png"):
        assert (tiny_run / name).is_file(), name
    assert list((tiny_run / "tb").rglob("events.out.tfevents.*"))
    html = (tiny_run / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 4 and "<table>" in html


def test_resume_continues_the_step_count(tiny_run: Path) -> None:
    metrics = json.loads((tiny_run / "metrics.json").read_text())
    training = metrics["training"]
    assert training["resumed_from"] >= 512
    assert training["timesteps"] >= 1024
    steps = [point["timesteps"] for point in training["history"]]
    assert steps == sorted(steps)
    assert steps[0] == 0 and steps[-1] == training["timesteps"]
    assert any(s > training["resumed_from"] for s in steps)
    assert metrics["config"]["total_timesteps"] == 1024


def test_resuming_an_evaluated_run_reuses_its_baselines(tiny_run: Path) -> None:
    # The report's baselines start with the pool; a resumed run's earlier report holds their
    # tables, so none is made again.
    plan = train.prepare(train.parse_args(["--resume", str(tiny_run), "--total-timesteps",
                                           "2048", "--overwrite"]))
    pool, baselines = train._start_report(plan.args, train._fence(plan.args).section,
                                          plan.metrics)
    assert pool is not None and baselines is not None
    try:
        assert all(baselines.ready(i) for i in range(len(baselines)))
        _, cache = baselines.result()
        stored = json.loads((tiny_run / "metrics.json").read_text())
        assert cache == stored["evaluation"]["baseline_cache"]
    finally:
        pool.shutdown()


def test_report_numbers_match_metrics(tiny_run: Path) -> None:
    from agents.exact import INTRUDERS, intruder_value
    from agents.learned import LearnedPolicy
    from analytic.model import SectionModel

    metrics = json.loads((tiny_run / "metrics.json").read_text())
    ev = metrics["evaluation"]
    report = (tiny_run / "report.md").read_text()
    for name, pol in ev["policies"].items():
        row = re.search(r"^\| " + re.escape(name) + r" \| (.+) \|$", report, re.MULTILINE)
        assert row is not None, name
        cells = [c.strip() for c in row.group(1).split("|")]
        assert cells == [f"{pol['exact'][i]:.4f}" for i in INTRUDERS]
    share_row = re.search(r"^\| \*\*learned / optimum\*\* \| (.+) \|$", report, re.MULTILINE)
    assert share_row is not None
    shares = [float(c.strip().strip("*%")) for c in share_row.group(1).split("|")]
    expected = [100 * ev["learned_share_of_optimum"][i] for i in INTRUDERS]
    np.testing.assert_allclose(shares, expected, atol=0.051)
    # the learned table and its exact values are those of the saved model
    section = SectionModel(**ev["section"])
    table = LearnedPolicy.load(tiny_run / "model.safetensors", section).straight_table()
    np.testing.assert_allclose(ev["policies"]["learned"]["table"], table)
    for intr in INTRUDERS:
        assert ev["policies"]["learned"]["exact"][intr] == pytest.approx(
            intruder_value(section, table, intr))
    last = metrics["training"]["history"][-1]
    assert last["exact_full_knowledge"] == pytest.approx(
        ev["policies"]["learned"]["exact"]["full_knowledge"])


def test_evaluate_command_entry_points(tiny_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from fence_patrol.commands import evaluate

    parser = argparse.ArgumentParser()
    evaluate.add_arguments(parser)
    flags = [str(tiny_run), "--mc-fences", "30", "--mc-steps", "10", "--optimize-restarts", "2",
             "--optimize-iterations", "5", "--quiet"]
    before = (tiny_run / "report.md").read_bytes()
    # an evaluated run is not re-evaluated silently
    with pytest.raises(ParameterError, match="--overwrite") as bad:
        evaluate.run(parser.parse_args(flags))
    assert bad.value.parameter == "overwrite"
    assert (tiny_run / "report.md").read_bytes() == before
    assert evaluate.run(parser.parse_args([*flags, "--overwrite"])) == 0
    assert "report.md" in capsys.readouterr().out
    ev = json.loads((tiny_run / "metrics.json").read_text())["evaluation"]
    assert ev["monte_carlo_settings"]["fences"] == 30
    # by default the run's own seed (3), not 0
    assert ev["monte_carlo_settings"]["seed"] == 3
    with pytest.raises(ParameterError, match="missing: not a folder") as bad:
        evaluate.run(parser.parse_args([str(tiny_run / "missing"), "--quiet"]))
    assert bad.value.parameter == "run_dir"


@pytest.mark.parametrize(("flags", "message"), [
    (["--intruder", "ghost"], "--intruder"),
    (["--num-segments", "25", "--num-robots", "3"], "--num-segments: num_segments=25 must be"),
    (["--p-detect", "0"], "--p-detect"),
    (["--attack-rate", "1.5"], "--attack-rate"),
    (["--total-timesteps", "-1"], "--total-timesteps"),
    (["--gamma", "2"], "--gamma"),
    (["--learning-rate", "abc"], "--learning-rate"),
    (["--resume", "/nonexistent/run"], "--resume: /nonexistent/run: not a folder"),
    (["--learning-rate", "inf"], "--learning-rate: learning_rate must be a finite number"),
    (["--ent-coef", "nan"], "--ent-coef: ent_coef must be a finite number"),
    (["--tau", "1000000000"], "--tau: tau must be an integer in"),
    (["--hidden-size", "100000000"], "--hidden-size: hidden_size must be an integer in"),
    (["--run-name", ".."], "--run-name: run_name must be"),
    (["--run-name", "a/b"], "--run-name: run_name must be"),
    (["--run-name", "."], "--run-name: run_name must be"),
    (["--timed-episodes", "bursts"], "--timed-episodes: timed_episodes must be one of"),
    (["--intruder", "full_knowledge_timed", "--intruder-scope", "fence"],
     "--timed-episodes: strike episodes (--timed-episodes strike, the default) need"),
    (["--strike-temperature", "-1"], "--strike-temperature: strike_temperature must be"),
])
def test_bad_flags_exit_2_with_a_clear_message(flags: list[str], message: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        train.parse_args(flags)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert message in err
    assert err.startswith("train.py: error: ") and err.count("\n") == 1


def test_resume_rejects_changed_settings(tiny_run: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        train.parse_args(["--resume", str(tiny_run), "--gamma", "0.5"])
    assert stop.value.code == 2
    assert "--gamma" in capsys.readouterr().err


def test_help_lists_every_flag() -> None:
    out = subprocess.run([sys.executable, str(ROOT / "train.py"), "--help"], capture_output=True,
                         text=True, check=True, cwd=ROOT).stdout
    for flag in ("--total-timesteps", "--intruder", "--resume", "--hidden-size",
                 "--learning-rate", "--num-segments", "--reward-mode", "--seed"):
        assert flag in out


def test_default_num_fences_keeps_about_96_sub_environments() -> None:
    # ceil(96 / k) fences in arrival episodes; strike episodes cap them at 32
    assert [train.default_num_fences(k) for k in (1, 2, 3, 4, 8, 96, 200)] == \
        [96, 48, 32, 24, 12, 1, 1]
    assert [train.default_num_fences(k, "strike") for k in (1, 2, 3, 4, 8, 96, 200)] == \
        [32, 32, 32, 24, 12, 1, 1]
    sb3 = "sb3-ppo"
    plan = train.prepare(train.Args(num_segments=64, num_robots=8, num_fences=0, algorithm=sb3))
    assert plan.args.num_fences == 12
    assert train.prepare(train.Args(num_segments=8, num_robots=1,
                                    algorithm=sb3)).args.num_fences == 96
    assert train.prepare(train.Args(num_segments=8, num_robots=1, algorithm=sb3,
                                    intruder="full_knowledge_timed")).args.num_fences == 32
    # auto: aggregated PPO in strike episodes too, with the strike episodes' cap of 32 fences
    timed = train.prepare(train.Args(num_segments=8, num_robots=1,
                                     intruder="full_knowledge_timed")).args
    assert (timed.algorithm, timed.num_fences, timed.policy_head) == \
        ("aggregated-ppo", 32, "certain")
    assert train.prepare(train.Args(num_fences=5)).args.num_fences == 5  # given: kept
    # aggregated PPO (the automatic choice against full_knowledge): 32 fences for one robot,
    # 192 sub-environments with at most 64 fences for two or three, 128 sub-environments beyond
    assert train.prepare(train.Args(num_segments=64, num_robots=8)).args.num_fences == 16
    agg = "aggregated-ppo"
    assert [train.default_num_fences(k, algorithm=agg) for k in (1, 2, 3, 4, 8, 200)] == \
        [32, 64, 64, 32, 16, 1]
    assert train.prepare(train.Args(num_segments=8, num_robots=1)).args.num_fences == 32


def test_algorithm_auto_picks_aggregated_ppo_for_random_and_full_knowledge() -> None:
    picks = {intruder: train.prepare(train.Args(intruder=intruder)).args.algorithm
             for intruder in ("random", "full_knowledge", "full_knowledge_timed",
                              "partial_knowledge", "blind")}
    assert picks == {"random": "aggregated-ppo", "full_knowledge": "aggregated-ppo",
                     "full_knowledge_timed": "aggregated-ppo", "partial_knowledge": "sb3-ppo",
                     "blind": "sb3-ppo"}
    aggregated = train.Args(algorithm="aggregated-ppo")
    assert train.ppo_step_settings(aggregated) == (3e-3, 3072)
    assert train.ppo_step_settings(train.Args(algorithm="sb3-ppo")) == (1e-3, 1536)
    assert train.ppo_step_settings(train.Args(algorithm="sb3-ppo", learning_rate=2e-3,
                                              batch_size=64)) == (2e-3, 64)  # given: kept
    with pytest.raises(ParameterError, match="algorithm"):
        train.check_args(train.Args(algorithm="ppo"))


def test_exploration_defaults_by_episode_kind() -> None:
    assert train.exploration(train.Args()) == (train.DEFAULT_ENT_COEF, train.DEFAULT_INIT_STRAIGHT)
    assert train.exploration(train.Args()) == (0.01, 0.95)
    # strike episodes: no bonus, and SB3's own initialisation (their sweep was measured so)
    assert train.exploration(train.Args(intruder="full_knowledge_timed")) == (0.0, None)
    # patient strikes start from the near-sweep p = 0.95, as arrival episodes do
    assert train.exploration(train.Args(intruder="full_knowledge_timed", patience=8)) == \
        (0.0, 0.95)
    given = train.Args(intruder="full_knowledge_timed", ent_coef=0.02, init_straight=0.7)
    assert train.exploration(given) == (0.02, 0.7)
    assert train.exploration(train.Args(ent_coef=0.0)) == (0.0, 0.95)  # 0 is a value, not auto


@pytest.mark.parametrize(("name", "value"), [("init_straight", 1.0), ("init_straight", -0.1),
                                             ("init_straight", float("nan")),
                                             ("ent_coef", float("-inf"))])
def test_bad_exploration_settings_are_refused(name: str, value: float) -> None:
    with pytest.raises(ParameterError, match=name):
        train.check_args(train.Args(**{name: value}))


@pytest.mark.parametrize(("intruder", "straight", "given"), [("full_knowledge", 0.95, False),
                                                             ("full_knowledge_timed", 0.5, True),
                                                             ("random", 0.8, True)])
def test_the_untrained_policy_is_the_constant_patrol(tmp_path: Path, intruder: str,
                                                     straight: float, given: bool) -> None:
    from agents.exact import intruder_value

    flags = ["--init-straight", str(straight)] if given else []
    seen: list[float] = []
    args = train.parse_args([*TINY, "--intruder", intruder, "--total-timesteps", "256",
                             "--runs-dir", str(tmp_path), "--no-evaluate", *flags])
    section = train._fence(args).section
    train.train(args, lambda info: seen.append(info.exact_value))
    expected = intruder_value(section, np.full((section.d, 2), straight), intruder)
    assert seen[0] == pytest.approx(expected, abs=1e-6)  # before the first update


def test_strike_episodes_discount_and_schedule() -> None:
    from agents.callbacks import StrikeAnnealer

    timed = train.Args(intruder="full_knowledge_timed")
    assert train.episode_kind(timed) == "strike"
    assert train.discounting(timed) == (1.0, 1.0)  # the return is the one intruder's outcome
    assert train.discounting(train.Args(intruder="full_knowledge_timed", gamma=0.9,
                                        gae_lambda=0.8)) == (0.9, 0.8)  # given: kept
    arrivals = train.Args(intruder="full_knowledge_timed", timed_episodes="arrivals")
    assert train.episode_kind(arrivals) == "arrivals"
    assert train.discounting(arrivals) == (train.DEFAULT_GAMMA, train.DEFAULT_GAE_LAMBDA)
    # every other intruder arrives along the way, whatever --timed-episodes says
    assert train.episode_kind(train.Args(intruder="random")) == "arrivals"
    # arrival episodes: SB3's fixed 0.95; aggregated PPO's trace falls by 1/e over 2t steps
    assert train.discounting(train.Args(algorithm="sb3-ppo")) == (0.99, 0.95)
    gamma, gae_lambda = train.discounting(train.Args())  # auto: aggregated PPO, t = 12
    assert gamma == 0.99 and (gamma * gae_lambda) ** 24 == pytest.approx(math.exp(-1))
    assert train.discounting(train.Args(penetration_time=5, num_segments=5, num_robots=1)) == \
        (0.99, pytest.approx(0.9140, abs=1e-4))
    assert train.trace_lambda(0.99, 200) == 1.0  # capped
    assert train.discounting(train.Args(gae_lambda=0.8)) == (0.99, 0.8)  # given: kept
    annealer = StrikeAnnealer(None, 0.05, 1000)  # type: ignore[arg-type]
    assert [annealer.temperature(s) for s in (0, 500, 1000, 2000)] == [0.05, 0.025, 0.0, 0.0]


def test_a_strike_run_trains_and_resumes_with_its_schedule(tmp_path: Path) -> None:
    assert main([*TINY, "--intruder", "full_knowledge_timed", "--total-timesteps", "512",
                       "--runs-dir", str(tmp_path), "--run-name", "strike",
                       "--no-evaluate"]) == 0
    run_dir = tmp_path / "strike"
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["config"]["timed_episodes"] == "strike"
    points = metrics["training"]["history"][1:]
    # 8 fences of one robot (4 fences x 2 robots), one strike each per 4-step episode
    assert sum(p["intruders"] for p in points) == metrics["training"]["timesteps"] / 4
    assert main(["--resume", str(run_dir), "--total-timesteps", "1024"]) == 0


def test_resume_reads_a_config_of_an_earlier_version(tmp_path: Path) -> None:
    assert main([*TINY, "--intruder", "full_knowledge_timed", "--total-timesteps", "256",
                       "--runs-dir", str(tmp_path), "--run-name", "old", "--no-evaluate",
                       "--timed-episodes", "arrivals", "--gamma", "0.95",
                       "--gae-lambda", "0.9"]) == 0
    config_path = tmp_path / "old" / "config.json"
    config = json.loads(config_path.read_text())
    del config["args"]["timed_episodes"], config["args"]["strike_temperature"]
    config["args"]["weak_starts"] = False  # a setting that is gone, at its old default
    config_path.write_text(json.dumps(config))
    resumed = train.parse_args(["--resume", str(tmp_path / "old")])
    assert resumed.timed_episodes == "arrivals"  # what that run was trained with
    config["args"]["weak_starts"] = True  # not what today's trainer can do
    config_path.write_text(json.dumps(config))
    with pytest.raises(SystemExit):
        train.parse_args(["--resume", str(tmp_path / "old")])


def test_a_run_made_before_the_exploration_defaults_resumes_with_its_own(tmp_path: Path) -> None:
    assert main([*TINY, "--total-timesteps", "256", "--runs-dir", str(tmp_path),
                       "--run-name", "old", "--no-evaluate"]) == 0
    config_path = tmp_path / "old" / "config.json"
    config = json.loads(config_path.read_text())
    del config["args"]["init_straight"]
    config["args"].update(ent_coef=0.0, gamma=0.0, gae_lambda=0.0)  # that version's defaults
    config_path.write_text(json.dumps(config))
    resumed = train.parse_args(["--resume", str(tmp_path / "old")])
    assert (resumed.gamma, resumed.gae_lambda) == (0.95, 0.9)
    assert train.exploration(resumed) == (0.0, 0.5)
    assert main(["--resume", str(tmp_path / "old"), "--total-timesteps", "512"]) == 0


def test_an_aggregated_run_records_its_lambda_and_an_older_one_resumes_with_0_95(
        tmp_path: Path) -> None:
    assert main([*TINY, "--total-timesteps", "256", "--runs-dir", str(tmp_path),
                 "--run-name", "new", "--no-evaluate"]) == 0
    config_path = tmp_path / "new" / "config.json"
    config = json.loads(config_path.read_text())
    assert config["args"]["algorithm"] == "aggregated-ppo"
    traced = pytest.approx(train.trace_lambda(0.99, 5))
    assert config["args"]["gae_lambda"] == traced  # automatic, saved as resolved
    assert config["discounting"] == {"gamma": 0.99, "gae_lambda": traced}
    assert train.parse_args(["--resume", str(tmp_path / "new")]).gae_lambda == traced
    del config["discounting"]  # as runs saved before the lambda followed t (and before
    config["args"]["gae_lambda"] = 0.0  # config.json held resolved settings: 0, automatic)
    config["ppo"].pop(train.RESOLVED_MARK)
    config_path.write_text(json.dumps(config))
    assert train.parse_args(["--resume", str(tmp_path / "new")]).gae_lambda == 0.95


def test_no_module_named_train_is_installed(tmp_path: Path) -> None:
    # train.py is a script of the checkout: the distribution built from this checkout holds no
    # top-level `train` (a name that would shadow every user's own train.py)
    import shutil
    import zipfile

    source = tmp_path / "src"
    source.mkdir()
    for name in ("pyproject.toml", "README.md", "train.py"):
        shutil.copy(ROOT / name, source / name)
    for package in ("analytic", "fence_env", "agents", "fence_patrol"):
        shutil.copytree(ROOT / package, source / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "--no-index", "-q", "-w", str(tmp_path / "dist"), str(source)],
                   check=True, capture_output=True, cwd=tmp_path, env=env)
    (wheel,) = (tmp_path / "dist").glob("fence_patrol-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = archive.namelist()
        archive.extractall(tmp_path / "site")
    assert "agents/training/patrol.py" in names and "train.py" not in names
    top_level = {name.split("/")[0] for name in names if not name.endswith(".dist-info/")}
    assert not {"train", "train.py"} & top_level
    # Python started outside the repository with only the installed files on its path
    # (-I: no PYTHONPATH, no cwd; -S: not the venv's editable install of another checkout)
    probe = subprocess.run([sys.executable, "-I", "-S", "-c",
                            f"import sys; sys.path.insert(0, {str(tmp_path / 'site')!r}); "
                            "import importlib.util as u; "
                            "assert u.find_spec('agents') and u.find_spec('fence_patrol'); "
                            "import train"],
                           capture_output=True, text=True, cwd=tmp_path, env=env)
    assert probe.returncode == 1 and "No module named 'train'" in probe.stderr, probe.stderr


def test_evaluate_without_a_pool_gives_the_pools_numbers(tiny_run: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    # `fence-patrol evaluate --workers 1` failed after the whole computation (the figures'
    # zip() over no pool); the numbers do not depend on the pool
    import shutil

    from fence_patrol import cli

    folder = tmp_path / "copy"
    shutil.copytree(tiny_run, folder)
    flags = ["evaluate", str(folder), "--mc-fences", "30", "--mc-steps", "10",
             "--optimize-restarts", "2", "--optimize-iterations", "5", "--quiet", "--overwrite"]
    assert cli.main([*[f for f in flags if f != "--quiet"], "--workers", "1"]) == 0
    out, err = capsys.readouterr()
    assert "report.html" in out
    # one bar from the start to the end, whose total is known at once: it never goes back
    counts = [(int(done), int(total)) for done, total in re.findall(r"\| *(\d+)/(\d+) \[", err)]
    assert counts and len({total for _, total in counts}) == 1
    assert counts[0][0] == 0 and counts[-1][0] == counts[-1][1]
    assert [done for done, _ in counts] == sorted(done for done, _ in counts)
    alone = json.loads((folder / "metrics.json").read_text())["evaluation"]
    assert (folder / "report.html").is_file() and (folder / "eval_mc.png").is_file()
    assert cli.main([*flags, "--workers", "2"]) == 0
    pooled = json.loads((folder / "metrics.json").read_text())["evaluation"]
    assert alone["policies"] == pooled["policies"]


def test_the_patrol_ppo_is_a_trainer(tiny_run: Path) -> None:
    from agents.training import Trainer

    assert isinstance(train.PATROL_PPO, Trainer)
    metrics = json.loads((tiny_run / "metrics.json").read_text())
    result = train.TrainResult(run_dir=tiny_run, exact_value=0.5,
                               straight_table=metrics["evaluation"]["policies"]["learned"]
                               ["table"], config={})
    table = train.PATROL_PPO.learned_table(result)
    assert table.shape == (4, 2) and table.dtype == np.float64
    np.testing.assert_array_equal(table, result.straight_table)


def test_aggregated_ppo_takes_the_certain_head_and_patience() -> None:
    """Issue 25: aggregated PPO has the certain head and patient strikes (tests in
    tests/test_aggregated_ppo.py), so auto picks it for them on equal sections; the head's
    auto is certain in strike episodes only."""
    certain = train.Args(intruder="full_knowledge", policy_head="certain")
    assert train.algorithm_of(certain) == "aggregated-ppo"
    train.check_args(certain)
    patient = train.Args(intruder="full_knowledge_timed", patience=8)
    assert train.algorithm_of(patient) == "aggregated-ppo"
    assert train.policy_head_of(patient) == "certain"
    assert train.policy_head_of(train.Args(intruder="full_knowledge")) == "softmax"
    assert train.policy_head_of(train.Args(intruder="full_knowledge_timed",
                                           timed_episodes="arrivals")) == "softmax"
    assert train.policy_head_of(train.Args(intruder="full_knowledge_timed",
                                           policy_head="softmax")) == "softmax"
    with pytest.raises(ParameterError) as info:
        train.check_args(train.Args(intruder="full_knowledge", policy_head="hard"))
    assert info.value.parameter == "policy_head"
