"""IPPO / MAPPO on TorchRL's components (agents.training.marl): read-off, critics, seeding."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torchrl", minversion="0.15")

from agents.training.marl import (  # noqa: E402
    MarlArgs,
    TeamObservations,
    build_modules,
    read_tables,
    straight_probabilities,
    train_marl,
)
from analytic.errors import ParameterError  # noqa: E402
from analytic.model import FenceModel  # noqa: E402

SMALL = FenceModel(12, 3, 1, 6, 0.9)
TINY_RUN = {"total_steps": 3 * 8 * 16 * 2, "num_fences": 8, "rollout_steps": 16, "epochs": 2,
            "minibatches": 2, "hidden_size": 16}


def test_start_is_the_constant_patrol() -> None:
    args = MarlArgs(init_straight=0.9, **TINY_RUN)
    observe = TeamObservations(SMALL, "own")
    actor, _ = build_modules(args, SMALL, observe.size)
    for table in read_tables(actor, observe):
        assert table.shape == (4, 2)
        np.testing.assert_allclose(table, 0.9, atol=1e-6)


@pytest.mark.parametrize("sharing", ["shared", "per-robot"])
def test_read_off_is_the_network_on_every_free_state(sharing: str) -> None:
    """The table holds exactly what the actor gives each robot in each free state."""
    import torch

    args = MarlArgs(policy_sharing=sharing, **TINY_RUN)
    observe = TeamObservations(SMALL, "own")
    actor, _ = build_modules(args, SMALL, observe.size)
    with torch.no_grad():  # move away from the constant start
        for value in actor.parameters():
            value.add_(torch.randn_like(value))
    tables = read_tables(actor, observe)
    rng = np.random.default_rng(3)
    joint = rng.integers(0, 4, (50, 3)) * 2 * 1 + rng.integers(0, 2, (50, 3))  # free states
    probs = straight_probabilities(actor, observe(joint))
    for r in range(3):
        pos, h = np.divmod(joint[:, r], 2)
        # float32 network: batches of other sizes round differently (a few ulp)
        np.testing.assert_allclose(tables[r][pos, h], probs[:, r], atol=1e-6)
    if sharing == "per-robot":
        assert not np.allclose(tables[0], tables[1])


def test_mappo_critic_is_centralised_ippo_is_not() -> None:
    import torch
    from tensordict import TensorDict

    observe = TeamObservations(SMALL, "own")
    obs = torch.as_tensor(observe(np.array([[0, 2, 4], [0, 2, 6]])))  # robot 2 differs
    values = {}
    for algorithm in ("ippo", "mappo"):
        _, critic = build_modules(MarlArgs(algorithm=algorithm, **TINY_RUN), SMALL, observe.size)
        td = critic(TensorDict({("robot", "observation"): obs}, batch_size=[2]))
        values[algorithm] = td["robot", "state_value"][..., 0].detach().numpy()
    # robot 0's observation is the same in both rows: only a centralised critic tells them apart
    assert values["ippo"][0, 0] == pytest.approx(values["ippo"][1, 0], abs=1e-7)
    assert abs(values["mappo"][0, 0] - values["mappo"][1, 0]) > 1e-6


def test_training_is_seeded_and_moves_the_policy() -> None:
    args = MarlArgs(seed=5, **TINY_RUN)
    first = train_marl(args, SMALL)
    second = train_marl(args, SMALL)
    assert first.tables is not None and second.tables is not None
    for a, b in zip(first.tables, second.tables, strict=True):
        np.testing.assert_array_equal(a, b)
    assert len(first.history) == 2
    assert not np.allclose(first.tables[0], 0.95, atol=1e-7)


def test_team_observations_carry_every_robot_and_the_index() -> None:
    observe = TeamObservations(SMALL, "team")
    assert observe.with_index
    obs = observe(np.array([[0, 2, 4]]))
    assert obs.shape == (1, 3, observe.size)
    # every robot sees the same team block; only the index block differs
    block = observe.own_size * 3
    np.testing.assert_array_equal(obs[0, 0, :block], obs[0, 2, :block])
    np.testing.assert_array_equal(obs[0, :, block:], np.eye(3))


@pytest.mark.parametrize(("field", "value"), [("algorithm", "qmix"), ("observe", "all"),
                                              ("policy_sharing", "some"), ("total_steps", 0),
                                              ("init_straight", 1.0), ("gamma", 1.5)])
def test_bad_settings_name_the_setting(field: str, value: object) -> None:
    with pytest.raises(ParameterError, match=field):
        MarlArgs(**{field: value})  # type: ignore[arg-type]
