"""Every test a page of README.md or docs/ names is a test of tests/ (renamed tests leave no stale citations).

A citation is `file.py::test_name` (the file must hold the test) or a backticked
`test_name` (some file must); a name the page elides with `...` is not checked.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
IN_FILE = re.compile(r"(?:tests/)?(test_[a-z0-9_]+\.py)::(test_[A-Za-z0-9_]+)(?![A-Za-z0-9_]|\.\.\.)")
BARE = re.compile(r"`(test_[A-Za-z0-9_]+)(?:\[[^\]`]*\])?`")


def pages() -> dict[str, str]:
    return {p.name: p.read_text(encoding="utf-8") for p in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]}


def defined(name: str, source: str) -> bool:
    return re.search(rf"^(?:async )?def {re.escape(name)}\(", source, re.MULTILINE) is not None


def test_every_cited_test_exists() -> None:
    sources = {p.name: p.read_text(encoding="utf-8") for p in (ROOT / "tests").glob("*.py")}
    everything = "\n".join(sources.values())
    cited, missing = 0, []
    for page, text in pages().items():
        for file, name in IN_FILE.findall(text):
            cited += 1
            if not defined(name, sources.get(file, "")):
                missing.append(f"{page}: {file}::{name}")
        for name in BARE.findall(text):
            cited += 1
            if not defined(name, everything):
                missing.append(f"{page}: {name}")
    assert cited > 50, cited  # the pages cite their tests
    assert not missing, missing
