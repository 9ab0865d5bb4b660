"""Parallel steps per second of the PettingZoo env (``fence_env.parallel_env``).

The env is driven by random actions drawn beforehand (default fence: N = 24, k = 3, t = 12,
tau = 1, p_d = 0.9, episodes of 500 steps, resets included in the time). Each repeat times
``--steps`` parallel steps; the best and the median of ``--repeats`` are printed.

``--compare REV`` also times the code of git revision REV (its ``analytic`` and ``fence_env``
extracted into a temporary folder and run in a subprocess), alternating the two versions repeat
by repeat, so that both see the same load of a shared machine::

    python benchmarks/bench_env_step.py --compare c31467e --repeats 7
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def time_steps(steps: int, intruder: str, kwargs: dict[str, Any]) -> tuple[float, float]:
    """Wall and CPU seconds of ``steps`` parallel steps of a fresh env (after a warm-up)."""
    import fence_env

    env = fence_env.parallel_env(intruder=intruder, attack_rate=0.1, max_cycles=500, **kwargs)
    agents = list(env.possible_agents)
    draws = np.random.default_rng(0).integers(0, 2, size=(steps, len(agents))).tolist()
    action_dicts = [dict(zip(agents, row, strict=True)) for row in draws]
    env.reset(seed=0)
    for actions in action_dicts[:500]:  # warm-up: caches, numba, first allocations
        env.step(actions)
    env.reset(seed=0)
    start, cpu = time.perf_counter(), time.process_time()
    for actions in action_dicts:
        _, _, _, truncations, _ = env.step(actions)
        if truncations["robot_0"]:
            env.reset()
    return time.perf_counter() - start, time.process_time() - cpu


def _extract(rev: str, folder: Path) -> None:
    """The packages ``analytic`` and ``fence_env`` of git revision ``rev`` into ``folder``."""
    data = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", rev,
                           "analytic", "fence_env"], check=True, capture_output=True).stdout
    with tarfile.open(fileobj=BytesIO(data)) as tar:
        tar.extractall(folder, filter="data")


def _child_seconds(folder: Path, steps: int, intruder: str, kwargs: dict[str, Any]
                   ) -> tuple[float, float]:
    code = ("import json, sys; sys.path.insert(0, sys.argv[1]); sys.path.insert(1, sys.argv[2]);"
            "from bench_env_step import time_steps;"
            "print(*time_steps(int(sys.argv[3]), sys.argv[4], json.loads(sys.argv[5])))")
    env = {**os.environ, "PYTHONPATH": ""}
    out = subprocess.run([sys.executable, "-c", code, str(folder), str(ROOT / "benchmarks"),
                          str(steps), intruder, json.dumps(kwargs)],
                         check=True, capture_output=True, text=True, env=env).stdout
    wall, cpu = out.strip().splitlines()[-1].split()
    return float(wall), float(cpu)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--intruder", default="random")
    parser.add_argument("--num-robots", type=int, default=3)
    parser.add_argument("--compare", metavar="REV", default=None,
                        help="also time git revision REV, alternating with this tree")
    args = parser.parse_args(argv)
    kwargs = {"num_segments": 8 * args.num_robots, "num_robots": args.num_robots}
    with tempfile.TemporaryDirectory(prefix="bench-env-step-") as tmp:
        versions: dict[str, Path] = {"this tree": ROOT}
        if args.compare:
            _extract(args.compare, Path(tmp))
            versions = {args.compare: Path(tmp), "this tree": ROOT}
        seconds: dict[str, list[tuple[float, float]]] = {name: [] for name in versions}
        for _ in range(args.repeats):
            for name, folder in versions.items():
                seconds[name].append(_child_seconds(folder, args.steps, args.intruder, kwargs))
    print(f"PettingZoo parallel env, N={kwargs['num_segments']}, k={args.num_robots}, t=12, "
          f"tau=1, p_d=0.9, {args.intruder} intruders (rate 0.1), episodes of 500, "
          f"{args.steps:,} steps x {args.repeats} repeats, alternating:")
    rates: dict[str, tuple[float, float]] = {}
    for name, values in seconds.items():
        wall = [w for w, _ in values]
        cpu = [c for _, c in values]
        rates[name] = (args.steps / min(wall), args.steps / min(cpu))
        print(f"  {name:>12}: wall s: best {rates[name][0]:,.0f}, median "
              f"{args.steps / statistics.median(wall):,.0f}; CPU s: best {rates[name][1]:,.0f}, "
              f"median {args.steps / statistics.median(cpu):,.0f} parallel steps per s")
    if args.compare:
        base, new = rates[args.compare], rates["this tree"]
        print(f"  speed-up (best): {new[0] / base[0]:.2f}x per wall s, "
              f"{new[1] / base[1]:.2f}x per CPU s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
