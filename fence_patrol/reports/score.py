"""The report of a policy scored by :func:`fence_env.score_policy` (``PolicyScore.report``).

The report of ``train.py``'s team runs (:func:`fence_patrol.reports.team.team_markdown`: the
exact values, the references and the learned team's share of them, the ppd along the whole
fence) rendered from the finished :class:`fence_env.scoring.PolicyScore`, then the Monte Carlo
check the score made from the env's own engine. Values that are estimates say so in every
table. Writes ``report.md``, ``report.html``, ``score.json`` and the figure, each atomically,
after everything is rendered (docs/development.md, the rules of the report layer).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from agents.evaluation import CoordinationValue, TeamEvaluation
from analytic.files import write_bytes_atomic, write_json_atomic, write_text_atomic
from fence_env.scoring import Estimate, PolicyScore
from fence_patrol.reports.common import format_number, html_page, markdown_table, versioned
from fence_patrol.reports.team import FENCE_FIGURE, team_fence_figure, team_markdown

__all__ = ["SCORE_JSON", "SCORE_REPORT", "score_markdown", "team_evaluation_of",
           "write_score_report"]

#: the score's JSON document in the report folder
SCORE_JSON = "score.json"


def _shown(value: float | None) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, Estimate):
        return (f"{format_number(float(value), 4)} (estimate, 95% CI "
                f"{format_number(value.low, 4)}-{format_number(value.high, 4)})")
    return format_number(float(value), 4)


def team_evaluation_of(score: PolicyScore, algorithm: str = "scored policy"
                       ) -> TeamEvaluation:
    """The score in the team report's form (no computation: its values, references, curves)."""
    refs = dict(score.references or {})
    independent = refs.get("independent")
    value = score.value
    learned = {name: float(v) for name, v in score.by_intruder.items() if v is not None}
    coordination = CoordinationValue(score.objective,
                                     float(independent) if independent is not None else 0.0,
                                     refs.get("joint"),
                                     None if value is None else float(value))
    m = score.model
    model_json = {"num_segments": m.num_segments, "num_robots": m.num_robots, "tau": m.tau,
                  "penetration_time": m.penetration_time,
                  "territories": [list(t) for t in m.territories],
                  "sensing": [[o, q] for o, q in sorted(m.sensing_profile.items())],
                  "coupling": m.coupling}
    intruder = next((name for name, obj in (("full_knowledge", "strong_avg"),
                                            ("random", "weak"),
                                            ("full_knowledge_timed", "strong"),
                                            ("blind", "blind")) if obj == score.objective),
                    "full_knowledge")
    curves = None if score.fence_ppd is None else \
        {k: [float(x) for x in v] for k, v in score.fence_ppd.items()}
    return TeamEvaluation(algorithm, score.observe, intruder, model_json, learned,
                          coordination, refs, dict(score.reference_settings or {}),
                          [t.tolist() for t in score.tables] if score.tables else None,
                          curves)


def score_markdown(name: str, score: PolicyScore, check: Mapping[str, Estimate],
                   algorithm: str = "scored policy") -> str:
    """The Markdown report: the team report of the score, its estimates, the Monte Carlo
    check."""
    evaluation = team_evaluation_of(score, algorithm)
    text = team_markdown(name, evaluation).replace(
        f", trained against {evaluation.intruder}.",
        f", scored by fence_env.score_policy; references for the {evaluation.intruder} "
        f"intruder ({score.objective}).", 1)
    how = ("each robot samples its own action given its observation"
           if score.draws == "independent" else f"the env's coupling, {score.model.coupling}")
    lines = [text, "", "## Every objective", "",
             f"Draws: {score.draws} ({how}); observations: {score.observe}.", "",
             markdown_table(["objective", "value"],
                            [[obj, _shown(v)] for obj, v in score.objectives.items()]), ""]
    if not score.exact:
        lines += ["**Not every value is exact**: values marked *estimate* are Monte Carlo "
                  "estimates, n/a are out of reach.", ""]
        lines += [f"- {note}" for note in score.notes] + [""]
    share = score.share or {}
    if share:
        lines += [f"Share of the best reference ({score.objective}): "
                  f"{_percent(share.get('best'))}; of the sections "
                  f"{_percent(share.get('sections'))}, of the coordinated "
                  f"{_percent(share.get('coordinated'))}.", ""]
    objective_of = {"random": "weak", "full_knowledge": "strong_avg"}
    rows = []
    for intruder, est in check.items():
        exact = score.objectives.get(objective_of[intruder])
        covered = "n/a" if exact is None or isinstance(exact, Estimate) else \
            ("yes" if est.covers(float(exact)) else "no")
        rows.append([intruder, _shown(exact), _shown(est), str(est.intruders), covered])
    lines += ["## Monte Carlo check from the env's engine", "",
              f"{next(iter(check.values())).fences if check else 0} fences from the start, one "
              "intruder per step, the policy's read-off probabilities drawn as above; 95% "
              "intervals from the spread between fences.", "",
              markdown_table(["intruder", "exact", "Monte Carlo", "intruders", "covers"], rows),
              ""]
    return "\n".join(lines)


def _percent(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f}%"


def write_score_report(folder: Path, score: PolicyScore, check: Mapping[str, Estimate],
                       algorithm: str = "scored policy") -> list[Path]:
    """Render, then write ``report.md``, ``report.html``, ``score.json`` and the figure."""
    evaluation = team_evaluation_of(score, algorithm)
    text = score_markdown(folder.name, score, check, algorithm)
    images = {FENCE_FIGURE: team_fence_figure(evaluation)} if score.fence_ppd is not None \
        else {}
    page = html_page(f"Score of {folder.name}", text, images)
    document = versioned("score", {**score.to_json(), "monte_carlo_check": {
        name: est.to_json() for name, est in check.items()}})
    written = [write_bytes_atomic(folder / name, data) for name, data in images.items()]
    return [*written, write_json_atomic(folder / SCORE_JSON, document, allow_nan=False),
            write_text_atomic(folder / "report.md", text),
            write_text_atomic(folder / "report.html", page)]


class _ScoreReport:
    """:class:`fence_env.scoring.ScoreReportWriter` of this layer."""

    def __init__(self, algorithm: str = "scored policy") -> None:
        self.algorithm = algorithm

    def __call__(self, folder: Path, score: PolicyScore,
                 check: Mapping[str, Estimate]) -> list[Path]:
        return write_score_report(folder, score, check, self.algorithm)


#: the writer ``PolicyScore.report(folder, SCORE_REPORT)`` takes
SCORE_REPORT = _ScoreReport()


def named_writer(algorithm: str) -> Any:
    """A :data:`SCORE_REPORT` whose report names the policy ``algorithm``."""
    return _ScoreReport(algorithm)
