"""The video's palette and its text panel: follower, trial, situation, P(situation) bars."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ssrl.engine.replay import StepView

#: Colour of situation j is SITUATION_COLORS[j % len]; "no situation" (-1) is NO_SITUATION.
SITUATION_COLORS: tuple[tuple[float, float, float], ...] = (
    (0.12, 0.47, 0.85),  # blue
    (0.90, 0.17, 0.15),  # red
    (0.05, 0.65, 0.60),  # teal
    (1.00, 0.50, 0.00),  # orange
    (0.85, 0.30, 0.75),  # magenta
    (0.55, 0.35, 0.20),  # brown
    (0.45, 0.75, 0.10),  # lime
    (0.10, 0.15, 0.45),  # navy
    (0.65, 0.65, 0.10),  # olive
)
NO_SITUATION = (0.55, 0.55, 0.55)


def situation_color(situation: int) -> tuple[float, float, float]:
    """The fixed palette colour of a situation index (grey for -1, none selected)."""
    if situation < 0:
        return NO_SITUATION
    return SITUATION_COLORS[situation % len(SITUATION_COLORS)]


class _Text:
    """Alpha masks of strings at one font size, rendered once per distinct string."""

    def __init__(self, size: int) -> None:
        from PIL import ImageFont

        try:
            self.font = ImageFont.load_default(size=size)
        except (TypeError, OSError, ImportError):  # old Pillow or no FreeType: bitmap font
            self.font = ImageFont.load_default()
        ascent, descent = self.font.getmetrics()
        self.height = ascent + descent
        self._cache: dict[str, np.ndarray] = {}

    def mask(self, text: str) -> np.ndarray:
        m = self._cache.get(text)
        if m is None:
            from PIL import Image, ImageDraw

            w = max(1, math.ceil(self.font.getlength(text)))
            img = Image.new("L", (w, self.height), 0)
            ImageDraw.Draw(img).text((0, 0), text, fill=255, font=self.font)
            m = np.asarray(img, dtype=np.float32) / 255.0
            if len(self._cache) > 4096:
                self._cache.clear()
            self._cache[text] = m
        return m


def _blit(frame: np.ndarray, mask: np.ndarray, x: int, y: int, rgb, box=None) -> int:
    """Blends a text mask of colour `rgb` (0..255) at (x, y), clipped; returns its width."""
    x1, y1 = frame.shape[1], frame.shape[0]
    if box is not None:
        x1, y1 = min(x1, box[2]), min(y1, box[3])
    h = min(mask.shape[0], y1 - y)
    w = min(mask.shape[1], x1 - x)
    if h > 0 and w > 0:
        region = frame[y : y + h, x : x + w].astype(np.float32)
        a = mask[:h, :w, None]
        region += (np.asarray(rgb, np.float32) - region) * a
        frame[y : y + h, x : x + w] = region.astype(np.uint8)
    return mask.shape[1]


def _rgb255(c: Sequence[float]) -> tuple[int, int, int]:
    return (round(255 * c[0]), round(255 * c[1]), round(255 * c[2]))


@dataclass(frozen=True)
class Caption:
    """The panel's facts that the step view does not carry."""

    follower: str = ""
    trial: int = 0
    phase: int = 0  # counted from 0
    n_phases: int = 1
    block: str = "learn"  # exp1's block: "learn", "k=<k>" (goal every k trials) or "mid"
    result: str | None = None  # shown when given (the last frames)
    speed: float = 1.0  # playback speed relative to real time, shown when not 1


class Overlay:
    """The top-right text panel, laid out for one frame size."""

    def __init__(self, width: int, height: int, goal_colors: dict[str, tuple]) -> None:
        s = min(width / 640.0, height / 480.0)
        self.s = s
        self.text = _Text(max(8, round(14 * s)))
        self.pad = max(2, round(7 * s))
        self.line = self.text.height + max(1, round(3 * s))
        self.bar_w = max(3, round(12 * s))
        self.bar_gap = max(1, round(4 * s))
        self.bar_h = max(6, round(26 * s))
        self.small = _Text(max(7, round(10 * s)))
        self.label_w = round(80 * s)
        pw = min(width, round(286 * s))
        ph = self.pad * 2 + self.line * 5 + self.bar_h + self.small.height
        self.box = (width - pw - self.pad, self.pad, width - self.pad, self.pad + ph)
        self.goal_colors = goal_colors

    def draw(
        self, frame: np.ndarray, view: StepView, caption: Caption, t: float, n_bars: int = 1
    ) -> None:
        x0, y0, x1, y1 = self.box
        panel = frame[y0:y1, x0:x1]
        panel[:] = (panel.astype(np.uint16) * 90 >> 8).astype(np.uint8)  # darken to ~35 %
        txt = self.text
        white, grey = (255, 255, 255), (200, 200, 200)
        x, y = x0 + self.pad, y0 + self.pad
        head = f"{caption.follower}  trial {caption.trial}  phase {caption.phase + 1}"
        head += f"/{caption.n_phases}"
        if caption.block and caption.block != "learn":
            head += f" ({caption.block})"
        _blit(frame, txt.mask(head), x, y, white, self.box)
        sw = max(3, round(txt.height * 0.6))  # colour swatch

        def row(yy: int, label: str, color, value: str) -> None:
            _blit(frame, txt.mask(label), x, yy, grey, self.box)
            xs = x + self.label_w
            top = yy + (txt.height - sw) // 2
            frame[top : top + sw, xs : min(xs + sw, x1)] = _rgb255(color)
            _blit(frame, txt.mask(value), xs + sw + self.pad, yy, white, self.box)

        y += self.line
        lg = view.leader_goal or "-"
        row(y, "Leader", self.goal_colors.get(view.leader_goal, NO_SITUATION), f"goal {lg}")
        y += self.line
        sit = "none" if view.situation < 0 else f"situation {view.situation}"
        fg = view.follower_goal or "-"
        row(y, "Follower", situation_color(view.situation), sit)
        y += self.line
        row(y, "", self.goal_colors.get(view.follower_goal, NO_SITUATION), f"goal {fg}")
        y += self.line
        _blit(frame, txt.mask("P(situation)"), x, y, grey, self.box)
        top = y + txt.height - self.bar_h + self.line
        self._bars(frame, view, x + self.label_w, top, n_bars)
        y += self.line + self.bar_h
        if caption.result:
            _blit(frame, txt.mask(caption.result), x, y, white, self.box)
        speed = "" if abs(caption.speed - 1.0) < 1e-9 else f"  x{caption.speed:.3g}"
        tm = txt.mask(f"t {t:4.1f} s{speed}")
        _blit(frame, tm, x1 - self.pad - tm.shape[1], y, grey, self.box)

    def _bars(self, frame: np.ndarray, view: StepView, x: int, y: int, n_bars: int) -> None:
        """One bar per situation slot in use (at least `n_bars`); its height is P(situation)."""
        p = np.asarray(view.posterior, dtype=np.float64).ravel()
        nz = np.flatnonzero(p > 0)
        n = max(int(nz[-1]) + 1 if nz.size else 0, view.situation + 1, n_bars, 1)
        n = min(n, max(1, len(p)))
        x1 = self.box[2] - self.pad
        for j in range(n):
            bx = x + j * (self.bar_w + self.bar_gap)
            if bx + self.bar_w > x1:
                break
            frame[y : y + self.bar_h, bx : bx + self.bar_w] = (60, 60, 60)
            v = float(p[j]) if j < len(p) and math.isfinite(p[j]) else 0.0
            h = round(self.bar_h * min(max(v, 0.0), 1.0))
            if h:
                frame[y + self.bar_h - h : y + self.bar_h, bx : bx + self.bar_w] = _rgb255(
                    situation_color(j)
                )
            lab = self.small.mask(str(j))
            _blit(frame, lab, bx + (self.bar_w - lab.shape[1]) // 2, y + self.bar_h, (220,) * 3)
