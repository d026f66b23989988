"""Experiment 2's arena: the lattice, pits that trap, flat ground like Exp1's, the episode."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ssrl.studies.physics import drive_path
from ssrl.tasks import checkpoints as cp
from ssrl.tasks import truck


@pytest.fixture(scope="module")
def env():
    return cp.load(task_kwargs={"random": 0})


def _run(physics, action, seconds):
    physics.set_control(np.asarray(action, dtype=np.float64))
    for _ in range(round(seconds / physics.model.opt.timestep)):
        physics.step()


def test_lattice_reaches_the_final_goal_by_three_paths():
    lattice = cp.build_lattice()
    assert lattice.nodes[0] == (0.0, 0.0) and lattice.nodes[lattice.final] == cp.FINAL_GOAL
    paths = []

    def walk(node, moves):
        if node == lattice.final:
            paths.append("".join("U?R"[m] for m in moves))
            return
        for m in lattice.legal(node):
            walk(lattice.successors[node][m], moves + [m])

    walk(0, [])
    assert sorted(paths) == ["RRU", "RUR", "URR"]
    # Every move is an Exp1 offset, so the Follower's goals are checkpoint + U/UR/R.
    for node, row in enumerate(lattice.successors):
        for m, nxt in enumerate(row):
            if nxt >= 0:
                d = np.subtract(lattice.nodes[nxt], lattice.nodes[node])
                np.testing.assert_allclose(d, cp.MOVES[cp.MOVE_NAMES[m]], atol=1e-5)


def test_ground_covers_the_arena_except_the_pits():
    arena = ((-7.0, 21.0), (-7.0, 15.0))
    boxes = cp._ground_boxes(arena, list(cp.PITS.values()))
    rng = np.random.default_rng(0)
    for x, y in rng.uniform((-7, -7), (21, 15), size=(4000, 2)):
        covering = sum(x0 <= x <= x1 and y0 <= y <= y1 for x0, x1, y0, y1 in boxes)
        if cp.pit_at((x, y)) is None:
            assert covering >= 1, (x, y)
        else:
            inside = [
                x0 < x < x1 and y0 < y < y1 for x0, x1, y0, y1 in boxes
            ]  # no box reaches into a pit
            assert not any(inside), (x, y)


def test_pit_traps_the_cart(env):
    physics = env.physics
    physics.set_pose(6.0, 0.0, 0.0)  # facing pit A
    _run(physics, [0.0, 3.0, 0.0, 3.0], 8.0)
    assert physics.height() < cp.CLIFF_DEPTH
    # Full reverse, then steering hard either way: it never gets back onto the ground.
    for steer in (0.0, 0.7, -0.7):
        _run(physics, [steer, -3.0, steer, -3.0], 5.0)
        assert physics.height() < cp.CLIFF_DEPTH
    x0, x1, y0, y1 = cp.PITS["A"]
    x, y = physics.position()
    assert x0 - 0.8 < x < x1 and y0 < y < y1


@pytest.mark.parametrize("theta", [0.2, -0.5])
def test_flat_ground_follows_the_bicycle_model(env, theta):
    """As tests/test_truck_physics.py on the plane: 1 % on the yaw rate, here on the boxes,
    starting across a seam between two of them (x = 7.7 at y = 4)."""
    physics = env.physics
    physics.set_pose(7.0, 4.0, 0.0)
    _run(physics, [theta, 3.0, theta, 3.0], 4.0)
    predicted = truck.WHEEL_RADIUS * physics.wheel_speed() * math.tan(physics.steering_angle())
    assert physics.yaw_rate() == pytest.approx(predicted / truck.WHEELBASE, rel=0.01, abs=1e-4)
    assert abs(physics.height()) < 1e-3


def test_straight_run_across_seams_stays_level(env):
    physics = env.physics
    physics.set_pose(5.0, 4.0, 0.0)  # crosses the seams at x = 7.7 and 10.2
    _run(physics, [0.0, 3.0, 0.0, 3.0], 14.0)
    assert physics.position()[0] > 10.5
    assert abs(physics.height()) < 1e-3
    assert abs(physics.heading()) < 0.01


def test_checkpoints_do_not_end_the_episode_and_the_final_goal_does(env):
    status, reached, _ = drive_path(env, [0, 2, 2])  # U R R
    lattice = env.task.lattice
    assert status == "final_reached"
    assert [lattice.nodes[n] for n in reached] == [(0.0, 7.0), (7.0, 7.0)]


def test_right_then_right_falls_into_the_cliff(env):
    status, reached, positions = drive_path(env, [2, 2, 0])
    assert status == "cliff" and reached == [env.task.lattice.nodes.index((7.0, 0.0))]
    assert cp.pit_at(positions[-1]) == "A" or positions[-1][0] > cp.PITS["A"][0] - 0.8


@pytest.mark.parametrize("moves", [[0, 2, 2], [2, 0, 2]])
def test_a_follower_that_never_notices_the_turn_is_pulled_into_a_pit(env, moves):
    status, reached, positions = drive_path(env, moves, lag=None)
    assert status == "cliff" and len(reached) == 1  # on its first turn
    x, y = positions[-1]
    assert (x > 7.5 and y < 2.5) if moves[0] == 2 else (y > 7.5 and x < 2.5)  # pit A / pit B
    ok, _, _ = drive_path(env, moves, lag=0)
    assert ok == "final_reached"


def test_same_seed_same_episode_bit_for_bit():
    out = []
    for _ in range(2):
        e = cp.load(task_kwargs={"random": 7})
        e.task.set_subgoal(1)
        ts = e.reset()
        rng = np.random.default_rng(0)
        path = []
        for _ in range(120):
            ts = e.step(rng.uniform(-1, 1, 4) * [0.78, 3, 0.78, 3])
            path.append(ts.observation["position"].copy())
        out.append(np.array(path))
    np.testing.assert_array_equal(out[0], out[1])


def test_segment_time_limit_ends_the_episode():
    e = cp.load(task_kwargs={"random": 0, "segment_time_limit": 2.0})
    e.reset()
    e.task.set_subgoal(1)
    n = 0
    ts = None
    while ts is None or not ts.last():
        ts = e.step([0.0, 0.0, 0.0, 0.0])
        n += 1
    assert e.task.status == "time_limit" and n == 20


def test_load_refuses_unknown_arguments():
    with pytest.raises(ValueError, match="unknown"):
        cp.load(task_kwargs={"goal": "up"})
