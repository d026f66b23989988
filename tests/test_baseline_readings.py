"""The paper's baseline in its two other readings (issue 13): `single-given` (section 5.2, one
Q-table and an explicitly given, fixed internal goal) and `single-told` (section 5.3, one
Q-table and a perfect goal switch), beside the caption's `single`."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ssrl.config import FollowerConfig
from ssrl.engine import records
from ssrl.engine.rollout import run_trial
from ssrl.experiments import exp1, exp2
from ssrl.experiments.exp1 import Exp1Config, run_exp1
from ssrl.experiments.exp2 import Exp2Config, run_exp2
from ssrl.followers.base import FollowerObservation, TrialOutcome
from ssrl.followers.modular import (
    FOLLOWERS,
    OracleFollower,
    SingleGivenFollower,
    SingleToldFollower,
    load_follower,
    make_follower,
)
from ssrl.followers.registry import FOLLOWERS as REGISTRY
from ssrl.leader import PDLeader
from ssrl.tasks import truck

GOALS = {"up": (0.0, 8.0), "upper_right": (6.0, 6.0), "right": (8.0, 0.0)}
NAMES = ("single-given", "single-told")


def drive(follower, messages, seed=4, tell=None):
    """A synthetic cart (as in test_learners_reference) whose turn depends on the Leader's
    goal, `messages` per trial and step; a listening Follower is told it (or `tell`, where
    given). Returns the actions and the Follower's goal per step."""
    rng = np.random.default_rng(seed)
    actions, goals = [], []
    for trial, trial_messages in enumerate(messages):
        follower.begin_trial(trial)
        pos, heading = np.zeros(2), math.pi / 2
        for step, message in enumerate(trial_messages):
            told = (tell or message) if follower.listens else None
            yaw = 0.3 * (GOALS[message][0] - GOALS[message][1]) / 8 + 0.05 * rng.normal()
            obs = FollowerObservation(pos.copy(), heading, yaw, step, told)
            a = follower.act(obs)
            actions.append(a)
            goals.append(follower.info()["goal"])
            heading += 0.1 * (yaw + 0.3 * a[0])
            pos = pos + 0.1 * (0.5 + 0.2 * a[1]) * np.array([math.cos(heading), math.sin(heading)])
        follower.end_trial(obs, TrialOutcome(False, len(trial_messages), "time_limit"))
    return actions, goals


# The Leader's goal: a different one each trial, and a change inside trials 2 and 4.
MESSAGES = [
    ["up"] * 40,
    ["right"] * 40,
    ["upper_right"] * 15 + ["right"] * 25,
    ["up"] * 40,
    ["right"] * 20 + ["up"] * 20,
]


def test_both_are_registered_by_name_beside_the_captions_single():
    assert FOLLOWERS["single-given"] is SingleGivenFollower
    assert FOLLOWERS["single-told"] is SingleToldFollower
    assert {"single", *NAMES} <= set(REGISTRY)
    for name in NAMES:
        f = make_follower(name, GOALS)
        assert len(f.q) == 1 and f.switching is None
        assert f.listens == (name == "single-told")
    assert set(NAMES) <= set(Exp1Config().followers)
    assert set(NAMES) <= set(exp2.ALL_FOLLOWERS)
    assert all(exp2.BASE_FILE[n] == n for n in ("single", *NAMES))


def test_single_given_keeps_its_given_goal_and_acts_with_that_goals_table():
    given = SingleGivenFollower(GOALS, FollowerConfig(), 7)
    given.give_goal("right")  # not the first goal, the default
    actions, goals = drive(given, MESSAGES)
    assert set(goals) == {"right"} and given.goal == 2
    # An oracle told "right" at every step acts and learns exactly so: the given Follower's
    # one table is the "right" table, and no other goal's table is ever learned.
    oracle = OracleFollower(GOALS, FollowerConfig(), 7)
    o_actions, _ = drive(oracle, MESSAGES, tell="right")
    assert actions == o_actions
    np.testing.assert_array_equal(given.q[0].values, oracle.q[2].values)
    assert not np.array_equal(given.q[0].values, make_follower("single-given", GOALS).q[0].values)
    with pytest.raises(ValueError, match="not one of"):
        given.give_goal("down")


def test_single_told_follows_the_leaders_goal_into_one_shared_table():
    told = SingleToldFollower(GOALS, FollowerConfig(), 7)
    before = told.q[0].values.copy()
    actions, goals = drive(told, MESSAGES[:1])
    after_up = told.q[0].values.copy()
    assert not np.array_equal(before, after_up)  # "up" wrote into the table
    more, more_goals = drive(told, MESSAGES[1:2], seed=5)
    assert not np.array_equal(after_up, told.q[0].values)  # and so did "right"
    # Every step's goal is the Leader's, and it behaves as an oracle whose three tables are one.
    told = SingleToldFollower(GOALS, FollowerConfig(), 7)
    actions, goals = drive(told, MESSAGES)
    assert goals == [g for m in MESSAGES for g in m]
    oracle = OracleFollower(GOALS, FollowerConfig(), 7)
    oracle.q = [oracle.q[0]] * 3
    o_actions, _ = drive(oracle, MESSAGES)
    assert actions == o_actions
    assert len(told.q) == 1
    np.testing.assert_array_equal(told.q[0].values, oracle.q[0].values)


def test_on_the_cart_with_a_mid_trial_switch():
    env = truck.load("push", task_kwargs={"random": 0, "time_limit": 9.0})
    leader = PDLeader(env.task.goals, control_timestep=env.control_timestep())
    told = make_follower("single-told", env.task.goals, seed=1)
    given = make_follower("single-given", env.task.goals, seed=1)
    given.give_goal("upper_right")
    for f in (told, given):
        env.task.random.seed(3)
        rec = run_trial(env, leader, f, "up", switch=(30, "right"), record=True)
        goals = [i["goal"] for i in rec.infos]
        if f is told:
            assert goals == rec.leader_goals and {"up", "right"} == set(goals)
        else:
            assert set(goals) == {"upper_right"}


# -- both experiments, end to end at a tiny scale, and resumed -------------------------------

TINY = Exp1Config(
    schedule=("right", "up"),  # the given goal is the schedule's first: "right", not goal 0
    trials_per_phase=2,
    time_limit=9.0,
    checkpoint_every=2,
    followers=NAMES,
    switch_every=(1,),
    trials_per_k=2,
    mid_trial_trials=2,
)


def same_results(run, ref, labels):
    for name in ("trials.csv", "summary.json"):
        assert (run / name).read_bytes() == (ref / name).read_bytes(), name
    for label in labels:
        a, b = records.read_steps(run, label), records.read_steps(ref, label)
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{label}: {k}")
        assert (run / f"follower_{label}.npz").read_bytes() == (
            ref / f"follower_{label}.npz"
        ).read_bytes()


@pytest.fixture(scope="module")
def exp1_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp1")
    summary = run_exp1(TINY, out, workers=1, quiet=True, figures=False)
    return out, summary


def test_exp1_with_switching_blocks(exp1_run):
    out, summary = exp1_run
    rows = exp1.read_trials(out / "trials.csv")
    assert {r["block"] for r in rows["single-given"]} == {"learn", "k=1", "mid"}
    goal_names = list(truck.DEFAULT_GOALS)
    given = records.read_steps(out, "single-given")
    assert set(given["goal"].tolist()) == {goal_names.index("right")}
    told = records.read_steps(out, "single-told")
    np.testing.assert_array_equal(told["goal"], told["leader_goal"])
    assert len(set(told["leader_goal"].tolist())) == 3  # the blocks did switch its goal
    assert summary["followers"]["single-told"]["goal_match"] == 1.0
    assert [e["k"] for e in summary["switching"]] == [1, "mid", 1, "mid"]
    # The trained Followers load without pickle, the given goal kept.
    f = load_follower(out / "follower_single-given.npz")
    assert type(f) is SingleGivenFollower and f.goal_names[f.goal] == "right"
    assert type(load_follower(out / "follower_single-told.npz")) is SingleToldFollower


def test_exp1_resumes_to_the_same_files(exp1_run, tmp_path):
    out, _ = exp1_run
    exp1.EXP1.prepare_run_dir(tmp_path, TINY, fresh=False)
    for name in NAMES:
        exp1.EXP1.run_follower(TINY, name, tmp_path, stop_after=4)  # checkpoint at 4, then "crash"
        assert exp1.EXP1.checkpoint_trials(tmp_path, name) == 4
    run_exp1(TINY, tmp_path, workers=1, quiet=True, figures=False)
    same_results(tmp_path, out, NAMES)


def tiny2(exp1_dir) -> Exp2Config:
    return Exp2Config(
        episodes=3,
        followers=NAMES,
        from_dir=str(exp1_dir),
        checkpoint_every=2,
        segment_time_limit=4.0,
    )


@pytest.fixture(scope="module")
def exp2_run(exp1_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("exp2")
    run_exp2(tiny2(exp1_run[0]), out, workers=1, quiet=True, figures=False)
    return out


def test_exp2_from_their_own_exp1_files(exp2_run):
    from ssrl.tasks.checkpoints import MOVE_NAMES

    given = records.read_steps(exp2_run, "single-given")
    assert set(given["goal"].tolist()) == {MOVE_NAMES.index("right")}  # kept from Exp1
    told = records.read_steps(exp2_run, "single-told")
    np.testing.assert_array_equal(told["goal"], told["leader_move"])
    f = load_follower(exp2_run / "follower_single-given.npz")
    assert f.goal_names[f.goal] == "right"


def test_exp2_resumes_to_the_same_files(exp1_run, exp2_run, tmp_path):
    config = tiny2(exp1_run[0])
    exp2.EXP2.prepare_run_dir(tmp_path, config, fresh=False)
    for name in NAMES:
        exp2.EXP2.run_follower(config, name, tmp_path, stop_after=2)
    run_exp2(config, tmp_path, workers=1, quiet=True, figures=False)
    same_results(tmp_path, exp2_run, NAMES)
