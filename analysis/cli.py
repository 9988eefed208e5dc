"""`pvfh-analyze PATH... [--out DIR] [--parquet]`: run logs to tables, tests and figures.

Thin: find the logs, call `analyze`, print the Markdown table. Every MCAP file
under the paths is read (truncated ones salvaged and flagged); a corrupt file
inside a folder is reported and skipped. A path that does not exist (or is no
file or folder: a named pipe), a folder without any MCAP file, a named file
that is not an MCAP log or an ``--out`` that cannot be a folder is a usage
error (exit code 2), as is ending up with no readable log at all, or a missing
``[analysis]`` extra (``pip install 'pvfh-swarm[analysis]'``).

Runs the world did not finish (killed, never started, interrupted, no result)
are marked failed, counted per group and left out of success rates and steps.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from pvfh_swarm import commands, logs
from pvfh_swarm.analysis.errors import FIGURES, PARQUET, STATISTICS, UsageError, require_analysis_extra
from pvfh_swarm.analysis.export import (
    markdown_groups,
    markdown_pairwise,
    markdown_runs,
    markdown_table,
    runs_csv,
    summary_csv,
    to_json,
)
from pvfh_swarm.analysis.reading import load_dataset
from pvfh_swarm.analysis.summary import PairwiseRow, SummaryRow, pairwise, summarize
from pvfh_swarm.analysis.tables import Dataset, RunRow
from pvfh_swarm.orchestrator.log.reader import MAGIC, iter_logs

# analysis.stats imports scipy on first use; analysis.plots (matplotlib) and analysis.parquet
# (pyarrow) are imported inside `analyze`, after `require_analysis_extra` has checked for them.

__all__ = ["Analysis", "UsageError", "analyze", "find_logs", "main"]

app = typer.Typer(add_completion=False, help=__doc__)


@dataclass(frozen=True)
class Analysis:
    """What `analyze` produced.

    Attributes:
        dataset: The runs and the long table.
        summary: The summary table.
        pairwise: The pairwise tests.
        files: Every file written.
    """

    dataset: Dataset
    summary: list[SummaryRow]
    pairwise: list[PairwiseRow]
    files: list[Path]


def find_logs(paths: Sequence[Path]) -> list[Path]:
    """Every MCAP file under `paths`, checked the way the CLI promises.

    Raises:
        UsageError: A path does not exist or is neither a file nor a folder, a folder holds no
            ``*.mcap`` file, or a named file does not start with the MCAP magic.
    """
    if not paths:
        raise UsageError("no paths given")
    found: list[Path] = []
    for p in paths:
        try:
            there = p.exists()
        except OSError as exc:  # a name longer than the filesystem's (ENAMETOOLONG)
            raise UsageError(f"{p}: cannot be read: {exc.strerror or exc}") from None
        if not there:
            raise UsageError(f"{p}: no such file or folder")
        if not p.is_dir() and not p.is_file():  # a named pipe, a socket, a device: no log to read
            raise UsageError(f"{p}: not a file or folder")
        logs = list(iter_logs([p]))
        if p.is_dir() and not logs:
            raise UsageError(f"{p}: no MCAP files (*.mcap) in this folder")
        if p.is_file():
            with p.open("rb") as fh:
                head = fh.read(len(MAGIC))
            if head != MAGIC:
                raise UsageError(f"{p}: not an MCAP file (it does not start with the MCAP magic)")
        found += logs
    return sorted(set(found))


def _out_folder(out: Path, make: bool) -> None:
    """Check that `out` can be the output folder (`make`: make it), or UsageError naming it.

    Made, not only checked: where access() says yes and mkdir says no (/proc, an NFS root_squash).
    """
    try:
        commands.check_folder(out)
        if make:
            out.mkdir(parents=True, exist_ok=True)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"--out {out}: {exc.strerror or exc}") from None


def _read(logs: list[Path], paths: Sequence[str | Path], mix_versions: bool, say: Callable[[str], None]) -> Dataset:
    """The logs' dataset, each file skipped said; UsageError, one line, if none could be read."""
    skipped: list[tuple[str, str]] = []
    dataset = load_dataset(logs, lambda path, reason: skipped.append((path, reason)), mix_versions)
    if not dataset.runs:  # one line: the first file's reason stands for the rest
        why = f" ({len(skipped)} skipped; the first: {skipped[0][1]})" if skipped else ""
        raise UsageError("no readable run log among: " + ", ".join(str(p) for p in paths) + why)
    for path, reason in skipped:
        say(f"skipped {path}: {reason}")
    return dataset


def analyze(
    paths: Sequence[Path],
    out: Path,
    figures: bool = True,
    parquet: bool = False,
    console: Console | None = None,
    mix_versions: bool = False,
) -> Analysis:
    """Read the logs under `paths`, write tables, tests and figures into `out`.

    Writes ``table.md`` (summary, pairwise tests, per-run table), ``table.csv``,
    ``table.json``, ``pairwise.md``, ``pairwise.json``, ``runs.md``, ``runs.csv``, the
    figures (``fig_*.png`` / ``.svg``) and, with `parquet`, ``runs.parquet`` and
    ``steps.parquet`` (`analysis.parquet`).

    Args:
        paths: Files and folders of logs (several folders are merged).
        out: Output folder (created).
        figures: Whether to draw the figures.
        parquet: Whether to write the Parquet tables.
        console: Where progress, failed and skipped runs are reported (stderr by default).
        mix_versions: Group runs of several package, protocol or scenario file versions together (by
            default a folder of several versions has the version in each run's variant).

    Returns:
        The analysis.

    Raises:
        UsageError: See `find_logs`; also when `out` cannot be a folder, no log could be read, or a module of the
            ``[analysis]`` extra is missing (`MissingExtra`).
    """
    require_analysis_extra([STATISTICS] + [FIGURES] * figures + [PARQUET] * parquet)
    console = console or Console(stderr=True, soft_wrap=True)
    logs = find_logs(paths)
    _out_folder(out, make=False)

    def say(text: str) -> None:
        console.print(text, markup=False, highlight=False)

    dataset = _read(logs, paths, mix_versions, say)
    for r in dataset.runs:
        for line in _notes(r):
            say(line)
    summary = summarize(dataset.runs)
    tests = pairwise(summary)
    _out_folder(out, make=True)  # once the logs are read: a refused analysis leaves no folder
    files = write_tables(dataset, summary, tests, out)
    if parquet:
        from pvfh_swarm.analysis.parquet import write_parquet

        files += write_parquet(dataset.runs, dataset.steps, out)
    if figures:
        from pvfh_swarm.analysis.plots import write_figures

        files += write_figures(dataset, summary, out)
    return Analysis(dataset, summary, tests, files)


def _notes(r: RunRow) -> list[str]:
    """The lines a run is worth (each naming its file): salvaged, a repeat, not trusted, failed."""
    notes = [f"truncated (salvaged, result {r.result_source}): {r.path}"] if r.truncated else []
    if r.duplicate_of is not None:
        notes.append(f"repeats {r.duplicate_of} (the same run record and seed: counted once): {r.path}")
    if r.record_error is not None:
        notes.append(f"result record not trusted ({r.record_error}): {r.path}")
    elif r.failed:
        notes.append(f"failed ({r.failure}): {r.path}")
    return notes


def write_tables(
    dataset: Dataset, summary: Sequence[SummaryRow], tests: Sequence[PairwiseRow], out: Path
) -> list[Path]:
    """Write the Markdown, CSV and JSON tables into `out` (created); return the files."""
    out.mkdir(parents=True, exist_ok=True)
    pair_md, runs_md, groups_md = markdown_pairwise(tests), markdown_runs(dataset.runs), markdown_groups(dataset.runs)
    texts = {
        "table.md": (
            "# Summary (steps over successful runs; std with ddof = 1; 95% percentile bootstrap CI; "
            "failed runs counted, not in the rates)\n\n"
            + markdown_table(summary)
            + "\n## Pairwise tests (two-sided Mann-Whitney U on steps; Fisher exact on successes)\n\n"
            + pair_md
            + ("\n## Groups of mixed runs (robots that reached the goal area)\n\n" + groups_md if groups_md else "")
            + "\n## Runs\n\n"
            + runs_md
            + _skipped_md(dataset)
        ),
        "table.csv": summary_csv(summary),
        "table.json": to_json(summary),
        "pairwise.md": pair_md,
        "pairwise.json": to_json(tests),
        "runs.md": runs_md,
        "runs.csv": runs_csv(dataset.runs),
        **({"groups.md": groups_md} if groups_md else {}),
    }
    files = []
    for name, text in texts.items():
        path = out / name
        path.write_text(text, encoding="utf-8")
        files.append(path)
    return files


def _skipped_md(dataset: Dataset) -> str:
    if not dataset.skipped:
        return ""
    return "\n## Skipped files\n\n" + "".join(f"- `{p}`: {why}\n" for p, why in dataset.skipped)


@app.command()
def main_command(
    paths: Annotated[list[Path], typer.Argument(help="MCAP files and folders of them (searched recursively).")],
    out: Annotated[Path, typer.Option(help="Folder for tables and figures.")] = Path("analysis-out"),
    figures: Annotated[bool, typer.Option(help="Draw the figures.")] = True,
    parquet: Annotated[
        bool, typer.Option("--parquet", help="Also write runs.parquet (one row per run) and steps.parquet.")
    ] = False,
    mix_versions: Annotated[
        bool,
        typer.Option(
            "--mix-versions",
            help="Group runs of different pvfh-swarm or protocol versions, or of edited scenario files, together.",
        ),
    ] = False,
    log_level: commands.LogLevelOption = "warning",
    version: commands.VersionOption = False,
) -> None:
    """Summarise run logs: the paper's Table I numbers, pairwise tests and figures."""
    console = Console(stderr=True, soft_wrap=True)
    try:
        logs.configure("analyze", commands.check_log_level(log_level))
        result = analyze(paths, out, figures=figures, parquet=parquet, console=console, mix_versions=mix_versions)
    except (UsageError, ValueError) as exc:
        console.print(f"error: {exc}", markup=False, highlight=False)
        raise typer.Exit(2) from None
    print(markdown_table(result.summary), end="")
    groups_md = markdown_groups(result.dataset.runs)
    if groups_md:
        print("\n" + groups_md, end="")
    failed = sum(r.failed for r in result.dataset.runs)
    repeats = sum(r.duplicate_of is not None for r in result.dataset.runs)
    console.print(
        f"{len(result.dataset.runs)} runs ({failed} failed"
        + (f", {repeats} repeats of another run counted once" if repeats else "")
        + f"), {len(result.dataset.skipped)} skipped; "
        f"{len(result.files)} files written to {out}",
        markup=False,
        highlight=False,
    )


def main() -> None:
    """Console-script entry point."""
    commands.run(app, "pvfh-analyze")


if __name__ == "__main__":
    main()
