"""The README's Python examples run, and print what the README says they print.

Each ```python block is run as a script in a fresh folder. Where the README shows its output (the
next plain ``` block, with at most a line of prose between them), the printed text must match it
exactly, except for blocks that print timings.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FENCE = re.compile(r"^```(\w*)\n(.*?)^```\n", re.S | re.M)


def _examples() -> list[tuple[int, str, str | None]]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = [(m.group(1), m.group(2), m.start(), m.end()) for m in FENCE.finditer(text)]
    examples = []
    for i, (lang, code, _, end) in enumerate(blocks):
        if lang != "python":
            continue
        expected = None
        if i + 1 < len(blocks):
            next_lang, next_body, next_start, _ = blocks[i + 1]
            between = text[end:next_start].strip()
            if next_lang in ("", "text") and len(between.splitlines()) <= 1:
                expected = next_body
        line = text[: blocks[i][2]].count("\n") + 1
        examples.append((line, code, expected))
    return examples


EXAMPLES = _examples()


def test_readme_has_examples() -> None:
    assert len(EXAMPLES) >= 5


@pytest.mark.parametrize(("line", "code", "expected"), EXAMPLES,
                         ids=[f"README.md:{line}" for line, _, _ in EXAMPLES])
def test_readme_example(line: int, code: str, expected: str | None, tmp_path: Path) -> None:
    (tmp_path / "docs" / "img").mkdir(parents=True)  # an example saves a figure there
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"README.md:{line} failed:\n{done.stderr[-2000:]}"
    if expected is not None and "process_time" not in code and "perf_counter" not in code:
        assert done.stdout.strip() == expected.strip(), f"README.md:{line} prints otherwise"
