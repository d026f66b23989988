"""The Gymnasium and PettingZoo adapters (their doc snippets run in tests/test_snippets.py)."""

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

# Imported at collection, not first inside a snippet: exp1's progress display binds
# sys.stderr as a default argument at import, and a test's capture stream is closed after it.
import ssrl.experiments.exp1  # noqa: F401
from ssrl.engine.rollout import run_trial
from ssrl.followers.scripted import ConstantFollower
from ssrl.leader import PDLeader
from ssrl.tasks import truck

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "README.md"

# check_env's advice that does not apply: actions are in the task's units on purpose, and envs
# built directly have no registry spec.
KNOWN_ADVICE = ("symmetric and normalized space", "not having a spec")


def _gym():
    return pytest.importorskip("gymnasium", reason="the Gymnasium adapter needs ssrl[gym]")


def _check_env_strictly(env) -> None:
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    other = [str(w.message) for w in caught if not any(k in str(w.message) for k in KNOWN_ADVICE)]
    assert other == []


def test_gym_envs_pass_check_env():
    _gym()
    from ssrl.adapters.gymnasium_env import TruckFollowerEnv, TruckJointEnv

    follower = TruckFollowerEnv()
    _check_env_strictly(follower)
    assert follower.observation_space.shape == (5,)
    assert follower.action_space.shape == (2,)
    joint = TruckJointEnv(goal="right")
    _check_env_strictly(joint)
    assert joint.action_space.shape == (4,)
    assert set(joint.observation_space) == set(joint.dm_env.observation_spec())


def test_registered_ids_make_working_envs():
    gym = _gym()
    import ssrl.adapters.gymnasium_env as g

    env = gym.make(g.FOLLOWER_ENV_ID, goal="up", time_limit=1.0)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and info["leader_goal"] == "up"
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(np.array([0.0, 3.0]))
        steps += 1
        if terminated or truncated:
            break
    assert (steps, terminated, truncated, info["status"]) == (10, False, True, "time_limit")
    joint = gym.make(g.JOINT_ENV_ID)
    obs, _ = joint.reset(seed=1)
    assert joint.observation_space.contains(obs)


def test_follower_env_is_run_trial_with_the_pd_leader():
    """An episode of the Follower's seat equals the experiments' trial loop, bit for bit (up to
    the observation's float32)."""
    _gym()
    from ssrl.adapters.gymnasium_env import TruckFollowerEnv

    env = TruckFollowerEnv(goal="upper_right")
    obs, _ = env.reset(seed=7)
    positions, total = [obs[:2]], 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step([0.0, 3.0])
        positions.append(obs[:2])
        total += reward
        if terminated or truncated:
            break
    # The adapter seeds the start pose with the first draw of reset(seed)'s generator.
    ref_env = truck.load("push", task_kwargs={"random": 0})
    ref_env.task.random.seed(int(np.random.default_rng(7).integers(2**32)))
    rec = run_trial(
        ref_env,
        PDLeader(ref_env.task.goals, control_timestep=0.1),
        ConstantFollower(0.0, 3.0, "straight"),
        "upper_right",
        record=True,
    )
    # The physics runs in float64; only the observation is rounded to the space's float32.
    assert np.array(positions).dtype == np.float32
    np.testing.assert_array_equal(np.array(positions), rec.path.astype(np.float32))
    assert total == pytest.approx(rec.team_return, abs=1e-9)
    assert info["status"] == rec.status and len(positions) - 1 == rec.steps


def test_follower_observation_never_tells_the_goal():
    _gym()
    from ssrl.adapters.gymnasium_env import TruckFollowerEnv

    firsts, infos = [], []
    for goal in ("up", "right"):
        obs, info = TruckFollowerEnv(goal=goal).reset(seed=3)
        firsts.append(obs)
        infos.append(info["leader_goal"])
    np.testing.assert_array_equal(firsts[0], firsts[1])
    assert infos == ["up", "right"]


def test_goal_per_episode_is_seeded_and_overridable():
    _gym()
    from ssrl.adapters.gymnasium_env import TruckFollowerEnv

    def goals(env, n=12):
        out = [env.reset(seed=0)[1]["leader_goal"]]
        return out + [env.reset()[1]["leader_goal"] for _ in range(n - 1)]

    a, b = goals(TruckFollowerEnv()), goals(TruckFollowerEnv())
    assert a == b and len(set(a)) == 3
    env = TruckFollowerEnv()
    assert env.reset(seed=0, options={"goal": "right"})[1]["leader_goal"] == "right"
    with pytest.raises(ValueError, match="unknown goal 'left'"):
        env.reset(options={"goal": "left"})


def test_gym_env_terminates_at_the_goal_and_refuses_misuse():
    _gym()
    from ssrl.adapters.gymnasium_env import TruckFollowerEnv

    env = TruckFollowerEnv(goals={"near": (0.0, 2.0)})
    env.reset(seed=0)
    while True:
        _, reward, terminated, truncated, info = env.step([0.0, 3.0])
        if terminated or truncated:
            break
    assert (terminated, truncated, info["status"], reward) == (True, False, "goal_reached", 5.0)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step([0.0, 3.0])
    with pytest.raises(ValueError, match="set per episode"):
        TruckFollowerEnv(random=3)
    with pytest.raises(ValueError, match="unknown goal"):
        TruckFollowerEnv(goal="left")


def test_gym_env_renders_the_cart():
    _gym()
    from ssrl.adapters.gymnasium_env import TruckFollowerEnv

    env = TruckFollowerEnv(render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()  # off-screen, with nothing set by hand (EGL on a headless machine)
    assert first.shape == (480, 640, 3) and first.dtype == np.uint8
    assert first.std() > 0  # not a blank image
    for _ in range(20):
        env.step([0.0, 3.0])
    assert not np.array_equal(env.render(), first)  # the cart has moved
    env.close()
    assert env._renderer is None
    assert TruckFollowerEnv().render() is None


def _all_spaces_and_observations():
    from ssrl.adapters.gymnasium_env import TruckFollowerEnv, TruckJointEnv

    follower, joint = TruckFollowerEnv(), TruckJointEnv()
    yield "follower action", follower.action_space, None
    yield "follower observation", follower.observation_space, follower.reset(seed=0)[0]
    yield "joint action", joint.action_space, None
    obs = joint.reset(seed=0)[0]
    for key, box in joint.observation_space.items():
        yield f"joint observation {key}", box, obs[key]
    if pytest.importorskip("pettingzoo"):
        from ssrl.adapters.pettingzoo_env import TruckParallelEnv

        par = TruckParallelEnv()
        obs = par.reset(seed=0)[0]
        for agent in par.possible_agents:
            yield f"{agent} action", par.action_space(agent), None
            yield f"{agent} observation", par.observation_space(agent), obs[agent]
        yield "state", par.state_space, par.state()


def test_every_space_is_float32_and_holds_its_observations():
    _gym()
    for name, space, value in _all_spaces_and_observations():
        assert space.dtype == np.float32, name
        assert space.low.dtype == space.high.dtype == np.float32, name
        if value is not None:
            assert value.dtype == np.float32 and space.contains(value), name


def test_normalized_actions_are_the_task_units_scaled():
    """normalize_actions=True: the action space is [-1, 1] and u drives the cart exactly as
    u * high does without it, in all three adapters."""
    _gym()
    from ssrl.adapters.gymnasium_env import TruckFollowerEnv, TruckJointEnv

    high = np.array([truck.MAX_STEER, truck.MAX_WHEEL_SPEED])
    rng = np.random.default_rng(0)
    units = rng.uniform(-1.0, 1.0, size=(30, 2))
    for cls, width in ((TruckFollowerEnv, 1), (TruckJointEnv, 2)):
        raw, unit = cls(goal="up"), cls(goal="up", normalize_actions=True)
        assert np.all(unit.action_space.low == -1) and np.all(unit.action_space.high == 1)
        assert unit.action_space.shape == raw.action_space.shape
        np.testing.assert_allclose(raw.action_space.high, np.tile(high, width), rtol=1e-7)
        raw.reset(seed=4), unit.reset(seed=4)
        for u in units:
            u = np.tile(u, width)
            o_raw = raw.step(u * np.tile(high, width))[0]
            o_unit = unit.step(u)[0]
            for k in o_raw if isinstance(o_raw, dict) else [slice(None)]:
                np.testing.assert_array_equal(o_raw[k], o_unit[k])
    with pytest.raises(ValueError, match="normalize_actions must be True or False"):
        TruckFollowerEnv(normalize_actions="yes")
    with pytest.raises(ValueError, match=r"action must have shape \(2,\)"):
        TruckFollowerEnv(normalize_actions=True).step([0.0])
    if pytest.importorskip("pettingzoo"):
        from ssrl.adapters.pettingzoo_env import TruckParallelEnv

        raw, unit = TruckParallelEnv(goal="up"), TruckParallelEnv(goal="up", normalize_actions=True)
        assert np.all(unit.action_space("leader").high == 1)
        raw.reset(seed=4), unit.reset(seed=4)
        for u in units:
            o_raw = raw.step({"leader": u * high, "follower": -u * high})[0]
            o_unit = unit.step({"leader": u, "follower": -u})[0]
            np.testing.assert_array_equal(o_raw["leader"], o_unit["leader"])


def test_shimmy_carries_the_raw_task():
    _gym()
    shimmy = pytest.importorskip("shimmy", reason="shimmy is not installed")
    from gymnasium.utils.env_checker import check_env

    env = shimmy.DmControlCompatibilityV0(truck.load("push"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its spaces are unbounded: advice, not failures
        check_env(env)  # raises on a failure
    assert env.action_space.shape == (4,)


# -- PettingZoo ------------------------------------------------------------------------------


def _pz():
    return pytest.importorskip("pettingzoo", reason="the PettingZoo adapter needs ssrl[pettingzoo]")


def test_parallel_env_passes_the_api_and_seed_tests():
    _pz()
    from pettingzoo.test import parallel_api_test, parallel_seed_test

    from ssrl.adapters.pettingzoo_env import TruckParallelEnv

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test only warns about most problems
        parallel_api_test(TruckParallelEnv(), num_cycles=1000)
        parallel_seed_test(TruckParallelEnv, num_cycles=200)


def test_only_the_leader_is_told_its_goal():
    _pz()
    from ssrl.adapters.pettingzoo_env import TruckParallelEnv

    obs = {g: TruckParallelEnv(goal=g).reset(seed=5)[0] for g in ("up", "right")}
    np.testing.assert_array_equal(obs["up"]["follower"], obs["right"]["follower"])
    np.testing.assert_array_equal(obs["up"]["leader"][:5], obs["up"]["follower"])
    assert list(obs["up"]["leader"][7:]) == [1.0, 0.0, 0.0]
    assert list(obs["right"]["leader"][7:]) == [0.0, 0.0, 1.0]
    env = TruckParallelEnv(goal="right")
    o, _ = env.reset(seed=5)
    assert env.observation_space("leader").contains(o["leader"])
    assert env.observation_space("follower").contains(o["follower"])
    assert env.state_space.contains(env.state())


def test_pd_leader_and_a_copying_follower_reach_the_goal_together():
    _pz()
    from ssrl.adapters.pettingzoo_env import TruckParallelEnv

    env = TruckParallelEnv(goal="upper_right")
    obs, _ = env.reset(seed=0)
    leader = PDLeader(env.task.goals)
    steps = 0
    while env.agents:
        x, y, c, s = obs["leader"][:4]
        a = leader.act((x, y), math.atan2(s, c), env.goal_names[int(obs["leader"][7:].argmax())])
        obs, rewards, terms, truncs, infos = env.step({"leader": a, "follower": a})
        steps += 1
    assert terms == {"leader": True, "follower": True}
    assert truncs == {"leader": False, "follower": False}
    assert infos["leader"]["status"] == "goal_reached" and rewards["follower"] == 5.0
    assert steps < 160
    with pytest.raises(RuntimeError, match="call reset"):
        env.step({"leader": a, "follower": a})


def test_parallel_env_renders_the_cart():
    _pz()
    from ssrl.adapters.pettingzoo_env import TruckParallelEnv

    env = TruckParallelEnv(render_mode="rgb_array", camera="overview")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()
    assert TruckParallelEnv().render() is None
