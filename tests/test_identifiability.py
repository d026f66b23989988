"""Identifiability of a Leader's switch (issue 15), tested as physics."""

from __future__ import annotations

import numpy as np
import pytest

from ssrl.engine.identifiability import (
    TOLERANCE,
    PhysicsFork,
    SwitchProbe,
    sense_timestep,
)
from ssrl.engine.rollout import run_trial
from ssrl.followers.scripted import ConstantFollower
from ssrl.leader import PDLeader
from ssrl.tasks import truck

# "right" and "far_right" both lie more than 45 deg right of the start heading ("up"): the
# Leader's PD law saturates at -pi/4 toward either until the heading has turned.
GOALS = {
    "up": (0.0, 7.0),
    "up_again": (0.0, 7.0),  # the same point under another name
    "right": (7.0, 0.0),
    "far_right": (7.0, -7.0),
}


def _env(**conditions):
    return truck.load("push", task_kwargs={"goals": GOALS, "random": 0, **conditions})


class _Watcher(ConstantFollower):
    """Pushes straight and notes both goals' Leader commands at every step (the same poses the
    Leader sees), to find the first step at which they differ."""

    def __init__(self, goals, a, b):
        super().__init__(0.0, 3.0, "watch")
        self.pd = {g: PDLeader(GOALS) for g in (a, b)}
        self.commands = []

    def begin_trial(self, trial):
        for pd in self.pd.values():
            pd.reset()

    def act(self, obs):
        self.commands.append([pd.act(obs.position, obs.heading, g) for g, pd in self.pd.items()])
        return super().act(obs)


@pytest.mark.parametrize(
    "conditions",
    [
        {},
        {"leader_delay": 2},  # the Leader's commands queue in the task's state
        {"release_after": 1.0, "release_clock": "goal"},  # the grip, on the shared model
        {"leader_duty": 0.5, "dropout_window": 0.5},
    ],
    ids=["paper", "delay", "release", "dropouts"],
)
def test_fork_reproduces_the_real_step_and_leaves_the_run_alone(conditions):
    env = _env(**conditions)
    fork = PhysicsFork(env)
    env.task.set_goal("right")
    ts = env.reset()
    leader = PDLeader(GOALS)
    for _ in range(30):
        o = ts.observation
        th, om = leader.act(o["position"], np.arctan2(o["heading"][1], o["heading"][0]), "right")
        action = np.array([th, om, 0.1, 3.0])
        predicted = fork.predict(action)
        fork.predict([-0.7, 3.0, 0.7, -3.0])  # another branch: must not touch the run
        ts = env.step(action)
        np.testing.assert_array_equal(predicted, sense_timestep(ts))
    if conditions:
        return
    # The run with a probe is the run without one, bit for bit.
    plain = run_trial(_env(), PDLeader(GOALS), ConstantFollower(0.2, 3.0), "right", record=True)
    env = _env()
    probed = run_trial(
        env,
        PDLeader(GOALS),
        ConstantFollower(0.2, 3.0),
        "right",
        record=True,
        probe=SwitchProbe(env),
        identify=(0, "up"),
    )
    np.testing.assert_array_equal(plain.path, probed.path)
    assert plain.team_return == probed.team_return
    assert probed.identified_step is not None


def _identified(old, new, seed=0, tolerance=TOLERANCE, switch=None, **conditions):
    env = _env(**conditions)
    env.task.random.seed(seed)
    w = _Watcher(GOALS, old, new)
    if switch is None:  # the switch at the trial's start (an Experiment 1 k-block)
        r = run_trial(
            env,
            PDLeader(GOALS),
            w,
            new,
            probe=SwitchProbe(env, tolerance),
            identify=(0, old),
        )
    else:  # mid-trial: old goal first, then new
        r = run_trial(
            env,
            PDLeader(GOALS),
            w,
            old,
            switch=(switch, new),
            probe=SwitchProbe(env, tolerance),
            identify=(switch, old),
        )
    return r, w


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_identical_commands_for_n_steps_give_a_delay_of_at_least_n(seed):
    r, w = _identified("far_right", "right", seed)
    same = [np.allclose(a, b, atol=0, rtol=0) for a, b in w.commands]
    n = same.index(False)  # the first step at which the two Leaders' commands differ
    assert n >= 3, "the construction needs a few steps of identical commands"
    assert r.identified_step is not None
    # identified_step is t*: the delay in decision steps is t* + 1 > n.
    assert r.identified_step >= n


@pytest.mark.parametrize("scale", [0.1, 1.0, 10.0])
def test_a_change_to_an_identical_goal_is_never_identifiable(scale):
    r, _ = _identified("up", "up_again", tolerance=TOLERANCE * scale)
    assert r.identified_step is None
    r, _ = _identified("up", "up_again", tolerance=TOLERANCE * scale, switch=40)
    assert r.identified_step is None


def test_sensor_noise_does_not_make_an_identical_goal_identifiable():
    # The noise is the Follower's: the Leader, and so its shadow, steers by the true pose. A
    # shadow fed the noisy reading would command something else and "identify" at once.
    from ssrl.tasks.conditions import TYPICAL_NOISE

    r, _ = _identified("up", "up_again", **TYPICAL_NOISE)
    assert r.identified_step is None
    r, _ = _identified("up", "up_again", switch=40, **TYPICAL_NOISE)
    assert r.identified_step is None
    r, _ = _identified("up", "right", **TYPICAL_NOISE)
    assert r.identified_step == 0


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("scale", [0.1, 1.0, 10.0])
def test_very_different_goals_are_identifiable_at_once(seed, scale):
    tol = TOLERANCE * scale
    r, _ = _identified("up", "right", seed, tolerance=tol)
    assert r.identified_step == 0  # identifiability delay 1, at tol/10, tol and 10 tol
    r, _ = _identified("up", "right", seed, tolerance=tol, switch=30)
    assert r.identified_step in (30, 31)


def test_identifiability_and_excess_delays_from_the_flags():
    from ssrl.experiments.metrics import identifiability_entry

    # Two trials of 10 steps, switches at flat steps 0 and 10; the first identified at t* = 2
    # (delay 3), the second never.
    flags = np.zeros(20, np.int8)
    flags[2] = 1
    step_trial = np.repeat([0, 1], 10)
    e = identifiability_entry(flags, step_trial, [0, 10], False, [5.0, 4.0])
    assert e["unidentifiable_switches"] == 1
    assert e["identifiability_delay_median"] == 3.0
    assert e["identifiability_delay_p90"] is None  # falls on the never-identifiable switch
    assert e["excess_delay_median"] == 2.0  # 5 - 3; the unidentifiable switch is left out
    e = identifiability_entry(flags, step_trial, [0, 10], False, [float("inf"), 4.0])
    assert e["excess_delay_median"] is None  # undetected: never
