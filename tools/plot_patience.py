"""The best patrol's value against the intruder's patience H, on two fences (docs/analytic.md).

``python tools/plot_patience.py OUT.png [--json OUT.json]`` optimises the objective ``patient``
for every H of ``--patience`` on the default section (d=8, t=12, tau=1, p_d=0.9) and on the same
section with turns costing 3 steps (the suite's ``tau3``), and draws, against H:

* the best policy found for that H (``optimize_policy(..., "patient", patience=H)``; since the
  optimiser is a heuristic, the best of it and the two policies below, all exact);
* the policy optimised for ``strong`` (infinite patience) and the one optimised for
  ``strong_avg`` (no patience), each measured at every H;
* FindP for that H (the best constant p).

Every value is exact (``analytic.policy_value``); the table is printed and, with ``--json``,
written as well.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from analytic import find_p, optimize_policy, policy_value
from analytic.files import write_bytes_atomic
from fence_patrol.reports.common import new_figure, png_bytes

FENCES = {"default (d=8, t=12, tau=1, p_d=0.9)": (8, 12, 1, 0.9),
          "tau3 (d=8, t=12, tau=3, p_d=0.9)": (8, 12, 3, 0.9)}
PATIENCE = (0, 1, 2, 3, 4, 6, 8, 12, 16, 24, 32)
SETTINGS = {"restarts": 8, "iterations": 150, "seed": 0}


def curve(d: int, t: int, tau: int, p_d: float, horizons: tuple[int, ...]) -> dict[str, Any]:
    """Exact values against H of the best policy found, the two fixed optima and FindP."""
    strong = optimize_policy(d, t, tau, p_d, "strong", **SETTINGS)  # type: ignore[arg-type]
    average = optimize_policy(d, t, tau, p_d, "strong_avg", **SETTINGS)  # type: ignore[arg-type]
    rows = []
    for h in horizons:
        found = optimize_policy(d, t, tau, p_d, "patient", patience=h,
                                **SETTINGS)  # type: ignore[arg-type]
        at_strong = policy_value(d, t, tau, p_d, strong.straight, "patient", patience=h)
        at_average = policy_value(d, t, tau, p_d, average.straight, "patient", patience=h)
        _, findp_value = find_p(d, t, tau, p_d, "patient", patience=h)
        rows.append({"patience": h, "optimized": float(found.value),
                     "best": float(max(found.value, at_strong, at_average)),
                     "strong_optimum": float(at_strong), "strong_avg_optimum": float(at_average),
                     "findp": float(findp_value)})
        print(f"  H={h:>3}: best {rows[-1]['best']:.4f} (optimiser {found.value:.4f}), "
              f"strong-optimum {at_strong:.4f}, strong_avg-optimum {at_average:.4f}, "
              f"FindP {findp_value:.4f}", flush=True)
    return {"model": {"d": d, "t": t, "tau": tau, "p_d": p_d}, "strong": float(strong.value),
            "strong_avg": float(average.value), "rows": rows}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--patience", default=",".join(map(str, PATIENCE)),
                        help="comma-separated H values")
    ns = parser.parse_args(argv)
    horizons = tuple(int(h) for h in ns.patience.split(","))
    results = {}
    for label, (d, t, tau, p_d) in FENCES.items():
        print(label, flush=True)
        results[label] = curve(d, t, tau, p_d, horizons)
    figure = new_figure(11, 4.2, layout="tight")
    axes = figure.subplots(1, len(results), sharey=False)
    for axis, (label, result) in zip(np.atleast_1d(axes), results.items(), strict=True):
        h = [row["patience"] for row in result["rows"]]
        for key, style, name in (("best", "k-o", "best policy for H"),
                                 ("strong_avg_optimum", "C1--", "optimised for strong_avg"),
                                 ("strong_optimum", "C0--", "optimised for strong"),
                                 ("findp", "C2:", "FindP for H")):
            axis.plot(h, [row[key] for row in result["rows"]], style, label=name, ms=4)
        axis.axhline(result["strong"], color="grey", lw=0.8)
        axis.set(xscale="symlog", xlabel="patience H (steps the intruder may wait)",
                 ylabel="detection probability (exact)", title=label)
        axis.legend(fontsize=8)
    write_bytes_atomic(ns.out, png_bytes(figure, dpi=110))
    print(f"wrote {ns.out}")
    if ns.json is not None:
        payload = {"settings": SETTINGS, "fences": results}
        write_bytes_atomic(ns.json, (json.dumps(payload, indent=1) + "\n").encode())
        print(f"wrote {ns.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
