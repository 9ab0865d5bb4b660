"""Benchmark of the exact bounds on coordinated team values (analytic.coordinated.team_bounds).

A script, not a test. Under ``coupling="coordinated"`` (one shared uniform per step) the team's
``strong_avg`` and ``weak`` values need the whole joint chain, refused from k = 8 robots with
overlap 1; :func:`analytic.coordinated.team_bounds` bounds them exactly from block chains
instead. This script times those bounds and measures their peak memory at k = 8, 16, 32, 64
robots on N = 5 k segments (sections of 5, overlap 1, own-segment sensing with p_detect 0.9),
tau = 1, penetration time t = 5, random per-robot policies in [0.1, 0.9] (fixed seed; random,
so that the robots do not move in lockstep), the default block size
(:data:`analytic.coordinated.BLOCK_STATES`) and Hunter's pairs for ``strong_avg``.

Each row: the bounds and their width, the number of blocks, the least wall time over
``--repeats`` calls, and the peak memory traced by ``tracemalloc`` in one more call (numpy
reports its buffers to it); the process's peak resident size at the end. A Monte Carlo estimate
(agents.coordinated_estimate, 32 patrols x 400 steps) is shown beside each with ``--estimate``.
The call is ``team_bounds(model, policies, objective)`` as a user makes it (``method="auto"``:
first the search of the reachable joint chain, up to
:data:`analytic.coordinated.REACHABLE_STATES` states; exact where it is that small, as with
``--shared``, one table for every robot).

Usage::

    .venv/bin/python benchmarks/bench_coordinated_bounds.py              # k = 8 .. 64
    .venv/bin/python benchmarks/bench_coordinated_bounds.py --quick      # k = 8, 16
    .venv/bin/python benchmarks/bench_coordinated_bounds.py --penetration-time 10 --estimate
    .venv/bin/python benchmarks/bench_coordinated_bounds.py --penetration-time 10 --shared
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

from analytic.coordinated import BLOCK_STATES, ValueBounds, team_bounds  # noqa: E402
from analytic.model import FenceModel  # noqa: E402

OBJECTIVES = ("strong_avg", "weak")
MIB = float(1 << 20)


def fence(k: int, t: int = 5, shared: bool = False) -> tuple[FenceModel, list[np.ndarray]]:
    """The benchmark's fence (N = 5 k, overlap 1, coordinated) and its random policies (one
    table per robot, or with ``shared`` one table for all, cut to each territory)."""
    model = FenceModel(5 * k, k, 1, t, p_detect=0.9, overlap=1, coupling="coordinated")
    rng = np.random.default_rng(100 + k)
    if shared:
        table = rng.uniform(0.1, 0.9, (max(model.territory_lengths), 2))
        return model, [table[:d] for d in model.territory_lengths]
    return model, [rng.uniform(0.1, 0.9, (b - a + 1, 2)) for a, b in model.territories]


def measure(model: FenceModel, policies: list[np.ndarray], objective: str, repeats: int
            ) -> tuple[ValueBounds, float, float]:
    """(bounds, least wall seconds, peak traced MiB) of one team_bounds call."""
    best = math.inf
    bounds = None
    for _ in range(repeats):
        start = time.perf_counter()
        bounds = team_bounds(model, policies, objective)
        best = min(best, time.perf_counter() - start)
    tracemalloc.start()
    team_bounds(model, policies, objective)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert bounds is not None
    return bounds, best, peak / MIB


def main(argv: list[str] | None = None) -> int:
    """Print the table (Markdown)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="k = 8 and 16 only")
    parser.add_argument("--repeats", type=int, default=2, help="calls timed per row")
    parser.add_argument("--penetration-time", type=int, default=5, metavar="T",
                        help="penetration time t (default 5)")
    parser.add_argument("--shared", action="store_true",
                        help="one random table for every robot (a shared actor) instead of "
                             "one per robot")
    parser.add_argument("--estimate", action="store_true",
                        help="a Monte Carlo estimate beside each row")
    args = parser.parse_args(argv)
    sizes = (8, 16) if args.quick else (8, 16, 32, 64)
    print(f"python {platform.python_version()}, numpy {np.__version__}, "
          f"{platform.machine()}, one thread; block_states={BLOCK_STATES}, "
          f"t={args.penetration_time}, "
          + ("one shared table" if args.shared else "one table per robot"))
    print()
    header = "| k | N | joint states | objective | lower | upper | width | blocks | time (s) " \
             "| peak MiB |"
    if args.estimate:
        header += " Monte Carlo |"
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    team_bounds(*fence(4), "strong_avg", method="bounds")  # compile and warm the kernels
    for k in sizes:
        model, policies = fence(k, args.penetration_time, args.shared)
        joint = math.prod(2 * d for d in model.territory_lengths)
        for objective in OBJECTIVES:
            bounds, seconds, peak = measure(model, policies, objective, args.repeats)
            row = (f"| {k} | {model.num_segments} | {joint:.2e} | {objective} | "
                   f"{bounds.lower:.4f} | {bounds.upper:.4f} | {bounds.width:.4f} | "
                   f"{bounds.blocks} | {seconds:.2f} | {peak:.0f} |")
            if args.estimate and not bounds.exact:
                from agents.coordinated_estimate import coordinated_estimate

                estimate = coordinated_estimate(model, policies, objective, patrols=32,
                                                steps=400, seed=k)
                row += f" {estimate.value:.4f} ± {estimate.half_width:.4f} |"
            elif args.estimate:
                row += " (exact) |"
            print(row, flush=True)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print()
    print(f"peak resident size of the process: {rss:.0f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
