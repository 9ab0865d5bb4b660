"""One fence, one set of flags (issue 36): agents.fence_args declares the fence's flags once;
train.py and every fence-patrol subcommand that describes a fence take them, and the old
spellings (--d, --t, --p-d) still work, each with a deprecation note naming its replacement."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents import fence_args
from agents.fence_args import (
    FENCE_FIELDS,
    FENCE_FLAGS,
    OLD_SPELLINGS,
    FenceArgs,
    add_fence_arguments,
)
from agents.training import patrol
from analytic.errors import ParameterError
from analytic.model import FenceModel, SectionModel
from fence_patrol import cli
from fence_patrol.commands import common

#: the fence fields each subcommand takes (the others take their fence from a run folder, a
#: table file or named scenarios, and have no fence flags)
FIELDS_OF: dict[str, tuple[str, ...]] = {
    **{name: common.SECTION_FIELDS for name in ("ppd", "findp", "optimize", "game")},
    "report": FENCE_FIELDS,
    "validate": FENCE_FIELDS,
    "partition": ("num_segments", "num_robots", "tau", "penetration_time", "p_detect",
                  "topology", "territories", "overlap", "sensing", "coupling"),
    "train": FENCE_FIELDS,
}
#: subcommands without fence flags
NO_FENCE = ("evaluate", "scenarios", "sweep", "adversary", "score", "rollout")
#: a value each flag takes on a small fence (N = 6, K = 2: d = 3)
VALUES: dict[str, str] = {"num_segments": "6", "num_robots": "2", "tau": "1",
                          "penetration_time": "4", "p_detect": "0.8", "topology": "line",
                          "territories": "0-3,2-5", "overlap": "1", "sensing": "0:0.8,1:0.3",
                          "coupling": "independent"}


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {o for action in parser._actions for o in action.option_strings}


def _parse(parser: argparse.ArgumentParser, argv: list[str]) -> tuple[argparse.Namespace, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        args = parser.parse_args(argv)
    return args, err.getvalue()


def _parser(fields: tuple[str, ...] | None = None, *, section: bool = False,
            prog: str = "x") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog)
    add_fence_arguments(parser, fields, section=section)
    return parser


# ----------------------------------------------------------------------------- the table
def test_the_table_has_a_flag_for_every_model_field() -> None:
    """A field added to FenceModel fails here until its flag is in the one table."""
    assert FENCE_FIELDS == tuple(f.name for f in dataclasses.fields(FenceModel))
    assert set(FENCE_FIELDS) <= {f.name for f in dataclasses.fields(FenceArgs)}
    for name, entry in FENCE_FLAGS.items():
        assert entry.field == name and entry.flag == patrol.flag(name)  # train.py's spelling


def test_errors_of_every_fence_parameter_name_its_flag() -> None:
    """A library error about a fence field (ParameterError.parameter) names the field's flag;
    the section's own parameters (SectionModel's d = N / K, t, p_d) name the canonical flags,
    and only an error about --d itself (it disagrees with --num-segments) names --d."""
    for name in FENCE_FIELDS:
        assert cli.FLAG_OF_PARAMETER[name] == FENCE_FLAGS[name].flag
    assert {p: cli.FLAG_OF_PARAMETER[p] for p in ("d", "t", "p_d", "section_length")} == {
        "d": "--num-segments", "t": "--penetration-time", "p_d": "--p-detect",
        "section_length": "--d"}


def test_every_fence_subcommand_takes_the_canonical_flags() -> None:
    parsers = _subparsers()
    assert set(FIELDS_OF) | set(NO_FENCE) == set(parsers)  # a new subcommand is placed here
    for name, fields in FIELDS_OF.items():
        names = _options(parsers[name])
        wanted = {FENCE_FLAGS[f].flag for f in fields if f in FENCE_FLAGS}
        assert wanted <= names, (name, wanted - names)
    for name in NO_FENCE:
        assert not set(OLD_SPELLINGS) & _options(parsers[name]), name


@pytest.mark.parametrize("name", sorted(FIELDS_OF))
def test_help_lists_the_canonical_names(name: str) -> None:
    text = _subparsers()[name].format_help()
    for field in FIELDS_OF[name]:
        if field in FENCE_FLAGS:
            assert FENCE_FLAGS[field].flag in text, (name, field)


@pytest.mark.parametrize("name", [n for n in FIELDS_OF if n != "train"])
def test_every_subcommand_parses_its_fence_by_the_canonical_flags(name: str) -> None:
    parser = _subparsers()[name]
    fields = [f for f in FIELDS_OF[name] if f in FENCE_FLAGS
              and f not in ("territories", "overlap")]  # partition's layouts, not the fence
    argv = [name]
    for field in fields:
        argv += [FENCE_FLAGS[field].flag, VALUES[field]]
    args, err = _parse(cli.build_parser(), argv)
    assert err == ""
    fence = FenceArgs.from_namespace(args)
    for field in fields:
        assert fence.given().count(field) == 1, (name, field)
    assert parser.prog.endswith(name)


# ----------------------------------------------------------------------------- old spellings
@pytest.mark.parametrize(("old", "new"), [("--t", "--penetration-time"),
                                          ("--p-d", "--p-detect")])
def test_an_old_spelling_of_the_fence_dialect_works_and_says_so_once(old: str,
                                                                    new: str) -> None:
    parser = _parser(prog="fence-patrol partition")
    by_new, quiet = _parse(parser, [new, "0.5" if new == "--p-detect" else "7"])
    by_old, note = _parse(parser, [old, "0.5" if new == "--p-detect" else "7"])
    assert quiet == "" and vars(by_old) == vars(by_new)
    assert note == f"fence-patrol partition: note: {old} is deprecated, use {new} (the same " \
                   "setting)\n"


#: the notes of the section dialect's old spellings, ``--d 4 --t 5 --p-d 0.5`` (format with
#: the command's prog)
SECTION_NOTES = (
    "{prog}: note: --d is deprecated, use --num-segments 4 on one robot, or --num-segments K*4 "
    "--num-robots K (the same setting)",
    "{prog}: note: --t is deprecated, use --penetration-time (the same setting)",
    "{prog}: note: --p-d is deprecated, use --p-detect (the same setting)")


def test_the_section_dialect_notes_name_the_replacement() -> None:
    """Each old spelling of the section commands works and writes one note naming the exact
    flag that replaces it (--d D: --num-segments D on one robot, K*D on K robots); the
    canonical flags parse to the same values without a word."""
    parser = _parser(common.SECTION_FIELDS, section=True, prog="fence-patrol ppd")
    by_old, notes = _parse(parser, ["--d", "4", "--t", "5", "--p-d", "0.5"])
    by_new, quiet = _parse(parser, ["--num-segments", "4", "--penetration-time", "5",
                                    "--p-detect", "0.5"])
    assert notes.splitlines() == [n.format(prog="fence-patrol ppd") for n in SECTION_NOTES]
    assert quiet == ""
    old, new = FenceArgs.from_namespace(by_old), FenceArgs.from_namespace(by_new)
    assert old.section() == new.section() == SectionModel(4, 5, 1, 0.5, "line")
    # on K robots the note's K*D is the N of the canonical spelling
    on_two, _ = _parse(parser, ["--num-robots", "2", "--d", "4"])
    assert FenceArgs.from_namespace(on_two).segments == 2 * 4
    # the canonical name comes first: usage and the help show it, and the help says which
    # spelling is deprecated
    assert OLD_SPELLINGS == {"--t": "--penetration-time", "--p-d": "--p-detect",
                             "--d": "--num-segments"}
    for action in parser._actions:
        old_names = [o for o in action.option_strings if o in OLD_SPELLINGS]
        if old_names and action.dest != "section_length":
            assert action.option_strings == [OLD_SPELLINGS[old_names[0]], old_names[0]]
            assert f"{old_names[0]}: its deprecated name" in (action.help or "")
        elif old_names:
            assert "deprecated: use --num-segments D on one robot" in (action.help or "")


@pytest.mark.parametrize("name", ["ppd", "findp", "optimize", "game", "report", "validate"])
def test_help_of_a_section_command_lists_canonical_names_first(name: str) -> None:
    """In a section command's usage line and help, each canonical flag comes before the old
    spelling it replaces, and the help calls each old spelling deprecated."""
    text = _subparsers()[name].format_help()
    usage = " ".join(text.split("\n\n")[0].split())
    assert "[--penetration-time T]" in usage and "[--p-detect P_D]" in usage
    assert "--t " not in usage and "--p-d " not in usage  # second option strings: help only
    assert usage.index("[--num-segments N]") < usage.index("[--d D]")
    flat = " ".join(text.split())
    for phrase in ("--penetration-time T, --t T", "--p-detect P_D, --p-d P_D",
                   "--t: its deprecated name", "--p-d: its deprecated name",
                   "deprecated: use --num-segments D on one robot, or --num-segments K*D "
                   "--num-robots K"):
        assert phrase in flat, (name, phrase)
    assert flat.index("--num-segments N ") < flat.index("--d D ")


def test_old_spellings_are_not_train_py_s() -> None:
    assert not set(OLD_SPELLINGS) & _options(patrol.build_parser())


# ----------------------------------------------------------------------------- the same fence
FENCES = st.builds(
    lambda k, d, t, tau, p, ring: (k, d, t, tau, p, ring),
    st.integers(1, 4), st.integers(2, 6), st.integers(1, 9), st.integers(0, 3),
    st.sampled_from(["1", "0.9", "0.55", "0.125"]), st.booleans())


def _old_and_new(fence: tuple[int, int, int, int, str, bool]) -> tuple[list[str], list[str]]:
    k, d, t, tau, p, ring = fence
    topology = ["--topology", "ring"] if ring else []
    old = ["--num-robots", str(k), "--d", str(d), "--t", str(t), "--tau", str(tau),
           "--p-d", p, *topology]
    new = ["--num-robots", str(k), "--num-segments", str(k * d), "--penetration-time", str(t),
           "--tau", str(tau), "--p-detect", p, *topology]
    return old, new


@settings(max_examples=40, deadline=None, derandomize=True)
@given(FENCES)
def test_old_and_canonical_flags_describe_the_same_fence(
        fence: tuple[int, int, int, int, str, bool]) -> None:
    """The section commands (report's parser: section and whole fence), partition and
    train.py: the same FenceModel from the old spellings and from the canonical names."""
    old, new = _old_and_new(fence)
    report = _subparsers()["report"]
    by_old = FenceArgs.from_namespace(_parse(report, old)[0])
    by_new = FenceArgs.from_namespace(_parse(report, new)[0])
    assert by_old.segments == by_new.segments == fence[0] * fence[1]
    assert by_old.section() == by_new.section() == SectionModel(
        fence[1], fence[2], fence[3], float(fence[4]), "ring" if fence[5] else "line")
    model = by_new.to_model()
    assert by_old.to_model() == model
    # partition (no --d; ring is refused there) and train.py read the same flags
    fence_new = list(new)
    if not fence[5]:
        partition = _subparsers()["partition"]
        legacy = [{"--penetration-time": "--t", "--p-detect": "--p-d"}.get(a, a)
                  for a in fence_new]
        assert FenceArgs.from_namespace(_parse(partition, legacy)[0]).to_model() == model
        assert FenceArgs.from_namespace(_parse(partition, fence_new)[0]).to_model() == model
    trained = patrol.args_from_namespace(patrol.build_parser().parse_args(fence_new))
    assert patrol._fence(trained) == model


def test_territories_sensing_and_coupling_reach_the_model() -> None:
    argv = [f for name in FENCE_FIELDS if name != "overlap"
            for f in (FENCE_FLAGS[name].flag, VALUES[name])]
    args, _ = _parse(_parser(), argv)
    model = FenceArgs.from_namespace(args).to_model()
    assert model == FenceModel(6, 2, 1, 4, 0.8, territories=((0, 3), (2, 5)),
                               sensing={0: 0.8, 1: 0.3}, coupling="independent")
    # the profile's offset 0 is the detection probability when --p-detect is left out
    args, _ = _parse(_parser(), ["--num-segments", "6", "--num-robots", "2",
                                 "--sensing", "0:0.4,1:0.3"])
    assert FenceArgs.from_namespace(args).to_model().p_detect == 0.4


# ----------------------------------------------------------------------------- bad values
def test_flags_that_disagree_are_refused_naming_flags_and_values() -> None:
    section = _parser(common.SECTION_FIELDS, section=True)
    args, _ = _parse(section, ["--d", "3", "--num-segments", "10", "--num-robots", "2"])
    with pytest.raises(ParameterError) as err:
        FenceArgs.from_namespace(args).to_model()
    assert err.value.parameter == "section_length"
    assert "--d 3" in str(err.value) and "--num-segments 10" in str(err.value)
    args, _ = _parse(section, ["--num-segments", "10", "--num-robots", "3"])
    with pytest.raises(ParameterError, match="--num-segments 10 is not divisible by "
                                             "--num-robots 3") as err:
        FenceArgs.from_namespace(args).section()
    assert err.value.parameter == "num_segments"
    args, _ = _parse(_parser(), ["--p-detect", "0.5", "--sensing", "0:0.9"])
    with pytest.raises(ParameterError, match=r"p_detect=0\.5 disagrees") as err:
        FenceArgs.from_namespace(args).to_model()
    assert err.value.parameter == "p_detect"


@pytest.mark.parametrize(("argv", "flag"), [
    (["ppd", "--d", "3", "--num-segments", "7"], "--d"),
    (["findp", "--num-segments", "7", "--num-robots", "2"], "--num-segments"),
    (["partition", "--num-segments", "6", "--num-robots", "2", "--p-detect", "0.5",
      "--sensing", "0:0.9"], "--p-detect"),
    (["partition", "--penetration-time", "0"], "--penetration-time/--t"),
    (["validate", "--num-robots", "2", "--num-segments", "6", "--territories", "0-9,3-5"],
     "--territories")])
def test_the_command_line_names_the_flag(argv: list[str], flag: str,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """One error line naming the flag, the last line of stderr; before it only the notes of
    the old spellings given (written as they are parsed)."""
    assert cli.main(argv) == 2
    *notes, error = capsys.readouterr().err.splitlines()
    assert error.startswith(f"fence-patrol: error: argument {flag}: "), error
    assert notes == expected_notes(argv)


def expected_notes(argv: list[str]) -> list[str]:
    """The deprecation notes of the old spellings in ``argv`` (a fence-patrol command line),
    in order."""
    prog = f"fence-patrol {argv[0]}"
    notes = []
    for flag, value in zip(argv, [*argv[1:], ""], strict=True):
        if flag == "--d":
            notes.append(f"{prog}: note: --d is deprecated, use --num-segments {value} on one "
                         f"robot, or --num-segments K*{value} --num-robots K (the same setting)")
        elif flag in OLD_SPELLINGS:
            notes.append(f"{prog}: note: {flag} is deprecated, use {OLD_SPELLINGS[flag]} (the "
                         "same setting)")
    return notes


def test_a_namespace_of_another_parser_is_refused() -> None:
    with pytest.raises(ValueError, match="add_fence_arguments"):
        FenceArgs.from_namespace(argparse.Namespace(num_segments=4))
    with pytest.raises(KeyError):
        add_fence_arguments(argparse.ArgumentParser(), ["section_length"])  # section only


# ----------------------------------------------------------------------------- rebuilding models
RICH = FenceModel(9, 2, 2, 5, 0.7, territories=((0, 5), (3, 8)), sensing={0: 0.7, -1: 0.2},
                  coupling="independent")


def test_fence_from_carries_every_field_of_a_record_or_an_object() -> None:
    record = {f.name: getattr(RICH, f.name) for f in dataclasses.fields(FenceModel)}
    assert fence_args.fence_from(record) == RICH
    assert fence_args.fence_from(RICH) == RICH
    assert fence_args.fence_from({**record, "max_cycles": 9}) == RICH  # other keys ignored
    assert fence_args.fence_from(record, coupling="coordinated") == dataclasses.replace(
        RICH, coupling="coordinated")
    assert fence_args.fence_from({"num_segments": 4}) == FenceModel(4)  # the model's defaults
    # a team report's record (JSON lists) gives back its model
    json_like = {"num_segments": 9, "num_robots": 2, "tau": 2, "penetration_time": 5,
                 "p_detect": 0.7, "territories": [[0, 5], [3, 8]],
                 "sensing": [[-1, 0.2], [0, 0.7]], "coupling": "independent"}
    assert fence_args.fence_from(json_like) == RICH


def test_section_fence_is_one_robot_on_one_section() -> None:
    model = FenceModel(12, 3, 2, 7, 0.6, topology="ring", coupling="independent")
    assert fence_args.section_fence(model) == FenceModel(4, 1, 2, 7, 0.6, "ring")
    overlapped = FenceModel(12, 3, 1, 5, 0.8, overlap=1)
    with pytest.raises(ParameterError):  # unequal territories have no one section
        fence_args.section_fence(overlapped)


# ----------------------------------------------------------------------------- whole commands
_VALIDATE = ["--n", "200", "--chains", "2", "--chain-steps", "200", "--no-progress", "--json"]
_PARTITION = ["--max-overlap", "1", "--restarts", "1", "--iterations", "5", "--no-whole",
              "--no-joint", "--quiet", "--json"]
SAME_OUTPUT: list[tuple[list[str], list[str]]] = [
    (["ppd", "--d", "3", "--t", "4", "--p-d", "0.8", "--json"],
     ["ppd", "--num-segments", "3", "--penetration-time", "4", "--p-detect", "0.8", "--json"]),
    (["findp", "--d", "4", "--t", "5", "--tau", "0", "--json"],
     ["findp", "--num-segments", "8", "--num-robots", "2", "--penetration-time", "5",
      "--tau", "0", "--json"]),
    (["game", "--d", "3", "--t", "3", "--no-optimize", "--json"],
     ["game", "--num-segments", "3", "--penetration-time", "3", "--no-optimize", "--json"]),
    (["validate", "--d", "3", "--t", "3", "--p-d", "0.7", *_VALIDATE],
     ["validate", "--num-segments", "3", "--penetration-time", "3", "--p-detect", "0.7",
      *_VALIDATE]),
    (["optimize", "--d", "3", "--t", "4", "--p-d", "0.8", "--seed", "1", "--json"],
     ["optimize", "--num-segments", "3", "--penetration-time", "4", "--p-detect", "0.8",
      "--seed", "1", "--json"]),
    (["report", "--d", "2", "--t", "3", "--p-d", "0.8", "--quiet", "--json", "--out"],
     ["report", "--num-segments", "2", "--penetration-time", "3", "--p-detect", "0.8",
      "--quiet", "--json", "--out"]),
    (["partition", "--num-segments", "6", "--num-robots", "2", "--t", "4", "--p-d", "0.8",
      *_PARTITION],
     ["partition", "--num-segments", "6", "--num-robots", "2", "--penetration-time", "4",
      "--p-detect", "0.8", *_PARTITION]),
]


def _untimed(document: Any) -> Any:
    """A JSON document without its wall-clock entries (``seconds``), which differ per run."""
    if isinstance(document, dict):
        return {k: _untimed(v) for k, v in document.items() if "seconds" not in k}
    if isinstance(document, list):
        return [_untimed(v) for v in document]
    return document


def _run(argv: list[str], out: Path, capsys: pytest.CaptureFixture[str]) -> tuple[Any, str]:
    """The JSON document a command prints (a report's files read back, its folder ``out``
    left out) and its stderr."""
    assert cli.main([*argv, str(out)] if argv[-1] == "--out" else argv) == 0
    captured = capsys.readouterr()
    document = json.loads(captured.out)
    if argv[0] == "report":
        assert document.pop("out_dir") == str(out)
        document["files"] = {Path(f).name: Path(f).read_bytes() if f.endswith(".md") else None
                             for f in document["files"]}
    return _untimed(document), captured.err


@pytest.mark.parametrize(("old", "new"), [
    # partition optimises (17 s on the shared cores): the slow suite; its parse is tested above
    pytest.param(o, n, marks=pytest.mark.slow) if o[0] == "partition" else (o, n)
    for o, n in SAME_OUTPUT], ids=[o[0] for o, _ in SAME_OUTPUT])
def test_a_command_prints_the_same_by_old_and_canonical_flags(
        old: list[str], new: list[str], capsys: pytest.CaptureFixture[str],
        tmp_path: Path, request: pytest.FixtureRequest) -> None:
    """stdout the same (a report's Markdown too, byte for byte; its reproduction line is in
    the canonical flags either way); stderr exactly the notes of the old spellings, and
    nothing with the canonical flags."""
    if old[0] in ("optimize", "report"):
        request.getfixturevalue("quick_optimizer")  # a small search budget (partition: its own)
    by_old, notes = _run(old, tmp_path / "rep", capsys)
    by_new, quiet = _run(new, tmp_path / "rep", capsys)
    assert by_old == by_new
    assert quiet == ""
    assert notes.splitlines() == expected_notes(old) and len(expected_notes(old)) >= 2
