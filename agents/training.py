"""Definitions of the trainer that load without torch or Stable-Baselines3.

``train.py``'s command line (and so ``fence-patrol --help``) needs them; the callbacks and the
vectorised env that use torch import them from here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["EPISODES", "SCOPES", "UpdateInfo"]

#: how an intruder of the training env plays: against one random section, or the whole fence
SCOPES: tuple[str, ...] = ("section", "fence")
#: the training env's episodes: intruders arriving along the way, or one strike at time 0
EPISODES: tuple[str, ...] = ("arrivals", "strike")


@dataclass(frozen=True)
class UpdateInfo:
    """One point of a training run, after a PPO update (``update = 0``: before the first).

    Attributes
    ----------
    run_dir : Path
        Absolute path of the run folder.
    update : int
        PPO updates done so far, counted over the whole run (a resumed run continues).
    timesteps : int
        Robot-steps done so far.
    exact_value : float
        Exact long-run detected share of the current policy against the intruder model trained
        against (its objective: random -> weak, full_knowledge -> strong_avg, ...).
    mean_reward : float
        Mean reward per robot-step since the previous point (NaN if no step was taken).
    straight_table : list of list of float
        The current policy's straight-probabilities ``p[pos][h]``, d x 2.
    intruder : str
        The intruder model trained against.
    exact : dict of str to float
        Exact value against every intruder model.
    """

    run_dir: Path
    update: int
    timesteps: int
    exact_value: float
    mean_reward: float
    straight_table: list[list[float]]
    intruder: str
    exact: dict[str, float] = field(default_factory=dict)
