"""REPORT.md of a sweep: how it ran, success and steps against each grid key, the phase map, every group.

Every number is computed here from the run rows (`experiments.tables`); the
phase map and the reference tests come from `experiments.phase`. Nothing in the
sections after the first depends on how or how fast the runs were made, so two
runs of the same spec write the same sections.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from pvfh_swarm.analysis.export import markdown_table
from pvfh_swarm.analysis.summary import SummaryRow
from pvfh_swarm.analysis.tables import RunRow
from pvfh_swarm.experiments.phase import phase_map, plot_phase_map, rates_md, reference_tests, verdict_md
from pvfh_swarm.experiments.spec import SweepSpec
from pvfh_swarm.experiments.tables import (
    SweepRun,
    fmt_interval,
    fmt_rate,
    fmt_value,
    group,
    policy_order,
    scenario_labels,
    value_order,
)


@dataclass(frozen=True, slots=True)
class ReportRun:
    """How this invocation ran (the report's first paragraph).

    Attributes:
        runs: Seeds per cell.
        transport: In-process or distributed.
        shard: "K/M".
        executor: Where the jobs ran.
        ran: Jobs run now.
        skipped: Jobs whose log was already complete.
        failed: Jobs that failed.
        seconds: Wall time of the runs made now.
        stale: Logs of the spec's jobs left out: not of their job as the spec is now.
    """

    runs: int
    transport: str
    shard: str
    executor: str
    ran: int
    skipped: int
    failed: int
    seconds: float
    stale: int = 0


def file_stem(key: str) -> str:
    """A grid key as part of a file name: ``obstacles.0.depth_m`` -> ``obstacles_0_depth_m``."""
    return re.sub(r"[^A-Za-z0-9]+", "_", key).strip("_")


def key_section(runs: Sequence[SweepRun], key: str, out: Path, figures: bool) -> tuple[list[str], list[Path]]:
    """Success rate and steps against `key`, pooled over the other grid keys: a table and a figure."""
    cells = group(runs, lambda r: None if r.values.get(key) is None else (r.scenario, r.policy, r.values[key]))
    values = sorted({k[2] for k in cells}, key=value_order)
    lines = [
        f"### `{key}`",
        "",
        f"| scenario | policy | {key} | runs | failed | success rate | 95% CI (Wilson) | steps mean "
        "| 95% CI (bootstrap) |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    panels: dict[str, dict[str, dict[object, tuple[object, object, object]]]] = {}
    for scen, policy in sorted({(k[0], k[1]) for k in cells}, key=policy_order):
        for v in values:
            cell = cells.get((scen, policy, v))
            if cell is None:
                continue
            rate_ci, steps_ci = cell.rate_ci(), cell.steps_ci((scen, policy, key, repr(v)))
            panels.setdefault(scen, {}).setdefault(policy, {})[v] = (cell, rate_ci, steps_ci)
            mean = cell.steps_mean()
            lines.append(
                f"| {scen} | {policy} | {fmt_value(v)} | {cell.finished + cell.failed} | {cell.failed} | "
                f"{fmt_rate(cell)} | {fmt_interval(rate_ci, 100)} | {'-' if mean is None else f'{mean:.1f}'} | "
                f"{fmt_interval(steps_ci, digits=1)} |"
            )
    files: list[Path] = []
    if figures and panels:
        from pvfh_swarm.experiments.plots import key_lines

        files = key_lines(key, panels, values, out / f"fig_sweep_{file_stem(key)}")  # type: ignore[arg-type]
        lines += ["", f"![fig_sweep_{file_stem(key)}](fig_sweep_{file_stem(key)}.png)"]
    return [*lines, ""], files


def phase_section(spec: SweepSpec, runs: Sequence[SweepRun], out: Path, figures: bool) -> tuple[list[str], list[Path]]:
    """The phase map over the spec's two keys and, with a reference policy, where it beats every other."""
    if spec.report.phase_map is None:
        return [], []
    x_key, y_key = spec.report.phase_map
    pm = phase_map(runs, x_key, y_key)
    reference = spec.report.reference
    tests = reference_tests(pm, reference) if reference else []
    lines = [f"## Phase map: success rate over `{y_key}` x `{x_key}`", ""]
    files: list[Path] = []
    if figures:
        files = plot_phase_map(pm, tests, out / "fig_phase_map")
        lines += ["![fig_phase_map](fig_phase_map.png)", ""]
    lines += ["Success rate (successes / finished runs) of every policy setting at every point:", "", rates_md(pm)]
    if reference:
        lines += [f"## Where {reference} beats every other policy", "", verdict_md(pm, tests, reference)]
    return lines, files


def study_sections(
    spec: SweepSpec, runs: Sequence[SweepRun], out: Path, figures: bool = True
) -> tuple[list[str], list[Path]]:
    """The report's body, from the runs alone: the phase map and its tests, then each grid key.

    The same runs give the same text (docs/RESULTS.md's trap study is this text for
    experiments/trap.toml, and a test rebuilds it from the committed runs.parquet).
    """
    lines, files = phase_section(spec, runs, out, figures)
    if spec.keys:
        lines += ["## Success and steps against each grid key", ""]
    for key in spec.keys:
        section, drawn = key_section(runs, key, out, figures)
        lines += section
        files += drawn
    return lines, files


def runs_from_parquet(path: Path, keys: Sequence[str]) -> list[SweepRun]:
    """The `SweepRun`s of a sweep's ``runs.parquet`` (grid points from its overrides column)."""
    import pyarrow.parquet as pq

    rows = sorted(pq.read_table(path).to_pylist(), key=lambda r: r["run"])
    labels = scenario_labels([(r["scenario"], r["robots"], r["max_steps"]) for r in rows])
    return [
        SweepRun(
            scenario=label,
            policy=r["policy"],
            point=dict(item.split("=", 1) for item in r["overrides"]),
            values={k: r[k] for k in keys},
            success=r["success"],
            failed=r["failed"],
            steps=r["steps"],
        )
        for r, label in zip(rows, labels, strict=True)
        if r.get("duplicate_of") is None  # (a runs.parquet of before the column has none)
    ]


def header(spec: SweepSpec, run: ReportRun, n_logs: int, failed_runs: int) -> list[str]:
    """The title and how the runs were made."""
    parts = ", ".join(dict.fromkeys(p.name for p in spec.parts))
    return [
        f"# Sweep `{spec.name}`",
        "",
        *([spec.description, ""] if spec.description else []),
        f"Spec `{spec.source}` (parts: {parts}); grid keys: {', '.join(f'`{k}`' for k in spec.keys) or 'none'}. "
        f"{n_logs} run logs analysed ({failed_runs} failed runs, left out of the rates); seeds 1..{run.runs} per cell. "
        f"This invocation (shard {run.shard}, {run.transport}, {run.executor}) ran {run.ran} jobs in "
        f"{run.seconds:.0f} s, skipped {run.skipped} already complete, {run.failed} failed."
        + (f" **{run.stale} stale logs left out** (of an older spec or version: rerun them)." if run.stale else ""),
        "",
        "Rates are over finished runs, steps over successful runs; runs of the other grid keys are pooled "
        "in the per-key tables. Per-run rows: `runs.parquet` (one column per grid key), `steps.parquet`.",
        "",
    ]


def write_sweep_report(
    spec: SweepSpec,
    runs: Sequence[SweepRun],
    summary: Sequence[SummaryRow],
    out: Path,
    run: ReportRun,
    figures: bool = True,
) -> tuple[Path, list[Path]]:
    """Write ``out/REPORT.md`` (and its figures) for a sweep.

    Args:
        spec: The spec.
        runs: Every run of the spec found in the logs.
        summary: The summary table grouped by (scenario, policy, grid point).
        out: The folder.
        run: How this invocation ran.
        figures: Draw the figures.

    Returns:
        The report's path and the figures written.
    """
    lines = header(spec, run, len(runs), sum(r.failed for r in runs))
    study, files = study_sections(spec, runs, out, figures)
    lines += [*study, "## Every group (scenario, policy, grid point)", "", markdown_table(summary)]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path, files


def sweep_runs(
    rows: Sequence[RunRow], points: Sequence[Mapping[str, str]], values: Mapping[str, Sequence[object]]
) -> list[SweepRun]:
    """`SweepRun`s from run rows, each row's grid point and the grid columns (one value per row).

    A row that repeats another log (`RunRow.duplicate_of`) is left out, as in the
    summary; the scenario is named with its size and cap where they differ (`scenario_labels`).
    """
    labels = scenario_labels([(r.scenario, r.robots, r.max_steps) for r in rows])
    return [
        SweepRun(labels[i], r.policy, point, {k: col[i] for k, col in values.items()}, r.success, r.failed, r.steps)
        for i, (r, point) in enumerate(zip(rows, points, strict=True))
        if r.duplicate_of is None
    ]
