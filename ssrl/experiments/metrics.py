"""Turning trials into numbers: success, recovery, situation purity, goal match."""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence

import numpy as np

RECOVERY_WINDOW = 50
RECOVERY_LEVEL = 0.8
PURITY_SKIP = 50  # trials at the start of each phase left out of situation purity


def recovery_trials(
    successes: Sequence[int], window: int = RECOVERY_WINDOW, level: float = RECOVERY_LEVEL
) -> int | None:
    """Trials from the phase start until the `window`-trial moving success first reaches `level`.

    The moving success at trial t is the mean over trials t .. t + window - 1 of the phase (the
    window that starts at t), so the answer is the first trial from which the Follower succeeds
    reliably; windows never reach back into the previous phase. None if it never does (or the
    phase is shorter than the window).
    """
    s = np.asarray(successes, dtype=np.float64)
    if len(s) < window:
        return None
    moving = np.convolve(s, np.ones(window) / window, mode="valid")
    hits = np.flatnonzero(moving >= level - 1e-12)
    return int(hits[0]) if hits.size else None


def moving_average(x: Sequence[float], window: int) -> np.ndarray:
    """Trailing moving average; the first values average what there is so far."""
    x = np.asarray(x, dtype=np.float64)
    c = np.cumsum(np.concatenate([[0.0], x]))
    n = np.arange(1, len(x) + 1)
    lo = np.maximum(0, n - window)
    return (c[n] - c[lo]) / (n - lo)


def situation_map(
    situation: np.ndarray, leader_goal: np.ndarray, keep: np.ndarray
) -> dict[int, int]:
    """Leader goal index -> the situation selected most often while it held (majority vote)."""
    out = {}
    for g in np.unique(leader_goal[keep]):
        sel = situation[keep & (leader_goal == g)]
        if sel.size:
            out[int(g)] = Counter(sel.tolist()).most_common(1)[0][0]
    return out


def summarize_exp1(
    config, goal_names: Sequence[str], rows: Mapping[str, list[dict]], steps: Mapping[str, dict]
) -> dict:
    """summary.json of Experiment 1; goal indices in `steps` index `goal_names`."""
    goal_names = list(goal_names)
    out = {
        "experiment": "exp1",
        "seed": config.seed,
        "schedule": list(config.schedule),
        "trials_per_phase": config.trials_per_phase,
        "recovery_definition": (
            f"trials from the phase start to the first trial t such that trials t..t+"
            f"{RECOVERY_WINDOW - 1} of the phase succeed at >= {RECOVERY_LEVEL}"
        ),
        "purity_definition": (
            f"share of decision steps, after the first {PURITY_SKIP} trials of each phase, whose "
            "selected situation is the one selected most often under the Leader's goal"
        ),
        "followers": {},
    }
    for name in config.followers:
        r = rows[name]
        st = steps[name]
        n_trials = len(r)
        step_trial = np.repeat(np.arange(n_trials), np.diff(st["step_offsets"]))
        trial_phase = np.array([x["phase"] for x in r])
        step_phase = trial_phase[step_trial]
        phase_start = {p: min(x["trial"] for x in r if x["phase"] == p) for p in set(trial_phase)}
        in_phase_index = step_trial - np.array([phase_start[p] for p in step_phase])
        keep = in_phase_index >= PURITY_SKIP
        has_recognizer = name == "ssrl"
        mapping = situation_map(st["situation"], st["leader_goal"], keep) if has_recognizer else {}
        phases = []
        for p in sorted(set(trial_phase)):
            pr = [x for x in r if x["phase"] == p]
            succ = [x["success"] for x in pr]
            goal = pr[0]["leader_goal"]
            entry = {
                "phase": int(p),
                "leader_goal": goal,
                "trials": len(pr),
                "success_rate": float(np.mean(succ)),
                "success_last100": float(np.mean(succ[-100:])),
                "recovery_trials": recovery_trials(succ),
                "goal_match": float(np.mean([x["follower_goal"] == goal for x in pr])),
            }
            if has_recognizer:
                sel = keep & (step_phase == p)
                g = goal_names.index(goal)
                entry["n_situations"] = int(pr[-1]["n_situations"])
                entry["situation"] = mapping.get(g)
                entry["situation_purity"] = (
                    float(np.mean(st["situation"][sel] == mapping[g])) if sel.any() else None
                )
            phases.append(entry)
        f = {
            "success_rate": float(np.mean([x["success"] for x in r])),
            "goal_match": float(np.mean([x["follower_goal"] == x["leader_goal"] for x in r])),
            "phases": phases,
        }
        if has_recognizer:
            f["n_situations"] = int(r[-1]["n_situations"])
            f["situation_map"] = {goal_names[g]: s for g, s in sorted(mapping.items())}
            f["distinct_situations_per_goal"] = len(set(mapping.values())) == len(mapping)
            lookup = np.full(len(goal_names), -2)
            for g, s in mapping.items():
                lookup[g] = s
            mapped = lookup[st["leader_goal"].astype(np.int64)]
            f["situation_purity"] = (
                float(np.mean(st["situation"][keep] == mapped[keep])) if keep.any() else None
            )
        out["followers"][name] = f
    return out
