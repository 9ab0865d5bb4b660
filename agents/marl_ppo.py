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

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from agents.base import TURN
from analytic.errors import ParameterError
from analytic.model import FenceModel, FloatArray, IntArray, state_parts, turn_axis
from fence_env.engine import FenceEngine

Algorithm = Literal["ippo", "mappo"]
ALGORITHMS: tuple[str, ...] = ("ippo", "mappo")
POLICY_SHARING: tuple[str, ...] = ("shared", "per-robot")
OBSERVE: tuple[str, ...] = ("own", "team")
GROUP = "robot"


@dataclass(frozen=True)
class MarlArgs:
    """Settings of one IPPO / MAPPO run (robot-steps count every robot's step)."""

    algorithm: str = "mappo"
    policy_sharing: str = "shared"
    observe: str = "own"
    intruder: str = "full_knowledge"
    total_steps: int = 200_000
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
    attack_rate: float = 0.5
    max_cycles: int = 512
    seed: int = 0

    def __post_init__(self) -> None:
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
    _start_as_constant(actor_net, args.init_straight)
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[(GROUP, "observation")],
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
        flat = ((pos * 2 + h) * width).reshape(-1)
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


@dataclass
class MarlResult:
    args: MarlArgs
    actor: Any
    critic: Any
    observations: TeamObservations
    tables: list[FloatArray] | None
    history: list[MarlUpdate]


def train_marl(args: MarlArgs, model: FenceModel,
               on_update: Callable[[MarlUpdate], None] | None = None,
               engine_factory: Callable[[FenceModel, int, str, float], FenceEngine] | None = None
               ) -> MarlResult:
    """Train the team with IPPO or MAPPO; returns the networks and the read-off tables."""
    import torch
    from tensordict import TensorDict
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    threads = torch.get_num_threads()
    # The networks are tiny: one thread beats several (which contend with the sampler).
    torch.set_num_threads(1)
    try:
        return _train(args, model, on_update, engine_factory)
    finally:
        torch.set_num_threads(threads)


def _train(args: MarlArgs, model: FenceModel, on_update: Callable[[MarlUpdate], None] | None,
           engine_factory: Callable[[FenceModel, int, str, float], FenceEngine] | None
           ) -> MarlResult:
    import torch
    from tensordict import TensorDict
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    observe = TeamObservations(model, args.observe)
    actor, critic = build_modules(args, model, observe.size)
    loss = ClipPPOLoss(actor_network=actor, critic_network=critic,
                       clip_epsilon=args.clip_epsilon, entropy_coeff=args.ent_coef,
                       normalize_advantage=False)
    loss.set_keys(reward=(GROUP, "reward"), action=(GROUP, "action"),
                  sample_log_prob=(GROUP, "action_log_prob"),
                  value=(GROUP, "state_value"), done=(GROUP, "done"),
                  terminated=(GROUP, "terminated"))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=args.gamma, lmbda=args.gae_lambda)
    optimiser = torch.optim.Adam(loss.parameters(), lr=args.learning_rate)

    k, b, horizon = model.num_robots, args.num_fences, args.rollout_steps
    coordinated = getattr(model, "coupling", "coordinated") == "coordinated"
    make = engine_factory or _default_engine
    engine = make(model, b, args.intruder, args.attack_rate)
    engine.reset(rng)
    elapsed = 0
    iterations = max(1, args.total_steps // (b * k * horizon))
    history: list[MarlUpdate] = []
    tables = read_tables(actor, observe) if args.observe == "own" else None
    _bind_policy(engine, tables)
    for iteration in range(iterations):
        obs = np.zeros((b, horizon, k, observe.size), dtype=np.float32)
        next_obs = np.zeros_like(obs)
        actions = np.zeros((b, horizon, k), dtype=np.int64)
        log_probs = np.zeros((b, horizon, k), dtype=np.float32)
        rewards = np.zeros((b, horizon, k, 1), dtype=np.float32)
        done = np.zeros((b, horizon, 1), dtype=bool)
        current = observe(engine.state)
        for step in range(horizon):
            obs[:, step] = current
            td = TensorDict({(GROUP, "observation"): torch.as_tensor(current)}, batch_size=[b])
            with torch.no_grad():
                logits = actor.module[0](td)[(GROUP, "logits")]
            probs = torch.softmax(logits, dim=-1).numpy().astype(np.float64)
            # The team draws as the model couples it: one uniform per fence ("coordinated",
            # robot r turns iff u >= p_r) or one per robot, so the exact score of the read-off
            # tables describes the patrol that was sampled. (Under the shared uniform the
            # marginal log-probabilities below are an approximation of the joint one.)
            shape = (b, 1) if coordinated else (b, k)
            action = (rng.random(shape) >= probs[..., 0]).astype(np.int64)
            actions[:, step] = action
            chosen = np.take_along_axis(probs, action[..., None], axis=-1)[..., 0]
            log_probs[:, step] = np.log(np.maximum(chosen, 1e-30))
            result = engine.step(action == TURN, rng)
            rewards[:, step, :, 0] = np.asarray(result.rewards, dtype=np.float32)
            elapsed += 1
            following = observe(engine.state)
            next_obs[:, step] = following
            if elapsed >= args.max_cycles:  # truncated, not terminated: bootstrap the value
                done[:, step] = True
                engine.reset(rng)
                elapsed = 0
                following = observe(engine.state)
            current = following
        t = torch.as_tensor
        done_agents = np.broadcast_to(done[..., None], (b, horizon, k, 1)).copy()
        data = TensorDict({
            (GROUP, "observation"): t(obs),
            (GROUP, "action"): t(actions),
            (GROUP, "action_log_prob"): t(log_probs),
            ("next", GROUP, "observation"): t(next_obs),
            ("next", GROUP, "reward"): t(rewards),
            ("next", GROUP, "done"): t(done_agents),
            ("next", GROUP, "terminated"): torch.zeros(b, horizon, k, 1, dtype=torch.bool),
            ("next", "done"): t(done.copy()),
            ("next", "terminated"): torch.zeros(b, horizon, 1, dtype=torch.bool),
        }, batch_size=[b, horizon])
        with torch.no_grad():
            loss.value_estimator(data, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)
        flat = data.reshape(-1)
        size = flat.batch_size[0]
        minibatch = max(1, size // args.minibatches)
        generator = torch.Generator().manual_seed(args.seed * 100_003 + iteration)
        for _ in range(args.epochs):
            order = torch.randperm(size, generator=generator)
            for start in range(0, size, minibatch):
                batch = flat[order[start:start + minibatch]]
                parts = loss(batch)
                total = parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]
                optimiser.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 0.5)
                optimiser.step()
        tables = read_tables(actor, observe) if args.observe == "own" else None
        _bind_policy(engine, tables)
        update = MarlUpdate(iteration=iteration + 1,
                            steps=(iteration + 1) * b * k * horizon,
                            mean_reward=float(rewards.mean()), tables=tables)
        history.append(update)
        if on_update is not None:
            on_update(update)
    return MarlResult(args=args, actor=actor, critic=critic, observations=observe,
                      tables=tables, history=history)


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
