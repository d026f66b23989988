"""`ssrl report RUN_DIR...`: Markdown tables of Experiment 1 over seeds, from summary.json.

Each cell is the mean over the runs given, with the range (min-max) across them, so a README
table is printed from the measured files rather than copied by hand.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ssrl.storage import read_json

IDENT_KEYS = (
    "identifiability_delay_median",
    "identifiability_delay_p90",
    "excess_delay_median",
    "excess_delay_p90",
)
IDENT_HEAD = " identifiable median | identifiable p90 | excess median | excess p90 |"


def _cell(values: Sequence, digits: int = 2) -> str:
    """Mean (min-max); None counts as "never" (e.g. no recovery), a missing key as "-"."""
    values = [v for v in values if v is not ...]
    if not values:
        return "-"
    vals = [v for v in values if v is not None]
    missing = len(values) - len(vals)
    if not vals:
        return "never" if missing else "-"
    lo, hi, mean = min(vals), max(vals), float(np.mean(vals))
    text = (
        f"{mean:.{digits}f}" if lo == hi else f"{mean:.{digits}f} ({lo:.{digits}f}-{hi:.{digits}f})"
    )
    return text + (f", {missing} never" if missing else "")


def _applicable(entry: dict, key: str):
    # Only Followers with a recognizer have purity and delays (they carry n_switches); one
    # whose belief is its goal (the ideal observer) has delays but no purity (None there).
    if "n_switches" not in entry:
        return ...
    value = entry.get(key)
    return ... if value is None and key.startswith("situation_") else value


def exp1_report(run_dirs: Sequence[str | os.PathLike]) -> str:
    summaries = [read_json(Path(d) / "summary.json") for d in run_dirs]
    seeds = [s["seed"] for s in summaries]
    followers = list(summaries[0]["followers"])
    lines = [f"Seeds {', '.join(map(str, seeds))}: mean (min-max over seeds).", ""]
    lines.append(
        "| follower | phase | Leader goal | success_last100 | recovery_trials | goal_match | "
        "situation_purity | situations | situations used |"
    )
    lines.append("|---|---|---|---|---|---|---|---|---|")
    for name in followers:
        for p, phase in enumerate(summaries[0]["followers"][name]["phases"]):
            got = [s["followers"][name]["phases"][p] for s in summaries]
            lines.append(
                f"| {name} | {p + 1} | {phase['leader_goal']} "
                f"| {_cell([g['success_last100'] for g in got])} "
                f"| {_cell([g['recovery_trials'] for g in got], 0)} "
                f"| {_cell([g['goal_match'] for g in got])} "
                f"| {_cell([g.get('situation_purity', ...) for g in got], 3)} "
                f"| {_cell([g.get('n_situations', ...) for g in got], 0)} "
                f"| {_cell([g.get('situations_used', ...) for g in got], 0)} |"
            )
    nmi = [
        (name, [s["followers"][name].get("situation_nmi", ...) for s in summaries])
        for name in followers
    ]
    nmi = [(name, v) for name, v in nmi if any(x is not ... for x in v)]
    if nmi:
        lines += ["", "| follower | situation NMI with the Leader's goal, learning phases |"]
        lines.append("|---|---|")
        lines += [f"| {name} | {_cell(v, 3)} |" for name, v in nmi]
    if all("switching" in s for s in summaries):
        # Runs that measured it (issue 15) add the identifiability and excess delays.
        ident = any(IDENT_KEYS[0] in e for s in summaries for e in s["switching"])
        head = "| follower | k | success | goal match | purity | NMI | delay median | delay p90 |"
        if ident:
            head += IDENT_HEAD
        lines += ["", head]
        lines.append("|---" * (8 + 4 * ident) + "|")
        keys = [(e["follower"], e["k"]) for e in summaries[0]["switching"]]
        for name, k in keys:
            got = [
                next(e for e in s["switching"] if e["follower"] == name and e["k"] == k)
                for s in summaries
            ]
            lines.append(
                f"| {name} | {k} | {_cell([g['success_rate'] for g in got])} "
                f"| {_cell([g['goal_match'] for g in got])} "
                f"| {_cell([_applicable(g, 'situation_purity') for g in got], 3)} "
                f"| {_cell([_applicable(g, 'situation_nmi') for g in got], 3)} "
                f"| {_cell([_applicable(g, 'detection_delay_median') for g in got], 0)} "
                f"| {_cell([_applicable(g, 'detection_delay_p90') for g in got], 0)} |"
                + (
                    "".join(f" {_cell([g.get(k, ...) for g in got], 0)} |" for k in IDENT_KEYS[:2])
                    + "".join(
                        f" {_cell([_applicable(g, k) for g in got], 0)} |" for k in IDENT_KEYS[2:]
                    )
                    if ident
                    else ""
                )
            )
    return "\n".join(lines)


def _mean_sd(values: Sequence[float | None], digits: int = 2) -> str:
    """Mean ± sample standard deviation [95 % Student-t interval] over seeds, then the per-seed
    values in seed order. A seed whose value is None (an order statistic that falls on an
    undetected switch) is shown as "—", and then no mean is given."""
    from ssrl.experiments.sweep import t_interval

    per_seed = ", ".join("—" if v is None else f"{v:.{digits}f}" for v in values)
    undetected = sum(v is None for v in values)
    if undetected:  # a mean over the other seeds would hide them: give the values only
        return f"— in {undetected} of {len(values)} ({per_seed})"
    t = t_interval(values)
    if t["std"] is None:
        return f"{t['mean']:.{digits}f} ({per_seed})"
    return (
        f"{t['mean']:.{digits}f} ± {t['std']:.{digits}f} "
        f"[{t['ci_low']:.{digits}f}, {t['ci_high']:.{digits}f}] ({per_seed})"
    )


def _nmi_cell(values: Sequence[float | None]) -> str:
    """NMI over seeds; "-" for a Follower with no situations (None in every seed)."""
    return "-" if all(v is None for v in values) else _mean_sd(values, 3)


def exp2_report(run_dirs: Sequence[str | os.PathLike]) -> str:
    """Experiment 2 over seeds: success, detection and false switches per Follower, then how
    the episodes ended and which paths the Leader took, summed over seeds."""
    summaries = [read_json(Path(d) / "summary.json") for d in run_dirs]
    for d, s in zip(run_dirs, summaries, strict=True):
        if s.get("experiment") != "exp2":
            raise ValueError(
                f"{d} is not an Experiment 2 run (summary.json: {s.get('experiment')})"
            )
    seeds = [s["seed"] for s in summaries]
    followers = list(summaries[0]["followers"])
    episodes = sorted({s["episodes"] for s in summaries})
    lines = [
        f"Seeds {', '.join(map(str, seeds))}, {'/'.join(map(str, episodes))} Leader episodes "
        "each: mean ± sample standard deviation [95 % t-interval] (per-seed values).",
        "",
        "| follower | success_last100 | success, all episodes | detection delay median "
        "| delay p90 | false switches / 100 steps | situation NMI with the move |",
        "|---|---|---|---|---|---|---|",
    ]
    ident = any(IDENT_KEYS[0] in f for s in summaries for f in s["followers"].values())
    if ident:  # runs that measured it (issue 15)
        lines[-2] += IDENT_HEAD
        lines[-1] += "---|" * 4
    for name in followers:
        got = [s["followers"][name] for s in summaries]
        extra = "".join(f" {_mean_sd([g.get(k) for g in got], 0)} |" for k in IDENT_KEYS if ident)
        lines.append(
            f"| `{name}` | {_mean_sd([g['success_last100'] for g in got])} "
            f"| {_mean_sd([g['success_rate'] for g in got])} "
            f"| {_mean_sd([g['detection_delay_median'] for g in got], 0)} "
            f"| {_mean_sd([g['detection_delay_p90'] for g in got], 0)} "
            f"| {_mean_sd([g['false_switch_rate'] for g in got])} "
            f"| {_nmi_cell([g.get('situation_nmi') for g in got])} |" + extra
        )
    lines += [
        "",
        "| follower | how the episodes ended (all seeds) | Leader's paths, last 100 "
        "episodes of each seed |",
        "|---|---|---|",
    ]
    for name in followers:
        ends: dict[str, int] = {}
        paths: dict[str, int] = {}
        for s in summaries:
            for k, v in s["followers"][name]["status_counts"].items():
                ends[k] = ends.get(k, 0) + v
            for k, v in s["followers"][name]["paths_last100"].items():
                paths[k] = paths.get(k, 0) + v
        total = sum(paths.values())
        end_text = ", ".join(f"{k} {v}" for k, v in sorted(ends.items(), key=lambda kv: -kv[1]))
        path_text = ", ".join(
            f"{k or '(none)'} {100 * v / total:.0f} %"
            for k, v in sorted(paths.items(), key=lambda kv: -kv[1])[:3]
        )
        lines.append(f"| `{name}` | {end_text} | {path_text} |")
    return "\n".join(lines)


def report(run_dirs: Sequence[str | os.PathLike]) -> str:
    """The tables of `ssrl report`: Experiment 1 or Experiment 2 runs, by their summary.json."""
    kinds = {read_json(Path(d) / "summary.json").get("experiment", "exp1") for d in run_dirs}
    if len(kinds) > 1:
        raise ValueError(f"ssrl report takes runs of one experiment, got {sorted(kinds)}")
    return exp2_report(run_dirs) if kinds == {"exp2"} else exp1_report(run_dirs)
