"""Experiment 1's summary: per Follower and phase success, recovery, situation purity and goal
match, and per switching block the detection and identifiability delays (the statistics
themselves are `experiments.metrics`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ssrl.experiments.detection import DEFINITION as DETECTION_DEFINITION
from ssrl.experiments.detection import detect
from ssrl.experiments.metrics import (
    IDENTIFIABILITY_DEFINITION,
    PURITY_SKIP,
    RECOVERY_LEVEL,
    RECOVERY_WINDOW,
    SITUATION_USE_SHARE,
    delay_stats,
    identifiability_entry,
    normalized_mutual_information,
    recovery_trials,
    situation_map,
    situations_used,
)
from ssrl.followers.registry import resolve_follower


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
        "nmi_definition": (
            "normalized mutual information 2 I(situation; Leader goal) / (H + H) over the same "
            "decision steps as purity (switching blocks: every step of the block); "
            f"situations_used: distinct situations selected on >= {SITUATION_USE_SHARE:.0%} of "
            "the steps under one Leader goal"
        ),
        "followers": {},
    }
    mappings: dict[str, dict[int, int]] = {}
    recognizes: dict[str, bool] = {}
    for name in config.followers:
        all_rows = rows[name]
        r = [x for x in all_rows if x.get("block", "learn") == "learn"]
        st = steps[name]
        n_trials = len(all_rows)
        step_trial = np.repeat(np.arange(n_trials), np.diff(st["step_offsets"]))
        trial_phase = np.array([x["phase"] for x in all_rows])
        learning = np.array([x.get("block", "learn") == "learn" for x in all_rows])
        step_phase = trial_phase[step_trial]
        phase_start: dict[int, int] = {}
        for x in all_rows:
            phase_start.setdefault(x["phase"], x["trial"])
        in_phase_index = step_trial - np.array([phase_start[p] for p in step_phase])
        keep = (in_phase_index >= PURITY_SKIP) & learning[step_trial]
        # Purity means something only for a Follower that tells situations apart.
        has_recognizer = bool(getattr(resolve_follower(name), "recognizes_situations", False))
        mapping = situation_map(st["situation"], st["leader_goal"], keep) if has_recognizer else {}
        mappings[name], recognizes[name] = mapping, has_recognizer
        phases = []
        for p in sorted({x["phase"] for x in r}):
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
                entry["situations_used"] = situations_used(st["situation"][sel])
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
            f["situation_nmi"] = normalized_mutual_information(
                st["situation"][keep], st["leader_goal"][keep]
            )
        out["followers"][name] = f
    believes = {n: bool(getattr(resolve_follower(n), "believes_goal", False)) for n in rows}
    switching = summarize_switching(goal_names, rows, steps, mappings, recognizes, believes)
    if switching:
        out["switching"] = switching
        out["detection_delay_definition"] = (
            f"{DETECTION_DEFINITION}. Purity in these blocks: share of steps whose belief is "
            "the Leader's goal."
        )
        out["identifiability_delay_definition"] = IDENTIFIABILITY_DEFINITION
    return out


def summarize_switching(
    goal_names: Sequence[str],
    rows: Mapping[str, list[dict]],
    steps: Mapping[str, dict],
    mappings: Mapping[str, Mapping[int, int]],
    recognizes: Mapping[str, bool],
    believes_goal: Mapping[str, bool] | None = None,
) -> list[dict]:
    """The evaluation blocks after the schedule: per block (k or mid) and Follower.

    `believes_goal`: Followers without a recognizer whose selected goal is their belief about
    the Leader's (the ideal observer): their detection delay is on the selected goal."""
    believes_goal = believes_goal or {}
    out = []
    for name, r in rows.items():
        st = steps[name]
        so = st["step_offsets"]
        step_trial = np.repeat(np.arange(len(r)), np.diff(so))
        blocks = [b for b in dict.fromkeys(x["block"] for x in r) if b != "learn"]
        for block in blocks:
            trials = [x for x in r if x["block"] == block]
            t0, t1 = trials[0]["trial"], trials[-1]["trial"] + 1
            a, b = int(so[t0]), int(so[t1])
            entry = {
                "k": int(block[2:]) if block.startswith("k=") else "mid",
                "follower": name,
                "trials": len(trials),
                "success_rate": float(np.mean([x["success"] for x in trials])),
                "goal_match": float(
                    np.mean([x["follower_goal"] == x["leader_goal"] for x in trials])
                ),
                "situation_purity": None,
                "situation_nmi": None,
                "detection_delay_median": None,
                "detection_delay_p90": None,
            }
            idx = np.arange(a, b)
            prev = np.maximum(idx - 1, 0)
            changed = (st["leader_goal"][idx] != st["leader_goal"][prev]) & (idx > 0)
            if block == "mid":  # only the switches inside a trial
                changed &= step_trial[idx] == step_trial[prev]
            switch_steps = np.flatnonzero(changed).tolist()
            lg = st["leader_goal"][a:b].astype(np.int64)
            delays = None
            belief = st["goal"][a:b].astype(np.int64)  # the goal pursued: `detection`
            if recognizes.get(name):
                sit = st["situation"][a:b]
                entry["situation_purity"] = float(np.mean(belief == lg))
                entry["situation_nmi"] = normalized_mutual_information(sit, lg)
                entry["situations_used_per_goal"] = {
                    goal_names[int(g)]: situations_used(sit[lg == g]) for g in np.unique(lg)
                }
            if recognizes.get(name) or believes_goal.get(name):
                ends = None
                if block == "mid":  # a switch's window ends with its trial
                    trial_end = np.searchsorted(step_trial[a:b], step_trial[a:b], side="right")
                    ends = [int(trial_end[s]) for s in switch_steps]
                found = detect(belief, lg, switch_steps, window_ends=ends)
                delays = found.delays
                stats = delay_stats(delays)
                entry["detection_delay_median"] = stats["median"]
                entry["detection_delay_p90"] = stats["p90"]
                entry["n_switches"] = stats["n_switches"]
                entry["undetected_switches"] = stats["undetected"]
                entry["false_switch_rate"] = found.false_switch_rate
            if "identified" in st:
                entry.update(
                    identifiability_entry(
                        st["identified"][a:b], step_trial[a:b], switch_steps, block == "mid", delays
                    )
                )
            out.append(entry)
    return out
