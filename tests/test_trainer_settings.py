"""Each trainer's automatic settings: an explicit value (None, ``--flag auto``) that the run's
trainer resolves (``BaseTrainer.resolve``), so that ``--dry-run``, the printed choices and
config.json show what the run trains with; a config.json of an earlier version (0 / -1 for
"automatic") still resumes, with the values it was trained with."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from agents.training import patrol
from analytic.errors import ParameterError

#: a tiny run (one PPO update of 64 robot-steps)
TINY = ["--num-segments", "4", "--num-robots", "1", "--penetration-time", "3",
        "--num-fences", "4", "--n-steps", "16", "--n-epochs", "1", "--max-cycles", "16",
        "--total-timesteps", "64", "--no-progress-bar", "--no-evaluate", "--seed", "2"]
#: the PPO settings the trainers resolve
PPO = ("learning_rate", "batch_size", "gamma", "gae_lambda", "ent_coef", "init_straight")


def _dry_run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    assert patrol.main([*argv, "--dry-run"]) == 0
    out, err = capsys.readouterr()
    (shown,) = json.loads(out)
    assert "ppo settings: auto -> " in err  # the choices, printed beside the JSON
    return dict(shown)


def test_the_automatic_settings_are_none_and_auto_on_the_command_line() -> None:
    assert all(getattr(patrol.Args(), name) is None for name in PPO)
    parsed = patrol.parse_args(["--learning-rate", "auto", "--gamma", "auto",
                                "--num-fences", "auto", "--total-timesteps", "auto"])
    assert (parsed.learning_rate, parsed.gamma, parsed.num_fences,
            parsed.total_timesteps) == (None, None, 0, 0)
    # the sentinels of earlier versions, where 0 (negative: ent_coef) is no value, still mean
    # automatic; gamma / gae_lambda 0 are values now
    legacy = patrol.parse_args(["--learning-rate", "0", "--batch-size", "0", "--ent-coef",
                                "-1", "--init-straight", "0", "--gamma", "0"])
    assert (legacy.learning_rate, legacy.batch_size, legacy.ent_coef,
            legacy.init_straight, legacy.gamma) == (None, None, None, None, 0.0)


def test_a_dry_run_shows_the_resolved_settings(capsys: pytest.CaptureFixture[str]) -> None:
    shown = _dry_run([], capsys)  # the default fence: aggregated PPO, 64 fences of 3 robots
    assert shown["algorithm"] == "aggregated-ppo"
    assert (shown["num_fences"], shown["total_timesteps"]) == (64, 1_000_000)
    assert (shown["learning_rate"], shown["batch_size"], shown["ent_coef"],
            shown["init_straight"]) == (3e-3, 3072, 0.01, 0.95)
    assert (shown["gamma"], shown["gae_lambda"]) == \
        (0.99, pytest.approx(patrol.trace_lambda(0.99, 12)))
    # SB3's: its own rate and minibatch, cut down to one rollout (4 fences x 16 steps)
    sb3 = _dry_run(["--algorithm", "sb3-ppo", *TINY], capsys)
    assert (sb3["learning_rate"], sb3["batch_size"], sb3["gae_lambda"]) == (1e-3, 64, 0.95)
    # the timed intruder's strike episodes: undiscounted, no bonus, SB3's initialisation
    timed = _dry_run(["--intruder", "full_knowledge_timed", *TINY], capsys)
    assert (timed["gamma"], timed["gae_lambda"], timed["ent_coef"], timed["init_straight"]) \
        == (1.0, 1.0, 0.0, None)
    given = _dry_run(["--learning-rate", "0.002", "--gamma", "0.9", *TINY], capsys)
    assert (given["learning_rate"], given["gamma"]) == (0.002, 0.9)  # given: kept


def test_gamma_0_can_be_asked_for_and_the_marl_trainers_refuse_it_by_name() -> None:
    plan = patrol.prepare(patrol.Args(num_segments=4, num_robots=1, penetration_time=3,
                                      gamma=0.0))
    assert plan.args.gamma == 0.0
    assert plan.args.gae_lambda == 1.0  # the trace is 0 after one step whatever lambda
    mappo = patrol.Args(num_segments=8, num_robots=2, penetration_time=4, overlap=1,
                        gamma=0.0)
    with pytest.raises(ParameterError) as info:
        patrol.check_args(mappo)
    assert info.value.parameter == "gamma" and "mappo" in str(info.value)
    resolved = patrol.prepare(dataclasses.replace(mappo, gamma=None)).args
    assert (resolved.algorithm, resolved.gamma, resolved.gae_lambda, resolved.ent_coef) == \
        ("mappo", 0.99, 0.95, 0.01)


def test_config_json_holds_the_resolved_settings_and_an_old_one_resumes(
        tmp_path: Path) -> None:
    assert patrol.main([*TINY, "--runs-dir", str(tmp_path), "--run-name", "new",
                        "--gamma", "0"]) == 0
    config_path = tmp_path / "new" / "config.json"
    config = json.loads(config_path.read_text())
    saved = config["args"]
    assert (saved["gamma"], saved["gae_lambda"], saved["learning_rate"]) == (0.0, 1.0, 3e-3)
    assert any(line.startswith("ppo settings: auto -> ") for line in config["choices"])
    # resolved settings are read back as given: the asked-for gamma 0 stays 0
    resumed = patrol.parse_args(["--resume", str(tmp_path / "new")])
    assert (resumed.gamma, resumed.learning_rate) == (0.0, 3e-3)
    # a config.json of an earlier version: 0 / -1 placeholders and no mark
    config["args"].update(gamma=0.0, gae_lambda=0.0, learning_rate=0.0, batch_size=0,
                          ent_coef=-1.0, init_straight=0.0)
    config["ppo"].pop(patrol.RESOLVED_MARK)
    config_path.write_text(json.dumps(config))
    old = patrol.prepare(patrol.parse_args(["--resume", str(tmp_path / "new")])).args
    patrol.release_run_locks()
    fresh = patrol.prepare(patrol.parse_args(TINY)).args  # what automatic resolves to today
    assert {name: getattr(old, name) for name in PPO} == \
        {name: getattr(fresh, name) for name in PPO}
    assert old.gamma == 0.99  # the placeholder was "automatic", not 0
    assert patrol.main(["--resume", str(tmp_path / "new"), "--total-timesteps", "128"]) == 0
    assert json.loads(config_path.read_text())["args"]["gamma"] == 0.99


def test_the_aggregated_config_is_built_from_the_shared_fields() -> None:
    from agents.training.aggregated import AggregatedPPOConfig

    args = patrol.prepare(patrol.parse_args([*TINY, "--hidden-size", "7", "--vf-coef",
                                             "0.3"])).args
    config = patrol.aggregated_config(args)
    assert isinstance(config, AggregatedPPOConfig)
    shared = [f.name for f in dataclasses.fields(AggregatedPPOConfig)
              if f.name in {g.name for g in dataclasses.fields(patrol.Args)}]
    assert len(shared) >= 30
    for name in shared:  # every shared field is the run's (resolved) setting
        assert getattr(config, name) == getattr(args, name), name
    assert (config.hidden_size, config.vf_coef, config.episodes) == (7, 0.3, "arrivals")


def test_a_run_folder_saved_with_reward_centering_still_resumes_and_reads(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from agents.runs import run_kind

    with pytest.raises(SystemExit):  # the experiment's flag is gone
        patrol.parse_args(["--reward-centering"])
    assert "--reward-centering" in capsys.readouterr().err
    assert patrol.main([*TINY, "--runs-dir", str(tmp_path), "--run-name", "old"]) == 0
    config_path = tmp_path / "old" / "config.json"
    config = json.loads(config_path.read_text())
    config["args"]["reward_centering"] = False  # as every run folder saved before its removal
    config_path.write_text(json.dumps(config))
    assert run_kind(config) == "section"
    assert patrol.Args.from_saved(config["args"]).num_segments == 4
    assert patrol.main(["--resume", str(tmp_path / "old"), "--total-timesteps", "128"]) == 0
    config["args"]["reward_centering"] = True  # training today's trainer cannot continue
    config_path.write_text(json.dumps(config))
    with pytest.raises(SystemExit):
        patrol.main(["--resume", str(tmp_path / "old"), "--total-timesteps", "192"])
    assert "reward_centering=True" in capsys.readouterr().err


def test_the_automatic_fences_use_the_named_constants() -> None:
    from agents.training.base import DEFAULT_SUB_ENVIRONMENTS, STRIKE_MAX_FENCES

    assert patrol.default_num_fences(1, "strike") == STRIKE_MAX_FENCES
    assert patrol.default_num_fences(1) == DEFAULT_SUB_ENVIRONMENTS
    assert patrol.default_num_fences(5, algorithm="mappo") == -(-DEFAULT_SUB_ENVIRONMENTS // 5)
