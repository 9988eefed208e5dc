"""A sweep's figures, from its tables: success rate and steps against a grid key, and phase maps.

PNG and SVG on the Agg backend, built on `matplotlib.figure.Figure` (no pyplot state),
as `analysis.plots`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from pvfh_swarm.analysis.plots import DPI, FORMATS
from pvfh_swarm.experiments.tables import Cell, fmt_value

if TYPE_CHECKING:
    from pvfh_swarm.experiments.phase import PhaseMap, Point, Series


def save(fig: Figure, stem: Path) -> list[Path]:
    """Write `fig` as ``stem.png`` and ``stem.svg``."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for ext in FORMATS:
        path = stem.with_name(f"{stem.name}.{ext}")
        fig.savefig(path, dpi=DPI, bbox_inches="tight", metadata={"Date": None} if ext == "svg" else None)
        out.append(path)
    return out


Line = Mapping[Any, tuple[Cell, tuple[float, float] | None, tuple[float, float] | None]]
"""Per grid value: the cell, the CI of its success rate, the CI of its mean steps."""


def _column(values: Sequence[float | None], scale: float = 1.0) -> NDArray[np.float64]:
    return np.asarray([np.nan if v is None else scale * v for v in values], dtype=np.float64)


def _band(
    intervals: Sequence[tuple[float, float] | None], scale: float = 1.0
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    return (
        _column([None if ci is None else ci[0] for ci in intervals], scale),
        _column([None if ci is None else ci[1] for ci in intervals], scale),
    )


def key_lines(key: str, panels: Mapping[str, Mapping[str, Line]], values: Sequence[Any], stem: Path) -> list[Path]:
    """Success rate and mean steps against grid `key`: a row per scenario, a line per policy, CI bands.

    Args:
        key: The grid key (the x axis).
        panels: Per scenario, per policy, the line.
        values: The key's values in order (numbers on a numeric axis, anything else evenly spaced).
        stem: Output path without suffix.

    Returns:
        The files written.
    """
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    xpos = {v: (float(v) if numeric else float(i)) for i, v in enumerate(values)}
    fig = Figure(figsize=(10, 3.6 * max(len(panels), 1)), layout="constrained")
    axes = fig.subplots(max(len(panels), 1), 2, squeeze=False)
    for row, (scen, lines) in zip(axes, panels.items(), strict=False):
        for policy, line in lines.items():
            pts = [v for v in values if v in line]
            xs = np.asarray([xpos[v] for v in pts], dtype=np.float64)
            rate = _column([line[v][0].rate for v in pts], 100.0)
            (drawn,) = row[0].plot(xs, rate, "o-", label=policy)
            low, high = _band([line[v][1] for v in pts], 100.0)
            row[0].fill_between(xs, low, high, alpha=0.2, color=drawn.get_color())
            row[1].plot(xs, _column([line[v][0].steps_mean() for v in pts]), "o-", color=drawn.get_color())
            low, high = _band([line[v][2] for v in pts])
            row[1].fill_between(xs, low, high, alpha=0.2, color=drawn.get_color())
        row[0].set_ylabel(f"{scen}: success rate (%)")
        row[0].set_ylim(-3, 103)
        row[1].set_ylabel(f"{scen}: steps (successful runs)")
        for ax in row:
            ax.set_xlabel(key)
            if not numeric:
                ax.set_xticks([xpos[v] for v in values], [fmt_value(v) for v in values])
        row[0].legend(fontsize="small")
    fig.suptitle(f"success rate (Wilson 95% CI) and mean steps (bootstrap 95% CI) against {key}")
    return save(fig, stem)


def heat_maps(pm: PhaseMap, marks: set[tuple[Series, Point]], stem: Path) -> list[Path]:
    """One panel per series: success rate over (x, y), the rate written in each cell, `marks` starred."""
    series = pm.series
    cols = min(len(series), 5)
    rows = (len(series) + cols - 1) // cols
    fig = Figure(figsize=(4.2 * cols, 3.8 * rows), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    image = None
    for ax, s in zip(axes, series, strict=False):
        grid = np.full((len(pm.ys), len(pm.xs)), np.nan)
        for (x, y), cell in pm.cells[s].items():
            if cell.rate is not None:
                grid[pm.ys.index(y), pm.xs.index(x)] = cell.rate
        image = ax.imshow(100 * grid, origin="lower", vmin=0, vmax=100, cmap="viridis", aspect="auto")
        for (i, j), rate in np.ndenumerate(grid):
            if not np.isnan(rate):
                star = "*" if (s, (pm.xs[j], pm.ys[i])) in marks else ""
                ax.text(j, i, f"{100 * rate:.0f}{star}", ha="center", va="center", color="w" if rate < 0.6 else "k")
        ax.set_xticks(range(len(pm.xs)), [fmt_value(v) for v in pm.xs])
        ax.set_yticks(range(len(pm.ys)), [fmt_value(v) for v in pm.ys])
        ax.set_xlabel(pm.x_key)
        ax.set_ylabel(pm.y_key)
        ax.set_title(s.name if len({t.scenario for t in series}) == 1 else f"{s.scenario}: {s.name}", fontsize="small")
    for ax in axes[len(series) :]:
        ax.set_visible(False)
    if image is not None:
        fig.colorbar(image, ax=list(axes[: len(series)]), label="success rate (%)", shrink=0.8)
    fig.suptitle("success rate (%) per policy over the grid; * : beats every other policy (Holm-corrected)")
    return save(fig, stem)
