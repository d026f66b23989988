"""Identifiability after the fact: the `identified` flags of an Experiment 1 run made before
the probe existed, by exact replay (`ssrl identifiability --replay RUN`).

Every trial the in-run probe covers (`exp1.switch_to_identify`: the k-blocks' trials whose
goal differs from the last trial's, every mid-block trial) is re-simulated from its seed and
recorded actions (`replay.replay_trial`, bit for bit) with the same `SwitchProbe` around the
same steps, so the flags are those the run would have recorded. They go to a side file per
Follower, ``identified_<label>.npz`` (`records.save_identified`), which `exp1.finish_exp1`
merges where the step records lack the array; then summary.json (and the figures) are
re-written by the normal summary path. Nothing else in the folder is changed; a folder a
running process holds (`runlock`) is refused.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from ssrl.engine import records
from ssrl.engine.identifiability import TOLERANCE, SwitchProbe
from ssrl.engine.replay import RunData, replay_trial
from ssrl.engine.runlock import follower_lock, run_lock
from ssrl.experiments.exp1 import EXP1, finish_exp1, load_config, plan_trials, switch_to_identify
from ssrl.followers.registry import file_label
from ssrl.storage import read_json


def replay_flags(run, follower: str, log: Callable[[str], None] | None = None) -> np.ndarray:
    """The per-step `identified` flags of one Follower of an Exp1 run (`replay.RunData`)."""
    plans = plan_trials(run.config)
    st = run.steps(follower)
    offsets = st["step_offsets"]
    if len(offsets) != len(plans) + 1:
        raise ValueError(
            f"{run.run_dir}: {follower} has {len(offsets) - 1} trials recorded, the config "
            f"plans {len(plans)}"
        )
    env = EXP1.make_env(run.config)
    probe = SwitchProbe(env)
    flags = np.zeros(int(offsets[-1]), np.int8)
    todo = [t for t in range(len(plans)) if switch_to_identify(plans, t) is not None]
    t0 = time.perf_counter()
    for i, t in enumerate(todo):
        ident = switch_to_identify(plans, t)
        rep = replay_trial(run, follower, t, env=env, probe=probe, identify=ident)
        if not np.array_equal(rep.path.astype(np.float32), rep.recorded_path.astype(np.float32)):
            raise RuntimeError(f"{follower} trial {t}: the replay left the recorded path")
        flags[int(offsets[t]) : int(offsets[t + 1])] = rep.identified
        if log is not None and (i + 1) % 100 == 0:
            log(f"  {follower}: {i + 1}/{len(todo)} trials ({time.perf_counter() - t0:.0f} s)")
    return flags


def identify_run(
    run_dir: str | os.PathLike,
    figures: bool = True,
    log: Callable[[str], None] | None = print,
    followers: Sequence[str] | None = None,
) -> dict:
    """Writes ``identified_<label>.npz`` for each Follower whose records lack the flags (and
    have no side file yet), then summary.json via `exp1.finish_exp1`; returns the summary.

    Holds the run lock and every Follower's lock throughout: a run folder in use is refused
    (`RunLockedError`), as is an unfinished run or an Experiment 2 run."""
    run_dir = Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise FileNotFoundError(f"{run_dir} is no run folder: it has no config.json")
    if read_json(run_dir / "config.json").get("experiment", "exp1") != "exp1":
        raise ValueError(f"{run_dir}: --replay replays Experiment 1 runs only")
    with ExitStack() as held:
        held.enter_context(run_lock(run_dir).acquire())
        names = list(followers or load_config(run_dir).followers)
        for name in names:
            held.enter_context(follower_lock(run_dir, file_label(name)).acquire())
            if not (run_dir / f"trials_{file_label(name)}.csv").exists():
                raise ValueError(f"{run_dir}: {name} has not finished; resume the run first")
        if not (run_dir / "trials.csv").exists():
            raise ValueError(f"{run_dir}: no trials.csv; run `ssrl summarize` on it first")
        run = RunData(run_dir, EXP1)
        for name in names:
            label = file_label(name)
            st = run.steps(name)
            if records.IDENTIFIED_KEY in st:
                if log:
                    log(f"{name}: the records hold the flags (made with the probe)")
                continue
            if records.load_identified(run_dir, label, st["step_offsets"]) is not None:
                if log:
                    log(f"{name}: {records.identified_path(run_dir, label).name} is there")
                continue
            t0 = time.perf_counter()
            flags = replay_flags(run, name, log)
            meta = {
                "follower": name,
                "source": "replay (ssrl identifiability --replay)",
                "tolerance": TOLERANCE.tolist(),
            }
            path = records.save_identified(run_dir, label, flags, st["step_offsets"], meta)
            if log:
                log(f"{name}: {path.name} ({time.perf_counter() - t0:.1f} s)")
            run._steps.pop(name, None)  # one Follower's arrays in memory at a time
        t0 = time.perf_counter()
        summary = finish_exp1(run_dir, run.config, figures)
        if log:
            log(f"summary.json re-written ({time.perf_counter() - t0:.1f} s)")
        return summary
