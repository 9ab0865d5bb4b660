"""The attacker trained by sb3-contrib's ``MaskablePPO`` (``trainer="maskable_ppo"``).

Two pieces make the maintained PPO train the attacker's problem of
:mod:`agents.training.attacker` (per-attack returns, masked actions, its nets):

* :class:`AttackVecEnv`, an SB3 ``VecEnv`` over the intruder agent's batched core
  (:class:`~fence_env.adversary.AttackCore`) on B fences, the robots sampling the patrol's table
  from its long-run frequencies. Its episodes are *attacks*: a step's reward is 1 when the
  fence's attack completed its penetration at that step, and the episode ends (terminated, not
  truncated) when that attack is resolved, by a penetration or a detection. Every decision since
  the previous attack ended then gets the return of the attack it leads to (gamma = 1), exactly
  the per-attack return. The fence does not restart at the end of
  an episode: the next attacker episode begins in the state the last one left. Its
  ``action_masks()`` are the core's masks, and a masked action raises (``strict``), so a
  training run that ends is one in which no masked action was taken.
* :class:`SharedNetPolicy`, a ``MaskableActorCriticPolicy`` whose whole actor-critic is one of
  the nets of :mod:`agents.training.attacker` (the full view's net shared by the sections, or
  the blind view's MLP).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from numpy.typing import NDArray
from sb3_contrib import MaskablePPO
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn
from torch import nn

from agents.training.base import MAX_GRAD_NORM  # SB3's own default, as every PPO here
from analytic.model import FenceModel, FloatArray
from fence_env.adversary import AttackCore, stationary_starts
from fence_env.engine import FenceEngine


class AttackVecEnv(VecEnv):
    """B fences of the intruder agent's core as an SB3 ``VecEnv`` with per-attack episodes.

    Parameters
    ----------
    model : FenceModel
    policy : ndarray, shape (d, 2)
        The patrol's straight-probability table (validated by the caller).
    view : {"full", "blind"}
    num_envs : int
    seed : int
        Seeds the fences at the next :meth:`reset` (SB3 calls :meth:`seed` with its own seed).

    Attributes
    ----------
    attacks, penetrations : int
        Attacks resolved and penetrations since the last :meth:`reset`.
    """

    def __init__(self, model: FenceModel, policy: FloatArray, view: str, num_envs: int,
                 seed: int = 0) -> None:
        self.engine = FenceEngine(model, num_envs=num_envs, attack_rate=0.0,
                                  defender_policy=policy)
        self.core = AttackCore(self.engine, view, None)
        self.render_mode = None  # SB3 asks every VecEnv
        observation_space = spaces.Box(0.0, 1.0, (self.core.observation_size,), dtype=np.float32)
        super().__init__(num_envs, observation_space, spaces.Discrete(model.num_segments + 1))
        self._seed = seed
        self.rng = np.random.default_rng(seed)
        self._actions = np.zeros(num_envs, dtype=np.int64)
        self.attacks = 0
        self.penetrations = 0

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        if seed is not None:
            self._seed = int(seed)
        return [self._seed] * self.num_envs

    def reset(self) -> NDArray[np.float32]:
        self.rng = np.random.default_rng(self._seed)
        self.engine.reset(self.rng, start=stationary_starts(self.engine, self.rng,
                                                            self.num_envs))
        self.core.reset()
        self.attacks = self.penetrations = 0
        return self.core.observations()

    def action_masks(self) -> NDArray[np.bool_]:
        """Allowed actions of every fence, bool (B, N + 1) (the core's masks)."""
        return self.core.masks()

    def step_async(self, actions: NDArray[Any]) -> None:
        self._actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)

    def step_wait(self) -> VecEnvStepReturn:
        first = self.core.begin(self._actions, self.rng, strict=True)
        self.engine.step(self.engine.policy_turns(self.rng), self.rng)
        second = self.core.advance(self.rng)
        penetrated = first.penetrated | second.penetrated
        resolved = penetrated | first.detected | second.detected
        self.attacks += int(resolved.sum())
        self.penetrations += int(penetrated.sum())
        obs = self.core.observations()
        # the fence goes on: the next episode starts from this very observation
        infos: list[dict[str, Any]] = [
            {"terminal_observation": obs[i], "TimeLimit.truncated": False} if resolved[i]
            else {} for i in range(self.num_envs)]
        return obs, penetrated.astype(np.float32), resolved, infos

    def close(self) -> None:
        return None

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        rows = self._indices(indices)
        if method_name == "action_masks":  # what MaskablePPO asks for, one row per fence
            masks = self.action_masks()
            return [masks[i] for i in rows]
        result = getattr(self, method_name)(*method_args, **method_kwargs)
        return [result for _ in rows]

    def env_is_wrapped(self, wrapper_class: type[Any], indices: VecEnvIndices = None
                       ) -> list[bool]:
        return [False for _ in self._indices(indices)]


class _WholeNet(nn.Module):
    """An actor-critic net ``x -> (logits, value)`` in the place of SB3's mlp_extractor."""

    def __init__(self, net: nn.Module, num_actions: int) -> None:
        super().__init__()
        self.net = net
        self.latent_dim_pi = num_actions
        self.latent_dim_vf = 1

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits, value = self.net(x)
        return logits, value[:, None]

    def forward_actor(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)[0]

    def forward_critic(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)[1][:, None]


class SharedNetPolicy(MaskableActorCriticPolicy):
    """``MaskableActorCriticPolicy`` whose actor-critic is ``make_net()`` and nothing else.

    ``make_net`` (a keyword of ``policy_kwargs``) returns a module mapping observations (B, L)
    to ``(logits (B, N + 1), values (B,))``; SB3's action and value heads become identities.
    """

    def __init__(self, *args: Any, make_net: Callable[[], nn.Module], **kwargs: Any) -> None:
        self._make_net = make_net
        kwargs.setdefault("ortho_init", False)  # the nets keep torch's default initialisation
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        assert isinstance(self.action_space, spaces.Discrete)
        self.mlp_extractor = _WholeNet(self._make_net(), int(self.action_space.n))  # type: ignore[assignment]

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        self.action_net = nn.Identity()
        self.value_net = nn.Identity()  # type: ignore[assignment]
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1),  # type: ignore[call-arg]
                                              **self.optimizer_kwargs)


class _History(BaseCallback):
    """Per update: the success rate of its rollout's attacks, their number, the entropy; and
    the entropy coefficient's linear schedule from ``entropy_start`` to ``entropy_end``."""

    def __init__(self, venv: AttackVecEnv, updates: int, entropy_start: float,
                 entropy_end: float) -> None:
        super().__init__()
        self.venv = venv
        self.updates = updates
        self.entropy_start, self.entropy_end = entropy_start, entropy_end
        self.success: list[float] = []
        self.attacks: list[int] = []
        self.entropy: list[float] = []
        self._counts = (0, 0)

    def _read_entropy(self) -> None:
        loss = self.model.logger.name_to_value.get("train/entropy_loss")
        if loss is not None and len(self.entropy) < len(self.success):
            self.entropy.append(float(-loss))

    def _on_rollout_start(self) -> None:
        self._read_entropy()
        self._counts = (self.venv.attacks, self.venv.penetrations)

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        attacks = self.venv.attacks - self._counts[0]
        penetrations = self.venv.penetrations - self._counts[1]
        self.attacks.append(attacks)
        self.success.append(penetrations / attacks if attacks else float("nan"))
        update = len(self.success) - 1
        frac = update / max(self.updates - 1, 1)
        algo = self.model
        assert isinstance(algo, MaskablePPO)
        algo.ent_coef = self.entropy_start + frac * (self.entropy_end - self.entropy_start)

    def _on_training_end(self) -> None:
        self._read_entropy()


def make_maskable_ppo(model: FenceModel, policy: FloatArray, view: str, cfg: Any,
                      make_net: Callable[[], nn.Module]) -> tuple[MaskablePPO, AttackVecEnv]:
    """MaskablePPO on :class:`AttackVecEnv` with ``make_net()`` as its actor-critic.

    The settings ``cfg`` (an :class:`~agents.training.attacker.AttackerConfig`) map one to one
    onto MaskablePPO's: ``rollout`` steps of ``num_envs`` fences per update, ``epochs``,
    ``minibatches`` (batch size rounded up), gamma 1, ``gae_lambda``, ``clip``, ``value_coef``,
    gradient norm :data:`~agents.training.base.MAX_GRAD_NORM`, advantages normalised per
    minibatch, ``entropy_start`` (the schedule down to ``entropy_end`` is
    :func:`train_maskable`'s callback), ``seed``.
    """
    venv = AttackVecEnv(model, policy, view, cfg.num_envs, seed=cfg.seed)
    batch = cfg.num_envs * cfg.rollout
    algo = MaskablePPO(
        SharedNetPolicy, venv, learning_rate=cfg.learning_rate, n_steps=cfg.rollout,
        batch_size=-(-batch // cfg.minibatches), n_epochs=cfg.epochs, gamma=1.0,
        gae_lambda=cfg.gae_lambda, clip_range=cfg.clip, ent_coef=cfg.entropy_start,
        vf_coef=cfg.value_coef, max_grad_norm=MAX_GRAD_NORM, normalize_advantage=True,
        policy_kwargs={"make_net": make_net}, seed=cfg.seed, device="cpu", verbose=0)
    # without a logger of its own SB3 makes an empty folder /tmp/SB3-<date> on every learn()
    algo.set_logger(Logger(folder=None, output_formats=[]))
    return algo, venv


def train_maskable(model: FenceModel, policy: FloatArray, view: str, cfg: Any,
                   make_net: Callable[[], nn.Module]
                   ) -> tuple[nn.Module, list[float], list[int], list[float]]:
    """Train ``make_net()`` with MaskablePPO on :class:`AttackVecEnv` (settings ``cfg``, an
    :class:`~agents.training.attacker.AttackerConfig`).

    Returns
    -------
    net, success, attacks, entropy
        The trained net and the per-update history (the entropy is SB3's: the mean over every
        decision of the batch, those with one allowed action included).
    """
    algo, venv = make_maskable_ppo(model, policy, view, cfg, make_net)
    history = _History(venv, cfg.updates, cfg.entropy_start, cfg.entropy_end)
    algo.learn(total_timesteps=cfg.updates * cfg.num_envs * cfg.rollout, callback=history)
    wrapper = algo.policy.mlp_extractor
    assert isinstance(wrapper, _WholeNet)
    return wrapper.net, history.success, history.attacks, history.entropy
