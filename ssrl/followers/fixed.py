"""The simplest Followers a referee tries first: a random policy and a fixed one.

- `random` (`RandomFollower`): each control step, steering and wheel speed drawn uniformly
  from the Follower's action ranges, from its own seeded generator. What any Follower must
  beat to claim it does something.
- `straight` (`StraightFollower`): a fixed policy, steering 0 and full wheel speed, every step.
  The cart then goes where the Leader's half of the steering takes it, at full speed: what
  pushing without following gives.

Neither has a goal, learns or listens. The random generator is their only state across
trials (`state_dict`), so a resumed run continues the same stream.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence

import numpy as np

from ssrl.config import FollowerConfig
from ssrl.followers.base import FollowerObservation, TrialOutcome

MAX_STEER = math.pi / 4  # rad, the Follower's steering target range (tasks/truck.py)
MAX_WHEEL_SPEED = 3.0  # rad/s, its wheel-speed target range, +-


def check_finite(obs: FollowerObservation) -> None:
    """Refuses an observation with a non-finite reading, naming the reading."""
    for name, value in (
        ("position", obs.position),
        ("heading", obs.heading),
        ("yaw_rate", obs.yaw_rate),
    ):
        if not np.all(np.isfinite(value)):
            raise ValueError(
                f"FollowerObservation.{name} must be finite, got {np.asarray(value).tolist()!r}"
            )


class _Goalless:
    """What both share: no goal, nothing told, nothing learned from a trial's end."""

    listens = False

    def begin_trial(self, trial: int) -> None:
        pass

    def end_trial(self, obs: FollowerObservation, outcome: TrialOutcome) -> None:
        pass

    def info(self) -> dict[str, float | int | str]:
        return {}


class StraightFollower(_Goalless):
    """Steers straight and pushes at full wheel speed, whatever happens."""

    name = "straight"

    def __init__(
        self,
        goals: Mapping[str, Sequence[float]] | None = None,
        config: FollowerConfig | None = None,
        seed: np.random.SeedSequence | int | None = None,
    ) -> None:
        del goals, config, seed  # no goal, no parameters, no randomness

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        check_finite(obs)
        return 0.0, MAX_WHEEL_SPEED


class RandomFollower(_Goalless):
    """Uniformly random steering and wheel speed each step, from a seeded generator."""

    name = "random"

    def __init__(
        self,
        goals: Mapping[str, Sequence[float]] | None = None,
        config: FollowerConfig | None = None,
        seed: np.random.SeedSequence | int | None = None,
    ) -> None:
        del goals, config
        self.rng = np.random.default_rng(seed)

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        check_finite(obs)
        theta, omega = self.rng.uniform(
            (-MAX_STEER, -MAX_WHEEL_SPEED), (MAX_STEER, MAX_WHEEL_SPEED)
        )
        return float(theta), float(omega)

    def state_dict(self) -> dict[str, np.ndarray]:
        # The generator's state as a JSON string array: the npz checkpoint stays pickle-free.
        return {"rng": np.array(json.dumps(self.rng.bit_generator.state))}

    def load_state_dict(self, state: Mapping[str, np.ndarray]) -> None:
        self.rng.bit_generator.state = json.loads(str(state["rng"]))


FOLLOWERS = {"random": RandomFollower, "straight": StraightFollower}
