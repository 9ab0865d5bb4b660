"""IPPO / MAPPO with one shared actor on large coupled fences, scored exactly by structure.

A script, not a test. For each K of ``--robots`` and each seed it trains
``agents.training.marl.train_marl`` with train.py's settings for::

    train.py --algorithm ALG --num-segments 6K --num-robots K --overlap 1 --coupling independent
             --penetration-time 6 --observe own --policy-sharing shared
             --intruder full_knowledge --seed SEED --total-timesteps STEPS

(one actor for every robot; its input holds the robot's index because the end territories are
shorter). After every update it scores the read-off tables exactly, ``analytic.team_value``
``strong_avg`` (structured at this size), against the best independent optimum:
``analytic.team_optimize.optimize_team_policy`` with the team references' settings
(``analytic.team_references.TEAM_OPTIMIZE``, polish 1), computed once per K. It reports per run
the final and best-seen share, the training robot-steps per second (wall time without the
scoring) and the training seconds until the share first reached 95% (None: never), and per K
and algorithm the medians over seeds.

Usage::

    .venv/bin/python benchmarks/bench_marl_scale.py --robots 16,32 --seeds 0,1,2,3,4 \\
        --algorithms mappo,ippo --steps 300000 --out /tmp/marl_scale.json
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from the checkout
    sys.path.insert(0, str(ROOT))

from analytic.files import write_json_atomic  # noqa: E402


def fence_flags(k: int) -> list[str]:
    """train.py's flags of the large fence with ``k`` robots (module doc)."""
    return ["--num-segments", str(6 * k), "--num-robots", str(k), "--overlap", "1",
            "--coupling", "independent", "--penetration-time", "6"]


def reference(k: int) -> dict[str, Any]:
    """The best independent optimum found for the fence (module doc), with its time."""
    from agents.training.patrol import _fence, parse_args
    from analytic.team_optimize import optimize_team_policy
    from analytic.team_references import TEAM_OPTIMIZE

    model = _fence(parse_args(fence_flags(k)))
    began = time.perf_counter()
    found = optimize_team_policy(model, "strong_avg", seed=TEAM_OPTIMIZE["seed"],
                                 restarts=TEAM_OPTIMIZE["restarts"],
                                 iterations=TEAM_OPTIMIZE["iterations"], polish_sweeps=1)
    return {"value": float(found.value), "seconds": time.perf_counter() - began,
            "settings": {**TEAM_OPTIMIZE, "polish_sweeps": 1}}


def run(k: int, algorithm: str, seed: int, steps: int, ref: float) -> dict[str, Any]:
    """One training run, scored after every update (module doc)."""
    from agents.training.marl import marl_args, train_marl
    from agents.training.patrol import _fence, parse_args
    from analytic.team import team_value

    flags = [*fence_flags(k), "--algorithm", algorithm, "--observe", "own",
             "--policy-sharing", "shared", "--intruder", "full_knowledge", "--seed", str(seed),
             "--total-timesteps", str(steps)]
    args = parse_args(flags)
    model = _fence(args)
    settings = marl_args(args, model)
    curve: list[dict[str, float]] = []
    scoring = 0.0
    began = time.perf_counter()

    def record(update: Any) -> None:
        nonlocal scoring
        start = time.perf_counter()
        value = float(team_value(model, update.tables, "strong_avg"))
        curve.append({"steps": update.steps, "share": value / ref,
                      "train_seconds": start - began - scoring})
        scoring += time.perf_counter() - start

    train_marl(settings, model, on_update=record)
    train_seconds = time.perf_counter() - began - scoring
    reached = next((c["train_seconds"] for c in curve if c["share"] >= 0.95), None)
    return {"k": k, "algorithm": algorithm, "seed": seed, "flags": flags,
            "settings": dataclasses.asdict(settings), "robot_steps": curve[-1]["steps"],
            "final_share": curve[-1]["share"], "best_share": max(c["share"] for c in curve),
            "train_seconds": train_seconds, "scoring_seconds": scoring,
            "robot_steps_per_s": curve[-1]["steps"] / train_seconds,
            "seconds_to_95": reached, "curve": curve}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--robots", default="16,32")
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument("--algorithms", default="mappo,ippo")
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--out", default="")
    opts = parser.parse_args(argv)
    try:
        robots = [int(x) for x in opts.robots.split(",")]
        seeds = [int(x) for x in opts.seeds.split(",")]
    except ValueError:
        parser.error(f"--robots and --seeds take comma-separated integers, got "
                     f"{opts.robots!r} and {opts.seeds!r}")
    algorithms = opts.algorithms.split(",")
    if any(k < 2 for k in robots) or opts.steps < 1 \
            or any(a not in ("mappo", "ippo") for a in algorithms):
        parser.error("--robots must be >= 2, --steps >= 1, --algorithms among mappo, ippo")
    results: dict[str, Any] = {"argv": list(argv or sys.argv[1:]), "references": {},
                               "runs": [], "summary": []}
    for k in robots:
        ref = reference(k)
        results["references"][str(k)] = ref
        print(f"k={k}: best independent strong_avg {ref['value']:.6g} "
              f"({ref['seconds']:.0f} s)", flush=True)
        for algorithm in algorithms:
            runs = [run(k, algorithm, seed, opts.steps, ref["value"]) for seed in seeds]
            results["runs"].extend(runs)
            row = {"k": k, "algorithm": algorithm, "seeds": seeds,
                   "median_final_share": statistics.median(r["final_share"] for r in runs),
                   "median_best_share": statistics.median(r["best_share"] for r in runs),
                   "median_robot_steps_per_s": statistics.median(
                       r["robot_steps_per_s"] for r in runs),
                   "seconds_to_95": [r["seconds_to_95"] for r in runs]}
            results["summary"].append(row)
            print(f"k={k} {algorithm}: median final share {row['median_final_share']:.1%}, "
                  f"best seen {row['median_best_share']:.1%}, "
                  f"{row['median_robot_steps_per_s']:.0f} robot-steps/s, "
                  f"time to 95%: {row['seconds_to_95']}", flush=True)
            if opts.out:  # after every cell, so a stopped run keeps what it finished
                write_json_atomic(Path(opts.out), results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
