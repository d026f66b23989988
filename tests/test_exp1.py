"""Experiment 1 at reduced scale, and the metrics it reports."""

import json

import numpy as np
import pytest

from ssrl.cli import main
from ssrl.config import ConfigError, from_dict
from ssrl.engine.replay import replay_trial
from ssrl.experiments.detection import detect
from ssrl.experiments.exp1 import Exp1Config, parse_schedule, run_exp1, run_follower
from ssrl.experiments.metrics import (
    delay_stats,
    moving_average,
    recovery_trials,
    situation_map,
)

SMALL = dict(schedule=("up", "right"), trials_per_phase=3, checkpoint_every=2)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp1")
    summary = run_exp1(Exp1Config(**SMALL), out, workers=1, quiet=True)
    return out, summary


def test_run_folder_contents(small_run):
    out, summary = small_run
    for name in ("config.json", "trials.csv", "summary.json", "trajectories.png", "success.png"):
        assert (out / name).exists(), name
    for f in ("ssrl", "single", "single-given", "single-told", "oracle"):
        assert (out / f"follower_{f}.npz").exists()
    lines = (out / "trials.csv").read_text().splitlines()
    assert lines[0].startswith("follower,trial,phase,block,leader_goal,follower_goal,situation")
    assert len(lines) == 1 + 5 * 6
    cfg = json.loads((out / "config.json").read_text())["config"]
    assert from_dict(Exp1Config, cfg) == Exp1Config(**SMALL)
    phases = summary["followers"]["ssrl"]["phases"]
    assert [p["leader_goal"] for p in phases] == ["up", "right"]
    for key in (
        "success_rate",
        "success_last100",
        "recovery_trials",
        "goal_match",
        "n_situations",
        "situation_purity",
    ):
        assert key in phases[0]
    assert summary["followers"]["oracle"]["goal_match"] == 1.0


def test_same_seed_same_results(small_run, tmp_path):
    out, _ = small_run
    run_exp1(Exp1Config(**SMALL), tmp_path, workers=2, quiet=True, figures=False)
    assert (tmp_path / "trials.csv").read_text() == (out / "trials.csv").read_text()
    assert (tmp_path / "summary.json").read_text() == (out / "summary.json").read_text()


def test_resume_equals_uninterrupted(small_run, tmp_path):
    out, _ = small_run
    config = Exp1Config(**SMALL)
    from ssrl.config import to_dict
    from ssrl.experiments.exp1 import prepare_run_dir

    prepare_run_dir(tmp_path, to_dict(config), fresh=False)
    for name in config.followers:
        run_follower(config, name, tmp_path, stop_after=4)  # checkpoint at 4, then "crash"
    run_exp1(config, tmp_path, workers=1, quiet=True, figures=False)
    assert (tmp_path / "trials.csv").read_text() == (out / "trials.csv").read_text()


def test_replay_matches_the_record(small_run):
    out, _ = small_run
    for follower in ("ssrl", "oracle"):
        r = replay_trial(out, follower, 4)
        np.testing.assert_array_equal(r.final_position, r.recorded_final_position)
        np.testing.assert_array_equal(r.path.astype(np.float32), r.recorded_path)


def test_a_different_config_in_the_same_folder_is_refused(small_run):
    out, _ = small_run
    with pytest.raises(ValueError, match="different config"):
        run_exp1(Exp1Config(**{**SMALL, "seed": 5}), out, workers=1, quiet=True)


def test_recovery_trials():
    assert recovery_trials([1] * 60) == 0
    assert recovery_trials([0] * 20 + [1] * 50) == 10  # window 10..59 holds 10 failures
    assert recovery_trials([0] * 60) is None
    assert recovery_trials([1] * 10) is None  # shorter than the window
    # 40 of 50 successes is exactly the 0.8 level.
    assert recovery_trials([0] * 5 + [1] * 40 + [0] * 5 + [1] * 10, window=50) == 0


def test_moving_average_and_situation_map():
    np.testing.assert_allclose(moving_average([1, 0, 1, 1], 2), [1, 0.5, 0.5, 1])
    situation = np.array([0, 0, 1, 1, 1, 2, 2, 2, 0])
    goal = np.array([0, 0, 0, 1, 1, 1, 2, 2, 2])
    assert situation_map(situation, goal, np.ones(9, bool)) == {0: 0, 1: 1, 2: 2}


def test_config_validation():
    assert parse_schedule("1,2,3,1") == ("up", "upper_right", "right", "up")
    with pytest.raises(ConfigError, match="unknown goal '4'"):
        parse_schedule("1,4")
    with pytest.raises(ConfigError, match="trials_per_phase = 0 is outside"):
        Exp1Config(trials_per_phase=0)
    with pytest.raises(ConfigError, match="unknown follower 'mm rl'"):
        Exp1Config(followers=("ssrl", "mm rl"))
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['trials'\]"):
        from_dict(Exp1Config, {"trials": 3})


def test_cli_reports_bad_input(capsys, tmp_path):
    assert main(["exp1", "--schedule", "1,left", "--out", str(tmp_path)]) == 2
    assert "unknown goal 'left'" in capsys.readouterr().err


def test_detection_delay_on_a_known_sequence():
    # Leader goal 0 for 6 steps then 1 for 6; the Follower's belief follows 3 steps late and
    # holds to the end (shorter than the hold: the window's end counts).
    goal = np.array([0] * 6 + [1] * 6)
    belief = np.array([0] * 6 + [0, 0, 0, 1, 1, 1])
    assert detect(belief, goal, [0, 6]).delays == [0.0, 3.0]
    # Never matching before the next switch: undetected.
    assert detect(np.zeros(12, int), goal, [0, 6]).delays == [0.0, float("inf")]
    s = delay_stats([0, 1, 2, 3, float("inf")])
    assert s["median"] == 2.0 and s["p90"] is None and s["undetected"] == 1


def test_switching_blocks_are_planned_and_summarized(tmp_path):
    from ssrl.experiments.exp1 import plan_trials

    config = Exp1Config(
        **{
            **SMALL,
            "switch_every": (1, 2),
            "trials_per_k": 4,
            "mid_trial_trials": 2,
            "followers": ("ssrl", "oracle"),
        }
    )
    plans = plan_trials(config)
    assert [p.block for p in plans].count("k=1") == 4
    k1 = [p.goal for p in plans if p.block == "k=1"]
    assert all(a != b for a, b in zip(k1, k1[1:], strict=False))
    mids = [p for p in plans if p.block == "mid"]
    assert len(mids) == 2 and all(p.switch and p.switch[1] != p.goal for p in mids)
    summary = run_exp1(config, tmp_path, workers=1, quiet=True, figures=False)
    ks = [(e["follower"], e["k"]) for e in summary["switching"]]
    assert ("ssrl", 1) in ks and ("oracle", "mid") in ks
    assert all(len(p["phases"]) == 2 for p in summary["followers"].values())


def test_calibration_separates_the_goals():
    """Each goal's predictor fits its own data better than any other goal's predictor does."""
    from ssrl.studies.calibrate import error_matrix

    goals, m = error_matrix(trials=3, seed=0)
    assert m.shape == (3, 3)
    for j in range(3):
        assert np.argmin(m[:, j]) == j, (goals[j], m[:, j])


def test_report_tables_come_from_the_summaries(small_run):
    from ssrl.experiments.report import exp1_report

    out, summary = small_run
    text = exp1_report([out, out])
    row = next(line for line in text.splitlines() if line.startswith("| oracle | 2 | right"))
    rate = summary["followers"]["oracle"]["phases"][1]["success_last100"]
    assert f"| {rate:.2f} |" in row
    assert row.endswith("| - | - |")  # no recognizer: no purity, no situations
