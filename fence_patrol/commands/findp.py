"""``fence-patrol findp``: FindP, the best constant straight-probability for an objective."""

from __future__ import annotations

import argparse

import numpy as np

from analytic import optimize
from fence_patrol.commands.common import (
    add_model_arguments,
    add_objective_argument,
    add_output_arguments,
    add_start_argument,
    checked_patience,
    checked_start,
    emit,
    format_table,
    model_json,
    model_line,
    section,
    where,
)

HELP = "FindP: the best constant straight-probability p"
DESCRIPTION = ("FindP (ICRA 2008): the constant straight-probability p that maximises the "
               "objective, and its value. With --start, the paper's per-location view: the "
               "value at that state (one entry of the table OpP); --opp prints the table.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fence-patrol findp``."""
    add_model_arguments(parser)
    add_objective_argument(parser, "what p maximises", patient=True)
    group = parser.add_mutually_exclusive_group()
    add_start_argument(group, "maximise the value at this state instead of the long-run "
                              "objective (the paper's Algorithm 3).")
    group.add_argument("--opp", action="store_true",
                       help="print the paper's table OpP: the best p for every free start state")
    add_output_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Print FindP's p and value (or the table OpP); return 0."""
    model = section(args)
    start = checked_start(args, model)
    patience = checked_patience(args)
    extra = {} if patience is None else {"patience": patience}
    if args.opp:
        p_table, value_table = optimize.opp_table(model.d, model.t, model.tau, model.p_d,
                                                  args.objective, model.topology,
                                                  patience=patience)
        payload = {"model": model_json(model), "objective": args.objective, "start": None,
                   **extra,
                   "opp": {"p": np.asarray(p_table).tolist(),
                           "value": np.asarray(value_table).tolist()}}
        rows = [[str(pos), *(f"{p_table[pos, h]:.6f}" for h in (0, 1)),
                 *(f"{value_table[pos, h]:.6f}" for h in (0, 1))] for pos in range(model.d)]
        text = (f"OpP: best constant p for each free start state (objective {args.objective} "
                f"at that state)\n{model_line(model)}\n\n"
                + format_table(["pos", "p(+1)", "p(-1)", "value(+1)", "value(-1)"], rows))
        emit(args, payload, text)
        return 0
    p, value = optimize.find_p(model.d, model.t, model.tau, model.p_d, args.objective,
                               model.topology, start, patience=patience)
    payload = {"model": model_json(model), "objective": args.objective, **extra,
               "start": list(start) if start is not None else None,
               "p": float(p), "value": float(value)}
    label = args.objective if patience is None else f"{args.objective} (H={patience})"
    text = (f"FindP: best constant straight-probability, objective {label} "
            f"({where(start)})\n{model_line(model)}\n\n"
            + format_table(["objective", "p", "value"],
                           [[args.objective, f"{p:.6f}", f"{value:.6f}"]], left_columns=1))
    emit(args, payload, text)
    return 0
