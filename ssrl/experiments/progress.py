"""The one progress display of a run: a status line per Follower, trials done and success."""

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
