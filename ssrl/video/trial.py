"""Rendering a recorded trial (replayed exactly) and the chosen trials of a run folder."""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ssrl.engine.gl import RenderingUnavailable, import_mujoco, unavailable
from ssrl.storage import read_json
from ssrl.video.encode import VideoFile, check_fps
from ssrl.video.overlay import Caption
from ssrl.video.scene import FrameRenderer, check_camera, check_size

if TYPE_CHECKING:
    from ssrl.engine.replay import Replay, RunData


def _import_replay():
    """Imports the replay layer and the task; dm_control refuses an invalid MUJOCO_GL on import."""
    import_mujoco()
    try:
        # dm_control reads MUJOCO_GL at import: imported after import_mujoco() has checked it.
        from ssrl.engine import replay
        from ssrl.tasks import truck  # noqa: F401  (imports dm_control)
    except (ImportError, RuntimeError) as e:
        if any(k in str(e) for k in ("EGL", "OpenGL", "OSMesa", "GLFW", "MUJOCO_GL", "PYOPENGL")):
            raise unavailable(e) from e
        raise
    return replay


def _open_run(run: RunData | str | os.PathLike) -> RunData:
    """`run` opened for replay as what its config.json says it is: an Experiment 1 run, or a
    play session (a person as the Leader)."""
    replay = _import_replay()
    if isinstance(run, replay.RunData):
        return run
    # Import dm_control: only after _import_replay has checked MUJOCO_GL.
    from ssrl.experiments.exp1 import EXP1
    from ssrl.play.replay import PLAY

    config = Path(run) / "config.json"
    kind = read_json(config).get("experiment") if config.exists() else None
    return replay.RunData(run, PLAY if kind == PLAY.name else EXP1)


def _replay(run: RunData):
    """The replay of `run`'s trials: a play session's feeds the person's recorded commands."""
    if run.experiment.name == "play":
        from ssrl.play.replay import replay_play_view  # imported with _open_run's PLAY

        return replay_play_view
    return _import_replay().replay_trial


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
    run = _open_run(run)
    row = run.row(follower, trial)  # validates follower and trial
    run.steps(follower)
    env = env or run.experiment.make_env(run.config)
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
        rep = _replay(run)(run, follower, trial, on_step=on_step, env=env)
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
    run = _open_run(run_dir)
    chosen = check_trials(run, default_trials(run) if trials is None else trials)
    env = run.experiment.make_env(run.config)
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


# Frames per second of the whole pipeline at 640x480 on two CPU cores (BENCHMARKS.md's video
# row: about 20), for the estimate a default job announces; the cost grows with the pixels.
FRAMES_PER_SECOND_640x480 = 20.0


@dataclass(frozen=True)
class VideoOptions:
    """What `ssrl video` renders and how: the options of `video_main`."""

    trials: str | None = None
    """Which trials: FOLLOWER:TRIAL or TRIAL (every Follower) items, e.g. ssrl:12,single:40 or
    12,40; none given: a success and a failure per Follower and phase."""
    camera: str = "top_down"
    """The camera: top_down, overview or chase."""
    width: int = 640
    """Frame width in pixels, even, at most MAX_WIDTH (1280)."""
    height: int = 480
    """Frame height in pixels, even, at most MAX_HEIGHT (720)."""
    fps: float | None = None
    """Frames per second of the MP4, > 0; none given: real time (10 fps, a frame per decision)."""


def estimate_seconds(run: RunData, pairs: Sequence[tuple[str, int]], width: int, height: int):
    """Rough rendering time of `pairs`: their frames at the pipeline's measured rate."""
    frames = sum(int(run.row(f, t)["steps"]) + 1 + 10 for f, t in pairs)  # + the held second
    return frames / FRAMES_PER_SECOND_640x480 * (width * height) / (640 * 480)


def announce(run: RunData, pairs: Sequence[tuple[str, int]], out: str, width: int, height: int):
    """Says on stderr what a default job renders and about how long it takes."""
    seconds = estimate_seconds(run, pairs, width, height)
    took = f"{seconds / 60:.0f} min" if seconds >= 90 else f"{seconds:.0f} s"
    print(
        f"ssrl video: rendering {len(pairs)} trials ({len(run.rows)} Followers, a success and a "
        f"failure per phase) at {width}x{height} into {out}/, about {took}; --trials picks "
        "others",
        file=sys.stderr,
        flush=True,
    )


def video_main(
    run_dir: str,
    out: str | None,
    trials: str | None,
    camera: str = VideoOptions.camera,
    width: int = VideoOptions.width,
    height: int = VideoOptions.height,
    fps: float | None = VideoOptions.fps,
) -> int:
    """`ssrl video`: renders trials of a run; prints the files written. Returns the exit code
    (0 done, 2 bad arguments or run folder, 3 no off-screen rendering)."""
    out = out or "videos"
    try:
        check_size(width, height)
        check_fps(fps)
        check_camera(camera)
        if Path(out).exists() and not Path(out).is_dir():
            raise NotADirectoryError(f"--out {out}: is a file, not a folder")
        rd = Path(run_dir)
        if rd.exists() and not rd.is_dir():
            raise NotADirectoryError(f"{rd}: is a file, not a run folder")
        if not (rd / "trials.csv").exists() and (rd / "config.json").exists():
            raise FileNotFoundError(f"{rd}: the run has not finished (no trials.csv)")
        run = _open_run(rd)
        if trials is None:
            pairs = check_trials(run, default_trials(run))
            announce(run, pairs, out, width, height)
        else:
            pairs = parse_trials(trials, run)
        paths = render_run(run_dir, out, pairs, camera, width, height, fps)
    except RenderingUnavailable as e:
        print(f"ssrl video: error: {e}", file=sys.stderr)
        return 3
    except (ValueError, FileNotFoundError, NotADirectoryError) as e:
        print(f"ssrl video: error: {e}", file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    return 0
