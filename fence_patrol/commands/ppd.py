"""``fence-patrol ppd``: the ppd matrix (start state x target segment) of a policy."""

from __future__ import annotations

import argparse

import numpy as np

from analytic.objectives import EMPTY_VALUE, state_values
from analytic.ppd import model_table, ppd_row
from fence_patrol.argtypes import probability_list
from fence_patrol.commands.common import (
    DEFAULT_P,
    add_model_arguments,
    add_output_arguments,
    add_start_argument,
    checked_start,
    emit,
    format_table,
    heading_sign,
    model_json,
    model_line,
    policy_from_values,
    section,
)

HELP = "ppd matrix: start state x target segment, for a policy"
DESCRIPTION = ("ppd_j(s) for start states s and every segment j of the section, plus the "
               "strong (min over unoccupied j) and weak (mean) value of each state.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fence-patrol ppd``."""
    add_model_arguments(parser)
    parser.add_argument("--p", type=probability_list, default=(DEFAULT_P,), metavar="P",
                        help=f"straight-probability: one number (constant policy, default "
                             f"{DEFAULT_P}) or 2*d comma-separated numbers (d: the section's "
                             "segments), the per-state policy p[pos, h] in the order p[0,+1], "
                             "p[0,-1], p[1,+1], ...")
    add_start_argument(parser, "show only this start state (default: every free state).")
    parser.add_argument("--all-states", action="store_true",
                        help="with tau > 1, also show the mid-turn start states (c > 0)")
    add_output_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Print the ppd table of ``--p``; return 0."""
    model = section(args)
    start = checked_start(args, model)
    policy = policy_from_values(args.p, model.d)
    values: dict[tuple[int, int, int], tuple[list[float], float, float]] = {}
    if start is not None:
        # one row only: the table of a large section would not fit (analytic.ppd.ppd_row)
        states = [start]
        row = ppd_row(model.d, model.t, model.tau, model.p_d, policy, start, model.topology)
        others = np.arange(model.d) != start[0]
        if others.any():
            values[start] = (row.tolist(), float(row[others].min()), float(row[others].mean()))
        else:  # d = 1: no segment is unoccupied
            values[start] = (row.tolist(), EMPTY_VALUE, EMPTY_VALUE)
    else:
        table = model_table(model, policy)
        strong, weak = state_values(table)
        turn_steps = range(max(model.tau, 1)) if args.all_states else range(1)
        states = [(pos, h, c) for pos in range(model.d) for h in (0, 1) for c in turn_steps]
        values = {state: (table[state].tolist(), float(strong[state]), float(weak[state]))
                  for state in states}
    constant = len(args.p) == 1
    payload = {
        "model": model_json(model),
        "policy": {"kind": "constant" if constant else "per_state",
                   "straight": policy.tolist()},
        "states": [list(state) for state in states],
        "ppd": [values[state][0] for state in states],
        "strong": [values[state][1] for state in states],
        "weak": [values[state][2] for state in states],
    }
    header = ["pos", "head", "c", *(f"j={j}" for j in range(model.d)), "strong", "weak"]
    rows = [[str(pos), heading_sign(h), str(c),
             *(f"{value:.4f}" for value in values[(pos, h, c)][0]),
             f"{values[(pos, h, c)][1]:.4f}", f"{values[(pos, h, c)][2]:.4f}"]
            for pos, h, c in states]
    policy_text = f"constant p={args.p[0]:g}" if constant else "per-state p (--p)"
    text = (f"ppd_j(s): detection probability of an intruder in segment j arriving when the "
            f"robot is in state s\n{model_line(model)}; policy: {policy_text}\n"
            f"strong = min over unoccupied j, weak = mean over unoccupied j\n\n"
            f"{format_table(header, rows)}")
    emit(args, payload, text)
    return 0
