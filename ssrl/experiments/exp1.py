"""Experiment 1 (paper section 5.2): the Leader switches goal every phase; the Follower keeps up.

`run_exp1(config, out)` trains each Follower from scratch over the Leader's goal schedule, one
Follower per process, and writes a run folder:

  config.json            the Exp1Config that produced the run
  trials.csv             one row per (follower, trial)
  summary.json           per follower and phase: success, recovery, purity, goal match
  steps_<follower>/      per control step: cart path, Follower action, situation, goal, P(j),
                         one chunk per checkpoint interval (`records.read_steps` reads them)
  follower_<follower>.npz  the trained Follower (loads without pickle; Experiment 2 reuses it)
  checkpoint_<follower>.npz  the Follower's resumable state, every `checkpoint_every` trials
  *.png                  figures after the paper's Figs. 10-14

Each trial's start-pose noise is seeded by (seed, trial), the same for every Follower (common
random numbers), and each Follower's own randomness by (seed, follower name), so a run is
reproducible bit for bit and a resumed run equals an uninterrupted one.

Runs survive (README, "Reliability"): every file is written atomically; running the same command
on the same folder resumes from the last checkpoints; SIGINT/SIGTERM stop at the next trial
boundary after a checkpoint (`RunInterrupted`); one process at a time writes a run folder
(`runlock`); a physics fault ends one trial as "unstable", not the run. The machinery is the
engine's (`runs`, `parallel`, `progress`, `stepper`, `records`); this module holds what is
Experiment 1's own: its config, its plan of trials, one trial's row and the summary.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ssrl.config import (
    ConfigError,
    FollowerConfig,
    check_range,
    check_task_kwargs,
    from_dict,
    to_dict,
)
from ssrl.engine import records, runs
from ssrl.engine.identifiability import SwitchProbe, attach_physics
from ssrl.engine.parallel import StopRequest, WorkerDied, run_members
from ssrl.engine.progress import Progress
from ssrl.engine.rollout import UNSTABLE, play_trial, record_columns
from ssrl.engine.runlock import follower_lock, run_lock
from ssrl.engine.runs import (
    CHECKPOINT_FORMAT_VERSION,
    RUN_FORMAT_VERSION,
    CheckpointError,
    RunInterrupted,
    json_ready,
)
from ssrl.engine.stepper import StepBuffer, Stepper
from ssrl.followers.registry import build_follower, check_follower_spec, file_label
from ssrl.leader import GoalSchedule, PDLeader
from ssrl.provenance import stamp
from ssrl.storage import atomic_savez, atomic_write_json, remove_stale_temporaries

__all__ = [
    "CHECKPOINT_FORMAT_VERSION",
    "RUN_FORMAT_VERSION",
    "CheckpointError",
    "Exp1Config",
    "RunInterrupted",
    "WorkerDied",
    "finish_exp1",
    "load_config",
    "plan_trials",
    "read_trials",
    "run_exp1",
    "run_follower",
]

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
    """The Leader's goal in each learning phase, in order: goal names or 1-3 (GOAL_ORDER)."""
    trials_per_phase: int = 1000
    """Trials in each phase of the schedule, >= 1."""
    seed: int = 0
    """Seeds the start poses and every Follower, 0 to 2^32 - 1."""
    followers: tuple[str, ...] = ("ssrl", "single", "single-given", "single-told", "oracle")
    """The Followers, each run on the same trials: registered names (followers.registry) or a
    user's as package.module:factory."""
    time_limit: float = 16.0
    """Seconds per trial, > 0 (16 s: 160 decisions)."""
    checkpoint_every: int = 100
    """Trials between resumable checkpoints, >= 1."""
    follower: FollowerConfig = field(default_factory=FollowerConfig)
    """The parameters of every Follower's learners."""
    switch_every: tuple[int, ...] = ()
    """After the schedule, evaluation blocks (learning still on) in which the Leader picks a new
    random goal every k trials (k = 1: every trial), one block of trials_per_k per k >= 1."""
    trials_per_k: int = 300
    """Trials in each switch_every block, >= 1."""
    mid_trial_trials: int = 0
    """Then trials in which the Leader changes goal once inside every trial, >= 0."""
    mid_trial_steps: tuple[int, int] = (20, 80)
    """(first, last) control step of the mid-trial switch, drawn uniformly; inside a trial."""
    task_kwargs: dict[str, Any] = field(default_factory=dict)
    """The task's conditions (tasks.conditions: authority, an intermittent Leader, sensor
    noise, leader_delay) as a JSON object; empty: the paper's task."""

    def __post_init__(self) -> None:
        o = type(self).__name__
        object.__setattr__(self, "task_kwargs", check_task_kwargs(o, self.task_kwargs))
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


def switch_to_identify(plans: Sequence[TrialPlan], trial: int) -> tuple[int, str] | None:
    """(step, old goal) of the Leader's switch in a switching-block trial, else None: a
    mid-trial switch, or a trial whose goal differs from the one the last trial ended on. The
    trials the identifiability probe covers, in a run and in its replay (`posthoc`)."""
    plan = plans[trial]
    if plan.block == "learn":
        return None
    if plan.switch is not None:
        return plan.switch[0], plan.goal
    if trial == 0:
        return None
    last = plans[trial - 1]
    previous = last.switch[1] if last.switch is not None else last.goal
    return (0, previous) if previous != plan.goal else None


def trial_seed(seed: int, trial: int) -> int:
    """The start-pose seed of a trial: shared by every Follower, independent across trials."""
    return int(np.random.SeedSequence([seed, trial]).generate_state(1)[0])


def follower_seed(seed: int, name: str) -> np.random.SeedSequence:
    return np.random.SeedSequence([seed, zlib.crc32(name.encode())])


def make_env(config: Exp1Config):
    from tasks import truck

    return truck.load(
        "push", task_kwargs={"random": 0, "time_limit": config.time_limit, **config.task_kwargs}
    )


# -- one Follower's run --------------------------------------------------------------------

FIGURES = ("trajectories", "success", "switching", "goal_probabilities")
FIGURES += ("situation_probabilities", "reward_functions")
# What an Experiment 1 run writes into its folder: all that --fresh may delete.
RUN_KIND = runs.RunKind(
    "exp1",
    files=(
        r"config\.json",
        r"trials\.csv",
        r"summary\.json",
        r"trials_.+\.csv",
        r"steps_.+\.npz",  # the single-file step records of run folder version 1
        r"follower_.+\.npz",
        r"checkpoint_.+\.npz",
        *(rf"{f}\.png" for f in FIGURES),
    ),
    folders=(r"steps_.+",),
)


class Exp1Member:
    """One Follower's Experiment 1, trial by trial (`runs.Member`)."""

    def __init__(self, config: Exp1Config, name: str) -> None:
        self.config, self.name = config, name
        self.env = make_env(config)
        goals = self.env.task.goals
        self.goal_index = {g: i for i, g in enumerate(goals)}
        leader = PDLeader(goals, control_timestep=self.env.control_timestep())
        seed = follower_seed(config.seed, name)
        self.follower = build_follower(name, goals, config.follower, seed)
        give_goal = getattr(self.follower, "give_goal", None)
        if give_goal is not None:
            # A Follower with an explicitly given goal (single-given): the schedule's first.
            give_goal(config.schedule[0])
        attach_physics(self.follower, self.env)  # the ideal observer's predictor
        self.plans = plan_trials(config)
        n_post = config.follower.max_predictors + 1
        capacity = round(config.time_limit / self.env.control_timestep()) + 1
        self.buffer = StepBuffer(**record_columns(n_post), capacity=capacity)
        self.stepper = Stepper(self.env, leader, self.buffer)
        # The switching blocks fork the physics after each switch (`identifiability`).
        switching = any(p.block != "learn" for p in self.plans)
        self.probe = SwitchProbe(self.env) if switching else None

    def identify(self, trial: int) -> tuple[int, str] | None:
        """(step, old goal) of the Leader's switch in this trial, or None (`switch_to_identify`)."""
        return switch_to_identify(self.plans, trial)

    def state_dict(self) -> dict[str, np.ndarray] | None:
        if not hasattr(self.follower, "state_dict"):
            return None  # a user's Follower without state_dict(): it restarts instead
        return {f"follower.{k}": v for k, v in self.follower.state_dict().items()}

    def load_state_dict(self, state) -> None:
        from ssrl.followers.modular import FOLLOWERS, check_saved_state

        state = {k[len("follower.") :]: v for k, v in state.items() if k.startswith("follower.")}
        if type(self.follower) is FOLLOWERS.get(self.name):
            check_saved_state(self.follower.state_dict(), state)
        self.follower.load_state_dict(state)

    def run_trial(self, trial: int) -> tuple[dict, dict[str, np.ndarray]]:
        plan = self.plans[trial]
        self.env.task.random.seed(trial_seed(self.config.seed, trial))
        r = play_trial(
            self.stepper,
            self.follower,
            plan.goal,
            trial,
            plan.switch,
            self.goal_index,
            probe=self.probe,
            identify=self.identify(trial),
        )
        end = r.end_info
        row = {
            "trial": trial,
            "phase": plan.phase,
            "block": plan.block,
            "leader_goal": r.leader_goal,
            "follower_goal": end.get("goal", ""),
            "situation": end.get("situation", -1),
            "n_situations": end.get("n_situations", 1),
            "success": int(r.success),
            "steps": r.steps,
            "return": round(r.team_return, 6),
            "status": r.status,
            "final_x": float(r.final_position[0]),
            "final_y": float(r.final_position[1]),
        }
        arrays = self.buffer.view()
        arrays["path"] = arrays["path"].astype(np.float32)
        return row, arrays

    def finish(self, run_dir: Path, label: str) -> None:
        if hasattr(self.follower, "state_dict"):
            atomic_savez(run_dir / f"follower_{label}.npz", self.follower.state_dict())


def checkpoint_meta(config: Exp1Config) -> dict:
    """What a checkpoint must agree with to be resumed in this run."""
    config_json = json_ready(to_dict(config))
    return {"experiment": "exp1", "n_trials": config.n_trials, "config": config_json}


def run_follower(
    config: Exp1Config,
    name: str,
    run_dir: str | os.PathLike,
    progress: Callable[[str, int, int, float], None] | None = None,
    stop_after: int | None = None,
    stop: Callable[[], int | bool | None] | None = None,
) -> None:
    """Trains one Follower over the schedule, checkpointing; resumes from a checkpoint.

    `stop` is polled at every trial boundary; once it returns a true value (a signal number,
    or True for SIGINT) the Follower's state is checkpointed there and `RunInterrupted` raised.
    Holds the Follower's lock (`runlock`) while it runs: one writer per Follower's files.
    """
    runs.run_member(
        Exp1Member(config, name),
        name,
        file_label(name),
        Path(run_dir),
        config.n_trials,
        config.checkpoint_every,
        checkpoint_meta(config),
        TRIAL_COLUMNS,
        progress,
        stop_after,
        stop,
    )


def load_checkpoint(run_dir: str | os.PathLike, name: str, config: Exp1Config):
    """(next trial, Follower) of a Follower's checkpoint; CheckpointError naming the file."""
    path = runs.checkpoint_path(Path(run_dir), file_label(name))
    member = Exp1Member(config, name)
    try:
        meta = checkpoint_meta(config)
        next_trial, state = runs.load_checkpoint(path, name, meta, config.n_trials)
        member.load_state_dict(state)
    except (ValueError, KeyError, TypeError, IndexError, AttributeError) as e:
        raise runs.damaged(path, name, e) from None
    return next_trial, member.follower


def _checkpoint_trials(run_dir: Path, name: str) -> int:
    return runs.checkpoint_trials(Path(run_dir), file_label(name))


def _member_job(config_dict: dict, name: str, run_dir: str, report, stop) -> None:
    """One Follower's run, as `parallel.run_members` starts it (here or in a worker)."""
    run_follower(from_dict(Exp1Config, config_dict), name, run_dir, report, stop=stop)


# -- the whole experiment ------------------------------------------------------------------


def _finished(run_dir: Path, config_json: dict) -> bool:
    names = config_json.get("followers", ())
    return (run_dir / "summary.json").exists() and all(
        (run_dir / f"trials_{file_label(n)}.csv").exists() for n in names
    )


def _check_config(data: dict, path: Path) -> None:
    try:
        from_dict(Exp1Config, data)  # unknown keys and bad values, named
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def prepare_run_dir(run_dir: Path, config_json: dict, fresh: bool) -> bool:
    """Creates or reopens a run folder; True if it already holds this config's finished run.

    A different config in an existing folder is refused, and so is --fresh on a folder that is
    not an Experiment 1 run (`runs.fresh_delete`)."""
    run_dir = Path(run_dir)
    return runs.prepare_run_dir(
        run_dir,
        "exp1",
        config_json,
        fresh,
        lambda data: _check_config(data, run_dir / "config.json"),
        RUN_KIND,
        lambda d: _finished(d, config_json),
        # A folder written before a field existed (task_kwargs) holds it at its default.
        lambda data: to_dict(from_dict(Exp1Config, data)),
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
    runs.ensure_writable(run_dir)
    with run_lock(run_dir).acquire():
        names = list(config.followers)
        # Workers of an earlier, killed run may still hold a Follower: they stop at their next
        # trial boundary, so wait for them before touching anything.
        for name in names:
            follower_lock(run_dir, file_label(name)).acquire(wait=runs.FOLLOWER_LOCK_WAIT).release()
        prepare_run_dir(run_dir, to_dict(config), fresh)
        remove_stale_temporaries(run_dir)  # safe: no one else writes here now
        workers = max(1, min(workers or os.cpu_count() or 1, len(names)))
        progress = None if quiet else Progress(names)
        with StopRequest(announce=not quiet).installed() as stop:
            run_members(
                _member_job,
                to_dict(config),
                names,
                run_dir,
                config.n_trials,
                workers,
                progress.update if progress else None,
                stop,
                lambda signum, saved: _interrupted(run_dir, config, signum, saved),
            )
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
        f"stopped by {runs.signal_name(signum)}: {', '.join(parts)}. Run the same command on "
        f"{run_dir} again to resume from there (--fresh starts over)",
        signum,
        saved,
    )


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
        runs.write_trials_csv(run_dir, labels.values(), TRIAL_COLUMNS)
        steps = {n: records.read_steps(run_dir, lb) for n, lb in labels.items()}
        # A run made before the probe: its flags replayed after it (`posthoc`), if there.
        steps = {n: records.with_identified(run_dir, labels[n], st) for n, st in steps.items()}
        rows = read_trials(run_dir / "trials.csv")
        from tasks import truck

        summary = summarize_exp1(config, list(truck.DEFAULT_GOALS), rows, steps)
        for name, f in summary["followers"].items():
            # Trials a physics fault ended (stepper.UNSTABLE): counted, never hidden.
            f["unstable_trials"] = sum(r["status"] == UNSTABLE for r in rows[name])
        atomic_write_json(run_dir / "summary.json", stamp(summary, run_dir, run_folder=True))
        if figures:
            from ssrl.experiments.figures import exp1_figures

            exp1_figures(run_dir, config, truck.DEFAULT_GOALS, rows, steps, summary)
        return summary


_ROW_TYPES = {
    "trial": int,
    "phase": int,
    "situation": int,
    "n_situations": int,
    "success": int,
    "steps": int,
    "return": float,
    "final_x": float,
    "final_y": float,
}


def read_trials(path: Path) -> dict[str, list[dict]]:
    """trials.csv as {follower: [row, ...]} with typed values."""
    return runs.read_csv_rows(Path(path), _ROW_TYPES)


def load_config(run_dir: str | os.PathLike) -> Exp1Config:
    """The Exp1Config of a run folder, checked field by field (errors name the file)."""
    path = Path(run_dir) / "config.json"
    data = runs.read_run_json(path, "exp1")
    try:
        return from_dict(Exp1Config, data["config"])
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
