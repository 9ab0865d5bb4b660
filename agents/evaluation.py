"""Evaluation of a trained policy: every policy against every intruder, exact and simulated.

The computation of ``fence-patrol evaluate`` and of the report at the end of ``train.py``; the
report layer (:mod:`fence_patrol.reports.evaluation`) takes the finished :class:`Evaluation`
and renders it (Markdown, HTML, figures, the ``evaluation`` entry of ``metrics.json``).

For every policy (learned, sweep, FindP, the paper's OpP, optimised) and every intruder model:

* **exact** long-run detected share (:func:`agents.exact.intruder_value`): one section, which is
  also the coordinated team (the paper's robots move in unison, so the fence is k copies of a
  section): random -> ``weak``, full_knowledge -> ``strong_avg``, full_knowledge_timed ->
  ``strong``, partial_knowledge -> computed from the long-run frequencies;
* **Monte Carlo** through the environment's engine: ``fences`` fences of k robots, the learned
  policy driven by its own ``predict`` on the robots' observations (so it is sampled from its
  network, independently of the table extraction), a table policy sampled by the engine from
  its table (the same law as its ``predict``, faster), intruders of the model arriving at
  every step of a window. Two team modes: *coordinated* (one decision shared by all robots,
  comparable with the exact value; each fence starts in a state drawn from the policy's
  long-run frequencies, so every arrival meets the long-run state law and no burn-in bias
  remains) and *independent* robots (each decides on its own, as in training, all starting at
  ``(0, 0, 0)`` and measured after a burn-in; a full-knowledge intruder then attacks whichever
  robot is weakest, so no exact value is given). The 95% interval is a normal interval with
  the standard error of the ratio
  estimator computed from the spread between fences, because intruders of one fence are
  correlated (they meet the same robot trajectory);
* the learned policy's **share of the optimum**: its exact value over that of
  ``optimize_policy`` for the intruder's objective (for partial_knowledge, which has no
  optimiser, over the best baseline).

The baselines and the baselines' Monte Carlo runs go to a pool of worker processes
(:func:`report_executor`); every run has its own seed, so the numbers do not depend on it.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor, Future, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from agents.base import TURN, PatrolPolicy, TablePolicy
from agents.baselines import policy_name
from agents.exact import INTRUDER_OBJECTIVE, INTRUDERS, all_intruder_values, intruder_value
from agents.training.settings import (
    DEFAULT_MC_FENCES,
    DEFAULT_MC_STEPS,
    DEFAULT_OPTIMIZE_ITERATIONS,
    DEFAULT_OPTIMIZE_RESTARTS,
    DEFAULT_REPORT_WORKERS,  # noqa: F401 (re-exported: fence-patrol evaluate reads it here)
    Args,
)
from analytic.errors import ParameterError
from analytic.model import FenceModel, FloatArray, SectionModel, forced_turns, state_parts
from analytic.team_references import TEAM_OPTIMIZE as REFERENCE_SETTINGS

MODES: tuple[str, ...] = ("coordinated", "independent")
#: normal quantile of a two-sided 95% interval
Z95 = 1.959963984540054
# DEFAULT_MC_FENCES, DEFAULT_MC_STEPS, DEFAULT_REPORT_WORKERS (fences and steps per Monte Carlo
# estimate, processes of the pool) and the optimiser's restarts and iterations are
# agents.training.settings' (train.py's Args shows them without importing this module)
#: seed of the report's optimiser: its tables do not depend on the training seed
DEFAULT_OPTIMIZE_SEED = 0


# ----------------------------------------------------------------------------- Monte Carlo
@dataclass
class MonteCarloEstimate:
    """Detected share of the intruders that arrived in the measuring window."""

    estimate: float
    low: float
    high: float
    intruders: int
    detected: int
    fences: int

    def covers(self, value: float) -> bool:
        return bool(self.low <= value <= self.high)


def sweep_period(section: SectionModel) -> int:
    """Length of the deterministic sweep's cycle, ``2 (d - 1) + 2 tau`` on the line."""
    if section.topology == "ring":
        return section.d
    return 2 * (section.d - 1) + 2 * section.tau


def monte_carlo_share(model: FenceModel, policy: PatrolPolicy, intruder: str, *,
                      mode: str = "coordinated", fences: int = 2000, steps: int = 200,
                      burn_in: int | None = None, seed: int = 0) -> MonteCarloEstimate:
    """Estimate the long-run detected share of ``intruder`` against ``policy`` by simulation.

    Parameters
    ----------
    model : FenceModel
    policy : PatrolPolicy
        Driven by its ``predict``; its ``straight_table()`` is what the knowledge-based
        intruders know (required for them).
    intruder : str
        One of :data:`agents.exact.INTRUDERS`.
    mode : {"coordinated", "independent"}
        One decision for all robots of a fence (from robot 0's observation; all robots share
        the start state, so they stay together), or one per robot.
    fences : int
        Independent fences simulated in parallel.
    steps : int
        Arrival window length (rounded up to a multiple of the sweep's period, so periodic
        patrols are averaged over whole cycles).
    burn_in : int, optional
        Steps before the window (default: 0 in coordinated mode, which starts from the
        long-run state law; ``max(64, 4 * period)`` in independent mode, which starts every
        robot at ``(0, 0, 0)``).
    seed : int

    Returns
    -------
    MonteCarloEstimate
    """
    from fence_env.engine import FenceEngine

    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    table = policy.straight_table()
    if table is None and intruder != "random":
        raise ValueError(f"intruder {intruder!r} needs the policy's straight table")
    section = model.section
    period = sweep_period(section)
    window = math.ceil(steps / period) * period
    rng = np.random.default_rng(seed)
    k = model.num_robots
    start: NDArray[np.int64] | None = None
    if mode == "coordinated" and table is not None:
        burn = 0 if burn_in is None else int(burn_in)
        start = np.repeat(_long_run_start(section, table, fences, rng)[:, None, :], k, axis=1)
    else:
        burn = max(64, 4 * period) if burn_in is None else int(burn_in)
    # A plain table is sampled by the engine itself (the same law as its predict, without
    # decoding observations); any other policy is driven through its predict.
    direct = type(policy) is TablePolicy
    seeder = getattr(policy, "seed", None)
    if callable(seeder) and not direct:
        seeder(seed)
    engine = FenceEngine(model, num_envs=fences, intruder=intruder, attack_rate=1.0,
                         defender_policy=0.5 if table is None else table)
    detected = np.zeros(fences, dtype=np.int64)
    finished = np.zeros(fences, dtype=np.int64)
    engine.reset(rng, start=start)
    if burn == 0:  # arrivals at time 0 count too
        counted = engine.intruder_active | engine.last_detected | engine.last_penetrated
        counted &= engine.intruder_arrival == 0
        detected += (engine.last_detected & counted).sum(axis=1)
        finished += ((engine.last_detected | engine.last_penetrated) & counted).sum(axis=1)
    end = burn + window + section.t  # every arrival before burn + window has finished by then
    for _ in range(end):
        if direct:
            turn = engine.policy_turns(rng, coordinated=mode == "coordinated")
        elif mode == "coordinated":
            actions, _ = policy.predict(engine.observations()[:, 0, :])
            turn = np.repeat((np.asarray(actions) == TURN).reshape(fences, 1), k, axis=1)
        else:
            actions, _ = policy.predict(engine.observations().reshape(fences * k, -1))
            turn = (np.asarray(actions) == TURN).reshape(fences, k)
        engine.step(turn, rng)
        arrival = engine.intruder_arrival
        counted = (arrival >= burn) & (arrival < burn + window)
        detected += (engine.last_detected & counted).sum(axis=1)
        finished += ((engine.last_detected | engine.last_penetrated) & counted).sum(axis=1)
    return ratio_estimate(detected, finished)


def _long_run_start(section: SectionModel, table: FloatArray, count: int,
                    rng: np.random.Generator) -> NDArray[np.int64]:
    """``count`` states ``(pos, h, c)`` drawn from the policy's long-run frequencies."""
    from analytic.objectives import long_run_frequencies

    freq = long_run_frequencies(section.d, section.tau, table, section.topology).reshape(-1)
    index = rng.choice(freq.size, size=count, p=freq / freq.sum())
    pos, h, c = state_parts(index, section.tau)
    return np.stack([pos, h, c], axis=-1).astype(np.int64)


def ratio_estimate(detected: NDArray[np.int64], finished: NDArray[np.int64]) -> MonteCarloEstimate:
    """Pooled share ``sum(detected) / sum(finished)`` with a between-fence 95% interval.

    The standard error is the delta-method (cluster) one of a ratio estimator,
    ``sqrt(B / (B - 1) * sum_b (D_b - R n_b)^2) / sum_b n_b``.
    """
    total = int(finished.sum())
    hits = int(detected.sum())
    fences = int(finished.size)
    if total == 0:
        return MonteCarloEstimate(float("nan"), float("nan"), float("nan"), 0, 0, fences)
    share = hits / total
    resid = detected - share * finished
    scale = fences / (fences - 1) if fences > 1 else 1.0
    se = math.sqrt(scale * float(np.sum(resid**2))) / total
    return MonteCarloEstimate(share, max(0.0, share - Z95 * se), min(1.0, share + Z95 * se),
                              total, hits, fences)


# ----------------------------------------------------------------------------- evaluation
def load_run(run_dir: str | os.PathLike[str]) -> tuple[Path, dict[str, Any], FenceModel]:
    """The run folder, its config and its fence model (ParameterError if it is not a run folder).

    Every file is checked before use (:mod:`agents.runs`); an old run folder with only a
    Stable-Baselines3 ``model.zip`` is refused without opening it (it could run code).
    """
    from agents.runs import MODEL, read_config, refuse_legacy_files

    path = Path(run_dir)
    config = read_config(path, "run_dir")
    refuse_legacy_files(path, MODEL, "run_dir")
    if not (path / MODEL).is_file():
        raise ParameterError("run_dir", f"run_dir {str(run_dir)!r} has no {MODEL} (training not "
                                        f"finished? resume it with train.py --resume)")
    try:
        model = run_fence(config["args"])
    except (KeyError, TypeError, ValueError) as err:
        raise ParameterError("run_dir", f"{path / 'config.json'}: bad fence settings "
                                        f"({str(err).splitlines()[0]})") from None
    return path, config, model


def run_fence(saved: Mapping[str, Any]) -> FenceModel:
    """The fence a run trained on, from its ``config.json``'s ``args``.

    Read as the trainers read a saved run (:meth:`Args.from_saved`) and built as they built
    it (:func:`agents.training.base.fence_of`: every fence field by name through
    :func:`agents.fence_args.fence_from`), so territories, overlap, sensing and coupling are
    kept, not dropped; a run of a version before a field existed gets that field's default.

    Raises
    ------
    KeyError, TypeError, ValueError
        Settings missing, unknown or of the wrong type, or that make no fence
        (``ParameterError`` is a ``ValueError``).
    """
    from agents.training.base import fence_of

    if not isinstance(saved, Mapping):
        raise TypeError(f"args must be a mapping of settings, got {type(saved).__name__}")
    for name in ("num_segments", "num_robots", "tau", "penetration_time", "p_detect"):
        if name not in saved:  # every run saved these; a record without them is no run's
            raise KeyError(name)
    return fence_of(Args.from_saved(saved))


#: baseline tables computed in this process (``train.py --intruder all`` evaluates 4 runs)
_BASELINE_MEMO: list[dict[str, Any]] = []


def baseline_key(section: SectionModel, seed: int, restarts: int,
                 iterations: int) -> dict[str, Any]:
    """What the baselines' tables depend on (stored with them in ``metrics.json``)."""
    return {"section": asdict(section), "seed": seed, "restarts": restarts,
            "iterations": iterations}


class PendingBaselines:
    """The baseline policies of a report, in report order, being made or already known.

    :func:`start_baselines` makes one; :meth:`get` waits for one baseline, :meth:`result` for
    all. ``train.py`` starts the baselines before PPO trains, so that the optimiser's restarts
    (the report's longest part) run in the pool while the policy learns, and the report
    simulates each baseline as soon as it exists.
    """

    def __init__(self, section: SectionModel, key: dict[str, Any],
                 policies: Sequence[PatrolPolicy | Future[TablePolicy]],
                 cached: bool = False) -> None:
        self.section = section
        self.key = key
        #: whether the tables came from a file's cache (checked by :func:`cache_problem`),
        #: not made in this process: only tables made here are remembered for reuse
        self.cached = cached
        self._slots: list[PatrolPolicy | Future[TablePolicy]] = list(policies)
        self._memo: dict[str, Any] | None = None

    def __len__(self) -> int:
        return len(self._slots)

    def ready(self, index: int) -> bool:
        """Whether baseline ``index`` exists (or failed): :meth:`get` would not wait."""
        slot = self._slots[index]
        return not isinstance(slot, Future) or slot.done()

    def get(self, index: int) -> PatrolPolicy:
        """Baseline ``index``, waiting for the pool if it is still being made."""
        slot = self._slots[index]
        if isinstance(slot, Future):
            slot = self._slots[index] = slot.result()
        return slot

    def result(self) -> tuple[dict[str, PatrolPolicy], dict[str, Any]]:
        """``(policies by name, cache entry {"key", "tables"})``, waiting for the pool."""
        made = [self.get(i) for i in range(len(self))]
        tables = {pol.name: np.asarray(pol.straight_table()).tolist() for pol in made}
        if self._memo is None:
            self._memo = {"key": self.key, "tables": tables}
            if self.key and not self.cached \
                    and not any(memo["key"] == self.key for memo in _BASELINE_MEMO):
                _BASELINE_MEMO.append(self._memo)
        return {pol.name: pol for pol in made}, {"key": self.key, "tables": tables}


def start_baselines(section: SectionModel, seed: int, restarts: int, iterations: int,
                    executor: Executor | None = None,
                    cached: Mapping[str, Any] | None = None) -> PendingBaselines:
    """Start making the baselines, reusing tables cached for the same settings once checked.

    ``cached`` is a ``metrics.json`` cache entry: a file anyone can edit, so its tables are
    used only if they pass :func:`cache_problem` (else they are made again, and a note says
    why on stderr). Tables made earlier in this process are reused too. With an ``executor``
    the baselines are made in its worker processes (the optimiser's jobs first: they are the
    long ones); without one, here and now. The tables are the same either way.
    """
    key = baseline_key(section, seed, restarts, iterations)
    if cached and cached.get("key") == key:
        tables = cached.get("tables")
        if isinstance(tables, Mapping):  # older files spell some names otherwise
            tables = {policy_name(str(name)): tab for name, tab in tables.items()}
        problem = cache_problem(section, tables)
        if problem is None and isinstance(tables, Mapping):
            return PendingBaselines(section, key, [
                TablePolicy(name, section, np.asarray(tab, dtype=np.float64))
                for name, tab in tables.items()], cached=True)
        print(f"note: the cached baseline tables were not used ({problem}); making them "
              f"again", file=sys.stderr)
    return _fresh_baselines(section, key, executor)


def _fresh_baselines(section: SectionModel, key: dict[str, Any],
                     executor: Executor | None) -> PendingBaselines:
    """The baselines made in this process or its pool (or remembered from here)."""
    memo = next((memo for memo in _BASELINE_MEMO if memo["key"] == key), None)
    if memo is not None:
        return PendingBaselines(section, key, [
            TablePolicy(name, section, np.asarray(tab)) for name, tab in memo["tables"].items()])
    from agents.baselines import baseline_specs, make_baseline

    seed, restarts, iterations = key["seed"], key["restarts"], key["iterations"]
    specs = baseline_specs()
    if executor is None:
        return PendingBaselines(section, key, [
            make_baseline(section, spec, seed, restarts, iterations) for spec in specs])
    order = sorted(range(len(specs)), key=lambda i: specs[i][0] != "optimized")
    futures = {i: executor.submit(make_baseline, section, specs[i], seed, restarts, iterations)
               for i in order}
    return PendingBaselines(section, key, [futures[i] for i in range(len(specs))])


#: the most a single entry of a cached optimised table may be improved by (exact detected
#: share) for the table to count as the optimiser's: its last stage is a coordinate-wise
#: search, so its tables measured 0 (one case 1e-4 at a budget of 2 restarts x 5 iterations)
CACHE_TOLERANCE = 1e-4
#: the learned policy may exceed an optimiser's value by this share of it (0.1%) before the
#: report is refused (:func:`beaten_optimum`): the optimiser is a heuristic, and a policy that
#: beats it by more shows that its "optimum" is none
SHARE_TOLERANCE = 1e-3


def _baseline_names() -> list[str]:
    """The names of :func:`agents.baselines.baseline_specs`' baselines, in report order."""
    from agents.baselines import OPP_OBJECTIVES, baseline_specs

    names = []
    for family, objective in baseline_specs():
        if family == "opp" and objective not in OPP_OBJECTIVES:
            objective = "strong"
        names.append(family if not objective else f"{family}_{objective}")
    return names


def _nudges(value: float) -> list[float]:
    """The values a cached optimised entry is compared with: 0, 1 and small steps around it."""
    steps = (0.02, 0.002)
    return sorted({0.0, 1.0, *(min(1.0, value + s) for s in steps),
                   *(max(0.0, value - s) for s in steps)} - {value})


def cache_problem(section: SectionModel, tables: object) -> str | None:
    """Why cached baseline tables cannot stand for the baselines (None: they pass every check).

    A cache saves the optimiser's time; it must not decide a number. Each table is checked
    against what it claims to be, with exact values (milliseconds each; the whole check took
    a fifth of the time of making the tables: 4 of 23 s at d = 8, 20 of 73 s at d = 16, on
    the loaded 2-core machine at 8 restarts x 300 iterations):

    * the names are the baselines' (:func:`agents.baselines.baseline_specs`), each a (d, 2)
      table of probabilities;
    * the sweep, FindP's and OpP's tables are made again here and must be equal: they are
      deterministic and cheap;
    * each ``optimized_<objective>`` table must reach, on its objective, FindP's value and the
      sweep's (the optimiser never returns less), every other baseline's value within
      :data:`CACHE_TOLERANCE`, and no change of one of its entries (to 0, 1 or a step of 0.02
      or 0.002) may raise it by more than :data:`CACHE_TOLERANCE` (the optimiser's last stage
      is such a search).

    A table written by hand or by another version passes only if it is as good as the
    optimiser's on every one of these counts; :func:`evaluate_open_run` then also checks it
    against the learned policy.
    """
    from agents.baselines import make_baseline
    from analytic.objectives import model_value

    names = _baseline_names()
    if not isinstance(tables, Mapping) or list(tables) != names:
        got = list(tables) if isinstance(tables, Mapping) else type(tables).__name__
        return f"its tables must be {names}, got {got}"
    arrays: dict[str, FloatArray] = {}
    for name in names:
        try:
            arrays[name] = np.asarray(tables[name], dtype=np.float64)
        except (TypeError, ValueError):
            return f"table {name!r} is not numbers"
        if arrays[name].shape != (section.d, 2) or not np.all(
                (arrays[name] >= 0.0) & (arrays[name] <= 1.0)):
            return f"table {name!r} must be {section.d} rows of 2 probabilities"
    from agents.baselines import baseline_specs

    for spec, name in zip(baseline_specs(), names, strict=True):
        if spec[0] != "optimized":
            made = make_baseline(section, spec).straight_table()
            if not np.allclose(arrays[name], made, rtol=0.0, atol=1e-12):
                return f"table {name!r} is not the {spec[0]} policy of this section"
    free = ~forced_turns(section.d, section.topology)
    for spec, name in zip(baseline_specs(), names, strict=True):
        if spec[0] != "optimized":
            continue
        objective = spec[1]
        table = arrays[name]
        value = model_value(section, table, objective)
        for other, tab in arrays.items():
            floor = 1e-12 if other in ("sweep", f"findp_{objective}") else CACHE_TOLERANCE
            if other != name and model_value(section, tab, objective) > value + floor:
                return f"table {name!r} is beaten by {other!r} on the {objective} objective"
        for pos, heading in zip(*np.nonzero(free), strict=True):
            for nudge in _nudges(float(table[pos, heading])):
                changed = table.copy()
                changed[pos, heading] = nudge
                if model_value(section, changed, objective) > value + CACHE_TOLERANCE:
                    return (f"table {name!r} is improved by changing its entry "
                            f"[{pos}, {heading}] to {nudge:g}: not the optimiser's")
    return None


def beaten_optimum(learned: Mapping[str, float], optimum: Mapping[str, Optimum]) -> str | None:
    """Why the learned policy's share of an optimiser's optimum cannot be reported, or None.

    ``learned``: intruder -> the learned policy's exact value; ``optimum``: intruder -> the
    report's optimum. For an intruder with an optimiser (:data:`INTRUDER_OBJECTIVE`) a
    learned value above the optimum by more than :data:`SHARE_TOLERANCE` of it shows that the
    optimum is none (the optimiser's search fell short, or its table was not the
    optimiser's); the partial-knowledge intruder's optimum is the best baseline, which a
    learned policy may beat.
    """
    for intr, opt in optimum.items():
        if intr not in INTRUDER_OBJECTIVE or intr not in learned:
            continue
        value = learned[intr]
        if value > opt.value + SHARE_TOLERANCE * max(opt.value, 0.0) + 1e-12:
            share = f"{value / opt.value:.2%}" if opt.value > 0 else "any share"
            return (f"the learned policy's exact value against {intr}, {value:.6f}, beats "
                    f"{opt.policy}'s {opt.value:.6f} ({share} of it, above the "
                    f"{1 + SHARE_TOLERANCE:.1%} allowed)")
    return None


def report_executor(workers: int) -> Executor | None:
    """A pool of ``workers`` processes for the report (None for 1: everything in-process).

    Processes are started with ``spawn`` (no fork of a process holding torch's threads).
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ParameterError("workers", f"workers must be an integer >= 1, got {workers!r}")
    if workers == 1:
        return None
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers, initializer=_report_worker,
                               initargs=(os.getpid(),),
                               mp_context=multiprocessing.get_context("spawn"))


def stop_executor(executor: Executor) -> None:
    """Shut a :func:`report_executor` pool down now, ending jobs still running in it.

    A pool's ``shutdown`` waits for running jobs (an optimiser restart can take many seconds),
    so a run that stops early ends its workers instead.
    """
    # ProcessPoolExecutor has no public way to end its workers before Python 3.14; read them
    # before shutdown, which drops its reference to them
    processes = list((getattr(executor, "_processes", None) or {}).values())
    executor.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()


#: seconds between a report worker's checks that the process that started it is alive
PARENT_POLL_SECONDS = 0.5


def _report_worker(parent: int) -> None:
    """Initializer of a report worker: one thread, and an exit when its parent is gone.

    The pool already has one process per core, so a worker uses one thread. A parent killed
    with SIGKILL (``kill -9`` of ``fence-patrol evaluate``) cannot shut its pool down; without
    the watchdog its workers would finish their jobs (an optimiser restart can take minutes)
    and linger. The watchdog polls ``os.getppid()``, which changes when the parent dies.
    """
    os.environ["OMP_NUM_THREADS"] = "1"  # read by torch, which a job imports after this
    threading.Thread(target=_exit_with_parent, args=(parent,), name="parent-watchdog",
                     daemon=True).start()


def _exit_with_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_SECONDS)
    os._exit(1)  # no cleanup to wait for: the parent that wanted the result is gone


def long_run_average_ppd(section: SectionModel, straight: FloatArray) -> FloatArray:
    """``a_j = sum_s pi(s) ppd_j(s)`` along one section, shape (d,)."""
    from analytic.objectives import average_ppd, long_run_frequencies
    from analytic.ppd import model_table

    freq = long_run_frequencies(section.d, section.tau, straight, section.topology)
    table = model_table(section, straight)
    return average_ppd(freq, table)


def reference_policy_name(intruder: str) -> str:
    """The optimised policy whose value is the optimum for an intruder model."""
    return f"optimized_{INTRUDER_OBJECTIVE.get(intruder, 'strong_avg')}"


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class PolicyResult:
    """What the evaluation measured of one policy.

    Attributes
    ----------
    table : ndarray (d, 2)
        Its straight-probabilities (the learned one read off the network).
    exact : dict
        Intruder -> exact long-run detected share.
    monte_carlo : dict
        Mode (:data:`MODES`) -> intruder -> :class:`MonteCarloEstimate`.
    long_run_average_ppd : ndarray (d,)
        ``sum_s pi(s) ppd_j(s)`` along the section.
    """

    table: FloatArray
    exact: dict[str, float]
    monte_carlo: dict[str, dict[str, MonteCarloEstimate]]
    long_run_average_ppd: FloatArray


@dataclass(frozen=True)
class Optimum:
    """The best exact value known for an intruder, and the policy that reaches it."""

    policy: str
    value: float


@dataclass(frozen=True)
class Evaluation:
    """The evaluation of a run: every policy against every intruder, exact and simulated.

    Its file form, the ``evaluation`` entry of the run's ``metrics.json``, is the report
    layer's (:func:`fence_patrol.reports.evaluation.evaluation_to_json` and
    :func:`~fence_patrol.reports.evaluation.evaluation_from_json`).

    Attributes
    ----------
    section : SectionModel
    trained_against : str
        The intruder the run was trained against.
    policies : dict
        Name -> :class:`PolicyResult`, ``learned`` first.
    optimum : dict
        Intruder -> :class:`Optimum`.
    monte_carlo_settings : dict
        ``fences``, ``steps``, ``seed``, ``attack_rate``, ``confidence``.
    wall_seconds : float
    baseline_cache : dict
        The baselines' tables and the optimiser settings they were made with.
    """

    section: SectionModel
    trained_against: str
    policies: dict[str, PolicyResult]
    optimum: dict[str, Optimum]
    monte_carlo_settings: dict[str, Any]
    wall_seconds: float
    baseline_cache: dict[str, Any]
    #: the game value V against the blind intruder (None past the LP's quick budget) and every
    #: policy's ``blind`` value: {"value": V or None, "blind": name -> value}; empty if absent
    game: dict[str, Any] = field(default_factory=dict)

    @property
    def learned_share_of_optimum(self) -> dict[str, float]:
        """Intruder -> the learned policy's exact value over the optimum (NaN if that is 0)."""
        learned = self.policies["learned"].exact
        return {intr: (learned[intr] / self.optimum[intr].value
                       if self.optimum[intr].value > 0 else float("nan"))
                for intr in self.optimum}

    @property
    def quality_bar(self) -> dict[str, bool]:
        """Whether the learned policy reaches 95% of the optimum (random, full knowledge)."""
        share = self.learned_share_of_optimum
        return {intr: bool(share[intr] >= 0.95) for intr in ("random", "full_knowledge")}

    @property
    def monte_carlo_coverage(self) -> float:
        """Share of the coordinated-team intervals that cover the exact value."""
        covered = [pol.monte_carlo["coordinated"][intr].covers(pol.exact[intr])
                   for pol in self.policies.values() for intr in pol.exact]
        return float(np.mean(covered)) if covered else float("nan")

    def same_policy_as(self, name: str = "learned", tolerance: float = 1e-3) -> str | None:
        """The first other policy whose table equals ``name``'s within ``tolerance``."""
        mine = self.policies[name].table
        free = ~forced_turns(self.section.d, self.section.topology)
        for other, result in self.policies.items():
            if other != name and np.all(np.abs(result.table - mine)[free] <= tolerance):
                return other
        return None


# ----------------------------------------------------------------------------- compute
def _game_summary(section: SectionModel, tables: Mapping[str, FloatArray]) -> dict[str, Any]:
    """The game value V (analytic.game; None past the exact LP's quick budget) and every
    policy's ``blind`` value (the blind intruder: knows the policy, not the state)."""
    from analytic import game

    blind = {name: intruder_value(section, tab, "blind") for name, tab in tables.items()}
    value = None
    if game.count_windows(section.d, section.t, section.tau, section.topology) \
            <= game.MAX_WINDOWS // 10:
        value = game.game_value(section.d, section.t, section.tau, section.p_d,
                                section.topology).value
    return {"value": value, "blind": blind}


def evaluate_policies(model: FenceModel, policies: Mapping[str, PatrolPolicy],
                      trained_against: str, *, mc_fences: int = DEFAULT_MC_FENCES,
                      mc_steps: int = DEFAULT_MC_STEPS, seed: int = 0,
                      baseline_cache: dict[str, Any] | None = None,
                      progress: bool | Progress = False, executor: Executor | None = None,
                      baselines: PendingBaselines | None = None) -> Evaluation:
    """Measure every policy against every intruder: exact values and Monte Carlo estimates.

    Parameters
    ----------
    model : FenceModel
    policies : mapping
        Name -> policy; must hold ``learned`` and (unless ``baselines`` brings them)
        ``optimized_<objective>`` for the objectives of :data:`agents.exact.INTRUDER_OBJECTIVE`.
    trained_against : str
        The intruder the learned policy was trained against.
    mc_fences, mc_steps, seed : int
        Monte Carlo size and seed. Runs are numbered policy by policy (``learned`` first, then
        the others in order), intruder by intruder, mode by mode; the j-th uses ``seed + j``.
    baseline_cache : dict, optional
        Stored with the result (so a later evaluation can reuse the baselines' tables).
    progress : bool or Progress
        Show a progress bar (True), or advance the one given by one unit per Monte Carlo run,
        per policy's exact values and for the game value, :func:`policy_steps` in all (its
        owner has counted them in its ``total``).
    executor : concurrent.futures.Executor, optional
        Runs the baselines' Monte Carlo estimates in worker processes
        (:func:`report_executor`) while the learned policy's run here; the numbers are the
        same as without it (every run has its own seed).
    baselines : PendingBaselines, optional
        Baselines still being made: the learned policy's runs go first, while they finish; they
        join ``policies`` and their cache entry replaces ``baseline_cache``.
    """
    started = time.time()
    section = model.section
    if "learned" not in policies:
        raise ValueError(f"policies must hold 'learned', got {sorted(policies)}")
    given = [pol for name, pol in policies.items() if name != "learned"]
    if baselines is None:
        baselines = PendingBaselines(section, {}, given)
    elif given:
        raise ValueError("with baselines, policies must hold only 'learned'")
    grid = [(intr, mode) for intr in INTRUDERS for mode in MODES]
    learned = policies["learned"]
    own_bar = progress is True
    bar = progress_bar("evaluate") if progress is True else progress or None
    if own_bar:  # a bar given was grown by its owner, so that its percentage never drops
        grow(bar, policy_steps(len(baselines)))
    # Run j is policy j // len(grid) (learned first, then the baselines in order) against
    # grid[j % len(grid)], seeded seed + j: the numbers do not depend on where it runs.
    run_policy: dict[int, PatrolPolicy] = {}
    estimates: dict[int, MonteCarloEstimate] = {}
    queued: list[tuple[int, Future[MonteCarloEstimate]]] = []

    def call(index: int) -> tuple[tuple[Any, ...], dict[str, Any]]:
        intr, mode = grid[index % len(grid)]
        return ((model, run_policy[index], intr),
                {"mode": mode, "fences": mc_fences, "steps": mc_steps, "seed": seed + index})

    def run_here(index: int) -> None:
        args, kwargs = call(index)
        estimates[index] = monte_carlo_share(*args, **kwargs)
        if bar is not None:
            bar.update(1)

    def steal() -> bool:
        """Run here the last queued run no worker has taken yet; False if there is none."""
        for pos in range(len(queued) - 1, -1, -1):
            index, future = queued[pos]
            if future.cancel():
                del queued[pos]
                run_here(index)
                return True
        return False

    for index in range(len(grid)):  # the learned network stays in this process
        run_policy[index] = learned
        run_here(index)
    names = ["learned"]
    tables = {"learned": np.asarray(learned.straight_table())}
    owner = list(range(len(grid)))
    # Baselines with equal tables are the same policy: simulated once, by the first of them.
    first: dict[tuple[bytes, str, str], int] = {}
    for i in range(len(baselines)):
        while not baselines.ready(i) and steal():  # work while the pool makes baseline i
            pass
        pol = baselines.get(i)
        if pol.name in tables:
            raise ValueError(f"two policies are named {pol.name!r}")
        names.append(pol.name)
        tables[pol.name] = np.asarray(pol.straight_table())
        for intr, mode in grid:
            index = len(owner)
            run_policy[index] = pol
            owner.append(first.setdefault((tables[pol.name].tobytes(), intr, mode), index))
            if owner[index] != index:  # measured already: done
                advance(bar)
                continue
            if executor is None:
                run_here(index)
            else:
                args, kwargs = call(index)
                queued.append((index, executor.submit(monte_carlo_share, *args, **kwargs)))
    while steal():
        pass
    index_of = {future: index for index, future in queued}
    for future in as_completed(index_of):  # in the order they finish: the bar moves steadily
        estimates[index_of[future]] = future.result()
        advance(bar)
    made, cache = baselines.result()
    if baselines.key:
        baseline_cache = cache
    policies = {"learned": learned, **made}
    exact: dict[str, dict[str, float]] = {}
    for name, tab in tables.items():
        exact[name] = all_intruder_values(section, tab)
        advance(bar)
    mc: dict[str, dict[str, dict[str, MonteCarloEstimate]]] = {
        name: {mode: {} for mode in MODES} for name in names}
    for index in range(len(owner)):
        intr, mode = grid[index % len(grid)]
        mc[names[index // len(grid)]][mode][intr] = estimates[owner[index]]
    optimum: dict[str, Optimum] = {}
    others = names[1:]
    for intr in INTRUDERS:
        if intr in INTRUDER_OBJECTIVE:
            ref = reference_policy_name(intr)
        else:  # no optimiser for the partial-knowledge intruder: the best baseline
            ref = max(others, key=lambda n, i=intr: exact[n][i])  # type: ignore[misc]
        optimum[intr] = Optimum(ref, exact[ref][intr])
    results = {name: PolicyResult(tables[name], exact[name], mc[name],
                                  long_run_average_ppd(section, tables[name]))
               for name in names}
    settings = {"fences": mc_fences, "steps": mc_steps, "seed": seed, "attack_rate": 1.0,
                "confidence": 0.95}
    game = _game_summary(section, tables)
    advance(bar)
    if own_bar and bar is not None:
        bar.close()
    return Evaluation(section, trained_against, results, optimum, settings,
                      time.time() - started, baseline_cache or {}, game)


# ----------------------------------------------------------------------------- progress
class Progress(Protocol):
    """What the evaluation needs of a progress bar (a ``tqdm``): a growing total, steps."""

    total: float | None

    def update(self, n: float | None = 1) -> bool | None: ...

    def refresh(self) -> None: ...

    def close(self) -> None: ...


def progress_bar(description: str, total: int = 0) -> Progress:
    """A bar on stderr over ``total`` steps (:func:`grow` adds more), shown at once."""
    from tqdm import tqdm

    bar: Progress = tqdm(total=total, desc=description, unit="step", dynamic_ncols=True)
    return bar


def policy_steps(baselines: int) -> int:
    """Progress units of :func:`evaluate_policies` with ``baselines`` baselines."""
    return (len(INTRUDERS) * len(MODES) + 1) * (1 + baselines) + 1


def run_steps() -> int:
    """Progress units of :func:`evaluate_open_run`: loading the policy, then the evaluation."""
    from agents.baselines import baseline_specs

    return 1 + policy_steps(len(baseline_specs()))


def grow(bar: Progress | None, steps: int) -> None:
    """Add ``steps`` units of work to ``bar`` (nothing without a bar)."""
    if bar is not None:
        bar.total = (bar.total or 0) + steps
        bar.refresh()


def advance(bar: Progress | None, steps: int = 1) -> None:
    """Mark ``steps`` units of ``bar`` as done (nothing without a bar)."""
    if bar is not None:
        bar.update(steps)


# ----------------------------------------------------------------------------- a run folder
@dataclass(frozen=True)
class EvaluationSettings:
    """How a run is evaluated: the Monte Carlo size and seed, and the optimiser's settings."""

    mc_fences: int = DEFAULT_MC_FENCES
    mc_steps: int = DEFAULT_MC_STEPS
    seed: int = 0
    optimize_seed: int = DEFAULT_OPTIMIZE_SEED
    optimize_restarts: int = DEFAULT_OPTIMIZE_RESTARTS
    optimize_iterations: int = DEFAULT_OPTIMIZE_ITERATIONS


@dataclass(frozen=True)
class RunToEvaluate:
    """A run folder checked for evaluation: every file read and every setting checked."""

    run_dir: Path
    config: dict[str, Any]
    model: FenceModel
    metrics: dict[str, Any]
    settings: EvaluationSettings


@dataclass(frozen=True)
class RunEvaluation:
    """A run folder's finished evaluation, with what its report is rendered from."""

    run: RunToEvaluate
    evaluation: Evaluation


class ReportWriter(Protocol):
    """Writes a finished evaluation's report (:func:`fence_patrol.reports.evaluation.write_report`).

    The trainers compute the evaluation (this layer) and hand it to a writer given by the
    command line above them, so that ``agents`` never imports the report layer.
    """

    @property
    def steps(self) -> int:
        """Progress units the writer advances ``progress`` by (counted by its caller)."""

    def __call__(self, result: RunEvaluation, executor: Executor | None = None,
                 progress: Progress | None = None) -> list[Path]: ...


def open_run(run_dir: str | os.PathLike[str], *, overwrite: bool = False,
             mc_fences: int | None = None, mc_steps: int | None = None, seed: int | None = None,
             optimize_seed: int = DEFAULT_OPTIMIZE_SEED, optimize_restarts: int | None = None,
             optimize_iterations: int | None = None) -> RunToEvaluate:
    """Check a run folder and the evaluation's settings; read everything, write nothing.

    Parameters
    ----------
    run_dir : path
        A folder written by ``train.py`` (``config.json``, ``model.safetensors``,
        ``metrics.json``).
    overwrite : bool
        Allow a run that has an evaluation already (``report.md``, ``report.html`` or
        metrics.json's ``evaluation``); without it such a run folder is refused, so that
        nothing measured earlier is replaced silently.
    mc_fences, mc_steps, seed, optimize_restarts, optimize_iterations : int, optional
        Default: the run's own settings (its ``config.json``), so that evaluating a run again
        repeats the numbers its training wrote.
    optimize_seed : int

    Raises
    ------
    ParameterError
        ``run_dir`` for a missing or damaged run folder, ``overwrite`` for one already
        evaluated, or the setting that is out of range.
    """
    from agents.runs import METRICS, REPORT_FILES, clean_run_dir, read_metrics

    path, config, model = load_run(run_dir)
    clean_run_dir(path)  # temporaries of a killed earlier writer
    metrics_path = path / METRICS
    metrics: dict[str, Any] = read_metrics(path, "run_dir") or {}
    existing = [name for name in REPORT_FILES if (path / name).exists()]
    if (existing or "evaluation" in metrics) and not overwrite:
        what = path / existing[0] if existing else f"{metrics_path}'s evaluation"
        raise ParameterError("overwrite", f"{what} exists; pass --overwrite to replace it "
                                          f"(or copy the run folder first to keep both)")
    saved = config["args"]

    def setting(name: str, given: int | None, low: int) -> int:
        value = saved.get(name) if given is None else given
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            where = "" if given is not None else f" (from {path / 'config.json'})"
            raise ParameterError(name, f"{name} must be an integer >= {low}, got "
                                       f"{value!r}{where}")
        return value

    settings = EvaluationSettings(
        mc_fences=setting("mc_fences", mc_fences, 1), mc_steps=setting("mc_steps", mc_steps, 1),
        seed=setting("seed", seed, 0), optimize_seed=setting("optimize_seed", optimize_seed, 0),
        optimize_restarts=setting("optimize_restarts", optimize_restarts, 2),
        optimize_iterations=setting("optimize_iterations", optimize_iterations, 1))
    from analytic.optimize import check_restarts  # sized here, not in a worker of the pool

    patience = saved.get("patience")
    lengths = model.territory_lengths
    for robot in {lengths.index(length) for length in set(lengths)}:
        check_restarts(model.robot_section(robot), settings.optimize_restarts,
                       patience if isinstance(patience, int) and patience > 0 else None,
                       "optimize_restarts")
    return RunToEvaluate(path, config, model, metrics, settings)


def evaluate_open_run(run: RunToEvaluate, *, executor: Executor | None = None,
                      baselines: PendingBaselines | None = None,
                      progress: Progress | None = None) -> RunEvaluation:
    """Evaluate a checked run folder (:func:`open_run`): its learned policy and the baselines.

    Parameters
    ----------
    run : RunToEvaluate
    executor : concurrent.futures.Executor, optional
        The worker pool for the optimiser and the baselines' Monte Carlo runs (None: here).
    baselines : PendingBaselines, optional
        Baselines already started (:func:`start_baselines`, as ``train.py`` does while PPO
        trains); used when made for this run's section and optimiser settings, else ignored.
    progress : Progress, optional
        A bar to advance by :func:`run_steps` units (counted by its owner in its total).
    """
    from agents.learned import LearnedPolicy
    from agents.runs import MODEL

    section = run.model.section
    settings = run.settings
    cached = run.metrics.get("evaluation", {}).get("baseline_cache")
    key = baseline_key(section, settings.optimize_seed, settings.optimize_restarts,
                       settings.optimize_iterations)
    if baselines is None or baselines.key != key:  # the pool makes them while torch loads
        baselines = start_baselines(section, settings.optimize_seed, settings.optimize_restarts,
                                    settings.optimize_iterations, executor, cached)
    learned = LearnedPolicy.load(run.run_dir / MODEL, section)
    advance(progress)
    if baselines.cached:  # a cached optimum that the learned policy beats is none: make it
        made = {pol.name: pol for pol in (baselines.get(i) for i in range(len(baselines)))}
        learned_values = all_intruder_values(section, learned.straight_table())
        cached_optimum = {}
        for intr in INTRUDER_OBJECTIVE:
            ref = reference_policy_name(intr)
            table = made[ref].straight_table()
            assert table is not None  # a cached baseline is a table
            cached_optimum[intr] = Optimum(ref, intruder_value(section, table, intr))
        problem = beaten_optimum(learned_values, cached_optimum)
        if problem is not None:
            print(f"note: the cached baseline tables were not used ({problem}); making them "
                  f"again", file=sys.stderr)
            baselines = _fresh_baselines(section, key, executor)
    evaluation = evaluate_policies(run.model, {"learned": learned}, run.config["args"]["intruder"],
                                   mc_fences=settings.mc_fences, mc_steps=settings.mc_steps,
                                   seed=settings.seed, progress=progress or False,
                                   executor=executor, baselines=baselines)
    check_optimum(evaluation)
    return RunEvaluation(run, evaluation)


def check_optimum(evaluation: Evaluation) -> None:
    """Refuse an evaluation whose learned policy beats an optimiser's optimum.

    :func:`beaten_optimum` says when it does.

    Raises
    ------
    ParameterError
        ``optimize_restarts``: a share above 100% (plus :data:`SHARE_TOLERANCE`) of an
        optimum is not reported; more restarts or iterations may find the better policy.
    """
    problem = beaten_optimum(evaluation.policies["learned"].exact, evaluation.optimum)
    if problem is not None:
        raise ParameterError("optimize_restarts", (
            f"{problem}: that optimum is none, so no share of it is reported and nothing "
            f"was written; evaluate again with more --optimize-restarts or "
            f"--optimize-iterations"))




# ----------------------------------------------------------------------------- teams
#: the team optimisers' settings of a team evaluation (those of the coupled scenarios' references)
TEAM_OPTIMIZE: dict[str, int] = REFERENCE_SETTINGS


@dataclass(frozen=True)
class CoordinationValue:
    """How much coordination is worth on a fence, and how much of it a learned team got.

    Attributes
    ----------
    objective : str
    independent : float
        The best per-robot policies found with independent draws (each robot on its own).
    joint : float or None
        The best joint policy found (robots that see each other; teams of two), or None.
    learned : float or None
        The learned team's exact value (None: no learned team, references only).
    """

    objective: str
    independent: float
    joint: float | None
    learned: float | None = None

    @property
    def gap(self) -> float | None:
        """The value of coordination: joint optimum minus the best independent optimum."""
        return None if self.joint is None else self.joint - self.independent

    @property
    def share_of_independent(self) -> float | None:
        """Learned value / the best independent optimum."""
        if self.learned is None or self.independent <= 0:
            return None
        return self.learned / self.independent

    @property
    def share_of_joint(self) -> float | None:
        """Learned value / the joint optimum."""
        if self.learned is None or self.joint is None or self.joint <= 0:
            return None
        return self.learned / self.joint

    @property
    def gap_closed(self) -> float | None:
        """(learned - independent) / gap: the learned team's share of the coordination value
        (None where the gap is under 1e-9: nothing to close)."""
        gap = self.gap
        if self.learned is None or gap is None or gap <= 1e-9:
            return None
        return (self.learned - self.independent) / gap

    def to_json(self) -> dict[str, Any]:
        """The JSON form (the properties included)."""
        return {"objective": self.objective, "independent": self.independent,
                "joint": self.joint, "learned": self.learned, "gap": self.gap,
                "share_of_independent": self.share_of_independent,
                "share_of_joint": self.share_of_joint, "gap_closed": self.gap_closed}


@dataclass(frozen=True)
class TeamEvaluation:
    """The exact evaluation of a learned team (IPPO / MAPPO, or SB3 on a coupled fence).

    Attributes
    ----------
    algorithm, observe, intruder : str
    model : dict, the fence (N, k, tau, t, p_d, territories, sensing, coupling)
    learned : dict of str to float, the learned team's exact value against every intruder
    coordination : CoordinationValue, against the intruder trained against
    references : dict of str to float
        The trained intruder's objective: ``independent``, ``coordinated`` (per-robot policies
        under the model's shared draw), ``joint`` (k = 2)
    optimizer : dict, the team optimisers' settings
    policies : list of (d_r, 2) nested lists, or None
        The learned per-robot straight-probability tables (own observations; None for a joint
        policy)
    fence_ppd : dict of str to list of float, or None
        The learned team's ``average`` and ``worst`` ppd of every global segment
        (:func:`analytic.team_optimize.team_fence_ppd`), which the report draws
    """

    algorithm: str
    observe: str
    intruder: str
    model: dict[str, Any]
    learned: dict[str, float]
    coordination: CoordinationValue
    references: dict[str, float | None]
    optimizer: dict[str, int]
    policies: list[list[list[float]]] | None = None
    fence_ppd: dict[str, list[float]] | None = None

    def to_json(self) -> dict[str, Any]:
        return {"algorithm": self.algorithm, "observe": self.observe, "intruder": self.intruder,
                "model": self.model, "learned": dict(self.learned),
                "coordination": self.coordination.to_json(),
                "references": dict(self.references), "optimizer": dict(self.optimizer),
                "policies": self.policies, "fence_ppd": self.fence_ppd}


def team_references(model: FenceModel, objective: str,
                    settings: dict[str, int] | None = None) -> dict[str, float | None]:
    """The exact references of a coupled fence for one objective (the team optimisers).

    ``independent``: the best per-robot policies found with independent draws;
    ``coordinated``: with the shared draw; ``joint``: the best joint policy found (k = 2, else
    None). Heuristics (seeded): each is the exact value of a policy found. The one source of
    these numbers is :func:`analytic.team_references.team_references`.
    """
    from analytic.team_references import team_references as references

    refs = references(model, objective, settings)
    return {"independent": refs.independent, "coordinated": refs.coordinated,
            "joint": refs.joint}


def evaluate_team(model: FenceModel, learned: dict[str, float], *, algorithm: str,
                  observe: str, intruder: str, model_json: dict[str, Any],
                  settings: dict[str, int] | None = None,
                  policies: list[list[list[float]]] | None = None,
                  joint_policy: FloatArray | None = None) -> TeamEvaluation:
    """The team evaluation of learned exact values (:class:`TeamEvaluation`); ``policies``:
    the learned per-robot tables, or ``joint_policy`` the learned joint table (n, k) over
    :func:`analytic.team_optimize.joint_states`, if any (their ppd along the fence is drawn)."""
    from agents.exact import INTRUDER_OBJECTIVE
    from analytic.team_optimize import team_fence_ppd

    objective = INTRUDER_OBJECTIVE[intruder]
    refs = team_references(model, objective, settings)
    independent = refs["independent"]
    assert independent is not None
    coordination = CoordinationValue(objective, independent, refs["joint"],
                                     float(learned[intruder]))
    fence_ppd = None
    if policies is not None or joint_policy is not None:
        curves = team_fence_ppd(model, None if policies is None else
                                [np.asarray(p, dtype=np.float64) for p in policies],
                                joint_policy=joint_policy)
        fence_ppd = {name: [float(v) for v in values] for name, values in curves.items()}
    return TeamEvaluation(algorithm, observe, intruder, model_json, dict(learned), coordination,
                          refs, dict(settings or TEAM_OPTIMIZE), policies, fence_ppd)


@runtime_checkable
class TeamReportWriter(Protocol):
    """Writes a team evaluation's report into a run folder (the report layer implements it)."""

    def write_team(self, run_dir: Path, evaluation: TeamEvaluation,
                   history: Sequence[dict[str, Any]] = ()) -> list[Path]: ...
