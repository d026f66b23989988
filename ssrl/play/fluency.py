"""How well the person and the Follower worked together, beside success.

The fluency measures of human-robot co-manipulation (interaction force, time each agent acts,
time both act, time neither acts), adapted to this cart:

* disagreement: the mean |theta_L - theta_F| over a trial's steps, in rad. The cart's steering
  settles at the average of the two targets (K = 0.5), so each steering servo pushes against
  the other in proportion to this difference: it is the cart's interaction force, up to the
  servo gain. ``push_disagreement`` is the same for the wheel-speed targets, in rad/s;
* leader_push, follower_push, both_push, neither_push: seconds in which only the person, only
  the Follower, both, or neither drive the wheels (|omega| >= PUSH_THRESHOLD);
* detection_delay: control steps from the person's goal switch (inside the trial, or at its
  start when the goal differs from the last trial's) to the Follower's detection of the new
  goal by the one rule of every table (`ssrl.experiments.detection`: its pursued goal stays on
  the new goal for `HOLD_STEPS` steps, or to the trial's end); ``inf`` ("never") where the trial
  ends first, empty where the trial has no switch.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence

import numpy as np

from ssrl.experiments.detection import detect
from ssrl.play import engine

PUSH_THRESHOLD = 0.5  # rad/s, a sixth of the wheel-speed range


def trial_fluency(
    arrays: Mapping[str, np.ndarray], dt: float, switch_step: int | None = None
) -> dict:
    """The fluency columns of one trial's records (`session.record_layout`)."""
    lead = np.asarray(arrays["leader_action"], np.float64).reshape(-1, 2)
    follow = np.asarray(arrays["action"], np.float64).reshape(-1, 2)
    n = len(lead)
    lp = np.abs(lead[:, 1]) >= PUSH_THRESHOLD
    fp = np.abs(follow[:, 1]) >= PUSH_THRESHOLD
    out = {
        "disagreement": round(float(np.mean(np.abs(lead[:, 0] - follow[:, 0]))), 6) if n else 0.0,
        "push_disagreement": round(float(np.mean(np.abs(lead[:, 1] - follow[:, 1]))), 6)
        if n
        else 0.0,
        "leader_push": round(float(np.sum(lp & ~fp)) * dt, 6),
        "follower_push": round(float(np.sum(fp & ~lp)) * dt, 6),
        "both_push": round(float(np.sum(lp & fp)) * dt, 6),
        "neither_push": round(float(np.sum(~lp & ~fp)) * dt, 6),
        "detection_delay": "",
    }
    if switch_step is not None and switch_step < n:
        belief = np.asarray(arrays["goal"], np.int64)
        found = detect(belief, np.asarray(arrays["leader_goal"], np.int64), [switch_step])
        out["detection_delay"] = found.delays[0]
    return out


def csv_line(row: Mapping, columns: Sequence[str]) -> str:
    """One trials.csv line (the Follower's name first, as every run's trials.csv)."""
    buf = io.StringIO()
    csv.DictWriter(buf, fieldnames=columns, lineterminator="\n", extrasaction="ignore").writerow(
        {k: ("inf" if isinstance(v, float) and math.isinf(v) else v) for k, v in row.items()}
    )
    return buf.getvalue()


def summarize(rows: Sequence[Mapping], dt: float) -> dict:
    """The session's totals: success, the fluency measures and the detection delays."""
    steps = sum(int(r["steps"]) for r in rows)
    total = steps * dt
    delays = [float(r["detection_delay"]) for r in rows if r["detection_delay"] != ""]

    def weighted(key: str) -> float | None:
        if not steps:
            return None
        return round(sum(float(r[key]) * int(r["steps"]) for r in rows) / steps, 6)

    times = {k: round(sum(float(r[k]) for r in rows), 6) for k in _PUSH_KEYS}
    return {
        "experiment": "play",
        "trials": len(rows),
        "successes": sum(int(r["success"]) for r in rows),
        "success_rate": round(sum(int(r["success"]) for r in rows) / len(rows), 6)
        if rows
        else None,
        "statuses": _count(r["status"] for r in rows),
        "seconds": round(total, 6),
        "disagreement": weighted("disagreement"),
        "push_disagreement": weighted("push_disagreement"),
        "push_seconds": times,
        "push_share": {k: round(v / total, 6) if total else None for k, v in times.items()},
        "detection_delay": engine.delay_stats(delays),
        "definitions": __doc__.split("\n\n", 1)[1].strip(),
    }


_PUSH_KEYS = ("leader_push", "follower_push", "both_push", "neither_push")


def _count(values) -> dict[str, int]:
    out: dict[str, int] = {}
    for v in values:
        out[v] = out.get(v, 0) + 1
    return out
