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
* One `OffscreenRenderer` (the part of `mujoco.Renderer` used here) per process and model,
  reused for every trial; dm_control's own renderer is never opened (mixing the two broke
  EGL). Shadows and reflections are off: on software GL (Mesa llvmpipe) they cost about 3x
  the rendering time, and the top-down view reads as well without them.
* Frames are encoded by `mediapy.write_video` (H.264, yuv420p, so width and height must be
  even) with imageio-ffmpeg's bundled ffmpeg, in a background thread fed through a short
  queue, so encoding overlaps rendering. Each video is written to a hidden ``.partial`` name and
  renamed into place once ffmpeg has finished: a failure never leaves an empty or partial
  ``.mp4``.
* The text panel is drawn into the numpy frame with Pillow (already installed as a dependency
  of matplotlib), one small alpha mask per distinct string, cached.
* If the OpenGL backend cannot start, `RenderingUnavailable` says what to install.

* Nothing sets `MUJOCO_GL`: the OpenGL backend is chosen when the first renderer opens
  (`ssrl.engine.gl`: a user's `MUJOCO_GL`, else GLFW with a display, else EGL), so importing
  this package, MuJoCo or the tasks loads no OpenGL library.

The package by responsibility: `gl` (backend choice, `OffscreenRenderer`), `overlay` (palette
and text panel), `scene` (`FrameRenderer`, `Trail`), `encode` (`VideoFile`, `read_video`,
`write_still`), `trial` (`render_trial`, `render_run`, `video_main`). The benchmark row is
`ssrl.tools.bench.bench_video_pipeline`.
"""

from ssrl.engine.gl import OffscreenRenderer, RenderingUnavailable, backend
from ssrl.video.encode import VideoFile, check_fps, read_video, write_still
from ssrl.video.overlay import NO_SITUATION, SITUATION_COLORS, Caption, situation_color
from ssrl.video.scene import (
    CAMERAS,
    MAX_HEIGHT,
    MAX_WIDTH,
    FrameRenderer,
    Trail,
    check_camera,
    check_size,
)
from ssrl.video.trial import (
    TrialVideo,
    check_trials,
    default_trials,
    frame_steps,
    parse_trials,
    render_run,
    render_trial,
    video_main,
    video_name,
)

__all__ = [
    "CAMERAS",
    "MAX_HEIGHT",
    "MAX_WIDTH",
    "NO_SITUATION",
    "SITUATION_COLORS",
    "Caption",
    "FrameRenderer",
    "OffscreenRenderer",
    "RenderingUnavailable",
    "Trail",
    "TrialVideo",
    "VideoFile",
    "backend",
    "check_camera",
    "check_fps",
    "check_size",
    "check_trials",
    "default_trials",
    "frame_steps",
    "parse_trials",
    "read_video",
    "render_run",
    "render_trial",
    "situation_color",
    "video_main",
    "video_name",
    "write_still",
]
