"""Benchmark of the exact team values at scale (analytic.team.team_value by structure).

A script, not a test. For independent robots with per-robot policies on the line,
``team_value`` computes every objective by phase laws and transfer matrices along the fence
(:mod:`analytic.structured`) instead of enumerating the joint chain, which for k = 8 robots
with overlap 1 already has about 1e9 states. This script times the four objectives
(``strong``, ``strong_avg``, ``weak``, ``blind``), one ``team_value`` call each as a user makes
it (each call builds the robots' ppd tables and phase laws again), and
``analytic.team.team_values`` (all four from one structure), and measures their peak memory:

* growth with k: k = 8, 16, 32, 64 robots on sections of d = 10 segments (N = 10 k, so
  N = 640 at k = 64), overlap 1, sensing ``{0: 0.9, 1: 0.5}`` (the robot's segment and one
  segment ahead), tau = 1, penetration time t = 10; the target is all four objectives at
  k = 64, N = 640 in under 10 s and 1 GiB;
* growth with N: k = 16 robots on sections of d = 10, 20, 40, 62 (N = 160 .. 992), t = d.

Policies are random straight-probabilities in [0.1, 0.9] (fixed seed). Times are the least
wall time over ``--repeats`` runs (the machine may be shared: the least is the least
disturbed), and the sum over the four objectives of the least CPU time of the process;
memory is the peak traced by ``tracemalloc`` during one more run (numpy reports its buffers
to it), plus the process's peak resident size at the end. The joint chain's size is shown
beside each row (the product of the robots' state counts, what the enumeration would have to
hold).

Usage::

    .venv/bin/python benchmarks/bench_team_scale.py            # both tables, about a minute
    .venv/bin/python benchmarks/bench_team_scale.py --quick    # k = 8, 16 only
"""

from __future__ import annotations

import os

# One thread everywhere, set before numpy / numba load their thread pools.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS",
             "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analytic.model import FenceModel  # noqa: E402
from analytic.team import team_value, team_values  # noqa: E402

OBJECTIVES = ("strong", "strong_avg", "weak", "blind")
SENSING = {0: 0.9, 1: 0.5}
MIB = float(1 << 20)


def fence(k: int, d: int, t: int) -> tuple[FenceModel, list[np.ndarray]]:
    """The benchmark's fence and its random policies (seed fixed per size)."""
    model = FenceModel(k * d, k, 1, t, overlap=1, sensing=SENSING, coupling="independent")
    rng = np.random.default_rng(1000 * k + d)
    policies = [rng.uniform(0.1, 0.9, (b - a + 1, 2)) for a, b in model.territories]
    return model, policies


def measure(model: FenceModel, policies: list[np.ndarray], objective: str, repeats: int
            ) -> tuple[float, float, float, float]:
    """(value, least wall seconds, least CPU seconds, peak traced MiB) of one team_value
    call."""
    best = cpu = math.inf
    value = math.nan
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        value = team_value(model, policies, objective)
        best = min(best, time.perf_counter() - start)
        cpu = min(cpu, time.process_time() - start_cpu)
    tracemalloc.start()
    team_value(model, policies, objective)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return value, best, cpu, peak / MIB


def joint_states(model: FenceModel) -> float:
    return float(math.prod(2 * d * max(model.tau, 1) for d in model.territory_lengths))


def table(rows: list[tuple[int, int, int]], repeats: int) -> list[str]:
    head = ("| k | N | t | joint states | " + " | ".join(f"{o} s" for o in OBJECTIVES)
            + " | all four s | all four CPU s | team_values s | peak MiB |")
    lines = [head, "|" + "---|" * (len(OBJECTIVES) + 8)]
    print("\n".join(lines), flush=True)
    for k, d, t in rows:
        model, policies = fence(k, d, t)
        times, cpus, peaks = [], [], []
        for objective in OBJECTIVES:
            _, seconds, cpu, peak = measure(model, policies, objective, repeats)
            times.append(seconds)
            cpus.append(cpu)
            peaks.append(peak)
        together = math.inf
        for _ in range(repeats):
            begin = time.perf_counter()
            team_values(model, policies, OBJECTIVES)
            together = min(together, time.perf_counter() - begin)
        cells = " | ".join(f"{s:.2f}" for s in times)
        lines.append(f"| {k} | {model.num_segments} | {t} | {joint_states(model):.1e} | "
                     f"{cells} | {sum(times):.2f} | {sum(cpus):.2f} | {together:.2f} | "
                     f"{max(peaks):.0f} |")
        print(lines[-1], flush=True)
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="k = 8 and 16 only")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per cell (least)")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    print(f"python {platform.python_version()}, numpy {np.__version__}, "
          f"{platform.machine()}, one thread; least of {args.repeats} runs")
    team_value(*fence(2, 10, 10), "strong_avg")  # compile the numba kernels first
    ks = (8, 16) if args.quick else (8, 16, 32, 64)
    print("\ngrowth with k (d = 10, overlap 1, sensing {0: 0.9, 1: 0.5}, tau 1, t 10)")
    table([(k, 10, 10) for k in ks], args.repeats)
    if not args.quick:
        print("\ngrowth with N (k = 16, t = d)")
        table([(16, d, d) for d in (10, 20, 40, 62)], args.repeats)
    peak_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    print(f"\nprocess peak resident size: {peak_rss:.0f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
