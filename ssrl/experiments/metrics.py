"""Turning trials into numbers: success, recovery, situation purity, goal match."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from typing import Any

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


def normalized_mutual_information(a: np.ndarray, b: np.ndarray) -> float | None:
    """NMI of two labelings of the same steps: 2 I(a; b) / (H(a) + H(b)), in [0, 1].

    1 when each labeling determines the other (whatever the label names), 0 when they are
    independent. Unlike purity it is not scored against a map fitted to the same data, so two
    Leader goals sharing one situation lower it. None when neither labeling varies (H = 0)."""
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"labelings must be 1-d and of one length, got {a.shape} and {b.shape}")
    if a.size == 0:
        return None
    _, ai = np.unique(a, return_inverse=True)
    _, bi = np.unique(b, return_inverse=True)
    joint = np.zeros((ai.max() + 1, bi.max() + 1))
    np.add.at(joint, (ai, bi), 1.0)
    joint /= a.size
    pa, pb = joint.sum(1), joint.sum(0)

    def entropy(p: np.ndarray) -> float:
        p = p[p > 0]
        return float(-(p * np.log(p)).sum())

    h = entropy(pa) + entropy(pb)
    if h == 0.0:
        return None
    nz = joint > 0
    mi = float((joint[nz] * np.log(joint[nz] / np.outer(pa, pb)[nz])).sum())
    return max(0.0, min(1.0, 2.0 * mi / h))


SITUATION_USE_SHARE = 0.01


def situations_used(situation: np.ndarray, share: float = SITUATION_USE_SHARE) -> int:
    """Distinct situations selected on at least `share` of the given steps (a one-step blip
    is no situation in use); unassigned steps (< 0) are left out."""
    sel = np.asarray(situation, dtype=np.int64)
    sel = sel[sel >= 0]
    if sel.size == 0:
        return 0
    _, counts = np.unique(sel, return_counts=True)
    return int(np.sum(counts >= share * sel.size))


def delays_until_correct(
    correct: np.ndarray,
    step_trial: np.ndarray,
    switch_steps: Sequence[int],
    same_trial_only: bool = False,
) -> list[float]:
    """Control steps from each switch to the first step where `correct` holds; inf where the
    next switch (or, with `same_trial_only`, the trial's end) comes first. `switch_steps`
    index the flat per-step arrays."""
    out = []
    bounds = sorted(switch_steps) + [len(correct)]
    for i, start in enumerate(bounds[:-1]):
        end = bounds[i + 1]
        if same_trial_only:
            end = min(end, int(np.searchsorted(step_trial, step_trial[start], side="right")))
        hit = np.flatnonzero(correct[start:end])
        out.append(float(hit[0]) if hit.size else float("inf"))
    return out


def delay_stats(delays: Sequence[float]) -> dict:
    """Median and 90th percentile of detection delays; None where the order statistic falls
    on an undetected switch."""
    d = np.sort(np.asarray(delays, dtype=np.float64))
    if d.size == 0:
        return {"median": None, "p90": None, "n_switches": 0, "undetected": 0}

    def q(p: float):
        v = d[min(len(d) - 1, int(np.ceil(p * len(d))) - 1)]
        return None if not np.isfinite(v) else float(v)

    return {
        "median": q(0.5),
        "p90": q(0.9),
        "n_switches": int(d.size),
        "undetected": int(np.sum(~np.isfinite(d))),
    }


IDENTIFIABILITY_DEFINITION = (
    "decision steps from the Leader's switch to the first decision made on an observation that "
    "tells its old goal from its new one: t* - switch + 1, where t* is the first step at which "
    "one control step simulated from the run's state with the Follower's actual action and the "
    "old goal's Leader command gives a next (x, y, heading, yaw rate) that differs from the "
    "run's by more than the tolerance (1e-4 m, 1e-4 m, 1e-4 rad, 1e-3 rad/s; "
    "ssrl.engine.identifiability); 'never' if no step of the switch's trial (Exp2: "
    "segment) does. excess_delay: detection delay minus identifiability delay, per "
    "identifiable switch; an undetected switch stays 'never'."
)


def identifiability_entry(
    identified: np.ndarray,
    step_trial: np.ndarray,
    switch_steps: Sequence[int],
    same_trial_only: bool,
    detection: Sequence[float] | None,
) -> dict:
    """Identifiability and excess delays of one block's switches (`identifiability`).

    `identified` is the per-step flag the run records (1 at t*, the step whose next observation
    first told the Leader's old goal from its new one); the identifiability delay of a switch at
    s is t* - s + 1, inf ('never') where no step of its window was flagged. The excess delay is
    the detection delay minus the identifiability delay, per identifiable switch (an undetected
    switch stays 'never'). Median and p90 by `delay_stats`."""
    flags = np.asarray(identified).astype(bool)
    ident = [
        d + 1.0 for d in delays_until_correct(flags, step_trial, switch_steps, same_trial_only)
    ]
    stats = delay_stats(ident)
    out = {
        "identifiability_delay_median": stats["median"],
        "identifiability_delay_p90": stats["p90"],
        "unidentifiable_switches": stats["undetected"],
        "excess_delay_median": None,
        "excess_delay_p90": None,
    }
    if detection is not None:
        ex = delay_stats([d - i for d, i in zip(detection, ident, strict=True) if np.isfinite(i)])
        out["excess_delay_median"] = ex["median"]
        out["excess_delay_p90"] = ex["p90"]
    return out


# -- over seeds --------------------------------------------------------------------------------

CONFIDENCE = 0.95  # of the sweeps' and reports' intervals


def merged_order(orders: Sequence[Sequence[str]]) -> list[str]:
    """The keys of several mappings (seeds, rows of a table) in one order: each mapping's own,
    a key missing from the first placed after the key it follows where it does appear (so
    [U, R] and [U, UR, R] give [U, UR, R]), one that follows none first."""
    out: list[str] = []
    for order in orders:
        prev = None
        for key in order:
            if key not in out:
                out.insert(0 if prev is None else out.index(prev) + 1, key)
            prev = key
    return out


def t_interval(values: Sequence[float], confidence: float = CONFIDENCE) -> dict[str, Any]:
    """Mean, sample std and the two-sided Student-t interval of the mean over `values`."""
    from scipy import stats

    x = np.asarray([v for v in values if v is not None], dtype=np.float64)
    n = int(x.size)
    out: dict[str, Any] = {"n": n, "mean": None, "std": None, "ci_low": None, "ci_high": None}
    if n == 0:
        return out
    mean = float(x.mean())
    out["mean"] = mean
    if n >= 2:
        std = float(x.std(ddof=1))
        half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * std / math.sqrt(n)
        out.update(std=std, ci_low=mean - half, ci_high=mean + half)
    return out


def paired_success(a: Sequence[int], b: Sequence[int]) -> dict[str, Any]:
    """Two Followers' successes (0/1) on the same trials, a's minus b's trial by trial: the
    mean difference with its sample std and Student-t interval over trials (`t_interval`),
    and the trials in which they differ, a better or b better. The core that every paired
    comparison on common random numbers reports (`ssrl identifiability --compare`,
    `ssrl exp2-eval`), each adding what it knows of the trials."""
    sa, sb = np.asarray(a, np.int64), np.asarray(b, np.int64)
    if sa.shape != sb.shape:
        raise ValueError(f"the records have {sa.size} and {sb.size} trials")
    d = sa - sb
    return {
        **t_interval(d.tolist()),
        "differ": int((d != 0).sum()),
        "a_better": int((d > 0).sum()),
        "b_better": int((d < 0).sum()),
    }
