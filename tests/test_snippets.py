"""Every Python block of the README and the docs runs, as a saved script in a fresh folder.

A block runs as `python snippet.py` in a new temporary folder (so it finds nothing of the
checkout that an installed user would not have), after the page's file blocks are written there.
An HTML comment on the line before a block says what it is:

- `<!-- snippet: file NAME -->`: a file the page's other blocks use (saved as NAME, not run);
- `<!-- snippet: skip REASON -->`: shown, never run (the reason is required).

Blocks that import a package of an optional extra are skipped where the extra is missing, and
those that train with Stable-Baselines3 run under the `sb3` marker.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCK = re.compile(
    r"(?:^<!-- snippet: (?P<kind>file|skip) ?(?P<arg>[^>]*?) ?-->\n)?^```python\n(?P<code>.*?)^```",
    re.M | re.S,
)
EXTRAS = {
    "gymnasium": "gym",
    "pettingzoo": "pettingzoo",
    "stable_baselines3": "sb3",
    "sb3_contrib": "sb3",
}
SNIPPET_TIMEOUT_S = 240


@dataclass(frozen=True)
class Block:
    page: Path
    line: int
    kind: str  # "run", "file" or "skip"
    arg: str
    code: str

    @property
    def id(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def blocks(page: Path) -> list[Block]:
    text = page.read_text()
    found = []
    for m in BLOCK.finditer(text):
        line = text.count("\n", 0, m.start("code"))
        found.append(
            Block(page, line, m.group("kind") or "run", m.group("arg") or "", m.group("code"))
        )
    return found


ALL = [b for page in PAGES for b in blocks(page)]
RUN = [b for b in ALL if b.kind == "run"]


def _needed_modules(code: str) -> list[str]:
    return [m for m in EXTRAS if re.search(rf"^\s*(import|from) {m}\b", code, re.M)]


def _params():
    return [
        pytest.param(
            b,
            id=b.id,
            marks=[pytest.mark.sb3]
            if "sb3" in {EXTRAS[m] for m in _needed_modules(b.code)}
            else [],
        )
        for b in RUN
    ]


def test_every_skip_gives_a_reason_and_every_file_a_name():
    for b in ALL:
        if b.kind in ("skip", "file"):
            assert b.arg.strip(), f"{b.id}: a `snippet: {b.kind}` needs a reason or a name"


def test_the_pages_have_snippets_to_run():
    pages = {b.page.name for b in RUN}
    assert {"README.md", "adapters.md", "your-follower.md", "sweeps.md", "task.md"} <= pages


@pytest.mark.parametrize("block", _params())
def test_snippet_runs_as_a_saved_script(block: Block, tmp_path: Path):
    for module in _needed_modules(block.code):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"needs {module}: pip install 'ssrl[{EXTRAS[module]}]'")
    for other in blocks(block.page):
        if other.kind == "file":
            (tmp_path / other.arg).write_text(other.code)
    script = tmp_path / "snippet.py"
    script.write_text(block.code)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    result = subprocess.run(
        [sys.executable, script.name],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=SNIPPET_TIMEOUT_S,
    )
    assert result.returncode == 0, f"{block.id} failed:\n{result.stdout}\n{result.stderr}"
    if "print(" in block.code:
        assert result.stdout.strip(), f"{block.id} printed nothing"
