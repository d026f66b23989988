"""A play session: a person leads through held keys, a Follower follows, every trial is kept.

`PlaySession` owns the environment, the one stepper (`Stepper`) with a `PersonLeader` in the
Leader's seat, the Follower and the session's run folder. The server calls `start_trial`,
then `step(command)` once per control interval with the person's command, and `end_trial`
when the person leaves mid-trial. The person's goal (their intention) is set on the task, so
reward and termination follow it; the Follower sees only its `FollowerObservation`, exactly as
in Experiment 1, and a Follower that listens for the Leader's goal is refused.

The session folder is a run folder (experiment ``"play"``):

  config.json     the PlayConfig, the ssrl version and the source commit
  trials.csv      one row per finished trial (Experiment 1's columns, then the play columns)
  summary.json    the fluency measures over the session (`fluency`)
  steps_<label>/  per control step, in the engine's chunks: the Follower's action, situation,
                  goal, P(situation), the person's goal and command (``leader_action``) and
                  held keys; one chunk per trial, written when the trial ends
  follower_<label>.npz  the Follower's state when the session closed (where it has one)

Each trial's start pose is seeded by (seed, trial) as in Experiment 1, so `replay` re-simulates
any trial bit for bit from its recorded commands.
"""

from __future__ import annotations

import hashlib
import math
import os
import subprocess
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ssrl import __version__
from ssrl.config import ConfigError, FollowerConfig, check_range, to_dict
from ssrl.followers.base import TrialOutcome
from ssrl.followers.registry import build_follower, check_follower_spec, file_label
from ssrl.play import engine, fluency
from ssrl.storage import atomic_savez, atomic_write_json, atomic_write_text

EXPERIMENT = "play"
SCHEDULES = ("every", "mid", "free")
MAX_STEER = math.pi / 4  # rad, the steering servo's range (models/truck.xml)
MAX_SPEED = 3.0  # rad/s, the wheel-speed servo's range
KEY_BITS = {"left": 1, "right": 2, "up": 4, "down": 8}
PLAY_COLUMNS = (
    "switch_step",
    "first_goal",
    "disagreement",
    "push_disagreement",
    "leader_push",
    "follower_push",
    "both_push",
    "neither_push",
    "detection_delay",
)
COLUMNS = (*engine.TRIAL_COLUMNS, *PLAY_COLUMNS)


@dataclass(frozen=True)
class PlayConfig:
    """What a play session does. `schedule`: ``every`` (a new goal every `k` trials, each
    differing from the last, as Experiment 1's switching blocks), ``mid`` (one switch inside
    every trial, at a step drawn from `mid_trial_steps`) or ``free`` (no goal is set: the
    trial ends at whichever goal the cart reaches)."""

    follower: str = "ssrl"
    seed: int = 0
    time_limit: float = 20.0  # s per trial
    schedule: str = "every"
    k: int = 3
    mid_trial_steps: tuple[int, int] = (20, 80)
    # A trained Follower: the run folder's name and the sha256 of the Follower's file (the
    # folder's path is not kept: a result file holds no absolute path).
    from_run: str | None = None
    follower_sha256: str | None = None
    follower_config: FollowerConfig = field(default_factory=FollowerConfig)

    def __post_init__(self) -> None:
        o = type(self).__name__
        check_follower_spec(self.follower)
        check_range(o, "seed", self.seed, 0, 2**32 - 1, integer=True)
        check_range(o, "time_limit", self.time_limit, 0.5, 600.0)
        if self.schedule not in SCHEDULES:
            raise ConfigError(
                f"{o}.schedule must be one of {list(SCHEDULES)}, got {self.schedule!r}"
            )
        check_range(o, "k", self.k, 1, None, integer=True)
        steps = tuple(self.mid_trial_steps)
        if len(steps) != 2:
            raise ConfigError(f"{o}.mid_trial_steps must be (first, last), got {steps!r}")
        object.__setattr__(self, "mid_trial_steps", steps)
        # The switch must fall inside a trial, where there is one.
        last = round(self.time_limit / 0.1) - 1 if self.schedule == "mid" else None
        check_range(o, "mid_trial_steps", steps[0], 1, last, integer=True)
        check_range(o, "mid_trial_steps", steps[1], steps[0], last, integer=True)


class PersonLeader:
    """The Leader's seat, taken by a person: `act` returns the command last set.

    It has the `PDLeader` interface the stepper drives (`reset`, `act`); the goal it is given
    is the person's, used by the task, never by this command."""

    def __init__(self, goals: Mapping[str, tuple[float, float]]) -> None:
        self.goals = dict(goals)
        self.command = (0.0, 0.0)

    def reset(self) -> None:
        self.command = (0.0, 0.0)

    def act(self, position, heading: float, goal: str) -> tuple[float, float]:
        return self.command


def person_command(keys: int, stick: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float]:
    """(theta_L, omega_L) from held keys (`KEY_BITS`), else from a gamepad's (steer, push)."""
    if keys:
        steer = ((keys & 1) > 0) - ((keys & 2) > 0)
        push = ((keys & 4) > 0) - ((keys & 8) > 0)
    else:
        steer, push = stick
    return float(steer) * MAX_STEER, float(push) * MAX_SPEED


class GoalPlan:
    """The person's goal in each trial, drawn from the session's seed (reproducible)."""

    def __init__(self, config: PlayConfig, goals: tuple[str, ...]) -> None:
        self.config, self.goals = config, goals
        self._blocks: list[str] = []
        self._rng = np.random.default_rng([config.seed, zlib.crc32(b"play-every"), config.k])

    def block(self, trial: int) -> str:
        c = self.config
        return f"k={c.k}" if c.schedule == "every" else c.schedule

    def plan(self, trial: int) -> tuple[str | None, tuple[int, str] | None]:
        """(goal at the start, (step, new goal) of a mid-trial switch); goal None in free play."""
        c = self.config
        if c.schedule == "free":
            return None, None
        if c.schedule == "mid":
            rng = np.random.default_rng([c.seed, zlib.crc32(b"play-mid"), trial])
            first, second = rng.choice(len(self.goals), size=2, replace=False)
            step = int(rng.integers(c.mid_trial_steps[0], c.mid_trial_steps[1] + 1))
            return self.goals[first], (step, self.goals[second])
        while len(self._blocks) <= trial // c.k:
            current = self._blocks[-1] if self._blocks else None
            choices = [g for g in self.goals if g != current]
            self._blocks.append(choices[int(self._rng.integers(len(choices)))])
        return self._blocks[trial // c.k], None


def make_env(time_limit: float):
    from ssrl.tasks import truck

    return truck.load("push", task_kwargs={"random": 0, "time_limit": time_limit})


def record_layout(n_posterior: int) -> dict:
    """The StepBuffer layout of a play trial (dtypes as stored)."""
    return {
        "columns": {
            "action": ("f8", 2),  # the Follower's (theta_F, omega_F)
            "situation": ("i2", 0),
            "goal": ("i2", 0),  # the Follower's selected goal, index into the task's goals
            "leader_goal": ("i1", 0),  # the person's goal (free play: the nearest goal)
            "leader_action": ("f8", 2),  # the person's (theta_L, omega_L), as applied
            "keys": ("i1", 0),  # the held keys, KEY_BITS
        },
        "rows": {"posterior": ("f4", n_posterior)},
    }


def source_commit() -> str | None:
    """The git commit of the ssrl source, where it runs from a git checkout."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return None
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def load_trained(run_dir: str | os.PathLike, name: str):
    """(Follower, run folder name, sha256) of `name` trained in an Experiment 1 run folder."""
    path = Path(run_dir) / f"follower_{file_label(name)}.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no trained Follower {name!r} in {run_dir}")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return engine.load_follower(path), Path(run_dir).resolve().name, digest


def check_follower(follower, name: str) -> None:
    """Refuses a Follower that would learn the person's goal or needs the PD Leader's law."""
    if getattr(follower, "listens", False):
        raise ConfigError(
            f"follower {name!r} listens for the Leader's goal; in play the person's goal is "
            "never sent to the Follower, so choose one that infers it"
        )
    if hasattr(follower, "attach_predictor"):
        raise ConfigError(
            f"follower {name!r} predicts the physics with the PD Leader's law, which a person "
            "does not follow; choose another follower"
        )


class PlaySession:
    """One person's session in its run folder `out` (a new or empty folder).

    Holds the folder's run lock while open; `close()` ends a trial in progress (status
    ``"interrupted"``), writes it and releases the lock."""

    def __init__(self, config: PlayConfig, out: str | os.PathLike, follower=None) -> None:
        if not isinstance(config, PlayConfig):
            raise TypeError(f"config must be a PlayConfig, got {type(config).__name__}")
        self.config = config
        self.out = Path(out)
        self._claim_folder()
        self.env = make_env(config.time_limit)
        self.goal_names = tuple(self.env.task.goals)
        self.goal_index = {g: i for i, g in enumerate(self.goal_names)}
        if follower is None:
            seed = engine.follower_seed(config.seed, config.follower)
            follower = build_follower(
                config.follower, self.env.task.goals, config.follower_config, seed
            )
        check_follower(follower, config.follower)
        self.follower = follower
        self.label = file_label(config.follower)
        fcfg = getattr(follower, "config", config.follower_config)
        n_post = getattr(fcfg, "max_predictors", config.follower_config.max_predictors) + 1
        self.dt = self.env.control_timestep()
        capacity = round(config.time_limit / self.dt) + 1
        self.buffer = engine.StepBuffer(**record_layout(n_post), capacity=capacity)
        self.leader = PersonLeader(self.env.task.goals)
        self.stepper = engine.Stepper(self.env, self.leader, self.buffer)
        self.plan = GoalPlan(config, self.goal_names)
        self.writer = engine.ChunkWriter(engine.steps_folder(self.out, self.label), 0)
        self._csv = ",".join(COLUMNS) + "\n"
        self.rows: list[dict] = []
        self.trial = 0  # the next trial, or the one running
        self.running = False
        self.step_in_trial = 0
        self.goal: str | None = None  # the person's current goal
        self._switch: tuple[int, str] | None = None
        self._obs = None
        self._info: Mapping = {}
        self._end_info: Mapping = {}
        self.last_action = (0.0, 0.0)
        self._position = np.array(self.env.task.start_position, np.float64)
        self._heading = float(self.env.task.start_heading)
        self._previous_goal: str | None = None  # the person's goal when the last trial ended
        self._posterior_of = getattr(follower, "situation_posterior", None)
        self.closed = False

    def _claim_folder(self) -> None:
        engine.ensure_writable(self.out)
        self._lock = engine.run_lock(self.out).acquire()
        held = [p.name for p in self.out.iterdir() if not p.name.startswith(".")]
        if held:
            self._lock.release()
            raise FileExistsError(
                f"{self.out} is not empty (holds {', '.join(sorted(held)[:5])}); a play session "
                "starts in a new folder, choose another --out"
            )
        atomic_write_json(
            self.out / "config.json",
            {
                "experiment": EXPERIMENT,
                "format_version": engine.RUN_FORMAT_VERSION,
                "ssrl_version": __version__,
                "commit": source_commit(),
                "config": to_dict(self.config),
            },
        )

    # -- a trial ---------------------------------------------------------------------------

    def start_trial(self) -> None:
        if self.closed:
            raise RuntimeError("the session is closed")
        if self.running:
            raise RuntimeError(f"trial {self.trial} is running")
        goal, self._switch = self.plan.plan(self.trial)
        self.env.task.random.seed(engine.trial_seed(self.config.seed, self.trial))
        self.goal = goal
        self.env.task.set_goal(goal or self.goal_names[0])
        self.step_in_trial, self._info, self._end_info = 0, {}, {}
        self._obs = None
        if not self.stepper.reset():
            self.buffer.start(self.env.task.start_position)
            self.running = True
            self._finish(engine.UNSTABLE)
            return
        self._obs = self.stepper.observe(0)
        self._position, self._heading = self._obs.position, self._obs.heading
        if self.goal is None:
            self._free_goal(self._position)
        self.follower.begin_trial(self.trial)
        self.running = True

    def _free_goal(self, position: np.ndarray) -> None:
        """Free play: the task's goal is the one nearest the cart, so reaching any ends it."""
        goals = self.env.task.goals
        nearest = min(goals, key=lambda g: math.dist(goals[g], position))
        if nearest != self.env.task.goal:
            self.env.task.set_goal(nearest)

    def step(self, keys: int, command: tuple[float, float]) -> dict | None:
        """One control step with the person's command; the trial's row if it ended here."""
        if not self.running:
            raise RuntimeError("no trial is running; start_trial() first")
        t, task, buf = self.step_in_trial, self.env.task, self.buffer
        if self._switch is not None and t == self._switch[0]:
            self.goal = self._switch[1]
            task.set_goal(self.goal)
        elif self.goal is None:
            self._free_goal(self._obs.position)
        obs = self._obs
        action = self.follower.act(obs)
        info = self.follower.info()
        buf.reserve(t)
        lists = buf.lists
        lists["action"][t] = action
        lists["situation"][t] = info.get("situation", -1)
        lists["goal"][t] = self.goal_index.get(info.get("goal"), -1)
        lists["leader_goal"][t] = self.goal_index[task.goal]
        lists["leader_action"][t] = command
        lists["keys"][t] = keys
        if self._posterior_of is not None:
            p = self._posterior_of()
            width = buf.rows["posterior"].shape[1]
            buf.rows["posterior"][t, : len(p)] = p[:width]
        self._info, self.last_action = info, (float(action[0]), float(action[1]))
        self.leader.command = command
        if not self.stepper.step(obs, task.goal, action):
            return self._finish(engine.UNSTABLE)
        self._end_info = info
        self.step_in_trial = t + 1
        self._obs = self.stepper.observe(t + 1)
        self._position, self._heading = self._obs.position, self._obs.heading
        if self.stepper.last():
            return self._finish(task.status if task.status != "running" else "time_limit")
        return None

    def end_trial(self, status: str) -> dict | None:
        """Ends the running trial early (the person left, the server stops); its row."""
        return self._finish(status) if self.running else None

    def _switch_step(self, arrays: Mapping[str, np.ndarray]) -> int | None:
        """The step of the person's goal switch in this trial (`fluency`), None if none."""
        if self.config.schedule == "free":
            return None
        if self._switch is not None:
            return self._switch[0]
        first = self.goal_names[arrays["leader_goal"][0]] if len(arrays["leader_goal"]) else None
        changed = self._previous_goal is not None and first != self._previous_goal
        return 0 if changed else None

    def _finish(self, status: str) -> dict:
        steps = self.stepper.steps
        outcome = TrialOutcome(success=status == "goal_reached", steps=steps, status=status)
        if self._obs is not None:
            self.follower.end_trial(self._obs, outcome)
        arrays = self.buffer.view()  # the path in float64: the replay checks every bit
        end, task = self._end_info, self.env.task
        final = self._position
        switch_step = self._switch_step(arrays)
        row = {
            "trial": self.trial,
            "phase": self.trial // self.config.k if self.config.schedule == "every" else 0,
            "block": self.plan.block(self.trial),
            "leader_goal": self.goal or task.goal,
            "follower_goal": end.get("goal", ""),
            "situation": end.get("situation", -1),
            "n_situations": end.get("n_situations", 1),
            "success": int(outcome.success),
            "steps": steps,
            "return": round(self.stepper.team_return, 6),
            "status": status,
            "final_x": float(final[0]),
            "final_y": float(final[1]),
            "switch_step": "" if switch_step is None else switch_step,
            "first_goal": self.goal_names[arrays["leader_goal"][0]] if steps else "",
            **fluency.trial_fluency(arrays, self.dt, switch_step),
        }
        self.writer.add(row, arrays)
        self.writer.flush()  # the trial is on disk before anything else happens
        self.rows.append(row)
        self._csv += fluency.csv_line({"follower": self.config.follower, **row}, COLUMNS)
        atomic_write_text(self.out / "trials.csv", self._csv)
        atomic_write_json(self.out / "summary.json", fluency.summarize(self.rows, self.dt))
        self.running, self._obs = False, None
        if steps:
            self._previous_goal = self.goal_names[arrays["leader_goal"][-1]]
        self.trial += 1
        return row

    # -- what the page sees ----------------------------------------------------------------

    def state(self) -> dict:
        """The state after the last step, as the page draws it (JSON-ready)."""
        x, y = (float(v) for v in self._position)
        heading = float(self._heading)
        mind = {k: v for k, v in self._info.items() if isinstance(v, int | float | str)}
        if self._posterior_of is not None and self._info:
            mind["posterior"] = [round(float(p), 4) for p in self._posterior_of()]
        return {
            "type": "state",
            "trial": self.trial,
            "step": self.step_in_trial,
            "running": self.running,
            "cart": [round(x, 5), round(y, 5), round(heading, 5)],
            "steer": round(float(self.env.physics.steering_angle()), 5),
            "leader": list(self.leader.command),
            "follower": list(self.last_action),
            "mind": mind,
            "goal": self.goal if self.goal is not None else "",
        }

    def setup(self) -> dict:
        """What the page needs once: the goals, the arena and the session's settings."""
        from ssrl.tasks import truck

        task = self.env.task
        return {
            "type": "setup",
            "goals": {g: list(xy) for g, xy in task.goals.items()},
            "goal_radius": truck.GOAL_RADIUS,
            "arena_half_size": task.arena_half_size,
            "dt": self.dt,
            "time_limit": self.config.time_limit,
            "follower": self.config.follower,
            "schedule": self.config.schedule,
            "k": self.config.k,
        }

    def close(self) -> None:
        if self.closed:
            return
        try:
            self.end_trial("interrupted")
            if hasattr(self.follower, "state_dict"):
                atomic_savez(self.out / f"follower_{self.label}.npz", self.follower.state_dict())
        finally:
            self.closed = True
            self._lock.release()
