"""Monte Carlo validation of the exact analysis: the batch simulator against ``analytic``.

For one section model ``(d, t, tau, p_d, topology)`` and a policy, :func:`validate` estimates by
simulation (:mod:`fence_env.batch`, an independent implementation of the stepping rule)

* ``ppd_j(s)`` for every (start state s, segment j) cell, with n patrols per start state;
* the strong and weak value of every state (docs/model.md, "Objectives"): the strong value at s
  is the detected share of a full-knowledge intruder, which attacks an unoccupied argmin segment of
  the
  exact ppd at s (so it is one cell, not a biased minimum of estimates); the weak value is the
  detected share of a random intruder, one per patrol, uniform over the unoccupied segments;
* the three long-run objectives ``weak``, ``strong_avg`` and ``strong``: intruders arriving at
  every step of long independent patrols (after a burn-in), random, full-knowledge, and
  full-knowledge striking only in the patrol's weakest states;

and sets each next to the exact value from :func:`analytic.ppd.ppd_table`,
:func:`analytic.objectives.state_values` and :func:`analytic.objectives.policy_value`.

Intervals: Wilson score intervals for the binomial cells and per-state values; for the long-run
shares (intruders of one patrol are correlated) a normal interval with the standard error from
the spread between independent patrols. ``z`` is the score statistic
``(estimate - exact) / sqrt(exact (1 - exact) / n)`` (long run: ``/ se``), so a cell is covered
by its Wilson interval exactly when ``|z| <= z_crit``.

Command line: ``fence-patrol validate`` (:mod:`fence_patrol.commands.validate`).

"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from statistics import NormalDist
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from analytic.errors import ParameterError
from analytic.files import save_figure_atomic
from analytic.model import (
    DEFAULT_FENCE,
    DEFAULT_STRAIGHT,
    FloatArray,
    as_policy,
    check_int,
    check_probability,
    check_topology,
)
from analytic.objectives import policy_value, state_values
from analytic.ppd import ppd_table
from fence_env.batch import (
    LongRunCounts,
    PatientCounts,
    detection_counts,
    long_run_counts,
    patient_counts,
)
from fence_patrol.reports.common import SCHEMA_VERSIONS, check_schema, new_figure

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "CHAIN_BLOCK",
    "LongRunEstimate",
    "ShardRunner",
    "ValidationResult",
    "chi_square_sf",
    "patient_key",
    "score_z",
    "validate",
    "wilson_interval",
]

#: exact values this close to 0 or 1 are treated as degenerate (zero variance) cells
_DEGENERATE = 1e-12
#: simulated robot-steps above which a progress bar is shown (on a terminal)
_PROGRESS_STEPS = 200_000_000
#: most robot-steps one validation may simulate (about 20 minutes on one core of the
#: development machine at ~1e8 robot-steps per second); refused up front
VALIDATE_WORK_LIMIT = 10**11

# The CLI defaults: the project's default model (one section of N = 24, k = 3).
DEFAULT_D = DEFAULT_FENCE.section_length
DEFAULT_T = DEFAULT_FENCE.penetration_time
DEFAULT_TAU = DEFAULT_FENCE.tau
DEFAULT_P_D = DEFAULT_FENCE.p_detect
DEFAULT_P = DEFAULT_STRAIGHT
DEFAULT_N = 100_000
DEFAULT_CHAINS = 100
DEFAULT_CHAIN_STEPS = 20_000


# ----------------------------------------------------------------------------- statistics
def wilson_interval(successes: ArrayLike, n: ArrayLike, confidence: float = 0.95
                    ) -> tuple[FloatArray, FloatArray]:
    """Wilson score interval of binomial proportions.

    Parameters
    ----------
    successes, n : array_like of int, broadcastable
        Successes and trials (n >= 1).
    confidence : float
        Two-sided confidence level in (0, 1).

    Returns
    -------
    low, high : ndarray float64, the broadcast shape
    """
    confidence = _check_confidence(confidence)
    x = np.asarray(successes, dtype=np.float64)
    trials = np.asarray(n, dtype=np.float64)
    z = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    share = x / trials
    denom = 1.0 + z * z / trials
    centre = (share + z * z / (2.0 * trials)) / denom
    half = z / denom * np.sqrt(share * (1.0 - share) / trials + z * z / (4.0 * trials * trials))
    # at x = 0 or x = n one end is exactly 0 or 1; avoid round-off just inside it
    low = np.where(x <= 0, 0.0, np.clip(centre - half, 0.0, 1.0))
    high = np.where(x >= trials, 1.0, np.clip(centre + half, 0.0, 1.0))
    return low, high


def score_z(estimate: ArrayLike, exact: ArrayLike, n: ArrayLike) -> FloatArray:
    """Score statistic ``(estimate - exact) / sqrt(exact (1 - exact) / n)``.

    Where the exact value is 0 or 1 (no variance) it is 0 if the estimate equals it and
    ``+-inf`` otherwise (an impossible outcome: a real disagreement).
    """
    est = np.asarray(estimate, dtype=np.float64)
    ex = np.asarray(exact, dtype=np.float64)
    var = ex * (1.0 - ex) / np.asarray(n, dtype=np.float64)
    degenerate = var <= _DEGENERATE / np.asarray(n, dtype=np.float64)
    diff = est - ex
    with np.errstate(divide="ignore", invalid="ignore"):
        z = diff / np.sqrt(np.where(degenerate, 1.0, var))
        z_degenerate = np.where(np.abs(diff) <= _DEGENERATE, 0.0, np.sign(diff) * np.inf)
    return np.where(degenerate, z_degenerate, z)


def chi_square_sf(statistic: float, df: int) -> float:
    """Survival function ``P(X >= statistic)`` of the chi-square distribution with ``df``.

    The regularised upper incomplete gamma ``Q(df / 2, statistic / 2)``: its power series for
    small arguments, a continued fraction (modified Lentz) otherwise.
    """
    df = check_int("df", df)
    if math.isnan(statistic):
        raise ParameterError("statistic", f"statistic must be a number, got {statistic!r}")
    if statistic <= 0.0:
        return 1.0
    if math.isinf(statistic):
        return 0.0
    a, x = df / 2.0, statistic / 2.0
    log_prefactor = -x + a * math.log(x) - math.lgamma(a)
    if x < a + 1.0:
        term = total = 1.0 / a
        k = 0
        while abs(term) > abs(total) * 1e-16 and k < 10_000:
            k += 1
            term *= x / (a + k)
            total += term
        return max(0.0, 1.0 - total * math.exp(log_prefactor))
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    dd = 1.0 / b
    frac = dd
    for k in range(1, 10_000):
        an = -k * (k - a)
        b += 2.0
        dd = an * dd + b
        dd = tiny if abs(dd) < tiny else dd
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        dd = 1.0 / dd
        delta = dd * c
        frac *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    return min(1.0, math.exp(log_prefactor) * frac)


def _check_confidence(confidence: object) -> float:
    value = check_probability("confidence", confidence)
    if not 0.0 < value < 1.0:
        raise ParameterError("confidence", f"confidence must be in (0, 1), got {confidence!r}")
    return value


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class LongRunEstimate:
    """Monte Carlo estimate of one long-run objective next to its exact value."""

    objective: str
    exact: float
    estimate: float
    se: float
    low: float
    high: float
    z: float
    intruders: int
    #: H of the objective "patient" (None for the others)
    patience: int | None = None

    @property
    def covered(self) -> bool:
        return bool(self.low <= self.exact <= self.high)

    def to_dict(self) -> dict[str, Any]:
        out = {"objective": self.objective, "exact": self.exact, "estimate": self.estimate,
               "se": self.se, "low": self.low, "high": self.high, "z": _finite(self.z),
               "covered": self.covered, "intruders": self.intruders}
        if self.patience is not None:
            out["patience"] = self.patience
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> LongRunEstimate:
        """Read :meth:`to_dict`'s form (``covered`` is recomputed, not read)."""
        patience = data.get("patience")
        return cls(str(data["objective"]), float(data["exact"]), float(data["estimate"]),
                   float(data["se"]), float(data["low"]), float(data["high"]),
                   float(data["z"]), int(data["intruders"]),
                   None if patience is None else int(patience))


def patient_key(patience: int) -> str:
    """The key of the objective "patient" with patience H in ``ValidationResult.long_run``."""
    return f"patient(H={patience})"


@dataclass(frozen=True)
class ValidationResult:
    """Everything :func:`validate` computed; arrays indexed like ``ppd_table``.

    Attributes
    ----------
    d, t, tau, p_d, topology : the section model
    policy : ndarray (d, 2), the straight-probabilities
    n : patrols per start state
    seed, confidence : the seed and the interval level
    z_critical : the normal quantile of ``confidence`` (two-sided)
    exact, estimate, low, high, z : ndarray (d, 2, tau, d)
        Per cell ``[pos, h, c, j]``: exact ppd, MC estimate, Wilson interval, score statistic.
    strong_exact, strong_estimate, strong_low, strong_high, strong_z : ndarray (d, 2, tau)
        Strong value of each state.
    weak_exact, weak_estimate, weak_low, weak_high, weak_z : ndarray (d, 2, tau)
        Weak value of each state.
    long_run : dict objective -> LongRunEstimate, for "weak", "strong_avg", "strong"
    chi_square, chi_square_df, chi_square_p : float / int / float or None
        Sum of z^2 over the non-degenerate cells with its p-value; only with
        ``independent_cells`` (otherwise the cells of a start state are correlated).
    """

    d: int
    t: int
    tau: int
    p_d: float
    topology: str
    policy: FloatArray
    n: int
    seed: int
    confidence: float
    z_critical: float
    independent_cells: bool
    exact: FloatArray
    estimate: FloatArray
    low: FloatArray
    high: FloatArray
    z: FloatArray
    strong_exact: FloatArray
    strong_estimate: FloatArray
    strong_low: FloatArray
    strong_high: FloatArray
    strong_z: FloatArray
    weak_exact: FloatArray
    weak_estimate: FloatArray
    weak_low: FloatArray
    weak_high: FloatArray
    weak_z: FloatArray
    long_run: dict[str, LongRunEstimate]
    chains: int
    chain_steps: int
    burn_in: int
    chi_square: float | None = None
    chi_square_df: int | None = None
    chi_square_p: float | None = None

    @property
    def cells_covered(self) -> NDArray[np.bool_]:
        """Whether each cell's Wilson interval covers the exact value, shape (d, 2, tau, d)."""
        return _covers(self.low, self.high, self.exact)

    @property
    def covered_share(self) -> float:
        """Share of (start state, segment) cells whose interval covers the exact value."""
        return float(self.cells_covered.mean())

    @property
    def max_abs_z(self) -> float:
        """Largest |z| over all cells."""
        return float(np.max(np.abs(self.z)))

    @property
    def max_abs_z_cell(self) -> tuple[int, int, int, int]:
        """``(pos, h, c, j)`` of the cell with the largest |z|."""
        idx = np.unravel_index(int(np.argmax(np.abs(self.z))), self.z.shape)
        return (int(idx[0]), int(idx[1]), int(idx[2]), int(idx[3]))

    def states_covered_share(self, kind: str) -> float:
        """Share of states whose strong / weak value interval covers the exact value."""
        if kind == "strong":
            return float(_covers(self.strong_low, self.strong_high, self.strong_exact).mean())
        if kind == "weak":
            return float(_covers(self.weak_low, self.weak_high, self.weak_exact).mean())
        raise ParameterError("kind", f"kind must be 'strong' or 'weak', got {kind!r}")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict (arrays as nested lists, infinities as strings)."""
        cells = {name: _nested(getattr(self, name))
                 for name in ("exact", "estimate", "low", "high", "z")}
        states = {f"{kind}_{part}": _nested(getattr(self, f"{kind}_{part}"))
                  for kind in ("strong", "weak")
                  for part in ("exact", "estimate", "low", "high", "z")}
        return {
            "schema_version": SCHEMA_VERSIONS["validation"],
            "command": "validate",
            "model": {"d": self.d, "t": self.t, "tau": self.tau, "p_d": self.p_d,
                      "topology": self.topology},
            "policy": self.policy.tolist(),
            "n": self.n, "seed": self.seed, "confidence": self.confidence,
            "z_critical": self.z_critical, "independent_cells": self.independent_cells,
            "cells": {"index": "[pos][h][c][j]", **cells},
            "summary": {
                "cells": int(self.z.size),
                "covered_share": self.covered_share,
                "max_abs_z": _finite(self.max_abs_z),
                "max_abs_z_cell": list(self.max_abs_z_cell),
                "strong_states_covered_share": self.states_covered_share("strong"),
                "weak_states_covered_share": self.states_covered_share("weak"),
                "chi_square": self.chi_square, "chi_square_df": self.chi_square_df,
                "chi_square_p": self.chi_square_p,
            },
            "states": {"index": "[pos][h][c]", **states},
            "long_run": {"chains": self.chains, "chain_steps": self.chain_steps,
                         "burn_in": self.burn_in,
                         **{k: v.to_dict() for k, v in self.long_run.items()}},
        }

    def to_json(self, indent: int | None = 2) -> str:
        """:meth:`to_dict` as JSON text (schema ``SCHEMA_VERSIONS["validation"]``)."""
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ValidationResult:
        """Read :meth:`to_dict`'s form; ValueError if it is not a validation document.

        The summary (coverage, largest |z|) is not read: it is recomputed from the cells.
        """
        check_schema("validation", data, what="validation")
        try:
            model, cells, states = data["model"], data["cells"], data["states"]
            long_run = data["long_run"]
            summary = data["summary"]
            arrays = {name: _array(cells[name]) for name in ("exact", "estimate", "low", "high",
                                                               "z")}
            per_state = {f"{kind}_{part}": _array(states[f"{kind}_{part}"])
                         for kind in ("strong", "weak")
                         for part in ("exact", "estimate", "low", "high", "z")}
            return cls(
                d=int(model["d"]), t=int(model["t"]), tau=int(model["tau"]),
                p_d=float(model["p_d"]), topology=str(model["topology"]),
                policy=np.asarray(data["policy"], dtype=np.float64), n=int(data["n"]),
                seed=int(data["seed"]), confidence=float(data["confidence"]),
                z_critical=float(data["z_critical"]),
                independent_cells=bool(data["independent_cells"]), **arrays, **per_state,
                long_run={k: LongRunEstimate.from_dict(v) for k, v in long_run.items()
                          if isinstance(v, Mapping)},
                chains=int(long_run["chains"]), chain_steps=int(long_run["chain_steps"]),
                burn_in=int(long_run["burn_in"]), chi_square=summary.get("chi_square"),
                chi_square_df=summary.get("chi_square_df"),
                chi_square_p=summary.get("chi_square_p"))
        except (KeyError, TypeError, AttributeError) as err:
            raise ValueError(f"validation: not a validation document ({err!r})") from None

    @classmethod
    def from_json(cls, text: str) -> ValidationResult:
        """Read :meth:`to_json`'s text."""
        return cls.from_dict(json.loads(text))


def _covers(low: FloatArray, high: FloatArray, exact: FloatArray) -> NDArray[np.bool_]:
    # round-off slack: a degenerate cell's interval ends exactly at 0 or 1
    return np.asarray((low - 1e-12 <= exact) & (exact <= high + 1e-12))


def _finite(value: float) -> float | str:
    return value if math.isfinite(value) else ("inf" if value > 0 else "-inf")


def _array(nested: Any) -> FloatArray:
    """An array from :func:`_nested`'s form (numpy reads its "inf" / "-inf" strings)."""
    return np.asarray(np.asarray(nested, dtype=object), dtype=np.float64)


def _nested(arr: FloatArray) -> Any:
    out = np.asarray(arr, dtype=object)
    flat = out.reshape(-1)
    for i, value in enumerate(flat):
        flat[i] = _finite(float(value))
    return out.tolist()


# ----------------------------------------------------------------------------- shards
#: Long-run chains per shard when a :class:`ShardRunner` runs the simulation.
CHAIN_BLOCK = 10


class ShardRunner(Protocol):
    """Runs independent simulation shards (e.g. as tasks on a cluster), results in order."""

    def map(self, function: Callable[..., Any], calls: Sequence[dict[str, Any]]
            ) -> list[Any]:
        """``[function(**kwargs) for kwargs in calls]``, possibly in parallel."""
        ...


# ----------------------------------------------------------------------------- validate
def validate(d: int = DEFAULT_D, t: int = DEFAULT_T, tau: int = DEFAULT_TAU,
             p_d: float = DEFAULT_P_D, straight: ArrayLike = DEFAULT_P,
             topology: str = "line", n: int = DEFAULT_N, seed: int = 0,
             confidence: float = 0.95, chains: int = DEFAULT_CHAINS,
             chain_steps: int = DEFAULT_CHAIN_STEPS, burn_in: int | None = None,
             independent_cells: bool = False, progress: bool | None = None,
             runner: ShardRunner | None = None,
             patience: Sequence[int] = ()) -> ValidationResult:
    """Monte Carlo estimates of every ppd cell, state value and long-run objective vs exact.

    Parameters
    ----------
    d, t, tau : int
        Section length (>= 2: an intruder needs an unoccupied segment), penetration time, turn
        cost.
    p_d : float
        Per-step detection probability, in (0, 1].
    straight : float or array_like, shape (d, 2)
        The policy.
    topology : {"line", "ring"}
    n : int
        Patrols per start state (each gives one intruder per segment and one random intruder).
    seed : int
        Seed (>= 0) of all simulations.
    confidence : float
        Level of the intervals, in (0, 1).
    chains, chain_steps, burn_in : int
        Long-run simulation: independent patrols from (0, 0, 0) (>= 2), arrival moments per
        patrol, steps before the first arrival (default ``100 * d * tau``).
    independent_cells : bool
        Simulate every cell with its own patrols, so that a chi-square over all cells is valid
        (d times the cost); then ``chi_square`` and ``chi_square_p`` are filled in.
    progress : bool, optional
        Show tqdm progress bars; default: on a terminal, for runs of over 2e8 robot-steps.
    runner : ShardRunner, optional
        Runs the simulation's shards (one per start state, blocks of :data:`CHAIN_BLOCK`
        long-run chains), e.g. as Ray tasks on a cluster
        (:class:`fence_patrol.experiments.distributed.RayRunner`), and the counts are pooled.
        Every start state and chain has its own random stream, so the result is identical to
        the one of the default (in-process, unsharded) run for the same seed.
    patience : sequence of int
        Also validate the objective ``"patient"`` for each H given (intruders that arrive at
        every step and strike at the best moment within H steps,
        :func:`fence_env.batch.patient_counts`, on the same chains, steps and burn-in); each
        becomes the entry :func:`patient_key` of ``long_run``.

    Returns
    -------
    ValidationResult
    """
    d = check_int("d", d)
    if d < 2:
        raise ParameterError(
            "d", f"d must be >= 2 (an intruder needs an unoccupied segment), got {d}")
    t = check_int("t", t)
    tau = check_int("tau", tau)
    p_d = check_probability("p_d", p_d, allow_zero=False)
    topology = check_topology(topology)
    policy = as_policy(straight, d)
    n = check_int("n", n)
    confidence = _check_confidence(confidence)
    chains = check_int("chains", chains, 2)
    chain_steps = check_int("chain_steps", chain_steps)
    burn_in = 100 * d * tau if burn_in is None else check_int("burn_in", burn_in, 0)
    if not isinstance(independent_cells, bool):
        raise ParameterError(
            "independent_cells", f"independent_cells must be a bool, got {independent_cells!r}")
    work = 2 * d * tau * n * t * (d if independent_cells else 1) + chains * chain_steps
    if work > VALIDATE_WORK_LIMIT:  # estimated from the numbers, before any simulation
        raise ParameterError("n", (
            f"n={n}: the validation would simulate about {work:.2e} robot-steps (2 d tau n t "
            f"{'x d ' if independent_cells else ''}+ chains x chain_steps), over the limit of "
            f"{VALIDATE_WORK_LIMIT:.0e}; lower --n or --chain-steps"))
    horizons = [check_int("patience", h, 0) for h in patience]
    if progress is None:
        progress = work > _PROGRESS_STEPS and sys.stderr.isatty()

    exact = ppd_table(d, t, tau, p_d, policy, topology)
    if runner is None:
        counts, weak_counts = detection_counts(d, t, tau, p_d, policy, n=n, seed=seed,
                                               topology=topology,
                                               independent_cells=independent_cells,
                                               progress=progress)
    else:
        counts, weak_counts = _sharded_cells(runner, d, t, tau, p_d, policy, n, seed,
                                             topology, independent_cells)
    z_crit = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    estimate = counts / n
    low, high = wilson_interval(counts, n, confidence)
    z = score_z(estimate, exact, n)

    strong_exact, weak_exact = state_values(exact)
    # The full-knowledge intruder at state s attacks the first unoccupied argmin of the exact
    # ppd (all argmins have the same exact value), so its detected share is that cell.
    occupied = np.eye(d, dtype=bool)[:, None, None, :]
    target = np.argmin(np.where(occupied, np.inf, exact), axis=3)[..., None]
    strong_counts = np.take_along_axis(counts, target, axis=3)[..., 0]
    strong_estimate = strong_counts / n
    strong_low, strong_high = wilson_interval(strong_counts, n, confidence)
    strong_z = score_z(strong_estimate, strong_exact, n)
    if independent_cells:
        # No random-intruder draw in this mode: use the mean of the independent cells. Their
        # sum has at most binomial variance, so the Wilson interval is slightly conservative.
        masked = np.where(occupied, 0, counts).sum(axis=3)
        weak_trials = n * (d - 1)
        weak_estimate = masked / weak_trials
        weak_low, weak_high = wilson_interval(masked, weak_trials, confidence)
        weak_z = score_z(weak_estimate, weak_exact, weak_trials)
    else:
        weak_estimate = weak_counts / n
        weak_low, weak_high = wilson_interval(weak_counts, n, confidence)
        weak_z = score_z(weak_estimate, weak_exact, n)

    exact_long = {obj: policy_value(d, t, tau, p_d, policy, obj, topology)
                  for obj in ("weak", "strong_avg", "strong")}
    long_args: dict[str, Any] = {
        "d": d, "t": t, "tau": tau, "p_d": p_d, "straight": policy, "exact_ppd": exact,
        "strong_threshold": exact_long["strong"], "steps": chain_steps, "burn_in": burn_in,
        "seed": seed, "topology": topology}
    if runner is None:
        runs = long_run_counts(chains=chains, progress=progress, **long_args)
    else:
        blocks = [{**long_args, "first_chain": a, "chains": min(CHAIN_BLOCK, chains - a)}
                  for a in range(0, chains, CHAIN_BLOCK)]
        parts = runner.map(long_run_counts, blocks)
        runs = LongRunCounts(np.concatenate([p.detected for p in parts], axis=1),
                             np.concatenate([p.arrived for p in parts], axis=1))
    long_run: dict[str, LongRunEstimate] = {}
    for obj in exact_long:  # the batch kernel's blind row is not part of this report
        row = runs.KINDS.index(obj)
        share, se = runs.share(obj)
        z_value = _long_run_z(share, exact_long[obj], se)
        long_run[obj] = LongRunEstimate(obj, exact_long[obj], share, se,
                                        share - z_crit * se, share + z_crit * se, z_value,
                                        int(runs.arrived[row].sum()))
    for horizon in horizons:
        long_run[patient_key(horizon)] = _patient_estimate(
            {key: value for key, value in long_args.items() if key != "strong_threshold"},
            horizon, chains, z_crit, runner)

    chi2: float | None = None
    chi2_df: int | None = None
    chi2_p: float | None = None
    if independent_cells:
        informative = (exact > _DEGENERATE) & (exact < 1.0 - _DEGENERATE)
        degenerate_ok = bool(np.all(z[~informative] == 0.0))
        chi2_df = int(informative.sum())
        chi2 = float(np.sum(z[informative] ** 2)) if degenerate_ok else math.inf
        chi2_p = chi_square_sf(chi2, chi2_df) if chi2_df else (1.0 if degenerate_ok else 0.0)

    return ValidationResult(
        d=d, t=t, tau=tau, p_d=p_d, topology=topology, policy=policy, n=n, seed=int(seed),
        confidence=confidence, z_critical=z_crit, independent_cells=independent_cells,
        exact=exact, estimate=estimate, low=low, high=high, z=z,
        strong_exact=strong_exact, strong_estimate=strong_estimate, strong_low=strong_low,
        strong_high=strong_high, strong_z=strong_z,
        weak_exact=weak_exact, weak_estimate=weak_estimate, weak_low=weak_low,
        weak_high=weak_high, weak_z=weak_z, long_run=long_run, chains=chains,
        chain_steps=chain_steps, burn_in=burn_in, chi_square=chi2, chi_square_df=chi2_df,
        chi_square_p=chi2_p)


def _sharded_cells(runner: ShardRunner, d: int, t: int, tau: int, p_d: float,
                   policy: FloatArray, n: int, seed: int, topology: str,
                   independent_cells: bool) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """detection_counts, one shard per start state, pooled (each state has its own stream)."""
    states = [(pos, h, c) for pos in range(d) for h in range(2) for c in range(tau)]
    common = {"d": d, "t": t, "tau": tau, "p_d": p_d, "straight": policy, "n": n,
              "seed": seed, "topology": topology, "independent_cells": independent_cells}
    parts = runner.map(detection_counts, [{**common, "states": [s]} for s in states])
    counts = np.zeros((d, 2, tau, d), dtype=np.int64)
    weak = np.full((d, 2, tau), -1, dtype=np.int64)
    for state, (part_counts, part_weak) in zip(states, parts, strict=True):
        counts[state] = part_counts[state]
        weak[state] = part_weak[state]
    return counts, weak


def _patient_estimate(long_args: dict[str, Any], patience: int, chains: int, z_crit: float,
                      runner: ShardRunner | None) -> LongRunEstimate:
    """Monte Carlo of the objective "patient" with patience H next to its exact value."""
    args = {**long_args, "patience": patience}
    if runner is None:
        counts = patient_counts(chains=chains, **args)
    else:
        blocks = [{**args, "first_chain": a, "chains": min(CHAIN_BLOCK, chains - a)}
                  for a in range(0, chains, CHAIN_BLOCK)]
        parts = runner.map(patient_counts, blocks)
        counts = PatientCounts(patience, np.concatenate([p.detected for p in parts]),
                               np.concatenate([p.arrived for p in parts]))
    exact = policy_value(args["d"], args["t"], args["tau"], args["p_d"], args["straight"],
                         "patient", args["topology"], patience=patience)
    share, se = counts.share()
    return LongRunEstimate("patient", exact, share, se, share - z_crit * se,
                           share + z_crit * se, _long_run_z(share, exact, se),
                           int(counts.arrived.sum()), patience)


def _long_run_z(estimate: float, exact: float, se: float) -> float:
    diff = estimate - exact
    if se > 0.0:
        return diff / se
    return 0.0 if abs(diff) <= _DEGENERATE else math.copysign(math.inf, diff)


# ----------------------------------------------------------------------------- output
def _state_label(pos: int, h: int, c: int) -> str:
    return f"({pos},{'+' if h == 0 else '-'},{c})"


def format_report(result: ValidationResult, cells: bool = False) -> str:
    """The human-readable table of a validation (what ``run`` prints)."""
    pct = f"{100 * result.confidence:g}%"
    lines = [
        f"Monte Carlo validation: d={result.d}, t={result.t}, tau={result.tau}, "
        f"p_d={result.p_d:g}, topology={result.topology}, "
        f"policy={_policy_label(result.policy)}",
        f"  {result.n:,} patrols per start state, seed {result.seed}, {pct} Wilson intervals"
        + (", independent cells" if result.independent_cells else ""),
        "",
        f"{'state':>9}  {'strong exact':>12}  {'strong MC [' + pct + ']':>29}  "
        f"{'weak exact':>10}  {'weak MC [' + pct + ']':>29}  {'cells ok':>8}  {'max|z|':>6}",
    ]
    covered = result.cells_covered
    d, tau = result.d, result.tau
    for pos in range(d):
        for h in range(2):
            for c in range(tau):
                s = (pos, h, c)
                strong = _interval(result.strong_estimate[s], result.strong_low[s],
                                   result.strong_high[s])
                weak = _interval(result.weak_estimate[s], result.weak_low[s],
                                 result.weak_high[s])
                lines.append(
                    f"{_state_label(*s):>9}  {result.strong_exact[s]:12.5f}  {strong:>29}  "
                    f"{result.weak_exact[s]:10.5f}  {weak:>29}  "
                    f"{int(covered[s].sum()):>4}/{d:<3}  "
                    f"{float(np.max(np.abs(result.z[s]))):6.2f}")
    if cells:
        lines += ["", f"{'state':>9}  {'j':>3}  {'exact':>9}  {'MC':>9}  "
                      f"{'Wilson ' + pct:>21}  {'z':>6}"]
        for idx in np.ndindex(result.exact.shape):
            pos, h, c, j = idx
            lines.append(f"{_state_label(pos, h, c):>9}  {j:>3}  {result.exact[idx]:9.5f}  "
                         f"{result.estimate[idx]:9.5f}  "
                         f"[{result.low[idx]:.5f}, {result.high[idx]:.5f}]  "
                         f"{result.z[idx]:6.2f}")
    lines += ["", f"long run ({result.chains} patrols x {result.chain_steps:,} arrival steps "
                  f"after {result.burn_in} burn-in; intruders every step):",
              f"{'objective':>10}  {'exact':>9}  {'MC':>9}  {'se':>8}  "
              f"{pct + ' interval':>21}  {'z':>6}  {'intruders':>11}"]
    for est in result.long_run.values():
        name = est.objective if est.patience is None else f"patient H={est.patience}"
        lines.append(f"{name:>10}  {est.exact:9.5f}  {est.estimate:9.5f}  "
                     f"{est.se:8.5f}  [{est.low:.5f}, {est.high:.5f}]  {est.z:6.2f}  "
                     f"{est.intruders:>11,}")
    cell_count = result.z.size
    n_cov = int(covered.sum())
    lines += [
        "",
        f"cells: {cell_count}, covered by their {pct} interval: {n_cov} "
        f"({100 * result.covered_share:.1f}%); largest |z| = {result.max_abs_z:.2f} at "
        f"(pos, h, c, j) = {result.max_abs_z_cell}",
        f"state values covered: strong {100 * result.states_covered_share('strong'):.1f}%, "
        f"weak {100 * result.states_covered_share('weak'):.1f}% of {result.strong_z.size}; "
        f"long-run objectives covered: "
        f"{sum(e.covered for e in result.long_run.values())}/{len(result.long_run)}",
    ]
    if result.chi_square is not None:
        lines.append(f"chi-square over {result.chi_square_df} non-degenerate cells: "
                     f"{result.chi_square:.1f}, p = {result.chi_square_p:.3f}")
    return "\n".join(lines)


def _interval(estimate: float, low: float, high: float) -> str:
    return f"{estimate:.5f} [{low:.5f}, {high:.5f}]"


def _policy_label(policy: FloatArray) -> str:
    if np.all(policy == policy.flat[0]):
        return f"constant p={policy.flat[0]:g}"
    return "per-state (d, 2) table"


def save_plot(result: ValidationResult, path: str | os.PathLike[str]) -> Path:
    """Save a PNG of the validation: MC vs exact with error bars (written atomically).

    Panels: every cell's MC estimate against its exact ppd; the same as residuals with their
    Wilson intervals; the strong and weak value of every state; the long-run objectives.
    """
    target = Path(path)
    fig = figure(result)
    target.parent.mkdir(parents=True, exist_ok=True)
    save_figure_atomic(fig, target, format="png", dpi=110)
    return target


def figure(result: ValidationResult) -> Figure:
    """The validation plot (see :func:`save_plot`), a bare figure (no pyplot state)."""
    fig = new_figure(12, 8.5, layout="tight")
    axes = fig.subplots(2, 2)
    ex = result.exact.ravel()
    est = result.estimate.ravel()
    lo = result.low.ravel()
    hi = result.high.ravel()
    pct = f"{100 * result.confidence:g}%"

    ax = axes[0, 0]
    ax.errorbar(ex, est, yerr=[est - lo, hi - est], fmt="o", ms=3, lw=0.8, capsize=0)
    ax.plot([0, 1], [0, 1], color="grey", lw=0.8, zorder=0)
    ax.set(xlabel="exact ppd (ppd_table)", ylabel="Monte Carlo ppd",
           title=f"all {ex.size} (start state, segment) cells")

    ax = axes[0, 1]
    ok = result.cells_covered.ravel()
    for mask, colour, label in ((ok, "tab:blue", "interval covers exact"),
                                (~ok, "tab:red", "interval misses exact")):
        if mask.any():
            ax.errorbar(ex[mask], est[mask] - ex[mask],
                        yerr=[est[mask] - lo[mask], hi[mask] - est[mask]], fmt="o", ms=3,
                        lw=0.8, capsize=0, color=colour, label=label)
    ax.axhline(0.0, color="grey", lw=0.8, zorder=0)
    ax.set(xlabel="exact ppd", ylabel="MC - exact",
           title=f"MC - exact, {pct} Wilson intervals (covered "
                 f"{100 * result.covered_share:.1f}%, max |z| {result.max_abs_z:.2f})")
    ax.legend(fontsize=8, loc="best")

    ax = axes[1, 0]
    states = np.arange(result.strong_exact.size)
    for offset, kind, colour in ((-0.15, "strong", "tab:purple"), (0.15, "weak", "tab:green")):
        e = getattr(result, f"{kind}_exact").ravel()
        m = getattr(result, f"{kind}_estimate").ravel()
        lo_s = getattr(result, f"{kind}_low").ravel()
        hi_s = getattr(result, f"{kind}_high").ravel()
        ax.errorbar(states + offset, m - e, yerr=[m - lo_s, hi_s - m], fmt="o", ms=3, lw=1,
                    capsize=2, color=colour,
                    label=f"{kind} value ({100 * result.states_covered_share(kind):.0f}% "
                          "covered)")
    ax.axhline(0.0, color="grey", lw=0.8, zorder=0)
    labels = [_state_label(*state) for state in np.ndindex(result.strong_exact.shape)]
    ax.set_xticks(states, labels, rotation=90, fontsize=7)
    ax.set(xlabel="state (pos, heading, c)", ylabel="MC - exact",
           title=f"strong / weak value of every state, {pct} Wilson intervals")
    ax.legend(fontsize=8, loc="best")

    ax = axes[1, 1]
    names = list(result.long_run)
    for i, name in enumerate(names):
        lr = result.long_run[name]
        ax.errorbar([i], [lr.estimate - lr.exact],
                    yerr=[[lr.estimate - lr.low], [lr.high - lr.estimate]], fmt="o",
                    color="tab:blue", capsize=4)
        ax.annotate(f"exact {lr.exact:.4f}\nMC {lr.estimate:.4f}\nz = {lr.z:.2f}",
                    (i, lr.estimate - lr.exact), textcoords="offset points", xytext=(10, 0),
                    va="center", fontsize=8)
    ax.axhline(0.0, color="grey", lw=0.8, zorder=0)
    ax.set_xticks(range(len(names)), names)
    ax.set_xlim(-0.5, len(names) - 0.2)
    ax.set(ylabel="MC - exact (policy_value)",
           title=f"long-run objectives, {pct} interval ({result.chains} patrols)")

    for ax in axes.flat:
        ax.title.set_fontsize(10)
    fig.suptitle(f"Monte Carlo vs exact: d={result.d}, t={result.t}, tau={result.tau}, "
                 f"p_d={result.p_d:g}, {result.topology}, {_policy_label(result.policy)}, "
                 f"n={result.n:,} per state, seed {result.seed}")
    return fig
