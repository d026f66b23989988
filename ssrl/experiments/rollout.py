"""One trial: the Leader and a Follower push the cart in a dm_control environment.

A physics fault ends the trial instead of the run: dm_control's `PhysicsError` (MuJoCo warned
that the state blew up), `mujoco.FatalError`, or a non-finite observation or reward. The trial
then gets status "unstable", keeps only the steps completed before the fault, and the Follower's
`end_trial` sees the last finite observation, so no NaN ever reaches a learner.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import dm_env
import mujoco
import numpy as np
from dm_control.rl.control import PhysicsError

from ssrl.followers.base import Follower, FollowerObservation, TrialOutcome
from ssrl.leader import PDLeader


@dataclass
class TrialRecord:
    """What one trial did. `path` and `infos` are filled only when recording."""

    leader_goal: str  # the Leader's goal at the end of the trial
    success: bool
    steps: int
    status: str
    team_return: float  # sum of the task's reward (eq. 19 for the Leader's goal)
    final_position: np.ndarray
    switch_step: int | None = None
    path: np.ndarray | None = None  # (steps + 1, 2) cart positions, m
    infos: list[Mapping[str, float | int | str]] = field(default_factory=list)
    leader_goals: list[str] = field(default_factory=list)  # per step, when recording
    actions: np.ndarray | None = None  # (steps, 2) the Follower's (theta_F, omega_F)
    posteriors: list[np.ndarray] = field(default_factory=list)  # P(situation) per step
    fault: str | None = None  # what went wrong when status is "unstable"


UNSTABLE = "unstable"
PHYSICS_FAULTS = (PhysicsError, mujoco.FatalError)


def _non_finite(timestep: dm_env.TimeStep) -> str | None:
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


def run_trial(
    env,
    leader: PDLeader,
    follower: Follower,
    goal: str,
    trial: int = 0,
    switch: tuple[int, str] | None = None,
    record: bool = False,
) -> TrialRecord:
    """Runs one trial to its end.

    Args:
      env: a truck `Push` environment (its task's active goal is set here).
      goal: the Leader's goal at the start.
      switch: optional (step, new_goal): the Leader changes its mind at that control step.
      record: keep the path and the Follower's per-step `info()`.
    """
    task = env.task
    task.set_goal(goal)
    try:
        timestep = env.reset()
        fault = _non_finite(timestep)
    except PHYSICS_FAULTS as e:
        fault = f"{type(e).__name__} at reset: {e}"
    if fault is not None:
        # No valid first observation: the Follower is not involved in this trial at all.
        return TrialRecord(
            leader_goal=goal,
            success=False,
            steps=0,
            status=UNSTABLE,
            team_return=0.0,
            final_position=np.array(task.start_position, dtype=np.float64),
            switch_step=None if switch is None else switch[0],
            path=np.array([task.start_position], dtype=np.float64) if record else None,
            actions=np.zeros((0, 2)) if record else None,
            fault=fault,
        )
    leader.reset()
    follower.begin_trial(trial)
    listens = bool(getattr(follower, "listens", False))
    path = [np.array(timestep.observation["position"])] if record else None
    infos: list[Mapping[str, float | int | str]] = []
    goals: list[str] = []
    actions: list[tuple[float, float]] = []
    posteriors: list[np.ndarray] = []
    posterior_of = getattr(follower, "situation_posterior", None) if record else None
    current = goal
    team_return = 0.0
    step = 0
    while True:
        if switch is not None and step == switch[0]:
            current = switch[1]
            task.set_goal(current)
        obs = follower_observation(timestep, step, current if listens else None)
        if timestep.last():
            break
        theta_f, omega_f = follower.act(obs)
        if record:
            infos.append(dict(follower.info()))
            goals.append(current)
            actions.append((theta_f, omega_f))
            if posterior_of is not None:
                posteriors.append(np.array(posterior_of(), dtype=np.float64))
        theta_l, omega_l = leader.act(obs.position, obs.heading, current)
        try:
            timestep = env.step(np.array([theta_l, omega_l, theta_f, omega_f]))
            fault = _non_finite(timestep)
        except PHYSICS_FAULTS as e:
            fault = f"{type(e).__name__} at step {step}: {e}"
        if fault is not None:
            # The step never completed: drop what was recorded for it, and end the trial on the
            # last finite observation (the physics is reset by the next trial's env.reset()).
            if record:
                for kept in (infos, goals, actions, posteriors):
                    del kept[step:]
            break
        team_return += float(timestep.reward)
        step += 1
        if record:
            path.append(np.array(timestep.observation["position"]))
    if fault is not None:
        status = UNSTABLE
    else:
        status = task.status if task.status != "running" else "time_limit"
    outcome = TrialOutcome(success=status == "goal_reached", steps=step, status=status)
    follower.end_trial(obs, outcome)
    return TrialRecord(
        leader_goal=current,
        success=outcome.success,
        steps=step,
        status=status,
        team_return=team_return,
        final_position=obs.position.copy(),
        switch_step=None if switch is None else switch[0],
        path=np.array(path) if record else None,
        infos=infos,
        leader_goals=goals,
        actions=np.array(actions, dtype=np.float64).reshape(-1, 2) if record else None,
        posteriors=posteriors,
        fault=fault,
    )
