"""`ssrl detect-sweep`: the replayed error stream, the detectors over it, the JSON and figure."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ssrl.cli import main
from ssrl.experiments import detect_sweep as ds
from ssrl.experiments.exp1 import Exp1Config, run_exp1
from ssrl.experiments.metrics import delays_until_correct, false_switches

SMALL_GRID = {
    "ssrl": {"decay": [0.1, 1.0]},
    "ssrl-cusum": {"threshold": [8.0]},
    "mmrl": {"sigma": [0.1]},
    "ssrl-bocpd": {"hazard": [0.01], "threshold": [0.5]},
}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp1")
    config = Exp1Config(
        schedule=("up", "right"),
        trials_per_phase=4,
        checkpoint_every=4,
        followers=("ssrl",),
        switch_every=(1,),
        trials_per_k=3,
    )
    run_exp1(config, out, workers=1, quiet=True, figures=False)
    return out


def test_false_switches_leave_out_detections():
    sel = np.array([0, 0, 1, 1, 2, 1, 1, 1])
    correct = np.array([1, 1, 0, 1, 0, 1, 1, 1], bool)  # switch at 2, detected at 3
    delays = delays_until_correct(correct, np.zeros(8, int), [2])
    assert delays == [1.0]
    # changes at 2 (a wrong situation), 4 (blip), 5 (back): 3 is no change; none is the
    # detection step 3, so all three count.
    assert false_switches(sel, [2], delays) == 3
    assert false_switches(np.array([0, 0, 0, 1, 1, 1, 1, 1]), [2], delays) == 0


def test_detect_sweep_writes_json_and_figure_without_touching_the_run(run, tmp_path):
    before = sorted(p.name for p in run.iterdir())
    stream = ds.error_stream(run, "ssrl", "k=1")
    k = stream["errors"].shape[1]
    assert k >= 1 and stream["errors"].shape[0] == stream["trial_offsets"][-1]
    assert np.all(stream["errors"] >= 0)
    result = ds.detect_sweep(run, tmp_path / "out", grid=SMALL_GRID, log=lambda s: None)
    assert sorted(p.name for p in run.iterdir()) == before
    data = json.loads((tmp_path / "out" / "detect_sweep.json").read_text())
    # The floor is the run's own: its switching summary carries the identifiability delay.
    summary = json.loads((run / "summary.json").read_text())
    (k1,) = [e for e in summary["switching"] if e["k"] == 1]
    assert data["identifiability_delay_median"] == k1["identifiability_delay_median"] is not None
    assert set(data["detectors"]) == set(SMALL_GRID) == set(result["detectors"])
    row = data["detectors"]["ssrl-bocpd"][1]
    assert row["knob"] == "threshold" and row["setting"]["hazard"] == 0.01
    for rows in data["detectors"].values():
        for r in rows:
            assert r["false_switch_rate"] >= 0 and r["n_switches"] >= 1
    assert (tmp_path / "out" / "detect_sweep.png").stat().st_size > 0


def test_the_floor_is_read_when_the_summary_has_it(run, tmp_path):
    summary = json.loads((run / "summary.json").read_text())
    for e in summary["switching"]:
        e["identifiability_delay_median"] = 2.0
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    assert ds.identifiability_floor(tmp_path, "ssrl", "k=1") == 2.0
    # A summary written before identifiability delays were measured has no floor.
    for e in summary["switching"]:
        del e["identifiability_delay_median"]
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    assert ds.identifiability_floor(tmp_path, "ssrl", "k=1") is None


def test_cli_pass_through(run, tmp_path, monkeypatch):
    monkeypatch.setattr(ds, "GRID", SMALL_GRID)
    assert main(["detect-sweep", "--from", str(run), "--out", str(tmp_path), "--trials", "2"]) == 0
    assert json.loads((tmp_path / "detect_sweep.json").read_text())["trials"] == 2
    with pytest.raises(ValueError, match="must not be the run folder"):
        ds.detect_sweep(run, run, grid=SMALL_GRID)


def test_the_readme_table_is_the_committed_sweep():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    result = json.loads(
        (root / "docs/results/detect-sweep-exp1-switch-seed0/detect_sweep.json").read_text()
    )
    assert ds.best_table(result) in (root / "README.md").read_text()
