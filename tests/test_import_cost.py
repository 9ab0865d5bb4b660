"""What the light entry points load: ``import fence_env`` and ``fence-patrol --help``.

Each runs in a fresh interpreter, which then reports the heavy packages in ``sys.modules``:
torch and Stable-Baselines3 (seconds to import) and matplotlib belong to training and reports
only.
"""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("torch", "stable_baselines3", "matplotlib")
REPORT = f"import sys; print(sorted(m for m in {HEAVY!r} if m in sys.modules))"


def _heavy_after(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", f"{code}\n{REPORT}"], capture_output=True,
                         text=True, check=True)
    return out.stdout.strip().splitlines()[-1]


def test_light_entry_points_load_no_heavy_package():
    """All three in one interpreter (one start-up): the union of what they load."""
    code = ("import fence_env\nimport agents.training.aggregated\n"
            "import contextlib, io\nfrom fence_patrol.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
            "    main(['--help'])")
    assert _heavy_after(code) == "[]"


def test_the_check_sees_a_heavy_import():
    assert _heavy_after("import matplotlib") == "['matplotlib']"
