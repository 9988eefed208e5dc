"""`pvfh-experiment paper`: the paper's experiments, the SPEC's ablation and sweep, then REPORT.md.

The job list (fixed order, so that `--shard K/M` slices it the same way everywhere):

* main: `sec3` with stress and none; `sim1` and `sim2` with backstep, stress, vfh, pvfh;
* ablation: p-VFH on `sim1` and `sim2` with `pvfh.scope` in {always, on_contact} x
  `pvfh.kernel` in {paper, decay} (the default pair is the main runs);
* sweep: `walk.sigma_r_m` at the calibrated value +- `SWEEP_DELTA_M` on `sim1` (every
  policy) and `sec3` (stress and none); the calibrated value itself is the main runs.

Seeds 1..runs. Each job writes ``DIR/logs/<name>.mcap``; a job whose log is already
complete (footer and result record present) is skipped, so a cut sweep resumes and shards
run on several machines can be merged by copying their ``logs`` folders together and
running once more. After the jobs, every log in ``DIR/logs`` is analysed into ``DIR``
(`analysis.cli.analyze`) and ``DIR/REPORT.md`` is written (`analysis.report`).
"""

from __future__ import annotations

import re
import time
import zlib
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer

from pvfh_swarm.analysis.logread import LogError, read_log
from pvfh_swarm.config.run import load_run_scenario
from pvfh_swarm.orchestrator.logformat import RESULT_METADATA
from pvfh_swarm.orchestrator.runspec import RunSpec, make_run_id
from pvfh_swarm.world.result import RunResult, format_result

app = typer.Typer(add_completion=False, help=__doc__, no_args_is_help=True)

SIM_POLICIES = ("backstep", "stress", "vfh", "pvfh")
"""Policies the paper compares on sim1 and sim2."""
SEC3_POLICIES = ("stress", "none")
"""Policies of the paper's Sec. III experiment."""
ABLATION = (
    ("pvfh.scope=on_contact",),
    ("pvfh.kernel=decay",),
    ("pvfh.scope=on_contact", "pvfh.kernel=decay"),
)
"""The non-default readings of SPEC section 3 (scope always + kernel paper are the main runs)."""
SWEEP_DELTA_M = 1.0
"""The sigma_r sweep's offsets around the calibrated value: -1 m and +1 m."""
PARTS = ("main", "ablation", "sweep")


@dataclass(frozen=True, slots=True)
class Job:
    """One run of the experiment.

    Attributes:
        part: "main", "ablation" or "sweep".
        scenario: Shipped scenario name.
        policy: Policy name.
        seed: Run seed.
        overrides: Scenario overrides.
        max_steps: Step cap override (None: the scenario's).
    """

    part: str
    scenario: str
    policy: str
    seed: int
    overrides: tuple[str, ...] = ()
    max_steps: int | None = None

    @property
    def name(self) -> str:
        """File name stem of the job's log: unique per job, stable across machines."""
        variant = "-".join(re.sub(r"[^A-Za-z0-9.]+", "_", o) for o in self.overrides) or "base"
        cap = f"-cap{self.max_steps}" if self.max_steps is not None else ""
        return f"{self.scenario}-{self.policy}-{variant}{cap}-s{self.seed}"


def sigma_values(scenario: str) -> tuple[float, ...]:
    """The sweep's sigma_r values for `scenario` (the calibrated one is left to the main runs)."""
    calibrated = load_run_scenario(scenario).walk.sigma_r_m
    return tuple(v for v in (calibrated - SWEEP_DELTA_M, calibrated + SWEEP_DELTA_M) if v > 0)


def paper_jobs(runs: int, parts: Sequence[str] = PARTS, max_steps: int | None = None) -> list[Job]:
    """Every job of the paper experiment, in a fixed order.

    Args:
        runs: Runs per cell (seeds 1..runs).
        parts: Which parts to include.
        max_steps: Step cap for every run (None: each scenario's; for quick tests).

    Returns:
        The jobs.
    """
    cells: list[tuple[str, str, str, tuple[str, ...]]] = []
    if "main" in parts:
        cells += [("main", "sec3", p, ()) for p in SEC3_POLICIES]
        cells += [("main", s, p, ()) for s in ("sim1", "sim2") for p in SIM_POLICIES]
    if "ablation" in parts:
        cells += [("ablation", s, "pvfh", o) for s in ("sim1", "sim2") for o in ABLATION]
    if "sweep" in parts:
        for scen, policies in (("sim1", SIM_POLICIES), ("sec3", SEC3_POLICIES)):
            for v in sigma_values(scen):
                cells += [("sweep", scen, p, (f"walk.sigma_r_m={v!r}",)) for p in policies]
    return [Job(part, s, p, seed, o, max_steps) for part, s, p, o in cells for seed in range(1, runs + 1)]


def parse_shard(text: str) -> tuple[int, int]:
    """``"K/M"`` -> (K, M) with 1 <= K <= M.

    Raises:
        ValueError: naming what is wrong.
    """
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if m is None:
        raise ValueError(f"--shard {text!r}: expected K/M, e.g. 1/4")
    k, n = int(m.group(1)), int(m.group(2))
    if not 1 <= k <= n:
        raise ValueError(f"--shard {text!r}: need 1 <= K <= M")
    return k, n


def shard(jobs: Sequence[Job], k: int, m: int) -> list[Job]:
    """The K-th of M round-robin slices of `jobs` (1-based): jobs k-1, k-1+m, k-1+2m, ..."""
    return list(jobs[k - 1 :: m])


def log_complete(path: Path) -> bool:
    """Whether `path` is a finished run log holding its result record."""
    if not path.is_file():
        return False
    try:
        log = read_log(path)
    except (LogError, OSError):
        return False
    return not log.truncated and RESULT_METADATA in log.metadata


def run_job(job: Job, logs: Path, inproc: bool, step_deadline_s: float = 2.0) -> RunResult:
    """Run one job, logging to ``logs/<job.name>.mcap``."""
    scen = load_run_scenario(job.scenario, job.overrides, max_steps=job.max_steps)
    stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
    tag = f"{zlib.crc32(job.name.encode()):08x}" if job.overrides else "b"
    spec = RunSpec(
        run_id=make_run_id(scen.name, job.policy, job.seed, f"{tag}-{stamp}"),
        scenario=scen,
        policy=job.policy,
        seed=job.seed,
        max_steps=scen.max_steps,
        transport="inproc" if inproc else "zenoh",
        overrides=job.overrides,
        step_deadline_s=step_deadline_s,
    )
    path = logs / f"{job.name}.mcap"
    if inproc:
        from pvfh_swarm.orchestrator.inproc import run_logged

        return run_logged(spec, path)
    from pvfh_swarm.orchestrator.distributed import run_distributed

    return run_distributed(spec, path)


@dataclass(frozen=True, slots=True)
class SweepStats:
    """What running the jobs took.

    Attributes:
        ran: Jobs run now.
        skipped: Jobs whose log was already complete.
        failed: Jobs whose run failed (no result).
        seconds: Wall time of the runs.
    """

    ran: int
    skipped: int
    failed: int
    seconds: float


def run_jobs(
    jobs: Sequence[Job],
    logs: Path,
    inproc: bool,
    workers: int = 1,
    say: Callable[[str], None] = print,
    step_deadline_s: float = 2.0,
) -> SweepStats:
    """Run every job whose log is not complete yet, printing a progress line per job.

    Args:
        jobs: The jobs.
        logs: Folder of the logs.
        inproc: In one process (True) or distributed over Zenoh (False).
        workers: Jobs run at once (each in its own process when > 1).
        say: Where progress lines go.
        step_deadline_s: The distributed world's step deadline.

    Returns:
        Counts and wall time.
    """
    logs.mkdir(parents=True, exist_ok=True)
    todo = [j for j in jobs if not log_complete(logs / f"{j.name}.mcap")]
    skipped = len(jobs) - len(todo)
    if skipped:
        say(f"skipping {skipped} of {len(jobs)} jobs: their logs are complete in {logs}")
    start = time.monotonic()
    failed = 0
    total = len(todo)

    def report(i: int, job: Job, result: RunResult | None, error: str | None, took: float) -> None:
        nonlocal failed
        if result is None or result.failed is not None:
            failed += 1
        what = format_result(result) if result is not None else f"ERROR {error}"
        say(f"[{i}/{total}] {job.part} {job.name} ({took:.1f} s): {what}")

    if workers <= 1:
        for i, job in enumerate(todo, 1):
            t0 = time.monotonic()
            try:
                result: RunResult | None = run_job(job, logs, inproc, step_deadline_s)
                error = None
            except Exception as exc:  # one bad job must not stop the sweep
                result, error = None, repr(exc)
            report(i, job, result, error, time.monotonic() - t0)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            pending: dict[Future[RunResult], tuple[Job, float]] = {}
            queue = list(todo)
            done_count = 0
            while queue or pending:
                while queue and len(pending) < workers:
                    job = queue.pop(0)
                    pending[pool.submit(run_job, job, logs, inproc, step_deadline_s)] = (job, time.monotonic())
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    job, t0 = pending.pop(fut)
                    done_count += 1
                    try:
                        res, err = fut.result(), None
                    except Exception as exc:
                        res, err = None, repr(exc)
                    report(done_count, job, res, err, time.monotonic() - t0)
    return SweepStats(total, skipped, failed, time.monotonic() - start)


@app.command("paper")
def paper(
    runs: Annotated[int, typer.Option(help="Runs per cell (seeds 1..runs).", min=1)] = 10,
    out: Annotated[Path, typer.Option(help="Folder for logs, tables, figures and REPORT.md.")] = Path("experiment"),
    shard_text: Annotated[
        str, typer.Option("--shard", help="Run only the K-th of M slices of the job list, e.g. 2/4.")
    ] = "1/1",
    inproc: Annotated[bool, typer.Option("--inproc", help="Run in one process instead of over Zenoh.")] = False,
    parts: Annotated[str, typer.Option(help="Comma-separated parts: main, ablation, sweep.")] = ",".join(PARTS),
    jobs: Annotated[int, typer.Option(help="Runs at once (separate processes).", min=1)] = 1,
    max_steps: Annotated[int | None, typer.Option(help="Step cap for every run (quick tests only).", min=1)] = None,
    analyze_logs: Annotated[bool, typer.Option("--analyze/--no-analyze", help="Analyse and write REPORT.md.")] = True,
    figures: Annotated[bool, typer.Option(help="Draw the figures.")] = True,
) -> None:
    """Run the paper's experiments (sec3, sim1, sim2), the ablation and the sigma_r sweep; write REPORT.md."""
    try:
        k, m = parse_shard(shard_text)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    chosen = tuple(p.strip() for p in parts.split(",") if p.strip())
    unknown = sorted(set(chosen) - set(PARTS))
    if unknown or not chosen:
        typer.echo(f"error: --parts {parts!r}: expected a comma-separated subset of {', '.join(PARTS)}", err=True)
        raise typer.Exit(2)
    all_jobs = paper_jobs(runs, chosen, max_steps)
    mine = shard(all_jobs, k, m)
    logs = out / "logs"
    transport = "in-process" if inproc else "distributed (one process per robot, Zenoh)"
    print(f"{len(mine)} of {len(all_jobs)} jobs (shard {k}/{m}), {transport}, logs in {logs}", flush=True)
    stats = run_jobs(mine, logs, inproc, jobs, say=lambda s: print(s, flush=True))
    print(
        f"ran {stats.ran} jobs in {stats.seconds:.1f} s ({stats.skipped} already complete, {stats.failed} failed)",
        flush=True,
    )
    if not analyze_logs:
        return
    from pvfh_swarm.analysis.cli import UsageError, analyze
    from pvfh_swarm.analysis.report import ReportContext, write_report

    try:
        result = analyze([logs], out, figures=figures)
    except UsageError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    ctx = ReportContext(
        runs=runs,
        transport=transport,
        shard=f"{k}/{m}",
        seconds=stats.seconds,
        ran=stats.ran,
        skipped=stats.skipped,
        failed=stats.failed,
        sweep_delta_m=SWEEP_DELTA_M,
    )
    report = write_report(result, out, ctx)
    print(f"wrote {report}", flush=True)


@app.command("jobs")
def list_jobs(
    runs: Annotated[int, typer.Option(min=1)] = 10,
    shard_text: Annotated[str, typer.Option("--shard")] = "1/1",
    parts: Annotated[str, typer.Option()] = ",".join(PARTS),
) -> None:
    """List the job names of a shard (dry run)."""
    k, m = parse_shard(shard_text)
    for job in shard(paper_jobs(runs, tuple(p.strip() for p in parts.split(","))), k, m):
        print(job.part, job.name)


def main() -> None:
    """Console-script entry point."""
    app(prog_name="pvfh-experiment")


if __name__ == "__main__":
    main()
