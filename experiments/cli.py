"""`pvfh-experiment`: run a sweep spec (`sweep SPEC`) or the paper's (`paper`), then analyse it.

    pvfh-experiment sweep SPEC.toml --out DIR [--shard K/M] [--dry-run]
        [--executor local|dask --scheduler tcp://HOST:PORT] [--jobs N] [--max-jobs N] [--wait]
    pvfh-experiment paper [--runs 10] [--inproc] --out DIR

A spec (docs/EXPERIMENTS.md; `experiments.spec`) names scenarios x robots x grid
points x policies x seeds; `paper` is the shipped spec experiments/paper.toml.
Everything is checked before anything runs or any folder is made: the spec, every
grid key against every scenario of its part, the shard, the extras the run will
need, the Dask scheduler. Each job writes ``DIR/logs/<name>.mcap``; a job whose
log is complete and of the same run (the digest of its run record and versions)
is skipped, so a cut sweep resumes and shards merge; a job whose scenario file,
code or version changed, or whose run a signal or a crash of its runner cut
short, runs again, and a line says how many and why (`experiments.resume`).
A sweep holds a lock on ``DIR`` (`experiments.lock`): a second sweep into it is
refused (exit 2), or with ``--wait`` starts when the first ends.
SIGINT or SIGTERM stops the sweep: the runs under way are dropped (every log in
place is whole), and the same command resumes it (exit 130, or 143 for SIGTERM).
Then every log of the spec's jobs in ``DIR/logs`` is analysed into ``DIR``
(tables, ``runs.parquet``, ``steps.parquet``) with ``DIR/REPORT.md``
(`experiments.sweep`).
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Annotated, Any

import typer

from pvfh_swarm import commands, logs
from pvfh_swarm.analysis.errors import UsageError, require_analysis_extra
from pvfh_swarm.experiments.executors import (
    DaskExecutor,
    Executor,
    LocalExecutor,
    RunOptions,
    SerialExecutor,
    check_cluster_extra,
    describe,
)
from pvfh_swarm.experiments.jobs import Job, check_jobs, parse_shard, reread_scenarios, shard, spec_jobs
from pvfh_swarm.experiments.lock import out_lock
from pvfh_swarm.experiments.resume import SweepStats, run_jobs
from pvfh_swarm.experiments.spec import DEFAULT_MAX_JOBS, SpecError, SweepSpec, load_spec

app = typer.Typer(add_completion=False, help=__doc__, no_args_is_help=True)

EXECUTORS = ("local", "dask")


@dataclass(frozen=True)
class SweepOptions:
    """The command line of one sweep (paper's included).

    Attributes:
        out: Folder for logs, tables, figures and REPORT.md.
        shard: "K/M".
        dry_run: Only list the jobs.
        executor: "local" or "dask".
        scheduler: The Dask scheduler's address.
        shared_logs: With dask: `out` is on a filesystem every worker sees.
        jobs: Runs at once on the local executor (None: the cores, or 1 when distributed).
        runs: Seeds per cell over the spec's (None: the spec's).
        max_steps: Step cap over the spec's (quick tests).
        inproc: Force in-process runs.
        parts: Only these parts (None: all).
        max_jobs: The most jobs the spec may make (a typo such as ``runs = 1000000000`` is refused).
        analyze: Analyse and write REPORT.md.
        figures: Draw the figures.
        wait: If another sweep holds `out`, wait for it to end (else refused).
    """

    out: Path
    shard: str = "1/1"
    dry_run: bool = False
    executor: str = "local"
    scheduler: str | None = None
    shared_logs: bool = False
    jobs: int | None = None
    runs: int | None = None
    max_steps: int | None = None
    inproc: bool = False
    parts: tuple[str, ...] | None = None
    max_jobs: int = DEFAULT_MAX_JOBS
    analyze: bool = True
    figures: bool = True
    wait: bool = False


def fail(message: str) -> typer.Exit:
    """Print ``error: message`` on stderr; the exit (code 2) to raise."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(2)


def cores() -> int:
    """CPUs this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def choose_executor(opts: SweepOptions, inproc: bool, connect: bool = True) -> Executor:
    """The executor the options ask for, checked (Dask installed and, with `connect`, its scheduler reachable).

    Raises:
        UsageError: naming the flag or the extra.
    """
    if opts.executor not in EXECUTORS:
        raise UsageError(f"--executor {opts.executor!r}: expected one of {', '.join(EXECUTORS)}")
    if opts.executor == "dask":
        if not opts.scheduler:
            raise UsageError("--executor dask needs --scheduler tcp://HOST:PORT")
        try:
            check_cluster_extra()
        except ImportError as exc:
            raise UsageError(str(exc)) from None
        dask = DaskExecutor(opts.scheduler, shared=opts.shared_logs)
        try:
            if connect:
                dask.connect().close()
        except OSError as exc:
            raise UsageError(str(exc)) from None
        return dask
    if opts.scheduler or opts.shared_logs:
        raise UsageError(f"{'--scheduler' if opts.scheduler else '--shared-logs'} is for --executor dask")
    workers = opts.jobs if opts.jobs is not None else (cores() if inproc else 1)
    return LocalExecutor(workers) if workers > 1 else SerialExecutor()


def plan(spec: SweepSpec, opts: SweepOptions) -> tuple[list[Job], list[Job], tuple[int, int]]:
    """Every job of the spec (all shards) and this shard's, checked.

    Raises:
        UsageError, SpecError: naming the flag or key.
    """
    try:
        k, m = parse_shard(opts.shard)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    names = sorted({p.name for p in spec.parts})
    if opts.parts is not None and (not opts.parts or not set(opts.parts) <= set(names)):
        raise UsageError(f"--parts {','.join(opts.parts)!r}: expected a comma-separated subset of {', '.join(names)}")
    all_jobs = spec_jobs(spec, opts.runs, opts.parts, opts.max_steps, opts.max_jobs)
    check_jobs(spec, all_jobs)
    return all_jobs, shard(all_jobs, k, m), (k, m)


def run_spec(spec: SweepSpec, opts: SweepOptions, say: Callable[[str], None] = print) -> SweepStats | None:
    """Check everything, run this shard's jobs, analyse every log of the spec (None for a dry run).

    Raises:
        UsageError, SpecError: bad input, before anything runs or any folder is made.
    """
    inproc = opts.inproc or spec.inproc
    reread_scenarios()
    all_jobs, mine, (k, m) = plan(spec, opts)
    if opts.analyze and not opts.dry_run:
        require_analysis_extra()
    executor = choose_executor(opts, inproc, connect=not opts.dry_run)  # a dry run checks the flags, no cluster
    transport = "in-process" if inproc else "distributed (one process per robot, Zenoh)"
    header = f"{len(mine)} of {len(all_jobs)} jobs (shard {k}/{m}), {transport}"
    if opts.dry_run:
        try:
            commands.check_folder(opts.out)  # as the run would refuse it; nothing is made
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        typer.echo(header, err=True)
        for job in mine:
            print(job.part, job.name)
        return None
    logs = opts.out / "logs"
    with out_lock(opts.out, opts.wait, say):
        say(f"{header}, on {describe(executor)}, logs in {logs}")
        options = RunOptions(inproc=inproc)
        stats = run_jobs(mine, logs, executor, options, say=say)
        say(f"ran {stats.ran} jobs in {stats.seconds:.1f} s ({stats.skipped} already complete, {stats.failed} failed)")
        if opts.analyze:
            from pvfh_swarm.experiments.sweep import SweepContext, analyze_sweep

            runs = opts.runs if opts.runs is not None else spec.runs
            ctx = SweepContext(runs, transport, f"{k}/{m}", describe(executor), stats, options.step_deadline_s)
            report = analyze_sweep(spec, all_jobs, opts.out, ctx, figures=opts.figures, say=say)
            say(f"wrote {report}")
    return stats


def sweep_table(spec_ref: str | Path, out: str | Path, **options: Any) -> Any:
    """Run a sweep spec (a file or a shipped name) into `out` and return its runs table.

    `options` are `SweepOptions`' fields (`executor`, `scheduler`, `jobs`, `runs`, `max_steps`,
    `inproc`, `parts`, `figures`, ...). Resumable as the command is: jobs whose logs are complete
    in ``out/logs`` are not run again.

    Returns:
        ``out/runs.parquet`` as a pyarrow Table (``.to_pandas()`` for a DataFrame).

    Raises:
        UsageError, SpecError: bad input, before anything runs.
    """
    import pyarrow.parquet as pq

    spec = load_spec(str(spec_ref))
    parts = options.pop("parts", None)
    opts = SweepOptions(out=Path(out), parts=None if parts is None else tuple(parts), **options)
    run_spec(spec, opts, say=lambda _line: None)
    return pq.read_table(Path(out) / "runs.parquet")


def _run_command(spec_ref: str, opts: SweepOptions, log_level: str) -> None:
    """The command's body: one line and exit 2 on bad input, exit 1 when any job failed."""
    try:
        logs.configure("experiment", commands.check_log_level(log_level))
        spec = load_spec(spec_ref)
        stats = run_spec(spec, opts, say=lambda line: print(line, flush=True))
    except (UsageError, SpecError, ValueError) as exc:
        raise fail(str(exc)) from None
    except KeyboardInterrupt as exc:  # SIGINT, or SIGTERM as `SweepInterrupted`
        name = getattr(exc, "signal_name", "SIGINT")
        where = f"; the logs in {opts.out / 'logs'} are whole and the same command resumes" if not opts.dry_run else ""
        typer.echo(f"error: interrupted ({name}){where}", err=True)
        raise typer.Exit(128 + signal.Signals[name].value) from None
    if stats is not None and stats.failed:
        typer.echo(f"error: {stats.failed} of {stats.ran} jobs failed (their lines above say why)", err=True)
        raise typer.Exit(1)


def _parts(text: str | None) -> tuple[str, ...] | None:
    return None if text is None else tuple(p.strip() for p in text.split(",") if p.strip())


Out = Annotated[Path, typer.Option(help="Folder for logs, tables, figures and REPORT.md.")]
Shard = Annotated[str, typer.Option("--shard", help="Run only the K-th of M slices of the job list, e.g. 2/4.")]
DryRun = Annotated[bool, typer.Option("--dry-run", help="List this shard's jobs (part and log name) and stop.")]
ExecutorOpt = Annotated[str, typer.Option(help="Where jobs run: local (a process pool) or dask (a cluster).")]
Scheduler = Annotated[str | None, typer.Option(help="The Dask scheduler, tcp://HOST:PORT (with --executor dask).")]
SharedLogs = Annotated[
    bool,
    typer.Option("--shared-logs", help="With dask: --out is on a filesystem every worker sees (they write there)."),
]
Jobs = Annotated[
    int | None, typer.Option(help="Runs at once, local executor (default: the cores; 1 when distributed).", min=1)
]
Runs = Annotated[int | None, typer.Option(help="Seeds 1..runs per cell (default: the spec's).", min=1)]
MaxSteps = Annotated[int | None, typer.Option(help="Step cap for every run (quick tests only).", min=1)]
Inproc = Annotated[bool, typer.Option("--inproc", help="Run in one process instead of over Zenoh.")]
Parts = Annotated[str | None, typer.Option(help="Comma-separated part names to run (default: all).")]
MaxJobs = Annotated[
    int, typer.Option(help="Refuse a spec of more jobs than this, before any is built.", min=1, max=10**9)
]
Analyze = Annotated[bool, typer.Option("--analyze/--no-analyze", help="Analyse and write REPORT.md.")]
Figures = Annotated[bool, typer.Option(help="Draw the figures.")]
Wait = Annotated[
    bool, typer.Option("--wait", help="If another sweep is writing into --out, wait for it to end (default: refuse).")
]


def _options(opts: dict[str, Any]) -> SweepOptions:
    """The options both commands share (one set: `sweep` and `paper` take the same)."""
    names = {f.name for f in fields(SweepOptions)}
    opts = dict(opts, parts=_parts(opts.get("parts")))
    return SweepOptions(**{k: v for k, v in opts.items() if k in names})


@app.command("sweep")
def sweep(
    spec_ref: Annotated[str, typer.Argument(metavar="SPEC", help="A spec file, or a shipped spec: paper, trap.")],
    out: Out = Path("sweep"),
    shard: Shard = "1/1",
    dry_run: DryRun = False,
    executor: ExecutorOpt = "local",
    scheduler: Scheduler = None,
    shared_logs: SharedLogs = False,
    jobs: Jobs = None,
    runs: Runs = None,
    max_steps: MaxSteps = None,
    inproc: Inproc = False,
    parts: Parts = None,
    max_jobs: MaxJobs = DEFAULT_MAX_JOBS,
    analyze: Analyze = True,
    figures: Figures = True,
    wait: Wait = False,
    log_level: commands.LogLevelOption = "warning",
    version: commands.VersionOption = False,
) -> None:
    """Run every combination of a sweep spec; write runs.parquet, steps.parquet, the tables and REPORT.md."""
    _run_command(spec_ref, _options(locals()), log_level)


@app.command("paper")
def paper(
    out: Out = Path("experiment"),
    shard: Shard = "1/1",
    dry_run: DryRun = False,
    executor: ExecutorOpt = "local",
    scheduler: Scheduler = None,
    shared_logs: SharedLogs = False,
    jobs: Jobs = None,
    runs: Runs = None,
    max_steps: MaxSteps = None,
    inproc: Inproc = False,
    parts: Parts = None,
    max_jobs: MaxJobs = DEFAULT_MAX_JOBS,
    analyze: Analyze = True,
    figures: Figures = True,
    wait: Wait = False,
    log_level: commands.LogLevelOption = "warning",
    version: commands.VersionOption = False,
) -> None:
    """Run the paper's experiments (sec3, sim1, sim2), the ablation and the sigma_r sweep; write REPORT.md.

    The shipped spec experiments/paper.toml (10 runs a cell, parts main, ablation and sweep), run
    as `sweep paper` runs it: the same options.
    """
    _run_command("paper", _options(locals()), log_level)


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    commands.run(app, "pvfh-experiment", argv)


if __name__ == "__main__":
    main()
