"""AgileRL's IPPO on the fence-patrol env and the two-sided game (``make test-agilerl``).

AgileRL 2.58 requires ``pettingzoo<1.27`` (the main venv has 1.27), so it runs in a venv of its
own (``.venv-agilerl``, pinned by ``constraints/agilerl.txt``); this file is not collected by
``make test`` (its name does not start with ``test_``). The recipe: AgileRL's async vector env
(``make_multi_agent_vect_envs``) over ``fence_env.parallel_env``, IPPO with one network per
role (AgileRL groups the agents by the name before ``_``: ``robot``, ``intruder``), a short
collect and one ``learn`` call: a check that the pieces fit, not training.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("agilerl")

import pettingzoo
from pettingzoo.test import parallel_api_test
from pettingzoo.utils.wrappers import BaseParallelWrapper

import fence_env
from fence_env import fence_patrol_v0

GAME = {"intruder": "agent", "layout": "box", "num_segments": 8, "num_robots": 2,
        "penetration_time": 4, "max_cycles": 20}
ROBOTS = {"num_segments": 8, "num_robots": 2, "penetration_time": 4, "attack_rate": 0.3,
          "max_cycles": 20}


class WithoutMasks(BaseParallelWrapper):  # type: ignore[misc]
    """The env with ``action_mask`` left out of every info.

    AgileRL 2.58's IPPO reads masks from the infos but tests ``None in group_masks`` on a list
    of numpy masks, which raises "The truth value of an array ... is ambiguous" for any mask
    of more than one entry (:func:`test_agilerl_ippo_fails_on_numpy_masks_in_infos`). Without
    masks the robots' masks are advisory anyway, and a masked intruder action is a no-op
    (``refused = 1``).
    """

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, Any], dict[str, Any]]:
        obs, infos = self.env.reset(seed=seed, options=options)
        return obs, self._strip(infos)

    def step(self, actions: dict[str, Any]) -> tuple[Any, ...]:
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        return obs, rewards, terms, truncs, self._strip(infos)

    @staticmethod
    def _strip(infos: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        return {a: {k: v for k, v in info.items() if k != "action_mask"}
                for a, info in infos.items()}


def make_ippo(env: Any) -> Any:
    from agilerl.algorithms import IPPO

    agents = env.agents
    return IPPO([env.single_observation_space(a) for a in agents],
                [env.single_action_space(a) for a in agents], agent_ids=agents,
                learn_step=16, batch_size=16, update_epochs=1)


def collect(algo: Any, env: Any, steps: int) -> tuple[tuple[Any, ...], list[dict[str, Any]],
                                                      list[dict[str, Any]]]:
    """``steps`` vector steps; the experiences in the order of ``IPPO.learn``, rewards, infos."""
    agents = env.agents
    obs, info = env.reset(seed=0)
    done = {a: np.zeros(env.num_envs, dtype=np.float32) for a in agents}
    rows: dict[str, list[Any]] = {k: [] for k in ("obs", "act", "logp", "rew", "done", "val")}
    infos = []
    for _ in range(steps):
        action, logp, _, value = algo.get_action(obs=obs, infos=info)
        next_obs, reward, term, trunc, info = env.step(action)
        for key, item in zip(rows, (obs, action, logp, reward, done, value), strict=True):
            rows[key].append(item)
        infos.append(info)
        done = {a: np.logical_or(term[a], trunc[a]).astype(np.float32) for a in agents}
        obs = next_obs

    def stack(seq: list[dict[str, Any]]) -> dict[str, Any]:
        return {a: np.stack([item[a] for item in seq]) for a in agents}

    experiences = (*(stack(rows[k]) for k in rows), obs, done)
    return experiences, rows["rew"], infos


def test_fence_env_imports_on_pettingzoo_before_the_registry() -> None:
    assert pettingzoo.__version__.startswith("1.26")
    assert not hasattr(pettingzoo, "make")
    assert fence_patrol_v0.register_pettingzoo_env() is False
    parallel_api_test(fence_env.parallel_env(max_cycles=40), num_cycles=60)
    parallel_api_test(fence_env.parallel_env(**GAME), num_cycles=60)


def test_agilerl_ippo_fails_on_numpy_masks_in_infos() -> None:
    from agilerl.utils.utils import make_multi_agent_vect_envs

    env = make_multi_agent_vect_envs(fence_env.parallel_env, num_envs=1, **ROBOTS)
    try:
        algo = make_ippo(env)
        obs, info = env.reset(seed=0)
        with pytest.raises(ValueError, match="truth value of an array"):
            algo.get_action(obs=obs, infos=info)
    finally:
        env.close()


@pytest.mark.parametrize("kwargs", [ROBOTS, GAME], ids=["robots", "two_sided"])
def test_agilerl_ippo_collects_and_learns(kwargs: dict[str, Any]) -> None:
    from agilerl.utils.utils import make_multi_agent_vect_envs

    env = make_multi_agent_vect_envs(fence_env.parallel_env, num_envs=2,
                                     extra_wrappers=[WithoutMasks], **kwargs)
    try:
        algo = make_ippo(env)
        two_sided = "intruder_0" in env.agents
        assert sorted(algo.actors) == (["intruder", "robot"] if two_sided else ["robot"])
        experiences, rewards, infos = collect(algo, env, 24)
        losses = algo.learn(experiences)
    finally:
        env.close()
    assert set(losses) == set(algo.actors) and all(np.isfinite(v) for v in losses.values())
    robot = np.array([r["robot_0"] for r in rewards])  # (steps, num_envs)
    assert robot.shape == (24, 2) and np.abs(robot).sum() > 0  # intruders resolved
    if two_sided:
        # zero-sum (team mode), and the unmasked intruder's masked choices are refused
        intruder = np.array([r["intruder_0"] for r in rewards])
        np.testing.assert_array_equal(robot, -intruder)
        assert sum(int(np.sum(i["intruder_0"]["refused"])) for i in infos) > 0
        assert sum(int(np.sum(i["intruder_0"]["started"])) for i in infos) > 0
