"""`ssrl sweep`: seeds, statistics over seeds, the local pool, failures, resuming, Ray."""

import io
import json
import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from ssrl.config import FollowerConfig, to_dict
from ssrl.engine.progress import SeedProgress, compact_seeds
from ssrl.experiments.exp1 import Exp1Config, run_exp1
from ssrl.experiments.sweep import (
    EXIT_ALL_FAILED,
    EXIT_OK,
    EXIT_SOME_FAILED,
    EXPERIMENTS,
    SweepError,
    SweepInterrupted,
    _band,
    _drive,
    aggregate,
    exit_code,
    parse_seeds,
    run_sweep,
    sweep_main,
    t_interval,
)
from ssrl.followers.scripted import ConstantFollower

TINY = dict(trials_per_phase=2, followers=("ssrl", "oracle"))
T_975_2 = 4.302652729911275  # Student-t 97.5 % quantile, 2 degrees of freedom (tables)


def test_parse_seeds():
    assert parse_seeds("0-3") == (0, 1, 2, 3)
    assert parse_seeds("0,3,7") == (0, 3, 7)
    assert parse_seeds(" 0-3, 8 ") == (0, 1, 2, 3, 8)
    assert parse_seeds("5") == (5,)
    assert parse_seeds([2, 4]) == (2, 4)
    assert compact_seeds([8, 0, 1, 2, 3, 5]) == "0-3,5,8" and compact_seeds([]) == "none"
    for bad, message in [
        ("", "no seeds"),
        ("0-", "bad item '0-'"),
        ("a", "bad item 'a'"),
        ("-1", "seed -1 in '-1' is outside 0..4294967295"),
        ("1.5", "bad item '1.5'"),
        ("0-3-5", "bad item"),
        ("5-3", "runs backwards; write 3-5"),
        ("0-3,2", "seed 2 appears twice"),
        (f"{2**32}", "outside 0..4294967295"),
        ("0-100000", "more than 100000 items"),
    ]:
        with pytest.raises(SweepError, match=message):
            parse_seeds(bad)


def test_t_interval_is_the_student_t_interval():
    s = t_interval([0.2, 0.4, 0.9])
    std = math.sqrt(((0.2 - 0.5) ** 2 + (0.4 - 0.5) ** 2 + (0.9 - 0.5) ** 2) / 2)
    half = T_975_2 * std / math.sqrt(3)
    assert s["n"] == 3 and s["mean"] == pytest.approx(0.5) and s["std"] == pytest.approx(std)
    assert (s["ci_low"], s["ci_high"]) == pytest.approx((0.5 - half, 0.5 + half))
    one = t_interval([0.7, None])
    assert (one["n"], one["mean"], one["ci_low"]) == (1, 0.7, None)
    assert t_interval([None])["mean"] is None
    mean, lo, hi = _band(np.array([[0.0, 1.0], [1.0, 1.0], [0.5, 1.0]]))
    np.testing.assert_allclose(mean, [0.5, 1.0])
    np.testing.assert_allclose(hi - mean, [T_975_2 * 0.5 / math.sqrt(3), 0.0])
    np.testing.assert_allclose(lo, 2 * mean - hi)


def _summary(recovery, purity, success):
    def phase(p, goal, with_purity):
        entry = {
            "phase": p,
            "leader_goal": goal,
            "success_last100": success,
            "success_rate": success,
            "goal_match": 1.0,
            "recovery_trials": recovery,
        }
        if with_purity:
            entry["situation_purity"] = purity
        return entry

    return {
        "followers": {
            "ssrl": {"phases": [phase(0, "up", True), phase(1, "right", True)]},
            "single": {"phases": [phase(0, "up", False), phase(1, "right", False)]},
        }
    }


def test_aggregate_counts_seeds_that_never_recovered():
    summaries = {
        0: _summary(10, 0.9, 1.0),
        1: _summary(None, None, 0.0),
        2: _summary(20, 0.7, 0.5),
    }
    agg = aggregate(EXPERIMENTS["exp1"], summaries, ["ssrl", "single"])
    first = agg["ssrl"]["phases"][0]
    assert (first["phase"], first["leader_goal"]) == (0, "up")
    assert first["recovery_trials"]["n"] == 2 and first["recovery_trials"]["mean"] == 15
    assert first["recovery_trials"]["never_recovered"] == 1
    assert first["situation_purity"]["mean"] == pytest.approx(0.8)
    assert first["situation_purity"]["not_measured"] == 1
    assert first["success_last100"]["n"] == 3 and first["success_last100"]["mean"] == 0.5
    assert "situation_purity" not in agg["single"]["phases"][0]
    assert [p["leader_goal"] for p in agg["single"]["phases"]] == ["up", "right"]


def test_exit_codes():
    assert exit_code({"completed_seeds": [0, 1], "failed_seeds": {}}) == EXIT_OK == 0
    assert exit_code({"completed_seeds": [0], "failed_seeds": {"1": {}}}) == EXIT_SOME_FAILED
    assert exit_code({"completed_seeds": [], "failed_seeds": {"1": {}}}) == EXIT_ALL_FAILED
    assert len({EXIT_OK, EXIT_SOME_FAILED, EXIT_ALL_FAILED, 2}) == 4  # 2: the CLI's bad input


def test_bad_input_is_refused_before_anything_runs(tmp_path):
    with pytest.raises(SweepError, match="unknown experiment 'exp9'.*sweeps run: exp1, exp2"):
        run_sweep("exp9", "0-1", tmp_path)
    with pytest.raises(SweepError, match="unknown backend 'dask'"):
        run_sweep("exp1", "0", tmp_path, backend="dask")
    with pytest.raises(SweepError, match="needs --backend ray"):
        run_sweep("exp1", "0", tmp_path, address="auto")
    with pytest.raises(SweepError, match="workers must be >= 1"):
        run_sweep("exp1", "0", tmp_path, workers=0)
    with pytest.raises(SweepError, match="cannot import 'no_such_module'"):
        run_sweep("exp1", "0", tmp_path, followers=("no_such_module:make",))
    with pytest.raises(ValueError, match="trials_per_phase = 0"):
        run_sweep("exp1", "0", tmp_path, trials_per_phase=0)
    with pytest.raises(SweepError, match="a sweep of exp1 does not take episodes, from_dir"):
        run_sweep("exp1", "0", tmp_path, episodes=3, from_dir=tmp_path)
    with pytest.raises(SweepError, match="--from and --exp1-sweep both"):
        run_sweep("exp2", "0", tmp_path / "a", from_dir=tmp_path, exp1_sweep=tmp_path / "b")
    with pytest.raises(SweepError, match="--from shares a trained Exp1 run; trials_per_phase"):
        run_sweep("exp2", "0", tmp_path / "a", from_dir=tmp_path, trials_per_phase=3)
    with pytest.raises(SweepError, match=r"--from .*no trained follower_ssrl\.npz"):
        run_sweep("exp2", "0", tmp_path / "a", from_dir=tmp_path, followers=("ssrl",))
    with pytest.raises(SweepError, match="start from Exp1's single, which the Exp1 follower"):
        run_sweep("exp2", "0", tmp_path / "a", followers=("single",), exp1_followers=("ssrl",))
    with pytest.raises(SweepError, match="cannot import 'no_such_module'"):
        run_sweep("exp2", "0", tmp_path / "a", followers=("ssrl", "no_such_module:make"))
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    """Seed 0 alone, then seeds 0-1 in the same folder: the second sweep resumes seed 0."""
    out = tmp_path_factory.mktemp("sweep")
    run_sweep("exp1", "0", out, workers=1, quiet=True, figures=False, **TINY)
    first = {p.name: p.stat().st_mtime_ns for p in (out / "seed0").iterdir()}
    first_trials = (out / "seed0/trials.csv").read_text()
    stream = io.StringIO()
    sweep = run_sweep("exp1", "0-1", out, workers=2, stream=stream, **TINY)
    return out, sweep, stream.getvalue(), (first, first_trials)


def test_sweep_writes_seed_folders_and_aggregates(local_sweep):
    out, sweep, progress, _ = local_sweep
    assert sweep["completed_seeds"] == [0, 1] and sweep["failed_seeds"] == {}
    assert sweep == json.loads((out / "sweep.json").read_text())
    assert (out / "sweep_success.png").read_bytes()[:4] == b"\x89PNG"
    assert not (out / "sweep_errors.log").exists()
    per_seed = [json.loads((out / f"seed{s}/summary.json").read_text()) for s in (0, 1)]
    assert [s["seed"] for s in per_seed] == [0, 1]
    trials = [(out / f"seed{s}/trials.csv").read_text() for s in (0, 1)]
    assert trials[0] != trials[1]  # different seeds, different start poses
    for name in TINY["followers"]:
        for p, agg in enumerate(sweep["followers"][name]["phases"]):
            vals = [s["followers"][name]["phases"][p]["success_rate"] for s in per_seed]
            assert agg["success_rate"]["n"] == 2
            assert agg["success_rate"]["mean"] == pytest.approx(np.mean(vals))
            assert agg["recovery_trials"]["never_recovered"] == 2  # 2 trials < the window
    assert "situation_purity" in sweep["followers"]["ssrl"]["phases"][0]
    assert "situation_purity" not in sweep["followers"]["oracle"]["phases"][0]
    lines = (out / "sweep.csv").read_text().splitlines()
    assert lines[0] == "follower,table,group,metric,key,n,mean,std,ci95_low,ci95_high,n_null"
    phases = [line for line in lines if ",phases," in line]
    assert len(phases) == 3 * 7 + 3 * 4  # ssrl: 7 metrics per phase; oracle: no situations
    assert "ssrl,phases,phase=0 leader_goal=up,success_rate,,2," in (out / "sweep.csv").read_text()
    assert not [line for line in lines if ",switching," in line]  # no switching blocks run
    assert "2/2 done, 0 running" in progress and "0 failed" in progress


def test_a_seed_of_a_sweep_is_that_seed_s_experiment(local_sweep, tmp_path):
    out, _, _, _ = local_sweep
    run_exp1(Exp1Config(seed=1, **TINY), tmp_path, workers=1, figures=False, quiet=True)
    assert (tmp_path / "trials.csv").read_text() == (out / "seed1/trials.csv").read_text()


def test_a_sweep_run_again_resumes_its_seeds(local_sweep):
    out, sweep, _, (first, first_trials) = local_sweep
    assert sweep["completed_seeds"] == [0, 1]
    # Seed 0 was complete: its checkpoints were loaded, not written again.
    for name in ("checkpoint_ssrl.npz", "checkpoint_oracle.npz"):
        assert (out / "seed0" / name).stat().st_mtime_ns == first[name]
    assert (out / "seed0/trials.csv").read_text() == first_trials
    with pytest.raises(SweepError, match="seed0 holds a run with a different config"):
        run_sweep("exp1", "0", out, trials_per_phase=3, followers=TINY["followers"])


def test_an_interrupt_stops_the_running_seeds_and_says_how_to_resume():
    class Pool:  # one seed running when Ctrl-C arrives
        workers = 1

        def __init__(self):
            self.submitted, self.closed = [], []

        def capacity(self):
            return 1 - len(self.submitted)

        def submit(self, seed, args):
            self.submitted.append(seed)

        def wait(self, timeout):
            raise KeyboardInterrupt

        def close(self, interrupted=False):
            self.closed.append(interrupted)

    pool = Pool()
    message = r"seeds done: none; stopped at a checkpoint: 3; not started: 4-5\); run the same"
    with pytest.raises(SweepInterrupted, match=message) as e:
        _drive(pool, {3: (), 4: (), 5: ()}, 1, SeedProgress("test", 3, quiet=True))
    assert e.value.signum == signal.SIGINT
    assert pool.submitted == [3] and pool.closed == [True]  # told to stop its seeds, once


# A follower that fails on purpose, found by name in the pool's processes: seed 0 raises on
# its first attempt only, seed 1 kills its worker process every time.
def flaky(goals, config, seed):
    experiment_seed = seed.entropy[0]
    if experiment_seed == 1:
        os._exit(7)
    marker = Path(os.environ["SSRL_TEST_FLAKY_DIR"]) / f"seed{experiment_seed}"
    if not marker.exists():
        marker.touch()
        raise RuntimeError("flaky on purpose")
    return ConstantFollower(0.0, 3.0, "straight")


def test_failed_seeds_are_retried_once_and_never_sink_the_sweep(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SSRL_TEST_FLAKY_DIR", str(tmp_path))
    out = tmp_path / "sweep"
    code = sweep_main("exp1", "0-1", "local", None, str(out), 2, 1, "test_sweep:flaky")
    assert code == EXIT_SOME_FAILED
    sweep = json.loads((out / "sweep.json").read_text())
    assert sweep["completed_seeds"] == [0]
    assert sweep["failed_seeds"] == {
        "1": {"attempts": 2, "error": "worker process died (exit code 7)"}
    }
    assert sweep["followers"]["test_sweep:flaky"]["phases"][0]["success_rate"]["n"] == 1
    log = (out / "sweep_errors.log").read_text()
    assert "seed 0, attempt 1" in log and "RuntimeError: flaky on purpose" in log
    assert log.count("seed 1, attempt") == 2 and "seed 0, attempt 2" not in log
    captured = capsys.readouterr()
    assert "seed 0 failed (RuntimeError: flaky on purpose); retrying" in captured.err
    assert "seed 1 failed (worker process died (exit code 7)); giving up" in captured.err
    assert "failed seeds: 1 (worker process died (exit code 7))" in captured.out


def test_the_cli_refuses_bad_sweeps(capsys, tmp_path):
    from ssrl.cli import build_parser, main

    try:
        build_parser().parse_args(["sweep", "exp1", "--seeds", "0"])
    except SystemExit:
        pytest.skip("`ssrl sweep` is not wired into the CLI yet")
    assert main(["sweep", "exp9", "--seeds", "0-3", "--out", str(tmp_path)]) == 2
    assert "unknown experiment 'exp9'" in capsys.readouterr().err
    argv = ["sweep", "exp1", "--seeds", "0", "--episodes", "3", "--out", str(tmp_path)]
    assert main(argv) == 2
    assert "a sweep of exp1 does not take episodes" in capsys.readouterr().err
    argv = ["sweep", "exp2", "--seeds", "0", "--switch-every", "1,x", "--out", str(tmp_path)]
    assert main(argv) == 2
    assert "argument --switch-every: bad item 'x' in '1,x'" in capsys.readouterr().err
    assert main(["sweep", "exp1", "--seeds", "3-1", "--out", str(tmp_path)]) == 2
    assert "runs backwards" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.ray
def test_the_ray_backend_gives_the_local_results(local_sweep, tmp_path):
    pytest.importorskip("ray", reason="the ray backend's tests need Ray: pip install 'ssrl[ray]'")
    out, local, _, _ = local_sweep
    sweep = run_sweep(
        "exp1", "0-1", tmp_path, backend="ray", workers=2, quiet=True, figures=False, **TINY
    )
    assert sweep["backend"] == "ray" and sweep["completed_seeds"] == [0, 1]
    assert sweep["followers"] == local["followers"]
    for s in (0, 1):
        assert (tmp_path / f"seed{s}/trials.csv").read_text() == (
            out / f"seed{s}/trials.csv"
        ).read_text()


@pytest.mark.slow
def test_bench_sweep_reports_a_speed_up():
    from ssrl.tools.bench import bench_sweep

    row = bench_sweep(n_seeds=2, trials_per_phase=1, rounds=1)
    assert row.unit == "seeds/min" and row.measured > 0 and row.baseline > 0
    assert row.ratio == pytest.approx(row.measured / row.baseline)


# -- aggregation of every table, by hand ------------------------------------------------------

SD_3 = math.sqrt(((0.2 - 0.5) ** 2 + (0.4 - 0.5) ** 2 + (0.9 - 0.5) ** 2) / 2)  # ddof = 1
HALF_3 = T_975_2 * SD_3 / math.sqrt(3)


def _exp2_summary(success, delay, statuses, paths):
    follower = {
        "success_last100": success,
        "success_rate": success / 2,
        "detection_delay_median": delay,
        "detection_delay_p90": None,
        "false_switch_rate": 1.0,
        "situation_nmi": None,
        "status_counts": statuses,
        "paths_last100": paths,
        "learning_curve": [0.0, 1.0],  # per block: not aggregated
    }
    return {"experiment": "exp2", "followers": {"ssrl": follower}}


def test_aggregate_exp2_by_hand():
    summaries = {
        0: _exp2_summary(0.2, 4.0, {"final": 3, "cliff": 1}, {"U-R": 3, "R": 1}),
        1: _exp2_summary(0.4, None, {"final": 2}, {"U-R": 2}),
        2: _exp2_summary(0.9, 6.0, {"cliff": 4}, {"R": 4}),
    }
    o = aggregate(EXPERIMENTS["exp2"], summaries, ["ssrl"])["ssrl"]["overall"]
    s = o["success_last100"]
    assert (s["n"], s["mean"], s["std"]) == (3, pytest.approx(0.5), pytest.approx(SD_3))
    assert (s["ci_low"], s["ci_high"]) == pytest.approx((0.5 - HALF_3, 0.5 + HALF_3))
    assert s["values"] == {"0": 0.2, "1": 0.4, "2": 0.9} and s["n_null"] == 0
    d = o["detection_delay_median"]
    assert (d["n"], d["mean"], d["undetected"], d["std"]) == (
        2,
        5.0,
        1,
        pytest.approx(math.sqrt(2)),
    )
    assert o["detection_delay_p90"]["undetected"] == 3 and o["detection_delay_p90"]["n"] == 0
    assert o["situation_nmi"]["not_measured"] == 3
    assert o["false_switch_rate"]["std"] == 0.0
    assert "learning_curve" not in o
    # counts: a status a seed lacks counts 0 there; keys by total
    ends = o["status_counts"]
    assert list(ends) == ["cliff", "final"]  # totals 5 and 5: by name on a tie
    assert ends["final"]["values"] == {"0": 3, "1": 2, "2": 0} and ends["final"]["total"] == 5
    assert ends["final"]["mean"] == pytest.approx(5 / 3)
    assert ends["final"]["std"] == pytest.approx(np.std([3, 2, 0], ddof=1))
    # shares: each seed's counts over its own total
    paths = o["paths_last100"]
    assert paths["U-R"]["values"] == {"0": 0.75, "1": 1.0, "2": 0.0}
    assert paths["U-R"]["mean"] == pytest.approx(1.75 / 3)
    assert paths["R"]["values"] == {"0": 0.25, "1": 0.0, "2": 1.0}


def _switch(k, follower, success, delay):
    entry = {"k": k, "follower": follower, "trials": 3, "success_rate": success, "goal_match": 1.0}
    if follower == "ssrl":
        entry.update(
            situation_purity=0.9,
            situation_nmi=0.5,
            detection_delay_median=delay,
            detection_delay_p90=delay,
            situations_used_per_goal={"up": 2, "right": 1},
            n_switches=3,
            undetected_switches=0 if delay is not None else 3,
        )
    else:
        entry.update(situation_purity=None, situation_nmi=None, detection_delay_median=None)
    return entry


def test_a_goal_a_seed_never_had_is_no_value_there_not_zero_situations():
    """A block of k = 100 may not hold one of the goals in a seed: its situations used per
    goal are over the seeds that have it, and the keys keep the seeds' own order."""
    from ssrl.experiments.sweep import _keyed_stats

    got = _keyed_stats({0: {"upper_right": 1, "right": 2}, 1: {"up": 3, "upper_right": 2}})
    assert list(got) == ["up", "upper_right", "right"]
    assert (got["up"]["n"], got["up"]["mean"], got["up"]["values"]) == (1, 3.0, {"1": 3})
    assert got["upper_right"]["mean"] == 1.5 and got["upper_right"]["n"] == 2
    assert got["right"]["values"] == {"0": 2}
    assert _keyed_stats({0: None, 1: {}}) == {}


def test_a_metric_of_an_unknown_kind_is_refused_by_name():
    from ssrl.experiments.sweep import Metric

    with pytest.raises(ValueError, match="'situations'.*by_key.*got 'count'"):
        Metric("situations", kind="count")


def test_aggregate_exp2_situation_purity_and_situations_used_per_move():
    summaries = {}
    for seed, (purity, used) in enumerate([(0.6, {"U": 2, "R": 1}), (0.8, {"U": 4})]):
        summary = _exp2_summary(0.5, 4.0, {"final": 1}, {"U-R": 1})
        summary["followers"]["ssrl"].update(situation_purity=purity, situations_used_per_move=used)
        single = dict(summary["followers"]["ssrl"], situation_purity=None)
        del single["situations_used_per_move"]
        summary["followers"]["single"] = single
        summaries[seed] = summary
    agg = aggregate(EXPERIMENTS["exp2"], summaries, ["ssrl", "single"])
    o = agg["ssrl"]["overall"]
    assert o["situation_purity"]["mean"] == pytest.approx(0.7)
    assert o["situation_purity"]["values"] == {"0": 0.6, "1": 0.8}
    assert o["situations_used_per_move"]["U"]["mean"] == 3.0
    assert o["situations_used_per_move"]["R"]["values"] == {"0": 1}  # seed 1 never went R
    single = agg["single"]["overall"]
    assert single["situation_purity"]["n"] == 0 and single["situation_purity"]["not_measured"] == 2
    assert "situations_used_per_move" not in single


def test_aggregate_exp1_switching_blocks_by_hand():
    def summary(success, delay):
        phases = [{"phase": 0, "leader_goal": "up", "success_rate": success}]
        return {
            "followers": {
                "ssrl": {"phases": phases, "success_rate": success, "situation_nmi": 0.7},
                "single": {"phases": phases, "success_rate": success, "situation_nmi": None},
            },
            "switching": [
                _switch(k, f, success, delay) for f in ("ssrl", "single") for k in (1, 10, "mid")
            ],
        }

    summaries = {0: summary(0.2, 10.0), 1: summary(0.4, 20.0), 2: summary(0.9, None)}
    agg = aggregate(EXPERIMENTS["exp1"], summaries, ["ssrl", "single"])
    rows = agg["ssrl"]["switching"]
    assert [r["k"] for r in rows] == [1, 10, "mid"]  # the summary's order (ints and "mid")
    r = rows[0]
    assert r["success_rate"]["mean"] == pytest.approx(0.5)
    assert r["success_rate"]["ci_high"] == pytest.approx(0.5 + HALF_3)
    assert r["detection_delay_median"]["mean"] == 15.0
    assert r["detection_delay_median"]["undetected"] == 1
    assert r["undetected_switches"]["mean"] == pytest.approx(1.0)
    # by_key: each goal's value over the seeds that have it (here all three)
    used = r["situations_used_per_goal"]
    assert list(used) == ["up", "right"] and "total" not in used["up"]
    assert (used["up"]["n"], used["up"]["mean"], used["up"]["std"]) == (3, 2.0, 0.0)
    assert used["right"]["values"] == {"0": 1, "1": 1, "2": 1}
    single = agg["single"]["switching"][2]
    assert single["k"] == "mid" and single["situation_purity"]["not_measured"] == 3
    assert "n_switches" not in single
    assert agg["ssrl"]["overall"]["situation_nmi"]["mean"] == pytest.approx(0.7)
    assert agg["single"]["overall"]["situation_nmi"]["n"] == 0


# -- Experiment 2 sweeps: each seed's own Exp1, an exp1 sweep's, or one shared --------------

EXP1_TINY = dict(  # the full switching run, in miniature
    schedule="1,3,1", trials_per_phase=2, switch_every=(1,), trials_per_k=2, mid_trial_trials=1
)
EXP2_TINY = dict(followers=("ssrl", "single"), episodes=2)


def _files(folder: Path) -> dict[str, int]:
    return {
        str(p.relative_to(folder)): p.stat().st_mtime_ns
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def exp2_sweeps(tmp_path_factory):
    """An exp1 switching sweep; an exp2 sweep on its seed folders; an exp2 sweep that trains
    its own Exp1 per seed with the same options."""
    root = tmp_path_factory.mktemp("exp2sweep")
    e1 = run_sweep(
        "exp1", "0-1", root / "e1", workers=2, quiet=True, figures=False,
        followers=("ssrl", "single"), **EXP1_TINY,
    )  # fmt: skip
    before = _files(root / "e1")
    from ssrl.cli import main  # through the CLI: its options reach the sweep

    argv = ["sweep", "exp2", "--seeds", "0-1", "--out", str(root / "on-e1"), "--workers", "2"]
    argv += ["--exp1-sweep", str(root / "e1"), "--followers", "ssrl,single", "--episodes", "2"]
    assert main(argv) == EXIT_OK
    on_e1 = json.loads((root / "on-e1/sweep.json").read_text())
    after = _files(root / "e1")
    own = run_sweep(
        "exp2", "0-1", root / "own", workers=2, quiet=True, figures=False,
        exp1_followers=("ssrl", "single"), **EXP1_TINY, **EXP2_TINY,
    )  # fmt: skip
    return root, e1, on_e1, own, (before, after)


def test_an_exp2_sweep_trains_each_seed_s_own_exp1_then_runs_exp2(exp2_sweeps):
    root, e1, _, own, _ = exp2_sweeps
    out = root / "own"
    assert own["experiment"] == "exp2" and own["completed_seeds"] == [0, 1]
    assert own == json.loads((out / "sweep.json").read_text())
    for s in (0, 1):
        exp1_cfg = json.loads((out / f"seed{s}/exp1/config.json").read_text())["config"]
        assert exp1_cfg["seed"] == s and exp1_cfg["switch_every"] == [1]
        assert exp1_cfg["schedule"] == ["up", "right", "up"]
        assert exp1_cfg["mid_trial_trials"] == 1
        exp2_cfg = json.loads((out / f"seed{s}/config.json").read_text())["config"]
        assert exp2_cfg["seed"] == s and exp2_cfg["episodes"] == 2
        assert exp2_cfg["from_dir"] == "exp1"  # stored relative to the seed folder
        # The same Exp1 an exp1 sweep of those options runs for that seed, to the byte.
        assert (out / f"seed{s}/exp1/trials.csv").read_text() == (
            root / f"e1/seed{s}/trials.csv"
        ).read_text()
    assert (out / "seed0/trials.csv").read_text() != (out / "seed1/trials.csv").read_text()
    per_seed = [json.loads((out / f"seed{s}/summary.json").read_text()) for s in (0, 1)]
    for name in EXP2_TINY["followers"]:
        o = own["followers"][name]["overall"]
        timed = ("false_switch_rate",) if name == "ssrl" else ()  # `single` infers no belief
        assert ("false_switch_rate" in o) == bool(timed)
        for metric in ("success_rate", *timed):
            vals = [p["followers"][name][metric] for p in per_seed]
            assert o[metric]["values"] == {"0": vals[0], "1": vals[1]}
            assert o[metric]["mean"] == pytest.approx(np.mean(vals))
            assert o[metric]["std"] == pytest.approx(np.std(vals, ddof=1))
        ends = sum(o["status_counts"][k]["total"] for k in o["status_counts"])
        assert ends == 2 * EXP2_TINY["episodes"]
        shares = [sum(v["values"][str(s)] for v in o["paths_last100"].values()) for s in (0, 1)]
        assert shares == pytest.approx([1.0, 1.0])
    assert "situation_nmi" in own["followers"]["ssrl"]["overall"]
    assert (out / "sweep.csv").read_text().startswith("follower,table,group,metric,key,")
    size = (out / "sweep.json").stat().st_size
    assert size < 30_000, f"sweep.json is {size} bytes: per-step data in it?"
    # The exp1 sweep aggregates its switching blocks, and the per-seed Exp1s' are the same.
    ks = [r["k"] for r in e1["followers"]["ssrl"]["switching"]]
    assert ks == [1, "mid"]
    assert e1["followers"]["ssrl"]["switching"][0]["success_rate"]["n"] == 2


def test_an_exp2_sweep_on_an_exp1_sweep_reuses_its_seeds_without_training(exp2_sweeps):
    root, e1, on_e1, own, (before, after) = exp2_sweeps
    assert after == before  # not one file of the exp1 sweep written again, none added
    assert on_e1["config"]["exp1_sweep"] == "../e1"  # relative to the sweep's folder
    assert on_e1["config"]["exp1"] == {k: v for k, v in e1["config"].items()}
    for s in (0, 1):
        cfg = json.loads((root / f"on-e1/seed{s}/config.json").read_text())["config"]
        assert cfg["from_dir"] == f"../../e1/seed{s}"  # relative to the seed folder
        assert not (root / f"on-e1/seed{s}/exp1").exists()
        assert (root / f"on-e1/seed{s}/trials.csv").read_text() == (
            root / f"own/seed{s}/trials.csv"
        ).read_text()
    assert on_e1["followers"] == own["followers"]  # the same Exp1 per seed: the same Exp2
    assert (root / "on-e1/sweep_success.png").read_bytes()[:4] == b"\x89PNG"
    # Other Exp1 options than the exp1 sweep's are refused before anything runs.
    with pytest.raises(SweepError, match="seed0 holds a run with a different config"):
        run_sweep(
            "exp2", "0", root / "other", exp1_sweep=root / "e1", trials_per_phase=3, **EXP2_TINY
        )
    assert not (root / "other").exists()
    # Exp2's conditions must be those its seeds were trained under; the release clock alone
    # differs from none where no Exp1 trial switched midway (run below: trained alike).
    with pytest.raises(SweepError, match=r'trained under task_kwargs \{\}.*"release_after"'):
        run_sweep(
            "exp2", "0", root / "other", exp1_sweep=root / "e1",
            task_kwargs={"release_after": 2.0}, **EXP2_TINY,
        )  # fmt: skip
    assert not (root / "other").exists()


def test_a_sweep_gives_every_seed_the_follower_config_it_is_given(tmp_path):
    """--follower-config: the learners' hyper-parameters for every seed, recorded in each
    seed's config and the sweep's; an Exp2 sweep on that Exp1 sweep reuses it as it is."""
    from ssrl.cli import main

    path = tmp_path / "follower.json"
    path.write_text(json.dumps({"decay": 0.2}))
    out = tmp_path / "e1"
    argv = ["sweep", "exp1", "--seeds", "0-1", "--out", str(out), "--workers", "1"]
    argv += ["--followers", "ssrl", "--trials-per-phase", "2", "--schedule", "1,3"]
    assert main([*argv, "--follower-config", str(path)]) == EXIT_OK
    for s in (0, 1):
        cfg = json.loads((out / f"seed{s}/config.json").read_text())["config"]
        assert cfg["follower"] == to_dict(FollowerConfig(decay=0.2))
    sweep = json.loads((out / "sweep.json").read_text())
    assert sweep["config"]["follower"]["decay"] == 0.2
    before = _files(out)
    run_sweep(
        "exp2", "0-1", tmp_path / "e2", exp1_sweep=out, followers=("ssrl",), episodes=1,
        workers=1, quiet=True, figures=False,
    )  # fmt: skip
    assert _files(out) == before  # its seeds reused: the same follower config
    # The same sweep with another config is another run, refused in that folder.
    with pytest.raises(SweepError, match="different config"):
        run_sweep(
            "exp1", "0", out, followers=("ssrl",), trials_per_phase=2, schedule="1,3",
            follower={"decay": 0.1}, workers=1, quiet=True, figures=False,
        )  # fmt: skip


def test_an_exp2_sweep_may_show_each_move_to_followers_trained_under_release(exp2_sweeps, tmp_path):
    """An Exp1 with no mid-trial switch ran the goal clock's task, so an Exp2 under
    release_clock "goal" reuses its seeds as they are (not one file written again); one with
    mid-trial switches did not, and is refused before anything runs."""
    root = exp2_sweeps[0]
    shown = dict(task_kwargs={"release_after": 2.0, "release_clock": "goal"}, **EXP2_TINY)
    with pytest.raises(SweepError, match=r'under task_kwargs \{\}.*"release_clock"'):
        run_sweep("exp2", "0", tmp_path / "refused", exp1_sweep=root / "e1", **shown)
    assert not (tmp_path / "refused").exists()
    released = {"release_after": 2.0}
    run_sweep(
        "exp1", "0", tmp_path / "e1", workers=1, quiet=True, figures=False,
        followers=("ssrl", "single"), task_kwargs=released,
        **{**EXP1_TINY, "mid_trial_trials": 0},
    )  # fmt: skip
    before = _files(tmp_path / "e1")
    sweep = run_sweep(
        "exp2", "0", tmp_path / "shown", exp1_sweep=tmp_path / "e1", workers=1, quiet=True,
        figures=False, **shown,
    )  # fmt: skip
    assert _files(tmp_path / "e1") == before
    assert sweep["config"]["exp2"]["task_kwargs"] == shown["task_kwargs"]
    assert sweep["config"]["exp1"]["task_kwargs"] == released


def test_the_same_exp2_sweep_again_re_summarizes_its_finished_seeds(exp2_sweeps, tmp_path):
    """Run again on finished seeds, an exp2 sweep runs no episode: it writes each seed's
    summary.json anew from its records with the code of the day, then aggregates again. So
    that is how the summaries of finished runs are brought up to a new metric."""
    import shutil

    root, _, on_e1, _, _ = exp2_sweeps
    out = tmp_path / "on-e1"
    # Its seeds' from_dir is stored relative (../../e1/seed<N>): the Exp1 sweep moves with it.
    shutil.copytree(root / "on-e1", out)
    shutil.copytree(root / "e1", tmp_path / "e1")
    stale = json.loads((out / "seed0/summary.json").read_text())
    for f in stale["followers"].values():  # a summary from before the metric
        f.pop("situation_purity")
        f.pop("situations_used_per_move", None)
    (out / "seed0/summary.json").write_text(json.dumps(stale))
    keep = {k: v for k, v in _files(out).items() if not k.endswith(("summary.json", "config.json"))}
    e1_before = _files(tmp_path / "e1")
    sweep = run_sweep(
        "exp2", "0-1", out, exp1_sweep=tmp_path / "e1", followers=("ssrl", "single"), episodes=2,
        workers=2, quiet=True, figures=False,
    )  # fmt: skip
    summary = json.loads((out / "seed0/summary.json").read_text())
    first = json.loads((root / "on-e1/seed0/summary.json").read_text())
    assert summary.pop("provenance")["commit"] == first.pop("provenance")["commit"]
    assert summary == first
    assert "situation_purity" in summary["followers"]["ssrl"]
    assert sweep["followers"] == on_e1["followers"]
    # No episode run again: every record, checkpoint and end state untouched (trials.csv is
    # written again from the per-Follower trials files, to the same bytes).
    after = {
        k: v for k, v in _files(out).items() if not k.endswith(("summary.json", "config.json"))
    }
    changed = {k for k in keep if after.get(k) != keep[k] and ".lock" not in k}  # run locks
    assert changed <= {"seed0/trials.csv", "seed1/trials.csv", "sweep.json", "sweep.csv"}
    for s in (0, 1):
        assert (out / f"seed{s}/trials.csv").read_bytes() == (
            root / f"on-e1/seed{s}/trials.csv"
        ).read_bytes()
    assert _files(tmp_path / "e1") == e1_before


def test_an_exp2_sweep_with_from_shares_one_trained_exp1(exp2_sweeps, tmp_path):
    root, _, _, own, _ = exp2_sweeps
    shared = root / "e1/seed0"
    before = _files(shared)
    sweep = run_sweep(
        "exp2", "0-1", tmp_path, workers=2, quiet=True, figures=False, from_dir=shared, **EXP2_TINY
    )
    assert _files(shared) == before
    assert sweep["config"]["exp1"] is None and sweep["config"]["from"] == os.path.relpath(
        shared.resolve(), tmp_path.resolve()
    )
    for s in (0, 1):
        cfg = json.loads((tmp_path / f"seed{s}/config.json").read_text())["config"]
        stored = os.path.relpath(shared.resolve(), (tmp_path / f"seed{s}").resolve())
        assert cfg["from_dir"] == stored and cfg["seed"] == s
        assert not (tmp_path / f"seed{s}/exp1").exists()
    # Seed 0 has seed 0's Exp1 either way; seed 1 here runs on seed 0's Followers.
    assert (tmp_path / "seed0/trials.csv").read_text() == (
        root / "own/seed0/trials.csv"
    ).read_text()
    s1 = sweep["followers"]["ssrl"]["overall"]["false_switch_rate"]["values"]["1"]
    assert s1 is not None


def test_an_interrupted_exp2_sweep_resumes_to_the_uninterrupted_one(exp2_sweeps, tmp_path):
    """Stopped with seed 0's Exp1 done and its Exp2 one episode in, seed 1's Exp1 two trials
    in: run again, the sweep finishes both to the same files and numbers."""
    from ssrl.experiments import exp1, exp2

    root, _, _, own, _ = exp2_sweeps
    options = dict(exp1_followers=("ssrl", "single"), **EXP1_TINY, **EXP2_TINY)
    exp = EXPERIMENTS["exp2"]
    seed0 = exp.build_config(0, options, tmp_path / "seed0")
    seed1 = exp.build_config(1, options, tmp_path / "seed1")
    run_exp1(seed0.exp1, seed0.exp2.from_dir, workers=1, quiet=True, figures=False)
    exp2.EXP2.prepare_run_dir(tmp_path / "seed0", seed0.exp2, fresh=False)
    exp2.EXP2.run_follower(seed0.exp2, "ssrl", tmp_path / "seed0", stop_after=1)
    exp1_dir = Path(seed1.exp2.from_dir)
    exp1.EXP1.prepare_run_dir(exp1_dir, seed1.exp1, fresh=False)
    exp1.EXP1.run_follower(seed1.exp1, "ssrl", exp1_dir, stop_after=2)
    assert not (exp1_dir / "summary.json").exists()
    assert not (tmp_path / "seed0/summary.json").exists()

    sweep = run_sweep("exp2", "0-1", tmp_path, workers=2, quiet=True, figures=False, **options)
    assert sweep["completed_seeds"] == [0, 1]
    assert sweep["followers"] == own["followers"]
    for s in (0, 1):
        for name in ("trials.csv", "exp1/trials.csv", "exp1/summary.json"):
            assert (tmp_path / f"seed{s}" / name).read_text() == (
                root / f"own/seed{s}" / name
            ).read_text(), (s, name)
        a, b = (
            json.loads((d / f"seed{s}/summary.json").read_text()) for d in (tmp_path, root / "own")
        )
        # Each seed's own Exp1, stored relative to its folder: the same string in both.
        assert a.pop("from_dir") == b.pop("from_dir") == "exp1"
        assert a.pop("provenance")["commit"] == b.pop("provenance")["commit"] and a == b


def broken(goals, config, seed):
    raise RuntimeError("broken on purpose")


def test_fresh_starts_over_an_exp2_sweep_whose_seeds_died_training_their_exp1(tmp_path):
    """A seed that stops in its Exp1 stage has its Exp2 folder's config.json already, so the
    sweep folder is one that --fresh recognises (and deletes, per-seed Exp1s included)."""
    tiny = dict(trials_per_phase=1, followers=("ssrl",), episodes=1, workers=2, quiet=True)
    sweep = run_sweep("exp2", "0-1", tmp_path, exp1_followers=("ssrl", "test_sweep:broken"), **tiny)
    assert sweep["completed_seeds"] == [] and sorted(sweep["failed_seeds"]) == ["0", "1"]
    assert "broken on purpose" in sweep["failed_seeds"]["0"]["error"]
    for s in (0, 1):
        assert json.loads((tmp_path / f"seed{s}/config.json").read_text())["experiment"] == "exp2"
        assert (tmp_path / f"seed{s}/exp1/config.json").exists()
    sweep = run_sweep("exp2", "0-1", tmp_path, exp1_followers=("ssrl",), fresh=True, **tiny)
    assert sweep["completed_seeds"] == [0, 1] and sweep["failed_seeds"] == {}
    assert not (tmp_path / "sweep_errors.log").exists()
    exp1_cfg = json.loads((tmp_path / "seed0/exp1/config.json").read_text())["config"]
    assert exp1_cfg["followers"] == ["ssrl"]


def test_a_sweep_passes_the_task_s_conditions_to_every_seed(tmp_path):
    conditions = {"release_after": 1.0}
    out = tmp_path / "sweep"
    sweep = run_sweep(
        "exp1",
        "0-1",
        out,
        workers=1,
        trials_per_phase=1,
        schedule=("up",),
        followers=("straight",),
        figures=False,
        quiet=True,
        task_kwargs=conditions,
    )
    assert sweep["config"]["task_kwargs"] == conditions
    for seed in (0, 1):
        config = json.loads((out / f"seed{seed}" / "config.json").read_text())
        assert config["config"]["task_kwargs"] == conditions
    # Experiment 2 takes them for itself and for the Exp1 it trains per seed.
    seed = EXPERIMENTS["exp2"].build_config(0, {"task_kwargs": conditions}, tmp_path / "s0")
    assert seed.exp1.task_kwargs == conditions and seed.exp2.task_kwargs == conditions
    with pytest.raises(SweepError, match="does not take"):
        run_sweep("exp1", "0", tmp_path / "bad", episodes=3)
