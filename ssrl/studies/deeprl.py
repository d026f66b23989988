"""A deep-RL Follower: RecurrentPPO (sb3-contrib, LSTM) trained on the Follower's seat.

The comparison: a generic recurrent policy, which has to infer the Leader's goal from
its own history, against SSRL's situation recognition. ``pip install 'ssrl[sb3]'``.

    ssrl deeprl train --k 10 --steps 1000000 --seed 0 --out runs/rppo-k10
    ssrl deeprl evaluate --policy runs/rppo-k10 --seed 0 --out runs/ev-k10
    ssrl deeprl figure --run runs/rppo-k10 --out docs/figures/deeprl.png

`train` runs RecurrentPPO on ``ssrl/TruckFollower-v0`` (the PD Leader inside, actions in
[-1, 1]) with the Leader's goal changing as in Experiment 1's switching blocks: every k
episodes a new goal, never the previous one (`GoalEveryK`, seeded by (seed, env index)). The
observation is the env's, the Follower's sensors ``[x, y, cos h, sin h, yaw_rate]``: nothing in
it names the Leader's goal (``info["leader_goal"]`` is read only to count successes). A run
folder holds:

  config.json          the training config (hyper-parameters below) and the seeds
  curve.csv            the learning curve: env steps, episodes, success rate (last 100 episodes)
  policy.json          what `ssrl.followers.policy` needs to rebuild the network
  policy_<N>.npz       the policy's weights after N env steps (loads without pickle)
  vecnormalize_<N>.npz the VecNormalize statistics after N env steps (no pickle)
  model_<N>.zip        SB3's own checkpoint, for resuming training; see the note below
  state.json           the latest checkpoint: N, wall time, each env's goal schedule, and
                       the commits of the code that trained it (each start and resume)

Running `train` again on the same folder resumes from the latest checkpoint (SB3's zip, the
VecNormalize statistics and each env's goal schedule); ``--steps`` is the total to reach. A
resumed run continues the same schedule and the same curve, but it is not bit-identical to an
uninterrupted one: SB3 does not save PyTorch's random state nor the episodes in progress (they
start over after a resume).

SB3's zip stores some of the algorithm's attributes (learning-rate schedule, spaces) with
cloudpickle: loading it unpickles, an SB3 limitation. Our own files are JSON and npz, and the
Follower (`ssrl.followers.policy`) loads only those: a policy is evaluated without unpickling
anything.

Hyper-parameters (`TrainConfig`): rl-baselines3-zoo's tuned RecurrentPPO recipe for
continuous control with hidden state (``PendulumNoVel-v1`` in ``ppo_lstm.yml``): observation
and reward normalisation (VecNormalize), n_steps 1024 per env, 10 epochs, lr 1e-3, GAE 0.95,
clip 0.2, no entropy bonus, gSDE resampled every 4 steps, ReLU, no orthogonal init, an LSTM of
64 units for actor and critic with one 64-unit layer each after it. Ours differ in n_envs (8),
batch size (256, the zoo's for ``MountainCarContinuousNoVel-v0``, its other continuous task
without velocities, chosen over SB3's default 128 for fewer gradient steps per update on
these CPUs; not measured side by side) and gamma (0.99
instead of the pendulum's 0.9: a trial is 160 decisions and the goal is reached at its end).

`evaluate` runs a saved policy as a Follower on Experiment 1's switching-block and mid-trial
trials only, on exactly the trials `ssrl exp1` gives every Follower with the same --seed,
--schedule, --trials-per-phase, --switch-every, --trials-per-k and --mid-trial-trials (a trial's
start pose is seeded by (seed, trial index), the blocks' goal sequences by (seed, k)); a frozen
policy learns nothing in the learning phases, so they are skipped, and their trial indices kept.
It writes ``trials.csv`` in exp1's columns and ``delay.json``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
import time
import zlib
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ssrl.config import check_task_kwargs
from ssrl.engine.experiment import trial_seed
from ssrl.engine.rollout import run_trial
from ssrl.experiments.exp1 import Exp1Config, make_env, plan_trials
from ssrl.followers.policy import PolicyFollower
from ssrl.leader import PDLeader
from ssrl.options import add_options, list_type, options_of, positive_int
from ssrl.provenance import add_commit, stamp
from ssrl.storage import atomic_savez, atomic_write_json, atomic_write_text, load_npz, read_json

CURVE_COLUMNS = (
    "env_steps",
    "episodes",
    "success_rate",
    "rollout_success",
    "mean_return",
    "wall_s",
)
SUCCESS_WINDOW = 100  # episodes in the learning curve's moving success rate
RUN_FORMAT_VERSION = 1


# -- the goal schedule ---------------------------------------------------------------------


def next_goal(rng: np.random.Generator, goals: Sequence[str], previous: str | None) -> str:
    """A uniformly drawn goal other than `previous` (the rule of `GoalSchedule.every`)."""
    choices = [g for g in goals if g != previous] or list(goals)
    return choices[int(rng.integers(len(choices)))]


def goal_every_k_wrapper():
    """The `GoalEveryK` class (built on first use: Gymnasium is an optional extra)."""
    import gymnasium as gym

    class GoalEveryK(gym.Wrapper):
        """The Leader's goal changes every `k` episodes to a new one, never the previous.

        Episodes are counted by `reset`; the goal is passed as ``options["goal"]``. The
        schedule's state (episodes, goal, generator) round-trips through `schedule_state` and
        `set_schedule_state`, as JSON, for resuming.
        """

        def __init__(self, env: gym.Env, k: int, seed: int | Sequence[int]) -> None:
            super().__init__(env)
            if isinstance(k, bool) or not isinstance(k, int) or k < 1:
                raise ValueError(f"k must be an integer >= 1, got {k!r}")
            self.k = k
            self.goals = tuple(env.unwrapped.goal_names)
            self.rng = np.random.default_rng(seed)
            self.episodes = 0
            self.goal: str | None = None

        def reset(self, *, seed=None, options=None):
            if self.episodes % self.k == 0:
                self.goal = next_goal(self.rng, self.goals, self.goal)
            self.episodes += 1
            return self.env.reset(seed=seed, options={**(options or {}), "goal": self.goal})

        def schedule_state(self) -> dict[str, Any]:
            return {
                "k": self.k,
                "episodes": self.episodes,
                "goal": self.goal,
                "rng": self.rng.bit_generator.state,
            }

        def set_schedule_state(self, state: Mapping[str, Any]) -> None:
            if state["k"] != self.k:
                raise ValueError(f"the saved schedule has k = {state['k']}, this one {self.k}")
            self.episodes = int(state["episodes"])
            self.goal = state["goal"]
            self.rng.bit_generator.state = state["rng"]

    return GoalEveryK


def make_follower_env(
    k: int,
    seed: int,
    index: int,
    time_limit: float = 16.0,
    task_kwargs: Mapping[str, Any] | None = None,
):
    """One training env: the Follower's seat, actions in [-1, 1], the goal every k episodes,
    under the task's conditions `task_kwargs` (none: the paper's task)."""
    import gymnasium as gym

    import ssrl.adapters.gymnasium_env  # noqa: F401  (registers the ids)

    env = gym.make(
        "ssrl/TruckFollower-v0",
        normalize_actions=True,
        time_limit=time_limit,
        **dict(task_kwargs or {}),
    )
    return goal_every_k_wrapper()(env, k, [seed, zlib.crc32(b"deeprl-goals"), index])


# -- the learning curve --------------------------------------------------------------------


def read_curve(path: str | os.PathLike) -> list[dict[str, float]]:
    """The rows of a curve.csv (numbers as floats); [] if there is none."""
    path = Path(path)
    if not path.exists():
        return []
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [{k: float(r[k]) for k in CURVE_COLUMNS} for r in rows]


def write_curve(path: str | os.PathLike, rows: Sequence[Mapping[str, float]]) -> None:
    """Writes the whole curve atomically (a crash leaves the previous one)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CURVE_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(
            {k: (int(r[k]) if k in ("env_steps", "episodes") else r[k]) for k in w.fieldnames}
        )
    atomic_write_text(path, buf.getvalue())


def curve_for_resume(rows: Sequence[Mapping[str, float]], env_steps: int) -> list[dict]:
    """The curve rows a resumed run keeps: those logged up to its checkpoint's env steps."""
    return [dict(r) for r in rows if r["env_steps"] <= env_steps]


def steps_to_success(
    env_steps: Sequence[float], success_rate: Sequence[float], target: float = 0.9
) -> int | None:
    """The first env-step count at which the success rate reaches `target`, else None."""
    for n, s in zip(env_steps, success_rate, strict=True):
        if s >= target:
            return int(n)
    return None


def followers_in(trials_csv: str | os.PathLike) -> set[str]:
    """The Followers an Exp1 trials.csv has rows for."""
    with open(trials_csv, newline="") as f:
        return {r["follower"] for r in csv.DictReader(f)}


def ssrl_steps_to_success(
    trials_csv: str | os.PathLike,
    follower: str = "ssrl",
    block: str | None = None,
    target: float = 0.9,
    window: int = SUCCESS_WINDOW,
) -> int | None:
    """Env steps a Follower of an Exp1 run took to reach `target` moving success.

    Reads exp1's trials.csv: the Follower's trials in order (only those of `block`, e.g.
    "k=10", if given), sums their ``steps`` column, and returns the sum up to and including the
    first trial at which the success rate over the last `window` trials (once `window` trials
    are in) reaches `target`; None if it never does. The same moving window as the deep-RL
    learning curve's.
    """
    with open(trials_csv, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["follower"] == follower]
    if block is not None:
        rows = [r for r in rows if r["block"] == block]
    rows.sort(key=lambda r: int(r["trial"]))
    recent: deque[int] = deque(maxlen=window)
    total = 0
    for r in rows:
        total += int(r["steps"])
        recent.append(int(r["success"]))
        if len(recent) == window and sum(recent) / window >= target:
            return total
    return None


# -- training ------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainConfig:
    """RecurrentPPO on the Follower's seat (module docstring: where the values come from)."""

    k: int = 10
    """A new Leader goal every k episodes, never the previous one, >= 1."""
    seed: int = 0
    """Seeds the envs' start poses and goal schedules and the policy's initial weights."""
    n_envs: int = 8
    """Environments stepped together, >= 1."""
    time_limit: float = 16.0
    """Seconds per episode, > 0, as an Exp1 trial (160 decisions)."""
    checkpoint_every: int = 50_000
    """Env steps between resumable checkpoints, >= 1."""
    vec_env: str = "dummy"
    """How the envs run: "dummy" (one process) or "subproc" (one process each)."""
    n_steps: int = 1024
    """Env steps per env between policy updates, >= 1."""
    batch_size: int = 256
    """Minibatch size of each gradient step, >= 1."""
    n_epochs: int = 10
    """Passes over each rollout per update, >= 1."""
    learning_rate: float = 1e-3
    """Adam's learning rate."""
    gamma: float = 0.99
    """Discount per decision, in [0, 1]: a trial is 160 decisions, the goal reached at its end."""
    gae_lambda: float = 0.95
    """GAE's lambda, in [0, 1]."""
    clip_range: float = 0.2
    """PPO's clip range of the probability ratio, > 0."""
    ent_coef: float = 0.0
    """Weight of the entropy bonus, >= 0."""
    use_sde: bool = True
    """State-dependent exploration noise (gSDE) instead of independent Gaussian noise."""
    sde_sample_freq: int = 4
    """Env steps between gSDE noise resamplings."""
    lstm_hidden_size: int = 64
    """Units of the LSTM of actor and critic each."""
    net_arch: tuple[int, ...] = (64,)
    """Units of each dense layer after the LSTM, for actor and critic each."""
    norm_obs: bool = True
    """Normalise observations with VecNormalize's running statistics."""
    norm_reward: bool = True
    """Normalise rewards with VecNormalize's running return statistics."""
    extra: dict = field(default_factory=dict)
    """More keyword arguments for RecurrentPPO, as given."""
    task_kwargs: dict = field(default_factory=dict)
    """The task's conditions (tasks.conditions: authority, an intermittent Leader, sensor
    noise, leader_delay) as a JSON object, as Experiment 1's; empty: the paper's task."""

    def __post_init__(self) -> None:
        for name in ("k", "n_envs", "checkpoint_every", "n_steps", "batch_size", "n_epochs"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"TrainConfig.{name} must be an integer >= 1, got {v!r}")
        if self.vec_env not in ("dummy", "subproc"):
            raise ValueError(
                f"TrainConfig.vec_env must be 'dummy' or 'subproc', got {self.vec_env!r}"
            )
        object.__setattr__(self, "task_kwargs", check_task_kwargs("TrainConfig", self.task_kwargs))


def policy_kwargs(config: TrainConfig) -> dict[str, Any]:
    import torch

    arch = list(config.net_arch)
    return {
        "ortho_init": False,
        "activation_fn": torch.nn.ReLU,
        "lstm_hidden_size": config.lstm_hidden_size,
        "enable_critic_lstm": True,
        "net_arch": {"pi": arch, "vf": arch},
    }


def action_scale() -> list[float]:
    # The adapter imports gymnasium, an optional extra: loaded only where a policy is used.
    from ssrl.adapters.gymnasium_env import STEER_DRIVE_HIGH

    return STEER_DRIVE_HIGH.tolist()


def policy_description(config: TrainConfig, observation_space, action_space) -> dict[str, Any]:
    """policy.json: what rebuilds the network without SB3's pickled zip."""
    return {
        "format_version": RUN_FORMAT_VERSION,
        "algorithm": "RecurrentPPO",
        "policy": "MlpLstmPolicy",
        "observation_low": observation_space.low.tolist(),
        "observation_high": observation_space.high.tolist(),
        "action_low": action_space.low.tolist(),
        "action_high": action_space.high.tolist(),
        "normalize_actions": True,
        # [-1, 1] -> the task's units (rad, rad/s): the adapter's STEER_DRIVE_HIGH
        "action_scale": action_scale(),
        "use_sde": config.use_sde,
        "lstm_hidden_size": config.lstm_hidden_size,
        "net_arch": list(config.net_arch),
        "activation": "relu",
        "ortho_init": False,
        "enable_critic_lstm": True,
        "norm_obs": config.norm_obs,
        "clip_obs": 10.0,
        "epsilon": 1e-8,
    }


def save_vecnormalize(path: Path, venv) -> None:
    """VecNormalize's running statistics as npz (its own save() pickles the whole wrapper)."""
    atomic_savez(
        path,
        {
            "obs_mean": venv.obs_rms.mean,
            "obs_var": venv.obs_rms.var,
            "obs_count": np.array(venv.obs_rms.count),
            "ret_mean": venv.ret_rms.mean,
            "ret_var": venv.ret_rms.var,
            "ret_count": np.array(venv.ret_rms.count),
            "returns": venv.returns,
            "clip_obs": np.array(venv.clip_obs),
            "clip_reward": np.array(venv.clip_reward),
            "epsilon": np.array(venv.epsilon),
        },
    )


def load_vecnormalize(path: Path, venv) -> None:
    d = load_npz(path)
    venv.obs_rms.mean, venv.obs_rms.var = d["obs_mean"], d["obs_var"]
    venv.obs_rms.count = float(d["obs_count"])
    venv.ret_rms.mean, venv.ret_rms.var = d["ret_mean"], d["ret_var"]
    venv.ret_rms.count = float(d["ret_count"])
    venv.returns = d["returns"]


def save_policy_npz(path: Path, policy) -> None:
    """The policy's state dict as float32 arrays (names kept), no pickle."""
    atomic_savez(path, {k: v.detach().cpu().numpy() for k, v in policy.state_dict().items()})


def latest_checkpoint(run_dir: str | os.PathLike) -> int | None:
    """Env steps of a run's latest checkpoint (state.json), or None."""
    p = Path(run_dir) / "state.json"
    return int(read_json(p)["env_steps"]) if p.exists() else None


def train(config: TrainConfig, total_steps: int, out: str | os.PathLike, log=print) -> int:
    """Trains (or resumes) up to `total_steps` env steps; returns the env steps reached."""
    import torch
    from sb3_contrib import RecurrentPPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import (
        DummyVecEnv,
        SubprocVecEnv,
        VecMonitor,
        VecNormalize,
    )

    torch.set_num_threads(1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "config.json"
    cfg_json = {"format_version": RUN_FORMAT_VERSION, **asdict(config)}
    cfg_json["net_arch"] = list(config.net_arch)
    if cfg_path.exists():
        saved = read_json(cfg_path)
        # A run from before the conditions were a training option trained the paper's task.
        if not config.task_kwargs:
            saved.setdefault("task_kwargs", {})
        if saved != json.loads(json.dumps(cfg_json)):
            raise ValueError(
                f"{cfg_path} was written by another training config: {saved}; use another --out"
            )
    else:
        atomic_write_json(cfg_path, cfg_json)

    fns = [
        (
            lambda i=i: make_follower_env(
                config.k, config.seed, i, config.time_limit, config.task_kwargs
            )
        )
        for i in range(config.n_envs)
    ]
    base = SubprocVecEnv(fns) if config.vec_env == "subproc" else DummyVecEnv(fns)
    base.seed(config.seed)
    # VecMonitor below VecNormalize: the curve's returns are the task's, not the normalised ones.
    venv = VecNormalize(
        VecMonitor(base),
        norm_obs=config.norm_obs,
        norm_reward=config.norm_reward,
        gamma=config.gamma,
    )
    start = latest_checkpoint(out)
    state: dict[str, Any] = {}
    if start is not None:
        state = read_json(out / "state.json")
        load_vecnormalize(out / f"vecnormalize_{start}.npz", venv)
        for i, s in enumerate(state["schedules"]):
            venv.env_method("set_schedule_state", s, indices=[i])
        model = RecurrentPPO.load(out / f"model_{start}.zip", env=venv, device="cpu")
        log(f"resumed from {start} env steps")
    else:
        model = RecurrentPPO(
            "MlpLstmPolicy",
            venv,
            n_steps=config.n_steps,
            batch_size=config.batch_size,
            n_epochs=config.n_epochs,
            learning_rate=config.learning_rate,
            gamma=config.gamma,
            gae_lambda=config.gae_lambda,
            clip_range=config.clip_range,
            ent_coef=config.ent_coef,
            use_sde=config.use_sde,
            sde_sample_freq=config.sde_sample_freq,
            policy_kwargs=policy_kwargs(config),
            seed=config.seed,
            device="cpu",
            verbose=0,
        )
        start = 0
    atomic_write_json(
        out / "policy.json", policy_description(config, base.observation_space, base.action_space)
    )
    curve = curve_for_resume(read_curve(out / "curve.csv"), start)
    recent: deque[int] = deque(state.get("recent", []), maxlen=SUCCESS_WINDOW)
    wall0 = float(state.get("wall_s", 0.0))
    t0 = time.monotonic()
    episodes = int(state.get("episodes", 0))
    # The code that trained it, each start and resume's commit once (a run folder from before
    # this was recorded starts its list at its next resume).
    commits = add_commit(state.get("commits"))

    def checkpoint(n: int) -> None:
        model.save(out / f"model_{n}.zip")
        save_vecnormalize(out / f"vecnormalize_{n}.npz", venv)
        save_policy_npz(out / f"policy_{n}.npz", model.policy)
        write_curve(out / "curve.csv", curve)
        atomic_write_json(
            out / "state.json",
            {
                "env_steps": n,
                "episodes": episodes,
                "wall_s": wall0 + time.monotonic() - t0,
                "recent": list(recent),
                "schedules": venv.env_method("schedule_state"),
                "commits": commits,
            },
        )
        log(f"checkpoint {n} env steps, {wall0 + time.monotonic() - t0:.0f} s")

    class Curve(BaseCallback):
        def _on_rollout_start(self) -> None:
            self.rollout = []
            self.returns = []

        def _on_step(self) -> bool:
            nonlocal episodes
            for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
                if done:
                    episodes += 1
                    ok = int(info["status"] == "goal_reached")
                    recent.append(ok)
                    self.rollout.append(ok)
                    if "episode" in info:
                        self.returns.append(info["episode"]["r"])
            return True

        def _on_rollout_end(self) -> None:
            n = self.model.num_timesteps
            curve.append(
                {
                    "env_steps": n,
                    "episodes": episodes,
                    "success_rate": float(np.mean(recent)) if recent else 0.0,
                    "rollout_success": float(np.mean(self.rollout)) if self.rollout else 0.0,
                    "mean_return": float(np.mean(self.returns)) if self.returns else math.nan,
                    "wall_s": round(wall0 + time.monotonic() - t0, 1),
                }
            )
            write_curve(out / "curve.csv", curve)
            last = curve[-2]["env_steps"] if len(curve) > 1 else start
            if n // config.checkpoint_every > last // config.checkpoint_every:
                checkpoint(n)

    remaining = total_steps - start
    if remaining > 0:
        model.learn(remaining, callback=Curve(), reset_num_timesteps=False)
        if latest_checkpoint(out) != model.num_timesteps:
            checkpoint(model.num_timesteps)
    venv.close()
    return int(model.num_timesteps)


# -- evaluation on Experiment 1's trials --------------------------------------------------

EVAL_COLUMNS = ("follower", "trial", "phase", "block", "leader_goal", "follower_goal")
EVAL_COLUMNS += ("situation", "n_situations", "success", "steps", "return", "status")
EVAL_COLUMNS += ("final_x", "final_y")


def by_goal(trials_csv: str | os.PathLike, block: str) -> dict[str, list[int]]:
    """[successes, trials] per Leader goal (at the trial's end) in one block of a trials.csv."""
    out: dict[str, list[int]] = {}
    with open(trials_csv, newline="") as f:
        for r in csv.DictReader(f):
            if r["block"] == block:
                entry = out.setdefault(r["leader_goal"], [0, 0])
                entry[0] += int(r["success"])
                entry[1] += 1
    return dict(sorted(out.items()))


def block_trials(exp1_config, blocks: Sequence[str] | None = None) -> list[tuple[int, Any]]:
    """(trial index, plan) of an Exp1 config's evaluation trials, in order: those of
    `blocks` ("k=1", "k=10", "mid", ...), or of every block but the learning phases where
    None. A block the config does not have is refused, naming it."""
    plans = plan_trials(exp1_config)
    known = [p.block for p in plans if p.block != "learn"]
    wanted = set(known)
    if blocks is not None:
        unknown = sorted(set(blocks) - wanted)
        if unknown:
            raise ValueError(f"blocks {unknown} are not in this config: {sorted(wanted)}")
        wanted = set(blocks)
    return [(trial, plan) for trial, plan in enumerate(plans) if plan.block in wanted]


def evaluate(
    policy: str | os.PathLike,
    exp1_config,
    out: str | os.PathLike,
    blocks: Sequence[str] | None = None,
    label: str = "rppo",
    log=print,
) -> dict[str, Any]:
    """Runs a saved policy on the evaluation trials of an Exp1 config; writes trials.csv
    (exp1's columns, follower = `label`) and summary.json; returns the summary.

    The trials are `plan_trials(exp1_config)`'s, with their own indices, so each one's start
    pose (`trial_seed(seed, trial)`) and the Leader's goals are those `ssrl exp1` gives every
    Follower; the learning-phase trials are skipped (a frozen policy learns nothing in them).
    `blocks` ("k=1", "k=10", "mid", ...) restricts to some blocks; None runs them all.
    """

    follower = PolicyFollower(policy)
    env = make_env(exp1_config)
    leader = PDLeader(env.task.goals, control_timestep=env.control_timestep())
    trials = block_trials(exp1_config, blocks)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    t0 = time.monotonic()
    for trial, plan in trials:
        env.task.random.seed(trial_seed(exp1_config.seed, trial))
        rec = run_trial(env, leader, follower, plan.goal, trial=trial, switch=plan.switch)
        rows.append(
            {
                "follower": label,
                "trial": trial,
                "phase": plan.phase,
                "block": plan.block,
                "leader_goal": rec.leader_goal,
                "follower_goal": "",
                "situation": -1,
                "n_situations": 1,
                "success": int(rec.success),
                "steps": rec.steps,
                "return": round(rec.team_return, 6),
                "status": rec.status,
                "final_x": float(rec.final_position[0]),
                "final_y": float(rec.final_position[1]),
            }
        )
        if len(rows) % 50 == 0:
            log(f"{label}: {len(rows)} trials, {time.monotonic() - t0:.0f} s")
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=EVAL_COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "trials.csv", buf.getvalue())
    summary = {
        "policy": str(policy),
        "env_steps": follower.env_steps,
        "label": label,
        "exp1_config": json.loads(json.dumps(asdict(exp1_config))),
        "blocks": {
            b: {
                "trials": sum(r["block"] == b for r in rows),
                "success_rate": float(np.mean([r["success"] for r in rows if r["block"] == b])),
                # [successes, trials] per Leader goal (at the trial's end)
                "by_goal": by_goal(out / "trials.csv", b),
            }
            for b in dict.fromkeys(r["block"] for r in rows)
        },
        "wall_s": round(time.monotonic() - t0, 1),
    }
    atomic_write_json(out / "summary.json", stamp(summary, out, paths=("policy",)))
    return summary


# -- the comparison table ------------------------------------------------------------------

TABLE_FOLLOWERS = ("ssrl", "ssrl-cusum", "RecurrentPPO", "single", "oracle")
DELAY_NA = (
    "n/a: the policy has no goal or situation variable to read a detection from (exp1's delay "
    "counts steps until the selected situation stands for the new goal)"
)


def _block(summary: Mapping[str, Any], follower: str, k: int) -> dict | None:
    for e in summary.get("switching", []):
        if e["follower"] == follower and e["k"] == k:
            return e
    return None


def summarize(
    exp1_runs: Sequence[str | os.PathLike],
    policy_evals: Mapping[int, str | os.PathLike],
    curves: Mapping[int, str | os.PathLike],
    target: float = 0.9,
    rppo_from: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The deep-RL comparison as JSON: per Follower, success at k = 1 and k = 10, the
    detection delay's median there, and env steps to `target` moving success.

    `exp1_runs`: Exp1 run folders (one per seed; their summary.json and trials.csv) for ssrl,
    ssrl-cusum, single, oracle; `policy_evals`: {k: `evaluate` output folder} of the policy
    trained at that k; `curves`: {k: training run folder} (curve.csv, state.json). Values
    from several seeds are listed per seed, in the order given. `rppo_from`: an earlier
    summary whose RecurrentPPO entry is taken as it is (with its provenance, under
    `rppo_provenance`) in place of `policy_evals` and `curves`, so that the Exp1 Followers'
    rows can be re-read from new runs of the same trials without the policy's folders.
    """
    if rppo_from is not None and (policy_evals or curves):
        raise ValueError(
            "rppo_from (--rppo-from) replaces policy_evals and curves (--eval, --curve): give "
            "one or the other"
        )
    out: dict[str, Any] = {"target": target, "window": SUCCESS_WINDOW, "followers": {}}
    runs = [Path(r) for r in exp1_runs]
    for name in TABLE_FOLLOWERS:
        if name == "RecurrentPPO":
            continue
        entry: dict[str, Any] = {"runs": [str(r) for r in runs]}
        for k in (1, 10):
            succ, delay = [], []
            for r in runs:
                b = _block(read_json(r / "summary.json"), name, k)
                succ.append(None if b is None else b["success_rate"])
                delay.append(None if b is None else b.get("detection_delay_median"))
            entry[f"success_k{k}"] = succ
            entry[f"delay_median_k{k}"] = delay
        # None: never reached; a follower absent from a run gets no entry for it.
        entry["env_steps_to_target"] = [
            ssrl_steps_to_success(r / "trials.csv", name, target=target)
            for r in runs
            if name in followers_in(r / "trials.csv")
        ]
        out["followers"][name] = entry
    if rppo_from is not None:
        if "RecurrentPPO" not in rppo_from.get("followers", {}):
            raise ValueError("rppo_from: the summary has no RecurrentPPO entry")
        out["followers"]["RecurrentPPO"] = dict(rppo_from["followers"]["RecurrentPPO"])
        out["rppo_provenance"] = rppo_from.get("provenance")
        return out
    rppo: dict[str, Any] = {"delay": DELAY_NA}
    for k, folder in policy_evals.items():
        s = read_json(Path(folder) / "summary.json")
        rppo[f"success_k{k}"] = [s["blocks"][f"k={k}"]["success_rate"]]
        rppo[f"trained_env_steps_k{k}"] = s["env_steps"]
        rppo[f"eval_k{k}"] = str(folder)
        rppo[f"policy_k{k}"] = s["policy"]
        rppo[f"by_goal_k{k}"] = by_goal(Path(folder) / "trials.csv", f"k={k}")
    for k, folder in curves.items():
        rows = read_curve(Path(folder) / "curve.csv")
        rppo[f"curve_k{k}"] = str(folder)
        rppo[f"curve_env_steps_k{k}"] = int(rows[-1]["env_steps"]) if rows else 0
        rppo[f"curve_wall_s_k{k}"] = rows[-1]["wall_s"] if rows else 0.0
        # env steps/s of each rollout-and-update after the first (which has no update yet)
        rates = [
            (b["env_steps"] - a["env_steps"]) / (b["wall_s"] - a["wall_s"])
            for a, b in zip(rows, rows[1:], strict=False)
            if b["wall_s"] > a["wall_s"]
        ]
        rppo[f"curve_rate_k{k}"] = (
            [min(rates), float(np.median(rates)), max(rates)] if rates else None
        )
        rppo[f"env_steps_to_target_k{k}"] = steps_to_success(
            [r["env_steps"] for r in rows], [r["success_rate"] for r in rows], target
        )
    rppo["env_steps_to_target"] = [rppo.get("env_steps_to_target_k10")]
    out["followers"]["RecurrentPPO"] = rppo
    return out


def _cell(values, fmt: str) -> str:
    vals = [v for v in (values or []) if v is not None]
    if not vals:
        return "—"
    return ", ".join(format(v, fmt) for v in vals)


def table(summary: Mapping[str, Any]) -> str:
    """The README's Markdown table from a `summarize` JSON."""
    lines = [
        "| follower | success k = 1 | success k = 10 | detection delay median, k = 1 / 10 "
        f"(steps) | env steps to {summary['target']} success |",
        "|---|---|---|---|---|",
    ]
    for name in TABLE_FOLLOWERS:
        f = summary["followers"].get(name, {})
        if name == "RecurrentPPO":
            delay = "n/a (no goal variable)"
            reached = f.get("env_steps_to_target_k10")
            got = f.get("curve_env_steps_k10", 0)
            steps = f"{reached:,}" if reached is not None else f"not in {got:,}"
        else:
            d1, d10 = (
                _cell(f.get("delay_median_k1"), ".0f"),
                _cell(f.get("delay_median_k10"), ".0f"),
            )
            delay = "—" if d1 == d10 == "—" else f"{d1} / {d10}"
            runs = f.get("env_steps_to_target")
            if not runs:
                steps = "—"
            else:
                steps = ", ".join("never" if v is None else f"{v:,}" for v in runs)
        lines.append(
            f"| {name} | {_cell(f.get('success_k1'), '.2f')} | "
            f"{_cell(f.get('success_k10'), '.2f')} | {delay} | {steps} |"
        )
    f = summary["followers"].get("RecurrentPPO", {})
    for k in (1, 10):
        if f"policy_k{k}" in f:
            lines.append(
                f"\nRecurrentPPO at k = {k}: the policy {f[f'policy_k{k}']} after "
                f"{f[f'trained_env_steps_k{k}']:,} env steps, on the trials in {f[f'eval_k{k}']}"
                + _by_goal(f.get(f"by_goal_k{k}"))
                + "."
            )
        if f"curve_k{k}" in f:
            lines.append(
                f"\nRecurrentPPO trained at k = {k}: {f[f'curve_env_steps_k{k}']:,} env steps in "
                f"{f[f'curve_wall_s_k{k}'] / 3600:.2f} h ({f[f'curve_k{k}']})"
                + _rate(f.get(f"curve_rate_k{k}"))
                + "."
            )
    return "\n".join(lines)


def exp1_curve(
    trials_csv: str | os.PathLike, follower: str, window: int = SUCCESS_WINDOW
) -> tuple[np.ndarray, np.ndarray]:
    """An Exp1 Follower's learning curve in the deep-RL curve's terms: cumulative env steps
    after each trial, and the success over the last `window` trials (from the window-th on)."""
    with open(trials_csv, newline="") as f:
        rows = sorted(
            (r for r in csv.DictReader(f) if r["follower"] == follower),
            key=lambda r: int(r["trial"]),
        )
    steps = np.cumsum([int(r["steps"]) for r in rows])
    succ = np.array([int(r["success"]) for r in rows], dtype=np.float64)
    if len(succ) < window:
        return np.zeros(0), np.zeros(0)
    moving = np.convolve(succ, np.ones(window) / window, mode="valid")
    return steps[window - 1 :], moving


def _rate(rate: Sequence[float] | None) -> str:
    if not rate:
        return ""
    lo, mid, hi = rate
    return (
        f"; {lo:.0f}-{hi:.0f} env steps/s per rollout and update (median {mid:.0f}; wall "
        f"time, pauses included), so 10^6 steps take about {1e6 / mid / 3600:.1f} h"
    )


def _by_goal(by_goal: Mapping[str, Sequence[int]] | None) -> str:
    if not by_goal:
        return ""
    return (
        " (successes per Leader goal: "
        + ", ".join(f"{g} {s}/{n}" for g, (s, n) in by_goal.items())
        + ")"
    )


def draw_curves(
    runs: Mapping[str, str | os.PathLike],
    out: str | os.PathLike,
    exp1_runs: Mapping[str, tuple[str | os.PathLike, str]] | None = None,
) -> None:
    """The learning curves (env steps vs moving success) of training runs, as a PNG;
    `exp1_runs` {label: (Exp1 trials.csv, follower)} adds Exp1 Followers' curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    for label, folder in runs.items():
        rows = read_curve(Path(folder) / "curve.csv")
        ax.plot([r["env_steps"] for r in rows], [r["success_rate"] for r in rows], label=label)
    for label, (trials_csv, follower) in (exp1_runs or {}).items():
        x, y = exp1_curve(trials_csv, follower)
        ax.plot(x, y, label=label, lw=0.9)
    ax.axhline(0.9, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("environment steps")
    ax.set_ylabel(f"success (last {SUCCESS_WINDOW} episodes)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("Follower learning curves")
    ax.legend()
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)


# -- command line --------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:

    p = argparse.ArgumentParser(prog="ssrl deeprl", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    t = sub.add_parser(
        "train",
        help="train (or resume) RecurrentPPO on the Follower's seat",
        description="Trains RecurrentPPO on the Follower's seat with the Leader's goal changing "
        "every --k episodes; a folder with a checkpoint is resumed.",
    )
    t.add_argument("--steps", type=positive_int, required=True, help="total env steps to reach")
    t.add_argument("--out", required=True, help="run folder (resumed if it holds a checkpoint)")
    fields = ("k", "seed", "n_envs", "vec_env", "checkpoint_every", "task_kwargs")
    add_options(t, TrainConfig, fields, choices={"vec_env": ("dummy", "subproc")})
    e = sub.add_parser(
        "evaluate",
        help="a saved policy on Experiment 1's evaluation trials",
        description="Runs a saved policy as a Follower on the switching-block and mid-trial "
        "trials `ssrl exp1` gives every Follower with the same options.",
    )
    e.add_argument("--policy", required=True, help="training run folder or policy_<N>.npz")
    e.add_argument("--out", required=True, help="folder for trials.csv and delay.json")
    e.add_argument("--label", default="rppo", help="the Follower's name in trials.csv (rppo)")
    e.add_argument(
        "--blocks",
        type=list_type(str),
        help="e.g. k=1,k=10 (default: every block)",
    )
    fields = ("seed", "schedule", "trials_per_phase", "switch_every", "trials_per_k")
    add_options(e, Exp1Config, (*fields, "mid_trial_trials", "task_kwargs"))
    text = "the comparison JSON from Exp1 runs and policy evals"
    s = sub.add_parser("summarize", help=text, description=text)
    s.add_argument("--exp1", nargs="*", default=[], help="Exp1 run folders (one per seed)")
    s.add_argument("--eval", nargs="*", default=[], help="k=FOLDER of `evaluate` outputs")
    s.add_argument("--curve", nargs="*", default=[], help="k=FOLDER of training runs")
    s.add_argument(
        "--rppo-from",
        metavar="SUMMARY",
        help="take RecurrentPPO's entry from this earlier summarize JSON instead of --eval and "
        "--curve (its provenance is kept beside it)",
    )
    s.add_argument("--out", required=True, help="e.g. docs/results/deeprl.json")
    text = "print the README's comparison table"
    t = sub.add_parser("table", help=text, description=text)
    t.add_argument(
        "--summary",
        default="docs/results/deeprl.json",
        help="the summarize output (default docs/results/deeprl.json)",
    )
    f = sub.add_parser("figure", help="draw the learning curves", description="draw the curves")
    f.add_argument("--run", nargs="+", required=True, help="LABEL=FOLDER of training runs")
    f.add_argument(
        "--out",
        default="docs/figures/deeprl_curve.png",
        help="the PNG (default docs/figures/deeprl_curve.png)",
    )
    f.add_argument(
        "--exp1",
        nargs="*",
        default=[],
        help="LABEL=FOLLOWER@RUN: an Exp1 Follower's curve over its own schedule, e.g. "
        "'ssrl (Exp1 schedule)=ssrl@runs/exp1-s0'",
    )
    return p


def _pairs(items: Sequence[str], what: str) -> dict[str, str]:
    out = {}
    for item in items:
        key, sep, value = item.rpartition("=")  # the label may hold "=" ("k=10=runs/x")
        if not sep or not key or not value:
            raise SystemExit(f"{what}: expected KEY=FOLDER, got {item!r}")
        out[key] = value
    return out


def _ints(pairs: Mapping[str, str], what: str) -> dict[int, str]:
    try:
        return {int(k): v for k, v in pairs.items()}
    except ValueError:
        raise SystemExit(f"{what}: k must be an integer, got {sorted(pairs)}") from None


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "train":
        (options,) = options_of(args)
        config = options.build(args)
        n = train(config, args.steps, args.out, log=lambda m: print(m, flush=True))
        print(f"trained to {n} env steps in {args.out}")
    elif args.command == "evaluate":
        (options,) = options_of(args)
        config = options.build(args, followers=("ssrl",))
        summary = evaluate(args.policy, config, args.out, args.blocks, args.label)
        print(json.dumps(summary["blocks"], indent=1))
    elif args.command == "summarize":
        summary = summarize(
            args.exp1,
            _ints(_pairs(args.eval, "--eval"), "--eval"),
            _ints(_pairs(args.curve, "--curve"), "--curve"),
            rppo_from=read_json(args.rppo_from) if args.rppo_from else None,
        )
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(args.out, stamp(summary, Path(args.out).parent))
        print(table(summary))
    elif args.command == "table":
        print(table(read_json(args.summary)))
    elif args.command == "figure":
        exp1 = {}
        for label, spec in _pairs(args.exp1, "--exp1").items():
            follower, sep, run = spec.partition("@")
            if not sep:
                raise SystemExit(f"--exp1: expected LABEL=FOLLOWER@RUN, got {spec!r}")
            exp1[label] = (Path(run) / "trials.csv", follower)
        draw_curves(_pairs(args.run, "--run"), args.out, exp1)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
