"""``render``: film one evaluation episode with MuJoCo's offscreen renderer (GIF or mp4).

The episode is the one ``prioctl eval`` plays for the same law, preset, level, seed and
episode index: the same :class:`~prioctl.evaluation.EpisodeTask`, set up by the same
function (:func:`~prioctl.evaluation.run_episode_task`'s machinery), run by
:meth:`~prioctl.sim.bouncing.BouncingEpisode.run` with a frame hook that only reads the
simulation.  The whole episode is played (as ``eval`` plays it), so its result is
``eval``'s bit for bit; the first ``seconds`` of it are filmed.

Rendering needs an OpenGL backend.  On a machine without a display (no ``DISPLAY``),
``MUJOCO_GL=osmesa`` is set when ``MUJOCO_GL`` is unset, before MuJoCo is imported by this
module (Debian: ``apt-get install libosmesa6``, a software renderer).  Frames are written
with imageio: GIF through Pillow, mp4 (H.264) through imageio-ffmpeg, the ``[render]``
extra.  The file appears under its final name complete, or not at all
(:func:`prioctl.io.atomic.atomic_path`).

``prioctl.render`` is :func:`render` (the module is named ``rendering`` so that importing
it does not shadow the function on the package).
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from prioctl.errors import InvalidParameterError, PrioctlError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from prioctl.laws.law import PrioritizedLaw
    from prioctl.preset import Preset
    from prioctl.sim.bouncing import EpisodeResult

SUFFIXES = (".gif", ".mp4")
MAX_SIZE = (3840, 2160)  # [px] the largest frame accepted (the offscreen buffer grows to fit)
DEFAULT_SIZE = (480, 360)  # [px] width, height
DEFAULT_FPS = 25  # [frames/s] GIF delays are whole hundredths of a second: 25 fps is exact
DEFAULT_SECONDS = 5.0  # [s] of the episode filmed
_SHADOW_SIZE = 1024  # [texels] of the shadow map, at most
MAX_SECONDS = 3600.0
"""The longest film [s] (an episode longer than an hour of simulated time is not a picture)."""
_GIF_MEMORY = 512 * 2**20  # [bytes] of RGB frames a GIF may hold until it is written
_INSTALL = 'pip install -e ".[render]"'


def _headless() -> bool:
    """A Linux machine without a display (no X11, no Wayland)."""
    return sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )


def _default_gl_backend() -> None:
    """``MUJOCO_GL=osmesa`` on a Linux machine without a display, unless the user chose one
    (MuJoCo reads the variable once, when it is imported: too late after that)."""
    if os.environ.get("MUJOCO_GL") or not _headless() or "mujoco" in sys.modules:
        return
    if os.environ.get("PYOPENGL_PLATFORM", "osmesa").lower() != "osmesa":
        return  # PyOpenGL is bound to another platform: osmesa would refuse to load
    os.environ["MUJOCO_GL"] = "osmesa"


_default_gl_backend()  # at import, before this module imports MuJoCo


def _gl_module(mujoco: Any) -> Any:
    """MuJoCo's ``gl_context`` module, the one its ``Renderer`` takes ``GLContext`` from."""
    renderer = getattr(mujoco, "Renderer", None)
    module = sys.modules.get(getattr(renderer, "__module__", ""))
    return getattr(module, "gl_context", None)


def _backend_in_use() -> str:
    """The GL backend MuJoCo chose when it was imported (its ``MUJOCO_GL``)."""
    mj = sys.modules.get("mujoco")
    chosen = getattr(_gl_module(mj), "_MUJOCO_GL", None) if mj is not None else None
    return str(chosen if chosen is not None else os.environ.get("MUJOCO_GL", "")) or "unset"


class RenderError(PrioctlError):
    """A render that cannot run as asked."""


class RenderBackendError(RenderError):
    """No OpenGL backend for MuJoCo's offscreen renderer."""

    def __init__(self, detail: str, backend: str | None = None) -> None:
        short = " ".join(detail.split()).split(", ")[0][:100] or "no context"
        gl = backend or _backend_in_use()
        super().__init__(
            f"No OpenGL backend for offscreen rendering (MUJOCO_GL={gl}: "
            f"{short}): set MUJOCO_GL=osmesa before MuJoCo is imported and install "
            "libosmesa6 (apt-get install libosmesa6), or MUJOCO_GL=egl with a GPU driver"
        )


class MissingRenderLibraryError(RenderError):
    """imageio, Pillow or imageio-ffmpeg is not installed."""

    def __init__(self, missing: list[str]) -> None:
        super().__init__(f"render needs {', '.join(missing)}: {_INSTALL}")


@dataclass(frozen=True)
class RenderResult:
    """What :func:`render` wrote.

    Attributes:
        path: the file written.
        frames: number of frames.
        size: (width, height) [px].
        fps: frames per second of the file.
        seconds: simulated time filmed [s] (less than asked when the episode ended first).
        hits_shown: the hit count drawn on the last frame.
        episode: the whole episode's result, as ``prioctl eval`` has it.
        ms_per_frame: wall time per frame of rendering, drawing and encoding [ms] (the
            simulation not included).
    """

    path: Path
    frames: int
    size: tuple[int, int]
    fps: int
    seconds: float
    hits_shown: int
    episode: EpisodeResult
    ms_per_frame: float

    def line(self) -> str:
        """One line for the CLI."""
        ep = self.episode
        w, h = self.size
        return (
            f"{self.path}: {self.frames} frames {w}x{h} at {self.fps} fps, "
            f"{self.seconds:.2f} s of the episode with {self.hits_shown} hits "
            f"({self.ms_per_frame:.0f} ms per frame); the whole episode: {ep.hits} hits, "
            f"ended by {ep.end_reason} at {ep.duration:.2f} s"
        )


def parse_size(text: str | tuple[int, int]) -> tuple[int, int]:
    """``"480x360"`` (or a (width, height) pair) → (480, 360), checked.

    Raises:
        InvalidParameterError: not WxH with positive integers up to :data:`MAX_SIZE`.
    """
    valid = f"WIDTHxHEIGHT in pixels, each ≥ 1, at most {MAX_SIZE[0]}x{MAX_SIZE[1]}"
    if isinstance(text, str):
        parts = text.lower().split("x")
        if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
            raise InvalidParameterError("size", "render", valid, text)
        size = (int(parts[0]), int(parts[1]))
    else:
        size = tuple(text)  # type: ignore[assignment]
        if len(size) != 2 or not all(
            isinstance(v, int | np.integer) and not isinstance(v, bool) for v in size
        ):
            raise InvalidParameterError("size", "render", valid, text)
        size = (int(size[0]), int(size[1]))
    if not (1 <= size[0] <= MAX_SIZE[0] and 1 <= size[1] <= MAX_SIZE[1]):
        raise InvalidParameterError("size", "render", valid, text)
    return size


def check_request(
    output: str | os.PathLike[str], size: str | tuple[int, int], seconds: float, fps: int
) -> tuple[Path, tuple[int, int]]:
    """Check a render request before any work: the output's suffix and folder, the size,
    the filmed seconds and the frame rate; the libraries the format needs.

    Returns:
        The output path and the (width, height) [px].
    """
    from prioctl.io.atomic import check_writable

    path = Path(output)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise InvalidParameterError(
            "output", "render", "a file name ending in .gif or .mp4", str(output)
        )
    wh = parse_size(size)
    if suffix == ".mp4" and (wh[0] % 2 or wh[1] % 2):
        raise InvalidParameterError(
            "size", "render", "even in width and height for .mp4 (H.264, yuv420p)", size
        )
    if isinstance(seconds, bool) or not isinstance(seconds, int | float) or not seconds > 0:
        raise InvalidParameterError("seconds", "render", "a number > 0", seconds)
    if not np.isfinite(seconds) or seconds > MAX_SECONDS:
        raise InvalidParameterError(
            "seconds", "render", f"a number > 0 and at most {MAX_SECONDS:g} (an hour)", seconds
        )
    if isinstance(fps, bool) or not isinstance(fps, int | np.integer) or not 1 <= fps <= 100:
        raise InvalidParameterError("fps", "render", "an integer from 1 to 100", fps)
    frame_bytes = 3 * wh[0] * wh[1]
    if suffix == ".gif" and round(seconds * fps) * frame_bytes > _GIF_MEMORY:
        longest = _GIF_MEMORY // frame_bytes / fps
        raise InvalidParameterError(
            "seconds", "render", f"at most {longest:.0f} for a {wh[0]}x{wh[1]} GIF at {fps} "
            "fps (its frames are held in memory until it is written; .mp4 streams)", seconds,
        )  # fmt: skip
    require_libraries(suffix)
    check_writable(path)
    return path, wh


def require_libraries(suffix: str) -> None:
    """Fail at once, naming the ``[render]`` extra, when a library the format needs is
    missing."""
    import importlib

    needed = ["imageio", "PIL"] + (["imageio_ffmpeg"] if suffix == ".mp4" else [])
    names = {"imageio": "imageio", "PIL": "Pillow", "imageio_ffmpeg": "imageio-ffmpeg"}
    missing = []
    for mod in needed:
        try:
            importlib.import_module(mod)
        except ImportError:
            missing.append(names[mod])
    if missing:
        raise MissingRenderLibraryError(missing)


# -- the episode ------------------------------------------------------------------------------


def episode_task(
    law: str | os.PathLike[str] | None = None,
    *,
    oracle: bool = False,
    preset: str | os.PathLike[str] | Preset | None = None,
    seed: int = 0,
    episode: int = 0,
    cap: int | None = None,
    level: str | None = None,
    allow_robot_mismatch: bool = False,
    keep_trajectory: bool = False,
) -> Any:
    """The :class:`~prioctl.evaluation.EpisodeTask` that :func:`prioctl.evaluate` builds for
    episode ``episode`` of the same arguments (the preset: the one given, else the law's
    embedded one, else ``bouncing``)."""
    from prioctl.evaluation import NULLSPACE, ORACLE, episode_tasks
    from prioctl.io.laws import load_law

    if (law is None) == (not oracle):
        raise InvalidParameterError("law", "render", "a law, or oracle=True (not both)", law)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidParameterError("seed", "render", "an integer ≥ 0", seed)
    if isinstance(episode, bool) or not isinstance(episode, int | np.integer) or episode < 0:
        raise InvalidParameterError("episode", "render", "an integer ≥ 0", episode)
    if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int) or cap <= 0):
        raise InvalidParameterError("cap", "render", "an integer > 0", cap)
    law_obj = None
    if oracle:
        name = ORACLE
    elif str(law) == NULLSPACE:
        name = NULLSPACE
    else:
        name = str(law)
        law_obj = load_law(name)  # fails early, in one line, on a bad file
    _, _, _, tasks = episode_tasks(
        name,
        law_obj,
        [episode],
        preset=preset,
        seed=int(seed),
        cap=cap,
        level=level,
        allow_robot_mismatch=allow_robot_mismatch,
        keep_trajectory=keep_trajectory,
    )
    return tasks[0]


def play_episode(
    law: str | os.PathLike[str] | PrioritizedLaw | None = None,
    *,
    oracle: bool = False,
    preset: str | os.PathLike[str] | Preset | None = None,
    seed: int = 0,
    episode: int = 0,
    cap: int | None = None,
    level: str | None = None,
    allow_robot_mismatch: bool = False,
    keep_trajectory: bool = True,
    on_start: Callable[[Any], object] | None = None,
    on_tick: Callable[[Any, float, int], object] | None = None,
) -> EpisodeResult:
    """Play episode ``episode`` exactly as :func:`prioctl.evaluate` plays it, keeping its
    trajectory (for :func:`prioctl.plots.plot_episode`).

    Args:
        law: a law file or a :class:`~prioctl.laws.law.PrioritizedLaw` (or
            ``"nullspace"``); or None with ``oracle=True``.
        oracle: play the analytic teacher.
        preset, seed, cap, level, allow_robot_mismatch: as :func:`prioctl.evaluate`.
        episode: the episode index k (its throw is the same for every controller).
        keep_trajectory: keep the per-tick trajectory in the result.
        on_start: ``on_start(sim)`` once the simulation is built, before the episode.
        on_tick: ``on_tick(sim, t, hits)`` after every control tick (read the simulation
            only).

    Returns:
        The episode's result, identical to ``evaluate(...).episodes[episode]``.
    """
    with _task_for(
        law, oracle=oracle, preset=preset, seed=seed, episode=episode, cap=cap, level=level,
        allow_robot_mismatch=allow_robot_mismatch, keep_trajectory=keep_trajectory,
    ) as task:  # fmt: skip
        return _play(task, on_start, on_tick)


@contextlib.contextmanager
def _task_for(law: Any, **kwargs: Any) -> Iterator[Any]:
    """:func:`episode_task` for a law file or a law object (saved to a temporary file for
    as long as the task is used)."""
    import tempfile

    from prioctl.laws.law import PrioritizedLaw

    with tempfile.TemporaryDirectory() as tmp:
        if isinstance(law, PrioritizedLaw):
            law = law.save(Path(tmp) / "law.h5")
        yield episode_task(law, **kwargs)


def _play(
    task: Any,
    on_start: Callable[[Any], object] | None,
    on_tick: Callable[[Any, float, int], object] | None,
) -> EpisodeResult:
    """Run a task as :func:`prioctl.evaluation.run_episode_task` does, with the hooks."""
    from prioctl.evaluation import _CACHE, run_episode_task

    _CACHE.clear()
    try:
        result: EpisodeResult = run_episode_task(task, on_start=on_start, on_tick=on_tick)
    finally:
        _CACHE.clear()  # the machinery holds the model whose buffer a renderer resized
    return result


# -- frames -------------------------------------------------------------------------------------


def _camera(mujoco: Any, sim: Any, preset: Preset) -> Any:
    """A free camera on the racket and the ball's flight: from the front left, above.

    It looks at a point between the racket at q₀ and the apex target above it, from
    1.4 m, 25° above the horizontal.
    """
    from prioctl.robot import Robot

    robot: Robot = sim.robot
    home, _ = robot.site_pose(preset.q0)
    apex = float(home[2]) + preset.evaluation.apex_height  # [m] roughly the ball's apex
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = (0.8 * float(home[0]), float(home[1]), 0.6 * float(home[2]) + 0.4 * apex)
    cam.distance = 1.4  # [m]
    cam.azimuth = 120.0  # [deg]
    cam.elevation = -25.0  # [deg]
    return cam


def _open_renderer(mujoco: Any, model: Any, size: tuple[int, int]) -> Any:
    """MuJoCo's offscreen renderer of ``size``, the model's buffer grown to fit it.

    When MuJoCo was imported before :func:`_default_gl_backend` could choose (it then
    takes GLFW, which needs a display) on a machine without a display, the renderer is
    given an OSMesa context instead.
    """
    w, h = size
    g = model.vis.global_
    g.offwidth, g.offheight = max(int(g.offwidth), w), max(int(g.offheight), h)
    # a software renderer spends most of a frame on the shadow map: 4096² took 100 ms
    # per 480x360 frame here, 1024² 34 ms (visual settings only; the physics is untouched)
    model.vis.quality.shadowsize = min(int(model.vis.quality.shadowsize), _SHADOW_SIZE)
    gl, context, backend = _gl_module(mujoco), None, None
    if gl is not None and _backend_in_use() == "unset" and _headless():
        backend = "osmesa"
        try:
            import importlib

            context = importlib.import_module("mujoco.osmesa").GLContext
        except Exception as exc:  # ImportError: no libOSMesa, or PyOpenGL on another platform
            raise RenderBackendError(str(exc) or type(exc).__name__, backend) from None
    saved = getattr(gl, "GLContext", None)
    try:
        if context is not None:
            gl.GLContext = context
        with warnings.catch_warnings():  # GLFW warns on stderr before failing: one line only
            warnings.simplefilter("ignore")
            return mujoco.Renderer(model, height=h, width=w)
    except Exception as exc:  # ImportError, RuntimeError, mujoco.FatalError: no GL context
        raise RenderBackendError(str(exc) or type(exc).__name__, backend) from None
    finally:
        if context is not None:
            gl.GLContext = saved


class _Overlay:
    """Draws the hit count, the time and what is filmed on a frame's top edge (Pillow)."""

    def __init__(self, size: tuple[int, int], label: str) -> None:
        from PIL import ImageFont

        self.px = max(10, size[1] // 20)  # [px] font size
        try:
            self.font: Any = ImageFont.load_default(size=self.px)
        except (TypeError, OSError):  # Pillow < 10.1 or no FreeType: the bitmap font
            self.font = ImageFont.load_default()
        self.label = label

    def __call__(self, frame: NDArray[np.uint8], t: float, hits: int) -> NDArray[np.uint8]:
        from PIL import Image, ImageDraw

        img = Image.fromarray(frame)
        draw = ImageDraw.Draw(img)
        m = self.px // 2
        white = (255, 255, 255)
        draw.text((m, m), f"hits {hits}   t {t:4.2f} s", fill=white, font=self.font)
        draw.text((frame.shape[1] - m, m), self.label, fill=white, font=self.font, anchor="ra")
        return np.asarray(img)


class _GifWriter:
    """Frames to a looping GIF with imageio's Pillow plugin."""

    def __init__(self, path: Path, fps: int) -> None:
        import imageio.v3 as iio

        self._file = iio.imopen(path, "w", plugin="pillow", extension=".gif")
        self._ms = 1000.0 / fps  # [ms] per frame

    def append(self, frame: NDArray[np.uint8]) -> None:
        self._file.write(frame, is_batch=False, duration=self._ms, loop=0)

    def close(self) -> None:
        self._file.close()


class _Mp4Writer:
    """Frames to an H.264 mp4 with imageio-ffmpeg (its own ffmpeg binary)."""

    def __init__(self, path: Path, fps: int, size: tuple[int, int]) -> None:
        import importlib

        imageio_ffmpeg = importlib.import_module("imageio_ffmpeg")  # untyped: Any

        self._path = path
        self._gen = imageio_ffmpeg.write_frames(
            str(path),
            size,
            fps=fps,
            codec="libx264",
            quality=7,
            macro_block_size=1,
            output_params=["-f", "mp4"],  # the temporary name has no .mp4 suffix
            # quiet: ffmpeg's own lines would follow prioctl's; a failure of its writing
            # (a full disk) is found by close(), whose check does not rely on them
            ffmpeg_log_level="quiet",
        )
        self._gen.send(None)

    def append(self, frame: NDArray[np.uint8]) -> None:
        self._gen.send(np.ascontiguousarray(frame))

    def close(self) -> None:
        """Let ffmpeg finish, then check that it wrote a whole mp4: ffmpeg exits 0 even
        when it could not write its index (``moov``), leaving a file no player opens."""
        self._gen.close()
        if _mp4_complete(self._path):
            return
        # no room left? a write of our own says so as an OSError (ENOSPC), which
        # atomic_path turns into its one line about the final name
        with open(self._path, "ab") as fh:
            fh.write(b"\0" * _PROBE_BYTES)
            fh.flush()
            os.fsync(fh.fileno())
        raise RenderError(f"ffmpeg stopped before finishing the mp4 ({self._path.name})")


_PROBE_BYTES = 65_536
"""What an unfinished mp4's writer tries to add to tell a full disk [B]."""


def _mp4_complete(path: Path) -> bool:
    """Whether ``path`` is a sequence of whole top-level mp4 boxes with an ``mdat`` and a
    ``moov`` (ISO/IEC 14496-12, 4.2: a 32-bit size, 1 for a 64-bit size that follows, 0 for
    the rest of the file)."""
    size = path.stat().st_size
    kinds = set()
    offset = 0
    with open(path, "rb") as fh:
        while offset < size:
            fh.seek(offset)
            head = fh.read(16)
            if len(head) < 8:
                return False
            n = int.from_bytes(head[:4], "big")
            if n == 1:
                n = int.from_bytes(head[8:16], "big") if len(head) == 16 else 0
            elif n == 0:
                n = size - offset
            if n < 8 or offset + n > size:
                return False
            kinds.add(head[4:8])
            offset += n
    return {b"mdat", b"moov"} <= kinds


def render(
    law: str | os.PathLike[str] | PrioritizedLaw | None = None,
    output: str | os.PathLike[str] = "bounce.gif",
    *,
    oracle: bool = False,
    preset: str | os.PathLike[str] | Preset | None = None,
    level: str | None = None,
    seed: int = 0,
    episode: int = 0,
    cap: int | None = None,
    seconds: float = DEFAULT_SECONDS,
    size: str | tuple[int, int] = DEFAULT_SIZE,
    fps: int = DEFAULT_FPS,
    allow_robot_mismatch: bool = False,
    progress: bool | None = None,
) -> RenderResult:
    """Film episode ``episode`` of a law (or the oracle) bouncing the ball, to GIF or mp4.

    The episode is the one ``prioctl eval`` plays with the same law, preset, level, seed
    and cap (episode k of ``--episodes``); it is played to its end, so
    ``result.episode`` equals eval's, and its first ``seconds`` are filmed at ``fps``
    from a camera on the racket and the ball, with the hits so far drawn on each frame.

    Args:
        law: a law file or a :class:`~prioctl.laws.law.PrioritizedLaw`; None with
            ``oracle=True``.
        output: the file to write, ``.gif`` or ``.mp4`` (replaced when it exists, only
            once the new one is complete).
        oracle: film the analytic teacher instead of a law.
        preset: the task (default: the law's embedded preset), as in ``prioctl.evaluate``.
        level: the level of difficulty (default: the preset's), as in ``prioctl.evaluate``.
        seed: seed of the episodes, as in ``prioctl.evaluate``.
        episode: the episode index k.
        seconds: simulated time to film [s], > 0.
        size: frame size ``"WxH"`` or (width, height) [px].
        fps: frames per second (1–100).
        cap: hits per episode at most (default: the preset's), as in ``prioctl.evaluate``.
        allow_robot_mismatch: render a law fitted on another robot anyway.
        progress: a progress bar over frames on stderr (default: when it is a terminal).

    Returns:
        What was written, with the whole episode's result.

    Raises:
        InvalidParameterError: bad size, seconds, fps, suffix, seed or episode.
        MissingRenderLibraryError: imageio, Pillow or imageio-ffmpeg missing.
        RenderBackendError: no OpenGL backend.
    """
    path, wh = check_request(output, size, seconds, fps)
    from prioctl.io.atomic import atomic_path

    n_frames = max(1, round(seconds * fps))
    show = sys.stderr.isatty() if progress is None else progress
    task_args = dict(
        oracle=oracle, preset=preset, seed=seed, episode=episode, cap=cap, level=level,
        allow_robot_mismatch=allow_robot_mismatch, keep_trajectory=False,
    )  # fmt: skip
    # the task first: a bad law, level or preset fails before the output is opened
    with _task_for(law, **task_args) as task, atomic_path(path) as tmp:
        film = _Film(tmp, path.suffix.lower(), wh, fps, n_frames, _label(task))
        bar = None
        try:
            if show:
                from tqdm import tqdm

                bar = tqdm(
                    total=n_frames, desc=f"render {path.name}", unit="frame", file=sys.stderr
                )
                film.progress = bar.update
            result = _play(task, film.start, film.tick)
        finally:
            if bar is not None:
                bar.close()
            film.close()
    return RenderResult(
        path=path,
        frames=film.frames,
        size=wh,
        fps=int(fps),
        seconds=film.t,
        hits_shown=film.hits,
        episode=result,
        ms_per_frame=1e3 * film.busy / max(film.frames, 1),
    )


def _label(task: Any) -> str:
    """What is filmed, for the frame's corner: the law's order (or oracle), the level."""
    from prioctl.evaluation import NULLSPACE, ORACLE

    if task.controller in (ORACLE, NULLSPACE):
        who = task.controller
    else:
        from prioctl.io.laws import load_law

        law = load_law(task.controller)
        who = "single model" if law.meta.get("single") else " > ".join(law.order)
    return f"{who}, {task.level}"


class _Film:
    """The frame hooks of one render: the renderer, the camera, the writer, the counts."""

    def __init__(
        self, tmp: Path, suffix: str, size: tuple[int, int], fps: int, n_frames: int, label: str
    ) -> None:
        self.size, self.fps, self.n_frames = size, fps, n_frames
        self.overlay = _Overlay(size, label)
        self.writer: _GifWriter | _Mp4Writer = (
            _GifWriter(tmp, fps) if suffix == ".gif" else _Mp4Writer(tmp, fps, size)
        )
        self.renderer: Any = None
        self.camera: Any = None
        self.frames, self.t, self.hits = 0, 0.0, 0  # written, time [s] and hits of the last
        self.busy = 0.0  # [s] rendering, drawing and encoding
        self.progress: Callable[[int], object] | None = None

    def start(self, sim: Any) -> None:
        """Open the renderer on the episode's model (no GL backend: fails here, at once)."""
        import mujoco

        self.renderer = _open_renderer(mujoco, sim.model, self.size)
        self.camera = _camera(mujoco, sim, sim.preset)

    def tick(self, sim: Any, t: float, hits: int) -> None:
        """After a control tick: a frame when one is due (frame i at i / fps seconds)."""
        if self.frames >= self.n_frames or t + 1e-9 < self.frames / self.fps:
            return
        started = time.perf_counter()
        self.renderer.update_scene(sim.data, camera=self.camera)
        self.writer.append(self.overlay(self.renderer.render(), t, hits))
        self.busy += time.perf_counter() - started
        self.frames, self.t, self.hits = self.frames + 1, float(t), int(hits)
        if self.progress is not None:
            self.progress(1)

    def close(self) -> None:
        """Close the renderer (its GL context) and the writer."""
        try:
            if self.renderer is not None:
                self.renderer.close()
        finally:
            started = time.perf_counter()
            self.writer.close()  # a GIF is encoded here, all frames at once
            self.busy += time.perf_counter() - started
