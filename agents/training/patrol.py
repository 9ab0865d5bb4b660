"""Train a patrol team with PPO, the learner chosen by the fence (--algorithm auto), and report.

The trainer of ``train.py`` and ``fence-patrol train``. Every setting is a field of
:class:`Args` (``python train.py --help`` lists them). ``--algorithm auto`` (the default,
:func:`algorithm_of`) picks the learner the project measured best on the fence: on the paper's
layout one policy shared by every robot, trained by aggregated PPO
(:mod:`agents.training.aggregated`) or Stable-Baselines3's PPO, as below; on a coupled fence
(territories, overlap, sensing beyond the segment) TorchRL's MAPPO
(:mod:`agents.training.marl`), with team observations where the joint chain is small. Every
choice is printed at the start of the run and recorded (:func:`auto_choices`). The single-policy
path, step by step:

1. ``num_fences`` copies of the fence (N segments, k robots) are simulated together by the
   vectorised engine; each robot of each copy is one sub-environment of an SB3 ``VecEnv``
   (:class:`agents.vec_env.FenceVecEnv`), and all of them share the one PPO policy. A robot
   observes only its own state; it is rewarded +1 / -1 per intruder detected / penetrated in
   its own section (``--reward-mode section``) or anywhere (``team``).
2. After every PPO update the policy's exact straight-probability table is read off the network
   (:func:`agents.learned.extract_straight_table`); every ``--refresh-every`` updates it is
   handed to the knowledge-based intruders, and its exact value against every intruder model is
   logged (TensorBoard and ``metrics.json``: the training curve) and passed to ``on_update``
   (:mod:`agents.callbacks`).
3. A checkpoint is written every ``--checkpoint-every`` steps (and on Ctrl-C); ``--resume
   RUN_DIR`` continues a stopped run from it in the same run folder, the step count continuing.
4. At the end the policy is saved and evaluated (:mod:`agents.evaluation`: exact values and
   Monte Carlo estimates for the learned policy next to the paper's and the optimised
   policies); a ``report`` writer given by the caller (``train.py`` hands it
   :data:`fence_patrol.reports.evaluation.REPORT_WRITER`) writes the report.

Every trainer of ``--algorithm`` is a :class:`~agents.training.base.BaseTrainer` registered
once in :mod:`agents.training.registry` (this module registers the built-in ones, each in its
own module: ``sb3-ppo`` :mod:`agents.training.sb3_ppo`, ``aggregated-ppo``
:mod:`agents.training.aggregated_trainer`, ``ippo`` and ``mappo``
:mod:`agents.training.marl_trainer`; what the single-policy ones share is
:mod:`agents.training.single_policy`, what the automatic settings become
:mod:`agents.training.automatic`); the checks, the automatic settings (None, ``--flag auto``,
resolved by the run's trainer and recorded), the plan and the training dispatch through it.
This module keeps the flags, their checks, the resume merge, ``--algorithm auto`` and the
command line's loop (every name that moved is still importable from here).

Python API: ``train(args, on_update=None, report=None) -> TrainResult``, ``main(argv,
report=None) -> int`` and :data:`PATROL_PPO`, this trainer as a
:class:`~agents.training.base.Trainer`. A run folder holds only data (JSON and
``.safetensors``), see :mod:`agents.runs`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from agents.evaluation import (
    ReportWriter,
)
from agents.exact import INTRUDERS
from agents.fence_args import FENCE_FLAGS
from agents.learned import (
    MAX_HIDDEN_SIZE,
    MAX_NUM_LAYERS,
    check_architecture,
    check_policy_head,
)
from agents.runs import (
    CONFIG,
    MAX_MONTE_CARLO_STEPS,  # mc_fences x mc_steps: robot-steps per estimate (one home)
    check_run_dir,
    check_run_name,
    check_runs_dir,
    env_name,
    lock_run_dir,
    read_config,
    release_run_locks,
)
from agents.training.aggregated_trainer import (  # noqa: F401 (moved there, importable here as before)
    _AGGREGATED_KERNELS,
    AGGREGATED_MANY_ROBOTS_SUB_ENVIRONMENTS,
    AGGREGATED_MAX_FENCES,
    AGGREGATED_ONE_ROBOT_FENCES,
    AGGREGATED_SUB_ENVIRONMENTS,
    AggregatedPPO,
    _train_aggregated,
    aggregated_config,
)
from agents.training.automatic import (  # noqa: F401 (moved there, importable here as before)
    AGGREGATED_INTRUDERS,
    AGGREGATED_TRACE_PENETRATION_TIMES,
    DEFAULT_ENT_COEF,
    DEFAULT_GAE_LAMBDA,
    DEFAULT_GAMMA,
    DEFAULT_INIT_STRAIGHT,
    _lambda_follows_penetration_time,
    algorithm_of,
    discounting,
    exploration,
    patience_of,
    ppo_step_settings,
    trace_lambda,
)
from agents.training.base import (
    DEFAULT_BUDGET,
    DEFAULT_TOTAL_TIMESTEPS,
    EPISODES,
    SCOPES,
    BaseTrainer,
    Plan,
    Trainer,
    TrainerResult,
    TrainingInterrupted,
    TrainResult,
    UpdateInfo,
    episode_kind,
    fence_of,
    learned_table,
    policy_head_of,
)
from agents.training.marl_trainer import MarlTrainer
from agents.training.registry import register, registered, trainer_names, trainer_of
from agents.training.sb3_ppo import (  # noqa: F401 (moved there, importable here as before)
    SB3PPO,
    _coupled,
    _sb3_team_settings,
    _train,
)
from agents.training.settings import (
    AUTOMATIC_COUNTS,
    AUTOMATIC_SETTINGS,
    REMOVED_SETTINGS,
    Args,
)
from agents.training.single_policy import (  # noqa: F401 (moved there, importable here as before)
    _REPORT_KERNELS,
    REPORT_OPTIMIZE_SEED,
    RESOLVED_MARK,
    SinglePolicyTrainer,
    _check_sb3_team,
    _commit_run,
    _evaluate,
    _ppo_settings,
    _start_report,
    seed_everything,
)
from analytic.errors import ParameterError
from analytic.model import TOPOLOGIES
from analytic.objectives import MAX_PATIENCE, check_patience_bound
from fence_env.engine import REWARD_MODES

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = ["DEFAULT_BUDGET", "DEFAULT_TOTAL_TIMESTEPS", "MAX_SEEDS", "PATROL_PPO", "Args",
           "PatrolPPO", "SeedRun", "SeedsSummaryWriter", "TrainResult", "TrainingInterrupted",
           "UpdateInfo", "add_arguments", "auto_choices", "check_args", "default_budget",
           "default_num_fences", "main", "parse_args", "parse_seeds", "run", "train"]

#: flags that may be given together with --resume (the rest come from the run's config.json)
RESUME_FLAGS = frozenset({"resume", "total_timesteps", "progress_bar", "evaluate", "mc_fences",
                          "mc_steps", "optimize_restarts", "optimize_iterations", "overwrite",
                          "report_workers",
                          "torch_threads", "checkpoint_every"})
# DEFAULT_BUDGET / DEFAULT_TOTAL_TIMESTEPS (agents.training.base), robot-steps trained for by
# default. Against full_knowledge on the default fence the policy reaches the sweep within
# about 80,000 steps (98.5% of the optimum) and leaves it for the optimum's turns after 100,000
# to 400,000 more, in 4 of 5 seeds of 1,000,000-step runs (with 500,000, whose learning rate
# anneals twice as fast, seeds 0 and 1 stayed below FindP, docs/results/training.md, Budget);
# against
# full_knowledge_timed (strike episodes) the value keeps rising until the learning rate has
# annealed, since the strong objective rewards small turn probabilities at a few states only.


def algorithms() -> tuple[str, ...]:
    """The values of ``--algorithm``: ``auto`` and every registered trainer
    (:mod:`agents.training.registry`)."""
    return ("auto", *trainer_names())


def __getattr__(name: str) -> Any:
    """Names of earlier versions, now read off the registry: ``ALGORITHMS`` (the values of
    ``--algorithm``) and ``MARL_ALGORITHMS`` (the team trainers)."""
    if name == "ALGORITHMS":
        return algorithms()
    if name == "MARL_ALGORITHMS":
        return tuple(t.name for t in registered() if t.team)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _registered_trainer(name: str) -> BaseTrainer | None:
    """The trainer registered as ``name``, or None (a bad name: check_args names it)."""
    return trainer_of(name) if name in trainer_names() else None


def default_num_fences(num_robots: int, episodes: str = "arrivals",
                       algorithm: str = "sb3-ppo") -> int:
    """The fences ``--num-fences 0`` stands for: ``ceil(96 / k)``, in strike episodes capped at 32.

    With aggregated PPO in arrival episodes ``ceil(192 / k)`` (:data:`AGGREGATED_SUB_ENVIRONMENTS`)
    and at most 64 (:data:`AGGREGATED_MAX_FENCES`) for two or three robots, 32 for one robot
    (:data:`AGGREGATED_ONE_ROBOT_FENCES`) and ``ceil(128 / k)`` for four or more
    (:data:`AGGREGATED_MANY_ROBOTS_SUB_ENVIRONMENTS`): a fence sees one intruder per step (at
    the default attack rate) whatever k, so a robot's sample carries 1/k of an intruder
    outcome, and with one robot 192 fences made updates of three times the default fence's
    outcomes and a third of its updates per budget; the three one-robot scenarios of the suite
    ended lower than with SB3 (docs/results/aggregated.md), higher with 64 fences and higher
    still with 32;
    ``k8`` ended higher with 16 fences than with 24.

    The budget counts robot-steps over all sub-environments, so a fixed number of fences would
    buy fewer, larger PPO updates with more robots per fence (8 robots x 32 fences: 6 updates of
    100,000 steps, against 16 on the default fence). About 96 sub-environments for every k keep
    the default fence's updates per budget and its samples per update; with one robot and 32
    fences an update had too few samples of the rare turns by which the optimum against the
    full-knowledge intruder differs from the sweep (``k1`` stayed at the sweep, 96 fences beat
    FindP). Strike episodes keep the cap of 32 fences they were measured with, with either
    trainer: with aggregated PPO's 192 sub-environments one robot's section (``d16``, ``k1``)
    got a sixth of the updates, and 3 of 5 ``d16`` seeds stopped at 77-83% of the optimum
    (with 32 fences both tried seeds reached 99.9%, docs/results/timed.md).
    """
    return trainer_of(algorithm).num_fences(num_robots, episodes)


def default_budget(intruder: str) -> int:
    """The robot-steps ``--total-timesteps 0`` stands for when training against ``intruder``."""
    return DEFAULT_BUDGET.get(intruder, DEFAULT_TOTAL_TIMESTEPS)


#: bounds of what train.py accepts (beyond the fence model's own checks): larger values would
#: exhaust memory or take days; each is stated in docs/training.md
LIMITS: dict[str, tuple[int, int]] = {
    "num_segments": (1, 65_536), "num_robots": (1, 1024), "tau": (0, 64),
    "penetration_time": (1, 1024), "num_fences": (0, 65_536), "max_cycles": (1, 10**9),
    "total_timesteps": (0, 10**11), "n_steps": (1, 1 << 20), "batch_size": (0, 1 << 24),
    "n_epochs": (1, 1000), "hidden_size": (1, MAX_HIDDEN_SIZE), "num_layers": (0, MAX_NUM_LAYERS),
    "torch_threads": (1, 256), "refresh_every": (1, 10**9), "checkpoint_every": (1, 10**11),
    "seed": (0, 2**32 - 1), "mc_fences": (1, 10**6), "mc_steps": (1, 10**6),
    "optimize_restarts": (2, 4096), "optimize_iterations": (1, 10**6),
    "report_workers": (1, 256), "patience": (-1, MAX_PATIENCE),
}
#: section length and sub-environments x rollout length x observation size the trainer takes
MAX_SECTION_LENGTH = 256
MAX_ROLLOUT_FLOATS = 1 << 27  # 512 MiB of float32 observations in the rollout buffer
_FIELDS: dict[str, dataclasses.Field[Any]] = {f.name: f for f in dataclasses.fields(Args)}
_TYPES: dict[str, Any] = typing.get_type_hints(Args)


def _kind(name: str) -> tuple[type, bool]:
    """The type of :class:`Args` field ``name`` and whether it may be automatic (None)."""
    hint = _TYPES[name]
    members = [member for member in typing.get_args(hint) if member is not type(None)]
    if members:  # ``X | None``
        return members[0], True
    return hint, False


def flag(name: str) -> str:
    """The flag of an :class:`Args` field (``learning_rate`` -> ``--learning-rate``)."""
    return "--" + name.replace("_", "-")


def error_flag(err: ParameterError) -> str:
    """The flag a :class:`ParameterError` of this module is about (its parameter is a field)."""
    known = err.parameter in _FIELDS or err.parameter in SEED_FLAGS
    return flag(err.parameter) if known else err.parameter


# ----------------------------------------------------------------------------- arguments
class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``PROG: error: MESSAGE`` (no usage block), exit 2."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())}\n")


def _int(text: str) -> int:
    try:
        return int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def _or_auto(convert: Callable[[str], Any], auto: Any = None) -> Callable[[str], Any]:
    """``convert``, with ``auto`` read as ``auto`` (None: an automatic setting)."""
    def parse(text: str) -> Any:
        return auto if text.strip().lower() == "auto" else convert(text)

    parse.__name__ = getattr(convert, "__name__", "value")
    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one flag per :class:`Args` field (``--snake-case``), plus ``--dry-run``.

    Flags have no argparse default (``argparse.SUPPRESS``): the namespace holds exactly the
    flags given, which is how ``--resume`` tells given flags from the run's saved ones. The
    defaults are the dataclass's, shown in the help; an automatic setting takes ``auto``.
    """
    for f in dataclasses.fields(Args):
        # the fence's flags are named by their one table (agents.fence_args), the rest by field
        name = FENCE_FLAGS[f.name].flag if f.name in FENCE_FLAGS else flag(f.name)
        kind, automatic = _kind(f.name)
        default = "auto" if automatic and f.default is None else repr(f.default)
        helptext = f"{f.metadata.get('help', '')} (default: {default})".replace("%", "%%")
        if kind is bool:
            parser.add_argument(name, dest=f.name, action=argparse.BooleanOptionalAction,
                                default=argparse.SUPPRESS, help=helptext)
        else:
            converters: dict[type, Callable[[str], Any]] = {int: _int, float: _float, str: str}
            convert = _or_auto(converters[kind]) if automatic else converters[kind]
            if f.name in AUTOMATIC_COUNTS:
                convert = _or_auto(converters[kind], 0)
            parser.add_argument(name, dest=f.name, type=convert,
                                default=argparse.SUPPRESS, help=helptext,
                                metavar=f.name.upper())
    parser.add_argument("--seeds", dest="seeds", type=str, default=argparse.SUPPRESS,
                        metavar="SEEDS",
                        help="comma-separated seeds (e.g. 0,1,2,3,4): one run per seed, each "
                             "its own run folder, then one summary folder with every seed's "
                             "exact value and share of the optimum and their median, IQM and "
                             f"95%% bootstrap interval; at most {MAX_SEEDS}; not with --seed "
                             "or --resume")
    parser.add_argument("--workers", dest="workers", type=_int, default=argparse.SUPPRESS,
                        metavar="WORKERS",
                        help="with --seeds: runs trained at once, each in its own process "
                             "(default: 1, in sequence)")
    parser.add_argument("--dry-run", dest="dry_run", action="store_true",
                        default=argparse.SUPPRESS,
                        help="check every setting (and the run folder of --resume), print them "
                             "as JSON and stop without writing anything")


def build_parser(prog: str = "train.py") -> argparse.ArgumentParser:
    """The parser of ``train.py`` (one-line errors, exit status 2)."""
    parser = _Parser(prog=prog, description=(__doc__ or "").split("\n\n")[0])
    add_arguments(parser)
    return parser


def _check_type(name: str, value: object, where: str) -> Any:
    """``value`` as the type of field ``name``, or :class:`ParameterError` naming ``where``."""
    kind, automatic = _kind(name)
    if value is None and automatic:
        return None
    ok = isinstance(value, kind) and not (kind is not bool and isinstance(value, bool))
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if not ok:
        raise ParameterError(name, f"{where}: {name} must be {kind.__name__}, got {value!r}")
    return value


#: settings that are gone, with the value that means today's behaviour
#: (:data:`agents.training.settings.REMOVED_SETTINGS`)
_REMOVED_SETTINGS = REMOVED_SETTINGS


def _resume_args(given: dict[str, Any]) -> Args:
    """Settings of a resumed run: the saved config, with the flags of :data:`RESUME_FLAGS`."""
    run_dir = given["resume"]
    config = read_config(run_dir, "resume")
    where = str(Path(run_dir) / CONFIG)
    saved = dict(config["args"])
    # Settings of earlier versions: dropped at their old defaults (the behaviour is kept);
    # another value is training today's trainer cannot continue.
    for name, default in _REMOVED_SETTINGS.items():
        if name in saved and saved[name] == default:
            del saved[name]
        elif name in saved:
            raise ParameterError("resume", (
                f"{where}: {name}={saved[name]!r}, a setting that is gone (only "
                f"{name}={default!r} can be resumed)"))
    saved.setdefault("timed_episodes", "arrivals")  # runs made before strike episodes
    saved.setdefault("algorithm", "sb3-ppo")  # runs made before --algorithm
    saved.setdefault("policy_head", "softmax")  # runs made before the certain head
    saved.setdefault("certainty", 0.01)
    saved.setdefault("policy_sharing", "shared")  # runs made before --policy-sharing auto
    saved.setdefault("patience", -1)  # runs made before patient strike episodes
    before_exploration = "init_straight" not in saved  # a run of an earlier version
    if before_exploration or not _settings_resolved(config):
        # saved before config.json held the resolved settings: 0 meant automatic
        for name in ("gamma", "gae_lambda"):
            if saved.get(name) == 0:
                saved[name] = None
    unknown = sorted(set(saved) - set(_FIELDS))
    if unknown:
        raise ParameterError("resume", f"{where}: unknown settings {unknown[:3]}")
    values = {name: _check_type(name, value, where) for name, value in saved.items()}
    clash = sorted(set(given) - RESUME_FLAGS)
    if clash:
        raise ParameterError(clash[0], (
            f"with --resume only {', '.join(flag(n) for n in sorted(RESUME_FLAGS))} may be given "
            f"(the rest come from {where}), got {', '.join(flag(n) for n in clash)}"))
    if given.get("total_timesteps") in (0, None):  # "the default budget": the run's own
        given = {k: v for k, v in given.items() if k != "total_timesteps"}
    values.update(given)
    args = Args(**values)
    if before_exploration:  # that version's automatic settings, not today's
        args = dataclasses.replace(args, init_straight=0.5)
        if episode_kind(args) == "arrivals":
            args = dataclasses.replace(
                args, gamma=0.95 if args.gamma is None else args.gamma,
                gae_lambda=0.9 if args.gae_lambda is None else args.gae_lambda)
    if _lambda_follows_penetration_time(args) and "discounting" not in config:
        # saved before aggregated PPO's lambda followed t (and before runs recorded it)
        args = dataclasses.replace(args, gae_lambda=DEFAULT_GAE_LAMBDA)
    return args


def _settings_resolved(config: dict[str, Any]) -> bool:
    """Whether a config.json's ``args`` hold resolved settings (:data:`RESOLVED_MARK`)."""
    record = config.get("ppo")
    return isinstance(record, dict) and record.get(RESOLVED_MARK) is True


def args_from_namespace(namespace: argparse.Namespace) -> Args:
    """:class:`Args` from a namespace of :func:`add_arguments` (merging a resumed run's config)."""
    given = {k: v for k, v in vars(namespace).items() if k in _FIELDS}
    if "resume" in given and not str(given["resume"]).strip():  # not a fresh run in disguise
        raise ParameterError("resume", f"resume needs the path of a run folder, got "
                                       f"{given['resume']!r}")
    if given.get("resume"):
        return _resume_args(given)
    return Args(**given)


def _check_finite(name: str, value: float, low: float, high: float, *, open_low: bool) -> None:
    ok = math.isfinite(value) and (value > low if open_low else value >= low) and value <= high
    if not ok:
        bracket = "(" if open_low else "["
        raise ParameterError(name, f"{name} must be a finite number in {bracket}{low:g}, "
                                   f"{high:g}], got {value!r}")


def check_args(args: Args) -> None:
    """Check every setting; raise :class:`ParameterError` naming the first bad field.

    Nothing is written. For a resumed run the run folder is checked by :func:`train` (and by
    ``--dry-run``) before anything is written.
    """
    for name in _FIELDS:
        _check_type(name, getattr(args, name), "Args")
    check_patience_bound(args.patience)  # before LIMITS: its message says why H is bounded
    for name, (low, high) in LIMITS.items():
        value = getattr(args, name)
        if value is not None and not low <= value <= high:  # None: automatic
            raise ParameterError(name, f"{name} must be an integer in [{low}, {high}], "
                                       f"got {value!r}")
    if args.topology not in TOPOLOGIES:
        raise ParameterError("topology", f"topology must be one of {TOPOLOGIES}, "
                                         f"got {args.topology!r}")
    try:
        model = _fence(args)
    except ParameterError:
        raise
    except ValueError as err:  # a rule between fields (N divisible by k): N is what to change
        raise ParameterError("num_segments", str(err)) from None
    longest = max(model.territory_lengths)
    if longest > MAX_SECTION_LENGTH:
        raise ParameterError("num_segments", (
            f"territories of up to {longest} segments; the trainer takes at most "
            f"{MAX_SECTION_LENGTH}"))
    if args.algorithm not in algorithms():
        raise ParameterError("algorithm", f"algorithm must be one of {algorithms()}, "
                                          f"got {args.algorithm!r}")
    if args.overlap < 0:
        raise ParameterError("overlap", f"overlap must be an integer >= 0, got {args.overlap!r}")
    # the trainer's own rules; ``auto`` checked as the trainer it resolves to (the trainer
    # sees ``args.algorithm == "auto"``: what prepare will set for it is not asked of the user)
    trainer_of(algorithm_of(args)).check(args, model)
    if args.intruder not in (*INTRUDERS, "all"):
        raise ParameterError("intruder", f"intruder must be one of {(*INTRUDERS, 'all')}, "
                                         f"got {args.intruder!r}")
    if args.intruder == "all" and args.resume:
        raise ParameterError("intruder", "--intruder all cannot be resumed: resume each run "
                                         "folder on its own")
    if args.reward_mode not in REWARD_MODES:
        raise ParameterError("reward_mode", f"reward_mode must be one of {REWARD_MODES}, "
                                            f"got {args.reward_mode!r}")
    if args.timed_episodes not in EPISODES:
        raise ParameterError("timed_episodes", f"timed_episodes must be one of {EPISODES}, "
                                               f"got {args.timed_episodes!r}")
    if args.intruder in ("full_knowledge_timed", "all") and args.timed_episodes == "strike" \
            and args.intruder_scope != "section":
        raise ParameterError("timed_episodes", (
            "strike episodes (--timed-episodes strike, the default) need --intruder-scope "
            f"section, got {args.intruder_scope!r}; pass --timed-episodes arrivals"))
    _check_finite("strike_temperature", args.strike_temperature, 0.0, 1e3, open_low=False)
    # issue 25: the certain policy head and strike episodes with a patient intruder
    check_policy_head(policy_head_of(args), args.certainty)
    if args.patience >= 0 and episode_kind(args) != "strike":
        raise ParameterError("patience", (
            f"patience={args.patience} applies to strike episodes only (--intruder "
            f"full_knowledge_timed with --timed-episodes strike), got --intruder "
            f"{args.intruder} --timed-episodes {args.timed_episodes}"))
    if args.intruder_scope not in SCOPES:
        raise ParameterError("intruder_scope", f"intruder_scope must be one of {SCOPES}, "
                                               f"got {args.intruder_scope!r}")
    _check_finite("attack_rate", args.attack_rate, 0.0, 1.0, open_low=True)
    if args.learning_rate is not None:  # None: automatic
        _check_finite("learning_rate", args.learning_rate, 0.0, 1.0, open_low=True)
    for name in ("gamma", "gae_lambda"):  # 0 is a value (no discount / one-step advantages)
        if getattr(args, name) is not None:
            _check_finite(name, getattr(args, name), 0.0, 1.0, open_low=False)
    _check_finite("clip_range", args.clip_range, 0.0, 10.0, open_low=True)
    if args.ent_coef is not None:
        _check_finite("ent_coef", args.ent_coef, 0.0, 1e3, open_low=False)
    if args.init_straight is not None:
        _check_finite("init_straight", args.init_straight, 0.0, 1.0, open_low=True)
        if args.init_straight == 1:
            raise ParameterError("init_straight", "init_straight must be below 1 (or auto), "
                                                  "got 1.0")
    _check_finite("vf_coef", args.vf_coef, 0.0, 1e3, open_low=False)
    check_architecture(args.hidden_size, args.num_layers)
    obs_dim = longest + 4
    envs = args.num_fences * args.num_robots
    if envs > 1 << 20:
        raise ParameterError("num_fences", f"num_fences x num_robots = {envs} sub-environments; "
                                           f"at most {1 << 20}")
    if args.n_steps * envs * obs_dim > MAX_ROLLOUT_FLOATS:
        raise ParameterError("n_steps", (
            f"n_steps x sub-environments x observation size = {args.n_steps} x {envs} x "
            f"{obs_dim} floats in the rollout buffer, more than {MAX_ROLLOUT_FLOATS}"))
    # a resumed run keeps the value it trained with (then cut down to the rollout)
    if args.batch_size and envs and not args.resume and args.batch_size > args.n_steps * envs:
        raise ParameterError("batch_size", (  # was cut down to the rollout without a word
            f"batch_size={args.batch_size} is more than one rollout holds: n_steps x "
            f"sub-environments = {args.n_steps} x {envs} = {args.n_steps * envs}; give at most "
            f"that (or auto)"))
    if args.mc_fences * args.mc_steps > MAX_MONTE_CARLO_STEPS:
        raise ParameterError("mc_steps", (
            f"mc_fences x mc_steps = {args.mc_fences * args.mc_steps}; at most "
            f"{MAX_MONTE_CARLO_STEPS}"))
    check_runs_dir(args.runs_dir)
    if args.run_name:
        check_run_name(args.run_name)
    if args.overwrite and not args.resume:
        raise ParameterError("overwrite", "overwrite applies only with --resume (a new run gets "
                                          "a new folder)")


def check_runs_dir_writable(args: Args) -> None:
    """Refuse a ``runs_dir`` in which no run folder can be made, before any work.

    Probed by making and removing an empty folder in its nearest existing folder (root's
    ``os.access`` says yes even in ``/proc``); a resumed run writes in its own folder instead.
    """
    import os
    import tempfile

    if args.resume:
        return
    existing = Path(args.runs_dir)
    while not existing.exists() and existing.parent != existing:
        existing = existing.parent
    try:
        probe = tempfile.mkdtemp(prefix=".train-probe-", dir=existing)
    except OSError as err:
        raise ParameterError("runs_dir", f"runs_dir {args.runs_dir!r}: nothing can be created "
                                         f"in {str(existing)!r} ({err.strerror or err})") from None
    os.rmdir(probe)


def parse_args(argv: Sequence[str] | None = None, prog: str = "train.py") -> Args:
    """Parse and check the command line; a bad value exits with status 2 and one line."""
    parser = build_parser(prog)
    namespace = parser.parse_args(argv)
    try:
        args = args_from_namespace(namespace)
        check_args(args)
    except ParameterError as err:
        parser.error(f"argument {error_flag(err)}: {err}")
    except ValueError as err:
        parser.error(str(err))
    return args


# ----------------------------------------------------------------------------- helpers
#: the fence of a run's settings (:func:`agents.training.base.fence_of`; the name other modules and
#: tests import)
_fence = fence_of
#: what a (resumed) run starts from (:class:`agents.training.base.Plan`)
_Plan = Plan


def auto_choices(given: Args, resolved: Args) -> tuple[str, ...]:
    """One line per automatic setting of ``given`` (``auto``, or 0 for a count) with what
    ``resolved`` (``prepare(given).args``) made of it and why: printed at the start of the run
    and recorded in ``config.json`` and the report.

    >>> auto_choices(Args(), prepare(Args()).args)[0].split(" (")[0]
    'algorithm: auto -> aggregated-ppo'
    """
    model = _fence(resolved)
    coupled = not model.is_partition
    marl = trainer_of(resolved.algorithm).team
    intruder = resolved.intruder
    lines: list[str] = []
    if given.algorithm == "auto":
        if marl and coupled:
            why = ("a coupled fence (territories, overlap or sensing beyond the segment): "
                   "MAPPO, the learner measured best on coupled fences, docs/results/teams.md")
        elif marl:
            why = "--observe team or --policy-sharing per-robot: settings of the MARL trainers"
        elif coupled:
            why = ("sensing on the ring, where the MARL trainers do not train: SB3's shared "
                   "table, intruders on the whole fence, team rewards")
        elif resolved.algorithm == "aggregated-ppo":
            why = (f"the paper's layout against {intruder}: aggregated PPO reaches SB3's final "
                   f"share in less time, docs/results/trainer-speed.md")
        else:
            why = (f"the paper's layout against {intruder}: aggregated PPO is the default "
                   f"against {', '.join(AGGREGATED_INTRUDERS)} and full_knowledge_timed only")
        lines.append(f"algorithm: auto -> {resolved.algorithm} ({why})")
    if marl:
        from agents.training.marl import AUTO_TEAM_JOINT_STATES, joint_state_bound

        k = model.num_robots
        if given.observe == "auto":
            bound = joint_state_bound(model)
            if resolved.observe == "team":
                why = (f"k = {k} robots with at most {bound:,} joint states, within "
                       f"{AUTO_TEAM_JOINT_STATES:,}, against {intruder}: a joint policy")
            elif k == 1:
                why = "one robot"
            elif bound > AUTO_TEAM_JOINT_STATES:
                why = (f"up to {bound:,} joint states, beyond the {AUTO_TEAM_JOINT_STATES:,} "
                       f"a joint policy is trained on")
            else:
                why = (f"against {intruder} team observations were not measured better "
                       f"(docs/results/teams.md)")
            lines.append(f"observe: auto -> {resolved.observe} ({why})")
        if given.policy_sharing == "auto":
            why = ("own observations under independent draws: one actor per robot"
                   if resolved.policy_sharing == "per-robot" else "one actor for every robot")
            lines.append(f"policy sharing: auto -> {resolved.policy_sharing} ({why})")
    if given.policy_head == "auto":
        why = ("strike episodes: choices that can be exactly certain"
               if resolved.policy_head == "certain" else "P(straight) a softmax")
        lines.append(f"policy head: auto -> {resolved.policy_head} ({why})")
    automatic = [name for name in AUTOMATIC_SETTINGS if getattr(given, name) is None]
    shown = [f"{name} {getattr(resolved, name):g}" for name in automatic
             if getattr(resolved, name) is not None]
    if shown:  # a trainer that reads no PPO settings leaves them automatic: nothing to say
        if "init_straight" in automatic and resolved.init_straight is None:
            shown.append("init_straight SB3's initialisation (about 0.5)")
        lines.append(f"ppo settings: auto -> {', '.join(shown)} ({resolved.algorithm}'s, "
                     f"{episode_kind(resolved)} episodes)")
    if given.total_timesteps == 0 and resolved.total_timesteps:
        lines.append(f"budget: {resolved.total_timesteps:,} robot-steps "
                     f"(--total-timesteps auto: the default of {resolved.algorithm} against "
                     f"{intruder})")
    if given.num_fences == 0:
        lines.append(f"fences: {resolved.num_fences} copies in parallel "
                     f"({resolved.num_fences * model.num_robots} robots per step)")
    return tuple(lines)


def _resolve(args: Args) -> Args:
    """For a resume, the run's saved settings with ``args``' resume flags; else ``args``."""
    if not args.resume:
        return args
    given = {name: getattr(args, name) for name in RESUME_FLAGS}
    return _resume_args(given)


def prepare(args: Args, *, dry_run: bool = False) -> _Plan:
    """Check the settings and, for ``--resume``, every file that will be read; write nothing.

    A resumed run folder is locked for this process first (one writer at a time, refused at
    once if another holds it); :func:`train_plan` releases it, as does a failed check here.
    With ``dry_run`` the folder is only checked as the lock would check it
    (:func:`agents.runs.check_run_dir`): no lock file written, no interrupted update finished,
    no stale temporary removed, so that a dry run writes nothing at all.

    Raises
    ------
    ParameterError
        Naming the setting (or ``resume`` for a bad run folder), one-line message.
    """
    if args.resume and dry_run:
        check_run_dir(args.resume, "resume")
    elif args.resume:
        lock_run_dir(args.resume, "train.py --resume", "resume")
    try:
        plan = _prepare(args)
        if not args.resume:  # a resumed run's choices were made (and recorded) at its start
            plan = dataclasses.replace(plan, choices=auto_choices(args, plan.args))
        return plan
    except BaseException:
        release_run_locks()
        raise


def _prepare(args: Args) -> Plan:
    """What every run's settings go through, then the trainer's own plan
    (:meth:`BaseTrainer.plan`)."""
    args = _resolve(args)
    if args.algorithm == "auto" and args.intruder != "all":  # the run records its trainer
        algorithm = algorithm_of(args)
        chosen = _registered_trainer(algorithm)
        if chosen is not None:
            args = chosen.auto_settings(args)
        args = dataclasses.replace(args, algorithm=algorithm)
    if args.policy_head == "auto" and args.intruder != "all":  # the run records its head
        args = dataclasses.replace(args, policy_head=policy_head_of(args))
    if args.num_fences == 0 and isinstance(args.num_robots, int) and args.num_robots >= 1:
        trainer = _registered_trainer(algorithm_of(args)) or trainer_of("sb3-ppo")
        args = dataclasses.replace(args, num_fences=trainer.num_fences(
            args.num_robots, episode_kind(args)))
    check_args(args)
    if args.intruder == "all":
        raise ParameterError("intruder", "train() runs one intruder model; 'all' is the command "
                                         "line's loop over them")
    trainer = trainer_of(args.algorithm)
    return trainer.plan(trainer.resolve(args, _fence(args)))


#: the built-in trainers of ``--algorithm``, each in its own module
#: (:mod:`~agents.training.sb3_ppo`, :mod:`~agents.training.aggregated_trainer`,
#: :mod:`~agents.training.marl_trainer`), one line each (a new trainer: its module, with a
#: :class:`~agents.training.base.BaseTrainer` subclass, and one line here)
register(SB3PPO())
register(AggregatedPPO())
register(MarlTrainer("ippo", "TorchRL's independent multi-agent PPO (one critic per robot)"))
register(MarlTrainer("mappo", "TorchRL's multi-agent PPO with a centralised critic"))
#: the built-in single-policy trainers' ``--learning-rate`` and ``--batch-size`` automatic values
#: (their :attr:`BaseTrainer.learning_rate` / :attr:`BaseTrainer.batch_size`)
DEFAULT_STEP_SETTINGS: dict[str, tuple[float, int]] = {
    t.name: (t.learning_rate, t.batch_size) for t in registered() if not t.team}


# ----------------------------------------------------------------------------- training
def train(args: Args, on_update: Callable[[UpdateInfo], None] | None = None,
          report: ReportWriter | None = None) -> TrainResult:
    """Run (or resume) one training run and return where it is and what it learned.

    Parameters
    ----------
    args : Args
        The settings. With ``args.resume`` set, the run folder's saved settings are used,
        except the fields of :data:`RESUME_FLAGS`, which are taken from ``args``.
    on_update : callable, optional
        Called with an :class:`UpdateInfo` before the first PPO update and after every one.
        An exception it raises stops training (a checkpoint is written first) and propagates.
    report : ReportWriter, optional
        Writes the evaluation's report into the run folder (``train.py`` and ``fence-patrol
        train`` hand :data:`fence_patrol.reports.evaluation.REPORT_WRITER`); without it the
        evaluation of ``args.evaluate`` is only returned.

    Returns
    -------
    TrainResult

    Raises
    ------
    ParameterError
        For a bad setting or a bad run folder to resume, before anything is written.
    """
    return train_plan(prepare(args), on_update, report)


def train_plan(plan: Plan, on_update: Callable[[UpdateInfo], None] | None = None,
               report: ReportWriter | None = None) -> TrainResult:
    """:func:`train` of settings :func:`prepare` has checked (they are not checked again): the
    run's trainer (:meth:`BaseTrainer.train`), then the run folder's lock released."""
    try:
        return trainer_of(plan.args.algorithm).train(plan, on_update, report)
    finally:
        release_run_locks()


class PatrolPPO:
    """This module's trainer as a :class:`~agents.training.base.Trainer` (settings: Args)."""

    name = "ppo"

    def __init__(self, report: ReportWriter | None = None) -> None:
        self.report = report

    def train(self, settings: Args,
              on_update: Callable[[UpdateInfo], None] | None = None) -> TrainResult:
        """:func:`train` with this trainer's report writer."""
        return train(settings, on_update, self.report)

    def resume(self, run_dir: str | Path, settings: Args | None = None,
               on_update: Callable[[UpdateInfo], None] | None = None) -> TrainResult:
        """Continue the run in ``run_dir``; of ``settings`` only :data:`RESUME_FLAGS` count."""
        base = settings or Args(total_timesteps=0)
        given = {name: getattr(base, name) for name in RESUME_FLAGS}
        given["resume"] = str(run_dir)
        return train(_resume_args(given), on_update, self.report)

    def learned_table(self, result: TrainerResult) -> NDArray[np.float64]:
        """The final policy's straight-probabilities ``(d, 2)``."""
        return learned_table(result)


#: the patrol PPO without a report writer (``PatrolPPO(report=...)`` for one)
PATROL_PPO: Trainer[Args] = PatrolPPO()


class MarlPPO(PatrolPPO):
    """IPPO / MAPPO as a :class:`~agents.training.base.Trainer` (settings: ``Args`` with
    ``algorithm`` ippo or mappo): train.py's path; :meth:`learned_table` reads robot 0's table
    ``(d_0, 2)``, ``result.team_tables`` holds every robot's."""

    name = "marl"


#: the MARL trainers' facade (it lived in agents.training.marl, which no longer imports this
#: module)
MARL_PPO: Trainer[Args] = MarlPPO()


# ----------------------------------------------------------------------------- seeds
#: the flags of the multi-seed loop (not settings of one run, so not fields of Args)
SEED_FLAGS = frozenset({"seeds", "workers"})
#: the most seeds (and worker processes) one ``--seeds`` takes
MAX_SEEDS = 64


@dataclass(frozen=True)
class SeedRun:
    """One finished run of ``--seeds``: what a :data:`SeedsSummaryWriter` reads."""

    intruder: str
    seed: int
    run_dir: Path


#: writes the summary of the runs of ``--seeds`` into a new folder of ``runs_dir`` and returns
#: it: ``(runs, runs_dir, name, prefix) -> folder``, the folder ``name`` or, for an empty
#: name, ``<prefix>__<time>-<pid>-<random>`` (:func:`agents.runs.create_run_dir`); train.py
#: hands :func:`fence_patrol.experiments.seeds.write_seeds_summary` (agents does not import it)
SeedsSummaryWriter = Callable[[Sequence[SeedRun], Path, str, str], Path]


def parse_seeds(text: object) -> tuple[int, ...]:
    """The seeds of ``--seeds`` (``"0,1,2"``): distinct integers in the range of ``--seed``.

    Raises
    ------
    ParameterError
        ``seeds``, for an empty list, a non-integer, a negative or too large seed, a duplicate
        or more than :data:`MAX_SEEDS` seeds.
    """
    low, high = LIMITS["seed"]
    parts = [part.strip() for part in str(text).split(",")]
    if not str(text).strip() or any(not part for part in parts):
        raise ParameterError("seeds", f"seeds must be comma-separated integers, e.g. 0,1,2, "
                                      f"got {text!r}")
    seeds = []
    for part in parts:
        try:
            seed = int(part, 10)
        except ValueError:
            raise ParameterError("seeds", f"seeds must be comma-separated integers, got "
                                          f"{part!r} in {text!r}") from None
        if not low <= seed <= high:
            raise ParameterError("seeds", f"every seed must be an integer in [{low}, {high}], "
                                          f"got {seed} in {text!r}")
        seeds.append(seed)
    duplicates = sorted({s for s in seeds if seeds.count(s) > 1})
    if duplicates:
        raise ParameterError("seeds", f"seeds must be distinct, got {duplicates[0]} twice in "
                                      f"{text!r}")
    if len(seeds) > MAX_SEEDS:
        raise ParameterError("seeds", f"at most {MAX_SEEDS} seeds, got {len(seeds)}")
    return tuple(seeds)


def _seed_loop(namespace: argparse.Namespace) -> tuple[tuple[int, ...], int]:
    """``(seeds, workers)`` of ``--seeds`` / ``--workers``; ``((), 1)`` without ``--seeds``."""
    given = vars(namespace)
    if "seeds" not in given:
        if "workers" in given:
            raise ParameterError("workers", "workers applies only with --seeds (one run uses "
                                            "--report-workers and --torch-threads)")
        return (), 1
    for other in ("seed", "resume"):
        if other in given:
            raise ParameterError("seeds", f"--seeds runs one training per seed: it cannot be "
                                          f"given with {flag(other)}")
    seeds = parse_seeds(given["seeds"])
    workers = given.get("workers", 1)
    if isinstance(workers, bool) or not isinstance(workers, int) \
            or not 1 <= workers <= MAX_SEEDS:
        raise ParameterError("workers", f"workers must be an integer in [1, {MAX_SEEDS}], got "
                                        f"{workers!r}")
    return seeds, workers


def _train_in_worker(plan: _Plan, report: ReportWriter | None) -> tuple[Path, float]:
    """One run of a ``--workers`` pool (in its own process): ``(run folder, exact value)``."""
    result = train_plan(plan, report=report)
    return result.run_dir, result.exact_value


def seeds_summary_name(args: Args) -> str:
    """The summary folder's name for ``--run-name`` (``<name>__seeds``), or its prefix."""
    if args.run_name:
        return f"{args.run_name}__seeds"
    return f"{env_name(args)}__{args.intruder}__seeds"


# ----------------------------------------------------------------------------- command line
#: the numba kernels (``cache=True``: compiled on a first call, then loaded from numba's
#: cache) that runs call before their first step shows: the exact ppd, and each run's trainer's
#: own (:meth:`BaseTrainer.kernels`: aggregated PPO's fused update on CPU, the section
#: report's Monte Carlo)
_PPD_KERNELS = ("analytic.ppd._ppd_steps",)
#: seconds one of them takes to compile (with the kernels it calls): a cold default run
#: (``NUMBA_CACHE_DIR`` a new folder) took 93 s against 69 s warm on the 2 shared cores, 23 s
#: for its six; the first ``make run`` was measured at about 50 s before its first update
SECONDS_PER_KERNEL = 5.0


def _compiling_note(runs: Sequence[Args]) -> str | None:
    """The first-run note (:func:`agents.training.base.compiling_note`) for these runs."""
    from agents.training.base import compiling_note

    kernels = dict.fromkeys(_PPD_KERNELS)  # each kernel once, in order
    for args in runs:
        kernels.update(dict.fromkeys(trainer_of(args.algorithm).kernels(args)))
    try:
        return compiling_note(list(kernels), SECONDS_PER_KERNEL)
    except (ImportError, AttributeError, ValueError):  # a kernel renamed: say nothing
        return None


def run(namespace: argparse.Namespace, report: ReportWriter | None = None,
        summary: SeedsSummaryWriter | None = None) -> int:
    """Run ``train.py`` (or ``fence-patrol train``) from parsed flags of :func:`add_arguments`.

    Every run's settings are checked once, all before the first run starts; ``report`` writes
    each run's evaluation report (see :func:`train`). With ``--seeds`` every job runs once per
    seed (``--workers`` at once), and ``summary`` writes their summary at the end.

    Raises
    ------
    ParameterError
        Naming the setting, for a bad value or run folder (the caller prints it as one line).
    """
    seeds, workers = _seed_loop(namespace)
    args = args_from_namespace(namespace)
    if args.intruder == "all":  # the loop's own rules; each run is checked by prepare
        check_args(args)
    trainer = _registered_trainer(algorithm_of(args))  # a bad name: prepare names it
    every = trainer.intruders() if trainer is not None else INTRUDERS
    intruders = every if args.intruder == "all" else (args.intruder,)
    jobs = [dataclasses.replace(args, intruder=intruder,
                                run_name=(f"{args.run_name}__{intruder}"
                                          if args.run_name and args.intruder == "all"
                                          else args.run_name))
            for intruder in intruders]
    if seeds:  # one job per intruder and seed; a named run gets the seed in its name
        jobs = [dataclasses.replace(job, seed=seed, run_name=(
                    f"{job.run_name}__seed{seed}" if job.run_name else ""))
                for job in jobs for seed in seeds]
        target = Path(args.runs_dir) / seeds_summary_name(args)
        if args.run_name and target.exists():  # refused now, not after the training
            raise ParameterError("run_name", f"summary folder {str(target)!r} exists; choose "
                                             f"another --run-name")
    # every run checked before the first starts (a dry run writes nothing)
    plans = [prepare(job, dry_run=bool(getattr(namespace, "dry_run", False))) for job in jobs]
    if not getattr(namespace, "dry_run", False):  # a dry run writes nothing, not even a probe
        for plan in plans:
            check_runs_dir_writable(plan.args)
    dry_run = getattr(namespace, "dry_run", False)
    # what every automatic setting became, before anything runs: on stdout beside the run
    # folder (stderr keeps its one line per error), on stderr for a dry run (stdout is JSON)
    shown = sys.stderr if dry_run else sys.stdout
    for plan in plans:
        label = plan.args.intruder if len(plans) > len(seeds or (0,)) else ""
        label += f" seed {plan.args.seed}" if seeds else ""
        for line in plan.choices:
            print(f"{label.strip()}: {line}" if label else line, file=shown)
    if not dry_run:
        note = _compiling_note([p.args for p in plans])
        if note is not None:  # the first run compiles numba's kernels before its first step
            print(note, flush=True)
    sys.stdout.flush()
    if getattr(namespace, "dry_run", False):
        print(json.dumps([dataclasses.asdict(p.args) for p in plans], indent=2))
        return 0
    lines = []
    finished: list[SeedRun] = []
    for job, (run_dir, value) in zip(jobs, _train_jobs(plans, report, workers), strict=False):
        if run_dir is None:  # interrupted
            return 130
        print(f"run folder: {run_dir}")
        if (run_dir / "report.md").is_file():
            print(f"report: {run_dir / 'report.md'}, {run_dir / 'report.html'}")
        seed = f" seed {job.seed}" if seeds else ""
        lines.append(f"{job.intruder:>22}{seed}: exact value {value:.4f}")
        finished.append(SeedRun(job.intruder, job.seed, run_dir))
    if len(jobs) > 1:
        print("\n".join(lines))
    if seeds and summary is not None:
        name = seeds_summary_name(args)
        folder = summary(finished, Path(args.runs_dir), name if args.run_name else "", name)
        print(f"seeds summary: {folder / 'summary.md'}, {folder / 'summary.json'}")
    return 0


def _train_jobs(plans: Sequence[_Plan], report: ReportWriter | None, workers: int
                ) -> typing.Iterator[tuple[Path | None, float]]:
    """Train ``plans`` in order (``workers`` 1) or in a pool of spawned processes, yielding
    ``(run folder, exact value)`` in the plans' order; ``(None, nan)`` once, after Ctrl-C."""
    if workers == 1 or len(plans) == 1:
        for plan in plans:
            try:
                result = train_plan(plan, report=report)
            except TrainingInterrupted as stop:
                print(f"interrupted; continue with --resume {stop.run_dir}" if stop.checkpointed
                      else "interrupted before anything was learned; no run folder kept",
                      file=sys.stderr)
                yield None, math.nan
                return
            yield result.run_dir, result.exact_value
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from agents.evaluation import stop_executor

    # spawn: no fork of a process holding torch's threads (as the report's pool)
    pool = ProcessPoolExecutor(max_workers=min(workers, len(plans)),
                               mp_context=multiprocessing.get_context("spawn"))
    try:
        futures = [pool.submit(_train_in_worker, plan, report) for plan in plans]
        for future in futures:
            yield future.result()
    except KeyboardInterrupt:
        stop_executor(pool)
        print("interrupted; the unfinished runs of --seeds can be continued with --resume "
              "where they saved a checkpoint", file=sys.stderr)
        yield None, math.nan
    except BaseException:
        stop_executor(pool)
        raise
    finally:
        pool.shutdown(cancel_futures=True)


def main(argv: Sequence[str] | None = None, prog: str = "train.py",
         report: ReportWriter | None = None, summary: SeedsSummaryWriter | None = None) -> int:
    """``train.py``'s command line; return the exit status (2 and one line for bad input).

    ``summary`` writes the summary of ``--seeds`` (without it the seeds only train).
    """
    parser = build_parser(prog)
    namespace = parser.parse_args(argv)
    try:
        return run(namespace, report, summary)
    except ParameterError as err:
        parser.error(f"argument {error_flag(err)}: {err}")
    except ValueError as err:
        parser.error(str(err))
    except OSError as err:  # a full disk, a folder made read-only while training, ...
        parser.error(str(err))
    except KeyboardInterrupt:  # outside training (checks, the report): one line, no traceback
        print(f"{prog}: interrupted (Ctrl-C)", file=sys.stderr)
        return 130

