"""argparse ``type=`` parsers shared by every command line of the project.

Each parser takes the argument's text and returns the value, or raises
``argparse.ArgumentTypeError`` with a message that ends in the offending text; argparse puts
the flag in front, e.g. ``argument --d: must be an integer >= 1, got '0'``.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable
from typing import Any

from analytic.model import COUPLINGS
from analytic.objectives import MAX_PATIENCE, PATIENCE_REASON

__all__ = ["FENCE_FLAGS", "DeprecatedAliasStore", "add_fence_flag", "coupling", "int_at_least",
           "int_in", "overlap", "patience", "patience_list",
           "positive_number", "probability",
           "probability_list", "sensing_profile", "state_triple", "territories"]

_INTEGER = re.compile(r"\s*[+-]?\d+\s*")


def int_at_least(minimum: int) -> Callable[[str], int]:
    """A parser of decimal integers ``>= minimum`` (optional sign, surrounding blanks allowed).

    Anything else, ``"1.5"``, ``"1e3"`` or ``"1_000"`` included, gives
    ``must be an integer >= {minimum}, got '{text}'``.
    """

    def parse(text: str) -> int:
        if not _INTEGER.fullmatch(text) or int(text) < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text!r}")
        return int(text)

    parse.__name__ = f"integer >= {minimum}"
    return parse


def _finite_float(text: str) -> float | None:
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def positive_number(text: str) -> float:
    """A parser of finite numbers > 0; anything else, NaN included, gives
    ``must be a finite number > 0, got '{text}'``."""
    value = _finite_float(text)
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


def _in_unit_interval(value: float, low_open: bool, high_open: bool) -> bool:
    above = value > 0.0 if low_open else value >= 0.0
    below = value < 1.0 if high_open else value <= 1.0
    return above and below


def probability(*, low_open: bool = False, high_open: bool = False) -> Callable[[str], float]:
    """A parser of finite numbers in [0, 1], with 0 (``low_open``) or 1 (``high_open``) left out.

    Anything else, NaN included, gives ``must be a number in (0, 1], got '{text}'`` (the
    interval as configured).
    """
    interval = f"{'(' if low_open else '['}0, 1{')' if high_open else ']'}"

    def parse(text: str) -> float:
        value = _finite_float(text)
        if value is None or not _in_unit_interval(value, low_open, high_open):
            raise argparse.ArgumentTypeError(f"must be a number in {interval}, got {text!r}")
        return value

    parse.__name__ = f"number in {interval}"
    return parse


def probability_list(text: str) -> tuple[float, ...]:
    """Parse one probability, or a comma-separated list of them, each a finite number in [0, 1].

    A bad entry gives ``must be probabilities in [0, 1] separated by commas, got '{entry}'``,
    followed by `` in '{text}'`` when there is more than one entry.
    """
    parts = text.split(",")
    values: list[float] = []
    for part in parts:
        value = _finite_float(part)
        if value is None or not _in_unit_interval(value, False, False):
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


_RANGE = re.compile(r"\s*(\d+)\s*-\s*(\d+)\s*")
_SENSE = re.compile(r"\s*([+-]?\d+)\s*:\s*(\S+)\s*")


def territories(text: str) -> tuple[tuple[int, int], ...]:
    """``--territories``: ``FIRST-LAST`` global segments per robot, comma-separated.

    ``"0-9,6-15,12-23"`` gives ``((0, 9), (6, 15), (12, 23))``. Bounds that depend on the fence
    (``LAST < N``, one pair per robot) are checked by :class:`analytic.model.FenceModel`.
    """
    parts = text.split(",")
    out = []
    for part in parts:
        match = _RANGE.fullmatch(part)
        if match is None:
            raise argparse.ArgumentTypeError(
                f"must be FIRST-LAST segment ranges separated by commas (one per robot, e.g. "
                f"0-9,6-15,12-23), got {part.strip()!r}" + (f" in {text!r}" if len(parts) > 1
                                                           else ""))
        first, last = int(match.group(1)), int(match.group(2))
        if first > last:
            raise argparse.ArgumentTypeError(
                f"each range must have FIRST <= LAST, got {part.strip()!r} in {text!r}")
        out.append((first, last))
    return tuple(out)


def sensing_profile(text: str) -> tuple[tuple[int, float], ...]:
    """``--sensing``: ``OFFSET:PROBABILITY`` pairs, comma-separated, offsets integers.

    ``"0:0.9,1:0.5,-1:0.2"`` gives ``((-1, 0.2), (0, 0.9), (1, 0.5))`` (sorted by offset). An
    offset given twice, a non-integer offset or a probability outside [0, 1] is an error.
    """
    parts = text.split(",")
    profile: dict[int, float] = {}
    for part in parts:
        match = _SENSE.fullmatch(part)
        value = _finite_float(match.group(2)) if match is not None else None
        if match is None or value is None or not _in_unit_interval(value, False, False):
            raise argparse.ArgumentTypeError(
                f"must be OFFSET:PROBABILITY pairs separated by commas (integer offsets, "
                f"probabilities in [0, 1], e.g. 0:0.9,1:0.5,-1:0.2), got {part.strip()!r}"
                + (f" in {text!r}" if len(parts) > 1 else ""))
        offset = int(match.group(1))
        if offset in profile:
            raise argparse.ArgumentTypeError(f"offset {offset} given twice in {text!r}")
        profile[offset] = value
    return tuple(sorted(profile.items()))


#: ``--overlap``: segments each equal section is extended by at its inner ends
overlap = int_at_least(0)


def coupling(text: str) -> str:
    """``--coupling``: ``coordinated`` (one shared draw per step) or ``independent``."""
    value = text.strip()
    if value not in COUPLINGS:
        raise argparse.ArgumentTypeError(
            f"must be one of {', '.join(COUPLINGS)}, got {text!r}")
    return value


# ----------------------------------------------------------------------------- flag names
#: the fence's flags by their one name (train.py's), each with the older short spelling some
#: subcommands had; the short ones still work and print a deprecation note
FENCE_FLAGS: dict[str, str] = {"--penetration-time": "--t", "--p-detect": "--p-d"}


class DeprecatedAliasStore(argparse.Action):
    """``store`` that writes one deprecation note to stderr when the flag is spelt by one of
    its ``deprecated`` option strings (the value is taken all the same)."""

    def __init__(self, option_strings: list[str], dest: str, *,
                 deprecated: tuple[str, ...] = (), **kwargs: Any) -> None:
        super().__init__(option_strings, dest, **kwargs)
        self.deprecated = deprecated
        self.preferred = next(o for o in option_strings if o not in deprecated)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:
        if option_string in self.deprecated:
            import sys

            sys.stderr.write(f"{parser.prog}: note: {option_string} is deprecated, use "
                             f"{self.preferred} (the same setting)\n")
        setattr(namespace, self.dest, values)


def add_fence_flag(group: argparse._ActionsContainer, name: str, *, deprecate: bool = True,
                   **kwargs: Any) -> argparse.Action:
    """Add the fence flag ``name`` (a key of :data:`FENCE_FLAGS`) with its short spelling as
    an alias; ``kwargs`` as for ``add_argument`` (``dest`` defaults to the short spelling's,
    ``t`` or ``p_d``, which the commands read).

    ``deprecate``: the short spelling prints a deprecation note (the fence commands). Without
    it (the one-section commands, whose examples and error lines still use ``--t`` /
    ``--p-d``) the short spelling stays first and silent, the long one an equal alias.
    """
    old = FENCE_FLAGS[name]
    kwargs.setdefault("dest", old.lstrip("-").replace("-", "_"))
    if not deprecate:
        return group.add_argument(old, name, **kwargs)
    return group.add_argument(name, old, action=DeprecatedAliasStore, deprecated=(old,),
                              **kwargs)
