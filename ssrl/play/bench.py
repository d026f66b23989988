"""Latency of the play page, measured in Debian's headless Chromium (`python -m ssrl.play.bench`).

A real-time session (the control rate, 0.1 s) with held keys pressed and released by
Playwright while the cart runs, and three numbers, median and p95:

* key press -> command applied: from the key event's timestamp in the page to the arrival of
  the first state whose step applied it (the page's clock). It includes the wait for the next
  control step (0 to 100 ms, 50 ms on average), which the 10 Hz decision rate of the task sets;
* of which, on the server, input received -> step applied (the same wait, on its own);
* state -> frame drawn: from a state's arrival to the end of the first frame drawn with it;

and the frame rate the page drew at.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from ssrl.play.session import PlayConfig, PlaySession, source_commit


def quantiles(values) -> dict:
    v = np.asarray(list(values), np.float64)
    if v.size == 0:
        return {"n": 0, "median_ms": None, "p95_ms": None}
    return {
        "n": int(v.size),
        "median_ms": round(float(np.median(v)), 2),
        "p95_ms": round(float(np.percentile(v, 95)), 2),
    }


def measure(presses: int = 80, interval: float = 0.23, seed: int = 0) -> dict:
    from playwright.sync_api import sync_playwright

    # The browser and the server need the play extra (Playwright, aiohttp): loaded here only.
    from ssrl.play.browser import ServerThread, launch_chromium

    with tempfile.TemporaryDirectory() as tmp:
        session = PlaySession(PlayConfig(seed=seed, time_limit=600.0), Path(tmp) / "s")
        with ServerThread(session, speed=1.0) as server, sync_playwright() as p:
            browser = launch_chromium(p)
            page = browser.new_page(viewport={"width": 1000, "height": 680}, bypass_csp=True)
            page.goto(server.url)
            page.wait_for_function("window.__ssrl && window.__ssrl.role === 'play'")
            page.keyboard.press("Space")
            page.keyboard.down("ArrowUp")
            page.wait_for_function("window.__ssrl.state.running")
            frames0 = page.evaluate("[window.__ssrl.frames, performance.now()]")
            for i in range(presses):
                key = "ArrowLeft" if i % 2 == 0 else "ArrowRight"
                page.keyboard.down(key)
                time.sleep(interval)
                page.keyboard.up(key)
                time.sleep(0.02)
            time.sleep(0.3)
            stats = page.evaluate(
                "({input: __ssrl.input, frame: __ssrl.frame, frames: __ssrl.frames,"
                " now: performance.now()})"
            )
            browser.close()
            server_waits = [1000 * s for s in server.server.input_to_step]
    fps = (stats["frames"] - frames0[0]) / ((stats["now"] - frames0[1]) / 1000)
    return {
        "key_to_applied": quantiles(stats["input"]),
        "server_input_to_step": quantiles(server_waits),
        "state_to_frame": quantiles(stats["frame"]),
        "fps": round(fps, 1),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}",
        "python": platform.python_version(),
        "load_average": round(os.getloadavg()[0], 2),
        "commit": source_commit(),
        "date": time.strftime("%Y-%m-%d"),
    }


def format_rows(r: dict) -> str:
    def row(name: str, q: dict) -> str:
        return f"| {name} | {q['median_ms']} ms | {q['p95_ms']} ms | {q['n']} |"

    return "\n".join(
        [
            "| play latency (Chromium, headless) | median | p95 | samples |",
            "|---|---|---|---|",
            row("key press -> command applied (page clock)", r["key_to_applied"]),
            row("  of which: input received -> control step (server)", r["server_input_to_step"]),
            row("state -> frame drawn", r["state_to_frame"]),
            f"| frames drawn per second | {r['fps']} | | |",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--presses", type=int, default=80)
    parser.add_argument("--json", help="also write the numbers to this file")
    args = parser.parse_args(argv)
    r = measure(args.presses)
    print(format_rows(r))
    print(f"machine: {r['machine']}, load average {r['load_average']}")
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
