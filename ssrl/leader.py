"""The Leader: one fixed PD controller per goal, and the schedules that pick its goal.

Pure numpy: the Leader sees the cart's pose (it knows where it is going) and outputs its half
of the action, (theta_L, omega_L). It never sees the Follower's actions.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

MAX_STEER = math.pi / 4  # rad, the agents' steering range (paper section 5.1).
CRUISE_SPEED = 3.0  # rad/s, the top of the paper's wheel-speed range {0, 3}.


_TWO_PI = 2.0 * math.pi


def wrap_angle(angle: float) -> float:
    """Wraps an angle in rad to [-pi, pi)."""
    return (angle + math.pi) % _TWO_PI - math.pi


def bearing(position: Sequence[float], heading: float, target: Sequence[float]) -> float:
    """Bearing of `target` from a pose, relative to the heading, in rad in [-pi, pi)."""
    return wrap_angle(math.atan2(target[1] - position[1], target[0] - position[0]) - heading)


@dataclass(frozen=True)
class PDGains:
    """Steering PD gains on the bearing error e (rad): theta_L = kp e + kd de/dt, clipped.

    kp = 1 steers fully (pi/4) once the goal is 45 deg off the heading; kd = 0.2 s damps the
    approach so the cart does not weave. Ours: the paper gives no values.
    """

    kp: float = 1.0
    kd: float = 0.2
    speed: float = CRUISE_SPEED
    max_steer: float = MAX_STEER

    def __post_init__(self) -> None:
        for name in ("kp", "kd", "speed", "max_steer"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"PDGains.{name} must be finite and >= 0, got {value!r}")


class PDLeader:
    """A fixed PD controller per goal: steer on the bearing error, push at constant speed."""

    def __init__(
        self,
        goals: Mapping[str, Sequence[float]],
        gains: PDGains | None = None,
        control_timestep: float = 0.1,
    ) -> None:
        if not goals:
            raise ValueError("the Leader needs at least one goal")
        if not (math.isfinite(control_timestep) and control_timestep > 0):
            raise ValueError(f"control_timestep must be > 0, got {control_timestep!r}")
        self.goals = {name: (float(x), float(y)) for name, (x, y) in goals.items()}
        self.gains = gains or PDGains()
        self.dt = float(control_timestep)
        self._previous_error: float | None = None

    def reset(self) -> None:
        """Forgets the derivative memory; call at the start of every trial."""
        self._previous_error = None

    def act(self, position: Sequence[float], heading: float, goal: str) -> tuple[float, float]:
        """Returns (theta_L, omega_L) toward `goal` from the cart pose (m, rad)."""
        try:
            target = self.goals[goal]
        except KeyError:
            raise ValueError(
                f"unknown goal {goal!r}; the Leader knows {list(self.goals)}"
            ) from None
        # bearing() and wrap_angle() written out, the same operations in the same order: the
        # Leader acts every control step, and two calls fewer are a tenth of its cost.
        angle = math.atan2(target[1] - position[1], target[0] - position[0]) - heading
        error = (angle + math.pi) % _TWO_PI - math.pi
        previous = self._previous_error
        if previous is None:
            rate = 0.0
        else:
            rate = ((error - previous + math.pi) % _TWO_PI - math.pi) / self.dt
        self._previous_error = error
        g = self.gains
        # min/max on Python floats clips exactly as np.clip, without its per-call overhead.
        steer = float(min(max(g.kp * error + g.kd * rate, -g.max_steer), g.max_steer))
        return steer, g.speed


class GoalSchedule:
    """Which goal the Leader pursues in each trial.

    `blocks(["up", "upper_right", "right"], 1000)`: the paper's Experiment 1, one phase per goal.
    `every(k, goals, n_trials, rng)`: a fresh random goal every k trials (k = 1: every trial).
    """

    def __init__(self, goals_per_trial: Sequence[str], phases: Sequence[int]) -> None:
        if len(goals_per_trial) == 0:
            raise ValueError("a schedule needs at least one trial")
        if len(phases) != len(goals_per_trial):
            raise ValueError("phases and goals_per_trial must have the same length")
        self.goals = tuple(goals_per_trial)
        self.phases = tuple(int(p) for p in phases)

    @classmethod
    def blocks(cls, goals: Sequence[str], trials_per_phase: int) -> GoalSchedule:
        if trials_per_phase < 1:
            raise ValueError(f"trials_per_phase must be >= 1, got {trials_per_phase!r}")
        seq = [g for g in goals for _ in range(trials_per_phase)]
        phases = [i for i in range(len(goals)) for _ in range(trials_per_phase)]
        return cls(seq, phases)

    @classmethod
    def every(
        cls, k: int, goals: Sequence[str], n_trials: int, rng: np.random.Generator
    ) -> GoalSchedule:
        """A random goal every k trials, each differing from the one before it."""
        if k < 1 or n_trials < 1:
            raise ValueError(f"k and n_trials must be >= 1, got k={k!r}, n_trials={n_trials!r}")
        seq: list[str] = []
        phases: list[int] = []
        current = None
        for start in range(0, n_trials, k):
            choices = [g for g in goals if g != current] or list(goals)
            current = choices[int(rng.integers(len(choices)))]
            n = min(k, n_trials - start)
            seq += [current] * n
            phases += [start // k] * n
        return cls(seq, phases)

    def __len__(self) -> int:
        return len(self.goals)

    def __getitem__(self, trial: int) -> str:
        return self.goals[trial]
