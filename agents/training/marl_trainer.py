"""``train.py --algorithm ippo`` / ``mappo``: the trainer glue of TorchRL's multi-agent PPO
(:mod:`agents.training.marl`) for a team of per-robot policies (or a joint one).

:class:`MarlTrainer` is registered twice (as ``ippo`` and ``mappo``, by
:mod:`agents.training.patrol`, one line each); its settings are a
:class:`~agents.training.marl.MarlArgs` and its training
:func:`~agents.training.marl.train_marl_plan`. :mod:`agents.training.marl` (and torch) is
imported inside its methods only, so that ``train.py --help`` does not load them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agents.training.automatic import (
    DEFAULT_ENT_COEF,
    DEFAULT_GAE_LAMBDA,
    DEFAULT_GAMMA,
    DEFAULT_INIT_STRAIGHT,
)
from agents.training.base import BaseTrainer, Plan, TrainResult, UpdateInfo, fence_of
from agents.training.settings import Args
from analytic.errors import ParameterError

if TYPE_CHECKING:
    from agents.evaluation import ReportWriter
    from analytic.model import FenceModel

__all__ = ["MarlTrainer"]


class MarlTrainer(BaseTrainer):
    """IPPO or MAPPO (TorchRL's multi-agent PPO, :mod:`agents.training.marl`): a team of
    per-robot policies (or a joint one), scored exactly on the team's chain; its settings are
    a :class:`~agents.training.marl.MarlArgs` (:func:`~agents.training.marl.marl_args`)."""

    team = True

    def __init__(self, name: str, summary: str) -> None:
        self.name = name  # type: ignore[misc]  # one class, two registered names
        self.summary = summary  # type: ignore[misc]

    def settings_of(self, args: Args) -> Any:
        """:func:`agents.training.marl.marl_args`."""
        from agents.training.marl import marl_args

        return marl_args(args, fence_of(args))

    def budget(self, args: Args, fence: FenceModel) -> int:
        """:func:`agents.training.marl.marl_args`' budget (more with team observations)."""
        from agents.training.marl import marl_args

        return marl_args(args, fence).total_steps

    def intruders(self) -> tuple[str, ...]:
        """The intruders a team is scored against exactly."""
        from agents.training.marl import TEAM_INTRUDERS

        return tuple(TEAM_INTRUDERS)

    def resolve(self, args: Args, fence: FenceModel) -> Args:
        """The settings :func:`~agents.training.marl.marl_args` reads, as it reads them:
        gamma 0.99, lambda 0.95, entropy 0.01, initial straight-probability 0.95, SB3's
        learning rate and minibatch (at most one rollout), the budget."""
        rollout = args.n_steps * (args.num_fences or self.num_fences(fence.num_robots,
                                                                      "arrivals"))
        args = dataclasses.replace(
            args,
            learning_rate=self.learning_rate if args.learning_rate is None
            else args.learning_rate,
            batch_size=min(self.batch_size, rollout * fence.num_robots)
            if args.batch_size is None else args.batch_size,
            gamma=DEFAULT_GAMMA if args.gamma is None else args.gamma,
            gae_lambda=DEFAULT_GAE_LAMBDA if args.gae_lambda is None else args.gae_lambda,
            ent_coef=DEFAULT_ENT_COEF if args.ent_coef is None else args.ent_coef,
            init_straight=DEFAULT_INIT_STRAIGHT if args.init_straight is None
            else args.init_straight)
        return super().resolve(args, fence)

    def check(self, args: Args, fence: FenceModel) -> None:
        """:func:`agents.training.marl.check_marl_args`; ``auto`` names the intruders a team
        on a coupled fence has an exact value for; gamma and lambda above 0."""
        from agents.training.marl import TEAM_INTRUDERS, check_marl_args

        for name in ("gamma", "gae_lambda"):  # MarlArgs reads 0 as its default
            if getattr(args, name) == 0:
                raise ParameterError(name, f"--algorithm {self.name} takes {name} in (0, 1] "
                                           f"(or auto), got 0")

        if args.algorithm == "auto" and args.intruder not in (*TEAM_INTRUDERS, "all"):
            raise ParameterError("intruder", (
                f"--intruder {args.intruder} has no exact value for a team on a coupled fence "
                f"(territories, overlap or sensing beyond the segment); choose one of "
                f"{', '.join(TEAM_INTRUDERS)}"))
        check_marl_args(dataclasses.replace(args, algorithm=self.name), fence)

    def plan(self, args: Args) -> Plan:
        """Sharing, observations and budget resolved; a resumed run's MARL checkpoint read."""
        from agents.training.marl import observe_of, policy_sharing_of, prepare_marl

        # the run records the sharing and the observations it trained with (policy_sharing_of
        # resolves an ``auto`` observation itself, so the order does not matter)
        model = fence_of(args)
        args = dataclasses.replace(args, policy_sharing=policy_sharing_of(args, model),
                                   observe=observe_of(args, model))
        args, start, metrics = prepare_marl(args)
        return Plan(args, Path(args.resume).resolve() if args.resume else None, start, metrics)

    def train(self, plan: Plan, on_update: Callable[[UpdateInfo], None] | None = None,
              report: ReportWriter | None = None) -> TrainResult:
        """:func:`agents.training.marl.train_marl_plan`."""
        from agents.training.marl import train_marl_plan

        result: TrainResult = train_marl_plan(plan, on_update, report)
        return result
