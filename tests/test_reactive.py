"""The reactive (compliance) Followers: their estimate against the simulation, their protocol,
and the mirror's trial with the PD Leader."""

import math

import numpy as np
import pytest

from ssrl.config import FollowerConfig
from ssrl.engine.rollout import run_trial
from ssrl.engine.stepper import follower_observation
from ssrl.followers import reactive
from ssrl.followers.base import Follower, FollowerObservation, TrialOutcome
from ssrl.followers.registry import FOLLOWERS, build_follower
from ssrl.leader import CRUISE_SPEED, PDLeader
from ssrl.tasks import truck

NAMES = tuple(reactive.FOLLOWERS)


def test_constants_are_the_carts():
    assert reactive.WHEELBASE == truck.WHEELBASE
    assert reactive.CONTROL_TIMESTEP == truck.CONTROL_TIMESTEP
    assert reactive.MAX_STEER == truck.MAX_STEER
    assert reactive.FULL_SPEED == truck.MAX_WHEEL_SPEED == CRUISE_SPEED


def _estimates(goal: str, seed: int, steer_of):
    """A trial with the PD Leader and the mirror; per step after the first: (estimate, true
    joint angle, forward speed now, forward speed a step ago)."""
    env = truck.load("push", task_kwargs={"random": seed, "goal": goal})
    leader = PDLeader(truck.DEFAULT_GOALS)
    follower = reactive.ReactiveFollower()
    ts = env.reset()
    leader.reset()
    follower.begin_trial(0)
    rows, step, speed = [], 0, 0.0
    while not ts.last():
        obs = follower_observation(ts, step, None)
        theta_f, omega_f = follower.act(obs)
        now = env.physics.forward_speed()
        if step > 0:
            rows.append((follower.theta_hat, env.physics.steering_angle(), now, speed))
        speed = now
        theta_l, omega_l = leader.act(obs.position, obs.heading, goal)
        ts = env.step([theta_l, omega_l, steer_of(step, theta_f), omega_f])
        step += 1
    return np.array(rows)


@pytest.mark.parametrize("goal", ["up", "upper_right", "right"])
@pytest.mark.parametrize(("sweep", "tolerance"), [(0.0, 0.01), (0.3, 0.02)])
def test_steering_estimate_matches_the_joint_angle(goal, sweep, tolerance):
    """atan(Omega L / v) against `Physics.steering_angle` in the simulation, while the cart
    rolls at a steady speed (within 5 % of the step before: v comes from the last interval's
    displacement, the interval's mean, so it lags the instant while the cart speeds up).

    On the Leader's own path (sweep 0) the tolerance is 0.01 rad (0.6 deg); measured worst
    0.005 rad: the estimate pairs the instantaneous yaw rate with the interval's mean speed.
    With the Follower sweeping its own target by a sine of 0.3 rad the joint moves up to
    0.26 rad in one control step and the tyres slip a little while it does; the tolerance is
    0.02 rad, under a tenth of that move (measured worst 0.014 rad, rms 0.008)."""
    rows = _estimates(goal, 3, lambda t, th: th + sweep * math.sin(0.4 * t))
    steady = np.abs(rows[:, 2] - rows[:, 3]) < 0.05 * np.abs(rows[:, 3])
    assert steady.sum() > 50
    if sweep:
        assert np.ptp(rows[steady, 1]) > 0.3  # the joint did turn over a real range
    err = np.abs(rows[steady, 0] - rows[steady, 1])
    assert err.max() < tolerance, err.max()


def test_bicycle_and_speed_helpers():
    # A quarter turn's chord: the cart at 1 m/s turning at 0.5 rad/s for 0.1 s.
    assert reactive.bicycle_steering(0.5, 1.0) == pytest.approx(math.atan(0.5))
    assert reactive.bicycle_steering(0.5, -1.0) == pytest.approx(-math.atan(0.5))
    assert math.isnan(reactive.bicycle_steering(0.5, 0.01))
    # Sideways motion (the centre's swing around the rear axle) does not count as speed.
    assert reactive.rear_axle_speed((0, 0), (0.0, 0.2), 0.0, 0.0, 0.1) == pytest.approx(0.0)
    assert reactive.rear_axle_speed((0, 0), (-0.1, 0.0), 0.0, 0.0, 0.1) == pytest.approx(-1.0)
    # Across the +-pi seam the midway heading is pi, not 0.
    v = reactive.rear_axle_speed((0, 0), (-0.1, 0.0), math.pi - 0.01, -math.pi + 0.01, 0.1)
    assert v == pytest.approx(1.0, rel=1e-3)


def _obs(step, x=0.0, y=0.0, h=0.0, w=0.0):
    return FollowerObservation(np.array([x, y]), h, w, step)


@pytest.mark.parametrize("name", NAMES)
def test_protocol(name):
    f = build_follower(name, truck.DEFAULT_GOALS, FollowerConfig(), np.random.SeedSequence(0))
    assert isinstance(f, Follower)
    assert FOLLOWERS[name] is reactive.FOLLOWERS[name]
    assert f.name == name and f.listens is False
    f.begin_trial(0)
    theta, omega = f.act(_obs(0))
    assert theta == 0.0 and omega == reactive.FULL_SPEED
    # Turning left at 0.45 m/s with Omega = 0.45 tan(0.3) / L: the estimate reads 0.3 rad.
    w = 0.45 * math.tan(0.3)
    for t in range(1, 6):
        theta, omega = f.act(_obs(t, x=0.045 * t, w=w))
        assert -reactive.MAX_STEER <= theta <= reactive.MAX_STEER and omega == 3.0
    assert f.theta_hat == pytest.approx(0.3, abs=1e-9)
    assert theta > 0  # every one of them turns the way the cart is turned
    info = f.info()
    assert "mode" in info and info["theta_hat"] == pytest.approx(0.3)
    f.end_trial(_obs(6), TrialOutcome(False, 6, "time_limit"))
    # A new trial forgets the last one: no previous position, so no estimate at step 0.
    f.begin_trial(1)
    assert f.act(_obs(0, x=5.0, w=1.0)) == (0.0, 3.0)
    # The state is the parameters; a different one is refused by name.
    state = f.state_dict()
    g = type(f)()
    g.load_state_dict(state)
    bad = dict(state, dt=np.array(0.2))
    with pytest.raises(ValueError, match="dt"):
        g.load_state_dict(bad)
    with pytest.raises(ValueError, match="non-finite position"):
        f.act(_obs(1, x=math.nan))


def test_mirror_at_rest_keeps_its_estimate():
    f = reactive.ReactiveFollower()
    f.begin_trial(0)
    f.act(_obs(0))
    f.act(_obs(1, x=0.045, w=0.45 * math.tan(0.2)))
    assert f.theta_hat == pytest.approx(0.2)
    f.act(_obs(2, x=0.045, w=0.3))  # no displacement: the ratio says nothing
    assert f.theta_hat == pytest.approx(0.2)


def test_filtered_smooths_and_hold_holds():
    f = reactive.FilteredReactiveFollower(alpha=0.5)
    f.begin_trial(0)
    f.act(_obs(0))
    f.act(_obs(1, x=0.045, w=0.0))
    f.act(_obs(2, x=0.090, w=0.2))  # Omega_f = 0.1, v_f = 0.45
    assert f.theta_hat == pytest.approx(math.atan(0.1 / 0.45))
    h = reactive.HoldReactiveFollower(quiet=0.02, loud=0.06, quiet_steps=3)
    h.begin_trial(0)
    h.act(_obs(0))
    # The joint sits at the Follower's own target (0, straight) for three steps: hold.
    for t in range(1, 4):
        h.act(_obs(t, x=0.045 * t, h=0.0))
    assert h.info()["mode"] == "hold" and h.hold_heading == 0.0
    # Drifted to heading 0.1 with nobody pushing: it steers back.
    theta, _ = h.act(_obs(4, x=0.18, h=0.1, w=0.0))
    assert theta == pytest.approx(-0.1)
    # A hand turns the joint well away from the target: back to complying.
    x, y = 0.18 + 0.045 * math.cos(0.1), 0.045 * math.sin(0.1)  # 0.045 m along the heading
    theta, _ = h.act(_obs(5, x=x, y=y, h=0.1, w=0.45 * math.tan(0.4)))
    assert h.mode == "comply" and theta == pytest.approx(0.4)
    for bad in ({"quiet": 0.1, "loud": 0.05}, {"quiet_steps": 0}):
        with pytest.raises(ValueError):
            reactive.HoldReactiveFollower(**bad)
    with pytest.raises(ValueError, match="alpha"):
        reactive.FilteredReactiveFollower(alpha=0.0)
    with pytest.raises(ValueError, match="mass"):
        reactive.AdmittanceFollower(mass=-1.0)


@pytest.mark.parametrize("name", NAMES)
def test_reactive_reaches_each_goal_with_the_pd_leader(name):
    """At today's conditions (averaging, K = 0.5) complying is enough: every reactive Follower
    brings the cart to each of the three goals with the PD Leader."""
    for i, goal in enumerate(truck.DEFAULT_GOALS):
        env = truck.load("push", task_kwargs={"random": i, "goal": goal})
        r = run_trial(env, PDLeader(truck.DEFAULT_GOALS), FOLLOWERS[name](), goal)
        assert r.success and r.status == "goal_reached", (name, goal, r.status)
