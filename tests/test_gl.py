"""No OpenGL library is loaded until something renders; then rendering works, off-screen.

Each check runs in a fresh interpreter whose environment has no MUJOCO_GL, PYOPENGL_PLATFORM or
display, as on a new user's headless machine, and reads the libraries mapped into it from
/proc/self/maps. (Mesa's libEGL and libLLVM next to PyTorch's triton segfault: issue 14.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from ssrl.engine import gl

pytestmark = pytest.mark.skipif(
    not Path("/proc/self/maps").exists(), reason="needs Linux's /proc/self/maps"
)

GL_LIBRARIES = ("libEGL", "libLLVM", "libOSMesa", "libGL", "libOpenGL")

_PRELUDE = textwrap.dedent(
    """
    import json, os, sys

    def gl_libraries():
        names = {line.split()[-1].rsplit("/", 1)[-1] for line in open("/proc/self/maps")
                 if "/" in line}
        return sorted(n for n in names if n.startswith(GL_LIBRARIES))

    report = {}
    """
).replace("GL_LIBRARIES", repr(GL_LIBRARIES))

_IMPORT_BUILD_STEP_TRAIN = textwrap.dedent(
    """
    import numpy as np
    import ssrl, ssrl.tasks
    from ssrl.tasks import checkpoints, truck
    import ssrl.cli, ssrl.tools.bench, ssrl.video
    import ssrl.experiments.exp1, ssrl.experiments.exp2, ssrl.experiments.sweep
    import ssrl.engine.replay, ssrl.experiments.demo, ssrl.experiments.exp1.figures
    import gymnasium as gym
    import ssrl.adapters.gymnasium_env as g
    import ssrl.adapters.pettingzoo_env as pz
    report["after imports"] = gl_libraries()

    envs = [gym.make(g.FOLLOWER_ENV_ID), gym.make(g.JOINT_ENV_ID),
            gym.make(g.FOLLOWER_ENV_ID, normalize_actions=True)]
    for env in envs:
        env.reset(seed=0)
        env.action_space.seed(0)
        for _ in range(5):
            env.step(env.action_space.sample())
    par = pz.parallel_env()
    par.reset(seed=0)
    for _ in range(5):
        par.step({a: par.action_space(a).sample() for a in par.agents})
    task = truck.load("push")
    task.reset()
    task.step(np.zeros(4))
    report["after stepping every env"] = gl_libraries()

    from ssrl.experiments.exp1 import Exp1Config, run_exp1
    run_dir = sys.argv[1]
    run_exp1(Exp1Config(trials_per_phase=1, followers=("ssrl", "single")), run_dir,
             workers=1, figures=True, quiet=True)
    report["after Experiment 1"] = gl_libraries()
    """
)

_RENDER = textwrap.dedent(
    """
    from ssrl import video
    frame = gym.make(g.FOLLOWER_ENV_ID, render_mode="rgb_array")
    frame.reset(seed=0)
    pictures = {"gymnasium": frame.render()}
    par = pz.parallel_env(render_mode="rgb_array")
    par.reset(seed=0)
    pictures["pettingzoo"] = par.render()
    tv = video.render_trial(run_dir, "ssrl", 0, camera="top_down", width=160, height=120,
                            every=8, hold=0.0, keep_frames=True)
    pictures["ssrl video"] = tv.frames[-1]
    report["frames"] = {k: [list(p.shape), str(p.dtype), float(p.std())]
                        for k, p in pictures.items()}
    report["backend"] = video.backend()
    report["after rendering"] = gl_libraries()
    """
)


def _headless_env(**extra: str) -> dict[str, str]:
    drop = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(extra)
    return env


def _run(code: str, tmp_path: Path, **extra: str) -> dict:
    script = _PRELUDE + code + "\nprint('REPORT', json.dumps(report))\n"
    proc = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "run")],
        env=_headless_env(**extra),
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    line = next(x for x in proc.stdout.splitlines() if x.startswith("REPORT "))
    return json.loads(line[len("REPORT ") :])


def test_importing_stepping_and_training_load_no_gl_then_rendering_works(tmp_path):
    pytest.importorskip("gymnasium")
    pytest.importorskip("pettingzoo")
    report = _run(_IMPORT_BUILD_STEP_TRAIN + _RENDER, tmp_path)
    for stage in ("after imports", "after stepping every env", "after Experiment 1"):
        assert report[stage] == [], f"{stage}: {report[stage]} mapped before any render"
    # Then, in the same process, every render path works off-screen: on EGL, as chosen here.
    assert report["backend"] == "egl"
    for name, (shape, dtype, std) in report["frames"].items():
        assert dtype == "uint8" and shape[2] == 3, name
        assert std > 1.0, f"{name}: a blank frame"
    assert report["frames"]["gymnasium"][0][:2] == [480, 640]
    assert any(n.startswith("libEGL") for n in report["after rendering"])


def test_a_users_mujoco_gl_wins(tmp_path):
    """MUJOCO_GL=egl set by the user: MuJoCo and dm_control take it at import, and so does
    rendering; MUJOCO_GL=disable turns rendering off with a clear error."""
    report = _run(
        "from ssrl.tasks import truck\nfrom ssrl import video\n"
        "report['dm_control'] = __import__('dm_control._render')._render.BACKEND\n"
        "report['backend'] = video.backend()\n"
        "report['mapped'] = gl_libraries()\n",
        tmp_path,
        MUJOCO_GL="egl",
    )
    assert report["dm_control"] == "egl" and report["backend"] == "egl"
    assert any(n.startswith("libEGL") for n in report["mapped"])
    report = _run(
        "from ssrl.tasks import truck\nfrom ssrl import video\n"
        "env = truck.load('push')\n"
        "try:\n"
        "    video.OffscreenRenderer(env.physics.model, 64, 48)\n"
        "    report['error'] = None\n"
        "except video.RenderingUnavailable as e:\n"
        "    report['error'] = str(e)\n"
        "report['mapped'] = gl_libraries()\n",
        tmp_path,
        MUJOCO_GL="disable",
    )
    assert report["error"] and "MUJOCO_GL=disable" in report["error"]
    assert report["mapped"] == []


@pytest.mark.parametrize(
    "environ, expected",
    [
        ({}, "egl"),
        ({"DISPLAY": ":0"}, "glfw"),
        ({"WAYLAND_DISPLAY": "wayland-0"}, "glfw"),
        ({"MUJOCO_GL": "OSMesa"}, "osmesa"),
        ({"MUJOCO_GL": "egl", "DISPLAY": ":0"}, "egl"),
    ],
)
def test_the_backend_rule(monkeypatch, environ, expected):
    monkeypatch.setattr(gl, "_CHOSEN", None)  # as before any renderer opened in this process
    for k in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(k, raising=False)
    for k, v in environ.items():
        monkeypatch.setenv(k, v)
    assert gl.backend() == expected


def test_the_first_renderer_fixes_the_backend(monkeypatch):
    monkeypatch.setattr(gl, "_CHOSEN", "osmesa")
    monkeypatch.setenv("MUJOCO_GL", "egl")
    assert gl.backend() == "osmesa"
