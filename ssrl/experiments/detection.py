"""The one detection rule every table uses: detection delays and false switches of a belief.

**The belief.** At each control step a Follower believes the Leader holds one goal: the goal it
is pursuing at that step (the goal its switching network selected for its current situation; a
Follower without situations, its selected goal; the told oracle, the goal it was told). Where
nothing is selected (the open-loop replay of `ssrl detect-sweep`), the belief is the goal the
frozen switching network would select most probably for the detector's situation, its greedy
goal. A situation thus stands for the goal pursued in it at that step, nothing fitted
afterwards; two situations standing for one goal are one belief.

**A detection** of a switch at step s is the first step t >= s from which the belief stays on
the new goal for `HOLD_STEPS` steps, or until the switch's window ends (the next switch, or
the end of the trial or segment where the window is one); the delay is t - s (0: right at the
switch), inf ("never") if no such step exists. A belief that touches the new goal for a few
steps and leaves it has not detected it.

**A false switch** is a change of the belief, between two steps of one episode, to a goal the
Leader does not hold at that step. A change to the Leader's goal (a detection or a correction)
is never false, so a blip, in either direction, counts once: a wrong excursion where it
leaves the right goal, a premature jump to the right goal where it falls back. A change of
situation that keeps the goal is no change of belief.

Why `HOLD_STEPS` = 10 (1 s of 0.1 s control steps): a belief that flickers at random over the
three goals holds one goal for 10 steps with probability 3^-9 = 5e-5, so chance detections,
which a one-step rule counts at the first lucky step (a median of 1 step for pure chance),
vanish; yet 10 steps is well under the shortest switch window (the mid-trial block's switch
comes 20-80 steps into a 160-step trial, and a shorter window ends the hold) and under the
cart's own response (a committed goal moves it visibly in about a second), so a detector that
settles on the new goal is not penalized.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

HOLD_STEPS = 10

DEFINITION = (
    "belief: the goal the Follower pursues at the step (its switching network's selection for "
    "its situation; without situations its selected goal); detection: the first step from "
    f"which the belief stays on the new goal for {HOLD_STEPS} steps or until the switch's "
    "window ends (next switch; mid-trial: the trial's end; Exp2: the segment's end), delay = "
    "that step - the switch step, never if none; false switch: a change of the belief between "
    "two steps of one episode to a goal the Leader does not hold at that step, per 100 steps "
    "(ssrl.experiments.detection)"
)


@dataclass(frozen=True)
class Detection:
    """Per switch its delay (inf: undetected) and detection step (None: undetected); the false
    switches of the whole sequence and its length."""

    delays: list[float]
    detection_steps: list[int | None]
    false_switches: int
    steps: int

    @property
    def false_switch_rate(self) -> float:
        """False switches per 100 steps."""
        return 100.0 * self.false_switches / max(self.steps, 1)


def _int_array(name: str, x) -> np.ndarray:
    a = np.asarray(x)
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-d, got shape {a.shape}")
    if a.size and not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{name} must hold goal indices (integers), got dtype {a.dtype}")
    return a.astype(np.int64)


def detect(
    belief: Sequence[int] | np.ndarray,
    truth: Sequence[int] | np.ndarray,
    switch_steps: Sequence[int],
    window_ends: Sequence[int] | None = None,
    continues: Sequence[bool] | np.ndarray | None = None,
    hold: int = HOLD_STEPS,
) -> Detection:
    """Detections and false switches of `belief` against the Leader's goal `truth` (per step).

    `switch_steps`: the steps (indices into the arrays, increasing) at which a switch happens;
    `window_ends`: per switch, the step its window ends before (exclusive; default the next
    switch, the last one the sequence's end), never past the next switch; `continues`: per
    step, whether it follows the previous step in one episode (default: every step but the
    first), so a change across an episode boundary is no false switch."""
    b = _int_array("belief", belief)
    g = _int_array("truth", truth)
    n = b.size
    if g.size != n:
        raise ValueError(f"belief and truth differ in length: {n} and {g.size}")
    if isinstance(hold, bool) or not isinstance(hold, int | np.integer) or hold < 1:
        raise ValueError(f"hold must be an integer >= 1, got {hold!r}")
    starts = [int(s) for s in switch_steps]
    if any(not 0 <= s < n for s in starts) or starts != sorted(set(starts)):
        raise ValueError(f"switch_steps must be increasing steps in [0, {n}), got {starts}")
    nxt = starts[1:] + [n] if starts else []
    if window_ends is None:
        ends = nxt
    else:
        ends = [int(e) for e in window_ends]
        if len(ends) != len(starts):
            raise ValueError(f"{len(ends)} window ends for {len(starts)} switches")
        bad = [(s, e) for s, e, m in zip(starts, ends, nxt, strict=True) if not s < e <= m]
        if bad:
            raise ValueError(f"a window must end after its switch and by the next: {bad}")
    delays: list[float] = []
    steps: list[int | None] = []
    for s, e in zip(starts, ends, strict=True):
        on = b[s:e] == g[s]
        # run[i]: how many steps from s + i on the belief stays on the new goal (to e at most)
        run = np.zeros(on.size + 1, np.int64)
        for i in range(on.size - 1, -1, -1):
            run[i] = run[i + 1] + 1 if on[i] else 0
        left = np.arange(on.size, 0, -1)  # steps from s + i to the window's end
        ok = np.flatnonzero(on & (run[:-1] >= np.minimum(hold, left)))
        if ok.size:
            delays.append(float(ok[0]))
            steps.append(s + int(ok[0]))
        else:
            delays.append(math.inf)
            steps.append(None)
    cont = np.ones(n, bool) if continues is None else np.asarray(continues, bool)
    if cont.shape != (n,):
        raise ValueError(f"continues must have one flag per step ({n}), got shape {cont.shape}")
    changed = np.zeros(n, bool)
    changed[1:] = (b[1:] != b[:-1]) & cont[1:]
    false = int(np.sum(changed & (b != g)))
    return Detection(delays, steps, false, n)
