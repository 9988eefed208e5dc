"""Where a sweep's jobs run: here, a local process pool, or a Dask cluster.

Every executor runs `run_job` (or, on a Dask worker, `run_job_remote`) and yields one
`Outcome` per job, in the order the jobs finish. A log is written beside its final name
(a partial file of this process's own, so two processes never share one) and renamed
into place only once its run is over, so a ``*.mcap`` in the logs folder is always a
whole log, and a job cut off (a killed process, a lost worker, SIGINT or SIGTERM) leaves
nothing that counts: it is run again. A run that a signal interrupted is never put in
place: the sweep stops (`SweepInterrupted`) with every executor, the jobs it was running
are dropped, and the same command resumes it.

* `SerialExecutor`: one job after another in this process.
* `LocalExecutor`: a pool of worker processes over this machine's cores (fresh
  interpreters, never a fork of a process holding threads), one job at a time
  each over a pipe. A worker that dies is replaced and its job run again.
* `DaskExecutor`: each job a task on a Dask distributed cluster
  (``--scheduler tcp://HOST:PORT``). The worker writes the log in a temporary
  folder of its own and sends it back, and this process writes it into the
  logs folder; with ``shared=True`` (a folder every worker sees, e.g. on a
  cluster's shared filesystem) the worker writes it there itself. A worker lost
  mid-job is noticed by the scheduler, which gives the job to another worker;
  the job's log is written once, from the run that finished.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import secrets
import signal
import socket
import tempfile
import time
import zlib
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from multiprocessing import get_context
from multiprocessing.connection import Connection, wait
from multiprocessing.context import SpawnContext
from pathlib import Path
from typing import Any, Protocol

import msgspec

from pvfh_swarm.experiments.jobs import RUNNER_CRASHES, Job
from pvfh_swarm.orchestrator.processes import born_ignoring_signals, signals_held
from pvfh_swarm.protocol.keys import ascii_int
from pvfh_swarm.world.result import RunResult

_LOG = logging.getLogger("pvfh_swarm.experiments")

MAX_JOB_RETRIES = 3
"""How often a job whose local worker process died is run again before it counts as failed."""
WORKER_STOP_S = 5.0
"""How long a local worker may take to stop when asked, before it is killed."""
INTERRUPT_WAIT_S = 30.0
"""How long the busy local workers of an interrupted sweep may take to stop their runs, before they are killed."""
CLUSTER_EXTRA_HINT = "pip install 'pvfh-swarm[cluster]'"
"""What installs Dask distributed (`--executor dask`)."""


class SweepInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped the sweep; the jobs under way were dropped (their logs never put in place)."""

    def __init__(self, signal_name: str) -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name


@dataclass(frozen=True, slots=True)
class Outcome:
    """How one job went.

    Attributes:
        job: The job.
        result: Its run's result (None if the job raised).
        error: What the job raised, or None.
        seconds: Wall time from submission to completion.
    """

    job: Job
    result: RunResult | None
    error: str | None
    seconds: float

    @property
    def failed(self) -> bool:
        """The job raised, or its run did not finish."""
        return self.result is None or self.result.failed is not None


@dataclass(frozen=True, slots=True)
class RunOptions:
    """How every job of a sweep runs.

    Attributes:
        inproc: In one process (True) or one process per robot over Zenoh.
        step_deadline_s: The distributed world's step deadline.
    """

    inproc: bool = True
    step_deadline_s: float = 2.0


class Executor(Protocol):
    """Runs jobs, writing each log into `logs`; yields an `Outcome` per job as it finishes."""

    def run(self, jobs: Sequence[Job], logs: Path, options: RunOptions) -> Iterator[Outcome]:
        """Run `jobs`; each job's log ends up at ``job.log(logs)``."""
        ...


def run_job(job: Job, logs: Path, options: RunOptions = RunOptions()) -> RunResult:
    """Run one job through the one runner, its log ending up at ``job.log(logs)`` once the run is over.

    Raises:
        SweepInterrupted: a signal interrupted the run (no log is put in place).
    """
    from pvfh_swarm.orchestrator.runner import InProc, Zenoh, run
    from pvfh_swarm.orchestrator.runs import make_run_id

    base = job.config(step_deadline_s=options.step_deadline_s)
    config = base.replace(
        run_id=make_run_id(base.scenario, job.policy, job.seed, f"{zlib.crc32(job.name.encode()):08x}")
    )
    logs.mkdir(parents=True, exist_ok=True)
    final = job.log(logs)
    partial = final.with_name(f"{_partial_prefix(final, os.getpid())}{secrets.token_hex(4)}.partial")
    try:
        result = run(config, InProc() if options.inproc else Zenoh(), partial)
        if result.failed is not None and result.failed.startswith(RUNNER_CRASHES[0]):
            raise SweepInterrupted(result.failed.removeprefix(RUNNER_CRASHES[0]).split()[0])
        if partial.with_suffix(".log").exists():
            os.replace(partial.with_suffix(".log"), final.with_suffix(".log"))
        else:  # a text log of an earlier run of the job (distributed, now in-process) is not this run's
            final.with_suffix(".log").unlink(missing_ok=True)
        os.replace(partial, final)
    finally:
        partial.unlink(missing_ok=True)
        partial.with_suffix(".log").unlink(missing_ok=True)
    return msgspec.structs.replace(result, log=str(final))


def _timed(job: Job, logs: Path, options: RunOptions) -> Outcome:
    t0 = time.monotonic()
    try:
        return Outcome(job, run_job(job, logs, options), None, time.monotonic() - t0)
    except Exception as exc:  # one bad job must not stop the sweep
        return Outcome(job, None, repr(exc), time.monotonic() - t0)


def _partial_prefix(final: Path, pid: int) -> str:
    """How the names of process `pid`'s partial files of the log `final` start (its text log's too)."""
    return f".{final.name}.{pid}-"


def drop_partials(final: Path, pid: int | None) -> None:
    """Remove what process `pid` (killed mid-run) left of the log `final`: partial files never count."""
    if pid is None or not final.parent.is_dir():
        return
    prefix = _partial_prefix(final, pid)
    for p in final.parent.iterdir():
        if p.name.startswith(prefix):
            p.unlink(missing_ok=True)


class SerialExecutor:
    """One job after another, in this process."""

    def run(self, jobs: Sequence[Job], logs: Path, options: RunOptions) -> Iterator[Outcome]:
        """Run `jobs` in order."""
        for job in jobs:
            yield _timed(job, logs, options)


INTERRUPTED = "interrupted"
"""`Outcome.error` of a job a signal interrupted on a local worker (the sweep stops)."""


def _serve(conn: Connection) -> None:
    """A local worker process: run each job it is sent, send its outcome back; stop on None.

    A signal between jobs is the sweep's to act on: the worker only ever stops a
    run on the parent's word (it forwards SIGINT to a busy worker) or with it.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    while (task := conn.recv()) is not None:
        job, logs, options = task
        try:
            conn.send(_timed(job, logs, options))
        except SweepInterrupted as exc:
            conn.send(Outcome(job, None, f"{INTERRUPTED} by {exc.signal_name}", 0.0))


class _Worker:
    """One spawned worker process and this side of its pipe, with the job it holds (if any)."""

    def __init__(self, ctx: SpawnContext) -> None:
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(child,), daemon=True, name="pvfh-sweep-worker")
        with born_ignoring_signals():
            self.proc.start()
        child.close()
        self.job: Job | None = None

    def give(self, job: Job, logs: Path, options: RunOptions) -> bool:
        """Send `job`; False if the worker is gone. A signal waits until it is sent and marked as given."""
        with signals_held():
            self.job = job
            try:
                self.conn.send((job, logs, options))
            except OSError:
                return False
        return True

    def close(self) -> None:
        """Stop the worker: asked first, killed if it does not go within `WORKER_STOP_S`."""
        with contextlib.suppress(OSError):
            self.conn.send(None)
        self.proc.join(WORKER_STOP_S)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()
        self.conn.close()


@dataclass(frozen=True)
class LocalExecutor:
    """A pool of `workers` processes on this machine (fresh interpreters), each fed one job at a time.

    A worker that dies (killed, out of memory) is replaced and its job given to the
    next free worker, up to `MAX_JOB_RETRIES` times per job; the job's outcome is
    yielded once, from the run that finished.
    """

    workers: int

    def run(self, jobs: Sequence[Job], logs: Path, options: RunOptions) -> Iterator[Outcome]:
        """Run `jobs` in order, at most `workers` at once.

        Raises:
            SweepInterrupted: SIGINT or SIGTERM here, or on a worker: the busy workers are
                told (SIGINT), their runs dropped, and the pool closed.
        """
        ctx = get_context("spawn")
        queue = deque(jobs)
        lost: dict[str, int] = {}
        pool = [_Worker(ctx) for _ in range(min(self.workers, len(queue)))]
        try:
            while queue or any(w.job is not None for w in pool):
                for i, w in enumerate(pool):
                    if w.job is None and queue and not w.give(queue.popleft(), logs, options):
                        yield from _replace(pool, i, ctx, queue, lost, logs)
                busy = [w.conn for w in pool if w.job is not None]
                for conn in wait(busy) if busy else ():
                    i = next(i for i, w in enumerate(pool) if w.conn is conn)
                    try:
                        with signals_held():  # the outcome taken is the job done: not one without the other
                            outcome: Outcome = pool[i].conn.recv()
                            pool[i].job = None
                    except (EOFError, OSError):  # the worker died holding its job
                        yield from _replace(pool, i, ctx, queue, lost, logs)
                        continue
                    if outcome.error is not None and outcome.error.startswith(INTERRUPTED):
                        raise SweepInterrupted(outcome.error.split()[-1])
                    yield outcome
        except (KeyboardInterrupt, GeneratorExit):  # a signal, here or while the caller held an outcome
            _stop_busy(pool, logs)
            raise
        finally:
            for w in pool:
                w.close()


def _stop_busy(pool: Sequence[_Worker], logs: Path) -> None:
    """Interrupt every busy worker's run (SIGINT, again until it answers) and wait for its answer, bounded."""
    deadline = time.monotonic() + INTERRUPT_WAIT_S
    for w in pool:
        while w.job is not None and w.proc.is_alive() and time.monotonic() < deadline:
            if w.proc.pid is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(w.proc.pid, signal.SIGINT)
            if w.conn.poll(0.2):
                with contextlib.suppress(Exception):  # a pipe a signal cut mid-message is as good as closed
                    w.conn.recv()  # its outcome: interrupted (no log), or finished (a whole log)
                w.job = None
        if w.job is not None and w.proc.is_alive():
            _LOG.warning("a worker did not stop its run within %s s: killed", INTERRUPT_WAIT_S)
            w.proc.kill()
            w.proc.join()
        if w.job is not None:  # killed here, or dead already (the signal came before `_replace` cleared up)
            drop_partials(w.job.log(logs), w.proc.pid)


def _replace(
    pool: list[_Worker], i: int, ctx: SpawnContext, queue: deque[Job], lost: dict[str, int], logs: Path
) -> Iterator[Outcome]:
    """Replace the dead worker `pool[i]`; its job goes back to the front of `queue`, or fails after retries.

    What the dead worker left of its job's log (its partial files) is removed.
    """
    job = pool[i].job
    pool[i].close()
    if job is not None:
        drop_partials(job.log(logs), pool[i].proc.pid)
    pool[i] = _Worker(ctx)
    if job is None:
        return
    lost[job.name] = lost.get(job.name, 0) + 1
    if lost[job.name] > MAX_JOB_RETRIES:
        yield Outcome(job, None, f"its worker process died {lost[job.name]} times", 0.0)
    else:
        queue.appendleft(job)


@dataclass(frozen=True)
class DaskExecutor:
    """The jobs as tasks on the Dask distributed cluster whose scheduler is `address`.

    Attributes:
        address: The scheduler, e.g. ``tcp://127.0.0.1:8786``.
        shared: The logs folder is on a filesystem every worker sees (workers write
            into it); otherwise each log comes back to this process.
        timeout_s: How long connecting to the scheduler may take.
    """

    address: str
    shared: bool = False
    timeout_s: float = 30.0

    def connect(self) -> Any:
        """A client of the scheduler (a `distributed.Client`; close it).

        Raises:
            OSError: The scheduler cannot be reached within `timeout_s`.
        """
        from distributed import Client

        _probe(self.address, self.timeout_s)
        try:
            return Client(self.address, timeout=self.timeout_s, set_as_default=False)  # type: ignore[no-untyped-call]
        except (OSError, TimeoutError, ValueError) as exc:
            raise OSError(f"--scheduler {self.address}: cannot connect: {exc}") from None

    def run(self, jobs: Sequence[Job], logs: Path, options: RunOptions) -> Iterator[Outcome]:
        """Submit every job, then yield outcomes as the cluster finishes them.

        Raises:
            KeyboardInterrupt: SIGINT or SIGTERM here: the jobs not yet done are cancelled,
                and what they would have sent back is never written.
        """
        target = str(logs.resolve()) if self.shared else None
        with self.connect() as client:
            started = time.monotonic()
            futures = {
                client.submit(run_job_remote, job, options, target, key=f"pvfh-{job.name}", pure=False): job
                for job in jobs
            }
            try:
                yield from _collect(futures, logs, started, client)
            except (KeyboardInterrupt, GeneratorExit):
                client.cancel(list(futures))  # jobs under way finish on their workers, unheard
                raise


def _collect(futures: dict[Any, Job], logs: Path, started: float, client: Any) -> Iterator[Outcome]:
    """Each Dask job's outcome as it finishes, its files written into `logs`."""
    from distributed import as_completed

    for fut in as_completed(list(futures), loop=client.loop):  # type: ignore[no-untyped-call]
        job = futures[fut]
        try:
            result, files = fut.result()
        except Exception as exc:  # the job raised on its worker, or killed too many workers
            yield Outcome(job, None, repr(exc), time.monotonic() - started)
            continue
        for name, data in files.items():
            write_atomically(logs / name, data)
        yield Outcome(job, result, None, time.monotonic() - started)


def _probe(address: str, timeout_s: float) -> None:
    """An address of no scheme or (tcp, tls) no port, or a refused ``tcp://HOST:PORT``, fails at once.

    Dask itself would retry a refused one until its timeout, and a Client it could not
    build waits a minute to close at exit, with a traceback.
    """
    scheme = re.fullmatch(r"([a-z][a-z0-9+.-]*)://.+", address)
    if scheme is None:
        raise OSError(f"--scheduler {address}: expected SCHEME://HOST:PORT, e.g. tcp://10.0.0.5:8786")
    if scheme.group(1) not in ("tcp", "tls"):
        return  # another transport of Dask's (inproc://, ws://, ucx://): its own checks
    m = re.fullmatch(r"[a-z]+://\[?([^\]]+?)\]?:(\d+)", address)
    if m is None:
        raise OSError(f"--scheduler {address}: expected {scheme.group(1)}://HOST:PORT (the port is missing)")
    port = ascii_int(m.group(2))  # not int(): 5,000 digits are its ValueError, '٣' a digit it reads
    try:
        if port is None or not 0 < port < 65536:
            raise OSError("expected a port in 1..65535")
        socket.create_connection((m.group(1), port), timeout=timeout_s).close()
    except (OSError, UnicodeError) as exc:  # UnicodeError: a host the idna codec refuses (a label of 64+)
        raise OSError(f"--scheduler {address}: cannot connect: {exc}") from None


def run_job_remote(job: Job, options: RunOptions, shared_logs: str | None) -> tuple[RunResult, dict[str, bytes]]:
    """`run_job` on a Dask worker: into `shared_logs`, or into a temporary folder whose files are returned."""
    if shared_logs is not None:
        return run_job(job, Path(shared_logs), options), {}
    from distributed import get_worker  # (a Dask worker runs this)

    # In the worker's local directory, which Dask purges once its worker is dead: a worker killed mid-job
    # cannot remove its folder, and in /tmp it would stay.
    with tempfile.TemporaryDirectory(prefix="pvfh-job-", dir=get_worker().local_directory) as tmp:
        folder = Path(tmp)
        result = run_job(job, folder, options)
        return result, {p.name: p.read_bytes() for p in folder.iterdir() if not p.name.startswith(".")}


def write_atomically(path: Path, data: bytes) -> None:
    """Write `data` beside `path` (a file of this process's own) and rename it into place (no reader sees half)."""
    partial = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.partial")
    partial.write_bytes(data)
    os.replace(partial, path)


def check_cluster_extra() -> None:
    """Import Dask distributed, or raise naming the extra that installs it.

    Raises:
        ImportError: naming `CLUSTER_EXTRA_HINT`.
    """
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ImportError(
            f"--executor dask needs the [cluster] extra (Dask distributed): {CLUSTER_EXTRA_HINT}"
        ) from None


def describe(executor: Any) -> str:
    """A few words on where the jobs ran (for REPORT.md)."""
    if isinstance(executor, LocalExecutor):
        return f"local process pool of {executor.workers}"
    if isinstance(executor, DaskExecutor):
        return f"Dask cluster at {executor.address}" + (" (shared logs folder)" if executor.shared else "")
    return "this process"
