"""Trainer quality on one scenario of the suite: the learned policy's share of the optimum.

``python benchmarks/bench_trainer_quality.py SCENARIO INTRUDER SEED [FIELD=VALUE ...]`` trains
``agents.training.patrol.train`` in-process (no evaluation report, run folder in a temporary
folder) with the scenario's fence and any :class:`agents.training.patrol.Args` fields given, and
prints one JSON line: the final and the best (by exact value, over the updates) policy's share
of the optimised policy's exact value, the sweep's, FindP's and OpP's shares, and the curve of
shares (every few updates).

The optimum is :func:`fence_patrol.experiments.scenarios.compute_reference` (its settings), which
takes minutes per scenario on a loaded machine; ``--refs DIR`` caches it there as
``ref_<scenario>.json``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from agents.training import patrol as train
from fence_patrol.experiments.scenarios import INTRUDER_OBJECTIVE, compute_reference, get_scenario


def _value(name: str, text: str) -> Any:
    default: Any = train.Args.__dataclass_fields__[name].default
    if isinstance(default, bool):
        return text in {"1", "true", "True"}
    return type(default)(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("scenario")
    parser.add_argument("intruder", choices=sorted(INTRUDER_OBJECTIVE))
    parser.add_argument("seed", type=int)
    parser.add_argument("fields", nargs="*", help="agents.training.patrol.Args fields, "
                                                   "FIELD=VALUE")
    parser.add_argument("--refs", default=tempfile.gettempdir())
    ns = parser.parse_args()
    overrides = {k: _value(k, v) for k, v in (f.split("=", 1) for f in ns.fields)}
    scenario = get_scenario(ns.scenario)
    objective = INTRUDER_OBJECTIVE[ns.intruder]
    cache = Path(ns.refs) / f"ref_{ns.scenario}.json"
    if not cache.exists():
        cache.write_text(json.dumps(compute_reference(scenario.section)))
    ref = json.loads(cache.read_text())["reference"]
    optimum = float(ref["optimized"][objective])
    curve: list[float] = []

    def on_update(info: train.UpdateInfo) -> None:
        curve.append(info.exact_value / optimum)

    args = train.Args(num_segments=scenario.num_segments, num_robots=scenario.num_robots,
                      tau=scenario.tau, penetration_time=scenario.penetration_time,
                      p_detect=scenario.p_detect, intruder=ns.intruder, seed=ns.seed,
                      evaluate=False, progress_bar=False, runs_dir=tempfile.mkdtemp(),
                      **overrides)
    start = time.time()
    result = train.train(args, on_update)
    print(json.dumps({
        "scenario": ns.scenario, "intruder": ns.intruder, "seed": ns.seed, "fields": overrides,
        "final": round(result.exact_value / optimum, 4), "best": round(max(curve), 4),
        "best_update": curve.index(max(curve)), "optimum": optimum,
        **{p: round(float(ref[p][objective]) / optimum, 4) for p in ("sweep", "findp", "opp")},
        "seconds": round(time.time() - start),
        "curve": [round(c, 3) for c in curve[::max(1, len(curve) // 12)]]}))


if __name__ == "__main__":
    main()
