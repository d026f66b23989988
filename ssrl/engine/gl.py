"""Off-screen OpenGL, opened at the first render and never before.

Importing MuJoCo or dm_control loads no OpenGL library unless `MUJOCO_GL` names one; they read
it once, at import. Their EGL backends, though, open a display (dm_control's at import), which
maps Mesa's libEGL and libLLVM into the process; next to PyTorch's triton, with its own LLVM,
that segfaults. So nothing in ssrl sets `MUJOCO_GL`, and rendering chooses its own backend
here, when a renderer is first opened:

* `MUJOCO_GL` set: that backend (a user's or a GPU machine's choice always wins);
* unset, with a display (``DISPLAY`` or ``WAYLAND_DISPLAY``): GLFW, MuJoCo's own default;
* unset, without one: EGL, which both Mesa on a CPU-only machine and a GPU driver provide.

`OffscreenRenderer` is the part of `mujoco.Renderer` that ssrl uses, over a GL context of the
chosen backend (`mujoco.Renderer` takes the backend MuJoCo picked at import, GLFW on a
headless machine with `MUJOCO_GL` unset, which cannot render there). dm_control's
``physics.render`` is never used: it keeps dm_control's own choice.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

_OFF = ("disable", "disabled", "off", "false", "0")
_GLFW = ("glfw", "glx", "enable", "enabled", "on", "true", "1")
_CHOSEN: str | None = None  # the backend of the first renderer opened in this process


class RenderingUnavailable(RuntimeError):
    """The off-screen OpenGL backend could not start (no EGL, no OSMesa, no display)."""


def backend() -> str:
    """The OpenGL backend that rendering uses in this process (see the module's docstring).

    Fixed by the first renderer opened: one process does not mix backends.
    """
    if _CHOSEN is not None:
        return _CHOSEN
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        return chosen
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return "glfw"
    return "egl"


def unavailable(err: BaseException) -> RenderingUnavailable:
    """The error for a backend that did not start: what failed and what to install or set."""
    user = os.environ.get("MUJOCO_GL")
    chosen = f"MUJOCO_GL={user}" if user else f"{backend()}, chosen as MUJOCO_GL is unset"
    return RenderingUnavailable(
        f"off-screen rendering is unavailable ({chosen}): {type(err).__name__}: {err}\n"
        "On Debian/Ubuntu install Mesa's EGL: "
        "apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri "
        "(EGL is the default without a display; a GPU driver's EGL works too); "
        "or use software OSMesa instead: apt-get install -y libosmesa6 and set MUJOCO_GL=osmesa "
        "before the process starts."
    )


def import_mujoco():
    """Imports MuJoCo; an invalid `MUJOCO_GL` (which MuJoCo refuses on import) is a clear error."""
    try:
        import mujoco
    except (ImportError, RuntimeError) as e:  # e.g. MUJOCO_GL=nonsense
        raise unavailable(e) from e
    return mujoco


def _context_class(name: str) -> type:
    """MuJoCo's GL context class for a backend name, as MuJoCo itself spells them."""
    if name in _OFF:
        raise RenderingUnavailable(
            f"off-screen rendering is off: MUJOCO_GL={os.environ.get('MUJOCO_GL')}; "
            "unset it (EGL without a display) or set MUJOCO_GL=egl or osmesa"
        )
    if name == "egl":
        from mujoco.egl import GLContext
    elif name == "osmesa":
        from mujoco.osmesa import GLContext
    elif name in _GLFW:
        from mujoco.glfw import GLContext
    else:
        raise unavailable(ValueError(f"unknown MUJOCO_GL={name!r}: use egl, osmesa or glfw"))
    return GLContext


def _camera(mujoco, model, camera: str | int):
    cam = mujoco.MjvCamera()
    if isinstance(camera, str):
        cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cid < 0:
            raise ValueError(f"the model has no camera {camera!r}")
    else:
        cid = int(camera)
        if not -1 <= cid < model.ncam:
            raise ValueError(f"camera id {cid} out of range -1..{model.ncam - 1}")
    if cid == -1:
        mujoco.mjv_defaultFreeCamera(model, cam)
    else:
        cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        cam.fixedcamid = cid
    return cam


class OffscreenRenderer:
    """RGB frames of one model through an off-screen buffer, on the backend of `backend()`.

    The subset of `mujoco.Renderer` ssrl needs: `scene`, `update_scene`, `render`, `close`.
    Width and height must fit the model's off-screen buffer (``<visual><global offwidth>``).
    """

    def __init__(self, model: Any, width: int, height: int, max_geom: int = 10000) -> None:
        global _CHOSEN
        mujoco = import_mujoco()
        self._mj = mujoco
        self.model = model = getattr(model, "ptr", model)  # a dm_control wrapper or MjModel
        buf_w, buf_h = model.vis.global_.offwidth, model.vis.global_.offheight
        if width > buf_w or height > buf_h:
            raise ValueError(
                f"{width}x{height} is larger than the model's off-screen buffer {buf_w}x{buf_h}"
            )
        self.width, self.height = width, height
        self._gl = None
        self._mjr = None
        name = backend()
        try:
            self._gl = _context_class(name)(width, height)
            self._gl.make_current()
            self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr)
        except RenderingUnavailable:
            raise
        except Exception as e:  # every backend failure gets the clear message
            self.close()
            raise unavailable(e) from e
        _CHOSEN = name
        self.scene = mujoco.MjvScene(model, maxgeom=max_geom)
        self.option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, width, height)

    def update_scene(self, data: Any, camera: str | int = -1, scene_option: Any = None) -> None:
        """Puts `data`'s state into `scene`, seen from `camera` (a name or id; -1 free)."""
        mj = self._mj
        mj.mjv_updateScene(
            self.model,
            getattr(data, "ptr", data),
            scene_option if scene_option is not None else self.option,
            None,
            _camera(mj, self.model, camera),
            mj.mjtCatBit.mjCAT_ALL.value,
            self.scene,
        )

    def render(self) -> np.ndarray:
        """The scene as a new (height, width, 3) uint8 array, top row first."""
        if self._mjr is None:
            raise RuntimeError("render() after close()")
        mj = self._mj
        self._gl.make_current()
        mj.mjr_render(self._rect, self.scene, self._mjr)
        pixels = np.empty((self.height, self.width, 3), np.uint8)
        mj.mjr_readPixels(pixels, None, self._rect, self._mjr)
        return np.flipud(pixels).copy()

    def close(self) -> None:
        """Frees the GL resources; safe to call twice."""
        if self._mjr is not None:
            if self._gl is not None:
                self._gl.make_current()
            self._mjr.free()
            self._mjr = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __enter__(self) -> OffscreenRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
