"""Synthetic dynamics for the detector tests (shared by test_exp2, test_bocpd and
test_calibrate_cusum; not a test module)."""

from __future__ import annotations

import math

import numpy as np

from ssrl.followers.base import FollowerObservation


def drive(follower, schedule, seed, trial=0):
    """Yaw rate 0.3 + 0.5 theta_F in situation 0, -0.3 + 0.5 theta_F in 1, noise 0.05; returns
    the Follower's selected situation at each step."""
    rng = np.random.default_rng(seed)
    pos, yaw, sits = np.zeros(2), 0.0, []
    follower.begin_trial(trial)
    for t, s in enumerate(schedule):
        a = follower.act(FollowerObservation(pos.copy(), math.pi / 2, yaw, t))
        sits.append(follower.situation)
        yaw = (0.3 if s == 0 else -0.3) + 0.5 * a[0] + rng.normal(0, 0.05)
        pos = pos + rng.normal(0, 0.01, 2)
    return np.array(sits)
