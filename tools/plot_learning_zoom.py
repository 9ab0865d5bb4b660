"""Learning curves of one scenario x intruder of a sweep, zoomed onto the paper's policies.

``python tools/plot_learning_zoom.py SWEEP_DIR SCENARIO INTRUDER OUT.png`` draws the exact value
of every seed's policy against robot-steps (from each trial's ``metrics.json``) with the sweep's,
FindP's, OpP's and the optimised policy's exact values as horizontal lines (the suite's
references), on a value axis that starts just below the lowest of them that is in view, so
that differences of a percent are visible. The sweep report's own curves show the whole range.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agents.runs import read_metrics
from analytic.files import write_bytes_atomic
from fence_patrol.experiments.scenarios import INTRUDER_OBJECTIVE, get_scenario, reference_values
from fence_patrol.reports.common import new_figure, png_bytes

REFERENCE_STYLE = {"sweep": ("tab:gray", ":"), "findp": ("tab:blue", "--"),
                   "opp": ("tab:purple", "-."), "optimized": ("black", "-")}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("sweep_dir", type=Path)
    parser.add_argument("scenario")
    parser.add_argument("intruder", choices=sorted(INTRUDER_OBJECTIVE))
    parser.add_argument("out", type=Path)
    ns = parser.parse_args(argv)
    scenario = get_scenario(ns.scenario)
    objective = INTRUDER_OBJECTIVE[ns.intruder]
    reference = reference_values(scenario)
    runs = sorted((ns.sweep_dir / "runs").glob(f"{scenario.name}__{ns.intruder}__*"))
    curves = []
    for run in runs:
        metrics = read_metrics(run)
        if metrics is None:
            parser.error(f"{run}: no metrics.json")
        history = metrics["training"]["history"]
        curves.append((run.name.rsplit("__", 1)[1],
                       [p["timesteps"] for p in history],
                       [p[f"exact_{ns.intruder}"] for p in history]))
    if not curves:
        parser.error(f"no finished runs of {scenario.name} x {ns.intruder} in {ns.sweep_dir}")
    figure = new_figure(7.0, 3.6)
    axes = figure.add_subplot(1, 1, 1)
    for seed, steps, values in curves:
        axes.plot(steps, values, linewidth=1.0, label=f"seed {seed}")
    lines = {name: float(reference[name][objective]) for name in REFERENCE_STYLE
             if name in reference}
    top = lines["optimized"]
    low = min(v for v in lines.values() if v >= 0.95 * top)
    for name, value in lines.items():
        color, style = REFERENCE_STYLE[name]
        axes.axhline(value, color=color, linestyle=style, linewidth=1.2,
                     label=f"{name} {value:.4f}")
    span = top - low
    axes.set_ylim(low - max(span, 0.002 * top), top + 0.3 * max(span, 0.002 * top))
    axes.set_xlabel("robot-steps")
    axes.set_ylabel(f"exact value ({objective})")
    axes.set_title(f"{scenario.name}: trained against {ns.intruder}")
    axes.legend(fontsize=7, ncol=2, loc="lower right")
    write_bytes_atomic(ns.out, png_bytes(figure))
    return 0


if __name__ == "__main__":
    sys.exit(main())
