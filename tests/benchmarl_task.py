"""BenchMARL 1.5.2 on the fence-patrol env: the package's task classes and MAPPO for two
iterations.

Run by ``make test-benchmarl`` in its own virtual environment (BenchMARL needs torchrl < 0.12;
the main venv has 0.15), so this file's name does not start with ``test_``: the main suite
does not collect it. See docs/marl/benchmarl.md.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

benchmarl = pytest.importorskip("benchmarl")

from benchmarl.algorithms import MappoConfig  # noqa: E402
from benchmarl.experiment import Experiment, ExperimentConfig  # noqa: E402
from benchmarl.models.mlp import MlpConfig  # noqa: E402

from fence_patrol.experiments.benchmarl_tasks import FencePatrolTask  # noqa: E402
from fence_patrol.experiments.marl_tasks import task_names  # noqa: E402


def test_every_scenario_is_a_task_with_its_fence() -> None:
    assert [m.name.lower() for m in FencePatrolTask] == list(task_names())
    task = FencePatrolTask.C_UNEQUAL.get_task()
    assert task.config["territories"] == [[0, 4], [3, 11]]
    assert task.config["coupling"] == "independent"
    env = task.get_env_fun(1, False, 0, "cpu")()
    assert task.group_map(env) == {"robot": ["robot_0", "robot_1"]}
    assert task.max_steps(env) == task.config["max_cycles"]
    changed = FencePatrolTask.DEFAULT.get_task(config={"max_cycles": 7})
    assert changed.config["max_cycles"] == 7 and changed.config["num_segments"] == 24


def tiny_mappo(task: Any, folder: Path, loggers: list[str] | None = None) -> Experiment:
    """BenchMARL's MAPPO on ``task`` for two iterations of 200 frames (2 envs), run."""
    config = ExperimentConfig.get_from_yaml()
    config.max_n_iters = 2
    config.max_n_frames = None
    config.on_policy_collected_frames_per_batch = 200
    config.on_policy_n_envs_per_worker = 2
    config.on_policy_n_minibatch_iters = 2
    config.on_policy_minibatch_size = 100
    config.evaluation = False
    config.render = False
    config.loggers = loggers or []
    config.create_json = False
    config.save_folder = str(folder)
    config.checkpoint_at_end = False
    experiment = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
                            model_config=MlpConfig.get_from_yaml(),
                            critic_model_config=MlpConfig.get_from_yaml(), seed=0,
                            config=config)
    experiment.run()
    return experiment


def test_mappo_runs_two_iterations(tmp_path: Path) -> None:
    task = FencePatrolTask.D4.get_task(config={"attack_rate": 0.3, "max_cycles": 50})
    experiment = tiny_mappo(task, tmp_path, loggers=["csv"])
    assert experiment.n_iters_performed == 2
    assert experiment.total_frames == 2 * 200
    summary = {"iterations": experiment.n_iters_performed, "frames": experiment.total_frames}
    print(json.dumps(summary))
