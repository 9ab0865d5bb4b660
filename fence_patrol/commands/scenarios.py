"""``fence-patrol scenarios``: the scenario suite and its exact reference values."""

from __future__ import annotations

import argparse
import json
from typing import Any

from fence_patrol.experiments.scenarios import (
    OBJECTIVES,
    REFERENCE_POLICIES,
    parse_scenarios,
    scenario_choices,
    scenario_records,
)

HELP = "the scenario suite of the sweeps, with exact reference values"
DESCRIPTION = ("The named scenarios of the experiment suite (fence, intruders trained against) "
               "with the exact long-run value of the sweep, FindP and the optimised policy for "
               "each objective (weak, strong_avg, strong). --json prints a list of objects: "
               "name, num_segments, num_robots, tau, penetration_time, p_detect, topology, "
               "intruders, reference {policy: {objective: value}}; a coupled scenario's object has "
               "territories, sensing and coupling, and the references independent, "
               "coordinated, sections and joint of the team optimisers.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fence-patrol scenarios``."""
    parser.add_argument("--scenarios", default="all", metavar="A,B",
                        help="the scenarios to list (default: all): " + scenario_choices())
    parser.add_argument("--json", action="store_true", help="print a JSON list")


def run(args: argparse.Namespace) -> int:
    """Print the suite; return 0."""
    records = scenario_records(parse_scenarios(args.scenarios))
    if args.json:
        print(json.dumps(records, indent=2))
        return 0
    short = {"full_knowledge": "full", "full_knowledge_timed": "timed", "random": "random"}
    lines = []
    for r in records:
        lines.append(f"{r['name']}: N={r['num_segments']} k={r['num_robots']} "
                     + _fence_text(r) + f"t={r['penetration_time']} tau={r['tau']} "
                     f"p_d={r['p_detect']:g} {r['topology']}; intruders "
                     + ", ".join(short.get(i, i) for i in r["intruders"])
                     + f" -- {r['description']}")
        # a coupled scenario's references are the team optimisers' (and only its intruders'
        # objectives), a one-section scenario's the sweep, FindP and the optimiser's
        policies = REFERENCE_POLICIES if "territories" not in r else tuple(r["reference"])
        for policy in policies:
            values = r["reference"][policy]
            shown = "  ".join(f"{o}={_value(values[o])}"
                              for o in (OBJECTIVES if "territories" not in r else values))
            lines.append(f"    {policy:<11} {shown}")
    print("\n".join(lines))
    return 0


def _fence_text(record: dict[str, Any]) -> str:
    """``d=..`` of equal sections, or a coupled fence's territories, sensing and coupling."""
    if "territories" not in record:
        return f"d={record['num_segments'] // record['num_robots']} "
    territories = ",".join(f"{a}-{b}" for a, b in record["territories"])
    sensing = ",".join(f"{o}:{p:g}" for o, p in record["sensing"])
    return f"territories {territories} sensing {sensing} {record['coupling']} "


def _value(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.6f}"
