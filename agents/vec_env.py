"""A Stable-Baselines3 ``VecEnv`` over the vectorised fence engine: one sub-environment per robot.

``B`` fences of ``k`` robots each are stepped together by :class:`fence_env.engine.FenceEngine`;
sub-environment ``i = b * k + r`` is robot ``r`` of fence ``b``. All robots share one policy
(the model sees a batch of ``B * k`` single-robot observations), and each robot decides on its
own (independent robots). Every ``max_cycles`` steps all fences are truncated together: the
step returns ``done = True`` for every sub-environment, ``infos[i]["terminal_observation"]``
(the observation before the reset) and ``infos[i]["TimeLimit.truncated"] = True`` so that PPO
bootstraps the value of the cut-off state instead of treating it as terminal, and then the
first observation of the next episode. ``infos[i]["episode"]`` carries the episode's return
and length for SB3's ``rollout/ep_rew_mean``. Strike episodes (``episodes="strike"``, against
the timed intruder) instead *end* after ``t - 1`` steps: one intruder per robot, struck at time
0, and nothing to bootstrap.

Seeding: ``seed(s)`` (called by ``PPO(..., seed=s)``) makes the next ``reset()`` restart the
generator from ``s``; the whole run is then reproducible.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from agents.base import TURN
from agents.fence_args import section_fence
from agents.training.base import EPISODES, SCOPES
from analytic.errors import ParameterError
from analytic.model import FenceModel, FloatArray, IntArray, check_int, check_probability
from fence_env.patrol import check_seed

#: Strong values this close to the least count as least (temperature 0).
STRIKE_TIE = 1e-9


def _check_temperature(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) \
            or not (np.isfinite(value) and value >= 0.0):
        raise ValueError(f"strike_temperature must be a finite number >= 0, got {value!r}")
    return float(value)


class SectionIntruder:
    """An intruder model played against one section at a time.

    Each arriving intruder picks a section uniformly at random and then chooses a segment in
    it by ``model`` (``"random"``, ``"full_knowledge"``, ...) from the state of that section's
    robot alone. Every robot then faces exactly the one-section game that the analytic engine
    solves (``policy_value``), at rate ``attack_rate / k``; for the random intruder this is the
    same as choosing among all unoccupied segments of the fence (each section has d - 1).

    Parameters
    ----------
    model : str
        An intruder name of :data:`fence_env.intruders.INTRUDER_NAMES`.
    """

    def __init__(self, model: str) -> None:
        from fence_env.intruders import make_intruder

        self.name = f"section:{model}"
        self.inner = make_intruder(model)
        self.uses_ppd: bool = getattr(self.inner, "uses_ppd", True)
        self.num_robots = 1
        self.d = 1

    def bind(self, model: FenceModel, policy: FloatArray, table: FloatArray) -> None:
        section_model = section_fence(model)
        self.num_robots, self.d = model.num_robots, model.section_length
        self.inner.bind(section_model, policy, table)

    def choose(self, states: IntArray, rng: np.random.Generator) -> IntArray:
        m = states.shape[0]
        section = rng.integers(0, self.num_robots, size=m)
        local = np.asarray(self.inner.choose(states[np.arange(m), section][:, None, :], rng),
                           dtype=np.int64)
        return np.where(local >= 0, section * self.d + local, -1).astype(np.int64)


class FenceVecEnv(VecEnv):
    """SB3 vectorised environment: ``num_fences`` fences x ``num_robots`` robots.

    Parameters
    ----------
    model : FenceModel
        The fence (N, k, tau, t, p_d).
    num_fences : int
        Fences simulated in parallel (B); ``num_envs = B * k``.
    intruder : str
        ``"random"``, ``"full_knowledge"``, ``"full_knowledge_timed"`` or ``"partial_knowledge"``.
    attack_rate : float
        Probability that a new intruder arrives at a fence in one step.
    max_cycles : int
        Episode length; every episode is truncated (never terminated) after it.
    defender_policy : float or array_like (d, 2)
        The straight-probability table the knowledge-based intruders assume.
    reward_mode : {"team", "section"}
        Reward of every robot for every intruder, or only of the robot of its section.
    intruder_scope : {"section", "fence"}
        ``"section"``: each intruder plays its model against one uniformly chosen section
        (:class:`SectionIntruder`, the game of the exact analysis); ``"fence"``: against the
        whole fence of independent robots (a full-knowledge intruder then attacks the weakest).
    seed : int or None
        Initial seed of the generator (``seed()`` can set another before a reset).
    reward_centering : bool
        Reward each intruder's outcome (+1 detected, -1 through) minus the running mean
        outcome of the last ``centering_window`` or so intruders, instead of the outcome
        itself. Where the patrol decides how often intruders come (the timed intruder waits for
        a weak state), the plain per-step reward pays the patrol for making intruders rare;
        the centred one has, at the current mean, the gradient of the detected *share*, the
        objective (docs/results/timed.md). Where arrivals do not depend on the patrol it only
        subtracts a baseline. The statistics and episode returns stay uncentred.
    centering_window : int
        Intruders over which the running mean is taken (an exponential average).
    episodes : {"arrivals", "strike"}
        ``"arrivals"``: intruders arrive during long episodes as the intruder model says
        (truncated after ``max_cycles``). ``"strike"`` (only with
        ``intruder="full_knowledge_timed"`` and the section scope): every episode is one
        intruder striking at time 0. Each robot starts in a recurrent state of the current
        policy drawn with weight ``exp(-(v(s) - v_min) / strike_temperature)``, v the state's
        strong value (the least ppd over the unoccupied segments; the timed intruder strikes at
        the least, so temperature 0 draws only its states); the intruder attacks the segment
        of least ppd; no other intruder arrives; the episode *ends* (terminal, not truncated)
        at ``t - 1`` steps, when the intruder is through if it was not caught. The return of
        an episode is then its intruder's outcome (+1 / -1), and the expected return is a soft
        minimum of the strong values whose gradient is the weights' average of their
        gradients. Each robot plays its own section: the engine runs ``num_fences x k``
        one-robot fences (the same ``num_envs``); ``max_cycles`` is not used.
    strike_temperature : float
        Temperature of the strike starts, >= 0 (settable: :attr:`strike_temperature`).
    """

    def __init__(self, model: FenceModel, num_fences: int = 32, intruder: str = "random",
                 attack_rate: float = 0.5, max_cycles: int = 512,
                 defender_policy: ArrayLike = 0.5, reward_mode: str = "section",
                 intruder_scope: str = "section", seed: int | None = None,
                 reward_centering: bool = False, centering_window: int = 512,
                 episodes: str = "arrivals", strike_temperature: float = 0.05,
                 patience: int | None = None) -> None:
        from fence_env.engine import FenceEngine

        self.model = model
        self.num_fences = check_int("num_fences", num_fences)
        self.max_cycles = check_int("max_cycles", max_cycles)
        check_probability("attack_rate", attack_rate)
        if intruder_scope not in SCOPES:
            raise ValueError(f"intruder_scope must be one of {SCOPES}, got {intruder_scope!r}")
        self.intruder_scope = intruder_scope
        if not model.is_partition and (intruder_scope == "section" or episodes == "strike"):
            # a section's own intruder (and the strike episodes built on it) needs sections
            raise ParameterError(
                "intruder_scope", f"territories or sensing ({model.territories}, "
                                  f"{model.sensing}) need intruder_scope='fence' and "
                                  f"episodes='arrivals', got {intruder_scope!r} and "
                                  f"{episodes!r}")
        if not isinstance(reward_centering, bool):
            raise ValueError(f"reward_centering must be a bool, got {reward_centering!r}")
        self.reward_centering = reward_centering
        self.centering_window = check_int("centering_window", centering_window)
        #: running mean outcome per intruder (+1 / -1) that centred rewards subtract
        self.outcome_mean = 0.0
        if episodes not in EPISODES:
            raise ValueError(f"episodes must be one of {EPISODES}, got {episodes!r}")
        if episodes == "strike" and (intruder != "full_knowledge_timed"
                                     or intruder_scope != "section"):
            raise ValueError("episodes='strike' needs intruder='full_knowledge_timed' and "
                             f"intruder_scope='section', got {intruder!r} and "
                             f"{intruder_scope!r}")
        self.episodes = episodes
        if patience is not None:
            patience = check_int("patience", patience, 0)
            if episodes != "strike":
                raise ParameterError("patience", f"patience={patience} is for strike episodes "
                                                 f"only, got episodes={episodes!r}")
        #: the strike episodes' patience H (None: strike at time 0)
        self.patience = patience
        self._strike_temperature = _check_temperature(strike_temperature)
        self._strike_states = np.zeros((0, 3), dtype=np.int64)
        self._strike_values = np.zeros(0)
        sim_model, sim_fences, sim_intruder = model, self.num_fences, intruder
        if episodes == "strike":
            # one section per simulated fence; the timed intruder's moment is the start state
            sim_model = section_fence(model)
            sim_fences, sim_intruder = self.num_fences * model.num_robots, "full_knowledge"
            self.max_cycles = max(1, model.penetration_time - 1)
            attack_rate = 0.0  # the one intruder arrives at reset
            if patience is not None:
                self.max_cycles = patience + model.penetration_time - 1
        self._sim_model = sim_model
        self._sim_fences = sim_fences
        intruder_model: Any = SectionIntruder(sim_intruder) if intruder_scope == "section" \
            else sim_intruder
        if patience is not None:  # one section per simulated fence: no SectionIntruder needed
            from fence_env.intruders import FullKnowledgeTimedIntruder

            intruder_model = FullKnowledgeTimedIntruder(patience=patience)
        self.engine = FenceEngine(sim_model, num_envs=sim_fences, intruder=intruder_model,
                                  attack_rate=attack_rate, defender_policy=defender_policy,
                                  reward_mode=reward_mode, record=False)
        if episodes == "strike":
            self._update_strike_states()
        self.render_mode: str | None = None
        self._rng = np.random.default_rng(check_seed(seed))
        self._pending_seed: int | None = None
        self._actions: NDArray[np.int64] | None = None
        k = model.num_robots
        n = self.num_fences * k
        self.engine.reset(self._rng)
        first = self._engine_observations()
        obs_dim = int(first.shape[-1])
        observation_space = spaces.Box(low=0.0, high=1.0, shape=(obs_dim,), dtype=np.float32)
        action_space = spaces.Discrete(2)
        super().__init__(n, observation_space, action_space)
        self._elapsed = 0
        self._episode_return = np.zeros(n, dtype=np.float64)
        # Running sums for the training curve (read and cleared by ``pop_reward_stats``).
        self._reward_sum = 0.0
        self._reward_count = 0
        self._detected = 0
        self._penetrated = 0

    # ------------------------------------------------------------------ engine glue
    def _engine_observations(self) -> NDArray[np.float32]:
        obs = np.asarray(self.engine.observations(), dtype=np.float32)
        return obs.reshape(-1, obs.shape[-1])

    def set_defender_policy(self, straight: ArrayLike) -> None:
        """Tell the knowledge-based intruders the defenders' current (d, 2) table."""
        self.engine.set_defender_policy(straight)
        if self.episodes == "strike":
            self._update_strike_states()

    def _update_strike_states(self) -> None:
        """The recurrent states of the current policy and their strong values."""
        from fence_env.intruders import recurrent_strong_values

        strong, recurrent = recurrent_strong_values(self.model.section,
                                                    self.engine.defender_policy, self.engine.ppd)
        recurrent &= np.isfinite(strong)  # (a section of one segment has no free segment)
        self._strike_states = np.argwhere(recurrent).astype(np.int64)
        self._strike_values = strong[recurrent]
        if self.patience is not None:  # random arrivals: the long-run frequencies
            from analytic.objectives import long_run_frequencies

            section = self.model.section
            freq = long_run_frequencies(section.d, section.tau, self.engine.defender_policy,
                                        section.topology)
            self._arrival_weights = freq[recurrent]

    @property
    def strike_temperature(self) -> float:
        """Temperature of the strike starts (the trainer anneals it to 0)."""
        return self._strike_temperature

    @strike_temperature.setter
    def strike_temperature(self, value: float) -> None:
        self._strike_temperature = _check_temperature(value)

    def strike_weights(self) -> FloatArray:
        """Probability of each strike start state (:meth:`strike_states`) at the next reset."""
        if self.patience is not None:
            weights = self._arrival_weights
            return weights / weights.sum()
        values = self._strike_values
        if values.size == 0:
            return values
        gap = values - values.min()
        if self.strike_temperature > 0.0:
            weights = np.exp(-gap / self.strike_temperature)
        else:
            weights = (gap <= STRIKE_TIE).astype(np.float64)
        return weights / weights.sum()

    def strike_states(self) -> IntArray:
        """The section states ``(pos, h, c)`` strikes may start in, shape (n, 3) (a copy)."""
        return self._strike_states.copy()

    def pop_reward_stats(self) -> dict[str, float]:
        """Mean reward per robot-step and intruder outcomes since the last call."""
        mean = self._reward_sum / self._reward_count if self._reward_count else float("nan")
        finished = self._detected + self._penetrated
        stats = {
            "mean_reward": mean,
            "robot_steps": float(self._reward_count),
            "intruders": float(finished),
            "detected_share": self._detected / finished if finished else float("nan"),
        }
        self._reward_sum, self._reward_count = 0.0, 0
        self._detected = self._penetrated = 0
        return stats

    # ------------------------------------------------------------------ VecEnv API
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Restart the generator from ``seed`` at the next :meth:`reset`."""
        seed = check_seed(seed)
        if seed is None:
            seed = int(np.random.default_rng().integers(0, 2**32 - 1))
        self._pending_seed = seed
        return [int(seed) + i for i in range(self.num_envs)]

    def reset(self) -> VecEnvObs:
        if self._pending_seed is not None:
            self._rng = np.random.default_rng(self._pending_seed)
            self._pending_seed = None
        start = None
        strike = self.episodes == "strike"
        if strike:
            weights = self.strike_weights()
            if weights.size:
                pick = self._rng.choice(weights.size, size=(self._sim_fences, 1), p=weights)
                start = self._strike_states[pick]
            self.engine.attack_rate = 1.0  # the episode's one intruder, at time 0
        try:
            self.engine.reset(self._rng, start=start)
        finally:
            if strike:
                self.engine.attack_rate = 0.0
        self._elapsed = 0
        self._episode_return[:] = 0.0
        return self._engine_observations()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs).astype(np.int64)

    def step_wait(self) -> VecEnvStepReturn:
        rewards, ended = self._advance()
        obs = self._engine_observations()
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if ended:
            dones = np.ones(self.num_envs, dtype=bool)
            for i, info in enumerate(infos):
                info["terminal_observation"] = obs[i]
                if self.episodes == "arrivals":  # a strike episode ends: nothing to bootstrap
                    info["TimeLimit.truncated"] = True
                info["episode"] = {"r": float(self._episode_return[i]), "l": self._elapsed}
            obs = np.asarray(self.reset(), dtype=np.float32)
        else:
            dones = np.zeros(self.num_envs, dtype=bool)
        return obs, rewards, dones, infos

    def step_states(self, actions: np.ndarray
                    ) -> tuple[NDArray[np.float32], NDArray[np.bool_], IntArray | None]:
        """One step of every sub-environment without observations or infos.

        For a trainer that reads the robots' flat states from the engine (aggregated PPO):
        the same moves, draws, rewards and resets as ``step_async(actions); step_wait()``.

        Returns
        -------
        rewards : ndarray, float32, shape (num_envs,)
        dones : ndarray, bool, shape (num_envs,)
        truncated_states : ndarray, int64, shape (num_envs,) or None
            When the step truncated arrival episodes, every robot's flat state before the
            reset (the observation to bootstrap from); else None (no truncation, or strike
            episodes, which end).
        """
        self.step_async(actions)
        rewards, ended = self._advance()
        if not ended:
            return rewards, np.zeros(self.num_envs, dtype=bool), None
        final = np.asarray(self.engine.state, dtype=np.int64).reshape(-1).copy()
        self.reset()
        return (rewards, np.ones(self.num_envs, dtype=bool),
                final if self.episodes == "arrivals" else None)

    def _advance(self) -> tuple[NDArray[np.float32], bool]:
        """Move the engine one step and keep the statistics: rewards, and whether the
        episodes end now (before their reset)."""
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        turn = (self._actions == TURN).reshape(self._sim_fences, self._sim_model.num_robots)
        self._actions = None
        result = self.engine.step(turn, self._rng)
        rewards = np.asarray(result.rewards, dtype=np.float32).reshape(self.num_envs)
        self._reward_sum += float(rewards.sum())
        self._reward_count += rewards.size
        detected, penetrated = int(np.sum(result.detected)), int(np.sum(result.penetrated))
        self._detected += detected
        self._penetrated += penetrated
        self._episode_return += rewards
        if self.reward_centering and result.credited is not None:
            credited = np.asarray(result.credited, dtype=np.float32).reshape(self.num_envs)
            rewards = rewards - np.float32(self.outcome_mean) * credited
            finished = detected + penetrated
            if finished:  # each intruder moves the mean 1/window of the way to its outcome
                weight = min(1.0, finished / self.centering_window)
                self.outcome_mean += weight * ((detected - penetrated) / finished
                                               - self.outcome_mean)
        self._elapsed += 1
        return rewards, self._elapsed >= self.max_cycles

    def close(self) -> None:
        pass

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        """The sub-environment indices of ``indices`` (None: all), validated."""
        if indices is None:
            return list(range(self.num_envs))
        items = [indices] if isinstance(indices, int | np.integer) else indices
        if not isinstance(items, Iterable):
            raise ParameterError("indices", f"indices must be None, an int or a sequence of "
                                            f"ints, got {indices!r}")
        out = []
        for i in items:
            if isinstance(i, bool) or not isinstance(i, int | np.integer) \
                    or not 0 <= i < self.num_envs:
                raise ParameterError("indices", f"indices must be sub-environment indices in "
                                                f"0..{self.num_envs - 1}, got {indices!r}")
            out.append(int(i))
        return out

    def _all_indices(self, indices: VecEnvIndices, what: str) -> list[int]:
        """``indices`` when it selects every sub-environment, else a ParameterError.

        The sub-environments are the robots of fences stepped by one shared engine: an
        attribute or a method of the env acts on all of them at once, so applying it to some
        only is impossible, and doing it to all silently would be wrong.
        """
        chosen = self._indices(indices)
        if sorted(set(chosen)) != list(range(self.num_envs)):
            raise ParameterError("indices", f"{what} acts on the one engine that every "
                                            f"sub-environment shares; indices must select all "
                                            f"{self.num_envs} of them (or be None), got "
                                            f"{indices!r}")
        return chosen

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The value of the shared attribute ``attr_name``, once per selected index."""
        value = getattr(self, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set the shared attribute ``attr_name``; ``indices`` must select every
        sub-environment (they share one engine), else :class:`ParameterError`."""
        self._all_indices(indices, f"set_attr({attr_name!r})")
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call the env's method ``method_name`` once (e.g. ``"set_defender_policy"``,
        ``"pop_reward_stats"``); its result is returned once per selected index.

        ``indices`` must select every sub-environment (they share one engine), else
        :class:`ParameterError`. Through SB3's wrappers (``VecMonitor``, ...) this is the typed
        way to reach :meth:`set_defender_policy` and :meth:`pop_reward_stats`.
        """
        chosen = self._all_indices(indices, f"env_method({method_name!r})")
        method = getattr(self, method_name)
        if not callable(method):
            raise ParameterError("method_name", f"{method_name!r} is not a method of "
                                                f"{type(self).__name__}")
        result = method(*method_args, **method_kwargs)
        return [result for _ in chosen]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper],
                       indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]
