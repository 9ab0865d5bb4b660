"""The report of a learned team on a coupled fence: exact values and the value of coordination.

Renders a finished :class:`agents.evaluation.TeamEvaluation` (computed by the trainer, the
layer rule of docs/development.md) as ``report.md`` and ``report.html`` of the run folder.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents.evaluation import CoordinationValue, TeamEvaluation
from analytic.files import write_text_atomic
from fence_patrol.reports.common import format_number, html_page, markdown_table

__all__ = ["coordination_rows", "team_markdown", "write_team_report"]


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


def team_markdown(run_name: str, evaluation: TeamEvaluation,
                  history: Sequence[dict[str, Any]] = ()) -> str:
    """The Markdown report of a team run."""
    m = evaluation.model
    lines = [f"# Team evaluation: {run_name}", "",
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
             "Joint optimum (robots that see each other, k = 2) minus the best independent "
             "per-robot optimum, and the learned team's share of each (team optimisers of "
             f"analytic.team_optimize, settings {evaluation.optimizer}; each reference is the "
             "exact value of a policy found).", ""]
    header, rows = coordination_rows(evaluation.coordination)
    lines += [markdown_table(header, rows), ""]
    coordinated = evaluation.references.get("coordinated")
    if coordinated is not None:
        lines += [f"Best per-robot policies under the shared draw (coordinated coupling): "
                  f"{format_number(coordinated, 4)}.", ""]
    if history:
        lines += ["## Training curve", "",
                  markdown_table(["update", "robot-steps", f"exact ({evaluation.intruder})"],
                                 [[str(p["update"]), str(p["timesteps"]),
                                   format_number(p["exact_value"], 4)] for p in history]), ""]
    return "\n".join(lines)


def write_team_report(run_dir: Path, evaluation: TeamEvaluation,
                      history: Sequence[dict[str, Any]] = ()) -> list[Path]:
    """Render, then write ``report.md`` and ``report.html`` (each atomically)."""
    text = team_markdown(run_dir.name, evaluation, history)
    page = html_page(f"Team evaluation of {run_dir.name}", text, {})
    return [write_text_atomic(run_dir / "report.md", text),
            write_text_atomic(run_dir / "report.html", page)]
