"""RLlib multi-agent training of the fence-patrol game (``make test-rllib`` sets up its venv).

RLlib 2.60 pins ``gymnasium==1.2.2`` while the project's main venv has 1.4, so RLlib lives in
its own virtual environment (``.venv-rllib``, made by ``make test-rllib`` from
``constraints/rllib.txt``); the project's pin is the range ``>=1.2.2,<1.5`` so that the same
package installs in both. Nothing here is imported by the rest of the project.

Two set-ups, both PPO on RLlib's new API stack:

* ``game="two_sided"``: the robots share one policy (``"robot"``) and the intruder agent
  (``parallel_env(intruder="agent", intruder_view=...)``) has its own (``"intruder"``), an
  action-masking module over its ``Dict`` observation;
* ``game="robots"``: the robots alone against a scripted intruder (default
  ``full_knowledge_timed``), for comparison with SB3.

Frictions of RLlib's own PettingZoo wrapper that :class:`RLlibFenceEnv` fixes:

* ``ParallelPettingZooEnv`` takes the agents from a ``set``, so their order changes from one
  process to the next; here they keep the env's order (robots, then the intruder);
* its ``render()`` calls ``render(self.render_mode)``, which PettingZoo's API (and this env)
  does not take; here ``render()`` calls the env's ``render()``;
* RLlib's masking example reads the key ``"observations"``, PettingZoo's convention is
  ``"observation"``; the intruder's dict is renamed on the way;
* the scripted intruders, and the stationary start of the intruder-agent env, need the robots'
  current table: after every training iteration :func:`push_patrol_table` reads the table off
  the robot policy and sends it to the env of every env runner (``foreach_env``), not only the
  local one.

Ray's temporary files and RLlib's logs go under the run folder, never under HOME (Ray's temp
dir moves to a short folder of the system's temp dir, linked from the run folder, when the run
folder's path is too long for Ray's sockets).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.ray_token import token_file

GAMES: tuple[str, ...] = ("two_sided", "robots")
#: longest Ray temp dir path kept in the run folder (Ray adds ~60 bytes of socket path)
RAY_TMP_MAX = 40
ROBOT_POLICY = "robot"
INTRUDER_POLICY = "intruder"


def _multi_agent_env_base() -> type:
    from ray.rllib.env.multi_agent_env import MultiAgentEnv

    return MultiAgentEnv


def make_env_class() -> type:
    """:class:`RLlibFenceEnv` (built lazily, as it subclasses RLlib's ``MultiAgentEnv``)."""
    import gymnasium as gym

    base = _multi_agent_env_base()

    class RLlibFenceEnv(base):  # type: ignore[misc, valid-type]
        """The fence-patrol parallel env as an RLlib ``MultiAgentEnv`` (see the module doc)."""

        def __init__(self, config: dict[str, Any] | None = None) -> None:
            import fence_env

            super().__init__()
            kwargs = dict(config or {})
            self.par_env = fence_env.parallel_env(**kwargs)
            self.possible_agents = list(self.par_env.possible_agents)  # ordered, not a set
            self.agents = list(self.possible_agents)
            spaces = {}
            for agent in self.possible_agents:
                space = self.par_env.observation_space(agent)
                if isinstance(space, gym.spaces.Dict):
                    space = gym.spaces.Dict({"observations": space["observation"],
                                             "action_mask": gym.spaces.Box(
                                                 0.0, 1.0, space["action_mask"].shape,
                                                 dtype=np.float32)})
                spaces[agent] = space
            self.observation_spaces = spaces
            self.action_spaces = {a: self.par_env.action_space(a) for a in self.possible_agents}
            self.observation_space = gym.spaces.Dict(spaces)
            self.action_space = gym.spaces.Dict(self.action_spaces)
            self.render_mode = self.par_env.render_mode

        @staticmethod
        def _convert(obs: dict[str, Any]) -> dict[str, Any]:
            out = {}
            for agent, value in obs.items():
                if isinstance(value, dict):
                    value = {"observations": value["observation"],
                             "action_mask": value["action_mask"].astype(np.float32)}
                out[agent] = value
            return out

        @staticmethod
        def _plain_infos(infos: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
            return {a: {k: v for k, v in info.items() if k != "action_mask"}
                    for a, info in infos.items()}

        def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
                  ) -> tuple[dict[str, Any], dict[str, Any]]:
            obs, infos = self.par_env.reset(seed=seed, options=options)
            self.agents = list(self.par_env.agents)
            return self._convert(obs), self._plain_infos(infos)

        def step(self, action_dict: dict[str, Any]) -> tuple[Any, ...]:
            obs, rewards, terms, truncs, infos = self.par_env.step(action_dict)
            terms["__all__"] = all(terms.values())
            truncs["__all__"] = all(truncs.values())
            self.agents = list(self.par_env.agents)
            return self._convert(obs), rewards, terms, truncs, self._plain_infos(infos)

        def render(self) -> Any:
            return self.par_env.render()

        def set_defender_policy(self, table: Any) -> None:
            self.par_env.set_defender_policy(table)

        def close(self) -> None:
            self.par_env.close()

    return RLlibFenceEnv


def robot_table(module: Any, env_config: dict[str, Any]) -> NDArray[np.float64]:
    """Straight-probabilities (d, 2) of the robot policy's module at the free states."""
    import torch

    import fence_env
    from agents.base import free_state_observations

    env = fence_env.parallel_env(**{k: v for k, v in env_config.items()
                                    if k not in ("intruder", "intruder_view", "patrol_start")})
    obs = free_state_observations(env.model.section)  # (d, 2, obs)
    d = obs.shape[0]
    with torch.no_grad():
        out = module.forward_inference({"obs": torch.as_tensor(obs.reshape(2 * d, -1))})
        logits = out["action_dist_inputs"]
        probs = torch.softmax(logits, dim=-1)[:, 0].numpy()  # action 0 = straight
    return probs.reshape(d, 2).astype(np.float64)


def push_patrol_table(algo: Any, table: NDArray[np.float64]) -> int:
    """Send ``table`` to every env of every env runner (local and remote); returns how many.

    A multi-agent env runner holds a vector env whose ``envs`` are the (wrapped) sub-envs;
    RLlib's ``foreach_env`` does not exist for multi-agent runners, so this goes through
    ``foreach_env_runner``.
    """
    def push(runner: Any) -> int:
        vec = getattr(runner, "env", None)
        if vec is None:  # a local runner without envs (remote runners sample)
            return 0
        envs = getattr(vec, "envs", None) or getattr(getattr(vec, "unwrapped", None), "envs",
                                                     None) or [vec]
        count = 0
        for env in envs:
            target = env.unwrapped if hasattr(env, "unwrapped") else env
            target.set_defender_policy(table)
            count += 1
        return count

    results = algo.env_runner_group.foreach_env_runner(push, local_env_runner=True)
    return int(sum(results))


def build_config(game: str, env_config: dict[str, Any], *, num_env_runners: int = 1,
                 train_batch_size: int = 1000, seed: int = 0) -> Any:
    """The PPO ``AlgorithmConfig`` of ``game`` (``"two_sided"`` or ``"robots"``)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.rllib.examples.rl_modules.classes.action_masking_rlm import (
        ActionMaskingTorchRLModule,
    )
    from ray.tune.registry import register_env

    if game not in GAMES:
        raise ValueError(f"game must be one of {GAMES}, got {game!r}")
    env_class = make_env_class()
    register_env("fence_patrol_rllib", lambda cfg: env_class(cfg))
    specs = {ROBOT_POLICY: RLModuleSpec()}
    if game == "two_sided":
        specs[INTRUDER_POLICY] = RLModuleSpec(module_class=ActionMaskingTorchRLModule)

    def mapping(agent_id: str, episode: Any = None, **kwargs: Any) -> str:
        return INTRUDER_POLICY if agent_id.startswith("intruder") else ROBOT_POLICY

    return (PPOConfig()
            .environment("fence_patrol_rllib", env_config=env_config)
            .framework("torch")
            .env_runners(num_env_runners=num_env_runners, num_envs_per_env_runner=1,
                         rollout_fragment_length="auto")
            .multi_agent(policies=set(specs), policy_mapping_fn=mapping)  # type: ignore[arg-type]
            .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs=specs))
            .training(train_batch_size_per_learner=train_batch_size, minibatch_size=250,
                      num_epochs=2, lr=3e-4)
            .debugging(seed=seed))



@contextlib.contextmanager
def ray_scratch(run_dir: Path) -> Iterator[Path]:
    """Ray's temporary folder for a run: ``run_dir/ray_tmp``, or a short folder in the system's
    temp dir (never HOME) when that path is too long, removed again on exit.

    Ray's socket paths under its temp dir must fit AF_UNIX's 107 bytes. The short folder holds
    Ray's sessions only, nothing of the run, so it is deleted with its link when Ray is done:
    a run (or a test) leaves nothing behind in the temp dir.
    """
    tmp = run_dir / "ray_tmp"
    short: Path | None = None
    if len(str(tmp)) > RAY_TMP_MAX:
        short = Path(tempfile.mkdtemp(prefix="fp-ray-"))
        if not tmp.exists() and not tmp.is_symlink():
            tmp.symlink_to(short, target_is_directory=True)
        tmp = short
    tmp.mkdir(exist_ok=True)
    try:
        yield tmp
    finally:
        if short is not None:
            shutil.rmtree(short, ignore_errors=True)
            link = run_dir / "ray_tmp"
            if link.is_symlink():
                link.unlink()


def train_rllib(game: str, run_dir: Path, *, iterations: int = 3, env_config: dict[str, Any]
                | None = None, num_env_runners: int = 1, train_batch_size: int = 1000,
                seed: int = 0) -> dict[str, Any]:
    """Train ``game`` with RLlib PPO for a few iterations; write ``rllib_result.json``.

    Returns
    -------
    dict
        Per iteration: time, env steps, mean episode return per policy where RLlib reports it,
        the robots' table and its exact ``strong`` value; plus the set-up.
    """
    import ray
    import ray.tune.trainable.trainable as trainable_module

    from agents.best_response import strong_value
    from agents.fence_args import fence_from

    run_dir = Path(run_dir).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    with ray_scratch(run_dir) as tmp:
        os.environ["RAY_TMPDIR"] = str(tmp)
        os.environ.setdefault("RAY_DEDUP_LOGS", "0")
        if "RAY_AUTH_TOKEN_PATH" not in os.environ and "RAY_AUTH_TOKEN" not in os.environ:
            # else Ray 2.60 writes ~/.ray/auth_token (agents.ray_token)
            os.environ["RAY_AUTH_TOKEN_PATH"] = str(token_file(run_dir))
        # An Algorithm built outside Tune makes its log folder under ~/ray_results (a constant
        # fixed at import from HOME); point it into the run folder instead.
        trainable_module.DEFAULT_STORAGE_PATH = str(run_dir / "ray_results")
        if env_config is None:
            env_config = {"num_segments": 8, "num_robots": 2, "penetration_time": 4,
                          "max_cycles": 100}
            if game == "two_sided":
                env_config.update(intruder="agent", intruder_view="full")
            else:
                env_config.update(intruder="full_knowledge_timed", attack_rate=0.2)
        names = ("num_segments", "num_robots", "tau", "penetration_time", "p_detect", "topology")
        defaults = {"tau": 1, "p_detect": 0.9, "topology": "line", "num_segments": 24,
                    "num_robots": 3, "penetration_time": 12}
        model = fence_from({n: env_config.get(n, defaults[n]) for n in names})
        ray.init(num_cpus=max(2, num_env_runners + 1), include_dashboard=False,
                 _temp_dir=str(tmp), ignore_reinit_error=True, log_to_driver=False)
        try:
            config = build_config(game, env_config, num_env_runners=num_env_runners,
                                  train_batch_size=train_batch_size, seed=seed)
            algo = config.build_algo()
            history = []
            start = time.perf_counter()
            for i in range(iterations):
                result = algo.train()
                module = algo.get_module(ROBOT_POLICY)
                table = robot_table(module, env_config)
                pushed = push_patrol_table(algo, table)
                runners = result.get("env_runners", {})
                returns = runners.get("agent_episode_returns_mean",
                                      runners.get("module_episode_returns_mean", {}))
                history.append({
                    "iteration": i + 1,
                    "seconds": time.perf_counter() - start,
                    "env_steps": int(runners.get("num_env_steps_sampled_lifetime", 0)),
                    "returns": {str(k): float(v) for k, v in dict(returns).items()},
                    "table": table.tolist(),
                    "exact_strong": strong_value(model.section, table),
                    "envs_updated": pushed,
                })
            algo.stop()
        finally:
            ray.shutdown()
    out = {"game": game, "env_config": env_config, "iterations": history,
           "num_env_runners": num_env_runners, "train_batch_size": train_batch_size}
    path = run_dir / "rllib_result.json"
    tmp_path = path.with_suffix(".json.tmp")
    tmp_path.write_text(json.dumps(out, indent=2))
    tmp_path.replace(path)
    return out
