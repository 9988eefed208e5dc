"""Running a sweep's jobs: every job whose log does not stand for it, with a line saying how many and why.

A job's identity is the run it runs (`experiments.jobs.job_digests`: the digest of its
run record, built from the scenario file as it is now, and of the package and protocol
versions); its log stands for it when it is whole, holds that digest and its run was
not cut short by a signal or lost to its runner (`experiments.jobs.stale`). Every
other job runs (again). While the jobs run, SIGTERM stops the sweep as SIGINT does
(`SweepInterrupted`, with every executor): what was under way is dropped, and the
same command resumes.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pvfh_swarm.experiments.executors import Executor, RunOptions, SweepInterrupted
from pvfh_swarm.experiments.jobs import Job, job_digests, stale
from pvfh_swarm.world.result import format_result

RERUN_REASONS = {
    "changed": "their run record or the code is not the log's (an edited scenario file, another version)",
    "interrupted": "interrupted by a signal",
    "crashed": "lost to a crash of their runner",
    "incomplete": "their log is cut short or damaged",
}
"""What each reason `stale` gives for running a job that has a log again means, in the resume line."""
DEFAULT_OPTIONS = RunOptions()
"""In-process runs, the default step deadline."""


@dataclass(frozen=True, slots=True)
class SweepStats:
    """What running the jobs took.

    Attributes:
        ran: Jobs run now.
        skipped: Jobs whose log stands for them (complete, the same run).
        failed: Jobs whose run failed (no result, or a failed one).
        seconds: Wall time of the runs.
        reran: Of `ran`, the jobs that had a log that did not stand, by reason (`RERUN_REASONS`).
    """

    ran: int
    skipped: int
    failed: int
    seconds: float
    reran: Mapping[str, int] = field(default_factory=dict)


def plan_jobs(jobs: Sequence[Job], logs: Path, options: RunOptions) -> tuple[list[Job], Counter[str]]:
    """The jobs to run (in order) and, of those with a log, how many for each reason.

    Raises:
        ConfigError: a job's scenario no longer builds.
    """
    digests = job_digests(jobs, options.step_deadline_s)
    todo: list[Job] = []
    reran: Counter[str] = Counter()
    for job in jobs:
        why = stale(job.log(logs), digests[job.name])
        if why is None:
            continue
        todo.append(job)
        if why != "no log":
            reran[why] += 1
    return todo, reran


def resume_line(total: int, reran: Mapping[str, int]) -> str:
    """``rerunning N of M jobs: 2 changed (...), 1 interrupted (...)``."""
    parts = [f"{n} {why} ({RERUN_REASONS[why]})" for why, n in sorted(reran.items())]
    return f"rerunning {sum(reran.values())} of {total} jobs whose log does not stand for them: {', '.join(parts)}"


def run_jobs(
    jobs: Sequence[Job],
    logs: Path,
    executor: Executor,
    options: RunOptions = DEFAULT_OPTIONS,
    say: Callable[[str], None] = print,
) -> SweepStats:
    """Run every job whose log does not stand for it, printing why some run again and a line per job.

    Args:
        jobs: The jobs.
        logs: Folder of the logs (created).
        executor: Where they run.
        options: How each runs.
        say: Where progress lines go.

    Returns:
        Counts and wall time.

    Raises:
        SweepInterrupted: SIGINT or SIGTERM stopped the sweep (every log in place is whole).
    """
    logs.mkdir(parents=True, exist_ok=True)
    todo, reran = plan_jobs(jobs, logs, options)
    skipped = len(jobs) - len(todo)
    if skipped:
        say(f"skipping {skipped} of {len(jobs)} jobs: their logs in {logs} are complete and of the same run")
    if reran:
        say(resume_line(len(jobs), reran))
    start = time.monotonic()
    failed = 0
    with _term_interrupts():
        outcomes = executor.run(todo, logs, options)
        try:
            for i, out in enumerate(outcomes, 1):
                failed += out.failed
                what = format_result(out.result) if out.result is not None else f"ERROR {out.error}"
                say(f"[{i}/{len(todo)}] {out.job.part} {out.job.name} ({out.seconds:.1f} s): {what}")
        finally:  # a signal while a line was said: the executor stops its jobs now, not when collected
            close = getattr(outcomes, "close", None)
            if close is not None:
                close()
    return SweepStats(len(todo), skipped, failed, time.monotonic() - start, dict(reran))


@contextlib.contextmanager
def _term_interrupts() -> Iterator[None]:
    """While inside (main thread only), SIGTERM raises `SweepInterrupted`, as SIGINT raises KeyboardInterrupt.

    A run under way handles both itself (it ends as interrupted, and its executor stops the sweep).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        del frame
        raise SweepInterrupted(signal.Signals(signum).name)

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


__all__ = ["RERUN_REASONS", "SweepStats", "plan_jobs", "resume_line", "run_jobs"]
