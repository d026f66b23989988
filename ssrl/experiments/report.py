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
    # Only Followers with a recognizer have purity and delays (they carry n_switches).
    return entry.get(key) if "n_switches" in entry else ...


def exp1_report(run_dirs: Sequence[str | os.PathLike]) -> str:
    summaries = [read_json(Path(d) / "summary.json") for d in run_dirs]
    seeds = [s["seed"] for s in summaries]
    followers = list(summaries[0]["followers"])
    lines = [f"Seeds {', '.join(map(str, seeds))}: mean (min-max over seeds).", ""]
    lines.append(
        "| follower | phase | Leader goal | success_last100 | recovery_trials | "
        "situation_purity | situations |"
    )
    lines.append("|---|---|---|---|---|---|---|")
    for name in followers:
        for p, phase in enumerate(summaries[0]["followers"][name]["phases"]):
            got = [s["followers"][name]["phases"][p] for s in summaries]
            lines.append(
                f"| {name} | {p + 1} | {phase['leader_goal']} "
                f"| {_cell([g['success_last100'] for g in got])} "
                f"| {_cell([g['recovery_trials'] for g in got], 0)} "
                f"| {_cell([g.get('situation_purity', ...) for g in got], 3)} "
                f"| {_cell([g.get('n_situations', ...) for g in got], 0)} |"
            )
    if all("switching" in s for s in summaries):
        lines += ["", "| follower | k | success | goal match | purity | delay median | delay p90 |"]
        lines.append("|---|---|---|---|---|---|---|")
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
                f"| {_cell([_applicable(g, 'detection_delay_median') for g in got], 0)} "
                f"| {_cell([_applicable(g, 'detection_delay_p90') for g in got], 0)} |"
            )
    return "\n".join(lines)
