"""Reactive (compliance) Followers: no goal, no learning, a few steps of memory.

In physical human-robot cooperation the standard partner is compliant: it follows the motion
the person imposes. On the cart the imposed motion is the steering angle the joint already
has, which the Follower's sensors give through the kinematic bicycle (rear axle rolling
without slip, wheelbase L, rear-axle speed v, yaw rate Omega)::

    tan(theta) = Omega * L / v

with v from two successive positions, projected on the heading midway between them (the
cart centre sits ahead of the rear axle, so its velocity has a sideways part Omega * 0.5 m
that the projection removes; along the heading it moves at the rear axle's speed).

- `reactive` (`ReactiveFollower`): the mirror. Steers where the cart already steers and
  pushes at full wheel speed. Under the averaging rule theta = (theta_L + theta_F) / 2 its
  own target converges to the Leader's geometrically, halving the gap every step.
- `reactive-filtered` (`FilteredReactiveFollower`): the same estimate from low-passed yaw
  rate and speed (exponential smoothing, weight `alpha` on the newest reading), for noisy
  sensors.
- `reactive-hold` (`HoldReactiveFollower`): the mirror, but when the Leader's signal
  vanishes it holds the heading it had. "Vanishes" is read from the sensors only: the joint
  sits where the Follower's own target puts it (|theta_hat - theta_F| below `quiet` for
  `quiet_steps` steps), so nobody else is turning it; a gap above `loud` (a hand pushing
  again) hands control back to the mirror.
- `reactive-admittance` (`AdmittanceFollower`): admittance control as in physical HRI,
  M u' + D u + K_s theta_F = f, where u is the rate of the Follower's steering target and
  f = theta_hat - theta_F is the interaction the Follower feels: its own steering servo's
  torque is kp (theta_F - theta), so f is that torque over kp, read from motion instead of a
  force sensor (FollowerObservation has none). The small spring K_s returns the target to
  straight when no one pushes.

All of them push at full wheel speed: every Leader of this project drives at its constant
cruise speed, so matching speed can only lose time. They read only `FollowerObservation`.
Their parameters are their only state across trials (`state_dict`), so a resumed run checks
that it resumes the same Follower.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from ssrl.followers.base import FollowerObservation, TrialOutcome

# The cart's geometry and the agents' ranges (tasks/truck.py; a test holds them equal). The
# followers are pure numpy and import no physics.
WHEELBASE = 1.0  # m, rear axle to king-pin
CONTROL_TIMESTEP = 0.1  # s between observations
MAX_STEER = math.pi / 4  # rad, the Follower's steering target range
FULL_SPEED = 3.0  # rad/s, the top of the wheel-speed range
# m/s: below this the bicycle's ratio Omega / v says nothing (the cart is at rest or
# starting); the estimate keeps its last value. Cruise is 0.45 m/s, half of it 0.22 m/s.
MIN_SPEED = 0.05


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _clip_steer(theta: float) -> float:
    return min(max(theta, -MAX_STEER), MAX_STEER)


def rear_axle_speed(
    previous: Sequence[float], position: Sequence[float], h0: float, h1: float, dt: float
) -> float:
    """The rear axle's speed in m/s over one interval: the centre's displacement projected on
    the heading midway between h0 and h1 (rad), over dt (s). Signed: negative in reverse."""
    h = h0 + 0.5 * _wrap(h1 - h0)
    dx, dy = position[0] - previous[0], position[1] - previous[1]
    return (dx * math.cos(h) + dy * math.sin(h)) / dt


def bicycle_steering(yaw_rate: float, speed: float, wheelbase: float = WHEELBASE) -> float:
    """The steering angle (rad) of a kinematic bicycle turning at `yaw_rate` (rad/s) with its
    rear axle at `speed` (m/s): atan(Omega L / v). Undefined at rest: NaN when |v| is below
    MIN_SPEED."""
    if abs(speed) < MIN_SPEED:
        return math.nan
    return math.atan(yaw_rate * wheelbase / speed)


class ReactiveFollower:
    """The mirror: theta_F = the cart's steering angle, estimated; omega_F = full speed."""

    name = "reactive"
    listens = False

    def __init__(
        self,
        goals: Mapping[str, Sequence[float]] | None = None,
        config: object = None,
        seed: np.random.SeedSequence | None = None,
        *,
        dt: float = CONTROL_TIMESTEP,
        wheelbase: float = WHEELBASE,
    ) -> None:
        # goals, config and seed are the registry's factory arguments: a reactive Follower
        # has no goal, no learner settings and no randomness.
        for key, value in (("dt", dt), ("wheelbase", wheelbase)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{type(self).__name__}: {key} must be > 0, got {value!r}")
        self.dt = float(dt)
        self.wheelbase = float(wheelbase)
        self.begin_trial(0)

    # -- the estimate ---------------------------------------------------------------------
    def _measure(self, obs: FollowerObservation) -> tuple[float, float] | None:
        """(yaw rate, rear-axle speed) of this step, None at the first step of a trial."""
        x, y = float(obs.position[0]), float(obs.position[1])
        h, w = float(obs.heading), float(obs.yaw_rate)
        for key, value in (("position", x + y), ("heading", h), ("yaw_rate", w)):
            if not math.isfinite(value):
                raise ValueError(
                    f"{self.name}: non-finite {key} in the observation at step {obs.step}"
                )
        previous = self._previous
        self._previous = (x, y, h)
        if previous is None:
            return None
        return w, rear_axle_speed(previous[:2], (x, y), previous[2], h, self.dt)

    def estimate(self, obs: FollowerObservation) -> float:
        """The cart's steering angle (rad) from this and the previous observation; the last
        estimate where the speed says nothing (0 at the start of a trial)."""
        m = self._measure(obs)
        if m is not None:
            theta = bicycle_steering(m[0], m[1], self.wheelbase)
            if not math.isnan(theta):
                self.theta_hat = theta
        return self.theta_hat

    # -- the protocol ---------------------------------------------------------------------
    def begin_trial(self, trial: int) -> None:
        self._previous: tuple[float, float, float] | None = None
        self.theta_hat = 0.0
        self.theta_f = 0.0  # the target sent last step
        self.mode = "comply"

    def steer(self, obs: FollowerObservation, theta_hat: float) -> float:
        """The steering target from the estimate: the mirror sends the estimate itself."""
        return theta_hat

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        theta_hat = self.estimate(obs)
        self.theta_f = _clip_steer(self.steer(obs, theta_hat))
        return self.theta_f, FULL_SPEED

    def end_trial(self, obs: FollowerObservation, outcome: TrialOutcome) -> None:
        pass

    def info(self) -> dict[str, float | int | str]:
        return {"theta_hat": self.theta_hat, "mode": self.mode}

    def params(self) -> dict[str, float]:
        return {"dt": self.dt, "wheelbase": self.wheelbase}

    def state_dict(self) -> dict[str, np.ndarray]:
        return {k: np.array(v, dtype=np.float64) for k, v in self.params().items()}

    def load_state_dict(self, state: Mapping[str, np.ndarray]) -> None:
        """Checks that a saved state is this Follower's: the same parameters, nothing else."""
        mine = self.params()
        if set(state) != set(mine):
            raise ValueError(
                f"{self.name}: saved state has keys {sorted(state)}, expected {sorted(mine)}"
            )
        for k, v in mine.items():
            if float(np.asarray(state[k])) != v:
                raise ValueError(f"{self.name}: saved {k}={float(state[k])!r}, this one has {v!r}")


class FilteredReactiveFollower(ReactiveFollower):
    """The mirror on low-passed readings: yaw rate and speed each smoothed with weight `alpha`
    on the newest value, the angle from their ratio (smoothing the ratio instead would let
    one noisy slow reading throw it far)."""

    name = "reactive-filtered"

    def __init__(self, goals=None, config=None, seed=None, *, alpha: float = 0.5, **kw) -> None:
        if not (isinstance(alpha, int | float) and 0 < alpha <= 1):
            raise ValueError(f"{type(self).__name__}: alpha must be in (0, 1], got {alpha!r}")
        self.alpha = float(alpha)
        super().__init__(goals, config, seed, **kw)

    def begin_trial(self, trial: int) -> None:
        super().begin_trial(trial)
        self._w: float | None = None
        self._v: float | None = None

    def estimate(self, obs: FollowerObservation) -> float:
        m = self._measure(obs)
        if m is not None:
            w, v = m
            a = self.alpha
            self._w = w if self._w is None else self._w + a * (w - self._w)
            self._v = v if self._v is None else self._v + a * (v - self._v)
            theta = bicycle_steering(self._w, self._v, self.wheelbase)
            if not math.isnan(theta):
                self.theta_hat = theta
        return self.theta_hat

    def params(self) -> dict[str, float]:
        return {**super().params(), "alpha": self.alpha}


class HoldReactiveFollower(ReactiveFollower):
    """The mirror until nobody else turns the joint, then it holds the heading it had."""

    name = "reactive-hold"

    def __init__(
        self,
        goals=None,
        config=None,
        seed=None,
        *,
        quiet: float = 0.02,
        loud: float = 0.06,
        quiet_steps: int = 3,
        heading_gain: float = 1.0,
        **kw,
    ) -> None:
        # quiet/loud in rad: the servo lags its target (it settles in about 0.8 s), so right
        # after the Follower changes its own target the gap reads a few hundredths of a rad
        # with nobody pushing; `loud` sits above that, `quiet` below what a Leader that still
        # steers leaves after one halving.
        if not (0 < quiet < loud):
            raise ValueError(
                f"{type(self).__name__}: need 0 < quiet < loud, got {quiet!r}, {loud!r}"
            )
        if not (isinstance(quiet_steps, int) and quiet_steps >= 1):
            raise ValueError(
                f"{type(self).__name__}: quiet_steps must be an integer >= 1, got {quiet_steps!r}"
            )
        if not (math.isfinite(heading_gain) and heading_gain > 0):
            raise ValueError(
                f"{type(self).__name__}: heading_gain must be > 0, got {heading_gain!r}"
            )
        self.quiet, self.loud = float(quiet), float(loud)
        self.quiet_steps = quiet_steps
        self.heading_gain = float(heading_gain)
        super().__init__(goals, config, seed, **kw)

    def begin_trial(self, trial: int) -> None:
        super().begin_trial(trial)
        self._quiet_for = 0
        self.hold_heading = math.nan

    def steer(self, obs: FollowerObservation, theta_hat: float) -> float:
        if obs.step == 0:
            return theta_hat
        gap = abs(theta_hat - self.theta_f)  # how far the joint sits from my own target
        if self.mode == "comply":
            self._quiet_for = self._quiet_for + 1 if gap < self.quiet else 0
            if self._quiet_for >= self.quiet_steps:
                self.mode, self.hold_heading = "hold", float(obs.heading)
        elif gap > self.loud:
            self.mode, self._quiet_for = "comply", 0
        if self.mode == "hold":
            return self.heading_gain * _wrap(self.hold_heading - float(obs.heading))
        return theta_hat

    def info(self) -> dict[str, float | int | str]:
        return {**super().info(), "hold_heading": self.hold_heading}

    def params(self) -> dict[str, float]:
        return {
            **super().params(),
            "quiet": self.quiet,
            "loud": self.loud,
            "quiet_steps": float(self.quiet_steps),
            "heading_gain": self.heading_gain,
        }


class AdmittanceFollower(ReactiveFollower):
    """Admittance control of the steering target: M u' + D u + K_s theta_F = f."""

    name = "reactive-admittance"

    def __init__(
        self,
        goals=None,
        config=None,
        seed=None,
        *,
        mass: float = 0.03,
        damping: float = 0.2,
        spring: float = 0.05,
        **kw,
    ) -> None:
        # Under the averaging rule f = (theta_L - theta_F) / 2, so the loop is a mass-spring-
        # damper of natural frequency sqrt(0.5 / M) = 4.1 rad/s and damping ratio
        # D / (2 sqrt(0.5 M)) = 0.82: it settles in about a second without overshoot, and
        # sqrt(0.5 / M) * dt = 0.41 keeps the explicit update stable. K_s = 0.05 leaves
        # theta_F = theta_L / 1.1 in a steady turn.
        for key, value in (("mass", mass), ("damping", damping)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{type(self).__name__}: {key} must be > 0, got {value!r}")
        if not (math.isfinite(spring) and spring >= 0):
            raise ValueError(f"{type(self).__name__}: spring must be >= 0, got {spring!r}")
        self.mass, self.damping, self.spring = float(mass), float(damping), float(spring)
        super().__init__(goals, config, seed, **kw)

    def begin_trial(self, trial: int) -> None:
        super().begin_trial(trial)
        self.rate = 0.0  # u, rad/s: the steering target's rate
        self.mode = "admittance"

    def steer(self, obs: FollowerObservation, theta_hat: float) -> float:
        if obs.step == 0:
            return 0.0
        force = theta_hat - self.theta_f
        accel = (force - self.damping * self.rate - self.spring * self.theta_f) / self.mass
        self.rate += self.dt * accel
        theta = self.theta_f + self.dt * self.rate
        if abs(theta) > MAX_STEER:  # at the stop the target's rate is spent
            self.rate = 0.0
        return theta

    def params(self) -> dict[str, float]:
        return {
            **super().params(),
            "mass": self.mass,
            "damping": self.damping,
            "spring": self.spring,
        }


FOLLOWERS = {
    "reactive": ReactiveFollower,
    "reactive-filtered": FilteredReactiveFollower,
    "reactive-hold": HoldReactiveFollower,
    "reactive-admittance": AdmittanceFollower,
}
