"""IPPO and MAPPO for the patrol team, on TorchRL's multi-agent PPO components.

The rollouts come from the vectorised engine (:class:`fence_env.engine.FenceEngine`, ``B``
fences of ``k`` robots stepped together); the networks, the advantage estimator and the loss are
TorchRL's: :class:`torchrl.modules.MultiAgentMLP` for the actor and the critic,
:class:`torchrl.objectives.value.GAE` and :class:`torchrl.objectives.ClipPPOLoss`, keyed by the
group ``"robot"`` exactly as TorchRL's multi-agent PPO tutorial keys its group ``"agents"``.

* ``algorithm="ippo"``: every robot's critic sees its own observation;
* ``algorithm="mappo"``: one centralised critic sees every robot's observation;
* ``policy_sharing="shared"``: one actor network for all robots (``share_params=True``);
  ``"per-robot"``: one actor per robot.

The observation of a robot is its own state (``observe="own"``: one-hot position, heading and
turn phase, padded to the longest territory, plus the robot's index where territories differ),
or every robot's state (``observe="team"``). A stochastic policy over two actions on such
observations *is* a table, so after training the policy is read off exactly: one ``(d_r, 2)``
straight-probability table per robot (own observations), or a joint-state table (team
observations), and scored by the exact engine.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np

from agents.base import TURN
from agents.runs import (
    ACTOR,
    CRITIC,
    MARL_CHECKPOINT,
    TENSORBOARD,
    RunLifecycle,
    env_name,
    run_config,
    run_metrics,
)
from agents.training.base import DEFAULT_SUB_ENVIRONMENTS, TrainResult, fence_of
from agents.training.settings import Args
from analytic.errors import ParameterError
from analytic.model import FenceModel, FloatArray, IntArray, flat_state, state_parts, turn_axis
from fence_env.engine import FenceEngine
from fence_env.intruders import INTRUDER_REGISTRY, JointKnowledge

Algorithm = Literal["ippo", "mappo"]
ALGORITHMS: tuple[str, ...] = ("ippo", "mappo")
POLICY_SHARING: tuple[str, ...] = ("shared", "per-robot")
OBSERVE: tuple[str, ...] = ("own", "team")
EPISODES: tuple[str, ...] = ("arrivals", "strike")
GROUP = "robot"
#: train.py's defaults (agents.training.settings.Args), where MarlArgs shares a setting with it
_TRAIN_DEFAULTS: dict[str, Any] = {field.name: field.default
                                   for field in dataclasses.fields(Args)}


@dataclass(frozen=True)
class MarlArgs:
    """Settings of one IPPO / MAPPO run (robot-steps count every robot's step)."""

    algorithm: str = "mappo"
    policy_sharing: str = "shared"
    observe: str = "own"
    intruder: str = "full_knowledge"
    total_steps: int = 1_000_000
    num_fences: int = 32
    rollout_steps: int = 64
    epochs: int = 4
    minibatches: int = 4
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    ent_coef: float = 0.01
    hidden_size: int = 64
    num_layers: int = 2
    init_straight: float = 0.95
    #: the actor's head: "softmax" (never exactly 0 or 1) or "certain" (the softmax
    #: straight-probability stretched by agents.learned.certain_straight, reaching 0 and 1)
    policy_head: str = "softmax"
    #: the certain head's threshold: train.py's default (``--certainty``, the one settings home)
    certainty: float = _TRAIN_DEFAULTS["certainty"]
    #: advantages normalised per minibatch (as SB3's PPO does)
    normalize_advantage: bool = True
    #: the learning rate falls linearly to 0 over the run's iterations (as train.py's SB3 runs)
    anneal_lr: bool = True
    attack_rate: float = 0.5
    max_cycles: int = 512
    seed: int = 0
    #: "arrivals" (continuing episodes, intruders arriving at ``attack_rate``) or "strike"
    #: (:class:`_Strikes`: team observations against the timed intruder only)
    episodes: str = "arrivals"
    #: the strike starts' softmin temperature over the joint states' strong values
    strike_temperature: float = 0.05

    def __post_init__(self) -> None:
        if self.episodes not in EPISODES:
            raise ParameterError("episodes", f"episodes must be one of {EPISODES}, "
                                             f"got {self.episodes!r}")
        if self.episodes == "strike" and (self.observe != "team"
                                          or TEAM_INTRUDERS.get(self.intruder) != "strong"):
            raise ParameterError("episodes", (
                f"strike episodes need team observations against the timed intruder, got "
                f"observe={self.observe!r}, intruder={self.intruder!r}"))
        if not math.isfinite(self.strike_temperature) or self.strike_temperature < 0:
            raise ParameterError("strike_temperature", f"strike_temperature must be a finite "
                                                       f"number >= 0, got "
                                                       f"{self.strike_temperature!r}")
        for name, allowed in (("algorithm", ALGORITHMS), ("policy_sharing", POLICY_SHARING),
                              ("observe", OBSERVE)):
            if getattr(self, name) not in allowed:
                raise ParameterError(name, f"{name} must be one of {allowed}, "
                                           f"got {getattr(self, name)!r}")
        for name in ("total_steps", "num_fences", "rollout_steps", "epochs", "minibatches",
                     "hidden_size", "num_layers", "max_cycles"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ParameterError(name, f"{name} must be an integer >= 1, got {value!r}")
        for name, low, high in (("learning_rate", 0.0, 1.0), ("gamma", 0.0, 1.0),
                                ("gae_lambda", 0.0, 1.0), ("clip_epsilon", 0.0, 1.0),
                                ("attack_rate", 0.0, 1.0)):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not low <= float(value) <= high \
                    or (name == "learning_rate" and value == 0):
                raise ParameterError(name, f"{name} must be in [{low}, {high}], got {value!r}")
        from agents.learned import check_policy_head

        check_policy_head(self.policy_head, self.certainty)
        if not 0.0 < self.init_straight < 1.0:
            raise ParameterError("init_straight", f"init_straight must be in (0, 1), "
                                                  f"got {self.init_straight!r}")
        if not math.isfinite(self.ent_coef) or self.ent_coef < 0:
            raise ParameterError("ent_coef", f"ent_coef must be >= 0, got {self.ent_coef!r}")


# ----------------------------------------------------------------------------- observations
class TeamObservations:
    """Observation vectors of every robot for joint states (pure lookups, built once).

    Parameters
    ----------
    model : FenceModel
    observe : {"own", "team"}

    Attributes
    ----------
    size : int
        Length of one robot's observation vector.
    """

    def __init__(self, model: FenceModel, observe: str) -> None:
        self.model = model
        self.observe = observe
        self.lengths = _territory_lengths(model)
        self.width = turn_axis(model.tau)
        self.longest = max(self.lengths)
        k = model.num_robots
        # Robots with territories of different lengths (or any team view) need to know who
        # they are: a shared network must not confuse robot 0's position 3 with robot 1's.
        self.with_index = k > 1 and (len(set(self.lengths)) > 1 or observe == "team")
        own = self.longest + 2 + self.width
        self.own_size = own
        self.size = (own * k if observe == "team" else own) + (k if self.with_index else 0)

    def own_codes(self, flat: IntArray) -> np.ndarray:
        """One-hot own states, ``(..., own_size)`` for flat states ``(...)``."""
        pos, h, c = state_parts(flat, self.model.tau)
        out = np.zeros((*flat.shape, self.own_size), dtype=np.float32)
        np.put_along_axis(out, pos[..., None], 1.0, axis=-1)
        np.put_along_axis(out, (self.longest + h)[..., None], 1.0, axis=-1)
        np.put_along_axis(out, (self.longest + 2 + c)[..., None], 1.0, axis=-1)
        return out

    def __call__(self, states: IntArray) -> np.ndarray:
        """Observations for joint flat states ``(B, k)``: shape ``(B, k, size)``."""
        b, k = states.shape
        own = self.own_codes(states)  # (B, k, own)
        if self.observe == "team":
            body = np.broadcast_to(own.reshape(b, 1, k * self.own_size), (b, k, k * self.own_size))
        else:
            body = own
        if not self.with_index:
            return np.ascontiguousarray(body)
        index = np.broadcast_to(np.eye(k, dtype=np.float32), (b, k, k))
        return np.concatenate([body, index], axis=-1)


def _territory_lengths(model: FenceModel) -> tuple[int, ...]:
    lengths = getattr(model, "territory_lengths", None)
    if lengths is not None:
        return tuple(int(x) for x in lengths)
    return (model.section_length,) * model.num_robots


# ----------------------------------------------------------------------------- networks
def build_modules(args: MarlArgs, model: FenceModel, obs_size: int) -> tuple[Any, Any]:
    """The actor (a ``ProbabilisticActor`` over a categorical) and the critic, TorchRL style."""
    import torch
    from tensordict.nn import TensorDictModule
    from torch.distributions import Categorical
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor

    k = model.num_robots
    actor_net = MultiAgentMLP(
        n_agent_inputs=obs_size, n_agent_outputs=2, n_agents=k, centralized=False,
        share_params=args.policy_sharing == "shared", depth=args.num_layers,
        num_cells=args.hidden_size, activation_class=torch.nn.Tanh)
    straight = args.init_straight
    network: Any = actor_net
    if args.policy_head == "certain":  # the executed probability starts at init_straight
        straight = args.certainty + straight * (1.0 - 2.0 * args.certainty)
        network = torch.nn.Sequential(actor_net, certain_logits(args.certainty))
    _start_as_constant(actor_net, straight)
    actor = ProbabilisticActor(
        TensorDictModule(network, in_keys=[(GROUP, "observation")],
                         out_keys=[(GROUP, "logits")]),
        in_keys={"logits": (GROUP, "logits")}, out_keys=[(GROUP, "action")],
        distribution_class=Categorical, return_log_prob=True,
        log_prob_key=(GROUP, "action_log_prob"))
    critic_net = MultiAgentMLP(
        n_agent_inputs=obs_size, n_agent_outputs=1, n_agents=k,
        centralized=args.algorithm == "mappo", share_params=True, depth=args.num_layers,
        num_cells=args.hidden_size, activation_class=torch.nn.Tanh)
    critic = TensorDictModule(critic_net, in_keys=[(GROUP, "observation")],
                              out_keys=[(GROUP, "state_value")])
    return actor, critic


def certain_logits(certainty: float) -> Any:
    """A module mapping the actor's logits to those of the certain head (torch).

    Output ``(log q, log(1 - q))`` with q = :func:`agents.learned.certain_straight` of the
    softmax straight-probability, and a large finite negative log for a probability of exactly
    0 (PPO's ratio is then 0, not NaN; its gradient is 0 where q is clipped). The categorical
    of these logits is the policy the sampler draws from, the loss scores and the read-off
    tables describe.
    """
    import torch

    from agents.learned import certain_straight

    class CertainLogits(torch.nn.Module):
        def __init__(self, threshold: float) -> None:
            super().__init__()
            self.threshold = threshold

        def forward(self, logits: torch.Tensor) -> torch.Tensor:
            q = certain_straight(torch.sigmoid(logits[..., 0] - logits[..., 1]), self.threshold)
            columns = []
            for prob in (q, 1.0 - q):
                positive = prob > 0.0
                safe = torch.where(positive, prob, torch.ones_like(prob))
                columns.append(torch.where(positive, torch.log(safe),
                                           torch.full_like(prob, _LOG_ZERO)))
            return torch.stack(columns, dim=-1)

    return CertainLogits(certainty)


#: the certain head's log of a probability of exactly 0 (exp of it is 0 in float32)
_LOG_ZERO = -1e30


def _start_as_constant(actor_net: Any, straight: float) -> None:
    """Zero the actor's output layer, bias logit(straight) on "straight": the constant patrol.

    The hidden layers keep their random initialisation, so every state still has a gradient.
    MultiAgentMLP keeps its layers' weights in a parameter table (one row per robot when not
    shared); the output layer is the one with two outputs.
    """
    import torch

    named = dict(actor_net.named_parameters())
    outputs = [name for name, value in named.items()
               if name.endswith(".weight") and value.shape[-2] == 2]
    if len(outputs) != 1:
        raise RuntimeError(f"cannot find the actor's output layer among {sorted(named)}")
    bias = named[outputs[0][: -len("weight")] + "bias"]
    with torch.no_grad():
        named[outputs[0]].zero_()
        bias.zero_()
        bias[..., 0] = math.log(straight / (1.0 - straight))


# ----------------------------------------------------------------------------- read-off
def straight_probabilities(actor: Any, observations: np.ndarray) -> np.ndarray:
    """Probability of "straight" (action 0) per robot for observations ``(M, k, size)``."""
    import torch
    from tensordict import TensorDict

    obs = torch.as_tensor(observations, dtype=torch.float32)
    td = TensorDict({(GROUP, "observation"): obs}, batch_size=[obs.shape[0]])
    with torch.no_grad():
        logits = actor.module[0](td)[(GROUP, "logits")]
    probs = torch.softmax(logits, dim=-1)[..., 0]
    return probs.double().numpy()


def read_tables(actor: Any, observations: TeamObservations) -> list[FloatArray]:
    """Own observations: each robot's table ``(d_r, 2)`` of straight-probabilities, exact."""
    if observations.observe != "own":
        raise ValueError("read_tables needs own observations; use read_joint_table for team")
    k, width = observations.model.num_robots, observations.width
    tables: list[FloatArray] = []
    for r, length in enumerate(observations.lengths):
        pos, h = np.meshgrid(np.arange(length), np.arange(2), indexing="ij")
        flat = flat_state(pos, h, 0, width).reshape(-1)
        joint = np.zeros((flat.size, k), dtype=np.int64)
        joint[:, r] = flat
        probs = straight_probabilities(actor, observations(joint))[:, r]
        tables.append(np.clip(probs.reshape(length, 2), 0.0, 1.0))
    return tables


def read_joint_table(actor: Any, observations: TeamObservations,
                     joint_states: IntArray) -> FloatArray:
    """Team observations: the straight-probability of every robot in each joint state.

    Parameters
    ----------
    joint_states : int array, shape (M, k)
        Flat joint states to read (for example every reachable one).

    Returns
    -------
    ndarray, float64, shape (M, k)
    """
    return np.clip(straight_probabilities(actor, observations(joint_states)), 0.0, 1.0)


# ----------------------------------------------------------------------------- training
@dataclass
class MarlUpdate:
    """What one PPO iteration reports (``on_update``)."""

    iteration: int
    steps: int
    mean_reward: float
    tables: list[FloatArray] | None
    actor: Any = None
    observations: TeamObservations | None = None
    #: the critic and Adam after this iteration (what a checkpoint saves beside the actor)
    critic: Any = None
    optimiser: Any = None


@dataclass
class MarlResult:
    """The trained networks, their optimiser and the read-off tables (own observations)."""

    args: MarlArgs
    actor: Any
    critic: Any
    observations: TeamObservations
    tables: list[FloatArray] | None
    history: list[MarlUpdate]
    optimiser: Any = None
    iterations: int = 0


@dataclass
class MarlStart:
    """Where a resumed run continues: the networks' and Adam's states, iterations done."""

    actor_state: dict[str, Any]
    critic_state: dict[str, Any]
    optimiser_state: dict[str, Any] | None
    iterations_done: int
    #: the training curve up to the checkpoint (``metrics.json``'s points)
    history: list[dict[str, Any]] = dataclasses.field(default_factory=list)


def train_marl(args: MarlArgs, model: FenceModel,
               on_update: Callable[[MarlUpdate], None] | None = None,
               engine_factory: Callable[[FenceModel, int, str, float], FenceEngine] | None = None,
               start: MarlStart | None = None) -> MarlResult:
    """Train the team with IPPO or MAPPO; returns the networks and the read-off tables.

    ``start`` continues a stopped run (:class:`MarlStart`): its iterations count towards
    ``args.total_steps`` and the sampler gets a fresh stream seeded by the steps done.
    """
    import torch

    threads = torch.get_num_threads()
    # The networks are tiny: one thread beats several (which contend with the sampler).
    torch.set_num_threads(1)
    try:
        return _train(args, model, on_update, engine_factory, start)
    finally:
        torch.set_num_threads(threads)


def _train(args: MarlArgs, model: FenceModel, on_update: Callable[[MarlUpdate], None] | None,
           engine_factory: Callable[[FenceModel, int, str, float], FenceEngine] | None,
           start: MarlStart | None = None) -> MarlResult:
    import torch
    from tensordict import TensorDict
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    k, b, horizon = model.num_robots, args.num_fences, args.rollout_steps
    done_before = start.iterations_done if start is not None else 0
    stream = args.seed + done_before * b * k * horizon  # a resumed part: a fresh stream
    torch.manual_seed(stream)
    rng = np.random.default_rng(stream)
    observe = TeamObservations(model, args.observe)
    actor, critic = build_modules(args, model, observe.size)
    if start is not None:
        actor.load_state_dict(start.actor_state)
        critic.load_state_dict(start.critic_state)
    loss = ClipPPOLoss(actor_network=actor, critic_network=critic,
                       clip_epsilon=args.clip_epsilon, entropy_coeff=args.ent_coef,
                       normalize_advantage=args.normalize_advantage)
    loss.set_keys(reward=(GROUP, "reward"), action=(GROUP, "action"),
                  sample_log_prob=(GROUP, "action_log_prob"),
                  value=(GROUP, "state_value"), done=(GROUP, "done"),
                  terminated=(GROUP, "terminated"))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=args.gamma, lmbda=args.gae_lambda)
    optimiser = torch.optim.Adam(loss.parameters(), lr=args.learning_rate, foreach=True)
    if start is not None and start.optimiser_state is not None:
        optimiser.load_state_dict(start.optimiser_state)

    # Own observations under the shared uniform: the team draws as the model couples it. A
    # team-observing (joint) policy draws independently given the joint state (docs/model.md).
    coordinated = args.observe == "own" and model.coupling == "coordinated"
    make = engine_factory or _default_engine
    striking = args.episodes == "strike"
    engine = make(model, b, args.intruder, 0.0 if striking else args.attack_rate)
    engine.reset(rng)
    elapsed = 0
    iterations = max(1, args.total_steps // (b * k * horizon))
    history: list[MarlUpdate] = []
    joint = _JointStates.of(model) if args.observe == "team" else None
    actor_net, critic_net = direct_network(actor.module[0].module), direct_network(critic.module)
    # Own observations: a robot's observation is a function of its own state, so the actor's
    # probabilities for the whole rollout are one table (k, S, 2) read off once per update.
    policy: _OwnPolicy | _JointPolicy = _OwnPolicy(actor_net, observe) if joint is None \
        else _JointPolicy(actor_net, observe, joint)
    strikes = _Strikes(engine, joint, args.strike_temperature) \
        if striking and joint is not None else None
    tables = _bind_intruder(engine, actor, observe, joint, policy, strikes)
    if strikes is not None:
        if model.penetration_time < 2:
            raise ParameterError("episodes", "strike episodes need a penetration time >= 2 "
                                             "(a decision between two checks)")
        strikes.start(np.arange(b), rng)
    fused = _FusedUpdate.of(args, observe, actor, critic, list(loss.parameters()), optimiser,
                            loss)
    for iteration in range(done_before, iterations):
        states = np.zeros((b, horizon, k), dtype=np.int64)
        next_states = np.zeros_like(states)
        actions = np.zeros((b, horizon, k), dtype=np.int64)
        log_probs = np.zeros((b, horizon, k), dtype=np.float32)
        rewards = np.zeros((b, horizon, k, 1), dtype=np.float32)
        done = np.zeros((b, horizon, 1), dtype=bool)
        terminated = np.zeros((b, horizon, 1), dtype=bool)
        chosen = np.zeros((b, horizon, k))  # the probability of each action taken
        current = engine.state.copy()
        for step in range(horizon):
            states[:, step] = current
            probs = policy.probs(current)
            # The team draws as the model couples it: one uniform per fence ("coordinated",
            # robot r turns iff u >= p_r) or one per robot, so the exact score of the read-off
            # tables describes the patrol that was sampled. (Under the shared uniform the
            # marginal log-probabilities below are an approximation of the joint one.)
            shape = (b, 1) if coordinated else (b, k)
            action = (rng.random(shape) >= probs[..., 0]).astype(np.int64)
            actions[:, step] = action
            chosen[:, step] = np.where(action == 0, probs[..., 0], probs[..., 1])
            result = engine.step(action == TURN, rng)
            if strikes is not None:  # the strike's outcome ends the episode
                next_states[:, step] = engine.state
                detected, over = strikes.after_move(rng)
                rewards[:, step, :, 0] = detected[:, None]
                done[:, step, 0] = terminated[:, step, 0] = over
                if over.any():
                    strikes.start(np.flatnonzero(over), rng)
                current = engine.state.copy()
                continue
            rewards[:, step, :, 0] = np.asarray(result.rewards, dtype=np.float32)
            elapsed += 1
            next_states[:, step] = engine.state
            if elapsed >= args.max_cycles:  # truncated, not terminated: bootstrap the value
                done[:, step] = True
                engine.reset(rng)
                elapsed = 0
            current = engine.state.copy()
        log_probs[:] = np.log(np.maximum(chosen, 1e-30))
        t = torch.as_tensor
        done_agents = np.broadcast_to(done[..., None], (b, horizon, k, 1)).copy()
        data = TensorDict({
            (GROUP, "action"): t(actions),
            (GROUP, "action_log_prob"): t(log_probs),
            ("next", GROUP, "reward"): t(rewards),
            ("next", GROUP, "done"): t(done_agents),
            ("next", GROUP, "terminated"): t(np.broadcast_to(
                terminated[..., None], (b, horizon, k, 1)).copy()),
            ("next", "done"): t(done.copy()),
            ("next", "terminated"): t(terminated),
        }, batch_size=[b, horizon])
        distinct = fused.distinct(states, next_states) if fused is not None else None
        if fused is not None:  # the critic once per distinct joint state, then the same GAE
            fused.estimate(data, states, next_states, distinct)
        else:
            data.set((GROUP, "observation"), t(observe(states.reshape(-1, k)).reshape(
                b, horizon, k, observe.size)))
            data.set(("next", GROUP, "observation"), t(observe(
                next_states.reshape(-1, k)).reshape(b, horizon, k, observe.size)))
            with torch.no_grad():
                loss.value_estimator(data, params=loss.critic_network_params,
                                     target_params=loss.target_critic_network_params)
        if args.anneal_lr:  # from the full rate at the first iteration towards 0 at the end
            for group in optimiser.param_groups:
                group["lr"] = args.learning_rate * (1.0 - iteration / iterations)
        size = b * horizon
        minibatch = max(1, size // args.minibatches)
        generator = torch.Generator().manual_seed(args.seed * 100_003 + iteration)
        if fused is not None:  # the same epochs and minibatches in one compiled call
            orders = [torch.randperm(size, generator=generator) for _ in range(args.epochs)]
            fused.update(states.reshape(-1, k), actions.reshape(-1, k),
                         log_probs.reshape(-1, k), data, orders, minibatch, distinct)
        else:
            rollout = _Rollout.of(args, observe, states.reshape(-1, k), data)
            params = list(loss.parameters())
            for _ in range(args.epochs):
                order = torch.randperm(size, generator=generator)
                for first in range(0, size, minibatch):
                    parts = ppo_loss_parts(args, actor_net, critic_net,
                                           rollout.select(order[first:first + minibatch]))
                    total = parts["loss_objective"] + parts["loss_critic"] \
                        + parts["loss_entropy"]
                    optimiser.zero_grad()
                    total.backward()
                    torch.nn.utils.clip_grad_norm_(params, 0.5, foreach=True)
                    optimiser.step()
        policy.refresh()
        tables = _bind_intruder(engine, actor, observe, joint, policy, strikes)
        update = MarlUpdate(iteration=iteration + 1,
                            steps=(iteration + 1) * b * k * horizon,
                            mean_reward=float(rewards.mean()),
                            tables=tables if args.observe == "own" else None,
                            actor=actor, observations=observe, critic=critic,
                            optimiser=optimiser)
        history.append(update)
        if on_update is not None:
            on_update(update)
    return MarlResult(args=args, actor=actor, critic=critic, observations=observe,
                      tables=tables if args.observe == "own" else None, history=history,
                      optimiser=optimiser, iterations=max(iterations, done_before))


def direct_network(network: Any) -> Any:
    """The same function as ``network`` without TorchRL's per-call parameter swapping.

    A :class:`~torchrl.modules.MultiAgentMLP` with shared parameters runs its MLP inside
    ``params.to_module(...)`` on every call, a fixed cost larger than the network's own work
    here. For one whose layers are Linear and Tanh this returns a closure computing the same
    layers with :func:`torch.nn.functional.linear` on the same parameter tensors (so the
    gradients reach the optimiser's parameters); a ``Sequential`` of such a network and other
    modules keeps the others. Anything else (per-robot parameters: TorchRL's vmap) is
    returned unchanged.
    """
    import torch
    from torchrl.modules import MultiAgentMLP

    if isinstance(network, torch.nn.Sequential) and len(network) > 1:
        first, rest = direct_network(network[0]), list(network)[1:]

        def chained(x: Any) -> Any:
            out = first(x)
            for module in rest:
                out = module(out)
            return out

        return chained
    if not isinstance(network, MultiAgentMLP) or not network.share_params:
        return network
    layers: list[tuple[str, Any]] = []
    for name, module in network._empty_net.named_children():
        if isinstance(module, torch.nn.Linear):
            weights = (network.params[name, "weight"], network.params[name, "bias"])
            layers.append(("linear", weights))
        elif isinstance(module, torch.nn.Tanh):
            layers.append(("tanh", None))
        else:
            return network
    k, centralized = network.n_agents, network.centralized

    def forward(x: Any) -> Any:
        out = x.reshape(*x.shape[:-2], x.shape[-2] * x.shape[-1]) if centralized else x
        for kind, pair in layers:
            out = torch.tanh(out) if kind == "tanh" else \
                torch.nn.functional.linear(out, pair[0], pair[1])
        if centralized:  # every robot gets the one output, as MultiAgentMLP expands it
            out = out.unsqueeze(-2).expand(*out.shape[:-1], k, out.shape[-1])
        return out

    return forward


class _OwnPolicy:
    """The actor's action probabilities for every own state of every robot, ``(k, S, 2)``.

    With own observations robot r's observation depends only on its own flat state
    (``S = longest x 2 x width`` of them), so one network pass over ``(S, k, size)`` gives
    every probability the rollout draws from; :meth:`refresh` after each update.
    """

    def __init__(self, network: Any, observe: TeamObservations) -> None:
        self.network = network
        self.observe = observe
        k = observe.model.num_robots
        count = observe.longest * 2 * observe.width
        self.inputs = own_basis(observe)
        self.robots = np.arange(k)[None, :]
        self.count = count
        self.table = np.zeros((k, count, 2))
        self.refresh()

    def refresh(self) -> None:
        """Read the probabilities off the network again (its weights changed)."""
        self.table = _network_probs(self.network, self.inputs).transpose(1, 0, 2)

    def probs(self, states: IntArray) -> FloatArray:
        """Probabilities ``(b, k, 2)`` of the robots' actions in flat joint states ``(b, k)``."""
        return self.table[self.robots, states]

    def tables(self) -> list[FloatArray]:
        """Each robot's ``(d_r, 2)`` straight-probabilities (turn phase 0), as
        :func:`read_tables` reads them."""
        width = self.observe.width
        out: list[FloatArray] = []
        for r, length in enumerate(self.observe.lengths):
            flat = (np.arange(2 * length) * width)
            out.append(np.clip(self.table[r, flat, 0].reshape(length, 2), 0.0, 1.0))
        return out


class _JointPolicy:
    """Team observations: the actor's probabilities in every reachable joint state, looked up
    by the joint state's code (the network runs only on joint states outside that set)."""

    def __init__(self, network: Any, observe: TeamObservations, joint: _JointStates) -> None:
        self.network = network
        self.observe = observe
        self.base = observe.longest * 2 * observe.width
        codes = self._codes(joint.flat)
        self.order = np.argsort(codes, kind="stable")
        self.sorted = codes[self.order]
        self.inputs = observe(joint.flat)
        self.table = np.zeros((joint.flat.shape[0], observe.model.num_robots, 2))
        self.refresh()

    def _codes(self, states: IntArray) -> IntArray:
        return states @ (self.base ** np.arange(states.shape[1], dtype=np.int64))

    def refresh(self) -> None:
        """Read the probabilities off the network again (its weights changed)."""
        self.table = _network_probs(self.network, self.inputs)

    def probs(self, states: IntArray) -> FloatArray:
        """Probabilities ``(b, k, 2)`` of the robots' actions in flat joint states ``(b, k)``."""
        codes = self._codes(states)
        where = np.minimum(np.searchsorted(self.sorted, codes), self.sorted.size - 1)
        found = self.sorted[where] == codes
        out = self.table[self.order[where]]
        if not found.all():
            out[~found] = _network_probs(self.network, self.observe(states[~found]))
        return out

    def straight(self) -> FloatArray:
        """The straight-probability of every robot in each reachable joint state ``(n, k)``,
        as :func:`read_joint_table` reads it."""
        return np.clip(self.table[..., 0], 0.0, 1.0)


def own_basis(observe: TeamObservations) -> np.ndarray:
    """Observations ``(S, k, size)``: row s holds every robot's observation of own state s
    (own observations only; every flat own state is below ``S = longest x 2 x width``)."""
    k = observe.model.num_robots
    count = observe.longest * 2 * observe.width
    return observe(np.repeat(np.arange(count, dtype=np.int64)[:, None], k, axis=1))


def _network_probs(network: Any, observations: np.ndarray) -> FloatArray:
    """Softmax of a logits network on observations ``(..., k, size)``, float64."""
    import torch

    with torch.no_grad():
        logits = network(torch.as_tensor(observations, dtype=torch.float32))
    return torch.softmax(logits, dim=-1).numpy().astype(np.float64)


@dataclass
class LossBatch:
    """One minibatch for :func:`ppo_loss_parts`, with each network's inputs aggregated.

    A network is evaluated once per row of its ``*_rows`` ``(R, k, size)`` and sample i's
    robot r reads row ``*_index[i, r]``, column r: the distinct observations of the minibatch
    instead of one pass per sample (the loss and its gradient are the same sums).
    """

    actor_rows: Any
    actor_index: Any
    critic_rows: Any
    critic_index: Any
    action: Any
    log_prob: Any
    advantage: Any
    value_target: Any


@dataclass
class _Rollout:
    """A rollout flattened to samples, with the distinct observations each network needs."""

    observe: TeamObservations
    states: Any  # (n, k) flat own states, long
    joint_rows: Any  # (U, k, size) observations of the distinct joint states
    joint_index: Any  # (n,) each sample's distinct joint state
    own_rows: Any  # (S, k, size) or None
    actor_own: bool
    critic_own: bool
    action: Any
    log_prob: Any
    advantage: Any
    value_target: Any

    @property
    def size(self) -> int:
        return int(self.action.shape[0])

    @classmethod
    def of(cls, args: MarlArgs, observe: TeamObservations, states: IntArray,
           data: Any) -> _Rollout:
        import torch

        k = observe.model.num_robots
        unique, inverse = np.unique(states, axis=0, return_inverse=True)
        own = args.observe == "own"
        flat = data.reshape(-1)
        return cls(observe=observe, states=torch.as_tensor(states),
                   joint_rows=torch.as_tensor(observe(unique)),
                   joint_index=torch.as_tensor(inverse.reshape(-1)),
                   own_rows=torch.as_tensor(own_basis(observe)) if own else None,
                   actor_own=own, critic_own=own and args.algorithm == "ippo",
                   action=flat.get((GROUP, "action")).reshape(-1, k),
                   log_prob=flat.get((GROUP, "action_log_prob")).reshape(-1, k),
                   advantage=flat.get("advantage").reshape(-1, k, 1),
                   value_target=flat.get("value_target").reshape(-1, k, 1))

    def _rows(self, own: bool, index: Any) -> tuple[Any, Any]:
        import torch

        if own:
            return self.own_rows, self.states[index]
        distinct, local = torch.unique(self.joint_index[index], return_inverse=True)
        k = self.observe.model.num_robots
        return self.joint_rows[distinct], local[:, None].expand(-1, k)

    def select(self, index: Any) -> LossBatch:
        """The minibatch of samples ``index`` (a long tensor)."""
        actor_rows, actor_index = self._rows(self.actor_own, index)
        if self.critic_own == self.actor_own:
            critic_rows, critic_index = actor_rows, actor_index
        else:
            critic_rows, critic_index = self._rows(self.critic_own, index)
        return LossBatch(actor_rows, actor_index, critic_rows, critic_index,
                         self.action[index], self.log_prob[index], self.advantage[index],
                         self.value_target[index])


def _gather(rows_out: Any, index: Any) -> Any:
    """Row ``index[i, r]``, robot r, of a network's output ``(R, k, c)``: ``(m, k, c)``."""
    import torch

    robots = torch.arange(index.shape[1])[None, :]
    return rows_out[index, robots]


def ppo_loss_parts(args: MarlArgs, actor_net: Any, critic_net: Any,
                   batch: LossBatch) -> dict[str, Any]:
    """TorchRL's :class:`~torchrl.objectives.ClipPPOLoss` terms on an aggregated minibatch.

    The same sums as ``ClipPPOLoss(actor, critic, clip_epsilon, entropy_coeff,
    normalize_advantage)`` with its defaults (smooth L1 critic loss of coefficient 1, the
    advantage standardised over the whole minibatch, every robot's term averaged), with each
    network evaluated once per distinct observation of the minibatch (tests/test_marl_scale.py
    checks values and gradients against ClipPPOLoss): ``loss_objective``, ``loss_critic`` and
    ``loss_entropy``.
    """
    import math as _math

    import torch

    # The categorical's log-probabilities and entropy (as torch's Categorical computes them)
    # per distinct row, then gathered per sample: (R, k, 3) -> (m, k, 3).
    log_p = torch.log_softmax(actor_net(batch.actor_rows), dim=-1)
    row_entropy = -(log_p.exp() * log_p.clamp(min=torch.finfo(log_p.dtype).min)).sum(-1)
    per_sample = _gather(torch.cat([log_p, row_entropy.unsqueeze(-1)], dim=-1),
                         batch.actor_index)
    log_prob = per_sample[..., :2].gather(-1, batch.action.unsqueeze(-1)).squeeze(-1)
    advantage = batch.advantage
    if args.normalize_advantage and advantage.numel() > 1:
        eps = torch.finfo(torch.float).resolution
        advantage = (advantage - advantage.mean()) / advantage.std().clamp_min(eps)
    log_weight = (log_prob - batch.log_prob).unsqueeze(-1)
    gain1 = log_weight.exp() * advantage
    low, high = _math.log1p(-args.clip_epsilon), _math.log1p(args.clip_epsilon)
    gain2 = log_weight.clamp(low, high).exp() * advantage
    objective = -torch.minimum(gain1, gain2).mean()
    entropy = -(args.ent_coef * per_sample[..., 2]).mean()
    value = _gather(critic_net(batch.critic_rows), batch.critic_index)  # (m, k, 1)
    critic = torch.nn.functional.smooth_l1_loss(batch.value_target, value)
    return {"loss_objective": objective, "loss_critic": critic, "loss_entropy": entropy}


def _key_tuple(key: Any) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


@dataclass(frozen=True)
class _DistinctStates:
    """Distinct joint states ``(U, k)``, the rows of them each part of the states given reads
    (``inverse``), and their observations ``(U, k, size)``."""

    unique: IntArray
    inverse: list[IntArray]
    inputs: np.ndarray


def _distinct_rows(states: IntArray, base: int) -> tuple[IntArray, IntArray]:
    """``np.unique(states, axis=0, return_inverse=True)`` of flat joint states ``(n, k)``
    (each below ``base``), by one integer code per row where it fits in int64 (the rows then
    come in code order, not lexicographic: only the pairing matters)."""
    k = states.shape[1]
    if k * math.log2(max(base, 2)) < 62:
        codes = states @ (base ** np.arange(k, dtype=np.int64))
        _, first, inverse = np.unique(codes, return_index=True, return_inverse=True)
        return states[first], inverse.reshape(-1)
    unique, inverse = np.unique(states, axis=0, return_inverse=True)
    return unique, inverse.reshape(-1)


#: run a PPO update's epochs in the compiled kernel where it applies (:class:`_FusedUpdate`);
#: False: always the torch path (the tests compare the two)
FUSED_UPDATE = True


@dataclass
class _FusedUpdate:
    """A PPO update's epochs and minibatches in one compiled call
    (:func:`agents.training._marl_fused.update`) instead of torch's per-minibatch loss,
    backward, ``clip_grad_norm_`` and Adam step: the same steps, float32, on the same
    parameters and Adam moments (written back into the torch tensors and the optimiser's
    state after the call, so read-offs, checkpoints and resuming see them as before).

    It applies to one shared actor with the softmax head, Linear / Tanh networks (as
    :func:`build_modules` makes them) and a plain Adam; :meth:`of` returns None elsewhere
    (the torch path then runs).
    """

    args: MarlArgs
    observe: TeamObservations
    params: list[Any]
    optimiser: Any
    actor_layout: IntArray
    critic_layout: IntArray
    centralized: bool
    #: own observations: the actor's inputs (every own state of every robot), built once
    own_rows: tuple[IntArray, IntArray, FloatArray] | None
    #: the critic on its parameter tensors (:func:`direct_network`) and TorchRL's GAE of the
    #: loss's settings, told the values instead of calling the critic on every sample
    critic_net: Any
    estimator: Any

    @classmethod
    def of(cls, args: MarlArgs, observe: TeamObservations, actor: Any, critic: Any,
           params: list[Any], optimiser: Any, loss: Any) -> _FusedUpdate | None:
        import torch
        from torchrl.modules import MultiAgentMLP

        if not FUSED_UPDATE or args.policy_sharing != "shared" or args.policy_head != "softmax":
            return None
        groups = optimiser.param_groups
        if not isinstance(optimiser, torch.optim.Adam) or len(groups) != 1 or any(
                groups[0].get(key) for key in ("amsgrad", "maximize", "weight_decay",
                                               "capturable", "differentiable")):
            return None
        if any(p.dtype != torch.float32 or not p.is_contiguous() for p in params):
            return None
        offsets, position = {}, 0
        for p in params:
            offsets[p.data_ptr()] = position
            position += p.numel()

        def layout(network: Any) -> IntArray | None:
            if not isinstance(network, MultiAgentMLP) or not network.share_params:
                return None
            kinds = [type(m) for _, m in network._empty_net.named_children()]
            expected = [torch.nn.Linear, torch.nn.Tanh] * (len(kinds) // 2) + [torch.nn.Linear]
            if kinds != expected:
                return None
            rows = []
            for name, module in network._empty_net.named_children():
                if isinstance(module, torch.nn.Linear):
                    weight, bias = network.params[name, "weight"], network.params[name, "bias"]
                    if weight.data_ptr() not in offsets or bias.data_ptr() not in offsets:
                        return None
                    rows.append((offsets[weight.data_ptr()], offsets[bias.data_ptr()],
                                 weight.shape[-1], weight.shape[-2]))
            return np.asarray(rows, dtype=np.int64)

        actor_net, critic_net = actor.module[0].module, critic.module
        actor_layout, critic_layout = layout(actor_net), layout(critic_net)
        if actor_layout is None or critic_layout is None or actor_net.centralized:
            return None
        from agents.training._marl_fused import csr

        own_rows = None
        if observe.observe == "own":
            basis = own_basis(observe)
            own_rows = csr(basis.reshape(-1, observe.size))
        from torchrl.objectives.value import GAE

        estimator = loss.value_estimator
        if type(estimator) is not GAE:
            return None
        told = GAE(gamma=args.gamma, lmbda=args.gae_lambda, value_network=None,
                   differentiable=estimator.differentiable)
        told.set_keys(**{name: getattr(estimator.tensor_keys, name) for name in (
            "advantage", "value", "value_target", "reward", "done", "terminated")})
        return cls(args, observe, params, optimiser, actor_layout, critic_layout,
                   bool(critic_net.centralized), own_rows, direct_network(critic_net), told)

    def distinct(self, *states: IntArray) -> _DistinctStates:
        """The distinct joint states of ``states`` (arrays ``(..., k)``) and their inputs."""
        k = self.observe.model.num_robots
        flat = np.concatenate([part.reshape(-1, k) for part in states])
        unique, inverse = _distinct_rows(flat, self.observe.longest * 2 * self.observe.width)
        ends = np.cumsum([part.size // k for part in states])
        return _DistinctStates(unique, np.split(inverse, ends[:-1]), self.observe(unique))

    def estimate(self, data: Any, states: IntArray, next_states: IntArray,
                 distinct: _DistinctStates | None = None) -> None:
        """GAE's advantages and value targets into ``data`` (a rollout's rewards and dones,
        ``states`` and ``next_states`` ``(b, T, k)``): the critic runs once per distinct joint
        state of the two (``distinct``: :meth:`distinct` of the two, when at hand), and
        TorchRL's GAE (the loss's estimator's settings) is given the values."""
        import torch

        b, horizon, k = states.shape
        if distinct is None:
            distinct = self.distinct(states, next_states)
        with torch.no_grad():
            values = self.critic_net(torch.as_tensor(distinct.inputs))  # (U, k, 1)
        for key, rows in ((self.estimator.tensor_keys.value, distinct.inverse[0]),
                          (("next", *_key_tuple(self.estimator.tensor_keys.value)),
                           distinct.inverse[1])):
            data.set(key, values[torch.as_tensor(rows)].reshape(b, horizon, k, 1))
        with torch.no_grad():
            self.estimator(data)

    def update(self, states: IntArray, actions: IntArray, log_probs: np.ndarray, data: Any,
               orders: Sequence[Any], minibatch: int,
               distinct: _DistinctStates | None = None) -> None:
        """Run the update on a rollout's samples (``(n, k)`` each; ``data`` holds GAE's
        advantages and value targets) with each epoch's permutation ``orders``; ``distinct``:
        distinct joint states whose first ``inverse`` are the samples' (:meth:`distinct`)."""
        import torch

        from agents.training._marl_fused import csr, update

        k = states.shape[1]
        if distinct is None:
            distinct = self.distinct(states)
        unique, inverse, joint_rows = distinct.unique, distinct.inverse[0], distinct.inputs
        robots = np.arange(k)[None, :]
        if self.own_rows is not None:
            actor_rows, actor_entry = self.own_rows, states * k + robots
        else:
            actor_rows = csr(joint_rows.reshape(-1, self.observe.size))
            actor_entry = inverse[:, None] * k + robots
        if self.centralized:
            critic_rows = csr(joint_rows.reshape(unique.shape[0], -1))
            critic_entry = np.repeat(inverse[:, None], k, axis=1)
        else:
            critic_rows, critic_entry = actor_rows, actor_entry
        flat = data.reshape(-1)
        advantage = flat.get("advantage").reshape(-1, k).numpy().astype(np.float32)
        target = flat.get("value_target").reshape(-1, k).numpy().astype(np.float32)
        group = self.optimiser.param_groups[0]
        state = [self.optimiser.state.get(p, {}) for p in self.params]
        steps = {float(s["step"]) for s in state if "step" in s}
        if len(steps) > 1 or (steps and not all("exp_avg" in s for s in state)):
            raise RuntimeError("the fused MARL update needs one Adam step count for every "
                               "parameter")
        with torch.no_grad():
            theta = torch.cat([p.detach().reshape(-1) for p in self.params]).numpy().copy()

            def moments(key: str) -> np.ndarray:
                if not steps:
                    return np.zeros_like(theta)
                return torch.cat([s[key].reshape(-1) for s in state]).numpy().copy()

            adam_m, adam_v = moments("exp_avg"), moments("exp_avg_sq")
        beta1, beta2 = group["betas"]
        done = update(
            theta, adam_m, adam_v, steps.pop() if steps else 0.0, float(group["lr"]),
            float(beta1), float(beta2), float(group["eps"]), 0.5, self.actor_layout,
            *actor_rows, self.critic_layout, *critic_rows,
            np.ascontiguousarray(actor_entry, dtype=np.int64),
            np.ascontiguousarray(critic_entry, dtype=np.int64),
            np.ascontiguousarray(actions, dtype=np.int64),
            np.ascontiguousarray(log_probs, dtype=np.float32), advantage, target,
            torch.stack(list(orders)).numpy().astype(np.int64), minibatch,
            float(self.args.clip_epsilon), float(self.args.ent_coef),
            bool(self.args.normalize_advantage))
        position = 0
        with torch.no_grad():
            for p in self.params:
                size = p.numel()
                part = slice(position, position + size)
                p.copy_(torch.from_numpy(theta[part]).reshape(p.shape))
                self.optimiser.state[p] = {
                    "step": torch.tensor(done, dtype=torch.float32),
                    "exp_avg": torch.from_numpy(adam_m[part].copy()).reshape(p.shape),
                    "exp_avg_sq": torch.from_numpy(adam_v[part].copy()).reshape(p.shape)}
                position += size


def joint_flat_states(model: FenceModel, triples: IntArray | None = None) -> IntArray:
    """Flat joint states ``(n, k)`` of the joint chain from the default start (every move).

    The order is :func:`analytic.team_optimize.joint_states`', the one a joint policy of
    :func:`analytic.team_optimize.joint_policy_value` is indexed by; ``triples``: those
    states ``(n, k, 3)`` when already at hand.
    """
    from analytic.team_optimize import joint_states

    if triples is None:
        triples = joint_states(model)
    return flat_state(triples[..., 0], triples[..., 1], triples[..., 2],
                      model.tau).astype(np.int64)


@dataclass(frozen=True)
class _JointStates:
    """The joint states a team-observing policy is read off on: ``(pos, h, c)`` triples
    ``(n, k, 3)`` and their flat codes ``(n, k)``, found once per run."""

    triples: IntArray
    flat: IntArray

    @classmethod
    def of(cls, model: FenceModel) -> _JointStates:
        from analytic.team_optimize import joint_states

        triples = joint_states(model)
        return cls(triples, joint_flat_states(model, triples))


def _mean_tables(observe: TeamObservations, joint: IntArray, probs: FloatArray
                 ) -> list[FloatArray]:
    """Each robot's mean straight-probability per own state over the joint states ``joint``
    (uniformly weighted) of a joint table ``probs`` ``(n, k)``: the per-robot tables the
    intruders that know only such tables are told (an approximation used only to shape
    training; the score is exact on the joint chain)."""
    width = observe.width
    tables: list[FloatArray] = []
    for r, length in enumerate(observe.lengths):
        pos, h, c = state_parts(joint[:, r], width)
        free = c == 0
        sums = np.zeros((length, 2))
        counts = np.zeros((length, 2))
        np.add.at(sums, (pos[free], h[free]), probs[free, r])
        np.add.at(counts, (pos[free], h[free]), 1.0)
        tables.append(np.where(counts > 0, sums / np.maximum(counts, 1.0), 1.0))
    return tables


def _bind_intruder(engine: FenceEngine, actor: Any, observe: TeamObservations,
                   joint: _JointStates | None,
                   policy: _OwnPolicy | _JointPolicy | None = None,
                   strikes: _Strikes | None = None) -> list[FloatArray]:
    """Tell the knowledge-based intruders the team's current policy; return the per-robot
    tables they were told.

    Own observations: the exact tables. Team observations: the :func:`_mean_tables` of the
    joint table (for the engine's per-robot bookkeeping), then an intruder with
    ``set_joint_policy`` (full-knowledge, timed, partial, blind) is told the joint policy
    itself and uses its exact joint values (:func:`fence_env.intruders.joint_knowledge`).
    ``policy``: the rollout's lookup table of the same network, read instead of another
    network pass. ``strikes``: strike episodes, told the policy's strike starts.
    """
    if joint is None:
        tables = policy.tables() if isinstance(policy, _OwnPolicy) \
            else read_tables(actor, observe)
        _bind_policy(engine, tables)
        return tables
    probs = policy.straight() if isinstance(policy, _JointPolicy) \
        else read_joint_table(actor, observe, joint.flat)
    tables, knowledge = _bind_joint(engine, observe, joint, probs)
    if strikes is not None:
        assert knowledge is not None  # MarlArgs admits strike episodes against timed only
        strikes.plan(knowledge, cast(Any, engine.intruder).fence_values(joint.triples))
    return tables


def _bind_joint(engine: FenceEngine, observe: TeamObservations, joint: _JointStates,
                probs: FloatArray) -> tuple[list[FloatArray], JointKnowledge | None]:
    """Tell the engine a joint table ``probs`` ``(n, k)``: the per-robot mean tables, then an
    intruder with ``set_joint_policy`` the joint policy; the mean tables and what the
    intruder was told (None where it has no such hook)."""
    tables = _mean_tables(observe, joint.flat, probs)
    _bind_policy(engine, tables)
    intruder = engine.intruder
    tell = getattr(intruder, "set_joint_policy", None)
    knowledge = None
    if tell is not None and getattr(intruder, "team", False):
        knowledge = tell(joint.triples, probs)
    return tables, knowledge


class _Strikes:
    """Strike episodes of a team-observing run against the timed intruder.

    Each episode starts at a strike: a recurrent joint state drawn with weight
    ``exp(-(v(S) - v_min) / temperature)`` (``v(S)`` its strong value, the least ppd over its
    free segments, ``v_min`` the policy's ``strong`` value; temperature 0: the weakest states
    alone, uniformly), the intruder at that state's weakest free segment. The strike is
    checked in the start state and after each of the next ``t - 1`` moves (the ``t`` checks
    of the ppd's miss product, :func:`analytic.joint`); the episode ends at a detection
    (reward 1 to every robot) or after the last check (0). The first check, in the start
    state before any move, is credited to the first move, so that every episode has at
    least one decision and its undiscounted return is 1 exactly when the strike is detected.
    The engine itself has no arrivals (attack rate 0).

    Parameters
    ----------
    engine : FenceEngine
        The run's engine (``num_envs`` fences, attack rate 0).
    joint : _JointStates
        The joint states the policy is read off on (the rows of :meth:`plan`'s values).
    temperature : float
        The softmin's temperature, >= 0.
    """

    def __init__(self, engine: FenceEngine, joint: _JointStates, temperature: float) -> None:
        b = engine.num_envs
        self.engine, self.joint, self.temperature = engine, joint, temperature
        self.checks = engine.model.penetration_time
        self.segment = np.zeros(b, dtype=np.int64)
        self.done_checks = np.zeros(b, dtype=np.int64)
        self.pending = np.zeros(b, dtype=bool)
        self.start_rows = np.zeros(b, dtype=np.int64)  # the joint state each episode began at
        self.rows = np.zeros(0, dtype=np.int64)
        self.weights = np.zeros(0)
        self.best = np.zeros(0, dtype=np.int64)

    def plan(self, knowledge: JointKnowledge, values: FloatArray) -> None:
        """The strike starts of a policy: ``values`` ``(n, N)`` its ppd, inf at occupied
        segments (the timed intruder's ``fence_values``)."""
        strong = values.min(axis=1)
        usable = knowledge.recurrent & np.isfinite(strong)
        rows = np.flatnonzero(usable)
        if rows.size == 0:
            raise ParameterError("episodes", "strike episodes need a recurrent joint state "
                                             "with a free segment")
        gap = strong[rows] - strong[rows].min()
        weights = np.exp(-gap / self.temperature) if self.temperature > 0 \
            else (gap <= 1e-12).astype(np.float64)
        self.rows, self.weights = rows, weights / weights.sum()
        self.best = np.argmin(values, axis=1).astype(np.int64)

    def start(self, fences: IntArray, rng: np.random.Generator,
              rows: IntArray | None = None) -> None:
        """New episodes on ``fences``: start states drawn (or the joint-state ``rows``
        given), the robots put there and the first check made."""
        if rows is None:
            rows = self.rows[rng.choice(self.rows.size, size=fences.size, p=self.weights)]
        self.engine.reset(rng, start=self.joint.triples[rows], envs=fences)
        self.start_rows[fences] = rows
        self.segment[fences] = self.best[rows]
        self.done_checks[fences] = 1
        mask = np.zeros(self.engine.num_envs, dtype=bool)
        mask[fences] = True
        self.pending[fences] = self.engine.detect(self.segment, mask, rng)[fences]

    def after_move(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Check every strike after the robots moved: (detected, episode over) per fence."""
        every = np.ones(self.engine.num_envs, dtype=bool)
        detected = self.engine.detect(self.segment, every, rng) | self.pending
        self.pending[:] = False
        self.done_checks += 1
        return detected, detected | (self.done_checks >= self.checks)


def _default_engine(model: FenceModel, num_fences: int, intruder: str,
                    attack_rate: float) -> FenceEngine:
    return FenceEngine(model, num_envs=num_fences, intruder=intruder, attack_rate=attack_rate,
                       reward_mode="team")


def _bind_policy(engine: FenceEngine, tables: list[FloatArray] | None) -> None:
    """Tell the knowledge-based intruders the team's current policy."""
    if tables is None:
        return
    if all(table.shape == tables[0].shape for table in tables) and \
            all(np.array_equal(table, tables[0]) for table in tables):
        engine.set_defender_policy(tables[0])
        return
    engine.set_defender_policy(tables if len(tables) > 1 else tables[0])


# ----------------------------------------------------------------------------- exact scores
#: the intruders a team is scored against, each with its objective of docs/model.md
#: (the registry's models with an objective, fence_env.intruders.INTRUDER_REGISTRY; the
#: default intruder first)
TEAM_INTRUDERS: dict[str, str] = dict(sorted(INTRUDER_REGISTRY.objectives().items(),
                                             key=lambda item: item[0] != "full_knowledge"))
#: joint states a team-observing policy is read off and scored on, at most
MAX_JOINT_STATES = 200_000


def team_scores(model: FenceModel, tables: Sequence[FloatArray]) -> dict[str, float]:
    """Exact value of per-robot tables against every intruder (:func:`analytic.team_value`).

    Under the shared draw a team too large for the joint chain is still exact where the
    chain reachable from the start is small (robots following nearly one table:
    :func:`analytic.coordinated.team_bounds`); where only bounds exist the run is refused
    with them (a curve of exact values holds no bounds)."""
    from analytic.team import team_value

    def value(objective: str) -> float:
        try:
            return float(team_value(model, list(tables), objective))
        except ParameterError as err:
            from analytic.coordinated import beyond_joint_chain

            known = beyond_joint_chain(model, list(tables), objective)
            if known is None:
                raise
            if not isinstance(known, float):
                raise ParameterError("num_robots", (
                    f"{err}; under the shared draw only exact bounds exist for this "
                    f"policy ({known.describe()}): train with --coupling independent "
                    f"(exact by structure at any size) or a smaller team")) from None
            return known

    return {name: value(objective) for name, objective in TEAM_INTRUDERS.items()}


def joint_scores(model: FenceModel, joint_table: FloatArray) -> dict[str, float]:
    """Exact value of a joint-state table ``(n, k)`` (joint states of :func:`joint_flat_states`)
    against every intruder, on the joint chain (:func:`analytic.team_optimize.joint_policy_values`,
    the chain solved once for all of them: this runs after every update).
    """
    from analytic.team_optimize import joint_policy_values

    values = joint_policy_values(model, joint_table, list(TEAM_INTRUDERS.values()))
    return {name: values[objective] for name, objective in TEAM_INTRUDERS.items()}


def joint_state_bound(model: FenceModel) -> int:
    """The product of the robots' state counts: at most that many joint states are reachable
    (cheap, computed from the numbers before anything is built)."""
    width = turn_axis(model.tau)
    return math.prod(2 * d * width for d in model.territory_lengths)


def check_joint_size(model: FenceModel) -> int:
    """Refuse, up front, a team too large to read a team-observing policy off exactly
    (:func:`joint_state_bound` over :data:`MAX_JOINT_STATES`); return the bound."""
    bound = joint_state_bound(model)
    if bound > MAX_JOINT_STATES:
        raise ParameterError("observe", (
            f"--observe team reads the policy off every reachable joint state and scores it on "
            f"the joint chain: k={model.num_robots} robots on territories "
            f"{list(model.territories)} have up to {bound} joint states (the product of their "
            f"state counts), over the limit of {MAX_JOINT_STATES}; use --observe own, a smaller "
            f"team or shorter territories"))
    return bound


# ----------------------------------------------------------------------------- run folders
# the file names are agents.runs' layout (ACTOR, CRITIC, MARL_CHECKPOINT, imported above)
NETWORK_FORMAT = "fence-patrol-marl-network/1"
MARL_CHECKPOINT_FORMAT = "fence-patrol-marl-checkpoint/1"


#: the default budget of a team-observing (joint-policy) run, in robot-steps: on c_overlap1
#: (seed 0) 1,000,000 reached 82.2% of the best independent optimum, 3,000,000 103.8%
TEAM_OBSERVING_STEPS = 3_000_000


def marl_args(args: Any, model: FenceModel) -> MarlArgs:
    """The :class:`MarlArgs` of a command line's settings (``agents.training.patrol.Args``).

    Automatic values (0 / negative) become IPPO's usual ones: gamma 0.99, lambda 0.95, entropy
    0.01, initial straight-probability 0.95, learning rate 1e-3 and batches of 1536 (SB3's),
    1,000,000 robot-steps (train.py's budget; :data:`TEAM_OBSERVING_STEPS` with team
    observations); minibatches are ``fences x rollout / batch``;
    ``--anneal-lr`` as for SB3 (the default: the rate falls linearly to 0), advantages
    normalised per minibatch. Measured on ``c_overlap1`` (seed 0, 1,000,000 steps): 82.0% of the
    best independent optimum without both, 92.0% with them (docs/results/teams.md).
    """
    from agents.training.base import DEFAULT_TOTAL_TIMESTEPS, SB3_STEP_SETTINGS, policy_head_of

    k = model.num_robots
    fences = args.num_fences or -(-DEFAULT_SUB_ENVIRONMENTS // k)
    # --learning-rate 0 / --batch-size 0: the values these trainers were tried with (SB3's)
    sb3_learning_rate, sb3_batch_size = SB3_STEP_SETTINGS
    batch_size = args.batch_size or sb3_batch_size
    observe = observe_of(args, model)
    # strike episodes (team observations against the timed intruder): the return is the
    # strike's outcome, undiscounted (gamma 1, lambda 1), as the single-robot trainer's
    striking = marl_episodes(args, observe) == "strike"
    return MarlArgs(
        algorithm=args.algorithm, policy_sharing=policy_sharing_of(args, model),
        observe=observe,
        intruder=args.intruder, total_steps=args.total_timesteps or (
            TEAM_OBSERVING_STEPS if observe == "team" else DEFAULT_TOTAL_TIMESTEPS),
        num_fences=fences, anneal_lr=args.anneal_lr,
        rollout_steps=args.n_steps, epochs=args.n_epochs,
        minibatches=max(1, (fences * args.n_steps * k) // batch_size),
        learning_rate=args.learning_rate or sb3_learning_rate,
        gamma=1.0 if striking else args.gamma or 0.99,
        gae_lambda=1.0 if striking else args.gae_lambda or 0.95,
        clip_epsilon=min(args.clip_range, 1.0),
        ent_coef=0.01 if args.ent_coef is None or args.ent_coef < 0 else args.ent_coef,
        hidden_size=args.hidden_size, num_layers=max(args.num_layers, 1),
        init_straight=args.init_straight or 0.95, attack_rate=args.attack_rate,
        policy_head=policy_head_of(args), certainty=args.certainty,
        max_cycles=args.max_cycles, seed=args.seed,
        episodes="strike" if striking else "arrivals",
        strike_temperature=args.strike_temperature)


def marl_episodes(args: Any, observe: str) -> str:
    """The episodes of a MARL run: ``"strike"`` for team observations against the timed
    intruder with ``--timed-episodes strike``, else ``"arrivals"``."""
    if args.intruder == "full_knowledge_timed" and observe == "team" \
            and getattr(args, "timed_episodes", "arrivals") == "strike":
        return "strike"
    return "arrivals"


#: ``--observe auto`` observes the team where the product of the robots' state counts is at
#: most this (the joint table is read off and the joint-state intruder's values solved once per
#: update; ``c_overlap1_k4``, a bound of 14,400 and 1,800 reachable, took about 4 min per
#: 3,000,000 steps, measured before the exact scores shared one solve of the chain)
AUTO_TEAM_JOINT_STATES = 20_000
#: intruders against which team observations were measured better than own ones on the coupled
#: suite (docs/results/teams.md). Every knowledge-based intruder is told a joint policy's exact
#: values (fence_env.intruders.joint_knowledge); the blind one joined when it was (median of 3
#: seeds, 94.8-104.5% of the best independent optimum against 80.0-99.5% with own
#: observations). Not the timed one with arrival episodes: both observations end at 0 on three
#: scenarios and own observations score more on the fourth (93.3% against 87.7%): the arrival
#: episodes' traps (docs/training-teams.md, the timed intruder on shared fences).
AUTO_TEAM_INTRUDERS: tuple[str, ...] = ("full_knowledge", "random", "blind")
#: the timed intruder too, where the run has strike episodes (``--timed-episodes strike``,
#: the default) and keeps its best actor: median of 3 seeds 92.1%, 94.8%, 0.0% and 59.3% of the
#: best independent optimum on c_ahead, c_behind_k3, c_overlap2_k3, c_overlap1_k4 against
#: 57.7%, 93.6%, 0.0%, 24.4% for own observations' best (arrival episodes; docs/results/teams.md)
AUTO_TEAM_TIMED_EPISODES = "strike"


def observe_of(args: Any, model: FenceModel) -> str:
    """The observations of a run: ``args.observe``, or for ``auto`` the team's states where a
    joint policy is small enough and was measured better against the intruder, else the
    robot's own.

    ``auto`` is ``team`` for k >= 2 robots whose joint chain has at most
    :data:`AUTO_TEAM_JOINT_STATES` states (the product of their state counts) against an
    intruder of :data:`AUTO_TEAM_INTRUDERS`, or against the timed one with strike episodes
    (:data:`AUTO_TEAM_TIMED_EPISODES`). Why: on the coupled suite (median of 5 seeds,
    docs/results/teams.md) team observations beat the best independent optimum on every k = 2
    scenario and on ``c_overlap1_k4`` (103-123% against 72-95% with own observations); a joint
    policy can also ignore the others, so it loses nothing where coordination does not pay.
    """
    if args.observe != "auto":
        return str(args.observe)
    small = model.num_robots > 1 and joint_state_bound(model) <= AUTO_TEAM_JOINT_STATES
    measured = args.intruder in AUTO_TEAM_INTRUDERS or (
        args.intruder == "full_knowledge_timed"
        and getattr(args, "timed_episodes", "arrivals") == AUTO_TEAM_TIMED_EPISODES)
    return "team" if small and measured else "own"


def policy_sharing_of(args: Any, model: FenceModel) -> str:
    """The actor sharing of a run: ``args.policy_sharing``, or for ``auto`` one actor per robot
    when robots with own observations draw independently, else one shared actor.

    Why: under independent draws nothing keeps two robots with one table in step, and the best
    independent tables differ between robots (mirror images); one actor per robot reached
    75.0% of the best independent optimum on ``c_overlap1_ind`` against 66.0% shared (median
    of 5 seeds, docs/results/teams.md). Under the shared draw identical tables keep the robots in
    lockstep, which the shared actor uses (``c_overlap1``: 92.0% shared, 72.3% with the index).
    """
    if args.policy_sharing != "auto":
        return str(args.policy_sharing)
    independent = model.coupling == "independent" and model.num_robots > 1
    return "per-robot" if independent and observe_of(args, model) == "own" else "shared"


def check_marl_args(args: Any, model: FenceModel) -> None:
    """What IPPO / MAPPO need of the settings; :class:`ParameterError` naming the first bad one."""
    if args.topology != "line":
        raise ParameterError("topology", "--algorithm ippo / mappo train on the line "
                                         f"(territories), got {args.topology!r}")
    if args.intruder not in (*TEAM_INTRUDERS, "all"):
        raise ParameterError("intruder", (
            f"--algorithm {args.algorithm} is scored exactly against "
            f"{', '.join(TEAM_INTRUDERS)}; got {args.intruder!r}"))
    if args.observe not in (*OBSERVE, "auto"):
        raise ParameterError("observe", f"observe must be one of {(*OBSERVE, 'auto')}, "
                                        f"got {args.observe!r}")
    if args.policy_sharing not in (*POLICY_SHARING, "auto"):
        raise ParameterError("policy_sharing", f"policy_sharing must be one of "
                                               f"{(*POLICY_SHARING, 'auto')}, "
                                               f"got {args.policy_sharing!r}")
    if args.num_layers < 1:
        raise ParameterError("num_layers", "--algorithm ippo / mappo need num_layers >= 1")
    marl_args(args, model)  # its own checks
    if observe_of(args, model) == "team":
        check_joint_size(model)


def _network_metadata(args: Any, result_obs: TeamObservations, iterations: int,
                      steps: int) -> dict[str, str]:
    return {"algorithm": args.algorithm, "observe": args.observe,
            "policy_sharing": args.policy_sharing, "num_robots": str(result_obs.model.num_robots),
            "observation_size": str(result_obs.size), "hidden_size": str(args.hidden_size),
            "num_layers": str(args.num_layers), "policy_head": args.policy_head,
            "certainty": repr(float(args.certainty)), "territories": json.dumps(
                [list(t) for t in result_obs.model.territories]),
            "sensing": json.dumps(_profile(result_obs.model)),
            "coupling": result_obs.model.coupling, "iterations": str(iterations),
            "robot_steps": str(steps)}


@dataclass
class _Snapshot:
    """The team's state after one iteration, copied (what a checkpoint of it holds)."""

    iterations: int
    tensors: dict[str, Any]  # actor.*, critic.*, optimizer.<index>.<moment>
    param_groups: list[dict[str, Any]]
    points: int  # training-curve points up to this iteration


def _snapshot(actor: Any, critic: Any, optimiser: Any, iterations: int,
              points: int) -> _Snapshot:
    """Copy the networks' and Adam's tensors now (the next iteration changes them in place)."""
    tensors = {f"actor.{k}": v.detach().clone() for k, v in actor.state_dict().items()}
    tensors.update({f"critic.{k}": v.detach().clone() for k, v in critic.state_dict().items()})
    opt = optimiser.state_dict()
    for index, state in opt["state"].items():
        for key, value in state.items():
            tensors[f"optimizer.{int(index)}.{key}"] = (value.reshape(-1) if key == "step"
                                                        else value).detach().clone()
    return _Snapshot(iterations, tensors, json.loads(json.dumps(opt["param_groups"])), points)


def _save_checkpoint(path: Path, snapshot: _Snapshot, metadata: dict[str, str],
                     history: list[dict[str, Any]]) -> None:
    """Write a MARL checkpoint (networks, Adam, iterations, curve) atomically.

    Raises
    ------
    DivergenceError
        A tensor holds NaN or infinity, or a second moment is negative: nothing is written,
        the previous checkpoint stays (as for the single-policy trainers' checkpoints).
    """
    from agents.learned import check_finite_tensors, safetensors_bytes
    from analytic.files import write_bytes_atomic

    check_finite_tensors(snapshot.tensors, str(path))
    meta = {"format": MARL_CHECKPOINT_FORMAT, **metadata,
            "param_groups": json.dumps(snapshot.param_groups),
            "history": json.dumps(history[:snapshot.points], allow_nan=False)}
    write_bytes_atomic(path, safetensors_bytes(snapshot.tensors, meta))


#: deepest nesting of a MARL checkpoint's JSON metadata (ours: 3, Adam's param_groups)
_MARL_META_DEPTH = 8


def _load_checkpoint(path: Path, args: Any) -> tuple[MarlStart, list[dict[str, Any]]]:
    """Read and check a MARL checkpoint against the run's settings; nothing is loaded yet.

    Every part that resuming uses is checked here (so by ``--dry-run`` too), each failure
    one :class:`ParameterError` naming the file: the settings it was made with, its
    metadata (bounded JSON: no NaN, nesting of at most :data:`_MARL_META_DEPTH`; a numeric
    training curve; iterations a count >= 0; Adam's parameter groups), the networks' tensors
    (the names and shapes of the run's actor and critic, finite) and Adam's moments (finite,
    second moments >= 0).
    """
    from agents.learned import read_safetensors

    tensors, meta = read_safetensors(path, MARL_CHECKPOINT_FORMAT, "resume")
    made = {"policy_head": "softmax", "certainty": repr(0.01), **meta}  # older checkpoints
    for key in ("algorithm", "observe", "policy_sharing", "hidden_size", "num_layers",
                "policy_head", "certainty"):
        wanted = repr(float(args.certainty)) if key == "certainty" else str(getattr(args, key))
        if made.get(key) != wanted:
            raise ParameterError("resume", f"{path}: made with {key}={made.get(key)!r}, but the "
                                           f"run's config says {getattr(args, key)!r}")
    groups, history, iterations = _checkpoint_metadata(path, meta)
    actor = {k[len("actor."):]: v for k, v in tensors.items() if k.startswith("actor.")}
    critic = {k[len("critic."):]: v for k, v in tensors.items() if k.startswith("critic.")}
    _check_networks(path, args, actor, critic)
    indices = {i for group in groups for i in group["params"]}
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        if key.startswith(("actor.", "critic.")):
            continue
        parts = key.split(".")
        if len(parts) != 3 or parts[0] != "optimizer" or not parts[1].isdigit() \
                or int(parts[1]) not in indices or parts[2] not in ("step", "exp_avg",
                                                                     "exp_avg_sq"):
            raise ParameterError("resume", f"{path}: unexpected tensor {key!r}")
        if not value.is_floating_point() or not bool(value.isfinite().all()) \
                or (parts[2] != "exp_avg" and bool((value < 0).any())):
            raise ParameterError("resume", f"{path}: tensor {key!r} must hold finite floats "
                                           f"(a step count and second moments >= 0)")
        if parts[2] == "step" and value.numel() != 1:
            raise ParameterError("resume", f"{path}: tensor {key!r} must hold one step count")
        state.setdefault(int(parts[1]), {})[parts[2]] = value.reshape(()) \
            if parts[2] == "step" else value
    return MarlStart(actor, critic, {"state": state, "param_groups": groups},
                     iterations), history


def _checkpoint_metadata(path: Path, meta: dict[str, str]
                         ) -> tuple[list[dict[str, Any]], list[dict[str, Any]], int]:
    """A MARL checkpoint's Adam parameter groups, training curve and iterations, checked."""
    from agents.runs import check_history
    from analytic.files import FileLimitError, loads_json_bounded

    missing = [key for key in ("param_groups", "history", "iterations") if key not in meta]
    if missing:
        raise ParameterError("resume", f"{path}: its metadata is incomplete (no {missing[0]!r})")
    parsed: dict[str, Any] = {}
    for key in ("param_groups", "history"):
        try:
            parsed[key] = loads_json_bounded(meta[key], _MARL_META_DEPTH)
        except FileLimitError as err:
            raise ParameterError("resume", f"{path}: its {key!r} metadata is {err}") from None
        except ValueError as err:
            raise ParameterError("resume", f"{path}: its {key!r} metadata is not strict JSON "
                                           f"({str(err).splitlines()[0][:80]})") from None
    history = check_history(parsed["history"], str(path), "resume")
    text = meta["iterations"]
    if not (text.isascii() and text.isdigit() and len(text) <= 12):
        raise ParameterError("resume", f"{path}: iterations must be a count >= 0, got "
                                       f"{text[:40]!r}")
    groups = parsed["param_groups"]
    ok = isinstance(groups, list) and len(groups) >= 1 and all(
        isinstance(g, dict) and isinstance(g.get("params"), list) and len(g["params"]) >= 1
        and all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in g["params"])
        and all(_finite_setting(v) for k, v in g.items() if k != "params") for g in groups)
    if not ok:
        raise ParameterError("resume", f"{path}: bad 'param_groups' metadata (Adam's groups: "
                                       f"objects with a 'params' list of indices and finite "
                                       f"settings)")
    return groups, history, int(text)


def _finite_setting(value: object) -> bool:
    """An optimiser setting as JSON holds it: a finite number, a flag, a name, null, or a
    short list of finite numbers (Adam's betas)."""
    if value is None or isinstance(value, bool | str):
        return True
    if isinstance(value, int | float):
        return math.isfinite(value)
    return isinstance(value, list) and len(value) <= 8 and all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        for v in value)


def _check_networks(path: Path, args: Any, actor: dict[str, Any],
                    critic: dict[str, Any]) -> None:
    """The checkpoint's actor and critic have the run's tensors (names, shapes), finite."""
    from agents.learned import check_state_dict

    model = fence_of(args)
    settings = marl_args(args, model)
    fresh_actor, fresh_critic = build_modules(settings, model,
                                              TeamObservations(model, settings.observe).size)
    for name, tensors, fresh in (("actor", actor, fresh_actor),
                                 ("critic", critic, fresh_critic)):
        try:
            check_state_dict(tensors, fresh.state_dict(), f"{path} ({name})")
        except ValueError as err:
            raise ParameterError("resume", str(err)) from None


def prepare_marl(args: Any) -> tuple[Any, MarlStart | None, dict[str, Any] | None]:
    """Settings of a (resumed) MARL run, the checkpoint to continue from; nothing written."""
    from agents.runs import read_metrics

    if args.intruder == "all":
        raise ParameterError("intruder", "train() runs one intruder model; 'all' is the command "
                                         "line's loop over them")
    if not args.resume:
        if args.run_name and (Path(args.runs_dir) / args.run_name).exists():
            raise ParameterError("run_name", (
                f"run folder {str(Path(args.runs_dir) / args.run_name)!r} exists; continue it "
                f"with --resume or choose another --run-name"))
        return args, None, None
    run_dir = Path(args.resume).resolve()
    metrics = read_metrics(run_dir, "resume")
    start, history = _load_checkpoint(run_dir / MARL_CHECKPOINT, args)
    start.history = history
    return args, start, metrics


def _model_json(model: FenceModel) -> dict[str, Any]:
    return {"num_segments": model.num_segments, "num_robots": model.num_robots,
            "tau": model.tau, "penetration_time": model.penetration_time,
            "p_detect": model.p_detect, "territories": [list(t) for t in model.territories],
            "sensing": _profile(model), "coupling": model.coupling}


def _profile(model: FenceModel) -> list[list[float]]:
    return [[o, q] for o, q in sorted(model.sensing_profile.items())]


class _RunWatch:
    """What a user watches while a MARL run trains, as with the single-policy trainers: a
    progress bar with the exact value against the intruder trained against, and TensorBoard
    scalars (``exact/<intruder>`` for every intruder, ``rollout/mean_reward_per_step``) in the
    run folder's :data:`agents.runs.TENSORBOARD` folder."""

    def __init__(self, run_dir: Path, args: Any, total: int, done: int) -> None:
        from stable_baselines3.common.logger import configure

        self.logger = configure(str(run_dir / TENSORBOARD / f"{args.algorithm.upper()}_1"),
                                ["tensorboard"])
        self.bar: Any = None
        if args.progress_bar:
            import sys

            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, unit="step", unit_scale=True,
                            desc=f"{args.algorithm} vs {args.intruder}", file=sys.stderr,
                            dynamic_ncols=True)

    def point(self, steps: int, exact: dict[str, float], value: float,
              mean_reward: float) -> None:
        for name, v in exact.items():
            self.logger.record(f"exact/{name}", v)
        if math.isfinite(mean_reward):
            self.logger.record("rollout/mean_reward_per_step", mean_reward)
        self.logger.dump(steps)
        if self.bar is not None:
            self.bar.update(max(0, steps - self.bar.n))
            self.bar.set_postfix(exact=f"{value:.4f}", refresh=False)

    def close(self) -> None:
        self.logger.close()
        if self.bar is not None:
            self.bar.close()


def keeps_best(intruder: str) -> bool:
    """Whether a run against ``intruder`` returns the best actor seen by its exact value.

    Against the timed intruder (objective ``strong``): its value is the least over the
    policy's weakest joint states, so one update can drop it to 0 from a good policy, and the
    exact score of every update is at hand (as the single-robot trainer keeps its best,
    :mod:`agents.training.aggregated`). Elsewhere the final actor is returned.
    """
    return TEAM_INTRUDERS.get(intruder) == "strong"


class _BestActor:
    """The actor of the best exact value seen in this session (copied tensors)."""

    def __init__(self) -> None:
        self.value = -math.inf
        self.update = 0
        self.tensors: dict[str, Any] | None = None

    def offer(self, update: int, exact: dict[str, float], intruder: str, actor: Any) -> None:
        """Keep ``actor`` if its exact value against ``intruder`` beats the best so far."""
        value = float(exact[intruder])
        if value > self.value:
            self.value, self.update = value, update
            self.tensors = {key: tensor.detach().clone()
                            for key, tensor in actor.state_dict().items()}

    def restore(self, actor: Any, final_value: float) -> int | None:
        """Load the best actor into ``actor`` where it beats ``final_value``; its update
        (None: the final actor is kept)."""
        if self.tensors is None or not self.value > final_value:
            return None
        actor.load_state_dict(self.tensors)
        return self.update


def train_marl_plan(plan: Any, on_update: Callable[[Any], None] | None = None,
                    report: Any = None) -> TrainResult:
    """Train (or resume) an IPPO / MAPPO run into its run folder; the patrol TrainResult.

    The run folder follows :class:`agents.runs.RunLifecycle`, as the single-policy trainers'
    do: ``config.json`` (:func:`agents.runs.run_config`: the settings as resolved, the
    discounting, ``marl`` and ``model``), :data:`~agents.runs.MARL_CHECKPOINT` (networks, Adam
    moments, iterations, curve) written every ``checkpoint_every`` robot-steps while training
    and on Ctrl-C or a failure once an iteration is done (so ``--resume`` continues a run
    stopped half-way, with the same total budget), then, in one update of the folder,
    :data:`~agents.runs.ACTOR` and :data:`~agents.runs.CRITIC` (state dicts with the run's
    metadata), the final checkpoint and ``metrics.json`` (the exact team value against every
    intruder after every update, the final scores); with ``args.evaluate`` the team
    evaluation (references and the value of coordination, :func:`agents.evaluation.
    evaluate_team`) is added to it and the report a :class:`agents.evaluation.
    TeamReportWriter` ``report`` writes (``report.md``, ``report.html``). No pickles.

    Against the timed intruder (:func:`keeps_best`) the actor saved and scored is the best
    one of this session by its exact value (``metrics.json``'s ``training.keep_best``: the
    kept update and value, ``final_exact`` the last actor's exact values); the checkpoint
    holds the last state, which ``--resume`` continues.
    """
    from agents.runs import METRICS, write_json
    from agents.training.base import UpdateInfo

    args = plan.args
    model = fence_of(args)
    settings = marl_args(args, model)
    start: MarlStart | None = plan.checkpoint
    history: list[dict[str, Any]] = list(start.history) if start is not None else []
    done_before = start.iterations_done if start is not None else 0
    joint = joint_flat_states(model) if args.observe == "team" else None
    per_iteration = settings.num_fences * model.num_robots * settings.rollout_steps
    began = time.time()

    def joint_table_of(actor: Any, observe: TeamObservations) -> FloatArray | None:
        return None if joint is None else read_joint_table(actor, observe, joint)

    def score(tables: list[FloatArray] | None, joint_table: FloatArray | None
              ) -> dict[str, float]:
        if joint_table is None:
            assert tables is not None
            return team_scores(model, tables)
        return joint_scores(model, joint_table)

    with RunLifecycle.start(
            args.runs_dir, args.run_name,
            f"{env_name(args)}__{args.algorithm}__{args.intruder}__{args.seed}",
            resume=plan.run_dir, checkpoint_every=args.checkpoint_every) as run:
        run_dir = run.run_dir
        last: list[_Snapshot] = []  # the state after the latest iteration of this session
        observations: list[TeamObservations] = []
        keep = keeps_best(args.intruder)
        best = _BestActor()

        def write_checkpoint(snapshot: _Snapshot) -> None:
            meta = _network_metadata(args, observations[0], snapshot.iterations,
                                     snapshot.iterations * per_iteration)
            _save_checkpoint(run_dir / MARL_CHECKPOINT, snapshot, meta, history)

        def record(update: MarlUpdate) -> None:
            assert update.observations is not None
            exact = score(update.tables, joint_table_of(update.actor, update.observations))
            # flat numbers, as the SB3 trainer's curve (agents.runs.check_history reads both)
            point = {"update": update.iteration, "timesteps": update.steps,
                     "mean_reward": update.mean_reward, "exact_value": exact[args.intruder],
                     **{f"exact_{name}": value for name, value in exact.items()}}
            history.append(point)
            if keep:
                best.offer(update.iteration, exact, args.intruder, update.actor)
            watch.point(update.steps, exact, exact[args.intruder], update.mean_reward)
            observations[:] = [update.observations]
            last[:] = [_snapshot(update.actor, update.critic, update.optimiser,
                                 update.iteration, len(history))]
            if run.schedule.due(update.steps):
                run.checkpoint(lambda: write_checkpoint(last[0]))
            if on_update is not None:
                table = (update.tables or [np.zeros((1, 2))])[0]
                on_update(UpdateInfo(run_dir=run_dir, update=update.iteration,
                                     timesteps=update.steps, exact_value=exact[args.intruder],
                                     mean_reward=update.mean_reward,
                                     straight_table=table.tolist(), intruder=args.intruder,
                                     exact=exact))

        def keep_what_was_learned() -> None:
            if last and last[0].iterations > done_before:
                run.checkpoint(lambda: write_checkpoint(last[0]))

        run.write_config(run_config(
            dataclasses.asdict(args), env=env_name(args),
            # robot 0's section: the key every run folder has
            section=model.robot_section(0), choices=getattr(plan, "choices", ()),
            gamma=settings.gamma, gae_lambda=settings.gae_lambda, algorithm=args.algorithm,
            marl=dataclasses.asdict(settings), model=_model_json(model)))
        watch = _RunWatch(run_dir, args, max(1, settings.total_steps // per_iteration)
                          * per_iteration, done_before * per_iteration)
        run.schedule.start(done_before * per_iteration)
        try:
            with run.training(on_stop=keep_what_was_learned), warnings.catch_warnings():
                # advantages are normalised over every robot's samples together, as SB3's
                # PPO normalises a minibatch: TorchRL's note that it could exclude the agent
                # axis
                warnings.filterwarnings("ignore", message="You requested advantage normali")
                result = train_marl(settings, model, on_update=record, start=start)
        finally:
            watch.close()
        steps = result.iterations * per_iteration
        meta = _network_metadata(args, result.observations, result.iterations, steps)
        final = _snapshot(result.actor, result.critic, result.optimiser, result.iterations,
                          len(history))
        final_joint_table = joint_table_of(result.actor, result.observations)
        exact = score(result.tables, final_joint_table)
        final_exact = dict(exact)
        kept = best.restore(result.actor, exact[args.intruder])
        if kept is not None:  # the saved actor is the best one seen (the checkpoint: the last)
            if result.tables is not None:
                result.tables = read_tables(result.actor, result.observations)
            final_joint_table = joint_table_of(result.actor, result.observations)
            exact = score(result.tables, final_joint_table)

        def write_networks() -> None:
            from agents.learned import safetensors_bytes
            from analytic.files import write_bytes_atomic

            write_bytes_atomic(run_dir / ACTOR, safetensors_bytes(
                result.actor.state_dict(),
                {"format": NETWORK_FORMAT, "network": "actor", **meta}))
            write_bytes_atomic(run_dir / CRITIC, safetensors_bytes(
                result.critic.state_dict(),
                {"format": NETWORK_FORMAT, "network": "critic", **meta}))
            _save_checkpoint(run_dir / MARL_CHECKPOINT, final, meta, history)

        tables = result.tables or []
        metrics = run_metrics(plan.metrics, dataclasses.asdict(args), {
            "algorithm": args.algorithm, "exact": dict(exact), "timesteps": steps,
            "resumed_from": done_before * per_iteration, "updates": result.iterations,
            "wall_seconds_this_session": time.time() - began,
            "num_envs": settings.num_fences * model.num_robots, "history": history,
            **({"keep_best": {"final_exact": final_exact, "kept_update": (
                result.iterations if kept is None else kept),
                "kept_exact_value": exact[args.intruder]}} if keep else {})},
            model=_model_json(model), team_scores={
                "exact": exact, "intruder": args.intruder,
                "tables": [t.tolist() for t in tables]})
        run.commit(write_networks, metrics)

        def evaluate(folder: Path) -> Any:
            from agents.evaluation import TeamReportWriter, evaluate_team

            evaluation = evaluate_team(model, exact, algorithm=args.algorithm,
                                       observe=args.observe, intruder=args.intruder,
                                       model_json=_model_json(model),
                                       policies=[t.tolist() for t in tables] or None,
                                       joint_policy=final_joint_table)
            metrics["team_evaluation"] = evaluation.to_json()
            write_json(folder / METRICS, metrics)
            if isinstance(report, TeamReportWriter):
                report.write_team(folder, evaluation, history)
            return evaluation

        evaluation = run.hand_over(evaluate) if args.evaluate else None
    return TrainResult(run_dir=run_dir, exact_value=float(exact[args.intruder]),
                       straight_table=tables[0].tolist() if tables else [],
                       config=dataclasses.asdict(args), timesteps=steps, exact=exact,
                       team_tables=[t.tolist() for t in tables], team_evaluation=evaluation)


def load_actor(run_dir: str | Path) -> tuple[Any, TeamObservations, FenceModel]:
    """The trained actor of an IPPO / MAPPO run folder, its observations and its fence.

    Reads ``config.json`` and ``actor.safetensors`` (checked, nothing executed).
    """
    from agents.learned import read_safetensors
    from agents.runs import read_config

    folder = Path(run_dir)
    config = read_config(folder)
    args = Args.from_saved(config["args"])
    model = fence_of(args)
    settings = marl_args(args, model)
    observe = TeamObservations(model, settings.observe)
    actor, _ = build_modules(settings, model, observe.size)
    tensors, _ = read_safetensors(folder / ACTOR, NETWORK_FORMAT, "run_dir")
    actor.load_state_dict(tensors)
    return actor, observe, model
