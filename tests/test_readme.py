"""The README's quick start is the truth: its commands are the ones CI and users run."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def quick_start() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```bash\n(.*?)```", section, re.S)
    assert block, "no bash block in the quick start"
    return [ln for ln in block.group(1).splitlines() if ln.strip() and not ln.startswith("#")]


def test_quick_start_is_two_commands_and_ci_runs_the_second() -> None:
    install_and_run, install_and_test = quick_start()
    assert "pip install -e ." in install_and_run and "pvfh-orchestrate --robots 10 --policy pvfh" in install_and_run
    test_command = install_and_test.split("&&", 2)[2].strip()  # after the venv is made and activated
    ci = (ROOT / ".ci" / "run").read_text()
    for part in test_command.split("&&"):
        assert part.strip() in ci, f"{part.strip()!r} of the README's test command is not in .ci/run"


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(180)
def test_main_job_runs_as_the_readme_says(tmp_path: Path) -> None:
    """`pvfh-orchestrate --robots 10 --policy pvfh`: 11 processes, an MCAP log, steps to 80% coverage."""
    exe = Path(sys.executable).with_name("pvfh-orchestrate")
    argv = [str(exe)] if exe.exists() else [sys.executable, "-m", "pvfh_swarm.orchestrator.cli"]
    argv += ["--robots", "10", "--policy", "pvfh", "--out", str(tmp_path), "--json"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=170, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    row = json.loads(done.stdout.strip().splitlines()[-1])
    assert row["scenario"] == "sim2" and row["robots"] == 10 and row["measure"] == "coverage"
    assert row["success"] == (row["steps"] is not None)
    from mcap.reader import make_reader

    with open(row["log"], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None and summary.statistics.message_count > 0
    log_text = Path(row["log"]).with_suffix(".log").read_text()
    assert all(f"[agent {i}] joined run" in log_text for i in range(10)) and "world:" in log_text
