"""Physics fidelity: the simulation against the equations it is meant to follow."""

import itertools
import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from ssrl.engine.rollout import run_trial
from ssrl.followers.scripted import ConstantFollower, CopyFollower
from ssrl.leader import PDLeader
from ssrl.studies.physics import step_responses
from ssrl.tasks import truck

STEERS = (-math.pi / 4, -math.pi / 8, 0.0, math.pi / 8, math.pi / 4)
SPEEDS = (0.0, 1.5, 3.0)


@pytest.fixture(scope="module")
def physics():
    return truck.Physics.from_xml_string(*truck.get_model_and_assets())


def settle(physics, action, seconds=3.0):
    physics.set_pose(0.0, 0.0, 0.0)
    physics.set_control(np.asarray(action, dtype=float))
    physics.step(round(seconds / physics.timestep()))


def test_combination_rule_is_the_average(physics):
    """Eqs. 16-17 with K = 0.5: theta -> (theta_L + theta_F) / 2, omega -> (omega_L + omega_F) / 2.

    Tolerances: 1e-3 rad (0.06 deg) and 1e-2 rad/s (0.3 % of full speed). What is left at steady
    state is the tyres' aligning moment on the king-pin and the free wheels' drag on the
    differential, both far below these (measured ~1e-5 rad and ~1e-4 rad/s).
    """
    worst_steer = worst_speed = 0.0
    for (tl, tf), (wl, wf) in itertools.product(
        itertools.product(STEERS, STEERS), itertools.product(SPEEDS, SPEEDS)
    ):
        if (wl, wf) not in {(0.0, 0.0), (3.0, 0.0), (1.5, 3.0), (3.0, 3.0)}:
            continue  # every steering pair with four representative speed pairs
        settle(physics, [tl, wl, tf, wf])
        worst_steer = max(worst_steer, abs(physics.steering_angle() - 0.5 * (tl + tf)))
        worst_speed = max(worst_speed, abs(physics.wheel_speed() - 0.5 * (wl + wf)))
    assert worst_steer < 1e-3
    assert worst_speed < 1e-2


def test_one_agent_alone_gets_half(physics):
    """With the other handle idle (theta = 0, omega = 0) one agent gets half of each."""
    settle(physics, [math.pi / 4, 3.0, 0.0, 0.0])
    assert physics.steering_angle() == pytest.approx(math.pi / 8, abs=1e-3)
    assert physics.wheel_speed() == pytest.approx(1.5, abs=1e-2)
    settle(physics, [0.0, 0.0, -math.pi / 4, 3.0])
    assert physics.steering_angle() == pytest.approx(-math.pi / 8, abs=1e-3)
    assert physics.wheel_speed() == pytest.approx(1.5, abs=1e-2)


@pytest.mark.parametrize("theta", [-math.pi / 4, -0.3, -math.pi / 8, 0.1, math.pi / 8, math.pi / 4])
@pytest.mark.parametrize("omega", [1.5, 3.0])
def test_yaw_rate_follows_the_bicycle_model(physics, theta, omega):
    """Paper eq. 18, Omega ~ omega tan(theta): Omega = r omega tan(theta) / L, rear-axle reference.

    Tolerance 1 % of the predicted rate (+ 1e-4 rad/s): at these speeds (<= 0.45 m/s) the lateral
    acceleration is at most 0.2 m/s^2, far inside the tyres' friction, so the kinematic no-slip
    model should hold to the servo's residual error (measured < 0.3 %).
    """
    settle(physics, [theta, omega, theta, omega], seconds=4.0)
    predicted = truck.WHEEL_RADIUS * physics.wheel_speed() * math.tan(physics.steering_angle())
    predicted /= truck.WHEELBASE
    assert physics.yaw_rate() == pytest.approx(predicted, rel=0.01, abs=1e-4)
    # No slip: the rear axle moves at r * omega (the centre moves at that speed / cos of its
    # slip angle beta = atan(tan(theta) / 2) for a centre midway between the axles).
    beta = math.atan(math.tan(physics.steering_angle()) / 2)
    v_center = np.linalg.norm(physics.named.data.sensordata["velocimeter"][:2])
    assert v_center * math.cos(beta) == pytest.approx(
        truck.WHEEL_RADIUS * physics.wheel_speed(), rel=0.01
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_leader_needs_the_follower(seed):
    """The Leader alone misses every default goal in time; a copying Follower reaches each."""
    env = truck.load("push", task_kwargs={"random": seed})
    leader = PDLeader(env.task.goals)
    for goal in env.task.goals:
        alone = run_trial(env, leader, ConstantFollower(0.0, 0.0), goal)
        assert alone.status == "time_limit", (goal, alone.status)
        together = run_trial(env, leader, CopyFollower(env.task.goals), goal)
        assert together.status == "goal_reached", (goal, together.status)


def test_same_seed_same_trajectory_bit_for_bit():
    def trajectory(seed):
        env = truck.load("push", task_kwargs={"random": seed})
        env.reset()
        rng = np.random.default_rng(123)
        spec = env.action_spec()
        states = []
        for _ in range(300):
            env.step(rng.uniform(spec.minimum, spec.maximum))
            states.append(env.physics.data.qpos.copy())
        return np.array(states)

    a, b = trajectory(7), trajectory(7)
    assert a.tobytes() == b.tobytes()
    assert trajectory(8).tobytes() != a.tobytes()  # the seed does reach the start pose


@pytest.mark.slow  # 100,000 control steps, about 20 s; CI runs -m slow
def test_long_random_run_is_finite_and_warning_free():
    """100,000 control steps (2 million physics steps) of random in-range actions."""
    env = truck.load("push", task_kwargs={"random": 0})
    spec = env.action_spec()
    rng = np.random.default_rng(0)
    actions = rng.uniform(spec.minimum, spec.maximum, size=(100_000, 4))
    warnings = np.zeros_like(env.physics.data.warning.number)
    ts = env.reset()
    for a in actions:
        ts = env.step(a)
        for v in ts.observation.values():
            assert np.isfinite(v).all()
        if ts.last():
            warnings += env.physics.data.warning.number  # a reset clears the counters
            ts = env.reset()
    warnings += env.physics.data.warning.number
    assert warnings.sum() == 0, {
        mujoco.mjtWarning(i).name: int(n) for i, n in enumerate(warnings) if n
    }


def _settling_step(response, band=0.02):
    """How many control steps after the step the response is within `band` of 1 for good."""
    outside = np.flatnonzero(np.abs(response - 1.0) > band)
    return 1 if outside.size == 0 else int(outside[-1]) + 2


def test_servo_step_responses_match_the_converged_simulation(physics):
    """The servos' step responses, seen at every control step, against the same model at a
    1 ms physics step (converged: 0.5 ms differs from it by < 0.1 % of the step).

    Tolerances: within 5 % of the step at every control step, and settling into the 2 % band at
    the same control step. The servos do not settle within one control interval (they never
    did): the steering overshoots about 25 % and settles in 0.8 s, the wheel speed in 0.4 s,
    the gains' doing, not the timestep's.
    """
    root = ET.fromstring(truck.get_model_and_assets()[0])
    root.find("option").set("timestep", "0.001")
    converged = step_responses(truck.Physics.from_xml_string(ET.tostring(root, "unicode")))
    got = step_responses(physics)
    for name in ("steer", "drive"):
        np.testing.assert_allclose(got[name], converged[name], rtol=0, atol=0.05, err_msg=name)
        assert _settling_step(got[name]) == _settling_step(converged[name]), name
    assert 0.2 < got["steer"].max() - 1 < 0.3  # the documented overshoot
    assert _settling_step(got["steer"]) == 8 and _settling_step(got["drive"]) == 4
