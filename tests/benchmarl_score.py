"""BenchMARL's trained policy scored exactly by fence_env.score_policy (issue 32).

Run in BenchMARL's own virtual environment (``.venv-benchmarl/bin/python -m pytest
tests/benchmarl_score.py``; BenchMARL 1.5.2 needs torchrl < 0.12), so this file's name does not
start with ``test_``: the main suite does not collect it. See docs/marl/benchmarl.md.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

benchmarl = pytest.importorskip("benchmarl")

from benchmarl_task import tiny_mappo  # noqa: E402

from agents.adapters import benchmarl_policy  # noqa: E402
from fence_env import fence_patrol_v0, score_policy  # noqa: E402
from fence_env.scoring import env_observations  # noqa: E402
from fence_patrol.experiments.benchmarl_tasks import FencePatrolTask  # noqa: E402


def test_mappo_policy_is_scored_exactly(tmp_path: Path) -> None:
    import torch
    from tensordict import TensorDict

    task = FencePatrolTask.C_OVERLAP1.get_task(config={"max_cycles": 50})
    experiment = tiny_mappo(task, tmp_path)
    env = fence_patrol_v0.parallel_env(**task.config)
    policy = benchmarl_policy(experiment)
    score = score_policy(env, policy, references=False)
    assert score.exact and score.tables is not None
    # the adapter's probabilities are those of the experiment's policy (its logits' softmax)
    joint = np.zeros((4, 2), dtype=np.int64)
    joint[:, 0] = np.arange(4)
    obs = env_observations(env, joint)
    td = TensorDict({("robot", "observation"): torch.as_tensor(
        np.stack([obs["robot_0"], obs["robot_1"]], axis=1)),
        ("robot", "action_mask"): torch.ones(4, 2, 2, dtype=torch.bool)}, batch_size=[4])
    with torch.no_grad():
        logits = experiment.policy(td)["robot", "logits"]
    expected = torch.softmax(logits.double(), -1)[:, 0].numpy()
    np.testing.assert_allclose(policy("robot_0", obs["robot_0"]), expected, atol=1e-6)
    print({name: round(float(v), 4) for name, v in score.by_intruder.items() if v is not None})
