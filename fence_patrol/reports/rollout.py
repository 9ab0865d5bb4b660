"""A trained team played in the env: an animation, a still frame and a text trace.

:func:`write_rollout` steps a ``fence_patrol_v0`` env with a policy (a function
``policy(agent, observations) -> probabilities (M, 2)``, column 0 = straight, as
:func:`agents.adapters.run_policy` gives) and writes, into one folder:

* ``rollout.gif``: one frame per time (the start, then every step), drawn by
  :func:`fence_env.render.render_rgb` and written with matplotlib's ``PillowWriter``;
* ``rollout.mp4``: the same frames with matplotlib's ``FFMpegWriter`` (only when asked, and
  only where ``ffmpeg`` is installed);
* ``rollout.png``: the last frame;
* ``trace.txt``: one line per time: every robot's segment and heading (the characters of
  :mod:`fence_env.render`: ``>`` / ``<`` free, ``}`` / ``{`` mid-turn), and the segments
  where intruders arrived, were detected and completed their penetration at that time, e.g.
  ``t=7 robots 0:3> 1:5{ arrived [2] detected [] penetrated [4]``.

Every file is written to a temporary name in the folder and renamed into place
(:mod:`analytic.files`), so a crash leaves either the old file or the new one.
"""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from analytic.errors import ParameterError
from analytic.files import atomic_path, save_figure_atomic, write_text_atomic

__all__ = ["FOLDER", "GIF", "MAX_FPS", "MAX_STEPS", "MP4", "PNG", "TRACE", "Rollout",
           "ffmpeg_available", "rollout_files", "still_section", "trace_line", "write_rollout"]

#: the folder ``fence-patrol rollout`` writes into by default, inside the run folder
FOLDER = "rollout"
GIF = "rollout.gif"
MP4 = "rollout.mp4"
PNG = "rollout.png"
TRACE = "trace.txt"
#: most steps of one rollout (each is a GIF frame: about 2,000 frames stay a few MB)
MAX_STEPS = 2000
#: most frames per second (a GIF's frame time is counted in hundredths of a second)
MAX_FPS = 50
#: largest still read back into a report (ours are tens of kilobytes)
MAX_STILL_BYTES = 8 << 20
#: widest and narrowest frame drawn, in pixels (a long fence is scaled down, a short one up,
#: so that the title fits)
MAX_WIDTH_PX = 1200
MIN_WIDTH_PX = 480
#: a short fence's frame is drawn at most this many times its size
MAX_UPSCALE = 2.0
TITLE_PX = 22
#: most bytes of the frames an animation holds before it is written (a byte a pixel); with the
#: sizes above the widest frames (1,200 x 150 pixels) of MAX_STEPS steps take 360 MB, so this
#: is a guard should those change (Pillow's GIF encoder needs about as much again: 2,000
#: frames of 480 x 150 pixels added 0.3 GB to the process's peak)
MAX_FRAME_BYTES = 384 << 20
DPI = 100

Policy = Callable[[str, NDArray[np.float32]], Any]


@dataclass
class Rollout:
    """What :func:`write_rollout` played and wrote."""

    steps: int
    seed: int
    lines: list[str] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    arrived: int = 0
    detected: int = 0
    penetrated: int = 0


def ffmpeg_available() -> bool:
    """Whether matplotlib can write MP4 here (an ``ffmpeg`` it can find)."""
    from matplotlib import animation

    return bool(animation.writers.is_available("ffmpeg")) and \
        shutil.which("ffmpeg") is not None


def rollout_files(mp4: bool = False) -> tuple[str, ...]:
    """The names :func:`write_rollout` writes (with ``mp4``: the MP4 too)."""
    return (GIF, PNG, TRACE, *((MP4,) if mp4 else ()))


def still_section(run_dir: str | Path) -> tuple[list[str], dict[str, bytes]]:
    """The report's Markdown lines and image (link name -> PNG bytes) of the run folder's
    rollout still, ``FOLDER/PNG``; none when there is no still (a plain file, not a link)."""
    from analytic.files import FileLimitError, read_bytes_bounded

    path = Path(run_dir) / FOLDER / PNG
    if path.is_symlink() or path.parent.is_symlink() or not path.is_file():
        return [], {}
    try:
        data = read_bytes_bounded(path, MAX_STILL_BYTES)
    except (FileLimitError, OSError):
        return [], {}  # a still that cannot be read leaves the report without it
    if not data.startswith(b"\x89PNG\r\n\x1a\n"):
        return [], {}
    name = f"{FOLDER}/{PNG}"
    return (["## The team on the fence", "",
             f"The last frame of `fence-patrol rollout` ({FOLDER}/{GIF}: the whole animation, "
             f"{FOLDER}/{TRACE}: every step as text).", "", f"![the team on the fence]({name})",
             ""], {name: data})


def _events(engine: Any) -> tuple[list[int], list[int], list[int]]:
    """Segments of fence 0 where intruders arrived, were detected, penetrated at this time."""
    now = int(engine.time[0])
    seen = engine.intruder_active[0] | engine.last_detected[0] | engine.last_penetrated[0]
    arrived = engine.intruder_segment[0, seen & (engine.intruder_arrival[0] == now)]
    detected = engine.intruder_segment[0, engine.last_detected[0]]
    penetrated = engine.intruder_segment[0, engine.last_penetrated[0]]
    return (sorted(arrived.tolist()), sorted(detected.tolist()), sorted(penetrated.tolist()))


def _segments(values: list[int]) -> str:
    return "[" + ",".join(map(str, values)) + "]"


def trace_line(engine: Any) -> str:
    """One line of the trace: the time, every robot's global segment and heading character,
    and the segments of the intruders that arrived, were detected, penetrated at this time."""
    from fence_env.render import ROBOT_CHARS

    robots = []
    for r in range(engine.num_robots):
        seg = int(engine.first[r]) + int(engine.pos[0, r])
        char = ROBOT_CHARS[(int(engine.heading[0, r]), bool(engine.phase[0, r] > 0))]
        robots.append(f"{r}:{seg}{char}")
    arrived, detected, penetrated = _events(engine)
    return (f"t={int(engine.time[0])} robots {' '.join(robots)} arrived {_segments(arrived)} "
            f"detected {_segments(detected)} penetrated {_segments(penetrated)}")


def _defender_tables(env: Any, policy: Policy) -> list[NDArray[np.float64]]:
    """Each robot's (d_r, 2) straight-probability table, read off the policy in its free
    states with the other robots at state 0 (own observations: exactly the policy), which
    the knowledge-based intruders are told."""
    from analytic.model import flat_state, turn_axis
    from fence_env.scoring import env_observations

    model = env.model
    width = turn_axis(model.tau)
    tables = []
    for r, d_r in enumerate(model.territory_lengths):
        pos, h = np.divmod(np.arange(2 * d_r), 2)
        joint = np.zeros((2 * d_r, model.num_robots), dtype=np.int64)
        joint[:, r] = flat_state(pos, h, 0, width)
        agent = env.possible_agents[r]
        probs = np.asarray(policy(agent, env_observations(env, joint)[agent]), dtype=np.float64)
        tables.append(np.clip(probs[:, 0], 0.0, 1.0).reshape(d_r, 2))
    return tables


def _bind(env: Any, tables: list[NDArray[np.float64]]) -> None:
    same = all(t.shape == tables[0].shape and np.array_equal(t, tables[0]) for t in tables)
    env.set_defender_policy(tables[0] if same else tables)


def _figure(frame: NDArray[np.uint8]) -> tuple[Any, Any, Any]:
    """A figure showing ``frame`` scaled by at most :data:`MAX_UPSCALE` and at most
    :data:`MAX_WIDTH_PX` wide, centred in a figure at least :data:`MIN_WIDTH_PX` wide (so
    that the title fits), with a line for the title above it."""
    from matplotlib.figure import Figure

    height, width = frame.shape[:2]
    scale = min(MAX_UPSCALE, MAX_WIDTH_PX / width)
    shown_w, shown_h = width * scale, height * scale
    fig_w, fig_h = max(shown_w, MIN_WIDTH_PX), shown_h + TITLE_PX
    fig = Figure(figsize=(fig_w / DPI, fig_h / DPI), dpi=DPI)
    ax = fig.add_axes(((1 - shown_w / fig_w) / 2, 0.0, shown_w / fig_w, shown_h / fig_h))
    ax.set_axis_off()
    image = ax.imshow(frame, interpolation="nearest", aspect="auto")
    title = fig.text(0.01, 0.99, "", va="top", ha="left", fontsize=9)
    return fig, image, title


def _frame_pixels(fig: Any) -> int:
    width, height = fig.get_size_inches() * DPI
    return round(width) * round(height)


def _gif_writer(fps: int) -> Any:
    """matplotlib's ``PillowWriter`` keeping each frame as a palette image (1 byte a pixel,
    the GIF's own format) instead of RGB, so that long rollouts take a third of the memory."""
    from matplotlib import animation

    class PaletteWriter(animation.PillowWriter):
        def grab_frame(self, **savefig_kwargs: Any) -> None:
            super().grab_frame(**savefig_kwargs)
            frames = getattr(self, "_frames", None)
            if isinstance(frames, list) and frames and frames[-1].mode == "RGB":
                from PIL import Image

                frames[-1] = frames[-1].convert("P", palette=Image.Palette.ADAPTIVE,
                                                colors=255)

    return PaletteWriter(fps=fps)


def write_rollout(env: Any, policy: Policy, out: str | Path, *, steps: int = 60, seed: int = 0,
                  fps: int = 4, mp4: bool = False, label: str = "") -> Rollout:
    """Play ``policy`` in ``env`` for ``steps`` steps and write the rollout files into ``out``.

    Parameters
    ----------
    env : FencePatrolEnv
        A ``fence_patrol_v0.parallel_env`` with ``max_cycles >= steps``; its intruder is told
        the policy's per-robot tables (:func:`_defender_tables`).
    policy : callable
        ``policy(agent, observations) -> (M, 2)`` probabilities, column 0 = straight.
    out : path
        The folder (made if missing, once the settings are checked) that the files of
        :func:`rollout_files` are written into, replacing any there.
    steps : int
        Steps played, in ``1 .. MAX_STEPS``: the animation and the trace have ``steps + 1``
        frames and lines (the start, then every step).
    seed : int
        Seeds the env's reset (start state, intruders) and the robots' draws: the same seed
        gives the same rollout.
    fps : int
        Frames per second of the animation, in ``1 .. MAX_FPS``.
    mp4 : bool
        Also write ``rollout.mp4`` (needs ``ffmpeg``).
    label : str
        Shown in every frame's title (e.g. the run's name).

    Returns
    -------
    Rollout

    Raises
    ------
    ParameterError
        Naming ``steps``, ``seed``, ``fps`` or ``mp4`` for a value out of range (``steps``
        also where the animation's frames would pass :data:`MAX_FRAME_BYTES`).
    """
    from matplotlib import animation

    from fence_env.render import render_rgb

    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= MAX_STEPS:
        raise ParameterError("steps", f"steps must be an integer in [1, {MAX_STEPS}], "
                                      f"got {steps!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ParameterError("seed", f"seed must be an integer >= 0, got {seed!r}")
    if isinstance(fps, bool) or not isinstance(fps, int) or not 1 <= fps <= MAX_FPS:
        raise ParameterError("fps", f"fps must be an integer in [1, {MAX_FPS}], got {fps!r}")
    if mp4 and not ffmpeg_available():
        raise ParameterError("mp4", "mp4 needs ffmpeg, which matplotlib cannot find here; "
                                    "the GIF needs nothing more")
    if env.max_cycles < steps:
        raise ParameterError("steps", f"steps={steps} is over the env's max_cycles "
                                      f"{env.max_cycles}")
    folder = Path(out)
    _bind(env, _defender_tables(env, policy))
    engine = env.engine
    # one shared uniform per step where the env's coupling shares it (the engine's own rule);
    # a team-observing policy is a joint one: its robots draw on their own
    shared = bool(engine.team and env.model.coupling == "coordinated" and env.observe == "own")
    rng = np.random.default_rng([seed, 1])  # the draws: a stream apart from the env's
    observations, _ = env.reset(seed=seed)
    rollout = Rollout(steps=steps, seed=seed)
    fig, image, title = _figure(render_rgb(engine))
    pixels = _frame_pixels(fig)
    if (steps + 1) * pixels > MAX_FRAME_BYTES:  # before the play, which would hold them all
        raise ParameterError("steps", f"steps={steps}: the animation of this fence would hold "
                                      f"{(steps + 1) * pixels / 2**20:.0f} MiB of frames, over "
                                      f"{MAX_FRAME_BYTES >> 20} MiB; at most "
                                      f"{MAX_FRAME_BYTES // pixels - 1} steps here")
    folder.mkdir(parents=True, exist_ok=True)
    writers: list[tuple[Any, Path]] = []
    with contextlib.ExitStack() as stack:
        targets: list[tuple[Any, Path, str]] = [(_gif_writer(fps), folder / GIF, ".gif")]
        if mp4:
            targets.append((animation.FFMpegWriter(fps=fps), folder / MP4, ".mp4"))
        for writer, target, suffix in targets:
            temporary = stack.enter_context(atomic_path(target, suffix=suffix))
            stack.enter_context(writer.saving(fig, str(temporary), dpi=DPI))
            writers.append((writer, target))
        for step in range(steps + 1):
            if step > 0:
                agents = list(env.agents)
                straight = np.array([float(np.asarray(policy(a, observations[a][None, :]),
                                                      dtype=np.float64)[0, 0])
                                     for a in agents])
                u = rng.random(1 if shared else len(agents))
                actions = {a: int(turn) for a, turn in zip(agents, u >= straight, strict=True)}
                observations, *_ = env.step(actions)
            line = trace_line(engine)
            rollout.lines.append(line)
            arrived, detected, penetrated = _events(engine)
            rollout.arrived += len(arrived)
            rollout.detected += len(detected)
            rollout.penetrated += len(penetrated)
            image.set_data(render_rgb(engine))
            title.set_text(f"{label + '  ' if label else ''}t={int(engine.time[0])}  "
                           f"detected {rollout.detected}  penetrated {rollout.penetrated}")
            for writer, _ in writers:
                writer.grab_frame()
    rollout.files.extend(target for _, target in writers)
    rollout.files.append(save_figure_atomic(fig, folder / PNG, dpi=DPI))
    rollout.files.append(write_text_atomic(folder / TRACE, "\n".join(rollout.lines) + "\n"))
    return rollout
