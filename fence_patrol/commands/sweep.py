"""``fence-patrol sweep``: train across scenarios x intruders x seeds on Ray Tune."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from analytic.errors import ParameterError
from fence_patrol.commands.common import CliError, check_out_folder
from fence_patrol.experiments.scenarios import (
    CoupledScenario,
    Scenario,
    parse_scenarios,
    resolve_patience,
    scenario_choices,
)

HELP = "train across scenarios x intruders x seeds as Ray Tune trials (local or a cluster)"
DESCRIPTION = (
    "One training run (train.py) per scenario x intruder x seed, each a Ray Tune trial using "
    "1 CPU. Without --address a local Ray starts on this machine; with --address it joins a "
    "running cluster (ray start --head, then ray start --address=HOST:PORT on the others). "
    "Re-running the same command continues an interrupted sweep. Writes OUT/summary.json, "
    "OUT/report.md and OUT/report.html (docs/sweeps.md).")


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}"
                                         ) from None
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError(f"expected integers >= 0, got {text!r}")
    return values


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fence-patrol sweep``."""
    parser.add_argument("--scenarios", default="default", metavar="A,B",
                        help="scenarios (default: default): " + scenario_choices()
                             + "; the coupled ones train with --train-option algorithm=mappo "
                               "by default")
    parser.add_argument("--intruders", default=None, metavar="I,J",
                        help="intruders trained against (default: each scenario's own): "
                             "random, full_knowledge, full_knowledge_timed")
    parser.add_argument("--seeds", type=_int_list, default=[0, 1, 2], metavar="S,T",
                        help="seeds (default 0,1,2)")
    parser.add_argument("--total-timesteps", type=_positive, default=None, metavar="N",
                        help="robot-steps per trial (default: train.py's)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="sweep folder: run folders, Ray's files, summary and report")
    parser.add_argument("--address", default=None, metavar="ADDR",
                        help="join this Ray cluster (HOST:PORT or 'auto'); default: local Ray")
    parser.add_argument("--num-cpus", type=_positive, default=None, metavar="N",
                        help="CPUs of the local Ray (default: all); one trial per CPU")
    parser.add_argument("--trainer", choices=("train", "toy"), default="train",
                        help="train: PPO (train.py); toy: a stand-in that costs nothing "
                             "(to try the machinery) (default: %(default)s)")
    parser.add_argument("--train-option", action="append", default=[], metavar="NAME=VALUE",
                        help="a train.py setting for every trial, e.g. num_fences=8 "
                             "(repeatable; VALUE is read as JSON, else as text)")
    parser.add_argument("--patience", default=None, metavar="H",
                        help="the timed intruder waits at most H steps: an integer, or a "
                             "multiple of each scenario's section length (d, 4d); its trials "
                             "train with --patience H and are scored against the patient "
                             "objective (default: infinite patience, the strong objective)")
    parser.add_argument("--no-progress", action="store_true", help="no status lines")
    parser.add_argument("--json", action="store_true",
                        help="print summary.json's aggregate rows as JSON")


def _options(items: list[str]) -> dict[str, object]:
    options: dict[str, object] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ParameterError("train_option", f"--train-option must be NAME=VALUE, "
                                 f"got {item!r}")
        try:
            options[name.replace("-", "_")] = json.loads(value)
        except ValueError:
            options[name.replace("-", "_")] = value
    return options


#: train.py settings the sweep gives each trial itself (its fence, intruder, seed and folder)
_TRIAL_SETTINGS = frozenset({"resume", "runs_dir", "run_name", "seed", "intruder", "topology",
                             "progress_bar", "evaluate"})


def _check_trials(scenarios: Sequence[Scenario | CoupledScenario], intruders: list[str] | None,
                  seeds: list[int], options: dict[str, object], patience: str = "") -> None:
    """Every trial's train.py settings checked here, before Ray starts: a bad value met in a
    trial would fail each trial in its worker instead of this command once."""
    import dataclasses

    from agents.training import patrol
    from fence_patrol.experiments.sweep import plan_trials

    fields = {f.name for f in dataclasses.fields(patrol.Args)}
    by_name = {s.name: s for s in scenarios}
    for name in options:
        if name not in fields:
            raise CliError("--train-option", f"{name!r} is not a train.py setting (the flags "
                                             f"of train.py, with _ for -)")
        fence = {"num_segments", "num_robots", "tau", "penetration_time", "p_detect"}
        if name in _TRIAL_SETTINGS or any(
                name in (s.train_fields() if isinstance(s, CoupledScenario) else fence)
                for s in scenarios):
            raise CliError("--train-option", f"{name} is set by the sweep for each trial (its "
                                             f"scenario, intruder, seed and run folder), not "
                                             f"by --train-option")
    for spec in plan_trials(scenarios, intruders, seeds):
        scenario = by_name[spec.scenario]
        fence_fields = scenario.train_fields() if isinstance(scenario, CoupledScenario) else {
            "num_segments": scenario.num_segments, "num_robots": scenario.num_robots,
            "tau": scenario.tau, "penetration_time": scenario.penetration_time,
            "p_detect": scenario.p_detect}
        given = dict(options)
        if isinstance(scenario, CoupledScenario):
            given.setdefault("algorithm", "mappo")  # as the sweep's trainer does
        elif patience and spec.intruder == "full_knowledge_timed":
            given["patience"] = resolve_patience(patience, scenario.section.d)
        try:
            trial = patrol.Args(**fence_fields, intruder=spec.intruder, seed=spec.seed,
                                topology=scenario.topology, progress_bar=False,
                                evaluate=False, **given)  # type: ignore[arg-type]
            patrol.check_args(dataclasses.replace(trial, runs_dir="runs"))
        except ParameterError as err:
            flag = {"seed": "--seeds", "patience": "--patience" if patience else
                    "--train-option"}.get(err.parameter, "--train-option")
            raise CliError(flag, f"trial {spec.name}: {err}") from None


def own_process() -> bool:
    """Whether this process is the ``fence-patrol`` program itself (its console script, or
    ``python -m fence_patrol.cli``), not a program that calls ``cli.main`` and goes on."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    return (spec is not None and spec.name == "fence_patrol.cli") \
        or Path(sys.argv[0]).name == "fence-patrol"


def exit_interrupted(message: str) -> NoReturn:
    """End an interrupted sweep's process now: the one line, then ``os._exit(130)``.

    Everything the sweep owns is finished by then (Ray shut down, its temporary folder gone,
    the finished trials' files written atomically); what is left is the interpreter's
    teardown of Ray Tune, pandas and pyarrow, which took 2 to 5 s after the line was printed
    (issue 37). Output buffers and logging handlers are flushed first.
    """
    import logging
    import os

    print(f"fence-patrol: error: interrupted (Ctrl-C); {message}", file=sys.stderr)
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os._exit(130)


def run(args: argparse.Namespace) -> int:
    """Run or continue the sweep; print where the report is (or JSON); return 0."""
    from fence_patrol.experiments.sweep import SweepInterrupted, run_sweep

    intruders = None if args.intruders is None else \
        [i.strip() for i in args.intruders.split(",") if i.strip()]
    check_out_folder(args.out)  # a file or an unwritable place, named before Ray starts
    scenarios = parse_scenarios(args.scenarios)
    options = _options(args.train_option)
    if args.trainer == "train":
        _check_trials(scenarios, intruders, args.seeds, options, args.patience or "")
    try:
        summary = run_sweep(scenarios, intruders, args.seeds, args.out,
                            total_timesteps=args.total_timesteps, address=args.address,
                            num_cpus=args.num_cpus, trainer=args.trainer,
                            train_options=options,
                            progress=not args.no_progress, patience=args.patience or "")
    except SweepInterrupted as err:
        if own_process():
            exit_interrupted(str(err))
        raise
    if args.json:
        print(json.dumps({"schema_version": summary["schema_version"],
                          "engine": summary["engine"], "aggregate": summary["aggregate"]},
                         indent=2))
        return 0
    failed = sum(r["status"] != "finished" for r in summary["runs"])
    for entry in summary["aggregate"]:
        median = entry.get("median")
        text = "n/a" if median is None else f"{100 * median:.1f}%"
        print(f"{entry['scenario']:>10} {entry['intruder']:>22}: median share {text} "
              f"of the optimum over {entry['n']} seeds")
    print(f"report: {args.out}/report.md ({failed} trials not finished)")
    return 1 if failed else 0
