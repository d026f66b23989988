"""Experiment 2's summary: success and learning curve per Follower, detection delays and false
switches, and the ground truth of the situations of those that recognise them."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from ssrl.engine.stepper import UNSTABLE
from ssrl.experiments.detection import DEFINITION as DETECTION_DEFINITION
from ssrl.experiments.detection import detect
from ssrl.experiments.exp2.config import EXP2_FOLLOWERS, MOVE_LETTERS, RECOGNIZERS, Exp2Config
from ssrl.experiments.metrics import (
    SITUATION_USE_SHARE,
    delay_stats,
    normalized_mutual_information,
    situation_map,
    situations_used,
)
from ssrl.followers.registry import resolve_follower

# summary.json's situation_definition. Purity here needs no fitted map: the belief is already
# a goal (the switching network's), so it is scored against the move directly.
SITUATION_DEFINITION = (
    "Followers with a recognizer only (null or absent for the others), over every decision "
    "step: situation_purity, the share of steps whose belief (the goal the Follower pursues, "
    "ssrl.experiments.detection) is the Leader's move; situation_nmi, the normalized mutual "
    "information 2 I(situation; move) / (H + H) of the selected situation with the Leader's "
    "move; situations_used_per_move, per move the "
    f"distinct situations selected on >= {SITUATION_USE_SHARE:.0%} of the steps under it "
    "(steps with no situation left out)"
)


def switch_metrics(steps: Mapping[str, np.ndarray], recognizes: bool) -> dict:
    """Detection delay and false switches of one Follower, and for one with a recognizer the
    ground truth of its situations (`SITUATION_DEFINITION`; None, or absent, for the others).

    A switch is a segment start where the Leader's move differs from the previous segment's;
    its window is its segment. Detections and false switches follow the one rule of every
    table (`ssrl.experiments.detection`, its `DEFINITION`): the belief is the goal the Follower
    pursues at the step (its selected goal), a detection the first step from which it stays
    on the new move for `detection.HOLD_STEPS` steps or to the segment's end, a false switch a
    change of it inside an episode to a move the Leader is not making. Median and p90 by
    `metrics.delay_stats` (None where that order statistic is an undetected switch). Where the
    records hold the `identified` flag, the identifiability and excess delays are given per
    switch as in Exp1 (`metrics.IDENTIFIABILITY_DEFINITION`; window: the segment).
    """
    so = steps["step_offsets"]
    move = steps["leader_move"].astype(np.int64)
    seg = steps["segment"].astype(np.int64)
    chosen = (steps["situation"] if recognizes else steps["goal"]).astype(np.int64)
    belief = steps["goal"].astype(np.int64)
    n = len(move)
    episode = np.repeat(np.arange(len(so) - 1), np.diff(so))
    majority = situation_map(chosen, move, chosen >= 0) if recognizes else {g: g for g in range(3)}
    seg_start = np.ones(n, bool)
    seg_start[1:] = (seg[1:] != seg[:-1]) | (episode[1:] != episode[:-1])
    starts = np.flatnonzero(seg_start)
    ends = np.append(starts[1:], n)
    switches = [
        (int(a), int(b))
        for a, b in zip(starts, ends, strict=True)
        if seg[a] != 0 and move[a] != move[a - 1]
    ]
    continues = np.zeros(n, bool)
    continues[1:] = episode[1:] == episode[:-1]
    found = detect(
        belief, move, [a for a, _ in switches], [b for _, b in switches], continues=continues
    )
    delays = found.delays
    flags = steps.get("identified")
    ident = []
    if flags is not None:
        for a, b in switches:
            hit = np.flatnonzero(flags[a:b])
            ident.append(float(hit[0]) + 1.0 if hit.size else math.inf)
    stats = delay_stats(delays)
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
        "false_switch_rate": found.false_switch_rate,
        # Ground truth beside the fitted map: the belief scored against the move, and the NMI
        # of the chosen situation (goal) with it, which no map fitted to these steps flatters.
        "situation_purity": float(np.mean(belief == move)) if recognizes and n else None,
        "situation_nmi": normalized_mutual_information(chosen, move) if recognizes else None,
        "situation_map": {MOVE_LETTERS[g]: int(s) for g, s in sorted(majority.items())},
    } | extra


# What switch_metrics gives of the belief's timing (the identifiability delay is the physics'
# and stays for every Follower).
BELIEF_KEYS = (
    "detection_delay_median",
    "detection_delay_p90",
    "n_switches",
    "undetected_switches",
    "false_switch_rate",
    "excess_delay_median",
    "excess_delay_p90",
)


def _believes_goal(name: str) -> bool:
    """Whether the Follower's selected goal is its belief about the Leader's (`believes_goal`,
    as Exp1's summary asks)."""
    kind = EXP2_FOLLOWERS.get(name, name)
    return bool(getattr(resolve_follower(kind), "believes_goal", False))


def summarize_exp2(
    config: Exp2Config, rows: Mapping[str, list[dict]], steps: Mapping[str, dict]
) -> dict:
    out = {
        "experiment": "exp2",
        "seed": config.seed,
        "episodes": config.episodes,
        "from_dir": config.from_dir,
        "detection_delay_definition": DETECTION_DEFINITION,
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
        # As in Exp1's tables, a belief is timed only where the Follower infers one: a
        # recognizer's situation, or the goal of one that believes it (the ideal observer). A
        # told Follower's goal is the move itself, a reactive one's is no belief at all.
        believes = not recognizes and _believes_goal(name)
        f = {
            "success_rate": float(succ.mean()),
            "success_last100": float(succ[-100:].mean()),
            "learning_curve": blocks,
            "status_counts": statuses,
            # Episodes a physics fault ended (stepper.UNSTABLE): counted, never hidden.
            "unstable_episodes": statuses.get(UNSTABLE, 0),
            "paths_last100": dict(sorted(paths.items(), key=lambda kv: -kv[1])),
            "belief": "situation" if recognizes else "selected goal" if believes else None,
        }
        timed = switch_metrics(steps[name], recognizes)
        if not (recognizes or believes):
            timed = {k: v for k, v in timed.items() if k not in BELIEF_KEYS}
        f.update(timed)
        out["followers"][name] = f
    return out
