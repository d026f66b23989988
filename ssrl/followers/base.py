"""The interface every Follower implements, ours and a user's alike.

A Follower sees only what a sensor on the cart reads (`FollowerObservation`): the cart's
position, heading and yaw rate. It never sees the Leader's actions. `message` is the explicit
communication channel of the paper's section 2.2.1: the runner fills it with the Leader's
current goal only for a Follower whose `listens` is True (the `oracle` upper bound, and
`single-told`, the baseline with a perfect goal switch); for everyone else it is None.

Optionally, a Follower with a `give_goal(name)` method has one fixed internal goal given by
the experimenter (`single-given`): Experiment 1 calls it once, with the schedule's first goal,
before the first trial.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class FollowerObservation:
    """One control step's reading. Units: m, rad, rad/s."""

    position: np.ndarray  # cart position C, shape (2,)
    heading: float  # rad, counter-clockwise from world +x
    yaw_rate: float  # Omega, rad/s
    step: int  # control steps since the trial began
    message: str | None = None  # the Leader's goal, only on an explicit channel


@dataclass(frozen=True)
class TrialOutcome:
    """How a trial ended, told to the Follower after its last step."""

    success: bool
    steps: int
    status: str  # "goal_reached", "time_limit", "left_arena", "unstable", ...


@runtime_checkable
class Follower(Protocol):
    """What the experiment runners need from a Follower.

    Per trial the runner calls `begin_trial`, then `act` once per control step (each call
    after the first also reports the consequence of the previous action, so a learner updates
    inside `act`), then `end_trial` with the final observation.
    """

    name: str
    listens: bool  # True only for explicit communication (the runner sends `message`)

    def begin_trial(self, trial: int) -> None: ...

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        """Returns (theta_F in rad, omega_F in rad/s)."""
        ...

    def end_trial(self, obs: FollowerObservation, outcome: TrialOutcome) -> None: ...

    def info(self) -> Mapping[str, float | int | str]:
        """What the Follower believes now (selected goal, situation, ...), for the records."""
        ...
