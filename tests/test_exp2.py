"""Experiment 2's pieces: the Leader's planner, the faster detectors, saving, the runner."""

from __future__ import annotations

import copy
import csv
import math
from dataclasses import replace

import numpy as np
import pytest
from synthetic import drive

from ssrl.config import ConfigError, FollowerConfig
from ssrl.experiments import exp2
from ssrl.followers.base import FollowerObservation, TrialOutcome
from ssrl.followers.cusum import CusumSSRLFollower
from ssrl.followers.mmrl import MMRLFollower
from ssrl.followers.modular import SSRLFollower
from ssrl.followers.registry import build_follower, load_follower
from ssrl.learners.predictors import LinearPredictor
from ssrl.planner import PlannerConfig, QPlanner, simulate_perfect
from ssrl.storage import atomic_savez, atomic_write_json, read_json
from ssrl.tasks import checkpoints as cp

GOALS = dict(cp.MOVES)


# -- planner ----------------------------------------------------------------------------------


def test_planner_learns_the_safe_shortest_path_on_the_lattice():
    lattice = cp.build_lattice()
    pit = lattice.nodes.index((14.0, 0.0))  # R then R ends in pit A
    planner = QPlanner(lattice.successors, lattice.final, PlannerConfig(), seed=0)
    success = simulate_perfect(planner, [pit], episodes=400)
    path = planner.greedy_path()
    assert path[-1] == lattice.final
    assert pit not in path
    assert len(path) == 4  # three moves: the shortest possible
    assert np.mean(success[-100:]) > 0.9  # epsilon has decayed: exploration rarely hurts
    assert np.mean(success[:20]) < np.mean(success[-100:])  # it learned something


def test_planner_never_chooses_a_masked_move():
    lattice = cp.build_lattice()
    planner = QPlanner(lattice.successors, lattice.final, PlannerConfig(epsilon0=1.0), seed=1)
    for node in range(lattice.n_nodes):
        legal = set(lattice.legal(node))
        for _ in range(50):
            move = planner.choose(node)
            assert (move is None and not legal) or move in legal
    with pytest.raises(ValueError, match="masked"):
        planner.update(1, 0, "fail")  # up from (0, 7) leaves the lattice


def test_planner_round_trips_exactly():
    lattice = cp.build_lattice()
    planner = QPlanner(lattice.successors, lattice.final, PlannerConfig(), seed=3)
    simulate_perfect(planner, [], episodes=30)
    again = QPlanner.from_state_dict(planner.state_dict())
    np.testing.assert_array_equal(again.q, planner.q)
    assert [planner.choose(0) for _ in range(20)] == [again.choose(0) for _ in range(20)]


# -- detectors on synthetic dynamics ------------------------------------------------------------


@pytest.fixture(scope="module")
def trained_ssrl():
    f = SSRLFollower(GOALS, FollowerConfig(), 0)
    drive(f, [0] * 400 + [1] * 400 + [0] * 300, seed=0)
    assert f.recognizer.n_situations == 2
    return f


def _first_hit(sits, start, target):
    hit = np.flatnonzero(sits[start:] == target)
    return int(hit[0]) if hit.size else None


def test_cusum_detects_a_return_in_a_few_steps_where_ssrl_lags(trained_ssrl):
    schedule = [0] * 100 + [1] * 200 + [0] * 200
    s_ssrl = drive(copy.deepcopy(trained_ssrl), schedule, seed=1)
    s_cusum = drive(CusumSSRLFollower.from_ssrl(trained_ssrl), schedule, seed=1)
    a, b = s_cusum[99], s_cusum[299]
    assert a != b
    d_cusum = [_first_hit(s_cusum, 100, b), _first_hit(s_cusum, 300, a)]
    d_ssrl = [_first_hit(s_ssrl, 100, b), _first_hit(s_ssrl, 300, a)]
    assert all(d is not None and d <= 3 for d in d_cusum), d_cusum
    # SSRL's averaged error lets a fresh candidate claim the change first (or detection lags).
    assert all(d is None or d > 3 * max(dc, 1) for d, dc in zip(d_ssrl, d_cusum, strict=True))


def test_cusum_has_no_false_alarm_in_a_long_stationary_stretch(trained_ssrl):
    f = CusumSSRLFollower.from_ssrl(trained_ssrl)
    sits = drive(f, [1] * 1500, seed=2)
    assert np.sum(sits[1:] != sits[:-1]) <= 1  # at most the initial move to situation 1


def test_mmrl_weighted_update_is_weighted_ridge_regression():
    rng = np.random.default_rng(0)
    X, y, w = rng.normal(size=(40, 7)), rng.normal(size=(40, 1)), rng.uniform(0, 1, 40)
    p = LinearPredictor(7, 1, 1e-2)
    for xi, yi, wi in zip(X, y, w, strict=True):
        s = math.sqrt(wi)
        p.update(s * xi, s * yi)
    closed = np.linalg.solve(X.T @ (w[:, None] * X) + 1e-2 * np.eye(7), X.T @ (w[:, None] * y))
    np.testing.assert_allclose(p.weights, closed, atol=1e-9)


def test_mmrl_tracks_switches_with_fixed_modules(trained_ssrl):
    f = MMRLFollower.from_ssrl(trained_ssrl)
    sits = drive(f, [0] * 100 + [1] * 100, seed=3)
    assert len(f.modules) == 3 and set(sits.tolist()) <= {0, 1, 2}
    assert sits[99] != sits[150]
    assert abs(f.responsibility.sum() - 1) < 1e-12


# -- saving -----------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", exp2.ALL_FOLLOWERS)
def test_every_follower_round_trips_exactly(kind, trained_ssrl, tmp_path):
    if kind == "ssrl-cusum":
        f = CusumSSRLFollower.from_ssrl(trained_ssrl)
    elif kind == "mmrl":
        f = MMRLFollower.from_ssrl(trained_ssrl)
    elif kind == "ssrl":
        f = copy.deepcopy(trained_ssrl)
    elif kind == "oracle":  # the fair oracle: the trained SSRL's tables, told the move
        f = exp2.told_oracle_from(trained_ssrl)
    else:
        f = build_follower(exp2.EXP2_FOLLOWERS.get(kind, kind), GOALS, FollowerConfig(), 5)
    if hasattr(f, "give_goal"):
        f.give_goal("right")  # not the default first goal: the saved goal must come back
    schedule = [0] * 30 + [1] * 30
    oracle = f.listens  # oracle, oracle-own, single-told
    if not oracle:  # the oracle needs the explicit channel to act
        drive(f, schedule, seed=4)
    atomic_savez(tmp_path / "f.npz", f.state_dict())
    g = load_follower(tmp_path / "f.npz")
    assert type(g) is type(f)
    a, b = f.state_dict(), g.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    if oracle:
        return
    assert drive(f, schedule, seed=5).tolist() == drive(g, schedule, seed=5).tolist()


# -- metrics ----------------------------------------------------------------------------------


def test_switch_metrics_counts_delays_and_false_switches():
    # One episode, two segments: move U (0) for 10 steps, then R (2) for 10 steps.
    move = np.array([0] * 10 + [2] * 10)
    seg = np.array([0] * 10 + [1] * 10)
    goal = np.array([0] * 10 + [0, 0, 0, 2, 2, 1, 2, 2, 2, 2])  # detects after 3, then a blip
    steps = {
        "step_offsets": np.array([0, 20]),
        "leader_move": move,
        "segment": seg,
        "goal": goal,
        "situation": goal,
        "situation_goal": goal,
    }
    m = exp2.switch_metrics(steps, recognizes=False)
    # R from step 13 holds only 2 steps; from 16 it holds to the segment's end: delay 6.
    assert m["detection_delay_median"] == 6
    assert m["n_switches"] == 1
    # Changes: 0->2 at 13 and 1->2 at 16 go to the Leader's move (never false); 2->1 at 15
    # leaves it: 1 false switch per 20 steps.
    assert m["false_switch_rate"] == pytest.approx(5.0)


def _one_episode(move: np.ndarray, seg: np.ndarray, goal: np.ndarray) -> dict:
    return {
        "step_offsets": np.array([0, len(move)]),
        "leader_move": move,
        "segment": seg,
        "goal": goal,
        "situation": goal,
        "situation_goal": goal,
    }


# The Leader's moves for the next three tests: U, R, U, R in segments of 10, 15, 5, 10 steps.
_MOVES = np.repeat([0, 2, 0, 2], [10, 15, 5, 10])
_SEGS = np.repeat([0, 1, 2, 3], [10, 15, 5, 10])


@pytest.mark.parametrize("recognizes", [False, True])
def test_a_follower_that_changes_with_the_leader_has_no_false_switch(recognizes):
    m = exp2.switch_metrics(_one_episode(_MOVES, _SEGS, _MOVES.copy()), recognizes)
    assert m["n_switches"] == 3 and m["undetected_switches"] == 0
    assert m["detection_delay_median"] == 0 and m["detection_delay_p90"] == 0
    assert m["false_switch_rate"] == 0.0


def test_a_follower_that_never_changes_detects_nothing_and_switches_never():
    # It believes UR (1) throughout, a move the Leader never makes here.
    m = exp2.switch_metrics(_one_episode(_MOVES, _SEGS, np.ones(40, np.int64)), False)
    assert m["n_switches"] == 3 and m["undetected_switches"] == 3
    assert m["detection_delay_median"] is None
    assert m["false_switch_rate"] == 0.0


def test_a_follower_that_flips_every_10_steps_has_the_rate_counted_by_hand():
    # Goal U for steps 0-9, R for 10-19, U for 20-29, R for 30-39: changes at 10, 20 and 30.
    goal = np.repeat([0, 2, 0, 2], 10)
    m = exp2.switch_metrics(_one_episode(_MOVES, _SEGS, goal), False)
    # Switches at 10 (to R: the goal is R from 10), 25 (to U: the goal has been U since 20)
    # and 30 (to R: the goal is R from 30): all three detected at delay 0, at steps 10, 25, 30.
    # Of the changes at 10, 20 and 30, the one at 20 is no detection: 1 false switch in 40
    # steps = 2.5 per 100 steps.
    assert m["n_switches"] == 3 and m["undetected_switches"] == 0
    assert m["detection_delay_median"] == 0
    assert m["false_switch_rate"] == pytest.approx(2.5)


def _recognizer_episode(situation: np.ndarray, belief: np.ndarray) -> dict:
    steps = _one_episode(_MOVES, _SEGS, belief)
    steps.update(situation=situation, situation_goal=belief)
    return steps


def test_a_perfect_recognizer_has_purity_1_and_one_situation_per_move():
    # Situation 5 whenever the Leader moves U, 7 whenever R; each stands for that move.
    situation = np.where(_MOVES == 0, 5, 7)
    m = exp2.switch_metrics(_recognizer_episode(situation, _MOVES.copy()), recognizes=True)
    assert m["situation_purity"] == 1.0
    assert m["situations_used_per_move"] == {"U": 1, "R": 1}
    assert m["situation_nmi"] == pytest.approx(1.0)


def test_a_recognizer_always_wrong_has_purity_0():
    # It believes UR (1) at every step, a move the Leader never makes here. Under U it
    # selects situation 3 (steps 0-4, 25-29) and 8 (steps 5-9), under R always 4.
    situation = np.where(_MOVES == 0, 3, 4)
    situation[5:10] = 8
    m = exp2.switch_metrics(_recognizer_episode(situation, np.ones(40, np.int64)), True)
    assert m["situation_purity"] == 0.0
    assert m["situations_used_per_move"] == {"U": 2, "R": 1}


def test_a_follower_without_a_recognizer_has_no_situation_purity_or_use():
    m = exp2.switch_metrics(_one_episode(_MOVES, _SEGS, _MOVES.copy()), recognizes=False)
    assert m["situation_purity"] is None and m["situation_nmi"] is None
    assert "situations_used_per_move" not in m


# -- the runner, end to end at a tiny scale --------------------------------------------------


def test_exp2_runs_end_to_end(tmp_path):
    exp1_dir = tmp_path / "exp1"
    exp1_dir.mkdir()
    for kind in dict.fromkeys(exp2.BASE_FILE.values()):
        f = build_follower(kind, GOALS, FollowerConfig(), 0)
        atomic_savez(exp1_dir / f"follower_{kind}.npz", f.state_dict())
    out = tmp_path / "run"
    rc = exp2.exp2_main(str(exp1_dir), 0, str(out), 2, ",".join(exp2.ALL_FOLLOWERS), 1, False)
    assert rc == 0
    with open(out / "trials.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * len(exp2.ALL_FOLLOWERS)
    summary = read_json(out / "summary.json")
    for name in exp2.ALL_FOLLOWERS:
        f = summary["followers"][name]
        for key in ("success_rate", "success_last100", "learning_curve"):
            assert key in f
        # The belief is timed only where it is inferred (as in Exp1): a recognizer's situation
        # or the ideal observer's posterior; told and single Followers have none to time.
        timed = name in exp2.RECOGNIZERS or name.startswith("ideal-observer")
        for key in ("detection_delay_median", "detection_delay_p90", "false_switch_rate"):
            assert (key in f) == timed, (name, key)
        assert (out / f"follower_{name}.npz").exists()
    assert (out / "trajectories.png").stat().st_size > 0
    assert (out / "success.png").stat().st_size > 0
    # A folder holding another config's run is refused.
    with pytest.raises(ValueError, match="different config"):
        exp2.exp2_main(str(exp1_dir), 1, str(out), 2, "ssrl", 1, False)
    # `ssrl summarize` recomputes the same summary.json from the run's files.
    from ssrl import cli

    before = (out / "summary.json").read_bytes()
    assert cli.main(["summarize", str(out)]) == 0
    assert (out / "summary.json").read_bytes() == before
    assert summary["followers"]["ssrl"]["situation_nmi"] is None or (
        0.0 <= summary["followers"]["ssrl"]["situation_nmi"] <= 1.0
    )
    assert 0.0 <= summary["followers"]["ssrl"]["situation_purity"] <= 1.0
    assert set(summary["followers"]["ssrl"]["situations_used_per_move"]) <= {"U", "UR", "R"}
    assert summary["followers"]["single"]["situation_purity"] is None
    assert "1%" in summary["situation_definition"]


def test_a_checkpoint_stores_from_dir_relative_and_an_older_absolute_one_resumes(tmp_path):
    """The checkpoint's config is the one config.json stores: no absolute path in the run
    folder. A checkpoint written before that (its from_dir absolute) still resumes."""
    import json

    from ssrl.engine import runs
    from ssrl.experiments.exp2 import EXP2, load_config
    from ssrl.storage import load_npz

    exp1_dir = tmp_path / "exp1"
    exp1_dir.mkdir()
    f = build_follower("ssrl", GOALS, FollowerConfig(), 0)
    atomic_savez(exp1_dir / "follower_ssrl.npz", f.state_dict())
    out = tmp_path / "run"
    # 3 episodes, checkpoints every 2: one checkpoint left mid-run and one at the end.
    assert exp2.exp2_main(str(exp1_dir.resolve()), 0, str(out), 3, "ssrl", 1, False, 2, True) == 0
    path = runs.checkpoint_path(out, "ssrl")
    d = load_npz(path)
    header = json.loads(str(d["checkpoint"]))
    assert header["config"]["from_dir"] == "../exp1"
    assert str(tmp_path) not in str(d["checkpoint"])
    config = load_config(out)
    assert EXP2.load_checkpoint(out, "ssrl", config)[0] == 3
    # The same checkpoint as an older version wrote it: the absolute path still compares equal.
    header["config"]["from_dir"] = str(exp1_dir.resolve())
    atomic_savez(path, {**d, "checkpoint": np.array(json.dumps(header))})
    assert EXP2.load_checkpoint(out, "ssrl", config)[0] == 3
    # Another Exp1 folder is another config.
    header["config"]["from_dir"] = str(tmp_path / "other")
    atomic_savez(path, {**d, "checkpoint": np.array(json.dumps(header))})
    with pytest.raises(runs.CheckpointError, match="another config"):
        EXP2.load_checkpoint(out, "ssrl", config)


def test_lattice_follower_shifts_into_the_checkpoint_frame():
    seen = []

    class Probe:
        name, listens = "probe", False

        def begin_trial(self, trial):
            pass

        def act(self, obs):
            seen.append(obs.position.copy())
            return 0.0, 0.0

        def end_trial(self, obs, outcome):
            seen.append(obs.position.copy())

        def info(self):
            return {}

    f = exp2.LatticeFollower(Probe(), cp.build_lattice().nodes)
    f.begin_trial(0)
    f.act(FollowerObservation(np.array([6.3, 0.2]), 0.0, 0.0, 0))
    f.end_trial(FollowerObservation(np.array([6.8, 2.0]), 0.0, 0.0, 1), TrialOutcome(1, 1, "x"))
    np.testing.assert_allclose(seen[0], [-0.7, 0.2])
    np.testing.assert_allclose(seen[1], [-0.2, 2.0])  # same frame for the whole segment


def test_the_fair_oracle_acts_with_a_copy_of_the_trained_ssrl_tables(tmp_path):
    ssrl = build_follower("ssrl", GOALS, FollowerConfig(), 0)
    for i, q in enumerate(ssrl.q):  # make the tables tell apart from fresh ones
        q._values[:] = np.arange(q._values.size).reshape(q._values.shape) * (i + 1)
    own = build_follower("oracle", GOALS, FollowerConfig(), 0)
    atomic_savez(tmp_path / "follower_ssrl.npz", ssrl.state_dict())
    atomic_savez(tmp_path / "follower_oracle.npz", own.state_dict())
    config = exp2.Exp2Config(followers=("oracle", "oracle-own"), from_dir=str(tmp_path))
    fair = exp2.follower_from_exp1("oracle", tmp_path, config)
    assert fair.listens and fair.name == "oracle"
    for a, b in zip(fair.q, ssrl.q, strict=True):
        np.testing.assert_array_equal(a.values, b.values)
    fair.q[0]._values[0, 0] += 1.0  # a copy: it learns on its own
    assert fair.q[0].values[0, 0] != ssrl.q[0].values[0, 0]
    kept = exp2.follower_from_exp1("oracle-own", tmp_path, config)
    assert kept.listens
    for a, b in zip(kept.q, own.q, strict=True):
        np.testing.assert_array_equal(a.values, b.values)
    exp2.check_from_dir(config)  # both files found
    # An Exp1 trained under other conditions than this Exp2's is refused by name.
    atomic_write_json(
        tmp_path / "config.json", {"experiment": "exp1", "config": {"task_kwargs": {}}}
    )
    exp2.check_from_dir(config)
    released = replace(config, task_kwargs={"release_after": 2.0})
    with pytest.raises(
        ConfigError, match=r'trained under task_kwargs \{\}, .*"release_after": 2.0'
    ):
        exp2.check_from_dir(released)
    # The release clock: the same task where no Exp1 trial switched midway, not otherwise.
    trained = {"release_after": 2.0}
    shown = replace(config, task_kwargs={"release_after": 2.0, "release_clock": "goal"})
    for mid, refused in ((0, False), (150, True)):
        atomic_write_json(
            tmp_path / "config.json",
            {"experiment": "exp1", "config": {"task_kwargs": trained, "mid_trial_trials": mid}},
        )
        if refused:
            with pytest.raises(ConfigError, match="release_clock"):
                exp2.check_from_dir(shown)
        else:
            exp2.check_from_dir(shown)


def test_a_follower_that_keeps_no_state_needs_no_exp1_file(tmp_path):
    """`straight` learns nothing, so Exp1 saves no file for it; Exp2 builds it afresh, and a
    Follower that does keep state is still refused without its file."""
    from ssrl.followers.fixed import StraightFollower

    config = exp2.Exp2Config(followers=("straight",), from_dir=str(tmp_path))
    exp2.check_from_dir(config)
    f = exp2.follower_from_exp1("straight", tmp_path, config)
    assert isinstance(f, StraightFollower)
    with pytest.raises(FileNotFoundError, match="no trained follower_reactive.npz"):
        exp2.check_from_dir(replace(config, followers=("straight", "reactive")))


def test_the_reactive_and_random_followers_start_from_their_exp1_state(tmp_path):
    """Ours that are not modular learners are built as Exp1 built them and given the state
    they saved there, as a user's Follower is (they are not in the learners' file format)."""
    from ssrl.followers.reactive import HoldReactiveFollower

    hold = build_follower("reactive-hold", GOALS, FollowerConfig(), 0)
    rand = build_follower("random", GOALS, FollowerConfig(), 0)
    rand.rng.random(5)  # a stream moved on from its seed
    atomic_savez(tmp_path / "follower_reactive-hold.npz", hold.state_dict())
    atomic_savez(tmp_path / "follower_random.npz", rand.state_dict())
    config = exp2.Exp2Config(followers=("reactive-hold", "random"), from_dir=str(tmp_path))
    exp2.check_from_dir(config)
    f = exp2.follower_from_exp1("reactive-hold", tmp_path, config)
    assert isinstance(f, HoldReactiveFollower)
    for k, v in hold.state_dict().items():
        np.testing.assert_array_equal(f.state_dict()[k], v)
    r = exp2.follower_from_exp1("random", tmp_path, config)
    assert r.rng.random() == rand.rng.random()
    out = tmp_path / "run"
    assert exp2.exp2_main(str(tmp_path), 0, str(out), 1, "reactive-hold,random", 1, False) == 0
