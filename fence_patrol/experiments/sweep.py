"""Sweeps on Ray Tune: one training run per scenario x intruder x seed, locally or on a cluster.

:func:`run_sweep` turns the requested trials into one Ray Tune experiment (a grid over the
trial list, 1 CPU per trial) and writes the aggregate report when it is done:

* no ``address``: a local Ray is started in this process with ``num_cpus`` CPUs (default: all),
  its temporary files and logs inside ``out`` (``out/ray``, or a short folder under the system
  temp dir when that path is too long for Ray's Unix sockets, see :func:`_local_temp_dir`);
* ``address="HOST:PORT"`` (or ``"auto"``): the sweep joins a running Ray cluster (``ray start
  --head`` on one machine, ``ray start --address=HOST:PORT`` on the others); its trials are
  spread over every node's CPUs. ``out`` must then be on storage every node sees (a shared
  file system), since trials write their run folders there.

Layout of ``out`` (every path absolute)::

    out/sweep.json                 what was asked (the trial list, the budget): the manifest
    out/runs/<scenario>__<intruder>__<seed>/   a train.py run folder per trial (config.json,
                                   model.zip, checkpoint.*, metrics.json, tb/) plus
                                   curve.jsonl (one line per PPO update) and trial.json (the
                                   finished trial's result: the marker that it is done)
    out/ray_results/sweep[-N]/     Ray Tune's experiment state (Tuner.restore reads it)
    out/ray/                       the local Ray's session folders and logs
    out/summary.json, report.md, report.html, *.png   (:mod:`fence_patrol.reports.sweep`)

Re-running the same sweep continues it: finished trials (``trial.json`` present) are not run
again, a trial stopped half-way resumes from its run folder's checkpoint, and when the Tune
experiment in ``out`` holds exactly the remaining trials it is continued with
``Tuner.restore`` (else a new experiment ``sweep-N`` runs only the remaining ones).

Ctrl-C (SIGINT) keeps Tune's graceful stop (trials stopped, experiment state saved), then Ray
is shut down, the summary and report of the finished trials are written and
:class:`SweepInterrupted` (a ``KeyboardInterrupt``) is raised; Tune's warnings about the stop
are not printed. A SIGINT during Ray's start or shutdown takes effect when that returns, so
that no Ray process is left running.

Nothing goes to the home folder: Tune's storage is ``out/ray_results`` (not ``~/ray_results``)
and ``RAY_TMPDIR`` points inside ``out`` for the local Ray.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

from agents.ray_token import token_file
from agents.training.base import UpdateInfo
from analytic.errors import ParameterError
from analytic.files import write_json_atomic
from fence_patrol.experiments.scenarios import (
    INTRUDER_OBJECTIVE,
    CoupledScenario,
    Scenario,
    any_scenario,
    check_patience_rule,
    optimum_value,
    resolve_patience,
)
from fence_patrol.reports.common import SCHEMA_VERSIONS

__all__ = [
    "SUMMARY_SCHEMA_VERSION",
    "SweepInterrupted",
    "SweepSettings",
    "TrialRequest",
    "TrialSpec",
    "plan_trials",
    "run_sweep",
    "toy_trainer",
    "train_trainer",
]

#: the sweep summary's schema version (the rule: fence_patrol.reports.common.SCHEMA_VERSIONS)
SUMMARY_SCHEMA_VERSION = SCHEMA_VERSIONS["sweep"]
MANIFEST = "sweep.json"
TRIAL_RESULT = "trial.json"
CURVE = "curve.jsonl"
# Ray's Unix socket paths (<temp>/session_<date>_<pid>/sockets/plasma_store) must fit in 107
# bytes; a session folder name plus that suffix takes about 62.
_MAX_TEMP_DIR = 44


# ----------------------------------------------------------------------------- trials
@dataclass(frozen=True, order=True)
class TrialSpec:
    """One trial: train against ``intruder`` on ``scenario`` with ``seed``."""

    scenario: str
    intruder: str
    seed: int

    @property
    def name(self) -> str:
        """The run folder's name, ``<scenario>__<intruder>__<seed>``."""
        return f"{self.scenario}__{self.intruder}__{self.seed}"

    def to_config(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "intruder": self.intruder, "seed": self.seed}

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> TrialSpec:
        return cls(str(config["scenario"]), str(config["intruder"]), int(config["seed"]))


def plan_trials(scenarios: Sequence[Scenario | CoupledScenario], intruders: Sequence[str] | None,
                seeds: Sequence[int]) -> list[TrialSpec]:
    """The trial list: every scenario x intruder x seed, skipping intruders a scenario lacks.

    ``intruders=None`` uses each scenario's own intruders. An intruder given explicitly that
    no scenario has is an error (a typo would otherwise silently sweep nothing).
    """
    if not seeds:
        raise ParameterError("seeds", "seeds must hold at least one seed")
    for seed in seeds:
        if int(seed) != seed or seed < 0:
            raise ParameterError("seeds", f"seeds must be integers >= 0, got {seed!r}")
    if len(set(seeds)) != len(seeds):
        raise ParameterError("seeds", f"seeds must be distinct, got {list(seeds)}")
    if intruders is not None:
        for intruder in intruders:
            if intruder not in INTRUDER_OBJECTIVE:
                raise ParameterError("intruders", f"intruders must be among "
                                     f"{tuple(INTRUDER_OBJECTIVE)}, got {intruder!r}")
            if not any(intruder in s.intruders for s in scenarios):
                raise ParameterError("intruders", f"no chosen scenario is trained against "
                                     f"{intruder!r}")
    trials = []
    for scenario in scenarios:
        for intruder in scenario.intruders:
            if intruders is not None and intruder not in intruders:
                continue
            for seed in seeds:
                trials.append(TrialSpec(scenario.name, intruder, int(seed)))
    if not trials:
        raise ParameterError("intruders", "the chosen scenarios and intruders give no trial")
    return trials


@dataclass(frozen=True)
class TrialRequest:
    """What a trainer gets: the trial, its run folder and the budget."""

    spec: TrialSpec
    scenario: Scenario | CoupledScenario
    run_dir: Path
    total_timesteps: int | None
    resume: bool
    train_options: dict[str, Any] = field(default_factory=dict)


class UpdateLike(Protocol):
    """What the sweep reads of :class:`agents.training.base.UpdateInfo`."""

    update: int
    timesteps: int
    exact_value: float
    mean_reward: float


class ResultLike(Protocol):
    """What the sweep reads of :class:`agents.training.patrol.TrainResult`."""

    run_dir: Path
    exact_value: float
    straight_table: Any


Trainer = Callable[[TrialRequest, Callable[[Any], None]], Any]


def train_trainer(request: TrialRequest, on_update: Callable[[Any], None]) -> Any:
    """Train with the patrol PPO (:mod:`agents.training.patrol`) in ``request.run_dir``."""
    from agents.training import patrol as train_module

    scenario = request.scenario
    options: dict[str, Any] = dict(request.train_options)
    options["topology"] = scenario.topology
    fence = scenario.train_fields() if isinstance(scenario, CoupledScenario) else {
        "num_segments": scenario.num_segments, "num_robots": scenario.num_robots,
        "tau": scenario.tau, "penetration_time": scenario.penetration_time,
        "p_detect": scenario.p_detect}
    if isinstance(scenario, CoupledScenario):
        options.setdefault("algorithm", "mappo")  # a team learner; sb3-ppo needs more flags
    if request.total_timesteps is not None:
        options["total_timesteps"] = int(request.total_timesteps)
    if request.resume:
        args = train_module.Args(resume=str(request.run_dir), progress_bar=False,
                                 evaluate=False,
                                 **{k: v for k, v in options.items() if k == "total_timesteps"})
    else:
        args = train_module.Args(
            **fence, intruder=request.spec.intruder, seed=request.spec.seed,
            runs_dir=str(request.run_dir.parent),
            run_name=request.run_dir.name, progress_bar=False, evaluate=False, **options)
    return train_module.train(args, on_update=on_update)


@dataclass
class _ToyResult:
    run_dir: Path
    exact_value: float
    straight_table: list[list[float]]
    config: dict[str, Any]


def toy_trainer(request: TrialRequest, on_update: Callable[[Any], None]) -> Any:
    """A stand-in for PPO, for tests and for measuring the sweep's own overhead.

    It moves a constant straight-probability from 0.5 to 0.9 in ``total_timesteps // 1000``
    updates (at least 2), reporting the exact value of each; ``train_options={"sleep": s}``
    waits ``s`` seconds per update (work that takes no CPU).
    """
    from analytic.objectives import model_value

    if isinstance(request.scenario, CoupledScenario):
        raise ParameterError("trainer", "the toy trainer moves one section's constant p; "
                                        "coupled scenarios need the train trainer")
    s = request.scenario.section
    objective = INTRUDER_OBJECTIVE[request.spec.intruder]
    patience = request.train_options.get("patience")
    if patience is not None:
        objective = "patient"
    updates = max(2, int(request.total_timesteps or 4000) // 1000)
    sleep = float(request.train_options.get("sleep", 0.0))
    request.run_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(request.run_dir / "config.json",
                      {"args": {"trainer": "toy", **request.spec.to_config()}})
    p = 0.5
    value = 0.0
    for update in range(1, updates + 1):
        p = 0.5 + 0.4 * update / updates
        value = model_value(s, p, objective, patience=patience)
        if sleep:
            time.sleep(sleep)
        on_update(UpdateInfo(request.run_dir, update, update * 1000, value, value,
                             [[p, p]] * s.d, request.spec.intruder))
    return _ToyResult(request.run_dir, value, [[p, p]] * s.d, {"trainer": "toy"})


# ----------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class SweepSettings:
    """Everything of a sweep that is the same for all its trials."""

    out: str
    total_timesteps: int | None = None
    train_options: dict[str, Any] = field(default_factory=dict)
    trainer: str = "train"
    #: the timed intruder's patience rule (``""``: infinite; ``"16"``; ``"d"``, ``"4d"``: a
    #: multiple of each scenario's section length), :func:`scenarios.resolve_patience`
    patience: str = ""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


_TRAINERS: dict[str, Trainer] = {"train": train_trainer, "toy": toy_trainer}


def _trainer(name: str) -> Trainer:
    if name not in _TRAINERS:
        raise ParameterError("trainer", f"trainer must be one of {tuple(_TRAINERS)}, "
                             f"got {name!r}")
    return _TRAINERS[name]


_ADDRESS = re.compile(r"^(?:ray://)?(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9.-]{0,252}))"
                      r":(\d{1,5})$")


def check_ray_address(address: object) -> None:
    """``None``, ``"auto"`` or ``[ray://]HOST:PORT``; a ParameterError on ``address`` else."""
    if address is None or address == "auto":
        return
    match = _ADDRESS.match(address) if isinstance(address, str) else None
    if match is None or not 1 <= int(match.group(1)) <= 65535:
        raise ParameterError("address", f"address must be HOST:PORT (port 1-65535), "
                                        f"ray://HOST:PORT or 'auto', got {address!r}")


def check_sweep_out(out_dir: Path) -> None:
    """Refuse an ``out`` that exists and is not a sweep folder (nor an empty folder).

    A sweep folder holds :data:`MANIFEST` (written before the first trial runs); anything
    else would get Ray's files and run folders mixed into it.
    """
    if not out_dir.exists() and not out_dir.is_symlink():
        return
    if not out_dir.is_dir():
        raise ParameterError("out", f"out {str(out_dir)!r} exists and is not a folder")
    if (out_dir / MANIFEST).is_file():
        return
    if next(out_dir.iterdir(), None) is not None:
        raise ParameterError("out", f"out {str(out_dir)!r} exists and is not a sweep folder "
                                    f"(no {MANIFEST}); give a new or empty folder")


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def finished_result(run_dir: Path, settings: SweepSettings) -> dict[str, Any] | None:
    """The stored result of a finished trial with the same budget, or None.

    A ``trial.json`` of another budget (or none, or one that is not JSON: cut short) means the
    trial is not done. One of this budget is the trial's result, so every field is checked and
    its value re-scored from its table (:func:`check_trial_record`); a ParameterError on
    ``out`` names the file and the field that is wrong.
    """
    data = _stored_result(run_dir, settings)
    return None if data is None else check_trial_record(run_dir / TRIAL_RESULT, data, settings)


def _stored_result(run_dir: Path, settings: SweepSettings) -> dict[str, Any] | None:
    """``trial.json`` of a trial if it is an object made with the same budget (unchecked)."""
    data = _read_json(run_dir / TRIAL_RESULT)
    if not isinstance(data, dict):
        return None
    if data.get("total_timesteps") != settings.total_timesteps \
            or data.get("trainer") != settings.trainer \
            or data.get("patience_rule", "") != settings.patience:
        return None
    return data


#: how far a trial's stored learned_value may be from the exact value of its stored table
#: (both are computed by the same exact code; the engines' float sums differ by ~1e-15)
RESCORE_TOLERANCE = 1e-9


def _is_int(value: object, low: int = 0) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= low


def _is_number(value: object, low: float = -math.inf, high: float = math.inf) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) \
        and math.isfinite(value) and low <= value <= high


def _short_repr(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def check_trial_record(path: Path, data: dict[str, Any], settings: SweepSettings
                       ) -> dict[str, Any]:
    """A finished trial's ``trial.json`` (at ``path``), every field checked; its copy returned
    with ``learned_value`` re-scored.

    A file anyone can edit must not decide a published share: a one-section trial's value is
    recomputed, the exact value of its stored ``learned_table`` against the trial's objective,
    and the stored one must agree (:data:`RESCORE_TOLERANCE`); the trial's own name, the
    objective and the patience must be those of the folder it is in. A coupled trial stores
    one robot's table only, so its team value is checked to be a share in [0, 1], not
    recomputed.

    Raises
    ------
    ParameterError
        ``out``: the file and the field that is wrong (delete the file to run the trial again).
    """
    def bad(name: str, must: str) -> ParameterError:
        return ParameterError("out", (
            f"{path}: {name} must be {must}, got {_short_repr(data.get(name))}; the file was "
            f"edited or damaged (delete it to run the trial again)"))

    parts = path.parent.name.rsplit("__", 2)
    if len(parts) != 3:
        raise ParameterError("out", f"{path}: its folder name is not <scenario>__<intruder>"
                                    f"__<seed>")
    for name, expected in zip(("scenario", "intruder", "seed"), parts, strict=True):
        value = data.get(name)
        if str(value) != expected or (name == "seed" and not _is_int(value)) \
                or (name != "seed" and not isinstance(value, str)):
            raise bad(name, f"{expected!r} (the trial of the folder it is in)" if name != "seed"
                      else f"{expected} (the trial of the folder it is in)")
    try:
        spec = TrialSpec.from_config(data)
        scenario = any_scenario(spec.scenario)
    except (ParameterError, ValueError, KeyError):
        raise bad("scenario", "one of the sweep's scenarios") from None
    if spec.intruder not in scenario.intruders:
        raise bad("intruder", f"one of {spec.scenario}'s intruders {scenario.intruders}")
    if not isinstance(data.get("run_dir"), str):
        raise bad("run_dir", "a path")
    if not _is_int(data.get("timesteps")):
        raise bad("timesteps", "an integer >= 0")
    if not _is_number(data.get("wall_seconds"), 0.0):
        raise bad("wall_seconds", "a number >= 0")
    for name in ("node_id", "hostname"):
        if name in data and not isinstance(data[name], str):
            raise bad(name, "text")
    if "pid" in data and not _is_int(data["pid"]):
        raise bad("pid", "an integer >= 0")
    objective = trial_objective(spec.intruder, scenario, settings)
    if data.get("objective") != objective:
        raise bad("objective", f"{objective!r} (the trial's intruder and patience)")
    patience = trial_patience(spec.intruder, scenario, settings)
    if data.get("patience") != patience or isinstance(data.get("patience"), bool):
        raise bad("patience", f"{patience!r} (the sweep's patience rule)")
    table = data.get("learned_table")
    rows = None if isinstance(scenario, CoupledScenario) else scenario.section.d
    ok = isinstance(table, list) and (rows is None or len(table) == rows) and all(
        isinstance(row, list) and len(row) == 2 and all(_is_number(p, 0.0, 1.0) for p in row)
        for row in table)
    if not ok:
        raise bad("learned_table", ("rows" if rows is None else f"{rows} rows")
                  + " of 2 probabilities")
    stored = data.get("learned_value")
    if not _is_number(stored, 0.0, 1.0):
        raise bad("learned_value", "a detected share in [0, 1]")
    record = dict(data)
    if isinstance(scenario, Scenario):
        assert isinstance(table, list) and isinstance(stored, (int, float))  # checked above
        value = _rescore(scenario, table, spec.intruder, patience)
        if abs(value - float(stored)) > RESCORE_TOLERANCE:
            raise bad("learned_value", f"the exact value of its learned_table, {value!r}")
        record["learned_value"] = value
    return record


def _rescore(scenario: Scenario, table: list[list[float]], intruder: str,
             patience: int | None) -> float:
    """The exact value of a one-section trial's table against its objective."""
    import numpy as np

    from analytic.objectives import model_value

    straight = np.asarray(table, dtype=np.float64)
    if patience is not None:
        return float(model_value(scenario.section, straight, "patient", patience=patience))
    return float(model_value(scenario.section, straight, INTRUDER_OBJECTIVE[intruder]))


def trial_patience(intruder: str, scenario: Scenario | CoupledScenario,
                   settings: SweepSettings) -> int | None:
    """The patience H of the timed intruder of a scenario's trials against ``intruder`` (None:
    infinite, or not a timed trial)."""
    if not settings.patience or intruder != "full_knowledge_timed" \
            or isinstance(scenario, CoupledScenario):
        return None
    return resolve_patience(settings.patience, scenario.section.d)


def trial_objective(intruder: str, scenario: Scenario | CoupledScenario,
                    settings: SweepSettings) -> str:
    """The objective those trials are scored by: the intruder's, ``patient (H=..)`` with a
    patience."""
    patience = trial_patience(intruder, scenario, settings)
    return INTRUDER_OBJECTIVE[intruder] if patience is None else f"patient (H={patience})"


def read_curve(run_dir: Path) -> list[dict[str, Any]]:
    """The per-update points of a trial, one per ``timesteps`` (the last written wins).

    After a resume from a checkpoint the updates after it are run again; their new values
    replace the old ones. A line that is not JSON is one cut short by an interruption and is
    skipped; a JSON line that is not a point (an object with an integer ``timesteps`` >= 0 and
    an ``exact_value`` in [0, 1]) was edited: a ParameterError on ``out`` names the file and
    the line.
    """
    points: dict[int, dict[str, Any]] = {}
    path = run_dir / CURVE
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return []
    for number, line in enumerate(lines, start=1):
        try:
            point = json.loads(line)
        except ValueError:
            continue  # a line cut short by an interruption
        if not isinstance(point, dict) or not _is_int(point.get("timesteps")) \
                or not _is_number(point.get("exact_value"), 0.0, 1.0):
            raise ParameterError("out", (
                f"{path}, line {number}: a point must be an object with an integer "
                f"timesteps >= 0 and an exact_value in [0, 1], got {_short_repr(point)}"))
        points[int(point["timesteps"])] = point
    return [points[k] for k in sorted(points)]


# ----------------------------------------------------------------------------- the trainable
def _node_id() -> str:
    import ray

    if not ray.is_initialized():  # not inside Ray (asking the context would start one)
        return ""
    return str(ray.get_runtime_context().get_node_id())


def run_trial(config: dict[str, Any], settings: SweepSettings) -> dict[str, Any]:
    """Run one trial (the body of the Tune trainable; also callable without Ray).

    Reports every update to Tune when inside a Tune session, appends it to ``curve.jsonl``, and
    writes ``trial.json`` at the end. A finished trial is not run again.
    """
    spec = TrialSpec.from_config(config)
    scenario = any_scenario(spec.scenario)
    run_dir = Path(settings.out).resolve() / "runs" / spec.name
    report = _tune_report()
    done = finished_result(run_dir, settings)
    if done is not None:
        report({"timesteps": done["timesteps"], "exact_value": done["learned_value"],
                "skipped": True})
        return done
    resume = settings.trainer == "train" and _resumable(
        run_dir, trial_patience(spec.intruder, scenario, settings))
    if not resume and run_dir.exists():
        shutil.rmtree(run_dir)  # a start that left no checkpoint: start again from nothing
    last: dict[str, Any] = {}

    def on_update(info: Any) -> None:
        run_dir.mkdir(parents=True, exist_ok=True)
        point = {"update": int(info.update), "timesteps": int(info.timesteps),
                 "exact_value": float(info.exact_value),
                 "mean_reward": float(info.mean_reward)}
        with (run_dir / CURVE).open("a") as stream:
            stream.write(json.dumps(point) + "\n")
        last.update(point)
        report(point)

    options = dict(settings.train_options)
    patience = trial_patience(spec.intruder, scenario, settings)
    if patience is not None:
        options["patience"] = patience
    request = TrialRequest(spec, scenario, run_dir, settings.total_timesteps, resume, options)
    start = time.perf_counter()
    result = _trainer(settings.trainer)(request, on_update)
    value = float(result.exact_value)
    table = [list(map(float, row)) for row in result.straight_table]
    record = {
        **spec.to_config(), "run_dir": str(Path(result.run_dir).resolve()),
        "trainer": settings.trainer, "total_timesteps": settings.total_timesteps,
        "timesteps": int(last.get("timesteps", 0)), "learned_table": table,
        "learned_value": value, "objective": trial_objective(spec.intruder, scenario, settings),
        "patience": patience, "patience_rule": settings.patience,
        "wall_seconds": time.perf_counter() - start, "node_id": _node_id(),
        "hostname": os.uname().nodename, "pid": os.getpid(),
    }
    write_json_atomic(run_dir / TRIAL_RESULT, record)
    report({"timesteps": record["timesteps"], "exact_value": value, "skipped": False})
    return record


def _resumable(run_dir: Path, patience: int | None = None) -> bool:
    """Whether train.py can continue this run folder for the trial (it has a checkpoint, made
    against the trial's patience: a run trained against another intruder starts again)."""
    from agents.runs import CHECKPOINT, CONFIG
    from agents.training.marl import MARL_CHECKPOINT

    if not (((run_dir / CHECKPOINT).is_file() or (run_dir / MARL_CHECKPOINT).is_file())
            and (run_dir / CONFIG).is_file()):
        return False
    config = _read_json(run_dir / CONFIG)
    saved = config.get("args") if isinstance(config, dict) else None
    made = saved.get("patience", -1) if isinstance(saved, dict) else None
    return made == (-1 if patience is None else patience)


def _tune_report() -> Callable[[dict[str, Any]], None]:
    try:
        from ray import tune
        from ray.tune.trainable.trainable_fn_utils import _in_tune_session
    except ImportError:  # pragma: no cover - ray is a dependency
        return lambda metrics: None
    if not _in_tune_session():
        return lambda metrics: None
    return lambda metrics: tune.report(metrics)


def _tune_trainable(config: dict[str, Any], settings: dict[str, Any]) -> None:
    run_trial(config["trial"], SweepSettings(**settings))


# ----------------------------------------------------------------------------- progress
def _progress_callback(total: int, stream: Any) -> Any:
    from ray.tune import Callback

    class Progress(Callback):
        """One status line per change: trials done, running, failed, waiting."""

        def __init__(self) -> None:
            self.running: set[str] = set()
            self.done = 0
            self.failed = 0
            self.last_line = ""
            self.start = time.perf_counter()

        def _show(self) -> None:
            left = total - self.done - self.failed - len(self.running)
            line = (f"sweep: {self.done}/{total} done, {len(self.running)} running, "
                    f"{self.failed} failed, {max(left, 0)} waiting "
                    f"[{time.perf_counter() - self.start:.0f} s]")
            if line != self.last_line:
                print(line, file=stream, flush=True)
                self.last_line = line

        def on_trial_start(self, iteration: int, trials: list[Any], trial: Any,
                           **info: Any) -> None:
            self.running.add(trial.trial_id)
            self._show()

        def on_trial_complete(self, iteration: int, trials: list[Any], trial: Any,
                              **info: Any) -> None:
            self.running.discard(trial.trial_id)
            self.done += 1
            self._show()

        def on_trial_error(self, iteration: int, trials: list[Any], trial: Any,
                           **info: Any) -> None:
            self.running.discard(trial.trial_id)
            self.failed += 1
            self._show()

    return Progress()


# ----------------------------------------------------------------------------- Ray set-up
def _local_temp_dir(out: Path) -> Path:
    """``out/ray`` if short enough for Ray's socket paths, else a new ``/tmp/fpray-*``."""
    candidate = out / "ray"
    if len(str(candidate)) <= _MAX_TEMP_DIR:
        return candidate
    return Path(tempfile.mkdtemp(prefix="fpray-", dir="/tmp"))


_RAY_ENV = ("RAY_TMPDIR", "RAY_USAGE_STATS_ENABLED", "RAY_AUTH_MODE", "RAY_AUTH_TOKEN_PATH",
            "RAY_AIR_NEW_OUTPUT")


#: Tries to start a local Ray: Ray gives its raylet a fixed 30 s to register, which a
#: heavily loaded machine can miss.
LOCAL_START_TRIES = 3


@contextlib.contextmanager
def _sigint_held() -> Iterator[threading.Event]:
    """Hold SIGINT back until the block ends, then raise KeyboardInterrupt.

    For Ray's start and shutdown: a KeyboardInterrupt inside ``ray.init`` left the raylet's
    dashboard and runtime-env agents running. Only Python's default handler is replaced (in
    the main thread); an ignored SIGINT or a caller's own handler is left alone.
    """
    pending = threading.Event()
    previous = signal.getsignal(signal.SIGINT)
    if previous is not signal.default_int_handler \
            or threading.current_thread() is not threading.main_thread():
        yield pending
        return
    signal.signal(signal.SIGINT, lambda signum, frame: pending.set())
    try:
        yield pending
    except Exception as err:
        if pending.is_set():
            raise KeyboardInterrupt from err
        raise
    finally:
        signal.signal(signal.SIGINT, previous)
    if pending.is_set():
        raise KeyboardInterrupt


def _init_local(num_cpus: int | None, temp_dir: Path) -> None:
    import ray

    with _sigint_held() as interrupted:
        for attempt in range(1, LOCAL_START_TRIES + 1):
            try:
                ray.init(num_cpus=num_cpus, include_dashboard=False, _temp_dir=str(temp_dir),
                         log_to_driver=False, logging_level=logging.WARNING)
                return
            except Exception as err:  # Ray raises a bare Exception for a late raylet
                if "timed out during startup" not in str(err) or attempt == LOCAL_START_TRIES \
                        or interrupted.is_set():
                    raise
                if ray.is_initialized():
                    ray.shutdown()
                print(f"sweep: Ray did not start in time (try {attempt} of "
                      f"{LOCAL_START_TRIES}), trying again", file=sys.stderr, flush=True)


def _end_autoscaler_monitor() -> None:
    """End the local Ray's autoscaler monitor before ``ray.shutdown`` (which would wait).

    ``ray.shutdown`` sends each of the local Ray's processes SIGTERM and waits up to 1 s for
    it in turn; the monitor (nothing to scale on one machine) does not exit on SIGTERM, so
    that was a second of every sweep's end (1.04 of 1.85 s measured). It holds no state of
    the sweep; it is killed here and reaped, and ``ray.shutdown`` then finds it gone. Ray's
    node object is internal: if it is not found, nothing is done.
    """
    import ray

    node = getattr(getattr(ray, "_private", None), "worker", None)
    node = getattr(node, "_global_node", None)
    processes = getattr(node, "all_processes", None)
    if not isinstance(processes, dict):
        return
    for info in processes.get("monitor", []):
        process = getattr(info, "process", None)
        if process is not None and process.poll() is None:
            process.kill()
            with contextlib.suppress(Exception):
                process.wait(timeout=1)


@contextlib.contextmanager
def ray_session(out: Path, address: str | None = None, num_cpus: int | None = None
                ) -> Iterator[dict[str, Any]]:
    """Start (or join) Ray for a sweep, and shut it down afterwards if this call started it.

    A local Ray keeps everything inside ``out``: its session folders and logs (``_temp_dir``,
    ``RAY_TMPDIR``) and its authentication token (``RAY_AUTH_TOKEN_PATH``; by default Ray
    2.60 creates ``~/.ray/auth_token``). Yields ``{"address", "temp_dir", "local"}``. A
    ``/tmp/fpray-*`` folder made because ``out/ray`` is too long (:func:`_local_temp_dir`) is
    removed at the end, unless the session ended with an exception other than
    KeyboardInterrupt (its logs are kept then). SIGINT during Ray's start and shutdown is held
    back until they return (:func:`_sigint_held`).
    """
    import ray

    if ray.is_initialized():  # a caller's Ray (a test's cluster, a notebook): use it as is
        yield {"address": None, "temp_dir": None, "local": False}
        return
    saved = {k: os.environ.get(k) for k in _RAY_ENV}
    info: dict[str, Any] = {"address": address, "local": address is None}
    made: Path | None = None  # a folder outside ``out`` that this session made
    failed = False
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    os.environ["RAY_AIR_NEW_OUTPUT"] = "0"  # Tune's plain reporter honours verbose=0
    try:
        if address is None:
            temp_dir = _local_temp_dir(out)
            made = None if temp_dir == out / "ray" else temp_dir
            temp_dir.mkdir(parents=True, exist_ok=True)
            os.environ["RAY_TMPDIR"] = str(temp_dir)  # Ray's lock files, and its children's
            # Ray turns token authentication on by itself for a new local cluster and reads
            # the token from this file instead of creating one in the home folder.
            os.environ["RAY_AUTH_TOKEN_PATH"] = str(token_file(out))
            info["temp_dir"] = str(temp_dir)
            _init_local(num_cpus, temp_dir)
        else:
            if num_cpus is not None:
                raise ParameterError("num_cpus", "num_cpus is for a local Ray; a cluster "
                                     "has the CPUs its nodes were started with")
            info["temp_dir"] = None
            with _sigint_held():
                ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
        yield info
    except KeyboardInterrupt:
        raise  # not a failure: a folder this session made goes as well
    except BaseException:
        failed = True
        raise
    finally:
        with _sigint_held():
            if ray.is_initialized():
                if info["local"]:
                    _end_autoscaler_monitor()
                ray.shutdown()
        if made is not None and not failed:
            shutil.rmtree(made, ignore_errors=True)
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


# ----------------------------------------------------------------------------- the sweep
def manifest_trial_names(manifest: dict[str, Any]) -> list[str]:
    """The names of the trials a manifest (``sweep.json``) lists."""
    return [TrialSpec.from_config(t).name for t in manifest.get("trials", [])]


def _experiment(out: Path, remaining: list[TrialSpec], restore: bool = True
                ) -> tuple[str, bool]:
    """The Tune experiment to run the remaining trials in: (name, restore?); with
    ``restore=False`` always a new one."""
    from ray import tune

    results = out / "ray_results"
    manifest = _read_json(out / MANIFEST) or {}
    experiments = manifest.get("experiments", {})
    wanted = {t.name for t in remaining}
    allowed = set(manifest_trial_names(manifest))
    for name, trials in experiments.items() if restore else ():
        # Restorable: it holds every remaining trial and nothing outside this sweep (its
        # finished trials are not run again; the trainable skips any it finds done).
        if wanted <= set(trials) <= allowed and tune.Tuner.can_restore(str(results / name)):
            return name, True
    index = 1
    while f"sweep-{index}" in experiments or (results / f"sweep-{index}").exists():
        index += 1
    return ("sweep" if index == 1 and not (results / "sweep").exists() else f"sweep-{index}",
            False)


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped the sweep; what it finished is kept and the same call continues it."""


def run_sweep(scenarios: Sequence[Scenario | CoupledScenario], intruders: Sequence[str] | None,
              seeds: Sequence[int], out: str | os.PathLike[str], *,
              total_timesteps: int | None = None, address: str | None = None,
              num_cpus: int | None = None, trainer: str = "train",
              train_options: dict[str, Any] | None = None, progress: bool = True,
              report: bool = True, patience: str = "") -> dict[str, Any]:
    """Run (or continue) a sweep and write its summary and report.

    Parameters
    ----------
    scenarios : sequence of Scenario
        From :mod:`fence_patrol.experiments.scenarios`.
    intruders : sequence of str, optional
        Train against these (default: each scenario's own intruders).
    seeds : sequence of int
    out : path
        The sweep folder (created; see the module docstring for its layout).
    total_timesteps : int, optional
        Robot-steps per trial (default: train.py's default budget).
    address : str, optional
        Join this Ray cluster; default: start a local Ray.
    num_cpus : int, optional
        CPUs of the local Ray (default: all of the machine); trials use 1 each.
    trainer : {"train", "toy"}
        ``train``: PPO (train.py); ``toy``: :func:`toy_trainer` (tests, overhead benchmark).
    train_options : dict, optional
        Extra train.Args fields for every trial (e.g. ``{"num_fences": 8}``).
    progress : bool
        Print a status line to stderr whenever trials start or finish.
    report : bool
        Write ``summary.json``, ``report.md``, ``report.html`` and the figures.
    patience : str
        The timed intruder's patience for the ``full_knowledge_timed`` trials: ``""``
        (infinite, the ``strong`` objective), an integer H, or a multiple of each scenario's
        section length (``"d"``, ``"4d"``); its trials train with ``patience=H`` and are scored
        against ``patient`` at H and the best policy found for that H
        (:func:`scenarios.patient_reference_values`).

    Returns
    -------
    dict
        The summary (:func:`build_summary`), also written to ``out/summary.json``.

    Raises
    ------
    SweepInterrupted
        On Ctrl-C (SIGINT), after Tune saved its state, Ray was shut down and the summary and
        report of the finished trials were written (none when Ray was still starting).
    """
    if total_timesteps is not None and (int(total_timesteps) != total_timesteps
                                        or total_timesteps < 1):
        raise ParameterError("total_timesteps", f"total_timesteps must be an integer >= 1, "
                             f"got {total_timesteps!r}")
    if num_cpus is not None and (int(num_cpus) != num_cpus or num_cpus < 1):
        raise ParameterError("num_cpus", f"num_cpus must be an integer >= 1, got {num_cpus!r}")
    _trainer(trainer)
    trials = plan_trials(scenarios, intruders, seeds)
    patience = check_patience_rule(patience)
    if patience and not any(t.intruder == "full_knowledge_timed" for t in trials):
        raise ParameterError("patience", f"patience={patience!r} is the timed intruder's; no "
                                         f"trial is trained against full_knowledge_timed")
    if patience and "patience" in (train_options or {}):
        raise ParameterError("patience", "give the patience once: --patience or "
                                         "--train-option patience=H, not both")
    out_dir = Path(out).resolve()
    check_ray_address(address)  # before anything is created or Ray started
    check_sweep_out(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    # matplotlib (the report) keeps its font cache in ~/.cache unless told otherwise
    os.environ.setdefault("MPLCONFIGDIR", str(out_dir / ".matplotlib"))
    settings = SweepSettings(out=str(out_dir), total_timesteps=total_timesteps,
                             train_options=dict(train_options or {}), trainer=trainer,
                             patience=patience)
    manifest = _read_json(out_dir / MANIFEST) or {}
    if not (out_dir / MANIFEST).is_file():  # marks the folder as a sweep's before Ray starts
        write_json_atomic(out_dir / MANIFEST, {"schema_version": 1,
                                               "settings": settings.to_json(),
                                               "trials": [t.to_config() for t in trials],
                                               "experiments": {}, "ray": None})
    remaining = [t for t in trials
                 if finished_result(out_dir / "runs" / t.name, settings) is None]
    wall = 0.0
    errors: dict[str, str] = {}
    interrupted = False
    if remaining:
        start = time.perf_counter()
        try:
            with ray_session(out_dir, address, num_cpus) as info:
                name, restore = _experiment(out_dir, remaining)
                experiments = dict(manifest.get("experiments", {}))
                experiments[name] = [t.name for t in remaining]
                manifest = {"schema_version": 1, "settings": settings.to_json(),
                            "trials": [t.to_config() for t in trials],
                            "experiments": experiments, "ray": info}
                write_json_atomic(out_dir / MANIFEST, manifest)
                tuner = _tuner(out_dir, name, restore, remaining, settings, progress)
                if tuner is None:  # Tune's saved state did not load: a new experiment
                    name, _ = _experiment(out_dir, remaining, restore=False)
                    experiments[name] = [t.name for t in remaining]
                    manifest["experiments"] = experiments
                    write_json_atomic(out_dir / MANIFEST, manifest)
                    tuner = _tuner(out_dir, name, False, remaining, settings, progress)
                    assert tuner is not None  # only a restore can fail to load
                errors, interrupted = _fit(tuner)
        except KeyboardInterrupt:  # Ctrl-C (Ray's start, Tune's run or Ray's shutdown)
            raise _interrupted(out_dir, trials, settings) from None
        wall = time.perf_counter() - start
    if interrupted:
        # The finished trials' files are written; the summary and report are the
        # continuing command's, so that Ctrl-C ends within about a second (issue 37)
        raise _interrupted(out_dir, trials, settings)
    summary = build_summary(out_dir, trials, settings, errors=errors, wall_seconds=wall)
    write_json_atomic(out_dir / "summary.json", summary, allow_nan=False)
    if report:
        from fence_patrol.reports.sweep import write_report

        write_report(out_dir, summary)
    return summary


def _interrupted(out: Path, trials: Sequence[TrialSpec], settings: SweepSettings
                 ) -> SweepInterrupted:
    # counted by their trial.json of this budget, checked when the sweep goes on (fast)
    done = sum(_stored_result(out / "runs" / t.name, settings) is not None for t in trials)
    return SweepInterrupted(f"{done} of {len(trials)} trials finished; the same command "
                            f"continues the sweep in {out}")


def _tuner(out: Path, name: str, restore: bool, remaining: list[TrialSpec],
           settings: SweepSettings, progress: bool) -> Any:
    """The Tune experiment ``name``: restored (None if its saved state does not load), or new.

    A sweep stopped by Ctrl-C may have been stopped while Tune wrote its state; nothing is
    lost with it (finished trials have their ``trial.json``, the others their checkpoints).
    """
    from ray import tune

    trainable = tune.with_resources(
        tune.with_parameters(_tune_trainable, settings=settings.to_json()), {"cpu": 1})
    callbacks = [_progress_callback(len(remaining), sys.stderr)] if progress else []
    results_dir = out / "ray_results"
    if restore:
        # Tune keeps the callbacks of the first run in its saved state only partly; progress
        # after a restore comes from the trials' own lines.
        try:
            return tune.Tuner.restore(str(results_dir / name), trainable,
                                      resume_unfinished=True, resume_errored=True)
        except Exception:  # any damage of Tune's own files: a new experiment
            return None
    space = {"trial": tune.grid_search([t.to_config() for t in remaining])}
    return tune.Tuner(
        trainable, param_space=space,
        tune_config=tune.TuneConfig(num_samples=1, trial_dirname_creator=_dirname),
        run_config=tune.RunConfig(name=name, storage_path=str(results_dir), verbose=0,
                                  callbacks=callbacks,
                                  failure_config=tune.FailureConfig(max_failures=0)))


def _fit(tuner: Any) -> tuple[dict[str, str], bool]:
    """Run the Tune experiment; return ``{trial name: error}`` of the failed trials and
    whether Ctrl-C stopped it."""
    with _tune_sigint() as interrupted:
        grid = tuner.fit()
    errors: dict[str, str] = {}
    for index in range(len(grid)):
        result = grid[index]
        if result.error is not None:
            spec = TrialSpec.from_config((result.config or {})["trial"])
            errors[spec.name] = f"{type(result.error).__name__}: {result.error}"
    return errors, interrupted.is_set()


class _QuietAfter(logging.Filter):
    """Drops Ray Tune's and Ray Train's warnings and errors once ``event`` is set."""

    def __init__(self, event: threading.Event) -> None:
        super().__init__()
        self.event = event

    def filter(self, record: logging.LogRecord) -> bool:
        return not (self.event.is_set() and record.levelno < logging.CRITICAL
                    and record.name.startswith(("ray.tune.", "ray.train.")))


#: seconds Tune's graceful stop may take after Ctrl-C before the sweep stops at once (it
#: takes about 0.1 s on a quiet machine; 2.5 s were measured under a load of 10 on 2 cores)
GRACEFUL_STOP_SECONDS = 0.5


@contextlib.contextmanager
def _tune_sigint() -> Iterator[threading.Event]:
    """Ctrl-C during ``Tuner.fit``: Tune's graceful stop for a moment, then a stop at once.

    Tune's own SIGINT handler is turned off (``TUNE_DISABLE_SIGINT_HANDLER``, read when
    ``fit`` starts); ours sets the event yielded and calls the handler Tune always installs
    for SIGUSR1, which stops the trials and saves the experiment state as its SIGINT handler
    does. If ``fit`` has not returned :data:`GRACEFUL_STOP_SECONDS` later (or on a second
    SIGINT, or one before Tune's loop), KeyboardInterrupt is raised in the main thread: Ray's
    shutdown then ends the trials, and nothing of the sweep is lost (finished trials have
    their ``trial.json``, a restore that fails starts a new experiment). Tune's warnings about
    the stop (several lines) are dropped from Ray's log handlers.
    """
    interrupted = threading.Event()
    if not hasattr(signal, "SIGUSR1") \
            or threading.current_thread() is not threading.main_thread() \
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield interrupted  # Tune's own handling (it installs no handler off the main thread)
        return
    usr1_before = signal.getsignal(signal.SIGUSR1)
    ended = threading.Event()  # fit has returned (or raised): no forced stop any more

    def force() -> None:
        """After the grace period: a second SIGINT to this process, unless ``fit`` returned
        (a real signal, which also wakes a main thread blocked in a system call)."""
        if not ended.wait(GRACEFUL_STOP_SECONDS):
            os.kill(os.getpid(), signal.SIGINT)

    def on_sigint(signum: int, frame: Any) -> None:
        if ended.is_set():  # the stop is under way already; the block is ending
            return
        tune_stop = signal.getsignal(signal.SIGUSR1)
        first = not interrupted.is_set()
        interrupted.set()
        if first and callable(tune_stop) and tune_stop is not usr1_before:
            threading.Thread(target=force, name="sweep-stop", daemon=True).start()
            tune_stop(signum, frame)
        else:
            raise KeyboardInterrupt

    quiet = _QuietAfter(interrupted)
    handlers = [h for n in ("ray", "ray.tune", "ray.train", "")
                for h in logging.getLogger(n).handlers]
    saved = os.environ.get("TUNE_DISABLE_SIGINT_HANDLER")
    os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"
    signal.signal(signal.SIGINT, on_sigint)
    for handler in handlers:
        handler.addFilter(quiet)
    try:
        yield interrupted
    finally:
        ended.set()
        signal.signal(signal.SIGINT, signal.default_int_handler)
        if usr1_before is not None:
            signal.signal(signal.SIGUSR1, usr1_before)
        for handler in handlers:
            handler.removeFilter(quiet)
        if saved is None:
            os.environ.pop("TUNE_DISABLE_SIGINT_HANDLER", None)
        else:
            os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = saved


def _dirname(trial: Any) -> str:
    return TrialSpec.from_config(trial.config["trial"]).name + f"__{trial.trial_id}"


# ----------------------------------------------------------------------------- summary
#: Thresholds of the performance profiles (share of the optimum).
PROFILE_THRESHOLDS: tuple[float, ...] = tuple(round(0.5 + 0.01 * i, 2) for i in range(56))


def _finite_or_none(value: float) -> float | None:
    return value if value == value and abs(value) != float("inf") else None


def build_summary(out: Path, trials: Sequence[TrialSpec], settings: SweepSettings, *,
                  errors: dict[str, str] | None = None, wall_seconds: float = 0.0,
                  confidence: float = 0.95, resamples: int = 2000, seed: int = 0
                  ) -> dict[str, Any]:
    """The sweep's ``summary.json`` (schema in docs/sweeps.md), from the trials' run folders.

    Every statistic is over the *finished* runs of a scenario x intruder; a trial that failed
    or never ran is listed in ``runs`` with its status and no values.
    """
    import numpy as np
    import ray

    from agents.evaluation import CoordinationValue
    from fence_patrol.experiments import stats
    from fence_patrol.experiments.scenarios import (
        PAPER_POLICIES,
        best_paper_baseline,
        coupled_reference_values,
        patient_reference_values,
        reference_values,
    )

    def optimum_of(scenario: Any, intruder: str) -> float:
        if isinstance(scenario, CoupledScenario):  # the best independent per-robot optimum
            value = coupled_reference_values(scenario)["independent"][
                INTRUDER_OBJECTIVE[intruder]]
            return float(value) if value is not None else math.nan
        patience = trial_patience(intruder, scenario, settings)
        if patience is not None:
            return float(patient_reference_values(scenario, patience)["optimized"])
        return optimum_value(scenario, intruder)

    errors = errors or {}
    runs: list[dict[str, Any]] = []
    for spec in trials:
        scenario = any_scenario(spec.scenario)
        run_dir = out / "runs" / spec.name
        done = finished_result(run_dir, settings)
        record: dict[str, Any] = {
            "scenario": spec.scenario, "intruder": spec.intruder, "seed": spec.seed,
            "run_dir": str(run_dir),
            "section": None if isinstance(scenario, CoupledScenario) else scenario.section_dict(),
            "objective": trial_objective(spec.intruder, scenario, settings),
            "patience": trial_patience(spec.intruder, scenario, settings),
            "optimum_value": optimum_of(scenario, spec.intruder),
        }
        if done is None:
            record.update(status="error" if spec.name in errors else "missing",
                          error=errors.get(spec.name), learned_table=None,
                          learned_value=None, share=None, curve=[])
        else:
            optimum = record["optimum_value"]
            share = done["learned_value"] / optimum if optimum > 0 else None
            record.update(status="finished", learned_table=done["learned_table"],
                          learned_value=done["learned_value"], share=share,
                          timesteps=done["timesteps"], wall_seconds=done["wall_seconds"],
                          node_id=done.get("node_id", ""), hostname=done.get("hostname", ""),
                          curve=[[p["timesteps"], p["exact_value"]] for p in read_curve(run_dir)])
        runs.append(record)

    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for record in runs:
        groups.setdefault((record["scenario"], record["intruder"]), []).append(record)
    aggregate: list[dict[str, Any]] = []
    by_intruder: dict[str, list[tuple[list[float], float]]] = {}
    for (name, intruder), records in groups.items():
        scenario = any_scenario(name)
        finished = [r for r in records if r["status"] == "finished"]
        objective = INTRUDER_OBJECTIVE[intruder]
        optimum = optimum_of(scenario, intruder)
        coupled = scenario if isinstance(scenario, CoupledScenario) else None
        patience = trial_patience(intruder, scenario, settings)
        refs: dict[str, Any]
        if coupled is not None:  # baseline: the best of equal sections and shared-draw optimum
            refs = coupled_reference_values(coupled)
            candidates: list[tuple[str, float]] = []
            for policy in ("sections", "coordinated"):
                value = refs[policy][objective]
                if value is not None:
                    candidates.append((policy, float(value)))
            base_name, base_value = max(candidates, key=lambda pv: pv[1])
        elif patience is not None:  # every reference at the trials' patience
            assert isinstance(scenario, Scenario)
            patient = patient_reference_values(scenario, patience)
            base_name, base_value = max(((p, float(patient[p])) for p in PAPER_POLICIES),
                                        key=lambda pv: pv[1])
            objective = trial_objective(intruder, scenario, settings)
            refs = {p: {objective: v} for p, v in patient.items()}
        else:
            assert isinstance(scenario, Scenario)
            base_name, base_value = best_paper_baseline(scenario, intruder)
            refs = reference_values(scenario)
        entry: dict[str, Any] = {
            "scenario": name, "intruder": intruder, "objective": objective,
            "patience": patience,
            "n": len(finished), "runs": len(records), "optimum_value": optimum,
            "best_baseline": base_name, "best_baseline_value": base_value,
            "best_baseline_share": base_value / optimum if optimum > 0 else None,
            "reference": {p: refs[p][objective] for p in refs},
        }
        if finished:
            shares = [float(r["share"]) for r in finished]
            values = [float(r["learned_value"]) for r in finished]
            share_stats = stats.aggregate([shares], confidence=confidence,
                                          resamples=resamples, seed=seed)
            value_stats = stats.aggregate([values], confidence=confidence,
                                          resamples=resamples, seed=seed)
            poi = stats.probability_of_improvement([values], [base_value])
            poi_low, poi_high = stats.poi_interval([values], [base_value],
                                                   confidence=confidence,
                                                   resamples=resamples, seed=seed)
            entry.update(share_stats.to_json())
            entry["value"] = value_stats.to_json()
            entry["prob_improvement"] = poi
            entry["prob_improvement_ci"] = [poi_low, poi_high]
            entry["meets_95"] = share_stats.median >= 0.95
            gap = optimum - base_value
            entry["optimum_beats_baseline_by_1pct"] = bool(optimum > 1.01 * base_value)
            entry["beats_baseline"] = bool(np.median(values) > base_value + stats.EQUAL_TOLERANCE)
            entry["gap_closed"] = (float(np.median(values)) - base_value) / gap \
                if gap > stats.EQUAL_TOLERANCE else None
            if coupled is not None:
                entry["model"] = coupled.model_dict()
                entry["coordination"] = CoordinationValue(
                    objective, optimum, refs["joint"][objective],
                    float(np.median(values))).to_json()
            by_intruder.setdefault(intruder, []).append((shares, base_value / optimum))
        else:
            entry.update(mean=None, median=None, iqm=None, ci_low=None, ci_high=None)
        aggregate.append(entry)

    overall: list[dict[str, Any]] = []
    for intruder, tasks in by_intruder.items():
        strata = [s for s, _ in tasks]
        agg = stats.aggregate(strata, confidence=confidence, resamples=resamples, seed=seed)
        low, high = stats.poi_interval(strata, [b for _, b in tasks], confidence=confidence,
                                       resamples=resamples, seed=seed)
        pooled = np.concatenate([np.asarray(s) for s in strata])
        overall.append({
            "intruder": intruder, "tasks": len(tasks), **agg.to_json(),
            "prob_improvement": stats.probability_of_improvement(strata, [b for _, b in tasks]),
            "prob_improvement_ci": [low, high],
            "profile": {"thresholds": list(PROFILE_THRESHOLDS),
                        "fraction": stats.performance_profile(pooled, PROFILE_THRESHOLDS
                                                              ).tolist()},
        })
    return {
        "schema_version": SUMMARY_SCHEMA_VERSION,
        "engine": {"name": "ray", "version": ray.__version__},
        "settings": settings.to_json(),
        "statistics": {"confidence": confidence, "resamples": resamples, "seed": seed,
                       "interval": "stratified bootstrap, percentile, of the IQM of the share"},
        "wall_seconds": wall_seconds,
        "runs": runs, "aggregate": aggregate, "overall": overall,
    }
