"""What the analytic subcommands (``ppd``, ``findp``, ``optimize``, ``report``) share.

The section's fence flags (through :func:`agents.fence_args.add_fence_arguments`), the
``--json`` switch, the error type for values found bad after parsing, and the text and JSON
output.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.fence_args import FenceArgs, add_fence_arguments
from analytic.model import DEFAULT_FENCE, DEFAULT_STRAIGHT, SectionModel, check_state, forced_turns
from analytic.objectives import ALL_OBJECTIVES, OBJECTIVES, check_objective, check_patience
from fence_patrol.argtypes import int_at_least, patience, probability, state_triple
from fence_patrol.reports.common import SCHEMA_VERSIONS, versioned

__all__ = [
    "DEFAULT_D",
    "DEFAULT_P",
    "DEFAULT_P_D",
    "DEFAULT_T",
    "DEFAULT_TAU",
    "OBJECTIVES",
    "SCHEMA_VERSION",
    "SECTION_FIELDS",
    "SECTION_HELP",
    "TOPOLOGY_CHOICES",
    "CliError",
    "add_model_arguments",
    "add_objective_argument",
    "add_output_arguments",
    "add_patience_argument",
    "add_start_argument",
    "check_out_file",
    "check_out_folder",
    "checked_patience",
    "checked_start",
    "emit",
    "format_table",
    "output_problem",
]

#: version of the ``--json`` output schema (the rule: :mod:`fence_patrol.reports.common`)
SCHEMA_VERSION = SCHEMA_VERSIONS["cli"]
TOPOLOGY_CHOICES: tuple[str, ...] = ("line", "ring")
#: the default model: one section of the default fence N = 24, k = 3 (d = 8), t = 12, tau = 1,
#: p_d = 0.9 (analytic.model.DEFAULT_FENCE)
DEFAULT_D = DEFAULT_FENCE.section_length
DEFAULT_T = DEFAULT_FENCE.penetration_time
DEFAULT_TAU = DEFAULT_FENCE.tau
DEFAULT_P_D = DEFAULT_FENCE.p_detect
DEFAULT_P = DEFAULT_STRAIGHT

#: the fence flags of the section commands (d = N / K: one section of K equal sections)
SECTION_FIELDS: tuple[str, ...] = ("num_segments", "num_robots", "section_length",
                                   "penetration_time", "tau", "p_detect", "topology")
#: their help, where the section narrows the fence flag's meaning
SECTION_HELP: dict[str, str] = {
    "num_segments": "N, segments of the fence; the section has d = N / K of them (default: "
                    f"K * {DEFAULT_D})",
    "num_robots": "K, robots on equal sections of the fence (default 1: the section is the "
                  "fence)",
    "section_length": "d, segments per section",
    "penetration_time": "penetration time in steps",
    "tau": "steps a turn-around costs; 0: free turns, needs d >= 2",
    "p_detect": "detection probability per step, in (0, 1]",
    "topology": "line: open fence with forced turns at the section ends; ring: closed "
                "perimeter",
}
positive_int = int_at_least(1)
non_negative_int = int_at_least(0)
detection_probability = probability(low_open=True)  # --p-detect: (0, 1]


class CliError(Exception):
    """A bad command-line value found after parsing; ``argument`` is the flag to blame."""

    def __init__(self, argument: str | None, message: str) -> None:
        super().__init__(message)
        self.argument = argument
        self.message = message


# ----------------------------------------------------------------------------- options
def add_model_arguments(parser: argparse.ArgumentParser, **overrides: Any) -> None:
    """The section's fence flags (:func:`agents.fence_args.add_fence_arguments`, the section
    dialect): ``--num-segments``, ``--num-robots`` (the section is one of K equal sections,
    d = N / K), ``--penetration-time``, ``--tau``, ``--p-detect``, ``--topology``, and the
    deprecated ``--d`` (d itself), ``--t``, ``--p-d``; ``overrides`` go to
    ``add_fence_arguments``.
    """
    group = parser.add_argument_group(
        "model (default: one section of the fence N=24, k=3: d=8, t=12, tau=1, p_d=0.9)")
    help_text = {**SECTION_HELP, **overrides.pop("help_text", {})}
    add_fence_arguments(parser, SECTION_FIELDS, group=group, section=True, help_text=help_text,
                        **overrides)


def add_output_arguments(parser: argparse.ArgumentParser) -> None:
    """``--json``."""
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object (schema in the docs) instead of a table")


def add_objective_argument(parser: argparse.ArgumentParser, what: str, *,
                           patient: bool = False, default: str = "strong") -> None:
    """``--objective``; ``what`` says what the objective is used for.

    ``patient``: also offer the objective ``patient`` and its ``--patience H``
    (:func:`checked_patience` reads them).
    """
    parser.add_argument("--objective", choices=ALL_OBJECTIVES if patient else OBJECTIVES,
                        default=default,
                        help=f"{what}: strong = min over recurrent states of the min ppd; "
                             "strong_avg = long-run average of the min ppd; weak = long-run "
                             "average of the mean ppd"
                             + ("; patient = an intruder that arrives at a random moment and "
                                "waits at most --patience H steps for the best moment"
                                if patient else "") + f" (default {default})")
    if patient:
        add_patience_argument(parser)


def add_patience_argument(parser: argparse.ArgumentParser) -> None:
    """``--patience H``: the steps the intruder of the objective ``patient`` may wait."""
    parser.add_argument("--patience", type=patience, default=None, metavar="H",
                        help="with --objective patient: the steps the intruder may wait "
                             "(an integer >= 0; 0 is strong_avg, large H tends to strong)")


def checked_patience(args: argparse.Namespace) -> int | None:
    """``--patience`` checked against ``--objective`` (needed by ``patient`` only)."""
    objective = check_objective(args.objective)
    return check_patience(objective, getattr(args, "patience", None))


def add_start_argument(parser: argparse._ActionsContainer, help_text: str) -> None:
    """``--start POS,H,C``."""
    parser.add_argument("--start", type=state_triple, default=None, metavar="POS,H,C",
                        help=help_text + " H is the heading index (0: +1, 1: -1), C the "
                                         "remaining turn steps (0: free; may be left out)")


# ----------------------------------------------------------------------------- checks
def section(args: argparse.Namespace) -> SectionModel:
    """The section model of the parsed fence flags (library errors name the parameter)."""
    return FenceArgs.from_namespace(args).section()


def checked_start(args: argparse.Namespace, model: SectionModel) -> tuple[int, int, int] | None:
    """``--start`` checked against the model's d and tau, or None."""
    if args.start is None:
        return None
    pos, _, c = args.start
    if pos >= model.d:
        raise CliError("--start", f"position must be < d={model.d}, got {pos} in "
                                  f"{','.join(map(str, args.start))!r}")
    if c >= max(model.tau, 1):  # tau = 0 keeps a turn axis of length 1
        raise CliError("--start", f"C must be < max(tau, 1)={max(model.tau, 1)}, got {c} in "
                                  f"{','.join(map(str, args.start))!r}")
    return check_state("start", args.start, model.d, model.tau)


def output_problem(out: str, *, folder: bool = True) -> str | None:
    """Why ``out`` cannot be written as an output folder (``folder``) or file; None if it can.

    From the file system alone, before any work: an empty path, a file where a folder is needed
    or a folder where a file is, a path below a file, and a nearest existing folder in which
    nothing can be created. That last one is probed by making and removing an empty folder
    there: ``os.access`` says yes to root even in ``/proc``.
    """
    if not out.strip():
        return f"{out!r} is not a path (an empty path would write into the current folder)"
    path = Path(out)
    if folder and path.exists() and not path.is_dir():
        return f"{out!r} exists and is not a folder"
    if not folder and path.is_dir():
        return f"{out!r} is a folder; give the path of a file"
    if not folder and path.exists() and not path.is_file():
        return f"{out!r} exists and is not a regular file"
    existing = path if folder else path.parent
    while not existing.exists() and existing.parent != existing:
        existing = existing.parent
    if not existing.is_dir():
        return f"{out!r}: {str(existing)!r} is not a folder"
    try:
        probe = tempfile.mkdtemp(prefix=".fence-patrol-probe-", dir=existing)
    except OSError as err:
        return f"{out!r}: nothing can be created in {str(existing)!r} ({err.strerror or err})"
    os.rmdir(probe)
    return None


def check_out_folder(out: str, flag: str = "--out") -> None:
    """Refuse an output folder that cannot be one, before any work (:func:`output_problem`):
    a :class:`CliError` naming ``flag``."""
    problem = output_problem(out)
    if problem is not None:
        raise CliError(flag, problem)


def check_out_file(out: str, flag: str) -> None:
    """Refuse an output file that cannot be written, before any work (:func:`output_problem`)."""
    problem = output_problem(out, folder=False)
    if problem is not None:
        raise CliError(flag, problem)


def policy_from_values(values: Sequence[float], d: int) -> np.ndarray:
    """``--p``: one value (constant policy) or 2*d values, as a (d, 2) array."""
    from analytic.ppd import TABLE_BYTES_LIMIT

    if 16 * d > TABLE_BYTES_LIMIT:  # from the number, before np.full tries to allocate it
        raise CliError("--num-segments", f"d={d}: its policy alone would take "
                                         f"{16 * d / 2**30:.3g} GiB, over the limit of "
                                         f"{TABLE_BYTES_LIMIT / 2**30:.3g} GiB")
    if len(values) == 1:
        return np.full((d, 2), float(values[0]))
    if len(values) != 2 * d:
        raise CliError("--p", f"needs 1 value (constant policy) or 2*d={2 * d} values "
                              f"(p[pos, h] per state), got {len(values)}")
    return np.asarray(values, dtype=np.float64).reshape(d, 2)


# ----------------------------------------------------------------------------- output
def model_json(model: SectionModel) -> dict[str, Any]:
    """The section as the ``model`` entry of the JSON output."""
    return {"d": model.d, "t": model.t, "tau": model.tau, "p_d": model.p_d,
            "topology": model.topology}


def model_line(model: SectionModel) -> str:
    """The section as one line of text."""
    return (f"{model.topology} section: d={model.d} t={model.t} tau={model.tau} "
            f"p_d={model.p_d:g}")


def heading_sign(h: int) -> str:
    """Heading index 0/1 as ``+1``/``-1``."""
    return "+1" if h == 0 else "-1"


def where(start: tuple[int, int, int] | None) -> str:
    """Where a value is measured: long-run, or at a start state."""
    if start is None:
        return "long-run, patrol started at 0,0,0"
    pos, h, c = start
    return f"at start state {pos},{h},{c}: pos {pos}, heading {heading_sign(h)}, c {c}"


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


def emit(args: argparse.Namespace, payload: dict[str, Any], text: str) -> None:
    """Print ``payload`` as one JSON object (with ``--json``) or ``text``."""
    if args.json:
        document = versioned("cli", {"command": args.command, **payload})  # NaN -> null
        sys.stdout.write(json.dumps(document, allow_nan=False) + "\n")
    else:
        sys.stdout.write(text.rstrip("\n") + "\n")


def policy_table_text(straight: np.ndarray, topology: str) -> str:
    """The (d, 2) policy as text; an outward end of a line section always turns: 'forced'."""
    d = straight.shape[0]
    forced = forced_turns(d, topology)

    def cell(pos: int, h: int) -> str:
        return "forced" if forced[pos, h] else f"{straight[pos, h]:.6f}"

    rows = [[str(pos), cell(pos, 0), cell(pos, 1)] for pos in range(d)]
    return format_table(["pos", "p(+1)", "p(-1)"], rows)
