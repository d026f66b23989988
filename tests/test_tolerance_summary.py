"""`ssrl identifiability --tolerance-summary`: the tolerance study's table from its JSON."""

from __future__ import annotations

import json

import pytest

from ssrl.cli import main
from ssrl.studies.identifiability import format_tolerance


def _study(delays: dict) -> dict:
    return {"cases": 3, "delays": delays, "commit": "abc", "dirty": False}


def test_the_table_counts_never_and_same_delay_against_scale_one():
    table = format_tolerance(_study({"0.1": [1, 2, None], "1": [1, 3, 4], "10": [1, 3, 4]}))
    lines = table.splitlines()
    assert lines[0] == "scale  median  p90  max  never  same delay as at tol"
    assert lines[1].split() == ["0.1", *lines[1].split()[1:4], "1", "1/3"]
    assert lines[3].endswith("3/3")


def test_a_study_without_scale_one_is_refused():
    with pytest.raises(ValueError, match=r"no scale 1 .*\[0.1, 10.0\]"):
        format_tolerance(_study({"0.1": [1], "10": [2]}))


def test_the_command_prints_the_table_of_the_file(tmp_path, capsys):
    study = _study({"0.1": [1, 1, 2], "1": [1, 2, 2], "10": [2, 2, 5]})
    path = tmp_path / "tol.json"
    path.write_text(json.dumps(study))
    assert main(["identifiability", "--tolerance-summary", str(path)]) == 0
    assert capsys.readouterr().out.strip() == format_tolerance(study)
