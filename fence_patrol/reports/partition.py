"""The price of partition: the best team on equal disjoint sections against shared territories.

For one fence, team and intruder (objective), :func:`price_of_partition` optimises the team on
each layout -- the paper's equal disjoint sections, the sections extended by an overlap of
``o = 1, 2, ...`` segments at each inner end, every robot on the whole fence -- and, for teams
of two, the joint policy on the whole fence (each robot's straight-probability depends on the
joint state). Every value is exact for the policy reported (the team optimisers of
:mod:`analytic.team_optimize`, cross-checked with :func:`analytic.team.team_value`); the
optimisers are heuristics, so a value is what the best policy found reaches.
:func:`write_partition` writes the table (Markdown), the JSON document and a figure of the ppd
along the whole fence per layout.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from analytic import team_optimize as to
from analytic.errors import ParameterError
from analytic.files import save_figure_atomic, write_json_atomic, write_text_atomic
from analytic.model import FenceModel
from analytic.team import joint_policy_value, team_value
from fence_patrol.reports.common import format_number, markdown_table, versioned
from fence_patrol.reports.fence_plot import draw_fence_ppd, fence_ppd_curves

__all__ = ["SECONDS_PER_ENTRY", "LayoutResult", "PartitionResult", "estimate_seconds",
           "layouts", "partition_markdown", "price_of_partition", "write_partition"]

#: measured cost of one relaxed evaluation (forward + backward) per float64 entry of the joint
#: recursion, and of one exact evaluation, on one busy core (analytic.team_optimize)
SECONDS_PER_ENTRY = 8e-9
EXACT_SECONDS_PER_ENTRY = 1.2e-8
#: exact evaluations of one layout's search besides the gradient stage (FindP grid and
#: coordinate search, snapped candidates), and the one-robot optimisations per layout
_EXACT_EVALUATIONS = 90
_ONE_ROBOT_SECONDS = 6.0


@dataclass(frozen=True)
class LayoutResult:
    """One row of the price of partition.

    Attributes
    ----------
    name : ``"sections"``, ``"overlap o"``, ``"territories"``, ``"whole fence"`` or ``"joint"``
    territories : the robots' (first, last) segments
    status : ``"ok"`` or why the row was not computed
    value : exact team value of the best policy found (None when not computed)
    findp, findp_straight : FindP per robot's value and constants (None for the joint row)
    team_value : the same policies' value by :func:`analytic.team.team_value` (the joint row:
        :func:`analytic.team.joint_policy_value`)
    source : which optimiser stage found the winner
    policies : one (d_r, 2) list per robot (per-robot rows)
    joint : for the joint row, ``{"states": (n, k, 3), "straight": (n, k)}``
    average_ppd, worst_ppd : the ppd of every global segment (figure), shape (N,)
    joint_states, work : the joint chain's size and one evaluation's float64 entries
    seconds : wall time
    bounds : a row not optimised under the shared draw (``strong_avg`` / ``weak``): the FindP
        per robot reference's exact bounds and Monte Carlo estimate (:func:`_reference_bounds`)
    """

    name: str
    territories: tuple[tuple[int, int], ...]
    status: str
    value: float | None = None
    findp: float | None = None
    findp_straight: tuple[float, ...] | None = None
    team_value: float | None = None
    source: str | None = None
    policies: list[list[list[float]]] | None = None
    joint: dict[str, Any] | None = None
    average_ppd: list[float] | None = None
    worst_ppd: list[float] | None = None
    joint_states: int = 0
    work: int = 0
    seconds: float = 0.0
    bounds: dict[str, Any] | None = None


@dataclass(frozen=True)
class PartitionResult:
    """Every layout's row, with the fence and the objective."""

    model: FenceModel
    objective: str
    rows: list[LayoutResult] = field(default_factory=list)

    def row(self, name: str) -> LayoutResult:
        for row in self.rows:
            if row.name == name:
                return row
        raise KeyError(name)

    def to_json(self) -> dict[str, Any]:
        m = self.model
        return {"model": model_json(m), "objective": self.objective,
                "layouts": [dataclasses.asdict(r) for r in self.rows]}


def model_json(model: FenceModel) -> dict[str, Any]:
    """The fence as plain values."""
    return {"num_segments": model.num_segments, "num_robots": model.num_robots,
            "tau": model.tau, "penetration_time": model.penetration_time,
            "p_detect": model.p_detect, "topology": model.topology,
            "sensing": {str(k): v for k, v in model.sensing_profile.items()},
            "coupling": model.coupling}


def layouts(model: FenceModel, overlaps: Sequence[int], whole: bool,
            territories: tuple[tuple[int, int], ...] | None = None
            ) -> list[tuple[str, FenceModel | None, str]]:
    """(name, model or None, why not) of every layout asked for, sections first."""
    def laid_out(layout: tuple[tuple[int, int], ...] | None, overlap: int = 0) -> FenceModel:
        # the fence on another layout: every other field carried (dataclasses.replace)
        return dataclasses.replace(model, territories=layout, overlap=overlap)  # type: ignore[arg-type]

    out: list[tuple[str, FenceModel | None, str]] = []
    n, k = model.num_segments, model.num_robots
    if n % k == 0:
        out.append(("sections", laid_out(None), ""))
    else:
        out.append(("sections", None, f"N={n} is not divisible by k={k}"))
    for o in overlaps:
        try:
            out.append((f"overlap {o}", laid_out(None, o), ""))
        except ParameterError as err:
            out.append((f"overlap {o}", None, str(err)))
    if territories is not None:
        out.append(("territories", laid_out(territories), ""))
    if whole:
        out.append(("whole fence", laid_out(((0, n - 1),) * k), ""))
    return out


def _work(model: FenceModel) -> tuple[int, int]:
    if to.team_layout(model).is_partition:
        return 0, 0  # the one-robot optimiser is exact for the team
    states, work = to.joint_work(model)
    return states, work


def estimate_seconds(work: int, restarts: int, iterations: int, joint: bool = False,
                     choices: int = 0) -> float:
    """Rough wall time of one layout's optimisation (gradient stage + exact evaluations).

    ``choices``: free states with a choice, over all robots (the coordinate polish tries
    about 7 values of each).
    """
    gradient = restarts * iterations * work * SECONDS_PER_ENTRY
    exact = (_EXACT_EVALUATIONS + 7 * choices) * work * EXACT_SECONDS_PER_ENTRY
    return gradient + exact + (0.0 if joint else _ONE_ROBOT_SECONDS)


def price_of_partition(model: FenceModel, objective: str = "strong", *,
                       overlaps: Sequence[int] = (1, 2), whole: bool = True,
                       joint: bool = True,
                       territories: tuple[tuple[int, int], ...] | None = None,
                       seed: int = 0, restarts: int = 4, iterations: int = 100,
                       max_seconds: float = 600.0,
                       progress: Callable[[str], None] | None = None) -> PartitionResult:
    """Optimise the team on every layout (module doc); refuse up front what would not fit.

    Rows whose joint chain is over :data:`analytic.team_optimize.MAX_JOINT_WORK` are kept with
    their estimate as status; a total estimated time over ``max_seconds`` is a
    :class:`~analytic.errors.ParameterError` naming ``max_seconds`` before any optimisation.
    The joint row (teams of two) optimises joint policies on the whole fence.
    """
    if model.topology != "line":
        raise ParameterError("topology", "the price of partition compares territories, which "
                                         "belong to the line; got topology='ring'")
    plan = layouts(model, overlaps, whole, territories)
    sized: list[tuple[str, FenceModel | None, str, int, int]] = []
    total = 0.0
    for name, layout_model, why in plan:
        if layout_model is None:
            sized.append((name, None, why, 0, 0))
            continue
        states, work = _work(layout_model)
        if work > to.MAX_JOINT_WORK:
            sized.append((name, None, f"not computed: {states} joint states, about "
                                      f"{work:.1e} float64 entries per evaluation (limit "
                                      f"{to.MAX_JOINT_WORK:.0e})", states, work))
            continue
        choices = 2 * sum(layout_model.territory_lengths)
        total += estimate_seconds(work, restarts, iterations, choices=choices) if work else 10.0
        sized.append((name, layout_model, "", states, work))
    whole_model = next((m for n, m, _, _, _ in sized if n == "whole fence" and m), None)
    do_joint = joint and model.num_robots == 2 and whole_model is not None
    if do_joint:
        assert whole_model is not None
        total += estimate_seconds(_work(whole_model)[1], restarts, iterations, joint=True)
    if total > max_seconds:
        raise ParameterError("max_seconds", f"max_seconds: the layouts asked for would take "
                                            f"about {total:.0f} s (estimate), over "
                                            f"{max_seconds:g} s; ask for fewer overlaps, "
                                            f"--no-whole, a smaller fence or fewer restarts")
    result = PartitionResult(model, objective)
    whole_best: to.TeamPolicyResult | None = None
    found: list[tuple[FenceModel, tuple[np.ndarray, ...]]] = []  # carried to larger layouts
    for name, layout_model, why, states, work in sized:
        if layout_model is None:
            result.rows.append(LayoutResult(
                name, _territories_of(model, name), why, joint_states=states, work=work,
                bounds=_reference_bounds(model, name, objective, overlaps, territories)))
            continue
        if progress:
            progress(f"{name}: territories {list(layout_model.territories)}")
        begin = time.perf_counter()
        best = to.optimize_team_policy(layout_model, objective, seed=seed, restarts=restarts,
                                       iterations=iterations,
                                       seeds=_embedded(found, layout_model))
        found.append((layout_model, best.policies))
        if name == "whole fence":
            whole_best = best
        try:
            curves: dict[str, Any] | None = fence_ppd_curves(layout_model, list(best.policies))
        except ParameterError as err:  # the figure's joint chain is over the limits
            if err.parameter != "num_robots":
                raise
            curves = None  # the value is exact all the same (e.g. a coordinated team in lockstep)
        checked = team_value(layout_model, list(best.policies), objective)
        result.rows.append(LayoutResult(
            name, layout_model.territories, "ok", best.value, best.find_p.value,
            best.find_p.straight, checked, best.source, [p.tolist() for p in best.policies],
            None, None if curves is None else curves["average"].tolist(),
            None if curves is None else curves["worst"].tolist(), states, work,
            time.perf_counter() - begin))
    if do_joint and whole_model is not None and whole_best is not None:
        if progress:
            progress("joint policy on the whole fence")
        begin = time.perf_counter()
        joint_best = to.optimize_joint_policy(whole_model, objective, seed=seed,
                                              restarts=restarts, iterations=iterations,
                                              per_robot=whole_best,
                                              seeds=_embedded(found, whole_model))
        coverage = _joint_curves(whole_model, joint_best.straight)
        states, work = _work(whole_model)
        checked = joint_policy_value(whole_model,
                                     joint_best.dense(whole_model.territory_lengths), objective)
        result.rows.append(LayoutResult(
            "joint", whole_model.territories, "ok", joint_best.value, None, None, checked,
            joint_best.source, None,
            {"states": joint_best.states.tolist(), "straight": joint_best.straight.tolist(),
             "start_value": joint_best.per_robot_value},
            coverage["average"].tolist(), coverage["worst"].tolist(), states, work,
            time.perf_counter() - begin))
    return result


def _reference_bounds(model: FenceModel, name: str, objective: str, overlaps: Sequence[int],
                      territories: tuple[tuple[int, int], ...] | None) -> dict[str, Any] | None:
    """A row the optimisers cannot take under the shared draw (``strong_avg`` or ``weak``, the
    joint chain over their limits): the exact bounds (:func:`analytic.coordinated.team_bounds`)
    and a Monte Carlo estimate (:func:`agents.coordinated_estimate.coordinated_estimate`) of
    its FindP per robot reference, each robot the one-robot FindP constant of its territory.
    None where that does not apply or cannot be computed either."""
    if model.coupling != "coordinated" or objective not in ("strong_avg", "weak"):
        return None
    layout = next((m for n, m, _ in layouts(model, overlaps, True, territories) if n == name),
                  None)
    if layout is None:
        return None
    from agents.coordinated_estimate import coordinated_estimate
    from analytic.coordinated import team_bounds
    from analytic.optimize import find_p

    try:
        straight = [find_p(d, layout.penetration_time, layout.tau, layout.p_detect, objective)[0]
                    for d in layout.territory_lengths]
        bounds = team_bounds(layout, straight, objective)
        estimate = None if bounds.exact else coordinated_estimate(layout, straight, objective,
                                                                  patrols=32, steps=400)
    except ParameterError:
        return None
    out: dict[str, Any] = {"reference": "FindP per robot (one-robot FindP on each territory)",
                           "straight": straight, **bounds.to_json(), "text": bounds.describe()}
    if estimate is not None:
        out["estimate"] = estimate.to_json()
        out["estimate_text"] = estimate.describe()
    return out


def _embedded(found: Sequence[tuple[FenceModel, tuple[np.ndarray, ...]]], target: FenceModel
              ) -> list[tuple[np.ndarray, ...]]:
    """Every earlier layout's optimum whose territories fit inside ``target``'s."""
    out = []
    for source, policies in found:
        try:
            out.append(to.embed_policies(source, policies, target))
        except ParameterError:
            continue
    return out


def _territories_of(model: FenceModel, name: str) -> tuple[tuple[int, int], ...]:
    return () if name != "sections" or model.num_segments % model.num_robots else \
        tuple(model.territories)


def _joint_curves(model: FenceModel, straight: np.ndarray) -> dict[str, np.ndarray]:
    layout = to.team_layout(model)
    joint = to._joint(layout, to._check_start(layout, None))
    q = to._joint_q(joint, straight)
    prob = to._outcome_probabilities(q, joint.in_g, "independent")
    reachable, closed, freq = to._closed_frequencies(joint, prob)
    ppd = to._ppd(joint, prob, reachable)
    return {"average": freq @ ppd, "worst": ppd[closed].min(axis=0)}


def _territory_text(territories: Sequence[Sequence[int]]) -> str:
    return ",".join(f"{a}-{b}" for a, b in territories) if territories else "-"


def partition_rows(result: PartitionResult) -> tuple[list[str], list[list[str]]]:
    """Header and formatted rows of the table (shared by Markdown and text)."""
    sections = next((r.value for r in result.rows if r.name == "sections"
                     and r.value is not None), None)
    header = ["layout", "territories", "FindP per robot", "optimum", "vs sections", "found by",
              "seconds"]
    rows = []
    for r in result.rows:
        if r.status != "ok":
            findp = "-" if r.bounds is None else str(r.bounds["text"])
            rows.append([r.name, _territory_text(r.territories), findp, "-", "-",
                         "not computed", "-"])
            continue
        diff = None if sections is None or r.value is None else r.value - sections
        gain = "" if diff is None else f"{0.0 if abs(diff) < 5e-5 else diff:+.4f}"
        rows.append([r.name, _territory_text(r.territories), format_number(r.findp, 4),
                     format_number(r.value, 4), gain, str(r.source), f"{r.seconds:.0f}"])
    return header, rows


def partition_notes(result: PartitionResult) -> list[str]:
    """One line per layout not computed, saying why (with its reference's bounds under the
    shared draw, where the optimisers cannot take it)."""
    lines = []
    for r in result.rows:
        if r.status == "ok":
            continue
        lines.append(f"- {r.name}: {r.status}")
        if r.bounds is not None:
            lines.append(f"  - not optimised; its {r.bounds['reference']}: {result.objective} "
                         f"{r.bounds['text']}"
                         + (f", {r.bounds['estimate_text']}" if "estimate_text" in r.bounds
                            else ""))
    return lines


def partition_markdown(result: PartitionResult, command: str | None = None) -> str:
    """The report as Markdown (table, figure link, what each row means)."""
    m = result.model
    header, rows = partition_rows(result)
    sensing = ", ".join(f"{k}: {v:g}" for k, v in m.sensing_profile.items())
    lines = [f"# Price of partition: N={m.num_segments}, k={m.num_robots}, "
             f"t={m.penetration_time}, tau={m.tau}, sensing {{{sensing}}}, {m.coupling}",
             "", f"Objective `{result.objective}`; every value is exact for the policy found "
             "(the optimisers are heuristics; FindP per robot is their baseline).", ""]
    if command:
        lines += ["```", command, "```", ""]
    lines += [markdown_table(header, rows), "", *partition_notes(result), "",
              "![ppd along the fence](partition.png)", ""]
    if any(r.name == "joint" for r in result.rows):
        lines += ["The joint row: robots that see each other (each straight-probability a "
                  "function of the joint state, independent draws), on the whole fence.", ""]
    return "\n".join(lines)


def partition_figure(result: PartitionResult) -> Any:
    """Average ppd along the fence of each computed layout, one panel per layout."""
    from fence_patrol.reports.common import new_figure

    done = [r for r in result.rows if r.status == "ok" and r.average_ppd is not None]
    figure = new_figure(7.5, 2.2 * max(len(done), 1) + 0.4)
    axes = figure.subplots(max(len(done), 1), 1, sharex=True, squeeze=False)[:, 0]
    for ax, row in zip(axes, done, strict=False):
        shown = dataclasses.replace(result.model, territories=row.territories, overlap=0)
        draw_fence_ppd(ax, shown, {"long-run average": row.average_ppd or [],
                                   "worst recurrent state": row.worst_ppd or []},
                       title=f"{row.name}: {result.objective} = {format_number(row.value, 4)}")
    return figure


def write_partition(out_dir: str | Path, result: PartitionResult,
                    command: str | None = None) -> list[Path]:
    """Write partition.md, partition.json and partition.png into ``out_dir`` (atomically)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [
        save_figure_atomic(partition_figure(result), out / "partition.png"),
        write_json_atomic(out / "partition.json", versioned("partition", result.to_json()),
                          allow_nan=False),
        write_text_atomic(out / "partition.md", partition_markdown(result, command)),
    ]
    return written
