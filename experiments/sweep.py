"""After a sweep's jobs: every log of the spec analysed into tables, Parquet files and REPORT.md.

Only the logs of the spec's own jobs (every shard's, as far as they are in
``DIR/logs``) are read, in file-name order, so the same logs give the same
tables whichever machine or executor made them; a log there that is not of its
job as the spec and its scenario files are now (another shard's run before an
edit, or one whose rerun failed) is left out and said so, never reported as the
edited spec's result. ``runs.parquet`` carries, beyond
the analyser's columns, the spec's name, the job's part and one column per grid
key with the value it had in the run's scenario (`experiments.jobs.grid_columns`).
A spec whose ``[report]`` kind is ``paper`` gets the paper's report
(`analysis.report`, with the standard figures); any other the sweep report
(`experiments.report`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import make_reader

from pvfh_swarm.analysis.cli import Analysis, analyze
from pvfh_swarm.analysis.errors import UsageError
from pvfh_swarm.experiments.executors import RunOptions
from pvfh_swarm.experiments.jobs import Job, grid_columns, job_digests, point_of
from pvfh_swarm.experiments.resume import SweepStats
from pvfh_swarm.experiments.spec import SweepSpec
from pvfh_swarm.orchestrator.log.format import RUN_METADATA, SCENARIO_ATTACHMENT, LoggedRun

PAPER_SIGMA_DELTA_M = 1.0
"""The paper spec's sigma_r sweep: calibrated -1 m and +1 m (experiments/paper.toml, checked by a test)."""


@dataclass(frozen=True, slots=True)
class SweepContext:
    """How this invocation ran.

    Attributes:
        runs: Seeds per cell.
        transport: In-process or distributed.
        shard: "K/M".
        executor: Where the jobs ran.
        stats: What running them took.
        step_deadline_s: The step deadline the jobs ran with (part of what a run was).
    """

    runs: int
    transport: str
    shard: str
    executor: str
    stats: SweepStats
    step_deadline_s: float = RunOptions().step_deadline_s


def spec_logs(jobs: Sequence[Job], logs: Path) -> list[tuple[Job, Path]]:
    """The jobs whose log is in `logs`, with it, in file-name order."""
    found = [(j, j.log(logs)) for j in jobs if j.log(logs).is_file()]
    return sorted(found, key=lambda jp: jp[1])


def _logged(path: Path) -> LoggedRun | None:
    """The run record of the log at `path` (read up to it, a cut log too), or None: the analysis says why."""
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            record = next((dict(m.metadata) for m in reader.iter_metadata() if m.name == RUN_METADATA), None)
            if record is None:
                return None
            scenario = next((a.data for a in reader.iter_attachments() if a.name == SCENARIO_ATTACHMENT), None)
        return LoggedRun.from_record(record, scenario)
    except Exception:  # a file of any damage: the analysis reads it as it can, or refuses it naming it
        return None


def stale_logs(present: Sequence[tuple[Job, Path]], step_deadline_s: float) -> list[Path]:
    """The logs whose run record is not their job's as the spec and its files are now.

    Compared at the log's own package and protocol versions: a log a worker of another
    version wrote is of its job (the analysis keeps versions apart), one of the file
    before an edit, another cell or another seed is not.
    """
    by_version: dict[tuple[str, int], list[tuple[Job, Path, LoggedRun]]] = {}
    for job, path in present:
        run = _logged(path)
        if run is not None:  # (no record that reads: the analysis says so)
            by_version.setdefault((run.package_version, run.protocol_version), []).append((job, path, run))
    old: list[Path] = []
    for version, entries in by_version.items():
        jobs = [job for job, _, _ in entries]
        expected = job_digests(jobs, step_deadline_s, dict.fromkeys((j.name for j in jobs), version))
        old += [path for job, path, run in entries if run.digest != expected[job.name]]
    return sorted(old)


def analyze_sweep(
    spec: SweepSpec,
    jobs: Sequence[Job],
    out: Path,
    ctx: SweepContext,
    figures: bool = True,
    say: Callable[[str], None] = print,
) -> Path:
    """Analyse every log of `jobs` in ``out/logs`` into `out`; write REPORT.md.

    Args:
        spec: The spec.
        jobs: All of its jobs (every shard).
        out: The sweep's folder.
        ctx: How this invocation ran.
        figures: Draw the figures.
        say: Where the line naming the stale logs left out goes.

    Returns:
        The path of REPORT.md.

    Raises:
        UsageError: No log of the spec's jobs is there, none is of the spec as it is now, or a
            module of the analysis extra is missing.
    """
    from pvfh_swarm.analysis.parquet import write_parquet

    present = spec_logs(jobs, out / "logs")
    if not present:
        raise UsageError(f"{out / 'logs'}: no log of this spec's jobs")
    old = stale_logs(present, ctx.step_deadline_s)
    if old:
        present = [(j, p) for j, p in present if p not in set(old)]
        if not present:
            raise UsageError(f"{out / 'logs'}: every log of this spec's jobs is stale (rerun them); none was analysed")
        say(f"left out {len(old)} stale logs (not of their job as the spec is now: rerun them): {old[0]}")
    paper = spec.report.kind == "paper"
    result = analyze([p for _, p in present], out, figures=figures and paper)
    job_of = {str(p): j for j, p in present}
    ordered = [job_of[r.path] for r in result.dataset.runs]
    columns = grid_columns(ordered, spec.keys)
    extra = {"spec": [spec.name] * len(ordered), "part": [j.part for j in ordered], **columns}
    write_parquet(result.dataset.runs, result.dataset.steps, out, extra)
    if paper:
        return _paper_report(result, out, ctx, len(old))
    from pvfh_swarm.experiments.report import ReportRun, sweep_runs, write_sweep_report

    s = ctx.stats
    run = ReportRun(ctx.runs, ctx.transport, ctx.shard, ctx.executor, s.ran, s.skipped, s.failed, s.seconds, len(old))
    runs = sweep_runs(result.dataset.runs, [point_of(j) for j in ordered], columns)
    path, _ = write_sweep_report(spec, runs, result.summary, out, run, figures)
    return path


def _paper_report(result: Analysis, out: Path, ctx: SweepContext, stale: int) -> Path:
    from pvfh_swarm.analysis.report import ReportContext, write_report

    s = ctx.stats
    report = ReportContext(
        ctx.runs, ctx.transport, ctx.shard, s.seconds, s.ran, s.skipped, s.failed, PAPER_SIGMA_DELTA_M, stale
    )
    return write_report(result, out, report)
