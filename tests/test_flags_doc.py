"""Every flag a command's `--help` lists is in the README or docs/ (of a `--X/--no-X` pair, either name).

A flag nobody documented has a default nobody can look up: this caught `pvfh-analyze
--figures`, the sweep's `--analyze` and `--figures`, which no page named.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = {
    "pvfh-orchestrate": ["pvfh_swarm.orchestrator.cli"],
    "pvfh-world": ["pvfh_swarm.world.cli"],
    "pvfh-agent": ["pvfh_swarm.agent.cli"],
    "pvfh-analyze": ["pvfh_swarm.analysis.cli"],
    "pvfh-experiment sweep": ["pvfh_swarm.experiments.cli", "sweep"],
    "pvfh-experiment paper": ["pvfh_swarm.experiments.cli", "paper"],
    "pvfh-view": ["pvfh_swarm.orchestrator.view.cli"],
    "pvfh-router": ["pvfh_swarm.protocol.transports.router"],
}


def documented() -> str:
    return "\n".join(p.read_text(encoding="utf-8") for p in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))])


def help_flags(module: list[str]) -> set[str]:
    env = dict(os.environ, COLUMNS="200", NO_COLOR="1")
    argv = [sys.executable, "-m", *module, "--help"]
    done = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    return set(re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", done.stdout)) - {"--help"}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_flag_of_the_help_is_documented(command: str) -> None:
    docs = documented()
    flags = help_flags(COMMANDS[command])
    assert len(flags) >= 2, flags

    def named(flag: str) -> bool:
        return re.search(re.escape(flag) + r"(?![\w-])", docs) is not None

    def pair(flag: str) -> str:
        return "--" + flag[5:] if flag.startswith("--no-") else "--no-" + flag[2:]

    missing = sorted(f for f in flags if not named(f) and not (pair(f) in flags and named(pair(f))))
    assert not missing, f"{command}: flags in --help that no page of README.md or docs/ names: {missing}"
