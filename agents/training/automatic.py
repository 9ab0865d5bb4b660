"""What ``train.py``'s automatic settings become: the trainer ``--algorithm auto`` picks
(:func:`algorithm_of`) and the PPO settings of the single-policy trainers (:func:`discounting`,
:func:`exploration`, :func:`ppo_step_settings`), with the defaults they fall back on.

The run's trainer (:meth:`agents.training.base.BaseTrainer.resolve`) and the command line
(:mod:`agents.training.patrol`, which re-exports every name here) read them; they live below
both so that a trainer's module needs nothing of the command line. Importing this module
imports no trainer (nor torch).
"""

from __future__ import annotations

import math

from agents.training.base import episode_kind, fence_of
from agents.training.registry import trainer_of
from agents.training.settings import Args
from analytic.model import FenceModel

__all__ = ["AGGREGATED_INTRUDERS", "AGGREGATED_TRACE_PENETRATION_TIMES", "DEFAULT_ENT_COEF",
           "DEFAULT_GAE_LAMBDA", "DEFAULT_GAMMA", "DEFAULT_INIT_STRAIGHT", "algorithm_of",
           "discounting", "exploration", "patience_of", "ppo_step_settings", "trace_lambda"]

#: PPO's discount and GAE lambda in arrival episodes (``--gamma 0`` / ``--gae-lambda 0``)
DEFAULT_GAMMA, DEFAULT_GAE_LAMBDA = 0.99, 0.95
#: entropy bonus and initial straight-probability in arrival episodes (``--ent-coef -1`` /
#: ``--init-straight 0``); strike episodes use no bonus and SB3's initialisation
DEFAULT_ENT_COEF, DEFAULT_INIT_STRAIGHT = 0.01, 0.95
#: intruders that ``--algorithm auto`` trains with aggregated PPO in arrival episodes (where
#: docs/results/trainer-speed.md measured it to the same final share in less time)
AGGREGATED_INTRUDERS: tuple[str, ...] = ("random", "full_knowledge")
#: aggregated PPO's GAE trace in arrival episodes decays by 1/e over this many penetration
#: times (``--gae-lambda 0``): a detection is credited to the moves of the t steps before it,
#: so the fences with long t (``d16``) need a longer trace and short ones (``figure4``) a
#: shorter one than SB3's fixed 0.95 (docs/results/aggregated.md)
AGGREGATED_TRACE_PENETRATION_TIMES = 2.0


def algorithm_of(args: Args) -> str:
    """The trainer of a run: ``args.algorithm``, or for ``auto`` the learner the project
    measured best on the run's fence.

    * a coupled fence (territories, overlap, sensing beyond the robot's segment: anything but
      the paper's equal disjoint sections) on the line: ``mappo`` (team observations within
      the joint-state bound of :func:`agents.training.marl.observe_of`, own observations
      beyond it; on the coupled suite team-observing MAPPO reached 99-123% of the best
      independent optimum, own-observation MAPPO 72-100%, SB3's shared table 51% on a fence
      outside it, docs/results/teams.md);
    * a coupled fence on the ring (sensing only; the MARL trainers train on the line):
      ``sb3-ppo``, the shared table scored on the team;
    * ``--observe team`` or ``--policy-sharing per-robot`` on the line (settings only the
      MARL trainers have): ``mappo``;
    * the paper's layout: aggregated PPO in arrival episodes against
      :data:`AGGREGATED_INTRUDERS` and in strike episodes (the timed intruder), where it
      reached SB3's final shares in less time (docs/results/trainer-speed.md), and SB3's PPO
      otherwise.
    """
    if args.algorithm != "auto":
        return args.algorithm
    try:
        model: FenceModel | None = fence_of(args)
    except (ValueError, TypeError):  # a bad model setting: check_args names it
        model = None
    line = args.topology == "line"
    if model is not None and not model.is_partition:
        return "mappo" if line else "sb3-ppo"
    if line and (args.observe == "team" or args.policy_sharing == "per-robot"):
        return "mappo"  # settings only the MARL trainers have: the user asked for one
    arrivals = episode_kind(args) == "arrivals"
    aggregated = args.intruder in AGGREGATED_INTRUDERS if arrivals \
        else args.intruder == "full_knowledge_timed"  # strike episodes
    return "aggregated-ppo" if model is not None and aggregated else "sb3-ppo"


def ppo_step_settings(args: Args) -> tuple[float, int]:
    """``(learning_rate, batch_size)`` of a run: the flags, or for 0 the trainer's default
    (:attr:`BaseTrainer.learning_rate`, :attr:`BaseTrainer.batch_size`)."""
    trainer = trainer_of(algorithm_of(args))
    learning_rate = trainer.learning_rate if args.learning_rate is None else args.learning_rate
    return learning_rate, trainer.batch_size if args.batch_size is None else args.batch_size


def patience_of(args: Args) -> int | None:
    """The patience H of the run's timed intruder (``--patience``; None: infinite)."""
    return None if args.patience < 0 else int(args.patience)


def discounting(args: Args) -> tuple[float, float]:
    """PPO's ``(gamma, gae_lambda)``: the flags, or for 0 the default of the episode kind.

    A strike episode's return is the outcome of its one intruder, the quantity whose mean is
    the objective: undiscounted (gamma 1), and with Monte Carlo returns (lambda 1) because the
    critic sees the robot's state but neither the intruder's segment nor its time left. In
    arrival episodes SB3's PPO uses lambda 0.95 and aggregated PPO the lambda whose trace
    ``(gamma lambda)^n`` falls by 1/e over :data:`AGGREGATED_TRACE_PENETRATION_TIMES`
    penetration times (:func:`trace_lambda`).
    """
    strike = episode_kind(args) == "strike"
    gamma = args.gamma if args.gamma is not None else (1.0 if strike else DEFAULT_GAMMA)
    if args.gae_lambda is not None:
        return gamma, args.gae_lambda
    if strike:
        return gamma, 1.0
    if algorithm_of(args) == "aggregated-ppo":
        return gamma, trace_lambda(gamma, args.penetration_time)
    return gamma, DEFAULT_GAE_LAMBDA


def _lambda_follows_penetration_time(args: Args) -> bool:
    """Whether the GAE lambda of a run with its trainer resolved is :func:`trace_lambda`'s
    (``--gae-lambda 0`` with aggregated PPO in arrival episodes)."""
    return (args.gae_lambda is None and args.algorithm == "aggregated-ppo"
            and episode_kind(args) == "arrivals")


def trace_lambda(gamma: float, penetration_time: int,
                 penetration_times: float = AGGREGATED_TRACE_PENETRATION_TIMES) -> float:
    """The GAE lambda whose trace ``(gamma lambda)^n`` is ``1/e`` at ``n = penetration_times x
    penetration_time`` steps, at most 1: ``exp(-1 / (penetration_times t)) / gamma``.

    Examples
    --------
    >>> [round(trace_lambda(0.99, t), 4) for t in (5, 12, 24, 100)]
    [0.914, 0.9689, 0.9893, 1.0]

    Without discounting (gamma 0) the trace is 0 after one step whatever lambda: 1.
    """
    if gamma == 0:
        return 1.0
    return min(1.0, math.exp(-1.0 / (penetration_times * penetration_time)) / gamma)


def exploration(args: Args) -> tuple[float, float | None]:
    """The entropy bonus and the initial straight-probability: the flags, or automatic.

    In arrival episodes the policy starts as the constant patrol p = 0.95 and keeps an entropy
    bonus of 0.01: started at p = 0.5 (16% of the optimum against the full-knowledge intruder
    on the default fence), the first updates' large gradients saturated it at the sweep, where
    the exact gradient still asks for turns at two states but no turns are sampled to show it.
    Strike episodes (the strong objective, whose optima need certainties) keep no entropy bonus
    and SB3's initialisation (``None``: a near-uniform policy, straight-probabilities about 0.5).
    Patient strikes (``--patience H``) start at p = 0.95 as arrival episodes do: their intruder
    arrives anywhere, and a near-uniform patrol on a long section detects almost none of them
    (``d16`` at H = d: 2 of 5 seeds locked at 0 within the first updates, none from p = 0.95).
    """
    strike = episode_kind(args) == "strike"
    ent_coef = args.ent_coef if args.ent_coef is not None else \
        (0.0 if strike else DEFAULT_ENT_COEF)
    near_uniform = strike and args.patience < 0
    init = args.init_straight if args.init_straight is not None else \
        (None if near_uniform else DEFAULT_INIT_STRAIGHT)
    return ent_coef, init
