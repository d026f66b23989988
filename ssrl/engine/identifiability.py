"""How early any observer could tell that the Leader changed its goal: the in-run probe.

After a switch, at each control step, the run's physics is forked: a second MjData receives a
copy of the whole state (`mujoco.mj_copyData`: qpos, qvel, act, time, warm start, controls),
the next control step is simulated there with the Follower's actual action and the *old*
goal's Leader command, and what the Follower would sense next (`sense_observation`: x, y, heading,
yaw rate, exactly what `stepper.follower_observation` gives it) is compared with what the run
itself senses after its real step, which is the same simulation under the *new* goal's command
(a fork with the new command reproduces the real step bit for bit; tested). The run's own MjData
is never written, so the trajectory and every record stay bit-identical.

The first step t* whose next observations differ by more than `TOLERANCE` in any quantity is
the earliest step after which an observer that knows the Leader's controller exactly could
tell. The **identifiability delay** is counted as the detection delay is, in decision steps
from the switch: t* - switch + 1, the first decision made on an observation that tells the goals
apart (so a non-guessing Follower's detection delay is >= it; t* - switch is one less).

The old goal's command comes from a shadow of the Leader: a `PDLeader` toward the old goal
whose derivative memory is the real Leader's at the switch (a mid-trial switch), or empty (a
switch at a trial or segment start, where the Leader resets), fed the same poses as the run.

Tolerance (absolute, per quantity): 1e-4 m in x and y, 1e-4 rad in heading, 1e-3 rad/s in yaw
rate. The physics' own integration error over one control step (the 10 ms model against a 1 ms
simulation from the same state and controls, on the Leader's trajectories with a copying
Follower, all three goals) is 5e-6 m / 1e-6 rad / 5e-6 rad/s at the median and 1.4e-5 m /
2.3e-5 rad / 1.1e-4 rad/s at the 90th percentile (up to 1e-3 m, 7e-4 rad, 6e-3 rad/s in the
servo transients); the tolerance sits about ten times above the 90th percentile, so a
difference above it is not the integrator's, and 1e-3 rad/s (0.06 deg/s) is a good MEMS
gyro's resolution. `ssrl identifiability` (`identifiability_study`) reports the delays at
tol/10, tol and 10 tol.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import mujoco
import numpy as np

from ssrl.engine.stepper import PHYSICS_FAULTS
from ssrl.leader import PDLeader

# x (m), y (m), heading (rad), yaw rate (rad/s): the order of `sense`.
SENSED = ("x", "y", "heading", "yaw_rate")
TOLERANCE = np.array([1e-4, 1e-4, 1e-4, 1e-3])


def sense_observation(o) -> np.ndarray:
    """(x, y, heading, yaw rate) of a task observation, as `follower_observation` reads it."""
    c, s = o["heading"]
    return np.array([o["position"][0], o["position"][1], math.atan2(s, c), o["yaw_rate"][0]])


def sense_timestep(timestep) -> np.ndarray:
    """The same four numbers from a timestep."""
    return sense_observation(timestep.observation)


def differs(a: np.ndarray, b: np.ndarray, tolerance: np.ndarray = TOLERANCE) -> bool:
    """True if two sensed vectors differ by more than `tolerance` in any quantity (the heading
    difference wrapped to [-pi, pi))."""
    d = np.abs(a - b)
    d[2] = abs((a[2] - b[2] + math.pi) % (2 * math.pi) - math.pi)
    return bool(np.any(d > tolerance))


class PhysicsFork:
    """A second MjData of the run's model: `predict` simulates one control step from the run's
    current state without touching it."""

    def __init__(self, env) -> None:
        self.env = env
        self.physics = env.physics
        self.copy = env.physics.copy(share_model=True)
        self.n_sub = round(env.control_timestep() / env.physics.timestep())
        self.calls = 0

    def predict(self, action: Sequence[float]) -> np.ndarray | None:
        """What the Follower would sense after one control step with the full 4-vector
        `action` from the run's present state; None if the fork's physics faulted."""

        self.calls += 1
        src, dst = self.physics._raw_data, self.copy._raw_data
        mujoco.mj_copyData(dst, self.physics._raw_model, src)
        conditions = getattr(self.env.task, "_conditions", None)
        saved = None if conditions is None else conditions.save()
        try:
            self.env.task.before_step(np.asarray(action, np.float64), self.copy)
            self.copy.step(self.n_sub)
        except PHYSICS_FAULTS:
            return None
        finally:  # the task's conditions as the run left them (the delayed commands, the grip)
            if saved is not None:
                conditions.restore(saved, self.physics)
        # The task's own observation of the fork: the same arithmetic as the run's.
        out = sense_observation(self.env.task.get_observation(self.copy))
        return out if np.all(np.isfinite(out)) else None

    def predict_many(
        self, leader_commands: Sequence[tuple[float, float]], follower_action: Sequence[float]
    ) -> list[np.ndarray | None]:
        """`predict` for each Leader command with the one Follower action."""
        tf, wf = follower_action
        return [self.predict((tl, wl, tf, wf)) for tl, wl in leader_commands]


def observation_predictor(env):
    """The ideal observer's predictor (`followers.ideal.Predictor`): for each Leader command
    with the Follower's action, one control step forked from the run's present state, as
    (dx, dy, dheading, yaw rate) from the present reading (so it holds in any frame the
    Follower's positions are shifted to)."""
    fork = PhysicsFork(env)

    def predict(commands, follower_action):
        now = sense_observation(env.task.get_observation(env.physics))
        out = []
        for p in fork.predict_many(commands, follower_action):
            if p is not None:
                dh = (p[2] - now[2] + math.pi) % (2 * math.pi) - math.pi
                p = np.array([p[0] - now[0], p[1] - now[1], dh, p[3]])
            out.append(p)
        return out

    predict.fork = fork
    # The Follower's sensor noise (sd per reading), for an observer that models it.
    conditions = getattr(env.task, "conditions", None)
    predict.reading_noise = {
        key: float(getattr(conditions, key, 0.0))
        for key in ("position_reading_noise", "heading_reading_noise", "yaw_rate_noise")
    }
    return predict


def attach_physics(follower, env) -> None:
    """Gives a Follower that asks for it (the ideal observer) its predictor of the physics."""
    attach = getattr(follower, "attach_predictor", None)
    if attach is not None:
        attach(observation_predictor(env))


def shadow_leader(leader: PDLeader, old_goal: Sequence[float]) -> PDLeader:
    """A Leader toward `old_goal` (x, y) with `leader`'s gains and derivative memory."""
    shadow = PDLeader({"old": old_goal}, leader.gains, leader.dt)
    shadow._previous_error = copy.copy(leader._previous_error)
    return shadow


class SwitchProbe:
    """Forks the physics at each step after a switch until the old goal's Leader command would
    make the next observation differ (then it stops forking: the cost ends at identification).

    Use: `start(leader, old_xy)` at the switch step before the real Leader acts; per step
    `before_step(stepper, obs, follower_action)` before the real step and `after_step(stepper)`
    after it (True at t*, once); `stop()` at the end of the switch's window. The probe reads
    the stepper's pose and `TimeStep` only while it forks: on the lean path the `TimeStep` is
    a whole observation, built on demand.
    """

    def __init__(self, env, tolerance: np.ndarray = TOLERANCE) -> None:
        self.fork = PhysicsFork(env)
        self.tolerance = np.asarray(tolerance, np.float64)
        self.shadow: PDLeader | None = None
        self.predicted: np.ndarray | None = None

    @property
    def active(self) -> bool:
        return self.shadow is not None

    def start(self, leader: PDLeader, old_goal: Sequence[float]) -> None:
        self.shadow = shadow_leader(leader, old_goal)

    def stop(self) -> None:
        self.shadow, self.predicted = None, None

    def before_step(self, stepper, obs, follower_action: Sequence[float]) -> None:
        """Forks this step with the old goal's command, steering by the (position, heading)
        the real Leader steers by (`stepper.leader_pose(obs)`), so that without a switch the
        shadow's command is the real one bit for bit, sensor noise or not."""
        if self.shadow is None:
            return
        tl, wl = self.shadow.act(*stepper.leader_pose(obs), "old")
        self.predicted = self.fork.predict((tl, wl, *follower_action))

    def after_step(self, stepper) -> bool:
        """True if this step's next observation (`stepper.timestep`) tells the old goal from
        the new (once)."""
        if self.shadow is None:
            return False
        p = self.predicted
        hit = p is None or differs(sense_timestep(stepper.timestep), p, self.tolerance)
        if hit:
            self.stop()
        return hit


def identifiability_delays(
    identified: np.ndarray, step_trial: np.ndarray, switch_steps: Sequence[int], ends: Sequence[int]
) -> list[float]:
    """Per switch (flat step s, window end e): t* - s + 1 for the first flagged step t* in
    [s, e), inf if none. `identified` is the per-step flag the runs record."""
    out = []
    for s, e in zip(switch_steps, ends, strict=True):
        hit = np.flatnonzero(identified[s:e])
        out.append(float(hit[0]) + 1.0 if hit.size else float("inf"))
    return out


def excess_delays(detection: Sequence[float], identifiability: Sequence[float]) -> list[float]:
    """Detection minus identifiability delay, per switch that is identifiable at all (an
    undetected one stays inf, 'never' in `metrics.delay_stats`)."""
    return [d - i for d, i in zip(detection, identifiability, strict=True) if math.isfinite(i)]
