"""The attacker trained by sb3-contrib's MaskablePPO (``AttackerConfig``'s one trainer):
its VecEnv's masks and per-attack returns, seeding, and an exact check that a short run learns.

The exact oracle (:func:`first_attack_value`) is independent of the env: the success probability
of an attacker's first attack from the patrol's long-run start, from the robots' joint chain
(independent robots: the Kronecker product of one robot's transition matrix) and the exact ppd
table, by solving the stopping problem "wait, or attack segment g at joint state S".
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agents.best_response import FullBestResponse, strong_value
from agents.training.attacker import (
    AttackerConfig,
    LearnedAttacker,
    make_section_network,
    train_attacker,
)
from analytic.errors import ParameterError
from analytic.model import FenceModel, transition_matrix
from analytic.objectives import long_run_frequencies
from analytic.ppd import model_table
from fence_env.engine import encode_observation

TINY = FenceModel(num_segments=6, num_robots=2, tau=1, penetration_time=4, p_detect=0.9)
TABLE = 0.5
FAST = {"num_envs": 16, "rollout": 16, "epochs": 1, "minibatches": 1}


def _sb3() -> Any:
    pytest.importorskip("sb3_contrib")
    from agents.training import attacker_sb3

    return attacker_sb3


def _make_net(model: FenceModel) -> Any:
    from fence_env.engine import FenceEngine

    robot_obs = FenceEngine(model, num_envs=1).observation_size
    return lambda: make_section_network(model.num_robots, robot_obs, model.section_length, 16)


# ----------------------------------------------------------------------------- exact oracle
def joint_observations(model: FenceModel) -> tuple[np.ndarray, np.ndarray]:
    """Full-view observations (flag 0) and robots' flat states of every joint state (k = 2)."""
    sec = model.section
    n = sec.num_states
    flat = np.stack(np.divmod(np.arange(n * n), n), axis=1)  # (n^2, 2): robot 0, robot 1
    pos_h, c = np.divmod(flat, sec.tau)
    pos, h = np.divmod(pos_h, 2)
    robots = encode_observation(pos, h, c, sec.d, sec.tau).reshape(n * n, -1)
    obs = np.concatenate([robots, np.zeros((n * n, 1), dtype=np.float32)], axis=1)
    return obs.astype(np.float32), flat


def joint_masks(model: FenceModel, flat: np.ndarray) -> np.ndarray:
    """Allowed actions when no attack is under way: wait, and the unoccupied segments."""
    d = model.section_length
    pos = flat // (2 * model.tau)
    mask = np.ones((flat.shape[0], model.num_segments + 1), dtype=bool)
    for r in range(model.num_robots):
        mask[np.arange(flat.shape[0]), 1 + r * d + pos[:, r]] = False
    return mask


def first_attack_value(model: FenceModel, table: float, probs: np.ndarray) -> float:
    """Exact success probability of the first attack of a memoryless full-view attacker.

    ``probs`` (n^2, N + 1): the attacker's action probabilities in every joint state while no
    attack is under way. Robots start independently from the long-run frequencies.
    """
    sec = model.section
    step = transition_matrix(sec.d, sec.tau, table, sec.topology)
    joint = np.kron(step, step)
    ppd = model_table(sec, table).reshape(sec.num_states, sec.d)
    _, flat = joint_observations(model)
    success = np.zeros(flat.shape[0])
    for r in range(model.num_robots):
        seg = slice(1 + r * sec.d, 1 + (r + 1) * sec.d)
        success += (probs[:, seg] * (1.0 - ppd[flat[:, r]])).sum(axis=1)
    wait = probs[:, 0]
    value = np.zeros_like(success)
    for _ in range(20000):  # monotone from 0; never attacking keeps 0
        value = success + wait * (joint @ value)
    freq = long_run_frequencies(sec.d, sec.tau, table, sec.topology).reshape(-1)
    return float(np.kron(freq, freq) @ value)


def attacker_probs(model: FenceModel, attacker: Any) -> np.ndarray:
    """One-hot action probabilities of a deterministic attacker in every joint state."""
    obs, flat = joint_observations(model)
    mask = joint_masks(model, flat)
    act = attacker.act(obs, mask, np.random.default_rng(0))
    assert mask[np.arange(act.size), act].all()
    probs = np.zeros(mask.shape)
    probs[np.arange(act.size), act] = 1.0
    return probs


def test_oracle_gives_the_best_response_its_exact_value() -> None:
    # the best response waits for a weakest state: its first attack wins 1 - strong exactly
    best = FullBestResponse(TINY, TABLE)
    value = first_attack_value(TINY, TABLE, attacker_probs(TINY, best))
    assert value == pytest.approx(1.0 - strong_value(TINY.section, TABLE), abs=1e-9)
    # and the uniform attacker does worse
    _, flat = joint_observations(TINY)
    mask = joint_masks(TINY, flat)
    uniform = first_attack_value(TINY, TABLE, mask / mask.sum(axis=1, keepdims=True))
    assert uniform < value - 0.05


# ----------------------------------------------------------------------------- the VecEnv
def test_vec_env_masks_are_the_cores_and_a_masked_action_raises() -> None:
    sb3 = _sb3()
    venv = sb3.AttackVecEnv(TINY, np.full((3, 2), 0.5), "full", 4, seed=0)
    venv.reset()
    masks = np.stack(venv.env_method("action_masks"))
    assert np.array_equal(masks, venv.core.masks())
    occupied = int(np.flatnonzero(~masks[0])[0])  # a segment a robot stands on
    action = np.zeros(4, dtype=np.int64)
    action[0] = occupied
    venv.step_async(action)
    with pytest.raises(ValueError, match="masked"):
        venv.step_wait()


@pytest.mark.parametrize("view", ["full", "blind"])
def test_maskable_ppo_never_takes_a_masked_action_and_returns_are_per_attack(view: str) -> None:
    # One rollout of MaskablePPO with gae_lambda = 1: the return of every decision is then the
    # sum of rewards to its episode's end, which must be the outcome of the attack that the
    # decision leads to (1 penetration, 0 detection), read off the env's own record.
    sb3 = _sb3()
    if view == "full":
        make_net = _make_net(TINY)
    else:
        from agents.training.attacker import make_network

        def make_net() -> Any:
            return make_network(TINY.penetration_time + 1, TINY.num_segments + 1, 16)
    cfg = AttackerConfig(**FAST, gae_lambda=1.0, seed=3)
    algo, venv = sb3.make_maskable_ppo(TINY, np.full((3, 2), 0.5), view, cfg, make_net)
    taken: list[tuple[np.ndarray, np.ndarray]] = []
    outcomes: list[tuple[np.ndarray, np.ndarray]] = []
    step_async, step_wait = venv.step_async, venv.step_wait

    def record_async(actions: np.ndarray) -> None:
        taken.append((venv.core.masks(), np.asarray(actions).reshape(-1)))
        step_async(actions)

    def record_wait() -> Any:
        before = (venv.attacks, venv.penetrations)
        result = step_wait()
        outcomes.append((result[2].copy(), result[1].copy()))
        assert int(result[2].sum()) == venv.attacks - before[0]
        return result

    venv.step_async, venv.step_wait = record_async, record_wait  # type: ignore[method-assign]
    _, callback = algo._setup_learn(cfg.num_envs * cfg.rollout, None)
    assert algo.collect_rollouts(venv, callback, algo.rollout_buffer, cfg.rollout)
    for mask, action in taken:
        assert mask[np.arange(action.size), action].all()
    assert any(int(a.max()) > 0 for _, a in taken)  # it attacked
    done = np.stack([o[0] for o in outcomes])  # (steps, B)
    reward = np.stack([o[1] for o in outcomes])
    assert set(np.unique(reward[done])) <= {0.0, 1.0} and not reward[~done].any()
    returns = algo.rollout_buffer.returns  # (steps, B)
    checked = 0
    for env in range(cfg.num_envs):
        ends = np.flatnonzero(done[:, env])
        for step in range(cfg.rollout):
            later = ends[ends >= step]
            if later.size:
                assert returns[step, env] == pytest.approx(reward[later[0], env], abs=1e-5)
                checked += 1
    assert checked > cfg.num_envs


# ----------------------------------------------------------------------------- the trainer
def test_maskable_ppo_is_reproducible_by_seed() -> None:
    _sb3()
    import torch

    def run(seed: int) -> tuple[list[float], torch.Tensor]:
        cfg = AttackerConfig(updates=2, seed=seed, trainer="maskable_ppo", **FAST)
        trained = train_attacker(TINY, TABLE, "full", cfg)
        obs, _ = joint_observations(TINY)
        with torch.no_grad():
            logits, _ = trained.attacker.net(torch.as_tensor(obs))
        return trained.history.success, logits

    first, again, other = run(0), run(0), run(1)
    assert first[0] == again[0] and torch.equal(first[1], again[1])
    assert not torch.equal(first[1], other[1])


def test_a_short_maskable_run_beats_the_uniform_attacker_exactly() -> None:
    _sb3()
    cfg = AttackerConfig(updates=6, seed=0, trainer="maskable_ppo", num_envs=32, rollout=32,
                         epochs=2, minibatches=2)
    trained = train_attacker(TINY, TABLE, "full", cfg)
    assert isinstance(trained.attacker, LearnedAttacker)
    assert len(trained.history.success) == len(trained.history.entropy) == 6
    learned = first_attack_value(TINY, TABLE, attacker_probs(TINY, trained.attacker))
    _, flat = joint_observations(TINY)
    mask = joint_masks(TINY, flat)
    uniform = first_attack_value(TINY, TABLE, mask / mask.sum(axis=1, keepdims=True))
    best = 1.0 - strong_value(TINY.section, TABLE)
    # exact values (no sampling): the learned greedy attacker beats the uniform one
    assert uniform < learned <= best + 1e-9, (uniform, learned, best)


def test_maskable_ppo_writes_nothing_to_the_temp_folder(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """SB3 without a logger of its own makes an empty ``SB3-<date>`` folder in the temp folder
    on every learn(): the attacker's trainer gives it one that writes nowhere."""
    _sb3()
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    train_attacker(TINY, TABLE, "full", AttackerConfig(updates=1, seed=0,
                                                       trainer="maskable_ppo", **FAST))
    assert list(tmp_path.iterdir()) == []


def test_unknown_trainer_is_a_parameter_error() -> None:
    with pytest.raises(ParameterError, match="trainer"):
        train_attacker(TINY, TABLE, "full", AttackerConfig(trainer="cleanrl"))


def test_the_removed_trainer_is_refused_with_where_it_is() -> None:
    with pytest.raises(ParameterError, match=r"trainer='handwritten'.*removed.*91b7afb") as err:
        train_attacker(TINY, TABLE, "full", AttackerConfig(trainer="handwritten"))
    assert err.value.parameter == "trainer"
