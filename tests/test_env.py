"""The PettingZoo env: PettingZoo's own API tests, arguments, infos, rewards, Monte Carlo."""

from __future__ import annotations

import functools
import math
import re

import numpy as np
import pytest
from conftest import chi2_quantile_999
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
)

import fence_env
from analytic.errors import ParameterError
from analytic.model import FenceModel
from analytic.ppd import fence_ppd, ppd_table
from fence_env import fence_patrol_v0

# Statistical checks: |MC - exact| <= Z_MAX binomial standard errors per cell, and a chi-square
# over all cells at the 0.999 quantile (Wilson-Hilferty approximation); seeds are fixed.
Z_MAX = 4.5

SMALL = {"num_segments": 8, "num_robots": 2, "tau": 2, "penetration_time": 4, "p_detect": 0.7}


# ----------------------------------------------------------------------------- PettingZoo tests
@pytest.mark.parametrize("intruder", ["random", "full_knowledge", "full_knowledge_timed",
                                      "partial_knowledge"])
def test_parallel_api(intruder: str) -> None:
    parallel_api_test(fence_env.parallel_env(intruder=intruder, attack_rate=0.5, **SMALL),
                      num_cycles=200)


def test_aec_api() -> None:
    env = fence_env.env(intruder="full_knowledge", attack_rate=0.5, **SMALL)
    api_test(env, num_cycles=200)


def test_seeding() -> None:
    seed_test(functools.partial(fence_env.env, intruder="full_knowledge", **SMALL),
              num_cycles=60)
    parallel_seed_test(functools.partial(fence_env.parallel_env, attack_rate=0.5, **SMALL),
                       num_cycles=60)


def test_seed_changes_the_run() -> None:
    def trajectory(seed: int) -> list[list[float]]:
        env = fence_env.parallel_env(attack_rate=0.5, **SMALL)
        env.reset(seed=seed)
        rng = np.random.default_rng(0)  # same actions for both seeds
        out = []
        for _ in range(60):
            _, rewards, *_ = env.step({a: int(rng.integers(2)) for a in env.agents})
            out.append(list(rewards.values()))
        return out

    assert trajectory(1) == trajectory(1)
    assert trajectory(1) != trajectory(2)


def test_max_cycles() -> None:
    max_cycles_test(fence_patrol_v0)


def test_render_modes(capsys: pytest.CaptureFixture[str]) -> None:
    render_test(fence_env.env)
    assert "|" in capsys.readouterr().out  # human mode prints the text frame


# ----------------------------------------------------------------------------- behaviour
def test_spaces_agents_and_metadata() -> None:
    env = fence_env.parallel_env(**SMALL)
    assert env.metadata["name"] == "fence_patrol_v0"
    assert env.metadata["is_parallelizable"] is True
    assert env.metadata["render_modes"] == ["human", "ansi", "rgb_array"]
    assert env.possible_agents == ["robot_0", "robot_1"]
    space = env.observation_space("robot_0")
    assert space is env.observation_space("robot_0")
    assert space.shape == (4 + 2 + 2,) and space.dtype == np.float32
    assert env.action_space("robot_1").n == 2
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(infos) == set(env.possible_agents)
    assert fence_patrol_v0.parallel_env is fence_env.parallel_env


def test_reset_start_option_places_robots() -> None:
    env = fence_env.parallel_env(**SMALL)
    obs, _ = env.reset(seed=0, options={"start": [[3, 1, 0], [1, 0, 1]]})
    expected = fence_env.encode_observation([3, 1], [1, 0], [0, 1], 4, 2)
    np.testing.assert_array_equal(obs["robot_0"], expected[0])
    np.testing.assert_array_equal(obs["robot_1"], expected[1])
    obs, _ = env.reset(options={"start": (2, 0, 0)})
    np.testing.assert_array_equal(obs["robot_1"], fence_env.encode_observation(2, 0, 0, 4, 2))
    with pytest.raises(ValueError, match="start"):
        env.reset(options={"start": (4, 0, 0)})


def test_actions_move_robots() -> None:
    env = fence_env.parallel_env(num_segments=6, num_robots=2, tau=1, penetration_time=3,
                                 attack_rate=0.0)
    env.reset(seed=0, options={"start": (1, 0, 0)})
    obs, *_ = env.step({"robot_0": 0, "robot_1": 1})  # straight / turn around
    np.testing.assert_array_equal(obs["robot_0"], fence_env.encode_observation(2, 0, 0, 3, 1))
    np.testing.assert_array_equal(obs["robot_1"], fence_env.encode_observation(1, 1, 0, 3, 1))


def test_truncation_at_max_cycles() -> None:
    env = fence_env.parallel_env(max_cycles=5, **SMALL)
    env.reset(seed=0)
    for step in range(5):
        _, _, terminations, truncations, _ = env.step(dict.fromkeys(env.agents, 0))
        assert not any(terminations.values())
        assert all(truncations.values()) == (step == 4)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"robot_0": 0, "robot_1": 0})


@pytest.mark.parametrize("mode", ["team", "section"])
def test_rewards_agree_with_infos(mode: str) -> None:
    """Each agent's info counts its section's finished intruders, which agree with the
    opt-in records; rewards follow from them."""
    env = fence_env.parallel_env(num_segments=12, num_robots=3, tau=1, penetration_time=4,
                                 p_detect=0.8, attack_rate=0.6, reward_mode=mode,
                                 max_cycles=400, record_intruders=True)
    env.reset(seed=5)
    rng = np.random.default_rng(5)
    finished = 0
    while env.agents:
        _, rewards, _, _, infos = env.step({a: int(rng.random() < 0.3) for a in env.agents})
        assert set(infos) == set(env.possible_agents)
        net = {}
        for r, agent in enumerate(env.possible_agents):
            records = [rec for rec in env.finished_intruders if rec["robot"] == r]
            assert all(rec["segment"] // 4 == r for rec in records)
            detected = sum(rec["detected"] for rec in records)
            assert infos[agent]["detected"] == detected
            assert infos[agent]["penetrated"] == len(records) - detected
            net[agent] = infos[agent]["detected"] - infos[agent]["penetrated"]
            finished += len(records)
        total = sum(net.values())
        for agent in env.possible_agents:
            assert rewards[agent] == (total if mode == "team" else net[agent])
    assert finished > 100


def test_set_defender_policy_between_episodes() -> None:
    """The full-knowledge intruder chooses by the exact ppd of the policy it was last told."""
    env = fence_env.parallel_env(intruder="full_knowledge", attack_rate=0.5, max_cycles=200,
                                 record_intruders=True, **SMALL)
    model = FenceModel(8, 2, 2, 4, 0.7)
    rng = np.random.default_rng(0)
    for policy in (np.full((4, 2), 0.5), rng.uniform(0.1, 0.9, (4, 2))):
        env.set_defender_policy(policy)
        np.testing.assert_array_equal(env.defender_policy, policy)
        env.reset(seed=1)
        checked = 0
        while env.agents:
            env.step({a: int(rng.integers(2)) for a in env.agents})
            for rec in env.finished_intruders:
                ppd = fence_ppd(model, policy, np.array(rec["states"]))
                occupied = [r * 4 + s[0] for r, s in enumerate(rec["states"])]
                ppd[occupied] = np.inf
                assert ppd[rec["segment"]] == pytest.approx(ppd.min(), abs=1e-12)
                checked += 1
        assert checked > 20


class OnceIntruder:
    """Strikes segment ``segment`` on its first call after ``arm`` (the env's time 0)."""

    def __init__(self) -> None:
        self.segment = 0
        self.armed = False

    def arm(self, segment: int) -> None:
        self.segment, self.armed = segment, True

    def bind(self, model: FenceModel, policy: np.ndarray, table: np.ndarray) -> None:
        pass

    def choose(self, states: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = np.full(states.shape[0], self.segment if self.armed else -1, dtype=np.int64)
        self.armed = False
        return out


def test_env_monte_carlo_matches_ppd_table() -> None:
    """Robots follow a per-state policy from each start state (reset options); an intruder of
    the fixed-segment kind arrives at time 0. Detected fractions agree with ppd_table."""
    d, t, tau, p_d = 3, 4, 2, 0.7
    policy = np.array([[0.8, 0.3], [0.45, 0.6], [0.25, 0.9]])
    intruder = OnceIntruder()
    env = fence_env.parallel_env(num_segments=2 * d, num_robots=2, tau=tau, penetration_time=t,
                                 p_detect=p_d, intruder=intruder, attack_rate=1.0,
                                 max_cycles=t - 1, defender_policy=policy,
                                 record_intruders=True)
    rng = np.random.default_rng(77)
    reps = 200
    table = ppd_table(d, t, tau, p_d, policy)
    straight_of = {fence_env.encode_observation(p, h, c, d, tau).tobytes(): policy[p, h]
                   for p, h, c in np.ndindex(d, 2, tau)}
    z_all = []
    seed: int | None = 0
    for state in np.ndindex(d, 2, tau):
        for j in range(d):
            hits = 0
            for _ in range(reps):
                intruder.arm(d + j)  # robot_1's section
                obs, _ = env.reset(seed=seed, options={"start": state})
                seed = None  # seeded once; later episodes continue the same stream
                done = list(env.finished_intruders)
                while env.agents:  # the policy decides from each robot's observation
                    actions = {agent: int(rng.random() >= straight_of[vec.tobytes()])
                               for agent, vec in obs.items()}
                    obs, *_ = env.step(actions)
                    done = done + env.finished_intruders
                assert len(done) == 1
                hits += done[0]["detected"]
            exact = table[state][j]
            se = math.sqrt(exact * (1 - exact) / reps)
            if se < 1e-9:
                assert hits / reps == pytest.approx(exact, abs=1e-12)
            else:
                z_all.append((hits / reps - exact) / se)
    z = np.array(z_all)
    assert np.abs(z).max() <= Z_MAX
    assert float((z ** 2).sum()) <= chi2_quantile_999(z.size)


def test_render_frames() -> None:
    env = fence_env.parallel_env(render_mode="ansi", attack_rate=1.0, **SMALL)
    env.reset(seed=3, options={"start": [[0, 0, 0], [3, 1, 1]]})
    frame = env.render()
    assert isinstance(frame, str)
    line = frame.split(" ")[0]
    assert re.fullmatch(r"\|[.>x*#]{4}\|[.{x*#]{4}\|", line), frame
    assert line[1] in ">*" and line[9] in "{*"
    assert "t=0" in frame
    env = fence_env.parallel_env(render_mode="rgb_array", **SMALL)
    env.reset(seed=0)
    image = env.render()
    assert isinstance(image, np.ndarray)
    assert image.shape == (64, 24 * 8, 3) and image.dtype == np.uint8
    assert len(np.unique(image.reshape(-1, 3), axis=0)) >= 3
    with pytest.warns(UserWarning, match="render mode"):
        assert fence_env.parallel_env(**SMALL).render() is None


# ----------------------------------------------------------------------------- bad arguments
@pytest.mark.parametrize(("name", "value"), [
    ("num_segments", 0),
    ("num_segments", 7),          # not divisible by num_robots=2
    ("num_robots", 0),
    ("num_robots", 20),
    ("tau", -1),
    ("penetration_time", 0),
    ("penetration_time", 2.5),
    ("p_detect", 0.0),
    ("p_detect", 1.5),
    ("intruder", "clever"),
    ("attack_rate", 1.2),
    ("max_cycles", 0),
    ("render_mode", "window"),
    ("defender_policy", np.ones((3, 2))),
    ("defender_policy", -0.1),
    ("reward_mode", "solo"),
    ("topology", "circle"),
])
def test_bad_arguments_raise(name: str, value: object) -> None:
    kwargs = {"num_segments": 8, "num_robots": 2, name: value}
    with pytest.raises(ValueError, match=name) as err:
        fence_env.parallel_env(**kwargs)
    if not isinstance(value, np.ndarray):
        assert str(value) in str(err.value)


def test_bad_actions_raise() -> None:
    env = fence_env.parallel_env(**SMALL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"0 \(straight\) or 1"):
        env.step({"robot_0": 2, "robot_1": 0})
    with pytest.raises(ValueError, match=r"missing: \['robot_1'\]"):
        env.step({"robot_0": 0})
    with pytest.raises(ParameterError, match=r"unknown: \['robot_7'\]") as err:
        env.step({"robot_0": 0, "robot_1": 0, "robot_7": 1})
    assert err.value.parameter == "actions"
    with pytest.raises(ValueError, match=r"one-element integer array, got .*shape \(2,\)"):
        env.step({"robot_0": np.array([0, 1]), "robot_1": 0})
    with pytest.raises(ValueError, match=r"robot_1.*0 \(straight\) or 1"):
        env.step({"robot_0": 0, "robot_1": 0.5})
    with pytest.raises(ValueError, match="must be a dict"):
        env.step([0, 1])  # type: ignore[arg-type]
    env.step({"robot_0": np.int64(1), "robot_1": True})  # numpy ints and bools are fine
    env.step({"robot_0": np.array([1]), "robot_1": np.array(0)})  # one-element arrays too


def test_step_before_reset_is_an_error() -> None:
    with pytest.raises(RuntimeError, match="before reset"):
        fence_env.parallel_env(**SMALL).step({"robot_0": 0, "robot_1": 0})


# ----------------------------------------------------------------------------- infos, masks
def check_fixed_infos(infos: dict, agents: list[str]) -> None:
    assert set(infos) == set(agents)
    for info in infos.values():
        assert tuple(info) == fence_env.INFO_KEYS
        assert isinstance(info["detected"], int) and isinstance(info["penetrated"], int)
        assert isinstance(info["TimeLimit.truncated"], bool)
        mask = info["action_mask"]
        assert mask.shape == (2,) and mask.dtype == np.int8 and mask.sum() >= 1


@pytest.mark.parametrize("intruder", ["random", "full_knowledge"])
def test_infos_have_fixed_keys_and_shapes(intruder: str) -> None:
    """Same keys and shapes at reset and every step; counts add up to the fence's totals."""
    env = fence_env.parallel_env(intruder=intruder, attack_rate=0.8, max_cycles=150,
                                 record_intruders=True, **SMALL)
    _, infos = env.reset(seed=3)
    check_fixed_infos(infos, env.possible_agents)
    rng = np.random.default_rng(3)
    finished = 0
    while env.agents:
        *_, truncations, infos = env.step({a: int(rng.integers(2)) for a in env.agents})
        check_fixed_infos(infos, env.possible_agents)
        for agent, info in infos.items():
            assert info["TimeLimit.truncated"] is truncations[agent]
        total = sum(info["detected"] + info["penetrated"] for info in infos.values())
        assert total == len(env.finished_intruders)
        finished += total
    assert finished > 50


def test_records_need_the_opt_in() -> None:
    env = fence_env.parallel_env(**SMALL)
    env.reset(seed=0)
    with pytest.raises(RuntimeError, match="record_intruders=True"):
        _ = env.finished_intruders
    with pytest.raises(ValueError, match="record_intruders"):
        fence_env.parallel_env(record_intruders="yes", **SMALL)  # type: ignore[arg-type]


@pytest.mark.parametrize(("start", "mask"), [
    ((1, 0, 0), [1, 1]),  # free, inside: both actions matter
    ((3, 0, 0), [0, 1]),  # facing out at the high end: a forced turn
    ((0, 1, 0), [0, 1]),  # facing out at the low end
    ((2, 1, 1), [1, 0]),  # mid-turn: turning is ignored
])
def test_action_mask_marks_the_one_effective_action(start: tuple, mask: list[int]) -> None:
    """Where the mask allows one action, both actions lead to the same next state."""
    outcomes = []
    for action in (0, 1):
        env = fence_env.parallel_env(attack_rate=0.0, **SMALL)  # d = 4, tau = 2
        _, infos = env.reset(seed=0, options={"start": start})
        assert infos["robot_0"]["action_mask"].tolist() == mask
        obs, *_ = env.step(dict.fromkeys(env.agents, action))
        outcomes.append(obs["robot_0"])
    assert np.array_equal(outcomes[0], outcomes[1]) == (sum(mask) == 1)


@pytest.mark.parametrize(("start", "mask"), [
    ((1, 0, 0), [1, 1]),  # free, inside
    ((3, 0, 0), [0, 1]),  # facing out at the high end: a forced turn
    ((0, 0, 0), [1, 0]),  # facing in at the low end: with free turns it cannot turn
])
def test_action_mask_with_free_turns(start: tuple, mask: list[int]) -> None:
    """tau = 0: where the mask allows one action, both actions give the same next state."""
    outcomes = []
    for action in (0, 1):
        env = fence_env.parallel_env(num_segments=8, num_robots=2, tau=0, attack_rate=0.0)
        _, infos = env.reset(seed=0, options={"start": start})
        assert infos["robot_0"]["action_mask"].tolist() == mask
        obs, *_ = env.step(dict.fromkeys(env.agents, action))
        outcomes.append(obs["robot_0"])
    assert np.array_equal(outcomes[0], outcomes[1]) == (sum(mask) == 1)


def test_registration_and_versioned_module() -> None:
    """``fence_patrol_v0`` is a proper module, registered with PettingZoo; nothing shadowed."""
    import pettingzoo

    if not hasattr(pettingzoo, "make"):  # PettingZoo < 1.27 (make test-agilerl): no registry
        assert fence_patrol_v0.register_pettingzoo_env() is False
        pytest.skip(f"PettingZoo {pettingzoo.__version__} has no registry")

    import fence_env.patrol

    assert fence_patrol_v0.__name__ == "fence_env.fence_patrol_v0"
    assert fence_env.patrol.FencePatrolEnv is fence_env.FencePatrolEnv
    assert callable(fence_env.env) and fence_env.env is fence_patrol_v0.env
    par = pettingzoo.make("parallel", "fence_patrol_v0", **SMALL)
    assert isinstance(par, fence_env.FencePatrolEnv) and par.max_cycles == 500
    aec = pettingzoo.make("aec", "fence_patrol_v0", max_cycles=7, **SMALL)
    aec.reset(seed=0)
    assert aec.unwrapped.max_cycles == 7
    assert aec.agents == ["robot_0", "robot_1"]


def test_import_and_registration_without_pettingzoo_registry() -> None:
    """Issue 21: PettingZoo < 1.27 (AgileRL pins it) has no ``pettingzoo.env_registry``, and
    ``import fence_env`` failed there. In a fresh interpreter that cannot import the registry,
    the package imports, registration says it had nothing to register in, and the envs work.
    (PettingZoo 1.27 imports its registry itself: the child imports PettingZoo first, then
    forgets the registry's modules and refuses to import them again. ``make test-agilerl``
    runs the package for real with PettingZoo 1.26.)"""
    import subprocess
    import sys

    script = """
import importlib.abc, sys

class NoRegistry(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "pettingzoo.env_registry" or name.startswith("pettingzoo.env_registry."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

import pettingzoo
for name in [m for m in sys.modules if m.startswith("pettingzoo.env_registry")]:
    del sys.modules[name]
sys.meta_path.insert(0, NoRegistry())
import fence_env
from fence_env import fence_patrol_v0
assert fence_patrol_v0.register_pettingzoo_env() is False
env = fence_env.parallel_env(intruder="agent", num_segments=8, num_robots=2, max_cycles=5)
env.reset(seed=0)
aec = fence_env.env(num_segments=8, num_robots=2, max_cycles=5)
aec.reset(seed=0)
print("ok", "pettingzoo.env_registry.registration" in sys.modules)
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["ok", "False"]
    import pettingzoo

    # the real registry where this PettingZoo has one (1.27 on), none in make test-agilerl's
    assert fence_patrol_v0.register_pettingzoo_env() is hasattr(pettingzoo, "make")


def test_random_intruder_needs_no_ppd_table() -> None:
    """A fence of 10,000 segments in one section: its ppd table would take 1.6 GB, but the
    random intruder never reads it, so none is built (issue 7.4)."""
    env = fence_env.parallel_env(num_segments=10_000, num_robots=1, penetration_time=12,
                                 attack_rate=0.5, max_cycles=30)
    assert env.engine.ppd.size == 0
    env.reset(seed=0)
    while env.agents:
        env.step({"robot_0": 0})
    knowing = fence_env.parallel_env(intruder="full_knowledge", **SMALL)
    assert knowing.engine.ppd.shape == (4, 2, 2, 4)
