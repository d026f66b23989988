"""The verdict rule of the "What reproduces" table on hand-built statistics."""

from __future__ import annotations

import json

import pytest

from ssrl.experiments.reproduce import against, compare, fmt, load_sweeps


def _stat(mean, low, high, std=0.1):
    return {"n": 8, "mean": mean, "std": std, "ci_low": low, "ci_high": high}


def test_two_followers_differ_only_where_their_intervals_are_apart():
    a, b = _stat(0.57, 0.4665, 0.67), _stat(0.38, 0.29, 0.4673)
    assert compare(a, b) == "inside"  # the intervals overlap by 0.0008: not settled
    assert compare(_stat(0.6, 0.48, 0.7), b) == "above"
    assert compare(b, _stat(0.6, 0.48, 0.7)) == "below"
    assert compare(a, {"n": 1, "mean": 0.3, "std": None, "ci_low": None, "ci_high": None}) == (
        "inside"
    )


def test_a_mark_is_passed_only_by_the_whole_interval():
    assert against(_stat(0.64, 0.45, 0.84), 0.40) == "above"
    assert against(_stat(0.64, 0.39, 0.84), 0.40) == "inside"
    assert against(_stat(0.1, 0.0, 0.2), 0.40) == "below"


def test_the_numbers_are_formatted_with_their_interval_and_never_where_none():
    assert fmt(_stat(0.5683, 0.4665, 0.6702, 0.1218), interval=True) == "0.57 ± 0.12 [0.47, 0.67]"
    assert fmt(_stat(333.25, 273.2, 393.3, 71.85), 0) == "333 ± 72"
    assert fmt({"n": 0, "mean": None, "std": None}) == "never"


def test_a_sweep_of_another_experiment_or_other_seeds_is_refused(tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "sweep.json").write_text(json.dumps({"experiment": "exp3"}))
    with pytest.raises(ValueError, match="'exp3'"):
        load_sweeps([bad])
    with pytest.raises(FileNotFoundError, match="no sweep.json"):
        load_sweeps([tmp_path / "missing"])
    for name, seeds in (("a", [0, 1]), ("b", [0, 1, 2])):
        (tmp_path / name).mkdir()
        sweep = {"experiment": "exp1", "completed_seeds": seeds, "followers": {}}
        (tmp_path / name / "sweep.json").write_text(json.dumps(sweep))
    with pytest.raises(ValueError, match=r"seeds \[0, 1, 2\] differ"):
        load_sweeps([tmp_path / "a", tmp_path / "b"])
