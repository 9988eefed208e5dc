"""bench/soak.py: the suite round after round beside busy loops, stopping at the first failure.

Run on a two-file suite of its own: the passing one checks, from inside the
round, that the busy loops are spinning beside it (processes of the same
parent running `while True: pass`); the failing one stops the soak at round 1.
No busy loop outlives the soak (`no_leftover_processes`).
"""

from __future__ import annotations

import importlib.util
import subprocess
from pathlib import Path

import pytest

pytestmark = [pytest.mark.usefixtures("no_leftover_processes"), pytest.mark.timeout(120)]

BENCH = Path(__file__).resolve().parents[1] / "bench" / "soak.py"

SPINNING = """
import os
from pathlib import Path


def test_busy_loops_spin_beside_this_round():
    spinning = 0
    for entry in Path("/proc").iterdir():
        try:
            cmd = (entry / "cmdline").read_bytes().split(b"\\0")
            stat = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if b"while True: pass" in cmd and stat[0] in "RS" and int(stat[1]) == os.getppid():
            spinning += 1
    assert spinning == 2
"""


def _soak():
    spec = importlib.util.spec_from_file_location("soak", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_rounds_run_beside_busy_loops_and_stop_at_the_first_failure(tmp_path: Path) -> None:
    soak = _soak()
    ok, bad = tmp_path / "test_ok.py", tmp_path / "test_bad.py"
    ok.write_text(SPINNING, encoding="utf-8")
    bad.write_text("def test_fails():\n    assert False\n", encoding="utf-8")
    said: list[str] = []
    done = soak.soak(3, 2, [str(ok)], say=lambda *a, **_k: said.append(" ".join(map(str, a))))
    assert [r["returncode"] for r in done] == [0, 0, 0], said
    assert all(str(r["summary"]).startswith("1 passed") for r in done), done
    assert all(isinstance(r["load"], float) and r["load"] >= 0 for r in done), done
    assert any(line.startswith("round 1: passed: 1 passed") and "load up to" in line for line in said), said
    done = soak.soak(3, 2, [str(bad)], say=lambda *a, **_k: said.append(" ".join(map(str, a))))
    assert [r["returncode"] for r in done] == [1], done
    assert "1 failed" in str(done[0]["summary"]) and any("FAILED" in line and "test_fails" in line for line in said)
    kept = Path(str(done[0]["output"]))
    assert "assert False" in kept.read_text(encoding="utf-8") and f"the round's whole output: {kept}" in said
    kept.unlink()


def test_the_json_names_the_checkouts_commit() -> None:
    head = subprocess.run(["git", "-C", str(BENCH.parents[1]), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode != 0:
        pytest.skip("not a git checkout")
    assert _soak()._commit().removesuffix("+changes") == head.stdout.strip()
