"""Figures from the analysis tables (never from MCAP files): PNG and SVG, Agg backend.

* `plot_trajectories`: one run per policy over the obstacle map (the paper's Fig. 4).
* `plot_coverage_maps`: per policy, how often each cell was covered (Fig. 5).
* `plot_coverage_curves`: coverage ratio against step, median and min-max band over runs.
* `plot_steps`: the distribution of steps per policy (box plot with every run as a dot).

`write_figures` draws all of them for a `Dataset` and its summary. Figures are built on
`matplotlib.figure.Figure` directly, so no pyplot state is created or shared.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle as CirclePatch
from matplotlib.patches import Polygon as PolygonPatch
from matplotlib.patches import Rectangle

from pvfh_swarm.analysis.coverage import CoverageCurves, CoverageMap, coverage_curves, coverage_map
from pvfh_swarm.analysis.summary import SummaryRow
from pvfh_swarm.analysis.tables import Dataset, LongTable
from pvfh_swarm.config.scenario import Circle, Scenario

FORMATS = ("png", "svg")
"""Every figure is written in each of these formats."""
DPI = 120


def _save(fig: Figure, stem: Path) -> list[Path]:
    stem.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for ext in FORMATS:
        path = stem.with_name(f"{stem.name}.{ext}")
        fig.savefig(path, dpi=DPI, bbox_inches="tight")
        out.append(path)
    return out


def _grid(n: int, size: float = 4.0) -> tuple[Figure, list[Axes]]:
    cols = min(n, 4)
    rows = (n + cols - 1) // cols
    fig = Figure(figsize=(size * cols, size * rows), layout="constrained")
    axes = [fig.add_subplot(rows, cols, i + 1) for i in range(n)]
    return fig, axes


def draw_map(ax: Axes, scenario: Scenario) -> None:
    """Field, obstacles, goal area and start positions of `scenario` on `ax`."""
    w, h = scenario.field.width_m, scenario.field.height_m
    ax.add_patch(Rectangle((0.0, 0.0), w, h, fill=False, edgecolor="black", linewidth=1.5))
    for ob in scenario.obstacles:
        patch: Any
        if isinstance(ob, Circle):
            patch = CirclePatch((ob.x_m, ob.y_m), ob.radius_m, facecolor="0.45", edgecolor="black")
        else:
            patch = PolygonPatch(np.asarray(ob.points), closed=True, facecolor="0.45", edgecolor="black")
        ax.add_patch(patch)
    g = scenario.goal
    if scenario.measure == "goal":
        goal: Any
        if g.kind == "circle":
            goal = CirclePatch((g.x_m, g.y_m), g.radius_m, fill=False, linestyle="--", edgecolor="green")
        else:
            goal = Rectangle(
                (g.x_min_m, g.y_min_m),
                g.x_max_m - g.x_min_m,
                g.y_max_m - g.y_min_m,
                fill=False,
                linestyle="--",
                edgecolor="green",
            )
        ax.add_patch(goal)
    starts = np.asarray(scenario.start.place(scenario.robots))
    ax.plot(starts[:, 0], starts[:, 1], "k^", markersize=5, label="start")
    ax.set_xlim(-0.3, w + 0.3)
    ax.set_ylim(-0.3, h + 0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def draw_paths(ax: Axes, paths: Sequence[tuple[Any, Any]], contact_x_m: Any, contact_y_m: Any) -> None:
    """Robot paths (x and y arrays, one pair per robot), each ending in a dot, and contacts as red crosses.

    The trajectory figure's marks; `pvfh_swarm.env` renders its frames with the same call.
    """
    for xs, ys in paths:
        ax.plot(xs, ys, "-", linewidth=0.8, alpha=0.85)
        ax.plot(xs[-1:], ys[-1:], "o", markersize=3, color="black")
    if len(contact_x_m):
        ax.plot(contact_x_m, contact_y_m, "rx", markersize=3, label="contact")


def plot_trajectories(
    table: LongTable, runs: Mapping[str, int], scenario: Scenario, stem: Path, title: str = ""
) -> list[Path]:
    """One panel per label: that run's robot paths over the obstacle map (Fig. 4).

    Args:
        table: The long table.
        runs: Panel label (e.g. the policy) to run index.
        scenario: The map to draw under the paths.
        stem: Output path without suffix.
        title: Figure title.

    Returns:
        The files written.
    """
    fig, axes = _grid(max(len(runs), 1))
    for ax, (label, run) in zip(axes, runs.items(), strict=False):
        draw_map(ax, scenario)
        t = table.of_run(run)
        paths = [(t.x_m[t.robot == robot], t.y_m[t.robot == robot]) for robot in np.unique(t.robot)]
        draw_paths(ax, paths, t.contact_x_m[t.contact], t.contact_y_m[t.contact])
        ax.set_title(label)
    if title:
        fig.suptitle(title)
    return _save(fig, stem)


def plot_coverage_maps(maps: Mapping[str, CoverageMap], scenario: Scenario, stem: Path, title: str = "") -> list[Path]:
    """One heat map per label: the fraction of runs that covered each cell (Fig. 5).

    Args:
        maps: Panel label to coverage map.
        scenario: The map whose obstacles are outlined.
        stem: Output path without suffix.
        title: Figure title.

    Returns:
        The files written.
    """
    fig, axes = _grid(max(len(maps), 1))
    image: Any = None
    for ax, (label, m) in zip(axes, maps.items(), strict=False):
        image = ax.imshow(
            m.frequency,
            origin="lower",
            extent=(0.0, m.frequency.shape[1] * m.cell_m, 0.0, m.frequency.shape[0] * m.cell_m),
            vmin=0.0,
            vmax=1.0,
            cmap="viridis",
            interpolation="nearest",
        )
        draw_map(ax, scenario)
        ax.set_title(f"{label} (mean covered {np.nanmean(m.frequency):.2f})")
    if image is not None:
        fig.colorbar(image, ax=axes, shrink=0.8, label="fraction of runs covering the cell")
    if title:
        fig.suptitle(title)
    return _save(fig, stem)


def plot_coverage_curves(
    curves: Mapping[str, CoverageCurves], stem: Path, target_ratio: float | None = None, title: str = ""
) -> list[Path]:
    """Coverage ratio against step: median line and min-max band over runs, per label.

    Args:
        curves: Line label to the group's curves.
        stem: Output path without suffix.
        target_ratio: Drawn as a horizontal line if given.
        title: Axes title.

    Returns:
        The files written.
    """
    fig = Figure(figsize=(7.0, 4.5), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    for label, c in curves.items():
        if c.ratio.size == 0:
            continue
        med = np.median(c.ratio, axis=0)
        (line,) = ax.plot(c.steps, med, label=f"{label} (n={c.ratio.shape[0]})")
        ax.fill_between(c.steps, c.ratio.min(axis=0), c.ratio.max(axis=0), color=line.get_color(), alpha=0.2)
    if target_ratio is not None:
        ax.axhline(target_ratio, color="black", linestyle=":", linewidth=1.0, label=f"target {target_ratio:g}")
    ax.set_xlabel("step")
    ax.set_ylabel("coverage ratio")
    ax.set_ylim(0.0, 1.0)
    ax.legend(loc="lower right", fontsize="small")
    ax.set_title(title or "coverage ratio (median, min-max band; a run that stopped keeps its last value)")
    return _save(fig, stem)


def plot_steps(summary: Sequence[SummaryRow], stem: Path, title: str = "") -> list[Path]:
    """Steps of the successful runs per policy: a box plot and every run as a dot, one panel per scenario.

    Args:
        summary: Summary rows (their `steps`).
        stem: Output path without suffix.
        title: Figure title.

    Returns:
        The files written.
    """
    scenarios = list(dict.fromkeys(s.scenario for s in summary))
    fig, axes = _grid(max(len(scenarios), 1), size=4.5)
    rng = np.random.default_rng(0)  # jitter of the dots only
    for ax, scen in zip(axes, scenarios, strict=False):
        rows = [s for s in summary if s.scenario == scen]
        labels = [f"{s.policy}\n{s.variant}" if s.variant else s.policy for s in rows]
        data = [np.asarray(s.steps, dtype=np.float64) for s in rows]
        positions = np.arange(1, len(rows) + 1)
        filled = [(p, d) for p, d in zip(positions, data, strict=True) if d.size]
        if filled:
            ax.boxplot([d for _, d in filled], positions=[p for p, _ in filled], widths=0.5, showfliers=False)
        for p, d in zip(positions, data, strict=True):
            ax.plot(p + rng.uniform(-0.12, 0.12, d.size), d, "o", alpha=0.6, markersize=4)
        ax.set_xticks(positions, labels, rotation=30, ha="right", fontsize="small")
        ax.set_xlim(0.4, len(rows) + 0.6)
        for p, s in zip(positions, rows, strict=True):
            ax.annotate(
                f"{s.successes}/{s.finished}", (p, 1.0), xycoords=("data", "axes fraction"), ha="center", va="bottom"
            )
        ax.set_ylabel("steps (successful runs)")
        ax.set_title(scen, pad=16)
    if title:
        fig.suptitle(title)
    return _save(fig, stem)


def figure_runs(dataset: Dataset) -> tuple[dict[str, str], dict[str, dict[str, list[int]]]]:
    """The runs the maps and curves draw: per scenario, the variant chosen and, by policy, its runs by seed.

    The variant is the base ("") or, where a scenario has none (e.g. a capped test sweep), its
    most common one; a run is drawn if it is a sample of the summary (`RunRow.counted`: not
    failed, not a repeat of a log already drawn) and its scenario could be rebuilt.
    """
    variants: dict[str, Counter[str]] = {}
    for r in dataset.runs:
        if r.counted:
            variants.setdefault(r.scenario, Counter())[r.variant] += 1
    chosen = {scen: "" if "" in c else c.most_common(1)[0][0] for scen, c in variants.items()}
    by_scenario: dict[str, dict[str, list[int]]] = {}
    for r in sorted(dataset.runs, key=lambda r: (r.seed, r.run_id)):
        if r.counted and r.variant == chosen[r.scenario] and r.run in dataset.scenarios:
            by_scenario.setdefault(r.scenario, {}).setdefault(r.policy, []).append(r.run)
    return chosen, by_scenario


def write_figures(dataset: Dataset, summary: Sequence[SummaryRow], out: Path) -> list[Path]:
    """Every figure for `dataset`, into `out`; per scenario only its base runs (variant "") go into the maps.

    Per scenario: trajectories (the lowest-seed run of each policy), coverage maps and
    coverage curves, of the runs `figure_runs` chooses (each sample once); over all
    scenarios: the steps distribution of the summary (variants included).

    Args:
        dataset: The runs and the long table.
        summary: The summary of `dataset.runs`.
        out: Output folder.

    Returns:
        The files written.
    """
    written: list[Path] = []
    chosen, by_scenario = figure_runs(dataset)
    order = {s.key: i for i, s in enumerate(summary)}
    for scen, policies in sorted(by_scenario.items()):
        ranked = sorted(policies.items(), key=lambda kv: order.get((scen, kv[0], chosen[scen]), 99))
        first = ranked[0][1][0]
        scenario = dataset.scenarios[first]
        written += plot_trajectories(
            dataset.steps,
            {f"{p} (seed {dataset.runs[runs[0]].seed})": runs[0] for p, runs in ranked},
            scenario,
            out / f"fig_trajectories_{scen}",
            title=f"{scen}: one run per policy",
        )
        maps = {p: coverage_map(dataset.steps, runs, dataset.scenarios[runs[0]]) for p, runs in ranked}
        written += plot_coverage_maps(maps, scenario, out / f"fig_coverage_map_{scen}", title=f"{scen}: covered cells")
        curves = {p: coverage_curves(dataset.steps, runs) for p, runs in ranked}
        target = scenario.coverage.target_ratio if scenario.measure == "coverage" else None
        written += plot_coverage_curves(curves, out / f"fig_coverage_{scen}", target, title=f"{scen}: coverage ratio")
    if summary:
        written += plot_steps(summary, out / "fig_steps", title="steps to the measure, successful runs")
    return written
