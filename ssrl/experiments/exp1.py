"""Experiment 1 (paper section 5.2): the Leader switches goal every phase; the Follower keeps up.

`run_exp1(config, out)` trains each Follower from scratch over the Leader's goal schedule, one
Follower per process, and writes a run folder:

  config.json            the Exp1Config that produced the run
  trials.csv             one row per (follower, trial)
  summary.json           per follower and phase: success, recovery, purity, goal match
  steps_<follower>.npz   per control step: cart path, Follower action, situation, goal, P(j)
  follower_<follower>.npz  the trained Follower (loads without pickle; Experiment 2 reuses it)
  checkpoint_<follower>.npz  resumable state, every `checkpoint_every` trials
  *.png                  figures after the paper's Figs. 10-14

Each trial's start-pose noise is seeded by (seed, trial), the same for every Follower (common
random numbers), and each Follower's own randomness by (seed, follower name), so a run is
reproducible bit for bit and a resumed run equals an uninterrupted one.

Runs survive (README, "Reliability"): every file is written atomically; running the same command
on the same folder resumes from the last checkpoints; SIGINT/SIGTERM stop at the next trial
boundary after a checkpoint (`RunInterrupted`); one process at a time writes a run folder
(`runlock`); a physics fault ends one trial as "unstable", not the run.
"""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import sys
import threading
import time
import zlib
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ssrl import __version__
from ssrl.config import ConfigError, FollowerConfig, check_range, from_dict, to_dict
from ssrl.experiments.rollout import UNSTABLE, TrialRecord, run_trial
from ssrl.experiments.runlock import follower_lock, run_lock
from ssrl.followers.registry import build_follower, check_follower_spec, file_label
from ssrl.leader import GoalSchedule, PDLeader
from ssrl.storage import (
    WriteError,
    atomic_savez,
    atomic_write_json,
    atomic_write_text,
    check_format_version,
    load_npz,
    read_json,
    remove_stale_temporaries,
)

RUN_FORMAT_VERSION = 1  # config.json of a run folder: {"experiment", "format_version", ...}
CHECKPOINT_FORMAT_VERSION = 1
# A worker orphaned by a killed main process stops at its next trial boundary; a restarted run
# waits this long (s) for it to let go of its Follower before refusing.
FOLLOWER_LOCK_WAIT = 30.0

GOAL_ORDER = ("up", "upper_right", "right")  # goal 1, 2, 3 of `--schedule`
TRIAL_COLUMNS = (
    "follower",
    "trial",
    "phase",
    "block",
    "leader_goal",
    "follower_goal",
    "situation",
    "n_situations",
    "success",
    "steps",
    "return",
    "status",
    "final_x",
    "final_y",
)


def parse_schedule(text: str | Sequence[str]) -> tuple[str, ...]:
    """'1,2,3' or 'up,right' -> goal names; numbers count from 1 in GOAL_ORDER."""
    if not isinstance(text, str | Sequence):
        raise ConfigError(
            f"Exp1Config.schedule must be a comma list or a sequence of goals, got {text!r}"
        )
    items = text.split(",") if isinstance(text, str) else list(text)
    goals = []
    for raw in items:
        item = str(raw).strip()
        if item.isdigit() and 1 <= int(item) <= len(GOAL_ORDER):
            goals.append(GOAL_ORDER[int(item) - 1])
        elif item in GOAL_ORDER:
            goals.append(item)
        else:
            raise ConfigError(
                f"unknown goal {item!r} in schedule {text!r}; use 1-{len(GOAL_ORDER)} or "
                f"{', '.join(GOAL_ORDER)}"
            )
    if not goals:
        raise ConfigError("the schedule is empty")
    return tuple(goals)


@dataclass(frozen=True)
class Exp1Config:
    """Experiment 1. Defaults are the paper's scale: G1 -> G2 -> G3, 1000 trials each."""

    schedule: tuple[str, ...] = GOAL_ORDER
    trials_per_phase: int = 1000
    seed: int = 0
    followers: tuple[str, ...] = ("ssrl", "single", "oracle")
    time_limit: float = 16.0  # s per trial (160 decisions)
    checkpoint_every: int = 100  # trials between resumable checkpoints
    follower: FollowerConfig = field(default_factory=FollowerConfig)
    # After the schedule: evaluation blocks, learning still on, in which the Leader picks a new
    # random goal every k trials (k = 1: every trial), one block of trials_per_k per k.
    switch_every: tuple[int, ...] = ()
    trials_per_k: int = 300
    # Then a block in which the Leader changes goal once inside every trial, at a random step.
    mid_trial_trials: int = 0
    mid_trial_steps: tuple[int, int] = (20, 80)  # the switch step is uniform in this range

    def __post_init__(self) -> None:
        o = type(self).__name__
        object.__setattr__(self, "schedule", parse_schedule(self.schedule))
        check_range(o, "trials_per_phase", self.trials_per_phase, 1, None, integer=True)
        check_range(o, "seed", self.seed, 0, 2**32 - 1, integer=True)
        check_range(o, "time_limit", self.time_limit, 0, None, low_open=True)
        check_range(o, "checkpoint_every", self.checkpoint_every, 1, None, integer=True)
        if isinstance(self.followers, str) or not isinstance(self.followers, Sequence):
            raise ConfigError(
                f"{o}.followers must be a sequence of follower names, got {self.followers!r}"
            )
        object.__setattr__(self, "followers", tuple(self.followers))
        if not self.followers:
            raise ConfigError(f"{o}.followers is empty")
        for name in self.followers:
            try:
                check_follower_spec(name)
            except ConfigError as e:
                raise ConfigError(f"{o}.followers: {e}") from None
        if len(set(self.followers)) != len(self.followers):
            raise ConfigError(f"{o}.followers lists a follower twice: {list(self.followers)}")
        if not isinstance(self.follower, FollowerConfig):
            raise ConfigError(
                f"{o}.follower must be a FollowerConfig (a mapping of its fields in a file), "
                f"got {self.follower!r}"
            )
        for name in ("switch_every", "mid_trial_steps"):
            value = getattr(self, name)
            if isinstance(value, str) or not isinstance(value, Sequence):
                raise ConfigError(f"{o}.{name} must be a sequence of integers, got {value!r}")
            object.__setattr__(self, name, tuple(value))
        for k in self.switch_every:
            check_range(o, "switch_every", k, 1, None, integer=True)
        check_range(o, "trials_per_k", self.trials_per_k, 1, None, integer=True)
        check_range(o, "mid_trial_trials", self.mid_trial_trials, 0, None, integer=True)
        if len(self.mid_trial_steps) != 2:
            raise ConfigError(
                f"{o}.mid_trial_steps must be a pair (first, last) of control steps, "
                f"got {self.mid_trial_steps!r}"
            )
        lo, hi = self.mid_trial_steps
        check_range(o, "mid_trial_steps", lo, 1, None, integer=True)
        # The switch must fall inside a trial, but only where mid-trial trials are run: a short
        # time_limit must not be refused for a block that is not asked for.
        last = round(self.time_limit / 0.1) - 1 if self.mid_trial_trials else None
        check_range(o, "mid_trial_steps", hi, lo, last, integer=True)

    @property
    def n_trials(self) -> int:
        return len(plan_trials(self))


@dataclass(frozen=True)
class TrialPlan:
    """What the Leader does in one trial."""

    goal: str  # the Leader's goal at the start
    phase: int  # learning phases 0..P-1, then one per evaluation block
    block: str  # "learn", "k=<k>" or "mid"
    switch: tuple[int, str] | None = None  # (control step, new goal) inside the trial


def plan_trials(config: Exp1Config) -> list[TrialPlan]:
    """Every trial's plan, the same for every Follower of a run."""
    plans = [
        TrialPlan(g, p, "learn")
        for p, g in enumerate(config.schedule)
        for _ in range(config.trials_per_phase)
    ]
    phase = len(config.schedule)
    for k in config.switch_every:
        rng = np.random.default_rng([config.seed, zlib.crc32(b"switch"), k])
        sched = GoalSchedule.every(k, GOAL_ORDER, config.trials_per_k, rng)
        plans += [TrialPlan(g, phase, f"k={k}") for g in sched.goals]
        phase += 1
    if config.mid_trial_trials:
        rng = np.random.default_rng([config.seed, zlib.crc32(b"mid")])
        lo, hi = config.mid_trial_steps
        for _ in range(config.mid_trial_trials):
            first, second = rng.choice(len(GOAL_ORDER), size=2, replace=False)
            step = int(rng.integers(lo, hi + 1))
            plans.append(TrialPlan(GOAL_ORDER[first], phase, "mid", (step, GOAL_ORDER[second])))
    return plans


def trial_seed(seed: int, trial: int) -> int:
    """The start-pose seed of a trial: shared by every Follower, independent across trials."""
    return int(np.random.SeedSequence([seed, trial]).generate_state(1)[0])


def follower_seed(seed: int, name: str) -> np.random.SeedSequence:
    return np.random.SeedSequence([seed, zlib.crc32(name.encode())])


def make_env(config: Exp1Config):
    from tasks import truck

    return truck.load("push", task_kwargs={"random": 0, "time_limit": config.time_limit})


# -- one Follower's run --------------------------------------------------------------------


class _Log:
    """Per-trial rows and per-step arrays of one Follower, growing trial by trial."""

    def __init__(self, n_posterior: int) -> None:
        self.rows: list[dict] = []
        self.n_posterior = n_posterior
        self.steps: dict[str, list[np.ndarray]] = {
            k: [] for k in ("path", "action", "situation", "goal", "posterior", "leader_goal")
        }

    def add(
        self, trial: int, plan: TrialPlan, rec: TrialRecord, goal_index: dict[str, int]
    ) -> None:
        n = rec.steps
        end_info = rec.infos[-1] if rec.infos else {}
        self.rows.append(
            {
                "trial": trial,
                "phase": plan.phase,
                "block": plan.block,
                "leader_goal": rec.leader_goal,
                "follower_goal": end_info.get("goal", ""),
                "situation": end_info.get("situation", -1),
                "n_situations": end_info.get("n_situations", 1),
                "success": int(rec.success),
                "steps": n,
                "return": round(rec.team_return, 6),
                "status": rec.status,
                "final_x": float(rec.final_position[0]),
                "final_y": float(rec.final_position[1]),
            }
        )
        s = self.steps
        s["path"].append(rec.path.astype(np.float32))
        s["action"].append(rec.actions)
        s["situation"].append(np.array([i.get("situation", -1) for i in rec.infos], np.int16))
        s["goal"].append(np.array([goal_index.get(i.get("goal"), -1) for i in rec.infos], np.int16))
        s["leader_goal"].append(np.array([goal_index[g] for g in rec.leader_goals], np.int8))
        post = np.zeros((n, self.n_posterior), np.float32)
        for t, p in enumerate(rec.posteriors):
            k = min(len(p), self.n_posterior)
            post[t, :k] = p[:k]
        s["posterior"].append(post)

    def arrays(self) -> dict[str, np.ndarray]:
        s = self.steps
        steps = np.array([len(a) for a in s["action"]], np.int64)
        out = {
            "step_offsets": np.concatenate([[0], np.cumsum(steps)]),
            "path_offsets": np.concatenate([[0], np.cumsum(steps + 1)]),
        }
        for k, v in s.items():
            if k == "path":
                out[k] = np.concatenate(v) if v else np.zeros((0, 2), np.float32)
            elif k == "action":
                out[k] = np.concatenate(v) if v else np.zeros((0, 2))
            elif k == "posterior":
                out[k] = np.concatenate(v) if v else np.zeros((0, self.n_posterior), np.float32)
            else:
                out[k] = np.concatenate(v) if v else np.zeros(0, np.int16)
        return out

    @classmethod
    def from_arrays(cls, rows: list[dict], a: dict[str, np.ndarray], n_posterior: int) -> _Log:
        log = cls(n_posterior)
        log.rows = rows
        so, po = a["step_offsets"], a["path_offsets"]
        for i in range(len(so) - 1):
            for k in ("action", "situation", "goal", "posterior", "leader_goal"):
                log.steps[k].append(a[k][so[i] : so[i + 1]])
            log.steps["path"].append(a["path"][po[i] : po[i + 1]])
        return log


def _rows_csv(rows: list[dict], follower: str) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=TRIAL_COLUMNS, lineterminator="\n")
    for r in rows:
        w.writerow({"follower": follower, **r})
    return buf.getvalue()


def _checkpoint_path(run_dir: Path, name: str) -> Path:
    return run_dir / f"checkpoint_{file_label(name)}.npz"


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed from: damaged, another version, another run."""


class WorkerDied(RuntimeError):
    """A pool worker process was killed (out of memory, a signal); the checkpoints are intact."""


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by SIGINT/SIGTERM at a trial boundary, after saving its checkpoints.

    A KeyboardInterrupt, so that Ctrl-C still reads as one to callers; `signum` is the signal
    and `saved` maps each Follower to (trials saved, trials planned).
    """

    def __init__(
        self, message: str, signum: int = signal.SIGINT, saved: dict | None = None
    ) -> None:
        super().__init__(message)
        self.signum = int(signum)
        self.saved: dict[str, tuple[int, int]] = dict(saved or {})

    def __str__(self) -> str:
        return str(self.args[0])


def _signal_name(signum: int) -> str:
    try:
        name = signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"
    return f"{name} (Ctrl-C)" if signum == signal.SIGINT else name


def _save_checkpoint(
    run_dir: Path,
    name: str,
    next_trial: int,
    follower,
    log: _Log,
    config: Exp1Config | None = None,
) -> None:
    if not hasattr(follower, "state_dict"):
        return  # a user's Follower without state_dict(): it restarts instead of resuming
    arrays = {f"follower.{k}": v for k, v in follower.state_dict().items()}
    arrays.update({f"log.{k}": v for k, v in log.arrays().items()})
    arrays["next_trial"] = np.array(next_trial)
    arrays["rows"] = np.array(json.dumps(log.rows))
    meta = {
        "format_version": CHECKPOINT_FORMAT_VERSION,
        "follower": name,
        "ssrl_version": __version__,
    }
    if config is not None:
        meta["n_trials"] = config.n_trials
        meta["config"] = _json_ready(to_dict(config))
    arrays["checkpoint"] = np.array(json.dumps(meta))
    atomic_savez(_checkpoint_path(run_dir, name), arrays)


def _json_ready(data):
    return json.loads(json.dumps(data))  # tuples -> lists, as read back


_LOG_KEYS = ("step_offsets", "path_offsets", "path", "action", "situation", "goal")
_LOG_KEYS += ("posterior", "leader_goal")
_ROW_KEYS = set(TRIAL_COLUMNS) - {"follower"}


def _check_log(rows, log: dict[str, np.ndarray], next_trial: int, n_posterior: int) -> None:
    """Raises ValueError unless the checkpoint's rows and per-step arrays fit together."""
    if not isinstance(rows, list) or len(rows) != next_trial:
        raise ValueError(f"{next_trial} trials done but {len(rows)} rows saved")
    for i, r in enumerate(rows):
        if not isinstance(r, dict) or set(r) != _ROW_KEYS or r["trial"] != i:
            raise ValueError(f"row {i} is malformed: {r!r}"[:200])
    missing = [k for k in _LOG_KEYS if k not in log]
    if missing:
        raise ValueError(f"missing per-step arrays {missing}")
    so, po = log["step_offsets"], log["path_offsets"]
    steps = np.array([r["steps"] for r in rows], dtype=np.int64)
    if (
        so.shape != (next_trial + 1,)
        or po.shape != (next_trial + 1,)
        or not np.array_equal(np.diff(so), steps)
        or not np.array_equal(np.diff(po), steps + 1)
        or so[0] != 0
        or po[0] != 0
    ):
        raise ValueError("per-step offsets do not match the trials' step counts")
    n, n_path = int(so[-1]), int(po[-1])
    shapes = {
        "path": (n_path, 2),
        "action": (n, 2),
        "situation": (n,),
        "goal": (n,),
        "leader_goal": (n,),
        "posterior": (n, n_posterior),
    }
    for k, shape in shapes.items():
        if log[k].shape != shape:
            raise ValueError(f"per-step array {k!r} has shape {log[k].shape}, expected {shape}")


def _load_checkpoint(
    run_dir: Path, name: str, follower, n_posterior: int, config: Exp1Config | None = None
):
    path = _checkpoint_path(run_dir, name)
    try:
        d = load_npz(path)  # truncated or corrupted: a ValueError naming the file
        if "checkpoint" in d:  # checkpoints before format versions have no header
            meta = json.loads(str(d["checkpoint"]))
            if not isinstance(meta, dict):
                raise ValueError("the header is not a JSON object")
            check_format_version(
                path, meta.get("format_version"), CHECKPOINT_FORMAT_VERSION, "checkpoint"
            )
            if meta.get("follower") != name:
                raise ValueError(f"it belongs to follower {meta.get('follower')!r}, not {name!r}")
            if config is not None and "config" in meta:
                if meta["config"] != _json_ready(to_dict(config)):
                    raise ValueError("it was written by a run with another config")
        next_trial = int(d["next_trial"])
        n_trials = None if config is None else config.n_trials
        if next_trial < 0 or (n_trials is not None and next_trial > n_trials):
            raise ValueError(f"next_trial = {next_trial} is outside [0, {n_trials}]")
        rows = json.loads(str(d["rows"]))
        log_arrays = {k[len("log.") :]: v for k, v in d.items() if k.startswith("log.")}
        _check_log(rows, log_arrays, next_trial, n_posterior)
        state = {k[len("follower.") :]: v for k, v in d.items() if k.startswith("follower.")}
        from ssrl.followers.modular import FOLLOWERS, check_saved_state

        if type(follower) is FOLLOWERS.get(name):
            check_saved_state(follower.state_dict(), state)
        follower.load_state_dict(state)
        log = _Log.from_arrays(rows, log_arrays, n_posterior)
    except (ValueError, KeyError, TypeError, IndexError, AttributeError) as e:
        # ValueError includes load_npz's (truncated, corrupted) and JSONDecodeError.
        raise _damaged(path, name, e) from None
    return next_trial, log


def _damaged(path: Path, name: str, e: Exception) -> CheckpointError:
    what = str(e).removeprefix(f"{path}: ")
    if not isinstance(e, ValueError):
        what = f"{type(e).__name__}: {what}"
    return CheckpointError(
        f"{path}: cannot resume from this checkpoint: {what}. Delete it to train {name!r} "
        "again from trial 0, or start the whole run over with --fresh"
    )


def _checkpoint_trials(run_dir: Path, name: str) -> int:
    """Trials a Follower's checkpoint holds (0 if none or unreadable), reading only that."""
    try:
        with np.load(_checkpoint_path(run_dir, name), allow_pickle=False) as z:
            return int(z["next_trial"])
    except Exception:
        return 0


def run_follower(
    config: Exp1Config,
    name: str,
    run_dir: str | os.PathLike,
    progress: Callable[[str, int, int, float], None] | None = None,
    stop_after: int | None = None,
    stop: Callable[[], int | bool | None] | None = None,
) -> dict[str, np.ndarray]:
    """Trains one Follower over the schedule, checkpointing; resumes from a checkpoint.

    `stop` is polled at every trial boundary; once it returns a true value (a signal number,
    or True for SIGINT) the Follower's state is checkpointed there and `RunInterrupted` raised.
    Holds the Follower's lock (`runlock`) while it runs: one writer per Follower's files.
    """
    run_dir = Path(run_dir)
    with follower_lock(run_dir, file_label(name)).acquire(wait=FOLLOWER_LOCK_WAIT):
        return _run_follower(config, name, run_dir, progress, stop_after, stop)


def _run_follower(config, name, run_dir, progress, stop_after, stop) -> dict[str, np.ndarray]:
    env = make_env(config)
    goals = env.task.goals
    goal_index = {g: i for i, g in enumerate(goals)}
    leader = PDLeader(goals, control_timestep=env.control_timestep())
    follower = build_follower(name, goals, config.follower, follower_seed(config.seed, name))
    plans = plan_trials(config)
    n_post = config.follower.max_predictors + 1
    start, log = 0, _Log(n_post)
    if _checkpoint_path(run_dir, name).exists():
        start, log = _load_checkpoint(run_dir, name, follower, n_post, config)
    saved = start  # the trials the checkpoint on disk holds

    def checkpoint(done: int) -> None:
        nonlocal saved
        try:
            _save_checkpoint(run_dir, name, done, follower, log, config)
        except WriteError as e:
            kept = f"trial {saved}" if saved else "none yet"
            raise WriteError(
                e.errno,
                f"{e} (follower {name!r}: its last good checkpoint, {kept}, is intact; "
                "make room and run the same command again to resume)",
            ) from None
        if hasattr(follower, "state_dict"):  # else nothing was written: it restarts
            saved = done

    successes = [r["success"] for r in log.rows]
    for trial in range(start, len(plans)):
        signum = stop() if stop is not None else None
        if signum:
            if trial != saved:
                checkpoint(trial)
            signum = signal.SIGINT if signum is True else signum
            raise RunInterrupted(
                f"{name}: stopped by {_signal_name(signum)} after trial {trial}/{len(plans)}",
                signum,
                {name: (saved, len(plans))},
            )
        plan = plans[trial]
        env.task.random.seed(trial_seed(config.seed, trial))
        rec = run_trial(
            env, leader, follower, plan.goal, trial=trial, switch=plan.switch, record=True
        )
        log.add(trial, plan, rec, goal_index)
        successes.append(int(rec.success))
        done = trial + 1
        if progress is not None:
            progress(name, done, len(plans), float(np.mean(successes[-50:])))
        if done % config.checkpoint_every == 0 or done == len(plans):
            checkpoint(done)
        if stop_after is not None and done >= stop_after:
            break
    arrays = log.arrays()
    if len(log.rows) == len(plans):
        label = file_label(name)
        atomic_savez(run_dir / f"steps_{label}.npz", arrays)
        if hasattr(follower, "state_dict"):
            atomic_savez(run_dir / f"follower_{label}.npz", follower.state_dict())
        atomic_write_text(run_dir / f"trials_{label}.csv", _rows_csv(log.rows, name))
    return arrays


# -- the whole experiment ------------------------------------------------------------------


class _WorkerState:
    """What a pool worker shares with its parent: set once by `_init_worker`."""

    queue = None
    stop_event = None
    parent_pid: int | None = None
    terminated = 0
    busy = False  # inside run_follower: files may be being written
    lock = threading.Lock()  # guards `busy` against the watchdog's exit


def _init_worker(queue, stop_event, parent_pid: int) -> None:
    # Ctrl-C in a terminal reaches the whole process group; the parent decides when workers
    # stop (through stop_event), so a worker never dies mid-trial of it. SIGTERM sent to a
    # worker alone stops it the same way, at its next trial boundary.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _WorkerState.queue, _WorkerState.stop_event = queue, stop_event
    _WorkerState.parent_pid = parent_pid

    def on_term(signum, frame) -> None:
        if not _WorkerState.busy:  # idle between tasks: nothing is being written
            os._exit(128 + signum)
        _WorkerState.terminated = signum

    signal.signal(signal.SIGTERM, on_term)
    if os.name == "posix":
        threading.Thread(target=_watch_parent, name="ssrl-watch-parent", daemon=True).start()


def _watch_parent() -> None:
    # A worker whose parent was SIGKILLed would otherwise wait forever for its next task (the
    # pool's queues never see end-of-file while sibling workers hold them open). It finishes
    # the Follower it is training up to the next trial boundary (see _worker_stop), then exits.
    w = _WorkerState
    while True:
        time.sleep(0.5)
        if os.getppid() != w.parent_pid:
            w.terminated = w.terminated or signal.SIGTERM
            with w.lock:
                if not w.busy:
                    os._exit(1)


def _worker_stop() -> int | None:
    w = _WorkerState
    if w.terminated:
        return w.terminated
    if w.stop_event is not None and w.stop_event.is_set():
        return signal.SIGINT
    # The parent was killed (SIGKILL leaves no time to tell us): stop, so that a run restarted
    # in its place does not wait long for this Follower's lock.
    if w.parent_pid is not None and os.getppid() != w.parent_pid:
        return signal.SIGTERM
    return None


def _worker(args) -> tuple[str, int, int, int | None]:
    """Runs one Follower in a pool worker: (name, trials saved, trials planned, signal)."""
    config_dict, name, run_dir = args[:3]
    config = from_dict(Exp1Config, config_dict)
    queue = _WorkerState.queue

    def report(name, done, total, rate):
        if queue is not None and (done % 10 == 0 or done == total):
            queue.put((name, done, total, rate))

    with _WorkerState.lock:
        _WorkerState.busy = True
    try:
        run_follower(config, name, run_dir, report, stop=_worker_stop)
    except RunInterrupted as e:
        done, total = e.saved[name]
        return name, done, total, e.signum
    finally:
        with _WorkerState.lock:
            _WorkerState.busy = False
    return name, config.n_trials, config.n_trials, None


class _StopRequest:
    """SIGINT/SIGTERM handlers that ask for a stop at the next trial boundary.

    The handler only records the signal (printing from a handler could re-enter a stream
    that the interrupted code was writing); the first poll that sees it announces it. The
    previous handler is put back at once, so a second Ctrl-C interrupts immediately (files
    stay intact: every write is atomic). A signal whose handler is SIG_IGN is left ignored: the
    process running us chose so.
    """

    def __init__(self, announce: bool) -> None:
        self.signum: int | None = None
        self._announced = not announce
        self._previous: dict[int, object] = {}

    def _handle(self, signum, frame) -> None:
        self.signum = signum
        self._restore(signum)

    def _restore(self, signum: int) -> None:
        previous = self._previous.pop(signum, None)
        if previous is not None:
            signal.signal(signum, previous)

    def __call__(self) -> int | None:
        if self.signum is not None and not self._announced:
            self._announced = True
            print(
                f"\nssrl: {_signal_name(self.signum)}: stopping after the current trial and "
                "saving checkpoints (Ctrl-C again stops at once, losing only the trials since "
                "the last checkpoint)",
                file=sys.stderr,
                flush=True,
            )
        return self.signum

    @contextmanager
    def installed(self) -> Iterator[_StopRequest]:
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                current = signal.getsignal(signum)
                if current is signal.SIG_IGN:
                    continue
                self._previous[signum] = signal.SIG_DFL if current is None else current
                signal.signal(signum, self._handle)
        try:
            yield self
        finally:
            for signum in list(self._previous):
                self._restore(signum)


class _Progress:
    """One status line per Follower: trials done and the live 50-trial success rate."""

    def __init__(self, names: Sequence[str], stream=None) -> None:
        self.state = {n: (0, 1, 0.0) for n in names}
        self.stream = stream or sys.stderr  # looked up now: pytest and Jupyter swap it
        self.tty = self.stream.isatty()
        self.t0 = time.time()
        self._last_print = 0.0

    def update(self, name: str, done: int, total: int, rate: float) -> None:
        self.state[name] = (done, total, rate)
        now = time.time()
        if self.tty or now - self._last_print > 15 or done == total:
            self._last_print = now
            parts = []
            for n, (d, t, r) in self.state.items():
                bar = "#" * int(20 * d / t)
                parts.append(f"{n} [{bar:<20}] {d}/{t} success50={r:.2f}")
            line = f"{now - self.t0:6.0f}s  " + "  ".join(parts)
            end = "\r" if self.tty and done != total else "\n"
            print(line, end=end, file=self.stream, flush=True)


def _ensure_writable(run_dir: Path) -> None:
    """Creates the run folder; an error naming it if it cannot be created or written."""
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        # Named per process and thread, so that a refused second run never deletes the probe
        # of the run holding the folder; a probe left by a kill is a stale temporary (.tmp).
        probe = run_dir / f".write-test-{os.getpid()}-{threading.get_ident()}.tmp"
        probe.write_text("ok")
        probe.unlink(missing_ok=True)
    except OSError as e:
        raise ValueError(
            f"run folder {run_dir} is not writable: {e.strerror or e} "
            f"({type(e).__name__}); choose another --out"
        ) from None


def _read_run_json(path: Path) -> dict:
    """A run folder's config.json, checked: an exp1 run of this format version."""
    data = read_json(path)
    if not isinstance(data, dict) or "config" not in data:
        raise ValueError(f"{path}: not an ssrl run's config.json (no 'config' entry)")
    if data.get("experiment", "exp1") != "exp1":
        raise ValueError(f"{path}: holds a {data.get('experiment')!r} run, not exp1")
    # Folders written before format versions existed have the same layout: version 1.
    check_format_version(path, data.get("format_version", 1), RUN_FORMAT_VERSION, "run folder")
    return data


def prepare_run_dir(run_dir: Path, config_json: dict, fresh: bool) -> None:
    """Creates or reopens a run folder; a different config in an existing folder is refused."""
    run_dir = Path(run_dir)
    _ensure_writable(run_dir)
    existing = run_dir / "config.json"
    config_json = _json_ready(config_json)
    if fresh:
        for p in run_dir.iterdir():
            if p.is_file() and (p.suffix in {".npz", ".csv", ".json", ".png"}):
                p.unlink()
    elif existing.exists():
        old = _read_run_json(existing)
        try:
            from_dict(Exp1Config, old["config"])  # unknown keys and bad values, named
        except ConfigError as e:
            raise ConfigError(f"{existing}: {e}") from None
        if old.get("config") != config_json:
            raise ValueError(
                f"{run_dir} holds a run with a different config; use --fresh to start over "
                "or another --out"
            )
    atomic_write_json(
        existing,
        {
            "experiment": "exp1",
            "format_version": RUN_FORMAT_VERSION,
            "ssrl_version": __version__,
            "config": config_json,
        },
    )


def run_exp1(
    config: Exp1Config,
    out: str | os.PathLike,
    workers: int | None = None,
    fresh: bool = False,
    figures: bool = True,
    quiet: bool = False,
) -> dict:
    """Runs Experiment 1 into `out` (resuming what is there) and returns the summary.

    Holds the run folder's lock throughout: a second process on the same folder is refused
    (`RunLockedError`). SIGINT/SIGTERM stop every Follower at its next trial boundary after a
    checkpoint and raise `RunInterrupted`; calling again resumes.
    """
    if not isinstance(config, Exp1Config):
        raise TypeError(f"config must be an Exp1Config, got {type(config).__name__}")
    if workers is not None:
        check_range("run_exp1", "workers", workers, 1, None, integer=True)
    run_dir = Path(out)
    _ensure_writable(run_dir)
    with run_lock(run_dir).acquire():
        names = list(config.followers)
        # Workers of an earlier, killed run may still hold a Follower: they stop at their next
        # trial boundary, so wait for them before touching anything.
        for name in names:
            follower_lock(run_dir, file_label(name)).acquire(wait=FOLLOWER_LOCK_WAIT).release()
        prepare_run_dir(run_dir, to_dict(config), fresh)
        remove_stale_temporaries(run_dir)  # safe: no one else writes here now
        workers = max(1, min(workers or os.cpu_count() or 1, len(names)))
        progress = None if quiet else _Progress(names)
        with _StopRequest(announce=not quiet).installed() as stop:
            if workers == 1:
                _run_sequential(config, names, run_dir, progress, stop)
            else:
                _run_parallel(config, names, run_dir, progress, stop, workers)
        return finish_exp1(run_dir, config, figures)


def _interrupted(
    run_dir: Path, config: Exp1Config, signum: int, saved: dict[str, tuple[int, int]]
) -> RunInterrupted:
    total = config.n_trials
    parts = []
    for name in config.followers:
        done, _ = saved.get(name, (_checkpoint_trials(run_dir, name), total))
        state = "finished" if done == total else f"{done}/{total} trials saved"
        parts.append(f"{name} {state}")
    return RunInterrupted(
        f"stopped by {_signal_name(signum)}: {', '.join(parts)}. Run the same command on "
        f"{run_dir} again to resume from there (--fresh starts over)",
        signum,
        saved,
    )


def _run_sequential(config, names, run_dir: Path, progress, stop: _StopRequest) -> None:
    saved: dict[str, tuple[int, int]] = {}
    for name in names:
        if stop():
            raise _interrupted(run_dir, config, stop.signum, saved)
        try:
            run_follower(config, name, run_dir, progress.update if progress else None, stop=stop)
        except RunInterrupted as e:
            saved.update(e.saved)
            raise _interrupted(run_dir, config, e.signum, saved) from None
        saved[name] = (config.n_trials, config.n_trials)


def _run_parallel(config, names, run_dir: Path, progress, stop: _StopRequest, workers) -> None:
    import multiprocessing as mp
    import queue as queue_module

    ctx = mp.get_context("spawn")  # a fresh interpreter: no inherited MuJoCo/GL state
    # Plain multiprocessing objects handed over at worker start: a Manager would be one more
    # process, and one that dies on the Ctrl-C meant for us.
    messages = ctx.Queue()
    stop_event = ctx.Event()

    def drain() -> None:
        while True:
            try:
                msg = messages.get_nowait()
            except queue_module.Empty:
                return
            if progress:
                progress.update(*msg)

    saved: dict[str, tuple[int, int]] = {}
    failure: BaseException | None = None
    signum: int | None = None
    with ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(messages, stop_event, os.getpid()),
    ) as pool:
        futures = {pool.submit(_worker, (to_dict(config), n, str(run_dir))): n for n in names}
        pending = set(futures)
        while pending:
            drain()
            if (stop() or failure is not None) and not stop_event.is_set():
                # Running workers stop at their next trial boundary; the rest never start.
                stop_event.set()
                for f in pending:
                    f.cancel()
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            for f in done:
                if f.cancelled():
                    continue
                e = f.exception()
                if e is not None:
                    failure = failure or e
                    continue
                name, n_saved, total, sig = f.result()
                saved[name] = (n_saved, total)
                signum = signum or sig
        drain()
    messages.close()
    if failure is not None:
        if isinstance(failure, BrokenProcessPool):
            raise WorkerDied(
                f"a worker process died unexpectedly ({failure}); the checkpoints in {run_dir} "
                "are intact: run the same command again to resume"
            ) from None
        raise failure
    # A stop that came after every Follower had finished stops nothing: go on to the summary.
    finished = all(saved.get(n, (0, 1))[0] == config.n_trials for n in names)
    if (stop() or signum) and not finished:
        raise _interrupted(run_dir, config, stop() or signum, saved)


def finish_exp1(run_dir: Path, config: Exp1Config, figures: bool = True) -> dict:
    """Writes trials.csv, summary.json and the figures from the per-Follower files."""
    from ssrl.experiments.metrics import summarize_exp1

    run_dir = Path(run_dir)
    with run_lock(run_dir).acquire():
        labels = {n: file_label(n) for n in config.followers}
        unfinished = [n for n, lb in labels.items() if not (run_dir / f"trials_{lb}.csv").exists()]
        if unfinished:
            total = config.n_trials
            states = ", ".join(f"{n} {_checkpoint_trials(run_dir, n)}/{total}" for n in unfinished)
            raise ValueError(
                f"{run_dir}: the run is not finished (trials saved: {states}); run `ssrl exp1` "
                "with the same options and --out again to resume it"
            )
        header = ",".join(TRIAL_COLUMNS) + "\n"
        body = "".join((run_dir / f"trials_{lb}.csv").read_text() for lb in labels.values())
        atomic_write_text(run_dir / "trials.csv", header + body)
        steps = {n: load_npz(run_dir / f"steps_{lb}.npz") for n, lb in labels.items()}
        rows = read_trials(run_dir / "trials.csv")
        from tasks import truck

        summary = summarize_exp1(config, list(truck.DEFAULT_GOALS), rows, steps)
        for name, f in summary["followers"].items():
            # Episodes a physics fault ended (rollout.UNSTABLE): counted, never hidden.
            f["unstable_trials"] = sum(r["status"] == UNSTABLE for r in rows[name])
        atomic_write_json(run_dir / "summary.json", summary)
        if figures:
            from ssrl.experiments.figures import exp1_figures

            exp1_figures(run_dir, config, truck.DEFAULT_GOALS, rows, steps, summary)
        return summary


def read_trials(path: Path) -> dict[str, list[dict]]:
    """trials.csv as {follower: [row, ...]} with typed values."""
    out: dict[str, list[dict]] = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            row = {
                "trial": int(r["trial"]),
                "phase": int(r["phase"]),
                "block": r["block"],
                "leader_goal": r["leader_goal"],
                "follower_goal": r["follower_goal"],
                "situation": int(r["situation"]),
                "n_situations": int(r["n_situations"]),
                "success": int(r["success"]),
                "steps": int(r["steps"]),
                "return": float(r["return"]),
                "status": r["status"],
                "final_x": float(r["final_x"]),
                "final_y": float(r["final_y"]),
            }
            out.setdefault(r["follower"], []).append(row)
    return out


def load_config(run_dir: str | os.PathLike) -> Exp1Config:
    """The Exp1Config of a run folder, checked field by field (errors name the file)."""
    path = Path(run_dir) / "config.json"
    data = _read_run_json(path)
    try:
        return from_dict(Exp1Config, data["config"])
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
