"""Attacker training (sb3-contrib's masked PPO) and fictitious self-play: fast smoke tests, and
the training-quality checks behind ``slow``."""

from __future__ import annotations

import numpy as np
import pytest

from agents.baselines import findp_policy
from agents.best_response import measure_attacker
from agents.training.attacker import AttackerConfig, train_attacker
from agents.training.self_play import SelfPlayConfig, SelfPlayResult, self_play
from analytic.model import DEFAULT_FENCE, FenceModel

TINY = FenceModel(num_segments=6, num_robots=2, tau=1, penetration_time=4, p_detect=0.9)


@pytest.mark.parametrize("view", ["full", "blind"])
def test_train_attacker_runs_and_acts_within_masks(view: str) -> None:
    cfg = AttackerConfig(updates=2, num_envs=8, rollout=16, epochs=1, minibatches=1)
    trained = train_attacker(TINY, 0.5, view, cfg)
    assert len(trained.history.success) == 2
    # measure_attacker's core raises on a masked action, so this checks the masks are obeyed
    stats = measure_attacker(TINY, 0.5, view, trained.attacker, num_envs=8, steps=50)
    assert 0.0 <= stats.success_rate <= 1.0 or np.isnan(stats.success_rate)


def test_self_play_records_rounds() -> None:
    cfg = SelfPlayConfig(rounds=2, updates_per_round=1, num_envs=8, rollout=16)
    result = self_play(TINY, cfg, optimum=0.5)
    assert [r.round for r in result.rounds] == [0, 1]
    assert result.rounds[0].exploitability == pytest.approx(0.5 - result.rounds[0].strong)
    assert np.shape(result.final_table) == (3, 2)
    again = SelfPlayResult.from_json(result.to_json())
    assert again.final_strong == result.final_strong
    # the fictitious-play average: round 0's is the first table itself
    assert result.rounds[0].average_exploitability == pytest.approx(
        result.rounds[0].exploitability, abs=1e-12)
    mean = (np.asarray(result.rounds[0].table) + np.asarray(result.rounds[1].table)) / 2
    assert np.asarray(result.average_table) == pytest.approx(mean, abs=1e-12)
    assert again.average_strong == result.average_strong


OTHER_FENCES = [
    FenceModel(num_segments=10, num_robots=2, tau=1, penetration_time=8, p_detect=1.0),
    FenceModel(num_segments=12, num_robots=2, tau=2, penetration_time=10, p_detect=0.8),
]


#: PPO updates where the report's 40 do not reach the bar: against FindP's table the full-view
#: attacker must learn to wait for the patrol's weakest state, which on these fences takes more
#: updates (measured, docs/results/adversary.md: 160 on d5_t8, 300 on d6_t10_tau2)
UPDATES = {("findp", "full", 10): 160, ("findp", "full", 12): 300}


@pytest.mark.slow
@pytest.mark.parametrize("model", [DEFAULT_FENCE, *OTHER_FENCES],
                         ids=["default", "d5_t8", "d6_t10_tau2"])
@pytest.mark.parametrize("view", ["full", "blind"])
@pytest.mark.parametrize("patrol", ["sweep", "findp"])
def test_learned_attacker_reaches_95_percent_of_best_response(model: FenceModel, view: str,
                                                              patrol: str) -> None:
    # Issue 9's bar: the learned attacker's Monte Carlo success rate >= 95% of the exact best
    # response's, point estimates (seeded runs; the interval is in the message).
    table = 1.0 if patrol == "sweep" else findp_policy(model.section, "strong").table
    # the computation of `fence-patrol adversary` (seed 0) for these rows, with UPDATES' budgets
    updates = UPDATES.get((patrol, view, model.num_segments), AttackerConfig().updates)
    trained = train_attacker(model, table, view, AttackerConfig(seed=0, updates=updates))
    stats = measure_attacker(model, table, view, trained.attacker, num_envs=256, steps=600,
                             seed=1)
    assert stats.success_rate >= 0.95 * stats.exact_best, stats


@pytest.mark.slow
def test_self_play_improves_on_its_start() -> None:
    result = self_play(DEFAULT_FENCE, SelfPlayConfig(), optimum=33 / 70)
    assert result.final_strong > result.rounds[0].strong + 0.1
    assert result.final_strong <= result.optimum + 1e-9


def test_cli_adversary_writes_the_report(tmp_path: object) -> None:
    from pathlib import Path

    from fence_patrol.cli import main
    from fence_patrol.reports.exploitability import ExploitabilityResult

    out = Path(str(tmp_path)) / "adv"
    code = main(["adversary", "--out", str(out), "--fences", "d5_t8", "--patrols", "sweep",
                 "--views", "blind", "--updates", "1", "--rounds", "1", "--mc-fences", "8",
                 "--mc-steps", "60"])
    assert code == 0
    for name in ("report.md", "report.html", "exploitability.json",
                 "exploitability_self_play_d5_t8.png", "exploitability_attack_d5_t8.png"):
        assert (out / name).is_file(), name
    import json

    result = ExploitabilityResult.from_json(json.loads((out / "exploitability.json").read_text()))
    assert result.fences[0].rows[0].patrol == "sweep"
    assert "Learned attacker vs exact best response" in (out / "report.md").read_text()


def test_cli_adversary_trainer_flag(capsys: pytest.CaptureFixture[str]) -> None:
    """--trainer maskable_ppo (command lines of earlier versions) still parses; the removed
    hand-written trainer is refused in one line that says where it still is."""
    import argparse

    from fence_patrol.cli import main
    from fence_patrol.commands.adversary import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert parser.parse_args(["--out", "x", "--trainer", "maskable_ppo"]).trainer == "maskable_ppo"
    assert parser.parse_args(["--out", "x"]).trainer == "maskable_ppo"
    assert main(["adversary", "--out", "x", "--trainer", "handwritten"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fence-patrol: error: argument --trainer: "), err
    assert "removed" in err and "91b7afb" in err and len(err.strip().splitlines()) == 1


def test_cli_adversary_rejects_bad_lists(capsys: pytest.CaptureFixture[str]) -> None:
    from fence_patrol.cli import main

    assert main(["adversary", "--out", "x", "--views", "sideways"]) == 2
    err = capsys.readouterr().err
    assert "--views" in err and len(err.strip().splitlines()) == 1
