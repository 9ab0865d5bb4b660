"""Text and image frames of one fence of a :class:`~fence_env.engine.FenceEngine` (no GUI).

Text frame (``render_ansi``), one character per segment, sections separated by ``|``:

====  ==========================================================
char  meaning
====  ==========================================================
``>``  free robot heading +1 (towards higher segments)
``<``  free robot heading -1
``}``  robot in the middle of a turn, now facing +1
``{``  robot in the middle of a turn, now facing -1
``*``  a robot detected an intruder here at this step
``x``  an intruder under way, not detected yet
``#``  an intruder completed its penetration here at this step
``.``  empty segment
====  ==========================================================

followed by the time and the detections / penetrations of the step.
"""

from __future__ import annotations

import itertools

import gymnasium
import numpy as np
from numpy.typing import NDArray

from fence_env.engine import FenceEngine

#: the render modes of both environments (``metadata["render_modes"]``)
RENDER_MODES: tuple[str, ...] = ("human", "ansi", "rgb_array")
#: frames per second of both environments (``metadata["render_fps"]``)
RENDER_FPS = 4

ROBOT_CHARS = {(0, False): ">", (1, False): "<", (0, True): "}", (1, True): "{"}

CELL = 24          # pixels per segment
HEIGHT = 64
BACKGROUND = (236, 236, 236)
FENCE = (150, 150, 150)
SECTION_LINE = (60, 60, 60)
ROBOT_FREE = (40, 90, 200)
ROBOT_TURNING = (240, 150, 30)
INTRUDER = (210, 40, 40)
DETECTED = (30, 170, 60)
PENETRATED = (20, 20, 20)


def _segment_marks(engine: FenceEngine, fence: int) -> tuple[list[int], list[int], list[int]]:
    """Global segments of active intruders, of detections and of penetrations at the last step."""
    active = engine.intruder_segment[fence, engine.intruder_active[fence]].tolist()
    detected = engine.intruder_segment[fence, engine.last_detected[fence]].tolist()
    penetrated = engine.intruder_segment[fence, engine.last_penetrated[fence]].tolist()
    return active, detected, penetrated


def _boundaries(engine: FenceEngine) -> list[int]:
    """Where a territory starts or ends (the section lines: 0, d, 2d, .. for the paper's)."""
    ends = {a for a, _ in engine.model.territories} | {b + 1 for _, b in engine.model.territories}
    return sorted(ends | {0, engine.model.num_segments})


def render_ansi(engine: FenceEngine, fence: int = 0) -> str:
    """One-line text frame of fence ``fence`` (see the module docstring for the characters).

    Returns
    -------
    str
    """
    k = engine.num_robots
    cells = ["."] * engine.model.num_segments
    active, detected, penetrated = _segment_marks(engine, fence)
    for seg in active:
        cells[seg] = "x"
    for seg in penetrated:
        cells[seg] = "#"
    for r in range(k):
        seg = int(engine.first[r]) + int(engine.pos[fence, r])
        h = int(engine.heading[fence, r])
        cells[seg] = ROBOT_CHARS[(h, bool(engine.phase[fence, r] > 0))]
    for seg in detected:
        cells[seg] = "*"
    cuts = _boundaries(engine)
    line = "|" + "|".join("".join(cells[a:b]) for a, b in itertools.pairwise(cuts)) + "|"
    return (f"{line} t={int(engine.time[fence])} detected={len(detected)} "
            f"penetrated={len(penetrated)}")


def _triangle(h: int) -> NDArray[np.bool_]:
    """Pixel mask (CELL, CELL) of a triangle pointing right (h = 0) or left (h = 1)."""
    yy, xx = np.mgrid[0:CELL, 0:CELL]
    centre = (CELL - 1) / 2.0
    across = np.abs(yy - centre)
    depth = xx if h == 0 else (CELL - 1 - xx)
    return (depth >= 3) & (across <= (CELL - 1 - depth) * 0.5) & (depth <= CELL - 3)


_TRIANGLES = (_triangle(0), _triangle(1))


def render_rgb(engine: FenceEngine, fence: int = 0) -> NDArray[np.uint8]:
    """Image frame of fence ``fence``: robots above the fence line, intruders below it.

    Robots are triangles pointing along their heading (blue when free, orange mid-turn);
    intruders under way are red squares, a detection at this step is green, a completed
    penetration black. Dark vertical lines separate the sections (territories: where one
    starts or ends).

    Returns
    -------
    ndarray, uint8, shape (64, 24 * N, 3)
    """
    n, k = engine.model.num_segments, engine.num_robots
    img = np.empty((HEIGHT, CELL * n, 3), dtype=np.uint8)
    img[:] = BACKGROUND
    fence_row = CELL + 4
    img[fence_row:fence_row + 3, :] = FENCE
    for seg in range(n + 1):
        x = min(seg * CELL, CELL * n - 1)
        img[fence_row - 2:fence_row + 5, x] = FENCE
    for cut in _boundaries(engine):
        x = min(cut * CELL, CELL * n - 2)
        img[:, x:x + 2] = SECTION_LINE
    active, detected, penetrated = _segment_marks(engine, fence)
    low = fence_row + 8

    def square(seg: int, colour: tuple[int, int, int]) -> None:
        img[low:low + CELL - 8, seg * CELL + 4:(seg + 1) * CELL - 4] = colour

    for seg in active:
        square(seg, INTRUDER)
    for seg in penetrated:
        square(seg, PENETRATED)
    for seg in detected:
        square(seg, DETECTED)
    for r in range(k):
        seg = int(engine.first[r]) + int(engine.pos[fence, r])
        h = int(engine.heading[fence, r])
        colour = ROBOT_TURNING if engine.phase[fence, r] > 0 else ROBOT_FREE
        block = img[0:CELL, seg * CELL:(seg + 1) * CELL]
        block[_TRIANGLES[h]] = colour
    return img


# ----------------------------------------------------------------------------- env helpers
def check_render_mode(render_mode: str | None) -> str | None:
    """``render_mode`` if it is None or one of :data:`RENDER_MODES`, else ``ValueError``."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be None or one of {RENDER_MODES}, "
                         f"got {render_mode!r}")
    return render_mode


def render_frame(engine: FenceEngine, render_mode: str | None) -> str | NDArray[np.uint8] | None:
    """An environment's ``render()`` for fence 0 of ``engine``.

    ``"rgb_array"``: the :func:`render_rgb` image; ``"ansi"``: the :func:`render_ansi` text;
    ``"human"``: prints the text and returns None; None: warns (as Gymnasium's envs do) and
    returns None.
    """
    if render_mode is None:
        gymnasium.logger.warn("You are calling render method without specifying any "
                              "render mode.")
        return None
    if render_mode == "rgb_array":
        return render_rgb(engine)
    frame = render_ansi(engine)
    if render_mode == "ansi":
        return frame
    print(frame)
    return None

