"""What every trainer shares, loaded without torch or Stable-Baselines3.

``train.py``'s command line (and so ``fence-patrol --help``) needs these; the callbacks and the
vectorised env that use torch import them from here. :class:`Trainer` is the protocol every
patrol trainer meets (the SB3 PPO of :mod:`agents.training.patrol` today, IPPO / MAPPO next).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from analytic.errors import ParameterError

__all__ = ["EPISODES", "SCOPES", "Trainer", "TrainerResult", "UpdateInfo", "cold_kernels",
           "compiling_note", "parse_sensing",
           "parse_territories"]

#: how an intruder of the training env plays: against one random section, or the whole fence
SCOPES: tuple[str, ...] = ("section", "fence")
#: the training env's episodes: intruders arriving along the way, or one strike at time 0
EPISODES: tuple[str, ...] = ("arrivals", "strike")


@dataclass(frozen=True)
class UpdateInfo:
    """One point of a training run, after a PPO update (``update = 0``: before the first).

    Attributes
    ----------
    run_dir : Path
        Absolute path of the run folder.
    update : int
        PPO updates done so far, counted over the whole run (a resumed run continues).
    timesteps : int
        Robot-steps done so far.
    exact_value : float
        Exact long-run detected share of the current policy against the intruder model trained
        against (its objective: random -> weak, full_knowledge -> strong_avg, ...).
    mean_reward : float
        Mean reward per robot-step since the previous point (NaN if no step was taken).
    straight_table : list of list of float
        The current policy's straight-probabilities ``p[pos][h]``, d x 2.
    intruder : str
        The intruder model trained against.
    exact : dict of str to float
        Exact value against every intruder model.
    """

    run_dir: Path
    update: int
    timesteps: int
    exact_value: float
    mean_reward: float
    straight_table: list[list[float]]
    intruder: str
    exact: dict[str, float] = field(default_factory=dict)


class TrainerResult(Protocol):
    """What every trainer's result holds (the sweep reads exactly these)."""

    @property
    def run_dir(self) -> Path: ...

    @property
    def exact_value(self) -> float: ...

    @property
    def straight_table(self) -> list[list[float]]: ...


SettingsT = TypeVar("SettingsT", contravariant=True)


@runtime_checkable
class Trainer(Protocol[SettingsT]):
    """A patrol trainer: one settings dataclass per trainer family, run folders of agents.runs.

    ``train`` runs (``settings`` says everything, including the run folder) and ``resume``
    continues a stopped run from its checkpoint, the step count going on; both call
    ``on_update`` after every update. ``learned_table`` reads the exact straight-probability
    table ``(d, 2)`` off a result, the quantity every report and sweep measures.
    """

    name: str

    def train(self, settings: SettingsT,
              on_update: Callable[[UpdateInfo], None] | None = None) -> TrainerResult: ...

    def resume(self, run_dir: str | Path, settings: SettingsT | None = None,
               on_update: Callable[[UpdateInfo], None] | None = None) -> TrainerResult: ...

    def learned_table(self, result: TrainerResult) -> NDArray[np.float64]: ...


def learned_table(result: TrainerResult) -> NDArray[np.float64]:
    """The straight-probability table ``(d, 2)`` of a result (float64, a copy)."""
    table: Any = result.straight_table
    return np.array(table, dtype=np.float64)


_RANGE = re.compile(r"\s*(\d+)\s*-\s*(\d+)\s*")
_SENSE = re.compile(r"\s*([+-]?\d+)\s*:\s*([0-9.eE+-]+)\s*")


def parse_territories(text: str) -> tuple[tuple[int, int], ...]:
    """A trainer's ``territories`` setting, ``"0-9,6-15,12-23"``, as ``(first, last)`` pairs.

    The command lines parse the flag with :func:`fence_patrol.argtypes.territories`; the
    trainers' settings are strings (saved in ``config.json``) and are parsed here, below the
    command layer. Bounds against the fence are checked by :class:`analytic.model.FenceModel`.
    """
    out = []
    for part in text.split(","):
        match = _RANGE.fullmatch(part)
        if match is None or int(match.group(1)) > int(match.group(2)):
            raise ParameterError("territories", (
                f"territories must be FIRST-LAST ranges (FIRST <= LAST) separated by commas, "
                f"e.g. 0-9,6-15,12-23, got {part.strip()!r} in {text!r}"))
        out.append((int(match.group(1)), int(match.group(2))))
    return tuple(out)


def parse_sensing(text: str) -> tuple[tuple[int, float], ...]:
    """A trainer's ``sensing`` setting, ``"0:0.9,1:0.5,-1:0.2"``, as sorted pairs."""
    profile: dict[int, float] = {}
    for part in text.split(","):
        match = _SENSE.fullmatch(part)
        try:
            value = float(match.group(2)) if match is not None else math.nan
        except ValueError:
            value = math.nan
        if match is None or not 0.0 <= value <= 1.0 or int(match.group(1)) in profile:
            raise ParameterError("sensing", (
                f"sensing must be OFFSET:PROBABILITY pairs separated by commas (integer offsets "
                f"given once, probabilities in [0, 1]), e.g. 0:0.9,1:0.5,-1:0.2, got "
                f"{part.strip()!r} in {text!r}"))
        profile[int(match.group(1))] = value
    return tuple(sorted(profile.items()))


# ----------------------------------------------------------------------------- numba's cache
def cold_kernels(kernels: Sequence[str]) -> list[str]:
    """Those of the named numba kernels (``"module.function"``, ``cache=True`` dispatchers)
    that have no valid entry in numba's on-disk cache, so that their first call compiles them.

    A kernel counts as cached when numba's own cache index for it exists and matches the
    source file's current stamp (numba's ``FunctionCache`` index, read as numba reads it on a
    call; an edited source file invalidates it). Importing the modules is what the run does
    anyway; nothing is compiled or written here.
    """
    import importlib

    from numba.core.registry import CPUDispatcher

    cold: list[str] = []
    for kernel in kernels:
        module_name, _, attribute = kernel.rpartition(".")
        value = getattr(importlib.import_module(module_name), attribute)
        if not isinstance(value, CPUDispatcher):
            raise ValueError(f"kernel {kernel!r} is not a numba dispatcher")
        index = getattr(getattr(value, "_cache", None), "_cache_file", None)
        try:
            entries = index._load_index() if index is not None else {}
        except (OSError, ValueError, EOFError):  # an unreadable index: numba recompiles
            entries = {}
        if not entries:
            cold.append(kernel)
    return cold


def compiling_note(kernels: Sequence[str], seconds_per_kernel: float) -> str | None:
    """``"compiling the kernels (first run only, about N s)"`` when some of the named kernels
    are not in numba's cache (:func:`cold_kernels`), N their count times
    ``seconds_per_kernel`` rounded to 5 s; else None."""
    cold = cold_kernels(kernels)
    if not cold:
        return None
    seconds = max(5, round(len(cold) * seconds_per_kernel / 5.0) * 5)
    return f"compiling the kernels (first run only, about {seconds} s)"
