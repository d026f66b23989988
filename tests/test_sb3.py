"""Stable-Baselines3 as a client of the Gymnasium envs (``pip install 'ssrl[sb3]'``; ``-m sb3``).

All in the default headless set-up, nothing set by hand: no MUJOCO_GL, no display.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

pytestmark = pytest.mark.sb3

sb3 = pytest.importorskip("stable_baselines3", reason="needs ssrl[sb3]")
gym = pytest.importorskip("gymnasium", reason="needs ssrl[sb3]")

import ssrl.adapters.gymnasium_env as g  # noqa: E402

# The issue's script, unchanged but for the closing report: it segfaulted in torch.optim.Adam
# when `import ssrl` had set MUJOCO_GL=egl and PyTorch's triton met Mesa's LLVM.
_ISSUE_SCRIPT = textwrap.dedent(
    """
    import gymnasium as gym
    from stable_baselines3 import PPO
    import ssrl.adapters.gymnasium_env
    env = gym.make("ssrl/TruckFollower-v0")
    model = PPO("MlpPolicy", env)
    model.learn(total_timesteps=2048)
    names = {line.split()[-1].rsplit("/", 1)[-1] for line in open("/proc/self/maps")
             if "/" in line}
    gl = sorted(n for n in names if n.startswith(("libEGL", "libLLVM", "libOSMesa", "libGL")))
    print("TRAINED", model.num_timesteps, "GL", gl)
    """
)


def test_the_issue_script_trains_in_a_fresh_headless_process(tmp_path):
    drop = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    proc = subprocess.run(
        [sys.executable, "-c", _ISSUE_SCRIPT],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, (
        f"exit {proc.returncode}\n{proc.stdout[-2000:]}{proc.stderr[-4000:]}"
    )
    assert "TRAINED 2048 GL []" in proc.stdout, proc.stdout


@pytest.mark.parametrize("env_id", [g.FOLLOWER_ENV_ID, g.JOINT_ENV_ID])
@pytest.mark.parametrize("normalize", [False, True])
def test_sb3_check_env(env_id, normalize):
    """SB3's own checker passes; its one remark without normalize_actions is that actions are
    not in [-1, 1] (the task's units, on purpose); with it, no remark at all."""
    from stable_baselines3.common.env_checker import check_env

    env = gym.make(env_id, normalize_actions=normalize).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, warn=True)
    remarks = [str(w.message) for w in caught]
    if normalize:
        assert remarks == []
    else:
        assert len(remarks) == 1 and "symmetric and normalized Box action space" in remarks[0]


def _acts_in_its_space(model, env) -> None:
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action.astype(np.float32))


def test_ppo_trains_and_evaluates_on_the_follower_seat():
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    env = gym.make(g.FOLLOWER_ENV_ID, normalize_actions=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = PPO("MlpPolicy", env, n_steps=512, batch_size=128, seed=0, device="cpu")
        model.learn(total_timesteps=2048)
    assert not [w for w in caught if "float64" in str(w.message)]
    assert model.num_timesteps == 2048
    assert all(np.isfinite(p.detach().numpy()).all() for p in model.policy.parameters())
    _acts_in_its_space(model, env)
    rewards, lengths = evaluate_policy(
        model, Monitor(env), n_eval_episodes=2, deterministic=True, return_episode_rewards=True
    )
    assert len(rewards) == len(lengths) == 2
    assert all(math.isfinite(r) for r in rewards)
    assert all(0 < n <= 160 for n in lengths)  # 160 decisions in the 16 s time limit


def test_recurrent_ppo_trains_and_evaluates_on_the_follower_seat():
    sb3_contrib = pytest.importorskip("sb3_contrib", reason="needs ssrl[sb3]")
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    env = gym.make(g.FOLLOWER_ENV_ID, normalize_actions=True)
    model = sb3_contrib.RecurrentPPO(
        "MlpLstmPolicy", env, n_steps=128, batch_size=64, n_epochs=2, seed=0, device="cpu"
    )
    model.learn(total_timesteps=256)
    assert model.num_timesteps == 256
    obs, _ = env.reset(seed=2)
    state, start = None, np.ones((1,), dtype=bool)
    action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
    assert action.shape == (2,) and state is not None  # the LSTM's (h, c) carried over steps
    mean, std = evaluate_policy(model, Monitor(env), n_eval_episodes=1, deterministic=True)
    assert math.isfinite(mean) and std == 0.0
