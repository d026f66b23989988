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


def raw_physics(env) -> tuple[mujoco.MjModel, mujoco.MjData, int]:
    """A bare MjModel/MjData of the environment's model and its physics steps per control step."""
    model = env.physics.model.ptr
    data = mujoco.MjData(model)
    n_sub = round(env.control_timestep() / model.opt.timestep)
    return model, data, n_sub


def bench_env_step(steps: int = 400, rounds: int = 9) -> BenchRow:
    """One `env.step()` against `mj_step` called for the same number of substeps."""
    from tasks import truck

    env = truck.load("push", task_kwargs={"random": 0})
    model, data, n_sub = raw_physics(env)
    action = np.array([0.2, 3.0, 0.2, 3.0])

    def run_env() -> None:
        env.reset()
        for _ in range(steps):
            if env.step(action).last():
                env.reset()

    def run_raw() -> None:
        mujoco.mj_resetData(model, data)
        data.ctrl[:] = action
        for _ in range(steps):
            mujoco.mj_step(model, data, n_sub)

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


BENCHES: dict[str, Callable[[], BenchRow]] = {"env_step": bench_env_step}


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
    print("| row | measured (median) | raw physics (median) | ratio | target |")
    print("|---|---|---|---|---|")
    for name in names or list(BENCHES):
        row = BENCHES[name]()
        print(row.line(), flush=True)
        rows.append(row)
    if json_path:
        with open(json_path, "w") as f:
            json.dump({"machine": machine(), "rows": [asdict(r) for r in rows]}, f, indent=2)
    return rows
