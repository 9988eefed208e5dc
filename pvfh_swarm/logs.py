"""Log lines of every pvfh-swarm process: stdlib logging, one line per record on stderr, tagged by process.

The orchestrator gathers every child's stderr into the run's `.log` file, so a
line there reads `[agent 3] joined run ...` or `[world] robot 3 lost ...`.
"""

from __future__ import annotations

import logging
import sys

LEVELS = ("debug", "info", "warning", "error")
"""The names `--log-level` takes."""


def configure(tag: str, level: str = "info") -> None:
    """Send the `pvfh_swarm` loggers' records to stderr as `[tag] message`, at `level` and above."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"[{tag}] %(message)s"))
    root = logging.getLogger("pvfh_swarm")
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
    root.propagate = False
