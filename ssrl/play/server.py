"""The play server: the simulation at the control rate, the page and its websocket (aiohttp).

One client controls (the first to ask), the others watch; when the controller leaves, the
earliest watcher that asked to play takes its seat. The server steps the `PlaySession` every
control interval while a trial runs, with the command the controller's held keys (or gamepad)
give at that moment, and sends every client the state after each step. Each client has a
sender of its own holding only the latest state and a few notices, so a slow client drops
frames instead of growing a queue. Every message is checked (`protocol`): a bad one gets an
``error`` reply naming what is wrong, a flood is cut by a token bucket (and a client that keeps
flooding is disconnected), and the server keeps running. A controller that leaves mid-trial
ends it as ``disconnected``; the trial is written at once.

Requests from another origin, or (bound to loopback) with a Host header that is not a
loopback name, are refused: a web page elsewhere cannot drive the cart through the
person's browser. Static files come only from the package's ``static/`` folder.
"""

from __future__ import annotations

import asyncio
import collections
import json
import time
from pathlib import Path

from aiohttp import WSMsgType, web

from ssrl.play import protocol
from ssrl.play.session import KEY_BITS, PlaySession, person_command

STATIC = Path(__file__).parent / "static"
LOOPBACK = ("127.0.0.1", "localhost", "::1", "[::1]")
MAX_CLIENTS = 8
MAX_NOTICES = 16  # notices (errors, trial ends) held per client; older ones are dropped
FLOOD_CLOSE = 500  # refused messages after which a client is disconnected
LATENCY_KEEP = 2000  # input-to-step latencies kept for the benchmark
CSP = "default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'"


class Client:
    """One websocket: its role, its rate limiter and what waits to be sent to it."""

    def __init__(self, ws: web.WebSocketResponse, number: int, rate: float, burst: float):
        self.ws, self.number = ws, number
        self.role = "watch"
        self.wants_play = False
        self.limiter = protocol.RateLimiter(rate, burst)
        self.notices: collections.deque[str] = collections.deque(maxlen=MAX_NOTICES)
        self.state: str | None = None
        self.wake = asyncio.Event()
        self.last_error = 0.0

    def send(self, text: str, notice: bool = False) -> None:
        if notice:
            self.notices.append(text)
        else:
            self.state = text
        self.wake.set()

    def error(self, text: str) -> None:
        self.send(json.dumps({"type": "error", "error": text}), notice=True)


class PlayServer:
    """Serves `session` on host:port; `speed` > 1 runs the clock faster (tests)."""

    def __init__(
        self,
        session: PlaySession,
        host: str = "127.0.0.1",
        port: int = 8765,
        speed: float = 1.0,
        rate: float = 100.0,
        burst: float = 200.0,
    ) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed!r}")
        self.session, self.host, self.port, self.speed = session, host, port, float(speed)
        self.rate, self.burst = rate, burst
        self.clients: list[Client] = []
        self.controller: Client | None = None
        self.keys = 0
        self.stick = (0.0, 0.0)
        self.seq: int | None = None  # the last input's sequence number
        # When each input since the last step arrived (perf_counter), for the benchmark.
        self._inputs_at: collections.deque[float] = collections.deque(maxlen=256)
        self.input_to_step: collections.deque[float] = collections.deque(maxlen=LATENCY_KEEP)
        self._count = 0
        self._ticker: asyncio.Task | None = None
        self._runner: web.AppRunner | None = None
        self.app = self._make_app()

    # -- the web application ---------------------------------------------------------------

    def _make_app(self) -> web.Application:
        app = web.Application(middlewares=[self._guard], client_max_size=4096)
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._websocket)
        app.router.add_static("/static/", STATIC, follow_symlinks=False)
        return app

    @web.middleware
    async def _guard(self, request: web.Request, handler):
        host = request.host.rsplit(":", 1)[0] if not request.host.endswith("]") else request.host
        if self.host in LOOPBACK and host not in LOOPBACK:
            raise web.HTTPForbidden(text=f"host {request.host!r} is not this machine")
        origin = request.headers.get("Origin")
        if origin is not None and origin != f"http://{request.host}":
            raise web.HTTPForbidden(text=f"origin {origin!r} may not use this server")
        response = await handler(request)
        response.headers["Content-Security-Policy"] = CSP
        response.headers["X-Content-Type-Options"] = "nosniff"
        return response

    async def _index(self, request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html")

    async def start(self) -> None:
        # Ctrl-C ends the session now: a request still in flight gets 2 s, not aiohttp's 60.
        self._runner = web.AppRunner(self.app, access_log=None, shutdown_timeout=2.0)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        if self.port == 0:  # the port the system chose
            self.port = site._server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        """Ends a trial in progress (written as ``interrupted``), closes the session."""
        if self._ticker is not None:
            self._ticker.cancel()
        self.session.close()
        for c in list(self.clients):
            await c.ws.close()
        if self._runner is not None:
            await self._runner.cleanup()

    # -- clients ---------------------------------------------------------------------------

    async def _websocket(self, request: web.Request) -> web.WebSocketResponse:
        if len(self.clients) >= MAX_CLIENTS:
            raise web.HTTPServiceUnavailable(text=f"at most {MAX_CLIENTS} clients at a time")
        ws = web.WebSocketResponse(max_msg_size=64 * 1024, heartbeat=20.0)
        await ws.prepare(request)
        self._count += 1
        client = Client(ws, self._count, self.rate, self.burst)
        self.clients.append(client)
        sender = asyncio.create_task(self._sender(client))
        client.send(json.dumps(self.session.setup()), notice=True)
        client.send(json.dumps(self.session.state()))
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    self._receive(client, msg.data)
                elif msg.type == WSMsgType.BINARY:
                    client.error("binary messages are not accepted; send JSON text")
                elif msg.type == WSMsgType.ERROR:
                    break
                if client.limiter.refused > FLOOD_CLOSE:
                    why = f"disconnected: over {FLOOD_CLOSE} messages refused for flooding"
                    while client.notices:  # what it was told so far, then why it goes
                        await ws.send_str(client.notices.popleft())
                    await ws.send_str(json.dumps({"type": "error", "error": why}))
                    await ws.close(code=1008, message=b"too many messages")
                    break
        finally:
            sender.cancel()
            self._leave(client)
        return ws

    async def _sender(self, client: Client) -> None:
        try:
            while not client.ws.closed:
                await client.wake.wait()
                client.wake.clear()
                while client.notices:
                    await client.ws.send_str(client.notices.popleft())
                if client.state is not None:
                    text, client.state = client.state, None
                    await client.ws.send_str(text)
        except (ConnectionError, RuntimeError):
            pass  # the client went away; its handler cleans up

    def _leave(self, client: Client) -> None:
        self.clients.remove(client)
        if client is not self.controller:
            return
        self.controller = None
        self.keys, self.stick = 0, (0.0, 0.0)
        if self.session.running:
            row = self.session.end_trial("disconnected")
            self._stop_ticker()
            self._broadcast_trial_end(row)
        waiting = [c for c in self.clients if c.wants_play]
        if waiting:
            self._seat(waiting[0])

    def _seat(self, client: Client) -> None:
        self.controller, client.role = client, "play"
        client.send(json.dumps({"type": "role", "role": "play"}), notice=True)

    def _receive(self, client: Client, text: str) -> None:
        if not client.limiter.allow():
            now = time.monotonic()
            if now - client.last_error > 1.0:  # one notice a second, not one per message
                client.last_error = now
                client.error(f"too many messages: at most {self.rate:g} a second; slow down")
            return
        try:
            msg = protocol.parse_message(text)
        except protocol.ProtocolError as e:
            client.error(str(e))
            return
        if isinstance(msg, protocol.Hello):
            self._hello(client, msg.role)
            return
        if client is not self.controller:
            client.error("you are watching: only the controlling client steers")
            return
        if isinstance(msg, protocol.Start):
            self._start()
        elif isinstance(msg, protocol.Key):
            bit = KEY_BITS[msg.key]
            self.keys = self.keys | bit if msg.down else self.keys & ~bit
            self._input(msg.seq)
        elif isinstance(msg, protocol.Stick):
            self.stick = (msg.steer, msg.push)
            self._input(msg.seq)

    def _hello(self, client: Client, role: str) -> None:
        client.wants_play = role == "play"
        if role == "play" and self.controller is None:
            self._seat(client)
        elif role == "watch" and client is self.controller:
            self._leave(client)  # gives up the seat (a trial running ends)
            self.clients.append(client)
            client.role = "watch"
            client.send(json.dumps({"type": "role", "role": "watch"}), notice=True)
        elif client is not self.controller:
            client.send(json.dumps({"type": "role", "role": "watch"}), notice=True)

    def _input(self, seq: int | None) -> None:
        if seq is not None:
            self.seq = seq
        self._inputs_at.append(time.perf_counter())

    # -- the clock -------------------------------------------------------------------------

    def _start(self) -> None:
        if self.session.running:
            self.controller.error(f"trial {self.session.trial} is already running")
            return
        self.session.start_trial()
        self._broadcast_state()
        if self.session.running:
            self._ticker = asyncio.create_task(self._tick())
        else:  # the physics faulted at reset: the trial ended before it began
            self._broadcast_trial_end(self.session.rows[-1])

    def _stop_ticker(self) -> None:
        if self._ticker is not None and self._ticker is not asyncio.current_task():
            self._ticker.cancel()
        self._ticker = None

    async def _tick(self) -> None:
        loop = asyncio.get_running_loop()
        period = self.session.dt / self.speed
        deadline = loop.time()
        while self.session.running:
            deadline += period
            await asyncio.sleep(max(0.0, deadline - loop.time()))
            if loop.time() - deadline > period:  # fell behind: no burst of catch-up steps
                deadline = loop.time()
            if not self.session.running:
                break
            self._one_step()

    def _one_step(self) -> None:
        now = time.perf_counter()
        self.input_to_step.extend(now - t for t in self._inputs_at)
        self._inputs_at.clear()
        row = self.session.step(self.keys, person_command(self.keys, self.stick))
        self._broadcast_state()
        if row is not None:
            self._ticker = None
            self._broadcast_trial_end(row)

    def _broadcast_state(self) -> None:
        state = self.session.state()
        state["applied"] = self.seq
        state["keys"] = self.keys
        text = json.dumps(state)
        for c in self.clients:
            c.send(text)

    def _broadcast_trial_end(self, row: dict) -> None:
        row = {k: (None if isinstance(v, float) and v != v else v) for k, v in row.items()}
        text = json.dumps({"type": "trial_end", "row": _finite(row)})
        for c in self.clients:
            c.send(text, notice=True)


def _finite(row: dict) -> dict:
    """JSON allows no inf: an undetected switch's delay goes out as the string 'never'."""
    return {k: ("never" if v == float("inf") else v) for k, v in row.items()}


async def serve(server: PlayServer, ready=None) -> None:
    """Runs `server` until cancelled (Ctrl-C), then stops it cleanly."""
    await server.start()
    if ready is not None:
        ready(server)
    try:
        await asyncio.Event().wait()
    finally:
        await server.stop()
