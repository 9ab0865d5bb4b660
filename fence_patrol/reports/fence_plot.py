"""The ppd along the whole fence, with each robot's territory marked (any report may draw it).

A team with overlapping territories or sensing beyond its own segment is no longer k copies of
one section: the figure has to show the whole fence. :func:`fence_ppd_curves` computes, for
policies of a :class:`~analytic.model.FenceModel`, the long-run average ppd of every global
segment (what the blind intruder faces) and the worst ppd of each segment over the recurrent
joint states; :func:`draw_fence_ppd` draws curves on an axes with the territories as bars
underneath; :func:`fence_ppd_figure` does both on a new figure (matplotlib object interface,
:func:`fence_patrol.reports.common.new_figure`).

How a report calls it (the evaluation report, for a run's learned and reference policies)::

    from fence_patrol.reports.fence_plot import fence_ppd_figure
    figure = fence_ppd_figure(model, {"learned": learned_policies, "findp": findp_policies})
    save_figure_atomic(figure, out_dir / "fence_ppd.png")
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from analytic.model import FenceModel, FloatArray

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["draw_fence_ppd", "fence_ppd_curves", "fence_ppd_figure"]


def fence_ppd_curves(model: FenceModel, policies: Any, start: object = None
                     ) -> dict[str, FloatArray]:
    """Long-run average and worst ppd of every global segment under the team's policies.

    Parameters
    ----------
    model : FenceModel
    policies : one (d_r, 2) array per robot, or one array / number for all
    start : one (pos, h, c) per robot, optional

    Returns
    -------
    dict with ``"average"`` and ``"worst"``: ndarray, float64, shape (N,)
        ``sum_S pi(S) ppd_j(S)`` and ``min over recurrent S of ppd_j(S)`` (occupied or not).
    """
    from analytic.team_optimize import team_fence_ppd

    return team_fence_ppd(model, policies, start=start)


def draw_fence_ppd(ax: Axes, model: FenceModel, curves: Mapping[str, ArrayLike],
                   *, title: str | None = None, territories: bool = True) -> None:
    """Draw ppd curves along the fence on ``ax``, the territories as bars below 0.

    Parameters
    ----------
    ax : matplotlib Axes
    model : FenceModel (its territories and number of segments)
    curves : label -> ppd of every global segment, shape (N,)
    title : optional axes title
    territories : draw one bar per robot's territory under the axis
    """
    n = model.num_segments
    segments = np.arange(n)
    for label, values in curves.items():
        ax.plot(segments, np.asarray(values, dtype=np.float64), marker="o", markersize=3,
                linewidth=1.2, label=label)
    low = 0.0
    if territories:
        k = model.num_robots
        height = 0.06
        for r, (first, last) in enumerate(model.territories):
            y = -height * (r + 1)
            ax.plot([first - 0.4, last + 0.4], [y, y], linewidth=4, solid_capstyle="butt",
                    color="0.45")
            ax.text(last + 0.6, y, f"r{r}", va="center", fontsize=7, color="0.3")
        low = -height * (k + 1)
    ax.set_xlim(-0.8, n - 0.2 + (1.5 if territories else 0.0))
    ax.set_ylim(low, 1.02)
    ax.axhline(0.0, color="0.8", linewidth=0.6)
    ax.set_xlabel("fence segment (global)")
    ax.set_ylabel("ppd")
    if title:
        ax.set_title(title, fontsize=9)
    if curves:
        ax.legend(fontsize=7, loc="upper right")


def fence_ppd_figure(model: FenceModel, policies: Mapping[str, Any], *,
                     which: str = "average", title: str | None = None,
                     start: object = None) -> Figure:
    """A figure of the ppd along the whole fence for several named policies.

    Parameters
    ----------
    model : FenceModel
    policies : name -> the team's policies (as :func:`fence_ppd_curves` takes them)
    which : ``"average"`` or ``"worst"`` (see :func:`fence_ppd_curves`)
    """
    from fence_patrol.reports.common import new_figure

    if which not in ("average", "worst"):
        raise ValueError(f"which must be 'average' or 'worst', got {which!r}")
    curves = {name: fence_ppd_curves(model, pol, start)[which] for name, pol in policies.items()}
    figure = new_figure(7.0, 3.2)
    draw_fence_ppd(figure.add_subplot(), model, curves,
                   title=title or f"{which} ppd along the fence, territories below")
    return figure
