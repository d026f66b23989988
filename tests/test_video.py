"""Videos of recorded trials (ssrl.video): frames, trail, panel, files, errors.

Small frames (160x120) and one frame per few control steps keep this file fast on 2 cores.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ssrl import video
from ssrl.engine.replay import RunData, StepView, replay_trial
from ssrl.experiments.exp1 import EXP1, Exp1Config, make_env, run_exp1

W, H = 160, 120
EVERY = 8  # control steps per frame in the rendered trial


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("video_run")
    config = Exp1Config(trials_per_phase=2, followers=("ssrl", "single"), checkpoint_every=2)
    run_exp1(config, out, workers=1, figures=False, quiet=True)
    return out


@pytest.fixture(scope="session")
def run(run_dir) -> RunData:
    return RunData(run_dir, EXP1)


@pytest.fixture(scope="session")
def rendered(run_dir, run, tmp_path_factory):
    """The last SSRL trial rendered to an MP4 and kept in memory."""
    trial = len(run.rows["ssrl"]) - 1
    out = tmp_path_factory.mktemp("video_out") / "ssrl_last.mp4"
    tv = video.render_trial(
        run, "ssrl", trial, out, width=W, height=H, every=EVERY, hold=0.5, keep_frames=True
    )
    return tv


def _blank(frame: np.ndarray) -> bool:
    return float(frame.std()) < 1.0


# -- frames, trail, replay -------------------------------------------------------------------


def test_frames_are_not_blank_and_change_as_the_cart_moves(rendered):
    frames = rendered.frames
    assert frames and all(f.shape == (H, W, 3) and f.dtype == np.uint8 for f in frames)
    assert not any(_blank(f) for f in frames)
    moved = np.hypot(*(rendered.replay.path[-1] - rendered.replay.path[0]))
    assert moved > 0.5  # the cart went somewhere, so the picture must change
    diff = np.abs(frames[-1].astype(int) - frames[0].astype(int)).sum(axis=2)
    assert (diff > 30).sum() > 50


def test_frame_count_follows_the_step_stride_and_hold(rendered):
    n_steps = rendered.replay.row["steps"]
    shown = video.frame_steps(n_steps, EVERY)
    assert shown[0] == 0 and shown[-1] == n_steps
    fps = 1.0 / (EVERY * 0.1)
    assert rendered.n_frames == len(shown) + round(0.5 * fps) == len(rendered.frames)


def test_replay_while_rendering_is_bit_exact(rendered):
    rep = rendered.replay
    assert np.array_equal(rep.final_position, rep.recorded_final_position)
    assert np.array_equal(rep.path.astype(np.float32), rep.recorded_path.astype(np.float32))


def test_written_video_decodes_with_the_expected_frames_and_size(rendered):
    assert rendered.path is not None and rendered.path.is_file()
    frames = video.read_video(rendered.path)
    assert frames.shape == (rendered.n_frames, H, W, 3)
    # The decoded video shows what was rendered (lossy, so only close on average).
    err = np.abs(frames[0].astype(int) - rendered.frames[0].astype(int)).mean()
    assert err < 8
    assert not list(rendered.path.parent.glob("*.partial"))


def test_trail_grows_in_the_scene(run):
    """Pixels that the trail changes: none at the start, more late in the trial than early."""
    env = make_env(run.config)
    trial = len(run.rows["ssrl"]) - 1
    n = run.rows["ssrl"][trial]["steps"]
    picks = {0: None, n // 4: None, n: None}
    with video.FrameRenderer(env.physics.model, W, H, "top_down", overlay=False) as fr:

        def on_step(physics, view):
            if view.step not in picks:
                fr.add_point(physics.data, view)
                return
            with_trail = fr.render(physics.data, view)
            n_geoms = fr.renderer.scene.ngeom
            kept, fr.trail = fr.trail, video.Trail()
            without = fr.render(physics.data, view)
            base_geoms = fr.renderer.scene.ngeom
            fr.trail = kept
            changed = (np.abs(with_trail.astype(int) - without.astype(int)).sum(axis=2) > 30).sum()
            picks[view.step] = (int(changed), n_geoms - base_geoms)

        replay_trial(run, "ssrl", trial, on_step=on_step, env=env)
    (px0, g0), (px_early, g_early), (px_late, g_late) = (picks[k] for k in sorted(picks))
    assert px0 == 0 and g0 == 0
    assert g_early >= 1 and g_late >= g_early
    assert px_late > px_early > 0


def test_trail_merges_straight_runs_and_splits_at_situation_changes():
    tr = video.Trail(tolerance=0.01, max_run=1000)
    for i in range(50):
        tr.add((0.05 * i, 0.0), 0)
    assert len(tr.segments()) == 1
    for i in range(50, 80):
        tr.add((0.05 * i, 0.0), 1)  # the segment into point 50 still has situation 0
    segs = tr.segments()
    assert [s for _, _, s in segs] == [0, 1]
    assert segs[0][1][0] == pytest.approx(0.05 * 50)
    # A circle: every recorded point stays within the tolerance of the drawn polyline.
    tr = video.Trail(tolerance=0.01)
    pts = [(3 * np.cos(a), 3 * np.sin(a)) for a in np.linspace(0, 2, 150)]
    for p in pts:
        tr.add(p, 2)
    segs = tr.segments()
    assert 3 < len(segs) < 60
    for p in pts:
        d = min(_dist_to_segment(np.array(p), a, b) for a, b, _ in segs)
        assert d <= 0.01 + 1e-9


def _dist_to_segment(p, a, b):
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-18), 0, 1)
    return float(np.hypot(*(p - (a + t * ab))))


def test_panel_and_grip_change_when_the_situation_changes():
    from ssrl.tasks import truck

    env = truck.load("push", task_kwargs={"random": 0})
    env.reset()
    post_a = np.zeros(9)
    post_a[0] = 1.0
    post_b = np.zeros(9)
    post_b[:2] = (0.2, 0.8)
    view_a = StepView(3, "up", "up", 0, post_a)
    view_b = StepView(3, "up", "right", 1, post_b)
    model = env.physics.model
    grip = model.name2id("follower_grip", "geom")
    own_rgba, own_matid = model.geom_rgba[grip].copy(), int(model.geom_matid[grip])
    cap = video.Caption("ssrl", 4, 0, 3)
    with video.FrameRenderer(model, W, H, "top_down") as fr:
        a = fr.render(env.physics.data, view_a, cap)
        grip_a = model.geom_rgba[grip].copy()
        fr.reset_trail()
        b = fr.render(env.physics.data, view_b, cap)
        grip_b = model.geom_rgba[grip].copy()
        fr.reset_trail()
        again = fr.render(env.physics.data, view_a, cap)
        x0, y0, x1, y1 = fr.overlay_box
    diff = np.abs(a.astype(int) - b.astype(int)).sum(axis=2)
    assert (diff[y0:y1, x0:x1] > 30).sum() > 20  # the panel's text and bars changed
    # ... and is a function of the view (within a fresh trial).
    assert np.array_equal(a[y0:y1, x0:x1], again[y0:y1, x0:x1])
    # The Follower's grip is painted in the selected situation's colour (hue, before lighting).
    ca, cb = video.situation_color(0), video.situation_color(1)
    assert np.allclose(grip_a[:3] / grip_a[:3].max(), np.array(ca) / max(ca), atol=1e-3)
    assert np.allclose(grip_b[:3] / grip_b[:3].max(), np.array(cb) / max(cb), atol=1e-3)
    # Closing restored the model's own colours (the grip has its material back).
    assert int(model.geom_matid[grip]) == own_matid >= 0
    assert np.array_equal(model.geom_rgba[grip], own_rgba)


def test_situation_palette_is_fixed_and_distinct():
    assert video.situation_color(0) == video.SITUATION_COLORS[0]
    assert video.situation_color(len(video.SITUATION_COLORS)) == video.SITUATION_COLORS[0]
    assert video.situation_color(-1) == video.NO_SITUATION
    assert len(set(video.SITUATION_COLORS)) == len(video.SITUATION_COLORS)


# -- render_run, files, trials ---------------------------------------------------------------


def test_render_run_writes_named_files_with_progress(run_dir, tmp_path, capsys):
    paths = video.render_run(
        run_dir, tmp_path, trials=[("single", 1)], width=W, height=H, every=20, hold=0
    )
    assert paths == [tmp_path / "single_trial0001_top_down.mp4"]
    assert video.read_video(paths[0]).shape[1:] == (H, W, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["single_trial0001_top_down.mp4"]
    err = capsys.readouterr().err
    assert "single trial    1" in err and "#" in err


def test_default_trials_pick_a_success_and_a_failure_per_phase():
    def row(trial, phase, success):
        return {"trial": trial, "phase": phase, "success": success}

    rows = {
        "ssrl": [row(0, 0, 0), row(1, 0, 1), row(2, 0, 0), row(3, 1, 0), row(4, 1, 0)],
        "single": [row(0, 0, 1), row(1, 0, 1), row(2, 1, 1), row(3, 1, 0)],
    }
    picks = video.default_trials(SimpleNamespace(rows=rows))
    expected = [("ssrl", 1), ("ssrl", 2), ("ssrl", 4), ("single", 1), ("single", 2)]
    assert picks == [*expected, ("single", 3)]


def test_parse_trials(run):
    n = len(run.rows["ssrl"])
    assert video.parse_trials("ssrl:1, single:0", run) == [("ssrl", 1), ("single", 0)]
    assert video.parse_trials("2", run) == [("ssrl", 2), ("single", 2)]
    assert video.parse_trials("ssrl:2,2", run) == [("ssrl", 2), ("single", 2)]
    with pytest.raises(ValueError, match="unknown follower 'nobody'"):
        video.parse_trials("nobody:1", run)
    with pytest.raises(ValueError, match=rf"trial {n} is out of range .*0\.\.{n - 1}"):
        video.parse_trials(f"ssrl:{n}", run)
    with pytest.raises(ValueError, match="out of range"):
        video.parse_trials("-1", run)
    with pytest.raises(ValueError, match="bad trial"):
        video.parse_trials("ssrl:one", run)
    with pytest.raises(ValueError, match="empty item"):
        video.parse_trials("1,,2", run)


@pytest.mark.parametrize(
    ("width", "height", "match"),
    [
        (0, 120, "width must be > 0"),
        (160, -4, "height must be > 0"),
        (1920, 1080, "off-screen buffer 1280x720"),
        (1282, 720, "off-screen buffer"),
        (161, 120, "width must be even"),
        (160.0, 120, "width must be an integer"),
    ],
)
def test_bad_sizes_are_clear_errors(run_dir, tmp_path, width, height, match):
    with pytest.raises(ValueError, match=match):
        video.render_run(run_dir, tmp_path, width=width, height=height)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("fps", [0, -10, float("nan"), float("inf")])
def test_bad_fps_is_a_clear_error(run_dir, tmp_path, fps):
    with pytest.raises(ValueError, match="fps must be"):
        video.render_run(run_dir, tmp_path, fps=fps, width=W, height=H)


def test_bad_camera_and_trials_are_clear_errors(run_dir, tmp_path):
    with pytest.raises(ValueError, match="unknown camera 'side'.*top_down, overview, chase"):
        video.render_run(run_dir, tmp_path, camera="side", width=W, height=H)
    with pytest.raises(ValueError, match="unknown follower 'oracle'"):
        video.render_run(run_dir, tmp_path, trials=[("oracle", 0)], width=W, height=H)
    with pytest.raises(ValueError, match="out of range"):
        video.render_run(run_dir, tmp_path, trials=[("ssrl", 10_000)], width=W, height=H)
    with pytest.raises(FileNotFoundError, match="not a run folder"):
        video.render_run(tmp_path / "nothing", tmp_path, width=W, height=H)
    assert not list(tmp_path.iterdir())


def test_video_main_reports_errors_and_writes_files(run_dir, tmp_path, capsys):
    assert video.video_main(str(run_dir), str(tmp_path), "ssrl:999", "top_down", W, H, None) == 2
    assert "out of range" in capsys.readouterr().err
    assert video.video_main(str(run_dir), str(tmp_path), None, "top_down", 0, H, None) == 2
    assert "width must be > 0" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


# -- the writer never leaves an empty or partial file ----------------------------------------


def test_video_file_is_renamed_into_place_only_when_complete(tmp_path):
    path = tmp_path / "clip.mp4"
    frame = np.full((H, W, 3), 90, np.uint8)
    vf = video.VideoFile(path, fps=10)
    for _ in range(3):
        vf.add(frame)
    assert not path.exists()  # still encoding under a hidden name
    assert vf.close() == path
    assert video.read_video(path).shape == (3, H, W, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]

    aborted = tmp_path / "aborted.mp4"
    vf = video.VideoFile(aborted, fps=10)
    vf.add(frame)
    vf.abort()
    bad = tmp_path / "bad.mp4"
    vf = video.VideoFile(bad, fps=10)
    vf.add(frame)
    with pytest.raises(RuntimeError, match="writing the video failed"):
        for _ in range(50):  # a frame of another size makes the encoder fail
            vf.add(np.zeros((H // 2, W, 3), np.uint8))
        vf.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]


def test_a_failure_mid_video_leaves_no_file(run, tmp_path, monkeypatch):
    real_render = video.FrameRenderer.render
    calls = []

    def failing_render(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt  # e.g. the user pressing Ctrl-C while rendering
        return real_render(self, *args, **kwargs)

    monkeypatch.setattr(video.FrameRenderer, "render", failing_render)
    out = tmp_path / "ssrl_trial0000_top_down.mp4"
    with pytest.raises(KeyboardInterrupt):
        video.render_trial(run, "ssrl", 0, out, width=W, height=H, every=20)
    assert len(calls) == 3
    assert not list(tmp_path.iterdir())


# -- no OpenGL: a clear error, fast, and no file ---------------------------------------------

_NO_GL_SCRIPT = textwrap.dedent(
    """
    import sys
    from ssrl import video
    try:
        video.render_run(sys.argv[1], sys.argv[2], trials=[("ssrl", 0)], width=160, height=120)
    except video.RenderingUnavailable as e:
        print("UNAVAILABLE", e)
        sys.exit(0)
    print("RENDERED")
    sys.exit(1)
    """
)


@pytest.mark.parametrize(
    "forced",
    [
        # EGL that cannot start: no vendor library for libglvnd (as without libegl-mesa0) and a
        # device that does not exist; either alone is enough.
        {
            "MUJOCO_GL": "egl",
            "__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent/egl.json",
            "MUJOCO_EGL_DEVICE_ID": "999",
        },
        {"MUJOCO_GL": "no-such-backend"},
    ],
    ids=["egl-unavailable", "invalid-backend"],
)
def test_unavailable_backend_is_a_clear_error(run_dir, tmp_path, forced):
    env = {k: v for k, v in os.environ.items() if k not in ("PYOPENGL_PLATFORM", "DISPLAY")}
    env.update(forced)
    out = tmp_path / "videos"
    proc = subprocess.run(
        [sys.executable, "-c", _NO_GL_SCRIPT, str(run_dir), str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,  # never hangs
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.startswith("UNAVAILABLE")
    for hint in ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "MUJOCO_GL=osmesa"):
        assert hint in proc.stdout
    assert not out.exists() or not list(out.iterdir())


# -- the benchmark row -----------------------------------------------------------------------


def test_bench_video_pipeline_reports_a_ratio():
    from ssrl.tools.bench import bench_video_pipeline

    row = bench_video_pipeline(frames=4, width=W, height=H, rounds=1)
    assert row.unit == "fps" and row.target == ">= 0.8"
    assert row.measured > 0 and row.baseline > 0
    assert row.ratio == pytest.approx(row.measured / row.baseline)


def test_ssrl_video_renders_a_play_session_exactly_as_recorded(tmp_path):
    """A play session is a run folder `ssrl video` reads: its trial re-simulates to the recorded
    end, with the person's commands, and renders."""
    from ssrl.play.session import PlayConfig, PlaySession
    from ssrl.video.trial import default_trials, render_trial

    s = PlaySession(PlayConfig(schedule="free", time_limit=4.0), tmp_path / "alice")
    s.start_trial()
    while s.running:
        s.step(4, (0.2, 3.0))  # steer a little left, push
    s.close()
    run = tmp_path / "alice"
    video = render_trial(run, "ssrl", 0, keep_frames=True, width=160, height=120, every=10)
    assert np.array_equal(video.replay.final_position, video.replay.recorded_final_position)
    assert video.n_frames >= 2 and video.frames[0].shape == (120, 160, 3)
    from ssrl.engine.replay import RunData
    from ssrl.play.replay import PLAY

    assert default_trials(RunData(run, PLAY)) == [("ssrl", 0)]
