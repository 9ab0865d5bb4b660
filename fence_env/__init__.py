"""Fence-patrol environments: engine, intruder models, PettingZoo and Gymnasium envs."""

import importlib

from fence_env.engine import EngineStep, FenceEngine, IntruderRecord, encode_observation
from fence_env.env import FencePatrolEnv, env, parallel_env, raw_env
from fence_env.gym_env import GYM_ENV_ID, FencePatrolGymEnv, register_gym_env
from fence_env.intruders import (
    INTRUDER_NAMES,
    FullKnowledgeIntruder,
    FullKnowledgeTimedIntruder,
    Intruder,
    PartialKnowledgeIntruder,
    RandomIntruder,
    make_intruder,
)

#: the PettingZoo environment module under its versioned name, as PettingZoo names its envs
#: (``from fence_env import fence_patrol_v0; fence_patrol_v0.parallel_env()``)
fence_patrol_v0 = importlib.import_module("fence_env.env")

register_gym_env()

__all__ = [
    "GYM_ENV_ID",
    "INTRUDER_NAMES",
    "EngineStep",
    "FenceEngine",
    "FencePatrolEnv",
    "FencePatrolGymEnv",
    "FullKnowledgeIntruder",
    "FullKnowledgeTimedIntruder",
    "Intruder",
    "IntruderRecord",
    "PartialKnowledgeIntruder",
    "RandomIntruder",
    "encode_observation",
    "env",
    "fence_patrol_v0",
    "make_intruder",
    "parallel_env",
    "raw_env",
    "register_gym_env",
]
