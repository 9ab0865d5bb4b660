"""Issue 34's campaign: train.py's defaults against the timed intruder on fences with tau >= 2.

``python benchmarks/bench_timed_lockin.py optimum FENCE [FENCE ...] --refs FILE`` computes each
fence's ``strong`` optimum (the best of :func:`analytic.optimize.optimize_policy` over the seeds
of ``--opt-seeds`` and the settings of ``--opt-settings``, by default seeds 0-3 with 8 restarts of
150 iterations and with 16 of 300: on a d = 12, tau = 3 fence one setting alone returned 0.2457
to 0.3155 by seed and setting) and caches it in the JSON file ``FILE``.

``python benchmarks/bench_timed_lockin.py train FENCE [FENCE ...] --refs FILE --seeds 0,1,2,3,4``
runs ``train.py --seeds ... --no-evaluate`` on each fence exactly as a user would (a subprocess,
the fence flags and the intruder only) and prints, per fence, every seed's exact ``strong``
value and share of the cached optimum, their median and the wall time per run.

A fence is written ``N,k,tau,t,p_d`` (e.g. ``18,3,3,10,0.9``: d = N / k = 6).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent


def parse_fence(text: str) -> tuple[int, int, int, int, float]:
    """``N,k,tau,t,p_d`` as a tuple; ValueError naming the fence otherwise."""
    parts = text.split(",")
    if len(parts) != 5:
        raise ValueError(f"fence {text!r}: expected N,k,tau,t,p_d")
    n, k, tau, t = (int(p) for p in parts[:4])
    return n, k, tau, t, float(parts[4])


def fence_key(fence: tuple[int, int, int, int, float]) -> str:
    return ",".join(str(x) for x in fence)


def load_refs(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.exists() else {}


def optimum(fence: tuple[int, int, int, int, float], seeds: list[int],
            settings: list[tuple[int, int]]) -> dict[str, Any]:
    """The best ``strong`` value found by the optimiser over ``seeds`` x ``settings``
    (restarts, iterations), with the seed and setting that found it and every value found."""
    from analytic.optimize import optimize_policy_runs

    n, k, tau, t, p_d = fence
    started = time.perf_counter()
    runs = optimize_policy_runs(n // k, t, tau, p_d, "strong", seeds=seeds, settings=settings)
    seed, restarts, iterations, result = max(runs, key=lambda run: run[3].value)
    best: dict[str, Any] = {"value": float(result.value), "seed": seed, "restarts": restarts,
                            "iterations": iterations, "source": result.source,
                            "straight": result.straight.tolist()}
    found = [[s, r, i, float(run.value)] for s, r, i, run in runs]
    best["seconds"] = round(time.perf_counter() - started, 1)
    best["opt_seeds"] = seeds
    best["found"] = found
    return best


def parse_settings(text: str) -> list[tuple[int, int]]:
    """``R:I,R:I`` (restarts:iterations) as pairs; ValueError naming the text otherwise."""
    pairs: list[tuple[int, int]] = []
    for part in text.split(","):
        bits = part.split(":")
        if len(bits) != 2 or not all(b.strip().isdigit() for b in bits):
            raise ValueError(f"--opt-settings {text!r}: expected restarts:iterations pairs, "
                             f"e.g. 8:150,16:300")
        pairs.append((int(bits[0]), int(bits[1])))
    return pairs


def train_fence(fence: tuple[int, int, int, int, float], seeds: str,
                extra: list[str]) -> tuple[list[dict[str, Any]], float]:
    """train.py --seeds on ``fence`` (defaults otherwise); each seed's :func:`run_record` and
    the wall seconds of the whole call."""
    n, k, tau, t, p_d = fence
    runs = tempfile.mkdtemp(prefix="timed_lockin_")
    command = [sys.executable, str(ROOT / "train.py"), "--num-segments", str(n),
               "--num-robots", str(k), "--tau", str(tau), "--penetration-time", str(t),
               "--p-detect", str(p_d), "--intruder", "full_knowledge_timed",
               "--seeds", seeds, "--no-evaluate", "--no-progress-bar", "--runs-dir", runs,
               *extra]
    started = time.perf_counter()
    out = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - started
    if out.returncode:
        raise RuntimeError(f"train.py failed on {fence_key(fence)}: {out.stderr[-2000:]}")
    summary = next(Path(runs).glob("*__seeds__*/summary.json"))
    runs_of = json.loads(summary.read_text())["intruders"][0]["runs"]
    return [run_record(r) for r in sorted(runs_of, key=lambda r: r["seed"])], wall


def run_record(run: dict[str, Any]) -> dict[str, Any]:
    """A seed's returned exact value and each restart's best, from its metrics.json curve."""
    metrics = json.loads((Path(run["run_dir"]) / "metrics.json").read_text())
    best: dict[int, float] = {}
    for entry in metrics["training"]["history"]:
        member = int(entry.get("member", 0))
        # (a run at a finite patience is scored by the patient value at its H)
        value = entry.get("exact_patient", entry["exact_full_knowledge_timed"])
        best[member] = max(best.get(member, 0.0), float(value))
    return {"value": float(run["value"]), "members": [best[m] for m in sorted(best)],
            "seconds": metrics["training"].get("wall_seconds_this_session")}


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("what", choices=("optimum", "train"))
    parser.add_argument("fences", nargs="+")
    parser.add_argument("--refs", type=Path, required=True)
    parser.add_argument("--opt-seeds", default="0,1,2,3")
    parser.add_argument("--opt-settings", default="8:150,16:300",
                        help="the optimiser's restarts:iterations pairs, each run per seed")
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument("--before", type=int, default=2,
                        help="restarts of the previous defaults (their best is printed too)")
    parser.add_argument("--extra", default="", help="more train.py flags, space-separated")
    parser.add_argument("--ref", type=float, default=0.0,
                        help="the reference value the shares divide by, in place of the cached "
                             "strong optimum (e.g. the patient reference with --extra "
                             "'--patience H')")
    ns = parser.parse_args()
    fences = [parse_fence(f) for f in ns.fences]
    refs = load_refs(ns.refs)
    if ns.what == "optimum":
        for fence in fences:
            if fence_key(fence) not in refs:
                refs[fence_key(fence)] = optimum(fence, [int(s) for s in
                                                         ns.opt_seeds.split(",")],
                                                 parse_settings(ns.opt_settings))
                ns.refs.write_text(json.dumps(refs, indent=1))
            entry = refs[fence_key(fence)]
            print(f"{fence_key(fence)} d={fence[0] // fence[1]} optimum {entry['value']:.4f} "
                  f"({entry['seconds']} s)", flush=True)
        return
    n_seeds = len(ns.seeds.split(","))
    for fence in fences:
        records, wall = train_fence(fence, ns.seeds, ns.extra.split())
        best = ns.ref or refs[fence_key(fence)]["value"]
        shares = [100.0 * r["value"] / best for r in records]
        # the first restarts alone: what train.py returned before the later ones were added
        # (the restarts are trained one after another, each exactly as on its own)
        two = [100.0 * max(r["members"][:ns.before]) / best for r in records]
        members = "; ".join("[" + ", ".join(f"{100.0 * v / best:.1f}" for v in r["members"])
                            + "]" for r in records)
        seconds = [r["seconds"] for r in records if r["seconds"] is not None]
        print(f"{fence_key(fence)} d={fence[0] // fence[1]} optimum {best:.4f} | returned "
              f"{' '.join(f'{s:.1f}' for s in shares)} median {statistics.median(shares):.1f}"
              f" | first {ns.before} restarts {' '.join(f'{s:.1f}' for s in two)} median "
              f"{statistics.median(two):.1f} | per restart {members} | "
              f"{wall / n_seeds:.0f} s/run wall, training "
              f"{statistics.median(seconds) if seconds else float('nan'):.0f} s median",
              flush=True)


if __name__ == "__main__":
    main()
