"""`ssrl.engine.timing.side_by_side`: the arithmetic every `ssrl bench` row shares."""

from __future__ import annotations

import pytest

from ssrl.engine import timing


def test_side_by_side_warms_up_then_gives_medians_per_unit_and_their_ratio(monkeypatch):
    calls = []
    monkeypatch.setattr(
        timing, "interleaved", lambda a, b, rounds: ([3.0, 1.0, 2.0], [1.0, 0.5, 2.0])
    )
    work = [0]

    def piece():
        calls.append("piece")
        work[0] = 4  # the piece counts its work as it runs

    row = timing.side_by_side(
        "x", piece, lambda: calls.append("base"), lambda: work[0], 5, "ms", "< 3", scale=1e3
    )
    assert calls == ["piece", "base"]  # one warm-up each, before timing
    assert row.measured == pytest.approx(2.0 / 4 * 1e3)
    assert row.baseline == pytest.approx(1.0 / 4 * 1e3)
    assert row.ratio == pytest.approx(2.0)
    assert (row.name, row.unit, row.target) == ("x", "ms", "< 3")


def test_the_python_row_times_trials_without_physics_and_puts_the_physics_back(
    tmp_path, monkeypatch
):
    from ssrl.tasks import truck
    from ssrl.tools import bench
    from ssrl.tools.bench import bench_exp1_python, format_summary, run_benchmarks

    physics_step = truck.Physics.step
    row = bench_exp1_python(trials=1, rounds=1)
    assert truck.Physics.step is physics_step  # the no-op never outlives the row
    assert 0.0 < row.measured and 0.0 < row.baseline and row.unit == "us"
    assert row.ratio == row.measured / row.baseline

    # --json then --summary prints the same table, with the commit that measured it.
    out = tmp_path / "bench.json"
    monkeypatch.setitem(bench.BENCHES, "exp1_python", lambda: row)
    rows = run_benchmarks(["exp1_python"], str(out))
    from ssrl.storage import read_json

    summary = read_json(out)
    assert summary["rows"][0]["key"] == "exp1_python"
    assert summary["provenance"]["commit"] is None or len(summary["provenance"]["commit"]) >= 7
    printed = format_summary(summary).splitlines()
    assert printed[0].startswith(f"machine: {summary['machine']}; commit ")
    assert printed[3] == rows[0].line()
    with pytest.raises(ValueError, match="no 'rows'"):
        format_summary({"machine": "m"})


def test_the_physics_row_replays_the_runs_controls_and_puts_the_physics_back():
    from ssrl.tasks import truck
    from ssrl.tools.bench import _exp1_physics_round, bench_exp1_physics

    physics_step = truck.Physics.step
    # One round: the replay reproduced every trial's final state (else it raises).
    in_run, replayed, bare = _exp1_physics_round(trials_per_phase=1)
    assert truck.Physics.step is physics_step  # the timer never outlives the round
    assert min(in_run, replayed, bare) > 0.0
    row = bench_exp1_physics(trials_per_phase=1, rounds=1)
    assert row.ratio == row.measured / row.baseline and row.unit == "us"
    assert "replaying the run's own controls from its states: " in row.name


def test_the_run_line_counts_steps_and_trials_of_the_same_followers():
    """exp1_line's steps per trial (what the paper-scale row scales by) is one Follower's
    trial: at most the task's step limit, the trials those of all three Followers."""
    from ssrl.experiments.exp1 import Exp1Config
    from ssrl.tools.bench import exp1_line

    line = exp1_line(small=1, large=2, rounds=1)
    phases = len(Exp1Config().schedule)
    assert line["trials_large"] == 3 * phases * 2  # ssrl, single, oracle
    limit = round(Exp1Config().time_limit / 0.1)  # control steps of 0.1 s
    assert 1 <= line["steps_large"] / line["trials_large"] <= limit
    assert line["per_step"] > 0 and line["physics"] > 0
