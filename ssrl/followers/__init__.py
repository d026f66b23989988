"""Followers: ours (`ssrl`), the paper's baseline (`single`), the explicit-communication bound
(`oracle`), all behind the `Follower` protocol that a user's own learner can implement."""

from ssrl.followers.base import Follower, FollowerObservation, TrialOutcome

__all__ = ["Follower", "FollowerObservation", "TrialOutcome"]
