"""Off-screen MP4 videos of simulation logs, replayed through each log's own vehicle model.

A video replays one log, or several logs in one scene (Sim 2: CG1 and CG2 side by side), from either
engine: the MJCF is only used to draw, never to simulate. Frames are sampled at the video frame rate
from the log (nearest logged sample), not one per physics step.

The scene is built once per video with ``mujoco.MjSpec``: the world of ``models/quadrotor.xml``
(checker floor, light) and, attached to it, the free body of every
log's vehicle (the paper's, a generated one, or the user's imported MJCF), each under its own name
prefix; an imported MJCF brings its whole world (its own floor, obstacles: world geoms and static
bodies), drawn where the file puts them. So a 28 g Crazyflie and a 1.2 kg quad are drawn at their own
sizes in one scene; the off-screen buffer of that model is set to the requested frame size (MuJoCo's
default is 640x480).

In every frame:

* every vehicle's geoms over the checker floor (imported vehicles get an orange heading marker along
  body +x like the generated ones), the sky (:data:`SKY_RGB`) above the horizon; with several vehicles
  each frame is tinted with its trail colour;
* the reference path as a dashed red polyline, a red sphere at the current reference point, the flown
  trail behind each vehicle in its own colour (blue, yellow, ...); for a waypoint course (log metadata
  ``reference.waypoints``) a small orange sphere at every waypoint;
* one arrow per rotor along the body z axis, its length proportional to the force the rotor *applied*
  (the log's ``applied_forces`` when it has them, else the commanded ``rotor_forces``), scaled to the
  vehicle: its hover force per rotor draws :data:`HOVER_ARROW_ARMS` arm lengths, whatever its size
  and rotor limits. Green for a positive force, magenta for a negative one (pointing down: a real
  propeller cannot give it, the paper's controller asks for it), and :data:`SATURATED_RGBA` (white)
  for a saturated rotor, with a thin line of the same colour out to the commanded force it was
  clipped from;
* the steady wind of the run (metadata ``realism.wind_velocity``) as a light-blue arrow blowing onto
  the vehicle, :data:`WIND_ARROW_ARMS` arm lengths per m/s;
* a close-up inset of each of the first :data:`MAX_INSETS` vehicles in the bottom-right corner while
  the main view shows it small (its arm under :data:`INSET_MIN_ARM_PX` pixels: the chase camera backed
  off to frame a far reference, or the wide camera), the same scene from :data:`INSET_DISTANCE_ARMS`
  arm lengths, framed in the vehicle's trail colour;
* an overlay burned into the frame: time, engine and step, camera; the plant's effects and the wind;
  position error, yaw error, commanded and applied rotor forces per vehicle (saturated rotors' forces in
  :data:`SATURATED_TEXT_RGB` with a ``!``); fields are placed by their measured widths, separated by
  :data:`SEPARATOR`;
* for a run with requirements (:class:`RequirementMark`, from ``quadfl run`` of a scenario with
  ``[[requirement]]`` tables): each one's verdict, formula as written, robustness in the formula's unit
  and the deciding predicate and time in the overlay; a time strip along the bottom with the deciding
  signal over the run against its threshold, a marker at the deciding time (the worst violation) and a
  cursor at the frame's time; a pin (:data:`VIOLATION_RGBA`) where the vehicle was at that time.

Cameras: ``chase`` follows the vehicles (the mean of their positions) through a first-order low-pass
filter with time constant :data:`CHASE_TIME_CONSTANT`, so the view does not jerk with the vehicle, and
backs off so that every vehicle and its current reference point stay in frame; ``wide`` is fixed and
frames the whole flown and reference path, looking across its main horizontal direction.

Hostile logs (``quadfl render`` reads any file): times must be finite and non-decreasing; the video
length is bounded by :data:`MAX_FRAMES` before anything is allocated; positions beyond
:data:`MAX_COORDINATE` are not drawn (the vehicle stays at its last drawable pose); malformed
waypoint metadata is not drawn. Every refusal is one :class:`RenderError` line.

Encoding is H.264, yuv420p (even width and height are enforced), ``+faststart``: plays in browsers.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from quadfl.errors import QuadflError

os.environ.setdefault("MUJOCO_GL", "egl")  # the package __init__ does this too; before importing mujoco


class RenderError(QuadflError):
    """A video cannot be rendered or written (bad size, no OpenGL, unwritable path)."""


def _import_mujoco():
    """``import mujoco``, with a one-line :class:`RenderError` when its GL backend breaks the import
    (MUJOCO_GL=osmesa without libosmesa6 fails inside ``import mujoco`` with an AttributeError)."""
    try:
        import mujoco
    except ImportError as exc:
        raise RenderError(f"cannot import mujoco ({exc}); install it with pip install mujoco") from None
    except Exception as exc:
        backend = os.environ.get("MUJOCO_GL", "")
        raise RenderError(
            f"cannot import mujoco with MUJOCO_GL={backend!r}: its OpenGL backend failed to load "
            f"({type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc).strip() else ''}); set MUJOCO_GL=egl "
            "(Mesa's EGL, Debian: libegl1 libgl1-mesa-dri) or install the backend's library (osmesa: libosmesa6)"
        ) from None
    return mujoco


if TYPE_CHECKING:
    import mujoco
else:
    mujoco = _import_mujoco()

from quadfl.log import SimLog  # noqa: E402
from quadfl.model.kinematics import quat_from_euler, rotation_matrix  # noqa: E402
from quadfl.model.params import PAPER_PARAMS  # noqa: E402
from quadfl.model.template import model_path  # noqa: E402

__all__ = [
    "RenderError",
    "VideoResult",
    "RequirementMark",
    "requirement_marks",
    "wind_velocity",
    "FrameRenderer",
    "REQUIREMENT_MARKS_KEY",
    "LogReplay",
    "render_video",
    "parse_size",
    "check_size",
    "check_fps",
    "check_frames",
    "check_video_path",
    "check_gl",
    "default_labels",
    "CAMERAS",
    "DEFAULT_SIZE",
    "DEFAULT_FPS",
    "MAX_SIDE",
    "MAX_FRAMES",
    "MAX_COORDINATE",
    "REFERENCE_RGBA",
    "WAYPOINT_RGBA",
    "TRAIL_RGBA",
    "THRUST_POSITIVE_RGBA",
    "THRUST_NEGATIVE_RGBA",
    "SATURATED_RGBA",
    "SATURATED_TEXT_RGB",
]

from quadfl.viz.defaults import CAMERAS, DEFAULT_FPS, DEFAULT_SIZE, REQUIREMENT_MARKS_KEY  # noqa: E402  (one home, light)

MIN_SIDE = 64
MAX_SIDE = 4096
"""Largest frame side [px] (4K); the OpenGL's own off-screen limit, when smaller, also applies."""
MAX_FPS = 240.0
MAX_FRAMES = 108_000
"""Most frames of one video: one hour at 30 frames/s (over an hour of rendering at 960x540 on 2 cores).
Checked from the logs' time span and the frame rate before anything is allocated."""
MAX_COORDINATE = 1.0e6
"""Positions [m] beyond this (any axis) are not drawn: a diverging run leaves the scene there, and
float32 OpenGL coordinates lose all precision long before 1e308."""
FLOOR_GAP = 0.05
"""The template's floor is drawn this far [m] below an imported world's own floor plane."""
MAX_WAYPOINT_MARKERS = 1000
"""At most this many waypoint spheres are drawn (evenly chosen from longer courses)."""

REFERENCE_RGBA = (1.0, 0.1, 0.1, 1.0)
WAYPOINT_RGBA = (1.0, 0.55, 0.0, 1.0)
"""Waypoints of a waypoint course (orange spheres, :data:`WAYPOINT_RADIUS` m times the scene scale)."""
WAYPOINT_RADIUS = 0.045
TRAIL_RGBA = ((0.15, 0.55, 1.0, 1.0), (1.0, 0.85, 0.1, 1.0), (0.3, 1.0, 0.9, 1.0), (0.8, 0.5, 1.0, 1.0))
THRUST_POSITIVE_RGBA = (0.2, 0.95, 0.3, 1.0)
THRUST_NEGATIVE_RGBA = (1.0, 0.2, 0.95, 1.0)
SATURATED_RGBA = (1.0, 1.0, 1.0, 1.0)
"""Arrow (and the thin line out to the commanded force) of a rotor whose command was clipped."""
SATURATED_TEXT_RGB = (255, 80, 60)
"""Overlay colour of a saturated rotor's forces (also marked with ``!``)."""
WIND_RGBA = (0.55, 0.8, 1.0, 1.0)
"""Arrow of the wind (the log's ``realism.wind_velocity``), pointing downwind onto the vehicle."""
WIND_ARROW_ARMS = 1.5
"""Wind arrow length per m/s of wind, in arm lengths of the vehicle."""
WIND_ARROW_MAX_ARMS = 6.0
"""Longest wind arrow [arm lengths]; the overlay prints the wind's components."""
VIOLATION_RGBA = (1.0, 0.15, 0.45, 1.0)
"""Pin (a sphere on a line down to the floor) where the vehicle was at the time that decides a failed
requirement (its worst violation)."""
PASS_TEXT_RGB = (110, 230, 120)
FAIL_TEXT_RGB = (255, 90, 110)
"""Overlay colours of a passed and of a failed requirement (and of its marker in the time strip)."""
SKY_RGB = (107, 133, 168)
"""Colour of what no geom covers at the top of a view: the sky above the horizon (the cameras look 22 deg
down with a 45 deg field of view, so the top rows see just above it) and the floor beyond the far
clipping plane. Painted into the frame after it is read: a MuJoCo skybox costs about 15 ms a frame with
llvmpipe (it shades every pixel)."""
INSET_MIN_ARM_PX = 18.0
"""The close-up inset is shown while a vehicle's arm length spans fewer pixels than this in the main
view (the chase camera backed off to frame a far reference, or the wide camera): at the chase camera's
own distance an arm spans about 29 px of a 540 px high frame."""
INSET_FRACTION = 0.3
"""Inset size as a fraction of the frame's width and height (same aspect, so the same field of view)."""
INSET_DISTANCE_ARMS = 4.5
"""Distance of the inset's camera from its vehicle [arm lengths]."""
INSET_TRAIL_SEGMENTS = 40
"""Segments of each trail's end that the close-ups draw (the rest of the trail and the dashed
reference only the main view)."""
MAX_INSETS = 2
"""Close-ups of at most this many vehicles (the first ones), stacked along the right edge."""
STRIP_FRACTION = 0.13
"""Height of the time strip of a requirement's deciding signal, as a fraction of the frame height."""
HEADING_RGBA = (1.0, 0.45, 0.05, 1.0)
"""Heading marker added to imported vehicles (the template's ``nose`` material)."""
HEADING_GEOM = "quadfl_heading"
"""Name of that marker's geom (a user's model may have a geom called ``nose`` already)."""

HOVER_ARROW_ARMS = 1.25
"""Arrow length of a vehicle's hover force per rotor, in its arm lengths: every vehicle's arrows are
scaled by its own hover force (a 28 g Crazyflie's 0.07 N and a 2 kg vehicle's 4.9 N alike)."""
THRUST_SCALE = HOVER_ARROW_ARMS * float(PAPER_PARAMS.arm_length) / float(PAPER_PARAMS.hover_forces[0])
"""Arrow length per newton of rotor force on the paper's vehicle [m/N] (hover, 4.905 N: 0.25 m)."""
THRUST_MAX_LENGTH = 1.5
"""Arrows of the paper's vehicle are clipped at this length [m] (the overlay prints the forces); other
vehicles clip at the same multiple of their arm length."""
PAPER_ARM = float(PAPER_PARAMS.arm_length)
"""Arm length of the paper's vehicle [m] (Table 1, 0.2 m): the unit of the vehicle scale of markers and camera."""
CHASE_TIME_CONSTANT = 0.35
"""Low-pass time constant of the chase camera's look-at point [s]."""
CHASE_DISTANCE = 4.5
"""Chase camera distance [m] times the vehicle scale (grows to keep the vehicles and references in view)."""
PATH_SAMPLES = 2000
"""Samples of each log's reference and flown path before simplification."""
PATH_TOLERANCE = 0.004
"""Polylines are simplified (Ramer-Douglas-Peucker) to this deviation [m] times the scene scale:
about one pixel at the default size; each drawn segment costs Python time per frame."""
DASH_LENGTH = 0.12
"""Length of a dash of the reference polyline [m] times the scene scale."""
MAX_DASHES = 400


def _quiet(fn):
    """Run ``fn`` with numpy's floating-point warnings off: drawing a diverged log (overflow, NaN) must
    not print warnings before quadfl's own lines; non-finite values are skipped explicitly."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with np.errstate(all="ignore"):
            return fn(*args, **kwargs)

    return wrapper


def _one_line(exc: BaseException) -> str:
    """The whole message of ``exc`` on one line."""
    text = " ".join(str(exc).split())
    return text if text else type(exc).__name__


@dataclass(frozen=True)
class VideoResult:
    """What :func:`render_video` wrote: path, frames, size (width, height), fps, wall time [s]."""

    path: Path
    frames: int
    size: tuple[int, int]
    fps: float
    seconds: float

    @property
    def render_fps(self) -> float:
        """Frames rendered and encoded per wall-clock second."""
        return self.frames / self.seconds if self.seconds > 0 else float("nan")


MAX_REQUIREMENT_LINES = 3
"""Requirements named in the overlay (the first ones; a counterexample file has one)."""
MAX_TRACE_POINTS = 4096
"""Samples of a deciding signal kept for the time strip (one per pixel column of a 4K frame)."""


@dataclass(frozen=True)
class RequirementMark:
    """A requirement evaluated on the rendered run, as the overlay shows it.

    Attributes
    ----------
    name, formula : the requirement's name and its formula as written.
    passed : robustness >= 0.
    robustness : its robustness as text, in the unit the formula wrote (``-140.1 cm``).
    time : log time [s] of the sample that decides it (the worst violation of a failed one); NaN if none.
    predicate : the deciding predicate as written (``e_p <= 50 cm``), "" if none.
    signal : what the time strip plots: the predicate's non-constant side (``e_p``), or its margin.
    unit : the unit of ``trace`` and ``threshold`` ("" for none).
    trace_t, trace : (n,) times [s] and values of ``signal`` [unit] over the run (empty: no strip).
    threshold : the predicate's constant side [unit] (0 for a margin), NaN if none.
    """

    name: str
    formula: str
    passed: bool
    robustness: str
    time: float = float("nan")
    predicate: str = ""
    signal: str = ""
    unit: str = ""
    trace_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    trace: np.ndarray = field(default_factory=lambda: np.zeros(0))
    threshold: float = float("nan")


def _mark_text(value, limit: int = 200) -> str:
    return " ".join(str(value).split())[:limit] if isinstance(value, str | int | float) else ""


def _mark_float(value) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError, OverflowError):
        return float("nan")
    return x if math.isfinite(x) else float("nan")


def requirement_marks(metadata) -> list[RequirementMark]:
    """The :class:`RequirementMark` entries of a log's metadata (:data:`REQUIREMENT_MARKS_KEY`, a list
    of tables with the dataclass's fields); malformed entries (a hand-made log) are left out, and a
    trace that is not two equal-length finite-time arrays is dropped (no strip)."""
    rows = metadata.get(REQUIREMENT_MARKS_KEY) if isinstance(metadata, dict) else None
    if not isinstance(rows, list):
        return []
    out = []
    for row in rows[:MAX_REQUIREMENT_LINES]:
        if isinstance(row, RequirementMark):
            out.append(row)
            continue
        if not isinstance(row, dict) or not isinstance(row.get("name"), str):
            continue
        t, y = np.zeros(0), np.zeros(0)
        try:
            tt = np.asarray(row.get("trace_t", []), dtype=float).ravel()
            yy = np.asarray(row.get("trace", []), dtype=float).ravel()
            if 1 < len(tt) == len(yy) <= MAX_TRACE_POINTS and np.all(np.isfinite(tt)) and np.all(np.diff(tt) >= 0):
                t, y = tt, yy
        except (TypeError, ValueError, OverflowError):
            pass
        out.append(
            RequirementMark(
                name=_mark_text(row["name"], 60),
                formula=_mark_text(row.get("formula", "")),
                passed=row.get("passed") is True,
                robustness=_mark_text(row.get("robustness", "?"), 40),
                time=_mark_float(row.get("time")),
                predicate=_mark_text(row.get("predicate", "")),
                signal=_mark_text(row.get("signal", ""), 60),
                unit=_mark_text(row.get("unit", ""), 12),
                trace_t=t,
                trace=y,
                threshold=_mark_float(row.get("threshold")),
            )
        )
    return out


def wind_velocity(metadata) -> np.ndarray | None:
    """The run's steady wind (3,) [m/s] from its metadata (``realism.wind_velocity``), None for none,
    zero or malformed."""
    realism = metadata.get("realism") if isinstance(metadata, dict) else None
    value = realism.get("wind_velocity") if isinstance(realism, dict) else None
    try:
        w = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return None
    if w.shape != (3,) or not np.all(np.isfinite(w)) or not np.any(w) or np.max(np.abs(w)) > MAX_COORDINATE:
        return None
    return w


# ---- input checks ---------------------------------------------------------------------------------

_GL_LIMIT: list[tuple[int, int]] = []


def _offscreen_limit() -> tuple[int, int]:
    """(width, height) [px] of the largest off-screen buffer this OpenGL allows
    (GL_MAX_RENDERBUFFER_SIZE and GL_MAX_VIEWPORT_DIMS, queried once in a scratch context), capped at
    :data:`MAX_SIDE`. :class:`RenderError` naming the fix when no GL context starts."""
    if _GL_LIMIT:
        return _GL_LIMIT[0]
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ctx = mujoco.GLContext(MIN_SIDE, MIN_SIDE)
    except Exception as exc:  # no backend: the same message as a failing Renderer
        raise RenderError(f"{_gl_hint()} [{type(exc).__name__}: {_one_line(exc)}]") from None
    limit = (MAX_SIDE, MAX_SIDE)
    try:
        ctx.make_current()
        from OpenGL import GL

        rb = int(GL.glGetIntegerv(GL.GL_MAX_RENDERBUFFER_SIZE))
        vp = [int(v) for v in np.ravel(GL.glGetIntegerv(GL.GL_MAX_VIEWPORT_DIMS))]
        if rb > 0 and len(vp) == 2 and min(vp) > 0:
            limit = (min(MAX_SIDE, rb, vp[0]), min(MAX_SIDE, rb, vp[1]))
    except Exception:  # noqa: BLE001 - no PyOpenGL query: the Renderer itself will tell
        pass
    finally:
        ctx.free()
    _GL_LIMIT.append(limit)
    return limit


def check_size(width: int, height: int, option: str = "--size", gl: bool = False) -> tuple[int, int]:
    """Validate a frame size; returns (width, height). Raises :class:`RenderError`.

    Without ``gl`` only the static rules (even sides, :data:`MIN_SIDE` .. :data:`MAX_SIDE`); with
    ``gl`` also the largest off-screen buffer of this OpenGL (starts a scratch GL context once).
    """
    if width < MIN_SIDE or height < MIN_SIDE:
        raise RenderError(f"{option}: {width}x{height} is too small (at least {MIN_SIDE}x{MIN_SIDE})")
    if width > MAX_SIDE or height > MAX_SIDE:
        raise RenderError(
            f"{option}: {width}x{height} exceeds the largest off-screen buffer quadfl renders, "
            f"{MAX_SIDE}x{MAX_SIDE}; choose a smaller size such as 1920x1080"
        )
    if width % 2 or height % 2:
        raise RenderError(
            f"{option}: {width}x{height} has an odd side; H.264 yuv420p (browser-playable) needs even width and height"
        )
    if gl:
        limit = _offscreen_limit()
        if width > limit[0] or height > limit[1]:
            raise RenderError(
                f"{option}: {width}x{height} exceeds the largest off-screen buffer this OpenGL allows, "
                f"{limit[0]}x{limit[1]} (GL_MAX_RENDERBUFFER_SIZE); choose a smaller size"
            )
    return width, height


def parse_size(text: str, option: str = "--size") -> tuple[int, int]:
    """'WIDTHxHEIGHT' -> (width, height), validated with :func:`check_size` (static rules)."""
    m = re.fullmatch(r"\s*(\d{1,6})\s*[xX]\s*(\d{1,6})\s*", str(text))
    if not m:
        raise RenderError(f"{option}: expected WIDTHxHEIGHT such as 960x540, got {text!r}")
    return check_size(int(m.group(1)), int(m.group(2)), option)


def check_fps(fps: float, option: str = "--fps") -> float:
    """A frame rate in (0, :data:`MAX_FPS`] frames/s; :class:`RenderError` otherwise."""
    fps = float(fps)
    if not (0 < fps <= MAX_FPS) or not math.isfinite(fps):
        raise RenderError(f"{option}: frame rate must be in (0, {MAX_FPS:g}] frames/s, got {fps:g}")
    return fps


def check_frames(span: float, fps: float, what: str = "the run") -> int:
    """Frames of a video of ``span`` seconds at ``fps``: round(span fps), at least 1.

    Raises :class:`RenderError` when the span is not finite or the video would exceed
    :data:`MAX_FRAMES`; nothing is allocated before this check.
    """
    n = float(span) * float(fps)
    if not math.isfinite(n) or n > MAX_FRAMES + 0.5:
        raise RenderError(
            f"{what} spans {float(span):.6g} s: {n:.4g} frames at {float(fps):g} frames/s exceed the maximum video "
            f"length of {MAX_FRAMES} frames ({MAX_FRAMES / DEFAULT_FPS / 60:g} min at {DEFAULT_FPS:g} frames/s); "
            "lower --fps or render a shorter run"
        )
    return max(1, int(round(n)))


def check_video_path(path: str | Path, option: str = "--video") -> Path:
    """An ``.mp4`` path whose folder exists or can be created, and is writable."""
    path = Path(path)
    if path.is_dir():
        raise RenderError(f"{option}: {str(path)!r} is a directory")
    if path.suffix.lower() != ".mp4":
        raise RenderError(f"{option}: expected a file name ending in .mp4, got {str(path)!r}")
    parent = path.parent
    probe = parent
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise RenderError(f"{option}: cannot write {str(path)!r} ({str(probe)!r} is not a directory)")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise RenderError(f"{option}: cannot write {str(path)!r} (no write permission in {str(probe)!r})")
    if path.exists() and not os.access(path, os.W_OK):
        raise RenderError(f"{option}: cannot write {str(path)!r} (the file is read-only)")
    return path


def _gl_hint() -> str:
    backend = os.environ.get("MUJOCO_GL", "")
    try:
        from mujoco.rendering.classic import gl_context

        bound = str(getattr(gl_context, "_MUJOCO_GL", backend))
    except Exception:  # older layouts of the mujoco package
        bound = backend
    if bound != backend.lower().strip():
        return (
            f"cannot start an off-screen OpenGL context: mujoco was imported with MUJOCO_GL={bound!r} before "
            f"MUJOCO_GL={backend!r} was set; export MUJOCO_GL=egl before starting Python, or import quadfl before mujoco"
        )
    return (
        f"cannot start an off-screen OpenGL context (MUJOCO_GL={backend!r}); set MUJOCO_GL=egl and install "
        "Mesa's EGL (Debian: libegl1 libgl1-mesa-dri), or MUJOCO_GL=osmesa with libosmesa6, "
        "or skip videos (quadfl reproduce --no-video)"
    )


class FrameRenderer:
    """Off-screen RGB frames of one scene: :class:`mujoco.Renderer`'s RGB path (the same GL context,
    ``MjrContext`` and ``MjvScene``; ``update_scene``, ``scene``, ``render``, ``close``), and further
    views of the same scene drawn into rectangles of the frame before its one ``mjr_readPixels`` (the
    close-up insets: llvmpipe finishes the frame in readPixels, which a second renderer would pay again).

    Raises ``ValueError`` (a size beyond the model's off-screen buffer) like :class:`mujoco.Renderer`.
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int, max_geom: int):
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(
                f"image size {width}x{height} exceeds the model's off-screen framebuffer, "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}; specify a larger one in the "
                'model XML: <visual><global offwidth="..." offheight="..."/></visual>'
            )
        self.model, self.width, self.height = model, int(width), int(height)
        self._gl: mujoco.GLContext | None = None
        self._ctx: mujoco.MjrContext | None = None
        self.scene = mujoco.MjvScene(model, maxgeom=max_geom)
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._gl = mujoco.GLContext(self.width, self.height)
        self._gl.make_current()
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
        self._buffer = np.empty((self.height, self.width, 3), dtype=np.uint8)

    def update_scene(self, data: mujoco.MjData, camera: mujoco.MjvCamera, scene_option: mujoco.MjvOption) -> None:
        """The scene's geometry and camera from ``data`` (``mjv_updateScene``, every category)."""
        mujoco.mjv_updateScene(
            self.model, data, scene_option, None, camera, mujoco.mjtCatBit.mjCAT_ALL.value, self.scene
        )

    def render(
        self,
        views: Sequence[tuple[mujoco.MjvCamera, tuple[int, int, int, int]]] = (),
        data: mujoco.MjData | None = None,
        view_geoms: int | None = None,
    ) -> np.ndarray:
        """The frame (height, width, 3) uint8, top row first: the scene from its camera, then from each
        of ``views`` (camera, (left, bottom, width, height) [px] from the frame's bottom-left corner)
        into that rectangle (``data``: the poses those cameras look at), drawing the scene's first
        ``view_geoms`` geoms (default all)."""
        if self._ctx is None or self._gl is None:
            raise RuntimeError("render cannot be called after close")
        self._gl.make_current()
        mujoco.mjr_render(self._rect, self.scene, self._ctx)
        if views:
            assert data is not None
            ngeom = self.scene.ngeom
            self.scene.ngeom = ngeom if view_geoms is None else min(ngeom, int(view_geoms))
            try:
                for cam, (left, bottom, w, h) in views:
                    mujoco.mjv_updateCamera(self.model, data, cam, self.scene)
                    mujoco.mjr_render(mujoco.MjrRect(left, bottom, w, h), self.scene, self._ctx)
            finally:
                self.scene.ngeom = ngeom
        mujoco.mjr_readPixels(self._buffer, None, self._rect, self._ctx)
        return self._buffer[::-1].copy()  # OpenGL's rows run bottom up

    def close(self) -> None:
        if self._ctx is not None and self._gl is not None:
            self._gl.make_current()
            self._ctx.free()
        self._ctx = None
        if self._gl is not None:
            self._gl.free()
        self._gl = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


def _open_renderer(model: mujoco.MjModel, width: int, height: int, max_geom: int) -> FrameRenderer:
    import warnings

    try:
        with warnings.catch_warnings():  # glfw warns (no DISPLAY) before it fails; the error below says it all
            warnings.simplefilter("ignore")
            return FrameRenderer(model, width, height, max_geom)
    except ValueError as exc:  # size beyond the model's off-screen buffer: the whole reason, one line
        raise RenderError(_one_line(exc)) from None
    except Exception as exc:  # ImportError, RuntimeError, mujoco.FatalError, OSError, AttributeError...
        raise RenderError(f"{_gl_hint()} [{type(exc).__name__}: {_one_line(exc)}]") from None


def check_gl(size: tuple[int, int] | None = None) -> None:
    """Open and close a renderer at ``size`` (width, height; default the smallest) on a model whose
    off-screen buffer is that size, as every video model gets: :class:`RenderError` naming the fix when
    no GL backend starts or the size is beyond what this OpenGL allows. Run before any simulation."""
    width, height = size or (MIN_SIDE, MIN_SIDE)
    check_size(width, height, gl=True)
    model = mujoco.MjModel.from_xml_string(
        f'<mujoco><visual><global offwidth="{width}" offheight="{height}"/></visual><worldbody/></mujoco>'
    )
    r = _open_renderer(model, width, height, 100)
    r.close()


# ---- labels ---------------------------------------------------------------------------------------


def _md_text(value, limit: int = 24) -> str | None:
    """A metadata value as a short label part (None for absent or empty)."""
    if value is None or isinstance(value, dict | list):
        return None
    text = " ".join(str(value).split())[:limit]
    return text or None


def default_labels(logs: Sequence[SimLog]) -> list[str]:
    """One overlay label per log, by what differs between them (:func:`quadfl.viz.labels.run_labels`, the
    labels of the plots too): CG1 against CG2 reads "CG1" / "CG2", the paper's law against SE(3) on one
    vehicle reads by controller, a Crazyflie beside an X frame by vehicle; equal labels are numbered."""
    from quadfl.viz.labels import run_labels

    return run_labels(logs)


# ---- the scene model ------------------------------------------------------------------------------


def _log_vehicle(log: SimLog):
    """The simulated vehicle of a log (its metadata's ``plant_vehicle``, else ``vehicle``; the paper's)."""
    from quadfl.model.vehicle import vehicle_from_metadata

    md = log.metadata if isinstance(log.metadata, dict) else {}
    try:
        return vehicle_from_metadata(md.get("plant_vehicle") or md.get("vehicle"))
    except QuadflError as exc:
        raise RenderError(
            f"log of {_md_text(md.get('scenario'), 60) or '?'!r}: its vehicle cannot be drawn ({_one_line(exc)})"
        ) from None
    except Exception as exc:  # noqa: BLE001 - hostile metadata: KeyError, TypeError, ValueError, OverflowError...
        raise RenderError(
            f"log of {_md_text(md.get('scenario'), 60) or '?'!r}: its vehicle metadata is not usable "
            f"({type(exc).__name__}: {_one_line(exc)[:200]})"
        ) from None


def _vehicle_size(vehicle) -> float:
    """Largest horizontal rotor distance from the body origin [m] (the arm length), > 0."""
    p = vehicle.params
    try:
        size = (
            float(np.max(np.linalg.norm(p.rotor_positions[:, :2], axis=1)))
            if p.allocation_B is None
            else float(p.arm_length)
        )
    except Exception:  # noqa: BLE001
        size = PAPER_ARM
    return size if math.isfinite(size) and size > 0 else PAPER_ARM


def _rotor_limits(log: SimLog, vehicle) -> np.ndarray | None:
    """(4, 2) [lo, hi] rotor force limits [N] the run clipped to (metadata ``realism.rotor_limits``,
    else the vehicle's), or None; malformed values are ignored."""
    md = log.metadata if isinstance(log.metadata, dict) else {}
    given = md.get("realism")
    realism = given if isinstance(given, dict) else {}
    for value in (realism.get("rotor_limits"), getattr(vehicle.params, "rotor_limits", None)):
        if value is None:
            continue
        try:
            lim = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            continue
        if lim.shape == (2,):
            lim = np.tile(lim, (4, 1))
        if lim.shape == (4, 2) and not np.isnan(lim).any() and np.all(lim[:, 0] <= lim[:, 1]):
            return lim
    return None


@dataclass
class _Drawn:
    """One vehicle of the scene: where it is in the scene model, and how its forces are drawn."""

    body: int  # body id of its free body in the scene model
    qpos: int  # qpos address of its free joint
    sites: np.ndarray  # (4,) site ids of its actuators, in rotor order
    geoms: np.ndarray  # geom ids of its body
    nose: int  # its heading marker's geom id
    com_B: np.ndarray | None  # COM in the body frame [m] (None: at the origin)
    scale: float  # size / PAPER_ARM, clipped to [0.2, 5]: markers and camera distance
    arm: float  # its arm length [m] (largest horizontal rotor distance): the close-up's distance
    force_scale: float  # arrow length per newton [m/N]
    force_clip: float  # arrows are clipped at this length [m]
    limits: np.ndarray | None  # (4, 2) rotor limits [N] or None


def _scene_spec(width: int, height: int) -> mujoco.MjSpec:
    """The world of models/quadrotor.xml (floor, light, materials) without its vehicle, with an
    off-screen buffer of at least width x height."""
    spec = mujoco.MjSpec.from_file(str(model_path()))
    for element in [*spec.actuators, *spec.sensors, *spec.keys]:
        spec.delete(element)
    if spec.body("quad") is not None:
        spec.delete(spec.body("quad"))
    spec.visual.global_.offwidth = max(int(spec.visual.global_.offwidth), int(width))
    spec.visual.global_.offheight = max(int(spec.visual.global_.offheight), int(height))
    return spec


def _video_model(vehicles: Sequence, width: int, height: int) -> tuple[mujoco.MjModel, list[_Drawn]]:
    """The scene of a video: :func:`_scene_spec` with the free body of each vehicle (the paper's, a
    generated one, or an imported MJCF's) attached under the prefix ``v1/``, ``v2/``, ...; compiled with
    an off-screen buffer of the frame size. Two visual-only changes: no floor reflection (a mirror pass
    doubles the render cost with llvmpipe) and a brighter headlight (dark body on a dark floor).

    An imported MJCF's whole world is attached (once per file): its world geoms and static bodies
    (floor, obstacles) are drawn where the file puts them; for other vehicles only the free body
    (their world is the template's)."""
    spec = _scene_spec(width, height)
    prefixes = []
    worlds: set[tuple[str, str | None]] = set()
    try:
        for i, vehicle in enumerate(vehicles):
            child = vehicle.spec()
            body = child.body(vehicle.body)
            size = _vehicle_size(vehicle)
            if vehicle.kind == "mjcf":  # a heading marker along body +x, as generated vehicles have
                body.add_geom(
                    name=HEADING_GEOM,
                    type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                    contype=0,
                    conaffinity=0,
                    group=1,
                    mass=0.0,
                    density=0.0,
                    rgba=list(HEADING_RGBA),
                    fromto=[0.3 * size, 0.0, 0.15 * size, 1.2 * size, 0.0, 0.15 * size],
                    size=[0.06 * size, 0.0, 0.0],
                )
            prefix = f"v{i + 1}/"
            world = (str(vehicle.mjcf_path), vehicle.mjcf_sha256) if vehicle.kind == "mjcf" else None
            if world is not None and world not in worlds:
                # an imported MJCF brings its world: floor, obstacles (world geoms, static bodies), drawn
                # once per file; its keyframes (sized for its own model) and lights (the scene has one) are not
                worlds.add(world)
                for element in [*child.keys, *child.lights]:
                    child.delete(element)
                spec.attach(child, prefix=prefix, frame=spec.worldbody.add_frame())
            else:
                spec.worldbody.add_frame().attach_body(body, prefix, "")
            prefixes.append((prefix, vehicle, size))
        model = spec.compile()
    except QuadflError:
        raise
    except Exception as exc:  # noqa: BLE001 - MuJoCo compile errors of a hostile vehicle
        raise RenderError(f"cannot build the video scene: {_one_line(exc)[:300]}") from None
    model.mat_reflectance[:] = 0.0
    model.vis.headlight.ambient[:] = 0.35
    model.vis.headlight.diffuse[:] = 0.55
    drawn = []
    for i, (prefix, vehicle, size) in enumerate(prefixes):
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, prefix + vehicle.body)
        j = int(model.body_jntadr[b])
        sites = np.asarray(model.actuator_trnid[4 * i : 4 * i + 4, 0], dtype=int)
        p = vehicle.params
        drawn.append(
            _Drawn(
                body=b,
                qpos=int(model.jnt_qposadr[j]),
                sites=sites,
                geoms=np.nonzero(model.geom_bodyid == b)[0],
                nose=mujoco.mj_name2id(
                    model, mujoco.mjtObj.mjOBJ_GEOM, prefix + (HEADING_GEOM if vehicle.kind == "mjcf" else "nose")
                ),
                com_B=np.asarray(p.com, float) if np.any(p.com) else None,
                scale=float(np.clip(size / PAPER_ARM, 0.2, 5.0)),
                arm=size,
                force_scale=0.0,
                force_clip=0.0,
                limits=None,
            )
        )
    return model, drawn


def _world_plane_heights(model: mujoco.MjModel, floor: int) -> list[float]:
    """Heights [m] of the horizontal planes fixed to the world (an imported MJCF's floor), but ``floor``."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    static = model.body_weldid[model.geom_bodyid] == 0
    planes = np.nonzero((model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE) & static)[0]
    return [
        float(data.geom_xpos[g, 2])
        for g in planes
        if g != floor and abs(float(data.geom_xmat[g, 8])) > 0.999 and math.isfinite(float(data.geom_xpos[g, 2]))
    ]


def _force_scale(vehicle, limits: np.ndarray | None = None) -> tuple[float, float]:
    """(arrow length per newton [m/N], clip length [m]) of a vehicle: its hover force per rotor draws
    HOVER_ARROW_ARMS arm lengths whatever its size or rotor limits (a 28 g Crazyflie's 0.07 N and a
    hummingbird's 1.2 N under a 12.5 N limit alike), clipped at THRUST_MAX_LENGTH in the paper's
    proportion (7.5 arms); the paper's vehicle exactly THRUST_SCALE. ``limits`` do not change the
    scale (a generous limit would shrink the arrows out of sight); saturated rotors have their colour."""
    if vehicle.is_paper:
        return THRUST_SCALE, THRUST_MAX_LENGTH
    size = _vehicle_size(vehicle)
    try:
        hover = float(np.max(np.abs(vehicle.params.hover_forces)))
    except Exception:  # noqa: BLE001
        hover = float("nan")
    if not (math.isfinite(hover) and hover > 0):
        hover = 1.0
    return HOVER_ARROW_ARMS * size / hover, THRUST_MAX_LENGTH * size / PAPER_ARM


# ---- replay ---------------------------------------------------------------------------------------


def _nearest_index(t_log: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the logged sample nearest to each time in ``t`` (``t_log`` non-decreasing)."""
    i = np.clip(np.searchsorted(t_log, t), 1, max(1, len(t_log) - 1))
    if len(t_log) == 1:
        return np.zeros(len(t), dtype=int)
    left = t_log[i - 1]
    right = t_log[i]
    return np.where(np.abs(t - left) <= np.abs(right - t), i - 1, i)


def _simplify(points: np.ndarray, tol: float) -> np.ndarray:
    """Indices of a Ramer-Douglas-Peucker simplification of a polyline (n, 3) to deviation ``tol``."""
    n = len(points)
    if n <= 2:
        return np.arange(n)
    keep = np.zeros(n, dtype=bool)
    keep[[0, n - 1]] = True
    stack = [(0, n - 1)]
    while stack:
        a, b = stack.pop()
        if b <= a + 1:
            continue
        rel = points[a + 1 : b] - points[a]
        seg = points[b] - points[a]
        length = float(np.linalg.norm(seg))
        d = np.linalg.norm(np.cross(rel, seg / length), axis=1) if length > 1e-12 else np.linalg.norm(rel, axis=1)
        i = int(np.argmax(d))
        if d[i] > tol:
            m = a + 1 + i
            keep[m] = True
            stack += [(a, m), (m, b)]
    return np.nonzero(keep)[0]


def _drawable(a: np.ndarray) -> np.ndarray:
    """Rows of ``a`` (n, 3) [m] that can be drawn: finite and within :data:`MAX_COORDINATE`."""
    a = np.asarray(a, dtype=float)
    return np.all(np.isfinite(a), axis=-1) & np.all(np.abs(a) <= MAX_COORDINATE, axis=-1)


def _finite_rows(a: np.ndarray) -> np.ndarray:
    return a[_drawable(a)]


def _log_name(log: SimLog) -> str:
    md = log.metadata if isinstance(log.metadata, dict) else {}
    return _md_text(md.get("scenario"), 60) or "?"


def _check_log(log: SimLog) -> None:
    """A log the replay can use: samples, finite non-decreasing times (:class:`RenderError` otherwise)."""
    name = _log_name(log)
    t = np.asarray(log.t, dtype=float)
    if log.n == 0:
        raise RenderError(f"log of {name!r} has no samples to render")
    if t.ndim != 1:
        raise RenderError(f"log of {name!r}: its time 't' has shape {t.shape}, not (n,)")
    bad = ~np.isfinite(t)
    if bad.any():
        i = int(np.argmax(bad))
        raise RenderError(f"log of {name!r}: time t[{i}] = {t[i]} s is not finite; cannot place frames")
    back = np.diff(t) < 0
    if back.any():
        i = int(np.argmax(back))
        raise RenderError(f"log of {name!r}: time goes backwards at row {i + 1} ({t[i]:.6g} s -> {t[i + 1]:.6g} s)")
    good = _drawable(log.position) & np.all(np.isfinite(log.attitude), axis=1)
    if not good.any():
        raise RenderError(
            f"log of {name!r} has no sample with a finite position within {MAX_COORDINATE:g} m "
            "and a finite attitude to draw"
        )


def _time_span(logs: Sequence[SimLog]) -> tuple[float, float]:
    """(first, last) time [s] of the logs, checked with :func:`_check_log`."""
    for log in logs:
        _check_log(log)
    return min(float(log.t[0]) for log in logs), max(float(log.t[-1]) for log in logs)


def _waypoint_rows(value) -> list[list[float]]:
    """The (x, y, z) [m] of waypoint rows (t, x, y, z, ...) in log metadata; rows that are not at least
    four finite, drawable numbers are skipped (a flat list, strings, ragged rows: nothing to draw)."""
    if not isinstance(value, list):
        return []
    out = []
    for row in value[: 100 * MAX_WAYPOINT_MARKERS]:
        if not isinstance(row, list | tuple) or len(row) < 4:
            continue
        xyz = row[1:4]
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in xyz):
            continue
        p = [float(v) for v in xyz]
        if _drawable(np.array(p)):
            out.append(p)
    return out


class LogReplay:
    """Draws frames of one or several logs in one MuJoCo scene.

    Parameters
    ----------
    logs : the logs (one vehicle each); they must be non-empty, with finite non-decreasing times.
    width, height : frame size [px], even.
    camera : "chase" or "wide".
    labels : one label per vehicle for the overlay (default: :func:`default_labels`).
    shadows : render shadows (about 3x slower with llvmpipe).
    overlay : burn the text overlay into the frames (and the time strip of a requirement).
    requirements : the requirements evaluated on the run, shown in the overlay, a time strip of the
        deciding signal and a marker where the vehicle was when a failed one was decided; default: the
        first log's metadata (:func:`requirement_marks`).
    insets : draw a close-up of each of the first :data:`MAX_INSETS` vehicles into a corner of the
        frame while the main view shows it small (:data:`INSET_MIN_ARM_PX`).
    """

    @_quiet
    def __init__(
        self,
        logs: Sequence[SimLog],
        width: int,
        height: int,
        camera: str = "chase",
        *,
        labels: Sequence[str] | None = None,
        shadows: bool = False,
        overlay: bool = True,
        requirements: Sequence[RequirementMark] | None = None,
        insets: bool = True,
    ):
        if not logs:
            raise RenderError("nothing to render: no logs")
        if camera not in CAMERAS:
            raise RenderError(f"--camera: unknown camera {camera!r}; choose one of {', '.join(CAMERAS)}")
        check_size(width, height, gl=True)
        self.logs = list(logs)
        self.t0, self.t1 = _time_span(self.logs)
        if not math.isfinite(self.t1 - self.t0):  # frames are checked per frame rate in frame_times
            raise RenderError(f"the logs span {self.t0:.6g} s .. {self.t1:.6g} s: not a finite time span")
        self.width, self.height, self.camera_name = width, height, camera
        given = list(labels or [])
        defaults = default_labels(self.logs)
        self.labels = [str(given[i]) if i < len(given) else defaults[i] for i in range(len(self.logs))]
        cache: dict[str, object] = {}
        vehicles = []
        for log in self.logs:
            md = log.metadata if isinstance(log.metadata, dict) else {}
            try:
                key = json.dumps([md.get("plant_vehicle"), md.get("vehicle")], sort_keys=True, default=str)
            except (TypeError, ValueError):
                key = str(id(log))
            if key not in cache:
                cache[key] = _log_vehicle(log)
            vehicles.append(cache[key])
        self.vehicles = vehicles
        self.model, self.drawn = _video_model(vehicles, width, height)
        for log, vehicle, v in zip(self.logs, vehicles, self.drawn):
            v.limits = _rotor_limits(log, vehicle)
            v.force_scale, v.force_clip = _force_scale(vehicle, v.limits)
        self.body_id = self.drawn[0].body  # the first vehicle's free body
        self.site_ids = [int(s) for s in self.drawn[0].sites]
        self.vehicle_geoms = np.concatenate([v.geoms for v in self.drawn])
        self.vehicle_scale = max(v.scale for v in self.drawn)
        # per log: the last drawable row at or before each row (the vehicle holds its last good pose)
        self._good_row = []
        for log in self.logs:
            good = _drawable(log.position) & np.all(np.isfinite(log.attitude), axis=1)
            idx = np.where(good, np.arange(log.n), -1)
            last = np.maximum.accumulate(idx)
            last[last < 0] = int(np.argmax(good))
            self._good_row.append(last)
        if requirements is None:
            requirements = next(
                (requirement_marks(log.metadata) for log in self.logs if requirement_marks(log.metadata)), []
            )
        self.marks = list(requirements)[:MAX_REQUIREMENT_LINES]
        self.winds = [wind_velocity(log.metadata) for log in self.logs]
        self._violations = self._violation_points()
        self.insets = bool(insets)
        self._applied = [self._forces_applied(log) for log in self.logs]
        self._saturated = [self._saturation(log, v) for log, v in zip(self.logs, self.drawn)]
        # The floor is only for depth; lower it under the lowest point of the flight so that nothing
        # (sim1 starts at z = 0 and dips below) disappears under it. mj_kinematics leaves static world geoms
        # where MjData was first made, so the pose is also written in _pose.
        self._floor = floor = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        if floor >= 0:
            z_min = float(self._all_points()[:, 2].min())
            z_floor = min(float(self.model.geom_pos[floor, 2]), z_min - 0.3)
            # an imported world's own floor plane stays where it is: the template's goes a little below
            # it (two planes at one height flicker, each winning the depth test on alternate pixels)
            z_floor = min([z_floor, *(z - FLOOR_GAP for z in _world_plane_heights(self.model, floor))])
            self.model.geom_pos[floor, 2] = z_floor
        self.data = mujoco.MjData(self.model)
        self.option = mujoco.MjvOption()
        self.pert = mujoco.MjvPerturb()
        self._zfar0 = float(self.model.vis.map.zfar)
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._setup_camera()  # sets self.scale, used by the tolerances below
        tol = PATH_TOLERANCE * self.scale
        self._dashes = self._reference_dashes(tol)
        self._waypoints = self._waypoint_points()
        self._trails = []  # per vehicle: (times, points) of the simplified flown path
        for log in self.logs:
            grid = np.linspace(float(log.t[0]), float(log.t[-1]), PATH_SAMPLES + 1)
            pts = log.position[_nearest_index(log.t, grid)]
            ok = _drawable(pts)
            keep = _simplify(pts[ok], tol)
            self._trails.append((grid[ok][keep], pts[ok][keep]))
        n_extra = (
            len(self._dashes)
            + len(self._waypoints)
            + sum(len(p) for _, p in self._trails)
            + 14 * len(self.logs)
            + len(self._violations)
            + 16
        )
        max_geom = int(self.model.ngeom + n_extra)
        self.renderer = _open_renderer(self.model, width, height, max_geom)
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        md = self.logs[0].metadata if isinstance(self.logs[0].metadata, dict) else {}
        self._overlay = (
            _Overlay(
                width,
                height,
                self.labels,
                [a is not None for a in self._applied],
                marks=self.marks,
                effects=_plant_effects(md),
                wind=self.winds[0],
            )
            if overlay
            else None
        )
        strip_mark = next((m for m in self.marks if not m.passed and len(m.trace)), None) or next(
            (m for m in self.marks if len(m.trace)), None
        )
        self._strip = _Strip(width, height, strip_mark, self.t0, self.t1) if overlay and strip_mark else None
        self.close_geoms = 0  # scene geoms the close-ups draw (set per frame by update_scene)
        self._inset_cams = [mujoco.MjvCamera() for _ in self.drawn[:MAX_INSETS]]
        for cam in self._inset_cams:
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE

    # -- set-up ----------------------------------------------------------------------------------
    @staticmethod
    def _forces_applied(log: SimLog) -> np.ndarray | None:
        """The log's ``applied_forces`` (n, 4) [N] when it has them (rotor limits or lag), else None."""
        a = log.arrays.get("applied_forces")
        if a is None:
            return None
        a = np.asarray(a, dtype=float)
        return a if a.shape == (log.n, 4) else None

    @staticmethod
    def _saturation(log: SimLog, v: _Drawn) -> np.ndarray:
        """(n, 4) bool: rotor i's command was clipped in row k. From the rotor limits (a command outside
        [lo, hi]) where known, and-ed with the log's per-row ``saturated`` flag when it has one."""
        cmd = np.asarray(log.rotor_forces, dtype=float)
        sat = np.zeros(cmd.shape, dtype=bool)
        flag = log.arrays.get("saturated")
        flag = np.asarray(flag, dtype=bool) if flag is not None and np.shape(flag) == (log.n,) else None
        if v.limits is not None:
            sat = (cmd < v.limits[:, 0]) | (cmd > v.limits[:, 1])
            if flag is not None:
                sat &= flag[:, None]
        elif flag is not None:
            applied = LogReplay._forces_applied(log)
            if applied is not None:
                sat = flag[:, None] & (np.abs(applied - cmd) > 1e-9 * np.maximum(1.0, np.abs(cmd)))
        return sat

    def _reference_dashes(self, tol: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """(start, end) of the dashes of every distinct reference path (the paper draws it dashed)."""
        paths: list[np.ndarray] = []
        for log in self.logs:
            grid = np.linspace(float(log.t[0]), float(log.t[-1]), PATH_SAMPLES + 1)
            pts = _finite_rows(log.ref_position[_nearest_index(log.t, grid)])
            if len(pts) and not any(p.shape == pts.shape and np.allclose(p, pts) for p in paths):
                paths.append(pts)
        dashes: list[tuple[np.ndarray, np.ndarray]] = []
        for pts in paths:
            # drawable points are within MAX_COORDINATE: the arc length is finite and so is the count
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
            if not arc[-1] >= 1e-9 or not math.isfinite(arc[-1]):
                continue  # a constant reference: only the marker
            dash = max(DASH_LENGTH * self.scale, arc[-1] / (2 * MAX_DASHES))
            starts = np.arange(0.0, arc[-1], 2 * dash)[: MAX_DASHES + 1]
            a = np.stack([np.interp(starts, arc, pts[:, j]) for j in range(3)], axis=1)
            b = np.stack([np.interp(np.minimum(starts + dash, arc[-1]), arc, pts[:, j]) for j in range(3)], axis=1)
            dashes.extend(zip(a, b))
        return dashes

    def _violation_points(self) -> list[np.ndarray]:
        """Where the first vehicle was [m] at the deciding time of each failed requirement."""
        log, out = self.logs[0], []
        for mark in self.marks:
            if mark.passed or not math.isfinite(mark.time):
                continue
            k = int(self._good_row[0][int(_nearest_index(log.t, np.array([mark.time]))[0])])
            if _drawable(log.position[k]):
                out.append(np.asarray(log.position[k], dtype=float))
        return out

    def _waypoint_points(self) -> np.ndarray:
        """(k, 3) positions [m] of the distinct waypoints of every log's waypoint course;
        malformed metadata rows are not drawn, and at most :data:`MAX_WAYPOINT_MARKERS` are."""
        pts = []
        for log in self.logs:
            md = log.metadata if isinstance(log.metadata, dict) else {}
            ref = md.get("reference")
            pts.extend(_waypoint_rows(ref.get("waypoints") if isinstance(ref, dict) else None))
        if not pts:
            return np.zeros((0, 3))
        out = np.unique(np.round(np.asarray(pts, dtype=float), 9), axis=0)
        if len(out) > MAX_WAYPOINT_MARKERS:
            out = out[np.linspace(0, len(out) - 1, MAX_WAYPOINT_MARKERS).astype(int)]
        return out

    def _all_points(self) -> np.ndarray:
        pts = [_finite_rows(log.position) for log in self.logs] + [_finite_rows(log.ref_position) for log in self.logs]
        return np.vstack([p for p in pts if len(p)] or [np.zeros((1, 3))])

    def _set_zfar(self, distance: float, radius: float) -> None:
        """Far clipping plane (relative to the model extent) beyond everything in view."""
        extent = max(float(self.model.stat.extent), 1e-6)
        self.model.vis.map.zfar = max(self._zfar0, 4.0 * (distance + radius) / extent)

    def _setup_camera(self) -> None:
        fovy = math.radians(float(self.model.vis.global_.fovy))
        aspect = self.width / self.height
        if self.camera_name == "wide":
            pts = self._all_points()
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            centre = 0.5 * (lo + hi)
            radius = max(self.vehicle_scale, 0.5 * float(np.linalg.norm(hi - lo)))
            # Look across the main horizontal direction of the path (PCA of x, y), from its lower side.
            xy = pts[:, :2] - pts[:, :2].mean(axis=0)
            direction = np.array([1.0, 1.0])
            if len(xy) > 2 and np.ptp(xy, axis=0).max() > 1e-6:
                _, _, vt = np.linalg.svd(xy, full_matrices=False)
                direction = vt[0]
            heading = math.degrees(math.atan2(direction[1], direction[0]))
            half = min(fovy, 2 * math.atan(math.tan(fovy / 2) * aspect)) / 2
            self.cam.lookat[:] = centre
            self.cam.distance = 1.15 * radius / math.sin(half)
            self.cam.azimuth = heading + 90.0
            self.cam.elevation = -22.0
            self.scale = max(self.vehicle_scale, self.cam.distance / 8.0)
            self._set_zfar(self.cam.distance, radius)
        else:
            self.cam.distance = CHASE_DISTANCE * self.vehicle_scale
            self.cam.azimuth = 45.0
            self.cam.elevation = -22.0
            self.scale = self.vehicle_scale

    def frame_times(self, fps: float) -> np.ndarray:
        """Times of the frames [s]: t0 + k / fps, k = 0 .. round(span * fps) - 1 (at least one);
        :class:`RenderError` beyond :data:`MAX_FRAMES`, before the array is allocated."""
        n = check_frames(self.t1 - self.t0, fps, "the logs")
        return self.t0 + np.arange(n) / fps

    def chase_lookat(self, times: np.ndarray) -> np.ndarray:
        """Low-pass filtered mean vehicle position at ``times`` (n, 3) [m]; exact first-order filter."""
        pos = np.mean(
            [log.position[g[_nearest_index(log.t, times)]] for log, g in zip(self.logs, self._good_row)], axis=0
        )
        out = np.empty_like(pos)
        out[0] = pos[0]
        for k in range(1, len(times)):
            a = 1.0 - math.exp(-(times[k] - times[k - 1]) / CHASE_TIME_CONSTANT)
            out[k] = out[k - 1] + a * (pos[k] - out[k - 1])
        return out

    # -- per frame -------------------------------------------------------------------------------
    def _pose(self, t: float) -> list[int]:
        """Pose every vehicle at time t; returns the log row used per vehicle (its last drawable row at
        or before the nearest sample)."""
        rows = []
        d = self.data
        for log, v, good in zip(self.logs, self.drawn, self._good_row):
            k = int(good[int(_nearest_index(log.t, np.array([t]))[0])])
            p, a = log.position[k], log.attitude[k]
            # the log holds the COM; the free joint is at the body origin, p - R c
            d.qpos[v.qpos : v.qpos + 3] = p if v.com_B is None else p - rotation_matrix(a) @ v.com_B
            d.qpos[v.qpos + 3 : v.qpos + 7] = quat_from_euler(a)
            rows.append(k)
        mujoco.mj_kinematics(self.model, d)
        if self._floor >= 0:
            d.geom_xpos[self._floor] = self.model.geom_pos[self._floor]
        return rows

    @_quiet
    def update_scene(self, t: float, lookat: np.ndarray | None = None, extras: bool = True) -> list[int]:
        """Build the scene for time t (vehicles, and with ``extras`` the paths, markers, arrows)."""
        rows = self._pose(t)
        if lookat is not None and self.camera_name == "chase":
            self.cam.lookat[:] = lookat
            # Back off when a vehicle or its current reference point is far from the (lagging, or mean)
            # look-at point, so that all of them stay in view: the radius changes smoothly, and so does
            # the distance. At distance D >= (1.6 r + 0.6 s) / tan(fovy / 2) a point within r of the
            # look-at point is seen within atan(r / (D - r)) < fovy / 2 of the view axis.
            points = [self.data.xpos[v.body] for v in self.drawn]
            points += [log.ref_position[k] for log, k in zip(self.logs, rows) if _drawable(log.ref_position[k])]
            radius = max(float(np.linalg.norm(np.asarray(p) - lookat)) for p in points)
            half = math.radians(float(self.model.vis.global_.fovy)) / 2
            self.cam.distance = max(
                CHASE_DISTANCE * self.vehicle_scale, (1.6 * radius + 0.6 * self.vehicle_scale) / math.tan(half)
            )
            self._set_zfar(self.cam.distance, radius)
        r = self.renderer
        r.update_scene(self.data, camera=self.cam, scene_option=self.option)
        self.close_geoms = r.scene.ngeom
        if len(self.logs) > 1:
            self._tint(range(r.scene.ngeom))
        if extras:
            self._add_extras(t, rows)
        return rows

    def _tint(self, index: range) -> None:
        """Tint every vehicle's geoms (not its heading marker) with its trail colour."""
        scn = self.renderer.scene
        owner = {}
        for i, v in enumerate(self.drawn):
            for g in v.geoms:
                if g != v.nose:
                    owner[int(g)] = i
        for j in index:
            g = scn.geoms[j]
            which = owner.get(int(g.objid)) if g.objtype == mujoco.mjtObj.mjOBJ_GEOM else None
            if which is not None:
                colour = np.array(TRAIL_RGBA[which % len(TRAIL_RGBA)][:3])
                g.rgba[:3] = 0.45 * np.asarray(g.rgba[:3]) + 0.55 * colour

    def _geom(self, gtype: int, width: float, a: np.ndarray, b: np.ndarray, rgba, checked: bool = False) -> None:
        """A connector (line, arrow) from a to b [m]; ``checked``: both are known to be drawable
        (precomputed dashes and trails; saves the check, per segment per frame)."""
        scn = self.renderer.scene
        if scn.ngeom >= scn.maxgeom:
            return
        if not checked and not (_drawable(a) and _drawable(b)):
            return
        if float(np.sum((b - a) ** 2)) < 1e-14:
            return
        g = scn.geoms[scn.ngeom]
        mujoco.mjv_initGeom(
            g,
            mujoco.mjtGeom.mjGEOM_SPHERE,
            np.zeros(3),
            np.zeros(3),
            np.eye(3).ravel(),
            np.asarray(rgba, dtype=np.float32),
        )
        mujoco.mjv_connector(g, gtype, width, a, b)
        g.objtype, g.objid, g.segid = mujoco.mjtObj.mjOBJ_UNKNOWN, -1, -1
        g.emission = 0.6
        g.category = mujoco.mjtCatBit.mjCAT_DECOR
        scn.ngeom += 1

    def _sphere(self, centre: np.ndarray, radius: float, rgba) -> None:
        scn = self.renderer.scene
        if scn.ngeom >= scn.maxgeom or not _drawable(centre):
            return
        g = scn.geoms[scn.ngeom]
        mujoco.mjv_initGeom(
            g,
            mujoco.mjtGeom.mjGEOM_SPHERE,
            np.full(3, radius),
            np.asarray(centre, float),
            np.eye(3).ravel(),
            np.asarray(rgba, dtype=np.float32),
        )
        g.objtype, g.objid, g.segid = mujoco.mjtObj.mjOBJ_UNKNOWN, -1, -1
        g.emission = 0.6
        g.category = mujoco.mjtCatBit.mjCAT_DECOR
        scn.ngeom += 1

    def forces_at(self, i: int, k: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """(commanded (4,), applied (4,) or None, saturated (4,) bool) rotor forces [N] of vehicle i, row k."""
        applied = self._applied[i]
        return self.logs[i].rotor_forces[k], None if applied is None else applied[k], self._saturated[i][k]

    def _add_extras(self, t: float, rows: list[int]) -> None:
        """The reference, markers, trails, wind and rotor arrows, after the model's geoms. Those near the
        vehicles come first (rotor arrows, wind, reference point, the trail's last
        :data:`INSET_TRAIL_SEGMENTS` segments, the violation pins): the close-ups draw the scene up to
        them (:attr:`close_geoms`), not the long dashed reference and trail (each segment is a draw
        call, which llvmpipe pays for again in every view)."""
        line = mujoco.mjtGeom.mjGEOM_LINE
        s = self.scale
        # markers keep their size on screen when the chase camera backs off (a far reference point)
        zoom = (
            max(1.0, self.cam.distance / (CHASE_DISTANCE * self.vehicle_scale)) if self.camera_name == "chase" else 1.0
        )
        d = self.data
        older = []
        for i, (log, v, k) in enumerate(zip(self.logs, self.drawn, rows)):
            colour = TRAIL_RGBA[i % len(TRAIL_RGBA)]
            self._sphere(
                log.ref_position[k], 0.06 * min(s, v.scale) * zoom, REFERENCE_RGBA
            )  # not hiding a small vehicle
            times, pts = self._trails[i]
            pts = np.vstack([pts[times < log.t[k]], log.position[k][None]])
            first = max(0, len(pts) - 1 - INSET_TRAIL_SEGMENTS)
            for j in range(first, len(pts) - 1):  # drawable rows only (k is a drawable row too)
                self._geom(line, 3.0, pts[j], pts[j + 1], colour, checked=True)
            older.append((pts[: first + 1], colour))
            wind = self.winds[i]
            if wind is not None:  # downwind onto the vehicle, ending just outside its rotors
                speed = float(np.linalg.norm(wind))
                towards = wind / speed
                length = min(WIND_ARROW_ARMS * speed, WIND_ARROW_MAX_ARMS) * v.arm
                end = np.asarray(log.position[k], float) - 1.3 * v.arm * towards
                self._geom(mujoco.mjtGeom.mjGEOM_ARROW, 0.08 * v.arm, end - length * towards, end, WIND_RGBA)
            z_axis = d.xmat[v.body].reshape(3, 3)[:, 2]
            cmd, applied, sat = self.forces_at(i, k)
            shown = cmd if applied is None else applied
            for r, site in enumerate(v.sites):
                f = shown[r] if math.isfinite(shown[r]) else cmd[r]
                base = d.site_xpos[site].copy()
                if sat[r]:
                    if math.isfinite(f):
                        length = float(np.clip(f * v.force_scale, -v.force_clip, v.force_clip))
                        self._geom(
                            mujoco.mjtGeom.mjGEOM_ARROW, 0.025 * v.scale, base, base + length * z_axis, SATURATED_RGBA
                        )
                    if math.isfinite(cmd[r]):  # out to the commanded force it was clipped from
                        reach = float(np.clip(cmd[r] * v.force_scale, -v.force_clip, v.force_clip))
                        self._geom(line, 2.0, base, base + reach * z_axis, SATURATED_RGBA)
                    continue
                if not math.isfinite(f):
                    continue
                length = float(np.clip(f * v.force_scale, -v.force_clip, v.force_clip))
                rgba = THRUST_POSITIVE_RGBA if f >= 0 else THRUST_NEGATIVE_RGBA
                self._geom(mujoco.mjtGeom.mjGEOM_ARROW, 0.025 * v.scale, base, base + length * z_axis, rgba)
        floor_z = float(self.model.geom_pos[self._floor, 2]) if self._floor >= 0 else None
        for p in self._violations:  # a pin: a disc on the floor and a line up to where the vehicle was
            if floor_z is not None and p[2] > floor_z:
                foot = np.array([p[0], p[1], floor_z])
                self._geom(line, 3.0, foot, p, VIOLATION_RGBA, checked=True)
                disc = 0.15 * min(s, self.drawn[0].scale) * zoom  # radius [m]
                top = foot + np.array([0, 0, 0.01 * disc])
                self._geom(mujoco.mjtGeom.mjGEOM_CYLINDER, disc, foot, top, VIOLATION_RGBA)
            else:
                self._sphere(p, 0.05 * min(s, self.drawn[0].scale) * zoom, VIOLATION_RGBA)
        self.close_geoms = self.renderer.scene.ngeom
        for pts, colour in older:
            for j in range(len(pts) - 1):
                self._geom(line, 3.0, pts[j], pts[j + 1], colour, checked=True)
        for a, b in self._dashes:
            self._geom(line, 3.0, a, b, REFERENCE_RGBA, checked=True)
        for p in self._waypoints:
            self._sphere(p, WAYPOINT_RADIUS * s * zoom, WAYPOINT_RGBA)

    def inset_views(self, rows: Sequence[int]) -> list[tuple[int, tuple[int, int, int, int]]]:
        """(vehicle, (left, bottom, width, height) [px, from the frame's bottom-left]) of the close-ups
        this frame gets: each of the first :data:`MAX_INSETS` vehicles whose arm length spans fewer than
        :data:`INSET_MIN_ARM_PX` pixels in the main view, stacked up the right edge above the time strip."""
        if not self.insets:
            return []
        w, h = int(self.width * INSET_FRACTION), int(self.height * INSET_FRACTION)
        margin = max(2, self.height // 90)
        bottom = margin + (self._strip.height if self._strip is not None else 0)
        half = math.tan(math.radians(float(self.model.vis.global_.fovy)) / 2)
        eye = self._eye()
        out = []
        for i, (v, k) in enumerate(zip(self.drawn[:MAX_INSETS], rows)):
            depth = float(np.linalg.norm(np.asarray(self.logs[i].position[k], float) - eye))
            arm_px = v.arm / max(depth * half, 1e-9) * self.height / 2
            if arm_px >= INSET_MIN_ARM_PX or bottom + h > self.height - margin:
                continue
            out.append((i, (self.width - w - margin, bottom, w, h)))
            bottom += h + margin
        return out

    def _eye(self) -> np.ndarray:
        """Position [m] of the main camera (free camera: back from its look-at point along its azimuth
        and elevation)."""
        az, el = math.radians(float(self.cam.azimuth)), math.radians(float(self.cam.elevation))
        forward = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        return np.asarray(self.cam.lookat, float) - float(self.cam.distance) * forward

    def _inset_camera(self, i: int, k: int) -> mujoco.MjvCamera:
        """The close-up camera of vehicle i at row k: looking at it from the main camera's direction."""
        cam = self._inset_cams[i]
        cam.lookat[:] = self.logs[i].position[k]
        cam.distance = INSET_DISTANCE_ARMS * self.drawn[i].arm
        cam.azimuth = self.cam.azimuth
        cam.elevation = self.cam.elevation
        return cam

    @_quiet
    def render(self, t: float, lookat: np.ndarray | None = None) -> np.ndarray:
        """One finished frame (H, W, 3) uint8 at time t."""
        rows = self.update_scene(t, lookat)
        insets = self.inset_views(rows)
        frame = self.renderer.render(
            [(self._inset_camera(i, rows[i]), rect) for i, rect in insets], self.data, self.close_geoms
        )
        _paint_sky(frame)
        for i, (left, bottom, w, h) in insets:
            top = self.height - bottom - h
            _paint_sky(frame[top : top + h, left : left + w])
            _frame_box(frame, left, top, w, h, TRAIL_RGBA[i % len(TRAIL_RGBA)])
        if self._strip is not None:
            self._strip.draw(frame, t)
        if self._overlay is not None:
            md = self.logs[0].metadata if isinstance(self.logs[0].metadata, dict) else {}
            header = [
                f"t = {t:6.2f} s",
                f"{_md_text(md.get('engine'), 12) or '?'}, dt {_md_text(md.get('dt'), 12) or '?'} s",
                f"{self.camera_name} camera" + (", close-up right" if insets else ""),
            ]
            entries = []
            for i, (log, k) in enumerate(zip(self.logs, rows)):
                cmd, applied, sat = self.forces_at(i, k)
                entries.append(
                    _Entry(float(np.linalg.norm(log.position_error[k])), float(log.yaw_error[k]), cmd, applied, sat)
                )
            self._overlay.draw(frame, header, entries, t)
        return frame

    def frames(self, fps: float) -> Iterator[np.ndarray]:
        """All frames at ``fps``."""
        times = self.frame_times(fps)
        lookat = self.chase_lookat(times) if self.camera_name == "chase" else [None] * len(times)
        for t, la in zip(times, lookat):
            yield self.render(float(t), la)

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self) -> LogReplay:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class _Entry:
    """One vehicle's line of the overlay at one frame."""

    position_error: float  # |e_p| [m]
    yaw_error: float  # e_psi [rad]
    commanded: np.ndarray  # (4,) [N]
    applied: np.ndarray | None  # (4,) [N], None when the log has no applied forces
    saturated: np.ndarray  # (4,) bool


def _force_text(v: float) -> str:
    """A rotor force with 3 significant digits in a fixed width (0.0687 N and 520 N alike)."""
    return f"{float(v):+9.3g}"


def _font(size: int):
    """DejaVu Sans Mono from matplotlib at ``size`` px (PIL's built-in font without matplotlib)."""
    from PIL import ImageFont

    try:
        import matplotlib

        font_path = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSansMono.ttf"
        return ImageFont.truetype(str(font_path), size)
    except Exception:  # noqa: BLE001 - no matplotlib font: PIL's built-in one
        return ImageFont.load_default()


def _plant_effects(md) -> str:
    """The plant's effects in words (:func:`quadfl.sim.metrics.plant_effects_text`), "" when none or
    when a hand-made log's metadata cannot be read."""
    from quadfl.sim.metrics import plant_effects_text

    try:
        return plant_effects_text(md) if isinstance(md, dict) else ""
    except Exception:  # noqa: BLE001 - hostile metadata: TypeError, ValueError, AttributeError
        return ""


def _rgb(rgba) -> tuple[int, int, int]:
    return (int(255 * rgba[0]), int(255 * rgba[1]), int(255 * rgba[2]))


def _paint_sky(view: np.ndarray) -> None:
    """Paint :data:`SKY_RGB` over the background (exactly black: nothing drawn; every lit geom has the
    headlight's ambient) of a view's top rows, down to the first row without any (in place)."""
    sky = np.array(SKY_RGB, dtype=np.uint8)
    for row in view:
        background = ~row.any(axis=-1)
        if not background.any():
            break
        row[background] = sky


def _frame_box(frame: np.ndarray, x: int, y: int, w: int, h: int, rgba, width: int = 2) -> None:
    """A ``width`` px border in ``rgba``'s colour around the rectangle (x, y, w, h) [px, top-left origin]."""
    colour = np.array(_rgb(rgba), dtype=np.uint8)
    x0, y0, x1, y1 = max(0, x), max(0, y), min(frame.shape[1], x + w), min(frame.shape[0], y + h)
    frame[y0 : y0 + width, x0:x1] = colour
    frame[max(y0, y1 - width) : y1, x0:x1] = colour
    frame[y0:y1, x0 : x0 + width] = colour
    frame[y0:y1, max(x0, x1 - width) : x1] = colour


SEPARATOR = "  |  "
"""Between the fields of an overlay line: they never run together, whatever a label's length."""

_Segment = tuple[str, tuple[int, int, int]]


class _Overlay:
    """Text burned into the top-left corner of each frame (PIL, DejaVu Sans Mono from matplotlib).

    Lines: the header (time, engine and step, camera); the plant's effects and the wind, where the run
    has them; per vehicle its label, |e_p| and e_psi (separated by :data:`SEPARATOR`), the commanded
    rotor forces and, with applied forces in the log (rotor limits or lag), the applied ones; per
    requirement its verdict, name and formula as written, then its robustness and what decides it (the
    signal and the time). A saturated rotor's numbers are drawn in :data:`SATURATED_TEXT_RGB` followed
    by ``!``. Each piece of text is placed by its measured width, so nothing overlaps; the box grows to
    the widest line drawn so far (within the frame).
    """

    GREY = (220, 220, 220)
    WHITE = (255, 255, 255)

    def __init__(
        self,
        width: int,
        height: int,
        labels: Sequence[str],
        has_applied: Sequence[bool],
        *,
        marks: Sequence[RequirementMark] = (),
        effects: str = "",
        wind: np.ndarray | None = None,
    ):
        self.size = max(9, round(height / 36))
        self.font = _font(self.size)
        self.width = width
        self.labels = [_md_text(label, 40) or "run" for label in labels]
        self.has_applied = list(has_applied)
        self.marks = list(marks)
        self.fixed: list[list[_Segment]] = []  # the lines that do not change from frame to frame
        if effects or wind is not None:
            line: list[_Segment] = []
            if effects:
                line.append((f"plant: {effects}", self.GREY))
            if wind is not None:
                if line:
                    line.append((SEPARATOR, self.GREY))
                line.append((f"wind ({wind[0]:+.3g}, {wind[1]:+.3g}, {wind[2]:+.3g}) m/s (arrow)", _rgb(WIND_RGBA)))
            self.fixed.append(line)
        self.requirement_lines: list[list[_Segment]] = []
        for m in self.marks:
            verdict = ("PASS", PASS_TEXT_RGB) if m.passed else ("FAIL", FAIL_TEXT_RGB)
            self.requirement_lines.append([verdict, (f" requirement {m.name}: {m.formula}", self.WHITE)])
            decided = f"robustness {m.robustness}"
            if m.predicate and math.isfinite(m.time):
                decided += f"{SEPARATOR}{'worst' if not m.passed else 'closest'} at t = {m.time:.3f} s on {m.predicate}"
            self.requirement_lines.append([("  " + decided, verdict[1])])
        self.line = int(self.size * 1.3)
        self.pad = max(3, self.size // 3)
        n_lines = 1 + len(self.fixed) + sum(3 if a else 2 for a in self.has_applied) + len(self.requirement_lines)
        self.box_h = min(height, self.pad * 2 + self.line * n_lines)
        self.box_w = 0

    def _length(self, text: str) -> float:
        return float(self.font.getlength(text))

    def _forces(self, name: str, forces: np.ndarray, sat: np.ndarray) -> list[_Segment]:
        line: list[_Segment] = [(f"  {name}", self.GREY)]
        for f, s in zip(forces, sat):
            line.append((_force_text(f) + ("!" if s else " "), SATURATED_TEXT_RGB if s else self.GREY))
        line.append((" N", self.GREY))
        return line

    def lines(self, header: str | Sequence[str], entries: Sequence[_Entry]) -> list[list[_Segment]]:
        """The overlay's lines for one frame, each a list of (text, colour) pieces drawn side by side."""
        head = header if isinstance(header, str) else SEPARATOR.join(header)
        out: list[list[_Segment]] = [[(head, self.WHITE)], *self.fixed]
        no_sat = np.zeros(4, dtype=bool)
        for i, e in enumerate(entries):
            colour = _rgb(TRAIL_RGBA[i % len(TRAIL_RGBA)])
            label = self.labels[i] if i < len(self.labels) else f"run {i + 1}"
            out.append(
                [
                    (label, colour),
                    (f"{SEPARATOR}|e_p| {e.position_error:.3g} m{SEPARATOR}e_psi {e.yaw_error:+.3g} rad", colour),
                ]
            )
            if i < len(self.has_applied) and self.has_applied[i] and e.applied is not None:
                out.append(self._forces("cmd", e.commanded, no_sat))
                out.append(self._forces("app", e.applied, e.saturated))
            else:
                out.append(self._forces("f  ", e.commanded, e.saturated))
        out.extend(self.requirement_lines)
        return out

    def draw(self, frame: np.ndarray, header: str | Sequence[str], entries: Sequence[_Entry], t: float = 0.0) -> None:
        """Burn the header, the fixed lines, one block per vehicle and the requirements into the top-left
        corner of ``frame`` (in place)."""
        from PIL import Image, ImageDraw

        lines = self.lines(header, entries)
        widest = max(sum(self._length(text) for text, _ in line) for line in lines)
        self.box_w = min(frame.shape[1], max(self.box_w, int(math.ceil(widest)) + 2 * self.pad))
        h, w = min(self.box_h, frame.shape[0]), self.box_w
        region = frame[:h, :w]
        region[:] = (region.astype(np.uint16) * 2 // 7).astype(np.uint8)  # darken for contrast
        img = Image.fromarray(region)
        draw = ImageDraw.Draw(img)
        y = self.pad
        for line in lines:
            x = float(self.pad)
            for text, colour in line:
                draw.text((x, y), text, font=self.font, fill=colour)
                x += self._length(text)
            y += self.line
        region[:] = np.asarray(img)


class _Strip:
    """A time strip along the bottom of the frame: the signal that decides a requirement over the run
    (white), its threshold (dashed, in the verdict's colour), a marker at the deciding time (the worst
    violation of a failed requirement) and a cursor at the frame's time with the signal's value there.

    The static part (trace, threshold, marker, labels) is drawn once; a frame darkens the strip, pastes
    it and draws the cursor and the value.
    """

    def __init__(self, width: int, height: int, mark: RequirementMark, t0: float, t1: float):
        from PIL import Image, ImageDraw

        self.mark = mark
        self.width = width
        self.height = max(24, int(height * STRIP_FRACTION)) // 2 * 2
        self.size = max(8, round(height / 42))
        self.font = _font(self.size)
        self.t0, self.t1 = float(t0), float(max(t1, t0 + 1e-9))
        self.left = max(4, width // 60)
        self.right = width - max(4, width // 60)
        self.top, self.bottom = self.size + 6, self.height - 4
        colour = PASS_TEXT_RGB if mark.passed else FAIL_TEXT_RGB
        self.colour = colour
        t, y = mark.trace_t, mark.trace
        finite = np.isfinite(y)
        values = np.concatenate([y[finite], [mark.threshold] if math.isfinite(mark.threshold) else []])
        lo, hi = (float(values.min()), float(values.max())) if len(values) else (0.0, 1.0)
        if hi - lo < 1e-12 * max(1.0, abs(hi)):
            lo, hi = lo - 1.0, hi + 1.0
        pad = 0.08 * (hi - lo)
        self.lo, self.hi = lo - pad, hi + pad
        layer = Image.new("RGBA", (width, self.height), (0, 0, 0, 0))
        draw = ImageDraw.Draw(layer)
        unit = f" [{mark.unit}]" if mark.unit else ""
        draw.text(
            (self.left, 2),
            f"{mark.signal}{unit} over the run{SEPARATOR}requirement {mark.name}",
            font=self.font,
            fill=(*colour, 255),
        )
        if math.isfinite(mark.threshold):
            yy = self._y(mark.threshold)
            for dash in range(self.left, self.right, 12):
                draw.line([(dash, yy), (min(dash + 6, self.right), yy)], fill=(*colour, 255), width=1)
        px = [(self._x(a), self._y(b)) for a, b in zip(t[finite], y[finite])]
        if len(px) > 1:
            draw.line(px, fill=(255, 255, 255, 255), width=max(1, height // 300))
        if math.isfinite(mark.time):
            x = self._x(mark.time)
            draw.line([(x, self.top), (x, self.bottom)], fill=(*colour, 255), width=2)
            s = max(4, self.size // 2)
            draw.polygon([(x - s, self.top - s), (x + s, self.top - s), (x, self.top)], fill=(*colour, 255))
        rgba = np.asarray(layer)
        self._mask = rgba[..., 3] > 0
        self._rgb = rgba[..., :3]

    def _x(self, t: float) -> float:
        return self.left + (float(t) - self.t0) / (self.t1 - self.t0) * (self.right - self.left)

    def _y(self, v: float) -> float:
        return self.bottom - (float(v) - self.lo) / (self.hi - self.lo) * (self.bottom - self.top)

    def value_at(self, t: float) -> float:
        """The plotted signal at time t [unit] (nearest sample)."""
        k = int(_nearest_index(self.mark.trace_t, np.array([t]))[0])
        return float(self.mark.trace[k])

    def draw(self, frame: np.ndarray, t: float) -> None:
        from PIL import Image, ImageDraw

        region = frame[frame.shape[0] - self.height :, :]
        region[:] = (region.astype(np.uint16) * 2 // 7).astype(np.uint8)
        region[self._mask] = self._rgb[self._mask]
        x = int(round(min(max(self._x(t), self.left), self.right)))
        region[self.top : self.bottom, max(0, x - 1) : x + 1] = 255
        value = self.value_at(t)
        text = f"{self.mark.signal} = {value:.4g}{' ' + self.mark.unit if self.mark.unit else ''}  t = {t:.2f} s"
        font = self.font
        w = int(font.getlength(text)) + 4
        x0 = min(max(0, x + 6), self.width - w)
        box = region[self.bottom - self.size - 4 : self.bottom, x0 : x0 + w]
        img = Image.fromarray(box)
        ImageDraw.Draw(img).text((2, 0), text, font=font, fill=(255, 255, 255))
        box[:] = np.asarray(img)


# ---- the video path -------------------------------------------------------------------------------


def _set_ffmpeg() -> None:
    import imageio_ffmpeg
    import mediapy

    mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())


def render_video(
    logs: SimLog | Sequence[SimLog],
    path: str | Path,
    *,
    camera: str = "chase",
    fps: float = DEFAULT_FPS,
    size: tuple[int, int] = DEFAULT_SIZE,
    labels: Sequence[str] | None = None,
    shadows: bool = False,
    progress: bool = False,
    requirements: Sequence[RequirementMark] | None = None,
) -> VideoResult:
    """Render ``logs`` (one or several vehicles) to an H.264 yuv420p MP4 at ``path``.

    Frames are sampled at ``fps`` from the logs: round(span * fps) frames for a span of
    t_end - t_start seconds, at most :data:`MAX_FRAMES` (checked before anything is built). Writes to
    a temporary ``.part.mp4`` beside ``path`` and renames it, so an interrupted run leaves no truncated
    video under the final name. Every refusal is a one-line :class:`RenderError`.

    ``requirements``: the requirements evaluated on the run, for the overlay, the time strip and the
    marker of the failing time (default: the logs' metadata, :func:`requirement_marks`).
    """
    import mediapy

    if isinstance(logs, SimLog):
        logs = [logs]
    logs = list(logs)
    path = check_video_path(path)
    fps = check_fps(fps)
    width, height = check_size(*size, gl=True)
    if not logs:
        raise RenderError("nothing to render: no logs")
    with np.errstate(all="ignore"):
        t0, t1 = _time_span(logs)
        check_frames(t1 - t0, fps, "the logs" if len(logs) > 1 else f"the log of {_log_name(logs[0])!r}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RenderError(f"--video: cannot create {str(path.parent)!r}: {exc.strerror or exc}") from None
    _set_ffmpeg()
    tmp = path.with_name(path.stem + ".part.mp4")
    t_start = time.perf_counter()
    with LogReplay(logs, width, height, camera, labels=labels, shadows=shadows, requirements=requirements) as replay:
        times = replay.frame_times(fps)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(times), desc=path.name, unit="frame", leave=False)
        try:
            writer = mediapy.VideoWriter(
                tmp,
                shape=(height, width),
                fps=fps,
                codec="h264",
                crf=23,
                encoded_format="yuv420p",
                ffmpeg_args=["-preset", "superfast", "-movflags", "+faststart"],
            )
            with writer:
                for frame in replay.frames(fps):
                    writer.add_image(frame)
                    if bar is not None:
                        bar.update(1)
            os.replace(tmp, path)
        except (OSError, RuntimeError) as exc:
            tmp.unlink(missing_ok=True)
            raise RenderError(
                f"cannot write video {str(path)!r}: {getattr(exc, 'strerror', None) or _one_line(exc)}"
            ) from None
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        finally:
            if bar is not None:
                bar.close()
    return VideoResult(
        path=path, frames=len(times), size=(width, height), fps=fps, seconds=time.perf_counter() - t_start
    )
