"""Videos of recorded trials: the cart, the goals, the path so far and what the Follower believes.

`render_run(run_dir)` re-simulates trials of a finished run folder exactly (`replay_trial`) and
writes one MP4 per trial, ``<follower>_trial<NNNN>_<camera>.mp4``. On screen:

* the cart with both handles; the Follower's grip is painted in the colour of the situation
  the Follower has selected, so a recognised switch shows as a change of colour;
* the goals: the Leader's current goal opaque, the others faded, and a ring in the situation's
  colour round the goal the Follower is heading for;
* the path so far, drawn in the 3D scene as a trail of segments coloured by the situation the
  Follower had selected on each step (`SITUATION_COLORS`, a fixed palette; grey: none);
* a text panel (top right): follower, trial, phase, time, the Leader's goal, the Follower's
  situation and goal, P(situation) as bars, and the outcome on the last frames.

Design choices:

* One frame per control step (0.1 s), not per physics substep: `replay_trial` calls back once
  per decision, and at about 1.5 px of cart motion per frame (top-down, 640x480) the picture
  is already smooth. The default frame rate is real time, ``1 / control_timestep`` = 10 fps; a
  larger `fps` plays the trial faster. `every=k` renders every k-th step only (the trail still
  gets every step; real time is then 10 / k fps). The last frame is held for `hold` seconds
  (default 1 s), so a trial of n steps gives ``len(frame_steps(n, every)) + round(hold * fps)``
  frames, ``n + 1 + round(hold * fps)`` with every=1.
* The trail is a polyline simplified to within 1 cm of the recorded path (`Trail`) and drawn
  as flat boxes: on software GL every geom costs render time (a capsule about 3 boxes), and a
  160-step path needs only a dozen or so boxes.
* One `mujoco.Renderer` per process and model, reused for every trial (dm_control's own
  renderer is never opened: mixing the two broke EGL). Shadows and reflections are off: on
  software GL (Mesa llvmpipe) they cost about 3x the rendering time, and the top-down view
  reads as well without them.
* Frames are encoded by `mediapy.write_video` (H.264, yuv420p, so width and height must be
  even) with imageio-ffmpeg's bundled ffmpeg, in a background thread fed through a short
  queue, so encoding overlaps rendering. Each video is written to a hidden ``.partial`` name and
  renamed into place once ffmpeg has finished: a failure never leaves an empty or partial
  ``.mp4``.
* The text panel is drawn into the numpy frame with Pillow (already installed as a dependency
  of matplotlib), one small alpha mask per distinct string, cached.
* If the OpenGL backend cannot start, `RenderingUnavailable` says what to install.

`MUJOCO_GL` is set (to ``egl``) only when it is unset and there is no display, before MuJoCo
is first imported here; a user's or a GPU machine's setting is never overridden.
"""

from __future__ import annotations

import dataclasses
import math
import os
import queue
import statistics
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ssrl._mujoco_gl import default_headless_backend

if TYPE_CHECKING:
    from ssrl.bench import BenchRow
    from ssrl.experiments.replay import Replay, RunData, StepView

# Before MuJoCo is first imported (by this module or anything after it): EGL when MUJOCO_GL is
# unset and there is no display. MuJoCo reads MUJOCO_GL once, when it is imported.
_MUJOCO_IMPORTED_EARLY = "mujoco" in sys.modules
_GL_CHOSEN_HERE = "MUJOCO_GL" not in os.environ
default_headless_backend()
_GL_CHOSEN_HERE = _GL_CHOSEN_HERE and "MUJOCO_GL" in os.environ

CAMERAS = ("top_down", "overview", "chase")
MAX_WIDTH, MAX_HEIGHT = 1280, 720  # models/truck.xml <visual><global offwidth/offheight>

#: Colour of situation j is SITUATION_COLORS[j % len]; "no situation" (-1) is NO_SITUATION.
SITUATION_COLORS: tuple[tuple[float, float, float], ...] = (
    (0.12, 0.47, 0.85),  # blue
    (0.90, 0.17, 0.15),  # red
    (0.05, 0.65, 0.60),  # teal
    (1.00, 0.50, 0.00),  # orange
    (0.85, 0.30, 0.75),  # magenta
    (0.55, 0.35, 0.20),  # brown
    (0.45, 0.75, 0.10),  # lime
    (0.10, 0.15, 0.45),  # navy
    (0.65, 0.65, 0.10),  # olive
)
NO_SITUATION = (0.55, 0.55, 0.55)

# The model's lights sum to about 1.5x on a surface facing them, so colours painted into the
# scene are scaled by this to look like the panel's (unlit) palette swatches.
_SCENE_GAIN = 0.68

_TRAIL_Z = 0.03  # m above the ground: over the goal discs (0.01 thick)
_TRAIL_WIDTH = 0.07  # m, half-width of the trail's flat boxes
_TRAIL_TOLERANCE = 0.01  # m: the drawn polyline stays this close to every recorded point
_TRAIL_MAX_RUN = 40  # recorded points at most per drawn segment
_RING_SEGMENTS = 24
_RING_WIDTH = 0.035  # m, half-width
_RING_RADIUS = 1.12  # m, just outside the goal disc (GOAL_RADIUS = 1 m)
_HAND_RADIUS = 0.07  # m: the Follower's hand, enlarged so its colour reads from afar
_LEADER_GOAL_ALPHA = (0.85, 1.0)  # (disc, pole) of the Leader's current goal
_OTHER_GOAL_ALPHA = (0.22, 0.35)


class RenderingUnavailable(RuntimeError):
    """The off-screen OpenGL backend could not start (no EGL, no OSMesa, no display)."""


def situation_color(situation: int) -> tuple[float, float, float]:
    """The fixed palette colour of a situation index (grey for -1, none selected)."""
    if situation < 0:
        return NO_SITUATION
    return SITUATION_COLORS[situation % len(SITUATION_COLORS)]


# -- OpenGL backend --------------------------------------------------------------------------


def _unavailable(err: BaseException) -> RenderingUnavailable:
    backend = os.environ.get("MUJOCO_GL", "<unset>")
    late = ""
    if _MUJOCO_IMPORTED_EARLY and _GL_CHOSEN_HERE:
        late = (
            " MuJoCo was imported before MUJOCO_GL was set, so it kept its own choice: set "
            "MUJOCO_GL=egl (or osmesa) in the environment, or import ssrl.video first."
        )
    return RenderingUnavailable(
        f"off-screen rendering is unavailable (MUJOCO_GL={backend}): "
        f"{type(err).__name__}: {err}\n"
        "On Debian/Ubuntu install Mesa's EGL: "
        "apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri "
        "(then MUJOCO_GL=egl, the default here without a display); "
        "or use software OSMesa instead: apt-get install -y libosmesa6 and set MUJOCO_GL=osmesa. "
        "MUJOCO_GL must be set before MuJoCo is first imported." + late
    )


def _import_mujoco():
    """Imports MuJoCo after choosing a headless backend; an invalid backend is a clear error."""
    try:
        import mujoco
    except (ImportError, RuntimeError) as e:  # e.g. MUJOCO_GL=nonsense
        raise _unavailable(e) from e
    return mujoco


def _import_replay():
    """Imports the replay layer and the task; dm_control opens its OpenGL backend on import."""
    _import_mujoco()
    try:
        from ssrl.experiments import replay
        from tasks import truck  # noqa: F401  (imports dm_control)
    except (ImportError, RuntimeError) as e:
        if any(k in str(e) for k in ("EGL", "OpenGL", "OSMesa", "GLFW", "MUJOCO_GL", "PYOPENGL")):
            raise _unavailable(e) from e
        raise
    return replay


def _open_renderer(model, width: int, height: int):
    mujoco = _import_mujoco()
    try:
        return mujoco.Renderer(model, height, width)
    except ValueError:
        raise
    except Exception as e:  # every backend failure gets the clear message
        raise _unavailable(e) from e


# -- argument checks -------------------------------------------------------------------------


def check_size(width: int, height: int) -> None:
    """Width and height: positive even integers within the model's off-screen buffer."""
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer):
            raise ValueError(f"{name} must be an integer number of pixels, got {v!r}")
        if v <= 0:
            raise ValueError(f"{name} must be > 0 pixels, got {v}")
    if width > MAX_WIDTH or height > MAX_HEIGHT:
        raise ValueError(
            f"{width}x{height} is larger than the model's off-screen buffer "
            f"{MAX_WIDTH}x{MAX_HEIGHT} (models/truck.xml <visual><global offwidth/offheight>); "
            "choose at most that size"
        )
    for name, v in (("width", width), ("height", height)):
        if v % 2:
            raise ValueError(f"{name} must be even for H.264 (yuv420p) video, got {v}")


def check_fps(fps: float | None) -> None:
    if fps is None:
        return
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not math.isfinite(fps):
        raise ValueError(f"fps must be a finite number > 0, got {fps!r}")
    if fps <= 0:
        raise ValueError(f"fps must be > 0, got {fps!r}")


def check_camera(camera: str) -> None:
    if camera not in CAMERAS:
        raise ValueError(f"unknown camera {camera!r}; choose from {', '.join(CAMERAS)}")


# -- text overlay ----------------------------------------------------------------------------


class _Text:
    """Alpha masks of strings at one font size, rendered once per distinct string."""

    def __init__(self, size: int) -> None:
        from PIL import ImageFont

        try:
            self.font = ImageFont.load_default(size=size)
        except (TypeError, OSError, ImportError):  # old Pillow or no FreeType: bitmap font
            self.font = ImageFont.load_default()
        ascent, descent = self.font.getmetrics()
        self.height = ascent + descent
        self._cache: dict[str, np.ndarray] = {}

    def mask(self, text: str) -> np.ndarray:
        m = self._cache.get(text)
        if m is None:
            from PIL import Image, ImageDraw

            w = max(1, math.ceil(self.font.getlength(text)))
            img = Image.new("L", (w, self.height), 0)
            ImageDraw.Draw(img).text((0, 0), text, fill=255, font=self.font)
            m = np.asarray(img, dtype=np.float32) / 255.0
            if len(self._cache) > 4096:
                self._cache.clear()
            self._cache[text] = m
        return m


def _blit(frame: np.ndarray, mask: np.ndarray, x: int, y: int, rgb, box=None) -> int:
    """Blends a text mask of colour `rgb` (0..255) at (x, y), clipped; returns its width."""
    x1, y1 = frame.shape[1], frame.shape[0]
    if box is not None:
        x1, y1 = min(x1, box[2]), min(y1, box[3])
    h = min(mask.shape[0], y1 - y)
    w = min(mask.shape[1], x1 - x)
    if h > 0 and w > 0:
        region = frame[y : y + h, x : x + w].astype(np.float32)
        a = mask[:h, :w, None]
        region += (np.asarray(rgb, np.float32) - region) * a
        frame[y : y + h, x : x + w] = region.astype(np.uint8)
    return mask.shape[1]


def _scene_rgba(situation: int) -> np.ndarray:
    r, g, b = situation_color(situation)
    return np.array((r * _SCENE_GAIN, g * _SCENE_GAIN, b * _SCENE_GAIN, 1.0), np.float32)


def _rgb255(c: Sequence[float]) -> tuple[int, int, int]:
    return (round(255 * c[0]), round(255 * c[1]), round(255 * c[2]))


@dataclass(frozen=True)
class Caption:
    """The panel's facts that the step view does not carry."""

    follower: str = ""
    trial: int = 0
    phase: int = 0  # counted from 0
    n_phases: int = 1
    block: str = "learn"  # exp1's block: "learn", "k=<k>" (goal every k trials) or "mid"
    result: str | None = None  # shown when given (the last frames)
    speed: float = 1.0  # playback speed relative to real time, shown when not 1


class _Overlay:
    """The top-right text panel, laid out for one frame size."""

    def __init__(self, width: int, height: int, goal_colors: dict[str, tuple]) -> None:
        s = min(width / 640.0, height / 480.0)
        self.s = s
        self.text = _Text(max(8, round(14 * s)))
        self.pad = max(2, round(7 * s))
        self.line = self.text.height + max(1, round(3 * s))
        self.bar_w = max(3, round(12 * s))
        self.bar_gap = max(1, round(4 * s))
        self.bar_h = max(6, round(26 * s))
        self.small = _Text(max(7, round(10 * s)))
        self.label_w = round(80 * s)
        pw = min(width, round(286 * s))
        ph = self.pad * 2 + self.line * 5 + self.bar_h + self.small.height
        self.box = (width - pw - self.pad, self.pad, width - self.pad, self.pad + ph)
        self.goal_colors = goal_colors

    def draw(
        self, frame: np.ndarray, view: StepView, caption: Caption, t: float, n_bars: int = 1
    ) -> None:
        x0, y0, x1, y1 = self.box
        panel = frame[y0:y1, x0:x1]
        panel[:] = (panel.astype(np.uint16) * 90 >> 8).astype(np.uint8)  # darken to ~35 %
        txt = self.text
        white, grey = (255, 255, 255), (200, 200, 200)
        x, y = x0 + self.pad, y0 + self.pad
        head = f"{caption.follower}  trial {caption.trial}  phase {caption.phase + 1}"
        head += f"/{caption.n_phases}"
        if caption.block and caption.block != "learn":
            head += f" ({caption.block})"
        _blit(frame, txt.mask(head), x, y, white, self.box)
        sw = max(3, round(txt.height * 0.6))  # colour swatch

        def row(yy: int, label: str, color, value: str) -> None:
            _blit(frame, txt.mask(label), x, yy, grey, self.box)
            xs = x + self.label_w
            top = yy + (txt.height - sw) // 2
            frame[top : top + sw, xs : min(xs + sw, x1)] = _rgb255(color)
            _blit(frame, txt.mask(value), xs + sw + self.pad, yy, white, self.box)

        y += self.line
        lg = view.leader_goal or "-"
        row(y, "Leader", self.goal_colors.get(view.leader_goal, NO_SITUATION), f"goal {lg}")
        y += self.line
        sit = "none" if view.situation < 0 else f"situation {view.situation}"
        fg = view.follower_goal or "-"
        row(y, "Follower", situation_color(view.situation), sit)
        y += self.line
        row(y, "", self.goal_colors.get(view.follower_goal, NO_SITUATION), f"goal {fg}")
        y += self.line
        _blit(frame, txt.mask("P(situation)"), x, y, grey, self.box)
        top = y + txt.height - self.bar_h + self.line
        self._bars(frame, view, x + self.label_w, top, n_bars)
        y += self.line + self.bar_h
        if caption.result:
            _blit(frame, txt.mask(caption.result), x, y, white, self.box)
        speed = "" if abs(caption.speed - 1.0) < 1e-9 else f"  x{caption.speed:.3g}"
        tm = txt.mask(f"t {t:4.1f} s{speed}")
        _blit(frame, tm, x1 - self.pad - tm.shape[1], y, grey, self.box)

    def _bars(self, frame: np.ndarray, view: StepView, x: int, y: int, n_bars: int) -> None:
        """One bar per situation slot in use (at least `n_bars`); its height is P(situation)."""
        p = np.asarray(view.posterior, dtype=np.float64).ravel()
        nz = np.flatnonzero(p > 0)
        n = max(int(nz[-1]) + 1 if nz.size else 0, view.situation + 1, n_bars, 1)
        n = min(n, max(1, len(p)))
        x1 = self.box[2] - self.pad
        for j in range(n):
            bx = x + j * (self.bar_w + self.bar_gap)
            if bx + self.bar_w > x1:
                break
            frame[y : y + self.bar_h, bx : bx + self.bar_w] = (60, 60, 60)
            v = float(p[j]) if j < len(p) and math.isfinite(p[j]) else 0.0
            h = round(self.bar_h * min(max(v, 0.0), 1.0))
            if h:
                frame[y + self.bar_h - h : y + self.bar_h, bx : bx + self.bar_w] = _rgb255(
                    situation_color(j)
                )
            lab = self.small.mask(str(j))
            _blit(frame, lab, bx + (self.bar_w - lab.shape[1]) // 2, y + self.bar_h, (220,) * 3)


# -- frames ----------------------------------------------------------------------------------


def _raw(obj):
    """The bare mujoco struct behind a dm_control wrapper (or the struct itself)."""
    return getattr(obj, "ptr", obj)


class Trail:
    """The path so far as a simplified polyline of coloured runs, for drawing as few geoms.

    `add(xy, situation)` appends the cart position of a frame and the situation selected at
    that frame; the segment from frame t to t + 1 takes frame t's situation. Consecutive points
    of one colour are merged into one straight run while every merged point stays within
    `tolerance` of it, so a smooth path of 160 steps becomes a dozen or so boxes (each box
    costs GL time on software rendering; a capsule costs about 3 boxes).
    """

    def __init__(self, tolerance: float = _TRAIL_TOLERANCE, max_run: int = _TRAIL_MAX_RUN):
        self.tolerance = tolerance
        self.max_run = max_run
        self.clear()

    def clear(self) -> None:
        self.runs: list[tuple[np.ndarray, np.ndarray, int]] = []  # closed (start, end, sit)
        self._start: np.ndarray | None = None  # start of the open run
        self._pending: list[np.ndarray] = []  # points of the open run after its start
        self._color = -1  # situation of the open run
        self._last_sit = -1  # situation of the previous frame
        self.n_points = 0

    def _fits(self, p: np.ndarray) -> bool:
        a = self._start
        d = p - a
        length = math.hypot(d[0], d[1])
        if length < 1e-12:
            return True
        u = d / length
        for q in self._pending:
            r = q - a
            if abs(r[0] * u[1] - r[1] * u[0]) > self.tolerance:
                return False
            along = r[0] * u[0] + r[1] * u[1]
            if along < -self.tolerance or along > length + self.tolerance:
                return False
        return True

    def _close(self) -> None:
        end = self._pending[-1]
        self.runs.append((self._start, end, self._color))
        self._start, self._pending = end, []

    def add(self, xy: Sequence[float], situation: int) -> None:
        p = np.array(xy[:2], dtype=np.float64)
        color, self._last_sit = self._last_sit, int(situation)
        self.n_points += 1
        if self._start is None:
            self._start = p
            return
        if self._pending and (
            color != self._color or len(self._pending) >= self.max_run or not self._fits(p)
        ):
            self._close()
        if not self._pending:
            self._color = color
        self._pending.append(p)

    def segments(self) -> list[tuple[np.ndarray, np.ndarray, int]]:
        """(start, end, situation) of every run, the open one last."""
        if self._pending:
            return [*self.runs, (self._start, self._pending[-1], self._color)]
        return list(self.runs)


def _box_between(mj, geom, a, b, half_width: float, half_height: float, rgba) -> None:
    """A flat box from a to b (3-vectors, same z), overlapping by half_width at both ends."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    length = math.hypot(dx, dy)
    c, s = (dx / length, dy / length) if length > 1e-12 else (1.0, 0.0)
    mat = np.array((c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0))
    size = np.array((length / 2 + half_width, half_width, half_height))
    mj.mjv_initGeom(geom, mj.mjtGeom.mjGEOM_BOX, size, (a + b) / 2, mat, rgba)


class FrameRenderer:
    """Renders frames of one model: scene + trail + goal highlights + recolouring + panel.

    Uses a single `mujoco.Renderer`; the model's goal-site and grip colours are changed per
    frame and restored by `close()`. Call `reset_trail()` at the start of every trial.
    """

    def __init__(
        self,
        model,
        width: int = 640,
        height: int = 480,
        camera: str = "top_down",
        shadows: bool = False,
        overlay: bool = True,
    ) -> None:
        check_size(width, height)
        check_camera(camera)
        mujoco = _import_mujoco()
        self._mj = mujoco
        self.model = m = _raw(model)
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
            raise ValueError(f"the model has no camera {camera!r}")
        self.width, self.height, self.camera = width, height, camera
        self.shadows = shadows
        self.renderer = _open_renderer(m, width, height)
        self.option = mujoco.MjvOption()

        def site(name: str) -> int:
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)

        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SITE, i) or "" for i in range(m.nsite)]
        self.goals: dict[str, tuple[int, int]] = {
            n[len("goal_") :]: (i, site(n + "_pole"))
            for i, n in enumerate(names)
            if n.startswith("goal_") and not n.endswith("_pole")
        }
        self.goal_xy = {g: m.site_pos[i][:2].copy() for g, (i, _) in self.goals.items()}
        self.goal_colors = {g: tuple(m.site_rgba[i][:3]) for g, (i, _) in self.goals.items()}
        self._center = site("center")
        self._hand = site("follower_hand")
        self._grip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "follower_grip")
        self._saved = {
            "site_rgba": m.site_rgba.copy(),
            "geom_rgba": m.geom_rgba.copy(),
            "geom_matid": m.geom_matid.copy(),
            "site_size": m.site_size.copy(),
        }
        if self._grip >= 0:
            m.geom_matid[self._grip] = -1  # a material's colour would override geom_rgba
        self.overlay = _Overlay(width, height, self.goal_colors) if overlay else None
        self.trail = Trail()
        self._n_bars = 1  # situation slots seen this trial: bars stay once a slot was used
        self._ring = np.stack(
            [
                np.cos(np.linspace(0, 2 * np.pi, _RING_SEGMENTS + 1)),
                np.sin(np.linspace(0, 2 * np.pi, _RING_SEGMENTS + 1)),
            ],
            axis=1,
        )

    # public helpers for callers and tests
    @property
    def overlay_box(self) -> tuple[int, int, int, int] | None:
        """(x0, y0, x1, y1) of the text panel in the frame, or None without a panel."""
        return None if self.overlay is None else self.overlay.box

    def reset_trail(self) -> None:
        """Starts a new trial: no trail, and the P(situation) bars shrink back to what is used."""
        self.trail.clear()
        self._n_bars = 1

    def close(self) -> None:
        """Frees the renderer and restores the model's colours."""
        m = self.model
        m.site_rgba[:] = self._saved["site_rgba"]
        m.geom_rgba[:] = self._saved["geom_rgba"]
        m.geom_matid[:] = self._saved["geom_matid"]
        m.site_size[:] = self._saved["site_size"]
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None

    def __enter__(self) -> FrameRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # the frame
    def _paint_model(self, view: StepView) -> None:
        m = self.model
        for g, (disc, pole) in self.goals.items():
            a_disc, a_pole = _LEADER_GOAL_ALPHA if g == view.leader_goal else _OTHER_GOAL_ALPHA
            m.site_rgba[disc, 3] = a_disc
            if pole >= 0:
                m.site_rgba[pole, 3] = a_pole
        rgba = _scene_rgba(view.situation)
        if self._grip >= 0:
            m.geom_rgba[self._grip] = rgba
        if self._hand >= 0:
            m.site_rgba[self._hand] = rgba
            m.site_size[self._hand, 0] = _HAND_RADIUS

    def _add_geoms(self, view: StepView) -> None:
        """The trail and the ring round the Follower's goal, as flat boxes added to the scene."""
        mj = self._mj
        scene = self.renderer.scene
        segs = self.trail.segments()
        ring = view.follower_goal in self.goal_xy
        room = scene.maxgeom - scene.ngeom - (_RING_SEGMENTS if ring else 0)
        if room <= 0:
            return
        if len(segs) > room:  # more runs than the scene has room for: merge neighbours
            k = math.ceil(len(segs) / room)
            n = len(segs)
            segs = [(segs[i][0], segs[min(i + k, n) - 1][1], segs[i][2]) for i in range(0, n, k)]
        a = np.empty(3)
        b = np.empty(3)
        a[2] = b[2] = _TRAIL_Z
        for p, q, sit in segs:
            a[:2], b[:2] = p, q
            rgba = _scene_rgba(sit)
            _box_between(mj, scene.geoms[scene.ngeom], a, b, _TRAIL_WIDTH, 0.004, rgba)
            scene.ngeom += 1
        if ring:
            pts = self.goal_xy[view.follower_goal] + _RING_RADIUS * self._ring
            rgba = _scene_rgba(view.situation)
            a[2] = b[2] = _TRAIL_Z - 0.01
            for k in range(_RING_SEGMENTS):
                a[:2], b[:2] = pts[k], pts[k + 1]
                _box_between(mj, scene.geoms[scene.ngeom], a, b, _RING_WIDTH, 0.004, rgba)
                scene.ngeom += 1

    def add_point(self, data, view: StepView) -> None:
        """Extends the trail by the cart's position in `data` without rendering a frame."""
        self.trail.add(_raw(data).site_xpos[self._center], view.situation)
        self._n_bars = max(self._n_bars, view.situation + 1)

    def render(self, data, view: StepView, caption: Caption | None = None) -> np.ndarray:
        """One frame (height, width, 3) uint8 of `data`'s state; extends the trail by a point.

        `data` is a `mujoco.MjData` or a dm_control Physics' data (``physics.data``).
        """
        if self.renderer is None:
            raise RuntimeError("render() after close()")
        data = _raw(data)
        mj = self._mj
        self.add_point(data, view)
        self._paint_model(view)
        r = self.renderer
        r.update_scene(data, camera=self.camera, scene_option=self.option)
        flags = r.scene.flags
        flags[mj.mjtRndFlag.mjRND_SHADOW] = self.shadows
        flags[mj.mjtRndFlag.mjRND_REFLECTION] = self.shadows
        self._add_geoms(view)
        frame = r.render()
        if self.overlay is not None:
            self.overlay.draw(frame, view, caption or Caption(), float(data.time), self._n_bars)
        return frame


# -- video files -----------------------------------------------------------------------------

_END = object()
_FFMPEG_READY = False
_ENCODE_TIMEOUT = 600.0  # s for ffmpeg to finish a video once the last frame is queued


def _mediapy():
    global _FFMPEG_READY
    import mediapy

    if not _FFMPEG_READY:
        try:
            import imageio_ffmpeg

            mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())
        except (ImportError, RuntimeError):  # no bundled binary: fall back to ffmpeg on PATH
            pass
        _FFMPEG_READY = True
    return mediapy


def read_video(path: str | os.PathLike) -> np.ndarray:
    """Decodes a video to a (frames, height, width, 3) uint8 array.

    `mediapy.read_video` first; when its ffmpeg command line does not suit the ffmpeg in use
    (mediapy 1.2.7 passes ``-vsync``, which the FFmpeg 9 bundled with imageio-ffmpeg 0.8
    refuses), imageio-ffmpeg's own reader.
    """
    mediapy = _mediapy()
    try:
        return np.asarray(mediapy.read_video(path))
    except RuntimeError as e:
        if "Unrecognized option" not in str(e) and "Option not found" not in str(e):
            raise
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    frames = [np.frombuffer(b, np.uint8).reshape(h, w, 3) for b in reader]
    return np.stack(frames) if frames else np.zeros((0, h, w, 3), np.uint8)


def _default_mode(path: Path) -> None:
    """Gives a file made by mkstemp (0600) the usual permissions of a new file."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


class _Aborted(Exception):
    pass


class VideoFile:
    """An MP4 written frame by frame in a background thread, renamed into place on `close()`.

    Until `close()` returns, the video exists only under a hidden ``.partial`` name next to
    `path`; `abort()` (or an error) removes it.
    """

    def __init__(self, path: str | os.PathLike, fps: float, queue_size: int = 8) -> None:
        check_fps(fps)
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{self.path.name}.", suffix=".partial", dir=self.path.parent
        )
        os.close(fd)
        self._tmp = Path(tmp)
        self.fps = float(fps)
        self.frames = 0
        self._q: queue.Queue = queue.Queue(maxsize=queue_size)
        self._error: BaseException | None = None
        self._abort = threading.Event()
        self._mediapy = _mediapy()
        self._thread = threading.Thread(target=self._run, name="ssrl-video-writer", daemon=True)
        self._thread.start()

    def _frames(self) -> Iterator[np.ndarray]:
        while True:
            item = self._q.get()
            if item is _END:
                return
            if self._abort.is_set():
                raise _Aborted
            yield item

    def _run(self) -> None:
        try:
            self._mediapy.write_video(
                self._tmp,
                self._frames(),
                fps=self.fps,
                ffmpeg_args=["-preset", "veryfast", "-movflags", "+faststart", "-f", "mp4"],
            )
        except BaseException as e:  # handed to the caller's thread
            self._error = e

    def _put(self, item) -> None:
        while True:
            if self._error is not None or not self._thread.is_alive():
                self._raise()
            try:
                self._q.put(item, timeout=0.5)
                return
            except queue.Full:
                continue

    def _raise(self) -> None:
        self._thread.join(timeout=30)  # ffmpeg has exited before the file is removed
        err = self._error
        self._cleanup()
        if err is None:
            raise RuntimeError(f"{self.path}: the video writer stopped unexpectedly")
        raise RuntimeError(f"{self.path}: writing the video failed: {err}") from err

    def add(self, frame: np.ndarray) -> None:
        self._put(frame)
        self.frames += 1

    def close(self) -> Path:
        """Finishes encoding and renames the file into place; returns its path."""
        if self.frames == 0:
            self.abort()
            raise ValueError(f"{self.path}: no frames to write")
        self._put(_END)
        self._thread.join(timeout=_ENCODE_TIMEOUT)
        if self._thread.is_alive():
            self.abort()
            raise RuntimeError(f"{self.path}: ffmpeg did not finish within {_ENCODE_TIMEOUT} s")
        if self._error is not None:
            self._raise()
        os.replace(self._tmp, self.path)
        _default_mode(self.path)
        return self.path

    def abort(self) -> None:
        """Stops encoding and removes the partial file."""
        self._abort.set()
        while True:  # make room so the writer sees the end marker
            try:
                self._q.get_nowait()
            except queue.Empty:
                break
        try:
            self._q.put_nowait(_END)
        except queue.Full:
            pass
        self._thread.join(timeout=30)
        self._cleanup()

    def _cleanup(self) -> None:
        try:
            self._tmp.unlink()
        except FileNotFoundError:
            pass

    def __enter__(self) -> VideoFile:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()


# -- progress --------------------------------------------------------------------------------


class _Bar:
    """A plain-text progress bar on stderr: live on a terminal, one line per video otherwise."""

    def __init__(self, label: str, total: int, enabled: bool, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.label, self.total, self.enabled = label, max(1, total), enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()
        self._last = 0.0

    def _line(self, n: int) -> str:
        k = round(24 * n / self.total)
        dt = time.perf_counter() - self.t0
        return f"{self.label} [{'#' * k}{'.' * (24 - k)}] {n}/{self.total} frames {dt:5.1f}s"

    def update(self, n: int) -> None:
        if self.tty and (time.perf_counter() - self._last > 0.1 or n >= self.total):
            self._last = time.perf_counter()
            print("\r" + self._line(n), end="", file=self.stream, flush=True)

    def done(self, n: int, note: str = "") -> None:
        if self.enabled:
            print(("\r" if self.tty else "") + self._line(n) + note, file=self.stream, flush=True)


# -- trials ----------------------------------------------------------------------------------


@dataclass
class TrialVideo:
    """One rendered trial: where it went, its frames (if kept) and the replay's result."""

    path: Path | None
    n_frames: int
    replay: Replay
    frames: list[np.ndarray] | None = None
    seconds: float = 0.0


def _result_text(row: dict, steps: int, dt: float) -> str:
    status = row.get("status", "")
    if row.get("success") or status == "goal_reached":
        return f"goal reached in {steps * dt:.1f} s"
    return {"time_limit": "time limit: goal not reached", "left_arena": "left the arena"}.get(
        status, status or "ended"
    )


def _phase_count(run: RunData, follower: str) -> int:
    return 1 + max((int(r["phase"]) for r in run.rows[follower]), default=0)


def frame_steps(n_steps: int, every: int = 1) -> list[int]:
    """The control steps that get a frame: 0, every, 2 every, ... and always the last, n_steps."""
    steps = list(range(0, n_steps + 1, every))
    if steps[-1] != n_steps:
        steps.append(n_steps)
    return steps


def _check_every(every: int) -> None:
    if isinstance(every, bool) or not isinstance(every, int | np.integer) or every < 1:
        raise ValueError(f"every must be an integer >= 1 (control steps per frame), got {every!r}")


def render_trial(
    run: RunData | str | os.PathLike,
    follower: str,
    trial: int,
    out_path: str | os.PathLike | None = None,
    camera: str = "top_down",
    width: int = 640,
    height: int = 480,
    fps: float | None = None,
    hold: float = 1.0,
    every: int = 1,
    keep_frames: bool = False,
    progress: bool = False,
    env=None,
    frame_renderer: FrameRenderer | None = None,
    progress_prefix: str = "",
) -> TrialVideo:
    """Replays one trial and renders it: to `out_path` (MP4) and/or into memory (`keep_frames`).

    One frame per `every` control steps (`frame_steps`), then the last frame held for `hold`
    seconds; `fps` defaults to real time, ``1 / (every * control_timestep)``. `env` and
    `frame_renderer` let several trials share one environment and one renderer (the renderer
    must belong to `env`'s model).
    """
    check_size(width, height)
    check_fps(fps)
    check_camera(camera)
    _check_every(every)
    if not (isinstance(hold, int | float) and math.isfinite(hold) and hold >= 0):
        raise ValueError(f"hold must be a finite number of seconds >= 0, got {hold!r}")
    if out_path is None and not keep_frames:
        raise ValueError("nothing to do: give out_path or keep_frames=True")
    replay = _import_replay()
    run = run if isinstance(run, replay.RunData) else replay.RunData(run)
    row = run.row(follower, trial)  # validates follower and trial
    run.steps(follower)
    env = env or replay.make_env(run.config)
    dt = float(env.control_timestep())
    fps = float(fps) if fps is not None else 1.0 / (every * dt)
    n_steps = int(row["steps"])
    shown = set(frame_steps(n_steps, every))
    total = len(shown) + round(hold * fps)
    caption = Caption(
        follower,
        trial,
        int(row["phase"]),
        _phase_count(run, follower),
        str(row.get("block", "learn")),
        speed=fps * every * dt,
    )
    frames: list[np.ndarray] | None = [] if keep_frames else None
    last: list[np.ndarray] = []
    count = 0
    writer: VideoFile | None = None
    bar = _Bar(f"{progress_prefix}{follower} trial {trial:4d}", total, progress)
    own = frame_renderer is None
    fr = frame_renderer or FrameRenderer(env.physics.model, width, height, camera)
    t0 = time.perf_counter()

    def emit(frame: np.ndarray) -> None:
        nonlocal count
        if writer is not None:
            writer.add(frame)
        if frames is not None:
            frames.append(frame)
        count += 1
        bar.update(count)

    def on_step(physics, view) -> None:
        if view.step not in shown:
            fr.add_point(physics.data, view)
            return
        cap = caption
        if view.step >= n_steps:
            cap = dataclasses.replace(caption, result=_result_text(row, n_steps, dt))
        frame = fr.render(physics.data, view, cap)
        last[:] = [frame]
        emit(frame)

    try:
        if (fr.width, fr.height, fr.camera) != (width, height, camera):
            raise ValueError("frame_renderer was made for another size or camera")
        fr.reset_trail()
        writer = VideoFile(out_path, fps) if out_path is not None else None
        rep = replay.replay_trial(run, follower, trial, on_step=on_step, env=env)
        if not np.array_equal(rep.final_position, rep.recorded_final_position):
            warnings.warn(
                f"{follower} trial {trial}: the replay ends at {rep.final_position.tolist()}, "
                f"the run recorded {rep.recorded_final_position.tolist()}; the code or model "
                "changed since the run, so the video is not exactly what happened",
                RuntimeWarning,
                stacklevel=2,
            )
        while last and count < total:
            emit(last[0])
        path = writer.close() if writer is not None else None
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    finally:
        if own:
            fr.close()
    seconds = time.perf_counter() - t0
    bar.done(count, f"  -> {path}" if path else "")
    return TrialVideo(path=path, n_frames=count, replay=rep, frames=frames, seconds=seconds)


def default_trials(run: RunData) -> list[tuple[str, int]]:
    """Per follower and phase: the last successful and the last failed trial, or, when the
    phase has not both, its last trial."""
    out: list[tuple[str, int]] = []
    for follower, rows in run.rows.items():
        phases: dict[int, list[dict]] = {}
        for r in rows:
            phases.setdefault(int(r["phase"]), []).append(r)
        for phase in sorted(phases):
            rs = phases[phase]
            ok = [r["trial"] for r in rs if r["success"]]
            bad = [r["trial"] for r in rs if not r["success"]]
            picks = sorted((ok[-1], bad[-1])) if ok and bad else [rs[-1]["trial"]]
            out.extend((follower, int(t)) for t in picks)
    return out


def check_trials(run: RunData, trials: Sequence[tuple[str, int]]) -> list[tuple[str, int]]:
    """Validates (follower, trial) pairs against a run; drops repeats, keeps the order."""
    out: list[tuple[str, int]] = []
    for item in trials:
        try:
            follower, trial = item
        except (TypeError, ValueError):
            raise ValueError(f"a trial must be a (follower, trial) pair, got {item!r}") from None
        if follower not in run.rows:
            raise ValueError(f"unknown follower {follower!r}; this run has {', '.join(run.rows)}")
        n = len(run.rows[follower])
        if isinstance(trial, bool) or not isinstance(trial, int | np.integer):
            raise ValueError(f"trial must be an integer, got {trial!r}")
        if not 0 <= trial < n:
            raise ValueError(f"trial {trial} is out of range for follower {follower!r}: 0..{n - 1}")
        if (follower, int(trial)) not in out:
            out.append((follower, int(trial)))
    if not out:
        raise ValueError("no trials to render")
    return out


def parse_trials(text: str, run: RunData) -> list[tuple[str, int]]:
    """``'ssrl:12,single:40'`` or ``'12,40'`` (every follower) -> checked (follower, trial)."""
    pairs: list[tuple[str, int]] = []
    for raw in text.split(","):
        item = raw.strip()
        if not item:
            raise ValueError(f"empty item in trials {text!r}; use e.g. 'ssrl:12,single:40' or '12'")
        follower, sep, num = item.rpartition(":")
        follower = follower.strip()
        if sep and not follower:
            raise ValueError(f"missing follower before ':' in {item!r}")
        try:
            trial = int(num.strip())
        except ValueError:
            raise ValueError(
                f"bad trial {item!r} in {text!r}: expected FOLLOWER:TRIAL or TRIAL, "
                "TRIAL an integer"
            ) from None
        names = [follower] if sep else list(run.rows)
        pairs.extend((n, trial) for n in names)
    return check_trials(run, pairs)


def video_name(follower: str, trial: int, camera: str) -> str:
    return f"{follower}_trial{trial:04d}_{camera}.mp4"


def render_run(
    run_dir: str | os.PathLike,
    out_dir: str | os.PathLike = "videos",
    trials: list[tuple[str, int]] | None = None,
    camera: str = "top_down",
    width: int = 640,
    height: int = 480,
    fps: float | None = None,
    progress: bool = True,
    hold: float = 1.0,
    every: int = 1,
) -> list[Path]:
    """Renders trials of a finished run folder to ``out_dir/<follower>_trial<NNNN>_<camera>.mp4``.

    Args:
      trials: (follower, trial) pairs; default `default_trials` (a success and a failure per
        follower and phase where there are both, else the phase's last trial).
      camera: one of `CAMERAS`.
      width, height: pixels; even, at most 1280x720 (the model's off-screen buffer).
      fps: frames per second; default real time, 1 / (every * control timestep): 10 fps with
        one frame per control step.
      progress: a text progress bar on stderr.
      hold: seconds the last frame is held.
      every: control steps per frame (the trail still gets every step).

    Returns the written paths, in order.
    """
    check_size(width, height)
    check_fps(fps)
    check_camera(camera)
    _check_every(every)
    run_dir = Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise FileNotFoundError(f"{run_dir}: not a run folder (no config.json)")
    if not (run_dir / "trials.csv").exists():
        raise FileNotFoundError(f"{run_dir}: the run has not finished (no trials.csv)")
    replay = _import_replay()
    run = replay.RunData(run_dir)
    chosen = check_trials(run, default_trials(run) if trials is None else trials)
    env = replay.make_env(run.config)
    out = Path(out_dir)
    paths: list[Path] = []
    with FrameRenderer(env.physics.model, width, height, camera) as fr:
        for k, (follower, trial) in enumerate(chosen):
            tv = render_trial(
                run,
                follower,
                trial,
                out / video_name(follower, trial, camera),
                camera,
                width,
                height,
                fps,
                hold=hold,
                every=every,
                progress=progress,
                env=env,
                frame_renderer=fr,
                progress_prefix=f"[{k + 1}/{len(chosen)}] ",
            )
            paths.append(tv.path)
    return paths


def write_still(path: str | os.PathLike, frame: np.ndarray) -> Path:
    """Writes one frame as a PNG, atomically."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    os.close(fd)
    try:
        Image.fromarray(np.ascontiguousarray(frame)).save(tmp, format="PNG", optimize=True)
        os.replace(tmp, path)
        _default_mode(path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


# -- the CLI's entry point -------------------------------------------------------------------


def video_main(
    run_dir: str,
    out: str | None,
    trials: str | None,
    camera: str,
    width: int,
    height: int,
    fps: float | None,
) -> int:
    """`ssrl video`: renders trials of a run; prints the files written. Returns the exit code
    (0 done, 2 bad arguments or run folder, 3 no off-screen rendering)."""
    try:
        check_size(width, height)
        check_fps(fps)
        check_camera(camera)
        pairs = None
        if trials is not None:
            replay = _import_replay()
            rd = Path(run_dir)
            if not (rd / "trials.csv").exists() and (rd / "config.json").exists():
                raise FileNotFoundError(f"{rd}: the run has not finished (no trials.csv)")
            pairs = parse_trials(trials, replay.RunData(rd))
        paths = render_run(run_dir, out or "videos", pairs, camera, width, height, fps)
    except RenderingUnavailable as e:
        print(f"ssrl video: error: {e}", file=sys.stderr)
        return 3
    except (ValueError, FileNotFoundError) as e:
        print(f"ssrl video: error: {e}", file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    return 0


# -- benchmark -------------------------------------------------------------------------------


def _bench_states(frames: int):
    """`frames` states of a cart driven in a curve, and step views whose situation switches."""
    from ssrl.experiments.replay import StepView
    from tasks import truck

    env = truck.load("push", task_kwargs={"random": 0, "time_limit": 1e6})
    env.reset()
    qpos, views = [], []
    goals = list(env.task.goals)
    for t in range(frames):
        qpos.append(env.physics.data.qpos.copy())
        sit = 0 if t < frames // 2 else 1
        post = np.zeros(9)
        post[sit], post[1 - sit] = 0.9, 0.1
        views.append(StepView(t, goals[1], goals[sit], sit, post))
        env.step(np.array([0.3, 3.0, 0.3, 3.0]))
    return env, qpos, views


def bench_video_pipeline(
    frames: int = 60, width: int = 640, height: int = 480, rounds: int = 3
) -> BenchRow:
    """Frames per second of the whole pipeline (render + trail + overlay + encode to MP4)
    against bare `mujoco.Renderer` rendering of the same states, same camera, resolution and
    scene flags (shadows off), interleaved round by round; medians."""
    check_size(width, height)
    mujoco = _import_mujoco()
    from ssrl.bench import BenchRow, _interleaved

    if frames < 2 or rounds < 1:
        raise ValueError(f"frames must be >= 2 and rounds >= 1, got {frames}, {rounds}")
    env, qpos, views = _bench_states(frames)
    model = env.physics.model.ptr
    data = mujoco.MjData(model)
    caption = Caption("ssrl", 7, 1, 3)
    fr = FrameRenderer(model, width, height, "top_down")
    bare = fr.renderer  # the same mujoco.Renderer, without trail, colours, panel or encoder
    flags = mujoco.mjtRndFlag

    def set_state(q) -> None:
        data.qpos[:] = q
        data.time = 0.0
        mujoco.mj_forward(model, data)

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.mp4"

        def pipeline() -> None:
            fr.reset_trail()
            with VideoFile(out, 10.0) as vf:
                for q, v in zip(qpos, views, strict=True):
                    set_state(q)
                    vf.add(fr.render(data, v, caption))
                vf.close()

        def raw() -> None:
            for q in qpos:
                set_state(q)
                bare.update_scene(data, camera="top_down", scene_option=fr.option)
                bare.scene.flags[flags.mjRND_SHADOW] = False
                bare.scene.flags[flags.mjRND_REFLECTION] = False
                bare.render()

        try:
            pipeline(), raw()  # warm-up
            t_pipe, t_raw = _interleaved(pipeline, raw, rounds)
        finally:
            fr.close()
    pipe_fps = frames / statistics.median(t_pipe)
    raw_fps = frames / statistics.median(t_raw)
    return BenchRow(
        name=f"video pipeline vs bare mujoco.Renderer, {width}x{height}, {frames} frames",
        unit="fps",
        measured=pipe_fps,
        baseline=raw_fps,
        ratio=pipe_fps / raw_fps,
        target=">= 0.8",
    )


def _main(argv: Sequence[str] | None = None) -> int:  # pragma: no cover - manual use
    import argparse

    p = argparse.ArgumentParser(prog="python -m ssrl.video", description="render trials")
    p.add_argument("run_dir")
    p.add_argument("--out")
    p.add_argument("--trials")
    p.add_argument("--camera", default="top_down", choices=CAMERAS)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--fps", type=float)
    a = p.parse_args(argv)
    return video_main(a.run_dir, a.out, a.trials, a.camera, a.width, a.height, a.fps)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_main())
