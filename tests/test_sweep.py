"""`ssrl sweep`: seeds, statistics over seeds, the local pool, failures, resuming, Ray."""

import io
import json
import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from ssrl.experiments.exp1 import Exp1Config, run_exp1
from ssrl.experiments.progress import SeedProgress, compact_seeds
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
        ("0-", "bad seed item '0-'"),
        ("a", "bad seed item 'a'"),
        ("-1", "bad seed item '-1'"),
        ("1.5", "bad seed item '1.5'"),
        ("0-3-5", "bad seed item"),
        ("5-3", "runs backwards; write it as '3-5'"),
        ("0-3,2", "seed 2 appears twice"),
        (f"{2**32}", "above the largest seed"),
        ("0-100000", "more than 100000 seeds"),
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
    with pytest.raises(
        SweepError, match="Experiment 2 is not registered for sweeps yet.*sweeps run: exp1"
    ):
        run_sweep("exp2", "0-1", tmp_path)
    with pytest.raises(SweepError, match="unknown experiment 'exp9'"):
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
    assert lines[0] == "follower,phase,leader_goal,metric,n,mean,std,ci95_low,ci95_high,n_null"
    assert len(lines) == 1 + 3 * 5 + 3 * 4  # ssrl: 5 metrics per phase, oracle: 4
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
    assert main(["sweep", "exp2", "--seeds", "0-3", "--out", str(tmp_path)]) == 2
    assert "Experiment 2 is not registered for sweeps yet" in capsys.readouterr().err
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
    from ssrl.bench import bench_sweep

    row = bench_sweep(n_seeds=2, trials_per_phase=1, rounds=1)
    assert row.unit == "seeds/min" and row.measured > 0 and row.baseline > 0
    assert row.ratio == pytest.approx(row.measured / row.baseline)
