"""The fence's command-line flags, declared once for ``train.py`` and every ``fence-patrol``
subcommand.

One table, :data:`FENCE_FLAGS`, holds a flag for every field of
:class:`analytic.model.FenceModel`: its name (``train.py``'s spelling, ``--num-segments``,
``--penetration-time``, ...), the older spelling some subcommands had (``--t``, ``--p-d``), its
metavar, its help and the parser of its value. :func:`add_fence_arguments` adds a command's
share of the table to its parser; :meth:`FenceArgs.from_namespace` reads the parsed values
back and :meth:`FenceArgs.to_model` turns them into the :class:`~analytic.model.FenceModel`
(one rule for defaults, the sensing profile against ``--p-detect`` and the old ``--d``).

Two dialects share the table:

* the *fence* dialect (``fence-patrol partition``, ``train.py``): the fence's own flags;
* the *section* dialect (``ppd``, ``findp``, ``optimize``, ``game``, ``report``,
  ``validate``): commands about one robot's section ``d = N / K``. They take the same flags,
  and the deprecated ``--d D`` (segments per section: ``N = K * D``).

In both, an old spelling (``--t``, ``--p-d``, ``--d``) is the second option string of its flag
(or, ``--d``, a flag of its own listed after ``--num-segments``), works, says in the help that
it is deprecated, and writes one note to stderr naming the exact replacement
(``PROG: note: --t is deprecated, use --penetration-time (the same setting)``).

This module sits below the command layer (``agents``), so that ``train.py``'s parser, which
:mod:`agents.training.patrol` builds, can use it too; it imports nothing heavy.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import sys
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from analytic.errors import ParameterError
from analytic.model import COUPLINGS, DEFAULT_FENCE, TOPOLOGIES, FenceModel, SectionModel

__all__ = [
    "FENCE_FIELDS",
    "FENCE_FLAGS",
    "OLD_SPELLINGS",
    "SECTION_LENGTH",
    "DeprecatedAliasStore",
    "FenceArgs",
    "FenceFlag",
    "add_fence_arguments",
    "coupling",
    "fence_from",
    "flag_of",
    "int_at_least",
    "overlap",
    "probability",
    "section_fence",
    "sensing_profile",
    "territories",
]

# ----------------------------------------------------------------------------- value parsers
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


def finite_float(text: str) -> float | None:
    """``text`` as a finite float, or None (not a number, NaN or infinite)."""
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def in_unit_interval(value: float, low_open: bool, high_open: bool) -> bool:
    """Whether ``value`` lies in [0, 1] with 0 (``low_open``) or 1 (``high_open``) left out."""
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
        value = finite_float(text)
        if value is None or not in_unit_interval(value, low_open, high_open):
            raise argparse.ArgumentTypeError(f"must be a number in {interval}, got {text!r}")
        return value

    parse.__name__ = f"number in {interval}"
    return parse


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
        value = finite_float(match.group(2)) if match is not None else None
        if match is None or value is None or not in_unit_interval(value, False, False):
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


# ----------------------------------------------------------------------------- the table
@dataclass(frozen=True)
class FenceFlag:
    """One flag of the fence.

    Attributes
    ----------
    field : the :class:`~analytic.model.FenceModel` field (and the argparse ``dest``)
    flag : the flag's name, ``train.py``'s spelling
    metavar : what the help shows for its value
    help : what it is, without its default (each command adds its own default)
    parse : the argparse ``type=`` of its value (None: a choice among ``choices``)
    old : the older spelling some subcommands had, or None
    choices : the values a choice flag takes
    """

    field: str
    flag: str
    metavar: str
    help: str
    parse: Callable[[str], Any] | None = None
    old: str | None = None
    choices: tuple[str, ...] | None = None


#: a flag for every field of FenceModel, in the model's order (a new field: one line here)
FENCE_FLAGS: dict[str, FenceFlag] = {f.field: f for f in (
    FenceFlag("num_segments", "--num-segments", "N", "N, segments on the fence",
              int_at_least(1)),
    FenceFlag("num_robots", "--num-robots", "K", "k, robots (sections of d = N/k)",
              int_at_least(1)),
    FenceFlag("tau", "--tau", "TAU", "time steps a turn-around costs (0: free turns, needs "
              "d >= 2)", int_at_least(0)),
    FenceFlag("penetration_time", "--penetration-time", "T", "t, steps a penetration takes",
              int_at_least(1), old="--t"),
    FenceFlag("p_detect", "--p-detect", "P_D", "p_d, detection probability of one step in "
              "the intruder's segment, in (0, 1]", probability(low_open=True), old="--p-d"),
    FenceFlag("topology", "--topology", "{line,ring}", "line: an open fence, robots turn at "
              "its ends; ring: a closed fence", choices=TOPOLOGIES),
    FenceFlag("territories", "--territories", "A-B,...", "FIRST-LAST global segments of each "
              "robot, comma-separated (e.g. 0-9,6-15,12-23); default: the equal sections, "
              "extended by --overlap", territories),
    FenceFlag("overlap", "--overlap", "O", "segments each equal section is extended by at "
              "its inner ends", overlap),
    FenceFlag("sensing", "--sensing", "OFF:P,...", "sensing profile OFFSET:PROBABILITY, "
              "comma-separated (e.g. 0:0.9,1:0.5,-1:0.2; offsets ahead in the heading); its "
              "offset-0 entry is the detection probability", sensing_profile),
    FenceFlag("coupling", "--coupling", "COUPLING", "coordinated: one shared draw per step "
              "for the team; independent: one draw per robot", coupling),
)}
#: the fields, in FenceModel's order
FENCE_FIELDS: tuple[str, ...] = tuple(FENCE_FLAGS)
#: ``--d D`` of the section dialect: segments per section, ``N = K * D`` (its field is not a
#: FenceModel field; :meth:`FenceArgs.to_model` turns it into ``num_segments``)
SECTION_LENGTH = FenceFlag("section_length", "--d", "D", "segments per section (N = K * D)",
                           int_at_least(1), old="--d")
#: old spelling -> the flag to use instead
OLD_SPELLINGS: dict[str, str] = {
    **{f.old: f.flag for f in FENCE_FLAGS.values() if f.old}, "--d": "--num-segments"}
#: what the note of ``--d D`` advises, ``{value}`` the D given: ``--num-segments`` counts the
#: whole fence, so on K robots it is K * D
SECTION_LENGTH_ADVICE = ("--num-segments {value} on one robot, or --num-segments K*{value} "
                         "--num-robots K (the same setting)")
#: what the help of ``--d`` says about it
SECTION_LENGTH_HELP = "deprecated: use --num-segments D on one robot, or --num-segments K*D " \
                      "--num-robots K"
#: the defaults of the fence dialect: the project's default fence
FENCE_DEFAULTS: dict[str, Any] = {
    "num_segments": DEFAULT_FENCE.num_segments, "num_robots": DEFAULT_FENCE.num_robots,
    "tau": DEFAULT_FENCE.tau, "penetration_time": DEFAULT_FENCE.penetration_time,
    "p_detect": DEFAULT_FENCE.p_detect, "topology": DEFAULT_FENCE.topology,
    "territories": None, "overlap": 0, "sensing": None, "coupling": DEFAULT_FENCE.coupling}
#: the defaults of the section dialect: one robot on one section of the default fence (d = 8)
#: (N: K * D unless given)
SECTION_DEFAULTS: dict[str, Any] = {**FENCE_DEFAULTS, "num_segments": None, "num_robots": 1,
                                    "section_length": DEFAULT_FENCE.section_length}


class DeprecatedAliasStore(argparse.Action):
    """``store`` that writes one deprecation note to stderr when the flag is spelt by one of
    its ``deprecated`` option strings (the value is taken all the same).

    The note is ``PROG: note: OLD is deprecated, use ADVICE``; ``advice`` (a format string of
    the parsed ``{value}``) defaults to ``PREFERRED (the same setting)``, ``preferred`` to the
    first option string that is not deprecated. A value that does not parse is argparse's
    error before the action runs, so it gets the error line alone, without a note.
    """

    def __init__(self, option_strings: list[str], dest: str, *,
                 deprecated: tuple[str, ...] = (), preferred: str | None = None,
                 advice: str | None = None, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, **kwargs)
        self.deprecated = deprecated
        self.preferred = preferred or next(o for o in option_strings if o not in deprecated)
        self.advice = advice or f"{self.preferred} (the same setting)"

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:
        if option_string in self.deprecated:
            sys.stderr.write(f"{parser.prog}: note: {option_string} is deprecated, use "
                             f"{self.advice.format(value=values)}\n")
        setattr(namespace, self.dest, values)


# ----------------------------------------------------------------------------- the parser
#: the namespace attribute that holds a command's :class:`_Spec`
SPEC_DEST = "fence_spec"


@dataclass(frozen=True)
class _Spec:
    """What a command's parser declared: its fence fields, their defaults and its dialect."""

    fields: tuple[str, ...]
    defaults: tuple[tuple[str, Any], ...]
    section: bool


def _default_text(value: Any) -> str:
    if isinstance(value, tuple):  # a sensing profile or territories
        return ",".join(f"{a}:{b:g}" if isinstance(b, float) else f"{a}-{b}" for a, b in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def add_fence_arguments(parser: argparse.ArgumentParser, fields: Iterable[str] | None = None,
                        *, group: argparse._ActionsContainer | None = None,
                        defaults: Mapping[str, Any] | None = None, section: bool = False,
                        help_text: Mapping[str, str] | None = None,
                        parsers: Mapping[str, Callable[[str], Any]] | None = None,
                        choices: Mapping[str, tuple[str, ...]] | None = None) -> None:
    """Add the fence flags ``fields`` (default: every one) to ``parser`` (into ``group``).

    Every flag's argparse default is None, so that :meth:`FenceArgs.from_namespace` tells the
    flags given from those left out; the command's defaults (``defaults`` over the dialect's)
    are shown in the help and applied there. Called more than once on one parser (flags in
    several groups), the declarations add up.

    Parameters
    ----------
    parser : the command's parser (its defaults hold the declaration)
    fields : names of :data:`FENCE_FLAGS`, and ``"section_length"`` (``--d``) in the section
        dialect
    group : the argument group to add the flags to (default ``parser``)
    defaults : the command's defaults, by field
    section : the section dialect (the deprecated ``--d`` besides), else the fence dialect;
        in both an old spelling is the second option string of its flag, says in the help that
        it is deprecated and writes a deprecation note when used
    help_text : the command's own help of a field, where its meaning there is narrower
    parsers, choices : a field's stricter parser or choices on this command
    """
    names = tuple(fields) if fields is not None else FENCE_FIELDS
    table = {**FENCE_FLAGS, "section_length": SECTION_LENGTH}
    unknown = [name for name in names if name not in table
               or (name == "section_length" and not section)]
    if unknown:
        raise KeyError(f"not a fence flag of this dialect: {unknown}")
    earlier = parser.get_default(SPEC_DEST)
    if earlier is not None and earlier.section != section:
        raise ValueError("one parser takes the fence flags in one dialect")
    merged = {**(SECTION_DEFAULTS if section else FENCE_DEFAULTS),
              **(dict(earlier.defaults) if earlier else {}), **(defaults or {})}
    spec = _Spec(((earlier.fields if earlier else ()) + names), tuple(merged.items()), section)
    parser.set_defaults(**{SPEC_DEST: spec})
    where = parser if group is None else group
    for name in names:
        entry = table[name]
        default = merged.get(name)
        text = (help_text or {}).get(name, entry.help)
        # the default and, for an old spelling, that it is deprecated, in one parenthesis
        notes = [f"default {_default_text(default)}"] \
            if default is not None and "(default" not in text else []
        if name == "section_length":
            notes.append(SECTION_LENGTH_HELP)
        elif entry.old is not None and entry.old not in text:
            notes.append(f"{entry.old}: its deprecated name")
        if notes:
            text += f" ({'; '.join(notes)})"
        kwargs: dict[str, Any] = {"dest": name, "default": None, "help": text}
        if name in (choices or {}) or entry.choices is not None:
            kwargs["choices"] = (choices or {}).get(name, entry.choices)
        else:
            kwargs["type"] = (parsers or {}).get(name, entry.parse)
            kwargs["metavar"] = entry.metavar
        if name == "section_length":  # --d D: no canonical twin (N = K * D), a flag of its own
            where.add_argument(entry.flag, action=DeprecatedAliasStore,
                               deprecated=(entry.flag,), preferred=OLD_SPELLINGS[entry.flag],
                               advice=SECTION_LENGTH_ADVICE, **kwargs)
        elif entry.old is None:
            where.add_argument(entry.flag, **kwargs)
        else:  # the canonical name first: usage and the help show it
            where.add_argument(entry.flag, entry.old, action=DeprecatedAliasStore,
                               deprecated=(entry.old,), **kwargs)


# ----------------------------------------------------------------------------- the values
@dataclass(frozen=True)
class FenceArgs:
    """The fence as a command line gave it: each field None where its flag was left out,
    ``defaults`` the command's.

    Build one with :meth:`from_namespace` (or directly, in tests); :meth:`to_model` gives the
    :class:`~analytic.model.FenceModel`, :meth:`section` the section model of the section
    commands.
    """

    num_segments: int | None = None
    num_robots: int | None = None
    tau: int | None = None
    penetration_time: int | None = None
    p_detect: float | None = None
    topology: str | None = None
    territories: tuple[tuple[int, int], ...] | None = None
    overlap: int | None = None
    sensing: tuple[tuple[int, float], ...] | None = None
    coupling: str | None = None
    #: ``--d``: segments per section, N = K * D (the section dialect)
    section_length: int | None = None
    defaults: Mapping[str, Any] = dataclasses.field(
        default_factory=lambda: dict(FENCE_DEFAULTS), compare=False)

    @classmethod
    def from_namespace(cls, namespace: argparse.Namespace) -> FenceArgs:
        """The fence flags of a namespace parsed by a parser of :func:`add_fence_arguments`."""
        spec = getattr(namespace, SPEC_DEST, None)
        if not isinstance(spec, _Spec):
            raise ValueError("the namespace was not parsed by a parser of add_fence_arguments")
        values = {name: getattr(namespace, name, None) for name in spec.fields}
        return cls(**values, defaults=dict(spec.defaults))

    def given(self) -> tuple[str, ...]:
        """The fields whose flags were given."""
        names = (*FENCE_FIELDS, "section_length")
        return tuple(name for name in names if getattr(self, name) is not None)

    def value(self, name: str) -> Any:
        """A field as given, or the command's default."""
        given = getattr(self, name)
        return self.defaults.get(name) if given is None else given

    @property
    def robots(self) -> int:
        """K, the robots."""
        return int(self.value("num_robots"))

    @property
    def segments(self) -> int:
        """N: ``--num-segments``, else ``K * --d`` (the section dialect), else the default.

        Raises
        ------
        ParameterError
            On ``section_length`` when ``--d`` and ``--num-segments`` disagree (equal
            sections only: with explicit territories ``--d`` has no say over N).
        """
        k = self.robots
        if self.num_segments is not None:
            n = self.num_segments
            d = self.section_length
            if d is not None and n != k * d and self.territories is None:
                raise ParameterError(
                    "section_length", f"--d {d} (segments per section) and --num-segments {n} "
                                      f"disagree: {k} robot(s) on sections of {d} have "
                                      f"{k * d} segments; give one of them (--d D is "
                                      f"--num-segments K*D)")
            return n
        d = self.value("section_length")
        if d is not None:
            return k * int(d)
        return int(self.value("num_segments"))

    @property
    def section_length_value(self) -> int:
        """d = N / K, the segments of each equal section.

        Raises
        ------
        ParameterError
            On ``num_segments`` when K does not divide N.
        """
        n, k = self.segments, self.robots
        if n % k:
            raise ParameterError(
                "num_segments", f"--num-segments {n} is not divisible by --num-robots {k}: "
                                f"the section has d = N / K segments")
        return n // k

    def section(self) -> SectionModel:
        """The section model ``(d, t, tau, p_d, topology)`` of the section commands.

        Its errors name the section's parameters (``d``, ``t``, ``tau``, ``p_d``), which the
        command line maps to the section commands' flags.
        """
        return SectionModel(self.section_length_value, int(self.value("penetration_time")),
                            int(self.value("tau")), float(self.value("p_detect")),
                            self.value("topology"))

    def model_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of :meth:`to_model`'s :class:`FenceModel`.

        ``p_detect`` goes in unless a sensing profile is given and ``--p-detect`` is not (the
        profile's offset-0 entry is then the detection probability); given both, the model
        checks that they agree.
        """
        # every field of the table by name (left out where neither given nor defaulted: the
        # model's own default), N and K resolved
        kwargs: dict[str, Any] = {name: value for name in FENCE_FIELDS if name != "p_detect"
                                  and (value := self.value(name)) is not None}
        kwargs.update(num_segments=self.segments, num_robots=self.robots)
        if kwargs.get("sensing") is None or self.p_detect is not None:
            kwargs["p_detect"] = self.value("p_detect")
        return kwargs

    def to_model(self) -> FenceModel:
        """The :class:`~analytic.model.FenceModel` of the flags.

        Raises
        ------
        ParameterError
            The model's, naming the field (the command line names its flag, with the value).
        """
        return FenceModel(**self.model_kwargs())


def flag_of(name: str) -> str:
    """The flag of a fence field (``penetration_time`` -> ``--penetration-time``; the section
    dialect's ``section_length`` -> ``--d``)."""
    return SECTION_LENGTH.flag if name == "section_length" else FENCE_FLAGS[name].flag


# ----------------------------------------------------------------------------- rebuilding models
_MISSING = object()


def fence_from(source: Mapping[str, Any] | object, **changes: Any) -> FenceModel:
    """The :class:`~analytic.model.FenceModel` of the fence fields that ``source`` holds.

    ``source`` is a mapping (a JSON record, an env's keyword arguments) or an object with the
    fields as attributes (a scenario, a trainer's config); its other keys are ignored and the
    fields it lacks take the model's defaults. ``changes`` override fields. Every field is
    read by its name from :data:`FENCE_FIELDS`, so a field added to the model is carried, not
    dropped as a constructor call that lists the fields one by one would drop it.
    """
    if isinstance(source, Mapping):
        values = {name: source[name] for name in FENCE_FIELDS if name in source}
    else:
        values = {name: getattr(source, name) for name in FENCE_FIELDS
                  if getattr(source, name, _MISSING) is not _MISSING}
    values.update(changes)
    return FenceModel(**values)


def section_fence(model: FenceModel) -> FenceModel:
    """One section of an equal-sections fence as a fence of one robot: ``d`` segments, the
    fence's ``tau``, ``t``, ``p_d`` and topology, in-segment sensing, coordinated draws (one
    robot has nothing to coordinate). Every other field is carried (:func:`dataclasses.replace`).
    """
    return dataclasses.replace(  # territories None: the model's equal sections
        model, num_segments=model.section_length, num_robots=1, territories=None,  # type: ignore[arg-type]
        overlap=0, sensing=None, coupling="coordinated")
