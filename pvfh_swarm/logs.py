"""Log lines of every pvfh-swarm process: stdlib logging, one line per record on stderr, tagged by process.

The orchestrator gathers every child's stderr into the run's `.log` file, so a
line there reads `[agent 3] joined run ...` or `[world] robot 3 lost ...`.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable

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


class RateLimitedLog:
    """Log lines of one kind, at most `burst` per `interval_s`; the others are counted, not written.

    The first line after a window that suppressed some (or `flush`, at the end) says how many
    were left out, so that a flood of hostile payloads costs a few lines an interval, not one a payload.

    Args:
        logger: Where the lines go.
        level: Their level (`logging.WARNING`, ...).
        clock: The time in seconds (the bus's `now`, so that virtual time limits the same way).
        burst: Lines written per interval.
        interval_s: The interval.
    """

    def __init__(
        self,
        logger: logging.Logger,
        level: int,
        clock: Callable[[], float],
        burst: int = 10,
        interval_s: float = 10.0,
    ) -> None:
        self.logger, self.level, self.clock = logger, level, clock
        self.burst, self.interval_s = burst, interval_s
        self.suppressed_total = 0
        """Lines left out since the start."""
        self._window_end_s = -float("inf")
        self._written = 0
        self._suppressed = 0

    def log(self, msg: str, *args: object) -> None:
        """Write `msg % args` unless `burst` lines were written in this interval already."""
        now = self.clock()
        if now >= self._window_end_s:
            self.flush()
            self._window_end_s, self._written = now + self.interval_s, 0
        if self._written < self.burst:
            self._written += 1
            self.logger.log(self.level, msg, *args)
        else:
            self._suppressed += 1
            self.suppressed_total += 1

    def flush(self) -> None:
        """Write the count of the lines left out since the last line, if any (at the end of an interval, or a run)."""
        if self._suppressed:
            self.logger.log(
                self.level, "(%d more lines like the last were left out in %g s)", self._suppressed, self.interval_s
            )
            self._suppressed = 0
