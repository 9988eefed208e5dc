"""One sweep per output folder: a sweep holds an exclusive lock on its ``--out`` while it runs and analyses.

The lock is `fcntl.flock` on ``DIR/.sweep.lock`` (the file stays; the lock goes with the
process that held it, however it ended, so a killed sweep never leaves a stale lock).
A second sweep into the same folder is refused (`OutLocked`, exit 2, naming the
holder's pid), or with ``--wait`` waits for the first to end and then resumes from
its logs. Two sweeps in one folder would otherwise run the same jobs at once and
analyse each other's logs half-written.

The lock holds between processes of one machine, and on a shared filesystem
only where it supports `flock` across machines (NFSv4, Lustre and GPFS do; shards
on a cluster should each write their own ``--out`` and be merged after).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Callable, Iterator
from pathlib import Path

from pvfh_swarm.analysis.errors import UsageError

LOCK_NAME = ".sweep.lock"
"""The lock file in a sweep's ``--out``."""


class OutLocked(UsageError):
    """Another sweep holds the lock on this ``--out``."""


def _holder(fd: int) -> str:
    """The pid the holder wrote into the lock file ("?" if it cannot be read)."""
    with contextlib.suppress(OSError, ValueError):
        text = os.pread(fd, 32, 0).decode("ascii").strip()
        if text.isdigit():
            return text
    return "?"


@contextlib.contextmanager
def out_lock(out: Path, wait: bool = False, say: Callable[[str], None] = print) -> Iterator[None]:
    """Hold the lock on the sweep folder `out` (created) while inside.

    Args:
        out: The sweep's ``--out``.
        wait: If another sweep holds it, wait for it to end (else refuse at once).
        say: Where the line saying that this sweep waits goes.

    Raises:
        OutLocked: another sweep holds it (and not `wait`), naming its pid.
        UsageError: the folder or its lock file cannot be made, naming the flag.
    """
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot make it or its lock file: {exc.strerror or exc}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            if not wait:
                raise OutLocked(
                    f"--out {out}: another sweep (pid {holder}) is writing there; "
                    "wait for it to end, or give --wait to start when it does"
                ) from None
            say(f"waiting for the sweep (pid {holder}) writing into {out} to end")
            fcntl.flock(fd, fcntl.LOCK_EX)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        yield
    finally:
        os.close(fd)  # releases the lock


__all__ = ["LOCK_NAME", "OutLocked", "out_lock"]
