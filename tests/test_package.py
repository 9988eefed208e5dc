"""The installed package: one import namespace, `pvfh_swarm.*`, and no top-level names of its parts."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

PARTS = ("protocol", "config", "world", "agent", "orchestrator", "analysis")


def _python(code: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    # -I: no current directory, PYTHONPATH or user site on sys.path, only what is installed.
    return subprocess.run([sys.executable, "-I", "-c", code], cwd=cwd, capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("part", PARTS)
def test_parts_import_under_the_namespace_only(part: str, tmp_path: Path) -> None:
    ok = _python(f"import pvfh_swarm.{part}", tmp_path)
    assert ok.returncode == 0, ok.stderr
    bare = _python(f"import {part}", tmp_path)
    assert bare.returncode != 0
    assert "ModuleNotFoundError" in bare.stderr
