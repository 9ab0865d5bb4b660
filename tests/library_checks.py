"""Checks of a library's trained policy that do not go through :mod:`agents.adapters`.

Used by the RLlib and AgileRL score tests (``tests/rllib_score.py``, ``tests/agilerl_score.py``),
which run in those libraries' own virtual environments: a Monte Carlo estimate of the random
intruder's detected share measured on the env itself, with the actions drawn by the library's
own sampling code, and the brute-force oracle's values of the tables the library's own
distribution gives in every state.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from test_team_oracle import oracle_values

from fence_env import fence_patrol_v0
from fence_env.scoring import env_observations

#: ``act(agent, observations (F, obs_dim)) -> actions (F,)``, the library sampling its actions
Act = Callable[[str, NDArray[np.float32]], Any]
#: ``probs(agent, observations (M, obs_dim)) -> (M, 2)``, the library's own distribution
Probs = Callable[[str, NDArray[np.float32]], NDArray[np.float64]]


@dataclass(frozen=True)
class Measured:
    """A detected share measured on the env: the ratio, its standard error, the counts."""

    share: float
    se: float
    intruders: int
    fences: int


def env_detected_share(fence: Mapping[str, Any], act: Act, *, fences: int, burn: int,
                       window: int, seed: int) -> Measured:
    """The random intruder's detected share, measured on ``fence_patrol_v0`` itself.

    ``fences`` independent episodes from the env's start (every robot at (0, 0, 0)), an
    intruder arriving every step (``attack_rate=1``); the intruders arriving in the ``window``
    steps after ``burn`` steps are counted (each episode runs until all of them finished). The
    actions of every episode's robots are drawn by ``act``, one call per robot and step for all
    episodes. The standard error is the between-episode (cluster) one of the ratio estimator:
    the episodes are independent, the intruders within one are not.
    """
    t = int(fence["penetration_time"])
    steps = burn + window + t
    kwargs = {**fence, "intruder": "random", "attack_rate": 1.0, "max_cycles": steps + 1,
              "record_intruders": True}
    envs = [fence_patrol_v0.parallel_env(**kwargs) for _ in range(fences)]
    agents = list(envs[0].possible_agents)
    obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    detected = np.zeros(fences, dtype=np.int64)
    finished = np.zeros(fences, dtype=np.int64)
    for _ in range(steps):
        actions = {agent: np.asarray(act(agent, np.stack([o[agent] for o in obs])))
                   .reshape(fences) for agent in agents}
        for i, env in enumerate(envs):
            obs[i], *_ = env.step({agent: int(actions[agent][i]) for agent in agents})
            for record in env.finished_intruders:
                if burn <= record["arrival_time"] < burn + window:
                    finished[i] += 1
                    detected[i] += bool(record["detected"])
    total = int(finished.sum())
    share = int(detected.sum()) / total
    resid = detected - share * finished
    se = math.sqrt(fences / (fences - 1) * float(np.sum(resid ** 2))) / total
    return Measured(share, se, total, fences)


def library_tables(env: Any, probs: Probs) -> list[NDArray[np.float64]]:
    """Each robot's ``(d_r, 2)`` straight-probability table, from ``probs`` in every own state
    of its territory (turn phase 0: the free states, where a policy chooses)."""
    model = env.unwrapped.model
    k = model.num_robots
    width = max(model.tau, 1)
    tables = []
    for r, (agent, d_r) in enumerate(zip(env.possible_agents, model.territory_lengths,
                                         strict=False)):
        flat = np.array([(pos * 2 + h) * width for pos in range(d_r) for h in range(2)])
        joint = np.zeros((flat.size, k), dtype=np.int64)
        joint[:, r] = flat
        straight = np.asarray(probs(agent, env_observations(env, joint)[agent]))[:, 0]
        tables.append(straight.reshape(d_r, 2).astype(np.float64))
    return tables


def oracle_of(env: Any, tables: Sequence[NDArray[np.float64]]) -> dict[str, float]:
    """The brute-force oracle's objectives of per-robot tables on the env's fence, the robots
    drawing independently (a library's robots do), from the env's start."""
    model = env.unwrapped.model
    territories = [tuple(t) for t in model.territories]
    return oracle_values(model.num_segments, territories, model.tau, model.penetration_time,
                         dict(model.sensing_profile), "independent", list(tables),
                         [(0, 0, 0)] * model.num_robots)
