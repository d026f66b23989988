"""`ssrl identifiability --compare ... --k ... --json` and `--summary`: the ideal observer
beside the oracle at several k, and the README table over seeds."""

from __future__ import annotations

import json

import pytest

from ssrl.cli import main
from ssrl.experiments.exp1 import Exp1Config, run_exp1
from ssrl.experiments.metrics import t_interval
from ssrl.studies.identifiability import COLUMNS, COMPARED, summary_table


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    run = tmp_path_factory.mktemp("trained")
    config = Exp1Config(schedule=("up", "right"), trials_per_phase=3, followers=("ssrl",))
    run_exp1(config, run, workers=1, quiet=True, figures=False)
    files = []
    for seed in (0, 1, 2):
        f = run / f"compare-{seed}.json"
        args = ["identifiability", "--compare", str(run), "--k", "1,2", "--trials", "3"]
        assert main([*args, "--seed", str(seed), "--json", str(f)]) == 0
        files.append(f)
    return files


def test_the_json_holds_every_k_and_follower(compared):
    r = json.loads(compared[0].read_text())
    assert r["seed"] == 0 and r["trials"] == 3 and list(r["blocks"]) == ["1", "2"]
    assert r["paired"] is True  # common random numbers by default
    assert not r["exp1_dir"].startswith("/") and r["provenance"]["version"]
    for block in r["blocks"].values():
        assert list(block) == list(COMPARED)
        for v in block.values():
            assert 0.0 <= v["success"] <= 1.0 and v["false_switch_rate"] >= 0.0
            assert {key for key, _, _ in COLUMNS} <= set(v)
        # The oracle is told the goal: it believes the new one at the switch, never wrongly.
        assert block["oracle"]["goal_delay_median"] == 0.0
        assert block["oracle"]["false_switch_rate"] == 0.0
        assert block["oracle"]["n_switches"] >= 1
    # k = 1: a switch at every trial (the first one included); k = 2: the goals of trials
    # 0..3 are a, a, b, b (trial 0 only sets the goal before the block): one switch, at 2.
    assert r["blocks"]["1"]["oracle"]["n_switches"] == 3
    assert r["blocks"]["2"]["oracle"]["n_switches"] == 1


def test_the_summary_table_is_mean_sd_and_t_interval_over_seeds(compared, capsys):
    results = [json.loads(f.read_text()) for f in compared]
    assert main(["identifiability", "--summary", *map(str, compared)]) == 0
    printed = capsys.readouterr().out.strip()
    assert printed == summary_table(results)
    rows = [line for line in printed.splitlines() if line.startswith("| 1 | `oracle` |")]
    assert len(rows) == 1
    success = [r["blocks"]["1"]["oracle"]["success"] for r in results]
    t = t_interval(success)
    cell = rows[0].split(" | ")[2]
    per_seed = ", ".join(f"{v:.2f}" for v in success)
    if t["std"] is not None:
        want = f"{t['mean']:.2f} ± {t['std']:.2f} [{t['ci_low']:.2f}, {t['ci_high']:.2f}]"
        assert cell == f"{want} ({per_seed})"
    else:
        assert cell == f"{t['mean']:.2f} ({per_seed})"
    assert len(printed.splitlines()) == 4 + 2 * len(COMPARED)


def test_a_seed_given_twice_is_refused(compared):
    r = json.loads(compared[0].read_text())
    with pytest.raises(ValueError, match="twice"):
        summary_table([r, r])
