"""Train one shared PPO patrol policy for every robot of the fence, then report on it.

cleanrl-style: this script is the whole path from the command line to the report, in order;
the trainer itself is the package's (:mod:`agents.training.patrol`, also ``fence-patrol
train``). ``python train.py --help`` lists every setting with its default.

1. Parse and check the flags: every setting is a field of ``Args``; ``--resume RUN_DIR`` takes
   the stopped run's saved settings instead, and every file it will read is checked before
   anything is written.
2. Train: PPO from Stable-Baselines3 over the vectorised fence (one robot per sub-environment,
   one shared policy); the policy's exact straight-probability table is read off the network
   after every update, logged and handed to the knowledge-based intruders; checkpoints go to
   the run folder (:mod:`agents.runs`).
3. Evaluate (:mod:`agents.evaluation`): the learned policy next to the paper's and the
   optimised ones, exact values and Monte Carlo, against every intruder model.
4. Report (:mod:`fence_patrol.reports.evaluation`): ``report.md``, ``report.html``, the plots
   and the ``evaluation`` entry of ``metrics.json``.

This file is a script, not a module: nothing imports it and it is not installed.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from agents.training import patrol
from fence_patrol.reports.evaluation import REPORT_WRITER


def main(argv: Sequence[str] | None = None) -> int:
    """Steps 1 to 4 for the flags ``argv``; the exit status (2 and one line for bad input)."""
    return patrol.main(argv, prog="train.py", report=REPORT_WRITER)


if __name__ == "__main__":
    sys.exit(main())
