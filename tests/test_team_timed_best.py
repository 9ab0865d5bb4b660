"""MARL runs against the timed intruder: the best actor by exact value is kept (issue 34)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from analytic.team_optimize import joint_policy_value

TIMED_FLAGS = ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "6",
               "--overlap", "1", "--sensing", "0:0.9,1:0.5", "--algorithm", "mappo",
               "--observe", "team", "--intruder", "full_knowledge_timed", "--no-evaluate",
               "--no-progress-bar"]


def test_keeps_best_only_against_the_timed_intruder() -> None:
    pytest.importorskip("torchrl", minversion="0.15")
    from agents.training.marl import TEAM_INTRUDERS, keeps_best

    assert keeps_best("full_knowledge_timed")
    assert [name for name in TEAM_INTRUDERS if keeps_best(name)] == ["full_knowledge_timed"]


def test_best_actor_restores_only_a_better_one() -> None:
    torch = pytest.importorskip("torch")
    from agents.training.marl import _BestActor

    net = torch.nn.Linear(2, 1)
    best = _BestActor()
    best.offer(1, {"t": 0.4}, "t", net)
    first = {key: value.clone() for key, value in net.state_dict().items()}
    with torch.no_grad():
        net.weight.add_(1.0)
    best.offer(2, {"t": 0.3}, "t", net)  # worse: not kept
    assert best.restore(net, 0.5) is None  # the final one is better: nothing loaded
    assert not torch.equal(net.weight, first["weight"])
    assert best.restore(net, 0.2) == 1
    assert torch.equal(net.weight, first["weight"])


def test_train_py_timed_run_saves_the_best_actor_seen(tmp_path: Path) -> None:
    """metrics.json: the kept value is the curve's best, the saved actor has it, and the
    final actor's exact values are reported beside it."""
    pytest.importorskip("torchrl", minversion="0.15")
    from agents.training import patrol
    from agents.training.marl import joint_flat_states, load_actor, read_joint_table

    flags = [*TIMED_FLAGS, "--timed-episodes", "arrivals", "--runs-dir", str(tmp_path),
             "--run-name", "best", "--total-timesteps", "1536", "--n-steps", "16",
             "--num-fences", "8", "--learning-rate", "0.01", "--seed", "0"]
    assert patrol.main(flags) == 0
    metrics = json.loads((tmp_path / "best" / "metrics.json").read_text())
    curve = [point["exact_value"] for point in metrics["training"]["history"]]
    kept = metrics["training"]["keep_best"]
    assert max(curve) > curve[-1] + 1e-3  # this seed's last update is worse than its best
    assert kept["kept_exact_value"] == pytest.approx(max(curve), abs=1e-12)
    assert curve[kept["kept_update"] - 1] == pytest.approx(max(curve), abs=1e-12)
    assert kept["final_exact"]["full_knowledge_timed"] == pytest.approx(curve[-1], abs=1e-12)
    actor, observe, model = load_actor(tmp_path / "best")
    table = read_joint_table(actor, observe, joint_flat_states(model))
    assert joint_policy_value(model, table, "strong") == pytest.approx(max(curve), abs=1e-12)
    assert metrics["team_scores"]["exact"]["full_knowledge_timed"] == pytest.approx(
        max(curve), abs=1e-12)
