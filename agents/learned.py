"""A trained Stable-Baselines3 model as a patrol policy, with its exact straight-probability table.

The robot's observation is its own state, and a free state has only two actions, so a
stochastic policy network *is* a table ``p[pos, h]`` of straight-probabilities: querying the
network's action distribution on the observation of every free state recovers it exactly
(to float32 rounding of the network). The analytic engine then evaluates the learned policy
exactly, not only by sampling.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from numpy.typing import ArrayLike, NDArray
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy

from agents.base import STRAIGHT, free_state_observations
from analytic.model import FloatArray, SectionModel


def extract_straight_table(policy: ActorCriticPolicy, section: SectionModel) -> FloatArray:
    """Straight-probabilities of an SB3 actor-critic policy in every free state.

    Parameters
    ----------
    policy : ActorCriticPolicy
        A policy over the environment's robot observations with ``Discrete(2)`` actions.
    section : SectionModel
        The section whose states are queried.

    Returns
    -------
    ndarray, float64, shape (d, 2)
        ``p[pos, h]``: the probability the policy's distribution gives to action 0 (straight)
        in state ``(pos, h, 0)``. Entries of outward-facing end states are returned as the
        network gives them, though the dynamics ignore them (forced turn).
    """
    obs = free_state_observations(section)  # (d, 2, obs_dim)
    flat = th.as_tensor(obs.reshape(-1, obs.shape[-1]), device=policy.device)
    was_training = policy.training
    policy.set_training_mode(False)
    try:
        with th.no_grad():
            dist = policy.get_distribution(flat)
            probs = getattr(dist.distribution, "probs", None)
    finally:
        policy.set_training_mode(was_training)
    if probs is None or probs.shape != (flat.shape[0], 2):
        raise ValueError(f"policy must have a Discrete(2) action distribution, got "
                         f"{type(dist).__name__}")
    table = probs[:, STRAIGHT].detach().cpu().numpy().astype(np.float64)
    return np.clip(table.reshape(section.d, 2), 0.0, 1.0)


class LearnedPolicy:
    """A trained SB3 model behind the :class:`~agents.base.PatrolPolicy` interface.

    Parameters
    ----------
    model : BaseAlgorithm
        A trained on-policy model (e.g. PPO) with an actor-critic policy.
    section : SectionModel
        The section the model patrols (every robot shares the one policy).
    name : str
    """

    def __init__(self, model: BaseAlgorithm, section: SectionModel, name: str = "learned") -> None:
        if not isinstance(model.policy, ActorCriticPolicy):
            raise ValueError(f"model must have an ActorCriticPolicy, got {type(model.policy)!r}")
        self.model = model
        self.section = section
        self.name = name

    @classmethod
    def load(cls, path: str | Path, section: SectionModel, name: str = "learned") -> LearnedPolicy:
        """Load a PPO model saved with ``model.save(path)``."""
        from stable_baselines3 import PPO

        return cls(PPO.load(str(path), device="cpu"), section, name)

    def seed(self, seed: int | None) -> None:
        """Seed torch, which SB3's ``predict`` samples actions from."""
        if seed is not None:
            th.manual_seed(seed)

    def predict(self, observation: ArrayLike, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[NDArray[np.int64], None]:
        """SB3's ``predict``; :meth:`straight_table` is its ``deterministic=False`` law."""
        actions, _ = self.model.predict(np.asarray(observation, dtype=np.float32),
                                        deterministic=deterministic)
        return np.asarray(actions, dtype=np.int64), None

    def straight_table(self) -> FloatArray:
        """The exact straight-probability table, shape (d, 2)."""
        policy = self.model.policy
        assert isinstance(policy, ActorCriticPolicy)  # checked in __init__
        return extract_straight_table(policy, self.section)
