"""`ssrl bench`: costs measured side by side in one run, reported as medians and ratios.

Each row times a piece of the pipeline and the raw MuJoCo physics it wraps, interleaved round
by round so that both see the same machine load, and reports the ratio of the medians.
"""

from __future__ import annotations

import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import mujoco
import numpy as np

from ssrl.engine.replay import StepView
from ssrl.engine.rollout import run_trial
from ssrl.engine.stepper import StepBuffer, Stepper
from ssrl.engine.timing import BenchRow, interleaved, side_by_side
from ssrl.experiments.exp1 import Exp1Config, Exp1Member, run_exp1
from ssrl.experiments.sweep import run_sweep
from ssrl.followers.base import TrialOutcome
from ssrl.followers.modular import make_follower
from ssrl.leader import PDLeader
from ssrl.provenance import provenance
from ssrl.storage import atomic_write_json
from ssrl.studies.physics import bench_physics_per_second
from ssrl.tools.costs import bench_checkpoint as checkpoint_row
from ssrl.tools.profile_agents import PAPER_FOLLOWERS, replayer
from ssrl.video import Caption, FrameRenderer, VideoFile, check_size

_ACTION = (0.2, 3.0, 0.2, 3.0)  # both agents pushing and turning: a typical control step


def raw_physics(env) -> tuple[Callable[[int], None], int]:
    """The baseline of the physics rows: `run(n)` resets a bare MjData of the environment's
    model and calls mj_step for n control steps' worth of substeps; and the substep count."""
    model = env.physics.model.ptr
    data = mujoco.MjData(model)
    n_sub = round(env.control_timestep() / model.opt.timestep)

    def run(steps: int) -> None:
        mujoco.mj_resetData(model, data)
        data.ctrl[:] = _ACTION
        for _ in range(steps):
            mujoco.mj_step(model, data, n_sub)

    return run, n_sub


def bench_env_step(steps: int = 400, rounds: int = 9) -> BenchRow:
    """One `env.step()` against `mj_step` called for the same number of substeps."""
    from ssrl.tasks import truck

    env = truck.load("push", task_kwargs={"random": 0})
    raw, n_sub = raw_physics(env)
    action = np.array(_ACTION)

    def run_env() -> None:
        env.reset()
        for _ in range(steps):
            if env.step(action).last():
                env.reset()

    def run_raw() -> None:
        raw(steps)

    return side_by_side(
        f"env.step() vs {n_sub} x mj_step", run_env, run_raw, steps, rounds, "us", "<= 1.3"
    )


def bench_stepper(steps: int = 400, rounds: int = 9) -> BenchRow:
    """One control step of `Stepper.step` on its lean path (both agents' commands in, the
    Follower's view out: the Leader's PD law, the task's step, the fault check, the path
    record) against `mj_step` for the same substeps. The Follower's action is fixed."""
    from ssrl.tasks import truck

    env = truck.load("push", task_kwargs={"random": 0})
    stepper = Stepper(env, PDLeader(env.task.goals), StepBuffer({}, capacity=steps))
    raw, n_sub = raw_physics(env)
    follower_action = _ACTION[2:]

    def run_stepper() -> None:
        stepper.reset()
        for t in range(steps):
            if not stepper.step(stepper.observe(t), "up", follower_action) or stepper.last():
                stepper.reset()

    def run_raw() -> None:
        raw(steps)

    return side_by_side(
        f"Stepper.step (lean: Leader, task step, fault check, path) vs {n_sub} x mj_step",
        run_stepper,
        run_raw,
        steps,
        rounds,
        "us",
        "below the env_step row (it also runs the Leader and builds the view)",
    )


def bench_follower_decision(rounds: int = 9) -> BenchRow:
    """One SSRL decision (predict, recognise, learn, act) against one control step of physics.

    The Follower replays a recorded stream of observations, so only its own cost is timed.
    """
    from ssrl.tasks import truck

    env = truck.load("push", task_kwargs={"random": 0})
    leader = PDLeader(env.task.goals)
    raw, _ = raw_physics(env)

    class Recorder:
        def __init__(self, inner):
            self.inner, self.name, self.listens, self.obs = inner, inner.name, False, []

        def begin_trial(self, trial):
            self.inner.begin_trial(trial)

        def act(self, obs):
            self.obs.append(obs)
            return self.inner.act(obs)

        def end_trial(self, obs, outcome):
            self.inner.end_trial(obs, outcome)

        def info(self):
            return self.inner.info()

    rec = Recorder(make_follower("ssrl", env.task.goals, seed=0))
    for i, goal in enumerate(["up", "upper_right", "right"] * 3):
        run_trial(env, leader, rec, goal, trial=i)
    stream = rec.obs[-480:]
    outcome = TrialOutcome(False, 160, "time_limit")

    def run_follower() -> None:
        f = rec.inner
        f.begin_trial(0)
        for o in stream:
            f.act(o)
        f.end_trial(stream[-1], outcome)

    def run_raw() -> None:
        raw(len(stream))

    return side_by_side(
        "SSRL decision vs one control step of physics",
        run_follower,
        run_raw,
        len(stream),
        rounds,
        "us",
        "<= 0.1",
    )


def bench_exp1(trials_per_phase: int = 10, rounds: int = 3) -> BenchRow:
    """A whole (reduced) Experiment 1, three Followers in one process, per control step,
    against raw physics for the same number of control steps."""
    from ssrl.tasks import truck

    # The three Followers BENCHMARKS.md measured (the default list has grown since).
    config = Exp1Config(
        trials_per_phase=trials_per_phase,
        checkpoint_every=10**6,
        followers=("ssrl", "single", "oracle"),
    )
    env = truck.load("push")
    raw, _ = raw_physics(env)
    steps = [0]

    def run_exp() -> None:
        with tempfile.TemporaryDirectory() as d:
            run_exp1(config, d, workers=1, figures=False, quiet=True, fresh=True)
            import csv

            with open(f"{d}/trials.csv") as f:
                steps[0] = sum(int(r["steps"]) for r in csv.DictReader(f))

    def run_raw() -> None:
        raw(steps[0])

    return side_by_side(
        f"Experiment 1 ({trials_per_phase} trials/phase, {len(config.followers)} followers, "
        "1 process) per control step vs physics",
        run_exp,
        run_raw,
        lambda: steps[0],
        rounds,
        "us",
        "<= 1.3 (issue 12)",
    )


_EXP1_LINE: dict[tuple[int, int, int], dict[str, float]] = {}


def exp1_line(small: int = 2, large: int = 100, rounds: int = 3) -> dict[str, float]:
    """A line through the costs of two whole Experiment 1 runs (ssrl, single, oracle; one
    process; `small` and `large` trials per phase), each run interleaved round by round with
    raw physics for its control steps: the run's cost per control step once its fixed costs
    are amortized (the slope), those fixed costs (the intercept: building the environments,
    the run folder, summary and figures-free finish), and the physics per control step.
    Medians over rounds; measured once per argument set and shared by the rows below."""
    key = (small, large, rounds)
    if key in _EXP1_LINE:
        return _EXP1_LINE[key]
    import csv

    from ssrl.tasks import truck

    raw, _ = raw_physics(truck.load("push"))
    samples: dict[int, list[tuple[float, float, int]]] = {small: [], large: []}
    trials: dict[int, int] = {}  # rows of trials.csv: every Follower's trials
    for _ in range(rounds):
        for tpp in (small, large):
            config = Exp1Config(
                trials_per_phase=tpp, checkpoint_every=10**6, followers=("ssrl", "single", "oracle")
            )
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                run_exp1(config, d, workers=1, figures=False, quiet=True, fresh=True)
                t_run = time.perf_counter() - t0
                with open(f"{d}/trials.csv") as f:
                    rows = list(csv.DictReader(f))
            steps = sum(int(r["steps"]) for r in rows)
            trials[tpp] = len(rows)
            t0 = time.perf_counter()
            raw(steps)
            samples[tpp].append((t_run, time.perf_counter() - t0, steps))
    t_small, t_large = (statistics.median(r[0] for r in samples[n]) for n in (small, large))
    n_small, n_large = (statistics.median(r[2] for r in samples[n]) for n in (small, large))
    phys = statistics.median(r[1] / r[2] for n in (small, large) for r in samples[n])
    per_step = (t_large - t_small) / (n_large - n_small)
    out = {
        "small": small,
        "large": large,
        "per_step": per_step,
        "fixed": t_small - per_step * n_small,
        "physics": phys,
        "steps_large": n_large,
        "trials_large": trials[large],  # every Follower's, as steps_large counts
    }
    _EXP1_LINE[key] = out
    return out


def bench_exp1_amortized() -> BenchRow:
    """A whole Experiment 1's cost per control step with its fixed costs amortized (the slope
    of `exp1_line`), against raw physics per control step."""
    line = exp1_line()
    return BenchRow(
        name=f"Experiment 1 run per control step, fixed costs apart (slope {line['small']} -> "
        f"{line['large']} trials/phase; ssrl, single, oracle; 1 process) vs physics",
        unit="us",
        measured=line["per_step"] * 1e6,
        baseline=line["physics"] * 1e6,
        ratio=line["per_step"] / line["physics"],
        target="<= 1.3",
    )


def bench_exp1_fixed() -> BenchRow:
    """The fixed costs of one Experiment 1 run (three Followers: environments, run folder,
    summary; the intercept of `exp1_line`), against the physics of the large run."""
    line = exp1_line()
    physics = line["physics"] * line["steps_large"]
    return BenchRow(
        name=f"Experiment 1 fixed costs per run (environments, run folder, summary) vs the "
        f"physics of a {line['large']}-trials/phase run",
        unit="ms",
        measured=line["fixed"] * 1e3,
        baseline=physics * 1e3,
        ratio=line["fixed"] / physics,
        target="its own row (amortized at paper scale)",
    )


def bench_exp1_paper(trials: int = 4000) -> BenchRow:
    """One Follower's `trials` trials at paper scale, from `exp1_line`: a third of the fixed
    costs plus the slope times the control steps (at the large run's steps per trial),
    against the bare physics of those control steps. An estimate: the command it stands
    for, `ssrl exp1`, takes minutes."""
    line = exp1_line()
    steps = trials * line["steps_large"] / line["trials_large"]
    wall = line["fixed"] / 3 + line["per_step"] * steps
    physics = line["physics"] * steps
    return BenchRow(
        name=f"paper-scale Experiment 1, one Follower, {trials} trials ({steps:.0f} control "
        "steps, from the line above) vs their bare physics",
        unit="s",
        measured=wall,
        baseline=physics,
        ratio=wall / physics,
        target="<= 1.3",
    )


def bench_exp1_trials(trials_per_phase: int = 10) -> BenchRow:
    """Experiment 1's trials (ssrl, single, oracle) on the stepper's lean path per control step,
    against raw physics for each trial's control steps; the same trials through `env.step`
    (the path before the lean one) run beside them, trial by trial in alternating order, on a
    second, identical member whose results must be equal. Medians over trials of the per-trial
    costs per step; the name carries the `env.step` path's ratio from the same run. Trials
    only: a run's fixed costs (building the environments, the run folder's writes) are out."""
    import time

    config = Exp1Config(trials_per_phase=trials_per_phase)
    lean_t, full_t, raw_t = [], [], []
    for name in ("ssrl", "single", "oracle"):
        lean, full = Exp1Member(config, name), Exp1Member(config, name)
        full.stepper = Stepper(full.env, full.stepper.leader, full.buffer, lean=False)
        raw, _ = raw_physics(lean.env)
        for trial in range(len(lean.plans)):
            times, rows = {}, {}
            for member in (lean, full) if trial % 2 == 0 else (full, lean):
                t0 = time.perf_counter()
                rows[member is lean], _ = member.run_trial(trial)
                times[member is lean] = time.perf_counter() - t0
            if rows[True] != rows[False]:
                raise AssertionError(f"lean and env.step trials differ: {rows}")
            n = rows[True]["steps"]
            if n == 0:
                continue
            t0 = time.perf_counter()
            raw(n)
            raw_t.append((time.perf_counter() - t0) / n * 1e6)
            lean_t.append(times[True] / n * 1e6)
            full_t.append(times[False] / n * 1e6)
    m_lean, m_full, m_raw = (statistics.median(t) for t in (lean_t, full_t, raw_t))
    return BenchRow(
        name=f"Experiment 1 trials ({trials_per_phase}/phase; ssrl, single, oracle) on the lean "
        f"stepper per control step vs physics (through env.step: {m_full / m_raw:.2f})",
        unit="us",
        measured=m_lean,
        baseline=m_raw,
        ratio=m_lean / m_raw,
        target="<= 1.3 (issue 12)",
    )


def bench_exp1_python(trials: int = 24, rounds: int = 3) -> BenchRow:
    """Experiment 1's trials (ssrl, single, oracle) with the physics step made a no-op, per
    control step, against a control step of raw physics: the Python of a run's step (the
    stepper and the task's calls around the physics, the Leader, the trial loop and its
    records, the Follower's decision) with no physics in it. The cart stands still, so every
    trial runs to its time limit. What the whole run costs above this and the bare physics is
    the physics inside a run (the legacy split step, caches the Python shares with it)."""
    config = Exp1Config(trials_per_phase=trials)
    members = [Exp1Member(config, name) for name in ("ssrl", "single", "oracle")]
    physics_type = type(members[0].env.physics)
    raw, _ = raw_physics(members[0].env)

    def run(member: Exp1Member) -> tuple[float, int]:
        t0, steps = time.perf_counter(), 0
        for trial in range(trials):
            row, _ = member.run_trial(trial)
            steps += row["steps"]
        return time.perf_counter() - t0, steps

    for member in members:
        run(member)  # warm-up: the kernels' first calls, the first trials' allocations
    physics_step = physics_type.step
    times, raw_t = [], []
    try:
        for _ in range(rounds):
            physics_type.step = lambda self, nstep=1: None  # the cart stands still
            spent = [run(member) for member in members]
            physics_type.step = physics_step
            steps = sum(n for _, n in spent)
            times.append(sum(t for t, _ in spent) / steps)
            t0 = time.perf_counter()
            raw(steps // len(members))
            raw_t.append((time.perf_counter() - t0) / (steps // len(members)))
    finally:
        physics_type.step = physics_step
    measured, baseline = statistics.median(times) * 1e6, statistics.median(raw_t) * 1e6
    return BenchRow(
        name="Experiment 1 trials (ssrl, single, oracle) with the physics a no-op: the Python "
        "of a run's control step vs one control step of physics",
        unit="us",
        measured=measured,
        baseline=baseline,
        ratio=measured / baseline,
        target="<= 0.3 leaves the physics its 1.0 of the whole run's 1.3",
    )


def _exp1_physics_round(trials_per_phase: int) -> tuple[float, float, float]:
    """One round of `bench_exp1_physics`: us per control step of (the run's physics timed in
    place, bare mj_step replaying the run's controls, the baseline), on fresh members."""
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    config = Exp1Config(trials_per_phase=trials_per_phase)
    members = [Exp1Member(config, name) for name in ("ssrl", "single", "oracle")]
    physics_type = type(members[0].env.physics)
    raw, _ = raw_physics(members[0].env)
    physics_step = physics_type.step
    trial: dict = {}
    spent = 0.0

    def timed_step(self, nstep: int = 1) -> None:
        nonlocal spent
        model, data = self._raw_model, self._raw_data
        if "start" not in trial:  # the trial's first step: its start state, as it stepped
            trial["start"] = np.empty(mujoco.mj_stateSize(model, spec))
            mujoco.mj_getState(model, data, trial["start"], spec)
            trial["model"], trial["data"], trial["nstep"] = model, data, nstep
        trial["ctrls"].append(data.ctrl.copy())
        t0 = time.perf_counter()
        physics_step(self, nstep)
        spent += time.perf_counter() - t0

    recorded = []
    physics_type.step = timed_step
    try:
        for member in members:
            for t in range(len(member.plans)):
                trial.clear()
                trial["ctrls"] = []
                member.run_trial(t)
                if "start" in trial:
                    final = np.empty_like(trial["start"])
                    mujoco.mj_getState(trial["model"], trial["data"], final, spec)
                    recorded.append({**trial, "final": final})
    finally:
        physics_type.step = physics_step
    steps = sum(len(r["ctrls"]) for r in recorded)
    data = mujoco.MjData(recorded[0]["model"])
    replay = 0.0
    for r in recorded:
        model = r["model"]
        mujoco.mj_setState(model, data, r["start"], spec)
        mujoco.mj_forward(model, data)
        t0 = time.perf_counter()
        for ctrl in r["ctrls"]:
            data.ctrl[:] = ctrl
            mujoco.mj_step(model, data, r["nstep"])
        replay += time.perf_counter() - t0
        final = np.empty_like(r["final"])
        mujoco.mj_getState(model, data, final, spec)
        if final.tobytes() != r["final"].tobytes():
            raise AssertionError("the bare replay did not reproduce a trial of the run")
    t0 = time.perf_counter()
    raw(steps)
    bare = time.perf_counter() - t0
    return spent / steps * 1e6, replay / steps * 1e6, bare / steps * 1e6


def bench_exp1_physics(trials_per_phase: int = 10, rounds: int = 3) -> BenchRow:
    """Where the whole run's physics goes: the physics of Experiment 1's trials (ssrl, single,
    oracle) timed in place (each `Physics.step` of the run wrapped with a timer), against the
    baseline of every physics row (`raw_physics`: mj_step at one constant action from a
    reset) for as many control steps. The name carries a third time, bare mj_step replaying
    the run's own controls from its own trial-start states (it reproduces every trial's final
    state bit for bit, or the row refuses): the physics the run's states cost with no Python
    between the steps. In-place minus replay is what running inside the trial loop adds to
    the physics; replay minus baseline is the run's states costing more than the baseline's."""
    in_run, replayed, bare = zip(
        *(_exp1_physics_round(trials_per_phase) for _ in range(rounds)), strict=True
    )
    measured, baseline = statistics.median(in_run), statistics.median(bare)
    return BenchRow(
        name="Experiment 1's physics timed in place (ssrl, single, oracle) vs bare physics; "
        "bare mj_step replaying the run's own controls from its states: "
        f"{statistics.median(replayed) / baseline:.2f}",
        unit="us",
        measured=measured,
        baseline=baseline,
        ratio=measured / baseline,
        target="none: it splits the whole run's physics share (run's states vs in the loop)",
    )


# -- the video pipeline and the sweep -------------------------------------------------------


def _bench_states(frames: int):
    """`frames` states of a cart driven in a curve, and step views whose situation switches."""
    from ssrl.tasks import truck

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
    against bare `OffscreenRenderer` rendering of the same states, same camera, resolution and
    scene flags (shadows off), interleaved round by round; medians."""

    check_size(width, height)
    if frames < 2 or rounds < 1:
        raise ValueError(f"frames must be >= 2 and rounds >= 1, got {frames}, {rounds}")
    env, qpos, views = _bench_states(frames)
    model = env.physics.model.ptr
    data = mujoco.MjData(model)
    caption = Caption("ssrl", 7, 1, 3)
    fr = FrameRenderer(model, width, height, "top_down")
    bare = fr.renderer  # the same OffscreenRenderer, without trail, colours, panel or encoder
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
            t_pipe, t_raw = interleaved(pipeline, raw, rounds)
        finally:
            fr.close()
    pipe_fps = frames / statistics.median(t_pipe)
    raw_fps = frames / statistics.median(t_raw)
    return BenchRow(
        name=f"video pipeline vs bare OffscreenRenderer, {width}x{height}, {frames} frames",
        unit="fps",
        measured=pipe_fps,
        baseline=raw_fps,
        ratio=pipe_fps / raw_fps,
        target=">= 0.8",
    )


def bench_sweep(n_seeds: int = 4, trials_per_phase: int = 10, rounds: int = 2) -> BenchRow:
    """Sweep throughput in seeds per minute, 2 local workers against 1, at a small fixed scale.

    All three followers, figures off (drawn once, in the driver, after the parallel part). The
    times include starting the worker processes, as a user's sweep does.
    """

    def sweep(workers: int) -> None:
        with tempfile.TemporaryDirectory() as d:
            run_sweep(
                "exp1",
                f"0-{n_seeds - 1}",
                d,
                workers=workers,
                trials_per_phase=trials_per_phase,
                followers=("ssrl", "single", "oracle"),
                figures=False,
                quiet=True,
            )

    t1, t2 = interleaved(lambda: sweep(1), lambda: sweep(2), rounds)
    one = n_seeds / (statistics.median(t1) / 60)
    two = n_seeds / (statistics.median(t2) / 60)
    return BenchRow(
        name=f"sweep exp1 ({n_seeds} seeds, {trials_per_phase} trials/phase, 3 followers): "
        "2 workers vs 1",
        unit="seeds/min",
        measured=two,
        baseline=one,
        ratio=two / one,
        target=">= 1.8 on 2 cores",
    )


def bench_physics() -> BenchRow:
    """One simulated second of bare mj_step: the chosen set-up against the old 5 ms one."""

    return bench_physics_per_second()


def bench_checkpoint() -> BenchRow:
    """A checkpoint write at trial ~4000 against one at trial ~400 of the same run."""
    return checkpoint_row()


def bench_followers(rounds: int = 9, n_trials: int = 9, n_steps: int = 480) -> BenchRow:
    """`ssrl bench` row: one control step of the agents (a Follower's decision as an Exp1
    trial calls it, plus the Leader's), the mean over ssrl, single and oracle, against one
    control step of raw physics, interleaved round by round.

    The whole run's target is 1.3x the physics; this is the agents' share of it.
    """

    per_follower = []
    t_raw_all: list[float] = []
    for name in PAPER_FOLLOWERS:
        run, n, env = replayer(name, n_trials, n_steps)
        raw, _ = raw_physics(env)
        run(), raw(n)  # warm-up
        t_f, t_raw = interleaved(run, lambda raw=raw, n=n: raw(n), rounds)
        per_follower.append(statistics.median(t_f) / n * 1e6)
        t_raw_all += [t / n * 1e6 for t in t_raw]
    measured = statistics.fmean(per_follower)
    baseline = statistics.median(t_raw_all)
    return BenchRow(
        name="Follower decision + Leader (mean of ssrl, single, oracle) vs one control step",
        unit="us",
        measured=measured,
        baseline=baseline,
        ratio=measured / baseline,
        target="<= 0.3 (the agents' share of the 1.3x of issue 12)",
    )


BENCHES: dict[str, Callable[[], BenchRow]] = {
    "env_step": bench_env_step,
    "stepper": bench_stepper,
    "follower_decision": bench_follower_decision,
    "exp1": bench_exp1,
    "exp1_trials": bench_exp1_trials,
    "exp1_amortized": bench_exp1_amortized,
    "exp1_fixed": bench_exp1_fixed,
    "exp1_paper": bench_exp1_paper,
    "exp1_python": bench_exp1_python,
    "exp1_physics": bench_exp1_physics,
    "video": bench_video_pipeline,
    "sweep": bench_sweep,
    "physics": bench_physics,
    "checkpoint": bench_checkpoint,
    "followers": bench_followers,
}


def machine() -> str:
    import os

    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, MuJoCo {mujoco.__version__}, NumPy {np.__version__}"
    )


def run_benchmarks(names: list[str] | None = None, json_path: str | None = None) -> list[BenchRow]:
    unknown = sorted(set(names or []) - set(BENCHES))
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; available: {sorted(BENCHES)}")
    rows = []
    print(f"machine: {machine()}")
    print(_HEADER)
    for name in names or list(BENCHES):
        row = BENCHES[name]()
        print(row.line(), flush=True)
        rows.append(row)
    if json_path:
        atomic_write_json(
            json_path,
            {
                "machine": machine(),
                "provenance": provenance(Path(json_path).resolve().parent),
                "rows": [
                    {"key": k, **asdict(r)}
                    for k, r in zip(names or list(BENCHES), rows, strict=True)
                ],
            },
        )
    return rows


_HEADER = "| row | measured (median) | baseline (median) | ratio | target |\n|---|---|---|---|---|"


def format_summary(summary: dict) -> str:
    """The table `run_benchmarks` printed, from the JSON it wrote (`ssrl bench --summary`),
    with the machine and the commit that measured it."""
    for key in ("machine", "rows"):
        if key not in summary:
            raise ValueError(f"not an `ssrl bench --json` file: no {key!r}")
    commit = summary.get("provenance", {}).get("commit") or "unrecorded"
    lines = [f"machine: {summary['machine']}; commit {commit}", _HEADER]
    for r in summary["rows"]:
        fields = {k: r[k] for k in ("name", "unit", "measured", "baseline", "ratio", "target")}
        lines.append(BenchRow(**fields).line())
    return "\n".join(lines)
