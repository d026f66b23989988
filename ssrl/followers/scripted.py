"""Scripted Followers for demos and physics checks: no learning."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from ssrl.followers.base import FollowerObservation, TrialOutcome
from ssrl.leader import PDGains, PDLeader


class CopyFollower:
    """Issues exactly the Leader's commands: told the goal, it runs the Leader's own PD law.

    Same controller, same state, same inputs, so its (theta_F, omega_F) equals (theta_L, omega_L)
    at every step: the cooperating partner of the physics checks.
    """

    name = "copy"
    listens = True

    def __init__(self, goals: Mapping[str, Sequence[float]], gains: PDGains | None = None) -> None:
        self._pd = PDLeader(goals, gains)

    def begin_trial(self, trial: int) -> None:
        self._pd.reset()

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        if obs.message is None:
            raise RuntimeError("CopyFollower needs the explicit channel (listens=True)")
        return self._pd.act(obs.position, obs.heading, obs.message)

    def end_trial(self, obs: FollowerObservation, outcome: TrialOutcome) -> None:
        pass

    def info(self) -> dict[str, float | int | str]:
        return {}


class ConstantFollower:
    """Holds one action throughout: (0, 0) is an idle partner, (0, 3) pushes straight."""

    listens = False

    def __init__(self, steer: float = 0.0, speed: float = 0.0, name: str = "idle") -> None:
        self.name = name
        self._action = (float(steer), float(speed))

    def begin_trial(self, trial: int) -> None:
        pass

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        return self._action

    def end_trial(self, obs: FollowerObservation, outcome: TrialOutcome) -> None:
        pass

    def info(self) -> dict[str, float | int | str]:
        return {}
