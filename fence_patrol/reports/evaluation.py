"""Evaluation report of a training run: the learned policy next to the paper's and optimised ones.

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

Writes ``report.md``, ``report.html`` (self-contained, PNGs embedded), ``eval_*.png`` and the
``evaluation`` entry of ``metrics.json`` in the run folder, each file atomically.
Command line: ``fence-patrol evaluate RUN_DIR`` (:mod:`fence_patrol.commands.evaluate`).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor, Future
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from agents.base import TURN, PatrolPolicy, TablePolicy
from agents.exact import INTRUDER_OBJECTIVE, INTRUDERS, intruder_value
from analytic.errors import ParameterError
from analytic.files import folder_update, write_bytes_atomic, write_json_atomic, write_text_atomic
from analytic.model import FenceModel, FloatArray, SectionModel, forced_turns, state_parts
from fence_patrol.reports.common import (
    check_schema,
    finite_or_nan,
    format_number,
    html_page,
    json_safe,
    markdown_table,
    new_figure,
    png_bytes,
    policy_name,
    versioned,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

MODES: tuple[str, ...] = ("coordinated", "independent")
#: normal quantile of a two-sided 95% interval
Z95 = 1.959963984540054
PLOTS = ("eval_ppd.png", "eval_tables.png", "eval_training.png", "eval_mc.png")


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
    a = config["args"]
    try:
        model = FenceModel(a["num_segments"], a["num_robots"], a["tau"], a["penetration_time"],
                           a["p_detect"], topology=a.get("topology", "line"))
    except (KeyError, TypeError, ValueError) as err:
        raise ParameterError("run_dir", f"{path / 'config.json'}: bad fence settings "
                                        f"({str(err).splitlines()[0]})") from None
    return path, config, model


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
                 policies: Sequence[PatrolPolicy | Future[TablePolicy]]) -> None:
        self.section = section
        self.key = key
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
            if not any(memo["key"] == self.key for memo in _BASELINE_MEMO):
                _BASELINE_MEMO.append(self._memo)
        return {pol.name: pol for pol in made}, {"key": self.key, "tables": tables}


def start_baselines(section: SectionModel, seed: int, restarts: int, iterations: int,
                    executor: Executor | None = None,
                    cached: dict[str, Any] | None = None) -> PendingBaselines:
    """Start making the baselines, reusing tables cached for the same settings.

    ``cached`` is a ``metrics.json`` cache entry; tables made earlier in this process are
    reused too. With an ``executor`` the baselines are made in its worker processes (the
    optimiser's jobs first: they are the long ones); without one, here and now. The tables are
    the same either way.
    """
    key = baseline_key(section, seed, restarts, iterations)
    if not (cached and cached.get("key") == key):
        cached = next((memo for memo in _BASELINE_MEMO if memo["key"] == key), None)
    if cached and cached.get("key") == key:
        return PendingBaselines(section, key, [
            TablePolicy(policy_name(name), section, np.asarray(tab))
            for name, tab in cached["tables"].items()])
    from agents.baselines import baseline_specs, make_baseline

    specs = baseline_specs()
    if executor is None:
        return PendingBaselines(section, key, [
            make_baseline(section, spec, seed, restarts, iterations) for spec in specs])
    order = sorted(range(len(specs)), key=lambda i: specs[i][0] != "optimized")
    futures = {i: executor.submit(make_baseline, section, specs[i], seed, restarts, iterations)
               for i in order}
    return PendingBaselines(section, key, [futures[i] for i in range(len(specs))])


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

    return ProcessPoolExecutor(max_workers=workers, initializer=_one_thread_worker,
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


def _one_thread_worker() -> None:
    """A report worker uses one thread: the pool already has one process per core."""
    os.environ["OMP_NUM_THREADS"] = "1"  # read by torch, which a job imports after this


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
def _estimate_json(est: MonteCarloEstimate) -> dict[str, Any]:
    return dict(json_safe(asdict(est)))


def _estimate_from_json(data: Mapping[str, Any]) -> MonteCarloEstimate:
    return MonteCarloEstimate(finite_or_nan(data["estimate"]), finite_or_nan(data["low"]),
                              finite_or_nan(data["high"]), int(data["intruders"]),
                              int(data["detected"]), int(data["fences"]))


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

    Written as the ``evaluation`` entry of the run's ``metrics.json`` by :meth:`to_json`
    (schema ``SCHEMA_VERSIONS["evaluation"]`` of :mod:`fence_patrol.reports.common`) and read
    back by :meth:`from_json`, which also reads version 1 (policy names ``findp[obj]``,
    ``opp[view]``, ``optimized[obj]``, now ``findp_obj``, ``opp_view``, ``optimized_obj``).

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

    def to_json(self) -> dict[str, Any]:
        """The JSON form (NaN as null), with ``schema_version``."""
        return versioned("evaluation", {
            "section": asdict(self.section),
            "trained_against": self.trained_against,
            "policies": {name: {"table": pol.table.tolist(), "exact": dict(pol.exact),
                                "monte_carlo": {mode: {intr: _estimate_json(est)
                                                       for intr, est in by_intr.items()}
                                                for mode, by_intr in pol.monte_carlo.items()}}
                         for name, pol in self.policies.items()},
            "optimum": {intr: {"policy": opt.policy, "value": opt.value}
                        for intr, opt in self.optimum.items()},
            "learned_share_of_optimum": self.learned_share_of_optimum,
            "quality_bar": self.quality_bar,
            "monte_carlo_settings": dict(self.monte_carlo_settings),
            "monte_carlo_coverage": self.monte_carlo_coverage,
            "long_run_average_ppd": {name: pol.long_run_average_ppd.tolist()
                                     for name, pol in self.policies.items()},
            "wall_seconds": self.wall_seconds,
            "baseline_cache": self.baseline_cache,
            "game": self.game,
        })

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Evaluation:
        """Read :meth:`to_json`'s form (version 1 or 2); ValueError if it is not one."""
        check_schema("evaluation", data, what="evaluation")
        try:
            average = {policy_name(n): v for n, v in data["long_run_average_ppd"].items()}
            policies = {
                policy_name(name): PolicyResult(
                    np.asarray(pol["table"], dtype=np.float64),
                    {intr: finite_or_nan(v) for intr, v in pol["exact"].items()},
                    {mode: {intr: _estimate_from_json(est) for intr, est in by_intr.items()}
                     for mode, by_intr in pol["monte_carlo"].items()},
                    np.asarray(average[policy_name(name)], dtype=np.float64))
                for name, pol in data["policies"].items()}
            optimum = {intr: Optimum(policy_name(opt["policy"]), finite_or_nan(opt["value"]))
                       for intr, opt in data["optimum"].items()}
            cache = dict(data.get("baseline_cache") or {})
            if "tables" in cache:
                cache["tables"] = {policy_name(n): t for n, t in cache["tables"].items()}
            return cls(SectionModel(**data["section"]), str(data["trained_against"]), policies,
                       optimum, dict(data["monte_carlo_settings"]),
                       float(data.get("wall_seconds", float("nan"))), cache,
                       _game_from_json(data.get("game")))
        except (KeyError, TypeError, AttributeError) as err:
            raise ValueError(f"evaluation: not an evaluation document ({err!r})") from None


def _game_from_json(game: Any) -> dict[str, Any]:
    if not game:
        return {}
    return {"value": game.get("value"),
            "blind": {policy_name(n): finite_or_nan(v) for n, v in game["blind"].items()}}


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
                      trained_against: str, *, mc_fences: int = 1000, mc_steps: int = 160,
                      seed: int = 0, baseline_cache: dict[str, Any] | None = None,
                      progress: bool = False, executor: Executor | None = None,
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
    progress : bool
        Show a progress bar over the Monte Carlo runs.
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
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(grid) * (1 + len(baselines)), desc="Monte Carlo", unit="run",
                   dynamic_ncols=True)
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
            if owner[index] != index:
                continue
            if executor is None:
                run_here(index)
            else:
                args, kwargs = call(index)
                queued.append((index, executor.submit(monte_carlo_share, *args, **kwargs)))
    while steal():
        pass
    for index, future in queued:
        estimates[index] = future.result()
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.update(bar.total - bar.n)
        bar.close()
    made, cache = baselines.result()
    if baselines.key:
        baseline_cache = cache
    policies = {"learned": learned, **made}
    exact = {name: {intr: intruder_value(section, tab, intr) for intr in INTRUDERS}
             for name, tab in tables.items()}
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
    return Evaluation(section, trained_against, results, optimum, settings,
                      time.time() - started, baseline_cache or {}, game)


def evaluate_run(run_dir: str | os.PathLike[str], *, mc_fences: int | None = None,
                 mc_steps: int | None = None, seed: int | None = None, optimize_seed: int = 0,
                 optimize_restarts: int | None = None, optimize_iterations: int | None = None,
                 progress: bool = False, overwrite: bool = False, workers: int = 1,
                 executor: Executor | None = None,
                 baselines: PendingBaselines | None = None) -> dict[str, Any]:
    """Evaluate a run folder and write its report; return the ``evaluation`` dictionary.

    Computes an :class:`Evaluation` (:func:`evaluate_policies`), renders it
    (:func:`render_figures`, :func:`render_markdown`, :func:`render_html`) and writes it
    (:func:`write_evaluation`). Returns ``Evaluation.to_json()``, as stored in ``metrics.json``.

    Parameters
    ----------
    run_dir : path
        A folder written by ``train.py`` (``config.json``, ``model.safetensors``,
        ``metrics.json``).
    mc_fences, mc_steps : int, optional
        Monte Carlo size: fences per estimate and length of the arrival window. Default: the
        run's own settings (its ``config.json``).
    seed : int, optional
        Seed of the Monte Carlo runs. Default: the run's seed, so that evaluating a run again
        repeats the numbers its training wrote.
    optimize_seed : int
    optimize_restarts, optimize_iterations : int, optional
        Settings of ``optimize_policy`` (its tables are cached in ``metrics.json``); default:
        the run's.
    progress : bool
        Show a progress bar over the Monte Carlo runs.
    overwrite : bool
        Replace an existing evaluation (``report.md``, ``report.html`` or metrics.json's
        ``evaluation``); without it such a run folder is refused, so that nothing measured
        earlier is replaced silently.
    workers : int
        Processes for the optimiser and the baselines' Monte Carlo runs (1: none); the report's
        numbers do not depend on it.
    executor : concurrent.futures.Executor, optional
        A pool to use instead of making one of ``workers`` processes (it is left running).
    baselines : PendingBaselines, optional
        Baselines already started (:func:`start_baselines`, as ``train.py`` does while PPO
        trains); used when made for this run's section and optimiser settings, else ignored.

    Raises
    ------
    ParameterError
        ``run_dir`` for a missing or damaged run folder, ``overwrite`` for one already
        evaluated, or the setting that is out of range.
    """
    from agents.learned import LearnedPolicy
    from agents.runs import REPORT_FILES, clean_run_dir, read_metrics

    path, config, model = load_run(run_dir)
    clean_run_dir(path)  # temporaries of a killed earlier writer
    section = model.section
    metrics_path = path / "metrics.json"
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

    mc_fences = setting("mc_fences", mc_fences, 1)
    mc_steps = setting("mc_steps", mc_steps, 1)
    seed = setting("seed", seed, 0)
    optimize_restarts = setting("optimize_restarts", optimize_restarts, 2)
    optimize_iterations = setting("optimize_iterations", optimize_iterations, 1)
    learned = LearnedPolicy.load(path / "model.safetensors", section)
    cached = metrics.get("evaluation", {}).get("baseline_cache")
    own = executor is None
    pool = report_executor(workers) if own else executor
    try:
        key = baseline_key(section, optimize_seed, optimize_restarts, optimize_iterations)
        if baselines is None or baselines.key != key:
            baselines = start_baselines(section, optimize_seed, optimize_restarts,
                                        optimize_iterations, pool, cached)
        evaluation = evaluate_policies(model, {"learned": learned}, config["args"]["intruder"],
                                       mc_fences=mc_fences, mc_steps=mc_steps, seed=seed,
                                       progress=progress, executor=pool, baselines=baselines)
        with folder_update(path):  # metrics.json, figures and report: all of them or none
            write_evaluation(path, config, model, metrics, evaluation, pool)
    finally:
        if own and pool is not None:
            pool.shutdown(cancel_futures=True)
    return evaluation.to_json()


# ----------------------------------------------------------------------------- render: figures
def _plot_objective(evaluation: Evaluation) -> str:
    return INTRUDER_OBJECTIVE.get(evaluation.trained_against, "strong_avg")


def shown_policies(evaluation: Evaluation) -> list[str]:
    """The policies of the ppd plot: learned, sweep, FindP, OpP, optimised (and max-min)."""
    obj = _plot_objective(evaluation)
    shown = ["learned", "sweep", f"findp_{obj}", "opp_strong", f"optimized_{obj}"]
    if "optimized_strong" not in shown:  # the max-min policy, for contrast
        shown.append("optimized_strong")
    return [name for name in shown if name in evaluation.policies]


#: line styles of the ppd plot, one per shown policy (distinct markers and dashes, so that
#: policies with equal values stay visible on top of each other)
_STYLES: tuple[tuple[str, str, float], ...] = (
    ("o", "-", 9.0), ("s", "--", 7.0), ("^", "-.", 6.0), ("D", ":", 5.0), ("v", "--", 6.0),
    ("x", "-.", 6.0))


def figure_ppd(evaluation: Evaluation, num_robots: int) -> Figure:
    """Long-run average ppd along the fence (coordinated team: k copies of the section)."""
    section = evaluation.section
    d = section.d
    shown = shown_policies(evaluation)
    figure = new_figure(9.5, 4.0)
    ax = figure.subplots()
    x = np.arange(d * num_robots)
    # Equal curves would hide each other: a small vertical offset per policy, said in the
    # legend, keeps every line visible; the learned one is drawn last, on top, hollow.
    step = 0.008
    offsets = {name: (i - (len(shown) - 1) / 2) * step for i, name in enumerate(shown)}
    order = [name for name in shown if name != "learned"] + ["learned"]
    same = evaluation.same_policy_as("learned")
    for name in order:
        marker, dash, size = _STYLES[shown.index(name) % len(_STYLES)]
        row = np.tile(evaluation.policies[name].long_run_average_ppd, num_robots)
        label = name if name != "learned" or same is None else f"learned (= {same})"
        ax.plot(x, row + offsets[name], marker=marker, ls=dash, ms=size if name == "learned"
                else size - 2, lw=2.4 if name == "learned" else 1.3,
                mfc="none" if name == "learned" else None, zorder=3 if name == "learned" else 2,
                label=label)
    for r in range(1, num_robots):
        ax.axvline(r * d - 0.5, color="0.7", lw=0.8, ls=":")
    ax.set_xlabel("segment along the fence (dotted: section borders)")
    ax.set_ylabel("long-run average ppd")
    ax.set_title("ppd along the fence (average over the patrol's long-run states; lines "
                 f"offset by {step:g} each to keep equal ones visible)", fontsize=10)
    ax.set_ylim(-0.03, 1.05)
    ax.legend(fontsize=8, ncol=3, loc="lower center")
    return figure


def figure_tables(evaluation: Evaluation) -> Figure:
    """The learned straight-probability table next to the optimised one."""
    section = evaluation.section
    d = section.d
    ref = f"optimized_{_plot_objective(evaluation)}"
    figure = new_figure(max(10.0, 1.0 * d + 2), 2.8)
    axes = figure.subplots(1, 2)
    image = None
    for ax, name in zip(axes, ("learned", ref), strict=True):
        tab = np.asarray(evaluation.policies[name].table, dtype=float).T.copy()  # (2, d)
        tab[forced_turns(d, section.topology).T] = np.nan  # forced turns ignore the entry
        image = ax.imshow(tab, vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
        for (h, pos), value in np.ndenumerate(tab):
            label = "forced" if np.isnan(value) else f"{value:.2f}"
            ax.text(pos, h, label, ha="center", va="center", fontsize=7,
                    color="black" if np.isnan(value) or value > 0.6 else "white")
        ax.set_yticks([0, 1], ["heading +1", "heading -1"])
        ax.set_xticks(range(d))
        ax.set_xlabel("position in section")
        ax.set_title(f"{name}: straight-probability")
    assert image is not None
    figure.colorbar(image, ax=list(axes), shrink=0.9)
    return figure


def figure_training(evaluation: Evaluation, history: Sequence[Mapping[str, float]]) -> Figure:
    """The training reward and the exact value of the policy during training."""
    figure = new_figure(11.0, 3.8)
    ax1, ax2 = figure.subplots(1, 2)
    if history:
        steps = np.array([h["timesteps"] for h in history], dtype=float)
        reward = np.array([h.get("mean_reward") for h in history], dtype=float)  # None: NaN
        ax1.plot(steps, reward, lw=1.2)
        ax1.set_xlabel("robot-steps")
        ax1.set_ylabel("mean reward per robot-step")
        ax1.set_title("training reward")
        trained = evaluation.trained_against
        for intr in INTRUDERS:
            key = f"exact_{intr}"
            if all(key in h for h in history):
                values = np.array([h[key] for h in history], dtype=float)
                ax2.plot(steps, values, lw=2.0 if intr == trained else 1.0, label=intr)
        if trained in evaluation.optimum:
            ax2.axhline(evaluation.optimum[trained].value, color="k", ls="--", lw=1,
                        label=f"optimum vs {trained}")
        ax2.set_xlabel("robot-steps")
        ax2.set_ylabel("exact detected share")
        ax2.set_title(f"exact value of the current policy (trained vs {trained})")
        ax2.set_ylim(0, 1.02)
        ax2.legend(fontsize=7)
    return figure


def figure_monte_carlo(evaluation: Evaluation) -> Figure:
    """Monte Carlo against exact (coordinated team): values, and deviations to see the bars."""
    from matplotlib.ticker import MaxNLocator

    names = list(evaluation.policies)
    # one row per policy, 0.32 inch each, so that the policy names never run together
    figure = new_figure(12.0, max(4.6, 0.32 * len(names) + 1.8))
    ax, dev = figure.subplots(1, 2)
    markers = dict(zip(INTRUDERS, ("o", "s", "^", "D", "v"), strict=True))
    for offset, intr in enumerate(INTRUDERS):
        xs, ys, lo, hi, rows = [], [], [], [], []
        for index, name in enumerate(names):
            pol = evaluation.policies[name]
            est = pol.monte_carlo["coordinated"][intr]
            if not np.isfinite(est.estimate):
                continue
            xs.append(pol.exact[intr])
            ys.append(est.estimate)
            lo.append(est.estimate - est.low)
            hi.append(est.high - est.estimate)
            rows.append(index + (offset - (len(INTRUDERS) - 1) / 2) * 0.15)
        ax.errorbar(xs, ys, yerr=[lo, hi], fmt=markers[intr], ms=4, capsize=2, label=intr)
        dev.errorbar(np.array(ys) - np.array(xs), rows, xerr=[lo, hi], fmt=markers[intr], ms=4,
                     capsize=2, label=intr)
    ax.plot([0, 1], [0, 1], color="0.5", lw=0.8)
    ax.set_xlabel("exact long-run detected share")
    ax.set_ylabel("Monte Carlo estimate (95% interval)")
    ax.set_title("Monte Carlo vs exact, coordinated team")
    ax.legend(fontsize=8)
    dev.axvline(0.0, color="0.5", lw=0.8)
    dev.set_yticks(range(len(names)), names, fontsize=8)
    dev.invert_yaxis()
    # few x ticks, rotated: small deviations have long labels (-0.0125) that would overlap
    dev.xaxis.set_major_locator(MaxNLocator(nbins=5, symmetric=True))
    dev.tick_params(axis="x", labelrotation=30, labelsize=8)
    dev.set_xlabel("Monte Carlo - exact (95% interval)")
    dev.set_title("deviation from the exact value")
    return figure


def render_figure(name: str, evaluation: Evaluation, num_robots: int,
                  history: Sequence[Mapping[str, float]]) -> bytes:
    """PNG bytes of one plot of :data:`PLOTS`."""
    if name == "eval_ppd.png":
        fig = figure_ppd(evaluation, num_robots)
    elif name == "eval_tables.png":
        fig = figure_tables(evaluation)
    elif name == "eval_training.png":
        fig = figure_training(evaluation, history)
    elif name == "eval_mc.png":
        fig = figure_monte_carlo(evaluation)
    else:
        raise ValueError(f"name must be one of {PLOTS}, got {name!r}")
    return png_bytes(fig, dpi=110, bbox_inches="tight")


def render_figures(evaluation: Evaluation, num_robots: int,
                   history: Sequence[Mapping[str, float]],
                   executor: Executor | None = None) -> dict[str, bytes]:
    """File name (:data:`PLOTS`) -> PNG bytes of the four plots.

    With an ``executor`` its workers render the plots that this process has not started yet.
    """
    history = [dict(point) for point in history]
    futures = [] if executor is None else [
        executor.submit(render_figure, name, evaluation, num_robots, history)
        for name in PLOTS[1:]]
    out = {PLOTS[0]: render_figure(PLOTS[0], evaluation, num_robots, history)}
    for name, future in reversed(list(zip(PLOTS[1:], futures, strict=True))):
        if future.cancel():  # no worker has taken it: render it here
            out[name] = render_figure(name, evaluation, num_robots, history)
    for name, future in zip(PLOTS[1:], futures, strict=True):
        if name not in out:
            out[name] = future.result()
    return {name: out[name] for name in PLOTS}


# ----------------------------------------------------------------------------- render: text
def _fmt4(value: float) -> str:
    return format_number(value, 4)


def percent(value: float | None) -> str:
    """``value`` as a percentage with one decimal, ``n/a`` for None and NaN."""
    return "n/a" if value is None or not np.isfinite(value) else f"{100 * value:.1f}%"


def _interval(est: MonteCarloEstimate) -> str:
    if not np.isfinite(est.estimate):
        return "n/a"
    return f"{est.estimate:.3f} [{est.low:.3f}, {est.high:.3f}]"


def report_tables(evaluation: Evaluation) -> list[tuple[str, list[str], list[list[str]]]]:
    """The report's tables as (title, header, rows) of Markdown strings."""
    names = list(evaluation.policies)
    header = ["policy", *INTRUDERS]
    rows = [[name, *(_fmt4(evaluation.policies[name].exact[i]) for i in INTRUDERS)]
            for name in names]
    rows.append(["optimum (policy)", *(f"{_fmt4(evaluation.optimum[i].value)} "
                                       f"({evaluation.optimum[i].policy})" for i in INTRUDERS)])
    share = evaluation.learned_share_of_optimum
    rows.append(["**learned / optimum**", *(f"**{percent(share[i])}**" for i in INTRUDERS)])
    tables = [("Exact long-run detected share (one section = coordinated team)", header, rows)]
    for intr in INTRUDERS:
        opt = evaluation.optimum[intr].value
        mc_rows = []
        for name in names:
            pol = evaluation.policies[name]
            mc_rows.append([name, _fmt4(pol.exact[intr]),
                            _interval(pol.monte_carlo["coordinated"][intr]),
                            _interval(pol.monte_carlo["independent"][intr]),
                            percent(pol.exact[intr] / opt) if opt > 0 else "n/a"])
        tables.append((f"Intruder `{intr}`", ["policy", "exact", "MC coordinated [95%]",
                                              "MC independent robots [95%]", "share of optimum"],
                       mc_rows))
    game = evaluation.game  # empty in evaluations written before it was added
    if game:
        value = game["value"]
        title = ("Against the blind intruder: game value V = "
                 + (_fmt4(value) if value is not None else "n/a (past the LP budget)"))
        game_rows = [[name, _fmt4(blind), _fmt4(value - blind) if value is not None else "n/a"]
                     for name, blind in game["blind"].items()]
        tables.append((title, ["policy", "blind (exact)", "V - blind"], game_rows))
    return tables


INTRUDER_MEANING: dict[str, str] = {
    "random": "arrives at a random moment and picks a segment at random",
    "full_knowledge": "sees the robots and attacks the weakest segment at a random moment",
    "full_knowledge_timed": "sees the robots and waits for the patrol's weakest moment",
    "partial_knowledge": "knows the policy, not the robots' state, and attacks the segment "
                         "weakest on long-run average, among the unoccupied ones",
    "blind": "knows the policy, never the robots, and attacks a segment of least long-run "
             "average ppd (the game-theoretic attacker; occupied segments too)",
}


def _policy_words(evaluation: Evaluation, name: str) -> str:
    """What a policy is, in words (for the headline)."""
    if name == "sweep":
        return "the sweep (always straight, a deterministic patrol)"
    family, _, objective = name.partition("_")
    return {"findp": f"FindP's best constant p for `{objective}`",
            "opp": "the paper's per-location table OpP",
            "optimized": f"the best per-state policy found for `{objective}`"}.get(family, name)


def _sweep_gap(evaluation: Evaluation) -> str:
    """For a learned sweep: why it leaves gaps (its period against the penetration time)."""
    if evaluation.same_policy_as("learned") != "sweep":
        return ""
    section = evaluation.section
    period = sweep_period(section)
    if period <= section.t:
        return ""
    return (f" For the sweep: a robot comes back to a segment only after up to {period} steps "
            f"(one cycle), longer than the penetration time t = {section.t}.")


def share_explanation(evaluation: Evaluation, intruder: str) -> str:
    """One sentence on the learned policy's share of the optimum against ``intruder``."""
    share = evaluation.learned_share_of_optimum[intruder]
    learned = evaluation.policies["learned"].exact[intruder]
    opt = evaluation.optimum[intruder]
    head = (f"`{intruder}` (an intruder that {INTRUDER_MEANING.get(intruder, intruder)}): "
            f"learned {_fmt4(learned)} of the optimum {_fmt4(opt.value)}, reached by "
            f"`{opt.policy}`, {_policy_words(evaluation, opt.policy)}: **{percent(share)}**.")
    if not np.isfinite(share):
        return head + " No policy detects this intruder at all, so there is no share."
    if learned <= 1e-12:
        deterministic = bool(np.all(np.isin(evaluation.policies["learned"].table, (0.0, 1.0))))
        why = (" The learned policy is deterministic, so this intruder, knowing where every "
               "robot is and will be, can always find a segment and a moment at which no robot "
               "reaches it in time, and is never detected." + _sweep_gap(evaluation)
               if deterministic else
               " Some segment is out of the robots' reach within the penetration time from some "
               "state the patrol keeps returning to; this intruder waits for it and is never "
               "detected.")
        return head + why
    return head


def _summary_lines(config: Mapping[str, Any], training: Mapping[str, Any],
                   evaluation: Evaluation) -> list[str]:
    a = config["args"]
    s = evaluation.section
    settings = evaluation.monte_carlo_settings
    lines = [
        f"Fence: N = {a['num_segments']} segments, k = {a['num_robots']} robots "
        f"(sections of d = {s.d}), tau = {s.tau}, t = {s.t}, p_d = {s.p_d}.",
        f"Trained against the `{a['intruder']}` intruder "
        f"(scope `{a.get('intruder_scope', 'section')}`, "
        f"reward `{a['reward_mode']}`, attack rate {a['attack_rate']}) for "
        f"{training.get('timesteps', 'n/a')} robot-steps, seed {a['seed']}.",
    ]
    same = evaluation.same_policy_as("learned")
    if same is not None:
        lines.append(f"The learned policy is `{same}`, {_policy_words(evaluation, same)}: its "
                     "table equals that policy's (within 0.001) at every free state.")
    lines.append(
        f"Monte Carlo: {settings['fences']} fences per estimate, intruders arriving at every step "
        f"of a window of >= {settings['steps']} steps (coordinated team: from the long-run state "
        "law; independent robots: after a burn-in from (0, 0, 0)); "
        f"{format_number(100 * evaluation.monte_carlo_coverage, 0)}% of the coordinated-team "
        "intervals cover the exact value.")
    return lines


READING = [
    "*exact*: the long-run share of intruders detected, computed by the analytic engine from the "
    "policy's straight-probability table (for the learned policy, read off the network exactly). "
    "It holds for one section and for the coordinated team (robots deciding in unison), whose "
    "fence is k copies of a section.",
    "*MC coordinated*: the same quantity simulated in the environment (the learned policy acts "
    "through its network's `predict`, a table baseline is sampled from its table by the engine); "
    "its 95% interval should cover the exact value in about 95% of rows.",
    "*MC independent robots*: every robot decides on its own, as in training, all starting at "
    "(0, 0, 0). Against the random intruder this equals the exact value; a knowledge-based "
    "intruder sees all robots at once (a full-knowledge one attacks whichever is weakest), so the "
    "share differs, mostly downwards, and has no exact counterpart here. Deterministic patrols "
    "keep the robots in lockstep and score as the coordinated team.",
    "*share of optimum*: exact value over the exact value of `optimize_policy`'s policy for that "
    "intruder's objective (random: weak, full_knowledge: strong_avg, full_knowledge_timed: "
    "strong); for partial_knowledge, over the best baseline.",
    "Policies: `sweep` always goes straight; `findp_<obj>` is the best constant p for an "
    "objective; `opp_<view>` is the paper's per-location table OpP (best constant p from each "
    "state); `optimized_<obj>` is the best per-state policy found for an objective.",
]

_CAPTIONS = ("ppd along the fence", "learned vs optimised table", "training curve",
             "Monte Carlo vs exact")


def render_markdown(run_name: str, config: Mapping[str, Any], training: Mapping[str, Any],
                    evaluation: Evaluation) -> str:
    """The Markdown report (plots linked as the files :data:`PLOTS` next to it)."""
    lines = [f"# Evaluation of `{run_name}`", ""]
    lines += [f"- {line}" for line in _summary_lines(config, training, evaluation)]
    lines += ["", "## The learned policy's share of the optimum", ""]
    lines += [f"- {share_explanation(evaluation, intr)}" for intr in INTRUDERS]
    for title, header, rows in report_tables(evaluation):
        lines += ["", f"## {title}", "", markdown_table(header, rows)]
    lines += ["", "## How to read it", ""] + [f"- {line}" for line in READING]
    lines += ["", "## Plots", ""]
    for name, caption in zip(PLOTS, _CAPTIONS, strict=True):
        lines += [f"![{caption}]({name})", ""]
    return "\n".join(lines)


def render_html(run_name: str, markdown_text: str, figures: Mapping[str, bytes]) -> str:
    """The self-contained HTML page of the Markdown report, the plots embedded."""
    return html_page(f"Evaluation of {run_name}", markdown_text, figures)


# ----------------------------------------------------------------------------- write
def write_evaluation(run_dir: Path, config: Mapping[str, Any], model: FenceModel,
                     metrics: dict[str, Any], evaluation: Evaluation,
                     executor: Executor | None = None) -> list[Path]:
    """Write ``metrics.json`` (with ``evaluation``), the plots, ``report.md``, ``report.html``.

    Everything is rendered (the plots partly in ``executor``'s workers, when given) before the
    first file is written; each file is replaced atomically.
    """
    training = metrics.get("training", {})
    figures = render_figures(evaluation, model.num_robots, training.get("history", []),
                             executor)
    markdown_text = render_markdown(run_dir.name, config, training, evaluation)
    page = render_html(run_dir.name, markdown_text, figures)
    metrics["evaluation"] = evaluation.to_json()
    # the evaluation entry holds no NaN (to_json); the rest of metrics.json is train.py's
    written = [write_json_atomic(run_dir / "metrics.json", metrics, allow_nan=False)]
    written += [write_bytes_atomic(run_dir / name, data) for name, data in figures.items()]
    written.append(write_text_atomic(run_dir / "report.md", markdown_text))
    written.append(write_text_atomic(run_dir / "report.html", page))
    return written
