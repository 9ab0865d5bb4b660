"""Adapters: the actors of the MARL libraries as policies :func:`fence_env.score_policy` asks.

Each adapter returns a function ``policy(agent, observations) -> probabilities (M, 2)``
(column 0 = straight, the env's action 0) over the observations the env emits, so that
``score_policy(env, adapter(actor))`` scores what the library trained:

* :func:`torch_module_policy`: a plain ``torch.nn.Module`` over observations (logits or
  probabilities of the two actions);
* :func:`sb3_policy`: a Stable-Baselines3 model or policy (also trained on the SuperSuit
  stack, and the network of a ``train.py --algorithm sb3-ppo`` or ``aggregated-ppo`` run);
* :func:`torchrl_policy`: a TorchRL actor over ``PettingZooWrapper``'s keys (group
  ``"robot"``), also BenchMARL's experiment policy (:func:`benchmarl_policy`);
* :func:`tianshou_policy`: a Tianshou policy (one for all robots, or one per robot);
* :func:`rllib_policy`: an RLlib ``RLModule`` (or a ``MultiRLModule``), as its env runners act;
* :func:`agilerl_policy`: an AgileRL multi-agent algorithm with stochastic actors (IPPO);
* :func:`marl_policy`: the actor of this project's IPPO / MAPPO runs (its observations are its
  own layout, so the adapter translates the env's);
* :func:`table_policy`: straight-probability tables (per robot, or joint), e.g. from JSON.

Every library is imported only inside its adapter (RLlib, AgileRL and BenchMARL live in other
virtual environments). :func:`run_policy` loads a run folder of this project (data only:
safetensors and JSON, nothing that can run code).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from analytic.errors import ParameterError
from analytic.model import FenceModel, FloatArray, IntArray, flat_state, state_parts, turn_axis

__all__ = ["agilerl_policy", "benchmarl_policy", "marl_policy", "rllib_policy", "run_env",
           "run_policy", "sb3_policy", "table_policy", "tianshou_policy",
           "torch_module_policy", "torchrl_policy"]

Policy = Callable[[str, NDArray[np.float32]], FloatArray]


def _two_columns(straight: Any) -> FloatArray:
    p = np.asarray(straight, dtype=np.float64).reshape(-1)
    return np.stack([p, 1.0 - p], axis=1)


def _probs_of_logits(logits: Any) -> FloatArray:
    import torch

    return torch.softmax(logits.double(), dim=-1).detach().cpu().numpy()


def _robot_index(agent: str, agents: Sequence[str] | None) -> int:
    if agents is not None:
        return list(agents).index(agent)
    try:
        return int(agent.rsplit("_", 1)[1])
    except (IndexError, ValueError):
        raise ParameterError("agent", f"agent {agent!r} is not a robot name robot_<r>") from None


# ----------------------------------------------------------------------------- torch
def torch_module_policy(module: Any, *, output: str = "logits",
                        preprocess: Callable[[NDArray[np.float32]], Any] | None = None
                        ) -> Policy:
    """A ``torch.nn.Module`` mapping observations (M, obs_dim) to two values per row.

    Parameters
    ----------
    module : torch.nn.Module, or a mapping robot name -> module (one network per robot)
    output : {"logits", "probs"}
        What the module returns: logits of (straight, turn), or their probabilities.
    preprocess : callable, optional
        Maps the env's observations to the module's input (e.g. dropping a padding).
    """
    import torch

    if output not in ("logits", "probs"):
        raise ParameterError("output", f"output must be 'logits' or 'probs', got {output!r}")

    def policy(agent: str, observations: NDArray[np.float32]) -> FloatArray:
        net = module[agent] if isinstance(module, Mapping) else module
        x = preprocess(observations) if preprocess is not None else observations
        device = next(iter(net.parameters()), torch.zeros(())).device
        with torch.no_grad():
            out = net(torch.as_tensor(np.asarray(x), dtype=torch.float32, device=device))
        if output == "logits":
            return _probs_of_logits(out)
        return out.double().cpu().numpy()

    return policy


# ----------------------------------------------------------------------------- SB3
def sb3_policy(model: Any, *, preprocess: Callable[[NDArray[np.float32]], Any] | None = None
               ) -> Policy:
    """A Stable-Baselines3 model (``PPO``, ...), its ``ActorCriticPolicy``, or this project's
    :class:`agents.learned.LearnedPolicy`: the action distribution's probabilities, in eval
    mode (what SB3's ``predict`` samples from). One policy for every robot, as SuperSuit's
    vector env trains it."""
    import torch

    net = getattr(model, "policy", model)
    if not hasattr(net, "get_distribution"):
        raise ParameterError("model", f"model must be an SB3 model or policy with "
                                      f"get_distribution, got {type(model).__name__}")

    def policy(agent: str, observations: NDArray[np.float32]) -> FloatArray:
        x = preprocess(observations) if preprocess is not None else observations
        flat = torch.as_tensor(np.asarray(x), device=net.device)
        was_training = net.training
        net.set_training_mode(False)
        try:
            with torch.no_grad():
                probs = net.get_distribution(flat).distribution.probs
        finally:
            net.set_training_mode(was_training)
        return probs.detach().cpu().numpy().astype(np.float64)

    return policy


# ----------------------------------------------------------------------------- TorchRL
def torchrl_policy(actor: Any, *, group: str = "robot", agents: Sequence[str] | None = None,
                   observation_key: str = "observation") -> Policy:
    """A TorchRL actor over ``PettingZooWrapper``'s keys: ``(group, observation_key)`` of
    shape (M, n_agents, obs_dim) in, a distribution (``get_dist``) or ``(group, "logits")`` /
    ``(group, "probs")`` out.

    Every agent's slot holds the asked robot's observations and the robot's own slot is read,
    so a decentralised actor (shared or per-agent parameters) gives each robot its policy; a
    masked actor (BenchMARL's) gets ``(group, "action_mask")`` all true.
    ``agents``: the group's agents in order (default: ``robot_<r>`` is slot r).
    """
    import torch
    from tensordict import TensorDict

    def policy(agent: str, observations: NDArray[np.float32]) -> FloatArray:
        r = _robot_index(agent, agents)
        n = len(agents) if agents is not None else _group_size(actor, r)
        obs = torch.as_tensor(observations, dtype=torch.float32)
        # every action allowed: actors over the env's masked spec (BenchMARL's, TorchRL's
        # MaskedCategorical) need a mask; the free states read off here allow both actions
        td = TensorDict({(group, observation_key): obs[:, None, :].expand(-1, n, -1),
                         (group, "action_mask"): torch.ones(obs.shape[0], n, 2,
                                                            dtype=torch.bool)},
                        batch_size=[obs.shape[0]])
        with torch.no_grad():
            get_dist = getattr(actor, "get_dist", None)
            if callable(get_dist):
                probs = get_dist(td).probs
            else:
                out = actor(td)
                probs = out[(group, "probs")] if (group, "probs") in out.keys(True) else \
                    torch.softmax(out[(group, "logits")], dim=-1)
        return probs[:, r].double().cpu().numpy()

    return policy


def _group_size(actor: Any, robot: int) -> int:
    """Agents of a TorchRL actor's group: its MultiAgentMLP's ``n_agents`` (else robot + 1)."""
    for module in getattr(actor, "modules", lambda: [])():
        n = getattr(module, "n_agents", None)
        if isinstance(n, int):
            return n
    return robot + 1


def benchmarl_policy(experiment: Any, *, group: str = "robot",
                     agents: Sequence[str] | None = None) -> Policy:
    """BenchMARL's experiment policy (``experiment.policy``, a TorchRL actor over the task's
    group keys): :func:`torchrl_policy` of it."""
    actor = getattr(experiment, "policy", experiment)
    return torchrl_policy(actor, group=group, agents=agents)


# ----------------------------------------------------------------------------- Tianshou
def tianshou_policy(policy: Any, *, agents: Sequence[str] | None = None) -> Policy:
    """A Tianshou policy, one for every robot, or a mapping robot name -> policy (e.g. a
    ``MultiAgentPolicy``'s ``policies``), or an algorithm with ``.policy``.

    A policy whose ``forward(batch)`` gives a distribution (``dist``: PPO's, Reinforce's actor
    policies) is scored by its probabilities; one without (DQN's Q-learning policy, greedy at
    inference) by its actions ``act``, a deterministic policy.
    """
    import torch
    from tianshou.data import Batch

    def one(agent: str) -> Any:
        found = policy
        if isinstance(found, Mapping):
            found = found[agent]
        inner = getattr(found, "policies", None)
        if isinstance(inner, Mapping):
            found = inner[agent]
        return getattr(found, "policy", found) if not hasattr(found, "forward") else found

    def call(agent: str, observations: NDArray[np.float32]) -> FloatArray:
        net = one(agent)
        batch = Batch(obs=observations, info=Batch())
        with torch.no_grad():
            out = net(batch)
        dist = getattr(out, "dist", None)
        if dist is not None and hasattr(dist, "probs"):
            return dist.probs.double().cpu().numpy()
        act = out.act
        return np.asarray(act.cpu().numpy() if hasattr(act, "cpu") else act)

    return call


# ----------------------------------------------------------------------------- RLlib
#: module id of the robots' shared policy in this project's RLlib set-ups (and RLlib examples)
RLLIB_ROBOT_MODULE = "robot"


def rllib_policy(module: Any, *, module_of: Callable[[str], str] | None = None,
                 explore: bool = True,
                 preprocess: Callable[[NDArray[np.float32]], Any] | None = None) -> Policy:
    """An RLlib ``RLModule`` of the new API stack, as RLlib's env runners act with it.

    RLlib's sampler (its ``GetActions`` connector) builds the module's action distribution
    from ``action_dist_inputs`` with the module's own distribution class and samples from it;
    this adapter reads the same distribution's probabilities instead of sampling:

    * ``explore=True`` (the default): ``forward_exploration`` and
      ``get_exploration_action_dist_cls()``, the stochastic policy the env runners sample while
      training (PPO's); the probabilities are the distribution's ``logp`` of each action;
    * ``explore=False``: ``forward_inference``, ``get_inference_action_dist_cls()`` and its
      ``to_deterministic()``, what RLlib's evaluation (``explore=False``) does: the greedy
      actions, a deterministic policy.

    A module that outputs ``actions`` itself (no distribution inputs) is read by its actions.

    Parameters
    ----------
    module : RLModule, MultiRLModule or mapping module id -> RLModule
        One module for every robot, or several (``algo.env_runner.module``).
    module_of : callable, optional
        The module id of a robot (the run's policy mapping). Default: the robot's own name
        if it is a module id, else ``"robot"`` (the project's shared robot policy), else the
        only module.
    explore : bool
    preprocess : callable, optional
        Maps the env's observations to the module's ``obs`` (what an env-to-module connector
        of the run did, e.g. a running mean-std filter); default: the observations as they are.

    Raises
    ------
    ValueError (ParameterError)
        Naming ``module`` for a stateful (recurrent) module, whose actions depend on more than
        the observation, and ``module_of`` for a robot with no module.
    """
    import torch

    keys_of = getattr(module, "keys", None)
    keys = [str(key) for key in keys_of()] if callable(keys_of) else None

    def pick(agent: str) -> Any:
        if keys is None:
            return module
        if module_of is not None:
            key = module_of(agent)
        elif agent in keys:
            key = agent
        elif RLLIB_ROBOT_MODULE in keys:
            key = RLLIB_ROBOT_MODULE
        elif len(keys) == 1:
            key = keys[0]
        else:
            raise ParameterError("module_of", f"module_of: no module for {agent!r} among "
                                              f"{keys}; pass the run's policy mapping")
        if key not in keys:
            raise ParameterError("module_of", f"module_of({agent!r}) gave {key!r}, not a "
                                              f"module id of {keys}")
        return module[key]

    def policy(agent: str, observations: NDArray[np.float32]) -> Any:
        net = pick(agent)
        stateful = getattr(net, "is_stateful", None)
        if callable(stateful) and stateful():
            raise ParameterError("module", f"module: the module of {agent!r} is stateful "
                                           f"(recurrent): its actions depend on its state, "
                                           f"not only on the observation")
        x = preprocess(observations) if preprocess is not None else observations
        device = next(iter(net.parameters()), torch.zeros(())).device
        batch = {"obs": torch.as_tensor(np.asarray(x), dtype=torch.float32, device=device)}
        with torch.no_grad():
            if explore:
                out = net.forward_exploration(batch)
                dist_cls = net.get_exploration_action_dist_cls()
            else:
                out = net.forward_inference(batch)
                dist_cls = net.get_inference_action_dist_cls()
            if "action_dist_inputs" not in out:
                return _numpy(out["actions"])
            # float64 logits: the probabilities to the last digit (float32 logp loses 1e-8)
            dist = dist_cls.from_logits(out["action_dist_inputs"].double())
            if not explore:
                return _numpy(dist.to_deterministic().sample())
            rows = batch["obs"].shape[0]
            logp = [dist.logp(torch.full((rows,), a, dtype=torch.long, device=device))
                    for a in (0, 1)]
        return torch.stack(logp, dim=1).exp().cpu().numpy()

    return policy


def _numpy(values: Any) -> NDArray[Any]:
    """A tensor (or array) as a numpy array on the CPU."""
    detach = getattr(values, "detach", None)
    return np.asarray(detach().cpu().numpy() if callable(detach) else values)


# ----------------------------------------------------------------------------- AgileRL
def agilerl_policy(algorithm: Any) -> Policy:
    """An AgileRL multi-agent algorithm whose actors hold an action distribution (IPPO's
    ``StochasticActor``), as its ``get_action`` acts: the probabilities of the distribution it
    samples from.

    Per robot, as ``get_action`` does: the actor of the robot's network id
    (``algorithm.get_network_id``: AgileRL groups ``robot_0``, ``robot_1`` as ``robot`` when the
    ids share a prefix), the observations through ``algorithm.preprocess_observation``, the
    actor's encoder (``extract_features``) and the logits of its distribution head; the
    probabilities are that head's distribution's ``log_prob`` of each action, from float64
    logits. No action mask is applied: where a robot has a choice the env's mask allows both
    actions.

    Parameters
    ----------
    algorithm : an AgileRL multi-agent algorithm (``agilerl.algorithms.IPPO``, ...)

    Raises
    ------
    ValueError (ParameterError)
        Naming ``algorithm`` for an actor without a distribution head (MADDPG's and MATD3's
        deterministic actors, whose discrete actions are an argmax over noisy outputs).
    """
    import torch

    actors = getattr(algorithm, "actors", None)
    if actors is None or not hasattr(algorithm, "preprocess_observation"):
        raise ParameterError("algorithm", f"algorithm must be an AgileRL multi-agent "
                                          f"algorithm with actors, got "
                                          f"{type(algorithm).__name__}")

    def network_id(agent: str) -> str:
        get = getattr(algorithm, "get_network_id", None)
        found = str(get(agent)) if callable(get) else agent
        if found not in actors:
            raise ParameterError("algorithm", f"algorithm: no actor for {agent!r} (its network "
                                              f"id {found!r}; actors: {list(actors)})")
        return found

    def policy(agent: str, observations: NDArray[np.float32]) -> FloatArray:
        key = network_id(agent)
        actor = actors[key]
        head = getattr(actor, "head_net", None)
        if head is None or not hasattr(head, "get_distribution") \
                or not hasattr(actor, "extract_features"):
            raise ParameterError("algorithm", f"algorithm: the actor of {agent!r} "
                                              f"({type(actor).__name__}) has no action "
                                              f"distribution to read (IPPO's StochasticActor "
                                              f"has one)")
        obs = algorithm.preprocess_observation({agent: observations}, [key])[key]
        with torch.no_grad():
            # the head's own path (forward without sampling), so no random draw is consumed
            head(actor.extract_features(obs), sample=False)
            logits = head.dist.logits
            dist = head.get_distribution(logits.double())  # float64: probabilities exact
            rows = logits.shape[0]
            logp = [dist.log_prob(torch.full((rows,), a, dtype=torch.long,
                                             device=logits.device)) for a in (0, 1)]
        return torch.stack(logp, dim=1).exp().cpu().numpy()

    return policy


# ----------------------------------------------------------------------------- tables
def table_policy(env: object, tables: Sequence[ArrayLike] | None = None, *,
                 joint_states: ArrayLike | None = None,
                 joint_table: ArrayLike | None = None) -> Policy:
    """A policy given as straight-probability tables, over the env's observations.

    Parameters
    ----------
    env : the fence_patrol_v0 env it acts in (its observations are decoded)
    tables : one (d_r, 2) array per robot (own observations)
    joint_states, joint_table : (n, k, 3) ``(pos, h, c)`` per robot and (n, k)
        Team observations: each robot's straight-probability in each listed joint state; a
        joint state asked that is not listed is refused (ParameterError naming
        ``joint_states``).
    """
    from fence_env.scoring import _env_view, decode_observations

    view = _env_view(env)
    model = view.model
    width = turn_axis(model.tau)
    if (tables is None) == (joint_table is None):
        raise ParameterError("tables", "give exactly one of tables and joint_table")
    if tables is not None:
        lengths = model.territory_lengths
        if len(tables) != model.num_robots:
            raise ParameterError("tables", f"tables must hold one (d_r, 2) table per robot "
                                           f"({model.num_robots}), got {len(tables)}")
        flat_tables = []
        for r, (table, d_r) in enumerate(zip(tables, lengths, strict=True)):
            try:
                arr = np.asarray(table, dtype=np.float64)
            except (TypeError, ValueError):
                raise ParameterError("tables", f"tables[{r}] must be an array of numbers "
                                               f"({d_r}, 2), got {table!r}") from None
            if arr.shape != (d_r, 2):
                raise ParameterError("tables", f"tables[{r}] must have shape ({d_r}, 2) (robot "
                                               f"{r}'s territory), got shape {arr.shape}")
            if not ((arr >= 0) & (arr <= 1)).all():
                raise ParameterError("tables", f"tables[{r}] must hold probabilities in "
                                               f"[0, 1], got values from {arr.min()!r} to "
                                               f"{arr.max()!r}")
            flat_tables.append(np.repeat(arr.reshape(-1), width))  # by flat state

        def own(agent: str, observations: NDArray[np.float32]) -> FloatArray:
            r = view.robots.index(agent)
            flat = decode_observations(env, observations)
            if flat.ndim == 2:
                flat = flat[:, r]
            return _two_columns(flat_tables[r][flat])

        return own
    try:
        states = np.asarray(joint_states, dtype=np.int64)
        table = np.asarray(joint_table, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError("joint_table", "joint_states and joint_table must be arrays of "
                                            "numbers") from None
    k = model.num_robots
    if states.ndim != 3 or states.shape[1:] != (k, 3) or table.shape != (states.shape[0], k):
        raise ParameterError("joint_table", f"joint_states must have shape (n, {k}, 3) and "
                                            f"joint_table (n, {k}); got {states.shape} and "
                                            f"{table.shape}")
    if not ((table >= 0) & (table <= 1)).all():
        raise ParameterError("joint_table", "joint_table must hold probabilities in [0, 1]")
    flat = flat_state(states[..., 0], states[..., 1], states[..., 2], width)
    index = {tuple(row): i for i, row in enumerate(flat.tolist())}

    def joint(agent: str, observations: NDArray[np.float32]) -> FloatArray:
        r = view.robots.index(agent)
        codes = decode_observations(env, observations)
        if codes.ndim != 2:
            raise ParameterError("joint_table", "a joint table needs an env with "
                                                "observe='team'")
        rows = []
        for row in codes.tolist():
            i = index.get(tuple(row))
            if i is None:
                raise ParameterError("joint_states", f"joint_states: the joint state "
                                                     f"{_triples(row, width)} is asked but "
                                                     f"not listed")
            rows.append(i)
        return _two_columns(table[rows, r])

    return joint


def _triples(flat: Sequence[int], width: int) -> list[tuple[int, int, int]]:
    pos, h, c = state_parts(np.asarray(flat, dtype=np.int64).reshape(-1), width)
    return list(zip(pos.tolist(), h.tolist(), c.tolist(), strict=True))


# ----------------------------------------------------------------------------- this project
def marl_policy(actor: Any, observations: Any, env: object) -> Policy:
    """The actor of an IPPO / MAPPO run (:func:`agents.training.marl.load_actor`) over the
    env's observations: each is decoded to its states and re-encoded in the actor's layout
    (:class:`agents.training.marl.TeamObservations`); with own observations the other robots
    sit at state 0, as the run's read-off does, so the probabilities are the run's own."""
    from agents.training.marl import straight_probabilities
    from fence_env.scoring import _env_view, decode_observations

    view = _env_view(env)
    k = view.model.num_robots

    def policy(agent: str, obs: NDArray[np.float32]) -> FloatArray:
        r = view.robots.index(agent)
        flat = decode_observations(env, obs)
        if flat.ndim == 1:
            joint = np.zeros((flat.size, k), dtype=np.int64)
            joint[:, r] = flat
        else:
            joint = flat
        straight = np.clip(straight_probabilities(actor, observations(joint))[:, r], 0.0, 1.0)
        return _two_columns(straight)

    return policy


def run_env(run_dir: str | Path) -> dict[str, Any]:
    """The ``fence_patrol_v0.parallel_env`` keyword arguments of a run folder's fence (its
    ``config.json``) and the observations it trained on."""
    from agents.runs import read_config
    from agents.training.patrol import Args, _fence

    config = read_config(Path(run_dir), "run_dir")
    try:
        args = Args.from_saved(config["args"])
        model = _fence(args)
    except (KeyError, TypeError, ValueError) as err:
        raise ParameterError("run_dir", f"{run_dir}: bad settings in config.json "
                                        f"({str(err).splitlines()[0]})") from None
    observe = str(config.get("marl", {}).get("observe", "own"))
    return env_kwargs(model, observe)


def env_kwargs(model: FenceModel, observe: str = "own") -> dict[str, Any]:
    """Keyword arguments of ``fence_patrol_v0.parallel_env`` for a fence model."""
    kwargs: dict[str, Any] = {"num_segments": model.num_segments,
                              "num_robots": model.num_robots, "tau": model.tau,
                              "penetration_time": model.penetration_time,
                              "topology": model.topology, "coupling": model.coupling,
                              "observe": observe}
    if model.sensing is not None:
        kwargs["sensing"] = dict(model.sensing_profile)
    else:
        kwargs["p_detect"] = model.p_detect
    if not model.is_partition or model.num_segments % model.num_robots:
        kwargs["territories"] = tuple(tuple(t) for t in model.territories)
    return kwargs


def run_policy(run_dir: str | Path, env: object) -> Policy:
    """The learned policy of a run folder of any trainer, over ``env``'s observations.

    ``sb3-ppo`` and ``aggregated-ppo`` runs: ``model.safetensors`` (:func:`sb3_policy` of the
    rebuilt network); ``ippo`` / ``mappo``: ``actor.safetensors`` (:func:`marl_policy`). Only
    safetensors and JSON are read, each checked (:mod:`agents.runs`); a pickle or zip is
    refused without being opened.
    """
    from agents.runs import MODEL, read_config, refuse_legacy_files

    folder = Path(run_dir)
    config = read_config(folder, "run_dir")
    algorithm = str(config.get("algorithm", config.get("args", {}).get("algorithm", "")))
    if algorithm in ("ippo", "mappo"):
        from agents.training.marl import load_actor

        actor, observations, _ = load_actor(folder)
        return marl_policy(actor, observations, env)
    refuse_legacy_files(folder, MODEL, "run_dir")
    from agents.learned import LearnedPolicy
    from agents.training.patrol import Args, _fence

    model = _fence(Args.from_saved(config["args"]))
    if not (folder / MODEL).is_file():
        raise ParameterError("run_dir", f"run_dir {str(run_dir)!r} has no {MODEL} (training "
                                        f"not finished? resume it with train.py --resume)")
    learned = LearnedPolicy.load(folder / MODEL, model.robot_section(0))
    return sb3_policy(learned)


def flat_of_triples(states: ArrayLike, tau: int) -> IntArray:
    """Flat states ``(pos * 2 + h) * max(tau, 1) + c`` of ``(..., 3)`` triples."""
    arr = np.asarray(states, dtype=np.int64)
    return flat_state(arr[..., 0], arr[..., 1], arr[..., 2], tau)
