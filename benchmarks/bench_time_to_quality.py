"""Time to quality: wall-clock until the learned policy reaches 99% / 99.5% of the optimum.

``python benchmarks/bench_time_to_quality.py [--scenarios default,tau2,...] [--seeds 0,1,2]
[--intruder full_knowledge] [--trainers sb3,aggregated] [--sb3-budget STEPS]
[--aggregated-budget STEPS] [--aggregated FIELD=VALUE ...] [--targets 0.99,0.995]
[--sb3-head auto]``

Against ``full_knowledge_timed`` both trainers play strike episodes with train.py's automatic
settings (the aggregated runs those of ``train.py --algorithm aggregated-ppo``, the certain
head included); ``--sb3-head softmax`` gives the SB3 runs the head they had before issue 25,
and ``--targets 0.95,0.99`` times the shares that matter there.

Trains each trainer in-process on each scenario and seed, and after every update reads the
exact value of the policy's read-off table against the intruder trained against (the
``on_update`` of both trainers), as a share of the scenario's optimum
(:func:`fence_patrol.experiments.scenarios.optimum_value`). It prints one row per run: the
wall-clock seconds from the trainer's call until the share first reached 99% and 99.5% (``-``:
never), the final share and the total time; then, per scenario, the medians side by side and
the ratios SB3 / aggregated. Trainers:

* ``sb3``: ``agents.training.patrol.train`` with ``algorithm="sb3-ppo"`` and otherwise
  ``train.py``'s defaults (no report, run folder in a temporary folder that is removed),
  Stable-Baselines3's PPO, the reference and ``train.py``'s default before issue 24;
* ``aggregated``: :func:`agents.training.aggregated.train_aggregated` with the configuration
  ``train.py --algorithm aggregated-ppo`` gives it
  (:func:`agents.training.patrol.aggregated_config`: fences per robot count, episode kind,
  discounting), then ``--aggregated`` on top.

Both are timed with torch, SB3 and the numba kernels already loaded (one warm-up), so the
times are the training itself. The full benchmark (six scenarios, three seeds, SB3 at 1,000,000
steps) takes about 15 minutes on a quiet 2-core machine; ``--scenarios`` and ``--seeds`` cut it.
``--json PATH`` writes every run's curve.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from typing import Any

from agents.training import UpdateInfo
from agents.training.aggregated import AggregatedPPOConfig, train_aggregated
from fence_patrol.experiments.scenarios import get_scenario, optimum_value

#: the default fence and five scenarios of the suite (one change each: turn cost, sensors,
#: section length, penetration time, topology)
DEFAULT_SCENARIOS = ("default", "tau2", "pd05", "d4", "long_t", "ring")
TARGETS = [0.99, 0.995]


def _field_value(name: str, text: str) -> Any:
    kinds: dict[str, Any] = {f.name: type(f.default) for f in fields(AggregatedPPOConfig)}
    if name not in kinds:
        raise SystemExit(f"--aggregated: unknown field {name!r}")
    if kinds[name] is bool:
        return text in {"1", "true", "True"}
    return kinds[name](text)


def _curve_recorder(optimum: float) -> tuple[list[tuple[float, int, float]],
                                             Callable[[UpdateInfo], None], Callable[[], None]]:
    curve: list[tuple[float, int, float]] = []
    start = [0.0]

    def begin() -> None:
        start[0] = time.perf_counter()

    def record(info: UpdateInfo) -> None:
        curve.append((time.perf_counter() - start[0], info.timesteps,
                      info.exact_value / optimum))

    return curve, record, begin


def _train_args(scenario: Any, intruder: str, seed: int, **settings: Any) -> Any:
    """train.py's :class:`~agents.training.patrol.Args` of a scenario, without the evaluation."""
    from agents.training import patrol

    return patrol.Args(num_segments=scenario.num_segments, num_robots=scenario.num_robots,
                       tau=scenario.tau, penetration_time=scenario.penetration_time,
                       p_detect=scenario.p_detect, topology=scenario.topology,
                       intruder=intruder, seed=seed, evaluate=False, **settings)


def run_sb3(scenario: Any, intruder: str, seed: int, budget: int, optimum: float,
            policy_head: str = "auto") -> dict[str, Any]:
    from agents.training import patrol as train

    curve, record, begin = _curve_recorder(optimum)
    runs = tempfile.mkdtemp(prefix="bench_ttq_")
    try:
        args = _train_args(scenario, intruder, seed, algorithm="sb3-ppo", progress_bar=False,
                           runs_dir=runs, total_timesteps=budget, policy_head=policy_head)
        begin()
        train.train(args, record)
    finally:
        shutil.rmtree(runs, ignore_errors=True)
    return summary(curve)


def run_aggregated(scenario: Any, intruder: str, seed: int, overrides: dict[str, Any],
                   optimum: float) -> dict[str, Any]:
    from agents.training import patrol

    curve, record, begin = _curve_recorder(optimum)
    # train.py's automatic settings (fences per robot count, episode kind, discounting)
    args = patrol.prepare(_train_args(scenario, intruder, seed, algorithm="aggregated-ppo")).args
    config = dataclasses.replace(patrol.aggregated_config(args), **overrides)
    begin()
    train_aggregated(config, record)
    return summary(curve)


def summary(curve: list[tuple[float, int, float]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for target in TARGETS:
        hit = next(((t, steps) for t, steps, share in curve if share >= target), None)
        out[f"t{target}"] = None if hit is None else round(hit[0], 3)
        out[f"steps{target}"] = None if hit is None else hit[1]
    out["final"] = round(curve[-1][2], 4)
    out["seconds"] = round(curve[-1][0], 2)
    out["curve"] = [(round(t, 2), steps, round(share, 4)) for t, steps, share in curve]
    return out


def _warm_up() -> None:
    """Load torch, SB3 and the numba kernels outside the timings."""
    import stable_baselines3  # noqa: F401

    from agents.exact import all_intruder_values
    from agents.training import patrol  # noqa: F401
    from analytic.model import DEFAULT_FENCE

    all_intruder_values(DEFAULT_FENCE.section, 0.9)
    train_aggregated(AggregatedPPOConfig(num_fences=2, n_steps=8, total_timesteps=48))


def _cell(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _median(values: list[float | None]) -> float | None:
    """Median, with a run that never reached the target counted as infinitely slow."""
    if not values:
        return None
    ranked = sorted(float("inf") if v is None else v for v in values)
    mid = statistics.median(ranked)
    return None if mid == float("inf") else mid


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS))
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--intruder", default="full_knowledge",
                        choices=("random", "full_knowledge", "full_knowledge_timed"))
    parser.add_argument("--targets", default="0.99,0.995",
                        help="the two shares of the optimum timed (default 0.99,0.995)")
    parser.add_argument("--sb3-head", default="auto", choices=("auto", "softmax", "certain"),
                        help="the SB3 runs' --policy-head (softmax: train.py's before issue 25 "
                             "against the timed intruder)")
    parser.add_argument("--trainers", default="sb3,aggregated")
    parser.add_argument("--sb3-budget", type=int, default=0,
                        help="robot-steps of the SB3 runs (0: train.py's default budget)")
    parser.add_argument("--aggregated-budget", type=int, default=0,
                        help="robot-steps of the aggregated runs (0: its default)")
    parser.add_argument("--aggregated", nargs="*", action="extend", default=[],
                        metavar="FIELD=VALUE",
                        help="AggregatedPPOConfig fields of the aggregated runs (repeatable)")
    parser.add_argument("--json", default="", help="write every run's curve here")
    ns = parser.parse_args(argv)
    TARGETS[:] = [float(t) for t in ns.targets.split(",")][:2]
    low, high = (f"t{t}" for t in TARGETS)
    overrides = {k: _field_value(k, v) for k, v in (f.split("=", 1) for f in ns.aggregated)}
    if ns.aggregated_budget:
        overrides["total_timesteps"] = ns.aggregated_budget
    trainers = [t for t in ns.trainers.split(",") if t]
    seeds = [int(s) for s in ns.seeds.split(",") if s]
    _warm_up()
    import os

    print(f"# bench_time_to_quality: intruder {ns.intruder}, seeds {seeds}, aggregated "
          f"overrides {overrides}; load average {os.getloadavg()[0]:.2f} at start")
    print(f"{'scenario':>9} {'trainer':>10} {'seed':>4} {low + ' s':>7} {high + ' s':>8} "
          f"{'steps' + low[1:]:>8} {'final':>7} {'total s':>8}")
    records: list[dict[str, Any]] = []
    for name in ns.scenarios.split(","):
        scenario = get_scenario(name)
        optimum = optimum_value(scenario, ns.intruder)
        for trainer in trainers:
            for seed in seeds:
                if trainer == "sb3":
                    row = run_sb3(scenario, ns.intruder, seed, ns.sb3_budget, optimum,
                                  ns.sb3_head)
                elif trainer == "aggregated":
                    row = run_aggregated(scenario, ns.intruder, seed, overrides, optimum)
                else:
                    raise SystemExit(f"--trainers: unknown trainer {trainer!r}")
                row.update(scenario=name, trainer=trainer, seed=seed)
                records.append(row)
                print(f"{name:>9} {trainer:>10} {seed:>4} {_cell(row[low]):>7} "
                      f"{_cell(row[high]):>8} {row['steps' + low[1:]] or '-':>8} "
                      f"{row['final']:>7.4f} {row['seconds']:>8.1f}", flush=True)
    print(f"# medians over seeds (never reached counts as slowest); load average "
          f"{os.getloadavg()[0]:.2f} at end")
    print(f"| scenario | trainer | {low} (s) | {high} (s) | final share | total (s) |")
    print("|---|---|---:|---:|---:|---:|")
    for name in ns.scenarios.split(","):
        med: dict[str, dict[str, float | None]] = {}
        for trainer in trainers:
            rows = [r for r in records if r["scenario"] == name and r["trainer"] == trainer]
            med[trainer] = {key: _median([r[key] for r in rows])
                            for key in (low, high, "final", "seconds")}
            m = med[trainer]
            print(f"| {name} | {trainer} | {_cell(m[low])} | {_cell(m[high])} | "
                  f"{m['final']:.4f} | {_cell(m['seconds'])} |")
        if {"sb3", "aggregated"} <= set(med):
            ratios = []
            for key in (low, high, "seconds"):
                a, b = med["sb3"][key], med["aggregated"][key]
                ratios.append(f"{key}: {a / b:.1f}x" if a and b else f"{key}: -")
            print(f"# {name}: sb3 / aggregated, {', '.join(ratios)}")
    if ns.json:
        Path(ns.json).write_text(json.dumps(records))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
