"""The one trial stepper: every control step of every experiment and replay goes through here.

`Stepper` owns an environment and the Leader's PD controller. It resets the physics, shows the
Follower its view of the cart (`follower_observation`), advances one control step with both
agents' commands, and turns a physics fault into a status instead of a crash: dm_control's
`PhysicsError` (MuJoCo warned that the state blew up), `mujoco.FatalError`, or a non-finite
observation or reward. After a fault the stepper keeps the last finite observation, so no NaN
ever reaches a learner, and the step that failed is not recorded.

`StepBuffer` records a trial's steps into preallocated arrays (one column per quantity, grown by
doubling), so recording costs a few array stores per step: no per-step dicts or lists of arrays.
Experiment 1's trials (`rollout.run_trial`, `exp1`), Experiment 2's episodes (`exp2`) and exact
replays (`replay`) are all written on these two classes.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Mapping, Sequence

import dm_env
import mujoco
import numpy as np
from dm_control.rl import control
from dm_control.rl.control import PhysicsError

from ssrl.followers.base import FollowerObservation
from ssrl.leader import PDLeader

UNSTABLE = "unstable"  # the status of a trial a physics fault ended
PHYSICS_FAULTS = (PhysicsError, mujoco.FatalError)


def non_finite(timestep: dm_env.TimeStep) -> str | None:
    """Names the first non-finite observation entry (or reward) of a timestep, else None."""
    o = timestep.observation
    r = 0.0 if timestep.reward is None else timestep.reward
    # Fast path, every step: NaN or inf in what the agents read poisons this sum (a blown-up
    # state reaches the sensors at once); a full scan runs only to describe the fault.
    if math.isfinite(
        o["position"][0]
        + o["position"][1]
        + o["heading"][0]
        + o["heading"][1]
        + o["yaw_rate"][0]
        + r
    ):
        return None
    for key, value in o.items():
        if not np.all(np.isfinite(value)):
            return f"non-finite {key} {np.asarray(value).tolist()}"
    if not math.isfinite(float(r)):
        return f"non-finite reward {r!r}"
    return "non-finite state (values too large to add up)"


def follower_observation(
    timestep: dm_env.TimeStep, step: int, message: str | None
) -> FollowerObservation:
    """The Follower's view of a task observation: the cart's sensors and nothing else."""
    o = timestep.observation
    c, s = o["heading"]
    return FollowerObservation(
        position=np.array(o["position"], dtype=np.float64),
        heading=math.atan2(s, c),
        yaw_rate=float(o["yaw_rate"][0]),
        step=step,
        message=message,
    )


def _task_calls(task):
    """`truck.Push.lean_step`'s signature for a task without one: its calls one by one, in
    `control.Environment.step`'s order (the termination not asked at the step limit)."""

    def step(action, physics, n_sub_steps: int, at_step_limit: bool):
        task.before_step(action, physics)
        physics.step(n_sub_steps)
        task.after_step(physics)
        reward = task.get_reward(physics)
        termination = None if at_step_limit else task.get_termination(physics)
        return reward, termination, task.cart_reading(physics)

    return step


class StepBuffer:
    """One trial's per-step records in preallocated storage, reused from trial to trial.

    `columns` maps a name to (dtype, width): width 0 holds one number per step, width k a
    k-tuple per step (both in preallocated Python lists: storing a Python value there costs
    a pointer, where a store into a numpy array costs a conversion); `rows` maps a name to
    (dtype, width) for array values (a numpy row per step, zeroed when a trial starts, so a
    shorter array leaves zeros). `path` holds the cart's position before the first step and
    after each step (steps + 1 rows). Write step t with ``buf.lists[name][t] = value`` or
    ``buf.rows[name][t, :k] = array`` after `reserve(t)`; `view()` gives the trial as arrays.
    """

    def __init__(
        self,
        columns: Mapping[str, tuple[str, int]],
        capacity: int = 256,
        rows: Mapping[str, tuple[str, int]] | None = None,
    ) -> None:
        self.columns = dict(columns)
        self.row_columns = dict(rows or {})
        self.capacity = max(1, capacity)
        self.lists: dict[str, list] = {name: [0] * self.capacity for name in self.columns}
        self.rows: dict[str, np.ndarray] = {
            name: np.zeros((self.capacity, width), dtype)
            for name, (dtype, width) in self.row_columns.items()
        }
        self.path = np.zeros((self.capacity + 1, 2))
        self.steps = 0

    def _grow(self) -> None:
        n = self.capacity
        for values in self.lists.values():
            values.extend([0] * n)  # in place: references to the lists stay valid
        for name, a in self.rows.items():
            self.rows[name] = np.concatenate([a, np.zeros_like(a)])
        self.path = np.concatenate([self.path, np.zeros((n, 2))])
        self.capacity = 2 * n

    def start(self, position) -> None:
        """A new trial starting at `position`."""
        self.steps = 0
        self.path[0] = position
        for a in self.rows.values():
            a[:] = 0

    def reserve(self, t: int) -> None:
        """Makes room for step t (and the path row after it)."""
        if t >= self.capacity:
            self._grow()

    def view(self) -> dict[str, np.ndarray]:
        """The trial's records so far, as arrays (rows and path are views: copy or consume
        them before the next `start`)."""
        n = self.steps
        out = {}
        for name, (dtype, width) in self.columns.items():
            a = np.array(self.lists[name][:n], dtype)
            out[name] = a.reshape(n, width) if width else a
        for name, a in self.rows.items():
            out[name] = a[:n]
        out["path"] = self.path[: n + 1]
        return out


class Stepper:
    """An environment and the Leader, stepped one control interval at a time.

    After `reset()` or `step()`, `fault` is None or says what went wrong; `timestep` is always
    the last finite one. With a `buffer`, each completed step's cart position is recorded.

    The lean path (`lean`, the default where the task offers `cart_reading(physics)` and the
    environment is a plain `control.Environment`): `step` does what `Environment.step` does
    (the task's `before_step`, `n_sub_steps` physics steps with their fault check,
    `after_step`, reward, step limit or the task's termination, in that order) but reads only
    the task's `cart_reading` (position, heading, yaw rate: the Follower's view and what the
    Leader steers by), not the whole observation dict; a task with `lean_step` (truck.Push)
    makes the task's calls of that step one call on one read of the sensors. `timestep` then
    builds the `dm_env.TimeStep` on demand; the results are bit for bit those of `env.step`
    (tests/test_stepper_lean.py). `lean=False` steps through `env.step` itself.
    """

    def __init__(
        self, env, leader: PDLeader, buffer: StepBuffer | None = None, lean: bool | None = None
    ) -> None:
        self.env = env
        self.leader = leader
        self.buffer = buffer
        can = (
            isinstance(env, control.Environment)
            and hasattr(env.task, "cart_reading")
            and not getattr(env, "_flat_observation", True)
        )
        if lean and not can:
            raise ValueError(
                "the lean path needs a control.Environment whose task has cart_reading"
            )
        self.lean = can if lean is None else bool(lean)
        # A task's `lean_step` (truck.Push) runs the lean step's task calls from one sensor
        # read; other tasks (Experiment 2's) go through the calls one by one.
        self._task_step = None
        if self.lean:
            self._task_step = getattr(env.task, "lean_step", None) or _task_calls(env.task)
        # A task whose Follower's sensors are noisy (`tasks.conditions`): the Follower gets
        # the task's `follower_reading`, the Leader keeps steering by the true pose.
        conditions = getattr(getattr(env, "task", None), "conditions", None)
        self.noisy = bool(getattr(conditions, "noisy", False))
        self._timestep: dm_env.TimeStep | None = None
        # The lean path's last finite step: (x, y, cos h, sin h, yaw rate), reward, discount,
        # whether it was the last, and whether the physics has moved on since (a fault).
        self._reading: tuple[float, float, float, float, float] | None = None
        self._reward: float | None = None
        self._discount: float | None = None
        self._last = False
        self._stale = False
        self.fault: str | None = None
        self.steps = 0  # control steps completed since reset
        self.team_return = 0.0

    @property
    def timestep(self) -> dm_env.TimeStep | None:
        """The last finite `dm_env.TimeStep`. On the lean path it is built when asked for, from
        the physics; after a fault (the physics has moved on) its observation holds only the
        cart entries of the last finite step: position, heading, yaw_rate."""
        if self._timestep is None and self._reading is not None:
            if self._last:
                step_type = dm_env.StepType.LAST
            elif self._reward is None:
                step_type = dm_env.StepType.FIRST
            else:
                step_type = dm_env.StepType.MID
            if self._stale:
                x, y, c, s, w = self._reading
                observation = collections.OrderedDict(
                    (
                        ("position", np.array([x, y])),
                        ("heading", np.array([c, s])),
                        ("yaw_rate", np.array([w])),
                    )
                )
            else:
                observation = self.env.task.get_observation(self.env.physics)
            self._timestep = dm_env.TimeStep(step_type, self._reward, self._discount, observation)
        return self._timestep

    @property
    def position(self) -> np.ndarray:
        """The cart's position (x, y) at the last finite step, a new array."""
        if self._reading is not None:
            return np.array(self._reading[:2])
        return np.array(self.timestep.observation["position"], dtype=np.float64)

    def _full(self, timestep: dm_env.TimeStep) -> None:
        """Takes a finite timestep of `env.reset`/`env.step` as the stepper's state."""
        self._timestep = timestep
        if self.lean:
            o = timestep.observation
            (x, y), (c, s), (w,) = o["position"].tolist(), o["heading"].tolist(), o["yaw_rate"]
            self._reading = (x, y, c, s, float(w))
        self._reward, self._discount = timestep.reward, timestep.discount
        self._last, self._stale = timestep.last(), False

    def reset(self) -> bool:
        """Resets the physics and the Leader; False if the physics faulted at reset."""
        self.steps, self.team_return, self.fault = 0, 0.0, None
        self._timestep, self._reading = None, None
        try:
            timestep = self.env.reset()
            self.fault = non_finite(timestep)
        except PHYSICS_FAULTS as e:
            self.fault = f"{type(e).__name__} at reset: {e}"
        if self.fault is not None:
            return False
        self._full(timestep)
        self.leader.reset()
        if self.buffer is not None:
            self.buffer.start(timestep.observation["position"])
        return True

    def observe(self, step: int, message: str | None = None) -> FollowerObservation:
        """The Follower's view of the last finite step (`follower_observation`, same values),
        through the task's `follower_reading` where its sensors are noisy."""
        if self.noisy and not self._stale:
            x, y, c, s, w = self.env.task.follower_reading(self.env.physics)
        elif self._reading is None:
            return follower_observation(self.timestep, step, message)
        else:
            x, y, c, s, w = self._reading
        # Positional: a frozen dataclass built by keyword costs half as much again.
        return FollowerObservation(np.array([x, y]), math.atan2(s, c), w, step, message)

    def last(self) -> bool:
        return self._last

    def _true_pose(self) -> tuple[tuple[float, float], float]:
        """The cart's position and heading at the last finite step, as the sensors read it."""
        if self._reading is not None:
            x, y, c, s, _ = self._reading
        else:
            o = self.timestep.observation
            (x, y), (c, s) = o["position"].tolist(), o["heading"].tolist()
        return (x, y), math.atan2(s, c)

    def leader_pose(self, obs: FollowerObservation) -> tuple[Sequence[float], float]:
        """The (position, heading) the Leader steers by at this step: the Follower's reading
        `obs`, or the true pose where the Follower's sensors are noisy (the noise is the
        Follower's, not the Leader's). A shadow of the Leader (the identifiability probe)
        must steer by the same."""
        if self.noisy:
            return self._true_pose()
        return obs.position, obs.heading

    def step(
        self, obs: FollowerObservation, leader_goal: str, follower_action: Sequence[float]
    ) -> bool:
        """One control step: the Leader's PD command toward `leader_goal` from `obs`, with the
        Follower's (theta_F, omega_F). False on a physics fault (the step is not counted).
        Where the Follower's sensors are noisy the Leader steers by the true pose instead."""
        theta_l, omega_l = self.leader.act(*self.leader_pose(obs), leader_goal)
        theta_f, omega_f = follower_action
        if self.buffer is not None:
            self.buffer.reserve(self.steps)  # room for the path row after this step
        action = np.array([theta_l, omega_l, theta_f, omega_f])
        env = self.env
        if not self.lean or env._reset_next_step:
            return self._step_full(action)
        # control.Environment.step without the observation (dm_control 1.0's order).
        task, physics = env._task, env._physics
        try:
            at_limit = env._step_count + 1 >= env._step_limit
            reward, discount, reading = self._task_step(action, physics, env._n_sub_steps, at_limit)
            env._step_count += 1
            if at_limit:
                discount = 1.0
        except PHYSICS_FAULTS as e:
            self.fault = f"{type(e).__name__} at step {self.steps}: {e}"
            self._stale = True
            return False
        last = discount is not None
        if last:
            env._reset_next_step = True
        x, y, c, s, w = reading
        # non_finite's fast path on the same entries, in the same order.
        if not math.isfinite(x + y + c + s + w + reward):
            observation = task.get_observation(physics)
            step_type = dm_env.StepType.LAST if last else dm_env.StepType.MID
            self.fault = non_finite(
                dm_env.TimeStep(step_type, reward, 1.0 if not last else discount, observation)
            )
            if self.fault is not None:
                self._stale = True
                return False
        self._timestep = None
        self._reading = reading
        self._reward, self._discount, self._last = reward, (discount if last else 1.0), last
        self.team_return += float(reward)
        self.steps += 1
        if self.buffer is not None:
            self.buffer.path[self.steps] = (x, y)
            self.buffer.steps = self.steps
        return True

    def _step_full(self, action: np.ndarray) -> bool:
        """The step through `env.step` and its whole TimeStep."""
        try:
            timestep = self.env.step(action)
            self.fault = non_finite(timestep)
        except PHYSICS_FAULTS as e:
            self.fault = f"{type(e).__name__} at step {self.steps}: {e}"
        if self.fault is not None:
            self._stale = True
            return False
        self._full(timestep)
        self.team_return += float(timestep.reward)
        self.steps += 1
        if self.buffer is not None:
            self.buffer.path[self.steps] = timestep.observation["position"]
            self.buffer.steps = self.steps
        return True
