"""Fence-patrol environments: engine, intruder models, PettingZoo and Gymnasium envs."""

from fence_env.engine import EngineStep, FenceEngine, IntruderRecord, encode_observation
from fence_env.intruders import (
    INTRUDER_NAMES,
    FullKnowledgeIntruder,
    FullKnowledgeTimedIntruder,
    Intruder,
    PartialKnowledgeIntruder,
    RandomIntruder,
    make_intruder,
)

__all__ = [
    "INTRUDER_NAMES",
    "EngineStep",
    "FenceEngine",
    "FullKnowledgeIntruder",
    "FullKnowledgeTimedIntruder",
    "Intruder",
    "IntruderRecord",
    "PartialKnowledgeIntruder",
    "RandomIntruder",
    "encode_observation",
    "make_intruder",
]
