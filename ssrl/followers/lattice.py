"""A Follower trained from one start, put to work at every checkpoint of a lattice (Exp. 2)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ssrl.followers.base import Follower, FollowerObservation, TrialOutcome


class LatticeFollower:
    """Puts a Follower in the frame of the checkpoint each segment starts at.

    Exp1 Followers know goals at (0, 7), (4.95, 4.95) and (7, 0) from their start; shifting the
    cart's position by the segment's checkpoint (the lattice node nearest to where the segment
    starts) makes those the checkpoint + U, UR, R. The Follower knows where the checkpoints
    are, never which move the Leader picked.
    """

    def __init__(self, inner: Follower, nodes: Sequence[Sequence[float]]) -> None:
        self.inner = inner
        self.name = getattr(inner, "name", type(inner).__name__)
        self.listens = bool(getattr(inner, "listens", False))
        self.nodes = np.asarray(nodes, dtype=np.float64)
        self._offset: np.ndarray | None = None

    def _shift(self, obs: FollowerObservation) -> FollowerObservation:
        if self._offset is None:
            d = np.hypot(*(self.nodes - obs.position).T)
            self._offset = self.nodes[int(np.argmin(d))].copy()
        return FollowerObservation(
            obs.position - self._offset, obs.heading, obs.yaw_rate, obs.step, obs.message
        )

    def begin_trial(self, trial: int) -> None:
        self._offset = None
        self.inner.begin_trial(trial)

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        return self.inner.act(self._shift(obs))

    def end_trial(self, obs: FollowerObservation, outcome: TrialOutcome) -> None:
        self.inner.end_trial(self._shift(obs), outcome)

    def info(self) -> Mapping[str, float | int | str]:
        return self.inner.info()
