"""Issue 34: per-restart patience (``member_patience``) and the third restart of train.py's
timed defaults.

* a restart of patient strikes may follow the plain one, and the restarts before it train
  exactly as the two-restart run of the previous defaults (so the run is never below it, seed
  by seed);
* each member's patient share is its own (``member_fraction``), and ``curriculum_restore``
  starts a member's strike phase from that member's best policy, not another member's;
* the settings are checked, named, and train.py's lock-in settings give the third restart
  where turns cost 2 or more.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agents.learned import extract_straight_table  # noqa: E402
from agents.training import aggregated  # noqa: E402
from agents.training.aggregated import (  # noqa: E402
    AggregatedPPOConfig,
    check_config,
    lock_in_members,
    lock_in_settings,
    train_aggregated,
)
from analytic.errors import ParameterError  # noqa: E402
from analytic.model import SectionModel  # noqa: E402

#: tests/test_timed_lockin.py's small fence (d = 4, tau = 2) and a run of a few updates
FENCE: dict[str, Any] = {"num_segments": 8, "num_robots": 2, "tau": 2, "penetration_time": 8,
                         "p_detect": 0.9}
SECTION = SectionModel(4, 8, 2, 0.9)
ROLLOUT = 8 * 2 * 32  # robot-steps per update
STRIKE: dict[str, Any] = {**FENCE, "intruder": "full_knowledge_timed", "episodes": "strike",
                          "gamma": 1.0, "gae_lambda": 1.0, "ent_coef": 0.0, "init_straight": 0.0,
                          "policy_head": "certain", "certainty": 0.05, "num_fences": 8,
                          "n_steps": 32, "batch_size": 256, "n_epochs": 2,
                          "learning_rate": 3e-2, "keep_best": True}
SHARE = 4 * ROLLOUT  # each restart's budget: four updates


def test_third_restart_follows_the_two_of_the_previous_defaults_unchanged():
    three: list[Any] = []
    two: list[Any] = []
    config = AggregatedPPOConfig(**STRIKE, total_timesteps=3 * SHARE, members=3,
                                 member_patience=(4, -1, 16), member_fraction=(1.0, 1.0, 0.5),
                                 curriculum_restore=True)
    result = train_aggregated(config, three.append)
    # the previous defaults: patient H = d for the whole first restart, then a plain one
    train_aggregated(AggregatedPPOConfig(**STRIKE, total_timesteps=2 * SHARE, members=2,
                                         plain_members=1, curriculum_patience=4,
                                         curriculum_fraction=1.0), two.append)
    first_two = three[:len(two)]  # (then the third restart's first point)
    assert [i.timesteps for i in first_two] == [i.timesteps for i in two]
    assert [i.straight_table for i in first_two] == [i.straight_table for i in two]
    assert [i.exact_value for i in first_two] == [i.exact_value for i in two]
    # every update trained on its member's phase: H = 4, infinite, then H = 16 for half of
    # the third share and infinite patience after it
    for entry in result.history[1:]:
        trained_at = entry["timesteps"] - ROLLOUT
        member = trained_at // SHARE
        assert entry["member"] == member
        into = trained_at - member * SHARE
        expected = {0: 4, 1: -1, 2: 16 if into < SHARE / 2 else -1}[member]
        assert entry["strike_patience"] == expected
    # the run returns the best of all three by the exact strong value
    assert result.exact_value == max(info.exact_value for info in three)
    assert result.exact_value >= max(info.exact_value for info in two)


def test_restore_starts_the_strike_phase_from_the_members_own_best(monkeypatch):
    """The strike phase of the third restart starts from the best table of that restart's
    patient phase, even where an earlier restart found a better one."""
    loaded: list[list[list[float]]] = []
    original = torch.nn.Module.load_state_dict

    def spy(self: Any, state: Any, *args: Any, **kwargs: Any) -> Any:
        out = original(self, state, *args, **kwargs)
        if hasattr(self, "mlp_extractor"):  # the policy network
            loaded.append(extract_straight_table(self, SECTION).tolist())
        return out

    monkeypatch.setattr(torch.nn.Module, "load_state_dict", spy)
    seen: list[Any] = []
    config = AggregatedPPOConfig(**STRIKE, total_timesteps=3 * SHARE, members=3,
                                 member_patience=(4, -1, 16), member_fraction=(1.0, 1.0, 0.5),
                                 curriculum_restore=True)
    result = train_aggregated(config, seen.append)
    # the third member's patient phase: its first point (fresh network) up to the switch
    phase = [info for info in seen if 2 * SHARE <= info.timesteps <= 2 * SHARE + SHARE / 2]
    own_best = max(phase, key=lambda info: info.exact_value)
    earlier = [info for info in seen if info.timesteps < 2 * SHARE]
    # (this seed: an earlier restart's best is better, so the global best is another policy)
    assert max(info.exact_value for info in earlier) > own_best.exact_value
    assert loaded, "the strike phase did not restore a policy"
    assert loaded[0] == own_best.straight_table
    # (the final load is the run's best, kept by keep_best, when it is not the last table)
    assert result.straight_table == max(seen, key=lambda i: i.exact_value).straight_table


@pytest.mark.parametrize("bad, field", [
    ({"members": 3, "member_patience": (4, -1)}, "member_patience"),
    ({"members": 2, "member_patience": (4, -2)}, "member_patience"),
    ({"members": 2, "member_patience": (4, True)}, "member_patience"),
    ({"members": 2, "member_patience": (4, -1), "curriculum_patience": 4}, "member_patience"),
    ({"members": 2, "member_patience": (4, -1), "plain_members": 1}, "member_patience"),
    ({"members": 2, "member_patience": (4, -1), "episodes": "arrivals"}, "member_patience"),
    ({"members": 2, "member_fraction": (1.0, 0.5)}, "member_fraction"),
    ({"members": 2, "member_patience": (4, -1), "member_fraction": (1.0,)}, "member_fraction"),
    ({"members": 2, "member_patience": (4, -1), "member_fraction": (1.0, 1.5)},
     "member_fraction"),
    ({"members": 2, "member_patience": (4, -1), "member_fraction": (1.0, float("nan"))},
     "member_fraction"),
    ({"members": 2, "member_patience": "4,-1"}, "member_patience"),
])
def test_bad_member_settings_are_refused_by_name(bad: dict[str, Any], field: str):
    settings = {**STRIKE, "total_timesteps": 2 * SHARE, **bad}
    with pytest.raises(ParameterError) as err:
        check_config(AggregatedPPOConfig(**settings))
    assert err.value.parameter == field
    assert field in str(err.value)


def test_lock_in_settings_add_the_late_patient_restart():
    d = 6
    settings = lock_in_settings("strike", -1, 3, d)
    ladders = len(aggregated.LOCK_IN_LADDER_INITS)
    assert settings["members"] == 3 + ladders == lock_in_members("strike", -1, 3)
    late = aggregated.LOCK_IN_LATE_PATIENCE * d
    # the first three restarts as before; the patience ladders (tests/test_timed_ladder.py)
    # follow them
    assert settings["member_patience"][:3] == (d, -1, late)
    assert settings["member_fraction"][:3] == (aggregated.LOCK_IN_CURRICULUM_FRACTION, 1.0,
                                               aggregated.LOCK_IN_LATE_FRACTION)
    assert settings["member_ladder"][:3] == (1, 1, 1)
    assert settings["member_init"][:3] == (0.0, 0.0, 0.0)
    assert settings["curriculum_restore"] is True and settings["keep_best"] is True
    # a valid configuration as train.py builds it
    check_config(AggregatedPPOConfig(**{**STRIKE, **settings,
                                        "total_timesteps": (3 + ladders) * SHARE}))
    # tau 1 and arrival episodes: no restarts; a finite patience: the plain run and a ladder
    assert lock_in_members("strike", -1, 1) == 1
    assert lock_in_members("strike", 8, 3) == 2
    assert lock_in_members("arrivals", -1, 3) == 1


def test_command_line_reads_member_lists():
    parser = aggregated._parser()
    ns = parser.parse_args(["--members", "3", "--member-patience", "4,-1,16",
                            "--member-fraction", "1,1,0.6"])
    assert ns.member_patience == (4, -1, 16) and ns.member_fraction == (1.0, 1.0, 0.6)
    assert parser.parse_args([]).member_patience == ()
    with pytest.raises(SystemExit):
        parser.parse_args(["--member-patience", "4,x"])
    assert np.isfinite(ns.member_fraction).all()


@pytest.mark.slow
def test_third_restart_learns_the_certain_face_where_the_first_two_do_not():
    """The d = 4, tau = 3 fence (N 12, k 3, t 8, p_d 1): its `strong` optimum (0.25) needs four
    straight choices exactly certain (none may turn next to an end); strikes at infinite
    patience stop near 69% of it and patient strikes at H = d near 34% (measured, five seeds),
    while the third restart of train.py's defaults alone (patient H = 4d for 60% of 3,000,000
    steps, then strikes from its best) reached 100% on every seed measured. Seed 0 here; 95%
    is the issue's bar (a measurement elsewhere: one seed is a smoke check of the mechanism)."""
    from agents.training import patrol

    args = patrol.Args(num_segments=12, num_robots=3, tau=3, penetration_time=8, p_detect=1.0,
                       intruder="full_knowledge_timed", seed=0, evaluate=False)
    config = patrol.aggregated_config(patrol.prepare(args, dry_run=True).args)
    # (the patience ladders follow the three: tests/test_timed_ladder.py)
    assert config.members >= 3 and config.member_patience[:3] == (4, -1, 16)
    third = AggregatedPPOConfig(**{
        **{f: getattr(config, f) for f in config.__dataclass_fields__},
        "members": 1, "member_patience": (16,), "member_fraction": (0.6,),
        "member_ladder": (), "member_init": (), "total_timesteps": 3_000_000})
    result = train_aggregated(third)
    assert result.exact_value >= 0.95 * 0.25
    # the face: the four choices the optimum needs certain are exactly 1 in the returned table
    table = np.asarray(result.straight_table)
    assert table[0, 0] == table[1, 0] == table[1, 1] == table[3, 1] == 1.0
