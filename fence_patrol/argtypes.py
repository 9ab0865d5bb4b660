"""argparse ``type=`` parsers shared by every command line of the project.

Each parser takes the argument's text and returns the value, or raises
``argparse.ArgumentTypeError`` with a message that ends in the offending text; argparse puts
the flag in front, e.g. ``argument --num-segments: must be an integer >= 1, got '0'``. The
parsers of the fence's values (and ``int_at_least``, ``probability``) live with the fence's
flags in :mod:`agents.fence_args`, below the command layer, so that ``train.py`` shares them;
they are re-exported here.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable
from typing import Any

from agents.fence_args import FENCE_FLAGS as _TABLE
from agents.fence_args import (
    DeprecatedAliasStore,
    coupling,
    finite_float,
    in_unit_interval,
    int_at_least,
    overlap,
    probability,
    sensing_profile,
    territories,
)
from analytic.objectives import MAX_PATIENCE, PATIENCE_REASON

__all__ = ["FENCE_FLAGS", "DeprecatedAliasStore", "add_fence_flag", "coupling", "int_at_least",
           "int_in", "overlap", "patience", "patience_list",
           "positive_number", "probability",
           "probability_list", "sensing_profile", "state_triple", "territories"]

_INTEGER = re.compile(r"\s*[+-]?\d+\s*")


def positive_number(text: str) -> float:
    """A parser of finite numbers > 0; anything else, NaN included, gives
    ``must be a finite number > 0, got '{text}'``."""
    value = finite_float(text)
    if value is None or value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def int_in(minimum: int, maximum: int) -> Callable[[str], int]:
    """A parser of decimal integers in ``[minimum, maximum]`` (the syntax of
    :func:`int_at_least`); anything else gives ``must be an integer in [min, max], got '...'``.
    """

    def parse(text: str) -> int:
        if not _INTEGER.fullmatch(text) or not minimum <= int(text) <= maximum:
            raise argparse.ArgumentTypeError(
                f"must be an integer in [{minimum}, {maximum}], got {text!r}")
        return int(text)

    parse.__name__ = f"integer in [{minimum}, {maximum}]"
    return parse


def probability_list(text: str) -> tuple[float, ...]:
    """Parse one probability, or a comma-separated list of them, each a finite number in [0, 1].

    A bad entry gives ``must be probabilities in [0, 1] separated by commas, got '{entry}'``,
    followed by `` in '{text}'`` when there is more than one entry.
    """
    parts = text.split(",")
    values: list[float] = []
    for part in parts:
        value = finite_float(part)
        if value is None or not in_unit_interval(value, False, False):
            raise argparse.ArgumentTypeError(
                f"must be probabilities in [0, 1] separated by commas, got {part.strip()!r}"
                + (f" in {text!r}" if len(parts) > 1 else ""))
        values.append(value)
    return tuple(values)


def patience_list(text: str) -> tuple[int, ...]:
    """Parse one patience H, or a comma-separated list of them, each an integer in
    [0, :data:`analytic.objectives.MAX_PATIENCE`].

    A bad entry gives ``must be integers >= 0 separated by commas, got '{entry}'``; one over
    the bound says why H is bounded.
    """
    parts = text.split(",")
    values: list[int] = []
    for part in parts:
        where = f" in {text!r}" if len(parts) > 1 else ""
        if not _INTEGER.fullmatch(part) or int(part) < 0:
            raise argparse.ArgumentTypeError(
                f"must be integers >= 0 separated by commas, got {part.strip()!r}{where}")
        if int(part) > MAX_PATIENCE:
            raise argparse.ArgumentTypeError(
                f"must be <= {MAX_PATIENCE}, got {part.strip()!r}{where} ({PATIENCE_REASON})")
        values.append(int(part))
    return tuple(values)


def patience(text: str) -> int:
    """``--patience H``: one integer in [0, :data:`analytic.objectives.MAX_PATIENCE`]."""
    if not _INTEGER.fullmatch(text) or int(text) < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    if int(text) > MAX_PATIENCE:
        raise argparse.ArgumentTypeError(
            f"must be <= {MAX_PATIENCE}, got {text.strip()!r} ({PATIENCE_REASON})")
    return int(text)


def state_triple(text: str) -> tuple[int, int, int]:
    """``--start``: ``POS,H,C`` (or ``POS,H``, meaning C = 0) with H the heading index 0/1.

    Bounds that depend on the model (``POS < d``, ``C < tau``) are checked by the command.
    """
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


# ----------------------------------------------------------------------------- flag names
#: the fence's flags by their one name (train.py's), each with the older short spelling some
#: subcommands had (from the one table, :data:`agents.fence_args.FENCE_FLAGS`); the short ones
#: still work and print a deprecation note
FENCE_FLAGS: dict[str, str] = {f.flag: f.old for f in _TABLE.values() if f.old}


def add_fence_flag(group: argparse._ActionsContainer, name: str,
                   **kwargs: Any) -> argparse.Action:
    """Add one fence flag ``name`` (a key of :data:`FENCE_FLAGS`) with its short spelling as
    a deprecated alias (the commands use :func:`agents.fence_args.add_fence_arguments`, which
    declares every fence flag from one table; this one flag at a time is kept for callers of
    before); ``kwargs`` as for ``add_argument`` (``dest`` defaults to the short spelling's,
    ``t`` or ``p_d``).

    The name comes first; the short spelling works and writes a deprecation note.
    """
    old = FENCE_FLAGS[name]
    kwargs.setdefault("dest", old.lstrip("-").replace("-", "_"))
    return group.add_argument(name, old, action=DeprecatedAliasStore, deprecated=(old,),
                              **kwargs)
