"""Ray's scratch folder of an RLlib run: inside the run folder, or a short one that is removed.

``make test-rllib`` once left ``/tmp/fp-ray-*/session_*`` folders behind after passing; these
tests run in the main venv (no RLlib needed) with the system temp dir pointed into tmp_path.
"""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path

import pytest

from agents.training import rllib


@pytest.fixture
def temp_root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    root = tmp_path / "system_tmp"
    root.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(root))
    return root


def test_a_short_run_folder_keeps_ray_inside_it(tmp_path: Path, temp_root: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(rllib, "RAY_TMP_MAX", 10_000)
    run = tmp_path / "run"
    run.mkdir()
    with rllib.ray_scratch(run) as scratch:
        assert scratch == run / "ray_tmp"
        assert scratch.is_dir()
    assert list(temp_root.iterdir()) == []


@pytest.mark.parametrize("fail", [False, True])
def test_the_short_folder_and_its_link_are_removed(tmp_path: Path, temp_root: Path,
                                                   monkeypatch: pytest.MonkeyPatch,
                                                   fail: bool) -> None:
    monkeypatch.setattr(rllib, "RAY_TMP_MAX", 0)
    run = tmp_path / "run"
    run.mkdir()
    with pytest.raises(RuntimeError) if fail else contextlib.nullcontext():
        with rllib.ray_scratch(run) as scratch:
            assert scratch.parent == temp_root and scratch.name.startswith("fp-ray-")
            assert (run / "ray_tmp").resolve() == scratch.resolve()
            (scratch / "session_1").mkdir()  # what Ray writes there
            (scratch / "session_1" / "sockets").write_text("x")
            if fail:
                raise RuntimeError("training failed")
    assert list(temp_root.iterdir()) == []
    assert not (run / "ray_tmp").exists() and not (run / "ray_tmp").is_symlink()

