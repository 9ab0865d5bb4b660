"""``fence-patrol score SOURCE``: the exact score of a policy stored as data.

``SOURCE`` is a run folder of any trainer of this project (``sb3-ppo``, ``aggregated-ppo``,
``ippo``, ``mappo``; its safetensors network, checked, rebuilt without running any code from
the file) or a policy table in JSON::

    {"env": {"num_segments": 12, "num_robots": 2, "penetration_time": 6, "overlap": 1},
     "tables": [[[0.9, 0.8], ...], [[0.7, 0.6], ...]]}

with one ``(d_r, 2)`` straight-probability table per robot (own observations), or
``"joint_states"`` (n, k, 3) and ``"joint_table"`` (n, k) for a team-observing policy (the env
made with ``"observe": "team"``). ``env`` holds keyword arguments of
``fence_patrol_v0.parallel_env`` (the fence only). The policy is scored by
:func:`fence_env.score_policy`; with ``--out`` (a run folder: the folder itself) the report is
written as ``fence-patrol evaluate`` writes one (``report.md``, ``report.html``,
``score.json``, the figure), refusing to replace an earlier one without ``--overwrite``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from agents.fence_args import FENCE_FIELDS
from analytic.errors import ParameterError
from fence_patrol.argtypes import int_at_least
from fence_patrol.commands.common import CliError, check_out_folder

HELP = "exact score of a stored policy: a run folder, or a policy table in JSON"
DESCRIPTION = ("Scores a policy stored as data with fence_env.score_policy: a run folder of "
               "any trainer (its safetensors network) or a JSON table (per-robot (d_r, 2) "
               "tables, or a joint table over listed joint states). Prints the exact values "
               "(Monte Carlo estimates, marked, where the joint chain is out of reach), the "
               "references and the share of the best; writes the report with --out (a run "
               "folder: into the folder). Nothing that can run code is loaded.")

#: the keys of a table file's ``env`` object (the fence and the observations)
ENV_KEYS: tuple[str, ...] = (*FENCE_FIELDS, "observe")
#: largest table file read (bytes)
MAX_TABLE_BYTES = 64 << 20

_positive_int = int_at_least(1)
_non_negative_int = int_at_least(0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fence-patrol score``."""
    parser.add_argument("source", help="a run folder written by train.py, or a policy table "
                                       "(.json)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="write the report into DIR (default for a run folder: the "
                             "folder; for a table: nothing written)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing report in the folder written to")
    parser.add_argument("--draws", choices=("independent", "env"), default=None,
                        help="independent: each robot draws on its own given its observation "
                             "(a library's policy); env: the env's coupling, as train.py's "
                             "trainers draw (default: env for a run folder, which repeats its "
                             "numbers; independent for a table)")
    parser.add_argument("--objective", choices=("strong", "strong_avg", "weak", "blind"),
                        default=None, help="of the references and the share (default: the "
                                           "run's intruder's; weak for a table)")
    parser.add_argument("--patience", type=_non_negative_int, default=None,
                        help="add the timed intruder that waits at most H steps (one section)")
    parser.add_argument("--no-references", action="store_true",
                        help="skip the references (the team optimisers: seconds to minutes); "
                             "a report written with --out computes them all the same")
    parser.add_argument("--mc-fences", type=_positive_int, default=200,
                        help="fences of the report's Monte Carlo check (default %(default)s)")
    parser.add_argument("--mc-steps", type=_positive_int, default=160,
                        help="arrival steps of the check (default %(default)s)")
    parser.add_argument("--seed", type=_non_negative_int, default=0,
                        help="seed of the Monte Carlo check (default %(default)s)")
    parser.add_argument("--json", action="store_true", help="print the score as JSON")


def _read_table(path: Path) -> dict[str, Any]:
    if path.is_symlink() or not path.is_file():
        raise ParameterError("source", f"source {str(path)!r} is neither a run folder nor a "
                                       f"JSON file")
    if path.stat().st_size > MAX_TABLE_BYTES:
        raise ParameterError("source", f"source {str(path)!r} is over "
                                       f"{MAX_TABLE_BYTES >> 20} MiB")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ParameterError("source", f"source {str(path)!r} is not JSON ({err})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("env"), dict):
        raise ParameterError("source", f"source {str(path)!r} must be a JSON object with an "
                                       f"'env' object (the fence) and 'tables' or "
                                       f"'joint_states' and 'joint_table'")
    unknown = sorted(set(doc["env"]) - set(ENV_KEYS))
    if unknown:
        raise ParameterError("source", f"source: unknown env keys {unknown}; allowed: "
                                       f"{list(ENV_KEYS)}")
    return doc


def _env_of(kwargs: dict[str, Any]) -> Any:
    from fence_env import fence_patrol_v0

    fixed = dict(kwargs)
    if isinstance(fixed.get("sensing"), dict):  # JSON keys are strings
        try:
            fixed["sensing"] = {int(o): float(q) for o, q in fixed["sensing"].items()}
        except (TypeError, ValueError):
            raise ParameterError("sensing", f"sensing must map offsets to probabilities, got "
                                            f"{kwargs['sensing']!r}") from None
    if fixed.get("territories") is not None:
        fixed["territories"] = tuple(tuple(t) for t in fixed["territories"])
    try:
        return fence_patrol_v0.parallel_env(**fixed)
    except TypeError as err:
        raise ParameterError("source", f"source: bad env settings ({err})") from None


def _source(args: argparse.Namespace) -> tuple[Any, Any, Path | None, str, str]:
    """(env, policy, folder to write or None, default draws, default objective)."""
    from agents.adapters import run_env, run_policy, table_policy

    path = Path(args.source)
    if path.is_dir():
        from agents.runs import read_config
        from fence_env.scoring import INTRUDER_OBJECTIVES

        env = _env_of(run_env(path))
        config = read_config(path, "source")
        intruder = str(config.get("args", {}).get("intruder", "full_knowledge"))
        objective = INTRUDER_OBJECTIVES.get(intruder, "strong_avg")
        folder = Path(args.out) if args.out is not None else path
        return env, run_policy(path, env), folder, "env", objective
    doc = _read_table(path)
    env = _env_of(doc["env"])
    try:
        if "tables" in doc:
            policy = table_policy(env, doc["tables"])
        else:
            policy = table_policy(env, joint_states=doc.get("joint_states"),
                                  joint_table=doc.get("joint_table"))
    except ParameterError as err:
        raise ParameterError("source", f"source {str(path)!r}: {err}") from None
    out = Path(args.out) if args.out is not None else None
    return env, policy, out, "independent", "weak"


def _shown(value: Any) -> str:
    return "n/a" if value is None else repr(value) if hasattr(value, "low") else f"{value:.6f}"


def run(args: argparse.Namespace) -> int:
    """Score the source; print the values; write the report with a folder to write."""
    from agents.runs import REPORT_FILES, lock_run_dir, unlock_run_dir
    from fence_env.scoring import score_policy
    from fence_patrol.reports.common import versioned
    from fence_patrol.reports.score import SCORE_JSON, named_writer

    if args.out is not None:  # a file or an unwritable place, named before any work
        check_out_folder(args.out)
    env, policy, out, draws, objective = _source(args)
    if out is not None:  # checked before any work, so a refusal costs nothing
        existing = [out / name for name in (*REPORT_FILES, SCORE_JSON) if (out / name).exists()]
        if existing and not args.overwrite:
            raise CliError("--overwrite", f"{existing[0]} exists; pass --overwrite to replace "
                                          f"it")
    try:
        score = score_policy(env, policy, patience=args.patience, draws=args.draws or draws,
                             objective=args.objective or objective,
                             references=not args.no_references)
    except ParameterError as err:
        if err.parameter in ("policy", "tables", "joint_table", "joint_states"):
            raise ParameterError("source", f"source {args.source}: {err}") from None
        raise
    written: list[Path] = []
    if out is not None:
        locked = out.is_dir() and Path(args.source).is_dir()
        if locked:
            lock_run_dir(out, "fence-patrol score")
        try:
            written = score.report(out, named_writer(Path(args.source).name),
                                   fences=args.mc_fences, steps=args.mc_steps, seed=args.seed)
        finally:
            if locked:
                unlock_run_dir(out)
    if args.json:
        doc = versioned("score", score.to_json())
        doc["files"] = [str(p) for p in written]
        print(json.dumps(doc, allow_nan=False))
        return 0
    print(f"{args.source}: observations {score.observe}, draws {score.draws}"
          + ("" if score.exact else " (NOT all exact: estimates marked)"))
    for name, value in score.by_intruder.items():
        print(f"{name:>22}: {_shown(value)}")
    share = score.share
    best = None if share is None else share.get("best")
    if best is not None:
        print(f"{'share of the best':>22}: {100 * best:.1f}% ({score.objective})")
    for note in score.notes:
        print(f"note: {note}")
    if written:
        print("wrote " + ", ".join(str(p) for p in written))
    return 0
