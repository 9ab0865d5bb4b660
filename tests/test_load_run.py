"""agents.evaluation.load_run: a run folder's fence is built from every fence field it saved.

The fence comes from ``config.json``'s ``args`` by field name (``fence_from`` through the
trainers' ``fence_of``), so a coupled fence keeps its territories, overlap, sensing and
coupling, and a run saved before a field existed gets the field's default.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest

from agents.evaluation import load_run
from agents.runs import MODEL
from agents.training.base import fence_of
from agents.training.settings import Args
from analytic.errors import ParameterError
from analytic.model import FenceModel


def _run_folder(folder: Path, saved: dict[str, Any]) -> Path:
    """A run folder as load_run reads it (the model file's bytes are not read)."""
    section = {"d": 6, "t": 8, "tau": 1, "p_d": 0.9, "topology": "line"}
    (folder / "config.json").write_text(json.dumps({"args": saved, "section": section}))
    (folder / MODEL).write_bytes(b"")
    return folder


def test_every_fence_field_is_kept(tmp_path: Path) -> None:
    args = Args(num_segments=12, num_robots=2, tau=2, penetration_time=8, p_detect=0.8,
                territories="0-6,5-11", sensing="0:0.8,1:0.3", coupling="independent")
    _, _, model = load_run(_run_folder(tmp_path, dataclasses.asdict(args)))
    assert model == fence_of(args)  # the fence the trainer built
    assert model.territories == ((0, 6), (5, 11))
    assert model.sensing == ((0, 0.8), (1, 0.3))
    assert model.coupling == "independent" and model.tau == 2


def test_overlap_and_topology_are_kept(tmp_path: Path) -> None:
    args = Args(num_segments=12, num_robots=2, penetration_time=8, overlap=1)
    _, _, model = load_run(_run_folder(tmp_path, dataclasses.asdict(args)))
    assert model.territories == ((0, 6), (5, 11))
    ring = Args(num_segments=12, num_robots=2, penetration_time=8, topology="ring")
    ring_dir = tmp_path / "ring"
    ring_dir.mkdir()
    assert load_run(_run_folder(ring_dir, dataclasses.asdict(ring)))[2].topology == "ring"


def test_a_run_saved_before_the_coupled_fields_gets_their_defaults(tmp_path: Path) -> None:
    saved = dataclasses.asdict(Args(num_segments=12, num_robots=2, penetration_time=8))
    for name in ("topology", "territories", "overlap", "sensing", "coupling"):
        del saved[name]
    _, _, model = load_run(_run_folder(tmp_path, saved))
    assert model == FenceModel(12, 2, 1, 8, saved["p_detect"])


def test_bad_fence_settings_name_the_folder(tmp_path: Path) -> None:
    saved = dataclasses.asdict(Args(num_segments=12, num_robots=2, penetration_time=8))
    saved["territories"] = "0-6,5-20"  # past the fence's end
    with pytest.raises(ParameterError, match="bad fence settings") as err:
        load_run(_run_folder(tmp_path, saved))
    assert err.value.parameter == "run_dir"
