"""The dm_control task: conformance, observations, rewards, termination and bad input."""

import collections
import math
import unittest

import numpy as np
import pytest
from dm_control.mujoco import engine as mujoco_engine
from dm_control.rl import control
from dm_env import test_utils

from ssrl.tasks import truck


class TestDmEnvConformance(test_utils.EnvironmentTestMixin, unittest.TestCase):
    """dm_env's own conformance checks (pytest collects unittest cases)."""

    def make_object_under_test(self):
        return truck.load("push", task_kwargs={"random": 0})


def test_load_and_suite():
    assert "push" in truck.SUITE
    env = truck.load("push")
    spec = env.action_spec()
    assert spec.shape == (4,)
    assert spec.name.split("\t") == list(truck.ACTION_NAMES)
    np.testing.assert_allclose(spec.minimum, [-math.pi / 4, -3, -math.pi / 4, -3])
    np.testing.assert_allclose(spec.maximum, [math.pi / 4, 3, math.pi / 4, 3])
    assert env.control_timestep() == pytest.approx(truck.CONTROL_TIMESTEP)
    assert set(env.task.goal_names) == {"up", "upper_right", "right"}
    # Named elements the videos and tests rely on.
    for cam in ("top_down", "overview", "chase"):
        assert env.physics.model.name2id(cam, "camera") >= 0
    for goal in env.task.goal_names:
        assert env.physics.model.name2id(f"goal_{goal}", "site") >= 0


def test_viewer_runtime_accepts_the_environment():
    """`dm_control.viewer.launch` drives environments through its Runtime; run it headless."""
    from dm_control.viewer import runtime

    env = truck.load("push")
    rt = runtime.Runtime(env, policy=lambda ts: np.zeros(4))
    rt.tick(0.5, paused=False)
    assert rt.state == runtime.State.RUNNING
    assert rt.get_time() > 0


def test_observation_accessors_agree():
    env = truck.load("push", task_kwargs={"random": 3})
    ts = env.reset()
    for _ in range(30):
        ts = env.step([0.4, 3.0, 0.4, 3.0])
    ph, obs = env.physics, ts.observation
    np.testing.assert_allclose(obs["position"], ph.position())
    assert math.atan2(obs["heading"][1], obs["heading"][0]) == pytest.approx(ph.heading())
    assert obs["yaw_rate"][0] == pytest.approx(ph.yaw_rate())
    for i, (name, xy) in enumerate(env.task.goals.items()):
        assert obs["goal_distance"][i] == pytest.approx(ph.distance_to(xy)), name
        assert obs["goal_bearing"][i] == pytest.approx(ph.bearing_to(xy)), name
    # The cart turned left (positive steering): heading grew from pi/2.
    assert ph.heading() > math.pi / 2 + 0.3


def test_start_pose_noise_is_seeded_and_bounded():
    starts = []
    for seed in (0, 0, 1):
        env = truck.load("push", task_kwargs={"random": seed})
        env.reset()
        starts.append((*env.physics.position(), env.physics.heading()))
    assert starts[0] == starts[1]
    assert starts[0] != starts[2]
    x, y, h = starts[2]
    assert abs(x) <= 0.1 + 1e-9 and abs(y) <= 0.1 + 1e-9
    assert abs(h - math.pi / 2) <= 0.05 + 1e-9


def test_reward_is_eq_19():
    assert truck.goal_reward(0.5, 0.1) == 5.0
    assert truck.goal_reward(3.0, 0.1) == pytest.approx(-0.2)
    env = truck.load("push", task_kwargs={"goal": "right", "kappa": 0.2})
    env.reset()
    d = env.physics.distance_to(env.task.goals["right"])
    ts = env.step(np.zeros(4))
    d = env.physics.distance_to(env.task.goals["right"])
    assert ts.reward == pytest.approx(0.2 * (1 - d))


def test_goal_reached_terminates():
    env = truck.load("push", task_kwargs={"goal": "up", "position_noise": 0.0})
    env.reset()
    env.physics.set_pose(0.0, 6.5, math.pi / 2)  # 0.5 m from "up"
    ts = env.step(np.zeros(4))
    assert ts.last() and ts.discount == 0.0
    assert ts.reward == 5.0
    assert env.task.status == "goal_reached"


def test_leaving_the_arena_terminates():
    env = truck.load("push", task_kwargs={"arena_half_size": 2.0, "goal": "right"})
    env.reset()
    ts = env.step(np.zeros(4))
    for _ in range(200):
        ts = env.step([0.0, 3.0, 0.0, 3.0])  # straight up, away from "right"
        if ts.last():
            break
    assert ts.last() and ts.discount == 0.0
    assert env.task.status == "left_arena"


def test_time_limit_truncates():
    env = truck.load("push", task_kwargs={"time_limit": 1.0})
    ts = env.reset()
    n = 0
    while not ts.last():
        ts = env.step(np.zeros(4))
        n += 1
    assert n == 10 and ts.discount == 1.0


def test_custom_goals():
    env = truck.load("push", task_kwargs={"goals": {"a": (3, 0), "b": (-3, 2)}, "goal": "b"})
    ts = env.reset()
    assert env.task.goal == "b"
    assert ts.observation["goal_distance"].shape == (2,)


@pytest.mark.parametrize(
    "action, message",
    [
        ([0.0, np.nan, 0.0, 0.0], "leader_drive=nan"),
        ([0.0, 0.0, np.inf, 0.0], "follower_steer=inf"),
        ([0.0, 0.0, 0.0], "shape (4,)"),
        (np.zeros((2, 2)), "shape (4,)"),
    ],
)
def test_bad_actions_are_refused_before_mujoco(action, message):
    env = truck.load("push")
    env.reset()
    env.step(np.zeros(4))
    before = env.physics.get_state().copy()
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        env.step(action)
    np.testing.assert_array_equal(env.physics.get_state(), before)


def test_out_of_range_actions_are_clipped():
    """Documented behaviour: finite out-of-range values act exactly like their clipped value."""

    def final_state(action):
        env = truck.load("push", task_kwargs={"random": 0})
        env.reset()
        for _ in range(20):
            env.step(action)
        return env.physics.get_state().copy()

    wild = np.array([5.0, 10.0, -7.0, -99.0])
    spec = truck.load("push").action_spec()
    np.testing.assert_array_equal(
        final_state(wild), final_state(np.clip(wild, spec.minimum, spec.maximum))
    )


def test_bad_task_names_and_arguments():
    with pytest.raises(ValueError, match="unknown truck task 'fly'"):
        truck.load("fly")
    with pytest.raises(ValueError, match=r"unknown task argument\(s\) \['speed'\]"):
        truck.load("push", task_kwargs={"speed": 3})
    with pytest.raises(ValueError, match="unknown goal 'left'"):
        truck.load("push", task_kwargs={"goal": "left"})
    with pytest.raises(ValueError, match="kappa must be"):
        truck.load("push", task_kwargs={"kappa": -1.0})
    with pytest.raises(ValueError, match="time_limit must be"):
        truck.load("push", task_kwargs={"time_limit": 0})
    with pytest.raises(ValueError, match="goal 'a' must be an"):
        truck.load("push", task_kwargs={"goals": {"a": 3}})
    with pytest.raises(ValueError, match="start_position"):
        truck.load("push", task_kwargs={"start_position": (50, 0)})


class _ReferencePhysics(truck.Physics):
    """dm_control's own stepping and controls, as the task used before its fast paths."""

    step = mujoco_engine.Physics.step
    set_control = mujoco_engine.Physics.set_control


class _ReferencePush(truck.Push):
    """The observation, reward and termination as written before their fast paths."""

    def before_step(self, action, physics):
        a = np.asarray(action, dtype=np.float64)
        assert a.shape == (4,) and np.isfinite(a).all()
        physics.set_control(a)

    def get_observation(self, physics):
        sd = physics._raw_data.sensordata
        sl = physics._slices
        p = sd[sl["position"][0] : sl["position"][0] + 2]
        fx, fy = sd[sl["forward"][0] : sl["forward"][0] + 2]
        h = math.atan2(fy, fx)
        rel = self._goal_xy - p
        bearings = np.arctan2(rel[:, 1], rel[:, 0]) - h
        obs = collections.OrderedDict()
        obs["position"] = p.copy()
        obs["heading"] = np.array([math.cos(h), math.sin(h)])
        obs["yaw_rate"] = sd[sl["gyro"][0] + 2 : sl["gyro"][0] + 3].copy()
        obs["steering_angle"] = sd[slice(*sl["steering_angle"])].copy()
        obs["wheel_speed"] = sd[slice(*sl["wheel_speed"])].copy()
        obs["goal_distance"] = np.hypot(rel[:, 0], rel[:, 1])
        obs["goal_bearing"] = (bearings + np.pi) % (2 * np.pi) - np.pi
        return obs

    def get_reward(self, physics):
        return truck.goal_reward(physics.distance_to(self._goal_xy[self._goal_index]), self.kappa)

    def get_termination(self, physics):
        p = physics._sensor("position")
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            self.status = "unstable"
            return 0.0
        if physics.distance_to(self._goal_xy[self._goal_index]) < truck.GOAL_RADIUS:
            self.status = "goal_reached"
            return 0.0
        if max(abs(p[0]), abs(p[1])) >= self.arena_half_size:
            self.status = "left_arena"
            return 0.0
        return None


def _reference_env(**task_kwargs):
    task = _ReferencePush(**task_kwargs)
    physics = _ReferencePhysics.from_xml_string(
        *truck.get_model_and_assets(task.goals, task.arena_half_size)
    )
    return control.Environment(
        physics,
        task,
        time_limit=truck.DEFAULT_TIME_LIMIT,
        control_timestep=truck.CONTROL_TIMESTEP,
    )


@pytest.mark.parametrize(
    "kwargs, ending",
    [
        ({}, "time_limit"),
        ({"goal": "right", "arena_half_size": 3.0}, "left_arena"),
        ({"goals": {"near": (0.0, 1.8), "far": (-4.0, 5.0)}}, "goal_reached"),
    ],
)
def test_fast_step_is_bit_identical_to_dm_controls(kwargs, ending):
    """The task's fast paths (stepping, observation, reward, termination) change no bit:
    2,000 steps of random actions, through episode ends (`ending` among them) and resets."""
    kwargs = {"random": 5, **kwargs}
    fast, ref = truck.load("push", task_kwargs=kwargs), _reference_env(**kwargs)
    rng = np.random.default_rng(1)
    spec = fast.action_spec()
    steers = rng.uniform(spec.minimum, spec.maximum, size=(2000, 4))
    steers[:, 1] = steers[:, 3] = 3.0  # full speed: the episodes end in every way
    statuses = set()
    for a, b in zip(fast.reset(), ref.reset(), strict=True):
        assert _same(a, b)
    for action in steers:
        a, b = fast.step(action), ref.step(action)
        assert a.step_type == b.step_type and _same(a.reward, b.reward)
        assert _same(a.discount, b.discount)
        assert a.observation.keys() == b.observation.keys()
        for key in a.observation:
            assert a.observation[key].tobytes() == b.observation[key].tobytes(), key
        assert fast.physics.get_state().tobytes() == ref.physics.get_state().tobytes()
        if a.last():
            statuses.add(fast.task.status if a.discount == 0 else "time_limit")
            assert fast.task.status == ref.task.status
    assert ending in statuses, statuses


def _same(x, y) -> bool:
    if x is None or y is None:
        return x is y
    if isinstance(x, dict):
        return all(np.asarray(x[k]).tobytes() == np.asarray(y[k]).tobytes() for k in x)
    return np.asarray(x, dtype=np.float64).tobytes() == np.asarray(y, dtype=np.float64).tobytes()


def test_fast_step_reports_physics_warnings_like_dm_control():
    """A MuJoCo warning raised during a step surfaces as dm_control's PhysicsError, with the
    same message; inside `suppress_physics_errors` it does not raise."""
    messages = []
    for env in (truck.load("push", task_kwargs={"random": 0}), _reference_env(random=0)):
        env.reset()
        env.physics.named.data.qvel["root"][:3] = 1e12  # a blow-up: MuJoCo warns and resets
        with pytest.raises(control.PhysicsError, match="Physics state is invalid") as e:
            env.physics.step(3)
        messages.append(str(e.value))
        env.physics.named.data.qvel["root"][:3] = 1e12
        with env.physics.suppress_physics_errors():
            env.physics.step(3)
    assert messages[0] == messages[1]


def test_bearing_wrap_in_python_floats_is_numpys():
    """The observation wraps bearings in Python floats; numpy's expression gives every bit."""
    rng = np.random.default_rng(0)
    b = np.concatenate([rng.uniform(-math.pi, math.pi, 20000), [math.pi, -math.pi, 0.0, -0.0]])
    h = np.concatenate([rng.uniform(-math.pi, math.pi, 20000), [math.pi, -math.pi, math.pi, 0.0]])
    expected = (b - h + np.pi) % (2 * np.pi) - np.pi
    pairs = zip(b.tolist(), h.tolist(), strict=True)
    got = np.array([(x - y + math.pi) % truck._TWO_PI - math.pi for x, y in pairs])
    assert got.tobytes() == expected.tobytes()


@pytest.mark.parametrize("integrator", ["RK4", "Euler"])
def test_fast_step_matches_dm_control_with_other_integrators(integrator):
    xml = truck.get_model_and_assets()[0].replace(
        'integrator="implicitfast"', f'integrator="{integrator}"'
    )
    assert f'integrator="{integrator}"' in xml
    fast, ref = truck.Physics.from_xml_string(xml), _ReferencePhysics.from_xml_string(xml)
    for physics in (fast, ref):
        physics.set_pose(0.0, 0.0, 0.3)
        physics.set_control(np.array([0.3, 2.0, 0.1, 3.0]))
        for _ in range(20):
            physics.step(10)
    assert fast.get_state().tobytes() == ref.get_state().tobytes()
    assert fast.data.sensordata.tobytes() == ref.data.sensordata.tobytes()
