"""Robot-steps per second of IPPO / MAPPO (agents.training.marl.train_marl), steady state.

A script, not a test. For each case (a coupled scenario of the suite, or a large coupled fence
``kK``: N = 6K segments, K robots, overlap 1, independent draws, t = 6) and each observation
kind it trains ``--iterations`` PPO iterations with train.py's settings for
``--algorithm mappo|ippo --policy-sharing shared`` and reports the robot-steps per second
between the end of the first iteration and the end of the last (imports, network construction
and the first iteration are left out; the per-update exact scores train.py computes are not
part of the trainer and are not timed), per wall-clock second and per CPU-second of the process
(the trainer runs torch on one thread; on a shared machine CPU time is the steadier measure).
Each case runs ``--repeats`` times, the variants alternating, and the repeat with the least CPU
time of each is reported.

``--compare FILE`` times another copy of ``marl.py`` (for example the one before a change:
``git show REV:agents/training/marl.py > /tmp/marl_old.py``) back to back with the current one
in the same process, case by case, so that both see the same machine load;
``--per-state-intruder`` gives the compared copy the full-knowledge intruder's per-joint-state
``analytic.team_ppd`` path of before the vectorised one (``fence_env.intruders._TeamPpd``).
``--tables N`` checks instead that the two copies learn the same: both train N iterations from
the same seed and the largest differences of their read-off tables (the joint table with team
observations) and of those tables' exact values are printed.

Usage::

    .venv/bin/python benchmarks/bench_marl_speed.py --cases c_overlap1,c_overlap2_k3,c_overlap1_k4
    .venv/bin/python benchmarks/bench_marl_speed.py --cases k16,k32 --observe own
    .venv/bin/python benchmarks/bench_marl_speed.py --compare /tmp/marl_old.py --tables 5
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from the checkout
    sys.path.insert(0, str(ROOT))

from analytic.errors import ParameterError  # noqa: E402
from analytic.files import write_json_atomic  # noqa: E402


def case_flags(name: str) -> list[str]:
    """train.py's fence flags of a case: a coupled scenario's, or ``kK`` (a large fence)."""
    from fence_patrol.experiments.scenarios import get_coupled_scenario

    if name.startswith("k") and name[1:].isdigit() and int(name[1:]) >= 2:
        k = int(name[1:])
        return ["--num-segments", str(6 * k), "--num-robots", str(k), "--overlap", "1",
                "--coupling", "independent", "--penetration-time", "6"]
    try:
        return get_coupled_scenario(name).train_flags()
    except ParameterError:
        raise ParameterError("cases", f"cases: unknown case {name!r}; give coupled scenario "
                                      f"names or kK (K >= 2 robots)") from None


def _load(path: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location("marl_compared", path)
    if spec is None or spec.loader is None:
        raise ParameterError("compare", f"compare: cannot load {path!r}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def time_case(marl: ModuleType, flags: list[str], algorithm: str, observe: str,
              iterations: int, seed: int) -> dict[str, Any]:
    """Steady-state robot-steps per second of one training run (module doc)."""
    settings, model, per = _settings(marl, flags, algorithm, observe, iterations + 1, seed)
    stamps: list[tuple[float, float]] = []
    marl.train_marl(settings, model, on_update=lambda update: stamps.append(
        (time.perf_counter(), time.process_time())))
    seconds = stamps[-1][0] - stamps[0][0]
    cpu = stamps[-1][1] - stamps[0][1]
    steps = per * (len(stamps) - 1)
    return {"robot_steps_per_iteration": per, "iterations_timed": len(stamps) - 1,
            "seconds": seconds, "cpu_seconds": cpu, "robot_steps_per_s": steps / seconds,
            "robot_steps_per_cpu_s": steps / cpu}


def _settings(marl: ModuleType, flags: list[str], algorithm: str, observe: str,
              iterations: int, seed: int) -> tuple[Any, Any, int]:
    """A copy's MarlArgs for ``iterations`` iterations (today's resolution of train.py's
    settings), the fence and the robot-steps of one iteration."""
    from agents.training import marl as current
    from agents.training.patrol import _fence, parse_args

    args = parse_args([*flags, "--algorithm", algorithm, "--observe", observe,
                       "--policy-sharing", "shared", "--seed", str(seed)])
    model = _fence(args)
    # today's resolution of train.py's settings for both copies (an older copy's marl_args
    # may not read today's command line), given as the copy's own MarlArgs
    resolved = current.marl_args(args, model)
    per = resolved.num_fences * resolved.rollout_steps * model.num_robots
    resolved = dataclasses.replace(resolved, total_steps=per * iterations)
    settings = marl.MarlArgs(**{field.name: getattr(resolved, field.name)
                                for field in dataclasses.fields(marl.MarlArgs)})
    return settings, model, per


def learned(marl: ModuleType, flags: list[str], algorithm: str, observe: str,
            iterations: int, seed: int) -> tuple[Any, dict[str, float]]:
    """The read-off tables (flattened) of a copy's run and their exact values."""
    import numpy as np

    from agents.training import marl as current

    settings, model, _ = _settings(marl, flags, algorithm, observe, iterations, seed)
    result = marl.train_marl(settings, model)
    if observe == "team":
        table = current.read_joint_table(result.actor, result.observations,
                                         current.joint_flat_states(model))
        return table.ravel(), current.joint_scores(model, table)
    tables = current.read_tables(result.actor, result.observations)
    return np.concatenate([t.ravel() for t in tables]), current.team_scores(model, tables)


def _per_state(model: Any, policies: Any) -> None:
    """Stands in for ``fence_env.intruders._TeamPpd``: no vectorised table, so the intruder
    takes its per-joint-state ``analytic.team_ppd`` path."""
    return None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", default="c_overlap1,c_overlap2_k3,c_overlap1_k4")
    parser.add_argument("--algorithm", default="mappo", choices=("mappo", "ippo"))
    parser.add_argument("--observe", default="own,team")
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--compare", default="")
    parser.add_argument("--per-state-intruder", action="store_true")
    parser.add_argument("--tables", type=int, default=0)
    parser.add_argument("--out", default="")
    opts = parser.parse_args(argv)
    if opts.iterations < 1 or opts.repeats < 1 or opts.tables < 0:
        parser.error(f"--iterations and --repeats must be >= 1 and --tables >= 0, got "
                     f"{opts.iterations}, {opts.repeats} and {opts.tables}")
    if opts.tables and not opts.compare:
        parser.error("--tables compares two copies: give --compare FILE")
    import tensordict  # noqa: F401  (imports outside every clock)
    import torchrl.objectives  # noqa: F401

    import fence_env.intruders as intruders
    from agents.training import marl

    vectorised = intruders._TeamPpd
    variants: list[tuple[str, ModuleType, bool]] = [("current", marl, False)]
    if opts.compare:
        variants.insert(0, ("compared", _load(opts.compare), opts.per_state_intruder))
    rows = []
    for case in opts.cases.split(","):
        flags = case_flags(case)
        for observe in opts.observe.split(","):
            if observe == "team" and case.startswith("k") and case[1:].isdigit():
                continue  # no joint chain to read a team-observing policy off
            if opts.tables:
                runs = [learned(module, flags, opts.algorithm, observe, opts.tables, opts.seed)
                        for _, module, _ in variants]
                (table_a, values_a), (table_b, values_b) = runs
                row = {"case": case, "observe": observe, "iterations": opts.tables,
                       "table_difference": float(abs(table_a - table_b).max()),
                       "value_difference": max(abs(values_a[name] - values_b[name])
                                               for name in values_b)}
                rows.append(row)
                print(f"{case:16s} {observe:5s} after {opts.tables} iterations: tables differ "
                      f"by {row['table_difference']:.2e} at most, exact values by "
                      f"{row['value_difference']:.2e}", flush=True)
                continue
            best: dict[str, dict[str, Any]] = {}
            for _ in range(opts.repeats):  # the variants alternate: both see the same load
                for label, module, per_state in variants:
                    intruders._TeamPpd = _per_state if per_state else vectorised  # type: ignore[misc,assignment]
                    try:
                        row = time_case(module, flags, opts.algorithm, observe,
                                        opts.iterations, opts.seed)
                    finally:
                        intruders._TeamPpd = vectorised  # type: ignore[misc]
                    if label not in best or row["cpu_seconds"] < best[label]["cpu_seconds"]:
                        best[label] = row
            for label, row in best.items():  # the least disturbed repeat of each
                row.update({"case": case, "observe": observe, "trainer": label,
                            "algorithm": opts.algorithm, "repeats": opts.repeats})
                rows.append(row)
                print(f"{case:16s} {observe:5s} {label:9s} "
                      f"{row['robot_steps_per_s']:9.0f} robot-steps/s (wall) "
                      f"{row['robot_steps_per_cpu_s']:9.0f} per CPU-second", flush=True)
    if opts.out:
        write_json_atomic(Path(opts.out), {"argv": list(argv or sys.argv[1:]), "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
