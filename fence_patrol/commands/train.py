"""``fence-patrol train``: the patrol PPO of train.py (:mod:`agents.training.patrol`)."""

from __future__ import annotations

import argparse

from agents.training import patrol
from analytic.errors import ParameterError
from fence_patrol.commands.common import CliError
from fence_patrol.experiments.seeds import write_seeds_summary
from fence_patrol.reports.evaluation import REPORT_WRITER

HELP = "train a PPO patrol policy (the flags of train.py)"
DESCRIPTION = ("Train one shared PPO policy for every robot of the fence against an intruder "
               "model, write its run folder and its evaluation report. The same flags as "
               "train.py; see the docs page 'Training'.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``train.py`` (:func:`agents.training.patrol.add_arguments`)."""
    patrol.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Train and write the report; a bad setting is a :class:`CliError` naming its flag."""
    try:
        return patrol.run(args, report=REPORT_WRITER, summary=write_seeds_summary)
    except ParameterError as err:
        raise CliError(patrol.error_flag(err), str(err)) from None
