"""A sweep's runs as plain rows, pooled into cells: the tables REPORT.md and its figures are drawn from.

A `SweepRun` is one finished-or-failed run with its grid point (the job's overrides)
and the value each grid key has in its scenario. `pool` gathers runs into
`Cell`s (successes over finished runs, steps of the successful ones); the
confidence intervals come from `scipy.stats`: a Wilson score interval for a
success rate (`binomtest(...).proportion_ci(method="wilson")`) and the
seeded percentile bootstrap of `analysis.stats` for mean steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pvfh_swarm.analysis.stats import bootstrap_ci, group_rng
from pvfh_swarm.analysis.summary import POLICY_ORDER, SCENARIO_ORDER

LEVEL = 0.95
"""Confidence level of every interval."""


@dataclass(frozen=True, slots=True)
class SweepRun:
    """One run of a sweep.

    Attributes:
        scenario: Scenario name.
        policy: Policy name.
        point: The job's grid point, key -> value as written in its override.
        values: Each grid key's value in the run's scenario (None if unset).
        success: The run met its measure.
        failed: The world did not finish the run (left out of rates).
        steps: Steps to the measure (successful runs).
    """

    scenario: str
    policy: str
    point: Mapping[str, str]
    values: Mapping[str, Any]
    success: bool
    failed: bool
    steps: int | None


@dataclass(frozen=True, slots=True)
class Cell:
    """Runs pooled together.

    Attributes:
        successes: Finished runs that met the measure.
        finished: Runs the world finished.
        failed: Runs it did not.
        steps: Steps of the successful runs.
    """

    successes: int
    finished: int
    failed: int
    steps: tuple[int, ...]

    @property
    def rate(self) -> float | None:
        """Success rate over finished runs (None without one)."""
        return self.successes / self.finished if self.finished else None

    def rate_ci(self) -> tuple[float, float] | None:
        """Wilson score interval of the success rate (`scipy.stats.binomtest`)."""
        if not self.finished:
            return None
        from scipy import stats

        ci = stats.binomtest(self.successes, self.finished).proportion_ci(confidence_level=LEVEL, method="wilson")
        return float(ci.low), float(ci.high)

    def steps_mean(self) -> float | None:
        """Mean steps of the successful runs."""
        return sum(self.steps) / len(self.steps) if self.steps else None

    def steps_ci(self, key: Sequence[str]) -> tuple[float, float] | None:
        """Percentile-bootstrap CI of the mean steps, seeded from `key` (`analysis.stats.bootstrap_ci`)."""
        return bootstrap_ci(self.steps, group_rng(key)) if self.steps else None


def pool(runs: Sequence[SweepRun]) -> Cell:
    """The cell of `runs`."""
    done = [r for r in runs if not r.failed]
    steps = tuple(r.steps for r in done if r.success and r.steps is not None)
    return Cell(len(steps), len(done), len(runs) - len(done), steps)


def group(runs: Sequence[SweepRun], by: Callable[[SweepRun], Hashable]) -> dict[Any, Cell]:
    """Runs pooled by `by` (a key per run; None drops the run)."""
    buckets: dict[Any, list[SweepRun]] = {}
    for r in runs:
        k = by(r)
        if k is not None:
            buckets.setdefault(k, []).append(r)
    return {k: pool(v) for k, v in buckets.items()}


def value_order(value: Any) -> tuple[int, float, str]:
    """Sort key of grid values: numbers by value, then everything else by text."""
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        return (0, float(value), "")
    return (1, 0.0, str(value))


def policy_order(scenario_policy: tuple[str, str]) -> tuple[int, str, int, str]:
    """The paper's order of scenarios (a label of `scenario_labels` by its scenario) and policies."""
    scen, pol = scenario_policy
    return (SCENARIO_ORDER.get(scen.split(" (", 1)[0], 9), scen, POLICY_ORDER.get(pol, 9), pol)


def scenario_labels(runs: Sequence[tuple[str, int, int]]) -> list[str]:
    """Each run's scenario as the tables name it, from (scenario, robots, step cap) per run.

    Runs of one scenario at two robot counts or two caps are not one cell: where
    a scenario's runs differ in them, its label says the run's (``sim1 (40 steps)``,
    ``sim2 (3 robots, 30 steps)``), so no table, map or test pools them.
    """
    seen: dict[str, set[tuple[int, int]]] = {}
    for scen, robots, cap in runs:
        seen.setdefault(scen, set()).add((robots, cap))
    labels = []
    for scen, robots, cap in runs:
        sizes = seen[scen]
        parts = [f"{robots} robot{'s' * (robots != 1)}"] if len({n for n, _ in sizes}) > 1 else []
        parts += [f"{cap} step{'s' * (cap != 1)}"] if len({c for _, c in sizes}) > 1 else []
        labels.append(f"{scen} ({', '.join(parts)})" if parts else scen)
    return labels


def series_name(policy: str, point: Mapping[str, str], leave_out: Sequence[str]) -> str:
    """ "policy" or "policy[key=value, ...]" over the point's keys not in `leave_out`."""
    rest = [f"{k.removeprefix(policy + '.')}={v}" for k, v in point.items() if k not in leave_out]
    return f"{policy}[{', '.join(rest)}]" if rest else policy


def fmt_value(value: Any) -> str:
    """A grid value for a table: a number short (:g) unless that would name two values alike, None as "-"."""
    if value is None:
        return "-"
    if isinstance(value, float):
        short = f"{value:g}"
        return short if not math.isfinite(value) or float(short) == value else repr(value)
    return str(value)


def fmt_rate(cell: Cell) -> str:
    """ "40% (12/30)", or "-" without a finished run."""
    return "-" if cell.rate is None else f"{100 * cell.rate:.0f}% ({cell.successes}/{cell.finished})"


def fmt_interval(ci: tuple[float, float] | None, scale: float = 1.0, digits: int = 0) -> str:
    """ "[low, high]" or "-"."""
    return "-" if ci is None else f"[{scale * ci[0]:.{digits}f}, {scale * ci[1]:.{digits}f}]"
