"""The deep-RL Follower (`ssrl.studies.deeprl`, `ssrl.followers.policy`).

Without PyTorch: the goal schedule, the learning curve's CSV and resume rule, the steps-to-0.9
counts and the table, and that importing the Followers loads no torch. With it (``-m sb3``): a
tiny RecurrentPPO trains, resumes, loads as a Follower that sees what the env gave it bit for
bit, and runs through ``ssrl exp1`` on the trials `deeprl evaluate` runs.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ssrl.studies import deeprl

ROOT = Path(__file__).resolve().parents[1]


def test_importing_the_followers_loads_no_torch_and_no_physics():
    code = (
        "import sys, ssrl.followers, ssrl.followers.policy, ssrl.followers.registry\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('torch', 'stable_baselines3', 'sb3_contrib', 'mujoco', 'dm_control'))\n"
        "print('LOADED', bad)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "LOADED []" in proc.stdout, proc.stdout


def test_the_deeprl_module_imports_without_torch():
    code = (
        "import sys, ssrl.studies.deeprl\n"
        "print('LOADED', sorted(m for m in sys.modules if m.split('.')[0] == 'torch'))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert "LOADED []" in proc.stdout, proc.stdout + proc.stderr[-3000:]


@pytest.mark.parametrize("k", [1, 3])
def test_the_schedule_changes_goal_every_k_episodes_and_never_repeats(k):
    pytest.importorskip("gymnasium")
    env = deeprl.make_follower_env(k, seed=5, index=2)
    goals = []
    for _ in range(30):
        _, info = env.reset()
        goals.append(info["leader_goal"])
    for i in range(1, 30):
        if i % k == 0:
            assert goals[i] != goals[i - 1], (i, goals)
        else:
            assert goals[i] == goals[i - 1], (i, goals)
    assert set(goals) == set(env.unwrapped.goal_names)  # every goal comes up
    # The schedule's state round-trips (as JSON): a resumed env continues the same sequence.
    state = json.loads(json.dumps(env.schedule_state()))
    ahead = [env.reset()[1]["leader_goal"] for _ in range(10)]
    other = deeprl.make_follower_env(k, seed=99, index=0)
    other.set_schedule_state(state)
    assert [other.reset()[1]["leader_goal"] for _ in range(10)] == ahead
    # Seeded: the same (seed, index) gives the same sequence, another index another one.
    again = deeprl.make_follower_env(k, seed=5, index=2)
    assert [again.reset()[1]["leader_goal"] for _ in range(30)] == goals
    env.close(), other.close(), again.close()


def test_the_schedule_refuses_a_bad_k():
    pytest.importorskip("gymnasium")
    with pytest.raises(ValueError, match="k must be an integer >= 1, got 0"):
        deeprl.make_follower_env(0, seed=0, index=0)


def test_the_training_env_runs_under_the_conditions_it_is_given():
    pytest.importorskip("gymnasium")
    from ssrl.config import ConfigError

    env = deeprl.make_follower_env(1, seed=0, index=0, task_kwargs={"release_after": 0.5})
    env.reset(seed=0)
    task = env.unwrapped.dm_env.task
    assert task.conditions.release_after == 0.5
    held = []
    for _ in range(10):
        env.step(env.action_space.sample() * 0.0)
        held.append(task.leader_holds)
    assert held[:5] == [True] * 5 and held[5:] == [False] * 5  # lets go after 0.5 s
    env.close()
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['release_aftr'\]"):
        deeprl.TrainConfig(task_kwargs={"release_aftr": 2.0})


def _row(n, s):
    return {
        "env_steps": n,
        "episodes": n // 160,
        "success_rate": s,
        "rollout_success": s,
        "mean_return": -1.5,
        "wall_s": n / 100,
    }


def test_the_learning_curve_round_trips_and_a_resume_drops_rows_past_its_checkpoint(tmp_path):
    path = tmp_path / "curve.csv"
    assert deeprl.read_curve(path) == []
    rows = [_row(n, s) for n, s in [(2048, 0.0), (4096, 0.25), (6144, 0.5), (8192, 0.75)]]
    deeprl.write_curve(path, rows)
    back = deeprl.read_curve(path)
    assert back == [{k: float(v) for k, v in r.items()} for r in rows]
    # A run killed after logging 8192 but checkpointed at 4096 resumes from 4096: the rows
    # logged after the checkpoint are dropped, to be logged again by the resumed run.
    kept = deeprl.curve_for_resume(back, 4096)
    assert [r["env_steps"] for r in kept] == [2048, 4096]
    deeprl.write_curve(path, kept + [_row(6144, 0.6)])
    assert [r["success_rate"] for r in deeprl.read_curve(path)] == [0.0, 0.25, 0.6]


def test_steps_to_success_is_the_first_crossing():
    assert deeprl.steps_to_success([10, 20, 30, 40], [0.1, 0.89, 0.9, 0.95]) == 30
    assert deeprl.steps_to_success([10, 20], [0.1, 0.5]) is None
    assert deeprl.steps_to_success([10, 20], [0.1, 0.95], target=0.99) is None


def _trials_csv(path, follower_success, steps=100):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["follower", "trial", "block", "success", "steps"])
        w.writeheader()
        for name, succ in follower_success.items():
            for i, s in enumerate(succ):
                block = "learn" if i < len(succ) // 2 else "k=10"
                w.writerow(
                    {"follower": name, "trial": i, "block": block, "success": s, "steps": steps}
                )


def test_ssrl_steps_to_success_sums_steps_until_the_moving_rate_reaches_the_target(tmp_path):
    p = tmp_path / "trials.csv"
    # 20 failures, then successes: a window of 10 reaches 0.9 at the 9th success (trial 28).
    _trials_csv(p, {"ssrl": [0] * 20 + [1] * 20, "single": [0] * 40}, steps=100)
    assert deeprl.ssrl_steps_to_success(p, "ssrl", window=10) == 29 * 100
    assert deeprl.ssrl_steps_to_success(p, "single", window=10) is None
    # Within one block only: the k=10 block is trials 20-39, all successes: 0.9 at its 10th.
    assert deeprl.ssrl_steps_to_success(p, "ssrl", block="k=10", window=10) == 10 * 100
    # Fewer trials than the window never count as reaching it.
    assert deeprl.ssrl_steps_to_success(p, "ssrl", block="k=10", window=50) is None


def test_the_table_leaves_missing_cells_empty_and_prints_what_is_there(tmp_path):
    summary = deeprl.summarize([], {}, {})
    text = deeprl.table(summary)
    lines = text.splitlines()
    assert len(lines) == 2 + len(deeprl.TABLE_FOLLOWERS)
    assert lines[2].startswith("| ssrl | — | — | — | — |")
    assert "| RecurrentPPO | — | — | n/a (no goal variable) | not in 0 |" in text
    run = tmp_path / "rppo"
    run.mkdir()
    deeprl.write_curve(run / "curve.csv", [_row(4096, 0.5), _row(8192, 0.92)])
    text = deeprl.table(deeprl.summarize([], {}, {10: run}))
    assert "| RecurrentPPO | — | — | n/a (no goal variable) | 8,192 |" in text


def test_summarize_reads_exp1_runs_and_the_policy_evaluations(tmp_path):
    exp1 = tmp_path / "exp1"
    exp1.mkdir()
    switching = [
        {"follower": "ssrl", "k": 1, "success_rate": 0.4, "detection_delay_median": 96.0},
        {"follower": "ssrl", "k": 10, "success_rate": 0.91, "detection_delay_median": 87.0},
        {"follower": "oracle", "k": 10, "success_rate": 1.0, "detection_delay_median": None},
    ]
    (exp1 / "summary.json").write_text(json.dumps({"switching": switching}))
    _trials_csv(exp1 / "trials.csv", {"ssrl": [0] * 20 + [1] * 200, "oracle": [0] * 200})
    ev = tmp_path / "ev"
    ev.mkdir()
    with open(ev / "trials.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["block", "leader_goal", "success"])
        w.writeheader()
        w.writerows(
            {"block": "k=1", "leader_goal": g, "success": s}
            for g, s in [("up", 1), ("up", 0), ("right", 0), ("up", 1)]
        )
    (ev / "summary.json").write_text(
        json.dumps(
            {
                "policy": "runs/p",
                "env_steps": 8192,
                "blocks": {
                    "k=1": {"trials": 150, "success_rate": 0.2},
                    "k=10": {"trials": 150, "success_rate": 0.3},
                },
            }
        )
    )
    run = tmp_path / "rppo"
    run.mkdir()
    deeprl.write_curve(run / "curve.csv", [_row(4096, 0.5), _row(8192, 0.6)])
    summary = deeprl.summarize([exp1], {1: ev, 10: ev}, {10: run})
    text = deeprl.table(json.loads(json.dumps(summary)))  # as read back from the JSON file
    # ssrl reaches 0.9 over the last 100 trials at trial 109 (90 successes): 110 trials.
    assert "| ssrl | 0.40 | 0.91 | 96 / 87 | 11,000 |" in text
    assert "| oracle | — | 1.00 | — | never |" in text  # no recognizer: no delay
    assert "| ssrl-cusum | — | — | — | — |" in text  # not in the run
    assert "| RecurrentPPO | 0.20 | 0.30 | n/a (no goal variable) | not in 8,192 |" in text
    assert "RecurrentPPO at k = 1: the policy runs/p after 8,192 env steps" in text
    assert "(successes per Leader goal: right 0/1, up 2/3)." in text
    assert f"RecurrentPPO trained at k = 10: 8,192 env steps in 0.02 h ({run}); 100-100 env" in text
    assert "(median 100; wall time, pauses included), so 10^6 steps take about 2.8 h." in text


def test_summarize_can_take_recurrentppo_from_an_earlier_summary(tmp_path):
    """Re-reading the Exp1 Followers from new runs keeps the policy's entry as it was."""
    exp1 = tmp_path / "exp1"
    exp1.mkdir()
    switching = [{"follower": "ssrl", "k": 1, "success_rate": 0.4, "detection_delay_median": 9.0}]
    (exp1 / "summary.json").write_text(json.dumps({"switching": switching}))
    _trials_csv(exp1 / "trials.csv", {"ssrl": [1] * 200})
    run = tmp_path / "rppo"
    run.mkdir()
    deeprl.write_curve(run / "curve.csv", [_row(4096, 0.5), _row(8192, 0.92)])
    earlier = deeprl.summarize([], {}, {10: run})
    earlier["provenance"] = {"commit": None, "legacy": "made then"}
    again = deeprl.summarize([exp1], {}, {}, rppo_from=json.loads(json.dumps(earlier)))
    assert again["followers"]["RecurrentPPO"] == earlier["followers"]["RecurrentPPO"]
    assert again["rppo_provenance"] == {"commit": None, "legacy": "made then"}
    assert "| ssrl | 0.40 | — | 9 / — |" in deeprl.table(again)
    with pytest.raises(ValueError, match="one or the other"):
        deeprl.summarize([exp1], {}, {10: run}, rppo_from=earlier)
    with pytest.raises(ValueError, match="no RecurrentPPO entry"):
        deeprl.summarize([exp1], {}, {}, rppo_from={"followers": {}})
    out = tmp_path / "deeprl.json"
    src = tmp_path / "earlier.json"
    src.write_text(json.dumps(earlier))
    argv = ["summarize", "--exp1", str(exp1), "--rppo-from", str(src), "--out", str(out)]
    assert deeprl.main(argv) == 0
    assert json.loads(out.read_text())["followers"]["RecurrentPPO"]["env_steps_to_target"] == [8192]


def test_the_figure_is_drawn_from_the_curves(tmp_path):
    run = tmp_path / "rppo"
    run.mkdir()
    deeprl.write_curve(run / "curve.csv", [_row(4096, 0.1), _row(8192, 0.4)])
    out = tmp_path / "fig" / "curve.png"
    assert deeprl.main(["figure", "--run", f"k=10={run}", "--out", str(out)]) == 0
    assert out.read_bytes().startswith(b"\x89PNG")
    exp1 = tmp_path / "exp1"
    exp1.mkdir()
    _trials_csv(exp1 / "trials.csv", {"ssrl": [0] * 20 + [1] * 200}, steps=100)
    x, y = deeprl.exp1_curve(exp1 / "trials.csv", "ssrl")
    assert len(x) == len(y) == 220 - 99 and x[0] == 100 * 100 and y[0] == 0.8
    args = ["figure", "--run", f"k=10={run}", "--exp1", f"ssrl=ssrl@{exp1}", "--out", str(out)]
    assert deeprl.main(args) == 0
    with pytest.raises(SystemExit, match="expected KEY=FOLDER"):
        deeprl.main(["figure", "--run", str(run), "--out", str(out)])


# -- with PyTorch ---------------------------------------------------------------------------

TINY = {"n_envs": 2, "n_steps": 32, "batch_size": 32, "n_epochs": 1, "checkpoint_every": 64}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    pytest.importorskip("sb3_contrib", reason="needs ssrl[sb3]")
    out = tmp_path_factory.mktemp("rppo")
    config = deeprl.TrainConfig(k=2, seed=3, time_limit=2.0, **TINY)
    reached = deeprl.train(config, 64, out, log=lambda m: None)
    assert reached == 64
    return config, out


@pytest.mark.sb3
def test_training_checkpoints_logs_its_curve_and_resumes(tiny_run, tmp_path):
    config, out = tiny_run
    run = tmp_path / "run"
    import shutil

    shutil.copytree(out, run)
    assert deeprl.latest_checkpoint(run) == 64
    for name in ("model_64.zip", "policy_64.npz", "vecnormalize_64.npz", "policy.json"):
        assert (run / name).exists(), name
    first = deeprl.read_curve(run / "curve.csv")
    assert [r["env_steps"] for r in first] == [64]
    schedules = json.loads((run / "state.json").read_text())["schedules"]
    assert [s["episodes"] for s in schedules] == [2, 2]  # 20-step episodes, + the one begun
    assert deeprl.train(config, 128, run, log=lambda m: None) == 128
    curve = deeprl.read_curve(run / "curve.csv")
    assert [r["env_steps"] for r in curve] == [64, 128]
    assert curve[0] == first[0]
    assert deeprl.latest_checkpoint(run) == 128
    state = json.loads((run / "state.json").read_text())
    assert all(s["episodes"] > 2 for s in state["schedules"])  # the schedules went on
    # The code's commit, once per start or resume (none from an install outside a checkout).
    assert isinstance(state["commits"], list) and len(set(state["commits"])) <= 1
    with pytest.raises(ValueError, match="another training config"):
        deeprl.train(deeprl.TrainConfig(k=1, seed=3, time_limit=2.0, **TINY), 192, run)
    other = {"release_after": 1.0}
    with pytest.raises(ValueError, match="another training config"):
        deeprl.train(
            deeprl.TrainConfig(k=2, seed=3, time_limit=2.0, task_kwargs=other, **TINY), 192, run
        )
    # A folder written before the conditions were an option trained the paper's task: it
    # resumes as the same config.
    saved = json.loads((run / "config.json").read_text())
    del saved["task_kwargs"]
    (run / "config.json").write_text(json.dumps(saved))
    assert deeprl.train(config, 192, run, log=lambda m: None) == 192


@pytest.mark.sb3
def test_the_policy_follower_sees_what_the_env_gave_and_acts_as_sb3_does(tiny_run):
    import gymnasium as gym
    from sb3_contrib import RecurrentPPO

    import ssrl.adapters.gymnasium_env  # noqa: F401
    from ssrl.engine.rollout import follower_observation
    from ssrl.followers.policy import PolicyFollower

    _, out = tiny_run
    follower = PolicyFollower(out)
    assert follower.env_steps == 64
    model = RecurrentPPO.load(out / "model_64.zip", device="cpu")  # SB3's own, for reference
    env = gym.make("ssrl/TruckFollower-v0", normalize_actions=True, time_limit=2.0)
    obs, _ = env.reset(seed=11)
    follower.begin_trial(0)
    state, start = None, True
    for step in range(12):
        # The Follower's reading of this step, exactly as exp1's runner builds it.
        reading = follower_observation(env.unwrapped._timestep, step, None)
        theta, omega = follower.act(reading)
        raw = obs  # the env's observation, float32
        np.testing.assert_array_equal(
            deeprl_sensor(reading), raw
        )  # bit for bit: same dtype, same values
        np.testing.assert_array_equal(follower.last_obs, follower.normalize(raw))
        action, state = model.predict(
            follower.normalize(raw)[None, :],
            state=state,
            episode_start=np.array([start]),
            deterministic=True,
        )
        start = False
        expected = np.asarray(action).reshape(-1) * follower.action_scale
        assert (theta, omega) == (float(expected[0]), float(expected[1]))
        obs, _, terminated, truncated, _ = env.step(action.reshape(-1))
        assert not (terminated or truncated)
    # A new trial resets the LSTM: its first action equals a fresh Follower's.
    fresh = PolicyFollower(out)
    obs, _ = env.reset(seed=12)
    reading = follower_observation(env.unwrapped._timestep, 0, None)
    follower.begin_trial(1)
    fresh.begin_trial(0)
    assert follower.act(reading) == fresh.act(reading)
    # ... and within a trial the state is carried: the next step's action is not what a
    # Follower starting afresh on that reading would do.
    obs, *_ = env.step(np.zeros(2, np.float32))
    reading = follower_observation(env.unwrapped._timestep, 1, None)
    carried = follower.act(reading)
    restarted = PolicyFollower(out)
    restarted.begin_trial(0)
    assert carried != restarted.act(reading)
    env.close()


def deeprl_sensor(reading):
    from ssrl.followers.policy import sensor_vector

    v = sensor_vector(reading)
    assert v.dtype == np.float32
    return v


@pytest.mark.sb3
def test_the_factory_needs_a_policy_path(monkeypatch):
    from ssrl.config import ConfigError, FollowerConfig
    from ssrl.followers import policy

    monkeypatch.delenv(policy.POLICY_ENV, raising=False)
    with pytest.raises(ConfigError, match="SSRL_POLICY"):
        policy.make({}, FollowerConfig(), np.random.SeedSequence(0))
    monkeypatch.setenv(policy.POLICY_ENV, "/nonexistent/run")
    with pytest.raises(ConfigError, match="no such run folder"):
        policy.make({}, FollowerConfig(), np.random.SeedSequence(0))


@pytest.mark.sb3
def test_exp1_runs_the_policy_and_evaluate_sees_the_same_block_trials(
    tiny_run, tmp_path, monkeypatch
):
    from ssrl.experiments.exp1 import Exp1Config, run_exp1

    _, out = tiny_run
    monkeypatch.setenv("SSRL_POLICY", str(out))
    spec = "ssrl.followers.policy:make"
    config = Exp1Config(
        schedule="1,2",
        trials_per_phase=2,
        seed=4,
        followers=(spec,),
        time_limit=3.0,
        switch_every=(1, 2),
        trials_per_k=3,
        mid_trial_trials=2,
        mid_trial_steps=(5, 20),
    )
    run_exp1(config, tmp_path / "exp1", workers=1, figures=False, quiet=True)
    with open(tmp_path / "exp1" / "trials.csv", newline="") as f:
        full = [r for r in csv.DictReader(f) if r["block"] != "learn"]
    summary = deeprl.evaluate(out, config, tmp_path / "ev", log=lambda m: None)
    with open(tmp_path / "ev" / "trials.csv", newline="") as f:
        ours = list(csv.DictReader(f))
    assert len(ours) == len(full) == 3 + 3 + 2
    keys = ("trial", "block", "leader_goal", "success", "steps", "return", "status")
    keys += ("final_x", "final_y")
    for a, b in zip(full, ours, strict=True):
        assert {k: a[k] for k in keys} == {k: b[k] for k in keys}
    assert set(summary["blocks"]) == {"k=1", "k=2", "mid"}
    for b in summary["blocks"].values():
        by_goal = b["by_goal"].values()
        assert sum(n for _, n in by_goal) == b["trials"]
        assert sum(s for s, _ in by_goal) == round(b["success_rate"] * b["trials"])
    only = deeprl.evaluate(out, config, tmp_path / "ev2", blocks=["k=2"], log=lambda m: None)
    assert list(only["blocks"]) == ["k=2"]
    with pytest.raises(ValueError, match=r"blocks \['k=7'\]"):
        deeprl.evaluate(out, config, tmp_path / "ev3", blocks=["k=7"])
    assert math.isfinite(summary["blocks"]["k=1"]["success_rate"])


@pytest.mark.sb3
def test_an_exp1_checkpoint_names_the_policy_and_refuses_another(tiny_run, tmp_path):
    import shutil

    from ssrl.followers.policy import PolicyFollower

    _, out = tiny_run
    follower = PolicyFollower(out)
    state = follower.state_dict()
    follower.load_state_dict(state)  # the same policy: resumes
    other = tmp_path / "other"
    shutil.copytree(out, other)
    with pytest.raises(ValueError, match="written with the policy"):
        PolicyFollower(other).load_state_dict(state)
