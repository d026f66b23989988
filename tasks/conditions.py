"""Conditions of the push task that separate knowing the Leader's goal from complying with it.

Each is a task argument (``truck.load("push", task_kwargs={...})``) whose default is the
paper's task, and with every default the task is bit for bit the paper's.

- ``authority`` K in [0, 1] (default 0.5): the Leader's weight in the combination rule. The two
  agents' servos get unequal gains, the Leader's K times the pair's total and the Follower's
  (1 - K) times it, so the joint settles at theta = K theta_L + (1 - K) theta_F and the wheels
  at omega = K omega_L + (1 - K) omega_F (paper eqs. 16-17 with a general K). The total
  stiffness and damping stay the model's: two hands on one tiller share one cart, and a
  stronger Leader is one whose share of the same grip is larger, so the cart's own response
  to the pair (its settling time, its stability at the 10 ms step) is unchanged.
- An intermittent Leader, who lets go of the handle: its actuators produce no force at all
  (MuJoCo's actuator-group switch, not a zero command, which would still be a servo holding
  the tiller at zero). ``release_after`` T (s): it pushes for the first T s of each trial,
  then lets go ("show and release"). ``leader_duty`` d in (0, 1] with ``dropout_window`` w
  (s): each w-second window of the trial it holds with probability d, drawn per trial from the
  task's random state (d = 1: always). Both together: it holds only while both say so.
  ``release_clock`` says where their time counts from: ``"episode"`` (default) from the
  episode's start, ``"goal"`` from the Leader's latest new goal (each Experiment 2 segment's
  sub-goal, an Experiment 1 mid-trial switch), so it shows every new goal for T s and then
  lets go again ("show each move, then release"). Where the goal changes only between
  episodes (Experiment 1's trials without a mid-trial switch) the two clocks are one.
- Follower sensor noise, Gaussian, independent per reading, drawn per trial from the task's
  random state: ``yaw_rate_noise`` (rad/s), ``heading_reading_noise`` (rad) and
  ``position_reading_noise`` (m, per axis), standard deviations. `TYPICAL_NOISE` gives levels
  from a MEMS gyro's and wheel odometry's data (see there). Only the Follower's reading is
  noisy (`follower_reading`); the Leader, the reward and the termination see the true state.
- ``leader_delay`` n (control steps, default 0): the Leader's command reaches the handle n
  steps after the Leader decides it (a human's reaction and a hand's travel), so the motion
  shows its intention that much later; a Follower that knows the goal need not wait for it.
"""

from __future__ import annotations

import collections
import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np

LEADER_ACTUATORS = ("leader_steer", "leader_drive")
FOLLOWER_ACTUATORS = ("follower_steer", "follower_drive")
# The actuator group the Leader's two servos sit in when it can let go: disabling the group
# (mjOption.disableactuator) removes their force from the dynamics, gains and damping alike.
LEADER_GROUP = 1

# Typical Follower sensor noise, one standard deviation per reading (the 1x level of the
# study's sweeps):
# - yaw rate: a consumer MEMS gyro. InvenSense MPU-6050 product specification (rev. 3.4,
#   table 6.1): total RMS rate noise 0.05 deg/s at 100 Hz bandwidth; Bosch BMI088 data sheet:
#   0.014 deg/s/sqrt(Hz) noise density, 0.1 deg/s over 50 Hz. We take 0.1 deg/s = 1.7e-3 rad/s.
# - heading: a gyro-integrated heading corrected by a magnetometer, as a cart's AHRS does;
#   consumer AHRS parts state about 1-2 deg heading accuracy (e.g. the Bosch BNO055 fusion
#   output). We take 1 deg = 0.0175 rad.
# - position: wheel odometry, whose error grows to about 1-2 % of the distance travelled
#   (Borenstein & Feng, "Measurement and correction of systematic odometry errors in mobile
#   robots", IEEE Trans. Robot. Autom. 12(6), 1996, UMBmark). 1 % of a 7 m trial: 0.07 m; we
#   take 0.05 m per axis (0.07 m radially) as each reading's error.
TYPICAL_NOISE = {
    "yaw_rate_noise": math.radians(0.1),
    "heading_reading_noise": math.radians(1.0),
    "position_reading_noise": 0.05,
}


CLOCKS = ("episode", "goal")  # release_clock's values


@dataclass(frozen=True)
class Conditions:
    """The task's conditions; every default is the paper's task (see the module's doc)."""

    authority: float = 0.5
    release_after: float | None = None  # s
    release_clock: str = "episode"  # or "goal"
    leader_duty: float = 1.0
    dropout_window: float = 1.0  # s
    yaw_rate_noise: float = 0.0  # rad/s
    heading_reading_noise: float = 0.0  # rad
    position_reading_noise: float = 0.0  # m
    leader_delay: int = 0  # control steps

    def __post_init__(self) -> None:
        _number("authority", self.authority, 0.0, 1.0)
        if self.release_after is not None:
            _number("release_after", self.release_after, 0.0, math.inf)
        if self.release_clock not in CLOCKS:
            raise ValueError(f"release_clock must be one of {CLOCKS}, got {self.release_clock!r}")
        _number("leader_duty", self.leader_duty, 0.0, 1.0, low_open=True)
        _number("dropout_window", self.dropout_window, 0.0, math.inf, low_open=True)
        for key in TYPICAL_NOISE:
            _number(key, getattr(self, key), 0.0, math.inf)
        if isinstance(self.leader_delay, bool) or not isinstance(self.leader_delay, int):
            raise ValueError(f"leader_delay must be an integer >= 0, got {self.leader_delay!r}")
        if self.leader_delay < 0:
            raise ValueError(f"leader_delay must be an integer >= 0, got {self.leader_delay!r}")

    @property
    def intermittent(self) -> bool:
        return self.release_after is not None or self.leader_duty < 1.0

    @property
    def noisy(self) -> bool:
        return any(getattr(self, k) > 0 for k in TYPICAL_NOISE)


NAMES = tuple(f.name for f in fields(Conditions))


def _number(key: str, value, low: float, high: float, low_open: bool = False) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value > low if low_open else value >= low) and value <= high
    if not ok:
        bound = f"({low:g}, {high:g}]" if low_open else f"[{low:g}, {high:g}]"
        raise ValueError(f"{key} must be a finite number in {bound}, got {value!r}")


def edit_model(root: ET.Element, conditions: Conditions) -> None:
    """Applies the model's share of the conditions to the truck XML in place: the servos'
    gains split K : (1 - K) of the model's totals, and the Leader's servos in `LEADER_GROUP`
    when it can let go. With the defaults nothing changes."""
    actuators = {a.get("name"): a for a in root.find("actuator")}
    if conditions.intermittent:
        for name in LEADER_ACTUATORS:
            actuators[name].set("group", str(LEADER_GROUP))
    if conditions.authority == Conditions.authority:
        return
    k = float(conditions.authority)
    defaults = {d.get("class"): d for d in root.iter("default") if d.get("class")}
    steer = defaults["steer_servo"].find("position")
    drive = defaults["drive_servo"].find("velocity")
    totals = {  # the pair's total per gain: the model's two equal servos
        "steer": {"kp": 2 * float(steer.get("kp")), "kv": 2 * float(steer.get("kv"))},
        "drive": {"kv": 2 * float(drive.get("kv"))},
    }
    for who, share in (("leader", k), ("follower", 1.0 - k)):
        for part, gains in totals.items():
            for gain, total in gains.items():
                actuators[f"{who}_{part}"].set(gain, repr(share * total))


class ConditionState:
    """A trial's conditions at run time: the Leader's grip, its delay and the Follower's noise.

    The task calls `begin` after drawing the start pose (so the paper's draws are untouched),
    `apply` in `before_step`, and `after_step` after the physics has stepped and once at the
    episode's start (each draws the noise of the reading the Follower gets next).
    """

    def __init__(self, conditions: Conditions) -> None:
        self.c = conditions
        self._holding = True
        self._windows: list[bool] = []
        self._noise = (0.0, 0.0, 0.0, 0.0)
        self._queue: collections.deque = collections.deque()
        self._drop_rng = self._noise_rng = None
        self._origin = 0.0  # physics time the release clock counts from
        self._restart = False

    def begin(self, random: np.random.RandomState, physics) -> None:
        c = self.c
        if c.leader_duty < 1.0 or c.noisy:
            seed = np.random.SeedSequence(int(random.randint(2**31 - 1)))
            drop, noise = seed.spawn(2)
            self._drop_rng = np.random.default_rng(drop)
            self._noise_rng = np.random.default_rng(noise)
        self._windows = []
        self._queue.clear()
        self._origin = 0.0
        self._restart = False
        if c.intermittent:
            self._set_grip(physics, True)

    def new_goal(self) -> None:
        """The Leader has a new goal: with ``release_clock="goal"`` the release clock restarts at
        the next control step (the Leader takes the handle again and shows it), with fresh
        drop-out windows; with the episode clock nothing changes."""
        if self.c.release_clock == "goal":
            self._restart = True

    def holding(self, time: float) -> bool:
        """Whether the Leader holds the handle at `time` (s on the release clock: since the
        trial began, or since its latest new goal)."""
        c = self.c
        if c.release_after is not None and time >= c.release_after - 1e-9:
            return False
        if c.leader_duty < 1.0:
            window = int(math.floor(time / c.dropout_window + 1e-9))
            while len(self._windows) <= window:
                self._windows.append(bool(self._drop_rng.random() < c.leader_duty))
            return self._windows[window]
        return True

    def apply(self, action: np.ndarray, physics) -> np.ndarray:
        """The action as the handle gets it (the Leader's part delayed), and the Leader's grip
        for the coming control step set on the physics."""
        c = self.c
        if c.leader_delay:
            self._queue.append((float(action[0]), float(action[1])))
            if len(self._queue) > c.leader_delay:
                late = self._queue.popleft()
            else:
                late = (0.0, 0.0)  # nothing has reached the handle yet: the hand rests
            action = np.array([late[0], late[1], action[2], action[3]])
        if c.intermittent:
            if self._restart:
                self._origin = float(physics.data.time)
                self._windows = []
                self._restart = False
            self._set_grip(physics, self.holding(float(physics.data.time) - self._origin))
        return action

    def save(self) -> tuple:
        """What `apply` changes, for `restore`: a fork of the physics (`engine.identifiability`)
        runs the task's `before_step` on its copy and must leave the run's conditions as they
        were (the Leader's delayed commands above all; the grip is on the shared model)."""
        return (tuple(self._queue), self._holding, self._origin, self._restart)

    def restore(self, saved: tuple, physics) -> None:
        queue, holding, self._origin, self._restart = saved
        self._queue.clear()
        self._queue.extend(queue)
        if self.c.intermittent:
            self._set_grip(physics, holding)

    def _set_grip(self, physics, holding: bool) -> None:
        opt = physics.model.ptr.opt
        bit = 1 << LEADER_GROUP
        opt.disableactuator = (opt.disableactuator & ~bit) | (0 if holding else bit)
        self._holding = holding

    @property
    def leader_holds(self) -> bool:
        """Whether the Leader held the handle during the last control step."""
        return self._holding

    def after_step(self) -> None:
        self._draw_noise()

    def _draw_noise(self) -> None:
        c = self.c
        if not c.noisy:
            return
        z = self._noise_rng.standard_normal(4)
        p, h, w = c.position_reading_noise, c.heading_reading_noise, c.yaw_rate_noise
        self._noise = (p * z[0], p * z[1], h * z[2], w * z[3])

    def noisy_reading(
        self, reading: tuple[float, float, float, float, float]
    ) -> tuple[float, float, float, float, float]:
        """A cart reading (x, y, cos h, sin h, yaw rate) as the Follower's sensors give it."""
        if not self.c.noisy:
            return reading
        x, y, c, s, w = reading
        dx, dy, dh, dw = self._noise
        h = math.atan2(s, c) + dh
        return x + dx, y + dy, math.cos(h), math.sin(h), w + dw


def conditions_from(kwargs: Mapping) -> Conditions:
    """The Conditions named in a mapping of task arguments (other keys ignored)."""
    return Conditions(**{k: kwargs[k] for k in NAMES if k in kwargs})


__all__ = [
    "CLOCKS",
    "ConditionState",
    "Conditions",
    "LEADER_GROUP",
    "NAMES",
    "TYPICAL_NOISE",
    "conditions_from",
    "edit_model",
]
