"""Train the intruder agent against a fixed patrol: sb3-contrib's masked PPO.

The trainer is sb3-contrib's ``MaskablePPO`` on a VecEnv over the core
(:mod:`agents.training.attacker_sb3`). A hand-written masked PPO loop was kept beside it for
comparison until the MaskablePPO path had been measured to match it; it is removed (the
comparison stays on docs/results/adversary.md, :data:`REMOVED_TRAINERS` says where to find it).

The attacker is trained on the intruder-agent env's batched core (:class:`AttackCore`, the
code :class:`~fence_env.adversary.AdversarialFenceEnv` runs with one fence) over many fences,
the robots sampling the patrol's table and starting from its long-run frequencies.

What it optimises. The measure of an attacker is its success rate, penetrations per attack
(the exact best response maximises exactly that). The env's reward, +1 per penetration and -1
per detection, summed over an episode, would instead reward attacking often: an attacker that
strikes at once at a so-so state gathers more reward than one that waits for the patrol's
weakest state. So training gives each attack its own return, 1 for a penetration and 0 for a
detection, and every decision made since the previous attack ended (the waits and the attack)
receives the return of the attack it leads to: the "episode" of an attacker's decision ends
when its attack is resolved, with no discount inside it, so waiting costs nothing. The policy
is a small network whose logits of masked actions are set to a large negative number (the
masked-logits policy), trained by PPO with GAE (gamma = 1 inside an attack's episode). For the
full view the network is shared by the sections (:func:`make_section_network`), for the blind
view it is a plain MLP (:func:`make_network`). MaskablePPO trains on every decision (one with
a single allowed action has a zero policy gradient and adds only to the value loss and the
batch statistics).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from analytic.errors import ParameterError
from analytic.model import FenceModel, IntArray, as_policy, check_int
from fence_env.adversary import check_view, observation_length
from fence_env.engine import FenceEngine

#: logit given to masked actions
MASKED_LOGIT = -1e9
#: the attacker's trainers (:attr:`AttackerConfig.trainer`): one, MaskablePPO
ATTACKER_TRAINERS: tuple[str, ...] = ("maskable_ppo",)
#: trainers that were removed, and where the last version with each one is
REMOVED_TRAINERS: dict[str, str] = {
    "handwritten": "the hand-written masked PPO loop was removed (commit 91b7afb of main still "
                   "has it; its comparison with MaskablePPO is on docs/results/adversary.md); "
                   "use trainer='maskable_ppo'",
}


@dataclass
class AttackerConfig:
    """Hyper-parameters of :func:`train_attacker` (defaults: a short run on 2 CPU cores)."""

    updates: int = 40
    num_envs: int = 128
    rollout: int = 64
    epochs: int = 2
    minibatches: int = 2
    learning_rate: float = 3e-3
    gae_lambda: float = 0.95
    clip: float = 0.2
    entropy_start: float = 0.02
    entropy_end: float = 0.0
    value_coef: float = 0.5
    hidden: int = 64
    seed: int = 0
    #: "maskable_ppo", the one trainer (sb3-contrib's MaskablePPO on
    #: :class:`~agents.training.attacker_sb3.AttackVecEnv`); kept as a field so that configs
    #: and exploitability.json files that name it still read; see docs/adversary.md
    trainer: str = "maskable_ppo"

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class AttackerHistory:
    """Per update: success rate of the attacks resolved in its rollout, attacks, entropy."""

    success: list[float] = field(default_factory=list)
    attacks: list[int] = field(default_factory=list)
    entropy: list[float] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class LearnedAttacker:
    """A trained attacker network acting through the intruder agent's action space.

    Parameters
    ----------
    net : torch.nn.Module
        Maps observations (B, L) to ``(logits (B, N + 1), values (B,))``.
    view : {"full", "blind"}
    deterministic : bool
        Take the most probable allowed action (the default for measurement) instead of sampling.
    """

    def __init__(self, net: Any, view: str, deterministic: bool = True,
                 name: str = "learned_attacker") -> None:
        self.net = net
        self.view = check_view(view)
        self.deterministic = deterministic
        self.name = name

    def act(self, observation: NDArray[np.float32], mask: NDArray[np.bool_],
            rng: np.random.Generator) -> IntArray:
        import torch

        with torch.no_grad():
            logits, _ = self.net(torch.as_tensor(observation))
            logits = logits.masked_fill(~torch.as_tensor(mask), MASKED_LOGIT)
            if self.deterministic:
                return logits.argmax(dim=1).numpy().astype(np.int64)
            probs = torch.softmax(logits, dim=1).numpy().astype(np.float64)
        u = rng.random((probs.shape[0], 1))
        return (np.cumsum(probs, axis=1) < u).sum(axis=1).clip(0, probs.shape[1] - 1)


def make_network(obs_size: int, num_actions: int, hidden: int) -> Any:
    """A small actor-critic MLP over the whole observation (torch): the blind view's net."""
    import torch
    from torch import nn

    class ActorCritic(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.body = nn.Sequential(nn.Linear(obs_size, hidden), nn.Tanh(),
                                      nn.Linear(hidden, hidden), nn.Tanh())
            self.policy = nn.Linear(hidden, num_actions)
            self.value = nn.Linear(hidden, 1)

        def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            z = self.body(x)
            return self.policy(z), self.value(z).squeeze(-1)

    return ActorCritic()


def make_section_network(num_robots: int, robot_obs: int, d: int, hidden: int) -> Any:
    """The full view's actor-critic: one small net shared by the sections (torch).

    The full-view observation is k robot states and a flag. The logits of the d segments of
    section r come from robot r's state alone, through a net shared by all sections (whether a
    segment is worth attacking depends only on its own robot); the logit of waiting and the
    value come from every robot's features. Sharing makes the k sections one learning problem.
    """
    import torch
    from torch import nn

    class SectionActorCritic(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.k, self.size = num_robots, robot_obs
            self.encoder = nn.Sequential(nn.Linear(robot_obs + 1, hidden), nn.Tanh(),
                                         nn.Linear(hidden, hidden), nn.Tanh())
            self.segments = nn.Linear(hidden, d)
            self.wait = nn.Linear(hidden, 1)
            self.value = nn.Sequential(nn.Linear(hidden, hidden), nn.Tanh(),
                                       nn.Linear(hidden, 1))

        def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            flag = x[:, -1:]
            robots = x[:, :-1].reshape(-1, self.k, self.size)
            z = self.encoder(torch.cat([robots, flag[:, None, :].expand(-1, self.k, 1)], -1))
            segment_logits = self.segments(z).reshape(x.shape[0], -1)  # (B, k d)
            pooled = z.mean(dim=1)
            wait_logit = self.wait(pooled)
            return torch.cat([wait_logit, segment_logits], 1), self.value(pooled).squeeze(-1)

    return SectionActorCritic()


@dataclass
class TrainedAttacker:
    """The result of :func:`train_attacker`."""

    attacker: LearnedAttacker
    history: AttackerHistory
    config: AttackerConfig


def train_attacker(model: FenceModel, straight: ArrayLike, view: str,
                   config: AttackerConfig | None = None) -> TrainedAttacker:
    """Train an attacker with ``view`` against robots following the table ``straight``.

    The PPO is sb3-contrib's ``MaskablePPO`` (:mod:`agents.training.attacker_sb3`) on the
    per-attack returns.

    Parameters
    ----------
    model : FenceModel
    straight : float or array_like, shape (d, 2)
    view : {"full", "blind"}
    config : AttackerConfig, optional

    Returns
    -------
    TrainedAttacker

    Raises
    ------
    ParameterError
        ``trainer``: not ``"maskable_ppo"`` (``"handwritten"`` names the version that had it).
    """
    import torch

    view = check_view(view)
    cfg = config or AttackerConfig()
    check_trainer(cfg.trainer)
    # The nets are tiny: one thread is faster, and on a busy machine several threads that
    # spin-wait for each other are many times slower.
    torch.set_num_threads(1)
    for name in ("updates", "num_envs", "rollout", "epochs", "minibatches", "hidden"):
        check_int(name, getattr(cfg, name))
    policy = as_policy(straight, model.section_length)
    torch.manual_seed(cfg.seed)
    n_act = model.num_segments + 1
    robot_obs = FenceEngine(model, num_envs=1).observation_size

    def make_net() -> Any:
        if view == "full":
            return make_section_network(model.num_robots, robot_obs, model.section_length,
                                        cfg.hidden)
        return make_network(observation_length(view, model.num_robots, robot_obs,
                                               model.penetration_time), n_act, cfg.hidden)

    from agents.training.attacker_sb3 import train_maskable

    net, success, attacks, entropy = train_maskable(model, policy, view, cfg, make_net)
    net.eval()
    return TrainedAttacker(LearnedAttacker(net, view), AttackerHistory(success, attacks, entropy),
                           cfg)


def check_trainer(trainer: object) -> str:
    """``trainer`` if it is one of :data:`ATTACKER_TRAINERS`, else a ParameterError naming it
    (a removed trainer with the version that had it, :data:`REMOVED_TRAINERS`)."""
    if isinstance(trainer, str) and trainer in ATTACKER_TRAINERS:
        return trainer
    if isinstance(trainer, str) and trainer in REMOVED_TRAINERS:
        raise ParameterError("trainer", f"trainer={trainer!r}: {REMOVED_TRAINERS[trainer]}")
    raise ParameterError("trainer", f"trainer must be one of {ATTACKER_TRAINERS}, "
                                    f"got {trainer!r}")
