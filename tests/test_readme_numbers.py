"""The README's numbers are what the commands print: each block is regenerated and compared."""

from __future__ import annotations

import re
from pathlib import Path

from ssrl.experiments.demo import run_demo

README = Path(__file__).resolve().parents[1] / "README.md"


def _block_after(marker: str) -> str:
    """The first fenced block after `marker` in the README."""
    text = README.read_text()
    start = text.index(marker)
    m = re.search(r"```\n(.*?)```", text[start:], re.S)
    assert m, f"no fenced block after {marker!r}"
    return m.group(1).strip()


def test_the_demo_table_is_what_ssrl_demo_prints():
    lines: list[str] = []
    run_demo(print_fn=lines.append)
    printed = "\n".join(lines[:10])
    assert _block_after("`ssrl demo` prints") == printed
