"""The attacker's trainer (sb3-contrib's MaskablePPO): share of the exact best response and cost.

A script, not a test. For each seed it trains the full-view (or blind) attacker against a fixed
patrol of the default fence with :class:`AttackerConfig` (only ``seed`` and ``updates`` set),
then measures the greedy learned attacker with :func:`agents.best_response.measure_attacker`
(Monte Carlo, seed 1) and prints its success rate, the exact best response's (1 - the view's
exact value) and their ratio ("share of the best"), with the training's wall-clock and CPU time
(one torch thread).

Until commit 91b7afb this script also ran the hand-written masked PPO loop beside MaskablePPO
(one row per trainer); that trainer is removed and its comparison stays on
docs/results/adversary.md.

Usage::

    .venv/bin/python benchmarks/bench_attacker_trainers.py                 # 2 runs, ~1 min CPU
    .venv/bin/python benchmarks/bench_attacker_trainers.py --updates 10 --seeds 0
"""

from __future__ import annotations

import argparse
import time

from agents.baselines import findp_policy
from agents.best_response import measure_attacker
from agents.training.attacker import AttackerConfig, train_attacker
from analytic.model import DEFAULT_FENCE


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=40)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--view", choices=["full", "blind"], default="full")
    parser.add_argument("--patrol", choices=["findp", "sweep"], default="findp")
    parser.add_argument("--mc-fences", type=int, default=256)
    parser.add_argument("--mc-steps", type=int, default=600)
    args = parser.parse_args()
    model = DEFAULT_FENCE
    table = 1.0 if args.patrol == "sweep" else findp_policy(model.section, "strong").table
    print(f"default fence, patrol {args.patrol}, view {args.view}, {args.updates} updates, "
          f"MC {args.mc_fences} fences x {args.mc_steps} steps (seed 1)")
    print("| trainer | seed | learned success (MC, 95% CI) | exact best | share | "
          "train wall s | train CPU s |")
    print("|---|---|---|---|---|---|---|")
    for seed in args.seeds:
        cfg = AttackerConfig(updates=args.updates, seed=seed)
        wall, cpu = time.perf_counter(), time.process_time()
        trained = train_attacker(model, table, args.view, cfg)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        stats = measure_attacker(model, table, args.view, trained.attacker,
                                 num_envs=args.mc_fences, steps=args.mc_steps, seed=1)
        print(f"| {cfg.trainer} | {seed} | {stats.success_rate:.4f} [{stats.ci_low:.4f}, "
              f"{stats.ci_high:.4f}] | {stats.exact_best:.4f} | {stats.ratio:.3f} | "
              f"{wall:.0f} | {cpu:.0f} |", flush=True)


if __name__ == "__main__":
    main()
