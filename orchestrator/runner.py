"""The one runner: `run(config, transport=..., log=..., view=...) -> RunResult`.

Every run starts here, whoever starts it (`pvfh-orchestrate`, a sweep's
executors, the Python API, the tests): the transport says how the nodes reach
each other (`InProc()`: all in this process on an in-memory bus in virtual time;
`Zenoh(...)`: the world and one process per robot), and the run is the same
either way, message for message.

The log is created exclusively: a run whose log already exists is refused
(`LogExists`), never merged into it, unless `overwrite` is given.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import TYPE_CHECKING

from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.runs import IN_PROCESS, InProc, OnTick, Transport, Zenoh

if TYPE_CHECKING:
    from pvfh_swarm.orchestrator.observer import Mirror
    from pvfh_swarm.world.result import RunResult

__all__ = ["InProc", "LogExists", "Transport", "Zenoh", "log_path", "run"]

DEFAULT_LOG_DIR = Path("runs")
"""Where a run's log goes unless told otherwise."""


class LogExists(FileExistsError):
    """A run's log (or its text log) is there already: the run is refused, nothing is overwritten."""


def log_path(config: RunConfig, log: str | os.PathLike[str] = DEFAULT_LOG_DIR) -> Path:
    """Where `config`'s log goes: ``log/<run id>.mcap`` for a folder (one that exists, or a name
    without a suffix), else `log` itself (e.g. ``run.mcap``)."""
    path = Path(log)
    return path / f"{config.run_id}.mcap" if path.is_dir() or not path.suffix else path


def run(
    config: RunConfig,
    transport: Transport = IN_PROCESS,
    log: str | os.PathLike[str] = DEFAULT_LOG_DIR,
    view: Mirror | None = None,
    on_tick: OnTick | None = None,
    overwrite: bool = False,
) -> RunResult:
    """Run `config` to its measure or its step cap, every message logged to MCAP.

    Args:
        config: The run (`RunConfig.from_scenario(...)`).
        transport: `InProc()` (default) or `Zenoh(listen=..., secure=..., boards=..., sites=...)`.
        log: A folder (the log is ``<folder>/<run id>.mcap``) or a file path (see `log_path`).
        view: Also gets every decoded tick, feedback and world event (a live view's `on_message`).
        on_tick: Called with each tick (progress).
        overwrite: Replace a log of the same name instead of refusing the run.

    Returns:
        The run's result, with its timings and its log's path; `failed` says why if it did not finish.

    Raises:
        LogExists: the log is there already (and not `overwrite`).
        OSError: the log cannot be created.
    """
    path = log_path(config, log)
    path.parent.mkdir(parents=True, exist_ok=True)
    _claim(path, overwrite, also=path.with_suffix(".log") if isinstance(transport, Zenoh) else None)
    try:
        if isinstance(transport, Zenoh):
            from pvfh_swarm.orchestrator.distributed import run_distributed

            return run_distributed(config, path, transport, on_tick, view)
        from pvfh_swarm.orchestrator.inproc import run_logged

        return run_logged(config, path, on_tick, view)
    except BaseException:
        if path.exists() and path.stat().st_size == 0:  # claimed, never written: leave nothing half-made
            path.unlink(missing_ok=True)
        raise


def _claim(path: Path, overwrite: bool, also: Path | None) -> None:
    """Create `path` empty, atomically refusing one that exists (two runs of one id: one runs)."""
    if overwrite:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
    if also is not None and also.exists() and not overwrite:
        raise LogExists(f"{also} exists (a run of id {path.stem} was logged here)")
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        raise LogExists(f"{path} exists (a run of id {path.stem} was logged here)") from None
    os.close(fd)
