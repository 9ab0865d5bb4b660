"""``fence-patrol partition``: the price of partition (sections vs shared territories)."""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from typing import Any

from agents.fence_args import FENCE_FLAGS, FenceArgs, add_fence_arguments
from analytic.errors import ParameterError
from analytic.model import DEFAULT_FENCE, FenceModel
from analytic.team_references import TEAM_OPTIMIZE
from fence_patrol.commands.common import (
    CliError,
    add_objective_argument,
    add_output_arguments,
    check_out_folder,
    emit,
    format_table,
    non_negative_int,
    positive_int,
)
from fence_patrol.reports import partition as report

HELP = "the price of partition: best team on equal sections vs overlapping territories"
DESCRIPTION = ("For a fence and an intruder (objective): the best team found on the paper's "
               "equal disjoint sections, on the sections extended by an overlap of 1, 2, ... "
               "segments, with every robot on the whole fence, and for two robots the best "
               "joint policy (robots that see each other), each with its policy. Values are "
               "exact for the policies found. The work is estimated up front; a layout whose "
               "joint chain is too large is reported as not computed.")

#: the objective of train.py's default intruder (full_knowledge: strong_avg), the default here
DEFAULT_OBJECTIVE = "strong_avg"

#: library parameter -> this command's flag
_FLAGS = {**{name: flag.flag for name, flag in FENCE_FLAGS.items()},
          "max_seconds": "--max-seconds", "objective": "--objective", "seed": "--seed",
          "restarts": "--restarts", "iterations": "--iterations", "d": "--num-segments"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fence-patrol partition``."""
    fence = DEFAULT_FENCE
    group = parser.add_argument_group(
        "fence (default: N=24, k=3, t=12, tau=1, p_d=0.9, in-segment sensing, coordinated)")
    add_fence_arguments(
        parser, ("num_segments", "num_robots", "penetration_time", "tau", "p_detect", "sensing",
                 "coupling", "topology"), group=group,
        help_text={"num_segments": "segments of the fence", "num_robots": "robots",
                   "penetration_time": f"t, penetration time in steps (default "
                                       f"{fence.penetration_time}; --t: its deprecated name)",
                   "tau": "steps a turn-around costs",
                   "p_detect": f"p_d, detection probability per step in the robot's segment "
                               f"(default {fence.p_detect}, or sensing[0] with --sensing; "
                               f"--p-d: its deprecated name)",
                   "sensing": "sensing profile, e.g. 0:0.9,1:0.5 (offsets ahead in the heading "
                              "positive; default 0:P_D)",
                   "coupling": "coordinated (one shared draw per step) or independent",
                   "topology": "line only: territories belong to the line"},
        defaults={"sensing": None}, choices={"topology": ("line",)})
    layouts = parser.add_argument_group("layouts")
    layouts.add_argument("--max-overlap", type=non_negative_int, default=2, metavar="O",
                         help="overlaps 1..O besides the sections (default 2)")
    # not fence flags here: layouts to compare, with the fence flags' parsers
    for name, text in (("overlap", "only this overlap (instead of 1..--max-overlap)"),
                       ("territories", "one more layout: these territories")):
        entry = FENCE_FLAGS[name]
        assert entry.parse is not None  # a value flag, not a choice
        layouts.add_argument(entry.flag, type=entry.parse, default=None, metavar=entry.metavar,
                             help=text)
    layouts.add_argument("--no-whole", action="store_true",
                         help="leave out every robot on the whole fence")
    layouts.add_argument("--no-joint", action="store_true",
                         help="leave out the joint-policy optimum (teams of two)")
    add_objective_argument(parser, "what the team maximises (blind: least long-run average "
                                   "ppd over segments)", default=DEFAULT_OBJECTIVE)
    search = parser.add_argument_group("search")
    # the reference settings of every team report (analytic.team_references), so that the
    # same fence and objective give the same numbers here and there
    ref = TEAM_OPTIMIZE
    search.add_argument("--seed", type=non_negative_int, default=ref["seed"],
                        help=f"seed of the optimisers' restarts (default {ref['seed']})")
    search.add_argument("--restarts", type=positive_int, default=ref["restarts"],
                        help="gradient restarts per layout, as for the team reports' "
                             f"references (default {ref['restarts']})")
    search.add_argument("--iterations", type=positive_int, default=ref["iterations"],
                        help=f"gradient steps per restart (default {ref['iterations']})")
    search.add_argument("--max-seconds", type=positive_int, default=600, metavar="S",
                        help="refuse up front when the estimated time is over S (default 600)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="write DIR/partition.md, partition.json and partition.png")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    add_output_arguments(parser)


def _model(args: argparse.Namespace) -> FenceModel:
    fence = FenceArgs.from_namespace(args)
    if fence.segments % fence.robots:  # sections need N divisible by k
        if args.territories is None:
            raise CliError("--num-segments", f"N={fence.segments} is not divisible by "
                                             f"k={fence.robots}: the equal sections need "
                                             f"it (give --territories for other layouts)")
        fence = dataclasses.replace(fence, territories=args.territories)
    return fence.to_model()


def _reference_settings(args: argparse.Namespace) -> bool:
    """Whether the search ran with the team reports' reference settings (TEAM_OPTIMIZE)."""
    return {"seed": args.seed, "restarts": args.restarts,
            "iterations": args.iterations} == dict(TEAM_OPTIMIZE)


def _flagged(err: ParameterError) -> CliError:
    name = err.parameter.split("[", 1)[0].strip()
    return CliError(_FLAGS.get(name), str(err))


def _progress(line: str) -> None:
    sys.stderr.write(f"partition: {line}\n")


def run(args: argparse.Namespace) -> int:
    """Optimise every layout, print the table (or JSON), write --out; return 0."""
    if args.out is not None:  # before the work (42 s of it had been done before)
        check_out_folder(args.out)
    try:
        model = _model(args)
        d = model.num_segments // model.num_robots
        asked = ("--max-overlap", args.max_overlap) if args.overlap is None else \
            ("--overlap", args.overlap)
        if asked[1] > d:
            # each overlap extends the sections of d segments: at most d keeps them on the fence
            raise CliError(asked[0], f"{asked[0]}={asked[1]}: the sections have d={d} segments, "
                                     f"so an overlap is at most {d}")
        overlaps = [args.overlap] if args.overlap is not None else \
            list(range(1, args.max_overlap + 1))
        if args.territories is not None:  # checked here, before any work
            dataclasses.replace(model, territories=args.territories, overlap=0)
        progress = None if args.quiet or args.json else _progress
        result = report.price_of_partition(
            model, args.objective, overlaps=overlaps, whole=not args.no_whole,
            joint=not args.no_joint, territories=args.territories, seed=args.seed,
            restarts=args.restarts, iterations=args.iterations,
            max_seconds=float(args.max_seconds), progress=progress)
    except ParameterError as err:
        raise _flagged(err) from None
    command = "fence-patrol partition " + shlex.join(sys.argv[2:]) if sys.argv[1:2] == [
        "partition"] else None
    payload: dict[str, Any] = result.to_json()
    payload["optimizer"] = {"seed": args.seed, "restarts": args.restarts,
                            "iterations": args.iterations}
    if args.out is not None:
        written = report.write_partition(args.out, result, command)
        payload["files"] = [str(p) for p in written]
    header, rows = report.partition_rows(result)
    m = result.model
    sensing = ",".join(f"{k}:{v:g}" for k, v in m.sensing_profile.items())
    text = (f"Price of partition, objective {args.objective}\nline fence: N={m.num_segments} "
            f"k={m.num_robots} t={m.penetration_time} tau={m.tau} sensing {sensing} "
            f"{m.coupling}\noptimisers (analytic.team_optimize): seed {args.seed}, "
            f"{args.restarts} restarts, {args.iterations} iterations"
            + (" (the team reports' reference settings)" if _reference_settings(args) else "")
            + "\n\n" + format_table(header, rows, left_columns=2))
    notes = report.partition_notes(result)
    if any(r.name == "joint" and r.status == "ok" for r in result.rows):
        notes.append("- joint: robots that see each other, every robot on the whole fence (a "
                     "run's team report gives the joint optimum on its own territories)")
    if notes:
        text += "\n\n" + "\n".join(notes)
    if args.out is not None:
        text += "\n\n" + "\n".join(f"wrote {p}" for p in payload["files"])
    emit(args, payload, text)
    return 0
