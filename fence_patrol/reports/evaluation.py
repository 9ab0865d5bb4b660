"""Evaluation report of a training run: the learned policy next to the paper's and optimised ones.

This module only reports: it takes a finished :class:`agents.evaluation.Evaluation` (computed by
:mod:`agents.evaluation`: exact values, Monte Carlo, baselines, the worker pool) and renders it:

* ``report.md`` (:func:`render_markdown`) and ``report.html`` (:func:`render_html`,
  self-contained, PNGs embedded);
* the plots ``eval_*.png`` (:func:`render_figures`);
* the ``evaluation`` entry of ``metrics.json`` (:func:`evaluation_to_json`, read back by
  :func:`evaluation_from_json`): the file form of an :class:`~agents.evaluation.Evaluation`.

:func:`write_report` writes them, each file atomically, after everything is rendered.
:func:`evaluate_run` is ``fence-patrol evaluate RUN_DIR`` (:mod:`fence_patrol.commands.evaluate`):
check the run folder, compute, write.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from agents.evaluation import (
    Evaluation,
    MonteCarloEstimate,
    Optimum,
    PolicyResult,
    Progress,
    RunEvaluation,
    TeamEvaluation,
    advance,
    evaluate_open_run,
    open_run,
    progress_bar,
    report_executor,
    run_steps,
    stop_executor,
    sweep_period,
)
from agents.exact import INTRUDER_OBJECTIVE, INTRUDERS
from analytic.files import folder_update, write_bytes_atomic, write_json_atomic, write_text_atomic
from analytic.model import SectionModel, forced_turns
from fence_env.intruders import INTRUDER_REGISTRY
from fence_patrol.reports.common import (
    check_schema,
    finite_or_nan,
    format_number,
    html_page,
    json_safe,
    markdown_table,
    new_figure,
    png_bytes,
    policy_name,
    versioned,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

PLOTS = ("eval_ppd.png", "eval_tables.png", "eval_training.png", "eval_mc.png")


# ----------------------------------------------------------------------------- JSON
def _estimate_json(est: MonteCarloEstimate) -> dict[str, Any]:
    return dict(json_safe(asdict(est)))


def _estimate_from_json(data: Mapping[str, Any]) -> MonteCarloEstimate:
    return MonteCarloEstimate(finite_or_nan(data["estimate"]), finite_or_nan(data["low"]),
                              finite_or_nan(data["high"]), int(data["intruders"]),
                              int(data["detected"]), int(data["fences"]))


def evaluation_to_json(evaluation: Evaluation) -> dict[str, Any]:
    """The JSON form of an evaluation (NaN as null), with ``schema_version``.

    Written as the ``evaluation`` entry of the run's ``metrics.json`` (schema
    ``SCHEMA_VERSIONS["evaluation"]`` of :mod:`fence_patrol.reports.common`).
    """
    return versioned("evaluation", {
        "section": asdict(evaluation.section),
        "trained_against": evaluation.trained_against,
        "policies": {name: {"table": pol.table.tolist(), "exact": dict(pol.exact),
                            "monte_carlo": {mode: {intr: _estimate_json(est)
                                                   for intr, est in by_intr.items()}
                                            for mode, by_intr in pol.monte_carlo.items()}}
                     for name, pol in evaluation.policies.items()},
        "optimum": {intr: {"policy": opt.policy, "value": opt.value}
                    for intr, opt in evaluation.optimum.items()},
        "learned_share_of_optimum": evaluation.learned_share_of_optimum,
        "quality_bar": evaluation.quality_bar,
        "monte_carlo_settings": dict(evaluation.monte_carlo_settings),
        "monte_carlo_coverage": evaluation.monte_carlo_coverage,
        "long_run_average_ppd": {name: pol.long_run_average_ppd.tolist()
                                 for name, pol in evaluation.policies.items()},
        "wall_seconds": evaluation.wall_seconds,
        "baseline_cache": evaluation.baseline_cache,
        "game": evaluation.game,
    })


def evaluation_from_json(data: Mapping[str, Any]) -> Evaluation:
    """Read :func:`evaluation_to_json`'s form; ValueError if it is not one.

    Reads version 1 too (policy names ``findp[obj]``, ``opp[view]``, ``optimized[obj]``, now
    ``findp_obj``, ``opp_view``, ``optimized_obj``).
    """
    check_schema("evaluation", data, what="evaluation")
    try:
        average = {policy_name(n): v for n, v in data["long_run_average_ppd"].items()}
        policies = {
            policy_name(name): PolicyResult(
                np.asarray(pol["table"], dtype=np.float64),
                {intr: finite_or_nan(v) for intr, v in pol["exact"].items()},
                {mode: {intr: _estimate_from_json(est) for intr, est in by_intr.items()}
                 for mode, by_intr in pol["monte_carlo"].items()},
                np.asarray(average[policy_name(name)], dtype=np.float64))
            for name, pol in data["policies"].items()}
        optimum = {intr: Optimum(policy_name(opt["policy"]), finite_or_nan(opt["value"]))
                   for intr, opt in data["optimum"].items()}
        cache = dict(data.get("baseline_cache") or {})
        if "tables" in cache:
            cache["tables"] = {policy_name(n): t for n, t in cache["tables"].items()}
        return Evaluation(SectionModel(**data["section"]), str(data["trained_against"]),
                          policies, optimum, dict(data["monte_carlo_settings"]),
                          float(data.get("wall_seconds", float("nan"))), cache,
                          _game_from_json(data.get("game")))
    except (KeyError, TypeError, AttributeError) as err:
        raise ValueError(f"evaluation: not an evaluation document ({err!r})") from None


def _game_from_json(game: Any) -> dict[str, Any]:
    if not game:
        return {}
    return {"value": game.get("value"),
            "blind": {policy_name(n): finite_or_nan(v) for n, v in game["blind"].items()}}



# ----------------------------------------------------------------------------- render: figures
def _plot_objective(evaluation: Evaluation) -> str:
    return INTRUDER_OBJECTIVE.get(evaluation.trained_against, "strong_avg")


def shown_policies(evaluation: Evaluation) -> list[str]:
    """The policies of the ppd plot: learned, sweep, FindP, OpP, optimised (and max-min)."""
    obj = _plot_objective(evaluation)
    shown = ["learned", "sweep", f"findp_{obj}", "opp_strong", f"optimized_{obj}"]
    if "optimized_strong" not in shown:  # the max-min policy, for contrast
        shown.append("optimized_strong")
    return [name for name in shown if name in evaluation.policies]


#: line styles of the ppd plot, one per shown policy (distinct markers and dashes, so that
#: policies with equal values stay visible on top of each other)
_STYLES: tuple[tuple[str, str, float], ...] = (
    ("o", "-", 9.0), ("s", "--", 7.0), ("^", "-.", 6.0), ("D", ":", 5.0), ("v", "--", 6.0),
    ("x", "-.", 6.0))


def figure_ppd(evaluation: Evaluation, num_robots: int) -> Figure:
    """Long-run average ppd along the fence (coordinated team: k copies of the section)."""
    section = evaluation.section
    d = section.d
    shown = shown_policies(evaluation)
    figure = new_figure(9.5, 4.0)
    ax = figure.subplots()
    x = np.arange(d * num_robots)
    # Equal curves would hide each other: a small vertical offset per policy, said in the
    # legend, keeps every line visible; the learned one is drawn last, on top, hollow.
    step = 0.008
    offsets = {name: (i - (len(shown) - 1) / 2) * step for i, name in enumerate(shown)}
    order = [name for name in shown if name != "learned"] + ["learned"]
    same = evaluation.same_policy_as("learned")
    for name in order:
        marker, dash, size = _STYLES[shown.index(name) % len(_STYLES)]
        row = np.tile(evaluation.policies[name].long_run_average_ppd, num_robots)
        label = name if name != "learned" or same is None else f"learned (= {same})"
        ax.plot(x, row + offsets[name], marker=marker, ls=dash, ms=size if name == "learned"
                else size - 2, lw=2.4 if name == "learned" else 1.3,
                mfc="none" if name == "learned" else None, zorder=3 if name == "learned" else 2,
                label=label)
    for r in range(1, num_robots):
        ax.axvline(r * d - 0.5, color="0.7", lw=0.8, ls=":")
    ax.set_xlabel("segment along the fence (dotted: section borders)")
    ax.set_ylabel("long-run average ppd")
    ax.set_title("ppd along the fence (average over the patrol's long-run states; lines "
                 f"offset by {step:g} each to keep equal ones visible)", fontsize=10)
    ax.set_ylim(-0.03, 1.05)
    ax.legend(fontsize=8, ncol=3, loc="lower center")
    return figure


def figure_tables(evaluation: Evaluation) -> Figure:
    """The learned straight-probability table next to the optimised one."""
    section = evaluation.section
    d = section.d
    ref = f"optimized_{_plot_objective(evaluation)}"
    figure = new_figure(max(10.0, 1.0 * d + 2), 2.8)
    axes = figure.subplots(1, 2)
    image = None
    for ax, name in zip(axes, ("learned", ref), strict=True):
        tab = np.asarray(evaluation.policies[name].table, dtype=float).T.copy()  # (2, d)
        tab[forced_turns(d, section.topology).T] = np.nan  # forced turns ignore the entry
        image = ax.imshow(tab, vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
        for (h, pos), value in np.ndenumerate(tab):
            label = "forced" if np.isnan(value) else f"{value:.2f}"
            ax.text(pos, h, label, ha="center", va="center", fontsize=7,
                    color="black" if np.isnan(value) or value > 0.6 else "white")
        ax.set_yticks([0, 1], ["heading +1", "heading -1"])
        ax.set_xticks(range(d))
        ax.set_xlabel("position in section")
        ax.set_title(f"{name}: straight-probability")
    assert image is not None
    figure.colorbar(image, ax=list(axes), shrink=0.9)
    return figure


def figure_training(evaluation: Evaluation, history: Sequence[Mapping[str, float]]) -> Figure:
    """The training reward and the exact value of the policy during training."""
    figure = new_figure(11.0, 3.8)
    ax1, ax2 = figure.subplots(1, 2)
    if history:
        steps = np.array([h["timesteps"] for h in history], dtype=float)
        reward = np.array([h.get("mean_reward") for h in history], dtype=float)  # None: NaN
        ax1.plot(steps, reward, lw=1.2)
        ax1.set_xlabel("robot-steps")
        ax1.set_ylabel("mean reward per robot-step")
        ax1.set_title("training reward")
        trained = evaluation.trained_against
        for intr in INTRUDERS:
            key = f"exact_{intr}"
            if all(key in h for h in history):
                values = np.array([h[key] for h in history], dtype=float)
                ax2.plot(steps, values, lw=2.0 if intr == trained else 1.0, label=intr)
        if trained in evaluation.optimum:
            ax2.axhline(evaluation.optimum[trained].value, color="k", ls="--", lw=1,
                        label=f"optimum vs {trained}")
        ax2.set_xlabel("robot-steps")
        ax2.set_ylabel("exact detected share")
        ax2.set_title(f"exact value of the current policy (trained vs {trained})")
        ax2.set_ylim(0, 1.02)
        ax2.legend(fontsize=7)
    return figure


def figure_monte_carlo(evaluation: Evaluation) -> Figure:
    """Monte Carlo against exact (coordinated team): values, and deviations to see the bars."""
    from matplotlib.ticker import MaxNLocator

    names = list(evaluation.policies)
    # one row per policy, 0.32 inch each, so that the policy names never run together
    figure = new_figure(12.0, max(4.6, 0.32 * len(names) + 1.8))
    ax, dev = figure.subplots(1, 2)
    markers = dict(zip(INTRUDERS, ("o", "s", "^", "D", "v"), strict=True))
    for offset, intr in enumerate(INTRUDERS):
        xs, ys, lo, hi, rows = [], [], [], [], []
        for index, name in enumerate(names):
            pol = evaluation.policies[name]
            est = pol.monte_carlo["coordinated"][intr]
            if not np.isfinite(est.estimate):
                continue
            xs.append(pol.exact[intr])
            ys.append(est.estimate)
            lo.append(est.estimate - est.low)
            hi.append(est.high - est.estimate)
            rows.append(index + (offset - (len(INTRUDERS) - 1) / 2) * 0.15)
        ax.errorbar(xs, ys, yerr=[lo, hi], fmt=markers[intr], ms=4, capsize=2, label=intr)
        dev.errorbar(np.array(ys) - np.array(xs), rows, xerr=[lo, hi], fmt=markers[intr], ms=4,
                     capsize=2, label=intr)
    ax.plot([0, 1], [0, 1], color="0.5", lw=0.8)
    ax.set_xlabel("exact long-run detected share")
    ax.set_ylabel("Monte Carlo estimate (95% interval)")
    ax.set_title("Monte Carlo vs exact, coordinated team")
    ax.legend(fontsize=8)
    dev.axvline(0.0, color="0.5", lw=0.8)
    dev.set_yticks(range(len(names)), names, fontsize=8)
    dev.invert_yaxis()
    # few x ticks, rotated: small deviations have long labels (-0.0125) that would overlap
    dev.xaxis.set_major_locator(MaxNLocator(nbins=5, symmetric=True))
    dev.tick_params(axis="x", labelrotation=30, labelsize=8)
    dev.set_xlabel("Monte Carlo - exact (95% interval)")
    dev.set_title("deviation from the exact value")
    return figure


def render_figure(name: str, evaluation: Evaluation, num_robots: int,
                  history: Sequence[Mapping[str, float]]) -> bytes:
    """PNG bytes of one plot of :data:`PLOTS`."""
    if name == "eval_ppd.png":
        fig = figure_ppd(evaluation, num_robots)
    elif name == "eval_tables.png":
        fig = figure_tables(evaluation)
    elif name == "eval_training.png":
        fig = figure_training(evaluation, history)
    elif name == "eval_mc.png":
        fig = figure_monte_carlo(evaluation)
    else:
        raise ValueError(f"name must be one of {PLOTS}, got {name!r}")
    return png_bytes(fig, dpi=110, bbox_inches="tight")


def render_figures(evaluation: Evaluation, num_robots: int,
                   history: Sequence[Mapping[str, float]],
                   executor: Executor | None = None,
                   progress: Progress | None = None) -> dict[str, bytes]:
    """File name (:data:`PLOTS`) -> PNG bytes of the four plots.

    With an ``executor`` its workers render the plots that this process has not started yet;
    without one, all four are rendered here. ``progress`` advances by one per plot.
    """
    history = [dict(point) for point in history]
    futures = {} if executor is None else {
        name: executor.submit(render_figure, name, evaluation, num_robots, history)
        for name in PLOTS[1:]}
    out = {PLOTS[0]: render_figure(PLOTS[0], evaluation, num_robots, history)}
    advance(progress)
    for name in reversed(PLOTS[1:]):
        future = futures.get(name)
        if future is None or future.cancel():  # no worker has taken it: render it here
            out[name] = render_figure(name, evaluation, num_robots, history)
            advance(progress)
    for name, future in futures.items():
        if name not in out:
            out[name] = future.result()
            advance(progress)
    return {name: out[name] for name in PLOTS}


# ----------------------------------------------------------------------------- render: text
def _fmt4(value: float) -> str:
    return format_number(value, 4)


def percent(value: float | None) -> str:
    """``value`` as a percentage with one decimal, ``n/a`` for None and NaN."""
    return "n/a" if value is None or not np.isfinite(value) else f"{100 * value:.1f}%"


def _interval(est: MonteCarloEstimate) -> str:
    if not np.isfinite(est.estimate):
        return "n/a"
    return f"{est.estimate:.3f} [{est.low:.3f}, {est.high:.3f}]"


def report_tables(evaluation: Evaluation) -> list[tuple[str, list[str], list[list[str]]]]:
    """The report's tables as (title, header, rows) of Markdown strings."""
    names = list(evaluation.policies)
    header = ["policy", *INTRUDERS]
    rows = [[name, *(_fmt4(evaluation.policies[name].exact[i]) for i in INTRUDERS)]
            for name in names]
    rows.append(["optimum (policy)", *(f"{_fmt4(evaluation.optimum[i].value)} "
                                       f"({evaluation.optimum[i].policy})" for i in INTRUDERS)])
    share = evaluation.learned_share_of_optimum
    rows.append(["**learned / optimum**", *(f"**{percent(share[i])}**" for i in INTRUDERS)])
    tables = [("Exact long-run detected share (one section = coordinated team)", header, rows)]
    for intr in INTRUDERS:
        opt = evaluation.optimum[intr].value
        mc_rows = []
        for name in names:
            pol = evaluation.policies[name]
            mc_rows.append([name, _fmt4(pol.exact[intr]),
                            _interval(pol.monte_carlo["coordinated"][intr]),
                            _interval(pol.monte_carlo["independent"][intr]),
                            percent(pol.exact[intr] / opt) if opt > 0 else "n/a"])
        tables.append((f"Intruder `{intr}`", ["policy", "exact", "MC coordinated [95%]",
                                              "MC independent robots [95%]", "share of optimum"],
                       mc_rows))
    game = evaluation.game  # empty in evaluations written before it was added
    if game:
        value = game["value"]
        title = ("Against the blind intruder: game value V = "
                 + (_fmt4(value) if value is not None else "n/a (past the LP budget)"))
        game_rows = [[name, _fmt4(blind), _fmt4(value - blind) if value is not None else "n/a"]
                     for name, blind in game["blind"].items()]
        tables.append((title, ["policy", "blind (exact)", "V - blind"], game_rows))
    return tables


#: each intruder model in words (its registry entry's description)
INTRUDER_MEANING: dict[str, str] = {spec.name: spec.description for spec in INTRUDER_REGISTRY}


def _policy_words(evaluation: Evaluation, name: str) -> str:
    """What a policy is, in words (for the headline)."""
    if name == "sweep":
        return "the sweep (always straight, a deterministic patrol)"
    family, _, objective = name.partition("_")
    return {"findp": f"FindP's best constant p for `{objective}`",
            "opp": "the paper's per-location table OpP",
            "optimized": f"the best per-state policy found for `{objective}`"}.get(family, name)


def _sweep_gap(evaluation: Evaluation) -> str:
    """For a learned sweep: why it leaves gaps (its period against the penetration time)."""
    if evaluation.same_policy_as("learned") != "sweep":
        return ""
    section = evaluation.section
    period = sweep_period(section)
    if period <= section.t:
        return ""
    return (f" For the sweep: a robot comes back to a segment only after up to {period} steps "
            f"(one cycle), longer than the penetration time t = {section.t}.")


def share_explanation(evaluation: Evaluation, intruder: str) -> str:
    """One sentence on the learned policy's share of the optimum against ``intruder``."""
    share = evaluation.learned_share_of_optimum[intruder]
    learned = evaluation.policies["learned"].exact[intruder]
    opt = evaluation.optimum[intruder]
    head = (f"`{intruder}` (an intruder that {INTRUDER_MEANING.get(intruder, intruder)}): "
            f"learned {_fmt4(learned)} of the optimum {_fmt4(opt.value)}, reached by "
            f"`{opt.policy}`, {_policy_words(evaluation, opt.policy)}: **{percent(share)}**.")
    if not np.isfinite(share):
        return head + " No policy detects this intruder at all, so there is no share."
    if learned <= 1e-12:
        deterministic = bool(np.all(np.isin(evaluation.policies["learned"].table, (0.0, 1.0))))
        why = (" The learned policy is deterministic, so this intruder, knowing where every "
               "robot is and will be, can always find a segment and a moment at which no robot "
               "reaches it in time, and is never detected." + _sweep_gap(evaluation)
               if deterministic else
               " Some segment is out of the robots' reach within the penetration time from some "
               "state the patrol keeps returning to; this intruder waits for it and is never "
               "detected.")
        return head + why
    return head


def _summary_lines(config: Mapping[str, Any], training: Mapping[str, Any],
                   evaluation: Evaluation) -> list[str]:
    a = config["args"]
    section = evaluation.section
    settings = evaluation.monte_carlo_settings
    lines = [
        f"Fence: N = {a['num_segments']} segments, k = {a['num_robots']} robots "
        f"(sections of d = {section.d}), tau = {section.tau}, t = {section.t}, "
        f"p_d = {section.p_d}.",
        f"Trained against the `{a['intruder']}` intruder "
        f"(scope `{a.get('intruder_scope', 'section')}`, "
        f"reward `{a['reward_mode']}`, attack rate {a['attack_rate']}) for "
        f"{training.get('timesteps', 'n/a')} robot-steps, seed {a['seed']}.",
    ]
    same = evaluation.same_policy_as("learned")
    if same is not None:
        lines.append(f"The learned policy is `{same}`, {_policy_words(evaluation, same)}: its "
                     "table equals that policy's (within 0.001) at every free state.")
    lines.append(
        f"Monte Carlo: {settings['fences']} fences per estimate, intruders arriving at every step "
        f"of a window of >= {settings['steps']} steps (coordinated team: from the long-run state "
        "law; independent robots: after a burn-in from (0, 0, 0)); "
        f"{format_number(100 * evaluation.monte_carlo_coverage, 0)}% of the coordinated-team "
        "intervals cover the exact value.")
    return lines


READING = [
    "*exact*: the long-run share of intruders detected, computed by the analytic engine from the "
    "policy's straight-probability table (for the learned policy, read off the network exactly). "
    "It holds for one section and for the coordinated team (robots deciding in unison), whose "
    "fence is k copies of a section.",
    "*MC coordinated*: the same quantity simulated in the environment (the learned policy acts "
    "through its network's `predict`, a table baseline is sampled from its table by the engine); "
    "its 95% interval should cover the exact value in about 95% of rows.",
    "*MC independent robots*: every robot decides on its own, as in training, all starting at "
    "(0, 0, 0). Against the random intruder this equals the exact value; a knowledge-based "
    "intruder sees all robots at once (a full-knowledge one attacks whichever is weakest), so the "
    "share differs, mostly downwards, and has no exact counterpart here. Deterministic patrols "
    "keep the robots in lockstep and score as the coordinated team.",
    "*share of optimum*: exact value over the exact value of `optimize_policy`'s policy for that "
    "intruder's objective (random: weak, full_knowledge: strong_avg, full_knowledge_timed: "
    "strong); for partial_knowledge, over the best baseline.",
    "Policies: `sweep` always goes straight; `findp_<obj>` is the best constant p for an "
    "objective; `opp_<view>` is the paper's per-location table OpP (best constant p from each "
    "state); `optimized_<obj>` is the best per-state policy found for an objective.",
]

_CAPTIONS = ("ppd along the fence", "learned vs optimised table", "training curve",
             "Monte Carlo vs exact")


def opening_lines(config: Mapping[str, Any], evaluation: Evaluation) -> list[str]:
    """The report's first paragraphs: what it compares (the intruder trained against, the
    learner, the choices made for it) and the headline with its one-section reading and the
    whole-fence Monte Carlo beside it."""
    a = config["args"]
    intruder = str(a["intruder"])
    k = int(a["num_robots"])
    algorithm = str(a.get("algorithm", "sb3-ppo"))
    learned = evaluation.policies["learned"]
    share = evaluation.learned_share_of_optimum[intruder]
    lines = [f"Trained against **`{intruder}`** (an intruder that "
             f"{INTRUDER_MEANING.get(intruder, intruder)}) with **`{algorithm}`**: one "
             f"straight-probability table shared by the {k} robot{'s' if k != 1 else ''}, each "
             f"on its own section of d = {evaluation.section.d}. This report compares that "
             "table with the paper's policies (the sweep, FindP, OpP) and the best per-state "
             "policy the analytic engine finds, exactly and by Monte Carlo.", ""]
    choices = config.get("choices") or []
    if choices:
        lines += ["Chosen automatically for this run: " + "; ".join(choices) + ".", ""]
    headline = (f"**Headline: {percent(share)} of the optimum against `{intruder}`** "
                f"(exact: learned {_fmt4(learned.exact[intruder])}, optimum "
                f"{_fmt4(evaluation.optimum[intruder].value)}). That is the one-section "
                "value: a section played against this intruder, which is also the whole "
                "fence's when the robots turn in unison (the coordinated team).")
    independent = learned.monte_carlo.get("independent", {}).get(intruder)
    sweep = evaluation.policies.get("sweep")
    sweep_mc = None if sweep is None else sweep.monte_carlo.get("independent", {}).get(intruder)
    if k > 1 and independent is not None:
        versus = "" if sweep_mc is None else f" against the sweep's {_fmt4(sweep_mc.estimate)}"
        exact = learned.exact[intruder]
        if independent.covers(exact):
            why = "within Monte Carlo error of the one-section value"
        else:
            why = ("lower than the one-section value: this intruder sees all robots at once "
                   "and attacks whichever section is weakest at the moment, which robots that "
                   "turn at random on their own expose and a deterministic patrol (the sweep "
                   "keeps them in lockstep) does not"
                   if independent.estimate < exact else
                   "not the one-section value: the robots' independent draws change what this "
                   "intruder finds")
        headline += (f" On the whole fence with every robot deciding on its own, as in "
                     f"training, Monte Carlo gives the learned table "
                     f"{_fmt4(independent.estimate)} [{_fmt4(independent.low)}, "
                     f"{_fmt4(independent.high)}]{versus}: {why} (the *MC independent robots* "
                     "column below).")
    return [*lines, headline, ""]


def render_markdown(run_name: str, config: Mapping[str, Any], training: Mapping[str, Any],
                    evaluation: Evaluation) -> str:
    """The Markdown report (plots linked as the files :data:`PLOTS` next to it)."""
    lines = [f"# Evaluation of `{run_name}`", ""]
    lines += opening_lines(config, evaluation)
    lines += [f"- {line}" for line in _summary_lines(config, training, evaluation)]
    lines += ["", "## The learned policy's share of the optimum", ""]
    lines += [f"- {share_explanation(evaluation, intr)}" for intr in INTRUDERS]
    for title, header, rows in report_tables(evaluation):
        lines += ["", f"## {title}", "", markdown_table(header, rows)]
    lines += ["", "## How to read it", ""] + [f"- {line}" for line in READING]
    lines += ["", "## Plots", ""]
    for name, caption in zip(PLOTS, _CAPTIONS, strict=True):
        lines += [f"![{caption}]({name})", ""]
    return "\n".join(lines)


def render_html(run_name: str, markdown_text: str, figures: Mapping[str, bytes]) -> str:
    """The self-contained HTML page of the Markdown report, the plots embedded."""
    return html_page(f"Evaluation of {run_name}", markdown_text, figures)


# ----------------------------------------------------------------------------- write
def write_report(result: RunEvaluation, executor: Executor | None = None,
                 progress: Progress | None = None) -> list[Path]:
    """Write ``metrics.json`` (with ``evaluation``), the plots, ``report.md``, ``report.html``.

    Everything is rendered (the plots partly in ``executor``'s workers, when given) before the
    first file is written; each file is replaced atomically. ``progress`` advances by
    :data:`REPORT_STEPS` (:data:`REPORT_WRITER` is this function as the
    :class:`agents.evaluation.ReportWriter` that ``train.py`` hands its trainer).
    """
    run, evaluation = result.run, result.evaluation
    metrics = dict(run.metrics)
    training = metrics.get("training", {})
    figures = render_figures(evaluation, run.model.num_robots, training.get("history", []),
                             executor, progress)
    markdown_text = render_markdown(run.run_dir.name, run.config, training, evaluation)
    from fence_patrol.reports.rollout import still_section

    still_lines, still = still_section(run.run_dir)  # fence-patrol rollout's, if any
    markdown_text += ("\n\n" + "\n".join(still_lines)) if still_lines else ""
    page = render_html(run.run_dir.name, markdown_text, {**figures, **still})
    metrics["evaluation"] = evaluation_to_json(evaluation)
    # the evaluation entry holds no NaN (evaluation_to_json); the rest is the trainer's
    written = [write_json_atomic(run.run_dir / "metrics.json", metrics, allow_nan=False)]
    written += [write_bytes_atomic(run.run_dir / name, data) for name, data in figures.items()]
    written.append(write_text_atomic(run.run_dir / "report.md", markdown_text))
    written.append(write_text_atomic(run.run_dir / "report.html", page))
    advance(progress)
    return written


#: progress units of :func:`write_report`: one per plot, one for the writing
REPORT_STEPS = len(PLOTS) + 1


class ReportFiles:
    """:func:`write_report` as an :class:`agents.evaluation.ReportWriter` (with its steps)."""

    steps = REPORT_STEPS

    def __call__(self, result: RunEvaluation, executor: Executor | None = None,
                 progress: Progress | None = None) -> list[Path]:
        return write_report(result, executor, progress)

    def write_team(self, run_dir: Path, evaluation: TeamEvaluation,
                   history: Sequence[dict[str, Any]] = ()) -> list[Path]:
        """The team report (:func:`fence_patrol.reports.team.write_team_report`)."""
        from fence_patrol.reports.team import write_team_report

        return write_team_report(run_dir, evaluation, history)


#: the report writer of ``train.py`` and ``fence-patrol train``
REPORT_WRITER = ReportFiles()


def evaluate_run(run_dir: str | os.PathLike[str], *, mc_fences: int | None = None,
                 mc_steps: int | None = None, seed: int | None = None, optimize_seed: int = 0,
                 optimize_restarts: int | None = None, optimize_iterations: int | None = None,
                 progress: bool = False, overwrite: bool = False,
                 workers: int = 1) -> dict[str, Any]:
    """Evaluate a run folder and write its report; return the ``evaluation`` dictionary.

    Checks the folder and the settings (:func:`agents.evaluation.open_run`, whose parameters
    these are; a ``None`` setting is the run's own), computes the
    :class:`~agents.evaluation.Evaluation` (:func:`agents.evaluation.evaluate_open_run`) in a
    pool of ``workers`` processes (1: none; the numbers do not depend on it) and writes it
    (:func:`write_report`). Returns :func:`evaluation_to_json` of it, as stored in
    ``metrics.json``. ``progress`` shows one bar over the whole of it, from the start.

    Raises
    ------
    ParameterError
        ``run_dir`` for a missing or damaged run folder, ``overwrite`` for one already
        evaluated, ``workers`` or the setting that is out of range.
    """
    # checked first (reading a few JSON files), so that bad input is one line and no bar
    run = open_run(run_dir, overwrite=overwrite, mc_fences=mc_fences, mc_steps=mc_steps,
                   seed=seed, optimize_seed=optimize_seed, optimize_restarts=optimize_restarts,
                   optimize_iterations=optimize_iterations)
    pool = report_executor(workers)
    # one bar over the whole of it, its total known before the first step
    bar = progress_bar("evaluate", run_steps() + REPORT_STEPS) if progress else None
    try:
        result = evaluate_open_run(run, executor=pool, progress=bar)
        with folder_update(run.run_dir):  # metrics.json, figures and report: all or none
            write_report(result, pool, bar)
    except BaseException:
        # Ctrl-C or an error: end the workers now (shutdown would wait for their running jobs)
        if pool is not None:
            stop_executor(pool)
            pool = None
        raise
    finally:
        if bar is not None:
            bar.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return evaluation_to_json(result.evaluation)
