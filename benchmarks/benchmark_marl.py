"""BenchMARL's algorithms on the coupled suite, every final policy scored exactly.

``make benchmark-marl`` (BenchMARL's venv, ``.venv-benchmarl``), or
``.venv-benchmarl/bin/python benchmarks/benchmark_marl.py [--scenarios c_overlap1,...]
[--algorithms mappo,ippo,iql,vdn,qmix] [--seeds 0,1,2] [--frames 20000] [--out DIR]``.

Each cell (algorithm, scenario, seed) trains one BenchMARL experiment on the scenario's task
(`fence_patrol.experiments.benchmarl_tasks`: own observations, the full-knowledge intruder
of the coupled suite) for ``--frames`` environment steps, then scores the final policy with
:func:`fence_env.score_policy` (the exact ``strong_avg`` value of what was trained) against the
scenario's references: the best independent per-robot policies and, for k = 2, the best joint
policy. While it trains, the env's full-knowledge intruder is told the team's current policy
after every collected batch (as the project's own trainers do), so that it attacks the
policy being learned, not a fixed one. Q-learners (IQL, VDN, QMIX) are scored by their greedy
actions, a deterministic policy.

Each finished cell is written atomically to ``OUT/cells/<scenario>__<algorithm>__<seed>.json``;
a re-run skips the cells already there (resume). The summary (``OUT/summary.json`` and
``OUT/benchmark.md``) has, per algorithm and scenario, the median share of the best independent
and of the joint optimum over seeds, and per algorithm the IQM over every run with its 95%
stratified-bootstrap interval (the rliable recipe of the sweeps,
:mod:`fence_patrol.experiments.stats`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from the checkout
    sys.path.insert(0, str(ROOT))

from analytic.errors import ParameterError  # noqa: E402
from analytic.files import write_json_atomic, write_text_atomic  # noqa: E402
from fence_patrol.experiments.marl_tasks import scenario_env_config  # noqa: E402
from fence_patrol.experiments.scenarios import (  # noqa: E402
    COUPLED_SCENARIOS,
    coupled_reference_values,
    get_coupled_scenario,
)
from fence_patrol.experiments.stats import aggregate  # noqa: E402

#: BenchMARL's algorithms for discrete actions that the benchmark runs.
ALGORITHMS: tuple[str, ...] = ("mappo", "ippo", "iql", "vdn", "qmix")
ON_POLICY: frozenset[str] = frozenset({"mappo", "ippo"})
#: The coupled suite's intruder and the objective it realises.
OBJECTIVE = "strong_avg"


@dataclass
class Args:
    """The benchmark's settings (one per flag)."""

    scenarios: str = ",".join(s.name for s in COUPLED_SCENARIOS)
    algorithms: str = ",".join(ALGORITHMS)
    seeds: str = "0,1,2"
    #: environment steps per cell (BenchMARL's ``max_n_frames``)
    frames: int = 20_000
    frames_per_batch: int = 1_000
    envs: int = 4
    max_cycles: int = 100
    out: str = "benchmarks/results/marl"
    #: only summarise the cells already in OUT/cells (no training)
    summary_only: bool = False


def parse_args(argv: Sequence[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    defaults = Args()
    for name, value in asdict(defaults).items():
        if isinstance(value, bool):
            parser.add_argument("--" + name.replace("_", "-"), action="store_true")
        else:
            parser.add_argument("--" + name.replace("_", "-"), type=type(value), default=value)
    args = Args(**vars(parser.parse_args(argv)))
    for name in args.algorithms.split(","):
        if name not in ALGORITHMS:
            parser.error(f"--algorithms: {name!r} is not one of {', '.join(ALGORITHMS)}")
    for name in args.scenarios.split(","):
        try:
            get_coupled_scenario(name)
        except ParameterError as err:
            parser.error(f"--scenarios: {err}")
    for name in ("frames", "frames_per_batch", "envs", "max_cycles"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, "
                         f"got {getattr(args, name)}")
    if args.frames_per_batch % args.envs:
        parser.error(f"--frames-per-batch ({args.frames_per_batch}) must be a multiple of "
                     f"--envs ({args.envs})")
    try:
        [int(s) for s in args.seeds.split(",")]
    except ValueError:
        parser.error(f"--seeds must be integers separated by commas, got {args.seeds!r}")
    return args


# ----------------------------------------------------------------------------- training
def _fence_envs(env: Any) -> Iterator[Any]:
    """The fence-patrol PettingZoo envs inside a TorchRL env (transformed, serial, wrapped).

    Read through ``__dict__``: TorchRL's batched envs forward unknown attributes to their
    sub-envs, so ``getattr`` would recurse.
    """
    from torchrl.envs import TransformedEnv

    from fence_env.patrol import FencePatrolEnv

    seen: list[Any] = [env]
    while seen:
        current = seen.pop()
        if isinstance(current, FencePatrolEnv):
            yield current
        elif isinstance(current, TransformedEnv):
            seen.append(current.base_env)
        else:
            found = vars(current)
            seen.extend(found.get("_envs") or [])
            if found.get("_env") is not None:
                seen.append(found["_env"])


def _greedy_policy(experiment: Any, group: str = "robot") -> Any:
    """A Q-learner's greedy actions (its policy without exploration), as the scorer asks."""
    import torch
    from tensordict import TensorDict

    actor = experiment.group_policies[group]
    n = len(experiment.group_map[group])

    def policy(agent: str, observations: np.ndarray) -> np.ndarray:
        r = int(agent.rsplit("_", 1)[1])
        obs = torch.as_tensor(observations, dtype=torch.float32)
        # both actions allowed: the free states read off here have no mask
        td = TensorDict({(group, "observation"): obs[:, None, :].expand(-1, n, -1),
                         (group, "action_mask"): torch.ones(obs.shape[0], n, 2,
                                                            dtype=torch.bool)},
                        batch_size=[obs.shape[0]])
        with torch.no_grad():
            out = actor(td)
        values = out[(group, "action_value")][:, r]
        return values.argmax(dim=-1).cpu().numpy()

    return policy


def _policy_of(experiment: Any, algorithm: str) -> Any:
    if algorithm in ON_POLICY:
        from agents.adapters import benchmarl_policy

        return benchmarl_policy(experiment)
    return _greedy_policy(experiment)


def _tell_the_intruder(env_config: dict[str, Any], algorithm: str) -> Any:
    """A BenchMARL callback: after each batch the envs' full-knowledge intruder learns the
    team's current policy (module level: BenchMARL pickles its callbacks)."""
    from benchmarl.experiment.callback import Callback

    global _TellTheIntruder
    if _TellTheIntruder is None:
        class TellTheIntruder(Callback):
            def __init__(self, env_config: dict[str, Any], algorithm: str) -> None:
                super().__init__()
                self.env_config = env_config
                self.algorithm = algorithm

            def __getstate__(self) -> dict[str, Any]:
                return {"env_config": self.env_config, "algorithm": self.algorithm}

            def on_batch_collected(self, batch: Any) -> None:
                from fence_env import fence_patrol_v0
                from fence_env.scoring import read_tables

                scorer = fence_patrol_v0.parallel_env(**self.env_config)
                tables = read_tables(scorer, _policy_of(self.experiment, self.algorithm))
                for env in _fence_envs(self.experiment.collector.env):
                    env.set_defender_policy(tables)

        TellTheIntruder.__qualname__ = "_TellTheIntruder"
        _TellTheIntruder = TellTheIntruder
    return _TellTheIntruder(env_config, algorithm)


_TellTheIntruder: Any = None


def run_cell(args: Args, scenario: str, algorithm: str, seed: int, folder: Path
             ) -> dict[str, Any]:
    """Train one BenchMARL experiment and score its final policy exactly."""
    import benchmarl.algorithms as algorithms
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    from fence_env import fence_patrol_v0
    from fence_env.scoring import score_policy
    from fence_patrol.experiments.benchmarl_tasks import FencePatrolTask

    env_config = scenario_env_config(scenario, max_cycles=args.max_cycles)
    task = FencePatrolTask[scenario.upper()].get_task(config=env_config)
    config = ExperimentConfig.get_from_yaml()
    config.max_n_frames = args.frames
    config.max_n_iters = None
    config.on_policy_collected_frames_per_batch = args.frames_per_batch
    config.on_policy_n_envs_per_worker = args.envs
    config.on_policy_n_minibatch_iters = 4
    config.on_policy_minibatch_size = min(400, args.frames_per_batch)
    config.off_policy_collected_frames_per_batch = args.frames_per_batch
    config.off_policy_n_envs_per_worker = args.envs
    config.off_policy_n_optimizer_steps = max(1, args.frames_per_batch // 20)
    config.exploration_anneal_frames = max(1, args.frames // 2)
    config.lr = 3e-4
    config.evaluation = False
    config.render = False
    config.loggers = []
    config.create_json = False
    config.checkpoint_at_end = False
    folder.mkdir(parents=True, exist_ok=True)
    config.save_folder = str(folder)
    algorithm_config = getattr(algorithms, f"{algorithm.capitalize()}Config").get_from_yaml()
    scorer_env = fence_patrol_v0.parallel_env(**env_config)

    experiment = Experiment(task=task, algorithm_config=algorithm_config,
                            model_config=MlpConfig.get_from_yaml(),
                            critic_model_config=MlpConfig.get_from_yaml(), seed=seed,
                            config=config,
                            callbacks=[_tell_the_intruder(env_config, algorithm)])
    start = time.perf_counter()
    experiment.run()
    seconds = time.perf_counter() - start
    score = score_policy(scorer_env, _policy_of(experiment, algorithm), objective=OBJECTIVE)
    references = coupled_reference_values(get_coupled_scenario(scenario))
    exact = score.objectives[OBJECTIVE]
    if exact is None:
        raise RuntimeError(f"{scenario}: the score has no {OBJECTIVE} value")
    value = float(exact)
    best_independent = references["independent"][OBJECTIVE]
    joint = references["joint"].get(OBJECTIVE)
    return {
        "scenario": scenario, "algorithm": algorithm, "seed": seed,
        "frames": int(experiment.total_frames), "seconds": seconds, "objective": OBJECTIVE,
        "value": value, "exact": bool(score.exact),
        "best_independent": best_independent, "joint": joint,
        "share_independent": value / best_independent if best_independent else None,
        "share_joint": value / joint if joint else None,
    }


# ----------------------------------------------------------------------------- summary
def _fmt(share: float | None) -> str:
    return "-" if share is None or not math.isfinite(share) else f"{100 * share:.1f}%"


def summarise(cells: list[dict[str, Any]], args: Args) -> tuple[dict[str, Any], str]:
    """Median shares per algorithm and scenario, IQM and 95% interval per algorithm."""
    scenarios = args.scenarios.split(",")
    algos = args.algorithms.split(",")
    rows: dict[str, Any] = {}
    lines = ["| algorithm | " + " | ".join(f"`{s}`" for s in scenarios)
             + " | IQM of the independent share [95% CI] |",
             "|---|" + "---:|" * len(scenarios) + "---|"]
    for algo in algos:
        mine = [c for c in cells if c["algorithm"] == algo]
        per: dict[str, Any] = {}
        strata = []
        texts = []
        for s in scenarios:
            shares = [c["share_independent"] for c in mine if c["scenario"] == s]
            joints = [c["share_joint"] for c in mine if c["scenario"] == s
                      and c["share_joint"] is not None]
            per[s] = {"runs": len(shares),
                      "median_independent": float(np.median(shares)) if shares else None,
                      "median_joint": float(np.median(joints)) if joints else None}
            if shares:
                strata.append(shares)
            text = _fmt(per[s]["median_independent"])
            if per[s]["median_joint"] is not None:
                text += f" ({_fmt(per[s]['median_joint'])})"
            texts.append(text + (f" [{len(shares)}]" if shares else ""))
        overall = aggregate(strata) if strata else None
        rows[algo] = {"scenarios": per,
                      "aggregate": None if overall is None else asdict(overall)}
        ci = "-" if overall is None else (f"{_fmt(overall.iqm)} [{_fmt(overall.ci_low)}, "
                                          f"{_fmt(overall.ci_high)}]")
        lines.append(f"| {algo} | " + " | ".join(texts) + f" | {ci} |")
    note = ("Median share of the best independent optimum (of the joint optimum in "
            "parentheses, k = 2) over seeds [runs]; exact `strong_avg` values of the final "
            f"policies, {args.frames:,} frames each.")
    return {"args": asdict(args), "rows": rows}, "\n".join(lines) + "\n\n" + note + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    out = Path(args.out)
    cells_dir = out / "cells"
    cells_dir.mkdir(parents=True, exist_ok=True)
    cells = []
    start = time.perf_counter()
    # seed-major: an interrupted benchmark has every algorithm on the first seeds
    todo = [(s, a, int(seed)) for seed in args.seeds.split(",")
            for s in args.scenarios.split(",") for a in args.algorithms.split(",")]
    for i, (scenario, algorithm, seed) in enumerate(todo, 1):
        path = cells_dir / f"{scenario}__{algorithm}__{seed}.json"
        if path.is_file():
            cell = json.loads(path.read_text())
            if cell.get("frames", 0) >= args.frames:
                cells.append(cell)
                continue
        if args.summary_only:  # a cell not run yet is left out of the table, and counted
            continue
        print(f"[{i}/{len(todo)}] {algorithm} on {scenario}, seed {seed} ...", flush=True)
        cell = run_cell(args, scenario, algorithm, seed, out / "experiments")
        write_json_atomic(path, cell)
        print(f"    {_fmt(cell['share_independent'])} of the best independent optimum "
              f"({cell['seconds']:.0f} s)", flush=True)
        cells.append(cell)
    summary, table = summarise(cells, args)
    summary["seconds_this_call"] = time.perf_counter() - start
    summary["seconds_training"] = sum(c["seconds"] for c in cells)
    summary["cells_done"], summary["cells_planned"] = len(cells), len(todo)
    write_json_atomic(out / "summary.json", summary)
    write_text_atomic(out / "benchmark.md", table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
