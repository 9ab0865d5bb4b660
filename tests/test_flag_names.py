"""One set of fence flag names across train.py and fence-patrol, one default objective per
intruder, and one source of the team references."""

from __future__ import annotations

import argparse
import json

import pytest

from agents.exact import INTRUDER_OBJECTIVE
from agents.training import patrol
from analytic.model import FenceModel
from analytic.team_references import TEAM_OPTIMIZE, team_references
from fence_patrol.argtypes import FENCE_FLAGS, add_fence_flag
from fence_patrol.cli import main
from fence_patrol.commands import partition

#: the flags that describe a fence of robots (train.py's names)
FENCE = ("--num-segments", "--num-robots", "--tau", "--penetration-time", "--p-detect",
         "--territories", "--overlap", "--sensing", "--coupling", "--topology")


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {o for action in parser._actions for o in action.option_strings}


def test_partition_takes_train_py_s_fence_flags() -> None:
    train = _options(patrol.build_parser())
    command = argparse.ArgumentParser()
    partition.add_arguments(command)
    names = _options(command)
    assert set(FENCE) <= train
    assert set(FENCE) <= names
    assert set(FENCE_FLAGS.values()) <= names  # the old spellings still parse ...
    assert not set(FENCE_FLAGS.values()) & train  # ... and train.py never had them


@pytest.mark.parametrize(("new", "old", "value"), [("--penetration-time", "--t", "7"),
                                                   ("--p-detect", "--p-d", "0.5")])
def test_the_old_spelling_is_the_same_setting_with_a_note(
        new: str, old: str, value: str, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser(prog="fence-patrol partition")
    partition.add_arguments(parser)
    by_new = parser.parse_args([new, value])
    assert capsys.readouterr().err == ""
    by_old = parser.parse_args([old, value])
    err = capsys.readouterr().err
    assert vars(by_old) == vars(by_new)
    assert err == f"fence-patrol partition: note: {old} is deprecated, use {new} (the same " \
                  "setting)\n"


def test_add_fence_flag_refuses_an_unknown_name() -> None:
    with pytest.raises(KeyError):
        add_fence_flag(argparse.ArgumentParser(), "--d")


def test_one_default_objective_per_intruder() -> None:
    """partition optimises what train.py's default intruder is scored on (strong_avg)."""
    parser = argparse.ArgumentParser()
    partition.add_arguments(parser)
    default = parser.parse_args([]).objective
    assert default == INTRUDER_OBJECTIVE[patrol.Args().intruder] == "strong_avg"
    assert partition.DEFAULT_OBJECTIVE == default


def test_partition_defaults_are_the_reference_settings() -> None:
    parser = argparse.ArgumentParser()
    partition.add_arguments(parser)
    args = parser.parse_args([])
    assert {"seed": args.seed, "restarts": args.restarts,
            "iterations": args.iterations} == TEAM_OPTIMIZE


@pytest.mark.slow  # 40 s on the 2 shared cores: two team optimisations of the same fence
def test_partition_and_the_team_references_agree(capsys: pytest.CaptureFixture[str]) -> None:
    """The overlap row of partition at its defaults is the team report's best independent
    optimum of that fence (the same optimiser, the same settings: one number)."""
    model = FenceModel(6, 2, 1, 3, 0.9, overlap=1, coupling="independent")
    assert main(["partition", "--num-segments", "6", "--num-robots", "2",
                 "--penetration-time", "3", "--overlap", "1", "--coupling", "independent",
                 "--no-whole", "--no-joint", "--quiet", "--json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["optimizer"] == TEAM_OPTIMIZE
    row = next(r for r in document["layouts"] if r["name"] == "overlap 1")
    assert row["value"] == pytest.approx(team_references(model, "strong_avg").independent,
                                         abs=1e-12)
