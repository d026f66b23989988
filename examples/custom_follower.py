"""A Follower of your own, run by the experiments beside ours.

`make(goals, config, seed)` is the factory the experiment runner calls (by the name
``"examples.custom_follower:make"``); it returns an object with the Follower protocol's four
methods (`ssrl/followers/base.py`). This one learns nothing: it guesses the Leader's goal as the
one the cart is heading most directly toward, steers toward it and always pushes at full speed.
It reads only the cart's sensors, as every Follower must.

    from ssrl.experiments.exp1 import Exp1Config, run_exp1
    config = Exp1Config(followers=("ssrl", "examples.custom_follower:make"), trials_per_phase=2)
    run_exp1(config, "runs/custom")     # from a checkout, with the repository root on sys.path
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from ssrl.config import FollowerConfig
from ssrl.followers.base import FollowerObservation, TrialOutcome

MAX_STEER = math.pi / 4  # rad, each agent's steering range
FULL_SPEED = 3.0  # rad/s, the top of each agent's wheel-speed range
GAIN = 1.0  # rad of steering per rad of bearing error: full lock at 45 degrees off


class HeadingFollower:
    """Steer toward the goal most nearly ahead of the cart; always push."""

    name = "heading"
    listens = False  # True would ask the runner for the Leader's goal (explicit communication)

    def __init__(self, goals: Mapping[str, Sequence[float]]) -> None:
        self.goal_names = tuple(goals)
        self.goal_xy = np.array([goals[g] for g in self.goal_names], dtype=np.float64)
        self.goal = self.goal_names[0]
        self.successes = 0

    def begin_trial(self, trial: int) -> None:
        self.goal = self.goal_names[0]

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        rel = self.goal_xy - obs.position
        bearing = np.arctan2(rel[:, 1], rel[:, 0]) - obs.heading
        bearing = (bearing + math.pi) % (2 * math.pi) - math.pi  # wrapped to [-pi, pi)
        # The Leader steers toward its goal, so the cart turns toward it: the goal most nearly
        # ahead is this Follower's guess of the Leader's.
        best = int(np.argmin(np.abs(bearing)))
        self.goal = self.goal_names[best]
        steer = float(np.clip(GAIN * bearing[best], -MAX_STEER, MAX_STEER))
        return steer, FULL_SPEED

    def end_trial(self, obs: FollowerObservation, outcome: TrialOutcome) -> None:
        self.successes += int(outcome.success)

    def info(self) -> dict[str, float | int | str]:
        # "goal" fills trials.csv's follower_goal column, so summary.json reports goal_match.
        return {"goal": self.goal, "successes": self.successes}


def make(
    goals: Mapping[str, Sequence[float]],
    config: FollowerConfig,
    seed: np.random.SeedSequence,
) -> HeadingFollower:
    """The factory: internal goals {name: (x, y)}, the run's FollowerConfig, a seed (unused)."""
    return HeadingFollower(goals)
