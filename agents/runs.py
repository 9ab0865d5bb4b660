"""Run folders of every trainer: their layout, their lifecycle, validation and checkpoints.

A run folder holds only data: JSON files and ``.safetensors`` tensors, nothing that runs code
when read (no pickles, no Stable-Baselines3 zip archives)::

    <runs_dir>/<name>/
        config.json               every setting of the run (args) as resolved, the env name,
                                  the section, the automatic choices, the discounting, and the
                                  trainer's own record (ppo / lock_in / marl and model)
        model.safetensors         the final shared policy (sb3-ppo, aggregated-ppo)
        checkpoint.safetensors    its latest checkpoint: policy, optimizer moments, step count,
                                  training curve (one file, so a kill cannot leave two halves)
        actor.safetensors         the final team actor and critic (ippo, mappo)
        critic.safetensors
        marl_checkpoint.safetensors   their latest checkpoint: networks, Adam moments,
                                  iterations, training curve
        metrics.json              config, training (curve, steps, wall time, final exact
                                  values), evaluation (team_scores, team_evaluation for a team)
        tb/                       TensorBoard logs
        report.md, report.html, eval_*.png   the evaluation report
        .writer.lock              the writer lock (:data:`LOCK`)

One lifecycle writes it, whatever the trainer (:class:`RunLifecycle`): the folder is created
and locked (or a resumed one locked and cleaned), the resolved config written, checkpoints
written while training (every ``checkpoint_every`` robot-steps or seconds, and on Ctrl-C or a
failure once something was learned), the final networks, checkpoint and ``metrics.json``
committed in one all-or-nothing update that removes the old report, and the folder handed
over to the evaluation. A start that fails before anything was saved leaves no folder.

Guarantees, each shown by ``tests/test_runs.py``, ``tests/test_train.py`` or
``tests/test_run_lifecycle.py``:

* a new run gets a new folder, created with an exclusive ``mkdir``; a generated name carries the
  time, the process id and a random suffix, and ``--run-name`` names that already exist, or that
  would leave the runs folder, are refused;
* every file read back (config, metrics, checkpoint, weights) is checked: empty, truncated, of
  the wrong type or for another fence is a one-line :class:`~analytic.errors.ParameterError`
  naming the file;
* temporary files left in the folder by a killed writer are removed on the next start;
* one writer at a time: ``train.py`` (new run or ``--resume``, every trainer) and ``fence-patrol
  evaluate`` hold an exclusive ``flock`` on the folder's :data:`LOCK` file for as long as they
  run, and a second writer is refused at once with one line naming the holder
  (:func:`lock_run_dir`);
* every update of the folder is all-or-nothing: the files of one update are staged and
  committed in one step (:func:`analytic.files.folder_update`), and the next writer finishes a
  commit that a crash interrupted, but only a journal this project could have written
  (renames of its temporaries onto their own targets, removals of temporaries and of the old
  report): a hand-made one naming the checkpoint or config is refused and nothing changes;
* ``train.py --resume RUN --dry-run`` writes nothing at all (:func:`check_run_dir`: the lock
  is tested read-only, an interrupted update checked, not finished, temporaries left);
* a temporary whose name holds a process id no system gives (0, above 2**22, overflowing) is
  not this project's and is left alone;
* a checkpoint or policy holding NaN, infinity or a negative Adam second moment is never
  written (:class:`DivergenceError`): the last good checkpoint stays;
* nothing is written through a symbolic link: a run folder holding one is refused, and so
  is a folder with more entries than the link scan looks at (a limit reached is a refusal).

``tests/test_defects_run_folders.py`` shows the journal, dry-run, scan-limit, format and pid
guarantees (issue 37).
"""

from __future__ import annotations

import json
import math
import os
import re
import secrets
import shutil
import socket
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agents.learned import (
    DivergenceError,
    check_finite_tensors,
    check_network_fits,
    check_section_metadata,
    check_state_dict,
    network_parameters,
    read_architecture,
    read_safetensors,
    safetensors_bytes,
    section_metadata,
)
from agents.training.base import TrainingInterrupted, fence_of
from analytic.errors import ParameterError
from analytic.files import (
    FileLimitError,
    check_interrupted_update,
    finish_interrupted_update,
    folder_update,
    links_in,
    loads_json_bounded,
    read_bytes_bounded,
    remove_stale_temporaries,
    write_bytes_atomic,
    write_json_atomic,
)
from analytic.model import SectionModel

if TYPE_CHECKING:
    import torch as th
    from stable_baselines3.common.policies import ActorCriticPolicy

__all__ = [
    "ACTOR",
    "CHECKPOINT",
    "CHECKPOINT_FORMAT",
    "CONFIG",
    "CRITIC",
    "LEGACY_FILES",
    "LOCK",
    "MARL_CHECKPOINT",
    "METRICS",
    "MODEL",
    "REPORT_FILES",
    "TEAM_ALGORITHMS",
    "TENSORBOARD",
    "Checkpoint",
    "CheckpointSchedule",
    "DivergenceError",
    "RunLifecycle",
    "apply_checkpoint",
    "check_finite_tensors",
    "check_history",
    "check_network_fits",
    "check_no_links",
    "check_run_dir",
    "check_run_name",
    "check_runs_dir",
    "clean_run_dir",
    "create_run_dir",
    "env_name",
    "json_safe",
    "load_checkpoint",
    "lock_run_dir",
    "network_parameters",
    "read_config",
    "read_json_object",
    "read_metrics",
    "refuse_legacy_files",
    "release_run_locks",
    "run_config",
    "run_kind",
    "run_metrics",
    "save_checkpoint",
    "unlock_run_dir",
    "write_json",
]

CONFIG = "config.json"
MODEL = "model.safetensors"
CHECKPOINT = "checkpoint.safetensors"
METRICS = "metrics.json"
TENSORBOARD = "tb"
#: the team trainers' (ippo, mappo) final networks and their checkpoint
ACTOR = "actor.safetensors"
CRITIC = "critic.safetensors"
MARL_CHECKPOINT = "marl_checkpoint.safetensors"
#: files of the evaluation report (``fence-patrol evaluate`` refuses to replace them silently)
REPORT_FILES = ("report.md", "report.html")
#: Stable-Baselines3 archives that older versions wrote; never opened
LEGACY_FILES = ("model.zip", "checkpoint.zip")
#: the ``format`` metadata entry of a checkpoint file
CHECKPOINT_FORMAT = "fence-patrol-checkpoint/1"
#: the lock file of a run folder's writer (holds the holder's pid, host and command)
LOCK = ".writer.lock"
#: largest JSON file read back (ours are kilobytes to a few megabytes: a metrics.json of a
#: 10**8-step run with a point every 2,048 steps is about 20 MB)
MAX_JSON_BYTES = 64 << 20
_NAME_OK = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.=+-]*$")


# ----------------------------------------------------------------------------- JSON
def json_safe(obj: Any) -> Any:
    """``obj`` with every NaN or infinity replaced by ``None`` (JSON has no NaN)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalars
        return json_safe(obj.item())
    return obj


def write_json(path: str | Path, data: Any) -> Path:
    """Write strict JSON (NaN -> null) atomically, with an fsync of the file and its folder."""
    return write_json_atomic(path, json_safe(data), indent=2, allow_nan=False)


def read_json_object(path: str | Path, parameter: str) -> dict[str, Any]:
    """Read a JSON file that must hold an object; one-line :class:`ParameterError` otherwise."""
    file = Path(path)
    if file.is_symlink():
        raise ParameterError(parameter, f"{file}: a symbolic link (a run folder's files are "
                                        f"never read or written through links)")
    if not file.is_file():
        raise ParameterError(parameter, f"{file}: no such file")
    size = file.stat().st_size
    if size == 0:
        raise ParameterError(parameter, f"{file}: empty file")
    if size > MAX_JSON_BYTES:
        raise ParameterError(parameter, f"{file}: {size} bytes, more than the {MAX_JSON_BYTES} "
                                        f"a run folder's JSON file may have")
    try:
        data = loads_json_bounded(read_bytes_bounded(file, MAX_JSON_BYTES))
    except FileLimitError as err:
        raise ParameterError(parameter, f"{file}: {err}") from None
    except (UnicodeDecodeError, ValueError) as err:
        raise ParameterError(parameter, f"{file}: not valid JSON (truncated or damaged: "
                                        f"{str(err).splitlines()[0]})") from None
    except RecursionError:
        raise ParameterError(parameter, f"{file}: nested too deeply") from None
    except OSError as err:
        raise ParameterError(parameter, f"{file}: cannot be read ({err.strerror})") from None
    if not isinstance(data, dict):
        raise ParameterError(parameter, f"{file}: must hold a JSON object, got "
                                        f"{type(data).__name__}")
    return data


def read_config(run_dir: str | Path, parameter: str = "run_dir") -> dict[str, Any]:
    """``config.json`` of a run folder: an object with ``args`` and ``section`` objects.

    The values inside ``args`` are checked by whoever turns them into settings
    (``train.Args``); this checks the shape and that ``section`` describes a valid section.
    """
    folder = Path(run_dir)
    if not folder.is_dir():
        raise ParameterError(parameter, f"{folder}: not a folder (a run folder written by "
                                        f"train.py is expected)")
    check_no_links(folder, parameter)
    config = read_json_object(folder / CONFIG, parameter)
    for key in ("args", "section"):
        if not isinstance(config.get(key), dict):
            raise ParameterError(parameter, f"{folder / CONFIG}: {key!r} must be a JSON "
                                            f"object, got {type(config.get(key)).__name__}")
    try:
        SectionModel(**config["section"])
    except (TypeError, ValueError) as err:
        raise ParameterError(parameter, f"{folder / CONFIG}: bad section "
                                        f"({str(err).splitlines()[0]})") from None
    _check_run_settings(config["args"], folder / CONFIG, parameter)
    return config


#: settings every reader of a run folder uses, with their JSON types (others are train.py's)
_RUN_SETTINGS: dict[str, tuple[type, ...]] = {
    "num_segments": (int,), "num_robots": (int,), "tau": (int,), "penetration_time": (int,),
    "p_detect": (int, float), "intruder": (str,), "reward_mode": (str,),
    "attack_rate": (int, float), "seed": (int,), "mc_fences": (int,), "mc_steps": (int,),
}
#: optional settings (older run folders lack them) and their types
_OPTIONAL_SETTINGS: dict[str, tuple[type, ...]] = {
    "topology": (str,), "intruder_scope": (str,), "optimize_restarts": (int,),
    "optimize_iterations": (int,), "hidden_size": (int,), "num_layers": (int,),
}
#: Monte Carlo robot-steps per estimate a run's settings may ask for (train.py's cap)
MAX_MONTE_CARLO_STEPS = 10**9


def _check_run_settings(args: Mapping[str, Any], where: Path, parameter: str) -> None:
    """The settings readers use are present, of the right type, and bounded."""
    for name, kinds in (*_RUN_SETTINGS.items(), *_OPTIONAL_SETTINGS.items()):
        if name not in args:
            if name in _RUN_SETTINGS:
                raise ParameterError(parameter, f"{where}: the setting {name!r} is missing")
            continue
        value = args[name]
        if isinstance(value, bool) or not isinstance(value, kinds) \
                or (isinstance(value, float) and not math.isfinite(value)):
            raise ParameterError(parameter, f"{where}: {name} must be "
                                            f"{' or '.join(k.__name__ for k in kinds)}, got "
                                            f"{_short(value)}")
    from agents.exact import INTRUDERS
    from fence_env.engine import REWARD_MODES

    for name, known in (("intruder", INTRUDERS), ("reward_mode", REWARD_MODES)):
        if args[name] not in known:  # a name no reader knows (an edited config)
            raise ParameterError(parameter, f"{where}: {name} must be one of {known}, got "
                                            f"{_short(args[name])}")
    mc_fences, mc_steps = args["mc_fences"], args["mc_steps"]
    if mc_fences < 1 or mc_steps < 1 or mc_fences * mc_steps > MAX_MONTE_CARLO_STEPS:
        raise ParameterError(parameter, f"{where}: mc_fences x mc_steps = {mc_fences} x "
                                        f"{mc_steps}; each must be >= 1 and the product at "
                                        f"most {MAX_MONTE_CARLO_STEPS}")


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _check_number(value: object, allow_null: bool = True) -> bool:
    if value is None:
        return allow_null
    return isinstance(value, int | float) and not isinstance(value, bool) \
        and math.isfinite(value)


def check_history(history: object, where: str, parameter: str) -> list[dict[str, Any]]:
    """A training curve: a list of objects with a numeric ``timesteps`` and numbers (or null)."""
    if not isinstance(history, list):
        raise ParameterError(parameter, f"{where}: the training history must be a list, got "
                                        f"{type(history).__name__}")
    for index, point in enumerate(history):
        if not isinstance(point, dict) or not _check_number(point.get("timesteps"), False):
            raise ParameterError(parameter, f"{where}: history[{index}] must be an object with "
                                            f"a numeric 'timesteps', got {_short(point)}")
        for key, value in point.items():
            if not _check_number(value):
                raise ParameterError(parameter, f"{where}: history[{index}][{key!r}] must be "
                                                f"a number, got {_short(value)}")
    return history


def _check_metrics(metrics: dict[str, Any], where: str, parameter: str) -> None:
    training = metrics.get("training")
    if training is not None:
        if not isinstance(training, dict):
            raise ParameterError(parameter, f"{where}: 'training' must be an object, got "
                                            f"{type(training).__name__}")
        for key in ("timesteps", "resumed_from", "updates", "wall_seconds_this_session",
                    "num_envs"):
            if key in training and not _check_number(training[key]):
                raise ParameterError(parameter, f"{where}: training.{key} must be a number, "
                                                f"got {_short(training[key])}")
        if "history" in training:
            check_history(training["history"], where, parameter)
    evaluation = metrics.get("evaluation")
    if evaluation is None:
        return
    if not isinstance(evaluation, dict):
        raise ParameterError(parameter, f"{where}: 'evaluation' must be an object, got "
                                        f"{type(evaluation).__name__}")
    cache = evaluation.get("baseline_cache")
    if cache is None or cache == {}:
        return
    bad = f"{where}: evaluation.baseline_cache is damaged"
    if not isinstance(cache, dict) or not isinstance(cache.get("key"), dict) \
            or not isinstance(cache.get("tables"), dict):
        raise ParameterError(parameter, f"{bad} (needs 'key' and 'tables' objects)")
    section = cache["key"].get("section")
    d = section.get("d") if isinstance(section, dict) else None
    if not isinstance(d, int) or isinstance(d, bool) or d < 1:
        raise ParameterError(parameter, f"{bad} (its key has no section length d)")
    for name, table in cache["tables"].items():
        ok = isinstance(table, list) and len(table) == d and all(
            isinstance(row, list) and len(row) == 2
            and all(_check_number(p, False) and 0.0 <= p <= 1.0 for p in row) for row in table)
        if not ok:
            raise ParameterError(parameter, f"{bad} (table {name!r} must be {d} rows of 2 "
                                            f"probabilities)")


def read_metrics(run_dir: str | Path, parameter: str = "run_dir") -> dict[str, Any] | None:
    """``metrics.json`` of a run folder (an object) or ``None`` when there is none yet."""
    path = Path(run_dir) / METRICS
    if not os.path.lexists(path):
        return None
    metrics = read_json_object(path, parameter)
    _check_metrics(metrics, str(path), parameter)
    return metrics


#: the trainers whose run folders hold a team's networks (``actor.safetensors``), not one
#: shared section policy (``model.safetensors``)
TEAM_ALGORITHMS = ("ippo", "mappo")


def run_kind(config: Mapping[str, Any]) -> str:
    """What ``fence-patrol evaluate`` measures in a run folder of ``config`` (its checked
    ``config.json``, :func:`read_config`).

    ``"section"``: one shared policy (``sb3-ppo`` or ``aggregated-ppo``) on the paper's layout
    (equal sections, in-segment detection), measured on one section against the sweep,
    FindP, OpP and the optimised policy, with Monte Carlo checks. ``"team"``: an ``ippo`` or
    ``mappo`` run on any fence, or a shared policy on a coupled fence (territories, overlap,
    sensing beyond the segment, independent draws): the team's exact values on the whole
    fence and the value of coordination, as ``train.py --evaluate`` reports a MARL run.
    Settings that do not make a fence leave ``"section"``, whose reader names what is wrong
    (an ippo / mappo run's are refused here).

    Raises
    ------
    ParameterError
        ``run_dir``: an ippo / mappo run whose settings do not make a fence.
    """
    from agents.training.settings import Args  # its defaults fill an older config's gaps

    args = config.get("args", {})
    algorithm = args.get("algorithm", config.get("algorithm", "sb3-ppo"))
    try:
        partition = fence_of(Args.from_saved(args)).is_partition
    except (TypeError, ValueError) as err:
        if algorithm not in TEAM_ALGORITHMS:
            return "section"
        raise ParameterError("run_dir", f"{CONFIG}: bad settings of this {algorithm} run "
                                        f"({str(err).splitlines()[0][:120]})") from None
    return "team" if algorithm in TEAM_ALGORITHMS or not partition else "section"


def refuse_legacy_files(run_dir: str | Path, needed: str, parameter: str = "run_dir") -> None:
    """Refuse a run folder whose ``needed`` file exists only as an old SB3 zip.

    ``needed`` is :data:`MODEL` or :data:`CHECKPOINT`; the zip beside it is never opened.
    """
    folder = Path(run_dir)
    legacy = folder / needed.replace(".safetensors", ".zip")
    if legacy.exists() and not (folder / needed).exists():
        raise ParameterError(parameter, (
            f"{legacy}: Stable-Baselines3 zip archives are not loaded (their 'data' entry can "
            f"hold pickled objects that run code when read) and {needed} is missing; retrain, "
            f"or convert the run with code you trust"))


# ----------------------------------------------------------------------------- folders
def check_run_name(name: object) -> str:
    """A run folder name that stays inside the runs folder; :class:`ParameterError` otherwise.

    Letters, digits and ``_ . = + -``, not starting with ``.`` or ``-`` (so never ``.``, ``..``,
    a hidden name or a path), at most 200 characters.
    """
    if not isinstance(name, str) or not name or len(name) > 200 or not _NAME_OK.match(name):
        raise ParameterError("run_name", (
            f"run_name must be 1-200 characters of letters, digits and _ . = + - (no '/', not "
            f"starting with '.' or '-'), got {name!r}"))
    return name


def check_runs_dir(runs_dir: object) -> Path:
    """``runs_dir`` as a path; refused if it exists and is not a folder, or is empty."""
    if not isinstance(runs_dir, str | os.PathLike) or not str(runs_dir):
        raise ParameterError("runs_dir", f"runs_dir must be a folder path, got {runs_dir!r}")
    path = Path(runs_dir)
    if path.exists() and not path.is_dir():
        raise ParameterError("runs_dir", f"runs_dir {str(runs_dir)!r} exists and is not a "
                                         f"folder")
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise ParameterError("runs_dir", f"runs_dir {str(runs_dir)!r}: {str(parent)!r} is "
                                             f"not a folder")
    return path


def create_run_dir(runs_dir: str | Path, run_name: str, prefix: str,
                   command: str | None = None) -> Path:
    """Create a new run folder inside ``runs_dir`` and return its absolute path.

    With ``run_name`` (checked by :func:`check_run_name`) that folder is made, and refused if
    it exists; without, the name is ``<prefix>__<unix time>-<pid>-<random>``, retried on the
    unlikely clash, so runs started together never share a folder. ``runs_dir`` is created
    if missing. With ``command``, the new folder is locked for this process's writer
    (:func:`lock_run_dir`) before this returns.

    Raises
    ------
    ParameterError
        ``run_name`` for a name that exists; ``runs_dir`` for a runs folder that cannot be
        created or written (read-only, full, ...), with one line.
    """
    base = check_runs_dir(runs_dir)
    try:
        base.mkdir(parents=True, exist_ok=True)
        folder = _make_run_dir(base, run_name, prefix)
    except OSError as err:
        raise ParameterError("runs_dir", f"runs_dir {str(base)!r}: cannot create a run folder "
                                         f"there ({err.strerror or err})") from None
    if command is not None:
        try:
            lock_run_dir(folder, command, "runs_dir")
        except BaseException:
            folder.rmdir()
            raise
    return folder


def _make_run_dir(base: Path, run_name: str, prefix: str) -> Path:
    if run_name:
        folder = base / check_run_name(run_name)
        try:
            folder.mkdir()
        except FileExistsError:
            raise ParameterError("run_name", (
                f"run folder {str(folder)!r} exists; continue it with --resume {folder} or "
                f"choose another --run-name")) from None
        return folder.resolve()
    for _ in range(100):
        name = f"{prefix}__{int(time.time())}-{os.getpid()}-{secrets.token_hex(3)}"
        folder = base / name
        try:
            folder.mkdir()
        except FileExistsError:
            continue
        return folder.resolve()
    raise RuntimeError(f"could not create a fresh run folder in {str(base)!r}")


def clean_run_dir(run_dir: str | Path, parameter: str = "run_dir") -> list[Path]:
    """Finish an update a crash interrupted, then remove temporary files a killed writer left
    in the run folder (not in ``tb/``). Call it holding the folder's lock.

    The journal of an interrupted update is replayed only if this project could have written
    it (:func:`analytic.files.check_interrupted_update`: renames of its temporaries, removals
    of temporaries and of the old report, :data:`REPORT_FILES`); another is refused, naming
    ``parameter``, and nothing is changed.
    """
    try:
        finish_interrupted_update(run_dir, REPORT_FILES)
    except ValueError as err:
        raise ParameterError(parameter, str(err)) from None
    return remove_stale_temporaries(run_dir)


def check_run_dir(run_dir: str | Path, parameter: str = "run_dir") -> None:
    """What :func:`lock_run_dir` checks of a run folder, writing nothing (for ``--dry-run``).

    The folder exists, no other writer holds its lock (tested with a shared ``flock`` on the
    lock file opened read-only, released at once; a missing lock file is not created), and
    the journal of an interrupted update, if any, is one this project would replay (it is
    not replayed, and stale temporaries are left: the real run handles both).

    Raises
    ------
    ParameterError
        Naming ``parameter``, as :func:`lock_run_dir` would.
    """
    real = os.path.realpath(run_dir)
    if not os.path.isdir(real):
        raise ParameterError(parameter, f"{run_dir}: not a folder (a run folder written by "
                                        f"train.py is expected)")
    path = Path(real) / LOCK
    if real not in _HELD and os.path.lexists(path):
        try:
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0)
                         | getattr(os, "O_CLOEXEC", 0))
        except OSError as err:
            why = "a symbolic link" if path.is_symlink() else (err.strerror or str(err))
            raise ParameterError(parameter, f"{path}: cannot read the run folder's writer "
                                            f"lock ({why})") from None
        try:
            if fcntl is not None:
                _flock_or_refuse(fd, fcntl.LOCK_SH, run_dir, parameter)
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)
    try:
        check_interrupted_update(real, REPORT_FILES)
    except ValueError as err:
        raise ParameterError(parameter, str(err)) from None


def check_no_links(run_dir: str | Path, parameter: str = "run_dir") -> None:
    """Refuse a run folder holding a symbolic link anywhere inside (``tb/`` included).

    A writer would write through it (TensorBoard into a linked ``tb/``, a file replaced
    next to its link's target), so such a folder is refused with one line; the folder itself
    may be reached through a link. A folder with more entries than the scan looks at
    (:data:`analytic.files.MAX_SCAN_ENTRIES`) is refused too: the rest could hide a link.
    """
    try:
        links = links_in(run_dir)
    except FileLimitError as err:  # unscanned entries could hide a link: refused
        raise ParameterError(parameter, f"{err}; a run folder holds a few dozen") from None
    if links:
        raise ParameterError(parameter, (
            f"{links[0]}: a symbolic link inside the run folder (to "
            f"{os.readlink(links[0])!r}); nothing in a run folder is written through a link: "
            f"replace it by the files themselves"))


# ----------------------------------------------------------------------------- the writer lock
try:
    import fcntl
except ImportError:  # Windows: no flock; one writer at a time is then the user's business
    fcntl = None  # type: ignore[assignment]

#: locks this process holds: real path of the folder -> [file descriptor, depth]
_HELD: dict[str, list[int]] = {}


def _flock_or_refuse(fd: int, mode: int, run_dir: str | Path, parameter: str) -> None:
    """``flock(fd, mode)`` without waiting; a lock held elsewhere is refused naming its holder."""
    assert fcntl is not None  # callers check: no flock on Windows
    try:
        fcntl.flock(fd, mode | fcntl.LOCK_NB)
    except BlockingIOError:
        raise ParameterError(parameter, (
            f"{run_dir}: in use by another writer ({_holder(fd)}); wait for it to finish, or "
            f"stop it first")) from None


def lock_run_dir(run_dir: str | Path, command: str, parameter: str = "run_dir") -> None:
    """Take the exclusive writer lock of a run folder for this process, or refuse at once.

    The lock is an ``flock`` on the folder's :data:`LOCK` file (created if missing, never
    followed if a link), held until :func:`unlock_run_dir` or :func:`release_run_locks`, or
    until the process ends (the system releases it even after ``kill -9``). The file records
    the holder's process id, host and ``command``, and a refused writer names them. Taking a
    lock this process already holds only counts it (nested writers of one process). Once the
    lock is held, an update a crash interrupted is finished (:func:`clean_run_dir`).

    Raises
    ------
    ParameterError
        Naming ``parameter``: another writer holds the lock, or the folder cannot be written.
    """
    real = os.path.realpath(run_dir)
    held = _HELD.get(real)
    if held is not None:
        held[1] += 1
        return
    if not os.path.isdir(real):
        raise ParameterError(parameter, f"{run_dir}: not a folder (a run folder written by "
                                        f"train.py is expected)")
    path = Path(real) / LOCK
    flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags, 0o644)
    except OSError as err:
        why = "a symbolic link" if path.is_symlink() else (err.strerror or str(err))
        raise ParameterError(parameter, f"{path}: cannot take the run folder's writer lock "
                                        f"({why})") from None
    try:
        if fcntl is not None:
            _flock_or_refuse(fd, fcntl.LOCK_EX, run_dir, parameter)
        note = json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                           "command": command[:200],
                           "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
        os.ftruncate(fd, 0)
        os.pwrite(fd, (note + "\n").encode(), 0)
    except BaseException:
        os.close(fd)
        raise
    _HELD[real] = [fd, 1]
    try:
        clean_run_dir(real, parameter)
    except BaseException:
        unlock_run_dir(real)
        raise


def _holder(fd: int) -> str:
    try:
        note = json.loads(os.pread(fd, 4096, 0))
        return (f"pid {int(note['pid'])} on host {str(note['host'])[:100]}, "
                f"{str(note['command'])[:100]}, since {str(note['since'])[:40]}")
    except (OSError, ValueError, KeyError, TypeError):
        return "a process that left no note"


def unlock_run_dir(run_dir: str | Path) -> None:
    """Release one count of this process's lock of ``run_dir`` (the lock at the last)."""
    real = os.path.realpath(run_dir)
    held = _HELD.get(real)
    if held is None:
        return
    held[1] -= 1
    if held[1] <= 0:
        del _HELD[real]
        os.close(held[0])  # closing the descriptor releases the flock


def release_run_locks() -> None:
    """Release every run-folder lock this process holds (the end of a training run)."""
    for real in list(_HELD):
        fd, _ = _HELD.pop(real)
        os.close(fd)


# ----------------------------------------------------------------------------- checkpoints
@dataclass
class Checkpoint:
    """What a checkpoint restores: tensors, step count and the training curve so far."""

    policy: dict[str, th.Tensor]
    optimizer: dict[int, dict[str, th.Tensor]]
    timesteps: int
    updates: int
    history: list[dict[str, Any]] = field(default_factory=list)


def save_checkpoint(path: str | Path, policy: ActorCriticPolicy, section: SectionModel, *,
                    hidden_size: int, num_layers: int, timesteps: int, updates: int,
                    history: list[dict[str, Any]]) -> Path:
    """Write one checkpoint file (policy, Adam moments, steps, curve) atomically.

    Raises
    ------
    DivergenceError
        A tensor holds NaN or infinity, or an Adam second moment is negative: nothing is
        written, so the previous checkpoint stays.
    """
    tensors: dict[str, th.Tensor] = {f"policy.{k}": v for k, v in policy.state_dict().items()}
    for index, state in policy.optimizer.state_dict()["state"].items():
        for key, value in state.items():
            tensors[f"optimizer.{int(index)}.{key}"] = value
    check_finite_tensors(tensors, str(path))
    state_json = json.dumps(json_safe({"timesteps": int(timesteps), "updates": int(updates),
                                       "history": history}), allow_nan=False)
    metadata = {"format": CHECKPOINT_FORMAT, "hidden_size": str(hidden_size),
                "num_layers": str(num_layers), "state": state_json, **section_metadata(section)}
    return write_bytes_atomic(path, safetensors_bytes(tensors, metadata))


def load_checkpoint(path: str | Path, section: SectionModel, policy: ActorCriticPolicy, *,
                    hidden_size: int, num_layers: int,
                    parameter: str = "resume") -> Checkpoint:
    """Read and check a checkpoint against ``policy`` (a fresh one of the run's network).

    Nothing is loaded into ``policy``; :func:`apply_checkpoint` does that once every file of
    the run has been checked.

    Raises
    ------
    ParameterError
        Naming ``parameter``: a missing, zip, pickle or damaged file, another fence, another
        network, tensors that do not fit, or a bad step count or curve.
    """
    tensors, metadata = read_safetensors(path, CHECKPOINT_FORMAT, parameter)
    where = str(path)
    check_section_metadata(metadata, section, where, parameter)
    if read_architecture(metadata, where, parameter) != (hidden_size, num_layers):
        raise ParameterError(parameter, f"{where}: a network of {metadata.get('num_layers')} x "
                                        f"{metadata.get('hidden_size')} units, but the run's "
                                        f"config says {num_layers} x {hidden_size}")
    try:
        state = loads_json_bounded(metadata.get("state", ""))
    except ValueError:
        raise ParameterError(parameter, f"{where}: its 'state' metadata is not JSON (or nested "
                                        f"too deeply)") from None
    timesteps = state.get("timesteps") if isinstance(state, dict) else None
    updates = state.get("updates") if isinstance(state, dict) else None
    history = state.get("history") if isinstance(state, dict) else None
    if not (isinstance(timesteps, int) and isinstance(updates, int) and timesteps >= 0
            and updates >= 0 and isinstance(history, list)
            and all(isinstance(p, dict) for p in history)):
        raise ParameterError(parameter, f"{where}: bad 'state' metadata (needs timesteps and "
                                        f"updates >= 0 and a history list)")
    check_history(history, where, parameter)
    policy_tensors = {k[len("policy."):]: v for k, v in tensors.items() if k.startswith("policy.")}
    other = {k: v for k, v in tensors.items() if not k.startswith("policy.")}
    try:
        check_state_dict(policy_tensors, policy.state_dict(), where)
    except ValueError as err:
        raise ParameterError(parameter, str(err)) from None
    params = list(policy.parameters())
    moments: dict[int, dict[str, th.Tensor]] = {}
    for key, value in other.items():
        parts = key.split(".")
        if len(parts) != 3 or parts[0] != "optimizer" or not parts[1].isdigit() \
                or parts[2] not in ("step", "exp_avg", "exp_avg_sq") \
                or int(parts[1]) >= len(params):
            raise ParameterError(parameter, f"{where}: unexpected tensor {key!r}")
        moments.setdefault(int(parts[1]), {})[parts[2]] = value
    if moments:
        if set(moments) != set(range(len(params))):
            raise ParameterError(parameter, f"{where}: optimizer state for {len(moments)} of "
                                            f"{len(params)} parameters")
        for index, state_i in moments.items():
            expected = {"exp_avg": params[index].detach(), "exp_avg_sq": params[index].detach()}
            step = state_i.pop("step", None)
            try:
                check_state_dict(state_i, expected, f"{where} (optimizer, parameter {index})")
            except ValueError as err:
                raise ParameterError(parameter, str(err)) from None
            if step is None or step.numel() != 1 or not bool(step.isfinite().all()) \
                    or float(step) < 0:
                raise ParameterError(parameter, f"{where}: bad optimizer step count for "
                                                f"parameter {index}")
            state_i["step"] = step.reshape(())
            if bool((state_i["exp_avg_sq"] < 0).any()):
                raise ParameterError(parameter, f"{where}: optimizer state of parameter "
                                                f"{index} has a negative exp_avg_sq (a "
                                                f"diverged or damaged checkpoint)")
    return Checkpoint(policy_tensors, moments, timesteps, updates, list(history))


def apply_checkpoint(checkpoint: Checkpoint, policy: ActorCriticPolicy) -> None:
    """Load a checked checkpoint's weights and Adam moments into ``policy``."""
    policy.load_state_dict(checkpoint.policy, strict=True)
    if checkpoint.optimizer:
        state = policy.optimizer.state_dict()
        state["state"] = {index: dict(moments) for index, moments in checkpoint.optimizer.items()}
        policy.optimizer.load_state_dict(state)


# ----------------------------------------------------------------------------- a run's name
def env_name(settings: Any) -> str:
    """The fence part of a run folder's generated name and ``config.json``'s ``env``."""
    ring = "-ring" if settings.topology == "ring" else ""
    return (f"fence-N{settings.num_segments}-k{settings.num_robots}-tau{settings.tau}"
            f"-t{settings.penetration_time}-pd{settings.p_detect:g}{ring}")


# ----------------------------------------------------------------------------- the lifecycle
@dataclass
class CheckpointSchedule:
    """When a trainer writes its periodic checkpoint: every ``every_steps`` robot-steps and
    every ``every_seconds`` of wall-clock time, whichever comes first (0: not by that one).

    :meth:`start` sets the first due point from the steps already done (a resumed run keeps
    the multiples of ``every_steps``); :meth:`due` says whether a checkpoint is due now and,
    if so, moves the due points on (the step point by ``every_steps``, the time point to
    ``every_seconds`` from now).

    Examples
    --------
    >>> schedule = CheckpointSchedule(every_steps=100)
    >>> schedule.start(150)
    >>> [schedule.due(steps) for steps in (160, 200, 210, 300)]
    [False, True, False, True]
    """

    every_steps: int = 0
    every_seconds: float = 0.0
    clock: Callable[[], float] = time.monotonic
    next_step: int | None = None
    next_time: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.every_steps, bool) or not isinstance(self.every_steps, int) \
                or self.every_steps < 0:
            raise ParameterError("checkpoint_every", f"checkpoint_every must be a count of "
                                                     f"robot-steps >= 0, got "
                                                     f"{self.every_steps!r}")
        if not isinstance(self.every_seconds, int | float) \
                or isinstance(self.every_seconds, bool) \
                or not math.isfinite(self.every_seconds) or self.every_seconds < 0:
            raise ParameterError("checkpoint_seconds", f"checkpoint_seconds must be a finite "
                                                       f"number of seconds >= 0, got "
                                                       f"{self.every_seconds!r}")

    def start(self, timesteps: int) -> None:
        """Begin a session at ``timesteps`` robot-steps done."""
        if self.every_steps:
            self.next_step = (timesteps // self.every_steps + 1) * self.every_steps
        if self.every_seconds:
            self.next_time = self.clock() + self.every_seconds

    def due(self, timesteps: int) -> bool:
        """Whether a checkpoint is due at ``timesteps``; if so the next one is scheduled (a
        schedule never started begins at 0 steps and now)."""
        if self.next_step is None and self.next_time is None and (self.every_steps
                                                                  or self.every_seconds):
            self.start(0)
        by_steps = self.next_step is not None and timesteps >= self.next_step
        by_time = self.next_time is not None and self.clock() >= self.next_time
        if not (by_steps or by_time):
            return False
        if by_steps and self.next_step is not None:  # one step on (as SB3's callbacks count)
            self.next_step += self.every_steps
        if self.every_seconds:
            self.next_time = self.clock() + self.every_seconds
        return True


def run_config(settings: Mapping[str, Any], *, env: str, section: SectionModel,
               choices: tuple[str, ...] | list[str], gamma: float, gae_lambda: float,
               **record: Any) -> dict[str, Any]:
    """``config.json`` of a run, the same keys for every trainer.

    ``settings`` is every setting (``dataclasses.asdict(args)``), ``section`` the section
    every run folder records (a team: robot 0's), ``choices`` what the automatic settings
    became (:func:`agents.training.patrol.auto_choices`), ``gamma`` and ``gae_lambda`` the
    discounting trained with (a resume re-resolves the automatic ones from it); ``record``
    holds the trainer's own resolved settings (``ppo``, ``lock_in``, ``marl``, ``model``).
    """
    return {"args": dict(settings), "env": env, "section": asdict(section),
            "choices": list(choices),
            "discounting": {"gamma": float(gamma), "gae_lambda": float(gae_lambda)},
            **record}


class RunLifecycle:
    """One training session in a run folder, the same for every trainer.

    Use it as a context manager around the session::

        with RunLifecycle.start(runs_dir, run_name, prefix, resume=None,
                                checkpoint_every=100_000) as run:
            run.write_config(run_config(...))          # config.json, atomically
            with run.training(on_stop=save_if_progress):
                ...                                    # run.checkpoint(write) when
                                                       # run.schedule.due(steps)
            run.commit(write_networks, metrics)        # one all-or-nothing update
            evaluation = run.hand_over(evaluate)       # the report, lock still held

    * :meth:`start` creates a new folder (exclusive ``mkdir``) and takes its writer lock, or
      for ``resume`` takes the lock of the resumed folder (counted if ``prepare`` holds it)
      and finishes an interrupted update / removes stale temporaries;
    * :meth:`checkpoint` runs the trainer's writer of its checkpoint (atomic) and counts it;
      :attr:`schedule` says when the periodic one is due;
    * :meth:`training` wraps the training loop: when it raises, ``on_stop`` (which writes a
      checkpoint if anything was learned) runs first, and Ctrl-C becomes
      :class:`TrainingInterrupted` naming the folder and whether it can be resumed
      (:attr:`resumable`);
    * :meth:`commit` writes the final files, removes the old report and writes
      ``metrics.json`` in one :func:`analytic.files.folder_update`;
    * leaving the ``with`` block releases the lock; a new folder is removed when the session
      failed before any checkpoint or commit was written (a start that failed leaves
      nothing), and kept otherwise (resumable).
    """

    def __init__(self, run_dir: Path, created: bool, schedule: CheckpointSchedule) -> None:
        self.run_dir = run_dir
        self.created = created
        self.schedule = schedule
        #: checkpoints written in this session
        self.checkpoints = 0
        self.committed = False
        self._commit_started = False
        self._closed = False

    @classmethod
    def start(cls, runs_dir: str | Path, run_name: str, prefix: str, *,
              resume: str | Path | None = None, checkpoint_every: int = 0,
              checkpoint_seconds: float = 0.0, command: str = "train.py") -> RunLifecycle:
        """Create and lock a new run folder, or lock and clean the resumed one.

        Parameters
        ----------
        runs_dir, run_name, prefix : see :func:`create_run_dir`
            Where a new folder is made and how it is named (ignored with ``resume``).
        resume : path, optional
            The folder of a resumed run (its files already checked).
        checkpoint_every, checkpoint_seconds : int, float
            The periodic checkpoint's :class:`CheckpointSchedule` (0: not by that measure).
        command : str
            Recorded in the lock file, named when a second writer is refused.

        Raises
        ------
        ParameterError
            ``runs_dir`` / ``run_name`` for a folder that cannot be made, ``resume`` for one
            another writer holds or whose interrupted update is not this project's.
        """
        schedule = CheckpointSchedule(checkpoint_every, checkpoint_seconds)
        if resume is None:
            return cls(create_run_dir(runs_dir, run_name, prefix, command), True, schedule)
        folder = Path(resume).resolve()
        lock_run_dir(folder, f"{command} --resume", "resume")
        try:
            clean_run_dir(folder, "resume")
        except BaseException:
            unlock_run_dir(folder)
            raise
        return cls(folder, False, schedule)

    def __enter__(self) -> RunLifecycle:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: Any) -> None:
        self.close(failed=error is not None)

    def close(self, failed: bool = False) -> None:
        """Release the lock; after a failure, remove a new folder that holds nothing saved."""
        if self._closed:
            return
        self._closed = True
        try:
            if failed and self.created and self.checkpoints == 0 and not self._commit_started:
                shutil.rmtree(self.run_dir, ignore_errors=True)  # a failed start: nothing
        finally:
            unlock_run_dir(self.run_dir)

    def write_config(self, config: Mapping[str, Any]) -> None:
        """Write ``config.json`` (strict JSON, atomically; :func:`run_config` makes it)."""
        write_json(self.run_dir / CONFIG, config)

    def checkpoint(self, write: Callable[[], object]) -> None:
        """Write a checkpoint with the trainer's ``write`` (an atomic writer of its file) and
        count it; a :class:`DivergenceError` it raises leaves the previous one in place."""
        write()
        self.checkpoints += 1

    @contextmanager
    def training(self, on_stop: Callable[[], object] | None = None) -> Iterator[None]:
        """Wrap the training loop: ``on_stop`` when it raises, Ctrl-C as
        :class:`TrainingInterrupted`."""
        try:
            yield
        except BaseException as err:
            if on_stop is not None:
                on_stop()
            if isinstance(err, KeyboardInterrupt) and not isinstance(err, TrainingInterrupted):
                raise TrainingInterrupted(self.run_dir, self.resumable) from err
            raise

    @property
    def resumable(self) -> bool:
        """Whether ``--resume`` can continue the folder now: a checkpoint of this session,
        or, for a resumed run, the one it started from (which stays until replaced)."""
        return self.checkpoints > 0 or not self.created

    def commit(self, write_files: Callable[[], object], metrics: Mapping[str, Any]) -> None:
        """The end of the session as one update of the folder, all of it or nothing:
        ``write_files`` (the final networks and checkpoint, written atomically), the removal
        of the old report (:data:`REPORT_FILES`: it described the model just replaced) and
        ``metrics.json`` (:func:`run_metrics` makes it)."""
        self._commit_started = True
        with folder_update(self.run_dir) as update:
            write_files()
            for name in REPORT_FILES:
                update.remove(name)
            write_json(self.run_dir / METRICS, metrics)
        self.committed = True

    def hand_over(self, evaluate: Callable[[Path], Any]) -> Any:
        """Run the evaluation of the committed run (``evaluate(run_dir)``), the lock held."""
        if not self.committed:
            raise RuntimeError("hand_over before commit: the evaluation reads the final files")
        return evaluate(self.run_dir)


#: metrics.json's sections that described the model a resumed run replaces
EVALUATION_SECTIONS = ("evaluation", "team_evaluation")


def run_metrics(previous: Mapping[str, Any] | None, settings: Mapping[str, Any],
                training: Mapping[str, Any], **sections: Any) -> dict[str, Any]:
    """``metrics.json`` after a training session, the same keys for every trainer.

    ``previous`` is the resumed run's metrics (its other sections are kept, its evaluations
    dropped: they described the model just replaced), ``settings`` every setting
    (``config``), ``training`` the session's record (``exact``: the final policy's exact
    values, ``timesteps``, ``resumed_from``, ``updates``, ``wall_seconds_this_session``,
    ``num_envs``, ``history``); ``sections`` the trainer's own (``model``, ``team_scores``).
    """
    metrics = {k: v for k, v in (previous or {}).items() if k not in EVALUATION_SECTIONS}
    metrics["config"] = dict(settings)
    metrics["training"] = dict(training)
    metrics.update(sections)
    return metrics
