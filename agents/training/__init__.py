"""The trainers: one module per trainer, each registered once.

* :mod:`agents.training.base`: what every trainer shares and what loads without torch: the
  :class:`~agents.training.base.BaseTrainer` template of a ``train.py --algorithm`` trainer
  (its name, its settings, ``resolve`` of the automatic settings, ``check``, ``plan``,
  ``train``), the :class:`~agents.training.base.Trainer` protocol of a trainer's Python facade
  (train, resume, read off the learned table), :class:`~agents.training.base.UpdateInfo` (one
  point of a run), :class:`~agents.training.base.TrainResult`, the env's episode kinds;
* :mod:`agents.training.registry`: the trainers of ``--algorithm`` by name (``register``,
  ``trainer_of``); a new trainer is its module plus one ``register(...)`` line;
* :mod:`agents.training.patrol`: ``train.py`` and ``fence-patrol train``: the flags of the
  settings (:class:`~agents.training.patrol.Args`), their checks, the resume merge,
  ``--algorithm auto``, the command line's loop, and the built-in trainers registered, one line
  each, each in its own module: ``sb3-ppo`` (Stable-Baselines3's PPO,
  :mod:`agents.training.sb3_ppo`), ``aggregated-ppo``
  (:mod:`agents.training.aggregated_trainer` on :mod:`agents.training.aggregated`, settings
  :class:`~agents.training.aggregated.AggregatedPPOConfig`), ``ippo`` / ``mappo``
  (:mod:`agents.training.marl_trainer` on :mod:`agents.training.marl`, TorchRL's multi-agent
  PPO components, settings :class:`~agents.training.marl.MarlArgs`), the learned policy read
  off and scored exactly;
* :mod:`agents.training.single_policy`: what ``sb3-ppo`` and ``aggregated-ppo`` share (their
  checks and plan, the session around their loops, the report); :mod:`agents.training.automatic`:
  what the automatic settings become (the trainer ``--algorithm auto`` picks, PPO's
  discounting, exploration and step settings);
* :mod:`agents.training.attacker`: the intruder agent's masked PPO against a fixed patrol
  (settings :class:`~agents.training.attacker.AttackerConfig`; sb3-contrib's MaskablePPO
  through :mod:`agents.training.attacker_sb3`); not a ``train.py`` trainer (it trains the other
  side);
* :mod:`agents.training.self_play`: fictitious self-play of patrol and attacker
  (:class:`~agents.training.self_play.SelfPlayConfig`);
* :mod:`agents.training.rllib`: RLlib's PPO for the robots and the two-sided game (its own
  venv; ray[rllib] is imported only inside its functions).

Run folders, their lifecycle and checkpoints are :mod:`agents.runs`; the evaluation a run ends
with is :mod:`agents.evaluation`. Importing this package imports no trainer (nor torch).
"""

from agents.training.base import EPISODES, SCOPES, Trainer, TrainerResult, UpdateInfo

__all__ = ["EPISODES", "SCOPES", "Trainer", "TrainerResult", "UpdateInfo"]
