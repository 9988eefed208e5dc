"""`pvfh-analyze PATH... [--out DIR]`: run logs to tables, tests and figures.

Thin: find the logs, call `analyze`, print the Markdown table. Every MCAP file
under the paths is read (truncated ones salvaged and flagged); a corrupt file
inside a folder is reported and skipped. A path that does not exist, a folder
without any MCAP file, or a named file that is not an MCAP log is a usage
error (exit code 2), as is ending up with no readable log at all.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from pvfh_swarm.analysis.logread import MAGIC, iter_logs
from pvfh_swarm.analysis.table import (
    Dataset,
    PairwiseRow,
    SummaryRow,
    load_dataset,
    markdown_pairwise,
    markdown_runs,
    markdown_table,
    pairwise,
    runs_csv,
    summarize,
    summary_csv,
    to_json,
)

app = typer.Typer(add_completion=False, help=__doc__)


class UsageError(ValueError):
    """The paths given cannot be analysed; the message names the path."""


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
        UsageError: A path does not exist, a folder holds no ``*.mcap`` file, or a
            named file does not start with the MCAP magic.
    """
    if not paths:
        raise UsageError("no paths given")
    found: list[Path] = []
    for p in paths:
        if not p.exists():
            raise UsageError(f"{p}: no such file or folder")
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


def analyze(paths: Sequence[Path], out: Path, figures: bool = True, console: Console | None = None) -> Analysis:
    """Read the logs under `paths`, write tables, tests and figures into `out`.

    Writes ``table.md`` (summary, pairwise tests, per-run table), ``table.csv``,
    ``table.json``, ``pairwise.md``, ``pairwise.json``, ``runs.md``, ``runs.csv`` and
    the figures (``fig_*.png`` / ``.svg``).

    Args:
        paths: Files and folders of logs (several folders are merged).
        out: Output folder (created).
        figures: Whether to draw the figures.
        console: Where progress and skipped files are reported (stderr by default).

    Returns:
        The analysis.

    Raises:
        UsageError: See `find_logs`; also when no log could be read.
    """
    console = console or Console(stderr=True, soft_wrap=True)
    logs = find_logs(paths)

    def skipped(path: str, reason: str) -> None:
        console.print(f"skipped {path}: {reason}", markup=False, highlight=False)

    dataset = load_dataset(logs, on_skip=skipped)
    if not dataset.runs:
        raise UsageError("no readable run log among: " + ", ".join(str(p) for p in paths))
    truncated = [r for r in dataset.runs if r.truncated]
    for r in truncated:
        console.print(f"truncated (salvaged, result {r.result_source}): {r.path}", markup=False, highlight=False)
    summary = summarize(dataset.runs)
    tests = pairwise(summary)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []

    def write(name: str, text: str) -> None:
        path = out / name
        path.write_text(text, encoding="utf-8")
        files.append(path)

    table_md = markdown_table(summary)
    pair_md = markdown_pairwise(tests)
    runs_md = markdown_runs(dataset.runs)
    write(
        "table.md",
        "# Summary (steps over successful runs; std with ddof = 1; 95% percentile bootstrap CI)\n\n"
        + table_md
        + "\n## Pairwise tests (two-sided Mann-Whitney U on steps; Fisher exact on successes)\n\n"
        + pair_md
        + "\n## Runs\n\n"
        + runs_md
        + _skipped_md(dataset),
    )
    write("table.csv", summary_csv(summary))
    write("table.json", to_json(summary))
    write("pairwise.md", pair_md)
    write("pairwise.json", to_json(tests))
    write("runs.md", runs_md)
    write("runs.csv", runs_csv(dataset.runs))
    if figures:
        from pvfh_swarm.analysis.plots import write_figures

        files += write_figures(dataset, summary, out)
    return Analysis(dataset, summary, tests, files)


def _skipped_md(dataset: Dataset) -> str:
    if not dataset.skipped:
        return ""
    return "\n## Skipped files\n\n" + "".join(f"- `{p}`: {why}\n" for p, why in dataset.skipped)


@app.command()
def main_command(
    paths: Annotated[list[Path], typer.Argument(help="MCAP files and folders of them (searched recursively).")],
    out: Annotated[Path, typer.Option(help="Folder for tables and figures.")] = Path("analysis-out"),
    figures: Annotated[bool, typer.Option(help="Draw the figures.")] = True,
) -> None:
    """Summarise run logs: the paper's Table I numbers, pairwise tests and figures."""
    console = Console(stderr=True, soft_wrap=True)
    try:
        result = analyze(paths, out, figures=figures, console=console)
    except UsageError as exc:
        console.print(f"error: {exc}", markup=False, highlight=False)
        raise typer.Exit(2) from None
    print(markdown_table(result.summary), end="")
    console.print(
        f"{len(result.dataset.runs)} runs, {len(result.dataset.skipped)} skipped; "
        f"{len(result.files)} files written to {out}",
        markup=False,
        highlight=False,
    )


def main() -> None:
    """Console-script entry point."""
    app(prog_name="pvfh-analyze")


if __name__ == "__main__":
    main()
