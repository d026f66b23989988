"""A play server on a thread of its own and Debian's Chromium under Playwright (tests, bench).

Playwright drives the system's Chromium (`CHROMIUM`); it never downloads a browser."""

from __future__ import annotations

import asyncio
import threading

from ssrl.play.server import PlayServer
from ssrl.play.session import PlaySession

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)


def launch_chromium(playwright):
    """Headless Chromium from the system's package."""
    return playwright.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))


class ServerThread:
    """`PlayServer` on its own event loop thread, on a free loopback port."""

    def __init__(self, session: PlaySession, speed: float = 1.0) -> None:
        self.session = session
        self.loop = asyncio.new_event_loop()
        self.server = PlayServer(session, port=0, speed=speed)
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)

    def __enter__(self) -> ServerThread:
        self._thread.start()
        self.call(self.server.start())
        return self

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server.port}/"

    def call(self, coro, timeout: float = 30.0):
        """Runs `coro` on the server's loop and waits for it."""
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    def __exit__(self, *exc) -> None:
        try:
            self.call(self.server.stop())
        finally:
            self.loop.call_soon_threadsafe(self.loop.stop)
            self._thread.join(10)
            self.loop.close()
