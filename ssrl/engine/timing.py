"""Timing two pieces of work side by side: the bottom layer of `ssrl bench` (imports no ssrl).

Interleaving round by round makes both see the same machine load, so their ratio means
something on a shared machine where each alone would not.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class BenchRow:
    """One row of `ssrl bench`: a piece's median cost against the baseline it wraps."""

    name: str
    unit: str
    measured: float  # median cost of the piece
    baseline: float  # median cost of the raw physics it wraps
    ratio: float  # measured / baseline
    target: str  # our target, in words

    def line(self) -> str:
        return (
            f"| {self.name} | {self.measured:.1f} {self.unit} | {self.baseline:.1f} {self.unit} "
            f"| {self.ratio:.2f} | {self.target} |"
        )


def interleaved(
    a: Callable[[], None], b: Callable[[], None], rounds: int
) -> tuple[list[float], list[float]]:
    """Wall-clock seconds of `a` and of `b`, each run once per round, alternating."""
    ta, tb = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        a()
        t1 = time.perf_counter()
        b()
        t2 = time.perf_counter()
        ta.append(t1 - t0)
        tb.append(t2 - t1)
    return ta, tb


def side_by_side(
    name: str,
    piece: Callable[[], None],
    baseline: Callable[[], None],
    per: float | Callable[[], float],
    rounds: int,
    unit: str,
    target: str,
    scale: float = 1e6,
) -> BenchRow:
    """The row of `piece` against `baseline`: both run once to warm up, then `interleaved`;
    each median is divided by `per` units of work (a callable is read after the warm-up, for
    work the piece counts as it runs) and multiplied by `scale` (1e6: microseconds)."""
    piece(), baseline()
    t_piece, t_base = interleaved(piece, baseline, rounds)
    n = per() if callable(per) else per
    measured = statistics.median(t_piece) / n * scale
    base = statistics.median(t_base) / n * scale
    return BenchRow(name, unit, measured, base, measured / base, target)
