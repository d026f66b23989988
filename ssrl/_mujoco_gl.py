"""Chooses an off-screen OpenGL backend before dm_control is first imported."""

import os


def default_headless_backend() -> None:
    """Uses EGL when nothing is chosen and there is no display.

    Only fills in an unset MUJOCO_GL, so a user's choice (osmesa, glfw, a GPU's EGL) always
    wins; EGL is what both Mesa on a CPU-only machine and a GPU driver provide.
    """
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
