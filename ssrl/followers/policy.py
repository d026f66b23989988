"""A trained deep-RL policy as a Follower: RecurrentPPO from `ssrl.studies.deeprl`.

    SSRL_POLICY=runs/rppo-k10 ssrl exp1 --followers ssrl,ssrl.followers.policy:make ...

The factory `make(goals, config, seed)` reads the policy to load from the environment variable
``SSRL_POLICY`` (the runner gives a factory only the goals, the `FollowerConfig` and a seed,
and FollowerConfig holds the learners' parameters, so the path travels beside them; the
experiments' worker processes inherit it). ``SSRL_POLICY`` is a training run folder (its latest
checkpoint, from ``state.json``) or one ``policy_<N>.npz`` in it. Only our own files are read:
``policy.json`` (the network's shape), ``policy_<N>.npz`` (its weights) and
``vecnormalize_<N>.npz`` (the observation statistics), all without pickle; SB3's zip is not
needed.

What the policy sees is exactly what the Gymnasium env gave it in training: the sensor vector
``[x, y, cos h, sin h, yaw_rate]`` as float32 (`sensor_vector`), normalised with the frozen
VecNormalize statistics. The runner gives the heading as an angle, so cos and sin are computed
from it; in float64 they differ from the task's by an ulp or two at most, which float32 rounding
removes (tests/test_deeprl.py checks equality, bit for bit, against the env). The LSTM's state
is carried from step to step within a trial and reset when a trial begins, as RecurrentPPO
resets it at every episode start in training. Actions are the deterministic ones (the
Gaussian's mean), clipped to [-1, 1] as SB3's predict() does, then scaled to the task's units.

The policy learns nothing during an experiment: it is frozen. PyTorch and sb3-contrib are
imported when a policy is loaded, never on ``import ssrl.followers``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ssrl.config import ConfigError, FollowerConfig
from ssrl.followers.base import FollowerObservation, TrialOutcome

POLICY_ENV = "SSRL_POLICY"


def sensor_vector(obs: FollowerObservation) -> np.ndarray:
    """The Gymnasium env's observation for this reading, float32 like the env's."""
    return np.array(
        [
            obs.position[0],
            obs.position[1],
            math.cos(obs.heading),
            math.sin(obs.heading),
            obs.yaw_rate,
        ],
        dtype=np.float32,
    )


def resolve_policy(path: str | os.PathLike) -> tuple[Path, int]:
    """(run folder, env steps of the checkpoint) for a run folder or a policy_<N>.npz."""
    p = Path(path)
    if p.is_file():
        stem = p.name.removesuffix(".npz")
        if not (p.name.endswith(".npz") and stem.startswith("policy_") and stem[7:].isdigit()):
            raise ConfigError(f"{POLICY_ENV}={path!r}: expected a policy_<N>.npz or a run folder")
        return p.parent, int(stem[7:])
    if not p.is_dir():
        raise ConfigError(f"{POLICY_ENV}={path!r}: no such run folder or policy file")
    state = p / "state.json"
    if not state.exists():
        raise ConfigError(f"{POLICY_ENV}={path!r}: {state} is missing (no checkpoint yet)")
    return p, int(json.loads(state.read_text())["env_steps"])


class PolicyFollower:
    """A frozen recurrent policy behind the Follower protocol."""

    listens = False

    def __init__(self, run_dir: str | os.PathLike, env_steps: int | None = None) -> None:
        if env_steps is None:
            run_dir, env_steps = resolve_policy(run_dir)
        run_dir = Path(run_dir)
        self.run_dir, self.env_steps = run_dir, int(env_steps)
        self.name = f"rppo@{self.env_steps}"
        desc = json.loads((run_dir / "policy.json").read_text())
        if desc.get("algorithm") != "RecurrentPPO":
            raise ConfigError(f"{run_dir}/policy.json: not a RecurrentPPO policy: {desc!r}"[:300])
        self.action_scale = np.asarray(desc["action_scale"], dtype=np.float64)
        norm = np.load(run_dir / f"vecnormalize_{self.env_steps}.npz", allow_pickle=False)
        self.norm_obs = bool(desc["norm_obs"])
        self.obs_mean, self.obs_var = norm["obs_mean"], norm["obs_var"]
        self.clip_obs, self.epsilon = float(norm["clip_obs"]), float(norm["epsilon"])
        self.policy = build_policy(desc, run_dir / f"policy_{self.env_steps}.npz")
        self.state: tuple[np.ndarray, ...] | None = None
        self.episode_start = True
        self.last_obs: np.ndarray | None = None  # what the policy saw last (normalised)

    def normalize(self, raw: np.ndarray) -> np.ndarray:
        """VecNormalize's observation transform with the frozen statistics."""
        if not self.norm_obs:
            return raw
        return np.clip(
            (raw - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon),
            -self.clip_obs,
            self.clip_obs,
        )

    def begin_trial(self, trial: int) -> None:
        self.state, self.episode_start = None, True

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        x = self.normalize(sensor_vector(obs))
        self.last_obs = x
        action, self.state = self.policy.predict(
            x[None, :],
            state=self.state,
            episode_start=np.array([self.episode_start]),
            deterministic=True,
        )
        self.episode_start = False
        theta, omega = np.asarray(action, dtype=np.float64).reshape(-1) * self.action_scale
        return float(theta), float(omega)

    def end_trial(self, obs: FollowerObservation, outcome: TrialOutcome) -> None:
        self.state, self.episode_start = None, True

    def state_dict(self) -> dict[str, np.ndarray]:
        """What an exp1 checkpoint keeps: which policy this is. The policy is frozen and its
        LSTM state ends with each trial, so nothing else carries from one trial to the next."""
        return {"env_steps": np.array(self.env_steps), "run_dir": np.array(str(self.run_dir))}

    def load_state_dict(self, state: Mapping[str, np.ndarray]) -> None:
        saved = (int(state["env_steps"]), str(state["run_dir"]))
        if saved != (self.env_steps, str(self.run_dir)):
            raise ValueError(
                f"the checkpoint was written with the policy {saved[1]} at {saved[0]} env "
                f"steps, not {self.run_dir} at {self.env_steps} (check {POLICY_ENV})"
            )

    def info(self) -> dict[str, float | int | str]:
        # No goal belief to report: the policy's goal, if any, is implicit in its LSTM state.
        return {"env_steps": self.env_steps}


def build_policy(desc: Mapping[str, Any], weights: Path):
    """sb3-contrib's RecurrentActorCriticPolicy from policy.json, weights from an npz."""
    import torch
    from gymnasium import spaces
    from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy

    torch.set_num_threads(1)
    f32 = np.float32
    obs_space = spaces.Box(
        np.array(desc["observation_low"], f32), np.array(desc["observation_high"], f32)
    )
    act_space = spaces.Box(np.array(desc["action_low"], f32), np.array(desc["action_high"], f32))
    activations = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh}
    arch = list(desc["net_arch"])
    policy = RecurrentActorCriticPolicy(
        obs_space,
        act_space,
        lambda _: 0.0,
        net_arch={"pi": arch, "vf": arch},
        activation_fn=activations[desc["activation"]],
        ortho_init=bool(desc["ortho_init"]),
        use_sde=bool(desc["use_sde"]),
        lstm_hidden_size=int(desc["lstm_hidden_size"]),
        enable_critic_lstm=bool(desc["enable_critic_lstm"]),
    )
    with np.load(weights, allow_pickle=False) as z:
        state = {k: torch.from_numpy(np.array(z[k])) for k in z.files}
    policy.load_state_dict(state)
    policy.set_training_mode(False)
    return policy


def make(
    goals: Mapping[str, Sequence[float]],
    config: FollowerConfig,
    seed: np.random.SeedSequence,
) -> PolicyFollower:
    """The factory for ``ssrl exp1 --followers ssrl.followers.policy:make``: loads the policy
    named by ``SSRL_POLICY``. goals, config and seed are unused: the policy is frozen and its
    actions deterministic."""
    path = os.environ.get(POLICY_ENV)
    if not path:
        raise ConfigError(
            f"ssrl.followers.policy:make needs {POLICY_ENV}=<training run folder or "
            "policy_<N>.npz> in the environment"
        )
    return PolicyFollower(path)
