"""The text of the README and every docs page, which the number tests search."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"


def pages() -> list[Path]:
    return [README, *sorted(DOCS.glob("*.md"))]


def docs_text() -> str:
    """README.md and docs/*.md, one after the other."""
    return "\n".join(p.read_text() for p in pages())
