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
"""

from __future__ import annotations

import csv
import io
import json
import os
import sys
import time
import zlib
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ssrl import __version__
from ssrl.config import ConfigError, FollowerConfig, check_range, from_dict, to_dict
from ssrl.experiments.rollout import TrialRecord, run_trial
from ssrl.followers.registry import build_follower, check_follower_spec, file_label
from ssrl.leader import GoalSchedule, PDLeader
from ssrl.storage import atomic_savez, atomic_write_json, atomic_write_text, load_npz, read_json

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
            raise ConfigError(f"{o}.follower must be a FollowerConfig")
        for k in self.switch_every:
            check_range(o, "switch_every", k, 1, None, integer=True)
        check_range(o, "trials_per_k", self.trials_per_k, 1, None, integer=True)
        check_range(o, "mid_trial_trials", self.mid_trial_trials, 0, None, integer=True)
        lo, hi = self.mid_trial_steps
        check_range(o, "mid_trial_steps", lo, 1, None, integer=True)
        check_range(o, "mid_trial_steps", hi, lo, round(self.time_limit / 0.1) - 1, integer=True)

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


def _save_checkpoint(run_dir: Path, name: str, next_trial: int, follower, log: _Log) -> None:
    if not hasattr(follower, "state_dict"):
        return  # a user's Follower without state_dict(): it restarts instead of resuming
    arrays = {f"follower.{k}": v for k, v in follower.state_dict().items()}
    arrays.update({f"log.{k}": v for k, v in log.arrays().items()})
    arrays["next_trial"] = np.array(next_trial)
    arrays["rows"] = np.array(json.dumps(log.rows))
    atomic_savez(_checkpoint_path(run_dir, name), arrays)


def _load_checkpoint(run_dir: Path, name: str, follower, n_posterior: int):
    d = load_npz(_checkpoint_path(run_dir, name))
    try:
        follower.load_state_dict(
            {k[len("follower.") :]: v for k, v in d.items() if k.startswith("follower.")}
        )
        rows = json.loads(str(d["rows"]))
        log = _Log.from_arrays(
            rows, {k[len("log.") :]: v for k, v in d.items() if k.startswith("log.")}, n_posterior
        )
        next_trial = int(d["next_trial"])
    except (KeyError, ValueError, json.JSONDecodeError) as e:
        raise ValueError(f"{_checkpoint_path(run_dir, name)}: damaged checkpoint ({e})") from None
    return next_trial, log


def run_follower(
    config: Exp1Config,
    name: str,
    run_dir: str | os.PathLike,
    progress: Callable[[str, int, int, float], None] | None = None,
    stop_after: int | None = None,
) -> dict[str, np.ndarray]:
    """Trains one Follower over the schedule, checkpointing; resumes from a checkpoint."""
    run_dir = Path(run_dir)
    env = make_env(config)
    goals = env.task.goals
    goal_index = {g: i for i, g in enumerate(goals)}
    leader = PDLeader(goals, control_timestep=env.control_timestep())
    follower = build_follower(name, goals, config.follower, follower_seed(config.seed, name))
    plans = plan_trials(config)
    n_post = config.follower.max_predictors + 1
    start, log = 0, _Log(n_post)
    if _checkpoint_path(run_dir, name).exists():
        start, log = _load_checkpoint(run_dir, name, follower, n_post)
    successes = [r["success"] for r in log.rows]
    for trial in range(start, len(plans)):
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
            _save_checkpoint(run_dir, name, done, follower, log)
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


def _worker(args) -> str:
    config_dict, name, run_dir, queue = args
    config = from_dict(Exp1Config, config_dict)

    def report(name, done, total, rate):
        if queue is not None and (done % 10 == 0 or done == total):
            queue.put((name, done, total, rate))

    run_follower(config, name, run_dir, report)
    return name


class _Progress:
    """One status line per Follower: trials done and the live 50-trial success rate."""

    def __init__(self, names: Sequence[str], stream=sys.stderr) -> None:
        self.state = {n: (0, 1, 0.0) for n in names}
        self.stream = stream
        self.tty = stream.isatty()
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


def prepare_run_dir(run_dir: Path, config_json: dict, fresh: bool) -> None:
    """Creates or reopens a run folder; a different config in an existing folder is refused."""
    run_dir.mkdir(parents=True, exist_ok=True)
    probe = run_dir / ".write-test"
    try:
        probe.write_text("ok")
        probe.unlink()
    except OSError as e:
        raise ValueError(f"run folder {run_dir} is not writable: {e}") from None
    existing = run_dir / "config.json"
    config_json = json.loads(json.dumps(config_json))  # tuples -> lists, as read back
    if fresh:
        for p in run_dir.iterdir():
            if p.is_file() and (p.suffix in {".npz", ".csv", ".json", ".png"}):
                p.unlink()
    elif existing.exists():
        old = read_json(existing)
        if old.get("config") != config_json:
            raise ValueError(
                f"{run_dir} holds a run with a different config; use --fresh to start over "
                "or another --out"
            )
    atomic_write_json(
        existing, {"experiment": "exp1", "ssrl_version": __version__, "config": config_json}
    )


def run_exp1(
    config: Exp1Config,
    out: str | os.PathLike,
    workers: int | None = None,
    fresh: bool = False,
    figures: bool = True,
    quiet: bool = False,
) -> dict:
    """Runs Experiment 1 into `out` (resuming what is there) and returns the summary."""
    run_dir = Path(out)
    config_json = to_dict(config)
    prepare_run_dir(run_dir, config_json, fresh)
    names = list(config.followers)
    workers = max(1, min(workers or os.cpu_count() or 1, len(names)))
    progress = None if quiet else _Progress(names)
    if workers == 1:
        for name in names:
            run_follower(config, name, run_dir, progress.update if progress else None)
    else:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # a fresh interpreter: no inherited MuJoCo/GL state
        with ctx.Manager() as manager:
            queue = manager.Queue()
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                futures = [
                    pool.submit(_worker, (config_json, n, str(run_dir), queue)) for n in names
                ]
                pending = set(futures)
                while pending:
                    while not queue.empty():
                        msg = queue.get()
                        if progress:
                            progress.update(*msg)
                    pending = {f for f in pending if not f.done()}
                    time.sleep(0.2)
                for f in futures:
                    f.result()  # re-raise a worker's error here
                while not queue.empty():
                    msg = queue.get()
                    if progress:
                        progress.update(*msg)
    return finish_exp1(run_dir, config, figures)


def finish_exp1(run_dir: Path, config: Exp1Config, figures: bool = True) -> dict:
    """Writes trials.csv, summary.json and the figures from the per-Follower files."""
    from ssrl.experiments.metrics import summarize_exp1

    header = ",".join(TRIAL_COLUMNS) + "\n"
    body = "".join((run_dir / f"trials_{file_label(n)}.csv").read_text() for n in config.followers)
    atomic_write_text(run_dir / "trials.csv", header + body)
    steps = {n: load_npz(run_dir / f"steps_{file_label(n)}.npz") for n in config.followers}
    rows = read_trials(run_dir / "trials.csv")
    from tasks import truck

    summary = summarize_exp1(config, list(truck.DEFAULT_GOALS), rows, steps)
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
    data = read_json(Path(run_dir) / "config.json")
    try:
        return from_dict(Exp1Config, data["config"])
    except KeyError:
        raise ValueError(f"{run_dir}/config.json has no 'config' entry") from None
