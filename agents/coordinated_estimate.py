"""Monte Carlo estimates of team values under the shared draw, with confidence intervals.

Where a coordinated team's ``strong_avg`` or ``weak`` value is out of exact reach (its joint
chain is too large; :func:`analytic.coordinated.team_bounds` then gives exact bounds), this
module estimates it: independent patrols of the team are stepped by the batch simulator's
stepping rule (the tables of :func:`fence_env.team_batch.team_tables`, an implementation
independent of :mod:`analytic`'s), and the exact value of every visited joint state
(:class:`analytic.coordinated.TeamStateValues`: each segment's ppd from its sensers' own table)
is averaged over time. Averaging the exact state value, rather than simulating intruders and
detections, removes the detection noise: the only randomness left is that of the patrol.

The interval is the between-patrol one: every patrol starts at the joint start and is
independent of the others, so its time average is one draw of the estimator; the estimate is
their mean and its standard error their spread over ``sqrt(patrols)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from analytic.coordinated import TeamStateValues
from analytic.errors import ParameterError
from analytic.model import FenceModel, IntArray, flat_state
from analytic.team import team_policies, team_states
from fence_env.team_batch import team_tables

__all__ = ["ValueEstimate", "coordinated_estimate"]

_Z95 = 1.959963984540054
_OBJECTIVES = ("strong_avg", "weak")


@dataclass(frozen=True)
class ValueEstimate:
    """A Monte Carlo estimate of a long-run team value, labelled as one.

    Attributes
    ----------
    objective : str
    value : float
        The mean over the patrols of their time-averaged exact state values.
    standard_error : float
        From the spread of the patrols' averages (independent patrols).
    patrols, steps, burn_in : int
        The sample: ``patrols`` patrols of ``burn_in + steps`` steps, averaged over ``steps``.
    """

    objective: str
    value: float
    standard_error: float
    patrols: int
    steps: int
    burn_in: int

    @property
    def half_width(self) -> float:
        """Half-width of the 95% interval (normal approximation)."""
        return _Z95 * self.standard_error

    @property
    def label(self) -> str:
        """``"Monte Carlo estimate"``: what the number is."""
        return "Monte Carlo estimate"

    def describe(self, digits: int = 4) -> str:
        """``"≈ 0.6123 ± 0.0041 (Monte Carlo estimate, 95% CI, 64 patrols)"``."""
        return (f"≈ {self.value:.{digits}f} ± {self.half_width:.{digits}f} (Monte Carlo "
                f"estimate, 95% CI, {self.patrols} patrols)")

    def __str__(self) -> str:
        return self.describe()

    def to_json(self) -> dict[str, object]:
        """Plain values, with the label."""
        return {"objective": self.objective, "value": self.value, "estimate": True,
                "kind": self.label, "standard_error": self.standard_error,
                "low": self.value - self.half_width, "high": self.value + self.half_width,
                "patrols": self.patrols, "steps": self.steps, "burn_in": self.burn_in}


def _positive(name: str, value: object, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ParameterError(name, f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def coordinated_estimate(model: FenceModel, policies: ArrayLike | Sequence[ArrayLike],
                         objective: str, start: object = None, *, patrols: int = 64,
                         steps: int = 1000, burn_in: int | None = None,
                         seed: int = 0) -> ValueEstimate:
    """Monte Carlo estimate of a team's long-run ``strong_avg`` or ``weak`` value.

    Parameters
    ----------
    model : FenceModel
        On the line, any coupling (the point is ``coupling="coordinated"``, where the exact
        value may be out of reach).
    policies : float, array_like (d, 2), or one (d_r, 2) per robot
        See :func:`analytic.team.team_policies`.
    objective : {"strong_avg", "weak"}
    start : sequence of k triples, optional
        The joint start of every patrol (default every robot at ``(0, 0, 0)``).
    patrols : int >= 2
        Independent patrols (the interval comes from their spread).
    steps : int >= 1
        Steps averaged per patrol, after the burn-in.
    burn_in : int, optional
        Steps dropped first; default 16 times the longest territory's round trip (the time
        averages then carry no visible start bias: 8 seeds of 256 patrols at k = 3 gave a mean
        z-score of -0.4 to 0 against the exact values).
    seed : int

    Returns
    -------
    ValueEstimate

    Raises
    ------
    ParameterError
        Naming ``objective``, ``patrols``, ``steps``, ``burn_in``, ``model``, ``policies`` or
        ``start``; deterministic policies (every straight-probability 0 or 1) are refused,
        naming ``policies`` (one periodic orbit: :func:`analytic.coordinated.team_bounds`
        gives their exact value).
    """
    if objective not in _OBJECTIVES:
        raise ParameterError("objective", f"objective must be one of {_OBJECTIVES} (the others "
                                          f"are exact at any size), got {objective!r}")
    count = _positive("patrols", patrols, 2)
    length = _positive("steps", steps)
    tau = model.tau if isinstance(model, FenceModel) else 0
    span = max(model.territory_lengths) if isinstance(model, FenceModel) else 1
    burn = (16 * (2 * span + 2 * max(tau, 1)) if burn_in is None
            else _positive("burn_in", burn_in, 0))
    values = TeamStateValues(model, policies)       # validates model (line) and policies
    pols = team_policies(model, policies)
    joint = team_states(model, [(0, 0, 0)] * model.num_robots if start is None else start,
                        name="start")
    tables = team_tables(model, pols)
    if np.isin(tables.p_eff, (0.0, 1.0)).all():
        raise ParameterError("policies", "policies: every straight-probability is 0 or 1, so "
                                         "every patrol is the same periodic orbit and a time "
                                         "average is no estimate (its spread is 0); "
                                         "analytic.coordinated.team_bounds gives the exact value "
                                         "around the orbit")
    k = model.num_robots
    robot = np.arange(k)[None, :]
    pos = np.tile(np.array([s[0] for s in joint], dtype=np.int64), (count, 1))
    h = np.tile(np.array([s[1] for s in joint], dtype=np.int64), (count, 1))
    c = np.tile(np.array([s[2] for s in joint], dtype=np.int64), (count, 1))
    rng = np.random.default_rng(seed)
    coordinated = model.coupling == "coordinated"
    total = np.zeros(count)
    for step in range(burn + length):
        if step >= burn:
            flat: IntArray = flat_state(pos, h, c, tau)
            total += values.values(flat)[objective]
        free = c == 0
        u = rng.random((count, 1) if coordinated else (count, k))
        i = h * tables.span + pos
        goes = u < tables.p_eff[robot, i]
        turns = free & ~goes
        pos = np.where(free, np.where(goes, tables.straight_pos[robot, i],
                                      tables.turn_pos[robot, i]), pos)
        h = np.where(turns, 1 - h, h)
        c = np.where(turns, max(tau - 1, 0), np.where(free, c, c - 1))
    means = total / length
    se = float(means.std(ddof=1) / math.sqrt(count))
    return ValueEstimate(objective, float(means.mean()), se, count, length, burn)
