"""The trainer registry: a trainer is one BaseTrainer subclass plus one ``register`` line.

A toy trainer (the constant patrol, no learning) is registered here with one line and run
through train.py's own path (``agents.training.patrol.main``: flags, checks, the automatic
settings, the multi-intruder loop, ``--dry-run``), as a contributor's new trainer would be.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agents.exact import all_intruder_values
from agents.runs import CONFIG, create_run_dir, write_json
from agents.training import patrol
from agents.training.base import BaseTrainer, Plan, TrainResult, UpdateInfo, fence_of
from agents.training.registry import (
    register,
    registered,
    trainer_names,
    trainer_of,
    unregister,
)
from analytic.errors import ParameterError

#: the toy's constant straight-probability
STRAIGHT = 0.9
FENCE = ["--num-segments", "6", "--num-robots", "2", "--penetration-time", "3"]


class ConstantPatrol(BaseTrainer):
    """Every robot walks on with probability :data:`STRAIGHT` at every state: the smallest
    trainer the template takes (only :meth:`train` is its own)."""

    name = "constant"
    summary = "the constant patrol (nothing learned)"

    def train(self, plan: Plan, on_update: Callable[[UpdateInfo], None] | None = None,
              report: Any = None) -> TrainResult:
        args = plan.args
        section = fence_of(args).section
        table = np.full((section.d, 2), STRAIGHT)
        run_dir = create_run_dir(args.runs_dir, args.run_name, "constant", "test")
        write_json(run_dir / CONFIG, {"args": dataclasses.asdict(args),
                                      "section": dataclasses.asdict(section),
                                      "choices": list(plan.choices)})
        exact = all_intruder_values(section, table)
        return TrainResult(run_dir=run_dir, exact_value=exact[args.intruder],
                           straight_table=table.tolist(), config=dataclasses.asdict(args),
                           exact=dict(exact))


@pytest.fixture
def constant() -> Iterator[BaseTrainer]:
    trainer = register(ConstantPatrol())  # the one registry line
    yield trainer
    unregister(trainer.name)


def test_the_built_in_trainers_are_registered_once_in_order() -> None:
    assert trainer_names()[:4] == ("sb3-ppo", "aggregated-ppo", "ippo", "mappo")
    assert [t.team for t in registered()[:4]] == [False, False, True, True]
    assert patrol.algorithms()[:5] == ("auto", "sb3-ppo", "aggregated-ppo", "ippo", "mappo")
    assert patrol.ALGORITHMS == patrol.algorithms()  # the name of earlier versions
    assert patrol.DEFAULT_STEP_SETTINGS == {"sb3-ppo": (1e-3, 1536),
                                            "aggregated-ppo": (3e-3, 3072)}
    with pytest.raises(ValueError, match="registered already"):
        register(trainer_of("sb3-ppo"))
    with pytest.raises(ParameterError, match="algorithm must be one of") as info:
        trainer_of("ppo")
    assert info.value.parameter == "algorithm"


def test_a_trainer_needs_a_name_and_the_template() -> None:
    class Nameless(ConstantPatrol):
        name = ""

    class Auto(ConstantPatrol):
        name = "auto"

    for bad in (Nameless(), Auto()):
        with pytest.raises(ValueError, match="trainer name"):
            register(bad)
    with pytest.raises(ValueError, match="BaseTrainer"):
        register(object())  # type: ignore[arg-type]
    assert "constant" not in trainer_names()


def test_a_registered_trainer_dry_runs_through_train_py(constant: BaseTrainer, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    assert "constant" in patrol.algorithms()
    assert patrol.main([*FENCE, "--algorithm", "constant", "--runs-dir", str(tmp_path),
                        "--dry-run"]) == 0
    out, err = capsys.readouterr()
    (shown,) = json.loads(out)
    assert "budget: 1,000,000 robot-steps" in err  # its choices, printed
    assert "ppo settings" not in err  # it reads none: they stay automatic, unclaimed
    assert shown["learning_rate"] is None
    # the template's automatic settings: ceil(96 / k) fences, the intruder's default budget
    assert (shown["algorithm"], shown["num_fences"]) == ("constant", 48)
    assert shown["total_timesteps"] == 1_000_000
    assert list(tmp_path.iterdir()) == []  # a dry run writes nothing


def test_a_registered_trainer_trains_every_intruder_through_train_py(
        constant: BaseTrainer, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert patrol.main([*FENCE, "--algorithm", "constant", "--intruder", "all",
                        "--runs-dir", str(tmp_path), "--run-name", "c"]) == 0
    out = capsys.readouterr().out
    section = patrol._fence(patrol.Args(num_segments=6, num_robots=2,
                                        penetration_time=3)).section
    exact = all_intruder_values(section, np.full((section.d, 2), STRAIGHT))
    for intruder in constant.intruders():
        config = json.loads((tmp_path / f"c__{intruder}" / CONFIG).read_text())
        assert config["args"]["algorithm"] == "constant"
        assert f"{intruder:>22}: exact value {exact[intruder]:.4f}" in out
    # the template's plan: new runs only
    with pytest.raises(SystemExit):
        patrol.main(["--resume", str(tmp_path / "c__random")])
    assert "cannot be resumed" in capsys.readouterr().err


def test_auto_never_picks_a_registered_trainer(constant: BaseTrainer) -> None:
    assert patrol.prepare(patrol.Args(num_segments=6, num_robots=2, penetration_time=3)
                          ).args.algorithm == "aggregated-ppo"


def test_auto_sets_what_the_chosen_trainer_needs() -> None:
    # sensing on the ring (the MARL trainers train on the line): SB3's shared table, scored on
    # the team, with intruders on the whole fence and team rewards (SB3PPO.auto_settings)
    ring = patrol.prepare(patrol.Args(num_segments=6, num_robots=2, penetration_time=3,
                                      topology="ring", sensing="0:0.9,1:0.3")).args
    assert (ring.algorithm, ring.intruder_scope, ring.reward_mode) == ("sb3-ppo", "fence",
                                                                       "team")
    given = patrol.Args(num_segments=6, num_robots=2, penetration_time=3, topology="ring",
                        sensing="0:0.9,1:0.3", algorithm="sb3-ppo")
    with pytest.raises(ParameterError, match="intruder-scope fence"):  # given: not changed
        patrol.prepare(given)
