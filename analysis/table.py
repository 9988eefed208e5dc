"""Run logs as plain tables: MCAP -> long table -> summary table (STYLE principle 15).

Three tables, each built only from the one before it:

* `RunRow`, one per log: the run's parameters (metadata record
  `orchestrator.logformat.RUN_METADATA`), its result and how trustworthy that is
  (`result_source`: the `RESULT_METADATA` record, the world's `run_finished`
  event, or recomputed from the messages of a truncated log; `truncated`,
  `bad_payloads`).
* `LongTable`, indexed by (run, step, robot): where the world put each robot after
  each step (the world's `Feedback`, the authority on poses), the contact it sensed,
  and the coverage ratio of the step's `Tick`.
* `SummaryRow`, one per (scenario, policy, variant): the numbers of the paper's
  Table I (success rate, steps mean +- sample std over successful runs) plus a seeded
  bootstrap confidence interval; `PairwiseRow`, a Mann-Whitney U test of each policy
  against `pvfh` on the same scenario (and a Fisher exact test of the success counts).

A run's *variant* is its overrides (plus robot count or step cap when they differ
from the scenario file's), so ablation runs never mix with the base runs.

Plotting (`analysis.plots`) takes these tables and never opens a log.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pvfh_swarm.analysis.logread import Log, LogError, read_log
from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.loader import parse_scenario, with_robots
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.orchestrator.logformat import (
    RESULT_METADATA,
    RUN_METADATA,
    SCENARIO_ATTACHMENT,
    LogFormatError,
    RunMetadata,
    result_from_record,
)
from pvfh_swarm.protocol.codec import DecodeError, decode
from pvfh_swarm.protocol.messages import Event, Feedback, Tick
from pvfh_swarm.world.coverage import CoverageGrid
from pvfh_swarm.world.result import RunResult, result_from_json

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

REFERENCE_POLICY = "pvfh"
"""The policy every other one is tested against."""
FALLBACK_REFERENCE = "none"
"""The reference on a scenario without `REFERENCE_POLICY` runs (the paper's sec3: stress vs none)."""
BOOTSTRAP_SAMPLES = 10_000
"""Bootstrap resamples per confidence interval."""
BOOTSTRAP_SEED = 20240601
"""Base seed of the bootstrap; each group mixes in a hash of its key."""
EXACT_MW_MAX_N = 20
"""Mann-Whitney p-values are exact (no ties, both samples at most this big), else normal."""

SOURCE_METADATA = "metadata"
SOURCE_EVENT = "event"
SOURCE_RECOMPUTED = "recomputed"


class AnalysisError(ValueError):
    """A log that cannot be analysed at all (not an MCAP file, no run metadata)."""


# ---------------------------------------------------------------- the tables


@dataclass(frozen=True, slots=True)
class RunRow:
    """One run (one log): its parameters and its result.

    Attributes:
        run: Index of the run in its `Dataset` (the long table's `run` column).
        run_id: The run's id.
        path: The log file.
        scenario: Scenario name.
        policy: Policy name.
        variant: Overrides (and non-default robot count or step cap), "" for none.
        seed: Run seed.
        robots: Number of robots.
        max_steps: Step cap.
        measure: "goal" or "coverage".
        target_ratio: Coverage ratio that counts as done (coverage runs).
        transport: "inproc" or "zenoh".
        success: The measure was met within the cap.
        steps: The measure's step (goal: the last robot's; coverage: target reached), or None.
        robot_steps: Per robot, the step it first reached the goal area.
        final_coverage: Coverage ratio at the last step seen.
        steps_run: Steps run (the last step seen for a recomputed result).
        robots_lost: How many robots were lost.
        failed: Why the run failed to finish, or None.
        result_source: Where the result came from: "metadata", "event" or "recomputed".
        truncated: The log was cut short and salvaged.
        bad_payloads: Messages that did not decode (skipped).
        error: The reader's note on a truncated log, or None.
    """

    run: int
    run_id: str
    path: str
    scenario: str
    policy: str
    variant: str
    seed: int
    robots: int
    max_steps: int
    measure: str
    target_ratio: float
    transport: str
    success: bool
    steps: int | None
    robot_steps: Mapping[int, int]
    final_coverage: float
    steps_run: int
    robots_lost: int
    failed: str | None
    result_source: str
    truncated: bool
    bad_payloads: int
    error: str | None = None

    @property
    def key(self) -> tuple[str, str, str]:
        """The summary group: (scenario, policy, variant)."""
        return (self.scenario, self.policy, self.variant)

    @property
    def reached(self) -> str:
        """Robots that reached the goal, the paper's way: "5/7 (13, 15, 20, 34, 34)"."""
        got = sorted(self.robot_steps.values())
        inner = ", ".join(str(v) for v in got) or "-"
        return f"{len(got)}/{self.robots} ({inner})"


@dataclass(frozen=True)
class LongTable:
    """Per (run, step, robot): the robot's pose after the step, its contact, the step's coverage.

    Rows are sorted by (run, step, robot). Every column is a numpy array of one length.

    Attributes:
        run: Run index (`RunRow.run`).
        step: Step (0 = start pose).
        robot: Robot id.
        x_m: Position after the step, world frame.
        y_m: Position after the step, world frame.
        heading_rad: Heading of the executed move.
        executed: Whether the robot's command for the step was applied.
        contact: Whether the step met an obstacle or the wall.
        contact_x_m: Hit point (NaN without contact).
        contact_y_m: Hit point (NaN without contact).
        d_star_m: Distance stop point to hit point (NaN without contact).
        coverage: Coverage ratio after the step (the step's Tick; NaN if no tick was logged).
    """

    run: IntArray
    step: IntArray
    robot: IntArray
    x_m: FloatArray
    y_m: FloatArray
    heading_rad: FloatArray
    executed: BoolArray
    contact: BoolArray
    contact_x_m: FloatArray
    contact_y_m: FloatArray
    d_star_m: FloatArray
    coverage: FloatArray

    def __len__(self) -> int:
        return int(self.run.shape[0])

    def columns(self) -> dict[str, NDArray[Any]]:
        """Column name to array."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def where(self, mask: BoolArray) -> LongTable:
        """The rows where `mask` is True."""
        return LongTable(**{name: col[mask] for name, col in self.columns().items()})

    def of_run(self, run: int) -> LongTable:
        """The rows of one run."""
        lo, hi = np.searchsorted(self.run, [run, run + 1])
        return LongTable(**{name: col[lo:hi] for name, col in self.columns().items()})

    @staticmethod
    def concat(parts: Sequence[LongTable]) -> LongTable:
        """Rows of every part, in order."""
        names = [f.name for f in dataclasses.fields(LongTable)]
        if not parts:
            return LongTable.empty()
        return LongTable(**{n: np.concatenate([getattr(p, n) for p in parts]) for n in names})

    @staticmethod
    def empty() -> LongTable:
        """A table without rows."""
        i = np.zeros(0, dtype=np.int64)
        f = np.zeros(0, dtype=np.float64)
        b = np.zeros(0, dtype=np.bool_)
        return LongTable(i, i, i, f, f, f, b, b, f, f, f, f)


@dataclass(frozen=True)
class Dataset:
    """Everything read from a set of logs.

    Attributes:
        runs: One row per readable log, `runs[i].run == i`.
        steps: The long table over all runs.
        scenarios: Per run index, the run's scenario rebuilt from its attachment (absent if
            the attachment is missing or does not parse).
        skipped: (path, reason) for every file that could not be read.
    """

    runs: tuple[RunRow, ...]
    steps: LongTable
    scenarios: Mapping[int, Scenario] = field(default_factory=dict)
    skipped: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True, slots=True)
class SummaryRow:
    """The paper's Table I row for one (scenario, policy, variant), plus ours.

    Attributes:
        scenario: Scenario name.
        policy: Policy name.
        variant: Overrides, "" for the base runs.
        measure: "goal" or "coverage".
        robots: Robots per run (the largest seen).
        runs: Number of runs (logs).
        successes: Runs that met the measure.
        success_rate: successes / runs.
        steps_mean: Mean steps over successful runs (None without one).
        steps_std: Sample std (ddof = 1) over successful runs (None with fewer than 2).
        steps_ci95: 95% percentile-bootstrap CI of the mean (None without a success).
        steps_median: Median steps over successful runs.
        steps: The successful runs' steps, by seed.
        reached_counts: Per run (by seed), how many robots reached the goal (goal scenarios).
        robots_reached: Robots that reached the goal, summed over runs (goal scenarios).
        robots_total: Robots summed over runs.
        reached_per_run: Per run (by seed), the paper's "k/N (steps...)" string.
        robots_lost: Robots lost, summed over runs.
        failed_runs: Runs that did not finish (world died, interrupted).
        truncated_logs: Logs that were cut short and salvaged.
        recomputed: Runs whose result was recomputed from the messages.
        bad_payloads: Undecodable messages skipped, summed over runs.
        final_coverage_mean: Mean final coverage ratio.
    """

    scenario: str
    policy: str
    variant: str
    measure: str
    robots: int
    runs: int
    successes: int
    success_rate: float
    steps_mean: float | None
    steps_std: float | None
    steps_ci95: tuple[float, float] | None
    steps_median: float | None
    steps: tuple[int, ...]
    reached_counts: tuple[int, ...]
    robots_reached: int
    robots_total: int
    reached_per_run: tuple[str, ...]
    robots_lost: int
    failed_runs: int
    truncated_logs: int
    recomputed: int
    bad_payloads: int
    final_coverage_mean: float

    @property
    def key(self) -> tuple[str, str, str]:
        """(scenario, policy, variant)."""
        return (self.scenario, self.policy, self.variant)

    def as_dict(self) -> dict[str, Any]:
        """A JSON-able dict (`steps_ci95` as [low, high])."""
        d = dataclasses.asdict(self)
        d["steps_ci95"] = list(self.steps_ci95) if self.steps_ci95 is not None else None
        d["steps"] = list(self.steps)
        d["reached_counts"] = list(self.reached_counts)
        d["reached_per_run"] = list(self.reached_per_run)
        return d


@dataclass(frozen=True, slots=True)
class MannWhitney:
    """A two-sided Mann-Whitney U test.

    Attributes:
        u: U of the first sample (number of pairs where it is larger, ties count 1/2).
        p_value: Two-sided p-value.
        method: "exact" or "normal" (normal approximation, tie and continuity corrected).
    """

    u: float
    p_value: float
    method: str


@dataclass(frozen=True, slots=True)
class PairwiseRow:
    """One policy against the reference on the same scenario (and variant).

    Attributes:
        scenario: Scenario name.
        policy: The policy tested.
        variant: Its variant.
        reference: The reference group's "policy[variant]".
        n: Successful runs of `policy`.
        n_reference: Successful runs of the reference.
        median: Median steps of `policy` (None without a success).
        median_reference: Median steps of the reference.
        u: Mann-Whitney U of `policy`'s steps (None if a sample is empty).
        p_value: Its two-sided p-value (None if a sample is empty).
        method: "exact", "normal" or "" when not computed.
        success: Successes/runs of `policy`.
        success_reference: Successes/runs of the reference.
        success_p: Fisher's exact two-sided p-value on the success counts.
        u_reached: Mann-Whitney U of the per-run robots-reached counts (multi-robot goal scenarios).
        p_reached: Its two-sided p-value.
    """

    scenario: str
    policy: str
    variant: str
    reference: str
    n: int
    n_reference: int
    median: float | None
    median_reference: float | None
    u: float | None
    p_value: float | None
    method: str
    success: str
    success_reference: str
    success_p: float
    u_reached: float | None = None
    p_reached: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """A JSON-able dict."""
        return dataclasses.asdict(self)


# ---------------------------------------------------------------- reading logs


@dataclass
class _Columns:
    """Per-run column lists while a log is being read."""

    step: list[int] = field(default_factory=list)
    robot: list[int] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    heading: list[float] = field(default_factory=list)
    executed: list[bool] = field(default_factory=list)
    contact: list[bool] = field(default_factory=list)
    cx: list[float] = field(default_factory=list)
    cy: list[float] = field(default_factory=list)
    d_star: list[float] = field(default_factory=list)


def _variant(overrides: Sequence[str], robots: int, max_steps: int, scenario: Scenario | None) -> str:
    parts = list(overrides)
    if scenario is not None:
        if robots != scenario.robots:
            parts.append(f"robots={robots}")
        if max_steps != scenario.max_steps:
            parts.append(f"max_steps={max_steps}")
    return ",".join(parts)


def _scenario_of(log: Log, meta: Mapping[str, str], overrides: Sequence[str]) -> Scenario | None:
    """The file's scenario with the run's overrides (robot count and cap not applied)."""
    blob = log.attachments.get(SCENARIO_ATTACHMENT)
    if blob is None:
        return None
    try:
        return parse_scenario(blob.decode("utf-8"), meta.get("scenario_source", SCENARIO_ATTACHMENT), overrides)
    except (ConfigError, UnicodeDecodeError):
        return None


def read_run(path: str | Path, run: int = 0) -> tuple[RunRow, LongTable, Scenario | None]:
    """Read one log into its run row and its slice of the long table.

    Args:
        path: The MCAP log (finished or truncated).
        run: The run index to give it.

    Returns:
        The run row, its long-table rows and its scenario (None if not rebuildable).

    Raises:
        AnalysisError: The file is not an MCAP log or holds no run metadata.
        OSError: The file cannot be read.
    """
    try:
        log = read_log(path)
    except LogError as exc:
        raise AnalysisError(str(exc)) from None
    meta = log.metadata.get(RUN_METADATA)
    if meta is None:
        raise AnalysisError(f"{path}: MCAP file without a {RUN_METADATA!r} metadata record (not a pvfh run log)")
    try:
        run_meta = RunMetadata.from_record(meta)
    except LogFormatError as exc:
        raise AnalysisError(f"{path}: run metadata is incomplete or malformed: {exc}") from None
    overrides, robots, max_steps = run_meta.overrides, run_meta.robots, run_meta.max_steps
    seed, scenario_name, policy = run_meta.seed, run_meta.scenario, run_meta.policy
    measure, target_ratio = run_meta.measure, run_meta.target_ratio

    base = _scenario_of(log, meta, overrides)
    scenario: Scenario | None = None
    if base is not None:
        try:
            sized = with_robots(base, robots) if robots != base.robots else base
            scenario = dataclasses.replace(sized, max_steps=max_steps)
        except ConfigError:
            scenario = None

    cols = _Columns()
    coverage_at: dict[int, float] = {}
    final_event: Event | None = None
    lost_events: set[int] = set()
    bad = 0
    for rec in log.messages:
        topic = rec.topic
        if topic.endswith("/contact"):
            kind = 0
        elif topic.endswith("/step"):
            kind = 1
        elif topic.endswith("/event"):
            kind = 2
        else:
            continue  # poses and commands: the feedback already holds what we need
        try:
            msg = decode(rec.payload)
        except DecodeError:
            bad += 1
            continue
        if kind == 0 and type(msg) is Feedback:
            c = msg.contact
            cols.step.append(msg.step)
            cols.robot.append(msg.robot)
            cols.x.append(msg.x)
            cols.y.append(msg.y)
            cols.heading.append(msg.heading)
            cols.executed.append(msg.executed)
            if c is None:
                cols.contact.append(False)
                cols.cx.append(math.nan)
                cols.cy.append(math.nan)
                cols.d_star.append(math.nan)
            else:
                cols.contact.append(True)
                cols.cx.append(c.x)
                cols.cy.append(c.y)
                cols.d_star.append(c.d_star)
        elif kind == 1 and type(msg) is Tick:
            coverage_at[msg.step] = msg.coverage
        elif kind == 2 and type(msg) is Event:
            if msg.name in ("run_finished", "run_failed") and msg.detail.startswith("{"):
                final_event = msg
            elif msg.name == "robot_lost":
                lost_events.add(msg.robot)

    table = _long_table(run, cols, coverage_at)

    result: RunResult | None = None
    source = SOURCE_RECOMPUTED
    if RESULT_METADATA in log.metadata:
        try:
            result = result_from_record(log.metadata[RESULT_METADATA])
        except LogFormatError:
            result = None
        source = SOURCE_METADATA
    if result is None and final_event is not None:
        try:
            result = result_from_json(final_event.detail)
            source = SOURCE_EVENT
        except (ValueError, TypeError, KeyError):
            result = None
    if result is None:
        source = SOURCE_RECOMPUTED
        row_result = _recompute(table, coverage_at, scenario, measure, robots, target_ratio, len(lost_events))
    else:
        row_result = (
            bool(result.success),
            result.steps,
            dict(result.robot_steps),
            float(result.final_coverage),
            int(result.steps_run),
            len(result.robots_lost),
            result.failed,
        )
    success, steps, robot_steps, final_cov, steps_run, lost, failed = row_result
    row = RunRow(
        run=run,
        run_id=run_meta.run_id or Path(path).stem,
        path=str(path),
        scenario=scenario_name,
        policy=policy,
        variant=_variant(overrides, robots, max_steps, base),
        seed=seed,
        robots=robots,
        max_steps=max_steps,
        measure=measure,
        target_ratio=target_ratio,
        transport=run_meta.transport,
        success=success,
        steps=steps,
        robot_steps=robot_steps,
        final_coverage=final_cov,
        steps_run=steps_run,
        robots_lost=lost,
        failed=failed,
        result_source=source,
        truncated=log.truncated,
        bad_payloads=bad,
        error=log.error,
    )
    return row, table, scenario


def _long_table(run: int, cols: _Columns, coverage_at: Mapping[int, float]) -> LongTable:
    step = np.asarray(cols.step, dtype=np.int64)
    robot = np.asarray(cols.robot, dtype=np.int64)
    if coverage_at:
        top = max(max(coverage_at), int(step.max()) if step.size else 0)
        lookup = np.full(top + 1, np.nan)
        lookup[list(coverage_at)] = list(coverage_at.values())
        coverage = lookup[step]
    else:
        coverage = np.full(step.shape, np.nan)
    order = np.lexsort((robot, step))
    t = LongTable(
        run=np.full(step.shape, run, dtype=np.int64),
        step=step,
        robot=robot,
        x_m=np.asarray(cols.x, dtype=np.float64),
        y_m=np.asarray(cols.y, dtype=np.float64),
        heading_rad=np.asarray(cols.heading, dtype=np.float64),
        executed=np.asarray(cols.executed, dtype=np.bool_),
        contact=np.asarray(cols.contact, dtype=np.bool_),
        contact_x_m=np.asarray(cols.cx, dtype=np.float64),
        contact_y_m=np.asarray(cols.cy, dtype=np.float64),
        d_star_m=np.asarray(cols.d_star, dtype=np.float64),
        coverage=coverage,
    )
    if np.all(order[:-1] < order[1:]):
        return t
    return LongTable(**{name: col[order] for name, col in t.columns().items()})


def _recompute(
    table: LongTable,
    coverage_at: Mapping[int, float],
    scenario: Scenario | None,
    measure: str,
    robots: int,
    target_ratio: float,
    lost: int,
) -> tuple[bool, int | None, dict[int, int], float, int, int, str | None]:
    """A truncated log's result from its messages: what can be recomputed, no more.

    Goal: the first step >= 1 at which each robot's pose is in the goal area (needs the
    scenario). Coverage: the first tick whose coverage reaches the target ratio.
    """
    last_step = int(table.step.max()) if len(table) else (max(coverage_at) if coverage_at else 0)
    final_cov = coverage_at[max(coverage_at)] if coverage_at else 0.0
    robot_steps: dict[int, int] = {}
    steps: int | None = None
    success = False
    if measure == "coverage":
        hits = sorted(s for s, c in coverage_at.items() if c >= target_ratio)
        if hits:
            steps, success = hits[0], True
    elif scenario is not None:
        goal = scenario.goal
        for s, r, x, y in zip(table.step, table.robot, table.x_m, table.y_m, strict=True):
            if s >= 1 and int(r) not in robot_steps and goal.contains(float(x), float(y)):
                robot_steps[int(r)] = int(s)
        expected = robots - lost
        success = expected > 0 and len(robot_steps) >= expected
        steps = max(robot_steps.values()) if success and robot_steps else None
    return success, steps, dict(sorted(robot_steps.items())), float(final_cov), last_step, lost, None


def load_dataset(
    paths: Iterable[str | Path],
    on_skip: Callable[[str, str], None] | None = None,
    on_read: Callable[[RunRow], None] | None = None,
) -> Dataset:
    """Read every log in `paths` into one dataset; unreadable files are skipped, not fatal.

    Args:
        paths: MCAP files (e.g. from `analysis.logread.iter_logs`).
        on_skip: Called with (path, reason) for each file skipped.
        on_read: Called with each run row as it is read.

    Returns:
        The dataset (runs in the order of `paths`).
    """
    rows: list[RunRow] = []
    parts: list[LongTable] = []
    scenarios: dict[int, Scenario] = {}
    skipped: list[tuple[str, str]] = []
    for p in paths:
        try:
            row, part, scen = read_run(p, len(rows))
        except (AnalysisError, OSError) as exc:
            skipped.append((str(p), str(exc)))
            if on_skip is not None:
                on_skip(str(p), str(exc))
            continue
        rows.append(row)
        parts.append(part)
        if scen is not None:
            scenarios[row.run] = scen
        if on_read is not None:
            on_read(row)
    return Dataset(tuple(rows), LongTable.concat(parts), scenarios, tuple(skipped))


# ---------------------------------------------------------------- statistics


def sample_std(values: Sequence[float]) -> float | None:
    """Sample standard deviation (ddof = 1); None for fewer than two values."""
    if len(values) < 2:
        return None
    return float(np.std(np.asarray(values, dtype=np.float64), ddof=1))


def bootstrap_ci(
    values: Sequence[float], rng: np.random.Generator, level: float = 0.95, samples: int = BOOTSTRAP_SAMPLES
) -> tuple[float, float] | None:
    """Percentile-bootstrap confidence interval of the mean.

    Args:
        values: The sample.
        rng: The random generator to resample with (seeded by the caller).
        level: Confidence level.
        samples: Number of bootstrap resamples.

    Returns:
        (low, high), or None for an empty sample ((x, x) for a single value).
    """
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        return None
    idx = rng.integers(0, x.size, size=(samples, x.size))
    means = x[idx].mean(axis=1)
    alpha = (1.0 - level) / 2.0
    low, high = np.quantile(means, [alpha, 1.0 - alpha])
    return float(low), float(high)


def group_rng(key: Sequence[str], seed: int = BOOTSTRAP_SEED) -> np.random.Generator:
    """A generator seeded from `seed` and a stable hash of the group key."""
    digest = zlib.crc32("\x1f".join(key).encode("utf-8"))
    return np.random.default_rng(np.random.SeedSequence([seed, digest]))


def _average_ranks(values: FloatArray) -> FloatArray:
    """1-based ranks, ties given their average rank."""
    order = np.argsort(values, kind="mergesort")
    sorted_v = values[order]
    ranks = np.empty(values.size, dtype=np.float64)
    i = 0
    n = values.size
    while i < n:
        j = i
        while j + 1 < n and sorted_v[j + 1] == sorted_v[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    return ranks


def _u_distribution(m: int, n: int) -> list[int]:
    """Counts of each U = 0..m*n over the C(m+n, m) arrangements (Gaussian binomial coefficients)."""
    poly = [1]
    for i in range(1, m + 1):
        # Multiply by (1 - q^(n+i)), then divide by (1 - q^i); both exact in integers.
        shift = n + i
        grown = poly + [0] * shift
        for k in range(len(poly)):
            grown[k + shift] -= poly[k]
        for k in range(i, len(grown)):
            grown[k] += grown[k - i]
        poly = grown[: m * n + 1] if len(grown) > m * n + 1 else grown
    return poly[: m * n + 1]


def mann_whitney_u(x: Sequence[float], y: Sequence[float]) -> MannWhitney:
    """Two-sided Mann-Whitney U test of `x` against `y`.

    Exact when neither sample has ties and both have at most `EXACT_MW_MAX_N` values;
    otherwise the normal approximation with tie correction and continuity correction.

    Args:
        x: First sample (U is reported for it).
        y: Second sample.

    Returns:
        U of `x`, the p-value and the method.

    Raises:
        ValueError: If a sample is empty.
    """
    a = np.asarray(x, dtype=np.float64)
    b = np.asarray(y, dtype=np.float64)
    n1, n2 = a.size, b.size
    if n1 == 0 or n2 == 0:
        raise ValueError("Mann-Whitney U needs two non-empty samples")
    both = np.concatenate([a, b])
    ranks = _average_ranks(both)
    u1 = float(ranks[:n1].sum() - n1 * (n1 + 1) / 2.0)
    _, counts = np.unique(both, return_counts=True)
    ties = bool(np.any(counts > 1))
    if not ties and n1 <= EXACT_MW_MAX_N and n2 <= EXACT_MW_MAX_N:
        dist = _u_distribution(n1, n2)
        total = sum(dist)
        k = round(u1)
        low = sum(dist[: k + 1]) / total
        high = sum(dist[k:]) / total
        return MannWhitney(u1, min(1.0, 2.0 * min(low, high)), "exact")
    n = n1 + n2
    mu = n1 * n2 / 2.0
    tie_term = float(np.sum(counts.astype(np.float64) ** 3 - counts)) / (n * (n - 1))
    var = n1 * n2 / 12.0 * ((n + 1) - tie_term)
    if var <= 0.0:
        return MannWhitney(u1, 1.0, "normal")
    z = max(abs(u1 - mu) - 0.5, 0.0) / math.sqrt(var)
    return MannWhitney(u1, min(1.0, math.erfc(z / math.sqrt(2.0))), "normal")


def fisher_exact(a: int, b: int, c: int, d: int) -> float:
    """Two-sided Fisher exact p-value of the 2x2 table [[a, b], [c, d]].

    Sums the probabilities of every table with the same margins that is no more
    likely than the observed one.
    """
    row1, col1, n = a + b, a + c, a + b + c + d
    if n == 0:
        return 1.0
    denom = math.comb(n, col1)

    def prob(k: int) -> float:
        return math.comb(row1, k) * math.comb(n - row1, col1 - k) / denom

    observed = prob(a)
    lo, hi = max(0, col1 - (n - row1)), min(row1, col1)
    total = sum(p for k in range(lo, hi + 1) if (p := prob(k)) <= observed * (1.0 + 1e-7))
    return min(1.0, total)


# ---------------------------------------------------------------- summary


def _sort_key(key: tuple[str, str, str]) -> tuple[int, str, int, str, str]:
    scen, pol, var = key
    order = {"sec3": 0, "sim1": 1, "sim2": 2}
    pol_order = {"none": 0, "backstep": 1, "stress": 2, "vfh": 3, "pvfh": 4}
    return (order.get(scen, 9), scen, pol_order.get(pol, 9), pol, var)


def summarize(runs: Sequence[RunRow], seed: int = BOOTSTRAP_SEED) -> list[SummaryRow]:
    """The summary table: one row per (scenario, policy, variant), in the paper's order.

    Args:
        runs: Run rows (e.g. `Dataset.runs`).
        seed: Base seed of the bootstrap.

    Returns:
        The summary rows.
    """
    groups: dict[tuple[str, str, str], list[RunRow]] = {}
    for r in runs:
        groups.setdefault(r.key, []).append(r)
    out: list[SummaryRow] = []
    for key in sorted(groups, key=_sort_key):
        rows = sorted(groups[key], key=lambda r: (r.seed, r.run_id))
        ok = [r for r in rows if r.success and r.steps is not None]
        steps = [int(r.steps) for r in ok if r.steps is not None]
        mean = float(np.mean(steps)) if steps else None
        out.append(
            SummaryRow(
                scenario=key[0],
                policy=key[1],
                variant=key[2],
                measure=rows[0].measure,
                robots=max(r.robots for r in rows),
                runs=len(rows),
                successes=len(ok),
                success_rate=len(ok) / len(rows),
                steps_mean=mean,
                steps_std=sample_std(steps),
                steps_ci95=bootstrap_ci(steps, group_rng(key, seed)),
                steps_median=float(np.median(steps)) if steps else None,
                steps=tuple(steps),
                reached_counts=tuple(len(r.robot_steps) for r in rows) if rows[0].measure == "goal" else (),
                robots_reached=sum(len(r.robot_steps) for r in rows),
                robots_total=sum(r.robots for r in rows),
                reached_per_run=tuple(r.reached for r in rows) if rows[0].measure == "goal" else (),
                robots_lost=sum(r.robots_lost for r in rows),
                failed_runs=sum(r.failed is not None for r in rows),
                truncated_logs=sum(r.truncated for r in rows),
                recomputed=sum(r.result_source == SOURCE_RECOMPUTED for r in rows),
                bad_payloads=sum(r.bad_payloads for r in rows),
                final_coverage_mean=float(np.mean([r.final_coverage for r in rows])),
            )
        )
    return out


def _label(policy: str, variant: str) -> str:
    return f"{policy}[{variant}]" if variant else policy


def reference_for(row: SummaryRow, by_key: Mapping[tuple[str, str, str], SummaryRow]) -> SummaryRow | None:
    """The group `row` is tested against.

    `REFERENCE_POLICY` with the same variant; for a variant of the reference itself, its
    base runs; on a scenario without any reference runs, `FALLBACK_REFERENCE` likewise.
    """
    has_reference = any(k[0] == row.scenario and k[1] == REFERENCE_POLICY for k in by_key)
    reference = REFERENCE_POLICY if has_reference else FALLBACK_REFERENCE
    same = by_key.get((row.scenario, reference, row.variant))
    if same is not None and same.key != row.key:
        return same
    if row.policy == reference and row.variant:
        return by_key.get((row.scenario, reference, ""))
    return None


def pairwise(summary: Sequence[SummaryRow]) -> list[PairwiseRow]:
    """Mann-Whitney U (steps of successful runs) and Fisher (successes) of each group against its reference.

    Args:
        summary: The summary rows.

    Returns:
        One row per group that has a reference (see `reference_for`).
    """
    by_key = {s.key: s for s in summary}
    out: list[PairwiseRow] = []
    for s in summary:
        ref = reference_for(s, by_key)
        if ref is None:
            continue
        mw = mann_whitney_u(s.steps, ref.steps) if s.steps and ref.steps else None
        multi = s.measure == "goal" and s.robots > 1 and s.reached_counts and ref.reached_counts
        mw_reached = mann_whitney_u(s.reached_counts, ref.reached_counts) if multi else None
        out.append(
            PairwiseRow(
                scenario=s.scenario,
                policy=s.policy,
                variant=s.variant,
                reference=_label(ref.policy, ref.variant),
                n=len(s.steps),
                n_reference=len(ref.steps),
                median=s.steps_median,
                median_reference=ref.steps_median,
                u=mw.u if mw else None,
                p_value=mw.p_value if mw else None,
                method=mw.method if mw else "",
                success=f"{s.successes}/{s.runs}",
                success_reference=f"{ref.successes}/{ref.runs}",
                success_p=fisher_exact(s.successes, s.runs - s.successes, ref.successes, ref.runs - ref.successes),
                u_reached=mw_reached.u if mw_reached else None,
                p_reached=mw_reached.p_value if mw_reached else None,
            )
        )
    return out


# ---------------------------------------------------------------- derived tables for figures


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
    """Path-segment coverage (SPEC section 1) per run, averaged over the runs.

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


# ---------------------------------------------------------------- writing tables


def _fmt(value: float | None, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}"


def markdown_table(summary: Sequence[SummaryRow]) -> str:
    """The summary as a Markdown table."""
    head = (
        "| scenario | policy | variant | runs | successes | success rate | steps mean ± std | 95% CI (bootstrap) "
        "| robots reached | robots lost | truncated logs |\n"
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n"
    )
    lines = []
    for s in summary:
        ci = f"[{_fmt(s.steps_ci95[0], 1)}, {_fmt(s.steps_ci95[1], 1)}]" if s.steps_ci95 else "-"
        ms = f"{_fmt(s.steps_mean)} ± {_fmt(s.steps_std)}" if s.steps_mean is not None else "-"
        reached = f"{s.robots_reached}/{s.robots_total}" if s.measure == "goal" else "-"
        trunc = str(s.truncated_logs) + (f" ({s.recomputed} recomputed)" if s.recomputed else "")
        lines.append(
            f"| {s.scenario} | {s.policy} | {s.variant or '-'} | {s.runs} | {s.successes} | "
            f"{100.0 * s.success_rate:.0f}% | {ms} | {ci} | {reached} | {s.robots_lost} | {trunc} |"
        )
    return head + "\n".join(lines) + "\n"


def markdown_pairwise(rows: Sequence[PairwiseRow]) -> str:
    """The pairwise tests as a Markdown table."""
    head = (
        "| scenario | policy | variant | against | n | n ref | median | median ref | U | p (steps) "
        "| successes | successes ref | p (success, Fisher) | p (robots reached) |\n"
        "| --- | --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n"
    )
    lines = [
        f"| {p.scenario} | {p.policy} | {p.variant or '-'} | {p.reference} | {p.n} | {p.n_reference} | "
        f"{_fmt(p.median, 1)} | {_fmt(p.median_reference, 1)} | {_fmt(p.u, 1)} | "
        f"{_fmt(p.p_value, 4)}{' (' + p.method + ')' if p.method else ''} | {p.success} | "
        f"{p.success_reference} | {_fmt(p.success_p, 4)} | {_fmt(p.p_reached, 4)} |"
        for p in rows
    ]
    return head + "\n".join(lines) + "\n"


def markdown_runs(runs: Sequence[RunRow]) -> str:
    """One line per run: the per-run table."""
    head = (
        "| scenario | policy | variant | seed | success | steps | robots reached | final coverage | result from "
        "| truncated | bad payloads | log |\n"
        "| --- | --- | --- | ---: | --- | ---: | --- | ---: | --- | --- | ---: | --- |\n"
    )
    lines = []
    for r in sorted(runs, key=lambda r: (*_sort_key(r.key), r.seed)):
        reached = r.reached if r.measure == "goal" else "-"
        lines.append(
            f"| {r.scenario} | {r.policy} | {r.variant or '-'} | {r.seed} | {'yes' if r.success else 'no'} | "
            f"{r.steps if r.steps is not None else '-'} | {reached} | {r.final_coverage:.3f} | {r.result_source} | "
            f"{'yes' if r.truncated else 'no'} | {r.bad_payloads} | {Path(r.path).name} |"
        )
    return head + "\n".join(lines) + "\n"


SUMMARY_CSV_COLUMNS = (
    "scenario",
    "policy",
    "variant",
    "measure",
    "robots",
    "runs",
    "successes",
    "success_rate",
    "steps_mean",
    "steps_std",
    "steps_ci95_low",
    "steps_ci95_high",
    "steps_median",
    "robots_reached",
    "robots_total",
    "robots_lost",
    "failed_runs",
    "truncated_logs",
    "recomputed",
    "bad_payloads",
    "final_coverage_mean",
)


def summary_csv(summary: Sequence[SummaryRow]) -> str:
    """The summary as CSV (CI split in two columns; empty cells for None)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SUMMARY_CSV_COLUMNS)
    for s in summary:
        d = s.as_dict()
        ci = s.steps_ci95 or (None, None)
        d["steps_ci95_low"], d["steps_ci95_high"] = ci
        w.writerow(["" if d[c] is None else d[c] for c in SUMMARY_CSV_COLUMNS])
    return buf.getvalue()


def runs_csv(runs: Sequence[RunRow]) -> str:
    """The per-run table as CSV."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = [f.name for f in dataclasses.fields(RunRow)]
    w.writerow(cols)
    for r in runs:
        d = dataclasses.asdict(r)
        d["robot_steps"] = json.dumps({str(k): v for k, v in r.robot_steps.items()})
        w.writerow(["" if d[c] is None else d[c] for c in cols])
    return buf.getvalue()


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def to_json(rows: Sequence[SummaryRow] | Sequence[PairwiseRow]) -> str:
    """Rows as a JSON list of objects (non-finite numbers as null)."""
    return json.dumps([_json_safe(r.as_dict()) for r in rows], indent=2) + "\n"
