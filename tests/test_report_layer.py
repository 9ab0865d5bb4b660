"""The report layer: one schema rule, one spelling of policy names, dataclass results that
round-trip through JSON, figures through matplotlib's object interface, rendered HTML."""

from __future__ import annotations

import json
import math
import os
import re
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import process_gone

from agents import evaluation as compute
from agents.base import TablePolicy
from agents.exact import INTRUDERS
from analytic.model import FenceModel
from fence_patrol.reports import common, evaluation

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ("analytic", "fence_env", "agents", "fence_patrol")


# ----------------------------------------------------------------------------- rules
def test_no_library_module_touches_pyplot_or_the_backend() -> None:
    for package in LIBRARY:
        for path in (ROOT / package).rglob("*.py"):
            code = path.read_text(encoding="utf-8")
            assert "matplotlib.use(" not in code, path
            assert "import matplotlib.pyplot" not in code and "from matplotlib import pyplot" \
                not in code, path


def test_every_report_uses_the_one_schema_table() -> None:
    for path in (ROOT / "fence_patrol").rglob("*.py"):
        code = path.read_text(encoding="utf-8")
        # a version is a number only in common.SCHEMA_VERSIONS
        assert not re.search(r"SCHEMA_VERSION\w*\s*=\s*\d", code), path


def test_versioned_and_check_schema() -> None:
    doc = common.versioned("evaluation", {"x": float("nan"), "y": np.float64(2.5),
                                          "z": np.arange(2)})
    assert doc == {"schema_version": common.SCHEMA_VERSIONS["evaluation"], "x": None,
                   "y": 2.5, "z": [0, 1]}
    assert json.loads(json.dumps(doc, allow_nan=False)) == doc
    assert common.check_schema("evaluation", doc) == common.SCHEMA_VERSIONS["evaluation"]
    assert common.check_schema("evaluation", {}) == 1  # before versions existed
    with pytest.raises(ValueError, match="schema_version 99"):
        common.check_schema("evaluation", {"schema_version": 99})
    with pytest.raises(ValueError, match="kind"):
        common.versioned("nothing", {})


@pytest.mark.parametrize(("old", "new"), [
    ("findp[strong]", "findp_strong"), ("opp[weak]", "opp_weak"),
    ("optimized[strong_avg]", "optimized_strong_avg"), ("optimised_weak", "optimized_weak"),
    ("optimized_strong", "optimized_strong"), ("sweep", "sweep"), ("learned", "learned")])
def test_policy_name_reads_old_spellings(old: str, new: str) -> None:
    assert common.policy_name(old) == new


def test_html_page_renders_markdown_and_embeds_images() -> None:
    page = common.html_page("t", "- *exact*: **bold** `code`\n\n| a | b |\n|---|---|\n"
                                 "| 1 | 2 |\n\n![plot](p.png)\n", {"p.png": b"\x89PNG"})
    assert "<em>exact</em>" in page and "<strong>bold</strong>" in page
    assert "<code>code</code>" in page and "<table>" in page
    assert "*exact*" not in page and 'src="data:image/png;base64,' in page


# ----------------------------------------------------------------------------- evaluation
MODEL = FenceModel(10, 2, 1, 6, 0.8)  # sections of d = 5, t = 6 < the sweep period 10


def _policies() -> dict[str, TablePolicy]:
    section = MODEL.section
    tables = {"learned": 1.0, "sweep": 1.0, "findp_strong": 0.6, "opp_strong": 0.7,
              "optimized_weak": 0.9, "optimized_strong_avg": 0.8, "optimized_strong": 0.5,
              "optimized_blind": 0.75}
    return {name: TablePolicy(name, section, p) for name, p in tables.items()}


@pytest.fixture(scope="module")
def result() -> compute.Evaluation:
    return compute.evaluate_policies(MODEL, _policies(), "full_knowledge_timed",
                                        mc_fences=20, mc_steps=12, seed=1)


def test_worker_processes_give_the_same_numbers(result: compute.Evaluation) -> None:
    executor = compute.report_executor(2)
    assert executor is not None
    with executor:
        pooled = compute.evaluate_policies(MODEL, _policies(), "full_knowledge_timed",
                                              mc_fences=20, mc_steps=12, seed=1,
                                              executor=executor)
    for name, pol in result.policies.items():
        assert pooled.policies[name].monte_carlo == pol.monte_carlo, name
    assert compute.report_executor(1) is None
    with pytest.raises(ValueError, match="workers"):
        compute.report_executor(0)


def _later(policy: TablePolicy, seconds: float) -> TablePolicy:
    time.sleep(seconds)
    return policy


def test_baselines_that_arrive_late_give_the_same_numbers(
        result: compute.Evaluation) -> None:
    # train.py hands the report baselines still being made; the report simulates the learned
    # policy and any queued run meanwhile. Same seeds per run, so the same numbers.
    policies = _policies()
    learned = policies.pop("learned")
    with ThreadPoolExecutor(2) as pool:
        slots = [pool.submit(_later, pol, 0.3 if i < 2 else 0.0)
                 for i, pol in enumerate(policies.values())]
        pending = compute.PendingBaselines(MODEL.section, {}, slots)
        assert len(pending) == len(policies) and not pending.ready(0)
        late = compute.evaluate_policies(MODEL, {"learned": learned}, "full_knowledge_timed",
                                            mc_fences=20, mc_steps=12, seed=1, executor=pool,
                                            baselines=pending)
    assert list(late.policies) == list(result.policies)
    for name, pol in result.policies.items():
        assert late.policies[name].monte_carlo == pol.monte_carlo, name
        assert late.policies[name].exact == pol.exact, name


def test_evaluate_policies_refuses_a_missing_learned_policy() -> None:
    policies = _policies()
    with pytest.raises(ValueError, match="learned"):
        compute.evaluate_policies(MODEL, {k: v for k, v in policies.items()
                                             if k != "learned"}, "random")
    pending = compute.PendingBaselines(MODEL.section, {}, [policies["sweep"]])
    with pytest.raises(ValueError, match="only 'learned'"):
        compute.evaluate_policies(MODEL, policies, "random", baselines=pending)


def test_stop_executor_ends_running_jobs() -> None:
    executor = compute.report_executor(2)
    assert executor is not None
    job = executor.submit(time.sleep, 120)
    deadline = time.monotonic() + 60
    while not job.running() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert job.running()
    processes = list(getattr(executor, "_processes", {}).values())
    assert processes
    started = time.monotonic()
    compute.stop_executor(executor)
    # The pool's own thread may reap a worker first, after which is_alive() can still say True
    # for a moment; so a worker counts as ended once it is reaped, gone or a zombie.
    while not all(_ended(p) for p in processes) and time.monotonic() - started < 30:
        time.sleep(0.05)
    assert all(_ended(p) for p in processes)
    assert time.monotonic() - started < 30  # a plain shutdown would wait the 120 s


def _ended(process: Any) -> bool:
    if process.exitcode is not None:
        return True
    try:
        os.kill(process.pid, 0)
        stat = Path(f"/proc/{process.pid}/stat").read_text()
    except (ProcessLookupError, FileNotFoundError):
        return True
    return stat.rsplit(")", 1)[-1].split()[0] == "Z"


def test_evaluation_round_trips_through_json(result: compute.Evaluation) -> None:
    document = evaluation.evaluation_to_json(result)
    text = json.dumps(document, allow_nan=False)  # no NaN anywhere
    back = evaluation.evaluation_from_json(json.loads(text))
    assert evaluation.evaluation_to_json(back) == document
    assert list(back.policies) == list(result.policies)
    np.testing.assert_array_equal(back.policies["opp_strong"].table,
                                  result.policies["opp_strong"].table)


def test_evaluation_reads_version_1_names(result: compute.Evaluation) -> None:
    old = json.loads(json.dumps(evaluation.evaluation_to_json(result)))
    rename = {"findp_strong": "findp[strong]", "opp_strong": "opp[strong]",
              **{f"optimized_{o}": f"optimized[{o}]" for o in ("weak", "strong_avg", "strong")}}
    old["schema_version"] = 1
    old["policies"] = {rename.get(n, n): v for n, v in old["policies"].items()}
    old["long_run_average_ppd"] = {rename.get(n, n): v
                                   for n, v in old["long_run_average_ppd"].items()}
    for opt in old["optimum"].values():
        opt["policy"] = rename.get(opt["policy"], opt["policy"])
    back = evaluation.evaluation_from_json(old)
    assert evaluation.evaluation_to_json(back) == evaluation.evaluation_to_json(result)
    with pytest.raises(ValueError, match="evaluation"):
        evaluation.evaluation_from_json({"schema_version": 2, "policies": 3})


def test_headline_explains_a_zero_share(result: compute.Evaluation) -> None:
    # the learned policy is the sweep: the timed full-knowledge intruder waits and always wins
    assert result.same_policy_as("learned") == "sweep"
    assert result.policies["learned"].exact["full_knowledge_timed"] == 0.0
    text = evaluation.share_explanation(result, "full_knowledge_timed")
    assert "**0.0%**" in text and "deterministic" in text and "never detected" in text
    assert "`optimized_strong`" in text
    config = {"args": {"num_segments": 10, "num_robots": 2, "intruder": "full_knowledge_timed",
                       "reward_mode": "x", "attack_rate": 1.0, "seed": 0}}
    markdown = evaluation.render_markdown("run", config, {}, result)
    assert "The learned policy is `sweep`" in markdown
    for intr in INTRUDERS:  # every share shown gets its sentence
        assert f"- `{intr}` (an intruder that" in markdown


def _overlaps(boxes: list[object]) -> bool:
    return any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:])  # type: ignore[attr-defined]


def test_figures_keep_labels_apart_and_lines_visible(result: compute.Evaluation) -> None:
    figure = evaluation.figure_monte_carlo(result)
    figure.canvas.draw()
    renderer = figure.canvas.get_renderer()  # type: ignore[attr-defined]
    deviation = figure.axes[1]
    for axis in (deviation.xaxis, deviation.yaxis):
        boxes = [label.get_window_extent(renderer) for label in axis.get_ticklabels()
                 if label.get_text()]
        assert boxes and not _overlaps(boxes)
    ppd = evaluation.figure_ppd(result, MODEL.num_robots)
    lines = {line.get_label(): line for line in ppd.axes[0].get_lines()
             if not str(line.get_label()).startswith("_")}
    assert "learned (= sweep)" in lines and "sweep" in lines
    learned, sweep = lines["learned (= sweep)"], lines["sweep"]
    # equal curves, but drawn apart (offset), the learned one on top with its own marker
    assert not np.allclose(learned.get_ydata(), sweep.get_ydata())
    assert learned.get_zorder() > sweep.get_zorder()
    assert learned.get_marker() != sweep.get_marker()


def test_percent_and_nan() -> None:
    assert evaluation.percent(float("nan")) == "n/a" and evaluation.percent(0.5) == "50.0%"
    assert math.isnan(common.finite_or_nan(None))


# ----------------------------------------------------------------------------- the move
GOLDEN = ROOT / "tests" / "data" / "evaluation_golden"


def _without_images(page: str) -> str:
    return re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "data:image/png;base64,", page)


def test_the_evaluation_and_its_report_are_those_before_the_move(
        result: compute.Evaluation) -> None:
    # tests/data/evaluation_golden was written by fence_patrol.reports.evaluation before the
    # computation moved to agents.evaluation (issue 20): the same numbers, the same bytes
    golden = json.loads((GOLDEN / "evaluation.json").read_text())
    document = evaluation.evaluation_to_json(result)
    document["wall_seconds"] = 0.0
    assert json.loads(json.dumps(document, sort_keys=True)) == golden
    inputs = json.loads((GOLDEN / "inputs.json").read_text())
    stored = result  # the golden's keys are sorted; the report follows the policies' order
    markdown = evaluation.render_markdown(inputs["run_name"], inputs["config"],
                                          inputs["training"], stored)
    assert markdown == (GOLDEN / "report.md").read_text()
    figures = evaluation.render_figures(stored, MODEL.num_robots, inputs["training"]["history"])
    page = evaluation.render_html(inputs["run_name"], markdown, figures)
    assert _without_images(page) == (GOLDEN / "report_no_images.html").read_text()
    recorded = json.loads((GOLDEN / "figures.json").read_text())
    import hashlib

    import matplotlib

    if matplotlib.__version__ == recorded["matplotlib"]:  # PNG bytes depend on its version
        assert {name: hashlib.sha256(data).hexdigest() for name, data in figures.items()} \
            == recorded["sha256"]


def test_figures_render_without_a_pool(result: compute.Evaluation) -> None:
    # `evaluate --workers 1` / `train.py --report-workers 1` failed here after the whole
    # computation ("zip() argument 2 is shorter than argument 1")
    figures = evaluation.render_figures(result, MODEL.num_robots, [])
    assert list(figures) == list(evaluation.PLOTS)
    assert all(data.startswith(b"\x89PNG") for data in figures.values())


class _Bar:
    """A progress bar that records its steps."""

    def __init__(self) -> None:
        self.total: float | None = 0
        self.n = 0
        self.steps: list[float] = []

    def update(self, n: float | None = 1) -> bool | None:
        self.steps.append(n or 0)
        self.n += n or 0
        return None

    def refresh(self) -> None:
        pass

    def close(self) -> None:
        pass


def test_evaluation_progress_moves_in_unit_steps() -> None:
    # The bar used to jump (37% -> 72% -> 100%): runs shared by equal baselines were never
    # counted and the pool's results were read in submission order.
    bar = _Bar()
    bar.total = compute.policy_steps(len(_policies()) - 1)  # counted up front by its owner
    with ThreadPoolExecutor(2) as pool:
        compute.evaluate_policies(MODEL, _policies(), "random", mc_fences=10, mc_steps=6,
                                  seed=1, executor=pool, progress=bar)
    assert bar.steps and set(bar.steps) == {1}
    assert bar.n == bar.total


WATCHED = """
import sys, time
from agents.evaluation import report_executor
pool = report_executor(2)
jobs = [pool.submit(time.sleep, 120) for _ in range(2)]
while not all(job.running() for job in jobs):
    time.sleep(0.05)
print(*[p.pid for p in pool._processes.values()], flush=True)
time.sleep(120)
"""


def test_pool_workers_exit_when_their_parent_is_killed(tmp_path: Path) -> None:
    # kill -9 of `fence-patrol evaluate` left its workers running their jobs
    import signal
    import subprocess
    import sys

    # (its orphaned resource tracker reports the killed pool's semaphores: stderr discarded)
    parent = subprocess.Popen([sys.executable, "-c", WATCHED], stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True, cwd=ROOT,
                              env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert parent.stdout is not None
        workers = [int(pid) for pid in parent.stdout.readline().split()]
        assert len(workers) == 2
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=30)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not all(process_gone(pid) for pid in workers):
            time.sleep(0.1)
        assert all(process_gone(pid) for pid in workers)
    finally:
        parent.kill()


def test_agents_never_import_the_report_layer() -> None:
    # docs/development.md: the trainers compute and hand the result to a ReportWriter
    for path in (ROOT / "agents").rglob("*.py"):
        code = path.read_text(encoding="utf-8")
        assert not re.search(r"^\s*(from|import) (fence_patrol|train)\b", code, re.M), path
