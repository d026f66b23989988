"""The play server over real websockets (aiohttp's client): roles, checks, floods, disconnects."""

from __future__ import annotations

import asyncio
import json

import pytest

aiohttp = pytest.importorskip("aiohttp")

from ssrl.play.replay import read_play_trials  # noqa: E402
from ssrl.play.server import MAX_CLIENTS, PlayServer  # noqa: E402
from ssrl.play.session import PlayConfig, PlaySession  # noqa: E402


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 60))


class Harness:
    """A server on a free loopback port, fast clock, and clients."""

    def __init__(self, tmp_path, **server):
        self.out = tmp_path / "session"
        self.session = PlaySession(PlayConfig(time_limit=3.0), self.out)
        self.server = PlayServer(self.session, port=0, speed=20.0, **server)

    async def __aenter__(self):
        await self.server.start()
        self.http = aiohttp.ClientSession()
        self.url = f"http://127.0.0.1:{self.server.port}"
        return self

    async def __aexit__(self, *exc):
        await self.http.close()
        await self.server.stop()

    async def client(self, role="play"):
        ws = await self.http.ws_connect(self.url + "/ws")
        await ws.send_json({"type": "hello", "role": role})
        return ws


async def until(ws, kind, pred=lambda m: True):
    while True:
        msg = await ws.receive()
        assert msg.type == aiohttp.WSMsgType.TEXT, msg
        data = json.loads(msg.data)
        if data["type"] == kind and pred(data):
            return data


def test_bad_messages_get_errors_and_the_server_keeps_running(tmp_path):
    async def go():
        async with Harness(tmp_path) as h:
            ws = await h.client()
            await until(ws, "role")
            bad = {
                "{oops": "not JSON",
                '{"type":"key","key":"up","down":"yes"}': "'down' must be true or false",
                "[]": "must be a JSON object",
            }
            for text, words in bad.items():
                await ws.send_str(text)
                assert words in (await until(ws, "error"))["error"]
            await ws.send_bytes(b"\x00\x01")
            assert "binary" in (await until(ws, "error"))["error"]
            await ws.send_json({"type": "key", "key": "up", "down": True, "seq": 7})
            await ws.send_json({"type": "start"})
            state = await until(ws, "state", lambda m: m["step"] >= 3)
            assert state["applied"] == 7 and state["leader"][1] == 3.0
            assert state["keys"] == 4

    run(go())


def test_second_client_watches_and_cannot_steer(tmp_path):
    async def go():
        async with Harness(tmp_path) as h:
            a = await h.client()
            assert (await until(a, "role"))["role"] == "play"
            b = await h.client()
            assert (await until(b, "role"))["role"] == "watch"
            await b.send_json({"type": "start"})
            assert "watching" in (await until(b, "error"))["error"]
            await a.send_json({"type": "start"})
            assert (await until(b, "state", lambda m: m["step"] >= 2))["running"]
            await a.close()  # the controller leaves: b, which asked to play, takes the seat
            assert (await until(b, "role"))["role"] == "play"

    run(go())


def test_disconnect_mid_trial_keeps_the_trial(tmp_path):
    async def go():
        async with Harness(tmp_path) as h:
            ws = await h.client()
            await ws.send_json({"type": "key", "key": "left", "down": True})
            await ws.send_json({"type": "start"})
            await until(ws, "state", lambda m: m["step"] >= 5)
            await ws.close()
            for _ in range(100):
                if h.session.rows:
                    break
                await asyncio.sleep(0.02)
            rows = read_play_trials(h.out)  # on disk while the server still runs
            assert rows[0]["status"] == "disconnected" and rows[0]["steps"] >= 5

    run(go())


def test_a_flood_is_cut(tmp_path):
    async def go():
        async with Harness(tmp_path, rate=50, burst=20) as h:
            ws = await h.client()
            await until(ws, "role")
            for i in range(600):
                await ws.send_json({"type": "key", "key": "up", "down": i % 2 == 0})
            errors = []
            while True:  # past FLOOD_CLOSE refused messages the server says so and hangs up
                msg = await ws.receive()
                if msg.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED):
                    break
                data = json.loads(msg.data)
                if data["type"] == "error":
                    errors.append(data["error"])
            assert ws.close_code == 1008
            assert any("too many messages" in e for e in errors[:-1])
            assert "disconnected: over" in errors[-1]
            again = await h.client()  # and keeps serving others
            assert (await until(again, "role"))["role"] == "play"

    run(go())


def test_foreign_origin_host_and_paths_are_refused(tmp_path):
    async def go():
        async with Harness(tmp_path) as h:
            r = await h.http.get(h.url + "/ws", headers={"Origin": "http://evil.example"})
            assert r.status == 403
            r = await h.http.get(h.url + "/", headers={"Host": "evil.example"})
            assert r.status == 403
            r = await h.http.get(h.url + "/static/%2e%2e/session.py")
            assert r.status in (403, 404)
            r = await h.http.get(h.url + "/")
            assert r.status == 200 and "script-src 'self'" in r.headers["Content-Security-Policy"]
            clients = [await h.client("watch") for _ in range(MAX_CLIENTS)]
            with pytest.raises(aiohttp.WSServerHandshakeError) as e:
                await h.http.ws_connect(h.url + "/ws")
            assert e.value.status == 503
            for c in clients:
                await c.close()

    run(go())


def test_ssrl_play_serves_and_ctrl_c_keeps_the_session(tmp_path):
    import signal
    import subprocess
    import sys
    import urllib.request

    out = tmp_path / "session"
    cmd = [sys.executable, "-m", "ssrl.cli", "play", "--port", "0", "--out", str(out)]

    def as_in_a_terminal() -> None:
        # A job a non-interactive shell starts in the background ignores SIGINT, and so would
        # the server it starts here; Ctrl-C reaches a foreground program with SIGINT's default.
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, text=True, cwd=tmp_path, preexec_fn=as_in_a_terminal
    )
    try:
        line = proc.stdout.readline()
        assert "open http://127.0.0.1:" in line, line
        url = line.split("open ")[1].split()[0]
        with urllib.request.urlopen(url, timeout=10) as r:
            assert b"/static/play.js" in r.read()
    finally:
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0 and "0 trial(s) saved" in rest
    assert (out / "config.json").is_file()


def test_a_trained_follower_comes_from_its_run_folder(tmp_path):
    import numpy as np

    from ssrl.config import FollowerConfig
    from ssrl.followers.registry import build_follower
    from ssrl.play.session import load_trained
    from ssrl.storage import atomic_savez
    from ssrl.tasks import truck

    trained = build_follower(
        "ssrl", truck.DEFAULT_GOALS, FollowerConfig(), np.random.SeedSequence(1)
    )
    run = tmp_path / "exp1-run"
    run.mkdir()
    atomic_savez(run / "follower_ssrl.npz", trained.state_dict())
    follower, name, digest = load_trained(run, "ssrl")
    assert name == "exp1-run" and len(digest) == 64
    s = PlaySession(PlayConfig(from_run=name, follower_sha256=digest), tmp_path / "s", follower)
    s.close()
    with pytest.raises(FileNotFoundError, match="no trained Follower 'single'"):
        load_trained(run, "single")
