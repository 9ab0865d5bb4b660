"""The ``fence-patrol`` command line: exact analysis of one robot's section, and the report.

Subcommands
-----------
``ppd``       the ppd matrix (start state x target segment) of a policy
``findp``     FindP: the best constant straight-probability for an objective
``optimize``  the best per-state policy found, next to FindP
``report``    a Markdown report with PNG figures (:mod:`analytic.report`)
``validate``  Monte Carlo validation (delegated to :mod:`fence_env.validate`)
``evaluate``  evaluation of a training run (delegated to :mod:`agents.evaluate`)

Every analytic subcommand prints an aligned table by default and, with ``--json``, one JSON
object whose schema (``schema_version`` :data:`SCHEMA_VERSION`) is documented in the README
(section "Command line"). Bad input prints one line
``fence-patrol: error: argument ...: ...`` to stderr and exits with status 2, as argparse
does, but without the usage block.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

import numpy as np

from analytic.argtypes import int_at_least, probability, probability_list
from analytic.model import (
    DEFAULT_FENCE,
    DEFAULT_STRAIGHT,
    SectionModel,
    check_state,
    forced_turns,
)
from analytic.ppd import ppd_table

PROG = "fence-patrol"
#: version of the ``--json`` output schema; bumped whenever a key changes meaning or goes away
SCHEMA_VERSION = 1
OBJECTIVES: tuple[str, ...] = ("strong", "strong_avg", "weak")
TOPOLOGY_CHOICES: tuple[str, ...] = ("line", "ring")
#: the default model: one section of the default fence N = 24, k = 3 (d = 8), t = 12, tau = 1,
#: p_d = 0.9 (analytic.model.DEFAULT_FENCE)
DEFAULT_D = DEFAULT_FENCE.section_length
DEFAULT_T = DEFAULT_FENCE.penetration_time
DEFAULT_TAU = DEFAULT_FENCE.tau
DEFAULT_P_D = DEFAULT_FENCE.p_detect
DEFAULT_P = DEFAULT_STRAIGHT
DEFAULT_REPORT_DIR = "reports/analytic"

#: library argument name (as its ValueError messages start) -> the CLI flag it comes from
_FLAG_OF_LIBRARY_NAME: dict[str, str] = {
    "d": "--d",
    "t": "--t",
    "tau": "--tau",
    "p_d": "--p-d",
    "straight": "--p",
    "objective": "--objective",
    "topology": "--topology",
    "start": "--start",
    "seed": "--seed",
}


class CliError(Exception):
    """A bad command-line value found after parsing; ``argument`` is the flag to blame."""

    def __init__(self, argument: str | None, message: str) -> None:
        super().__init__(message)
        self.argument = argument
        self.message = message


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _print_error(message: str) -> None:
    sys.stderr.write(f"{PROG}: error: {_one_line(message)}\n")


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (no usage block), status 2."""

    def error(self, message: str) -> NoReturn:
        _print_error(message)
        raise SystemExit(2)


# ----------------------------------------------------------------------------- argument types
_positive_int = int_at_least(1)
_non_negative_int = int_at_least(0)
_detection_probability = probability(low_open=True)  # --p-d: (0, 1]


def _state_triple(text: str) -> tuple[int, int, int]:
    """``--start``: ``POS,H,C`` (or ``POS,H``, meaning C = 0) with H the heading index 0/1."""
    parts = [part.strip() for part in text.split(",")]
    if len(parts) not in (2, 3) or not all(re.fullmatch(r"\d+", part) for part in parts):
        raise argparse.ArgumentTypeError(
            f"must be POS,H,C: non-negative integers, H the heading index (0: +1, 1: -1), "
            f"got {text!r}")
    pos, heading, c = (int(part) for part in [*parts, "0"][:3])
    if heading > 1:
        raise argparse.ArgumentTypeError(
            f"heading index H must be 0 (+1) or 1 (-1), got {heading} in {text!r}")
    return pos, heading, c


# ----------------------------------------------------------------------------- the parser
def _add_model_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(
        "model (default: one section of the fence N=24, k=3: d=8, t=12, tau=1, p_d=0.9)")
    group.add_argument("--d", type=_positive_int, default=DEFAULT_D, metavar="D",
                       help=f"segments per section (default {DEFAULT_D})")
    group.add_argument("--t", type=_positive_int, default=DEFAULT_T, metavar="T",
                       help=f"penetration time in steps (default {DEFAULT_T})")
    group.add_argument("--tau", type=_positive_int, default=DEFAULT_TAU, metavar="TAU",
                       help=f"steps a turn-around costs (default {DEFAULT_TAU})")
    group.add_argument("--p-d", type=_detection_probability, default=DEFAULT_P_D, metavar="P_D",
                       help=f"detection probability per step, in (0, 1] (default {DEFAULT_P_D})")
    group.add_argument("--topology", choices=TOPOLOGY_CHOICES, default="line",
                       help="line: open fence with forced turns at the section ends; ring: "
                            "closed perimeter (default line)")


def _add_output_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object (schema in the README) instead of "
                             "a table")


def _add_objective_argument(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--objective", choices=OBJECTIVES, default="strong",
                        help=f"{what}: strong = min over recurrent states of the min ppd; "
                             "strong_avg = long-run average of the min ppd; weak = long-run "
                             "average of the mean ppd (default strong)")


def _add_start_argument(parser: argparse._ActionsContainer, help_text: str) -> None:
    parser.add_argument("--start", type=_state_triple, default=None, metavar="POS,H,C",
                        help=help_text + " H is the heading index (0: +1, 1: -1), C the "
                                         "remaining turn steps (0: free; may be left out)")


def build_parser() -> argparse.ArgumentParser:
    """The ``fence-patrol`` argument parser (errors: one line on stderr, exit status 2)."""
    parser = _Parser(
        prog=PROG,
        description="Exact analysis of multi-robot fence patrol (Agmon, Kraus & Kaminka): "
                    "the probability of penetration detection (ppd) of one robot in its "
                    "section, FindP, per-state policy optimisation and a report. Defaults: the "
                    "section of the fence N=24, k=3, i.e. d=8, t=12, tau=1, p_d=0.9.",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                     parser_class=_Parser)

    ppd = commands.add_parser(
        "ppd", help="ppd matrix: start state x target segment, for a policy",
        description="ppd_j(s) for start states s and every segment j of the section, plus the "
                    "strong (min over unoccupied j) and weak (mean) value of each state.")
    _add_model_arguments(ppd)
    ppd.add_argument("--p", type=probability_list, default=(DEFAULT_P,), metavar="P",
                     help=f"straight-probability: one number (constant policy, default "
                          f"{DEFAULT_P}) or 2*D comma-separated numbers, the per-state "
                          "policy p[pos, h] in the order p[0,+1], p[0,-1], p[1,+1], ...")
    _add_start_argument(ppd, "show only this start state (default: every free state).")
    ppd.add_argument("--all-states", action="store_true",
                     help="with tau > 1, also show the mid-turn start states (c > 0)")
    _add_output_arguments(ppd)
    ppd.set_defaults(handler=_run_ppd)

    findp = commands.add_parser(
        "findp", help="FindP: the best constant straight-probability p",
        description="FindP (ICRA 2008): the constant straight-probability p that maximises the "
                    "objective, and its value. With --start, the paper's per-location view: the "
                    "value at that state (one entry of the table OpP); --opp prints the table.")
    _add_model_arguments(findp)
    _add_objective_argument(findp, "what p maximises")
    where = findp.add_mutually_exclusive_group()
    _add_start_argument(where, "maximise the value at this state instead of the long-run "
                               "objective (the paper's Algorithm 3).")
    where.add_argument("--opp", action="store_true",
                       help="print the paper's table OpP: the best p for every free start state")
    _add_output_arguments(findp)
    findp.set_defaults(handler=_run_findp)

    optimize = commands.add_parser(
        "optimize", help="best per-state policy p[pos, h], next to FindP",
        description="Optimise a per-state policy (a straight-probability for every free state "
                    "(pos, h)) for the objective; prints it next to FindP's constant policy.")
    _add_model_arguments(optimize)
    _add_objective_argument(optimize, "what the policy maximises")
    _add_start_argument(optimize, "maximise the value at this state instead of the long-run "
                                  "objective.")
    optimize.add_argument("--seed", type=_non_negative_int, default=0,
                          help="seed of the optimiser's restarts (default 0)")
    _add_output_arguments(optimize)
    optimize.set_defaults(handler=_run_optimize)

    report = commands.add_parser(
        "report", help="write a Markdown report with PNG figures",
        description="Write DIR/report.md, DIR/report.json and PNG figures: the exact values of "
                    "the sweep, FindP and the optimised policy for every objective, the ppd "
                    "heatmap, ppd along the section and the line-versus-ring contrast.")
    _add_model_arguments(report)
    _add_objective_argument(report, "the objective whose FindP / optimised policies the "
                                    "figures show")
    report.add_argument("--out", default=DEFAULT_REPORT_DIR, metavar="DIR",
                        help=f"output folder (default {DEFAULT_REPORT_DIR})")
    report.add_argument("--seed", type=_non_negative_int, default=0,
                        help="seed of the optimiser's restarts (default 0)")
    report.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    _add_output_arguments(report)
    report.set_defaults(handler=_run_report)

    for name, module, help_text in (
            ("validate", "fence_env.validate", "Monte Carlo validation against the exact ppd"),
            ("evaluate", "agents.evaluate", "evaluation report of a training run: evaluate "
                                            "RUN_DIR")):
        # Arguments are parsed by the delegate's own parser, built only when it runs, so the
        # analytic subcommands work without fence_env / agents.
        delegated = commands.add_parser(name, help=help_text, add_help=False,
                                        description=f"{help_text} (options: {PROG} {name} "
                                                    "--help)")
        delegated.set_defaults(handler=_run_delegated, delegate=module)
    return parser


# ----------------------------------------------------------------------------- helpers
def _flag_for_library_error(message: str) -> str | None:
    """The CLI flag a library ``ValueError`` message is about (it starts with the name)."""
    match = re.match(r"\s*([A-Za-z_]+)", message)
    return _FLAG_OF_LIBRARY_NAME.get(match.group(1)) if match else None


def _section(args: argparse.Namespace) -> SectionModel:
    try:
        return SectionModel(args.d, args.t, args.tau, args.p_d, args.topology)
    except ValueError as err:
        raise CliError(_flag_for_library_error(str(err)), str(err)) from None


def _checked_start(args: argparse.Namespace) -> tuple[int, int, int] | None:
    if args.start is None:
        return None
    pos, _, c = args.start
    if pos >= args.d:
        raise CliError("--start", f"position must be < d={args.d}, got {pos} in "
                                  f"{','.join(map(str, args.start))!r}")
    if c >= args.tau:
        raise CliError("--start", f"C must be < tau={args.tau}, got {c} in "
                                  f"{','.join(map(str, args.start))!r}")
    return check_state("start", args.start, args.d, args.tau)


def _policy_from_values(values: Sequence[float], d: int) -> np.ndarray:
    if len(values) == 1:
        return np.full((d, 2), float(values[0]))
    if len(values) != 2 * d:
        raise CliError("--p", f"needs 1 value (constant policy) or 2*d={2 * d} values "
                              f"(p[pos, h] per state), got {len(values)}")
    return np.asarray(values, dtype=np.float64).reshape(d, 2)


def _model_json(args: argparse.Namespace) -> dict[str, Any]:
    return {"d": args.d, "t": args.t, "tau": args.tau, "p_d": args.p_d,
            "topology": args.topology}


def _model_line(args: argparse.Namespace) -> str:
    return (f"{args.topology} section: d={args.d} t={args.t} tau={args.tau} "
            f"p_d={args.p_d:g}")


def _heading_sign(h: int) -> str:
    return "+1" if h == 0 else "-1"


def _where(start: tuple[int, int, int] | None) -> str:
    if start is None:
        return "long-run, patrol started at 0,0,0"
    pos, h, c = start
    return f"at start state {pos},{h},{c}: pos {pos}, heading {_heading_sign(h)}, c {c}"


def format_table(header: Sequence[str], rows: Sequence[Sequence[str]],
                 left_columns: int = 0) -> str:
    """Aligned text table with a rule under the header.

    The first ``left_columns`` columns (labels) are left-aligned, the others right-aligned.
    """
    widths = [max(len(str(cell)) for cell in column) for column in zip(header, *rows,
                                                                        strict=True)]

    def line(row: Sequence[str]) -> str:
        cells = [str(cell).ljust(w) if i < left_columns else str(cell).rjust(w)
                 for i, (cell, w) in enumerate(zip(row, widths, strict=True))]
        return "  ".join(cells).rstrip()

    lines = [line(row) for row in (header, *rows)]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _emit(args: argparse.Namespace, payload: dict[str, Any], text: str) -> None:
    if args.json:
        document = {"schema_version": SCHEMA_VERSION, "command": args.command, **payload}
        sys.stdout.write(json.dumps(document, allow_nan=False) + "\n")
    else:
        sys.stdout.write(text.rstrip("\n") + "\n")


def _policy_table_text(straight: np.ndarray, topology: str) -> str:
    """The (d, 2) policy as text; an outward end of a line section always turns: 'forced'."""
    d = straight.shape[0]
    forced = forced_turns(d, topology)

    def cell(pos: int, h: int) -> str:
        return "forced" if forced[pos, h] else f"{straight[pos, h]:.6f}"

    rows = [[str(pos), cell(pos, 0), cell(pos, 1)] for pos in range(d)]
    return format_table(["pos", "p(+1)", "p(-1)"], rows)


# ----------------------------------------------------------------------------- subcommands
def _run_ppd(args: argparse.Namespace) -> int:
    from analytic.objectives import state_values

    section = _section(args)
    start = _checked_start(args)
    policy = _policy_from_values(args.p, args.d)
    table = ppd_table(section.d, section.t, section.tau, section.p_d, policy, section.topology)
    strong, weak = state_values(table)
    if start is not None:
        states = [start]
    else:
        turn_steps = range(args.tau) if args.all_states else range(1)
        states = [(pos, h, c) for pos in range(args.d) for h in (0, 1) for c in turn_steps]
    constant = len(args.p) == 1
    payload = {
        "model": _model_json(args),
        "policy": {"kind": "constant" if constant else "per_state",
                   "straight": policy.tolist()},
        "states": [list(state) for state in states],
        "ppd": [table[state].tolist() for state in states],
        "strong": [float(strong[state]) for state in states],
        "weak": [float(weak[state]) for state in states],
    }
    header = ["pos", "head", "c", *(f"j={j}" for j in range(args.d)), "strong", "weak"]
    rows = [[str(pos), _heading_sign(h), str(c),
             *(f"{value:.4f}" for value in table[pos, h, c]),
             f"{strong[pos, h, c]:.4f}", f"{weak[pos, h, c]:.4f}"] for pos, h, c in states]
    policy_text = f"constant p={args.p[0]:g}" if constant else "per-state p (--p)"
    text = (f"ppd_j(s): detection probability of an intruder in segment j arriving when the "
            f"robot is in state s\n{_model_line(args)}; policy: {policy_text}\n"
            f"strong = min over unoccupied j, weak = mean over unoccupied j\n\n"
            f"{format_table(header, rows)}")
    _emit(args, payload, text)
    return 0


def _run_findp(args: argparse.Namespace) -> int:
    from analytic.optimize import find_p, opp_table

    section = _section(args)
    start = _checked_start(args)
    if args.opp:
        p_table, value_table = opp_table(section.d, section.t, section.tau, section.p_d,
                                         args.objective, section.topology)
        payload = {"model": _model_json(args), "objective": args.objective, "start": None,
                   "opp": {"p": np.asarray(p_table).tolist(),
                           "value": np.asarray(value_table).tolist()}}
        rows = [[str(pos), *(f"{p_table[pos, h]:.6f}" for h in (0, 1)),
                 *(f"{value_table[pos, h]:.6f}" for h in (0, 1))] for pos in range(args.d)]
        text = (f"OpP: best constant p for each free start state (objective {args.objective} "
                f"at that state)\n{_model_line(args)}\n\n"
                + format_table(["pos", "p(+1)", "p(-1)", "value(+1)", "value(-1)"], rows))
        _emit(args, payload, text)
        return 0
    p, value = find_p(section.d, section.t, section.tau, section.p_d, args.objective,
                      section.topology, start)
    payload = {"model": _model_json(args), "objective": args.objective,
               "start": list(start) if start is not None else None,
               "p": float(p), "value": float(value)}
    where = _where(start)
    text = (f"FindP: best constant straight-probability, objective {args.objective} ({where})\n"
            f"{_model_line(args)}\n\n"
            + format_table(["objective", "p", "value"],
                           [[args.objective, f"{p:.6f}", f"{value:.6f}"]], left_columns=1))
    _emit(args, payload, text)
    return 0


def _run_optimize(args: argparse.Namespace) -> int:
    from analytic.optimize import find_p, optimize_policy

    section = _section(args)
    start = _checked_start(args)
    result = optimize_policy(section.d, section.t, section.tau, section.p_d, args.objective,
                             section.topology, start, seed=args.seed)
    straight = np.asarray(result.straight, dtype=np.float64)
    p, findp_value = find_p(section.d, section.t, section.tau, section.p_d, args.objective,
                            section.topology, start)
    value = float(result.value)
    payload = {"model": _model_json(args), "objective": args.objective,
               "start": list(start) if start is not None else None, "seed": args.seed,
               "straight": straight.tolist(), "value": value,
               "findp": {"p": float(p), "value": float(findp_value)}}
    where = _where(start)
    summary = format_table(
        ["policy", "value"],
        [["optimised per-state", f"{value:.6f}"],
         [f"FindP constant p={p:.6f}", f"{findp_value:.6f}"],
         ["gain", f"{value - findp_value:+.6f}"]], left_columns=1)
    text = (f"Optimised per-state policy, objective {args.objective} ({where})\n"
            f"{_model_line(args)}; p(h) = straight-probability in free state (pos, heading h)\n\n"
            f"{_policy_table_text(straight, args.topology)}\n\n{summary}")
    _emit(args, payload, text)
    return 0


def _run_report(args: argparse.Namespace) -> int:
    from analytic.report import write_report

    section = _section(args)
    written = write_report(args.out, section.d, section.t, section.tau, section.p_d,
                           section.topology, objective=args.objective, seed=args.seed,
                           progress=not args.quiet)
    payload = {"model": _model_json(args), "objective": args.objective,
               "out_dir": str(written.out_dir), "files": [str(f) for f in written.files],
               "values": written.values}
    lines = [f"wrote {path}" for path in written.files]
    _emit(args, payload, "\n".join(lines))
    return 0


def _run_delegated(args: argparse.Namespace, rest: Sequence[str]) -> int:
    try:
        module = importlib.import_module(args.delegate)
    except ImportError as err:
        _print_error(f"{args.command}: needs {args.delegate}, which cannot be imported ({err})")
        return 1
    parser = _Parser(prog=f"{PROG} {args.command}")
    module.add_arguments(parser)
    delegated_args = parser.parse_args(list(rest))
    return int(module.run(delegated_args) or 0)


# ----------------------------------------------------------------------------- entry point
def main(argv: Sequence[str] | None = None) -> int:
    """Run ``fence-patrol`` with ``argv`` (default ``sys.argv[1:]``); return the exit status."""
    parser = build_parser()
    try:
        args, rest = parser.parse_known_args(argv)
        if args.handler is _run_delegated:
            return _run_delegated(args, rest)
        if rest:
            parser.error(f"unrecognized arguments: {' '.join(rest)}")
        return int(args.handler(args))
    except SystemExit as stop:
        return stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
    except CliError as err:
        prefix = f"argument {err.argument}: " if err.argument else ""
        _print_error(prefix + err.message)
        return 2
    except ValueError as err:
        flag = _flag_for_library_error(str(err))
        _print_error((f"argument {flag}: " if flag else "") + str(err))
        return 2
    except BrokenPipeError:
        # The reader of stdout went away (``| head``): stop quietly, as other CLI tools do.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except OSError as err:
        # A file that cannot be read or written (a missing run folder, a read-only --out).
        _print_error(str(err))
        return 1


if __name__ == "__main__":
    sys.exit(main())
