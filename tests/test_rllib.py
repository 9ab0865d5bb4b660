"""The RLlib trainer (``make test-rllib``; skipped where RLlib or gymnasium 1.2.2 is missing)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import gymnasium
import numpy as np
import pytest

pytestmark = pytest.mark.rllib

if gymnasium.__version__ != "1.2.2":
    pytest.skip("RLlib 2.60 runs with gymnasium 1.2.2 (make test-rllib)", allow_module_level=True)
pytest.importorskip("ray.rllib")

from agents.training.rllib import make_env_class, train_rllib  # noqa: E402


def test_env_keeps_agent_order_renders_and_renames_the_mask_key() -> None:
    env_class = make_env_class()
    config = {"intruder": "agent", "intruder_view": "full", "num_segments": 8, "num_robots": 2,
              "penetration_time": 4, "render_mode": "ansi", "max_cycles": 20}
    orders = {tuple(env_class(config).possible_agents) for _ in range(5)}
    assert orders == {("robot_0", "robot_1", "intruder_0")}
    env = env_class(config)
    obs, _ = env.reset(seed=0)
    assert set(obs["intruder_0"]) == {"observations", "action_mask"}
    assert env.observation_spaces["intruder_0"].contains(obs["intruder_0"])
    assert isinstance(env.render(), str)
    env.set_defender_policy(np.full((4, 2), 0.7))
    assert np.allclose(env.par_env.defender_policy, 0.7)


@pytest.mark.slow
@pytest.mark.parametrize("game", ["two_sided", "robots"])
def test_rllib_trains_and_pushes_the_table_to_every_runner(game: str, tmp_path: Path) -> None:
    scratch = set(Path(tempfile.gettempdir()).glob("fp-ray-*"))
    result = train_rllib(game, tmp_path / game, iterations=1, num_env_runners=1,
                         train_batch_size=400)
    it = result["iterations"][0]
    assert it["env_steps"] > 0
    assert it["envs_updated"] >= 1
    assert np.shape(it["table"]) == (4, 2)
    assert (tmp_path / game / "rllib_result.json").is_file()
    # Ray's short scratch folder (pytest's tmp_path is too long for its sockets) is gone again
    assert set(Path(tempfile.gettempdir()).glob("fp-ray-*")) == scratch
