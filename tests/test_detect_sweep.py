"""`ssrl detect-sweep`: the replayed error stream, the detectors over it, the JSON and figure."""

from __future__ import annotations

import json

import numpy as np
import pytest
from docs_text import docs_text

from ssrl.cli import main
from ssrl.experiments.exp1 import EXP1, Exp1Config, run_exp1
from ssrl.provenance import resolve_path
from ssrl.studies import detect_sweep as ds

SMALL_GRID = {
    "ssrl": {"decay": [0.1, 1.0]},
    "ssrl-cusum": {"threshold": [8.0]},
    "mmrl": {"sigma": [0.1]},
    "ssrl-bocpd": {"hazard": [0.01], "threshold": [0.5]},
}


def _small_run(out, **options):
    config = {
        "schedule": ("up", "right"),
        "trials_per_phase": 4,
        "checkpoint_every": 4,
        "followers": ("ssrl",),
        "switch_every": (1,),
        "trials_per_k": 3,
    }
    run_exp1(Exp1Config(**{**config, **options}), out, workers=1, quiet=True, figures=False)
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return _small_run(tmp_path_factory.mktemp("exp1"))


@pytest.fixture(scope="module")
def bocpd_run(tmp_path_factory):
    """The same seed and options with another Follower in another folder: the same trials."""
    return _small_run(tmp_path_factory.mktemp("exp1-bocpd"), followers=("ssrl-bocpd",))


def test_score_uses_the_one_rule_on_the_greedy_goal_of_the_selection():
    # Situations 0, 1, 2 stand for goals 0, 1, 1 (situations 1 and 2: one belief).
    stream = {
        "leader_goal": np.array([0] * 4 + [1] * 16),
        "situation_goal": np.array([0, 1, 1]),
        "trial_offsets": np.array([0, 20]),
    }
    selected = np.array([0] * 4 + [0, 1, 0] + [1] * 5 + [2] * 8)
    r = ds.score(stream, selected)
    # The blip to goal 1 at step 5 is no detection (it falls back at 6: one false switch);
    # from 7 the belief is goal 1 to the end, the change 1 -> 2 of situation keeping it.
    assert r["delay_median"] == 3 and r["undetected"] == 0
    assert r["false_switch_rate"] == pytest.approx(100 / 20)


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
    assert ds.best_table(result) in docs_text()


# -- crossing: one Follower's path, another's predictors ------------------------------------


def _same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_crossing_with_itself_is_the_default_stream(run):
    default = ds.error_stream(run, "ssrl", "k=1")
    _same(ds.error_stream(run, "ssrl", "k=1", predictors_from=run, predictors="ssrl"), default)
    _same(ds.error_stream(run, "ssrl", "k=1", predictors="ssrl"), default)


def test_foreign_predictors_on_the_same_path(run, bocpd_run):
    from ssrl.engine.replay import RunData
    from ssrl.followers.registry import load_follower

    own = ds.error_stream(run, "ssrl", "k=1")
    crossed = ds.error_stream(
        run, "ssrl", "k=1", predictors_from=bocpd_run, predictors="ssrl-bocpd"
    )
    # The path is ssrl's: the same steps and Leader goals; the rest is ssrl-bocpd's.
    assert crossed["trials"] == own["trials"]
    np.testing.assert_array_equal(crossed["trial_offsets"], own["trial_offsets"])
    np.testing.assert_array_equal(crossed["leader_goal"], own["leader_goal"])
    trained = load_follower(bocpd_run / "follower_ssrl-bocpd.npz")
    k = len(trained.recognizer.predictors)
    assert crossed["errors"].shape == (len(own["errors"]), k)
    goal_map = np.argmax(np.asarray(trained.switching.weights)[:k], axis=1)
    np.testing.assert_array_equal(crossed["situation_goal"], goal_map)
    st = RunData(bocpd_run, EXP1).steps("ssrl-bocpd")
    first = int(st["step_offsets"][own["trials"][0]])
    assert crossed["initial_situation"] == int(st["situation"][first])


def test_the_json_records_the_path_and_the_predictors(run, bocpd_run, tmp_path, monkeypatch):
    monkeypatch.setattr(ds, "GRID", SMALL_GRID)
    out = tmp_path / "crossed"
    args = ["detect-sweep", "--from", str(run), "--out", str(out), "--trials", "2"]
    args += ["--predictors-from", str(bocpd_run), "--predictors", "ssrl-bocpd"]
    assert main(args) == 0
    data = json.loads((out / "detect_sweep.json").read_text())
    # Paths relative to the result's folder, resolving to the runs.
    assert (resolve_path(data["from"], out).resolve(), data["follower"]) == (run.resolve(), "ssrl")
    got = (resolve_path(data["predictors_from"], out).resolve(), data["predictors"])
    assert got == (bocpd_run.resolve(), "ssrl-bocpd")
    assert data["seed"] == 0
    # Uncrossed, the predictors are the path's own.
    plain = ds.detect_sweep(run, tmp_path / "plain", grid=SMALL_GRID, trials=2, log=lambda s: None)
    assert plain["predictors_from"] == plain["from"] and plain["predictors"] == "ssrl"
    with pytest.raises(ValueError, match="must not be the run folder"):
        ds.detect_sweep(run, bocpd_run, grid=SMALL_GRID, predictors_from=bocpd_run)


def test_other_trials_are_refused_by_name(run, tmp_path):
    shorter = _small_run(tmp_path / "shorter", trials_per_phase=3)  # the block starts earlier
    with pytest.raises(ValueError, match="different block trials") as e:
        ds.error_stream(run, "ssrl", "k=1", predictors_from=shorter, predictors="ssrl")
    assert f"ssrl of {run}" in str(e.value) and f"ssrl of {shorter}" in str(e.value)
    other_seed = _small_run(tmp_path / "seed1", seed=1)
    with pytest.raises(ValueError, match="different seeds") as e:
        ds.error_stream(run, "ssrl", "k=1", predictors_from=other_seed)
    assert str(run) in str(e.value) and str(other_seed) in str(e.value)
    with pytest.raises(ValueError, match="no follower 'mmrl'"):
        ds.error_stream(run, "ssrl", "k=1", predictors="mmrl")


def test_other_leader_goals_are_refused_by_name():
    def record(name, start, goals):
        return {
            "name": name,
            "seed": 0,
            "trials": [7, 8],
            "start_goals": start,
            "leader_goals": [np.array(g) for g in goals],
        }

    a = record("a", ["up", "right"], [[0, 0, 0], [2, 2]])
    # Trials of one plan end at different steps: only the steps both have are compared.
    ds.check_same_trials(a, record("b", ["up", "right"], [[0, 0], [2, 2, 2, 2]]))
    with pytest.raises(ValueError, match=r"trial 8: .*\(a\).*\(b\)"):
        ds.check_same_trials(a, record("b", ["up", "right"], [[0, 0, 0], [2, 1]]))
    with pytest.raises(ValueError, match="trial 7: "):
        ds.check_same_trials(a, record("b", ["right", "right"], [[], [2, 2]]))


def _result(path, preds, seed, rates):
    """A detect_sweep.json result with the default rows only: (false rate, median) each."""
    detectors = {}
    for (detector, setting), (rate, delay) in zip(ds.DEFAULTS.items(), rates, strict=True):
        row = {"setting": dict(setting), "false_switch_rate": rate, "delay_median": delay}
        other = {"setting": {k: v + 1 for k, v in setting.items()}, "false_switch_rate": 9.0}
        detectors[detector] = [{**other, "delay_median": 99.0}, row]
    return {
        "from": f"/r/{path}",
        "follower": path,
        "predictors": preds,
        "seed": seed,
        "n_predictors": 3,
        "detectors": detectors,
    }


def test_the_crossed_table_takes_each_default_setting():
    rates = [(0.1, 40.0), (2.0, 5.0), (1.5, 9.0), (0.33, 7.0)]
    results = [
        _result("ssrl", "ssrl-bocpd", 1, [(0.3, 10.0)] * 4),
        _result("ssrl", "ssrl-bocpd", 0, rates),
        _result("ssrl", "ssrl", 0, rates),
    ]
    table = ds.crossed_table(results).splitlines()
    assert table[2].startswith("| path | predictors | seed | K | `ssrl` (decay 0.0333) |")
    assert table[4] == "| `ssrl` | `ssrl` | 0 | 3 | 0.10 / 40 | 2.00 / 5 | 1.50 / 9 | 0.33 / 7 |"
    assert table[5].startswith("| `ssrl` | `ssrl-bocpd` | 0 | 3 | 0.10 / 40 |")
    assert table[6].startswith("| `ssrl` | `ssrl-bocpd` | 1 | 3 | 0.30 / 10 |")
    assert table[7] == (
        "| `ssrl` | `ssrl-bocpd` | mean | | 0.20 / 25.0 | 1.15 / 7.5 | 0.90 / 9.5 | 0.32 / 8.5 |"
    )
    with pytest.raises(ValueError, match="seed 0 twice"):
        ds.crossed_table(results + [_result("ssrl", "ssrl", 0, rates)])
    # A sweep without the default setting, or with no detection at all, prints a dash.
    results[2]["detectors"]["mmrl"] = results[2]["detectors"]["mmrl"][:1]
    results[2]["detectors"]["ssrl"][1]["delay_median"] = None
    assert ds.crossed_table(results).splitlines()[4] == (
        "| `ssrl` | `ssrl` | 0 | 3 | 0.10 / — | 2.00 / 5 | — | 0.33 / 7 |"
    )


def test_cli_crossed_summary_and_missing_run(tmp_path, capsys):
    for i, preds in enumerate(("ssrl", "ssrl-bocpd")):
        result = _result("ssrl", preds, 0, [(0.1, 40.0), (2.0, 5.0), (1.5, 9.0), (0.33, 7.0)])
        (tmp_path / str(i)).mkdir()
        (tmp_path / str(i) / "detect_sweep.json").write_text(json.dumps(result))
    argv = ["detect-sweep", "--crossed-summary", str(tmp_path / "0"), str(tmp_path / "1")]
    assert main(argv) == 0
    printed = capsys.readouterr().out.strip()
    assert printed == ds.crossed_table(
        [json.loads((tmp_path / i / "detect_sweep.json").read_text()) for i in "01"]
    )
    assert main(["detect-sweep", "--out", str(tmp_path)]) == 2  # argparse's code, returned
    assert "--from RUN and --out DIR are required" in capsys.readouterr().err


def test_the_readme_crossed_table_is_the_committed_sweeps():
    """The README's path-or-predictors table is `--crossed-summary` over the committed JSON,
    each in the folder named after its path, predictors and seed."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    files = sorted((root / "docs/results/detect-crossed").glob("*/detect_sweep.json"))
    assert len(files) == 12  # 2 paths x 2 predictors x seeds 0-2
    results = [json.loads(p.read_text()) for p in files]
    for p, r in zip(files, results, strict=True):
        assert p.parent.name == f"{r['follower']}-path_{r['predictors']}-preds-seed{r['seed']}"
    assert ds.crossed_table(results) in docs_text()
