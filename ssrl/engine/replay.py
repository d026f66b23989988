"""Exact replay of a recorded trial: the same seed, the same Follower actions, the same physics.

The run folder keeps, for every control step, the Follower's action and what it believed
(situation, goal, P(situation)). Re-simulating a trial from its start-pose seed with those
actions and the Leader's (deterministic) PD law reproduces the recorded trajectory bit for bit,
without re-running the learning that led to it.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ssrl.engine.experiment import Experiment, trial_seed
from ssrl.engine.records import read_steps
from ssrl.engine.stepper import StepBuffer, Stepper
from ssrl.followers.registry import file_label
from ssrl.leader import PDLeader


@dataclass(frozen=True)
class StepView:
    """What a viewer of step t sees: the recorded beliefs and the Leader's goal."""

    step: int
    leader_goal: str
    follower_goal: str
    situation: int
    posterior: np.ndarray


@dataclass
class Replay:
    follower: str
    trial: int
    path: np.ndarray  # (steps + 1, 2) positions re-simulated
    recorded_path: np.ndarray  # (steps + 1, 2) as recorded during the run
    final_position: np.ndarray
    recorded_final_position: np.ndarray
    row: dict
    # With a probe: the per-step flag `identified` as the run would have recorded it.
    identified: np.ndarray | None = None


class RunData:
    """A run folder of `experiment` opened for replay: its config, trials and per-step records.

    The experiment is one whose trials start from `trial_seed` and whose step records hold the
    Follower's action and the Leader's goal per step (Experiment 1's)."""

    def __init__(self, run_dir: str | os.PathLike, experiment: Experiment) -> None:
        self.run_dir = Path(run_dir)
        self.experiment = experiment
        if not (self.run_dir / "config.json").exists():
            raise FileNotFoundError(f"{self.run_dir}: not a run folder (no config.json)")
        self.config = experiment.load_config(self.run_dir)
        self.rows = experiment.read_trials(self.run_dir / "trials.csv")
        self._steps: dict[str, dict[str, np.ndarray]] = {}

    def steps(self, follower: str) -> dict[str, np.ndarray]:
        if follower not in self.rows:
            raise ValueError(f"no follower {follower!r} in {self.run_dir}; has {list(self.rows)}")
        if follower not in self._steps:
            self._steps[follower] = read_steps(self.run_dir, file_label(follower))
        return self._steps[follower]

    def row(self, follower: str, trial: int) -> dict:
        rows = self.rows.get(follower)
        if rows is None:
            raise ValueError(f"no follower {follower!r} in {self.run_dir}; has {list(self.rows)}")
        if not 0 <= trial < len(rows):
            raise ValueError(f"trial {trial} is out of range 0..{len(rows) - 1}")
        return rows[trial]


def replay_trial(
    run: RunData,
    follower: str,
    trial: int,
    on_step: Callable[[object, StepView], None] | None = None,
    env=None,
    probe=None,
    identify: tuple[int, str] | None = None,
) -> Replay:
    """Re-simulates one trial; `on_step(physics, view)` is called before every control step
    and once after the last (for rendering). `probe`, `identify`: an
    `identifiability.SwitchProbe` on `env` and (step, old goal), as `rollout.play_trial` takes
    them: the replay then gives the per-step flag `identified` the run would have recorded."""
    row = run.row(follower, trial)
    st = run.steps(follower)
    config = run.config
    env = env or run.experiment.make_env(config)
    goal_names = list(env.task.goals)
    a, b = int(st["step_offsets"][trial]), int(st["step_offsets"][trial + 1])
    pa, pb = int(st["path_offsets"][trial]), int(st["path_offsets"][trial + 1])
    actions = st["action"][a:b]
    leader_goals = [goal_names[i] for i in st["leader_goal"][a:b]]
    leader = PDLeader(env.task.goals, control_timestep=env.control_timestep())
    stepper = Stepper(env, leader, StepBuffer({}, capacity=max(1, b - a)))

    env.task.random.seed(trial_seed(config.seed, trial))
    env.task.set_goal(leader_goals[0] if leader_goals else row["leader_goal"])
    if not stepper.reset():
        raise RuntimeError(f"replay of {follower} trial {trial}: {stepper.fault}")

    def view(t: int) -> StepView:
        i = a + min(t, b - a - 1)
        return StepView(
            step=t,
            leader_goal=leader_goals[min(t, len(leader_goals) - 1)] if leader_goals else "",
            follower_goal=goal_names[st["goal"][i]] if st["goal"][i] >= 0 else "",
            situation=int(st["situation"][i]),
            posterior=np.asarray(st["posterior"][i], dtype=np.float64),
        )

    if identify is None:
        probe = None
    flags = np.zeros(b - a, np.int8) if probe is not None else None
    for t in range(b - a):
        goal = leader_goals[t]
        if goal != env.task.goal:
            env.task.set_goal(goal)
        if on_step is not None:
            on_step(env.physics, view(t))
        obs = stepper.observe(t)
        if probe is not None:  # as play_trial does, around the same step
            if t == identify[0]:
                probe.start(stepper.leader, stepper.leader.goals[identify[1]])
            probe.before_step(stepper, obs, actions[t])
        if not stepper.step(obs, goal, actions[t]):
            break  # the recorded trial ended on a fault here too: its steps are all replayed
        if probe is not None:
            flags[t] = int(probe.after_step(stepper))
    if probe is not None:
        probe.stop()
    if on_step is not None and b > a:
        on_step(env.physics, view(stepper.steps))
    recorded = st["path"][pa:pb].astype(np.float64)
    path = stepper.buffer.view()["path"].copy()
    return Replay(
        follower=follower,
        trial=trial,
        path=path,
        recorded_path=recorded,
        final_position=path[-1],
        recorded_final_position=np.array([row["final_x"], row["final_y"]]),
        row=row,
        identified=flags,
    )
