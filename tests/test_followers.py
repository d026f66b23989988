"""The Followers: protocol, what each one is told, learning bookkeeping, save/load."""

import math

import numpy as np
import pytest

from ssrl.config import ConfigError, FollowerConfig, from_dict
from ssrl.engine.rollout import run_trial
from ssrl.followers import Follower
from ssrl.followers.modular import (
    FOLLOWERS,
    SSRLFollower,
    goal_reward,
    load_follower,
    make_follower,
    predictor_features,
    progress,
    save_follower,
)
from ssrl.leader import PDLeader
from ssrl.tasks import truck


@pytest.fixture(scope="module")
def env():
    return truck.load("push", task_kwargs={"random": 0})


def test_followers_implement_the_protocol(env):
    for name in FOLLOWERS:
        f = make_follower(name, env.task.goals)
        assert isinstance(f, Follower)
        assert f.listens == (name in ("oracle", "single-told"))


def test_eq19_and_switching_reward():
    assert goal_reward(0.99, 0.1) == 5.0
    assert goal_reward(4.0, 0.1) == pytest.approx(-0.3)
    assert progress(7.0, 0.5) == 1.0
    assert progress(7.0, 3.5) == pytest.approx(0.5)
    assert progress(7.0, 8.4) == pytest.approx(-0.2)


def test_predictor_features_are_relative_to_the_trial_start():
    phi = predictor_features(np.array([1.0, 2.0]), math.pi / 2, np.array([0.5, 0.5]), (0.1, 3.0))
    np.testing.assert_allclose(phi, [0.0, 1.0, 0.5, 1.5, 0.1, 1.0, 1.0], atol=1e-12)


def test_implicit_followers_are_never_told_the_goal(env):
    seen = []

    class Spy:
        name, listens = "spy", False

        def begin_trial(self, trial):
            pass

        def act(self, obs):
            seen.append(obs.message)
            return 0.0, 3.0

        def end_trial(self, obs, outcome):
            pass

        def info(self):
            return {}

    run_trial(env, PDLeader(env.task.goals), Spy(), "right")
    assert seen and all(m is None for m in seen)


def test_oracle_learns_only_the_told_goal_table(env):
    f = make_follower("oracle", env.task.goals, seed=1)
    before = [q.values.copy() for q in f.q]
    run_trial(env, PDLeader(env.task.goals), f, "right")
    changed = [not np.array_equal(b, q.values) for b, q in zip(before, f.q, strict=True)]
    assert changed == [False, False, True]


def test_single_has_one_table_and_one_situation(env):
    f = make_follower("single", env.task.goals, seed=1)
    assert len(f.q) == 1 and f.switching.n_situations == 1
    run_trial(env, PDLeader(env.task.goals), f, "up")
    assert f.situation == 0


def test_ssrl_allocates_from_the_dynamics(env):
    f = make_follower("ssrl", env.task.goals, seed=1)
    rec = run_trial(env, PDLeader(env.task.goals), f, "up", record=True)
    assert f.recognizer.n_situations + int(f.recognizer.candidate_active) >= 1
    assert f.switching.n_situations == f.recognizer.n_situations + int(
        f.recognizer.candidate_active
    )
    post = rec.posteriors[-1]
    assert np.isfinite(post).all() and (post.size == 0 or post.sum() == pytest.approx(1.0))


@pytest.mark.parametrize("name", sorted(FOLLOWERS))
def test_save_load_round_trip_continues_identically(env, tmp_path, name):
    leader = PDLeader(env.task.goals)
    f = make_follower(name, env.task.goals, seed=3)
    for i, g in enumerate(["up", "right", "upper_right"]):
        env.task.random.seed(i)
        run_trial(env, leader, f, g)
    path = tmp_path / "f.npz"
    save_follower(f, path)
    g2 = load_follower(path)
    assert type(g2) is type(f)
    for a, b in zip(f.q, g2.q, strict=True):
        np.testing.assert_array_equal(a.values, b.values)
    env.task.random.seed(9)
    r1 = run_trial(env, leader, f, "right", record=True)
    env.task.random.seed(9)
    r2 = run_trial(env, leader, g2, "right", record=True)
    np.testing.assert_array_equal(r1.actions, r2.actions)
    np.testing.assert_array_equal(r1.path, r2.path)


def test_damaged_follower_files_give_clear_errors(env, tmp_path):
    f = make_follower("ssrl", env.task.goals)
    path = tmp_path / "f.npz"
    save_follower(f, path)
    data = path.read_bytes()
    bad = tmp_path / "truncated.npz"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated.npz"):
        load_follower(bad)
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        load_follower(tmp_path / "missing.npz")


def test_follower_config_validation():
    with pytest.raises(ConfigError, match="delta_l = 0.05 must be < delta_u = 0.03"):
        FollowerConfig(delta_l=0.05, delta_u=0.03)
    with pytest.raises(ConfigError, match=r"FollowerConfig.sigma = -1.0 is outside"):
        FollowerConfig(sigma=-1.0)
    with pytest.raises(ConfigError, match="FollowerConfig.q_lr"):
        FollowerConfig(q_lr=0.0)
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['sigmaa'\]"):
        from_dict(FollowerConfig, {"sigmaa": 1.0})
    with pytest.raises(ConfigError, match="must be an integer"):
        FollowerConfig(n_rho=2.5)
    with pytest.raises(ValueError, match="unknown follower 'mmrl'"):
        make_follower("mmrl", {"a": (1, 1)})


def test_copied_q_tables_are_independent_copies_and_refused_for_a_shared_table():
    from ssrl.experiments.exp2 import told_oracle_from
    from ssrl.followers.ideal import IdealObserverFollower
    from ssrl.followers.modular import SingleToldFollower

    goals = {"up": (0.0, 7.0), "right": (7.0, 0.0)}
    trained = SSRLFollower(goals, seed=0)
    trained.q[1]._values[3, 2] = 0.5  # a learned value, set directly
    assert trained.goals == {"up": [0.0, 7.0], "right": [7.0, 0.0]}
    for built in (told_oracle_from(trained), IdealObserverFollower.from_trained(trained)):
        assert built.goals == trained.goals
        np.testing.assert_array_equal(built.q[1].values, trained.q[1].values)
        built.q[1]._values[3, 2] = -1.0  # learning on its own leaves the trained tables alone
        assert trained.q[1].values[3, 2] == 0.5
    shared = SingleToldFollower(goals, seed=0)
    with pytest.raises(ValueError, match="single-told shares one Q-table across goals; oracle"):
        told_oracle_from(shared)
    with pytest.raises(ValueError, match="ideal-observer needs one per goal"):
        IdealObserverFollower.from_trained(shared)
