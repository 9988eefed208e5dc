"""The plain tables the analysis is a pipeline of (STYLE principle 15): MCAP -> long table -> summary.

* `RunRow`, one per log: the run's parameters (the log's `RunMetadata`), its result,
  how trustworthy that is (`result_source`, `truncated`, `bad_payloads`) and, for a
  run the world did not finish, why (`failure`).
* `LongTable`, indexed by (run, step, robot): where the world put each robot after
  each step (the world's `Feedback`, the authority on poses), the contact it sensed,
  and the coverage ratio of the step's `Tick`.
* `Dataset`: both, over a set of logs, with each run's scenario.

`analysis.reading` builds them from logs, `analysis.summary` the summary table from
the run rows, `analysis.coverage` the figures' tables from the long table.

A run's *variant* is everything of its run record but scenario, policy and seed that
is not the scenario file's: its overrides, robot count or step cap when they differ
from the file's, its fault plan, pace and step deadline (and, when a folder holds runs
of several package versions, the version), so ablation or fault runs never mix with
the base runs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pvfh_swarm.config.groups import Group
from pvfh_swarm.config.scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

SOURCE_METADATA = "metadata"
"""The result came from the log's result record."""
SOURCE_EVENT = "event"
"""The result came from the world's final event (no result record)."""
SOURCE_RECOMPUTED = "recomputed"
"""No result in the log: recomputed from its messages (such a run is always failed)."""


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
        overrides: The run's "section.key=value" overrides, as logged.
        seed: Run seed.
        robots: Number of robots.
        max_steps: Step cap.
        measure: "goal" or "coverage".
        target_ratio: Coverage ratio that counts as done (coverage runs).
        transport: "inproc" or "zenoh".
        success: The measure was met within the cap (always False for a failed run).
        steps: The measure's step (goal: the last robot's; coverage: target reached), or None.
        robot_steps: Per robot, the step it first reached the goal area.
        final_coverage: Coverage ratio at the last step seen.
        steps_run: Steps run (the last step seen for a recomputed result).
        robots_lost: How many robots were lost.
        failure: Why the world did not finish the run, or None for a finished run.
        result_source: Where the result came from: `SOURCE_METADATA`, `SOURCE_EVENT` or `SOURCE_RECOMPUTED`.
        truncated: The log was cut short and salvaged.
        bad_payloads: Messages that did not decode (skipped).
        error: The reader's note on a truncated log, or None.
        record_error: Why the log's result record is not trusted (malformed, or not of its
            run), or None; such a run is failed and its result recomputed.
        faults: The run's fault plan as flags (``kill=3@20,world@50 chaos=0.1 respawn``), "" for none.
        pace_s: Its pace (``step_period_s``; 0: as fast as it goes).
        package_version: The pvfh-swarm version that ran it.
        protocol_version: The wire protocol version it ran with (0: not known).
        digest: What the run was (`run_digest`: its run record but the id, its scenario as the file's
            values, and the versions):
            two logs of one digest are one sample run twice.
        duplicate_of: The log of the first run of the same digest, when this one repeats it
            (left out of the summary: each run counts once).
        scenario_digest: What its scenario file said (`samples.scenario_digest`: its values, not
            its comments or layout): runs of two versions of one scenario file are not grouped together.
        groups: A mixed run's groups (its record's `groups`; `policy` is then their label), () for one policy.
    """

    run: int
    run_id: str
    path: str
    scenario: str
    policy: str
    variant: str
    overrides: tuple[str, ...]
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
    failure: str | None
    result_source: str
    truncated: bool
    bad_payloads: int
    error: str | None = None
    record_error: str | None = None
    faults: str = ""
    pace_s: float = 0.0
    package_version: str = ""
    protocol_version: int = 0
    digest: str = ""
    duplicate_of: str | None = None
    groups: tuple[Group, ...] = ()
    scenario_digest: str = ""

    def group_names(self) -> list[str]:
        """Each robot's group name, by id (the policy's name in a run of one policy)."""
        names = [self.policy] * self.robots
        for g in self.groups:
            for i in g.ids:
                if i < self.robots:
                    names[i] = g.name
        return names

    @property
    def failed(self) -> bool:
        """The world did not finish this run (see `analysis.reading`): left out of success rates and steps."""
        return self.failure is not None

    @property
    def counted(self) -> bool:
        """A sample of the summary, the tables and the figures: a finished run that repeats no other log."""
        return self.failure is None and self.duplicate_of is None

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
        """Column name to array, in field order."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def of_run(self, run: int) -> LongTable:
        """The rows of one run."""
        lo, hi = np.searchsorted(self.run, [run, run + 1])
        return LongTable(**{name: col[lo:hi] for name, col in self.columns().items()})

    @staticmethod
    def concat(parts: Sequence[LongTable]) -> LongTable:
        """Rows of every part, in order."""
        if not parts:
            return LongTable.empty()
        names = [f.name for f in dataclasses.fields(LongTable)]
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
