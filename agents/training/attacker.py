"""Train the intruder agent against a fixed patrol: masked PPO, by sb3-contrib or by hand.

Two trainers (:attr:`AttackerConfig.trainer`) train the same nets on the same per-attack
returns: ``"maskable_ppo"`` (the default), sb3-contrib's ``MaskablePPO`` on a VecEnv over the
core (:mod:`agents.training.attacker_sb3`), and ``"handwritten"``, the PPO loop of this module,
kept for comparison (docs/results/adversary.md has the measurement of both).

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
view it is a plain MLP (:func:`make_network`). The hand-written loop trains only on the
decisions that had a choice; MaskablePPO trains on every decision (one with a single allowed
action has a zero policy gradient and adds only to the value loss and the batch statistics).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.training.base import MAX_GRAD_NORM  # SB3's, as every PPO here
from analytic.errors import ParameterError
from analytic.model import FenceModel, IntArray, as_policy, check_int
from fence_env.adversary import AttackCore, check_view, observation_length, stationary_starts
from fence_env.engine import FenceEngine

#: logit given to masked actions
MASKED_LOGIT = -1e9
#: the attacker's trainers (:attr:`AttackerConfig.trainer`)
ATTACKER_TRAINERS: tuple[str, ...] = ("handwritten", "maskable_ppo")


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
    #: "handwritten" (the PPO loop below) or "maskable_ppo" (sb3-contrib's MaskablePPO on
    #: :class:`~agents.training.attacker_sb3.AttackVecEnv`); see docs/adversary.md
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

    ``config.trainer`` picks the PPO: the hand-written loop of this module or sb3-contrib's
    ``MaskablePPO`` (:mod:`agents.training.attacker_sb3`); both train the same net on the same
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
    """
    import torch

    view = check_view(view)
    cfg = config or AttackerConfig()
    if cfg.trainer not in ATTACKER_TRAINERS:
        raise ParameterError("trainer", f"trainer must be one of {ATTACKER_TRAINERS}, "
                                        f"got {cfg.trainer!r}")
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

    if cfg.trainer == "maskable_ppo":
        from agents.training.attacker_sb3 import train_maskable

        net, success, attacks, entropy = train_maskable(model, policy, view, cfg, make_net)
        history = AttackerHistory(success, attacks, entropy)
    else:
        net, history = _train_handwritten(model, policy, view, cfg, make_net())
    net.eval()
    return TrainedAttacker(LearnedAttacker(net, view), history, cfg)


def _train_handwritten(model: FenceModel, policy: NDArray[np.float64], view: str,
                       cfg: AttackerConfig, net: Any) -> tuple[Any, AttackerHistory]:
    """The hand-written masked-logits PPO loop (``trainer="handwritten"``)."""
    import torch

    rng = np.random.default_rng(cfg.seed)
    b, steps = cfg.num_envs, cfg.rollout
    engine = FenceEngine(model, num_envs=b, attack_rate=0.0, defender_policy=policy)
    core = AttackCore(engine, view, None)
    engine.reset(rng, start=stationary_starts(engine, rng, b))
    core.reset()
    n_act = model.num_segments + 1
    optim = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate)
    history = AttackerHistory()

    obs_buf = np.zeros((steps, b, core.observation_size), dtype=np.float32)
    mask_buf = np.zeros((steps, b, n_act), dtype=bool)
    act_buf = np.zeros((steps, b), dtype=np.int64)
    logp_buf = np.zeros((steps, b), dtype=np.float32)
    val_buf = np.zeros((steps, b), dtype=np.float32)
    rew_buf = np.zeros((steps, b), dtype=np.float32)
    done_buf = np.zeros((steps, b), dtype=bool)

    for update in range(cfg.updates):
        frac = update / max(cfg.updates - 1, 1)
        entropy_coef = cfg.entropy_start + frac * (cfg.entropy_end - cfg.entropy_start)
        # ---- rollout
        for i in range(steps):
            obs = core.observations()
            mask = core.masks()
            with torch.no_grad():
                logits, value = net(torch.as_tensor(obs))
                logits = logits.masked_fill(~torch.as_tensor(mask), MASKED_LOGIT)
                dist = torch.distributions.Categorical(logits=logits)
                action = dist.sample()
                logp = dist.log_prob(action)
            act = action.numpy().astype(np.int64)
            first = core.begin(act, rng)
            engine.step(engine.policy_turns(rng), rng)
            second = core.advance(rng)
            pen = first.penetrated | second.penetrated
            det = first.detected | second.detected
            obs_buf[i], mask_buf[i], act_buf[i] = obs, mask, act
            logp_buf[i], val_buf[i] = logp.numpy(), value.numpy()
            rew_buf[i] = pen
            done_buf[i] = pen | det
        with torch.no_grad():
            _, last_value = net(torch.as_tensor(core.observations()))
        resolved = int(done_buf.sum())
        history.attacks.append(resolved)
        history.success.append(float(rew_buf.sum() / resolved) if resolved else float("nan"))
        # ---- GAE, gamma = 1 inside an attack's episode
        adv = np.zeros((steps, b), dtype=np.float32)
        running = np.zeros(b, dtype=np.float32)
        next_value = last_value.numpy()
        for i in reversed(range(steps)):
            nonterminal = ~done_buf[i]
            delta = rew_buf[i] + nonterminal * next_value - val_buf[i]
            running = delta + cfg.gae_lambda * nonterminal * running
            adv[i] = running
            next_value = val_buf[i]
        returns = adv + val_buf
        # ---- PPO on the decisions that had a choice
        choice = mask_buf.sum(axis=2) > 1
        idx = np.flatnonzero(choice.reshape(-1))
        if idx.size < 2:
            history.entropy.append(float("nan"))
            continue
        flat_obs = torch.as_tensor(obs_buf.reshape(-1, core.observation_size)[idx])
        flat_mask = torch.as_tensor(mask_buf.reshape(-1, n_act)[idx])
        flat_act = torch.as_tensor(act_buf.reshape(-1)[idx])
        flat_logp = torch.as_tensor(logp_buf.reshape(-1)[idx])
        flat_adv = torch.as_tensor(adv.reshape(-1)[idx])
        flat_ret = torch.as_tensor(returns.reshape(-1)[idx])
        entropies = []
        for _ in range(cfg.epochs):
            perm = torch.as_tensor(rng.permutation(idx.size))
            for chunk in torch.chunk(perm, cfg.minibatches):
                logits, value = net(flat_obs[chunk])
                logits = logits.masked_fill(~flat_mask[chunk], MASKED_LOGIT)
                dist = torch.distributions.Categorical(logits=logits)
                logp = dist.log_prob(flat_act[chunk])
                a = flat_adv[chunk]
                a = (a - a.mean()) / (a.std() + 1e-8)
                ratio = torch.exp(logp - flat_logp[chunk])
                loss_pi = -torch.min(ratio * a, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * a).mean()
                loss_v = ((value - flat_ret[chunk]) ** 2).mean()
                entropy = dist.entropy().mean()
                loss = loss_pi + cfg.value_coef * loss_v - entropy_coef * entropy
                optim.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), MAX_GRAD_NORM)
                optim.step()
                entropies.append(float(entropy.detach()))
        history.entropy.append(float(np.mean(entropies)))
    return net, history
