"""Exact replay of a play trial: the recorded commands of both agents through the same stepper.

A person is not a deterministic law, so the replay feeds the person's recorded command
(``leader_action``) through `PersonLeader`, the Follower's recorded action, and the person's
recorded goal (the task's reward and termination follow it), from the trial's start-pose seed.
The trajectory comes out bit for bit as recorded.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ssrl.config import from_dict
from ssrl.engine.replay import Replay, StepView
from ssrl.followers.registry import file_label
from ssrl.play import engine
from ssrl.play.session import EXPERIMENT, PersonLeader, PlayConfig, make_env
from ssrl.storage import read_json


@dataclass
class PlayReplay:
    trial: int
    path: np.ndarray  # (steps + 1, 2) re-simulated positions, float64
    recorded_path: np.ndarray  # (steps + 1, 2) as recorded (float32 in the folder)
    row: dict
    steps: int


def load_play_config(run_dir: str | os.PathLike) -> PlayConfig:
    path = Path(run_dir) / "config.json"
    data = read_json(path)
    if not isinstance(data, dict) or data.get("experiment") != EXPERIMENT:
        found = data.get("experiment") if isinstance(data, dict) else None
        raise ValueError(f"{path}: not a play session (experiment {found!r})")
    return from_dict(PlayConfig, data["config"])


def read_play_trials(run_dir: str | os.PathLike) -> list[dict]:
    """trials.csv of a play session, with the typed columns of Experiment 1's rows."""
    types = {"trial": int, "steps": int, "success": int, "final_x": float, "final_y": float}
    rows = engine.read_csv_rows(Path(run_dir) / "trials.csv", types)
    return next(iter(rows.values()), [])


def replay_play_trial(
    run_dir: str | os.PathLike,
    trial: int,
    on_step: Callable[[object, int], None] | None = None,
    env=None,
) -> PlayReplay:
    """Re-simulates trial `trial`; `on_step(physics, t)` before each step and after the last."""
    config = load_play_config(run_dir)
    rows = read_play_trials(run_dir)
    if not 0 <= trial < len(rows):
        raise ValueError(f"trial {trial} is out of range 0..{len(rows) - 1} of {run_dir}")
    st = engine.read_steps(run_dir, file_label(config.follower))
    env = env or make_env(config.time_limit)
    names = list(env.task.goals)
    a, b = int(st["step_offsets"][trial]), int(st["step_offsets"][trial + 1])
    pa, pb = int(st["path_offsets"][trial]), int(st["path_offsets"][trial + 1])
    leader = PersonLeader(env.task.goals)
    stepper = engine.Stepper(env, leader, engine.StepBuffer({}, capacity=max(1, b - a)))
    env.task.random.seed(engine.trial_seed(config.seed, trial))
    goals = [names[i] for i in st["leader_goal"][a:b]]
    env.task.set_goal(goals[0] if goals else names[0])
    if not stepper.reset():
        raise RuntimeError(f"replay of trial {trial}: {stepper.fault}")
    for t in range(b - a):
        if goals[t] != env.task.goal:
            env.task.set_goal(goals[t])
        if on_step is not None:
            on_step(env.physics, t)
        obs = stepper.observe(t)
        leader.command = tuple(float(v) for v in st["leader_action"][a + t])
        if not stepper.step(obs, goals[t], st["action"][a + t]):
            break
    if on_step is not None and b > a:
        on_step(env.physics, stepper.steps)
    return PlayReplay(
        trial=trial,
        path=stepper.buffer.view()["path"].copy(),
        recorded_path=st["path"][pa:pb],
        row=rows[trial],
        steps=stepper.steps,
    )


class PlayExperiment:
    """A play session as `engine.replay.RunData` reads a run folder: its config, its trials
    (one Follower's) and its environment, so `ssrl video` renders a session's trials."""

    name = EXPERIMENT

    def load_config(self, run_dir: str | os.PathLike) -> PlayConfig:
        return load_play_config(run_dir)

    def read_trials(self, path: str | os.PathLike) -> dict[str, list[dict]]:
        run_dir = Path(path).parent
        return {load_play_config(run_dir).follower: read_play_trials(run_dir)}

    def make_env(self, config: PlayConfig):
        return make_env(config.time_limit)


PLAY = PlayExperiment()


def replay_play_view(
    run,
    follower: str,
    trial: int,
    on_step: Callable[[object, StepView], None] | None = None,
    env=None,
) -> Replay:
    """`replay_play_trial` for a viewer: `on_step(physics, view)` gets what the Follower believed
    at each step (`engine.replay.StepView`), and the result is an `engine.replay.Replay`."""
    st = run.steps(follower)
    env = env or PLAY.make_env(run.config)
    names = list(env.task.goals)
    a, b = int(st["step_offsets"][trial]), int(st["step_offsets"][trial + 1])

    def view(physics, t: int) -> None:
        i = a + min(t, b - a - 1)
        goal = int(st["goal"][i])
        on_step(
            physics,
            StepView(
                step=t,
                leader_goal=names[int(st["leader_goal"][i])],
                follower_goal=names[goal] if goal >= 0 else "",
                situation=int(st["situation"][i]),
                posterior=np.asarray(st["posterior"][i], dtype=np.float64),
            ),
        )

    rep = replay_play_trial(run.run_dir, trial, view if on_step is not None else None, env)
    row = rep.row
    return Replay(
        follower=follower,
        trial=trial,
        path=rep.path,
        recorded_path=np.asarray(rep.recorded_path, np.float64),
        final_position=rep.path[-1],
        recorded_final_position=np.array([row["final_x"], row["final_y"]]),
        row=row,
    )
