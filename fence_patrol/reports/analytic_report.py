"""The analytic report: exact values and figures of one section's patrol, as Markdown + PNG.

:func:`compute_report` does the analysis (pure, no I/O); :func:`render_markdown` and the
``figure_*`` functions turn it into text and PNG bytes; :func:`write_report` writes them all
atomically (:mod:`analytic.files`: each file goes to a temporary file in the same folder, then
``os.replace``; the Markdown last), so an interrupted run leaves no half-written file behind.

What is compared: the deterministic sweep (p = 1), FindP's best constant p and the optimised
per-state policy, for each objective of docs/model.md (``strong``, ``strong_avg``, ``weak``), and
the same constant p on the open line versus the closed ring.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

# Imported under this name so that tests can stand in for the writer (test_report).
from analytic.errors import ParameterError
from analytic.files import write_bytes_atomic as _atomic_write
from analytic.model import FenceModel, FloatArray, SectionModel, as_policy, check_int, forced_turns
from analytic.objectives import OBJECTIVES as ALL_OBJECTIVES
from analytic.objectives import PolicyChain
from analytic.optimize import find_p, optimize_policy
from fence_patrol.reports.common import (
    SCHEMA_VERSIONS,
    format_number,
    markdown_table,
    new_figure,
    png_bytes,
    versioned,
)

#: the objectives this report tabulates: those of analytic.objectives except "blind" (whose
#: column, next to the game value, the report does not show yet)
OBJECTIVES: tuple[str, ...] = tuple(o for o in ALL_OBJECTIVES if o != "blind")
#: the schema version of report.json (:data:`fence_patrol.reports.common.SCHEMA_VERSIONS`)
REPORT_SCHEMA_VERSION = SCHEMA_VERSIONS["analytic_report"]
#: figure key -> file name inside the report folder
FIGURE_FILES: dict[str, str] = {
    "heatmap": "report_heatmap.png",
    "section": "report_section.png",
    "findp": "report_findp.png",
    "policy": "report_policy.png",
    "line_ring": "report_line_ring.png",
}
MARKDOWN_FILE = "report.md"
JSON_FILE = "report.json"
#: constant straight-probabilities at which the FindP curves are drawn
P_GRID_POINTS = 201

OBJECTIVE_MEANING: dict[str, str] = {
    "strong": "min over the patrol's recurrent states of the min ppd over unoccupied segments "
              "(a full-knowledge intruder that waits for the weakest moment)",
    "strong_avg": "long-run average of the min ppd over unoccupied segments (a full-knowledge "
                  "intruder arriving at a random moment)",
    "weak": "long-run average of the mean ppd over unoccupied segments (a random intruder)",
}


# ----------------------------------------------------------------------------- analysis
def segment_worst_case(table: FloatArray, recurrent: np.ndarray) -> FloatArray:
    """Per segment j, the least ppd_j over the recurrent states whose robot is not in j.

    Parameters
    ----------
    table : ndarray, shape (d, 2, tau, d)
        ``ppd_table`` of the policy.
    recurrent : bool ndarray, shape (d, 2, tau)
        The policy's recurrent states.

    Returns
    -------
    ndarray, shape (d,)
        NaN where no recurrent state leaves j unoccupied (d = 1). Its minimum over j is the
        policy's ``strong`` value.
    """
    d = table.shape[0]
    worst = np.full(d, np.nan)
    for j in range(d):
        allowed = recurrent.copy()
        allowed[j] = False  # the robot stands in j: the intruder cannot pick it
        if allowed.any():
            worst[j] = float(table[..., j][allowed].min())
    return worst


def segment_long_run_average(table: FloatArray, frequencies: FloatArray) -> FloatArray:
    """Per segment j, the long-run average ppd_j over the moments at which j is unoccupied.

    Parameters
    ----------
    table : ndarray, shape (d, 2, tau, d)
    frequencies : ndarray, shape (d, 2, tau)
        Long-run state frequencies of the policy (summing to 1).

    Returns
    -------
    ndarray, shape (d,)
        ``sum_s pi(s) [pos(s) != j] ppd_j(s) / sum_s pi(s) [pos(s) != j]`` (NaN if j is
        always occupied).
    """
    d = table.shape[0]
    average = np.full(d, np.nan)
    for j in range(d):
        weights = frequencies.copy()
        weights[j] = 0.0
        total = float(weights.sum())
        if total > 0.0:
            average[j] = float((weights * table[..., j]).sum() / total)
    return average


@dataclass(frozen=True)
class PolicyProfile:
    """One policy and what the figures show of it.

    Attributes
    ----------
    label : str
    straight : ndarray (d, 2)
    table : ndarray (d, 2, tau, d), its ppd table
    worst : ndarray (d,), :func:`segment_worst_case`
    average : ndarray (d,), :func:`segment_long_run_average`
    values : objective -> exact value
    """

    label: str
    straight: FloatArray
    table: FloatArray
    worst: FloatArray
    average: FloatArray
    values: dict[str, float]


@dataclass(frozen=True)
class ReportData:
    """Everything the report shows, computed by :func:`compute_report`.

    Attributes
    ----------
    section : the model
    objective : the objective whose FindP / optimised policies the figures feature
    seed : seed of the optimiser
    findp : objective -> (p, value) of FindP
    optimized : objective -> (straight (d, 2), value) of ``optimize_policy``
    profiles : label -> profile, for the sweep, every FindP and every optimised policy
    p_grid : ndarray (P_GRID_POINTS,), constant p of the FindP curves
    grid_values : objective -> ndarray (P_GRID_POINTS,), ``policy_value`` along p_grid
    contrast_p : the constant p of the line-versus-ring contrast
    contrast : topology -> profile of constant contrast_p on that topology
    contrast_findp : topology -> (p, value) of FindP for ``objective`` on that topology
    """

    section: SectionModel
    objective: str
    seed: int
    findp: dict[str, tuple[float, float]]
    optimized: dict[str, tuple[FloatArray, float]]
    profiles: dict[str, PolicyProfile]
    p_grid: FloatArray
    grid_values: dict[str, FloatArray]
    contrast_p: float
    contrast: dict[str, PolicyProfile]
    contrast_findp: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: the game value against the blind intruder (analytic.game) and every profile's blind
    #: value: {"value": V or None, "upper": bound or None, "blind": label -> value}
    game: dict[str, Any] = field(default_factory=dict)
    #: the patiences H whose objective "patient" is a column of the cross table (each
    #: profile's value under it is ``values[patient_column(H)]``)
    patience: tuple[int, ...] = ()

    def featured(self) -> list[PolicyProfile]:
        """The three policies of the ppd figures: sweep, FindP and optimised for objective."""
        return [self.profiles["sweep"], self.profiles[f"findp_{self.objective}"],
                self.profiles[f"optimized_{self.objective}"]]


def patient_column(patience: int) -> str:
    """The key of the objective "patient" with patience H in a profile's ``values``."""
    return f"patient(H={patience})"


def _profile(section: SectionModel, label: str, straight: FloatArray,
             patience: Sequence[int] = ()) -> PolicyProfile:
    # One PolicyChain: the table, recurrent states and frequencies are computed once for the
    # figures and every objective (they were recomputed up to four times per policy).
    chain = PolicyChain(section, straight)
    values = {objective: chain.value(objective) for objective in OBJECTIVES}
    for horizon in patience:
        values[patient_column(horizon)] = chain.value("patient", patience=horizon)
    return PolicyProfile(label, straight, chain.table,
                         segment_worst_case(chain.table, chain.recurrent),
                         segment_long_run_average(chain.table, chain.frequencies),
                         values)


def compute_report(d: int, t: int, tau: int = 1, p_d: float = 1.0, topology: str = "line",
                   objective: str = "strong", *, seed: int = 0,
                   progress: bool = False, patience: Sequence[int] = ()) -> ReportData:
    """Run the analysis the report shows.

    Parameters
    ----------
    d, t, tau, p_d, topology
        The section model (validated by :class:`~analytic.model.SectionModel`).
    objective : {"strong", "strong_avg", "weak"}
        Whose FindP / optimised policy the ppd figures and the contrast use.
    seed : int
        Seed of ``optimize_policy``.
    progress : bool
        Show a tqdm bar on stderr (the optimisations are the slow part).
    patience : sequence of int
        Add a column of the objective ``"patient"`` with each of these H (>= 0) to the table
        of every policy under every objective.
    """
    section = SectionModel(d, t, tau, p_d, topology)  # type: ignore[arg-type]
    horizons = tuple(check_int("patience", h, 0) for h in patience)
    if objective not in OBJECTIVES:
        raise ParameterError("objective",
                             f"objective must be one of {OBJECTIVES}, got {objective!r}")
    findp: dict[str, tuple[float, float]] = {}
    optimized: dict[str, tuple[FloatArray, float]] = {}
    profiles: dict[str, PolicyProfile] = {}
    grid_values: dict[str, FloatArray] = {}
    p_grid = np.linspace(0.0, 1.0, P_GRID_POINTS)
    args = (section.d, section.t, section.tau, section.p_d)

    def run_findp(name: str) -> None:
        p, value = find_p(*args, name, section.topology)
        findp[name] = (float(p), float(value))

    def run_optimise(name: str) -> None:
        result = optimize_policy(*args, name, section.topology, seed=seed)
        optimized[name] = (as_policy(result.straight, section.d), float(result.value))

    def run_grid() -> None:
        # one PolicyChain per p serves every objective's curve (one table per p, not three)
        rows = []
        for p in p_grid:
            chain = PolicyChain(section, np.full((section.d, 2), float(p)))
            rows.append([chain.value(other) for other in OBJECTIVES])
        for column, other in enumerate(OBJECTIVES):
            grid_values[other] = np.array([row[column] for row in rows])

    steps: list[tuple[str, Callable[[], None]]] = []
    for name in OBJECTIVES:
        steps.append((f"FindP {name}", lambda name=name: run_findp(name)))  # type: ignore[misc]
        steps.append((f"optimise {name}",
                      lambda name=name: run_optimise(name)))  # type: ignore[misc]
    steps.append(("FindP curves", run_grid))
    with tqdm(steps, desc="report", unit="step", disable=not progress) as bar:
        for description, step in bar:
            bar.set_postfix_str(description)
            step()

    profiles["sweep"] = _profile(section, "sweep (p = 1)", np.ones((section.d, 2)), horizons)
    for name in OBJECTIVES:
        p = findp[name][0]
        profiles[f"findp_{name}"] = _profile(section, f"FindP {name} (p = {p:.4f})",
                                             np.full((section.d, 2), p), horizons)
        profiles[f"optimized_{name}"] = _profile(section, f"optimised {name}",
                                                 optimized[name][0], horizons)

    contrast_p = findp[objective][0]
    contrast: dict[str, PolicyProfile] = {}
    contrast_findp: dict[str, tuple[float, float]] = {}
    for other in ("line", "ring"):
        other_section = SectionModel(section.d, section.t, section.tau, section.p_d, other)
        contrast[other] = _profile(other_section, f"{other}, p = {contrast_p:.4f}",
                                   np.full((section.d, 2), contrast_p))
        if other == section.topology:
            contrast_findp[other] = findp[objective]
        else:
            p, value = find_p(*args, objective, other)
            contrast_findp[other] = (float(p), float(value))
    return ReportData(section, objective, seed, findp, optimized, profiles, p_grid,
                      grid_values, contrast_p, contrast, contrast_findp,
                      _game_summary(section, profiles), horizons)


def _game_summary(section: SectionModel, profiles: dict[str, PolicyProfile]
                  ) -> dict[str, Any]:
    """V (or an upper bound past the exact LP's budget) and each profile's ``blind`` value."""
    from analytic import game

    args = (section.d, section.t, section.tau, section.p_d)
    blind = {profile.label: float(PolicyChain(section, profile.straight).value("blind"))
             for profile in profiles.values()}
    if game.count_windows(section.d, section.t, section.tau, section.topology) \
            <= game.MAX_WINDOWS // 10:  # a report should not wait minutes for the LP
        return {"value": game.game_value(*args, section.topology).value, "upper": None,
                "blind": blind}
    bound = game.game_value_bound(*args, section.topology)
    return {"value": None, "upper": bound.upper, "blind": blind}


def report_document(data: ReportData) -> dict[str, Any]:
    """The whole ``report.json``: model, objective, seed, values, figure files, versioned."""
    s = data.section
    return versioned("analytic_report", {
        "model": {"d": s.d, "t": s.t, "tau": s.tau, "p_d": s.p_d, "topology": s.topology},
        "objective": data.objective, "seed": data.seed, "values": report_values(data),
        "figures": dict(FIGURE_FILES)})


def report_values(data: ReportData) -> dict[str, Any]:
    """The report's numbers as plain JSON-ready data (the keys of ``report.json``)."""
    return {
        "sweep": {name: data.profiles["sweep"].values[name] for name in OBJECTIVES},
        "findp": {name: {"p": p, "value": value} for name, (p, value) in data.findp.items()},
        "optimized": {name: {"value": value, "straight": straight.tolist()}
                      for name, (straight, value) in data.optimized.items()},
        "cross": {key: dict(profile.values) for key, profile in data.profiles.items()},
        "game": dict(data.game),
        "line_vs_ring": {
            "p": data.contrast_p,
            "values": {topo: dict(profile.values) for topo, profile in data.contrast.items()},
            "findp": {topo: {"p": p, "value": value}
                      for topo, (p, value) in data.contrast_findp.items()},
        },
    }


# ----------------------------------------------------------------------------- figures
def _model_title(section: SectionModel) -> str:
    return (f"{section.topology}: d={section.d}, t={section.t}, tau={section.tau}, "
            f"p_d={section.p_d:g}")


def figure_heatmap(data: ReportData) -> bytes:
    """ppd[pos, heading +1, free, j] of the sweep, FindP and optimised policies (PNG)."""
    d = data.section.d
    policies = data.featured()
    figure = new_figure(4.2 * len(policies) + 0.8, 4.0)
    axes = figure.subplots(1, len(policies), sharey=True)
    image = None
    for axis, profile in zip(axes, policies, strict=True):
        matrix = profile.table[:, 0, 0, :]
        image = axis.imshow(matrix, vmin=0.0, vmax=1.0, cmap="viridis", origin="upper")
        axis.set_title(profile.label, fontsize=10)
        axis.set_xlabel("target segment j")
        if d <= 12:
            for pos in range(d):
                for j in range(d):
                    value = matrix[pos, j]
                    axis.text(j, pos, f"{value:.2f}", ha="center", va="center", fontsize=6,
                              color="black" if value > 0.6 else "white")
        ticks = range(d) if d <= 16 else range(0, d, max(1, d // 8))
        axis.set_xticks(list(ticks))
        axis.set_yticks(list(ticks))
    axes[0].set_ylabel("start position pos (heading +1, free)")
    assert image is not None  # at least one policy is drawn
    figure.colorbar(image, ax=list(axes), shrink=0.85, label="ppd")
    figure.suptitle(f"ppd matrix, {_model_title(data.section)}", fontsize=11)
    return png_bytes(figure)


def figure_section(data: ReportData) -> bytes:
    """ppd along the section: worst case over recurrent states, and long-run average (PNG)."""
    segments = np.arange(data.section.d)
    figure = new_figure(11.0, 4.0)
    worst_axis, average_axis = figure.subplots(1, 2, sharey=True)
    # Policies can coincide (FindP's p = 1 is the sweep): nested marker sizes and distinct
    # dashes keep every line visible without moving any value.
    styles = (("s", "-", 10.0), ("o", "--", 7.0), ("^", ":", 4.5))
    for profile, (marker, dash, size) in zip(data.featured(), styles, strict=True):
        for axis, values in ((worst_axis, profile.worst), (average_axis, profile.average)):
            axis.plot(segments, values, marker=marker, ls=dash, ms=size, mfc="none",
                      mew=1.4, label=profile.label)
    worst_axis.set_title("worst case: min over recurrent states with j free", fontsize=10)
    average_axis.set_title("long-run average over moments with j free", fontsize=10)
    for axis in (worst_axis, average_axis):
        axis.set_xlabel("segment j")
        axis.set_ylim(-0.02, 1.02)
        axis.grid(alpha=0.3)
    worst_axis.set_ylabel("ppd")
    worst_axis.legend(fontsize=8)
    figure.suptitle(f"ppd along the section, {_model_title(data.section)}", fontsize=11)
    return png_bytes(figure)


def figure_findp(data: ReportData) -> bytes:
    """Value of the constant policy p for each objective; FindP's optimum and the optimised
    per-state value marked (PNG)."""
    figure = new_figure(9.0, 4.2)
    axis = figure.subplots()
    for index, name in enumerate(OBJECTIVES):
        colour = f"C{index}"
        axis.plot(data.p_grid, data.grid_values[name], color=colour, label=f"{name}, constant p")
        p, value = data.findp[name]
        axis.plot([p], [value], "o", color=colour)
        axis.axhline(data.optimized[name][1], color=colour, linestyle="--", linewidth=1,
                     label=f"{name}, optimised per-state")
    axis.set_xlabel("constant straight-probability p")
    axis.set_ylabel("value")
    axis.set_ylim(-0.02, 1.02)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axis.set_title(f"FindP (dots) and optimised policies, {_model_title(data.section)}",
                   fontsize=10)
    return png_bytes(figure)


def figure_policy(data: ReportData) -> bytes:
    """The optimised per-state straight-probabilities of each objective (PNG)."""
    d = data.section.d
    positions = np.arange(d)
    figure = new_figure(12.0, 3.8)
    axes = figure.subplots(1, len(OBJECTIVES), sharey=True)
    for axis, name in zip(axes, OBJECTIVES, strict=True):
        straight = data.optimized[name][0]
        for h, (label, marker) in enumerate((("heading +1", ">"), ("heading -1", "<"))):
            values = straight[:, h].copy()
            values[forced_turns(d, data.section.topology)[:, h]] = np.nan  # ignored entries
            axis.plot(positions, values, marker=marker, label=label)
        axis.axhline(data.findp[name][0], color="grey", linestyle="--", linewidth=1,
                     label="FindP constant p")
        axis.set_title(f"{name}: value {data.optimized[name][1]:.4f} "
                       f"(FindP {data.findp[name][1]:.4f})", fontsize=9)
        axis.set_xlabel("position pos")
        axis.set_ylim(-0.02, 1.02)
        axis.grid(alpha=0.3)
    axes[0].set_ylabel("straight-probability p(pos, h)")
    axes[0].legend(fontsize=8)
    figure.suptitle(f"optimised per-state policies, {_model_title(data.section)}", fontsize=11)
    return png_bytes(figure)


def figure_line_ring(data: ReportData) -> bytes:
    """Worst-case ppd along the section for the same constant p on the line and the ring."""
    segments = np.arange(data.section.d)
    figure = new_figure(9.5, 4.0)
    axis = figure.subplots()
    for index, (topology, profile) in enumerate(data.contrast.items()):
        marker, colour = ("o", "s")[index], f"C{index}"
        axis.plot(segments, profile.worst, marker=marker, color=colour,
                  label=f"{topology}: worst case (strong {profile.values['strong']:.4f})")
        axis.plot(segments, profile.average, marker=marker, linestyle=":", color=colour,
                  markerfacecolor="white", label=f"{topology}: long-run average")
    axis.set_xlabel("segment j")
    axis.set_ylabel("ppd")
    axis.set_ylim(-0.02, 1.02)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    section = data.section
    axis.set_title(f"line vs ring, same p = {data.contrast_p:.4f}: d={section.d}, "
                   f"t={section.t}, tau={section.tau}, p_d={section.p_d:g}", fontsize=10)
    return png_bytes(figure)


FIGURE_MAKERS: dict[str, Callable[[ReportData], bytes]] = {
    "heatmap": figure_heatmap,
    "section": figure_section,
    "findp": figure_findp,
    "policy": figure_policy,
    "line_ring": figure_line_ring,
}


# ----------------------------------------------------------------------------- markdown
def _policy_md(straight: FloatArray, topology: str) -> str:
    d = straight.shape[0]
    forced = forced_turns(d, topology)

    def cell(pos: int, h: int) -> str:
        return "forced turn" if forced[pos, h] else f"{straight[pos, h]:.4f}"

    return markdown_table(["pos", "p(+1)", "p(-1)"],
                     [[str(pos), cell(pos, 0), cell(pos, 1)] for pos in range(d)])


def _weakest_sentence(profile: PolicyProfile, name: bool = True) -> str:
    """'<policy>: weakest segment(s) j = ... (worst case ...), best ... at j = ...'."""
    worst = profile.worst
    if not np.isfinite(worst).any():
        return "no segment is ever free." if not name else f"{profile.label}: no segment is free."
    low, high = float(np.nanmin(worst)), float(np.nanmax(worst))
    if f"{low:.4f}" == f"{high:.4f}":
        text = f"the worst case is {low:.4f} at every segment (to 4 decimals)."
    else:
        weakest = [j for j in range(worst.size) if worst[j] <= low + 1e-9]
        strongest = [j for j in range(worst.size) if worst[j] >= high - 1e-9]
        text = (f"the worst case ranges from {low:.4f} (j = {', '.join(map(str, weakest))}) "
                f"to {high:.4f} (j = {', '.join(map(str, strongest))}).")
    label = profile.label[:1].upper() + profile.label[1:]
    return f"{label}: {text}" if name else text


def _game_section(data: ReportData) -> list[str]:
    """Markdown lines on the game value V next to each policy's ``blind`` value."""
    if not data.game:
        return []
    value, upper = data.game.get("value"), data.game.get("upper")
    if value is not None:
        head = (f"The game value V = {format_number(value)}: the best detection probability "
                "any patrol, with any memory, guarantees against the blind intruder (it knows "
                "the strategy, not the state, and may pick any segment and start time; "
                "`analytic.game.game_value`, see the docs page \"The game value\"). Each "
                "policy's `blind` value, and V minus it:")
        reference = float(value)
    else:
        head = (f"The exact game value is past the LP's budget here; an upper bound is V <= "
                f"{format_number(upper)} (`analytic.game.game_value_bound`). Each policy's "
                "`blind` value, and the bound minus it:")
        reference = float(upper if upper is not None else 1.0)
    rows = [[label, format_number(blind), f"{reference - blind:.6f}"]
            for label, blind in data.game["blind"].items()]
    return ["## Against the blind intruder: the game value", "", head, "",
            markdown_table(["policy", "`blind`", "V - blind" if value is not None
                            else "bound - blind"], rows), ""]


def render_markdown(data: ReportData, figure_files: Mapping[str, str] = FIGURE_FILES) -> str:
    """The report as Markdown, linking the figures by their file names."""
    s = data.section
    obj = data.objective
    sweep = data.profiles["sweep"]
    command = (f"fence-patrol report --num-segments {s.d} --penetration-time {s.t} "
               f"--tau {s.tau} --p-detect {s.p_d:g} "
               f"--topology {s.topology} --objective {obj} --seed {data.seed}")
    if data.patience:
        command += " --patience " + ",".join(str(h) for h in data.patience)
    columns = [*OBJECTIVES, *(patient_column(h) for h in data.patience)]
    values_rows = []
    for name in OBJECTIVES:
        p, findp_value = data.findp[name]
        optimised_value = data.optimized[name][1]
        values_rows.append([f"`{name}`", format_number(sweep.values[name]), f"{p:.6f}",
                            format_number(findp_value), format_number(optimised_value),
                            f"{optimised_value - findp_value:+.6f}"])
    cross_rows = [[profile.label, *(format_number(profile.values[name]) for name in columns)]
                  for profile in data.profiles.values()]
    contrast_rows = [[topology, *(format_number(profile.values[name]) for name in OBJECTIVES),
                      f"{data.contrast_findp[topology][0]:.6f}",
                      format_number(data.contrast_findp[topology][1])]
                     for topology, profile in data.contrast.items()]
    featured = data.featured()
    worst_rows = [[str(j), *(format_number(profile.worst[j]) for profile in featured),
                   *(format_number(profile.average[j]) for profile in featured)]
                  for j in range(s.d)]
    meanings = "\n".join(f"- `{name}`: {text}." for name, text in OBJECTIVE_MEANING.items())
    parts = [
        "# Fence-patrol analytic report",
        "",
        f"Model: one robot in its section, **{s.topology}** topology, d = {s.d} segments, "
        f"penetration time t = {s.t}, turn cost tau = {s.tau}, detection probability per step "
        f"p_d = {s.p_d:g}. The patrol starts at (pos 0, heading +1, free). All numbers are "
        "exact (the analytic engine, no sampling).",
        "",
        f"Reproduce with `{command}`.",
        "",
        "Objectives:",
        "",
        meanings,
        "",
        "## Exact values",
        "",
        "Deterministic sweep (p = 1), FindP (best constant straight-probability p) and the "
        f"optimised per-state policy (`optimize_policy`, seed {data.seed}), each for the "
        "objective of its row; *gain* is optimised minus FindP.",
        "",
        markdown_table(["objective", "sweep", "FindP p", "FindP value", "optimised", "gain"],
                  values_rows),
        "",
        "Every policy under every objective (a policy tuned for one intruder, measured "
        "against the others):",
        "",
        markdown_table(["policy", *(f"`{name}`" for name in columns)], cross_rows),
        "",
        "## The ppd matrix",
        "",
        f"![ppd heatmap]({figure_files['heatmap']})",
        "",
        "Row pos, column j: the probability of detecting an intruder that starts its "
        f"penetration of segment j when the robot is free at pos heading +1, for the sweep, "
        f"FindP for `{obj}` and the optimised policy for `{obj}`. The diagonal (the robot "
        "already in j at time 0) is at least p_d; elsewhere ppd depends on how soon, and how "
        "often, the robot can be in j within the t steps of the penetration.",
        "",
        "## ppd along the section",
        "",
        f"![ppd along the section]({figure_files['section']})",
        "",
        "Left: for each segment j, the least ppd_j over the states the patrol keeps "
        "returning to (its recurrent states from the start) in which j is free: what a "
        "full-knowledge intruder that always attacks j gets if it waits for the worst moment. "
        "The minimum of this curve over j is the policy's `strong` value. Right: the long-run "
        "average of ppd_j over the moments at which j is free (an intruder arriving at a "
        "random moment). " + " ".join(_weakest_sentence(profile) for profile in featured),
        "",
        markdown_table(["j", *(f"worst: {p.label}" for p in featured),
                   *(f"average: {p.label}" for p in featured)], worst_rows),
        "",
        *_game_section(data),
        "## FindP and the optimised per-state policies",
        "",
        f"![FindP curves]({figure_files['findp']})",
        "",
        "Curves: the value of the constant policy p for each objective; dots: FindP's "
        "optimum; dashed lines: the optimised per-state policy's value. A dashed line above "
        "its curve's peak is an improvement no constant p can reach.",
        "",
        f"![optimised policies]({figure_files['policy']})",
        "",
        "The optimised straight-probability of every free state (pos, heading); the outward "
        "ends of a line section always turn and are left out. Grey: FindP's constant p.",
        "",
        f"Optimised policy for `{obj}` (value {format_number(data.optimized[obj][1])}):",
        "",
        _policy_md(data.optimized[obj][0], s.topology),
        "",
        "## Line versus ring",
        "",
        f"![line vs ring]({figure_files['line_ring']})",
        "",
        f"The same d, t, tau, p_d and the same constant p = {data.contrast_p:.6f} (FindP for "
        f"`{obj}` on the {s.topology}) on the open line (forced turns at the section ends) "
        "and on the closed ring (a cycle of d positions, no ends). "
        + " ".join(f"{topology.capitalize()}: {_weakest_sentence(profile, name=False)}"
                   for topology, profile in data.contrast.items())
        + f" The last two columns: FindP for `{obj}` on each topology (its own best p).",
        "",
        markdown_table(["topology", *(f"`{name}` at p" for name in OBJECTIVES),
                   f"FindP p (`{obj}`)", f"FindP value (`{obj}`)"], contrast_rows),
        "",
    ]
    return "\n".join(parts)


# ----------------------------------------------------------------------------- writing
@dataclass(frozen=True)
class WrittenReport:
    """What :func:`write_report` wrote: the folder, the files (Markdown last), the numbers."""

    out_dir: Path
    files: list[Path]
    values: dict[str, Any]
    data: ReportData


#: the figure of the whole fence (a model with territories or sensing, :func:`fence_section`)
FENCE_FIGURE = "report_fence.png"


def fence_section(fence: FenceModel, objective: str) -> tuple[list[str], dict[str, Any], bytes]:
    """The report's part on the whole fence: territories, sensing, team values, the figure.

    For a model whose segments several robots watch (territories, sensing; not the paper's
    layout): the sweep and FindP per robot (:func:`analytic.team_optimize.team_find_p`, for
    ``objective``) as team values of every objective (:func:`analytic.team.team_value`), and
    the ppd along the whole fence with the territories marked
    (:mod:`fence_patrol.reports.fence_plot`).

    Returns
    -------
    markdown lines, the JSON entry, the PNG
    """
    from analytic.team import team_value
    from analytic.team_optimize import team_find_p
    from fence_patrol.reports.fence_plot import fence_ppd_figure

    lengths = fence.territory_lengths
    findp = team_find_p(fence, objective)
    policies: dict[str, list[FloatArray]] = {
        "sweep": [np.ones((d, 2)) for d in lengths],
        f"FindP per robot ({objective})": list(findp.policies(lengths))}
    values = {name: {o: team_value(fence, pols, o) for o in ALL_OBJECTIVES}
              for name, pols in policies.items()}
    figure = fence_ppd_figure(fence, policies,
                              title="long-run average ppd along the fence, territories below")
    sensing = ", ".join(f"{k:+d}: {v:g}" for k, v in fence.sensing_profile.items())
    rows = [[name, *(format_number(v[o]) for o in ALL_OBJECTIVES)] for name, v in values.items()]
    lines = [
        "## The whole fence: territories and sensing", "",
        f"N = {fence.num_segments} segments, k = {fence.num_robots} robots, territories "
        + ", ".join(f"r{r}: {a}-{b}" for r, (a, b) in enumerate(fence.territories))
        + f"; sensing profile {{{sensing}}} (offset ahead in the heading: probability per "
        f"step); coupling `{fence.coupling}`. FindP per robot for `{objective}`: p = "
        + ", ".join(f"{p:.4f}" for p in findp.straight) + ". Team values (exact, joint chain):",
        "", markdown_table(["policy", *(f"`{o}`" for o in ALL_OBJECTIVES)], rows), "",
        f"![ppd along the fence]({FENCE_FIGURE})", "",
        "The long-run average ppd of every segment of the fence (what the blind intruder "
        "faces); the bars below the axis are the robots' territories.", ""]
    entry = {"num_segments": fence.num_segments, "num_robots": fence.num_robots,
             "territories": [list(t) for t in fence.territories],
             "sensing": {str(k): v for k, v in fence.sensing_profile.items()},
             "coupling": fence.coupling, "findp_per_robot": list(findp.straight),
             "team_values": values}
    return lines, entry, png_bytes(figure)


def write_report(out_dir: str | os.PathLike[str], d: int, t: int, tau: int = 1,
                 p_d: float = 1.0, topology: str = "line", *, objective: str = "strong",
                 seed: int = 0, progress: bool = True,
                 fence: FenceModel | None = None,
                 patience: Sequence[int] = ()) -> WrittenReport:
    """Compute the report and write ``report.md``, ``report.json`` and the PNGs to ``out_dir``.

    ``fence``: a model with territories or sensing (not the paper's layout) adds the part on
    the whole fence (:func:`fence_section`; ``report.json`` key ``fence``). Nothing is written
    before the analysis has finished; each file is replaced atomically and ``report.md`` comes
    last.
    """
    data = compute_report(d, t, tau, p_d, topology, objective, seed=seed, progress=progress,
                          patience=patience)
    # render everything, then write: a failure while rendering leaves the folder as it was
    figures = {FIGURE_FILES[key]: maker(data) for key, maker in FIGURE_MAKERS.items()}
    values = report_values(data)
    document = report_document(data)
    markdown_text = render_markdown(data)
    if fence is not None and not fence.is_partition:
        lines, entry, png = fence_section(fence, objective)
        figures[FENCE_FIGURE] = png
        document["fence"] = entry
        values["fence"] = entry
        head, sep, rest = markdown_text.partition("## Exact values")
        markdown_text = head + "\n".join(lines) + "\n" + sep + rest
    json_text = json.dumps(document, indent=1, allow_nan=False) + "\n"
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for name, content in [*figures.items(), (JSON_FILE, json_text.encode()),
                          (MARKDOWN_FILE, markdown_text.encode())]:
        _atomic_write(folder / name, content)
        written.append(folder / name)
    return WrittenReport(folder, written, values, data)
