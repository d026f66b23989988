"""Experiment 1's config and its plan of trials: the Leader's goal schedule, then the switching
blocks (a new random goal every k trials) and the mid-trial block, the same for every Follower."""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ssrl.config import ConfigError, FollowerConfig, check_range, check_task_kwargs
from ssrl.followers.registry import check_follower_list
from ssrl.leader import GoalSchedule

GOAL_ORDER = ("up", "upper_right", "right")  # goal 1, 2, 3 of `--schedule`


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
        object.__setattr__(self, "followers", check_follower_list(o, self.followers))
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
