"""The figures' tables, derived from the long table: coverage curves and coverage-frequency maps.

Plain numpy, no plotting: `analysis.plots` draws these and never opens a log.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pvfh_swarm.analysis.tables import BoolArray, FloatArray, IntArray, LongTable
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.world.coverage import CoverageGrid


@dataclass(frozen=True)
class CoverageCurves:
    """Coverage ratio against step for each run of a group (forward-filled past a run's end).

    Attributes:
        steps: (S,) steps 0..S-1.
        ratio: (runs, S) coverage ratio; a run that stopped early keeps its last value.
    """

    steps: IntArray
    ratio: FloatArray


def coverage_curves(table: LongTable, runs: Sequence[int]) -> CoverageCurves:
    """Per-run coverage curves from the long table's per-step coverage.

    Args:
        table: The long table.
        runs: The run indices of the group.

    Returns:
        The curves, one row per run in `runs` order.
    """
    per_run: list[FloatArray] = []
    for r in runs:
        t = table.of_run(r)
        if len(t) == 0:
            per_run.append(np.zeros(1))
            continue
        top = int(t.step.max())
        curve = np.full(top + 1, np.nan)
        curve[t.step] = t.coverage
        # Forward-fill gaps (missing ticks), start from 0.
        valid = ~np.isnan(curve)
        idx = np.where(valid, np.arange(curve.size), 0)
        np.maximum.accumulate(idx, out=idx)
        filled = np.where(valid[idx], curve[idx], 0.0)
        per_run.append(filled)
    length = max((c.size for c in per_run), default=1)
    ratio = np.zeros((len(per_run), length))
    for i, c in enumerate(per_run):
        ratio[i, : c.size] = c
        ratio[i, c.size :] = c[-1]
    return CoverageCurves(np.arange(length, dtype=np.int64), ratio)


@dataclass(frozen=True)
class CoverageMap:
    """How often each cell was covered over a group's runs.

    Attributes:
        frequency: (ny, nx) fraction of the runs whose paths covered the cell (NaN on blocked cells).
        cell_m: Cell side.
        width_m: Field width.
        height_m: Field height.
    """

    frequency: FloatArray
    cell_m: float
    width_m: float
    height_m: float


def coverage_map(table: LongTable, runs: Sequence[int], scenario: Scenario) -> CoverageMap:
    """Path-segment coverage (docs/MODEL.md) per run, averaged over the runs.

    Args:
        table: The long table.
        runs: The run indices of the group.
        scenario: Their scenario (field, coverage grid and obstacles).

    Returns:
        The coverage frequency map.
    """
    total: FloatArray | None = None
    free: BoolArray | None = None
    cell_m = scenario.coverage.cell_m
    for r in runs:
        grid = CoverageGrid(scenario.field, scenario.coverage, scenario.obstacles)
        t = table.of_run(r)
        for robot in np.unique(t.robot):
            sel = t.robot == robot
            x, y = t.x_m[sel], t.y_m[sel]
            # The start point, then every step's straight segment.
            grid.mark_segments(x[:1], y[:1], x[:1], y[:1])
            if x.size > 1:
                grid.mark_segments(x[:-1], y[:-1], x[1:], y[1:])
        cov = grid.covered.astype(np.float64)
        total = cov if total is None else total + cov
        free = grid.free
        cell_m = grid.cell_m
    if total is None or free is None:
        grid = CoverageGrid(scenario.field, scenario.coverage, scenario.obstacles)
        total, free = np.zeros(grid.free.shape), grid.free
    freq = total / max(len(runs), 1)
    freq = np.where(free, freq, np.nan)
    return CoverageMap(freq, cell_m, scenario.field.width_m, scenario.field.height_m)
