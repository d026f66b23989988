import math

import numpy as np
import pytest

from ssrl.leader import GoalSchedule, PDGains, PDLeader, bearing, wrap_angle


def test_bearing_and_pd_law():
    assert bearing((0, 0), math.pi / 2, (0, 5)) == pytest.approx(0.0)
    assert bearing((0, 0), math.pi / 2, (5, 0)) == pytest.approx(-math.pi / 2)
    leader = PDLeader({"g": (1.0, 1.0)}, PDGains(kp=1.0, kd=0.2), control_timestep=0.1)
    steer, speed = leader.act((0, 0), math.pi / 2, "g")  # goal 45 deg to the right
    assert steer == pytest.approx(-math.pi / 4) and speed == 3.0
    leader = PDLeader({"g": (0.0, 5.0)}, PDGains(kp=1.0, kd=0.2), control_timestep=0.1)
    leader.act((0, 0), math.pi / 2 + 0.1, "g")  # error -0.1
    steer, _ = leader.act((0, 0), math.pi / 2 + 0.05, "g")  # error -0.05, rate +0.5/s
    assert steer == pytest.approx(1.0 * -0.05 + 0.2 * 0.5)


def test_pd_law_is_bearing_and_wrap_angle_bit_for_bit():
    """act() writes bearing() and wrap_angle() out for speed: the same floats, step by step,
    across the wrap at +-pi and for a cart near and far from its goal."""
    rng = np.random.default_rng(0)
    gains = PDGains(kp=1.3, kd=0.4, max_steer=0.7)
    leader = PDLeader({"g": (2.0, -3.0)}, gains, control_timestep=0.1)
    previous = None
    for _ in range(2000):
        position = tuple(rng.uniform(-12, 12, size=2))
        heading = float(rng.uniform(-4, 4))
        error = bearing(position, heading, (2.0, -3.0))
        rate = 0.0 if previous is None else wrap_angle(error - previous) / 0.1
        previous = error
        expected = float(min(max(gains.kp * error + gains.kd * rate, -0.7), 0.7))
        assert repr(leader.act(position, heading, "g")) == repr((expected, gains.speed))


def test_leader_rejects_unknown_goal():
    with pytest.raises(ValueError, match="unknown goal 'x'"):
        PDLeader({"g": (0, 1)}).act((0, 0), 0.0, "x")


def test_schedules():
    s = GoalSchedule.blocks(["a", "b", "c"], 2)
    assert list(s.goals) == ["a", "a", "b", "b", "c", "c"]
    assert list(s.phases) == [0, 0, 1, 1, 2, 2]
    s = GoalSchedule.every(1, ["a", "b", "c"], 50, np.random.default_rng(0))
    assert len(s) == 50
    assert all(x != y for x, y in zip(s.goals, s.goals[1:], strict=False))
    s = GoalSchedule.every(3, ["a", "b"], 10, np.random.default_rng(0))
    assert len(s) == 10 and len(set(s.goals[:3])) == 1
    with pytest.raises(ValueError):
        GoalSchedule.blocks(["a"], 0)
