"""The random and the fixed (straight) Followers: their actions, their seeding, their state."""

from __future__ import annotations

import numpy as np
import pytest

from ssrl.config import FollowerConfig
from ssrl.followers.base import FollowerObservation
from ssrl.followers.fixed import MAX_STEER, MAX_WHEEL_SPEED, RandomFollower, StraightFollower
from ssrl.followers.registry import build_follower

GOALS = {"up": (0.0, 7.0), "right": (7.0, 0.0)}


def _obs(step: int = 0, **kw) -> FollowerObservation:
    values = {"position": np.zeros(2), "heading": 1.57, "yaw_rate": 0.0}
    values.update(kw)
    return FollowerObservation(step=step, **values)


def test_straight_always_steers_straight_at_full_speed():
    f = StraightFollower(GOALS)
    f.begin_trial(0)
    assert {f.act(_obs(t, yaw_rate=0.3 * t)) for t in range(5)} == {(0.0, MAX_WHEEL_SPEED)}


def test_random_draws_uniformly_in_the_action_ranges_and_is_seeded():
    a = RandomFollower(GOALS, seed=np.random.SeedSequence(3))
    b = RandomFollower(GOALS, seed=np.random.SeedSequence(3))
    acts = np.array([a.act(_obs(t)) for t in range(4000)])
    assert acts.tolist() == [list(b.act(_obs(t))) for t in range(4000)]
    assert np.all(np.abs(acts[:, 0]) <= MAX_STEER) and np.all(np.abs(acts[:, 1]) <= MAX_WHEEL_SPEED)
    # Uniform on [-a, a]: mean 0, sd a / sqrt(3); 4000 draws put the sample mean within 4 se.
    for col, half in ((0, MAX_STEER), (1, MAX_WHEEL_SPEED)):
        sd = half / np.sqrt(3)
        assert abs(acts[:, col].mean()) < 4 * sd / np.sqrt(len(acts))
        assert abs(acts[:, col].std() - sd) < 0.05 * sd


def test_random_resumes_its_stream_from_its_state():
    a = RandomFollower(GOALS, seed=np.random.SeedSequence(1))
    [a.act(_obs()) for _ in range(7)]
    b = RandomFollower(GOALS, seed=np.random.SeedSequence(99))
    b.load_state_dict(a.state_dict())
    assert [a.act(_obs()) for _ in range(5)] == [b.act(_obs()) for _ in range(5)]


@pytest.mark.parametrize("name", ["random", "straight"])
def test_registered_and_refuse_a_non_finite_reading(name):
    f = build_follower(name, GOALS, FollowerConfig(), np.random.SeedSequence(0))
    assert not f.listens
    with pytest.raises(ValueError, match="yaw_rate"):
        f.act(_obs(yaw_rate=float("nan")))
