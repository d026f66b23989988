"""The 3D frame: the model recoloured per step, the trail of the path so far, the goal ring."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from ssrl.engine.gl import OffscreenRenderer, import_mujoco
from ssrl.video.overlay import Caption, Overlay, situation_color

if TYPE_CHECKING:
    from ssrl.engine.replay import StepView

CAMERAS = ("top_down", "overview", "chase")
MAX_WIDTH, MAX_HEIGHT = 1280, 720  # models/truck.xml <visual><global offwidth/offheight>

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


def check_camera(camera: str) -> None:
    if camera not in CAMERAS:
        raise ValueError(f"unknown camera {camera!r}; choose from {', '.join(CAMERAS)}")


def _scene_rgba(situation: int) -> np.ndarray:
    r, g, b = situation_color(situation)
    return np.array((r * _SCENE_GAIN, g * _SCENE_GAIN, b * _SCENE_GAIN, 1.0), np.float32)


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

    Uses a single `OffscreenRenderer` (`ssrl.engine.gl`); the model's goal-site and grip
    colours are changed per frame and restored by `close()`. Call `reset_trail()` at the start
    of every trial.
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
        mujoco = import_mujoco()
        self._mj = mujoco
        self.model = m = _raw(model)
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
            raise ValueError(f"the model has no camera {camera!r}")
        self.width, self.height, self.camera = width, height, camera
        self.shadows = shadows
        self.renderer = OffscreenRenderer(m, width, height)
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
        self.overlay = Overlay(width, height, self.goal_colors) if overlay else None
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
