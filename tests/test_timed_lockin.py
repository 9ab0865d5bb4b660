"""Issue 34: the timed intruder's mechanisms against certainty lock-in in aggregated PPO.

* best-policy keeping: the run returns the policy of the best exact value seen, and keeping
  changes nothing of the training itself;
* the curriculum over patience: the first phase trains on patient strikes, the rest on strikes
  at infinite patience, and the run is scored by ``strong`` throughout;
* train.py's defaults switch them on against the timed intruder and record them.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agents.exact import all_intruder_values  # noqa: E402
from agents.learned import extract_straight_table  # noqa: E402
from agents.training import aggregated  # noqa: E402
from agents.training.aggregated import (  # noqa: E402
    AggregatedPPOConfig,
    check_config,
    lock_in_settings,
    train_aggregated,
)
from analytic.errors import ParameterError  # noqa: E402
from analytic.model import SectionModel  # noqa: E402

#: a small fence with expensive turns (d = 4, tau = 2) and a run of a few updates
FENCE: dict[str, Any] = {"num_segments": 8, "num_robots": 2, "tau": 2, "penetration_time": 8,
                         "p_detect": 0.9}
SECTION = SectionModel(4, 8, 2, 0.9)
STRIKE: dict[str, Any] = {**FENCE, "intruder": "full_knowledge_timed", "episodes": "strike",
                          "gamma": 1.0, "gae_lambda": 1.0, "ent_coef": 0.0, "init_straight": 0.0,
                          "policy_head": "certain", "certainty": 0.05, "num_fences": 8,
                          "n_steps": 32, "batch_size": 256, "n_epochs": 2,
                          "total_timesteps": 8 * 2 * 32 * 8}


def test_keep_best_returns_the_best_exact_value_seen_and_trains_the_same():
    seen: list[Any] = []
    plain_seen: list[Any] = []
    config = AggregatedPPOConfig(**STRIKE, learning_rate=3e-2, seed=1)
    kept = train_aggregated(AggregatedPPOConfig(**{**STRIKE, "learning_rate": 3e-2, "seed": 1},
                                                keep_best=True), seen.append)
    plain = train_aggregated(config, plain_seen.append)
    values = [info.exact_value for info in seen]
    # keeping copies weights and nothing else: the same curve as without it
    assert values == [info.exact_value for info in plain_seen]
    assert kept.exact_value == max(values)
    # (this seed's last update is not its best, so the kept policy is another than the last)
    assert plain.exact_value < max(values)
    table = extract_straight_table(kept.policy, SECTION)
    np.testing.assert_array_equal(table, np.asarray(kept.straight_table))
    exact = all_intruder_values(SECTION, table)
    assert exact["full_knowledge_timed"] == pytest.approx(kept.exact_value, abs=1e-15)
    best = seen[int(np.argmax(values))]
    np.testing.assert_array_equal(table, np.asarray(best.straight_table))


def test_curriculum_trains_patient_strikes_first_and_scores_strong():
    config = AggregatedPPOConfig(**STRIKE, curriculum_patience=4, curriculum_fraction=0.5)
    result = train_aggregated(config)
    phases = [(h["timesteps"], h["strike_patience"]) for h in result.history]
    assert {h for _, h in phases} == {4, -1}
    for timesteps, h in phases[1:]:  # the patience the update before this point trained on
        trained_at = timesteps - 8 * 2 * 32
        assert h == (4 if trained_at < 0.5 * config.total_timesteps else -1)
    # the run's value is the strong one (infinite patience), not the first phase's patient one
    exact = all_intruder_values(SECTION, result.straight_table)
    assert result.exact_value == pytest.approx(exact["full_knowledge_timed"], abs=1e-15)
    assert "patient" not in result.exact
    for bad in ({"curriculum_patience": 4, "patience": 3}, {"curriculum_patience": -2},
                {"curriculum_patience": 4, "episodes": "arrivals"}):
        with pytest.raises(ParameterError) as err:
            check_config(AggregatedPPOConfig(**{**STRIKE, **bad}))
        assert err.value.parameter in ("curriculum_patience", "episodes")


def test_restarts_train_fresh_networks_and_return_the_best_of_all(monkeypatch):
    """``members`` 2: two trainings of half the budget each from the run's seed, the second
    (``plain_members`` 1) without the curriculum and exactly the plain run of that budget and
    seed (so the restarts are never below it, seed by seed), from a fresh network."""
    import agents.learned
    from agents.learned import build_policy

    built: list[dict[str, Any]] = []

    def spy(*args: Any, **kwargs: Any) -> Any:
        policy = build_policy(*args, **kwargs)
        built.append({k: v.clone() for k, v in policy.state_dict().items()})
        return policy

    monkeypatch.setattr(agents.learned, "build_policy", spy)
    seen: list[Any] = []
    fast = {**STRIKE, "learning_rate": 3e-2}
    config = AggregatedPPOConfig(**fast, members=2, plain_members=1, keep_best=True,
                                 curriculum_patience=4, curriculum_fraction=0.5)
    result = train_aggregated(config, seen.append)
    half = config.total_timesteps // 2  # (a whole number of rollouts here)
    rollout = 8 * 2 * 32
    members = [(h["timesteps"], h["member"], h["strike_patience"]) for h in result.history]
    assert {m for _, m, _ in members} == {0, 1}
    for timesteps, member, h in members[1:]:
        trained_at = timesteps - rollout
        assert member == (0 if trained_at < half else 1)
        # the curriculum's first phase: the first half of member 0's share only
        assert h == (4 if trained_at < half / 2 else -1)
    assert result.exact_value == max(info.exact_value for info in seen)
    # member 1 starts from a fresh network of the run's seed (member 0's initial one again)
    assert len(built) == 2
    assert all(torch.equal(built[1][k], v) for k, v in built[0].items())
    # ... and trains exactly as the plain run of half the budget does
    plain_seen: list[Any] = []
    train_aggregated(AggregatedPPOConfig(**{**fast, "total_timesteps": half}),
                     plain_seen.append)
    second = [info for info in seen if info.timesteps >= half][1:]  # from member 1's start
    assert [i.timesteps - half for i in second] == [i.timesteps for i in plain_seen]
    assert [i.straight_table for i in second] == [i.straight_table for i in plain_seen]
    assert [i.exact_value for i in second] == [i.exact_value for i in plain_seen]
    with pytest.raises(ParameterError) as err:
        check_config(AggregatedPPOConfig(**STRIKE, members=2))  # restarts need keep_best
    assert err.value.parameter == "members"
    with pytest.raises(ParameterError) as err:
        check_config(AggregatedPPOConfig(**STRIKE, members=2, keep_best=True, plain_members=3))
    assert err.value.parameter == "plain_members"


def test_lock_in_settings_follow_the_turn_cost():
    # tau 2: the two restarts of before (patient H = d, then strikes; the same two as the
    # curriculum_patience / plain_members form, tests/test_timed_restarts.py), then the
    # patience ladders (tests/test_timed_ladder.py)
    settings = lock_in_settings("strike", -1, 2, 6)
    ladders = len(aggregated.LOCK_IN_LADDER_INITS)
    assert settings["keep_best"] is True and settings["members"] == 2 + ladders
    assert settings["member_patience"][:2] == (6, -1)
    assert settings["member_fraction"][:2] == (1.0, 1.0)
    assert settings["member_ladder"] == (1, 1) + (aggregated.LOCK_IN_LADDER_RUNGS,) * ladders
    assert lock_in_settings("strike", -1, 1, 8) == {"keep_best": True}
    # a finite patience: the plain run and the same from SB3's start, the best kept
    assert lock_in_settings("strike", 8, 3, 8, 0.95) == {
        "keep_best": True, "members": 2, "member_init": (0.95, 0.0)}
    assert lock_in_settings("arrivals", -1, 3, 8) == {}


def test_train_py_defaults_use_and_record_the_lock_in_settings(tmp_path):
    """End to end at a tiny budget: train.py's defaults against the timed intruder on a fence
    with tau = 2 train with the curriculum and keep the best policy, and config.json says so."""
    from agents.training.patrol import Args, prepare, train

    # the default budget is per restart: 3,000,000 steps each (2 + the ladders where turns
    # cost 2)
    timed: dict[str, Any] = {"intruder": "full_knowledge_timed", "evaluate": False,
                             "runs_dir": str(tmp_path)}
    restarts = 2 + len(aggregated.LOCK_IN_LADDER_INITS)
    assert prepare(Args(**FENCE, **timed),
                   dry_run=True).args.total_timesteps == 3_000_000 * restarts
    assert prepare(Args(**{**FENCE, "tau": 1}, **timed),
                   dry_run=True).args.total_timesteps == 3_000_000
    args = Args(**FENCE, **timed, total_timesteps=8 * 2 * 32 * 64, run_name="lockin", seed=1)
    result = train(args)
    config = json.loads((result.run_dir / "config.json").read_text())
    assert config["lock_in"]["keep_best"] is True
    assert config["lock_in"]["members"] == restarts
    assert config["lock_in"]["member_patience"][:2] == [4, -1]  # H = d, then strikes
    metrics = json.loads((result.run_dir / "metrics.json").read_text())
    history = metrics["training"]["history"]
    assert {4, -1} <= {h["strike_patience"] for h in history}
    assert {h["member"] for h in history} == set(range(restarts))
    assert result.exact_value == pytest.approx(max(h["exact_full_knowledge_timed"]
                                                   for h in history), abs=1e-15)
