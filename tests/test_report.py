"""`ssrl report`: the tables are computed from summary.json files, checked on made-up ones."""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

import pytest

from ssrl.experiments.report import exp2_report, report
from ssrl.storage import atomic_write_json

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"


def _exp2_summary(seed: int, success: float, delay: float | None) -> dict:
    follower = {
        "success_last100": success,
        "success_rate": success / 2,
        "detection_delay_median": delay,
        "detection_delay_p90": None,
        "n_switches": 3,
        "false_switch_rate": 1.0,
        "situation_purity": success,
        "status_counts": {"final_goal": 3, "cliff": 1},
        "paths_last100": {"U+R+R": 3, "R+U+R": 1},
    }
    # A Follower with no inferred belief: its summary has no delays at all.
    untimed = {k: v for k, v in follower.items() if "delay" not in k and "switch" not in k}
    return {
        "experiment": "exp2",
        "seed": seed,
        "episodes": 4,
        "followers": {"ssrl": follower, "reactive": untimed},
    }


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
    # Purity beside NMI; no NMI in these summaries: "-".
    assert "| situation purity with the move | situation NMI with the move |" in text
    assert "| 0.600 ± 0.141 [-0.671, 1.871] (0.500, 0.700) | - |" in text
    assert "| — in 1 of 2 (4, —) |" in text  # one seed's median undetected: no mean over the rest
    assert "— in 2 of 2 (—, —)" in text  # p90 undetected in both seeds
    assert "final_goal 6, cliff 2" in text and "U+R+R 75 %, R+U+R 25 %" in text
    reactive = next(line for line in text.splitlines() if line.startswith("| `reactive` |"))
    assert reactive.split(" | ")[3:6] == ["-", "-", "-"]  # not "undetected": no belief


def test_report_refuses_a_mix_of_experiments(tmp_path):
    a = _write(tmp_path, "a", _exp2_summary(0, 0.5, 4.0))
    b = _write(tmp_path, "b", {"experiment": "exp1", "seed": 0, "followers": {}})
    with pytest.raises(ValueError, match="one experiment"):
        report([a, b])


# -- sweeps: the tables of a sweep.json -------------------------------------------------------


def _sweep(experiment: str, followers: dict, seeds=(0, 1, 2)) -> dict:
    return {
        "experiment": experiment,
        "seeds": list(seeds),
        "completed_seeds": list(seeds),
        "failed_seeds": {},
        "config": {"exp2": {"episodes": 4}} if experiment == "exp2" else {},
        "followers": followers,
    }


# Situations used per key (Leader goal or move) in three seeds; seed 2 never has the last key
# and has one the others lack, as a k = 100 block (or a Leader's plan) may: the columns
# follow the keys' order in the seeds, a missing key no value (not a 0).
USED = [{"up": 2, "right": 1}, {"up": 4, "right": 3}, {"up": 3, "upper_right": 1}]
# up 2, 4, 3: 3 ± 1, t(0.975, 2) = 4.3027: half width 4.3027 / sqrt 3 = 2.48;
# upper_right in one seed: no sd; right 1, 3: 2 ± 1.41, t(0.975, 1) = 12.706: half 12.706
USED_CELLS = "| 3.0 ± 1.0 [0.5, 5.5] | 1.0 (n=1) | 2.0 ± 1.4 [-10.7, 14.7] (n=2) |"
MOVES = {"up": "U", "upper_right": "UR", "right": "R"}


def _exp2_sweep() -> dict:
    from ssrl.experiments.sweep import EXPERIMENTS, aggregate

    def summary(seed, success, delay, statuses, paths):
        f = _exp2_summary(0, success, delay)["followers"]["ssrl"]
        f.update(status_counts=statuses, paths_last100=paths, situation_nmi=0.5)
        f.update(situation_purity=0.6 + seed / 10)
        f["situations_used_per_move"] = {MOVES[k]: v for k, v in USED[seed].items()}
        # A Follower without a recognizer: no purity, no NMI, no situations used.
        single = {**f, "situation_purity": None, "situation_nmi": None}
        del single["situations_used_per_move"]
        return {"followers": {"single": single, "ssrl": f}}

    summaries = {
        0: summary(0, 0.2, 4.0, {"final_goal": 3, "cliff": 1}, {"U-R": 3, "R": 1}),
        1: summary(1, 0.4, 6.0, {"final_goal": 4}, {"U-R": 4}),
        2: summary(2, 0.9, None, {"cliff": 4}, {"R": 4}),
    }
    return _sweep("exp2", aggregate(EXPERIMENTS["exp2"], summaries, ["single", "ssrl"]))


def test_an_exp2_sweep_report_gives_mean_sample_sd_and_t_interval():
    from ssrl.experiments.report import sweep_report

    text = sweep_report(_exp2_sweep())
    assert text.startswith("Experiment 2, 4 Leader episodes per seed, 3 seeds (0-2): mean ±")
    # 0.2, 0.4, 0.9: mean 0.5, s = sqrt(0.13 / 1) ... = 0.3606, t(0.975, 2) = 4.3027:
    # half width 4.3027 * 0.3606 / sqrt 3 = 0.8957
    assert "| `ssrl` | 0.50 ± 0.36 [-0.40, 1.40] | 0.25 ± 0.18 [-0.20, 0.70] |" in text
    assert "| — in 1 of 3 | — in 3 of 3 |" in text  # one seed's median undetected: no mean
    # Purity 0.6, 0.7, 0.8 right before the NMI: 0.7 ± 0.1, half width 4.3027 * 0.1 / sqrt 3
    assert "| situation purity with the move | situation NMI with the move |" in text
    assert (
        "| 1.00 ± 0.00 [1.00, 1.00] | 0.700 ± 0.100 [0.452, 0.948] | 0.500 ± 0.000 [0.500, 0.500] |"
    ) in text
    assert "| `single` |" in text and "| 1.00 ± 0.00 [1.00, 1.00] | - | - |" in text
    # Situations used per move, recognizers only, after the main table.
    main, used, ends = text.split("\n\n")[1:4]
    assert main.startswith("| follower | success_last100 |")
    assert used == (
        "Situations used per Leader move: distinct situations selected on ≥ 1 % of the "
        "Follower's steps under that move (steps with no situation left out; a seed whose "
        "Leader never took the move has no value there); mean ± sample standard deviation "
        "[95 % Student-t interval] over seeds."
    )
    assert ends == "| follower | U | UR | R |\n|---|---|---|---|\n| `ssrl` " + USED_CELLS
    # Episode ends summed over seeds; path shares of each seed's own total, mean ± sd:
    # U-R 0.75, 1, 0 -> 58 ± 52 %; R 0.25, 0, 1 -> 42 ± 52 %
    assert "| `ssrl` | final_goal 7, cliff 5 | U-R 58 ± 52 %, R 42 ± 52 % |" in text


def test_an_exp1_sweep_report_has_phases_nmi_and_switching_blocks():
    from ssrl.experiments.report import sweep_report
    from ssrl.experiments.sweep import EXPERIMENTS, aggregate

    def summary(success, recovery, delay):
        phase = {
            "phase": 0,
            "leader_goal": "up",
            "success_rate": success,
            "success_last100": success,
            "recovery_trials": recovery,
            "goal_match": 1.0,
            "situation_purity": 0.9,
        }
        block = {
            "k": "mid",
            "follower": "ssrl",
            "success_rate": success,
            "goal_match": 1.0,
            "situation_purity": 0.8,
            "situation_nmi": 0.4,
            "detection_delay_median": delay,
            "detection_delay_p90": 2 * delay,
            "n_switches": 10,
            "undetected_switches": 1,
            "false_switch_rate": success,
            "identifiability_delay_median": 1.0 if recovery is not None else None,
            "excess_delay_median": delay - 1,
            "excess_delay_p90": 2 * delay - 1,
        }
        plain = {"k": "mid", "follower": "single", "success_rate": success, "goal_match": 0.5}
        plain.update(situation_purity=None, situation_nmi=None, detection_delay_median=None)
        follower = {"phases": [phase], "situation_purity": 0.9, "situation_nmi": 0.7}
        return {"followers": {"ssrl": follower}, "switching": [block, plain]}

    summaries = {0: summary(0.2, 10, 20.0), 1: summary(0.4, None, 30.0), 2: summary(0.9, 30, 40.0)}
    agg = aggregate(EXPERIMENTS["exp1"], summaries, ["ssrl", "single"])
    text = sweep_report(_sweep("exp1", agg))
    # recovery over the 2 seeds that recovered: 10, 30 -> s = 14.14, t(0.975, 1) = 12.706,
    # half width 12.706 * 14.14 / sqrt 2 = 127: 20 ± 14 [-107, 147], 1 never
    assert (
        "| `ssrl` | 1 | up | 0.50 ± 0.36 [-0.40, 1.40] | 20 ± 14 [-107, 147] (n=2), 1 never "
        "| 1.00 ± 0.00 [1.00, 1.00] | 0.900 ± 0.000 [0.900, 0.900] |"
    ) in text
    assert "| `ssrl` | 0.900 ± 0.000 [0.900, 0.900] | 0.700 ± 0.000 [0.700, 0.700] |" in text
    # delays 20, 30, 40: 30 ± 10 [5, 55]; p90 60 ± 20 [10, 110]
    assert (
        "| `ssrl` | mid | 0.50 ± 0.36 [-0.40, 1.40] | 1.00 ± 0.00 [1.00, 1.00] "
        "| 0.800 ± 0.000 [0.800, 0.800] | 0.400 ± 0.000 [0.400, 0.400] | 30 ± 10 [5, 55] "
        "| 60 ± 20 [10, 110] | 10.0 (1.0) | 0.50 ± 0.36 [-0.40, 1.40] | — in 1 of 3 | - "
        "| 29 ± 10 [4, 54] | 59 ± 20 [9, 109] |"
    ) in text
    assert "| `single` | mid | 0.50 ± 0.36 [-0.40, 1.40] | 0.50 ± 0.00 [0.50, 0.50] " in text
    # single: no situations, no delays, no identifiability measured
    assert text.rstrip().endswith("| - | - | - | - | - | - | - | - | - | - |")


def _exp1_used_sweep() -> dict:
    """An exp1 sweep whose ssrl has situations used per phase and per Leader goal in its
    switching blocks, and whose single (no recognizer) has neither."""
    from ssrl.experiments.sweep import EXPERIMENTS, aggregate

    def summary(seed):
        phase = {"phase": 0, "leader_goal": "up", "success_last100": 1.0, "goal_match": 1.0}
        ssrl_phase = {**phase, "situation_purity": 1.0, "situations_used": seed + 1}
        blocks = []
        for k in (1, "mid"):
            blocks.append({"k": k, "follower": "ssrl", "success_rate": 1.0, "goal_match": 1.0})
            blocks[-1].update(
                situation_purity=1.0, n_switches=1, situations_used_per_goal=USED[seed]
            )
            blocks.append({"k": k, "follower": "single", "success_rate": 1.0, "goal_match": 1.0})
            blocks[-1].update(situation_purity=None, situation_nmi=None)
        return {
            "followers": {"ssrl": {"phases": [ssrl_phase]}, "single": {"phases": [phase]}},
            "switching": blocks,
        }

    summaries = {s: summary(s) for s in range(3)}
    return _sweep("exp1", aggregate(EXPERIMENTS["exp1"], summaries, ["ssrl", "single"]))


def test_an_exp1_sweep_report_gives_situations_used_per_phase_and_per_leader_goal():
    from ssrl.experiments.report import sweep_report

    text = sweep_report(_exp1_used_sweep())
    phases, switching, used, by_goal = text.split("\n\n")[1:5]
    assert phases.splitlines()[0].endswith("| goal_match | situation_purity | situations used |")
    # 1, 2, 3 situations: 2 ± 1, half width 4.3027 / sqrt 3 = 2.48
    assert phases.splitlines()[2].endswith(
        "| 1.000 ± 0.000 [1.000, 1.000] | 2.0 ± 1.0 [-0.5, 4.5] |"
    )
    assert phases.splitlines()[3].endswith("| 1.00 ± 0.00 [1.00, 1.00] | - | - |")  # single
    assert switching.startswith("| follower | k | success |")
    assert used == (
        "Situations used per Leader goal in the switching blocks: distinct situations selected "
        "on ≥ 1 % of the block's steps under that Leader goal (steps with no situation left "
        "out; a seed whose block never holds the goal has no value there); mean ± sample "
        "standard deviation [95 % Student-t interval] over seeds."
    )
    # Rows follower x k for the Followers that have values only (no `single`).
    assert by_goal == (
        "| follower | k | up | upper_right | right |\n"
        "|---|---|---|---|---|\n"
        f"| `ssrl` | 1 {USED_CELLS}\n"
        f"| `ssrl` | mid {USED_CELLS}"
    )


def test_an_exp1_sweep_aggregated_as_counts_shows_no_situations_used_per_goal():
    """A sweep.json from before "by_key" counted a goal a seed's block lacks as 0 situations
    (with a total): the report says so rather than print those means."""
    from ssrl.experiments.report import sweep_report

    sweep = _exp1_used_sweep()
    for e in sweep["followers"]["ssrl"]["switching"]:
        for stats in e["situations_used_per_goal"].values():
            stats["total"] = sum(stats["values"].values())
    text = sweep_report(sweep)
    assert "| follower | k | up |" not in text
    assert text.endswith(
        "Situations used per Leader goal: not shown, as this sweep.json counts a goal missing "
        "from a seed's block as 0 situations (aggregated by an older ssrl); run its `ssrl sweep "
        "exp1` command again to re-aggregate it."
    )


def test_report_renders_a_sweep_folder_or_its_sweep_json(tmp_path):
    sweep = _exp2_sweep()
    d = tmp_path / "sweep"
    d.mkdir()
    atomic_write_json(d / "sweep.json", sweep)
    from ssrl.experiments.report import sweep_report

    assert report([d]) == sweep_report(sweep) == report([d / "sweep.json"])
    run = _write(tmp_path, "a", _exp2_summary(0, 0.5, 4.0))
    with pytest.raises(ValueError, match="not a mix"):
        report([d, run])
    with pytest.raises(ValueError, match="not a sweep of exp1 or exp2"):
        sweep_report({**sweep, "experiment": "exp9"})


# -- per-seed values: `ssrl report --per-seed` ------------------------------------------------


def _values(**by_seed) -> dict:
    """A sweep metric as sweep.json keeps it: only its per-seed values matter here."""
    return {"values": {s.removeprefix("s"): v for s, v in by_seed.items()}}


def test_exp1_per_seed_tables_give_one_column_a_seed_and_dash_where_none():
    from ssrl.experiments.report import per_seed_sweep_report

    ssrl = {
        "phases": [
            {"phase": 0, "leader_goal": "up", "success_last100": _values(s0=1.0, s1=0.5, s2=0.25)},
            # seed 1 has no value at all, seed 2 a null
            {"phase": 1, "leader_goal": "right", "success_last100": _values(s0=0.3, s2=None)},
        ],
        "switching": [
            {"k": 1, "success_rate": _values(s0=0.7, s1=0.666, s2=0.0)},
            {"k": "mid", "success_rate": _values(s0=None, s1=0.2)},
        ],
    }
    single = {"phases": [{"phase": 0, "leader_goal": "up"}], "switching": [{"k": "mid"}]}
    text = per_seed_sweep_report(_sweep("exp1", {"ssrl": ssrl, "single": single}))
    assert text == (
        "Experiment 1, 3 seeds (0-2): per-seed values.\n"
        "\n"
        "| follower | phase | Leader goal | success_last100, seed 0 | seed 1 | seed 2 |\n"
        "|---|---|---|---|---|---|\n"
        "| `ssrl` | 1 | up | 1.00 | 0.50 | 0.25 |\n"
        "| `ssrl` | 2 | right | 0.30 | - | - |\n"
        "| `single` | 1 | up | - | - | - |\n"
        "\n"
        "| follower | k | success, seed 0 | seed 1 | seed 2 |\n"
        "|---|---|---|---|---|\n"
        "| `ssrl` | 1 | 0.70 | 0.67 | 0.00 |\n"
        "| `ssrl` | mid | - | 0.20 | - |\n"
        "| `single` | mid | - | - | - |"
    )


def test_exp2_per_seed_table_gives_success_last100_per_seed():
    from ssrl.experiments.report import per_seed_sweep_report

    sweep = _sweep(
        "exp2",
        {
            "ssrl": {"overall": {"success_last100": _values(s0=0.9, s2=None, s5=0.5)}},
            "oracle": {"overall": {"success_last100": _values(s0=1.0, s1=0.95, s2=0.98, s5=1)}},
        },
        seeds=(0, 1, 2, 5),
    )
    sweep["failed_seeds"] = {"3": "worker died"}
    assert per_seed_sweep_report(sweep) == (
        "Experiment 2, 4 Leader episodes per seed, 4 seeds (0-2,5): per-seed values; "
        "failed seeds left out: 3.\n"
        "\n"
        "| follower | success_last100, seed 0 | seed 1 | seed 2 | seed 5 |\n"
        "|---|---|---|---|---|\n"
        "| `ssrl` | 0.90 | - | - | 0.50 |\n"
        "| `oracle` | 1.00 | 0.95 | 0.98 | 1.00 |"
    )
    assert per_seed_sweep_report(_exp2_sweep()).endswith("| `ssrl` | 0.20 | 0.40 | 0.90 |")


def _row(labels: list, metric: Mapping, seeds: list[int]) -> str:
    """The row a per-seed table should print, from sweep.json's own values."""
    values = metric["values"]
    cells = ["-" if values.get(str(s)) is None else f"{values[str(s)]:.2f}" for s in seeds]
    return "| " + " | ".join(map(str, labels + cells)) + " |"


def test_cli_per_seed_prints_the_committed_exp1_sweeps_values(capsys):
    from ssrl.cli import main
    from ssrl.storage import read_json

    path = RESULTS / "sweep-exp1-switch"
    assert main(["report", "--per-seed", str(path)]) == 0
    out = capsys.readouterr().out
    sweep = read_json(path / "sweep.json")
    seeds = sorted(sweep["completed_seeds"])
    assert f"| success_last100, seed {seeds[0]} |" in out
    phases, blocks, false = out.split("\n\n| follower | k |")
    expected_phases = [
        _row([f"`{name}`", p["phase"] + 1, p["leader_goal"]], p["success_last100"], seeds)
        for name, f in sweep["followers"].items()
        for p in f["phases"]
    ]
    expected_blocks = [
        _row([f"`{name}`", e["k"]], e["success_rate"], seeds)
        for name, f in sweep["followers"].items()
        for e in f["switching"]
    ]
    assert [r for r in phases.splitlines() if r.startswith("| `")] == expected_phases
    assert [r for r in blocks.splitlines() if r.startswith("| `")] == expected_blocks
    assert any(e["k"] == "mid" for f in sweep["followers"].values() for e in f["switching"])
    # False switches per seed, only for the Followers that have them (not single or oracle).
    assert false.startswith(f" false switches / 100 steps, seed {seeds[0]} |")
    expected_false = [
        _row([f"`{name}`", e["k"]], e["false_switch_rate"], seeds)
        for name, f in sweep["followers"].items()
        for e in f["switching"]
        if any(v is not None for v in e.get("false_switch_rate", {}).get("values", {}).values())
    ]
    assert [r for r in false.splitlines() if r.startswith("| `")] == expected_false
    assert {r.split("|")[1].strip() for r in expected_false} == {"`ssrl`", "`ssrl-cusum`", "`mmrl`"}


def test_cli_per_seed_prints_the_committed_exp2_sweeps_values(capsys):
    from ssrl.cli import main
    from ssrl.storage import read_json

    path = RESULTS / "sweep-exp2"
    assert main(["report", "--per-seed", str(path / "sweep.json")]) == 0
    out = capsys.readouterr().out
    sweep = read_json(path / "sweep.json")
    seeds = sorted(sweep["completed_seeds"])
    expected = [
        _row([f"`{name}`"], f["overall"]["success_last100"], seeds)
        for name, f in sweep["followers"].items()
    ]
    assert [r for r in out.splitlines() if r.startswith("| `")] == expected


def test_per_seed_refuses_a_folder_that_is_not_a_sweep_by_name(tmp_path, capsys):
    from ssrl.cli import main
    from ssrl.experiments.report import per_seed_report

    run = _write(tmp_path, "a-run", _exp2_summary(0, 0.5, 4.0))
    with pytest.raises(ValueError, match=f"sweep folders.*{re.escape(str(run))}"):
        per_seed_report([RESULTS / "sweep-exp2", run])
    assert main(["report", "--per-seed", str(RESULTS / "sweep-exp2"), str(run)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert f"{run} is not one" in captured.err


def test_a_single_run_is_headed_as_one_run(tmp_path):
    """One run is not a sweep: its header names the seed and no spread over seeds."""
    from ssrl.experiments.report import report

    src = Path(__file__).resolve().parents[1] / "docs" / "results" / "first-experiment"
    (tmp_path / "summary.json").write_text((src / "summary.json").read_text())
    printed = report([tmp_path])
    assert printed.splitlines()[0] == "One run, seed 0."
    assert "over seeds" not in printed.splitlines()[0]


def _block_stat(values: dict[str, float]) -> dict:
    from ssrl.experiments.metrics import t_interval

    return {**t_interval(list(values.values())), "values": values}


def _headline_sweep(conditions: dict) -> dict:
    """Three seeds, k = 1 and 10; reactive-hold beats reactive; oracle and ssrl learn."""
    success = {
        "reactive": ({"0": 0.3, "1": 0.4, "2": 0.35}, {"0": 0.3, "1": 0.4, "2": 0.35}),
        "reactive-hold": ({"0": 0.5, "1": 0.4, "2": 0.6}, {"0": 0.5, "1": 0.5, "2": 0.5}),
        "oracle": ({"0": 0.9, "1": 1.0, "2": 0.8}, {"0": 1.0, "1": 1.0, "2": 1.0}),
        "ssrl": ({"0": 0.7, "1": 0.6, "2": 0.9}, {"0": 0.9, "1": 0.8, "2": 1.0}),
    }
    followers = {}
    for name, by_k in success.items():
        blocks = []
        for k, values in zip((1, 10), by_k, strict=True):
            block = {"k": k, "success_rate": _block_stat(values)}
            if name == "ssrl":  # only a recognizer's switches are timed
                block.update(
                    n_switches=_block_stat({"0": 10.0, "1": 10.0, "2": 10.0}),
                    detection_delay_median={
                        **_block_stat({"0": 4.0, "1": 6.0, "2": 8.0}),
                        "undetected": 0,
                    },
                    false_switch_rate=_block_stat({"0": 0.5, "1": 0.5, "2": 0.5}),
                )
            blocks.append(block)
        blocks.append({"k": "mid", "success_rate": _block_stat({"0": 0.0, "1": 0.0, "2": 0.0})})
        followers[name] = {"phases": [], "switching": blocks}
    return {
        "experiment": "exp1",
        "completed_seeds": [0, 1, 2],
        "config": {"task_kwargs": conditions},
        "followers": followers,
    }


def test_the_headline_table_pairs_each_follower_with_the_best_reactive_and_the_oracle():
    from ssrl.experiments.report import exp1_headline_table

    text = exp1_headline_table(_headline_sweep({"release_after": 2.0}))
    head, table, best = text.split("\n\n")
    assert head.startswith("Experiment 1 under release_after 2.0, 3 seeds (0-2): success")
    assert best == "Best reactive Follower at k = 1: `reactive-hold`."
    rows = {r.split(" | ")[0]: r.split(" | ")[1:] for r in table.splitlines()[2:]}
    assert table.splitlines()[0].split(" | ")[3:5] == [
        "minus `reactive-hold`, k = 1",
        "minus `oracle`, k = 1",
    ]
    # ssrl - reactive-hold, seed by seed: 0.2, 0.2, 0.3 -> mean 0.2333, sd 0.0577, t(2) 4.303
    half = 4.302652729911275 * (0.05773502691896258 / 3**0.5)
    low, high = 0.23333333 - half, 0.23333333 + half
    assert rows["| `ssrl`"][2] == f"+0.23 [{low:+.2f}, {high:+.2f}]"
    # ssrl - oracle: -0.2, -0.4, 0.1 -> mean -0.1667
    assert rows["| `ssrl`"][3].startswith("-0.17 [")
    assert rows["| `ssrl`"][0] == "0.73 [0.35, 1.11]"
    assert rows["| `ssrl`"][4] == "6 [1, 11]" and rows["| `ssrl`"][5] == "0.50 [0.50, 0.50] |"
    assert rows["| `oracle`"][3] == "0" and rows["| `reactive-hold`"][2] == "0"
    assert rows["| `oracle`"][4:] == ["-", "- |"]  # no detection to time, no switches
    # The paper's task says no condition.
    plain = exp1_headline_table(_headline_sweep({}))
    assert plain.startswith("Experiment 1, 3 seeds (0-2)")


def test_the_headline_refuses_what_it_cannot_summarise(capsys):
    from ssrl.cli import main

    for args, message in [
        ([str(RESULTS / "first-experiment")], "--headline takes sweep folders"),
        (["--per-seed", str(RESULTS / "sweep-exp1-switch")], "two views"),
    ]:
        assert main(["report", "--headline", *args]) == 2
        assert re.search(message, capsys.readouterr().err), message


def _split(sweep: dict, names: list[str], commit: str) -> dict:
    """The part of `sweep` holding only `names`, as a sweep of those Followers would be."""
    part = {**sweep, "followers": {n: sweep["followers"][n] for n in names}}
    part["config"] = {**sweep["config"], "followers": list(names)}
    part["provenance"] = {"commit": commit, "dirty": False}
    return part


def test_sweeps_of_other_followers_merge_into_the_table_of_one_sweep(tmp_path, capsys):
    """Merged, two sweeps that split the Followers give the whole sweep's headline, paired seed
    by seed across them; the heading names both commits."""
    from ssrl.cli import main
    from ssrl.experiments.report import exp1_headline_table, merge_sweeps

    whole = _headline_sweep({"release_after": 2.0})
    whole["config"]["followers"] = list(whole["followers"])
    a = _split(whole, ["reactive", "oracle"], "a" * 40)
    b = _split(whole, ["reactive-hold", "ssrl"], "b" * 40)
    merged = merge_sweeps([a, b])
    assert list(merged["followers"]) == ["reactive", "oracle", "reactive-hold", "ssrl"]
    assert merged["config"]["followers"] == list(merged["followers"])
    head, table, best = exp1_headline_table(merged).split("\n\n")
    assert head.endswith("Code: MIXED commits aaaaaaa, bbbbbbb.")
    assert best == "Best reactive Follower at k = 1: `reactive-hold`."
    rows = dict((r.split(" | ")[0], r) for r in table.splitlines()[2:])
    _, whole_table, _ = exp1_headline_table(whole).split("\n\n")
    assert rows == dict((r.split(" | ")[0], r) for r in whole_table.splitlines()[2:])
    # The command line reads sweep folders.
    for name, part in (("a", a), ("b", b)):
        (tmp_path / name).mkdir()
        atomic_write_json(tmp_path / name / "sweep.json", part)
    dirs = [str(tmp_path / "a"), str(tmp_path / "b")]
    assert main(["report", "--headline", "--merge", *dirs]) == 0
    assert capsys.readouterr().out.strip() == exp1_headline_table(merged)


def test_merging_refuses_sweeps_that_differ_in_more_than_their_followers():
    from ssrl.experiments.report import merge_sweeps

    whole = _headline_sweep({"release_after": 2.0})
    a = _split(whole, ["reactive", "oracle"], "a" * 40)
    b = _split(whole, ["reactive-hold", "ssrl"], "a" * 40)
    other = {**b, "config": {**b["config"], "task_kwargs": {"release_after": 3.0}}}
    with pytest.raises(ValueError, match=r"B with A: they differ in config\.task_kwargs"):
        merge_sweeps([a, other], ["A", "B"])
    fewer = {**b, "completed_seeds": [0, 1]}
    with pytest.raises(ValueError, match="completed seeds 0-1 against 0-2"):
        merge_sweeps([a, fewer], ["A", "B"])
    with pytest.raises(ValueError, match="Follower 'oracle' is in both A and B"):
        merge_sweeps([a, _split(whole, ["oracle"], "a" * 40)], ["A", "B"])
    with pytest.raises(ValueError, match="'exp2' against 'exp1'"):
        merge_sweeps([a, {**b, "experiment": "exp2"}], ["A", "B"])
    with pytest.raises(ValueError, match="two or more"):
        merge_sweeps([a])


def test_exp2_sweeps_on_two_exp1_sweeps_of_the_same_seeds_merge():
    """An Exp2 sweep's exp1_sweep folder may differ (Followers trained by two exp1 sweeps);
    the per-seed Exp1 config beside it may not."""
    from ssrl.experiments.report import merge_sweeps

    def exp2(followers, exp1_sweep, trials=1000):
        exp1 = {"trials_per_phase": trials, "followers": ["x"], "task_kwargs": {}}
        return {
            "experiment": "exp2",
            "completed_seeds": [0, 1],
            "config": {"exp2": {"episodes": 300}, "exp1": exp1, "exp1_sweep": exp1_sweep},
            "followers": {f: {"overall": {}} for f in followers},
        }

    merged = merge_sweeps([exp2(["ssrl"], "../a"), exp2(["single-told"], "../b")], ["A", "B"])
    assert list(merged["followers"]) == ["ssrl", "single-told"]
    with pytest.raises(ValueError, match=r"config\.exp1\.trials_per_phase"):
        merge_sweeps([exp2(["ssrl"], "../a"), exp2(["single-told"], "../b", 500)], ["A", "B"])


def test_the_exp2_headline_pairs_the_last_100_episodes_with_the_best_reactive_and_oracle():
    from ssrl.experiments.report import exp2_headline_table

    last100 = {
        "reactive": {"0": 0.1, "1": 0.2, "2": 0.0},
        "oracle": {"0": 0.9, "1": 1.0, "2": 0.8},
        "ssrl": {"0": 0.3, "1": 0.5, "2": 0.4},
    }
    followers = {}
    for name, values in last100.items():
        overall = {"success_last100": _block_stat(values), "success_rate": _block_stat(values)}
        if name == "ssrl":
            overall.update(
                n_switches=_block_stat({"0": 5.0, "1": 5.0, "2": 5.0}),
                detection_delay_median={**_block_stat({"0": 3.0, "1": 5.0}), "undetected": 1},
                false_switch_rate=_block_stat({"0": 1.0, "1": 2.0, "2": 3.0}),
            )
        followers[name] = {"overall": overall}
    sweep = {
        "experiment": "exp2",
        "completed_seeds": [0, 1, 2],
        "config": {"exp2": {"episodes": 300, "task_kwargs": {"release_after": 2.0}}},
        "followers": followers,
    }
    head, table, best = exp2_headline_table(sweep).split("\n\n")
    assert head.startswith("Experiment 2, 300 Leader episodes per seed under release_after 2.0")
    assert best == "Best reactive Follower over the last 100 episodes: `reactive`."
    rows = {r.split(" | ")[0]: r.split(" | ")[1:] for r in table.splitlines()[2:]}
    # ssrl - reactive: 0.2, 0.3, 0.4 -> +0.30; ssrl - oracle: -0.6, -0.5, -0.4 -> -0.50
    assert rows["| `ssrl`"][2].startswith("+0.30 [") and rows["| `ssrl`"][3].startswith("-0.50 [")
    assert rows["| `ssrl`"][4] == "— in 1 of 3"  # one seed's median switch never detected
    assert rows["| `ssrl`"][5] == "2.00 [-0.48, 4.48] |"
    assert rows["| `oracle`"][3] == "0" and rows["| `oracle`"][4:] == ["-", "- |"]
