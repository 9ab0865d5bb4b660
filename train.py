"""Train a patrol team with PPO (the learner the fence calls for), then report on it.

cleanrl-style: this script is the whole path from the command line to the report, in order;
the trainer itself is the package's (:mod:`agents.training.patrol`, also ``fence-patrol
train``). ``python train.py --help`` lists every setting with its default.

1. Parse and check the flags: every setting is a field of ``Args``; ``--resume RUN_DIR`` takes
   the stopped run's saved settings instead, and every file it will read is checked before
   anything is written.
2. Choose the learner (``--algorithm auto``, the default; every automatic choice is printed
   first and recorded in ``config.json``): on the paper's layout one policy shared by every
   robot, trained by aggregated PPO (against the random, full-knowledge and timed intruders)
   or Stable-Baselines3's PPO (the others); on a coupled fence (territories, overlap, sensing
   beyond the segment) TorchRL's MAPPO, observing the whole team where the joint chain is
   small (``--observe auto``). Each learner is a trainer registered once
   (:mod:`agents.training.registry`), which resolves the automatic settings it reads
   (``--flag auto``) to the values ``config.json`` and ``--dry-run`` show.
3. Train over the vectorised fence: the policy's exact table is read off the network after
   every update, logged and handed to the knowledge-based intruders; checkpoints go to the
   run folder (:mod:`agents.runs`).
4. Evaluate (:mod:`agents.evaluation`) and report: on the paper's layout the learned policy
   next to the paper's and the optimised ones, exact values and Monte Carlo, against every
   intruder model (:mod:`fence_patrol.reports.evaluation`); on a coupled fence the learned
   team's exact values next to the best independent and joint optima
   (:mod:`fence_patrol.reports.team`). ``report.md``, ``report.html``, the plots and
   ``metrics.json``.

This file is a script, not a module: nothing imports it and it is not installed.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from agents.training import patrol
from fence_patrol.experiments.seeds import write_seeds_summary
from fence_patrol.reports.evaluation import REPORT_WRITER


def main(argv: Sequence[str] | None = None) -> int:
    """Steps 1 to 4 for the flags ``argv``; the exit status (2 and one line for bad input).

    With ``--seeds`` steps 2 to 4 run once per seed, and a summary of the seeds follows
    (:mod:`fence_patrol.experiments.seeds`).
    """
    return patrol.main(argv, prog="train.py", report=REPORT_WRITER, summary=write_seeds_summary)


if __name__ == "__main__":
    sys.exit(main())
