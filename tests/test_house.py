"""House rules a reader relies on: the code, docstrings, docs and changelog describe what the code does,
never the project's own development (a reader has no issue tracker)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# "issue 18", "issue-18", "Issue 18's", "the issue's", "the issue asks": a reference to a tracker entry.
TRACKER = re.compile(r"\bissues?[ -]?#?\d+|\bthe issue'?s?\b", re.IGNORECASE)
TREES = ["src", "docs", "scripts", "tests", "examples"]
FILES = ["README.md", "CHANGELOG.md", "pyproject.toml", "mkdocs.yml"]


def _texts() -> list[Path]:
    out = [ROOT / f for f in FILES if (ROOT / f).exists()]
    for tree in TREES:
        for p in sorted((ROOT / tree).rglob("*")):
            if p.is_file() and p.suffix in {".py", ".md", ".toml", ".txt", ".yml", ".yaml", ".html", ".js"}:
                out.append(p)
    return out


@pytest.mark.parametrize("path", _texts(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_tracker_references(path: Path) -> None:
    if path == Path(__file__).resolve():
        return  # this file names the pattern it looks for
    hits = [
        f"{path.relative_to(ROOT)}:{i}: {line.strip()}"
        for i, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1)
        if TRACKER.search(line)
    ]
    assert not hits, "describe what the code does, not the tracker:\n" + "\n".join(hits)
