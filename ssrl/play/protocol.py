"""The messages a play page may send, checked before anything acts on them.

A page sends JSON objects with a ``type``:

* ``{"type": "key", "key": "left"|"right"|"up"|"down", "down": true|false, "seq": n}``:
  a held key went down or up;
* ``{"type": "stick", "steer": s, "push": p, "seq": n}``: a gamepad's axes, each in [-1, 1]
  (+ steers left, + pushes forward);
* ``{"type": "start"}``: start the next trial;
* ``{"type": "hello", "role": "play"|"watch"}``: what the client asks to be.

``seq`` (optional, an integer 0..2**53) comes back in the state of the step that first applied
the input, so the page can time key press -> command applied. Anything else (bad JSON, another
type, a missing or ill-typed field, a value out of range, an oversized message) is a
`ProtocolError` whose text names the bad value; the server sends it back and keeps running.
`RateLimiter` refuses floods.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass

MAX_MESSAGE_BYTES = 1024  # a page's messages are tens of bytes
KEYS = ("left", "right", "up", "down")
ROLES = ("play", "watch")
MAX_SEQ = 2**53  # what a JavaScript number holds exactly


class ProtocolError(ValueError):
    """A message the server refuses; its text is sent back to the client."""


@dataclass(frozen=True)
class Key:
    key: str
    down: bool
    seq: int | None = None


@dataclass(frozen=True)
class Stick:
    steer: float
    push: float
    seq: int | None = None


@dataclass(frozen=True)
class Start:
    pass


@dataclass(frozen=True)
class Hello:
    role: str


Message = Key | Stick | Start | Hello
_FIELDS = {
    "key": {"type", "key", "down", "seq"},
    "stick": {"type", "steer", "push", "seq"},
    "start": {"type"},
    "hello": {"type", "role"},
}


def _seq(data: dict) -> int | None:
    if "seq" not in data:
        return None
    s = data["seq"]
    if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s <= MAX_SEQ:
        raise ProtocolError(f"'seq' must be an integer in [0, 2**53], got {s!r}")
    return s


def _axis(data: dict, name: str) -> float:
    if name not in data:
        raise ProtocolError(f"a 'stick' message needs {name!r}")
    v = data[name]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ProtocolError(f"{name!r} must be a number in [-1, 1], got {v!r}")
    if not (math.isfinite(v) and -1.0 <= v <= 1.0):
        raise ProtocolError(f"{name!r} must be a number in [-1, 1], got {v!r}")
    return float(v)


def _short(text: str, n: int = 60) -> str:
    return text if len(text) <= n else text[:n] + "..."


def parse_message(text: str | bytes) -> Message:
    """One client message, checked; `ProtocolError` naming what is wrong."""
    if isinstance(text, bytes):
        raise ProtocolError("binary messages are not accepted; send JSON text")
    if len(text.encode()) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"message of {len(text.encode())} bytes; at most {MAX_MESSAGE_BYTES}")
    try:
        data = json.loads(text, parse_constant=_no_constant)
    except (json.JSONDecodeError, ProtocolError) as e:
        raise ProtocolError(f"not JSON: {_short(text)!r} ({e})") from None
    if not isinstance(data, dict):
        raise ProtocolError(f"a message must be a JSON object, got {type(data).__name__}")
    kind = data.get("type")
    if kind not in _FIELDS:
        raise ProtocolError(f"unknown message type {kind!r}; one of {sorted(_FIELDS)}")
    extra = sorted(set(data) - _FIELDS[kind])
    if extra:
        raise ProtocolError(f"a {kind!r} message has no field(s) {extra}")
    if kind == "key":
        key, down = data.get("key"), data.get("down")
        if key not in KEYS:
            raise ProtocolError(f"unknown key {key!r}; one of {list(KEYS)}")
        if not isinstance(down, bool):
            raise ProtocolError(f"'down' must be true or false, got {down!r}")
        return Key(key, down, _seq(data))
    if kind == "stick":
        return Stick(_axis(data, "steer"), _axis(data, "push"), _seq(data))
    if kind == "hello":
        role = data.get("role")
        if role not in ROLES:
            raise ProtocolError(f"unknown role {role!r}; one of {list(ROLES)}")
        return Hello(role)
    return Start()


def _no_constant(name: str):
    raise ProtocolError(f"{name} is not a number JSON allows")


class RateLimiter:
    """A token bucket: `rate` messages per second on average, bursts of up to `burst`.

    Held keys send only their changes, so a person at a keyboard stays far below the default
    (a gamepad sends its axes at most once per animation frame, 60 Hz)."""

    def __init__(self, rate: float = 100.0, burst: float = 200.0, clock=time.monotonic) -> None:
        if not (rate > 0 and burst >= 1):
            raise ValueError(f"rate must be > 0 and burst >= 1, got {rate!r}, {burst!r}")
        self.rate, self.burst, self.clock = float(rate), float(burst), clock
        self.tokens = float(burst)
        self.last = clock()
        self.refused = 0

    def allow(self) -> bool:
        now = self.clock()
        self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        self.refused += 1
        return False
