"""The trainers: one module per trainer, one settings type per trainer family.

* :mod:`agents.training.base`: what every trainer shares and what loads without torch: the
  :class:`~agents.training.base.Trainer` protocol (train, resume, read off the learned table),
  :class:`~agents.training.base.UpdateInfo` (one point of a run), the env's episode kinds;
* :mod:`agents.training.patrol`: the patrol PPO of ``train.py`` and ``fence-patrol train``
  (Stable-Baselines3; settings :class:`~agents.training.patrol.Args`);
* :mod:`agents.training.attacker`: the intruder agent's masked PPO against a fixed patrol
  (settings :class:`~agents.training.attacker.AttackerConfig`; by default sb3-contrib's
  MaskablePPO through :mod:`agents.training.attacker_sb3`, or the hand-written loop);
* :mod:`agents.training.self_play`: fictitious self-play of patrol and attacker
  (:class:`~agents.training.self_play.SelfPlayConfig`);
* :mod:`agents.training.marl`: IPPO and MAPPO for coupled fences (TorchRL's multi-agent PPO
  components; settings :class:`~agents.training.marl.MarlArgs`, from ``train.py --algorithm
  ippo|mappo``), the learned policy read off and scored exactly;
* :mod:`agents.training.rllib`: RLlib's PPO for the robots and the two-sided game (its own
  venv; ray[rllib] is imported only inside its functions).

Run folders and checkpoints are :mod:`agents.runs`; the evaluation a run ends with is
:mod:`agents.evaluation`. A new trainer is a new module here with its own
settings dataclass, meeting :class:`~agents.training.base.Trainer` (as
:data:`agents.training.marl.MARL_PPO` does). Importing this package
imports no trainer (nor torch).
"""

from agents.training.base import EPISODES, SCOPES, Trainer, TrainerResult, UpdateInfo

__all__ = ["EPISODES", "SCOPES", "Trainer", "TrainerResult", "UpdateInfo"]
