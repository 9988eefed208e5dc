"""Every flag a command's `--help` lists is documented with that command in the README or docs/.

Documented with it: named in a paragraph (or table, or code block) of a page that
names the command, or right after one that does (a table under its heading line); of
a `--X/--no-X` pair, either name. A flag nobody documented has a default nobody can
look up: on the pages as they were, this finds `pvfh-analyze --figures`, the sweep's
`--figures`, `--max-jobs`, `--max-steps` and `--parts`, the world's `--join-timeout`
and `--wait-recorder`, the agent's `--join-timeout`, `--user` and `--password-file`,
the view's `--config`, and `--log-level` and `--version` of most commands.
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


def blocks() -> list[tuple[str, str]]:
    """Every paragraph of the pages, with the one before it."""
    out: list[tuple[str, str]] = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        parts = re.split(r"\n\s*\n", page.read_text(encoding="utf-8"))
        out += [(parts[i - 1] if i else "", part) for i, part in enumerate(parts)]
    return out


def help_flags(module: list[str]) -> set[str]:
    env = dict(os.environ, COLUMNS="200", NO_COLOR="1")
    argv = [sys.executable, "-m", *module, "--help"]
    done = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    return set(re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", done.stdout)) - {"--help"}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_flag_of_the_help_is_documented(command: str) -> None:
    name = command.split()[0]
    about = [block for before, block in blocks() if name in block or name in before]
    flags = help_flags(COMMANDS[command])
    assert len(flags) >= 2, flags

    def named(flag: str) -> bool:
        return any(re.search(re.escape(flag) + r"(?![\w-])", block) for block in about)

    def pair(flag: str) -> str:
        return "--" + flag[5:] if flag.startswith("--no-") else "--no-" + flag[2:]

    missing = sorted(f for f in flags if not named(f) and not (pair(f) in flags and named(pair(f))))
    assert not missing, f"{command}: flags of --help no paragraph about {name} in README.md or docs/ names: {missing}"
