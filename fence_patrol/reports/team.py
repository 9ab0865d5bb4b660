"""The report of a learned team on a coupled fence: exact values and the value of coordination.

Renders a finished :class:`agents.evaluation.TeamEvaluation` (computed by the trainer, the
layer rule of docs/development.md) as ``report.md`` and ``report.html`` of the run folder.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents.evaluation import CoordinationValue, TeamEvaluation
from analytic.files import write_bytes_atomic, write_text_atomic
from fence_patrol.reports.common import format_number, html_page, markdown_table

__all__ = ["CURVE_FIGURE", "FENCE_FIGURE", "coordination_rows", "opening_lines",
           "team_curve_figure", "team_fence_figure", "team_markdown", "write_team_report"]

#: the report's figure of the learned team's ppd along the whole fence
FENCE_FIGURE = "team_fence_ppd.png"
#: the report's figure of the training curve (exact value after every update)
CURVE_FIGURE = "team_training.png"


def _share(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f}%"


def coordination_rows(value: CoordinationValue) -> tuple[list[str], list[list[str]]]:
    """Header and one row: the value of coordination and the learned team's share of it."""
    header = ["objective", "best independent", "joint optimum", "coordination value",
              "learned", "learned / independent", "learned / joint", "gap closed"]
    row = [value.objective, format_number(value.independent, 4),
           "n/a" if value.joint is None else format_number(value.joint, 4),
           "n/a" if value.gap is None else format_number(value.gap, 4),
           "n/a" if value.learned is None else format_number(value.learned, 4),
           _share(value.share_of_independent), _share(value.share_of_joint),
           _share(value.gap_closed)]
    return header, [row]


def opening_lines(evaluation: TeamEvaluation, choices: Sequence[str] = ()) -> list[str]:
    """What the report compares (the intruder trained against first, the learner, the
    automatic choices) and its headline: the learned team's share of the best independent
    optimum, a whole-fence value."""
    c = evaluation.coordination
    observe = ("every robot sees the whole team's state (a joint policy)"
               if evaluation.observe == "team" else "each robot sees its own state")
    lines = [f"Trained against **`{evaluation.intruder}`** (objective `{c.objective}`) with "
             f"**`{evaluation.algorithm}`**; {observe}. This report compares the learned "
             "team's exact value on the whole fence with the best team policies the optimisers "
             "find on the same fence: robots deciding independently, under the shared draw, "
             "and (two robots) seeing each other.", ""]
    if choices:
        lines += ["Chosen automatically for this run: " + "; ".join(choices) + ".", ""]
    if c.learned is not None:
        lines += [f"**Headline: {_share(c.share_of_independent)} of the best independent "
                  f"optimum** (learned {format_number(c.learned, 4)}, best independent "
                  f"{format_number(c.independent, 4)}"
                  + ("" if c.joint is None else
                     f", joint optimum {format_number(c.joint, 4)}: "
                     f"{_share(c.share_of_joint)} of it")
                  + "). Every number is the whole fence's: the team is scored on its joint "
                  "chain, not one section.", ""]
    return lines


def _choices(run_dir: Path) -> list[str]:
    """The automatic choices the run recorded in its ``config.json`` (none for older runs)."""
    import json

    try:
        config = json.loads((run_dir / "config.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    choices = config.get("choices") if isinstance(config, dict) else None
    return [str(c) for c in choices] if isinstance(choices, list) else []


def team_markdown(run_name: str, evaluation: TeamEvaluation,
                  history: Sequence[dict[str, Any]] = (), choices: Sequence[str] = (), *,
                  opening: bool = False) -> str:
    """The Markdown report of a team run; ``opening``: start with :func:`opening_lines` (a
    trained run's report; a scored policy's report words its own)."""
    m = evaluation.model
    lines = [f"# Team evaluation: {run_name}", "",
             *(opening_lines(evaluation, choices) if opening else []),
             f"{evaluation.algorithm}, observations: {evaluation.observe}, trained against "
             f"{evaluation.intruder}.", "",
             f"Fence: N={m['num_segments']}, k={m['num_robots']}, tau={m['tau']}, "
             f"t={m['penetration_time']}, territories {m['territories']}, sensing "
             f"{m['sensing']}, coupling {m['coupling']}.", "",
             "## Exact values of the learned team", "",
             markdown_table(["intruder", "exact value"],
                            [[name, format_number(v, 4)]
                             for name, v in evaluation.learned.items()]), "",
             "## The value of coordination", "",
             "Joint optimum (robots that see each other, k = 2, on these territories) minus "
             "the best independent per-robot optimum, and the learned team's share of each "
             f"(team optimisers of analytic.team_optimize, settings {evaluation.optimizer}: "
             "the references of analytic.team_references, which `fence-patrol partition` "
             "uses by default too; each reference is the exact value of a policy found).", ""]
    header, rows = coordination_rows(evaluation.coordination)
    lines += [markdown_table(header, rows), ""]
    coordinated = evaluation.references.get("coordinated")
    if coordinated is not None:
        lines += [f"Best per-robot policies under the shared draw (coordinated coupling): "
                  f"{format_number(coordinated, 4)}.", ""]
    if _has_fence_ppd(evaluation):
        lines += ["## ppd along the whole fence", "",
                  "The learned team's long-run average and worst (least over the recurrent joint "
                  "states) ppd of every segment, the territories as bars below"
                  + (" (its joint policy)." if evaluation.policies is None else "."), "",
                  f"![ppd along the fence]({FENCE_FIGURE})", ""]
    if history:
        best = max(history, key=lambda p: p["exact_value"])
        lines += ["## Training curve", "",
                  f"Exact value against {evaluation.intruder} after every update: "
                  f"{format_number(history[0]['exact_value'], 4)} after the first, "
                  f"{format_number(history[-1]['exact_value'], 4)} after the last "
                  f"({len(history)} updates, {history[-1]['timesteps']:,} robot-steps), best "
                  f"{format_number(best['exact_value'], 4)} (update {best['update']}); every "
                  "point is in metrics.json's training.history.", "",
                  f"![training curve]({CURVE_FIGURE})", ""]
    return "\n".join(lines)


def team_curve_figure(evaluation: TeamEvaluation, history: Sequence[dict[str, Any]]) -> bytes:
    """PNG of the exact value against robot-steps, with the references as lines."""
    from fence_patrol.reports.common import new_figure, png_bytes

    figure = new_figure(7.0, 3.2)
    axes = figure.add_subplot()
    axes.plot([p["timesteps"] for p in history], [p["exact_value"] for p in history],
              marker="." if len(history) < 50 else None, label=f"learned ({evaluation.algorithm})")
    c = evaluation.coordination
    axes.axhline(c.independent, color="gray", linestyle="--", label="best independent")
    if c.joint is not None:
        axes.axhline(c.joint, color="black", linestyle=":", label="joint optimum")
    axes.set_xlabel("robot-steps")
    axes.set_ylabel(f"exact value ({c.objective})")
    axes.set_title(f"training curve against {evaluation.intruder}")
    axes.legend(fontsize=8)
    return png_bytes(figure)


def _has_fence_ppd(evaluation: TeamEvaluation) -> bool:
    return bool(evaluation.fence_ppd or evaluation.policies)


def team_fence_figure(evaluation: TeamEvaluation) -> bytes:
    """PNG of the learned team's average and worst ppd along the whole fence: the evaluation's
    curves, or for an evaluation made before they were stored, those of its per-robot tables."""
    import numpy as np

    from agents.fence_args import fence_from
    from fence_patrol.reports.common import new_figure, png_bytes
    from fence_patrol.reports.fence_plot import draw_fence_ppd, fence_ppd_curves

    m = evaluation.model
    model = fence_from(m, territories=tuple((int(a), int(b)) for a, b in m["territories"]),
                       sensing={int(o): float(q) for o, q in m["sensing"]})
    curves: dict[str, Any] = dict(evaluation.fence_ppd) if evaluation.fence_ppd else \
        fence_ppd_curves(model, [np.asarray(p) for p in evaluation.policies or []])
    figure = new_figure(7.0, 3.2)
    draw_fence_ppd(figure.add_subplot(), model,
                   {"long-run average": curves["average"], "worst": curves["worst"]},
                   title=f"learned team ({evaluation.algorithm}): ppd along the fence")
    return png_bytes(figure)


def write_team_report(run_dir: Path, evaluation: TeamEvaluation,
                      history: Sequence[dict[str, Any]] = ()) -> list[Path]:
    """Render, then write ``report.md``, ``report.html`` and the figure (each atomically)."""
    text = team_markdown(run_dir.name, evaluation, history, _choices(run_dir), opening=True)
    images = {FENCE_FIGURE: team_fence_figure(evaluation)} if _has_fence_ppd(evaluation) \
        else {}
    if history:
        images[CURVE_FIGURE] = team_curve_figure(evaluation, history)
    from fence_patrol.reports.rollout import still_section

    still_lines, still = still_section(run_dir)  # fence-patrol rollout's, if any
    text += ("\n" + "\n".join(still_lines)) if still_lines else ""
    page = html_page(f"Team evaluation of {run_dir.name}", text, {**images, **still})
    written = [write_bytes_atomic(run_dir / name, data) for name, data in images.items()]
    return [*written, write_text_atomic(run_dir / "report.md", text),
            write_text_atomic(run_dir / "report.html", page)]
