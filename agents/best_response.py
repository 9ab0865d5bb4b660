"""Exact best responses to a per-state patrol, as scripted intruder agents, and their measurement.

For a patrol whose robots all follow one straight-probability table (any per-state policy; a
robot that sees only its own state has no other kind), docs/model.md fixes two exact values:

* ``strong``: the detected share of the best *observing* attacker, which sees the robots and
  picks its moment: the least strong value over the recurrent states. Its attacker agent
  (:class:`FullBestResponse`, for ``intruder_view="full"``) waits until some robot is in a
  state whose strong value is within a tolerance of that minimum, then attacks the weakest
  unoccupied segment;
* ``blind``: the detected share of the best *blind* attacker, the least long-run average ppd
  over all segments, ``min_j sum_s pi(s) ppd_j(s)``. Its agent (:class:`BlindBestResponse`, for
  ``intruder_view="blind"``) attacks that segment whenever it is free to.

The attacker's *success rate* is 1 minus that share: penetrations per attack. Both agents act
through the intruder agent's action space (:mod:`fence_env.adversary`), so a learned attacker
and the exact best response are measured by the same code (:func:`measure_attacker`), which
runs the env's batched core with the robots sampling the table.

The exploitability of a patrol is how much the best response gains on it compared with the best
patrol: ``optimum - value``, with ``optimum`` the value of the optimised per-state policy.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.exact import blind_value
from analytic.model import (
    FenceModel,
    IntArray,
    SectionModel,
    as_policy,
    check_int,
    flat_state,
    turn_axis,
)
from fence_env.adversary import WAIT, AttackCore, check_view, stationary_starts
from fence_env.engine import FenceEngine

#: slack on the strong value below which a state counts as one of the weakest
STATE_TOLERANCE = 1e-9
#: the exact objective that measures each view's best attacker
VIEW_OBJECTIVE: dict[str, str] = {"full": "strong", "blind": "blind"}


# ----------------------------------------------------------------------------- exact values
def strong_value(section: SectionModel, straight: ArrayLike) -> float:
    """The ``strong`` objective: least strong value over the recurrent states."""
    from analytic.objectives import model_value

    return float(model_value(section, as_policy(straight, section.d), "strong"))


def exact_value(section: SectionModel, straight: ArrayLike, view: str) -> float:
    """Detected share of the best attacker with ``view``: ``strong`` (full) or ``blind``."""
    view = check_view(view)
    return strong_value(section, straight) if view == "full" else blind_value(section, straight)


# ----------------------------------------------------------------------------- attackers
@runtime_checkable
class Attacker(Protocol):
    """An intruder agent acting on batches: observation vectors and masks to actions."""

    name: str

    def act(self, observation: NDArray[np.float32], mask: NDArray[np.bool_],
            rng: np.random.Generator) -> IntArray:
        """Actions (B,) in 0..N for observations (B, L) and allowed-action masks (B, N + 1)."""
        ...


def decode_full_observation(observation: ArrayLike, model: FenceModel) -> IntArray:
    """Robots' flat states ``(pos * 2 + h) * max(tau, 1) + c`` from full-view observations.

    Parameters
    ----------
    observation : array_like, shape (B, k (d + 2 + max(tau, 1)) + 1)
    model : FenceModel

    Returns
    -------
    ndarray, int64, shape (B, k)
    """
    d, m, k = model.section_length, turn_axis(model.tau), model.num_robots
    size = d + 2 + m
    obs = np.asarray(observation)
    if obs.ndim != 2 or obs.shape[1] != k * size + 1:
        raise ValueError(f"observation must have shape (B, {k * size + 1}), got {obs.shape}")
    blocks = obs[:, : k * size].reshape(-1, k, size)
    pos = blocks[..., :d].argmax(axis=-1)
    h = blocks[..., d:d + 2].argmax(axis=-1)
    c = blocks[..., d + 2:].argmax(axis=-1)
    return flat_state(pos, h, c, m).astype(np.int64)


class FullBestResponse:
    """The exact best observing attacker (``intruder_view="full"``) of a patrol table.

    Parameters
    ----------
    model : FenceModel
    straight : float or array_like, shape (d, 2)
        The patrol's table (every robot follows it).
    tolerance : float
        A joint state is weakest when its strong value is within this of the minimum.
    """

    name = "best_response_full"

    def __init__(self, model: FenceModel, straight: ArrayLike,
                 tolerance: float = STATE_TOLERANCE) -> None:
        from analytic.objectives import recurrent_states, state_values
        from analytic.ppd import model_table

        sec = model.section
        self.model = model
        self.table = as_policy(straight, sec.d)
        ppd = model_table(sec, self.table)
        # ppd row per flat state, the robot's own segment excluded (the full view cannot pick it)
        rows = ppd.reshape(sec.num_states, sec.d).copy()
        own = np.arange(sec.num_states) // (2 * sec.tau)
        rows[np.arange(sec.num_states), own] = np.inf
        self._rows = rows
        strong, _ = state_values(ppd)
        recurrent = recurrent_states(sec.d, sec.tau, self.table, sec.topology).reshape(-1)
        self.value = float(strong.reshape(-1)[recurrent].min())
        self.threshold = self.value + float(tolerance)

    def act(self, observation: NDArray[np.float32], mask: NDArray[np.bool_],
            rng: np.random.Generator) -> IntArray:
        flat = decode_full_observation(observation, self.model)
        values = self._rows[flat].reshape(flat.shape[0], -1)  # (B, N), inf at occupied
        weakest = values.min(axis=1)
        segment = values.argmin(axis=1)
        attack = (weakest <= self.threshold) & mask[np.arange(flat.shape[0]), 1 + segment]
        return np.where(attack, 1 + segment, WAIT).astype(np.int64)


class BlindBestResponse:
    """The exact best blind attacker (``intruder_view="blind"``): the segment of least long-run
    average ppd, attacked whenever the intruder is free.

    Parameters
    ----------
    model : FenceModel
    straight : float or array_like, shape (d, 2)
    """

    name = "best_response_blind"

    def __init__(self, model: FenceModel, straight: ArrayLike) -> None:
        from analytic.objectives import average_ppd, long_run_frequencies
        from analytic.ppd import model_table

        sec = model.section
        self.model = model
        self.table = as_policy(straight, sec.d)
        freq = long_run_frequencies(sec.d, sec.tau, self.table, sec.topology)
        ppd = model_table(sec, self.table)
        self.average = average_ppd(freq, ppd)
        self.segment = int(np.argmin(self.average))  # in section 0; every section is alike
        self.value = float(self.average.min())

    def act(self, observation: NDArray[np.float32], mask: NDArray[np.bool_],
            rng: np.random.Generator) -> IntArray:
        free = mask[:, 1 + self.segment]
        return np.where(free, 1 + self.segment, WAIT).astype(np.int64)


def best_response(model: FenceModel, straight: ArrayLike, view: str) -> Attacker:
    """The exact best response of ``view`` to the table ``straight``."""
    view = check_view(view)
    if view == "full":
        return FullBestResponse(model, straight)
    return BlindBestResponse(model, straight)


# ----------------------------------------------------------------------------- measurement
@dataclass
class AttackStats:
    """Monte Carlo success rate of an attacker, next to the exact best response's.

    Attributes
    ----------
    attacker, view : str
    attacks, penetrations : int
    success_rate : float
        penetrations / attacks.
    ci_low, ci_high : float
        95% interval (normal, standard error clustered by fence: attacks of one fence are
        not independent).
    exact_best : float
        1 - the exact value of the view's objective (the best attacker's success rate).
    """

    attacker: str
    view: str
    attacks: int
    penetrations: int
    success_rate: float
    ci_low: float
    ci_high: float
    exact_best: float

    @property
    def ratio(self) -> float:
        """success_rate / exact_best (1.0 when the exact best is 0)."""
        return self.success_rate / self.exact_best if self.exact_best > 0 else 1.0

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> AttackStats:
        return cls(**data)


def clustered_rate(successes: ArrayLike, trials: ArrayLike) -> tuple[float, float]:
    """Ratio estimate sum(s) / sum(n) over clusters and its standard error.

    Parameters
    ----------
    successes, trials : array_like, shape (m,)
        Per cluster (fence).

    Returns
    -------
    rate, se : float
    """
    s = np.asarray(successes, dtype=np.float64)
    n = np.asarray(trials, dtype=np.float64)
    total = n.sum()
    if total == 0:
        return float("nan"), float("nan")
    rate = s.sum() / total
    m = s.size
    if m < 2:
        return float(rate), float("nan")
    resid = s - rate * n
    se = np.sqrt(m / (m - 1) * np.sum(resid ** 2)) / total
    return float(rate), float(se)


def measure_attacker(model: FenceModel, straight: ArrayLike, view: str, attacker: Attacker, *,
                     num_envs: int = 256, steps: int = 2000, seed: int = 0) -> AttackStats:
    """Success rate of ``attacker`` against robots sampling ``straight``, by simulation.

    Runs the intruder-agent env's batched core (:class:`fence_env.adversary.AttackCore`) on
    ``num_envs`` fences for ``steps`` steps each, robots started from the patrol's long-run
    frequencies (as the env does by default). As in the env, attacks that could not finish within
    ``steps`` are masked, so every attack started is counted: counting only those resolved by
    the end would favour detections, which resolve earlier.

    Returns
    -------
    AttackStats
    """
    view = check_view(view)
    num_envs = check_int("num_envs", num_envs)
    steps = check_int("steps", steps)
    policy = as_policy(straight, model.section_length)
    rng = np.random.default_rng(seed)
    engine = FenceEngine(model, num_envs=num_envs, attack_rate=0.0, defender_policy=policy)
    core = AttackCore(engine, view, steps)  # masks attacks that could not finish in time
    engine.reset(rng, start=stationary_starts(engine, rng, num_envs))
    core.reset()
    penetrations = np.zeros(num_envs, dtype=np.int64)
    finished = np.zeros(num_envs, dtype=np.int64)
    for _ in range(steps):
        action = attacker.act(core.observations(), core.masks(), rng)
        first = core.begin(action, rng)
        engine.step(engine.policy_turns(rng), rng)
        second = core.advance(rng)
        pen = first.penetrated | second.penetrated
        det = first.detected | second.detected
        penetrations += pen
        finished += pen | det
    rate, se = clustered_rate(penetrations, finished)
    exact = 1.0 - exact_value(model.section, policy, view)
    return AttackStats(getattr(attacker, "name", type(attacker).__name__), view,
                       int(finished.sum()), int(penetrations.sum()), rate,
                       rate - 1.96 * se, rate + 1.96 * se, exact)


__all__ = [
    "VIEW_OBJECTIVE",
    "AttackStats",
    "Attacker",
    "BlindBestResponse",
    "FullBestResponse",
    "best_response",
    "blind_value",
    "clustered_rate",
    "decode_full_observation",
    "exact_value",
    "measure_attacker",
    "strong_value",
]
