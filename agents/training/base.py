"""What every trainer shares, loaded without torch or Stable-Baselines3.

``train.py``'s command line (and so ``fence-patrol --help``) needs these; the callbacks and the
vectorised env that use torch import them from here. Two interfaces:

* :class:`BaseTrainer`, the template of one trainer of ``train.py --algorithm NAME`` (as
  Stable-Baselines3's ``BaseAlgorithm``): its name, its own settings class, how it fills in
  the automatic settings (:meth:`BaseTrainer.resolve`), its checks, its plan (what a resumed
  run reads) and its training session. Every trainer is registered once in
  :mod:`agents.training.registry`; ``train.py`` dispatches through it.
* :class:`Trainer`, the protocol a trainer's Python facade meets (train, resume, read off the
  learned table), as :data:`agents.training.patrol.PATROL_PPO` does.
"""

from __future__ import annotations

import math
import re
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, TypeVar, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from analytic.errors import ParameterError

if TYPE_CHECKING:  # for annotations only: these modules import this one
    from agents.evaluation import Evaluation, ReportWriter
    from agents.training.settings import Args
    from analytic.model import FenceModel

__all__ = [
    "ADAM_EPS",
    "ADV_EPS",
    "DEFAULT_BUDGET",
    "DEFAULT_SUB_ENVIRONMENTS",
    "DEFAULT_TOTAL_TIMESTEPS",
    "EPISODES",
    "LOG_ZERO",
    "MAX_GRAD_NORM",
    "SB3_STEP_SETTINGS",
    "SCOPES",
    "STRIKE_MAX_FENCES",
    "BaseTrainer",
    "Plan",
    "TrainResult",
    "Trainer",
    "TrainerResult",
    "TrainingInterrupted",
    "UpdateInfo",
    "cold_kernels",
    "compiling_note",
    "episode_kind",
    "fence_of",
    "parse_sensing",
    "parse_territories",
    "policy_head_of",
]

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


# ----------------------------------------------------------------------------- train.py's trainers
#: sub-environments (fences x robots) ``--num-fences auto`` aims at for the default fence
DEFAULT_SUB_ENVIRONMENTS = 96
#: the most fences ``--num-fences auto`` makes in strike episodes (the timed intruder's
#: episodes were measured with at most 32, with either single-policy trainer)
STRIKE_MAX_FENCES = 32
#: robot-steps trained for by default (``--total-timesteps auto``), per intruder model, else
#: :data:`DEFAULT_TOTAL_TIMESTEPS`
DEFAULT_BUDGET: dict[str, int] = {"full_knowledge_timed": 3_000_000}
DEFAULT_TOTAL_TIMESTEPS = 1_000_000


#: SB3's PPO constants that train.py does not change (aggregated PPO's fused update, the
#: attacker's MaskablePPO): the gradient norm clip, Adam's epsilon, the advantages'
#: normalisation epsilon, and log 0 of the certain head (a finite value keeps the categorical
#: defined)
MAX_GRAD_NORM = 0.5
ADAM_EPS = 1e-5
ADV_EPS = 1e-8
LOG_ZERO = -1e30
#: Stable-Baselines3's PPO learning rate and minibatch in this project: ``--learning-rate auto``
#: and ``--batch-size auto`` of sb3-ppo, and the MARL trainers' (tried with SB3's)
SB3_STEP_SETTINGS: tuple[float, int] = (1e-3, 1536)


def policy_head_of(args: Args) -> str:
    """The policy head of a run: ``args.policy_head``, or for ``auto`` the certain head in
    strike episodes (the timed intruder's optima need exact 0/1 choices) and softmax
    otherwise."""
    if args.policy_head != "auto":
        return str(args.policy_head)
    return "certain" if episode_kind(args) == "strike" else "softmax"


def episode_kind(args: Args) -> str:
    """The training episodes of a run: ``"strike"`` or ``"arrivals"``.

    Strike episodes are for the timed intruder only (``--timed-episodes``); every other
    intruder arrives during the episode whatever the intruder is likely to do.
    """
    return args.timed_episodes if args.intruder == "full_knowledge_timed" else "arrivals"


def fence_of(args: Args) -> FenceModel:
    """The :class:`~analytic.model.FenceModel` of a run's fence settings (``ValueError`` /
    :class:`ParameterError` for settings that make no fence)."""
    from agents.fence_args import fence_from
    from analytic.model import check_topology

    # every fence field read by name (a field added to the model is carried); the flags'
    # text forms parsed here
    changes: dict[str, Any] = {
        "topology": check_topology(args.topology),
        "territories": parse_territories(args.territories) if args.territories else None,
        "sensing": parse_sensing(args.sensing) if args.sensing else None}
    if changes["sensing"] is not None:
        changes["p_detect"] = dict(changes["sensing"]).get(0, 0.0)
    return fence_from(args, **changes)


@dataclass
class Plan:
    """What a (resumed) run starts from, every file already checked (:meth:`BaseTrainer.plan`).

    Attributes
    ----------
    args : Args
        The run's settings, every automatic one resolved.
    run_dir : Path or None
        The run folder of a resumed run; None: a new folder is made once the model is built.
    checkpoint : object
        What the trainer continues from (its own checkpoint type), None for a new run.
    metrics : dict or None
        A resumed run's ``metrics.json``.
    choices : tuple of str
        The automatic settings and what they resolved to (printed, recorded in config.json).
    """

    args: Args
    run_dir: Path | None
    checkpoint: Any = None
    metrics: dict[str, Any] | None = None
    choices: tuple[str, ...] = ()


@dataclass(frozen=True)
class TrainResult:
    """What a training run returns (:func:`agents.training.patrol.train`).

    Attributes
    ----------
    run_dir : Path
        Absolute path of the run folder.
    exact_value : float
        Exact value of the final policy against the intruder model trained against.
    straight_table : list of list of float
        The final policy's straight-probabilities, d x 2.
    config : dict
        Every setting of the run (``dataclasses.asdict(args)``, as saved in ``config.json``).
    timesteps : int
        Robot-steps trained, over the whole run.
    exact : dict of str to float
        Exact value of the final policy against every intruder model.
    evaluation : Evaluation or None
        The evaluation of the final policy (``args.evaluate``); its report is written by the
        ``report`` writer given to the trainer.
    team_tables : list
        ippo / mappo with own observations: every robot's table (d_r x 2 each).
    team_evaluation : object
        ippo / mappo: the exact team evaluation (value of coordination), with ``evaluate``.
    """

    run_dir: Path
    exact_value: float
    straight_table: list[list[float]]
    config: dict[str, Any]
    timesteps: int = 0
    exact: dict[str, float] = field(default_factory=dict)
    evaluation: Evaluation | None = None
    team_tables: list[list[list[float]]] = field(default_factory=list)
    team_evaluation: Any = None


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during training; ``run_dir`` is the run folder, resumable if ``checkpointed``."""

    def __init__(self, run_dir: Path, checkpointed: bool) -> None:
        super().__init__(str(run_dir))
        self.run_dir = run_dir
        self.checkpointed = checkpointed


class BaseTrainer(ABC):
    """The template of one trainer of ``train.py --algorithm NAME`` (as SB3's BaseAlgorithm).

    ``train.py`` (:mod:`agents.training.patrol`) does what every run needs (the flags, the
    resume merge, the common checks, ``--algorithm auto``, the multi-seed loop) and hands the
    rest to the trainer registered under the run's algorithm
    (:mod:`agents.training.registry`), in this order:

    1. :meth:`resolve` gives every automatic setting (``None``, ``--flag auto``) the value this
       trainer trains with, so that ``config.json`` and ``--dry-run`` show what the run used;
    2. :meth:`check` refuses what this trainer cannot train (:class:`ParameterError` naming
       the setting);
    3. :meth:`plan` checks every file a resumed run will read, writing nothing;
    4. :meth:`train` trains (or continues) the run into its run folder (through
       :class:`agents.runs.RunLifecycle`) and returns a :class:`TrainResult`.

    A subclass sets :attr:`name` and overrides :meth:`train` (and whatever else differs);
    the defaults are those of one policy shared by every robot. Class attributes:

    Attributes
    ----------
    name : str
        The ``--algorithm`` value.
    summary : str
        One line: what it trains, for ``--help`` and the docs.
    learning_rate, batch_size : float, int
        What ``--learning-rate auto`` / ``--batch-size auto`` stand for.
    team : bool
        Whether it trains a team of per-robot policies scored on the team's chain (its
        ``--intruder all`` loops over the intruders with an exact team value).
    settings : type or None
        The class of this trainer's own settings, what :meth:`settings_of` returns; None: the
        run's ``Args`` themselves.
    """

    name: ClassVar[str] = ""
    settings: ClassVar[type | None] = None
    summary: ClassVar[str] = ""
    learning_rate: ClassVar[float] = SB3_STEP_SETTINGS[0]
    batch_size: ClassVar[int] = SB3_STEP_SETTINGS[1]
    team: ClassVar[bool] = False

    def settings_of(self, args: Args) -> Any:
        """This trainer's own settings of a resolved run (by default the run's ``Args``)."""
        return args

    def intruders(self) -> tuple[str, ...]:
        """The intruder models ``--intruder all`` trains against, one run each."""
        from agents.exact import INTRUDERS

        return tuple(INTRUDERS)

    def num_fences(self, num_robots: int, episodes: str) -> int:
        """The fences ``--num-fences auto`` stands for: ``ceil(96 / k)``, about
        :data:`DEFAULT_SUB_ENVIRONMENTS` for every k, at most :data:`STRIKE_MAX_FENCES` in
        strike episodes."""
        fences = math.ceil(DEFAULT_SUB_ENVIRONMENTS / num_robots)
        if episodes == "strike":
            return max(1, min(STRIKE_MAX_FENCES, fences))
        return max(1, fences)

    def kernels(self, args: Args) -> tuple[str, ...]:
        """The numba kernels (``"module.function"``) a run of ``args`` calls before its first
        step shows, which a first run compiles (the first-run note counts them); none by
        default."""
        return ()

    def budget(self, args: Args, fence: FenceModel) -> int:
        """The robot-steps ``--total-timesteps auto`` stands for (:data:`DEFAULT_BUDGET`)."""
        return DEFAULT_BUDGET.get(args.intruder, DEFAULT_TOTAL_TIMESTEPS)

    def auto_settings(self, args: Args) -> Args:
        """What ``--algorithm auto`` sets beside the trainer when it picks this one (settings
        the user did not give, which the trainer needs on this fence); nothing by default."""
        return args

    def resolve(self, args: Args, fence: FenceModel) -> Args:
        """``args`` with every automatic setting this trainer reads given the value it trains
        with (so that ``config.json`` and ``--dry-run`` show them); by default the budget
        (:meth:`budget`). Called after :meth:`check`, before :meth:`plan`."""
        import dataclasses

        if not args.total_timesteps:
            args = dataclasses.replace(args, total_timesteps=self.budget(args, fence))
        return args

    def check(self, args: Args, fence: FenceModel) -> None:  # noqa: B027 (nothing by default)
        """Refuse what this trainer cannot train (:class:`ParameterError` naming the setting).

        Called by :func:`agents.training.patrol.check_args` after the checks every run
        shares; nothing is written.
        """

    def plan(self, args: Args) -> Plan:
        """What the run starts from, checked; nothing is written. The default: new runs only
        (``--run-name`` must be a new folder), no resume."""
        if args.resume:
            raise ParameterError("resume", f"--algorithm {self.name} runs cannot be resumed")
        if args.run_name and (Path(args.runs_dir) / args.run_name).exists():
            raise ParameterError("run_name", (
                f"run folder {str(Path(args.runs_dir) / args.run_name)!r} exists; choose "
                f"another --run-name"))
        return Plan(args, None)

    @abstractmethod
    def train(self, plan: Plan, on_update: Callable[[UpdateInfo], None] | None = None,
              report: ReportWriter | None = None) -> TrainResult:
        """Train (or continue) the run of ``plan`` into its run folder.

        ``on_update`` is called before the first update and after every one; ``report``
        writes the evaluation's report (with ``plan.args.evaluate``). A Ctrl-C is raised as
        :class:`TrainingInterrupted`.
        """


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
