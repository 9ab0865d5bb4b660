"""The summary of ``train.py --seeds``: every seed's exact value and share, and their statistics.

``train.py --seeds 0,1,2`` trains one ordinary run folder per seed (and per intruder, with
``--intruder all``; :func:`agents.training.patrol.run`), then hands the finished runs to
:func:`write_seeds_summary`, which writes one more folder in the runs folder with
``summary.json`` and ``summary.md``. For each intruder trained against it lists every seed's
numbers as that run's ``metrics.json`` reports them (:func:`read_seed_result`, nothing is
recomputed) and, over the seeds, the mean, median and IQM with the 95% bootstrap interval of
the IQM (:func:`fence_patrol.experiments.stats.aggregate`, the rliable recipe of the sweeps'
summary, with the sweeps' defaults of 2,000 resamples and seed 0).

Where a run's ``metrics.json`` has the numbers:

* the exact value: ``team_scores.exact`` (IPPO / MAPPO), else ``training.exact`` (the final
  policy's, on a coupled fence the team's), else the learned policy's value in
  ``evaluation``; with a patient timed intruder (``--patience H``) the ``patient`` value;
* the share of the optimum: ``evaluation.learned_share_of_optimum`` (one section, the report's
  optimiser), or ``team_evaluation.coordination.share_of_independent`` (a team, of the best
  independent optimum). A run without its report (``--no-evaluate``) has no share: the
  summary says so and gives the statistics of the values only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from agents.exact import PATIENT
from agents.runs import create_run_dir, read_metrics
from agents.training.patrol import SeedRun
from analytic.errors import ParameterError
from analytic.files import write_json_atomic, write_text_atomic
from fence_patrol.experiments import stats
from fence_patrol.reports.common import markdown_table, versioned

__all__ = ["SUMMARY_JSON", "SUMMARY_MD", "build_seeds_summary", "read_seed_result",
           "render_markdown", "write_seeds_summary"]

SUMMARY_JSON, SUMMARY_MD = "summary.json", "summary.md"
#: the bootstrap of the intervals: the sweeps' settings (fence_patrol.experiments.sweep)
CONFIDENCE, RESAMPLES, BOOTSTRAP_SEED = 0.95, 2000, 0


def _number(value: object) -> float | None:
    """``value`` as a float, or None for a missing or non-numeric entry."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


def read_seed_result(run: SeedRun) -> dict[str, Any]:
    """One run's exact value and share of the optimum, as its ``metrics.json`` reports them.

    Returns
    -------
    dict
        ``intruder``, ``seed``, ``run_dir``, ``value`` (float), ``value_from`` (the entry of
        metrics.json it was read from), ``share`` (float or None), ``share_of`` (what the
        share divides by, or None).

    Raises
    ------
    ParameterError
        ``run_dir``, for a run folder without metrics.json or without the run's exact value.
    """
    metrics = read_metrics(run.run_dir, "run_dir")
    if metrics is None:
        raise ParameterError("run_dir", f"{run.run_dir}: no metrics.json")
    config = metrics.get("config") or {}
    patient = isinstance(config.get("patience"), int) and config["patience"] >= 0 \
        and run.intruder == "full_knowledge_timed"
    key = PATIENT if patient else run.intruder
    value: float | None = None
    value_from = ""
    team = metrics.get("team_scores") or {}
    evaluation = metrics.get("evaluation") or {}
    sources: list[tuple[str, Mapping[str, Any]]] = [
        ("team_scores.exact", team.get("exact") or {}),
        ("training.exact", (metrics.get("training") or {}).get("exact") or {}),
        ("evaluation.policies.learned.exact",
         ((evaluation.get("policies") or {}).get("learned") or {}).get("exact") or {})]
    for name, values in sources:
        value = _number(values.get(key))
        if value is not None:
            value_from = f"{name}.{key}"
            break
    if value is None:
        raise ParameterError("run_dir", f"{run.run_dir}: metrics.json has no exact value "
                                        f"against {key}")
    share: float | None = None
    share_of: str | None = None
    coordination = (metrics.get("team_evaluation") or {}).get("coordination") or {}
    if team:
        share = _number(coordination.get("share_of_independent"))
        share_of = "the best independent optimum" if share is not None else None
    elif not patient:  # the report's optimum is the impatient intruder's
        share = _number((evaluation.get("learned_share_of_optimum") or {}).get(key))
        optimum = (evaluation.get("optimum") or {}).get(key) or {}
        share_of = f"{optimum.get('policy', 'the optimum')}" if share is not None else None
    return {"intruder": run.intruder, "seed": run.seed, "run_dir": str(run.run_dir),
            "value": value, "value_from": value_from, "share": share, "share_of": share_of}


def build_seeds_summary(runs: Sequence[SeedRun]) -> dict[str, Any]:
    """The ``summary.json`` document of the runs (schema ``seeds`` 1).

    ``intruders`` holds, per intruder trained against (in the order of the runs), its
    ``runs`` (:func:`read_seed_result`), ``value`` (the statistics of the exact values over
    the seeds: n, mean, median, iqm, ci_low, ci_high) and ``share`` (the same of the shares,
    or None when a run has no share).
    """
    if not runs:
        raise ParameterError("runs", "a seeds summary needs at least one run")
    groups: dict[str, list[dict[str, Any]]] = {}
    for run in runs:
        groups.setdefault(run.intruder, []).append(read_seed_result(run))
    intruders = []
    for intruder, records in groups.items():
        values = [r["value"] for r in records]
        shares = [r["share"] for r in records]
        entry: dict[str, Any] = {
            "intruder": intruder, "seeds": [r["seed"] for r in records], "runs": records,
            "value": stats.aggregate([values], confidence=CONFIDENCE, resamples=RESAMPLES,
                                     seed=BOOTSTRAP_SEED).to_json(),
            "share": None, "share_of": None}
        if all(s is not None for s in shares):
            entry["share"] = stats.aggregate([shares], confidence=CONFIDENCE,
                                             resamples=RESAMPLES,
                                             seed=BOOTSTRAP_SEED).to_json()
            entry["share_of"] = sorted({r["share_of"] for r in records})
        intruders.append(entry)
    return versioned("seeds", {
        "statistics": {"confidence": CONFIDENCE, "resamples": RESAMPLES,
                       "seed": BOOTSTRAP_SEED,
                       "interval": "bootstrap over seeds, percentile, of the IQM"},
        "intruders": intruders})


def _cell(value: float | None, percent: bool = False) -> str:
    if value is None:
        return "n/a"
    return f"{value:.2%}" if percent else f"{value:.6f}"


def render_markdown(summary: Mapping[str, Any]) -> str:
    """``summary.md``: one table of the seeds per intruder, then their statistics."""
    level = f"{summary['statistics']['confidence']:.0%}"
    lines = ["# Seeds summary", "",
             "Every seed's exact value and share of the optimum as its run's `metrics.json` "
             f"reports them; median, IQM and the {level} bootstrap interval of the IQM over "
             "the seeds (the rliable recipe of the sweeps).", ""]
    for entry in summary["intruders"]:
        lines += [f"## Trained against `{entry['intruder']}`", ""]
        rows = [[str(r["seed"]), _cell(r["value"]), _cell(r["share"], percent=True),
                 f"`{Path(r['run_dir']).name}`"] for r in entry["runs"]]
        lines += [markdown_table(["seed", "exact value", "share of the optimum", "run folder"],
                                 rows), ""]
        stats_rows = []
        for name, key in (("exact value", "value"), ("share of the optimum", "share")):
            agg = entry[key]
            percent = key == "share"
            if agg is None:
                stats_rows.append([name, "n/a", "n/a", "n/a"])
                continue
            stats_rows.append([name, _cell(agg["median"], percent), _cell(agg["iqm"], percent),
                               f"[{_cell(agg['ci_low'], percent)}, "
                               f"{_cell(agg['ci_high'], percent)}]"])
        lines += [markdown_table([f"over {entry['value']['n']} seeds", "median", "IQM",
                                  f"{level} interval of the IQM"], stats_rows), ""]
        if entry["share"] is None:
            lines += ["No share: a run without its evaluation report (`--no-evaluate`) has "
                      "no optimum in its `metrics.json`.", ""]
        else:
            lines += [f"Shares of: {', '.join(f'`{s}`' for s in entry['share_of'])}.", ""]
    return "\n".join(lines)


def write_seeds_summary(runs: Sequence[SeedRun], runs_dir: Path, name: str, prefix: str
                        ) -> Path:
    """Write ``summary.json`` and ``summary.md`` (each atomically) into a new folder.

    The folder is ``runs_dir / name``, or for an empty ``name``
    ``<prefix>__<unix time>-<pid>-<random>`` (:func:`agents.runs.create_run_dir`); a
    :data:`agents.training.patrol.SeedsSummaryWriter`. Returns the folder.
    """
    summary = build_seeds_summary(runs)  # every run read before anything is written
    folder = create_run_dir(runs_dir, name, prefix)
    write_json_atomic(folder / SUMMARY_JSON, summary, allow_nan=False)
    write_text_atomic(folder / SUMMARY_MD, render_markdown(summary))
    return folder
