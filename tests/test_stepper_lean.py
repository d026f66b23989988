"""The stepper's lean path against the path through dm_control's `Environment.step`.

Two copies of each task, one stepped lean and one through `env.step`, get the same random
actions and goal changes over a few hundred control steps, with a blow-up (MuJoCo warns:
`PhysicsError`) and a non-finite reward injected on the way; every observation, reward,
discount, step type, fault message and the whole physics state must agree bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from ssrl.engine.stepper import StepBuffer, Stepper
from ssrl.leader import PDLeader
from ssrl.tasks import checkpoints, truck

# Every condition at once: the task's own before/after-step work (the Leader letting go,
# its delayed commands, the Follower's noise draws) runs inside the lean step too.
CONDITIONS = {
    "authority": 0.7,
    "leader_duty": 0.5,
    "dropout_window": 0.5,
    "yaw_rate_noise": 0.05,
    "position_reading_noise": 0.02,
    "leader_delay": 2,
}


def _make(kind: str):
    if kind in ("truck", "truck-conditioned"):
        extra = CONDITIONS if kind == "truck-conditioned" else {}
        env = truck.load("push", task_kwargs={"random": 3, **extra})
        goals = env.task.goals
    else:
        env = checkpoints.load(task_kwargs={"random": 3, "segment_time_limit": 6.0})
        goals = {str(i): xy for i, xy in enumerate(env.task.lattice.nodes)}
    return env, goals


def _state(env) -> bytes:
    d = env.physics.data
    return b"".join(
        np.asarray(a).tobytes() for a in (d.qpos, d.qvel, d.act, d.ctrl, d.sensordata, d.time)
    )


def _timestep_bytes(ts) -> tuple:
    obs = tuple(
        (k, np.asarray(v).dtype.str, np.asarray(v).tobytes()) for k, v in ts.observation.items()
    )
    return (int(ts.step_type), repr(ts.reward), repr(ts.discount), obs)


@pytest.mark.parametrize("kind", ["truck", "truck-conditioned", "checkpoints"])
def test_lean_path_equals_env_step_bit_for_bit(kind, monkeypatch):
    (env_a, goals), (env_b, _) = _make(kind), _make(kind)
    names = list(goals)
    a = Stepper(env_a, PDLeader(goals, control_timestep=0.1), StepBuffer({}), lean=True)
    b = Stepper(env_b, PDLeader(goals, control_timestep=0.1), StepBuffer({}), lean=False)
    assert a.lean and not b.lean
    rng = np.random.default_rng(7)
    # (trial, step) -> fault: a blow-up MuJoCo warns about, and a NaN reward (no exception).
    faults = {(1, 4): "blow-up", (3, 9): "nan"}
    total, faulted = 0, []
    for trial in range(6):
        goal = names[rng.integers(len(names))]
        if kind != "checkpoints":
            env_a.task.set_goal(goal), env_b.task.set_goal(goal)
        else:
            node = int(rng.integers(1, len(names)))
            env_a.task.set_subgoal(node), env_b.task.set_subgoal(node)
            goal = str(node)
        assert a.reset() == b.reset() is True
        assert _timestep_bytes(a.timestep) == _timestep_bytes(b.timestep)
        step = 0
        while not a.last():
            assert not b.last()
            oa, ob = a.observe(step, "m"), b.observe(step, "m")
            assert oa.position.tobytes() == ob.position.tobytes()
            assert (repr(oa.heading), repr(oa.yaw_rate), oa.step, oa.message) == (
                repr(ob.heading),
                repr(ob.yaw_rate),
                ob.step,
                ob.message,
            )
            if kind != "checkpoints" and rng.random() < 0.05:  # the Leader changes its mind
                goal = names[rng.integers(len(names))]
                env_a.task.set_goal(goal), env_b.task.set_goal(goal)
            action = rng.uniform(-1.5, 1.5, size=2) * (truck.MAX_STEER, truck.MAX_WHEEL_SPEED)
            fault = faults.get((trial, step))
            if fault == "blow-up":
                env_a.physics.data.qvel[:] = 1e30
                env_b.physics.data.qvel[:] = 1e30
            elif fault == "nan":  # this step's reward only (eq. 19's kappa (1 - d) outside)
                for env in (env_a, env_b):
                    monkeypatch.setattr(env.task, "kappa", float("nan"))
            ok_a, ok_b = a.step(oa, goal, action), b.step(ob, goal, action)
            monkeypatch.undo()
            assert ok_a == ok_b and a.fault == b.fault
            assert _state(env_a) == _state(env_b)
            assert a.steps == b.steps and repr(a.team_return) == repr(b.team_return)
            if not ok_a:
                faulted.append((trial, step, a.fault))
                # The last finite step's cart view survives the fault on both paths.
                assert a.observe(step).position.tobytes() == b.observe(step).position.tobytes()
                assert a.position.tobytes() == b.position.tobytes()
                break
            assert a.last() == b.last()
            assert _timestep_bytes(a.timestep) == _timestep_bytes(b.timestep)
            step += 1
        total += step
        pa, pb = a.buffer.view()["path"], b.buffer.view()["path"]
        assert pa.tobytes() == pb.tobytes()
        assert env_a.task.status == env_b.task.status
    assert total >= 200
    assert [f[:2] for f in faulted] == [(1, 4), (3, 9)]
    assert "PhysicsError" in faulted[0][2] and faulted[1][2] == "non-finite reward nan"


def test_lean_is_refused_without_cart_reading():
    class Wrapped:
        def __init__(self, env):
            self._env = env

        def __getattr__(self, name):
            return getattr(self._env, name)

    env = truck.load("push", task_kwargs={"random": 0})
    leader = PDLeader(env.task.goals)
    assert not Stepper(Wrapped(env), leader).lean  # a wrapper steps through its own step()
    with pytest.raises(ValueError, match="lean path"):
        Stepper(Wrapped(env), leader, lean=True)


def test_push_lean_step_is_the_task_calls_it_fuses():
    """`Push.lean_step` against `before_step`, the physics, `after_step`, `get_reward`,
    `get_termination` and `cart_reading` called one by one on a copy of the same state; at the
    step limit the environment never asks for the termination, so neither does lean_step
    (the status stays "running" even with the cart inside the goal)."""
    action = np.array([0.1, 2.0, -0.2, 3.0])
    for inside in (False, True):
        for at_limit in (False, True):
            (a, _), (b, _) = _make("truck"), _make("truck")
            for env in (a, b):
                env.reset()
                if inside:  # the cart 0.3 m from the active goal: this step ends in it
                    gx, gy = env.task.goals[env.task.goal]
                    env.physics.set_pose(gx - 0.3, gy, 0.0)
            reward, termination, reading = a.task.lean_step(
                action, a.physics, a._n_sub_steps, at_limit
            )
            b.task.before_step(action, b.physics)
            b.physics.step(b._n_sub_steps)
            b.task.after_step(b.physics)
            assert repr(reward) == repr(b.task.get_reward(b.physics))
            assert repr(reading) == repr(b.task.cart_reading(b.physics))
            if at_limit:
                assert termination is None and a.task.status == "running"
            else:
                assert repr(termination) == repr(b.task.get_termination(b.physics))
                assert a.task.status == b.task.status
                assert a.task.status == ("goal_reached" if inside else "running")
            assert _state(a) == _state(b)
