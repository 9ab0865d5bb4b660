"""analytic.files: atomic writes leave the new file or the old one, never a temporary."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest

from analytic import files


def test_writers_replace_and_leave_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "a.txt"
    target.write_text("old")
    assert files.write_text_atomic(target, "new ü\n") == target
    assert target.read_bytes() == "new ü\n".encode()
    files.write_bytes_atomic(target, b"\x00\x01")
    assert target.read_bytes() == b"\x00\x01"
    files.write_json_atomic(tmp_path / "a.json", {"x": 1.5}, indent=1)
    assert (tmp_path / "a.json").read_text() == json.dumps({"x": 1.5}, indent=1) + "\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "a.txt"]


def test_permissions_follow_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        files.write_bytes_atomic(tmp_path / "f", b"x")
        with files.atomic_path(tmp_path / "g") as temporary:
            temporary.write_bytes(b"y")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "f").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "g").stat().st_mode) == 0o644


def test_failure_keeps_the_old_file_and_removes_the_temporary(tmp_path: Path) -> None:
    target = tmp_path / "m.zip"
    target.write_bytes(b"old")
    with pytest.raises(KeyboardInterrupt), files.atomic_path(target, suffix=".zip") as temporary:
        assert temporary.parent == tmp_path and temporary.name.endswith(".tmp.zip")
        temporary.write_bytes(b"half")
        raise KeyboardInterrupt
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["m.zip"]
    with pytest.raises(ValueError):
        files.write_json_atomic(target, float("nan"), allow_nan=False)
    assert [p.name for p in tmp_path.iterdir()] == ["m.zip"]


def test_save_figure_atomic_takes_the_format_from_the_name(tmp_path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 2))
    FigureCanvasAgg(fig)
    fig.add_subplot().plot([0, 1], [1, 0])
    files.save_figure_atomic(fig, tmp_path / "f.png", dpi=50)
    files.save_figure_atomic(fig, tmp_path / "f.svg")
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in (tmp_path / "f.svg").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.png", "f.svg"]


def test_json_depth_is_bounded_and_strings_do_not_count() -> None:
    assert files.loads_json_bounded('{"a": "[[[[[[[[{{{{\\"]]"}', max_depth=1) == \
        {"a": '[[[[[[[[{{{{"]]'}
    files.check_json_depth("[" * 64 + "]" * 64)
    with pytest.raises(files.FileLimitError, match="nested more than 64"):
        files.loads_json_bounded("[" * 100_000 + "]" * 100_000)  # before: RecursionError
    with pytest.raises(ValueError, match="NaN is not a JSON number"):
        files.loads_json_bounded('{"x": NaN}')
    assert files.loads_json_bounded('{"x": NaN}', allow_nan=True)["x"] != 0


def test_bounded_reads_refuse_big_files_and_links(tmp_path: Path) -> None:
    big = tmp_path / "big"
    with open(big, "wb") as stream:
        stream.truncate(1 << 30)  # sparse
    with pytest.raises(files.FileLimitError, match="more than the 1024"):
        files.read_bytes_bounded(big, 1024)
    (tmp_path / "link").symlink_to(big)
    with pytest.raises(OSError):
        files.read_bytes_bounded(tmp_path / "link", 1 << 31)
    assert files.links_in(tmp_path) == [tmp_path / "link"]
