"""The progress displays: a run's status line of its Followers (trials done, success), and a
sweep's line of seeds done, running and failed. Both on stderr: live on a terminal, a log
otherwise."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence


class Progress:
    """The Followers' status on one line: per Follower trials (episodes) done, or waiting, or
    done, and the live 50-trial success rate.

    On a terminal the line is redrawn in place and never wider than the terminal: it drops the
    bars, then the counts, then the rates, then shows totals only, and cuts what is still too
    long. In a log
    (not a tty) a plain line is printed at most every 15 s and when a Follower finishes.
    """

    BAR = 10  # characters of a Follower's bar

    def __init__(
        self, names: Sequence[str], stream=None, label: str = "success50", width: int | None = None
    ) -> None:
        self.state: dict[str, tuple[int, int, float] | None] = {n: None for n in names}
        self.stream = stream or sys.stderr  # looked up now: pytest and Jupyter swap it
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.label = label
        self.width = width  # None: the terminal's, looked up at each line
        self.t0 = time.time()
        self._last_print = 0.0

    def update(self, name: str, done: int, total: int, rate: float) -> None:
        self.state[name] = (done, total, rate)
        now = time.time()
        if not (self.tty or now - self._last_print > 15 or done == total):
            return
        self._last_print = now
        if self.tty:
            end = "\n" if done == total else ""
            line = self.line(self._columns() - 1, now)
            print("\r\033[K" + line, end=end, file=self.stream, flush=True)
        else:
            print(self.line(None, now, detail=1), file=self.stream, flush=True)

    def line(self, width: int | None, now: float | None = None, detail: int = 0) -> str:
        """The status line at `detail` 0 (bars) or more, the first that fits in `width`."""
        elapsed = f"{(now or time.time()) - self.t0:5.0f}s "
        for level in range(detail, 4):
            text = elapsed + "  ".join(self._part(n, s, level) for n, s in self.state.items())
            if width is None or len(text) <= width:
                return text
        text = elapsed + self._totals()
        return text if len(text) <= width else text[: max(width - 3, 0)] + "..."

    def _part(self, name: str, state: tuple[int, int, float] | None, level: int) -> str:
        if state is None:
            return f"{name} waiting" if level < 2 else f"{name} -"
        if level == 3:
            return f"{name} {100 * state[0] // state[1]}%"
        done, total, rate = state
        if level == 0:
            bar = "#" * int(self.BAR * done / total)
            return f"{name} [{bar:<{self.BAR}}] {done}/{total} {self.label}={rate:.2f}"
        if level == 1:
            return f"{name} {done}/{total} {rate:.2f}"
        return f"{name} {100 * done // total}% {rate:.2f}"

    def _totals(self) -> str:
        states = [s for s in self.state.values() if s is not None]
        finished = sum(d == t for d, t, _ in states)
        done, total = sum(s[0] for s in states), sum(s[1] for s in states)
        waiting = len(self.state) - len(states)
        return (
            f"{len(states) - finished} running, {waiting} waiting, {finished} done; "
            f"{done}/{total} trials"
        )

    def _columns(self) -> int:
        if self.width is not None:
            return self.width
        try:
            return int(os.environ["COLUMNS"])
        except (KeyError, ValueError):
            pass
        try:
            return os.get_terminal_size(self.stream.fileno()).columns
        except (AttributeError, ValueError, OSError):
            return 80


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
