"""train.py's defaults over a grid of fence shapes: every one trains and writes its report.

Only the budget is small (one PPO update of a few steps, a tiny Monte Carlo and optimiser);
the learner, its observations, actor sharing, policy head and episodes are the defaults
(``--algorithm auto``, ``--observe auto``, ...), so a default that cannot train on a fence the
flags describe fails here. The grid: the paper's layout for k = 1..8, equal and unequal
territories, overlap, sensing ahead and behind, both couplings, every intruder. Coupled fences
stop at k = 3 in ``make test`` and k = 4 in the slow set: with own observations the exact team
value after every update solves the chain of every robot's joint state, whose size grows as
(4 d)^k (k = 8 robots on 16 segments: 9.4 million states, minutes per update).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from agents import evaluation
from agents.runs import TENSORBOARD
from agents.training import patrol
from analytic import team_references
from fence_patrol.reports import evaluation as section_report
from fence_patrol.reports.evaluation import REPORT_WRITER

#: the smallest budget of every part of a run (the settings it trains with stay the defaults)
TINY = ["--total-timesteps", "1", "--num-fences", "1", "--n-steps", "4", "--hidden-size", "4",
        "--mc-fences", "2", "--mc-steps", "20", "--optimize-restarts", "2",
        "--optimize-iterations", "1", "--report-workers", "1", "--no-progress-bar"]

PAPER = {  # the paper's layout (equal disjoint sections, in-segment detection)
    "k1": ["--num-segments", "4", "--num-robots", "1", "--penetration-time", "3"],
    "k2": ["--num-segments", "6", "--num-robots", "2", "--penetration-time", "3"],
    "k3_ring": ["--num-segments", "9", "--num-robots", "3", "--penetration-time", "3",
                "--topology", "ring"],
    "k5": ["--num-segments", "10", "--num-robots", "5", "--penetration-time", "3"],
    "k8": ["--num-segments", "16", "--num-robots", "8", "--penetration-time", "3"],
}
COUPLED = {  # anything else: overlap, unequal territories, sensing, both couplings
    "overlap": ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "4",
                "--overlap", "1"],
    "overlap_ind": ["--num-segments", "8", "--num-robots", "2", "--penetration-time", "4",
                    "--overlap", "1", "--coupling", "independent"],
    "unequal": ["--num-segments", "7", "--num-robots", "2", "--penetration-time", "3",
                "--territories", "0-3,3-6"],
    "ahead": ["--num-segments", "6", "--num-robots", "2", "--penetration-time", "3",
              "--sensing", "0:0.9,1:0.3"],
    "behind_ind": ["--num-segments", "6", "--num-robots", "2", "--penetration-time", "3",
                   "--sensing=-1:0.3,0:0.9", "--coupling", "independent"],
    "k1_ahead": ["--num-segments", "5", "--num-robots", "1", "--penetration-time", "3",
                 "--sensing", "0:0.9,1:0.3"],
    "k3_overlap": ["--num-segments", "6", "--num-robots", "3", "--penetration-time", "3",
                   "--overlap", "1"],
    "issue_fence": ["--num-segments", "10", "--num-robots", "2", "--penetration-time", "5",
                    "--overlap", "2", "--coupling", "independent", "--sensing", "0:0.9,1:0.3"],
    "k4_overlap": ["--num-segments", "8", "--num-robots", "4", "--penetration-time", "3",
                   "--overlap", "1"],
}
INTRUDERS = ("random", "full_knowledge", "full_knowledge_timed", "partial_knowledge", "blind")
#: make test's share of the grid: every fence shape and every intruder at least once
FAST = {("k1", "full_knowledge"), ("k2", "full_knowledge_timed"), ("k3_ring", "blind"),
        ("k8", "partial_knowledge"), ("overlap_ind", "random"), ("unequal", "full_knowledge"),
        ("ahead", "blind"), ("behind_ind", "full_knowledge_timed"), ("k1_ahead", "random"),
        ("k3_overlap", "partial_knowledge"), ("issue_fence", "full_knowledge")}


def _cases() -> list[Any]:
    cases = []
    for fences in (PAPER, COUPLED):
        for name in fences:
            for intruder in INTRUDERS:
                marks = () if (name, intruder) in FAST else (pytest.mark.slow,)
                cases.append(pytest.param(name, intruder, marks=marks, id=f"{name}-{intruder}"))
    return cases


@pytest.fixture
def cheap_team_references(monkeypatch: pytest.MonkeyPatch, request: pytest.FixtureRequest
                          ) -> None:
    """The team report's optimiser at one iteration (its settings are not a flag). In make
    test's share of the grid the team references are stubbed and the section report's
    figures not drawn: even at one iteration every robot's one-robot optimum and the
    coordinate polish take about 10 s a fence, and the figures 8 s (their own tests are
    tests/test_team_optimize.py and tests/test_report_layer.py); this test is about the
    defaults. The slow set runs everything for real."""
    monkeypatch.setitem(team_references.TEAM_OPTIMIZE, "restarts", 1)
    monkeypatch.setitem(team_references.TEAM_OPTIMIZE, "iterations", 1)
    if request.node.get_closest_marker("slow") is None:
        monkeypatch.setattr(evaluation, "team_references", lambda model, objective, settings=None:
                            {"independent": 0.5, "coordinated": 0.5,
                             "joint": 0.5 if model.num_robots == 2 else None})

        def unrendered(figure: object, **_: object) -> bytes:
            # drawing the section report's four figures is about 8 s of this test's 10
            import matplotlib.pyplot as plt

            plt.close(figure)  # type: ignore[arg-type]
            return b"\x89PNG\r\n\x1a\n"

        monkeypatch.setattr(section_report, "png_bytes", unrendered)


@pytest.mark.usefixtures("cheap_team_references")
@pytest.mark.parametrize(("fence", "intruder"), _cases())
def test_defaults_train_and_report(fence: str, intruder: str, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    """The defaults of every fence shape train and write a report naming the learner."""
    flags = {**PAPER, **COUPLED}[fence]
    argv = [*flags, *TINY, "--intruder", intruder, "--runs-dir", str(tmp_path),
            "--run-name", "run"]
    if fence in COUPLED and intruder == "partial_knowledge":
        # the one combination with no exact team value: refused, naming the flag given
        with pytest.raises(SystemExit) as stop:
            patrol.main(argv, report=REPORT_WRITER)
        assert stop.value.code == 2
        assert "argument --intruder:" in capsys.readouterr().err
        return
    assert patrol.main(argv, report=REPORT_WRITER) == 0
    run = tmp_path / "run"
    report = (run / "report.md").read_text(encoding="utf-8")
    assert (run / "report.html").is_file()
    config = json.loads((run / "config.json").read_text(encoding="utf-8"))
    algorithm = config["args"]["algorithm"]
    assert algorithm != "auto"
    assert config["choices"][0].startswith(f"algorithm: auto -> {algorithm}")
    assert config["choices"][0] in capsys.readouterr().out  # printed at the start
    ring = "--topology" in flags
    assert algorithm == ("mappo" if fence in COUPLED and not ring else
                         "aggregated-ppo" if intruder in ("random", "full_knowledge",
                                                          "full_knowledge_timed")
                         else "sb3-ppo")
    # the opening says what it compares: the intruder first, then the learner, the headline
    opening = report.split("\n\n")[1]
    assert opening.startswith(f"Trained against **`{intruder}`**")
    assert opening.index(intruder) < opening.index(f"**`{algorithm}`**")
    assert "**Headline:" in report.split("## ")[0]
    assert config["choices"][0] in report  # the automatic choices, in the report too
    # every trainer writes TensorBoard scalars of the exact values; a team run's curve is a
    # figure (it was a table of every update)
    assert list((run / TENSORBOARD).rglob("events.out.tfevents.*"))
    if algorithm == "mappo":
        assert "(team_training.png)" in report and (run / "team_training.png").is_file()
        assert "| update |" not in report


def test_the_first_run_says_it_is_compiling(tmp_path: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """The note appears while a kernel is not in numba's cache and not once it is."""
    from agents.training.base import cold_kernels, compiling_note

    (tmp_path / "h_kernel_mod.py").write_text(
        "from numba import njit\n\n\n@njit(cache=True)\ndef twice(x):\n    return 2 * x\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import h_kernel_mod

    assert cold_kernels(["h_kernel_mod.twice"]) == ["h_kernel_mod.twice"]
    assert compiling_note(["h_kernel_mod.twice"], 12.0) == \
        "compiling the kernels (first run only, about 10 s)"
    assert h_kernel_mod.twice(3) == 6  # compiled now, and written to its cache
    assert cold_kernels(["h_kernel_mod.twice"]) == []
    assert compiling_note(["h_kernel_mod.twice"], 12.0) is None
    with pytest.raises(ValueError, match="not a numba dispatcher"):
        cold_kernels(["json.dumps"])
