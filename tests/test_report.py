"""`ssrl report`: the tables are computed from summary.json files, checked on made-up ones."""

from __future__ import annotations

import pytest

from ssrl.experiments.report import exp2_report, report
from ssrl.storage import atomic_write_json


def _exp2_summary(seed: int, success: float, delay: float | None) -> dict:
    follower = {
        "success_last100": success,
        "success_rate": success / 2,
        "detection_delay_median": delay,
        "detection_delay_p90": None,
        "false_switch_rate": 1.0,
        "status_counts": {"final_goal": 3, "cliff": 1},
        "paths_last100": {"U+R+R": 3, "R+U+R": 1},
    }
    return {"experiment": "exp2", "seed": seed, "episodes": 4, "followers": {"ssrl": follower}}


def _write(tmp_path, name: str, summary: dict):
    d = tmp_path / name
    d.mkdir()
    atomic_write_json(d / "summary.json", summary)
    return d


def test_exp2_report_gives_mean_sample_sd_t_interval_and_seed_values(tmp_path):
    dirs = [
        _write(tmp_path, "a", _exp2_summary(0, 0.5, 4.0)),
        _write(tmp_path, "b", _exp2_summary(1, 0.7, None)),
    ]
    text = report(dirs)
    assert text == exp2_report(dirs)
    # mean 0.6, sample sd 0.1414; t(0.975, 1 dof) = 12.706: half width 12.706 * 0.1414 / sqrt 2
    assert "| `ssrl` | 0.60 ± 0.14 [-0.67, 1.87] (0.50, 0.70) |" in text
    assert "| — in 1 of 2 (4, —) |" in text  # one seed's median undetected: no mean over the rest
    assert "— in 2 of 2 (—, —)" in text  # p90 undetected in both seeds
    assert "final_goal 6, cliff 2" in text and "U+R+R 75 %, R+U+R 25 %" in text


def test_report_refuses_a_mix_of_experiments(tmp_path):
    a = _write(tmp_path, "a", _exp2_summary(0, 0.5, 4.0))
    b = _write(tmp_path, "b", {"experiment": "exp1", "seed": 0, "followers": {}})
    with pytest.raises(ValueError, match="one experiment"):
        report([a, b])
