"""What every report of the project shares: the JSON schema rule, numbers, tables, figures, HTML.

* **Schema versions.** Every JSON document the project writes carries ``schema_version`` at its
  top level, the version of that kind of document in :data:`SCHEMA_VERSIONS`, set by
  :func:`versioned`. A version goes up whenever a key of that kind changes meaning or goes away
  (new keys do not bump it); :func:`check_schema` refuses documents of a newer version than
  this code knows, and readers accept every older version they list.
* **JSON values.** :func:`json_safe` turns numpy values into plain ones and NaN / infinities
  into ``null``, so that no document holds a NaN.
* **Figures** are made through matplotlib's object interface only (a bare
  :class:`matplotlib.figure.Figure` on a
  :class:`~matplotlib.backends.backend_agg.FigureCanvasAgg`, :func:`new_figure`): no report
  touches pyplot's global state or switches the process-wide backend.
* **HTML** pages are the report's Markdown rendered by Python-Markdown (:func:`html_page`), the
  figures embedded, so a page shows what the Markdown says (emphasis, code, tables).
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from agents.baselines import POLICY_NAMES, policy_name
from analytic.errors import ParameterError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "POLICY_NAMES",
    "SCHEMA_VERSIONS",
    "check_schema",
    "format_number",
    "html_page",
    "json_safe",
    "markdown_table",
    "new_figure",
    "png_bytes",
    "policy_name",
    "versioned",
]

#: kind of document -> its schema version (see the module docstring for the rule)
SCHEMA_VERSIONS: dict[str, int] = {
    # fence-patrol ppd / findp / optimize / report --json
    "cli": 1,
    # report.json of the analytic report; 2: optimised_* became optimized_*
    "analytic_report": 2,
    # fence-patrol validate --json
    "validation": 1,
    # the "evaluation" entry of a run's metrics.json; 2: findp[obj] -> findp_obj,
    # opp[view] -> opp_view, optimized[obj] -> optimized_obj, NaN -> null
    "evaluation": 2,
    # the summary of a sweep (fence_patrol.experiments.sweep)
    "sweep": 1,
    # partition.json of fence-patrol partition (fence_patrol.reports.partition)
    "partition": 1,
    # score.json of fence_env.score_policy's report and fence-patrol score --json
    "score": 1,
    # summary.json of train.py --seeds (fence_patrol.experiments.seeds)
    "seeds": 1,
}



def versioned(kind: str, payload: Mapping[str, Any]) -> dict[str, Any]:
    """``{"schema_version": SCHEMA_VERSIONS[kind], **payload}``, made JSON-safe."""
    if kind not in SCHEMA_VERSIONS:
        raise ParameterError("kind", f"kind must be one of {tuple(SCHEMA_VERSIONS)}, got {kind!r}")
    return {"schema_version": SCHEMA_VERSIONS[kind], **json_safe(dict(payload))}


def check_schema(kind: str, document: object, *, what: str = "document") -> int:
    """The ``schema_version`` of ``document``; ValueError if missing or newer than known.

    A document without a version is taken as version 1 (written before versions existed).
    """
    if not isinstance(document, Mapping):
        raise ValueError(f"{what} must be a JSON object, got {type(document).__name__}")
    version = document.get("schema_version", 1)
    known = SCHEMA_VERSIONS[kind]
    if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= known:
        raise ValueError(f"{what} has schema_version {version!r}; this code reads "
                         f"{kind} versions 1 to {known}")
    return version


def json_safe(value: Any) -> Any:
    """``value`` with numpy scalars and arrays made plain and non-finite floats made None."""
    if isinstance(value, Mapping):
        return {str(key): json_safe(item) for key, item in value.items()}
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, list | tuple):
        return [json_safe(item) for item in value]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    return value


def finite_or_nan(value: object) -> float:
    """A JSON number back as a float; ``null`` (None) as NaN."""
    return float("nan") if value is None else float(value)  # type: ignore[arg-type]


def format_number(value: float | None, digits: int = 6) -> str:
    """``value`` with ``digits`` decimals, or ``n/a`` for None, NaN and infinities."""
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A Markdown table of already formatted cells."""
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def new_figure(width: float, height: float, *, dpi: int = 110,
               layout: Literal["constrained", "compressed", "tight"] | None = "constrained"
               ) -> Figure:
    """A bare figure of ``width`` x ``height`` inches on the Agg canvas (no pyplot state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height), dpi=dpi, layout=layout)
    FigureCanvasAgg(figure)
    return figure


def png_bytes(figure: Figure, **savefig_kwargs: Any) -> bytes:
    """The figure as PNG bytes (``savefig_kwargs`` go to ``savefig``)."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", **savefig_kwargs)
    return buffer.getvalue()


_PAGE_STYLE = (
    "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;"
    "line-height:1.45;}table{border-collapse:collapse;margin:1em 0;}"
    "td,th{border:1px solid #bbb;padding:3px 8px;text-align:right;}"
    "td:first-child,th:first-child{text-align:left;}img{max-width:100%;}"
    "code{background:#f3f3f3;padding:0 2px;}")


def html_page(title: str, markdown_text: str, images: Mapping[str, bytes]) -> str:
    """A self-contained HTML page: ``markdown_text`` rendered, ``images`` embedded.

    Parameters
    ----------
    title : str
        The page's ``<title>``.
    markdown_text : str
        The report's Markdown (Python-Markdown with the ``tables`` extension).
    images : mapping
        File name -> PNG bytes; an image link ``![...](NAME)`` to one of them is replaced by
        the image itself (a ``data:`` URI), so the page needs no other file.
    """
    import markdown

    body = markdown.markdown(markdown_text, extensions=["tables"], output_format="html")
    for name, data in images.items():
        uri = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
        body = body.replace(f'src="{name}"', f'src="{uri}"')
    return ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{_PAGE_STYLE}</style></head>\n"
            f"<body>\n{body}\n</body></html>\n")
