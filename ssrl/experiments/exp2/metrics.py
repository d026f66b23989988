"""Experiment 2's summary: success and learning curve per Follower, detection delays and false
switches, and the ground truth of the situations of those that recognise them."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from ssrl.engine.stepper import UNSTABLE
from ssrl.experiments.exp2.config import MOVE_LETTERS, RECOGNIZERS, Exp2Config
from ssrl.experiments.metrics import (
    SITUATION_USE_SHARE,
    delay_stats,
    detection_delays,
    normalized_mutual_information,
    situation_map,
    situations_used,
)

# summary.json's situation_definition. Purity here needs no fitted map: the belief is already
# a goal (the switching network's), so it is scored against the move directly.
SITUATION_DEFINITION = (
    "Followers with a recognizer only (null or absent for the others), over every decision "
    "step: situation_purity, the share of steps whose belief (the switching network's greedy "
    "goal of the selected situation) is the Leader's move, a step with no situation counting "
    "as wrong; situation_nmi, the normalized mutual information 2 I(situation; move) / (H + H) "
    "of the selected situation with the Leader's move; situations_used_per_move, per move the "
    f"distinct situations selected on >= {SITUATION_USE_SHARE:.0%} of the steps under it "
    "(steps with no situation left out)"
)


def switch_metrics(steps: Mapping[str, np.ndarray], recognizes: bool) -> dict:
    """Detection delay and false switches of one Follower, and for one with a recognizer the
    ground truth of its situations (`SITUATION_DEFINITION`; None, or absent, for the others).

    A switch is a segment start where the Leader's move differs from the previous segment's.
    The Follower's belief is the goal its selected situation stands for: the switching
    network's greedy goal of that situation at that step (for a Follower without a
    recognizer, its selected goal). The delay is the control steps from the switch to the
    first step whose belief is the new move, inf if the segment ends first; median and p90 by
    `metrics.delay_stats` (None where that order statistic is an undetected switch). The
    `majority_` variants map each situation to the move under which it was selected most
    often instead (`metrics.situation_map`, as in Exp1); the `goal_` variants use the
    Follower's selected internal goal, which is what it acts on. A false switch is a change of the
    selected situation (selected goal) inside an episode at any step other than a detection
    step (the first step with the right belief after a switch, a delay of 0 included); the
    rate is per 100 control steps. So a Follower that changes exactly when the Leader does has
    none, and one that never changes has none and every switch undetected. Where the records
    hold the `identified` flag, the identifiability and excess delays are given per switch as
    in Exp1 (`metrics.IDENTIFIABILITY_DEFINITION`; window: the segment).
    """
    so = steps["step_offsets"]
    move = steps["leader_move"].astype(np.int64)
    seg = steps["segment"].astype(np.int64)
    chosen = (steps["situation"] if recognizes else steps["goal"]).astype(np.int64)
    belief = (steps["situation_goal"] if recognizes else steps["goal"]).astype(np.int64)
    n = len(move)
    episode = np.repeat(np.arange(len(so) - 1), np.diff(so))
    identity = {g: g for g in range(3)}
    majority = situation_map(chosen, move, chosen >= 0) if recognizes else identity
    seg_start = np.ones(n, bool)
    seg_start[1:] = (seg[1:] != seg[:-1]) | (episode[1:] != episode[:-1])
    starts = np.flatnonzero(seg_start)
    ends = np.append(starts[1:], n)
    selected = steps["goal"].astype(np.int64)
    flags = steps.get("identified")
    delays, majority_delays, goal_delays, ident = [], [], [], []
    detection_step = np.zeros(n, bool)
    for a, b in zip(starts, ends, strict=True):
        if seg[a] == 0 or move[a] == move[a - 1]:
            continue
        d = detection_delays(belief[a:b], move[a:b], episode[a:b], [0], identity)[0]
        delays.append(d)
        majority_delays.append(
            detection_delays(chosen[a:b], move[a:b], episode[a:b], [0], majority)[0]
        )
        goal_delays.append(
            detection_delays(selected[a:b], move[a:b], episode[a:b], [0], identity)[0]
        )
        if math.isfinite(d):
            detection_step[a + int(d)] = True
        if flags is not None:
            hit = np.flatnonzero(flags[a:b])
            ident.append(float(hit[0]) + 1.0 if hit.size else math.inf)
    changed = np.zeros(n, bool)
    changed[1:] = (chosen[1:] != chosen[:-1]) & (episode[1:] == episode[:-1])
    false_changes = int(np.sum(changed & ~detection_step))
    stats, mstats, gstats = (delay_stats(x) for x in (delays, majority_delays, goal_delays))
    # Keys only some Followers or records have: absent, not null, where they do not apply.
    extra: dict = {}
    if recognizes:
        extra["situations_used_per_move"] = {
            MOVE_LETTERS[int(g)]: situations_used(chosen[move == g]) for g in np.unique(move)
        }
    if flags is not None:
        istats = delay_stats(ident)
        excess = delay_stats(
            [d - i for d, i in zip(delays, ident, strict=True) if math.isfinite(i)]
        )
        extra |= {
            "identifiability_delay_median": istats["median"],
            "identifiability_delay_p90": istats["p90"],
            "unidentifiable_switches": istats["undetected"],
            "excess_delay_median": excess["median"],
            "excess_delay_p90": excess["p90"],
        }
    return {
        "detection_delay_median": stats["median"],
        "detection_delay_p90": stats["p90"],
        "n_switches": stats["n_switches"],
        "undetected_switches": stats["undetected"],
        "majority_delay_median": mstats["median"],
        "majority_delay_p90": mstats["p90"],
        "goal_delay_median": gstats["median"],
        "goal_delay_p90": gstats["p90"],
        "false_switch_rate": 100.0 * false_changes / max(n, 1),
        # Ground truth beside the fitted map: the belief scored against the move, and the NMI
        # of the chosen situation (goal) with it, which no map fitted to these steps flatters.
        "situation_purity": float(np.mean(belief == move)) if recognizes and n else None,
        "situation_nmi": normalized_mutual_information(chosen, move) if recognizes else None,
        "situation_map": {MOVE_LETTERS[g]: int(s) for g, s in sorted(majority.items())},
    } | extra


def summarize_exp2(
    config: Exp2Config, rows: Mapping[str, list[dict]], steps: Mapping[str, dict]
) -> dict:
    out = {
        "experiment": "exp2",
        "seed": config.seed,
        "episodes": config.episodes,
        "from_dir": config.from_dir,
        "detection_delay_definition": switch_metrics.__doc__.split("\n\n", 1)[1].strip(),
        "situation_definition": SITUATION_DEFINITION,
        "followers": {},
    }
    for name in config.followers:
        r = rows[name]
        succ = np.array([x["success"] for x in r], dtype=np.float64)
        blocks = [
            float(succ[i : i + config.block].mean()) for i in range(0, len(succ), config.block)
        ]
        statuses: dict[str, int] = {}
        for x in r:
            statuses[x["status"]] = statuses.get(x["status"], 0) + 1
        last = r[-min(100, len(r)) :]
        paths: dict[str, int] = {}
        for x in last:
            paths[x["moves"]] = paths.get(x["moves"], 0) + 1
        recognizes = name in RECOGNIZERS
        f = {
            "success_rate": float(succ.mean()),
            "success_last100": float(succ[-100:].mean()),
            "learning_curve": blocks,
            "status_counts": statuses,
            # Episodes a physics fault ended (stepper.UNSTABLE): counted, never hidden.
            "unstable_episodes": statuses.get(UNSTABLE, 0),
            "paths_last100": dict(sorted(paths.items(), key=lambda kv: -kv[1])),
            "belief": "situation" if recognizes else "selected goal",
        }
        f.update(switch_metrics(steps[name], recognizes))
        out["followers"][name] = f
    return out
