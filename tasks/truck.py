"""The truck-pushing domain: two agents push one cart to a goal (paper section 5.1).

In the style of dm_control's suite: a `Physics` with named accessors, a `base.Task`, a
`SUITE` of tagged task constructors and a `load()`::

    from ssrl.tasks import truck
    env = truck.load("push")                       # the paper's three goals
    env = truck.load("push", task_kwargs={"goal": "right", "random": 0})

The action is four bounded values, in this order::

    (theta_L, omega_L, theta_F, omega_F)
     steering targets in rad (+-pi/4), wheel-speed targets in rad/s (+-3)

Each agent drives its own servos; the cart's steering and wheel speed settle at the average of
the two agents' targets (paper eqs. 16-17, K = 0.5), so one agent alone gets half of either.

Actions with NaN/inf entries or the wrong shape are refused with a ValueError before they reach
MuJoCo. Finite values outside the bounds are clipped to the bounds by MuJoCo's control limits
(`ctrlrange`), the dm_control convention: an out-of-range action behaves exactly like its
clipped value.

Timesteps: physics 10 ms (`models/truck.xml`: stiff steering servos stay stable with
`implicitfast` there; the cheapest step that passes every fidelity test, see
ssrl/studies/physics.py), control 0.1 s (10 physics steps), the paper's decision
interval for the Follower's Q-learning. Default time limit 16 s, so 160 decisions per trial.

Termination: the episode ends (discount 0) when the cart is within `GOAL_RADIUS` of the active
goal or leaves the arena square; at the time limit it is truncated (discount 1).
"""

from __future__ import annotations

import collections
import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence

import mujoco as mj
import numpy as np
from absl import logging
from dm_control import mujoco
from dm_control.mujoco import engine
from dm_control.rl import control
from dm_control.suite import base
from dm_control.utils import containers
from dm_env import specs

from ssrl.models import model_path
from ssrl.tasks.conditions import NAMES as CONDITIONS
from ssrl.tasks.conditions import Conditions, ConditionState, edit_model

CONTROL_TIMESTEP = 0.1  # s, one decision of either agent.
DEFAULT_TIME_LIMIT = 16.0  # s: 160 decisions; an agent alone (half speed) covers 3.6 m.
GOAL_RADIUS = 1.0  # m, paper eq. 19: a goal is reached when ||C - Goal|| < 1.
GOAL_REWARD = 5.0  # paper eq. 19, reward inside the goal radius.
DEFAULT_KAPPA = 0.1  # slope of the shaped reward outside the goal radius (eq. 19; ours).
DEFAULT_ARENA_HALF_SIZE = 10.0  # m; leaving the square |x|, |y| < 10 ends the episode.
WHEEL_RADIUS = 0.15  # m, from models/truck.xml.
WHEELBASE = 1.0  # m, rear axle to king-pin, from models/truck.xml.
MAX_STEER = math.pi / 4  # rad, each agent's steering target range.
MAX_WHEEL_SPEED = 3.0  # rad/s, each agent's wheel-speed target range.

START_POSITION = (0.0, 0.0)  # m
START_HEADING = math.pi / 2  # rad: the cart starts facing "up" (+y).
_GOAL_DISTANCE = 7.0  # m, from the start to each default goal.

#: The paper's three goals of Experiment 1, "up", "upper right" and "right" of the start.
DEFAULT_GOALS: dict[str, tuple[float, float]] = {
    "up": (0.0, _GOAL_DISTANCE),
    "upper_right": (_GOAL_DISTANCE * math.cos(math.pi / 4), _GOAL_DISTANCE * math.sin(math.pi / 4)),
    "right": (_GOAL_DISTANCE, 0.0),
}

ACTION_NAMES = ("leader_steer", "leader_drive", "follower_steer", "follower_drive")

_GOAL_COLORS = ((0.95, 0.75, 0.1), (0.3, 0.75, 0.35), (0.6, 0.35, 0.85), (0.2, 0.7, 0.8))
_CHASSIS_HEIGHT = 0.15  # m, chassis origin above the ground at rest (= wheel radius).

_TWO_PI = 2 * math.pi
_RK4 = int(mj.mjtIntegrator.mjINT_RK4)  # a plain int: comparing with the enum costs more

SUITE = containers.TaggedTasks()


def validate_goals(goals: Mapping[str, Sequence[float]]) -> dict[str, tuple[float, float]]:
    """Checks a goal mapping ``{name: (x, y)}`` and returns it as plain floats."""
    if not isinstance(goals, Mapping) or not goals:
        raise ValueError(f"goals must be a non-empty mapping name -> (x, y), got {goals!r}")
    clean: dict[str, tuple[float, float]] = {}
    for name, xy in goals.items():
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"goal name {name!r} must be an identifier-like string")
        try:
            x, y = (float(v) for v in xy)
        except (TypeError, ValueError):
            raise ValueError(f"goal {name!r} must be an (x, y) pair, got {xy!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"goal {name!r} has a non-finite position {xy!r}")
        clean[name] = (x, y)
    return clean


def get_model_and_assets(
    goals: Mapping[str, Sequence[float]] | None = None,
    arena_half_size: float = DEFAULT_ARENA_HALF_SIZE,
    conditions: Conditions | None = None,
) -> tuple[str, dict[str, bytes]]:
    """Returns the truck model's XML with goal markers and an arena border, and its assets;
    `conditions` (`tasks.conditions`) sets the servos' shares and the Leader's grip."""
    goals = validate_goals(DEFAULT_GOALS if goals is None else goals)
    root = ET.parse(model_path("truck.xml")).getroot()
    edit_model(root, conditions or Conditions())
    worldbody = root.find("worldbody")
    ground = worldbody.find("geom[@name='ground']")
    half = arena_half_size + 5.0
    ground.set("size", f"{half:g} {half:g} 0.1")
    for i, (name, (x, y)) in enumerate(goals.items()):
        r, g, b = _GOAL_COLORS[i % len(_GOAL_COLORS)]
        # A flat disc of the goal radius: the region where eq. 19 pays GOAL_REWARD.
        ET.SubElement(
            worldbody,
            "site",
            name=f"goal_{name}",
            type="cylinder",
            pos=f"{x:.6g} {y:.6g} 0.005",
            size=f"{GOAL_RADIUS:g} 0.005",
            rgba=f"{r} {g} {b} 0.45",
        )
        ET.SubElement(
            worldbody,
            "site",
            name=f"goal_{name}_pole",
            type="capsule",
            fromto=f"{x:.6g} {y:.6g} 0 {x:.6g} {y:.6g} 1.2",
            size="0.04",
            rgba=f"{r} {g} {b} 1",
        )
    # Arena border: four thin visual strips at the termination boundary.
    a = arena_half_size
    for name, pos, size in (
        ("north", f"0 {a} 0.003", f"{a} 0.04 0.003"),
        ("south", f"0 {-a} 0.003", f"{a} 0.04 0.003"),
        ("east", f"{a} 0 0.003", f"0.04 {a} 0.003"),
        ("west", f"{-a} 0 0.003", f"0.04 {a} 0.003"),
    ):
        ET.SubElement(
            worldbody,
            "site",
            name=f"border_{name}",
            type="box",
            pos=pos,
            size=size,
            rgba="0.3 0.3 0.3 0.6",
        )
    return ET.tostring(root, encoding="unicode"), {}


class Physics(mujoco.Physics):
    """Physics with named accessors for the cart. Angles in rad, positions in m (world frame)."""

    def _reload_from_data(self, data) -> None:
        super()._reload_from_data(data)
        # Sensor slices looked up once per model: named indexing costs microseconds on every
        # call, and the observation is read every control step.
        m = self.model
        self._slices = {
            m.id2name(i, "sensor"): (int(m.sensor_adr[i]), int(m.sensor_adr[i] + m.sensor_dim[i]))
            for i in range(m.nsensor)
        }
        self._raw_data = data.ptr  # the bare mujoco.MjData: its arrays are plain numpy views
        self._raw_model = m.ptr
        self._opt = m.ptr.opt
        # MjData's buffers never move, so this view of the sensors stays valid; fetching it
        # from MjData builds a new view on every call.
        self._sd = data.ptr.sensordata
        # Start indices into sensordata, read by the observations every control step.
        self._i_position = self._slices["position"][0]
        self._i_forward = self._slices["forward"][0]
        self._i_yaw = self._slices["gyro"][0] + 2
        self._i_steer = self._slices["steering_angle"][0]
        self._i_wheel = self._slices["wheel_speed"][0]

    def step(self, nstep: int = 1) -> None:
        """dm_control's `Physics.step` (legacy stepping: sensors and positions are up to date
        with the state it ends in), with its warning check done in place: one comparison of
        MuJoCo's warning counters before and after, instead of a context manager's
        copy-and-compare on every call. It raises the same `PhysicsError` (or logs, inside
        `suppress_physics_errors`) when a counter grew."""
        if not self.legacy_step or self._opt.integrator == _RK4:
            super().step(nstep)
            return
        m, d = self._raw_model, self._raw_data
        before = self._warnings.tobytes()
        mj.mj_step2(m, d)
        if nstep > 1:
            mj.mj_step(m, d, nstep - 1)
        mj.mj_step1(m, d)
        if self._warnings.tobytes() != before:  # a counter changed: did one grow?
            self._report_new_warnings(np.frombuffer(before, dtype=self._warnings.dtype))

    def _report_new_warnings(self, before: np.ndarray) -> None:
        new = self._warnings > before
        if not new.any():
            return
        names = np.compress(new, list(mj.mjtWarning.__members__))
        message = engine._INVALID_PHYSICS_STATE.format(warning_names=", ".join(names))
        if self._warnings_cause_exception:
            raise control.PhysicsError(message)
        logging.warning(message)

    def set_control(self, control: np.ndarray) -> None:
        """Sets the actuators' controls (dm_control's `set_control`, on the bare MjData)."""
        np.copyto(self._raw_data.ctrl, control)

    def cart_reading(self) -> tuple[float, float, float, float, float]:
        """The cart's entries of the tasks' observations as Python floats: position x, y, the
        heading's (cos h, sin h) and the yaw rate, by the same operations as
        `Push.get_observation` (and `checkpoints.Checkpoints`'), so the same values, without
        building the rest of the observation. The stepper's lean path reads only this."""
        return self._reading_of(self._sd.tolist())

    def _reading_of(self, v: list[float]) -> tuple[float, float, float, float, float]:
        """`cart_reading` from the sensors already read as a list (`_sd.tolist()`)."""
        i, j = self._i_position, self._i_forward
        h = math.atan2(v[j + 1], v[j])
        return v[i], v[i + 1], math.cos(h), math.sin(h), v[self._i_yaw]

    def _sensor(self, name: str) -> np.ndarray:
        a, b = self._slices[name]
        return self._sd[a:b]

    def position(self) -> np.ndarray:
        """Cart position C = (x, y): the ground point midway between the axles."""
        return self._sensor("position")[:2].copy()

    def heading_vector(self) -> np.ndarray:
        """Unit vector of the cart's heading in the ground plane."""
        f = self._sensor("forward")[:2]
        return f / np.hypot(f[0], f[1])

    def heading(self) -> float:
        """Heading angle h in rad, counter-clockwise from world +x, in [-pi, pi]."""
        f = self._sensor("forward")
        return math.atan2(f[1], f[0])

    def yaw_rate(self) -> float:
        """Yaw rate Omega in rad/s (counter-clockwise positive): the Follower's observation."""
        return float(self._sensor("gyro")[2])

    def steering_angle(self) -> float:
        """Front-axle angle theta in rad (positive turns left)."""
        return float(self._sensor("steering_angle")[0])

    def wheel_speed(self) -> float:
        """Mean rear-wheel speed omega in rad/s (the differential's speed)."""
        return float(self._sensor("wheel_speed")[0])

    def forward_speed(self) -> float:
        """Speed of the cart centre along its heading, in m/s."""
        return float(self._sensor("velocimeter")[0])

    def distance_to(self, goal: Sequence[float]) -> float:
        """Distance rho from the cart position C to a point (x, y), in m."""
        p = self._sensor("position")
        return math.hypot(goal[0] - p[0], goal[1] - p[1])

    def bearing_to(self, goal: Sequence[float]) -> float:
        """Bearing alpha of a point relative to the heading, in rad, wrapped to [-pi, pi)."""
        p = self._sensor("position")
        return wrap_angle(math.atan2(goal[1] - p[1], goal[0] - p[0]) - self.heading())

    def set_pose(self, x: float, y: float, heading: float) -> None:
        """Places the cart at rest on the ground at (x, y) facing `heading` (rad)."""
        self.reset()
        qpos = self.named.data.qpos["root"]
        qpos[:3] = (x, y, _CHASSIS_HEIGHT)
        qpos[3:7] = (math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2))
        self.forward()


def wrap_angle(angle: float) -> float:
    """Wraps an angle in rad to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class Push(base.Task):
    """Push the cart to the active goal; both agents' actions in one 4-vector.

    The active goal is the Leader's: the reward (paper eq. 19) and the goal-reached termination
    refer to it. `set_goal()` changes it between (or within) episodes; the Follower is never
    told it through this task's observation, which reports all goals alike.
    """

    def __init__(
        self,
        goals: Mapping[str, Sequence[float]] | None = None,
        goal: str | None = None,
        kappa: float = DEFAULT_KAPPA,
        start_position: Sequence[float] = START_POSITION,
        start_heading: float = START_HEADING,
        position_noise: float = 0.1,
        heading_noise: float = 0.05,
        arena_half_size: float = DEFAULT_ARENA_HALF_SIZE,
        random: np.random.RandomState | int | None = None,
        **conditions,
    ) -> None:
        """Args:
        goals: ``{name: (x, y)}`` in m; default `DEFAULT_GOALS`.
        goal: the active (Leader's) goal; default the first of `goals`.
        kappa: slope of eq. 19's shaped reward outside the goal radius (> 0).
        start_position, start_heading: the nominal start pose (m, rad).
        position_noise: half-width in m of the uniform noise on each start coordinate.
        heading_noise: half-width in rad of the uniform noise on the start heading.
        arena_half_size: leaving the square |x|, |y| < this (m) ends the episode.
        random: seed or RandomState for the start-pose noise (and the conditions' draws).
        conditions: `tasks.conditions.Conditions` by keyword (authority, release_after,
          release_clock, leader_duty, dropout_window, yaw_rate_noise, heading_reading_noise,
          position_reading_noise, leader_delay); the defaults are the paper's task.
        """
        self.goals = validate_goals(DEFAULT_GOALS if goals is None else goals)
        self._goal_names = tuple(self.goals)
        self._goal_xy = np.array([self.goals[n] for n in self._goal_names])
        self._goal_tuples = tuple(tuple(float(v) for v in xy) for xy in self._goal_xy)
        self._goal_x = self._goal_xy[:, 0].copy()
        self._goal_y = self._goal_xy[:, 1].copy()
        _check_positive("kappa", kappa)
        _check_nonnegative("position_noise", position_noise)
        _check_nonnegative("heading_noise", heading_noise)
        _check_positive("arena_half_size", arena_half_size)
        sx, sy = (float(v) for v in start_position)
        if max(abs(sx), abs(sy)) + position_noise >= arena_half_size:
            raise ValueError(f"start_position {start_position!r} is not inside the arena")
        if not math.isfinite(start_heading):
            raise ValueError(f"start_heading must be finite, got {start_heading!r}")
        self.kappa = float(kappa)
        self.start_position = (sx, sy)
        self.start_heading = float(start_heading)
        self.position_noise = float(position_noise)
        self.heading_noise = float(heading_noise)
        self.arena_half_size = float(arena_half_size)
        self.conditions = Conditions(**conditions)
        self._conditions = ConditionState(self.conditions)
        self._conditioned = self.conditions != Conditions()
        self._goal_index = 0
        self.set_goal(self._goal_names[0] if goal is None else goal)
        self.status = "running"
        super().__init__(random=random)

    @property
    def goal_names(self) -> tuple[str, ...]:
        return self._goal_names

    @property
    def goal(self) -> str:
        """Name of the active (Leader's) goal."""
        return self._goal_names[self._goal_index]

    def set_goal(self, name: str) -> None:
        if name not in self.goals:
            raise ValueError(f"unknown goal {name!r}; this arena has {list(self._goal_names)}")
        index = self._goal_names.index(name)
        if index != self._goal_index:
            self._conditions.new_goal()
        self._goal_index = index

    def initialize_episode(self, physics: Physics) -> None:
        r = self.random
        dx, dy = r.uniform(-self.position_noise, self.position_noise, size=2)
        dh = r.uniform(-self.heading_noise, self.heading_noise)
        physics.set_pose(
            self.start_position[0] + dx, self.start_position[1] + dy, self.start_heading + dh
        )
        if self._conditioned:  # drawn after the start pose, so its draws stay the paper's
            self._conditions.begin(r, physics)
        self.status = "running"
        super().initialize_episode(physics)

    def action_spec(self, physics: Physics) -> specs.BoundedArray:
        spec = mujoco.action_spec(physics)
        return specs.BoundedArray(
            shape=spec.shape,
            dtype=spec.dtype,
            minimum=spec.minimum,
            maximum=spec.maximum,
            name="\t".join(ACTION_NAMES),
        )

    def before_step(self, action: np.ndarray, physics: Physics) -> None:
        if self._conditioned:
            physics.set_control(self._conditions.apply(check_action(action), physics))
        else:
            physics.set_control(check_action(action))

    def after_step(self, physics: Physics) -> None:
        # Also called by initialize_episode: the first reading's noise is drawn there.
        if self._conditioned:
            self._conditions.after_step()
        base.Task.after_step(self, physics)  # the suite's reward colours (Checkpoints shares it)

    @property
    def leader_holds(self) -> bool:
        """Whether the Leader held the handle in the last control step (always, by default)."""
        return self._conditions.leader_holds

    def cart_reading(self, physics: Physics) -> tuple[float, float, float, float, float]:
        """The observation's position, heading and yaw rate entries (`Physics.cart_reading`):
        all that the stepper's lean path reads of it."""
        return physics.cart_reading()

    def follower_reading(self, physics: Physics) -> tuple[float, float, float, float, float]:
        """`cart_reading` as the Follower's sensors give it: with this trial's sensor noise,
        the same values however often it is read within a control step."""
        return self._conditions.noisy_reading(physics.cart_reading())

    def get_observation(self, physics: Physics) -> collections.OrderedDict:
        """Cart state only: what a sensor on the cart reads. Nothing says which goal is active."""
        # One copy of the sensors; the entries are views of it. Read every control step, so
        # the fewest numpy calls; every value is computed by the same floating-point
        # operations, in the same order, as the plain numpy expression in the comments.
        sd = physics._sd.copy()
        v = sd.tolist()
        i, j = physics._i_position, physics._i_forward
        h = math.atan2(v[j + 1], v[j])
        rx = self._goal_x - v[i]  # rel = goal_xy - position
        ry = self._goal_y - v[i + 1]
        # (arctan2(rel_y, rel_x) - h + pi) % (2 pi) - pi, elementwise in Python floats (its
        # % is numpy's remainder: fmod, then the divisor's sign).
        bearings = [(b - h + math.pi) % _TWO_PI - math.pi for b in np.arctan2(ry, rx).tolist()]
        k, s, w = physics._i_yaw, physics._i_steer, physics._i_wheel
        return collections.OrderedDict(
            (
                ("position", sd[i : i + 2]),
                ("heading", np.array([math.cos(h), math.sin(h)])),
                ("yaw_rate", sd[k : k + 1]),
                ("steering_angle", sd[s : s + 1]),
                ("wheel_speed", sd[w : w + 1]),
                ("goal_distance", np.hypot(rx, ry)),
                ("goal_bearing", np.array(bearings)),
            )
        )

    def _active_distance(self, x: float, y: float) -> float:
        """physics.distance_to(active goal) for the cart at (x, y), without its lookups."""
        gx, gy = self._goal_tuples[self._goal_index]
        return math.hypot(gx - x, gy - y)

    def get_reward(self, physics: Physics) -> float:
        """Paper eq. 19 for the active goal: 5 inside the goal radius, kappa (1 - d) outside."""
        i = physics._i_position
        x, y = physics._sd[i : i + 2].tolist()
        return goal_reward(self._active_distance(x, y), self.kappa)

    def get_termination(self, physics: Physics) -> float | None:
        i = physics._i_position
        x, y = physics._sd[i : i + 2].tolist()
        return self._termination(x, y, self._active_distance(x, y))

    def _termination(self, x: float, y: float, distance: float) -> float | None:
        """get_termination for the cart at (x, y), `distance` from the active goal."""
        if not (math.isfinite(x) and math.isfinite(y)):
            self.status = "unstable"
            return 0.0
        if distance < GOAL_RADIUS:
            self.status = "goal_reached"
            return 0.0
        if max(abs(x), abs(y)) >= self.arena_half_size:
            self.status = "left_arena"
            return 0.0
        return None

    def lean_step(
        self, action: np.ndarray, physics: Physics, n_sub_steps: int, at_step_limit: bool
    ) -> tuple[float, float | None, tuple[float, float, float, float, float]]:
        """One control step in `control.Environment.step`'s order (`before_step`, the physics,
        `after_step`, the reward, then the termination unless the step limit is reached, when
        the environment does not ask), returning (reward, termination, cart_reading): what
        the stepper's lean path needs, from one read of the sensors where `get_reward`,
        `get_termination` and `cart_reading` read them three times. The same values."""
        self.before_step(action, physics)
        physics.step(n_sub_steps)
        self.after_step(physics)
        v = physics._sd.tolist()
        i = physics._i_position
        x, y = v[i], v[i + 1]
        distance = self._active_distance(x, y)
        reward = goal_reward(distance, self.kappa)
        termination = None if at_step_limit else self._termination(x, y, distance)
        return reward, termination, physics._reading_of(v)


def goal_reward(distance: float, kappa: float) -> float:
    """Paper eq. 19: ``5`` if ``distance < 1`` else ``kappa * (1 - distance)``."""
    return GOAL_REWARD if distance < GOAL_RADIUS else kappa * (1.0 - distance)


def check_action(action: np.ndarray) -> np.ndarray:
    """Refuses a malformed action before it can reach MuJoCo; returns it as float64 (4,)."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (4,):
        raise ValueError(
            f"action must have shape (4,) = {ACTION_NAMES}, got shape {np.shape(action)}"
        )
    # Fast path, every step: a NaN or inf entry makes the sum non-finite (so may huge finite
    # entries, which the full check below then lets through).
    if math.isfinite(sum(a.tolist())):
        return a
    if not np.isfinite(a).all():
        bad = [f"{ACTION_NAMES[i]}={float(a[i])!r}" for i in np.flatnonzero(~np.isfinite(a))]
        raise ValueError(f"action has non-finite entries: {', '.join(bad)}")
    return a


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def _check_nonnegative(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


def make_environment(
    time_limit: float = DEFAULT_TIME_LIMIT,
    random: np.random.RandomState | int | None = None,
    environment_kwargs: Mapping | None = None,
    **task_kwargs,
) -> control.Environment:
    """Builds a push environment on any arena (see `Push` for the task arguments)."""
    _check_positive("time_limit", time_limit)
    task = Push(random=random, **task_kwargs)
    physics = Physics.from_xml_string(
        *get_model_and_assets(task.goals, task.arena_half_size, task.conditions)
    )
    environment_kwargs = dict(environment_kwargs or {})
    environment_kwargs.setdefault("control_timestep", CONTROL_TIMESTEP)
    return control.Environment(physics, task, time_limit=time_limit, **environment_kwargs)


@SUITE.add("paper")
def push(
    time_limit: float = DEFAULT_TIME_LIMIT,
    random: np.random.RandomState | int | None = None,
    environment_kwargs: Mapping | None = None,
    **task_kwargs,
) -> control.Environment:
    """The paper's Experiment 1 arena: three goals 7 m from the start, "up" active by default."""
    return make_environment(time_limit, random, environment_kwargs, **task_kwargs)


def load(
    task_name: str,
    task_kwargs: Mapping | None = None,
    environment_kwargs: Mapping | None = None,
) -> control.Environment:
    """Returns a task of this domain by name, like `dm_control.suite.load`."""
    if task_name not in SUITE:
        raise ValueError(f"unknown truck task {task_name!r}; available: {sorted(SUITE)}")
    kwargs = dict(task_kwargs or {})
    allowed = {"time_limit", "random", *_PUSH_ARGS}
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        raise ValueError(
            f"unknown task argument(s) {unknown} for truck task {task_name!r}; "
            f"accepted: {sorted(allowed)}"
        )
    if environment_kwargs is not None:
        kwargs["environment_kwargs"] = environment_kwargs
    return SUITE[task_name](**kwargs)


_PUSH_ARGS = (
    "goals",
    "goal",
    "kappa",
    "start_position",
    "start_heading",
    "position_noise",
    "heading_noise",
    "arena_half_size",
    *CONDITIONS,
)
