"""Benchmark of the exact ppd engine (analytic.ppd.ppd_table) against simpler ways to compute it.

A script, not a test. It pins itself to one core and one thread, then for each size (d, t, tau)
times, in the same run and on the same inputs:

* ``ppd_table``: the library engine (backward recursion over free states, compiled kernel);
* ``gather``: a plain numpy version of the same backward recursion over all 2*d*tau states that
  gathers both successors of every state each step,
  ``G_r = A * (P * G_{r+1}[straight_next] + Q * G_{r+1}[turn_next])``;
* ``loop``: a plain per-start-state loop (the shape of the paper's Algorithm 1): for each start
  state, a forward pass over time of the not-yet-detected probability of every state and target;
* ``polynomial``: analytic.polynomial.polynomial_ppd_table (the full visit-count distributions).

A second table times ``analytic.team.robot_ppd_table`` (the kernel with a sensing profile) for
one robot patrolling the whole fence of d segments, with the 3-offset profile
``{-1: 0.2, 0: p_d, 1: 0.5}`` and with ``{0: p_d}``, against ``ppd_table`` (the in-segment
kernel) on the same policy; goal: the 3-offset profile within 2x of ``ppd_table`` at the target
size. Its ``{0: p_d}`` result is checked against ``ppd_table``.

The slow ones run only where their work (counted in element updates) is under a cap; other cells
say "skipped". Nothing is extrapolated. Every baseline's result is checked against ppd_table.

"State updates per second" is ``(2 * d * tau) * d * t / seconds``: start states x targets x time
steps of the table, per second of ppd_table (wall time). Times are the minimum wall time over
repeats (the machine may be shared; the minimum is the least disturbed run); ppd_table's CPU time
(process time) is printed as well. Ratios are wall time over wall time, measured in the same run.

Usage::

    .venv/bin/python benchmarks/bench_analytic.py            # full table, a couple of minutes
    .venv/bin/python benchmarks/bench_analytic.py --quick    # a few seconds
"""

from __future__ import annotations

import os

# One thread everywhere, set before numpy / numba load their thread pools.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS",
             "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from functools import partial  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analytic.model import FenceModel, as_policy, successor_indices  # noqa: E402
from analytic.polynomial import polynomial_ppd_table  # noqa: E402
from analytic.ppd import ppd_table  # noqa: E402
from analytic.team import robot_ppd_table  # noqa: E402

Size = tuple[int, int, int]
FULL_SIZES: list[Size] = [(8, 16, 1), (16, 32, 1), (32, 64, 1), (32, 64, 2), (64, 128, 1),
                          (64, 128, 2), (128, 256, 2), (256, 512, 1), (256, 512, 2), (512, 512, 2),
                          (512, 1024, 1), (512, 1024, 2)]
QUICK_SIZES: list[Size] = [(8, 16, 1), (32, 64, 2), (128, 256, 2), (256, 512, 2)]
TARGET_SIZE: Size = (256, 512, 2)


# ----------------------------------------------------------------------------- baselines
def state_arrays(d: int, tau: int, policy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Straight-probability and position of every flat state (s = (pos*2 + h)*tau + c)."""
    n = 2 * d * tau
    idx = np.arange(n)
    pos = idx // (2 * tau)
    h = (idx // tau) % 2
    return policy[pos, h], pos


def gather_ppd(d: int, t: int, tau: int, p_d: float, policy: np.ndarray,
               topology: str) -> np.ndarray:
    """Plain numpy backward recursion over all states, gathering both successors each step."""
    straight_next, turn_next = successor_indices(d, tau, topology)
    p, pos = state_arrays(d, tau, policy)
    forced = straight_next == turn_next
    p = np.where(forced, 1.0, p)[:, None]
    q = 1.0 - p
    detect = np.where(pos[:, None] == np.arange(d)[None, :], 1.0 - p_d, 1.0)  # A, (n, d)
    g = np.ones((2 * d * tau, d))
    for _ in range(t):
        g = detect * (p * g[straight_next] + q * g[turn_next])
    return (1.0 - g).reshape(d, 2, tau, d)


def loop_ppd(d: int, t: int, tau: int, p_d: float, policy: np.ndarray,
             topology: str) -> np.ndarray:
    """Plain per-start-state loop: forward in time from each start state separately.

    ``alive[j, s]`` = P(state s now and the intruder in j not detected so far).
    """
    straight_next, turn_next = successor_indices(d, tau, topology)
    p, pos = state_arrays(d, tau, policy)
    forced = straight_next == turn_next
    n = 2 * d * tau
    # incoming edges of each state, at most two after merging the forced ones
    src = np.concatenate([np.arange(n), np.flatnonzero(~forced)])
    dst = np.concatenate([straight_next, turn_next[~forced]])
    weight = np.concatenate([np.where(forced, 1.0, p), 1.0 - p[~forced]])
    order = np.argsort(dst, kind="stable")
    src, dst, weight = src[order], dst[order], weight[order]
    degree = np.bincount(dst, minlength=n)
    rank = np.arange(dst.size) - np.repeat(np.cumsum(degree) - degree, degree)
    preds = np.zeros((int(degree.max()), n), dtype=np.int64)
    weights = np.zeros((int(degree.max()), n))
    preds[rank, dst] = src
    weights[rank, dst] = weight
    detect = np.where(np.arange(d)[:, None] == pos[None, :], 1.0 - p_d, 1.0)  # (d, n)
    out = np.empty((n, d))
    for start in range(n):
        alive = np.zeros((d, n))
        alive[:, start] = detect[:, start]
        for _ in range(1, t):
            nxt = weights[0] * alive[:, preds[0]]
            for k in range(1, preds.shape[0]):
                nxt += weights[k] * alive[:, preds[k]]
            alive = nxt * detect
        out[start] = 1.0 - alive.sum(axis=1)
    return out.reshape(d, 2, tau, d)


def polynomial_ppd(d: int, t: int, tau: int, p_d: float, policy: np.ndarray,
                   topology: str) -> np.ndarray:
    return polynomial_ppd_table(d, t, tau, p_d, policy, topology)


def engine_ppd(d: int, t: int, tau: int, p_d: float, policy: np.ndarray,
               topology: str) -> np.ndarray:
    return ppd_table(d, t, tau, p_d, policy, topology)


# ----------------------------------------------------------------------------- timing
def best_time(run: Callable[[], np.ndarray], min_total: float,
              max_repeats: int) -> tuple[float, np.ndarray, float]:
    """Minimum wall time over repeats (at least one; more until ``min_total`` seconds).

    Returns the minimum wall time, the last result and the minimum CPU time of this process
    (time.process_time: the time it actually ran, not counting waits for a shared core).
    """
    times: list[float] = []
    cpu_times: list[float] = []
    result = np.empty(0)
    while len(times) < max_repeats and (not times or sum(times) < min_total):
        start, cpu_start = time.perf_counter(), time.process_time()
        result = run()
        times.append(time.perf_counter() - start)
        cpu_times.append(time.process_time() - cpu_start)
    return min(times), result, min(cpu_times)


def pin_to_one_core(core: int | None) -> str:
    if not hasattr(os, "sched_setaffinity"):
        return "not pinned (no sched_setaffinity)"
    allowed = sorted(os.sched_getaffinity(0))
    chosen = allowed[-1] if core is None else core
    if chosen not in allowed:
        raise SystemExit(f"--core must be one of {allowed}, got {chosen}")
    os.sched_setaffinity(0, {chosen})
    return f"pinned to core {chosen} of {allowed}"


def parse_size(text: str) -> Size:
    try:
        d, t, tau = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must look like 256x512x2, got {text!r}") \
            from None
    if min(d, t, tau) < 1:
        raise argparse.ArgumentTypeError(f"--size needs d, t, tau >= 1, got {text!r}")
    return d, t, tau


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a few small sizes, seconds")
    parser.add_argument("--size", type=parse_size, action="append", metavar="DxTxTAU",
                        help="a size to run (repeatable), replacing the default list")
    parser.add_argument("--topology", choices=["line", "ring"], default="line")
    parser.add_argument("--p-d", type=float, default=0.7, help="detection probability")
    parser.add_argument("--min-time", type=float, default=1.0,
                        help="repeat each measurement until this many seconds (default 1)")
    parser.add_argument("--max-repeats", type=int, default=7)
    parser.add_argument("--loop-cap", type=float, default=1e9,
                        help="run the per-start loop only if (2 d tau)^2 d t <= this")
    parser.add_argument("--poly-cap", type=float, default=6e8,
                        help="run the polynomial path only if (2 d tau)^2 d t^2 <= this")
    parser.add_argument("--gather-cap", type=float, default=2e9,
                        help="run the gather baseline only if 2 d tau d t <= this")
    parser.add_argument("--core", type=int, default=None, help="core to pin to (default: last)")
    parser.add_argument("--no-pin", action="store_true", help="do not pin to one core")
    args = parser.parse_args(argv)
    if not 0.0 < args.p_d <= 1.0:
        parser.error(f"--p-d must be in (0, 1], got {args.p_d}")

    pinned = "not pinned (--no-pin)" if args.no_pin else pin_to_one_core(args.core)
    sizes = args.size or (QUICK_SIZES if args.quick else FULL_SIZES)
    min_time = 0.2 if args.quick and args.min_time == 1.0 else args.min_time
    rng = np.random.default_rng(2024)

    first_call = time.perf_counter()
    ppd_table(3, 3, 2, 0.5, 0.5)  # compiles the kernel or loads it from numba's cache
    first_call = time.perf_counter() - first_call

    print(f"# bench_analytic: {platform.processor() or platform.machine()}, "
          f"python {platform.python_version()}, numpy {np.__version__}; {pinned}; "
          f"topology={args.topology}, p_d={args.p_d}, random per-state policy (seed 2024)")
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
    print(f"# {os.cpu_count()} logical CPUs, load average {load} (other work on the machine "
          f"slows every column alike only roughly: compare within one run)")
    print(f"# first ppd_table call (kernel compile / cache load): {first_call:.2f} s; "
          f"times: wall-clock min over repeats (CPU: process time); updates/s = (2 d tau) * d * t "
          f"/ wall time; ratios: baseline wall time / ppd_table wall time")
    print()
    print("| d | t | tau | ppd_table (s) | ppd_table CPU (s) | updates/s | gather (s) | "
          "gather/ppd | "
          "loop (s) | loop/ppd | polynomial (s) | poly/ppd | max abs diff |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    target_line = ""
    for d, t, tau in sizes:
        n = 2 * d * tau
        policy = as_policy(rng.uniform(0.05, 0.95, size=(d, 2)), d)
        case = (d, t, tau, args.p_d, policy, args.topology)
        engine_time, reference, engine_cpu = best_time(partial(engine_ppd, *case), min_time,
                                                       args.max_repeats)
        cells = [f"{engine_time:.4f}", f"{engine_cpu:.4f}", f"{n * d * t / engine_time:.3g}"]
        worst = 0.0
        for name, func, work, cap in (
                ("gather", gather_ppd, n * d * t, args.gather_cap),
                ("loop", loop_ppd, n * n * d * t, args.loop_cap),
                ("polynomial", polynomial_ppd, n * n * d * t * t, args.poly_cap)):
            if work > cap:
                cells += ["skipped", "-"]
                continue
            seconds, result, _ = best_time(partial(func, *case), min_time,
                                        args.max_repeats if name == "gather" else 1)
            worst = max(worst, float(np.abs(result - reference).max()))
            cells += [f"{seconds:.4f}", f"{seconds / engine_time:.1f}x"]
            if (d, t, tau) == TARGET_SIZE and name == "gather":
                target_line = (f"# target d=256 t=512 tau=2: ppd_table {engine_time:.4f} s "
                               f"(CPU {engine_cpu:.4f} s) "
                               f"(goal < 0.25 s), gather/ppd_table {seconds / engine_time:.1f}x "
                               f"(goal >= 4x)")
        print(f"| {d} | {t} | {tau} | " + " | ".join(cells) + f" | {worst:.1e} |", flush=True)
    if target_line:
        print()
        print(target_line)
    print()
    sensing_table(sizes, args.p_d, args.topology, min_time, args.max_repeats, rng)
    return 0


#: the 3-offset profile of the sensing benchmark (offset 0 is p_d)
SENSING_AHEAD, SENSING_BEHIND = 0.5, 0.2


def sensing_table(sizes: list[Size], p_d: float, topology: str, min_time: float,
                  max_repeats: int, rng: np.random.Generator) -> None:
    """robot_ppd_table with 1 and 3 sensing offsets against ppd_table (see the module doc)."""
    robot_ppd_table(FenceModel(3, 1, 2, 3, sensing={0: 0.5, 1: 0.5}), 0, 0.5)  # compile
    print("| d | t | tau | ppd_table (s) | robot_ppd_table {0} (s) | robot_ppd_table 3 offsets "
          "(s) | 3 offsets / ppd_table | CPU: ppd_table, 3 offsets (s) | CPU ratio | "
          "max abs diff {0} |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    target_line = ""
    for d, t, tau in sizes:
        policy = as_policy(rng.uniform(0.05, 0.95, size=(d, 2)), d)
        one = FenceModel(d, 1, tau, t, p_d, topology)  # type: ignore[arg-type]
        three = FenceModel(d, 1, tau, t, topology=topology,  # type: ignore[arg-type]
                           sensing={-1: SENSING_BEHIND, 0: p_d, 1: SENSING_AHEAD})
        base, reference, base_cpu = best_time(
            partial(ppd_table, d, t, tau, p_d, policy, topology), min_time, max_repeats)
        single, result, _ = best_time(partial(robot_ppd_table, one, 0, policy), min_time,
                                      max_repeats)
        triple, _, triple_cpu = best_time(partial(robot_ppd_table, three, 0, policy), min_time,
                                          max_repeats)
        worst = float(np.abs(result - reference.reshape(-1, d)).max())
        print(f"| {d} | {t} | {tau} | {base:.4f} | {single:.4f} | {triple:.4f} | "
              f"{triple / base:.2f}x | {base_cpu:.4f}, {triple_cpu:.4f} | "
              f"{triple_cpu / base_cpu:.2f}x | {worst:.1e} |", flush=True)
        if (d, t, tau) == TARGET_SIZE:
            target_line = (f"# target d=256 t=512 tau=2: 3-offset robot_ppd_table {triple:.4f} s, "
                           f"{triple / base:.2f}x ppd_table wall, {triple_cpu / base_cpu:.2f}x "
                           f"CPU (goal <= 2x)")
    if target_line:
        print()
        print(target_line)


if __name__ == "__main__":
    raise SystemExit(main())
