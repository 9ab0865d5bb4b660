"""The sweep report: ``report.md``, ``report.html`` and figures from a sweep's ``summary.json``.

It renders what :func:`fence_patrol.experiments.sweep.build_summary` computed (the statistics
live in :mod:`fence_patrol.experiments.stats`); this module only adds the across-seed bands of
the learning curves (median and interquartile range at each logged step), which are
presentation. Figures use matplotlib's object interface only (:func:`common.new_figure`).

Figures:

* ``sweep_shares.png``: each run's share of the optimum per scenario x intruder, with the IQM
  and its 95% stratified-bootstrap interval, and the best paper baseline's share;
* ``sweep_profiles.png``: performance profiles (fraction of runs with share >= x) per intruder;
* ``sweep_curves.png``: learning curves (exact value against robot-steps), median across seeds
  with the interquartile band and the min-max band, the optimum and the best baseline dashed.
"""

from __future__ import annotations

import html
import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from analytic.files import write_bytes_atomic, write_text_atomic
from fence_patrol.reports.common import format_number, markdown_table, new_figure, png_bytes

__all__ = ["FIGURES", "curve_bands", "markdown_report", "write_report"]

FIGURES = ("sweep_shares.png", "sweep_profiles.png", "sweep_curves.png")


def _pct(value: float | None) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{100 * value:.1f}%"


def curve_bands(curves: Sequence[Sequence[Sequence[float]]]) -> dict[str, np.ndarray]:
    """Across-run bands of learning curves on the first curve's steps.

    Parameters
    ----------
    curves : sequence of [[timesteps, value], ...]
        One per run; each is interpolated linearly onto the steps of the longest curve
        (steps past a run's last point hold its last value).

    Returns
    -------
    dict with ``steps``, ``median``, ``q25``, ``q75``, ``low``, ``high`` (arrays).
    """
    usable = [np.asarray(c, dtype=np.float64) for c in curves if len(c) > 0]
    if not usable:
        empty = np.zeros(0)
        return {k: empty for k in ("steps", "median", "q25", "q75", "low", "high")}
    steps = max(usable, key=len)[:, 0]
    grid = np.stack([np.interp(steps, c[:, 0], c[:, 1]) for c in usable])
    q25, median, q75 = np.quantile(grid, [0.25, 0.5, 0.75], axis=0)
    return {"steps": steps, "median": median, "q25": q25, "q75": q75,
            "low": grid.min(axis=0), "high": grid.max(axis=0)}


# ----------------------------------------------------------------------------- figures
def _shares_figure(summary: dict[str, Any]) -> bytes:
    tasks = summary["aggregate"]
    fig = new_figure(max(6.0, 0.55 * len(tasks) + 2.0), 4.2)
    ax = fig.add_subplot()
    for i, task in enumerate(tasks):
        shares = [r["share"] for r in summary["runs"]
                  if r["scenario"] == task["scenario"] and r["intruder"] == task["intruder"]
                  and r["status"] == "finished"]
        jitter = np.linspace(-0.15, 0.15, len(shares)) if len(shares) > 1 else \
            np.zeros(len(shares))  # none when every run of the task is unfinished
        ax.scatter(jitter + i, shares, s=12, color="tab:blue", alpha=0.6,
                   label="run" if i == 0 else None)
        if task.get("iqm") is not None:
            ax.errorbar([i], [task["iqm"]], yerr=[[task["iqm"] - task["ci_low"]],
                                                 [task["ci_high"] - task["iqm"]]],
                        fmt="D", color="black", capsize=3,
                        label="IQM, 95% CI" if i == 0 else None)
        if task.get("best_baseline_share") is not None:
            ax.plot([i - 0.3, i + 0.3], [task["best_baseline_share"]] * 2, color="tab:red",
                    label="best paper baseline" if i == 0 else None)
    ax.axhline(0.95, color="grey", linestyle=":", linewidth=1, label="95%")
    ax.set_xticks(range(len(tasks)))
    ax.set_xticklabels([f"{t['scenario']}\n{_short(t['intruder'])}" for t in tasks],
                       fontsize=7, rotation=90)
    ax.set_ylabel("share of the optimum")
    ax.set_title("Learned policy: exact value / optimum, per scenario x intruder")
    # outside the axes: runs at 0 sit in the lower left corner
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return png_bytes(fig)


def _short(intruder: str) -> str:
    return {"random": "random", "full_knowledge": "full", "full_knowledge_timed": "timed"
            }.get(intruder, intruder)


def _profiles_figure(summary: dict[str, Any]) -> bytes:
    fig = new_figure(6.0, 4.0)
    ax = fig.add_subplot()
    for entry in summary["overall"]:
        profile = entry["profile"]
        ax.step(profile["thresholds"], profile["fraction"], where="post",
                label=f"{entry['intruder']} ({entry['n']} runs, {entry['tasks']} scenarios)")
    ax.set_xlabel("share of the optimum x")
    ax.set_ylabel("fraction of runs with share >= x")
    ax.set_title("Performance profiles")
    ax.set_ylim(-0.02, 1.02)
    if summary["overall"]:  # none before a run finished (an interrupted sweep's report)
        ax.legend(fontsize=7)
    return png_bytes(fig)


def _curves_figure(summary: dict[str, Any]) -> bytes:
    tasks = summary["aggregate"]
    cols = min(4, max(1, len(tasks)))
    rows = math.ceil(len(tasks) / cols)
    fig = new_figure(3.2 * cols, 2.5 * rows)
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax in axes.flat[len(tasks):]:
        ax.set_visible(False)
    for ax, task in zip(axes.flat, tasks, strict=False):
        curves = [r["curve"] for r in summary["runs"]
                  if r["scenario"] == task["scenario"] and r["intruder"] == task["intruder"]
                  and r["status"] == "finished"]
        bands = curve_bands(curves)
        if bands["steps"].size:
            ax.fill_between(bands["steps"], bands["low"], bands["high"], color="tab:blue",
                            alpha=0.15, linewidth=0)
            ax.fill_between(bands["steps"], bands["q25"], bands["q75"], color="tab:blue",
                            alpha=0.35, linewidth=0)
            ax.plot(bands["steps"], bands["median"], color="tab:blue", linewidth=1.2)
        ax.axhline(task["optimum_value"], color="black", linestyle="--", linewidth=0.8)
        ax.axhline(task["best_baseline_value"], color="tab:red", linestyle=":", linewidth=0.8)
        ax.set_title(f"{task['scenario']} / {_short(task['intruder'])} (n={task['n']})",
                     fontsize=8)
        ax.tick_params(labelsize=6)
    fig.suptitle("Exact value vs robot-steps: median, IQR and min-max over seeds; "
                 "optimum (black), best paper baseline (red)", fontsize=8)
    return png_bytes(fig)


# ----------------------------------------------------------------------------- markdown
def markdown_report(summary: dict[str, Any]) -> str:
    """The sweep report in Markdown (figures referenced by file name)."""
    settings = summary["settings"]
    runs = summary["runs"]
    finished = sum(r["status"] == "finished" for r in runs)
    lines = [
        "# Sweep report", "",
        f"{len(runs)} trials ({finished} finished) on Ray {summary['engine']['version']}; "
        f"trainer `{settings['trainer']}`, budget "
        f"{settings['total_timesteps'] or 'train.py default'} robot-steps per trial; "
        f"{summary['wall_seconds']:.0f} s of sweep in this session.", "",
        "Share = the learned policy's exact value (against the intruder it trained against: "
        "random -> weak, full_knowledge -> strong_avg, full_knowledge_timed -> strong) divided "
        "by the optimised policy's. The interval is a "
        f"{100 * summary['statistics']['confidence']:.0f}% percentile bootstrap "
        f"({summary['statistics']['resamples']} resamples) of the IQM, stratified by "
        "scenario in the overall rows. P(improve) = P(learned > best paper baseline) + "
        "P(tie)/2 over seeds. The value is the policy the run returned: its final one, except "
        "against the timed intruder at infinite patience, where train.py keeps the best policy "
        "seen by its exact value.", "",
    ]
    if settings.get("patience"):
        lines += [f"Patience `{settings['patience']}`: the timed intruder waits at most H "
                  "steps (H per scenario in the objective column); its trials trained with "
                  "that H and are scored by the `patient` objective against the best policy "
                  "found for that H (the better of the optimiser for `patient` and the "
                  "`strong` and `strong_avg` optima measured at H).", ""]
    lines += ["## Per scenario x intruder", ""]
    header = ["scenario", "intruder", "n", "median", "IQM", "95% CI", "mean",
              "best baseline", "P(improve)", ">= 95%"]
    rows = []
    for t in summary["aggregate"]:
        ci = f"[{_pct(t['ci_low'])}, {_pct(t['ci_high'])}]" if t.get("ci_low") is not None \
            else "n/a"
        base = f"{t['best_baseline']} {_pct(t['best_baseline_share'])}"
        poi = format_number(t.get("prob_improvement"), 2)
        meets = "n/a" if t.get("meets_95") is None else ("yes" if t["meets_95"] else "**no**")
        rows.append([t["scenario"], t["intruder"], f"{t['n']}/{t['runs']}",
                     _pct(t.get("median")), _pct(t.get("iqm")), ci, _pct(t.get("mean")), base,
                     poi, meets])
    lines += [markdown_table(header, rows), ""]
    lines += ["## Exact values (median over seeds) next to the references", ""]
    header = ["scenario", "intruder", "objective", "learned (median)", "sweep", "findp", "opp",
              "optimized"]
    rows = []
    for t in summary["aggregate"]:
        value = t.get("value", {}).get("median")
        ref = t["reference"]
        rows.append([t["scenario"], t["intruder"], t["objective"], format_number(value, 4),
                     *(format_number(ref.get(p), 4) for p in ("sweep", "findp", "opp",
                                                               "optimized"))])
    lines += [markdown_table(header, rows), ""]
    coupled = [t for t in summary["aggregate"] if t.get("coordination")]
    if coupled:
        lines += ["## The value of coordination (coupled scenarios)", "",
                  "Joint optimum (robots that see each other, k = 2) minus the best independent "
                  "per-robot optimum (the 100% of the share above), and the median learned "
                  "team's share of each; gap closed = (learned - independent) / (joint - "
                  "independent). A `sections` best baseline is the paper's equal sections "
                  "patrolled from their own start (each robot at its section's lower end), a "
                  "different joint start from the territories' (each robot at its territory's "
                  "lower end): the start fixes the robots' relative phase for ever (a robot's "
                  "chain has period 2), so it can score more than any policy found from the "
                  "territories' start (docs/model.md).", ""]
        header = ["scenario", "intruder", "independent", "joint", "coordination value",
                  "learned (median)", "/ independent", "/ joint", "gap closed"]
        rows = []
        for t in coupled:
            c = t["coordination"]
            rows.append([t["scenario"], t["intruder"], format_number(c["independent"], 4),
                         format_number(c["joint"], 4), format_number(c["gap"], 4),
                         format_number(c["learned"], 4), _pct(c["share_of_independent"]),
                         _pct(c["share_of_joint"]), _pct(c["gap_closed"])])
        lines += [markdown_table(header, rows), ""]
    if summary["overall"]:
        lines += ["## Overall, per intruder (stratified over scenarios)", ""]
        header = ["intruder", "scenarios", "runs", "median", "IQM", "95% CI", "P(improve)"]
        rows = [[o["intruder"], str(o["tasks"]), str(o["n"]), _pct(o["median"]), _pct(o["iqm"]),
                 f"[{_pct(o['ci_low'])}, {_pct(o['ci_high'])}]",
                 f"{o['prob_improvement']:.2f} [{o['prob_improvement_ci'][0]:.2f}, "
                 f"{o['prob_improvement_ci'][1]:.2f}]"] for o in summary["overall"]]
        lines += [markdown_table(header, rows), ""]
    failed = [r for r in runs if r["status"] != "finished"]
    if failed:
        lines += ["## Trials not finished", ""]
        lines += [f"- `{r['scenario']}__{r['intruder']}__{r['seed']}`: {r['status']}"
                  + (f" ({r['error']})" if r.get("error") else "") for r in failed]
        lines.append("")
    lines += ["## Figures", ""]
    lines += [f"![{name}]({name})" for name in FIGURES]
    lines.append("")
    return "\n".join(lines)


_IMAGE = re.compile(r"!\[([^\]]*)\]\(([^)]+)\)")
_BOLD = re.compile(r"\*\*([^*]+)\*\*")
_CODE = re.compile(r"`([^`]+)`")


def _inline(text: str) -> str:
    out = html.escape(text)
    out = _BOLD.sub(r"<b>\1</b>", out)
    return _CODE.sub(r"<code>\1</code>", out)


def _html(markdown: str) -> str:
    """A small Markdown subset (headings, tables, lists, images, paragraphs) as HTML."""
    body: list[str] = []
    lines = markdown.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{_inline(line[level:].strip())}</h{level}>")
        elif line.startswith("|"):
            block = []
            while i < len(lines) and lines[i].startswith("|"):
                block.append([c.strip() for c in lines[i].strip("|").split("|")])
                i += 1
            head, rows = block[0], block[2:]
            body.append("<table><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head)
                        + "</tr>" + "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>"
                                                             for c in row) + "</tr>"
                                            for row in rows) + "</table>")
            continue
        elif line.startswith("- "):
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                items.append(f"<li>{_inline(lines[i][2:])}</li>")
                i += 1
            body.append("<ul>" + "".join(items) + "</ul>")
            continue
        elif _IMAGE.fullmatch(line.strip()):
            match = _IMAGE.fullmatch(line.strip())
            assert match is not None
            body.append(f'<p><img src="{html.escape(match.group(2))}" '
                        f'alt="{html.escape(match.group(1))}"></p>')
        elif line.strip():
            body.append(f"<p>{_inline(line)}</p>")
        i += 1
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto}"
             "table{border-collapse:collapse;font-size:13px}"
             "td,th{border:1px solid #ccc;padding:2px 6px}img{max-width:100%}")
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>Sweep report</title>"
            f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def write_report(out: str | Path, summary: dict[str, Any]) -> list[Path]:
    """Write ``report.md``, ``report.html`` and the figures into ``out``; return the paths."""
    out_dir = Path(out)
    written = []
    figures = {"sweep_shares.png": _shares_figure, "sweep_profiles.png": _profiles_figure,
               "sweep_curves.png": _curves_figure}
    for name, make in figures.items():
        written.append(write_bytes_atomic(out_dir / name, make(summary)))
    text = markdown_report(summary)
    written.append(write_text_atomic(out_dir / "report.md", text))
    written.append(write_text_atomic(out_dir / "report.html", _html(text)))
    return written


def load_summary(out: str | Path) -> dict[str, Any]:
    """Read ``out/summary.json``."""
    return dict(json.loads((Path(out) / "summary.json").read_text()))
