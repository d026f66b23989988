"""`ssrl play`: a session folder, a Follower, the server; Ctrl-C ends it with the data kept."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

from ssrl.config import FollowerConfig
from ssrl.play.session import PlayConfig, PlaySession, load_trained


def default_out() -> Path:
    return Path("play-sessions") / time.strftime("%Y%m%d-%H%M%S")


def play_main(
    follower: str = "ssrl",
    out: str | None = None,
    from_run: str | None = None,
    host: str = "127.0.0.1",
    port: int = 8765,
    seed: int = 0,
    schedule: str = "every",
    k: int = 3,
    time_limit: float = 20.0,
) -> int:
    """Serves a play session until Ctrl-C; every finished trial is on disk as it ends."""
    try:
        # aiohttp (the play extra) is optional: loaded only when a session is served.
        from ssrl.play.server import PlayServer, serve
    except ImportError as e:
        raise ValueError(f"ssrl play needs aiohttp: pip install 'ssrl[play]' ({e})") from None

    trained, run_name, digest = (None, None, None)
    if from_run is not None:
        trained, run_name, digest = load_trained(from_run, follower)
    config = PlayConfig(
        follower=follower,
        seed=seed,
        time_limit=time_limit,
        schedule=schedule,
        k=k,
        from_run=run_name,
        follower_sha256=digest,
        follower_config=getattr(trained, "config", FollowerConfig()),
    )
    out_dir = Path(out) if out is not None else default_out()
    session = PlaySession(config, out_dir, trained)
    server = PlayServer(session, host, port)

    def ready(s: PlayServer) -> None:
        shown = "127.0.0.1" if s.host in ("127.0.0.1", "localhost") else s.host
        print(f"ssrl play: open http://{shown}:{s.port}/ (Ctrl-C ends the session)", flush=True)
        print(f"ssrl play: recording into {out_dir}", flush=True)

    try:
        asyncio.run(serve(server, ready))
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    print(f"ssrl play: {len(session.rows)} trial(s) saved in {out_dir}", flush=True)
    return 0
