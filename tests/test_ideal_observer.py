"""The ideal observer (issue 15, part 3): its filter, and its posterior on the physics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ssrl.engine.identifiability import attach_physics
from ssrl.engine.rollout import run_trial
from ssrl.followers.ideal import GoalFilter, IdealObserverFollower
from ssrl.followers.registry import FOLLOWERS, build_follower
from ssrl.leader import PDLeader
from ssrl.tasks import truck


def test_filter_is_the_forward_recursion():
    f = GoalFilter(3, hazard=0.3)
    p0 = f.posterior.copy()
    ll = np.log(np.array([[0.2, 0.5, 0.1], [0.3, 0.3, 0.3], [0.9, 0.1, 0.4]]))
    f.update(ll)
    t = np.full((3, 3), 0.15)
    np.fill_diagonal(t, 0.7)
    want = (p0[:, None] * t * np.exp(ll)).sum(0)
    np.testing.assert_allclose(f.posterior, want / want.sum(), rtol=1e-12)
    # No information: the posterior relaxes toward uniform by the hazard only.
    g = GoalFilter(2, hazard=0.0)
    g.update(np.log(np.array([[1.0, 1e-300], [1.0, 1e-300]])))
    assert g.posterior[0] == pytest.approx(1.0)
    g.update(np.zeros((2, 2)))
    assert g.posterior[0] == pytest.approx(1.0)  # hazard 0: it stays
    g.update(np.full((2, 2), -math.inf))  # no prediction at all: nothing changes
    assert g.posterior[0] == pytest.approx(1.0)


def _observer(env, seed=0):
    f = IdealObserverFollower(env.task.goals, seed=seed)
    attach_physics(f, env)
    return f


def test_registered_and_never_told():
    assert FOLLOWERS["ideal-observer"] is IdealObserverFollower
    assert IdealObserverFollower.listens is False


@pytest.mark.parametrize("goal", ["up", "upper_right", "right"])
def test_posterior_finds_the_leaders_goal_from_the_physics(goal):
    env = truck.load("push", task_kwargs={"random": 0})
    f = _observer(env)
    r = run_trial(env, PDLeader(env.task.goals), f, goal, record=True)
    goals = [i["goal"] for i in r.infos]
    k = list(env.task.goals).index(goal)
    assert goals[-1] == goal
    assert f.filter.posterior[k] > 0.999
    assert goals[10:] == [goal] * (len(goals) - 10)  # within 10 steps, and then for good


def test_noise_aware_model_adds_the_sensor_noise_of_a_steps_difference():
    from ssrl.followers.ideal import SIGMA, noise_sigma

    np.testing.assert_array_equal(noise_sigma(None), SIGMA)
    got = noise_sigma(
        {"position_reading_noise": 0.05, "heading_reading_noise": 0.01, "yaw_rate_noise": 0.03}
    )
    # dx, dy and dheading are differences of two readings; the yaw rate is one reading.
    want = np.sqrt(SIGMA**2 + np.array([2 * 0.05**2, 2 * 0.05**2, 2 * 0.01**2, 0.03**2]))
    np.testing.assert_allclose(got, want, rtol=1e-15)


@pytest.mark.parametrize("noisy", [False, True])
def test_a_noise_aware_observer_takes_its_model_from_the_tasks_noise(noisy):
    """The predictor carries the task's sensor noise; the noise-aware observer's model is
    then `noise_sigma` of it, the plain one's stays SIGMA. Without noise the two play one
    trial bit for bit."""
    from ssrl.followers.ideal import SIGMA, noise_sigma

    kwargs = {"position_reading_noise": 0.05} if noisy else {}
    paths = []
    for aware in (False, True):
        env = truck.load("push", task_kwargs={"random": 0, **kwargs})
        f = IdealObserverFollower(env.task.goals, seed=0, noise_aware=aware)
        attach_physics(f, env)
        assert f.predictor.reading_noise["position_reading_noise"] == kwargs.get(
            "position_reading_noise", 0.0
        )
        expected = noise_sigma(f.predictor.reading_noise) if aware else SIGMA
        np.testing.assert_array_equal(f.sigma, expected)
        paths.append(run_trial(env, PDLeader(env.task.goals), f, "right", record=True).path)
    if not noisy:
        np.testing.assert_array_equal(*paths)


def test_mid_trial_switch_is_followed_at_the_identifiability_delay():
    from ssrl.engine.identifiability import SwitchProbe

    env = truck.load("push", task_kwargs={"random": 0})
    f = _observer(env)
    r = run_trial(
        env,
        PDLeader(env.task.goals),
        f,
        "up",
        switch=(40, "right"),
        record=True,
        probe=SwitchProbe(env),
        identify=(40, "up"),
    )
    ident = r.identified_step - 40 + 1
    detected = next(t for t in range(40, r.steps) if r.infos[t]["goal"] == "right") - 40
    assert ident <= detected <= ident + 2


def test_without_a_predictor_it_says_what_it_needs():
    env = truck.load("push", task_kwargs={"random": 0})
    f = IdealObserverFollower(env.task.goals)
    with pytest.raises(RuntimeError, match="predictor"):
        run_trial(env, PDLeader(env.task.goals), f, "up")


def test_saves_and_loads():
    env = truck.load("push", task_kwargs={"random": 0})
    f = _observer(env)
    run_trial(env, PDLeader(env.task.goals), f, "right")
    g = IdealObserverFollower(env.task.goals)
    g.load_state_dict(f.state_dict())
    np.testing.assert_array_equal(g.filter.log_p, f.filter.log_p)
    for a, b in zip(f.q, g.q, strict=True):
        for k, v in a.state_dict().items():
            np.testing.assert_array_equal(v, b.state_dict()[k])


def _saved_with_marked_tables(kind: str, folder, scale: int):
    """A fresh `kind` whose Q-tables are told apart from fresh ones (table i holds its cell
    indices times i + scale), saved as Exp1 saves it in `folder`."""
    from ssrl.config import FollowerConfig
    from ssrl.storage import atomic_savez

    f = build_follower(kind, dict(truck.DEFAULT_GOALS), FollowerConfig(), 0)
    for i, q in enumerate(f.q):
        q._values[:] = np.arange(q._values.size).reshape(q._values.shape) * (i + scale)
    atomic_savez(folder / f"follower_{kind}.npz", f.state_dict())
    return f


def test_exp2_ideal_observer_acts_with_a_copy_of_the_trained_ssrl_tables(tmp_path):
    from ssrl.experiments import exp2
    from ssrl.storage import read_json

    ssrl = _saved_with_marked_tables("ssrl", tmp_path, scale=1)
    config = exp2.Exp2Config(followers=("ideal-observer",), from_dir=str(tmp_path), episodes=2)
    f = exp2.follower_from_exp1("ideal-observer", tmp_path, config)
    assert isinstance(f, IdealObserverFollower) and not f.listens
    for a, b in zip(f.q, ssrl.q, strict=True):
        np.testing.assert_array_equal(a.values, b.values)
    out = tmp_path / "run"
    assert exp2.exp2_main(str(tmp_path), 0, str(out), 2, "ideal-observer", 1, False) == 0
    s = read_json(out / "summary.json")["followers"]["ideal-observer"]
    assert "identifiability_delay_median" in s and "excess_delay_median" in s


def test_exp2_ideal_observer_own_acts_with_the_tables_of_its_own_exp1_run(tmp_path):
    """ideal-observer-own is to ideal-observer what oracle-own is to oracle: the tables it
    learned itself, for where the trained SSRL's cannot drive."""
    from ssrl.experiments import exp2
    from ssrl.storage import read_json

    own = _saved_with_marked_tables("ideal-observer", tmp_path, scale=2)
    names = ("ideal-observer-own",)
    config = exp2.Exp2Config(followers=names, from_dir=str(tmp_path), episodes=2)
    exp2.check_from_dir(config)  # its file is the Exp1 ideal observer's
    f = exp2.follower_from_exp1("ideal-observer-own", tmp_path, config)
    assert isinstance(f, IdealObserverFollower) and not f.listens
    for a, b in zip(f.q, own.q, strict=True):
        np.testing.assert_array_equal(a.values, b.values)
    out = tmp_path / "run"
    assert exp2.exp2_main(str(tmp_path), 0, str(out), 2, "ideal-observer-own", 1, False) == 0
    assert "ideal-observer-own" in read_json(out / "summary.json")["followers"]
