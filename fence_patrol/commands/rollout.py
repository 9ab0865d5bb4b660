"""``fence-patrol rollout RUN_DIR``: watch a run folder's trained team on the fence.

Rebuilds the run's policy from its safetensors network (:func:`agents.adapters.run_policy`;
nothing that can run code is loaded), makes the env of its ``config.json``
(:func:`agents.adapters.run_env`, with the run's intruder and arrival rate) and plays the
team for ``--steps`` steps: ``rollout.gif`` (matplotlib's ``PillowWriter``), ``rollout.png``
(the last frame), ``trace.txt`` (one line per time) and, with ``--mp4`` where ``ffmpeg`` is
installed, ``rollout.mp4``, in ``--out`` (default ``RUN_DIR/rollout``). See
:mod:`fence_patrol.reports.rollout`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from analytic.errors import ParameterError
from fence_patrol.argtypes import int_at_least, int_in
from fence_patrol.commands.common import CliError, check_out_folder
from fence_patrol.reports.rollout import FOLDER, MAX_FPS, MAX_STEPS, Rollout

HELP = "play a run folder's trained team on the fence: GIF, still, text trace"
DESCRIPTION = ("Runs the trained team of a run folder (its safetensors network; nothing that "
               "can run code is loaded) in the env of its config.json, against the run's "
               "intruder, and writes rollout.gif (one frame per time: the start, then every "
               "step), rollout.png (the last frame) and trace.txt (one line per time: robot "
               "segments and headings, intruders arrived, detected, penetrated); rollout.mp4 "
               "too with --mp4 (needs ffmpeg). The same --seed gives the same rollout.")

#: the name of the default output folder inside the run folder (the reports embed its still)
DEFAULT_FOLDER = FOLDER


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fence-patrol rollout``."""
    parser.add_argument("run_dir", help="a run folder written by train.py (any trainer)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help=f"folder to write into (default RUN_DIR/{DEFAULT_FOLDER})")
    parser.add_argument("--steps", type=int_in(1, MAX_STEPS), default=60,
                        help="steps played (default %(default)s; the animation and the trace "
                             "have one more: the start)")
    parser.add_argument("--seed", type=int_at_least(0), default=0,
                        help="seed of the start, the intruders and the robots' draws "
                             "(default %(default)s)")
    parser.add_argument("--fps", type=int_in(1, MAX_FPS), default=4,
                        help="frames per second of the animation (default %(default)s)")
    parser.add_argument("--mp4", action="store_true",
                        help="also write rollout.mp4 (needs ffmpeg)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the rollout files already in the folder")


def _env(run_dir: Path, steps: int) -> Any:
    """The env of the run folder, against the run's intruder, long enough for ``steps``."""
    from agents.adapters import run_env
    from agents.runs import read_config
    from fence_env import fence_patrol_v0

    config = read_config(run_dir, "run_dir")
    settings = config.get("args", {})
    kwargs = run_env(run_dir)
    kwargs["intruder"] = str(settings.get("intruder", "full_knowledge"))
    kwargs["attack_rate"] = float(settings.get("attack_rate", 1.0))
    kwargs["max_cycles"] = steps
    return fence_patrol_v0.parallel_env(**kwargs)


def rollout(run_dir: Path, out: Path, args: argparse.Namespace) -> Rollout:
    """Load the run's team and write its rollout into ``out`` (made if missing)."""
    from agents.adapters import run_policy
    from fence_patrol.reports.rollout import write_rollout

    env = _env(run_dir, args.steps)
    policy = run_policy(run_dir, env)
    try:  # the folder is made only once the team is loaded and the settings fit
        return write_rollout(env, policy, out, steps=args.steps, seed=args.seed,
                             fps=args.fps, mp4=args.mp4, label=run_dir.name)
    except ParameterError as err:
        if err.parameter in ("steps", "fps", "seed", "mp4"):
            raise CliError(f"--{err.parameter}", str(err)) from None
        raise


def _inside(path: Path, folder: Path) -> bool:
    return path.resolve().is_relative_to(folder.resolve())


def run(args: argparse.Namespace) -> int:
    """Check the output folder, then play the run's team and write the rollout."""
    from agents.runs import check_no_links, lock_run_dir, read_config, unlock_run_dir
    from fence_patrol.reports.rollout import ffmpeg_available, rollout_files

    if args.out is not None:  # a file or an unwritable place, named before any work
        check_out_folder(args.out)
    run_dir = Path(args.run_dir)
    read_config(run_dir, "run_dir")  # a missing or bad run folder, before anything is written
    out = Path(args.out) if args.out is not None else run_dir / DEFAULT_FOLDER
    if args.out is None:
        check_out_folder(str(out), "run_dir")
    if args.mp4 and not ffmpeg_available():
        raise CliError("--mp4", "needs ffmpeg, which matplotlib cannot find here (the GIF "
                                "needs nothing more: leave --mp4 out)")
    existing = [out / name for name in rollout_files(args.mp4) if (out / name).exists()]
    if existing and not args.overwrite:
        raise CliError("--overwrite", f"{existing[0]} exists; pass --overwrite to replace it")
    locked = _inside(out, run_dir)
    if locked:  # writing into the run folder: one writer at a time, and never through a link
        check_no_links(run_dir, "run_dir")
        lock_run_dir(run_dir, "fence-patrol rollout")
    try:
        played = rollout(run_dir, out, args)
    finally:
        if locked:
            unlock_run_dir(run_dir)
    print(f"{run_dir}: {played.steps} steps (seed {played.seed}): {played.arrived} intruders "
          f"arrived, {played.detected} detected, {played.penetrated} penetrated")
    print("wrote " + ", ".join(str(p) for p in played.files))
    return 0
