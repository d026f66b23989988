"""The progress displays: a run's status line per Follower (trials done, success), and a
sweep's line of seeds done, running and failed. Both on stderr: live on a terminal, a log
otherwise."""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence


class Progress:
    """One status line per Follower: trials (episodes) done and the live 50-trial success rate.

    On a terminal the line is rewritten in place; in a log (not a tty) it is printed at most
    every 15 s and when a Follower finishes.
    """

    def __init__(self, names: Sequence[str], stream=None, label: str = "success50") -> None:
        self.state = {n: (0, 1, 0.0) for n in names}
        self.stream = stream or sys.stderr  # looked up now: pytest and Jupyter swap it
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.label = label
        self.t0 = time.time()
        self._last_print = 0.0

    def update(self, name: str, done: int, total: int, rate: float) -> None:
        self.state[name] = (done, total, rate)
        now = time.time()
        if self.tty or now - self._last_print > 15 or done == total:
            self._last_print = now
            parts = []
            for n, (d, t, r) in self.state.items():
                bar = "#" * int(20 * d / t)
                parts.append(f"{n} [{bar:<20}] {d}/{t} {self.label}={r:.2f}")
            line = f"{now - self.t0:6.0f}s  " + "  ".join(parts)
            end = "\r" if self.tty and done != total else "\n"
            print(line, end=end, file=self.stream, flush=True)


class SeedProgress:
    """Seeds done, running and failed, on stderr: one live line on a terminal, else a log."""

    def __init__(self, label: str, n: int, stream=None, quiet: bool = False) -> None:
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.label, self.n, self.t0 = label, n, time.time()
        self._last = ""

    def note(self, text: str) -> None:
        if not self.quiet:
            print(("\r\033[K" if self.tty else "") + text, file=self.stream, flush=True)
            self._last = ""

    def show(self, done: Sequence[int], running: Sequence[int], failed: Sequence[int]) -> None:
        if self.quiet:
            return
        elapsed = time.time() - self.t0
        run, fail = compact_seeds(running, "-"), compact_seeds(failed, "-")
        state = (
            f"{self.label}: {len(done)}/{self.n} done, {len(running)} running (seeds {run}), "
            f"{len(failed)} failed (seeds {fail})"
        )
        if self.tty:
            print(f"\r\033[K{state}  {elapsed:5.0f}s", end="", file=self.stream, flush=True)
        elif state != self._last:
            print(f"{elapsed:6.0f}s  {state}", file=self.stream, flush=True)
        self._last = state

    def close(self) -> None:
        if self.tty and not self.quiet:
            print(file=self.stream, flush=True)


def compact_seeds(seeds, empty: str = "none") -> str:
    """Seeds in the --seeds syntax, runs compacted: [0, 1, 2, 3, 8] -> '0-3,8'."""
    out: list[str] = []
    ordered = sorted(seeds)
    i = 0
    while i < len(ordered):
        j = i
        while j + 1 < len(ordered) and ordered[j + 1] == ordered[j] + 1:
            j += 1
        out.append(str(ordered[i]) if i == j else f"{ordered[i]}-{ordered[j]}")
        i = j + 1
    return ",".join(out) or empty
