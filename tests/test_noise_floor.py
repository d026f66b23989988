"""The noise-aware floor: a CUSUM with the true models on noisy readings, known answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ssrl.experiments.exp1 import Exp1Config, run_exp1
from ssrl.studies import noise_floor as nf


def _switch_stream(means: list[float], n_before: int, n_after: int):
    """Constant mean reading per goal; the Leader holds goal 0, then goal 1 from n_before."""
    n = n_before + n_after
    predicted = np.tile(np.asarray(means, np.float64), (n, 1))
    truth = np.r_[np.zeros(n_before, int), np.ones(n_after, int)]
    real = predicted[np.arange(n), truth]
    return predicted, real, truth, [n_before]


def test_a_separation_far_above_the_noise_is_detected_on_the_first_reading():
    predicted, real, truth, switches = _switch_stream([0.0, 1.0, -1.0], 50, 50)
    r = nf.floor(predicted, real, truth, switches, sigma=0.01, thresholds=[5.0], reps=5)
    # The reading of the switch step itself tells the goals apart: decided on at the next step.
    assert r["floor"]["delay_median"] == 1.0 and r["floor"]["delay_p90"] == 1.0
    assert r["floor"]["false_switch_rate"] == 0.0


def test_goals_that_predict_the_same_reading_are_never_detected():
    predicted, real, truth, switches = _switch_stream([0.2, 0.2], 50, 50)
    r = nf.floor(predicted, real, truth, switches, sigma=0.06, thresholds=[2.0], reps=5)
    assert r["floor"]["delay_median"] is None and r["floor"]["undetected_share"] == 1.0


def test_the_delay_follows_the_threshold_over_the_kl_divergence():
    # d / sigma = 0.5: KL = 0.125 nats per step after the switch. A CUSUM started at 0 with
    # threshold h alarms after (h + e^-h - 1) / KL = 32 steps on average (Wald, no overshoot);
    # the overshoot (increments of sd 0.5 nats) and the one-step decision lag add a few.
    h, kl = 5.0, 0.125
    predicted, real, truth, switches = _switch_stream([0.0, 0.03], 1, 400)
    noise = np.random.default_rng(1).standard_normal((400, real.size))
    beliefs = nf.cusum_beliefs(predicted, real + 0.06 * noise, 0, 0.06, h)
    from ssrl.experiments.detection import detect

    delays = [detect(b, truth, switches).delays[0] for b in beliefs]
    assert all(math.isfinite(d) for d in delays)
    wald = (h + math.exp(-h) - 1) / kl
    assert wald <= np.mean(delays) <= wald + 12


def test_the_floor_is_the_smallest_threshold_within_the_false_alarm_rate():
    predicted, real, truth, switches = _switch_stream([0.0, 0.03], 2000, 200)
    r = nf.floor(predicted, real, truth, switches, sigma=0.06, reps=10)
    rates = [x["false_switch_rate"] for x in r["thresholds"]]
    assert rates[0] > nf.MAX_FALSE  # a low threshold alarms on noise
    f = r["floor"]
    assert f["false_switch_rate"] <= nf.MAX_FALSE
    below = [x for x in r["thresholds"] if x["threshold"] < f["threshold"]]
    assert all(x["false_switch_rate"] > nf.MAX_FALSE for x in below)


def test_bad_input_is_refused_by_name():
    with pytest.raises(ValueError, match="sigma"):
        nf.cusum_beliefs(np.zeros((3, 2)), np.zeros((1, 3)), 0, 0.0, 1.0)
    with pytest.raises(ValueError, match="do not match"):
        nf.cusum_beliefs(np.zeros((3, 2)), np.zeros((1, 4)), 0, 0.1, 1.0)
    with pytest.raises(ValueError, match="start"):
        nf.cusum_beliefs(np.zeros((3, 2)), np.zeros((1, 3)), 5, 0.1, 1.0)


def test_the_command_on_a_run_uses_the_exact_models(tmp_path):
    config = Exp1Config(
        schedule=("up", "right"),
        trials_per_phase=3,
        checkpoint_every=3,
        followers=("ssrl",),
        switch_every=(1,),
        trials_per_k=3,
    )
    run = tmp_path / "run"
    run_exp1(config, run, workers=1, quiet=True, figures=False)
    from ssrl.cli import main

    out = tmp_path / "floor" / "noise_floor.json"
    assert main(["noise-floor", "--from", str(run), "--reps", "2", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    # Under the Leader's true goal the forked step is the real step, bit for bit.
    assert r["model_check_max_abs"] == 0.0
    assert r["trials"] == 3 and r["from"] == "../run"  # relative to the JSON's folder
    assert r["provenance"]["version"] and "commit" in r["provenance"]
    assert r["switches"] >= 1 and r["full_state_noise_free_median"] is not None
    assert {"threshold", "delay_median", "false_switch_rate"} <= set(r["thresholds"][0])
    # The replayed Follower's own delays against both bounds, switch by switch.
    if r["floor"] is not None:
        assert len(r["floor_per_switch"]) == r["switches"]
        e = r["excess"]
        assert {"detection", "excess_over_noise_aware", "excess_over_full_state"} <= set(e)


def _saved(run: str, median: float | None, share: float) -> dict:
    floor = {"threshold": 2.0, "delay_median": median, "delay_p90": None}
    floor.update(undetected_share=share, false_switch_rate=0.4)
    return {
        "block": "k=1",
        "sensor": "yaw rate + N(0, 0.06^2) rad/s per control step",
        "max_false_per_100": 0.5,
        "reps": 20,
        "from": f"../runs/sweep/{run}",
        "trials": 150,
        "switches": 100,
        "floor": floor,
        "full_state_noise_free_median": 1.0,
        "follower": "ssrl",
        "excess": {
            "detection": {"median": None, "p90": None, "n_switches": 100, "undetected": 60},
            "false_switch_rate": 0.2,
        },
    }


def test_the_summary_puts_each_runs_floor_beside_the_followers_detection(tmp_path, capsys):
    from ssrl.storage import atomic_write_json

    files = []
    for i, (median, share) in enumerate([(4.0, 0.1), (6.0, 0.2), (5.0, 0.15)]):
        files.append(tmp_path / f"seed-{i}.json")
        atomic_write_json(files[-1], _saved(f"seed{i}", median, share))
    assert nf.main(["--summary", *map(str, files)]) == 0
    out = capsys.readouterr().out
    rows = [r for r in out.splitlines() if r.startswith("| seed")]
    assert rows[0] == (
        "| seed0 | 150 | 100 | 4 | never | 0.10 | 0.40 | 1 | `ssrl` | never | 60 of 100 | 0.20 |"
    )
    # 4, 6, 5: mean 5, sd 1, t(0.975, 2) = 4.303: half width 2.48
    assert "The floor's median over the 3 runs: 5.0 [2.5, 7.5]." in out
    with pytest.raises(SystemExit):
        nf.main([])  # neither --from nor --summary
