"""Experiment 2 as the engine runs it: the arena, one Follower and its Leader's planner over all
episodes (`Exp2Member`), and `Exp2`, which names the run's files and columns, trains the
Followers first where no Exp1 run is given, and summarises and draws a finished run.
`run_exp2` is `EXP2.run`; `exp2_main` is `ssrl exp2`."""

from __future__ import annotations

import json
import os
import zlib
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np

from ssrl.config import ConfigError, parse_list
from ssrl.engine import runs
from ssrl.engine.experiment import Experiment, trial_seed
from ssrl.engine.identifiability import SwitchProbe, attach_physics
from ssrl.engine.stepper import StepBuffer, Stepper
from ssrl.experiments.exp1 import EXP1, Exp1Config, run_exp1
from ssrl.experiments.exp2.config import (
    BASE_FILE,
    EXP2_FOLLOWERS,
    MOVE_LETTERS,
    Exp2Config,
    base_file,
)
from ssrl.experiments.exp2.episode import STEP_COLUMNS, run_episode
from ssrl.experiments.exp2.figures import exp2_figures
from ssrl.experiments.exp2.followers import follower_from_exp1, stateless
from ssrl.experiments.exp2.metrics import summarize_exp2
from ssrl.followers.lattice import LatticeFollower
from ssrl.followers.registry import FOLLOWERS
from ssrl.leader import PDLeader
from ssrl.planner import QPlanner
from ssrl.provenance import portable_path, resolve_path
from ssrl.storage import atomic_savez, read_json
from ssrl.tasks import checkpoints

TRIAL_COLUMNS = (
    "follower",
    "episode",
    "success",
    "status",
    "steps",
    "moves",
    "nodes",
    "final_x",
    "final_y",
    "epsilon",
)


def make_env(config: Exp2Config):

    return checkpoints.load(
        task_kwargs={
            "random": 0,
            "segment_time_limit": config.segment_time_limit,
            **config.task_kwargs,
        }
    )


def planner_seed(seed: int) -> np.random.SeedSequence:
    # The same for every Follower: their Leaders explore alike until their experiences differ.
    return np.random.SeedSequence([seed, zlib.crc32(b"planner")])


class Exp2Member:
    """One Follower and its Leader over all episodes (`runs.Member`)."""

    def __init__(self, config: Exp2Config, name: str, exp1_dir: str | os.PathLike) -> None:
        self.config, self.name = config, name
        self.env = make_env(config)
        lattice = self.env.task.lattice
        self.inner = follower_from_exp1(name, exp1_dir, config)
        self.follower = LatticeFollower(self.inner, lattice.nodes)
        attach_physics(self.inner, self.env)  # the ideal observer's predictor
        leader = PDLeader(
            {str(i): xy for i, xy in enumerate(lattice.nodes)},
            control_timestep=self.env.control_timestep(),
        )
        self.planner = QPlanner(
            lattice.successors, lattice.final, config.planner, planner_seed(config.seed)
        )
        self.buffer = StepBuffer(STEP_COLUMNS, capacity=1024)
        self.stepper = Stepper(self.env, leader, self.buffer)
        self.probe = SwitchProbe(self.env)  # identifiability of each switch

    def state_dict(self) -> dict[str, np.ndarray] | None:
        if stateless(self.name):  # nothing of the Follower's to save: the Leader's plan only
            out = {}
        elif not hasattr(self.inner, "state_dict"):
            return None  # a user's Follower without state_dict(): the member restarts instead
        else:
            out = {f"follower.{k}": v for k, v in self.inner.state_dict().items()}
        out.update({f"planner.{k}": v for k, v in self.planner.state_dict().items()})
        return out

    def load_state_dict(self, state) -> None:
        def part(prefix: str) -> dict:
            return {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}

        if not stateless(self.name):
            self.inner.load_state_dict(part("follower."))
        self.planner = QPlanner.from_state_dict(part("planner."))

    def run_trial(self, episode: int) -> tuple[dict, dict[str, np.ndarray]]:
        self.env.task.random.seed(trial_seed(self.config.seed, episode))
        epsilon = self.planner.epsilon
        rec = run_episode(self.stepper, self.follower, self.planner, self.probe)
        arrays = self.buffer.view()
        arrays["path"] = arrays["path"].astype(np.float32)
        final = arrays["path"][-1]
        row = {
            "episode": episode,
            "success": int(rec.success),
            "status": rec.status,
            "steps": rec.steps,
            "moves": "-".join(MOVE_LETTERS[m] for m in rec.moves),
            "nodes": "-".join(str(n) for n in rec.nodes),
            "final_x": float(final[0]),
            "final_y": float(final[1]),
            "epsilon": round(epsilon, 6),
        }
        return row, arrays

    def finish(self, run_dir: Path, label: str) -> None:
        if hasattr(self.inner, "state_dict"):
            atomic_savez(run_dir / f"follower_{label}.npz", self.inner.state_dict())
        atomic_savez(run_dir / f"planner_{label}.npz", self.planner.state_dict())


def _exp1_dir(config: Exp2Config, run_dir: Path) -> Path:
    return Path(config.from_dir) if config.from_dir else run_dir / "exp1"


def train_exp1(config: Exp2Config, run_dir: Path, workers: int | None, quiet: bool) -> Path:
    """A (smaller) Experiment 1 for the Followers when no trained ones are given."""
    # Ours start from one of Exp1's three; a user's Follower is trained under its own name.
    base = tuple(dict.fromkeys(BASE_FILE.get(n, n) for n in config.followers))
    exp1_dir = run_dir / "exp1"
    cfg = Exp1Config(
        trials_per_phase=config.exp1_trials_per_phase,
        seed=config.seed,
        followers=base,
        task_kwargs=config.task_kwargs,
    )
    run_exp1(cfg, exp1_dir, workers=workers, figures=False, quiet=quiet)
    return exp1_dir


def trained_alike(exp1: Mapping, task_kwargs: Mapping) -> bool:
    """Whether Followers trained by an Experiment 1 of config `exp1` (its config.json's
    "config") met the task conditions `task_kwargs` in training. Where no trial switched its
    goal midway the goal changed only between trials, where the release clocks agree
    (`tasks.conditions`), so ``release_clock`` is set aside: Followers trained under show and
    release may meet an Exp2 Leader who shows each segment's move."""

    def as_trained(kwargs: Mapping) -> dict:
        kwargs = dict(kwargs)
        if not exp1.get("mid_trial_trials", 0):
            kwargs.pop("release_clock", None)
        return kwargs

    return as_trained(exp1.get("task_kwargs", {})) == as_trained(task_kwargs)


def check_from_dir(config: Exp2Config) -> None:
    """Refuses, before any work, an Exp1 folder that lacks a trained Follower we need, or
    whose Followers were trained under other task conditions than this Experiment 2's (a
    Follower trained with a Leader who never lets go, say, would meet one who does)."""
    if config.from_dir is None:
        return
    from_dir = Path(config.from_dir)
    if (from_dir / "config.json").exists():
        exp1 = read_json(from_dir / "config.json").get("config", {})
        trained = exp1.get("task_kwargs", {})
        if not trained_alike(exp1, config.task_kwargs):
            raise ConfigError(
                f"{from_dir} was trained under task_kwargs {json.dumps(trained)}, this "
                f"Experiment 2 runs under {json.dumps(config.task_kwargs)}: give Exp2 the same "
                "--task-kwargs, or train an Exp1 under these"
            )
    for n in config.followers:
        if n not in FOLLOWERS and n not in EXP2_FOLLOWERS:
            continue  # a user's Follower: its factory says whether it needs a file
        if stateless(n):
            continue
        if not (from_dir / f"follower_{base_file(n)}.npz").exists():
            raise FileNotFoundError(
                f"{from_dir}: no trained follower_{base_file(n)}.npz (is that Exp1 run finished?)"
            )


class Exp2(Experiment):
    """Experiment 2 as the engine runs it (`engine.experiment.Experiment`)."""

    name = "exp2"
    config_type = Exp2Config
    run_kind = runs.RunKind(
        "exp2",
        files=(
            r"config\.json",
            r"trials\.csv",
            r"summary\.json",
            r"trials_.+\.csv",
            r"follower_.+\.npz",
            r"planner_.+\.npz",
            r"checkpoint_.+\.npz",
            r"trajectories\.png",
            r"success\.png",
            r"eval-.+\.json",  # `ssrl exp2-eval`'s results: stale once the run is redone
        ),
        folders=(r"steps_.+",),
        subruns={"exp1": EXP1.run_kind},  # the Exp1 run that trained the Followers (no --from)
    )
    trial_columns = TRIAL_COLUMNS
    row_types = {"episode": int, "success": int, "steps": int}
    unit = "episode"
    summary_paths = ("from_dir",)

    def n_trials(self, config: Exp2Config) -> int:
        return config.episodes

    # `from_dir`, the trained Exp1 run, is stored relative to the run folder (older folders hold
    # it absolute, which still loads and compares equal) and resolved when the folder is read.
    def resolved(self, config: Exp2Config, run_dir: Path) -> Exp2Config:
        if config.from_dir is None:
            return config
        return replace(config, from_dir=str(resolve_path(config.from_dir, run_dir)))

    def stored(self, config_json: dict, run_dir: Path) -> dict:
        from_dir = config_json.get("from_dir")
        if from_dir is None:
            return config_json
        return {**config_json, "from_dir": portable_path(resolve_path(from_dir, run_dir), run_dir)}

    def absolute(self, config: Exp2Config) -> Exp2Config:
        return replace(config, from_dir=config.from_dir and str(Path(config.from_dir).resolve()))

    def make_env(self, config: Exp2Config):
        return make_env(config)

    def member(self, config: Exp2Config, name: str, run_dir: Path) -> Exp2Member:
        return Exp2Member(config, name, _exp1_dir(config, Path(run_dir)))

    def summarize(self, run_dir: Path, config: Exp2Config, rows: dict, steps: dict) -> dict:
        return summarize_exp2(config, rows, steps)

    def figures(
        self, run_dir: Path, config: Exp2Config, rows: dict, steps: dict, summary: dict
    ) -> None:
        exp2_figures(run_dir, config, rows, steps, summary)

    def check_before_run(self, config: Exp2Config) -> None:
        check_from_dir(config)

    def before_members(
        self, config: Exp2Config, run_dir: Path, workers: int | None, quiet: bool
    ) -> None:
        if config.from_dir is None:
            train_exp1(config, run_dir, workers, quiet)


EXP2 = Exp2()


run_exp2 = EXP2.run


finish_exp2 = EXP2.finish


load_config = EXP2.load_config


read_trials = EXP2.read_trials


def format_exp2_summary(summary: dict) -> str:
    lines = [
        f"{'follower':<13}{'success':>8}{'last100':>8}{'delay med':>10}{'delay p90':>10}"
        f"{'false/100':>10}  paths (last 100)"
    ]
    for name, f in summary["followers"].items():
        # A Follower with no inferred belief has no delays (absent); an undetected one, None.
        med, p90 = f.get("detection_delay_median"), f.get("detection_delay_p90")
        rate = f.get("false_switch_rate")
        top = ", ".join(f"{k}:{v}" for k, v in list(f["paths_last100"].items())[:3])
        lines.append(
            f"{name:<13}{f['success_rate']:>8.2f}{f['success_last100']:>8.2f}"
            f"{'-' if med is None else f'{med:g}':>10}{'-' if p90 is None else f'{p90:g}':>10}"
            f"{'-' if rate is None else f'{rate:.2f}':>10}  {top}"
        )
    return "\n".join(lines)


def exp2_main(
    from_dir: str | None,
    seed: int,
    out: str | None,
    episodes: int,
    followers: str,
    workers: int | None,
    fresh: bool,
    checkpoint_every: int = Exp2Config.checkpoint_every,
    quiet: bool = False,
    task_kwargs: dict | None = None,
) -> int:
    """`ssrl exp2`: runs Experiment 2 and prints its summary; returns the exit status."""
    names = parse_list(followers)
    config = Exp2Config(
        seed=seed,
        episodes=episodes,
        followers=names,
        from_dir=from_dir,
        checkpoint_every=checkpoint_every,
        task_kwargs=task_kwargs or {},
    )
    out = out or f"runs/exp2-seed{seed}"
    summary = run_exp2(config, out, workers=workers, fresh=fresh, quiet=quiet)
    print(f"run folder: {out}")
    print(format_exp2_summary(summary))
    return 0
