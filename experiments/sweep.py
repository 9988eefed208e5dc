"""After a sweep's jobs: every log of the spec analysed into tables, Parquet files and REPORT.md.

Only the logs of the spec's own jobs (every shard's, as far as they are in
``DIR/logs``) are read, in file-name order, so the same logs give the same
tables whichever machine or executor made them. ``runs.parquet`` carries, beyond
the analyser's columns, the spec's name, the job's part and one column per grid
key with the value it had in the run's scenario (`experiments.jobs.grid_columns`).
A spec whose ``[report]`` kind is ``paper`` gets the paper's report
(`analysis.report`, with the standard figures); any other the sweep report
(`experiments.report`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from pvfh_swarm.analysis.cli import Analysis, analyze
from pvfh_swarm.analysis.errors import UsageError
from pvfh_swarm.experiments.jobs import Job, grid_columns, point_of
from pvfh_swarm.experiments.resume import SweepStats
from pvfh_swarm.experiments.spec import SweepSpec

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
    """

    runs: int
    transport: str
    shard: str
    executor: str
    stats: SweepStats


def spec_logs(jobs: Sequence[Job], logs: Path) -> list[tuple[Job, Path]]:
    """The jobs whose log is in `logs`, with it, in file-name order."""
    found = [(j, j.log(logs)) for j in jobs if j.log(logs).is_file()]
    return sorted(found, key=lambda jp: jp[1])


def analyze_sweep(spec: SweepSpec, jobs: Sequence[Job], out: Path, ctx: SweepContext, figures: bool = True) -> Path:
    """Analyse every log of `jobs` in ``out/logs`` into `out`; write REPORT.md.

    Args:
        spec: The spec.
        jobs: All of its jobs (every shard).
        out: The sweep's folder.
        ctx: How this invocation ran.
        figures: Draw the figures.

    Returns:
        The path of REPORT.md.

    Raises:
        UsageError: No log of the spec's jobs is there, or a module of the analysis extra is missing.
    """
    from pvfh_swarm.analysis.parquet import write_parquet

    present = spec_logs(jobs, out / "logs")
    if not present:
        raise UsageError(f"{out / 'logs'}: no log of this spec's jobs")
    paper = spec.report.kind == "paper"
    result = analyze([p for _, p in present], out, figures=figures and paper)
    job_of = {str(p): j for j, p in present}
    ordered = [job_of[r.path] for r in result.dataset.runs]
    columns = grid_columns(ordered, spec.keys)
    extra = {"spec": [spec.name] * len(ordered), "part": [j.part for j in ordered], **columns}
    write_parquet(result.dataset.runs, result.dataset.steps, out, extra)
    if paper:
        return _paper_report(result, out, ctx)
    from pvfh_swarm.experiments.report import ReportRun, sweep_runs, write_sweep_report

    s = ctx.stats
    run = ReportRun(ctx.runs, ctx.transport, ctx.shard, ctx.executor, s.ran, s.skipped, s.failed, s.seconds)
    runs = sweep_runs(result.dataset.runs, [point_of(j) for j in ordered], columns)
    path, _ = write_sweep_report(spec, runs, result.summary, out, run, figures)
    return path


def _paper_report(result: Analysis, out: Path, ctx: SweepContext) -> Path:
    from pvfh_swarm.analysis.report import ReportContext, write_report

    s = ctx.stats
    report = ReportContext(
        ctx.runs, ctx.transport, ctx.shard, s.seconds, s.ran, s.skipped, s.failed, PAPER_SIGMA_DELTA_M
    )
    return write_report(result, out, report)
