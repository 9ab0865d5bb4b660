"""Fence-patrol environments: engine, intruder models, PettingZoo and Gymnasium envs.

Importing the package registers ``fence_patrol_v0`` with PettingZoo (``pettingzoo.make``, which
PettingZoo has from 1.27 on; with an older one there is no registry and nothing is registered)
and ``FencePatrol-v0`` with Gymnasium (``gymnasium.make``, ``gymnasium.make_vec``).
"""

from fence_env import fence_patrol_v0
from fence_env.engine import EngineStep, FenceEngine, IntruderRecord, encode_observation
from fence_env.fence_patrol_v0 import env, parallel_env, raw_env, register_pettingzoo_env
from fence_env.gym_env import (
    GYM_ENV_ID,
    FencePatrolGymEnv,
    FencePatrolVectorEnv,
    register_gym_env,
)
from fence_env.intruders import (
    INTRUDER_NAMES,
    INTRUDER_REGISTRY,
    BlindIntruder,
    FullKnowledgeIntruder,
    FullKnowledgeTimedIntruder,
    Intruder,
    IntruderBase,
    IntruderSpec,
    PartialKnowledgeIntruder,
    RandomIntruder,
    make_intruder,
    register_intruder,
)
from fence_env.patrol import INFO_KEYS, FencePatrolEnv
from fence_env.scoring import Estimate, PolicyScore, score_policy

register_gym_env()
register_pettingzoo_env()

__all__ = [
    "GYM_ENV_ID",
    "INFO_KEYS",
    "INTRUDER_NAMES",
    "INTRUDER_REGISTRY",
    "BlindIntruder",
    "EngineStep",
    "Estimate",
    "FenceEngine",
    "FencePatrolEnv",
    "FencePatrolGymEnv",
    "FencePatrolVectorEnv",
    "FullKnowledgeIntruder",
    "FullKnowledgeTimedIntruder",
    "Intruder",
    "IntruderBase",
    "IntruderRecord",
    "IntruderSpec",
    "PartialKnowledgeIntruder",
    "PolicyScore",
    "RandomIntruder",
    "encode_observation",
    "env",
    "fence_patrol_v0",
    "make_intruder",
    "parallel_env",
    "raw_env",
    "register_gym_env",
    "register_intruder",
    "register_pettingzoo_env",
    "score_policy",
]
