"""Benchmark of the Monte Carlo simulators (not a test; run ``python benchmarks/bench_sim.py``).

Measures, on one core:

* :func:`fence_env.batch.estimate_ppd` (numba) in robot-steps per second, for d = 10, t = 50
  (target >= 100 million); a robot-step is one simulated time step of one patrol, so a call
  with n patrols does ``n * t`` of them;
* the same computation as a straightforward numpy loop (vectorised over patrols, a Python loop
  over time), measured in the same run as the baseline;
* :func:`fence_env.batch.long_run_counts` (long patrols with intruders arriving every step);
* the PettingZoo environment (``fence_env.parallel_env``) in parallel steps per second with
  k = 4 robots and random actions (target >= 20,000), when it is importable.

Each figure is the best of ``--repeats`` timed runs after one untimed warm-up run (numba
compilation / cache load). The machine may be shared, so the best run is the least disturbed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from fence_env.batch import estimate_ppd, long_run_counts


def best_seconds(func: Callable[[], object], repeats: int) -> float:
    """Best wall time of ``repeats`` calls of ``func`` after one warm-up call."""
    func()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        func()
        best = min(best, time.perf_counter() - start)
    return best


def numpy_estimate_ppd(d: int, t: int, tau: int, p_d: float, straight: float, n: int,
                       seed: int) -> np.ndarray:
    """Baseline: the MODEL.md patrol as a plain numpy loop over time, vectorised over patrols.

    Returns the detected fraction per segment, shape (d,), for the start state (0, 0, 0).
    """
    rng = np.random.default_rng(seed)
    policy = np.full((d, 2), straight)
    rows = np.arange(n)
    pos = np.zeros(n, dtype=np.int64)
    heading = np.zeros(n, dtype=np.int64)
    turn_left = np.zeros(n, dtype=np.int64)
    visits = np.zeros((n, d), dtype=np.int64)
    visits[rows, pos] += 1
    for _ in range(1, t):
        free = turn_left == 0
        outward = ((pos == d - 1) & (heading == 0)) | ((pos == 0) & (heading == 1))
        go = free & ~outward & (rng.random(n) < policy[pos, heading])
        turn = free & ~go
        pos = pos + np.where(go, 1 - 2 * heading, 0)
        heading = np.where(turn, 1 - heading, heading)
        turn_left = np.where(turn, tau - 1, np.where(free, 0, turn_left - 1))
        visits[rows, pos] += 1
    detected = rng.random((n, d)) < 1.0 - (1.0 - p_d) ** visits
    return detected.mean(axis=0)


def bench_env(num_robots: int, steps: int, repeats: int) -> dict[str, Any] | None:
    """Parallel steps per second of ``fence_env.parallel_env`` with random actions.

    The model is the default one's section (d = 8, t = 12, tau = 1, p_d = 0.9) with
    ``num_robots`` sections, random intruders arriving with probability 0.1 per step, and
    episodes of 500 steps (their resets are part of the time). Actions are drawn beforehand.
    """
    try:
        import fence_env
        make_env = fence_env.parallel_env
    except (ImportError, AttributeError):
        return None
    kwargs = {"num_segments": 8 * num_robots, "num_robots": num_robots, "tau": 1,
              "penetration_time": 12, "p_detect": 0.9, "intruder": "random",
              "attack_rate": 0.1, "max_cycles": 500}
    env = make_env(**kwargs)
    agents = list(env.possible_agents)
    draws = np.random.default_rng(0).integers(0, 2, size=(steps, len(agents))).tolist()
    action_dicts = [dict(zip(agents, row, strict=True)) for row in draws]

    def episode() -> None:
        env.reset(seed=0)
        for actions in action_dicts:
            _, _, terminations, truncations, _ = env.step(actions)
            if any(terminations.values()) or any(truncations.values()):
                env.reset()

    seconds = best_seconds(episode, repeats)
    return {"kwargs": kwargs, "steps": steps, "seconds": seconds,
            "parallel_steps_per_s": steps / seconds}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2_000_000, help="patrols for the numba run")
    parser.add_argument("--numpy-n", type=int, default=200_000,
                        help="patrols for the numpy baseline")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--env-steps", type=int, default=20_000)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    d, t, tau, straight = 10, 50, 1, 0.5
    results: dict[str, Any] = {"d": d, "t": t, "tau": tau, "p": straight}

    for p_d in (1.0, 0.9):
        seconds = best_seconds(lambda p_d=p_d: estimate_ppd(d, t, tau, p_d, straight,
                                                            n=args.n, seed=1), args.repeats)
        results[f"numba_p_d={p_d}"] = {"patrols": args.n, "seconds": seconds,
                                       "robot_steps_per_s": args.n * t / seconds}
        seconds = best_seconds(lambda p_d=p_d: numpy_estimate_ppd(d, t, tau, p_d, straight,
                                                                  args.numpy_n, 1),
                               args.repeats)
        results[f"numpy_p_d={p_d}"] = {"patrols": args.numpy_n, "seconds": seconds,
                                       "robot_steps_per_s": args.numpy_n * t / seconds}

    chains, chain_steps = 10, 200_000
    seconds = best_seconds(lambda: long_run_counts(d, t, tau, 0.9, straight, chains=chains,
                                                   steps=chain_steps, burn_in=0, seed=1),
                           args.repeats)
    results["numba_long_run"] = {"chains": chains, "steps_per_chain": chain_steps,
                                 "seconds": seconds,
                                 "robot_steps_per_s": chains * (chain_steps + t - 1) / seconds,
                                 "intruders_per_s": 3 * chains * chain_steps / seconds}
    env_result = bench_env(4, args.env_steps, args.repeats)
    results["env_k=4"] = env_result if env_result is not None else "fence_env.parallel_env "\
                                                                   "not available"

    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(f"batch simulator, d={d}, t={t}, tau={tau}, p={straight}, start (0, 0, 0), "
          f"best of {args.repeats}")
    for key in ("numba_p_d=1.0", "numpy_p_d=1.0", "numba_p_d=0.9", "numpy_p_d=0.9",
                "numba_long_run"):
        row = results[key]
        print(f"  {key:<16} {row['robot_steps_per_s'] / 1e6:8.1f} million robot-steps/s "
              f"({row.get('patrols', row.get('chains'))} "
              f"{'patrols' if 'patrols' in row else 'chains'}, {row['seconds']:.3f} s)")
    speedup = (results["numba_p_d=1.0"]["robot_steps_per_s"]
               / results["numpy_p_d=1.0"]["robot_steps_per_s"])
    print(f"  numba / numpy (p_d=1): {speedup:.1f}x")
    if env_result is None:
        print("  PettingZoo env: fence_env.parallel_env not available")
    else:
        print(f"  PettingZoo env, k=4 (N=32, t=12, p_d=0.9, random intruders), random actions: "
              f"{env_result['parallel_steps_per_s']:,.0f} parallel steps/s "
              f"({env_result['steps']} steps, {env_result['seconds']:.3f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
