"""Experiment 1 as the engine runs it: the environment, one Follower's member of a run (one trial
at a time, its row and per-step arrays), and `Exp1`, which names the run's files and columns and
summarises and draws a finished run. `run_exp1` is `EXP1.run`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ssrl.engine import records, runs
from ssrl.engine.experiment import Experiment, follower_seed, trial_seed
from ssrl.engine.identifiability import SwitchProbe, attach_physics
from ssrl.engine.rollout import UNSTABLE, play_trial, record_columns
from ssrl.engine.stepper import StepBuffer, Stepper
from ssrl.experiments.exp1.config import Exp1Config, plan_trials, switch_to_identify
from ssrl.experiments.exp1.figures import exp1_figures
from ssrl.experiments.exp1.metrics import summarize_exp1
from ssrl.followers.modular import FOLLOWERS, check_saved_state
from ssrl.followers.registry import build_follower
from ssrl.leader import PDLeader
from ssrl.storage import atomic_savez
from ssrl.tasks import truck

TRIAL_COLUMNS = (
    "follower",
    "trial",
    "phase",
    "block",
    "leader_goal",
    "follower_goal",
    "situation",
    "n_situations",
    "success",
    "steps",
    "return",
    "status",
    "final_x",
    "final_y",
)


def make_env(config: Exp1Config):

    return truck.load(
        "push", task_kwargs={"random": 0, "time_limit": config.time_limit, **config.task_kwargs}
    )


FIGURES = ("trajectories", "success", "switching", "goal_probabilities")


FIGURES += ("situation_probabilities", "reward_functions")


# What an Experiment 1 run writes into its folder: all that --fresh may delete.
RUN_KIND = runs.RunKind(
    "exp1",
    files=(
        r"config\.json",
        r"trials\.csv",
        r"summary\.json",
        r"trials_.+\.csv",
        r"steps_.+\.npz",  # the single-file step records of run folder version 1
        r"follower_.+\.npz",
        r"checkpoint_.+\.npz",
        *(rf"{f}\.png" for f in FIGURES),
    ),
    folders=(r"steps_.+",),
)


ROW_TYPES = {
    "trial": int,
    "phase": int,
    "situation": int,
    "n_situations": int,
    "success": int,
    "steps": int,
    "return": float,
    "final_x": float,
    "final_y": float,
}


class Exp1Member:
    """One Follower's Experiment 1, trial by trial (`runs.Member`)."""

    def __init__(self, config: Exp1Config, name: str) -> None:
        self.config, self.name = config, name
        self.env = make_env(config)
        goals = self.env.task.goals
        self.goal_index = {g: i for i, g in enumerate(goals)}
        leader = PDLeader(goals, control_timestep=self.env.control_timestep())
        seed = follower_seed(config.seed, name)
        self.follower = build_follower(name, goals, config.follower, seed)
        give_goal = getattr(self.follower, "give_goal", None)
        if give_goal is not None:
            # A Follower with an explicitly given goal (single-given): the schedule's first.
            give_goal(config.schedule[0])
        attach_physics(self.follower, self.env)  # the ideal observer's predictor
        self.plans = plan_trials(config)
        n_post = config.follower.max_predictors + 1
        capacity = round(config.time_limit / self.env.control_timestep()) + 1
        self.buffer = StepBuffer(**record_columns(n_post), capacity=capacity)
        self.stepper = Stepper(self.env, leader, self.buffer)
        # The switching blocks fork the physics after each switch (`identifiability`).
        switching = any(p.block != "learn" for p in self.plans)
        self.probe = SwitchProbe(self.env) if switching else None

    def identify(self, trial: int) -> tuple[int, str] | None:
        """(step, old goal) of the Leader's switch in this trial, or None (`switch_to_identify`)."""
        return switch_to_identify(self.plans, trial)

    def state_dict(self) -> dict[str, np.ndarray] | None:
        if not hasattr(self.follower, "state_dict"):
            return None  # a user's Follower without state_dict(): it restarts instead
        return {f"follower.{k}": v for k, v in self.follower.state_dict().items()}

    def load_state_dict(self, state) -> None:

        state = {k[len("follower.") :]: v for k, v in state.items() if k.startswith("follower.")}
        if type(self.follower) is FOLLOWERS.get(self.name):
            check_saved_state(self.follower.state_dict(), state)
        self.follower.load_state_dict(state)

    def run_trial(self, trial: int) -> tuple[dict, dict[str, np.ndarray]]:
        plan = self.plans[trial]
        self.env.task.random.seed(trial_seed(self.config.seed, trial))
        r = play_trial(
            self.stepper,
            self.follower,
            plan.goal,
            trial,
            plan.switch,
            self.goal_index,
            probe=self.probe,
            identify=self.identify(trial),
        )
        end = r.end_info
        row = {
            "trial": trial,
            "phase": plan.phase,
            "block": plan.block,
            "leader_goal": r.leader_goal,
            "follower_goal": end.get("goal", ""),
            "situation": end.get("situation", -1),
            "n_situations": end.get("n_situations", 1),
            "success": int(r.success),
            "steps": r.steps,
            "return": round(r.team_return, 6),
            "status": r.status,
            "final_x": float(r.final_position[0]),
            "final_y": float(r.final_position[1]),
        }
        arrays = self.buffer.view()
        arrays["path"] = arrays["path"].astype(np.float32)
        return row, arrays

    def finish(self, run_dir: Path, label: str) -> None:
        if hasattr(self.follower, "state_dict"):
            atomic_savez(run_dir / f"follower_{label}.npz", self.follower.state_dict())


class Exp1(Experiment):
    """Experiment 1 as the engine runs it (`engine.experiment.Experiment`)."""

    name = "exp1"
    config_type = Exp1Config
    run_kind = RUN_KIND
    trial_columns = TRIAL_COLUMNS
    row_types = ROW_TYPES

    def n_trials(self, config: Exp1Config) -> int:
        return config.n_trials

    def make_env(self, config: Exp1Config):
        return make_env(config)

    def member(self, config: Exp1Config, name: str, run_dir: Path) -> Exp1Member:
        return Exp1Member(config, name)

    def read_steps(self, run_dir: Path, label: str) -> dict[str, np.ndarray]:
        # A run made before the probe: its flags replayed after it (`posthoc`), if there.
        return records.with_identified(run_dir, label, records.read_steps(run_dir, label))

    def summarize(self, run_dir: Path, config: Exp1Config, rows: dict, steps: dict) -> dict:

        summary = summarize_exp1(config, list(truck.DEFAULT_GOALS), rows, steps)
        for name, f in summary["followers"].items():
            # Trials a physics fault ended (stepper.UNSTABLE): counted, never hidden.
            f["unstable_trials"] = sum(r["status"] == UNSTABLE for r in rows[name])
        return summary

    def figures(
        self, run_dir: Path, config: Exp1Config, rows: dict, steps: dict, summary: dict
    ) -> None:

        exp1_figures(run_dir, config, truck.DEFAULT_GOALS, rows, steps, summary)


EXP1 = Exp1()


run_exp1 = EXP1.run


finish_exp1 = EXP1.finish


load_config = EXP1.load_config


read_trials = EXP1.read_trials
