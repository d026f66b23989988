"""One trial of Experiment 1: the Leader and a Follower push the cart toward the Leader's goal.

`play_trial` is the trial on the one stepper (`stepper.Stepper`): a physics fault ends the trial
with status "unstable", keeps only the steps completed before it, and the Follower's
`end_trial` sees the last finite observation. With a `StepBuffer` on the stepper it records,
per control step, the Follower's action, its situation, its selected goal, P(situation) and the
Leader's goal. `run_trial` is the same trial for callers outside a run (tests, benchmarks,
demos), with the records as a `TrialRecord`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from ssrl.engine.stepper import (
    PHYSICS_FAULTS,
    UNSTABLE,
    StepBuffer,
    Stepper,
    follower_observation,
    non_finite,
)
from ssrl.followers.base import Follower, TrialOutcome
from ssrl.leader import PDLeader

__all__ = [
    "PHYSICS_FAULTS",
    "UNSTABLE",
    "TrialRecord",
    "TrialResult",
    "follower_observation",
    "non_finite",
    "play_trial",
    "record_columns",
    "run_trial",
]


def record_columns(n_posterior: int) -> dict[str, dict[str, tuple[str, int]]]:
    """The StepBuffer layout of an Experiment 1 trial (dtypes as stored in the run folder):
    ``StepBuffer(**record_columns(n))``."""
    return {
        "columns": {
            "action": ("f8", 2),  # the Follower's (theta_F, omega_F)
            "situation": ("i2", 0),
            "goal": ("i2", 0),  # the Follower's selected goal, index into the task's goals
            "leader_goal": ("i1", 0),
            # 1 at the step whose next observation first told the Leader's old goal from its
            # new one after a switch (`identifiability`; switching blocks only), else 0.
            "identified": ("i1", 0),
        },
        "rows": {"posterior": ("f4", n_posterior)},  # P(situation j), zero-padded
    }


@dataclass
class TrialResult:
    """How one trial ended; the per-step records are in the stepper's buffer."""

    leader_goal: str  # the Leader's goal at the end of the trial
    success: bool
    steps: int
    status: str
    team_return: float  # sum of the task's reward (eq. 19 for the Leader's goal)
    final_position: np.ndarray
    end_info: Mapping[str, float | int | str]  # the Follower's info() at its last step
    switch_step: int | None = None
    fault: str | None = None  # what went wrong when status is "unstable"
    # With a probe: the first step whose next observation told the old goal from the new
    # (`identifiability`), None if none did before the trial ended.
    identified_step: int | None = None


Decision = Callable[[int, Mapping, tuple[float, float], str], None]


def play_trial(
    stepper: Stepper,
    follower: Follower,
    goal: str,
    trial: int = 0,
    switch: tuple[int, str] | None = None,
    goal_index: Mapping[str, int] | None = None,
    on_decision: Decision | None = None,
    probe=None,
    identify: tuple[int, str] | None = None,
) -> TrialResult:
    """Runs one trial to its end on `stepper` (its task's active goal is set here).

    Args:
      goal: the Leader's goal at the start.
      switch: optional (step, new_goal): the Leader changes its mind at that control step.
      goal_index: goal name -> index; given, the Follower's decisions are recorded in the
        stepper's buffer (`record_columns`), else only the path is.
      on_decision: called as (step, info, action, leader goal) after each Follower decision.
      probe, identify: an `identifiability.SwitchProbe` and (step, old goal): from that step
        on the physics is forked until the old goal's Leader command would change the next
        observation (`TrialResult.identified_step`; recorded as the per-step flag
        `identified` where the buffer has that column). The run itself is unchanged.
    """
    task = stepper.env.task
    task.set_goal(goal)
    switch_step = None if switch is None else switch[0]
    if not stepper.reset():
        # No valid first observation: the Follower is not involved in this trial at all.
        if stepper.buffer is not None:
            stepper.buffer.start(task.start_position)
        return TrialResult(
            goal,
            False,
            0,
            UNSTABLE,
            0.0,
            np.array(task.start_position, dtype=np.float64),
            {},
            switch_step,
            stepper.fault,
        )
    follower.begin_trial(trial)
    listens = bool(getattr(follower, "listens", False))
    buf = stepper.buffer if goal_index is not None else None
    posterior_of = getattr(follower, "situation_posterior", None) if buf is not None else None
    if buf is not None:
        lists = buf.lists
        actions, situations = lists["action"], lists["situation"]
        goals, leader_goals = lists["goal"], lists["leader_goal"]
        width = buf.rows["posterior"].shape[1]
    flags = buf.lists.get("identified") if buf is not None else None
    if identify is None:
        probe = None
    identified_step = None
    current = goal
    info: Mapping = {}
    end_info: Mapping = {}
    step = 0
    while True:
        if switch is not None and step == switch[0]:
            current = switch[1]
            task.set_goal(current)
        obs = stepper.observe(step, current if listens else None)
        if stepper.last():
            break
        action = follower.act(obs)
        info = follower.info()
        if buf is not None:
            buf.reserve(step)
            actions[step] = action
            situations[step] = info.get("situation", -1)
            goals[step] = goal_index.get(info.get("goal"), -1)
            leader_goals[step] = goal_index[current]
            if posterior_of is not None:
                p = posterior_of()
                buf.rows["posterior"][step, : len(p)] = p[:width]
        if on_decision is not None:
            on_decision(step, info, action, current)
        if probe is not None:
            if step == identify[0]:
                probe.start(stepper.leader, stepper.leader.goals[identify[1]])
            probe.before_step(stepper, obs, action)
        if not stepper.step(obs, current, action):
            break  # the step never completed: it is not recorded, and the trial ends here
        hit = probe is not None and probe.after_step(stepper)
        if hit:
            identified_step = step
        if flags is not None:
            flags[step] = int(hit)
        end_info = info
        step += 1
    if stepper.fault is not None:
        status = UNSTABLE
    else:
        status = task.status if task.status != "running" else "time_limit"
    outcome = TrialOutcome(success=status == "goal_reached", steps=step, status=status)
    follower.end_trial(obs, outcome)
    if probe is not None:
        probe.stop()
    return TrialResult(
        current,
        outcome.success,
        step,
        status,
        stepper.team_return,
        obs.position.copy(),
        end_info,
        switch_step,
        stepper.fault,
        identified_step,
    )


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
    identified_step: int | None = None  # with a probe: see `TrialResult`


def run_trial(
    env,
    leader: PDLeader,
    follower: Follower,
    goal: str,
    trial: int = 0,
    switch: tuple[int, str] | None = None,
    record: bool = False,
    probe=None,
    identify: tuple[int, str] | None = None,
) -> TrialRecord:
    """Runs one trial to its end (`play_trial`); `record` keeps the path and the Follower's
    per-step `info()`, actions and P(situation)."""
    buffer = StepBuffer({}) if record else None  # the path only: the rest is kept below
    stepper = Stepper(env, leader, buffer)
    infos: list[Mapping] = []
    goals: list[str] = []
    actions: list[tuple[float, float]] = []
    posteriors: list[np.ndarray] = []
    posterior_of = getattr(follower, "situation_posterior", None)

    def on_decision(step, info, action, current) -> None:
        infos.append(dict(info))
        goals.append(current)
        actions.append(tuple(action))
        if posterior_of is not None:
            posteriors.append(np.array(posterior_of(), dtype=np.float64))

    r = play_trial(
        stepper,
        follower,
        goal,
        trial,
        switch,
        None,
        on_decision if record else None,
        probe,
        identify,
    )
    if record:
        for kept in (infos, goals, actions, posteriors):
            del kept[r.steps :]  # a faulted step's decision is not part of the trial
    return TrialRecord(
        leader_goal=r.leader_goal,
        success=r.success,
        steps=r.steps,
        status=r.status,
        team_return=r.team_return,
        final_position=r.final_position,
        switch_step=r.switch_step,
        path=buffer.view()["path"].copy() if record else None,
        infos=infos,
        leader_goals=goals,
        actions=np.array(actions, dtype=np.float64).reshape(-1, 2) if record else None,
        posteriors=posteriors,
        fault=r.fault,
        identified_step=r.identified_step,
    )
