"""Gymnasium environments of the truck task (``pip install 'ssrl[gym]'``).

Two seats at the same cart:

* `TruckFollowerEnv` (id ``ssrl/TruckFollower-v0``): the agent is the Follower. The PD Leader
  is built in and pursues a goal chosen per episode (uniformly from the task's goals with the
  env's seeded generator, or fixed by ``goal=``, or by ``reset(options={"goal": ...})``). The
  action is the Follower's ``(theta_F, omega_F)``; the observation is what the Follower's
  sensors read, ``[x, y, cos h, sin h, yaw_rate]`` (the fields of `FollowerObservation`),
  never the Leader's goal; the reward is the task's team reward (paper eq. 19 for the Leader's
  goal). This is the paper's problem: infer the goal from how the cart moves.
* `TruckJointEnv` (id ``ssrl/TruckPush-v0``): the raw task, both agents' 4-D action
  ``(theta_L, omega_L, theta_F, omega_F)`` and the task's whole observation dict (which, like
  the task's, reports every goal alike and none as active).

Both are thin adapters over `tasks.truck` rather than shimmy's ``DmControlCompatibilityV0``:
the Follower's seat needs the Leader inside the step, which a generic wrapper cannot carry, and
one adapter gives both seats the same seeding (Gymnasium's ``np_random``), finite observation
bounds and ``terminated``/``truncated`` split. (shimmy's wrapper does carry the raw task too:
``DmControlCompatibilityV0(truck.load("push"))`` passes Gymnasium's ``check_env``.)

``terminated`` is the task's end with discount 0 (goal reached, cart out of the arena);
``truncated`` is the time limit. ``info`` holds ``leader_goal`` and ``status`` for evaluation:
a learner that reads ``leader_goal`` is being told the answer.

Observation bounds are the cart's physical envelope with margins (measured maxima over 30,000
random-action steps: |yaw rate| 0.71 rad/s, |steering| 1.03 rad, |wheel speed| 3.9 rad/s), and
positions one metre past the arena, which ends the episode.

Spaces are float32 Boxes (what Stable-Baselines3 and most deep-RL code expect); the physics
runs in float64. Actions are in the task's own units (rad, rad/s) by default;
``normalize_actions=True`` gives an action space of [-1, 1] per dimension instead, scaled
linearly onto the task's ranges (``-1`` full left / full reverse, ``+1`` the other end), which
is what PPO's Gaussian policy and SAC's tanh squashing assume. Gymnasium's
``gymnasium.wrappers.RescaleAction(env, -1.0, 1.0)`` does the same from outside. Either way,
out-of-range values are clipped by MuJoCo as in the task.

Rendering (``render_mode="rgb_array"``) opens an off-screen renderer at the first `render()`
(`ssrl.engine.gl`: EGL on a machine without a display unless ``MUJOCO_GL`` says otherwise);
building and stepping an environment loads no OpenGL library.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
except ImportError as e:  # the optional extra
    raise ImportError("ssrl.adapters.gymnasium_env needs Gymnasium: pip install 'ssrl[gym]'") from e

from ssrl.engine.gl import OffscreenRenderer
from ssrl.leader import PDGains, PDLeader
from ssrl.tasks import truck

FOLLOWER_ENV_ID = "ssrl/TruckFollower-v0"
JOINT_ENV_ID = "ssrl/TruckPush-v0"
FOLLOWER_OBSERVATION = ("x", "y", "cos_heading", "sin_heading", "yaw_rate")

# Physical envelope of the sensors, with margins over the measured maxima (see the docstring).
MAX_YAW_RATE = math.pi  # rad/s
MAX_STEERING_ANGLE = math.pi / 2  # rad; the king-pin's joint range is +-1 rad
MAX_WHEEL_SPEED = 10.0  # rad/s; servo targets are +-3
ARENA_MARGIN = 1.0  # m past the arena's edge; one control step moves the cart < 0.05 m
RENDER_SIZE = (480, 640)  # height, width


def agent_box(low: Sequence[float], high: Sequence[float]) -> spaces.Box:
    """A float32 Box with these bounds."""
    return spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)


def unit_box(n: int) -> spaces.Box:
    """[-1, 1]^n, the action space with ``normalize_actions=True``."""
    return spaces.Box(-1.0, 1.0, shape=(n,), dtype=np.float32)


def to_task_units(action: Any, high: np.ndarray, normalized: bool) -> np.ndarray:
    """An agent's action as float64 in the task's units; a normalized one is scaled by `high`
    (every action range here is symmetric, ``[-high, high]``)."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != high.shape:
        raise ValueError(f"action must have shape {high.shape}, got shape {np.shape(action)}")
    return a * high if normalized else a


# One agent's action range is [-high, high]; in float64, as the physics gets it.
STEER_DRIVE_HIGH = np.array([truck.MAX_STEER, truck.MAX_WHEEL_SPEED])
STEER_DRIVE_HIGH.setflags(write=False)


def steer_drive_space() -> spaces.Box:
    """One agent's action: steering target (rad) and wheel-speed target (rad/s)."""
    return agent_box(-STEER_DRIVE_HIGH, STEER_DRIVE_HIGH)


def sensor_space(arena_half_size: float) -> spaces.Box:
    """The Follower's sensors `FOLLOWER_OBSERVATION`: position, heading (cos, sin), yaw rate."""
    p = arena_half_size + ARENA_MARGIN
    return agent_box((-p, -p, -1.0, -1.0, -MAX_YAW_RATE), (p, p, 1.0, 1.0, MAX_YAW_RATE))


def sensor_vector(observation: Mapping[str, np.ndarray]) -> np.ndarray:
    """The task's observation dict -> the Follower's sensor vector."""
    o = observation
    return np.array(
        [o["position"][0], o["position"][1], o["heading"][0], o["heading"][1], o["yaw_rate"][0]],
        dtype=np.float32,
    )


def goal_distance_bound(task) -> float:
    """The farthest any goal can be from the cart while the episode runs, in m."""
    p = task.arena_half_size + ARENA_MARGIN
    return float(max(math.hypot(abs(x) + p, abs(y) + p) for x, y in task.goals.values()))


def task_observation_boxes(task) -> dict[str, spaces.Box]:
    """Bounds of each entry of the task's observation dict, in the task's order."""
    p = task.arena_half_size + ARENA_MARGIN
    k = len(task.goals)
    far = goal_distance_bound(task)
    return {
        "position": agent_box((-p, -p), (p, p)),
        "heading": agent_box((-1.0, -1.0), (1.0, 1.0)),
        "yaw_rate": agent_box((-MAX_YAW_RATE,), (MAX_YAW_RATE,)),
        "steering_angle": agent_box((-MAX_STEERING_ANGLE,), (MAX_STEERING_ANGLE,)),
        "wheel_speed": agent_box((-MAX_WHEEL_SPEED,), (MAX_WHEEL_SPEED,)),
        "goal_distance": agent_box((0.0,) * k, (far,) * k),
        "goal_bearing": agent_box((-math.pi,) * k, (math.pi,) * k),
    }


def load_task(time_limit: float, task_kwargs: Mapping[str, Any]):
    """The dm_control push environment; the adapters own the goal and the start-pose seed."""
    taken = sorted({"goal", "random"} & set(task_kwargs))
    if taken:
        raise ValueError(
            f"task argument(s) {taken} are set per episode by the adapter; pass goal= to the "
            "adapter (or reset(options={'goal': ...})) and seed through reset(seed=...)"
        )
    return truck.load("push", task_kwargs={"time_limit": time_limit, "random": 0, **task_kwargs})


def open_seat(
    seat: Any,
    goal: str | None,
    time_limit: float,
    render_mode: str | None,
    camera: str,
    task_kwargs: Mapping[str, Any],
    normalize_actions: bool = False,
) -> None:
    """What every adapter holds, Gymnasium's and PettingZoo's: the task, its goals, the fixed
    goal if any, the action scaling and how to render."""
    modes = seat.metadata["render_modes"]
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"render_mode must be one of {modes}")
    seat._env = load_task(time_limit, task_kwargs)
    seat.task = seat._env.task
    seat.goal_names = tuple(seat.task.goals)
    if goal is not None and goal not in seat.goal_names:
        raise ValueError(f"unknown goal {goal!r}; this arena has {list(seat.goal_names)}")
    seat.fixed_goal = goal
    if not isinstance(normalize_actions, bool):
        raise ValueError(f"normalize_actions must be True or False, got {normalize_actions!r}")
    seat.normalize_actions = normalize_actions
    seat.render_mode = render_mode
    seat.camera = camera
    seat.leader_goal = None
    seat._timestep = None
    seat._renderer = None


def render_frame(seat: Any) -> np.ndarray | None:
    """The current state as a (height, width, 3) uint8 frame from the seat's camera, or None
    when the seat was made without ``render_mode="rgb_array"``. The off-screen renderer (and
    so the OpenGL library) is opened here, on the first call, and reused."""
    if seat.render_mode != "rgb_array":
        return None
    if seat._renderer is None:
        h, w = RENDER_SIZE
        seat._renderer = OffscreenRenderer(seat._env.physics.model, w, h)
    physics = seat._env.physics
    seat._renderer.update_scene(physics.data, camera=seat.camera)
    return seat._renderer.render()


def close_seat(seat: Any) -> None:
    """Frees the renderer, if one was opened, and the task."""
    if seat._renderer is not None:
        seat._renderer.close()
        seat._renderer = None
    seat._env.close()


def choose_goal(
    rng: np.random.Generator, goals: Sequence[str], fixed: str | None, options: Mapping | None
) -> str:
    """The Leader's goal of an episode: ``options["goal"]``, else the fixed one, else drawn."""
    goal = (options or {}).get("goal", fixed)
    if goal is None:
        return goals[int(rng.integers(len(goals)))]
    if goal not in goals:
        raise ValueError(f"unknown goal {goal!r}; this arena has {list(goals)}")
    return goal


class _TruckEnv(gym.Env):
    """What both seats share: the dm_control task, seeding, the Leader's goal, rendering."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1 / truck.CONTROL_TIMESTEP)}

    def __init__(
        self,
        goal: str | None = None,
        time_limit: float = truck.DEFAULT_TIME_LIMIT,
        render_mode: str | None = None,
        camera: str = "top_down",
        normalize_actions: bool = False,
        **task_kwargs: Any,
    ) -> None:
        open_seat(self, goal, time_limit, render_mode, camera, task_kwargs, normalize_actions)
        self._done = True

    def _begin(self, seed: int | None, options: Mapping | None):
        super().reset(seed=seed)
        self.leader_goal = choose_goal(self.np_random, self.goal_names, self.fixed_goal, options)
        self.task.set_goal(self.leader_goal)
        # The start-pose noise draws from the task's RandomState: seed it from ours.
        self.task.random.seed(int(self.np_random.integers(2**32)))
        self._timestep = self._env.reset()
        self._done = False
        return self._timestep

    def _check_running(self) -> None:
        # dm_control would silently start a new episode here; Gymnasium's contract is reset().
        if self._done:
            raise RuntimeError("the episode has ended (or never began): call reset() first")

    def _advance(self, action: np.ndarray):
        self._check_running()
        ts = self._env.step(action)
        self._timestep = ts
        terminated = bool(ts.last() and ts.discount == 0.0)
        truncated = bool(ts.last() and not terminated)
        self._done = terminated or truncated
        return ts, float(ts.reward), terminated, truncated

    def _info(self, truncated: bool = False) -> dict[str, Any]:
        status = "time_limit" if truncated else self.task.status
        return {"leader_goal": self.leader_goal, "status": status}

    def render(self) -> np.ndarray | None:
        return render_frame(self)

    def close(self) -> None:
        close_seat(self)

    @property
    def dm_env(self):
        """The wrapped dm_control environment."""
        return self._env


class TruckFollowerEnv(_TruckEnv):
    """The Follower's seat: 2-D action, sensor observation, the PD Leader built in.

    Args:
      goal: the Leader's goal every episode; None draws one per episode from the task's goals.
      time_limit: seconds per episode (160 decisions at the default 16 s).
      leader_gains: the PD Leader's gains (`ssrl.leader.PDGains`).
      render_mode: None or "rgb_array" (camera `camera`: "top_down", "overview", "chase").
      normalize_actions: actions in [-1, 1], scaled onto the task's ranges (module docstring).
      **task_kwargs: the task's arena arguments (goals, kappa, start pose, noise, arena size).
    """

    def __init__(
        self,
        goal: str | None = None,
        time_limit: float = truck.DEFAULT_TIME_LIMIT,
        leader_gains: PDGains | None = None,
        render_mode: str | None = None,
        camera: str = "top_down",
        normalize_actions: bool = False,
        **task_kwargs: Any,
    ) -> None:
        super().__init__(goal, time_limit, render_mode, camera, normalize_actions, **task_kwargs)
        self.leader = PDLeader(
            self.task.goals, leader_gains, control_timestep=self._env.control_timestep()
        )
        self._high = STEER_DRIVE_HIGH
        self.action_space = unit_box(2) if normalize_actions else steer_drive_space()
        self.observation_space = sensor_space(self.task.arena_half_size)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        ts = self._begin(seed, options)
        self.leader.reset()
        return sensor_vector(ts.observation), self._info()

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        follower = to_task_units(action, self._high, self.normalize_actions)  # (theta_F, omega_F)
        self._check_running()
        o = self._timestep.observation
        c, s = o["heading"]
        theta_l, omega_l = self.leader.act(o["position"], math.atan2(s, c), self.leader_goal)
        ts, reward, terminated, truncated = self._advance(
            np.array([theta_l, omega_l, follower[0], follower[1]])
        )
        return sensor_vector(ts.observation), reward, terminated, truncated, self._info(truncated)


class TruckJointEnv(_TruckEnv):
    """Both agents' seat: the task's 4-D action and its whole observation dict.

    The Leader's goal is still chosen per episode (reward and termination refer to it) and, as
    in the task, appears in no observation.
    """

    def __init__(
        self,
        goal: str | None = None,
        time_limit: float = truck.DEFAULT_TIME_LIMIT,
        render_mode: str | None = None,
        camera: str = "top_down",
        normalize_actions: bool = False,
        **task_kwargs: Any,
    ) -> None:
        super().__init__(goal, time_limit, render_mode, camera, normalize_actions, **task_kwargs)
        self._high = np.tile(STEER_DRIVE_HIGH, 2)
        self.action_space = unit_box(4) if normalize_actions else agent_box(-self._high, self._high)
        self.observation_space = spaces.Dict(task_observation_boxes(self.task))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        ts = self._begin(seed, options)
        return self._observation(ts), self._info()

    def step(self, action) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        joint = to_task_units(action, self._high, self.normalize_actions)
        ts, reward, terminated, truncated = self._advance(joint)
        return self._observation(ts), reward, terminated, truncated, self._info(truncated)

    def _observation(self, ts) -> dict[str, np.ndarray]:
        return {k: np.asarray(ts.observation[k], dtype=np.float32) for k in self.observation_space}


def register_envs() -> None:
    """Registers both ids with Gymnasium (done on import of this module)."""
    for env_id, cls in ((FOLLOWER_ENV_ID, TruckFollowerEnv), (JOINT_ENV_ID, TruckJointEnv)):
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=f"{__name__}:{cls.__name__}")


register_envs()
