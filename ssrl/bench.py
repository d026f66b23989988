"""`ssrl bench`: costs measured side by side in one run, reported as medians and ratios.

Each row times a piece of the pipeline and the raw MuJoCo physics it wraps, interleaved round
by round so that both see the same machine load, and reports the ratio of the medians.
"""

from __future__ import annotations

import json
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import mujoco
import numpy as np


@dataclass
class BenchRow:
    name: str
    unit: str
    measured: float  # median cost of the piece
    baseline: float  # median cost of the raw physics it wraps
    ratio: float  # measured / baseline
    target: str  # our target, in words

    def line(self) -> str:
        return (
            f"| {self.name} | {self.measured:.1f} {self.unit} | {self.baseline:.1f} {self.unit} "
            f"| {self.ratio:.2f} | {self.target} |"
        )


def _interleaved(
    a: Callable[[], None], b: Callable[[], None], rounds: int
) -> tuple[list[float], list[float]]:
    ta, tb = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        a()
        t1 = time.perf_counter()
        b()
        t2 = time.perf_counter()
        ta.append(t1 - t0)
        tb.append(t2 - t1)
    return ta, tb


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
    from tasks import truck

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

    run_env(), run_raw()  # warm-up
    t_env, t_raw = _interleaved(run_env, run_raw, rounds)
    m_env = statistics.median(t_env) / steps * 1e6
    m_raw = statistics.median(t_raw) / steps * 1e6
    return BenchRow(
        name=f"env.step() vs {n_sub} x mj_step",
        unit="us",
        measured=m_env,
        baseline=m_raw,
        ratio=m_env / m_raw,
        target="<= 1.5",
    )


def bench_follower_decision(rounds: int = 9) -> BenchRow:
    """One SSRL decision (predict, recognise, learn, act) against one control step of physics.

    The Follower replays a recorded stream of observations, so only its own cost is timed.
    """
    from ssrl.experiments.rollout import run_trial
    from ssrl.followers.base import TrialOutcome
    from ssrl.followers.modular import make_follower
    from ssrl.leader import PDLeader
    from tasks import truck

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

    run_follower(), run_raw()
    t_f, t_raw = _interleaved(run_follower, run_raw, rounds)
    m_f = statistics.median(t_f) / len(stream) * 1e6
    m_raw = statistics.median(t_raw) / len(stream) * 1e6
    return BenchRow(
        name="SSRL decision vs one control step of physics",
        unit="us",
        measured=m_f,
        baseline=m_raw,
        ratio=m_f / m_raw,
        target="< 1",
    )


def bench_exp1(trials_per_phase: int = 10, rounds: int = 3) -> BenchRow:
    """A whole (reduced) Experiment 1, three Followers in one process, per control step,
    against raw physics for the same number of control steps."""
    import tempfile

    from ssrl.experiments.exp1 import Exp1Config, run_exp1
    from tasks import truck

    config = Exp1Config(trials_per_phase=trials_per_phase, checkpoint_every=10**6)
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

    run_exp()
    t_e, t_raw = _interleaved(run_exp, run_raw, rounds)
    m_e = statistics.median(t_e) / steps[0] * 1e6
    m_raw = statistics.median(t_raw) / steps[0] * 1e6
    return BenchRow(
        name=f"Experiment 1 ({trials_per_phase} trials/phase, 3 followers, 1 process) "
        "per control step vs physics",
        unit="us",
        measured=m_e,
        baseline=m_raw,
        ratio=m_e / m_raw,
        target="paper scale < 10 min",
    )


def bench_video() -> BenchRow:
    from ssrl.video import bench_video_pipeline

    return bench_video_pipeline()


def bench_sweep() -> BenchRow:
    from ssrl.experiments.sweep import bench_sweep as run

    return run()


BENCHES: dict[str, Callable[[], BenchRow]] = {
    "env_step": bench_env_step,
    "follower_decision": bench_follower_decision,
    "exp1": bench_exp1,
    "video": bench_video,
    "sweep": bench_sweep,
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
    print("| row | measured (median) | baseline (median) | ratio | target |")
    print("|---|---|---|---|---|")
    for name in names or list(BENCHES):
        row = BENCHES[name]()
        print(row.line(), flush=True)
        rows.append(row)
    if json_path:
        with open(json_path, "w") as f:
            json.dump({"machine": machine(), "rows": [asdict(r) for r in rows]}, f, indent=2)
    return rows
