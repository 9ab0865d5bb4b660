"""The ``fence-patrol`` command line.

Subcommands
-----------
``ppd``       the ppd matrix (start state x target segment) of a policy
``findp``     FindP: the best constant straight-probability for an objective
``optimize``  the best per-state policy found, next to FindP
``report``    a Markdown report with PNG figures (:mod:`fence_patrol.reports.analytic_report`)
``validate``  Monte Carlo validation (:mod:`fence_patrol.reports.validation`)
``evaluate``  evaluation of a training run (:mod:`fence_patrol.reports.evaluation`)
``train``     a training run (:mod:`agents.training.patrol`, as ``train.py``)
``adversary`` learned attackers vs exact best responses, self-play, RLlib
              (:mod:`fence_patrol.reports.exploitability`)
``game``      the game value V against the blind intruder, next to memoryless patrols
``partition`` the price of partition: equal sections vs overlapping territories, joint policies
``rollout``   a run folder's trained team played on the fence: GIF, still, text trace

Each subcommand is a module of :mod:`fence_patrol.commands` with ``add_arguments(parser)`` and
``run(args) -> int``, imported here directly (as rl-baselines3-zoo's command line does). Every
analytic subcommand prints an aligned table by default and, with ``--json``, one JSON object
whose schema (``schema_version`` :data:`SCHEMA_VERSION`) is documented in the docs (page
"Command line"). Bad input prints one line ``fence-patrol SUBCOMMAND: error: argument --flag:
message`` to stderr and exits with status 2, as argparse does, but without the usage block;
a library error names its flag through :data:`FLAG_OF_PARAMETER`, never by reading the message.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from typing import NoReturn, Protocol

from agents import fence_args
from analytic.errors import ParameterError
from fence_patrol.commands import (
    adversary,
    evaluate,
    findp,
    game,
    optimize,
    partition,
    ppd,
    report,
    rollout,
    scenarios,
    score,
    sweep,
    train,
    validate,
)
from fence_patrol.commands.common import (
    DEFAULT_P,
    DEFAULT_P_D,
    SCHEMA_VERSION,
    CliError,
    format_table,
)

__all__ = ["COMMANDS", "DEFAULT_P", "DEFAULT_P_D", "FLAG_OF_PARAMETER", "PROG",
           "SCHEMA_VERSION", "Subcommand", "build_parser", "format_table", "main"]

PROG = "fence-patrol"


class Subcommand(Protocol):
    """What :mod:`fence_patrol.cli` needs of a subcommand module."""

    HELP: str
    DESCRIPTION: str

    def add_arguments(self, parser: argparse.ArgumentParser) -> None: ...

    def run(self, args: argparse.Namespace) -> int: ...


#: the subcommands, in the order ``--help`` lists them
COMMANDS: dict[str, Subcommand] = {
    "ppd": ppd, "findp": findp, "optimize": optimize, "report": report,
    "validate": validate, "evaluate": evaluate, "train": train, "scenarios": scenarios,
    "sweep": sweep, "adversary": adversary, "game": game, "partition": partition,
    "score": score, "rollout": rollout,
}

#: Python parameter name (``ParameterError.parameter``) -> the flag it comes from
FLAG_OF_PARAMETER: dict[str, str] = {
    # the section's parameters (SectionModel's d = N / K, t, p_d) by their canonical flags
    "d": "--num-segments",
    "t": "--penetration-time",
    "tau": "--tau",
    "p_d": "--p-detect",
    "straight": "--p",
    "objective": "--objective",
    "patience": "--patience",
    "topology": "--topology",
    "start": "--start",
    "seed": "--seed",
    "n": "--n",
    "confidence": "--confidence",
    "chains": "--chains",
    "chain_steps": "--chain-steps",
    "burn_in": "--burn-in",
    "run_dir": "run_dir",
    "overwrite": "--overwrite",
    "mc_fences": "--mc-fences",
    "mc_steps": "--mc-steps",
    "optimize_seed": "--optimize-seed",
    "optimize_restarts": "--optimize-restarts",
    "optimize_iterations": "--optimize-iterations",
    "max_windows": "--max-windows",
    "window": "--window",
    "scenarios": "--scenarios",
    "intruders": "--intruders",
    "seeds": "--seeds",
    "total_timesteps": "--total-timesteps",
    "num_cpus": "--num-cpus",
    "trainer": "--trainer",
    "train_option": "--train-option",
    "address": "--address",
    "out": "--out",
    "source": "source",
    "draws": "--draws",
    # the fence's fields (FenceModel's parameters) by the one table of their flags
    **{name: fence_args.flag_of(name) for name in (*fence_args.FENCE_FIELDS, "section_length")},
}


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _print_error(prog: str, message: str) -> None:
    sys.stderr.write(f"{prog}: error: {_one_line(message)}\n")


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (no usage block), status 2."""

    def error(self, message: str) -> NoReturn:
        _print_error(PROG, message)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The ``fence-patrol`` argument parser (errors: one line on stderr, exit status 2)."""
    parser = _Parser(
        prog=PROG,
        description="Exact analysis of multi-robot fence patrol (Agmon, Kraus & Kaminka): "
                    "the probability of penetration detection (ppd) of one robot in its "
                    "section, FindP, per-state policy optimisation, reports, Monte Carlo "
                    "validation and the evaluation of trained policies. Defaults: the "
                    "section of the fence N=24, k=3, i.e. d=8, t=12, tau=1, p_d=0.9.",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                     parser_class=_Parser)
    for name, command in COMMANDS.items():
        sub = commands.add_parser(name, help=command.HELP, description=command.DESCRIPTION)
        command.add_arguments(sub)
        sub.set_defaults(handler=command.run)
    return parser


def _flag(parameter: str) -> str | None:
    # "start[0] (pos)" -> "start": the parameter of a part of a value is the value's flag
    return FLAG_OF_PARAMETER.get(parameter.split("[", 1)[0].strip())


# ----------------------------------------------------------------------------- entry point
def main(argv: Sequence[str] | None = None) -> int:
    """Run ``fence-patrol`` with ``argv`` (default ``sys.argv[1:]``); return the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return int(args.handler(args))
    except SystemExit as stop:
        return stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
    except CliError as err:
        prefix = f"argument {err.argument}: " if err.argument else ""
        _print_error(PROG, prefix + err.message)
        return 2
    except ParameterError as err:
        flag = _flag(err.parameter)
        _print_error(PROG, (f"argument {flag}: " if flag else "") + str(err))
        return 2
    except ValueError as err:
        _print_error(PROG, str(err))
        return 2
    except KeyboardInterrupt as err:
        # Ctrl-C: one line, the shell's status for SIGINT, no traceback (the long kernels
        # check for it between chunks of ~20 ms, so it arrives within a second); a sweep's
        # interrupt says how to continue
        _print_error(PROG, f"interrupted (Ctrl-C); {str(err) or 'nothing half-written was left'}")
        return 130
    except BrokenPipeError:
        # The reader of stdout went away (``| head``): stop quietly, as other CLI tools do.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except OSError as err:
        # A file that cannot be read or written (a missing run folder, a read-only --out).
        _print_error(PROG, str(err))
        return 1
    except SystemError as err:
        # Ctrl-C that lands while numba converts a compiled kernel's result reaches us as a
        # SystemError caused by the KeyboardInterrupt: the same interrupt, one line
        if not _caused_by_interrupt(err):
            raise
        _print_error(PROG, "interrupted (Ctrl-C); nothing half-written was left")
        return 130


def _caused_by_interrupt(err: BaseException) -> bool:
    seen: BaseException | None = err
    for _ in range(16):  # a bounded walk of the chain of causes
        if seen is None:
            return False
        if isinstance(seen, KeyboardInterrupt):
            return True
        seen = seen.__cause__ or seen.__context__
    return False


if __name__ == "__main__":
    sys.exit(main())
