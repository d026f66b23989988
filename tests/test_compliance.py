"""The compliance study: its config's checks, the table and figures as pure functions of a
hand-built summary, and a two-trial run end to end."""

import json

import pytest

from ssrl.cli import main as cli_main
from ssrl.config import ConfigError
from ssrl.experiments.exp1 import plan_trials
from ssrl.followers.registry import file_label
from ssrl.studies import compliance
from ssrl.studies.compliance import ComplianceConfig
from ssrl.studies.compliance_report import (
    discriminates,
    draw_figures,
    point_label,
    reactive_best,
    summary_table,
)

FOLLOWERS = ["reactive", "reactive-hold", "oracle", "ideal-observer", "ssrl"]


def _entry(*per_seed):
    from ssrl.experiments.metrics import t_interval

    return {
        "per_seed": {str(i): v for i, v in enumerate(per_seed)},
        "trials": 10,
        **t_interval(per_seed),
    }


def _point(value, reactive, hold, oracle, ideal, ssrl):
    kw = {} if value is None else {"release_after": value}
    return {
        "condition": "release_after",
        "value": value,
        "task_kwargs": kw,
        "run": f"compliance/{point_label(kw)}",
        "success": {
            "reactive": _entry(*reactive),
            "reactive-hold": _entry(*hold),
            "oracle": _entry(*oracle),
            "ideal-observer": _entry(*ideal),
            "ssrl": _entry(*ssrl),
        },
        "learning_last100": {},
    }


def _summary():
    points = [
        _point(0.0, (0.3, 0.4), (0.3, 0.3), (1.0, 0.9), (0.3, 0.4), (0.2, 0.3)),
        _point(2.0, (0.3, 0.4), (0.5, 0.6), (1.0, 1.0), (0.9, 0.9), (0.4, 0.6)),
        _point(None, (1.0, 1.0), (1.0, 1.0), (1.0, 1.0), (1.0, 1.0), (0.9, 1.0)),
    ]
    return {
        "format_version": compliance.FORMAT_VERSION,
        "study": "compliance",
        "provenance": {"commit": "abc", "dirty": False, "version": "0.1.0", "command": "x"},
        "scale": {
            "seeds": [0, 1],
            "schedule": ["up"],
            "trials_per_phase": 5,
            "k": 1,
            "trials_per_k": 10,
            "time_limit_s": 16.0,
        },
        "followers": FOLLOWERS,
        "points": points,
    }


def test_point_labels():
    assert point_label({}) == "paper-task"
    assert point_label({"release_after": 2.0}) == "release_after=2"
    assert point_label({"leader_duty": 0.3, "authority": 0.1}) == "authority=0.1+leader_duty=0.3"


def test_best_reactive_and_discrimination():
    s = _summary()
    low, mid, never = s["points"]
    assert reactive_best(mid) == ("reactive-hold", pytest.approx(0.55))
    assert not discriminates(low)  # the ideal observer fails too: nothing identifies the goal
    assert discriminates(mid)  # 0.9 and 1.0 against 0.55
    assert not discriminates(never)  # everyone succeeds
    assert not discriminates(mid, succeed=0.95)


def test_table_holds_the_numbers_and_the_finding():
    text = summary_table(_summary())
    rows = [line for line in text.splitlines() if line.startswith("| 2 |")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    # reactive-hold 0.55 over seeds 0.5, 0.6: the 95 % t-interval is 0.55 +- 12.71 * 0.05.
    assert cells[2] == "0.55 [-0.09, 1.19]"
    assert cells[3] == "1.00 [1.00, 1.00]"
    assert cells[-2:] == ["`reactive-hold`", "+0.35"]
    assert "| never |" in text
    assert "release_after, learned: oracle and ideal-observer >= 0.80 with" in text
    assert "Follower >= 0.20 below both at: 2." in text
    assert "PD-driven" not in text  # that pair is not in this summary


def test_table_of_one_seed_has_no_interval():
    s = _summary()
    s["scale"]["seeds"] = [0]
    for p in s["points"]:
        for name, e in p["success"].items():
            p["success"][name] = _entry(e["per_seed"]["0"])
    text = summary_table(s)
    assert "| 2 | 0.30 | 0.50 | 1.00 | 0.90 | 0.40 | `reactive-hold` | +0.40 |" in text


def test_wrong_summary_is_refused():
    with pytest.raises(ValueError, match="format_version"):
        summary_table({"format_version": 99, "study": "compliance"})


def test_figures_are_drawn(tmp_path):
    paths = draw_figures(_summary(), tmp_path / "figs")
    assert [p.name for p in paths] == ["compliance_release_after.png"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_summary_command_reprints_and_redraws(tmp_path, capsys):
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(_summary()))
    figs = tmp_path / "figs"
    assert cli_main(["compliance", "--summary", str(path), "--figures", str(figs)]) == 0
    out = capsys.readouterr().out
    assert summary_table(_summary()) in out
    assert (figs / "compliance_release_after.png").exists()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"sweeps": {"grip": (1.0,)}}, "unknown condition 'grip'"),
        ({"sweeps": {"leader_duty": (0.0,)}}, "leader_duty must be"),
        ({"sweeps": {"authority": (None,)}}, "None is not a value of authority"),
        ({"sweeps": {"authority": ()}}, "non-empty list"),
        ({"sweeps": {"authority": (0.1, 0.1)}}, "lists a value twice"),
        ({"seeds": (0, 0)}, "lists a seed twice"),
        ({"trials_per_k": 0}, "trials_per_k"),
        ({"trained": ("ssrl",)}, "needs 'oracle'"),
        ({"trained": ("oracle", "ideal-observer")}, "k = 1 block only"),
        ({"evaluated": ("nobody",)}, "unknown follower 'nobody'"),
        ({"train_at": {"grip": (1.0,)}}, "'grip' is not one of the sweeps"),
        ({"train_at": {"authority": (0.3,)}}, "0.3 is not one of the sweep's values"),
        ({"base": {"grip": 1.0}}, "base: unknown condition 'grip'"),
        ({"base": {"authority": 0.3}}, "'authority' is also swept"),
        ({"base": {"yaw_rate_noise": -1.0}}, "yaw_rate_noise"),
        ({"base": [("release_after", 2.0)]}, "base must be a mapping"),
    ],
)
def test_config_refuses_bad_values(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        ComplianceConfig(**kwargs)


def test_default_values_share_the_papers_task():
    points = ComplianceConfig().points()
    kwargs = {(k, v): kw for k, v, kw in points}
    assert kwargs[("release_after", None)] == {}
    assert kwargs[("leader_duty", 1.0)] == {} == kwargs[("authority", 0.5)]
    assert kwargs[("release_after", 2.0)] == {"release_after": 2.0}


def test_a_held_condition_is_under_every_point_and_named_in_the_table(tmp_path, capsys):
    """--base holds a condition under every point (sensor noise swept under show and release);
    --train-at none plays only the Followers that need no training."""
    from ssrl.studies.compliance import main as compliance_main

    config = ComplianceConfig(
        sweeps={"yaw_rate_noise": (0.0, 0.01)}, base={"release_after": 2.0}, train_at={}
    )
    assert [kw for _, _, kw in config.points()] == [
        {"release_after": 2.0},
        {"release_after": 2.0, "yaw_rate_noise": 0.01},
    ]
    assert not any(trained for _, trained in config.plan().values())
    args = ["--sweep", "yaw_rate_noise=0,0.01", "--base", "release_after=2", "--train-at"]
    args += ["none", "--trials-per-k", "1", "--seeds", "0", "--workers", "1"]
    out = tmp_path / "runs"
    results, figures = tmp_path / "results", tmp_path / "figures"
    assert (
        compliance_main(
            [*args, "--out", str(out), "--results", str(results), "--figures", str(figures)]
        )
        == 0
    )
    summary = json.loads((results / "summary.json").read_text())
    assert summary["base"] == {"release_after": 2.0}
    assert "--base release_after=2 --seeds 0 --train-at none" in summary["provenance"]["command"]
    assert [p["task_kwargs"] for p in summary["points"]] == [
        {"release_after": 2.0},
        {"release_after": 2.0, "yaw_rate_noise": 0.01},
    ]
    assert set(summary["points"][0]["success"]) == set(config.untrained())
    printed = capsys.readouterr().out
    assert "learners trained none (only the Followers that need no training play)" in printed
    assert "every point under release_after 2." in printed
    # No learner played, so no learner's column and no line about the learned references.
    assert "`oracle`" not in printed and "learned:" not in printed and "`told-copy`" in printed
    assert [p.name for p in figures.iterdir()] == [
        "compliance_yaw_rate_noise_under_release_after-2.png"
    ]
    with pytest.raises(ConfigError, match="--base takes KEY=V, one value"):
        compliance_main([*args[:2], "--base", "release_after=1,2", "--out", str(out)])
    # The release clock is a name; the others are numbers, and a word among them is refused.
    assert compliance._parse_sweep("release_clock=goal,episode") == (
        "release_clock",
        ("goal", "episode"),
    )
    with pytest.raises(ConfigError, match="'goal' is not a number"):
        compliance._parse_sweep("release_after=goal")


def test_two_trials_end_to_end(tmp_path):
    config = ComplianceConfig(
        sweeps={"release_after": (1.0,), "leader_duty": (0.5,)},
        train_at={"release_after": (1.0,)},
        schedule=("up",),
        trials_per_phase=1,
        trials_per_k=1,
        trained=("oracle",),
        evaluated=("reactive", "ideal-observer", compliance.TOLD_COPY),
        out=str(tmp_path / "runs"),
        workers=1,
    )
    compliance.run_study(config, quiet=True)
    summary = compliance.build_summary(config, "ssrl compliance ...")
    point, untrained = summary["points"]
    assert point["task_kwargs"] == {"release_after": 1.0} and point["learners_trained"]
    assert set(point["success"]) == {"reactive", "ideal-observer", "oracle", compliance.TOLD_COPY}
    # Where the learners are not trained, only the Followers that need no training play.
    assert not untrained["learners_trained"] and untrained["learning_last100"] == {}
    assert set(untrained["success"]) == {"reactive", compliance.TOLD_COPY}
    assert not (compliance.seed_dir(config, {"leader_duty": 0.5}, 0) / "train").exists()
    for entry in point["success"].values():
        assert entry["trials"] == 1 and entry["per_seed"]["0"] in (0.0, 1.0)
    assert summary["provenance"]["commit"] is None or len(summary["provenance"]["commit"]) == 40
    assert "/tmp" not in json.dumps(summary) and str(tmp_path) not in json.dumps(summary)
    # The block is Experiment 1's k = 1 block after that schedule, the same for every Follower.
    folder = compliance.seed_dir(config, {"release_after": 1.0}, 0)
    block = compliance._block_config(config, 0, {"release_after": 1.0})
    expected = [p.goal for p in plan_trials(block)[1:]]
    saved = {}
    for name in ("reactive", "ideal-observer", "oracle", compliance.TOLD_COPY):
        saved[name] = json.loads((folder / f"kblock_{file_label(name)}.json").read_text())
        assert saved[name]["leader_goal"] == expected and saved[name]["first_trial"] == 1
    assert saved["ideal-observer"]["tables_from"] == "oracle"
    # A second run finds every block done and changes nothing.
    before = {p: p.stat().st_mtime_ns for p in folder.glob("kblock_*.json")}
    compliance.run_study(config, quiet=True)
    assert {p: p.stat().st_mtime_ns for p in folder.glob("kblock_*.json")} == before
    text = summary_table(summary)
    assert text.count("| 1 |") == 1 and text.count("| 0.5 |") == 1
    assert "`told-copy`" in text


def test_ideal_copy_steers_as_the_leader_toward_its_belief():
    """With the posterior certain of a goal, its command is the Leader's PD toward that goal;
    it learns nothing (its Q-tables stay as built)."""
    import numpy as np

    from ssrl.followers.base import FollowerObservation
    from ssrl.leader import PDLeader
    from ssrl.tasks import truck

    goals = truck.DEFAULT_GOALS
    f = compliance.ideal_copy(goals, None, 0)
    q0 = [q.state_dict()["values"].copy() for q in f.q]
    f.attach_predictor(lambda commands, action: [np.zeros(4) for _ in commands])
    f.begin_trial(0)
    f.filter.log_p = np.log(np.array([0.01, 0.01, 0.98]))
    obs = FollowerObservation(position=np.array([0.5, 0.2]), heading=0.3, yaw_rate=0.0, step=0)
    leader = PDLeader(goals)
    assert f.act(obs) == leader.act(obs.position, obs.heading, "right")
    assert f.info()["goal"] == "right"
    assert all(np.array_equal(a, q.state_dict()["values"]) for a, q in zip(q0, f.q, strict=True))


def test_pd_driven_pair_and_goal_match_in_the_table():
    s = _summary()
    told, copy = compliance.TOLD_COPY, compliance.IDEAL_COPY
    s["followers"] = [*FOLLOWERS, told, copy]
    for p, c in zip(s["points"], (0.35, 0.95, 1.0), strict=True):
        p["success"][told] = _entry(1.0, 1.0)
        p["success"][copy] = {**_entry(c, c), "goal_match_per_seed": {"0": c, "1": c - 0.1}}
    text = summary_table(s)
    assert "`told-copy` | `ideal-copy` | best reactive | gap learned | gap PD-driven |" in text
    row = next(line for line in text.splitlines() if line.startswith("| 2 |"))
    assert row.endswith("| `reactive-hold` | +0.35 | +0.40 | 0.90 |")
    assert "release_after, PD-driven: told-copy and ideal-copy >= 0.80 with" in text
    assert "below both at: 2." in text.split("PD-driven:")[1]


def test_the_noise_aware_pair_is_read_beside_the_plain_one():
    s = _summary()
    told, copy, aware = compliance.TOLD_COPY, compliance.IDEAL_COPY, compliance.IDEAL_COPY_AWARE
    s["followers"] = [*FOLLOWERS, told, copy, aware]
    for p, c in zip(s["points"], (0.35, 0.6, 1.0), strict=True):
        p["success"][told] = _entry(1.0, 1.0)
        p["success"][copy] = {**_entry(c, c), "goal_match_per_seed": {"0": c, "1": c}}
        p["success"][aware] = {**_entry(1.0, 0.9), "goal_match_per_seed": {"0": 1.0, "1": 0.9}}
    text = summary_table(s)
    assert "| gap PD-driven | gap PD-driven, noise-aware | `ideal-copy` goal match |" in text
    row = next(line for line in text.splitlines() if line.startswith("| 2 |"))
    # plain: min(1.0, 0.6) - 0.55; aware: min(1.0, 0.95) - 0.55; then both goal matches
    assert row.endswith("| `reactive-hold` | +0.35 | +0.05 | +0.40 | 0.60 | 0.95 |")
    assert "release_after, PD-driven: told-copy and ideal-copy >= 0.80" in text
    aware_line = text.split("PD-driven, noise-aware:")[1].splitlines()[0]
    assert "told-copy and ideal-copy-aware >= 0.80" in aware_line and "at: 0, 2." in aware_line


def test_committed_summary_reprints():
    """The committed study's summary loads and tabulates; its provenance is relative."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "docs/results/compliance/summary.json"
    summary = json.loads(path.read_text())
    text = summary_table(summary)
    assert text.count("| never |") == 1 and "release_after, PD-driven" in text
    assert summary["provenance"]["commit"] and not summary["provenance"]["dirty"]
    assert "/work" not in json.dumps(summary) and "/tmp" not in json.dumps(summary)
