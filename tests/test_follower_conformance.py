"""Every registered Follower against the Follower protocol, as dm_control's suite_test runs its
invariants over ALL_TASKS: a trial's begin/act/end/info, the state_dict round trip where a
Follower offers one, a non-finite reading refused by name, and the same seed giving the same
actions."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ssrl.config import FollowerConfig
from ssrl.engine.identifiability import attach_physics
from ssrl.engine.rollout import run_trial
from ssrl.followers import Follower
from ssrl.followers.base import FollowerObservation, TrialOutcome
from ssrl.followers.registry import FOLLOWERS, build_follower
from ssrl.leader import PDLeader
from ssrl.tasks import truck

ALL_FOLLOWERS = sorted(FOLLOWERS)
SCHEDULE = ("up", "right", "upper_right")  # one short trial toward each goal
ALL_TRIALS = range(len(SCHEDULE))


@pytest.fixture(scope="module")
def env():
    return truck.load("push", task_kwargs={"random": 0, "time_limit": 3.0})


def make(name: str, env, seed: int = 7) -> Follower:
    follower = build_follower(name, env.task.goals, FollowerConfig(), np.random.SeedSequence(seed))
    give_goal = getattr(follower, "give_goal", None)
    if give_goal is not None:
        give_goal(SCHEDULE[0])
    attach_physics(follower, env)
    return follower


def play(follower: Follower, env, trials=ALL_TRIALS) -> np.ndarray:
    """The Follower's actions over trials toward SCHEDULE's goals, each from its seeded start."""
    leader = PDLeader(env.task.goals, control_timestep=env.control_timestep())
    actions = []
    for t in trials:
        env.task.random.seed(100 + t)
        record = run_trial(env, leader, follower, SCHEDULE[t % len(SCHEDULE)], t, record=True)
        actions.append(record.actions)
    return np.concatenate(actions)


def observation(**change) -> FollowerObservation:
    obs = FollowerObservation(np.array([0.5, -0.25]), 0.3, 0.1, 0)
    return dataclasses.replace(obs, **change)


def test_every_follower_of_the_registry_is_checked():
    assert {"ssrl", "single", "oracle", "mmrl", "ideal-observer"} <= set(ALL_FOLLOWERS)


@pytest.mark.parametrize("name", ALL_FOLLOWERS)
def test_a_trial_runs_begin_act_end_info(name, env):
    follower = make(name, env)
    assert isinstance(follower, Follower)
    assert isinstance(follower.name, str) and isinstance(follower.listens, bool)
    follower.begin_trial(0)
    obs = observation(message=SCHEDULE[0] if follower.listens else None)
    for step in range(3):
        action = follower.act(dataclasses.replace(obs, step=step))
        assert len(action) == 2 and all(math.isfinite(float(a)) for a in action), action
        info = follower.info()
        assert all(isinstance(k, str) for k in info)
        assert all(
            isinstance(v, float | int | str | np.integer | np.floating) for v in info.values()
        )
    follower.end_trial(dataclasses.replace(obs, step=3), TrialOutcome(False, 3, "time_limit"))
    # And whole trials in the task, as a run plays them.
    assert len(play(follower, env, range(1))) > 0


@pytest.mark.parametrize("name", ALL_FOLLOWERS)
def test_the_same_seed_gives_the_same_actions(name, env):
    first, second = play(make(name, env), env), play(make(name, env), env)
    np.testing.assert_array_equal(first, second)


@pytest.mark.parametrize("name", ALL_FOLLOWERS)
def test_a_state_dict_round_trip_resumes_the_follower(name, env):
    trained = make(name, env)
    if not hasattr(trained, "state_dict"):
        pytest.skip(f"{name} offers no state_dict")
    play(trained, env, range(2))
    state = trained.state_dict()
    assert all(isinstance(v, np.ndarray) for v in state.values())
    restored = make(name, env, seed=99)  # a different stream: the state must carry its own
    restored.load_state_dict(state)
    again = restored.state_dict()
    assert set(again) == set(state)
    for key, value in state.items():
        np.testing.assert_array_equal(again[key], value, err_msg=key)
    np.testing.assert_array_equal(play(restored, env, [2]), play(trained, env, [2]))


@pytest.mark.parametrize("field", ["position", "heading", "yaw_rate"])
@pytest.mark.parametrize("name", ALL_FOLLOWERS)
def test_a_non_finite_reading_is_refused_by_name(name, field, env):
    follower = make(name, env)
    message = SCHEDULE[0] if follower.listens else None
    follower.begin_trial(0)
    follower.act(observation(message=message))
    bad = np.array([math.nan, 0.0]) if field == "position" else math.nan
    with pytest.raises(ValueError, match=field):
        follower.act(observation(step=1, message=message, **{field: bad}))
