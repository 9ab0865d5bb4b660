"""The docs' plotting tool for zoomed learning curves (tools/plot_learning_zoom.py)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tool():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("plot_learning_zoom",
                                                  ROOT / "tools" / "plot_learning_zoom.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_zoomed_curves_are_drawn_from_the_trials_metrics(tmp_path: Path) -> None:
    for seed, values in ((0, [0.50, 0.5625, 0.566]), (1, [0.51, 0.5626, 0.5628])):
        run = tmp_path / "runs" / f"default__full_knowledge__{seed}"
        run.mkdir(parents=True)
        history = [{"timesteps": 1000 * i, "exact_full_knowledge": v} for i, v in enumerate(values)]
        (run / "metrics.json").write_text(json.dumps({"training": {"history": history}}))
    out = tmp_path / "zoom.png"
    assert _tool().main([str(tmp_path), "default", "full_knowledge", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_sweep_without_those_runs_is_an_error(tmp_path: Path) -> None:
    (tmp_path / "runs").mkdir()
    with pytest.raises(SystemExit):
        _tool().main([str(tmp_path), "default", "random", str(tmp_path / "zoom.png")])
    assert not (tmp_path / "zoom.png").exists()
