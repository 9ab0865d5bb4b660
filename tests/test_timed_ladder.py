"""Issue 34: the patience ladder (``member_ladder``), each restart's start (``member_init``,
an elite restart from the run's best policy) and restarts against a finite patience.

* a ladder member's patient phase doubles its patience rung by rung (H, 2H, 4H, ...), then
  trains on the run's own strikes;
* ``member_init`` gives each restart its initial straight-probability, or (-1) the run's best
  policy so far;
* restarts at a finite patience: a member at the run's H trains exactly as the one-restart
  run, and the run keeps the best policy by the exact ``patient`` value;
* bad settings are refused by name.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agents.training.aggregated import (  # noqa: E402
    AggregatedPPOConfig,
    check_config,
    train_aggregated,
)
from analytic.errors import ParameterError  # noqa: E402

#: tests/test_timed_restarts.py's small fence (d = 4, tau = 2) and a run of a few updates
FENCE: dict[str, Any] = {"num_segments": 8, "num_robots": 2, "tau": 2, "penetration_time": 8,
                         "p_detect": 0.9}
ROLLOUT = 8 * 2 * 32  # robot-steps per update
STRIKE: dict[str, Any] = {**FENCE, "intruder": "full_knowledge_timed", "episodes": "strike",
                          "gamma": 1.0, "gae_lambda": 1.0, "ent_coef": 0.0, "init_straight": 0.0,
                          "policy_head": "certain", "certainty": 0.05, "num_fences": 8,
                          "n_steps": 32, "batch_size": 256, "n_epochs": 2,
                          "learning_rate": 3e-2, "keep_best": True}
SHARE = 8 * ROLLOUT  # each restart's budget: eight updates


def trained_patience(history: list[dict[str, Any]]) -> list[tuple[int, int]]:
    """(update's first step, the strikes' patience it trained on) of every update."""
    return [(entry["timesteps"] - ROLLOUT, entry["strike_patience"]) for entry in history[1:]]


def test_ladder_doubles_the_patience_rung_by_rung_then_strikes():
    config = AggregatedPPOConfig(**STRIKE, total_timesteps=SHARE, member_patience=(2,),
                                 member_ladder=(3,), member_fraction=(0.75,),
                                 curriculum_restore=True)
    result = train_aggregated(config)
    # three rungs of a quarter of the share each (2, 4, 8), then infinite patience (-1)
    expected = [(at, [2, 4, 8, -1][at // (SHARE // 4)]) for at in range(0, SHARE, ROLLOUT)]
    assert trained_patience(result.history) == expected


def test_ladders_follow_the_restarts_of_the_previous_defaults_unchanged():
    """train.py's tau = 2 defaults: the two restarts of before, then two ladders; the first
    two train exactly as the two-restart run did (so the run is never below it, seed by
    seed), and the run returns the best of all four."""
    four: list[Any] = []
    two: list[Any] = []
    result = train_aggregated(AggregatedPPOConfig(
        **STRIKE, total_timesteps=4 * SHARE, members=4, member_patience=(4, -1, 4, 4),
        member_fraction=(1.0, 1.0, 0.8, 0.8), member_ladder=(1, 1, 5, 5),
        member_init=(0.0, 0.0, 0.95, 0.0), curriculum_restore=True), four.append)
    train_aggregated(AggregatedPPOConfig(**STRIKE, total_timesteps=2 * SHARE, members=2,
                                         plain_members=1, curriculum_patience=4,
                                         curriculum_fraction=1.0), two.append)
    assert [i.straight_table for i in four[:len(two)]] == [i.straight_table for i in two]
    assert [i.exact_value for i in four[:len(two)]] == [i.exact_value for i in two]
    assert result.exact_value == max(info.exact_value for info in four)
    assert result.exact_value >= max(info.exact_value for info in two)
    # the ladders trained on H = 4, 8, 16, 32, 64 (a fifth of 80% of the share each)
    ladder = {entry["strike_patience"] for entry in result.history[1:]
              if entry["member"] >= 2}
    assert ladder == {4, 8, 16, 32, 64, -1}


def test_member_init_starts_each_restart_where_it_says():
    seen: list[Any] = []
    config = AggregatedPPOConfig(**STRIKE, total_timesteps=2 * SHARE, members=2,
                                 member_init=(0.95, 0.0))
    train_aggregated(config, seen.append)
    alone: list[Any] = []
    train_aggregated(AggregatedPPOConfig(**{**STRIKE, "init_straight": 0.95},
                                         total_timesteps=SHARE), alone.append)
    plain: list[Any] = []
    train_aggregated(AggregatedPPOConfig(**STRIKE, total_timesteps=SHARE), plain.append)
    # member 0 is the run of init_straight 0.95 on its own, member 1 the run of SB3's start
    # (points: the start and 8 updates of each restart)
    assert [i.straight_table for i in seen[:9]] == [i.straight_table for i in alone]
    assert [i.straight_table for i in seen[9:]] == [i.straight_table for i in plain]
    assert np.asarray(seen[0].straight_table)[1:-1].min() > 0.9
    assert np.asarray(seen[9].straight_table)[1:-1].max() < 0.9


def test_elite_restart_starts_from_the_runs_best_policy():
    seen: list[Any] = []
    config = AggregatedPPOConfig(**STRIKE, total_timesteps=2 * SHARE, members=2,
                                 member_init=(0.0, -1.0))
    result = train_aggregated(config, seen.append)
    # points: the start and 8 updates of the first restart, then the second restart's start
    first, second_start = seen[:9], seen[9]
    assert second_start.timesteps == SHARE and second_start.update == 8
    best = max(first, key=lambda info: info.exact_value)
    assert second_start.straight_table == best.straight_table
    assert result.exact_value == max(info.exact_value for info in seen)


def test_finite_patience_defaults_train_both_starts_and_keep_the_best():
    """train.py at a finite patience: the plain run (from p = 0.95) exactly as before, then the
    same from SB3's start; the run returns the best of both by the exact patient value."""
    from agents.training.aggregated import lock_in_settings

    patient = {**STRIKE, "patience": 4, "init_straight": 0.95}
    settings = lock_in_settings("strike", 4, 2, 4, 0.95)
    seen: list[Any] = []
    result = train_aggregated(AggregatedPPOConfig(**{**patient, **settings},
                                                  total_timesteps=2 * SHARE), seen.append)
    before: list[Any] = []
    train_aggregated(AggregatedPPOConfig(**patient, total_timesteps=SHARE), before.append)
    after: list[Any] = []
    train_aggregated(AggregatedPPOConfig(**{**patient, "init_straight": 0.0},
                                         total_timesteps=SHARE), after.append)
    assert [i.straight_table for i in seen[:9]] == [i.straight_table for i in before]
    assert [i.straight_table for i in seen[9:]] == [i.straight_table for i in after]
    assert result.exact_value == max(info.exact_value for info in seen)
    assert result.exact_value == pytest.approx(result.exact["patient"], abs=1e-15)


def test_a_ladder_may_climb_to_a_finite_patience():
    seen: list[Any] = []
    config = AggregatedPPOConfig(**{**STRIKE, "patience": 4}, total_timesteps=2 * SHARE,
                                 members=2, member_patience=(4, 1), member_ladder=(1, 3),
                                 member_fraction=(1.0, 0.75))
    result = train_aggregated(config, seen.append)
    alone: list[Any] = []
    train_aggregated(AggregatedPPOConfig(**{**STRIKE, "patience": 4}, total_timesteps=SHARE),
                     alone.append)
    # the first restart is the one-restart run at H = 4, step for step
    assert [i.straight_table for i in seen[:len(alone)]] == [i.straight_table for i in alone]
    # the second ladders up to the run's patience: 1, 2, 4, then the run's own 4
    second = [(at - SHARE, h) for at, h in trained_patience(result.history) if at >= SHARE]
    assert second == [(at, [1, 2, 4, 4][at // (SHARE // 4)])
                      for at in range(0, SHARE, ROLLOUT)]
    # the run's value is the patient one, and the best of both restarts is returned
    assert result.exact_value == max(info.exact_value for info in seen)
    assert result.exact_value == pytest.approx(result.exact["patient"], abs=1e-15)


@pytest.mark.parametrize("bad, field", [
    ({"members": 2, "member_patience": (4, 4), "member_ladder": (1,)}, "member_ladder"),
    ({"members": 2, "member_patience": (4, 4), "member_ladder": (1, 0)}, "member_ladder"),
    ({"members": 2, "member_patience": (4, 4), "member_ladder": (1, 17)}, "member_ladder"),
    ({"members": 2, "member_patience": (4, 4), "member_ladder": (1, True)}, "member_ladder"),
    ({"members": 2, "member_ladder": (1, 2)}, "member_ladder"),
    ({"members": 2, "member_init": (0.5,)}, "member_init"),
    ({"members": 2, "member_init": (0.5, 1.0)}, "member_init"),
    ({"members": 2, "member_init": (0.5, -0.5)}, "member_init"),
    ({"members": 2, "member_init": (0.5, float("nan"))}, "member_init"),
    ({"members": 2, "member_init": "0.5,0.5"}, "member_init"),
])
def test_bad_ladder_and_init_settings_are_refused_by_name(bad: dict[str, Any], field: str):
    settings = {**STRIKE, "total_timesteps": 2 * SHARE, **bad}
    with pytest.raises(ParameterError) as err:
        check_config(AggregatedPPOConfig(**settings))
    assert err.value.parameter == field
    assert field in str(err.value)


@pytest.mark.slow
def test_ladder_escapes_the_symmetric_table_of_the_strike_restarts():
    """The d = 6, tau = 2 fence (N 12, k 2, t 8, p_d 0.75): every strike restart ends at the
    same symmetric table, 87.1-87.3% of the `strong` optimum 0.1209 (measured, five seeds),
    whose optimum is asymmetric; the ladder from SB3's start alone reached 94.1-95.2% on
    seeds 0-3 (docs/results/timed-turns.md). Seed 1 here (95.2% measured): above 90%, so past
    every strike restart, is the smoke check of the mechanism."""
    from agents.training import patrol

    args = patrol.Args(num_segments=12, num_robots=2, tau=2, penetration_time=8, p_detect=0.75,
                       intruder="full_knowledge_timed", seed=1, evaluate=False)
    config = patrol.aggregated_config(patrol.prepare(args, dry_run=True).args)
    # (one of train.py's ladders: from SB3's start)
    assert (5, 0.0) in zip(config.member_ladder, config.member_init, strict=True)
    ladder = AggregatedPPOConfig(**{
        **{f: getattr(config, f) for f in config.__dataclass_fields__},
        "members": 1, "member_patience": (6,), "member_fraction": (0.8,),
        "member_ladder": (5,), "member_init": (0.0,), "total_timesteps": 3_000_000})
    result = train_aggregated(ladder)
    assert result.exact_value >= 0.90 * 0.12091507065146101
