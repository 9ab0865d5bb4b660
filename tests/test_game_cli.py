"""``fence-patrol game``: V next to the memoryless patrols' blind values (in-process CLI)."""

from __future__ import annotations

import json

import pytest

from fence_patrol.cli import main


def test_game_free_turns_memory_pays(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["game", "--num-segments", "8", "--penetration-time", "5", "--tau", "0",
                 "--p-detect", "1", "--json", "--no-optimize"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["command"] == "game" and out["game"]["exact"] is True
    assert out["game"]["value"] == pytest.approx(5 / 12, abs=1e-9)
    assert out["memoryless_blind"]["sweep"] == pytest.approx(5 / 14, abs=1e-12)
    assert out["memoryless_blind"]["optimized"] is None  # --no-optimize
    best = max(v for v in out["memoryless_blind"].values() if v is not None)
    assert out["gap"] == pytest.approx(5 / 12 - best, abs=1e-9)
    assert out["gap"] > 0.0


def test_game_default_model_sweep_is_optimal(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["game", "--no-optimize"]) == 0
    text = capsys.readouterr().out
    assert "V = 0.793125" in text
    assert "sweep                 0.793125   0.000000" in text


def test_game_bounds_beyond_the_exact_lp(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["game", "--num-segments", "6", "--penetration-time", "9", "--tau", "1",
                 "--window", "4", "--json", "--no-optimize"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["game"]["exact"] is False and out["game"]["window"] == 4
    from analytic.game import game_value
    v = game_value(6, 9, 1, 0.9).value
    assert out["game"]["best_lower"] - 1e-9 <= v <= out["game"]["upper"] + 1e-9


def test_game_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["game", "--tau", "-1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--tau" in err
    assert main(["game", "--num-segments", "1", "--tau", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--tau" in err
    # the old spelling: its deprecation note, then the same one error line
    assert main(["game", "--d", "1", "--tau", "0"]) == 2
    note, error = capsys.readouterr().err.splitlines()
    assert note == ("fence-patrol game: note: --d is deprecated, use --num-segments 1 on one "
                    "robot, or --num-segments K*1 --num-robots K (the same setting)")
    assert error == err.rstrip("\n")
