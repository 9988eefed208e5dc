"""Columnar results: ``runs.parquet`` (one row per run) and ``steps.parquet`` (the long table).

Written with pyarrow under a fixed Arrow schema (`RUNS_SCHEMA`, `STEPS_SCHEMA`), so
the column types do not depend on the data (a folder whose runs all succeeded
still has a nullable ``failure`` string column); readable by polars, pandas,
DuckDB, Spark. ``steps.parquet``'s ``run`` column is ``runs.parquet``'s ``run``.

Mixed swarms: ``steps.parquet``'s ``group`` column is each row's robot's group
(the policy's name in a run of one policy), so every per-robot measure splits
by group; ``runs.parquet``'s ``groups`` column lists a mixed run's groups with
their robots and how many of them reached the goal area (empty for one policy).

Callers that know more about each run than its log (a sweep's spec name, one
value per grid key) pass it as `extra_columns`: one column per name, one value
per run, appended after the log's own columns.

Needs the ``[analysis]`` extra (pyarrow); `analysis.cli` checks for it first.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pvfh_swarm.analysis.tables import LongTable, RunRow

RUNS_PARQUET = "runs.parquet"
STEPS_PARQUET = "steps.parquet"
COMPRESSION = "zstd"

RUNS_SCHEMA = pa.schema(
    [
        ("run", pa.int64()),
        ("run_id", pa.string()),
        ("scenario", pa.string()),
        ("policy", pa.string()),
        ("variant", pa.string()),
        ("overrides", pa.list_(pa.string())),
        ("robots", pa.int64()),
        ("seed", pa.int64()),
        ("max_steps", pa.int64()),
        ("measure", pa.string()),
        ("target_ratio", pa.float64()),
        ("transport", pa.string()),
        ("success", pa.bool_()),
        ("steps", pa.int64()),  # null without success
        ("steps_run", pa.int64()),
        ("final_coverage", pa.float64()),
        ("robots_reached", pa.int64()),
        ("robots_lost", pa.int64()),
        ("robot_steps", pa.list_(pa.struct([("robot", pa.int64()), ("step", pa.int64())]))),
        ("failed", pa.bool_()),
        ("failure", pa.string()),  # why, null for a finished run
        ("result_source", pa.string()),
        ("truncated", pa.bool_()),
        ("bad_payloads", pa.int64()),
        ("record_error", pa.string()),  # why the result record is not trusted, null when it is
        ("faults", pa.string()),  # the fault plan as flags, "" for none
        ("pace_s", pa.float64()),
        ("package_version", pa.string()),
        ("protocol_version", pa.int64()),  # the wire version the run ran with
        ("digest", pa.string()),  # the run record's (but its id) and the versions': one digest, one sample
        ("duplicate_of", pa.string()),  # the log this run repeats (same digest), null for a first run
        ("path", pa.string()),
        (
            "groups",
            pa.list_(
                pa.struct(
                    [
                        ("group", pa.string()),
                        ("policy", pa.string()),
                        ("ids", pa.list_(pa.int64())),
                        ("robots_reached", pa.int64()),
                    ]
                )
            ),
        ),
    ]
)
"""One row per run (`RunRow`); ``robots_reached`` is ``len(robot_steps)``."""

STEPS_SCHEMA = pa.schema(
    [
        ("run", pa.int64()),
        ("step", pa.int64()),
        ("robot", pa.int64()),
        ("x_m", pa.float64()),
        ("y_m", pa.float64()),
        ("heading_rad", pa.float64()),
        ("executed", pa.bool_()),
        ("contact", pa.bool_()),
        ("contact_x_m", pa.float64()),
        ("contact_y_m", pa.float64()),
        ("d_star_m", pa.float64()),
        ("coverage", pa.float64()),
        ("group", pa.string()),
    ]
)
"""The long table (`LongTable`), one row per (run, step, robot)."""


def _run_values(r: RunRow) -> dict[str, Any]:
    reached = set(r.robot_steps)
    return {
        "run": r.run,
        "run_id": r.run_id,
        "scenario": r.scenario,
        "policy": r.policy,
        "variant": r.variant,
        "overrides": list(r.overrides),
        "robots": r.robots,
        "seed": r.seed,
        "max_steps": r.max_steps,
        "measure": r.measure,
        "target_ratio": r.target_ratio,
        "transport": r.transport,
        "success": r.success,
        "steps": r.steps,
        "steps_run": r.steps_run,
        "final_coverage": r.final_coverage,
        "robots_reached": len(r.robot_steps),
        "robots_lost": r.robots_lost,
        "robot_steps": [{"robot": k, "step": v} for k, v in sorted(r.robot_steps.items())],
        "failed": r.failed,
        "failure": r.failure,
        "result_source": r.result_source,
        "truncated": r.truncated,
        "bad_payloads": r.bad_payloads,
        "record_error": r.record_error,
        "faults": r.faults,
        "pace_s": r.pace_s,
        "package_version": r.package_version,
        "protocol_version": r.protocol_version,
        "digest": r.digest,
        "duplicate_of": r.duplicate_of,
        "path": r.path,
        "groups": [
            {"group": g.name, "policy": g.policy, "ids": list(g.ids), "robots_reached": len(set(g.ids) & reached)}
            for g in r.groups
        ],
    }


def runs_table(runs: Sequence[RunRow], extra_columns: Mapping[str, Sequence[Any]] | None = None) -> pa.Table:
    """The run rows as an Arrow table under `RUNS_SCHEMA`, plus `extra_columns` (types inferred).

    Raises:
        ValueError: An extra column's name is taken, or it has not one value per run.
    """
    rows = [_run_values(r) for r in runs]
    columns = {f.name: pa.array([row[f.name] for row in rows], type=f.type) for f in RUNS_SCHEMA}
    table = pa.table(columns, schema=RUNS_SCHEMA)
    for name, values in (extra_columns or {}).items():
        if name in table.column_names:
            raise ValueError(f"extra column {name!r}: a runs.parquet column has that name")
        if len(values) != len(runs):
            raise ValueError(f"extra column {name!r}: {len(values)} values for {len(runs)} runs")
        table = table.append_column(name, pa.array(list(values)))
    return table


def steps_table(steps: LongTable, runs: Sequence[RunRow] = ()) -> pa.Table:
    """The long table as an Arrow table under `STEPS_SCHEMA` (`runs`: its runs, for the ``group`` column)."""
    columns: dict[str, Any] = dict(steps.columns())
    columns["group"] = _group_column(steps, runs)
    return pa.table({f.name: pa.array(columns[f.name], type=f.type) for f in STEPS_SCHEMA}, schema=STEPS_SCHEMA)


def _group_column(steps: LongTable, runs: Sequence[RunRow]) -> Any:
    """Each row's robot's group (`RunRow.group_names`); null for a run not in `runs`."""
    out = np.full(len(steps), None, dtype=object)
    for r in runs:
        names = np.asarray(r.group_names(), dtype=object)
        lo, hi = np.searchsorted(steps.run, [r.run, r.run + 1])
        robot = steps.robot[lo:hi]
        known = (robot >= 0) & (robot < len(names))
        part = names[np.clip(robot, 0, len(names) - 1)]
        part[~known] = None
        out[lo:hi] = part
    return out


def _write(table: pa.Table, path: Path) -> Path:
    """Write `table` beside `path` and rename it into place, so that no reader sees half a file."""
    partial = path.with_name(f".{path.name}.partial")
    pq.write_table(table, partial, compression=COMPRESSION)
    os.replace(partial, path)
    return path


def write_parquet(
    runs: Sequence[RunRow],
    steps: LongTable,
    out: Path,
    extra_columns: Mapping[str, Sequence[Any]] | None = None,
) -> tuple[Path, Path]:
    """Write ``out/runs.parquet`` and ``out/steps.parquet``.

    Args:
        runs: The run rows (e.g. `Dataset.runs`).
        steps: Their long table (e.g. `Dataset.steps`).
        out: The folder (created).
        extra_columns: More per-run columns (name -> one value per run, in `runs` order),
            e.g. a sweep's spec name and grid values.

    Returns:
        The paths of runs.parquet and steps.parquet.

    Raises:
        ValueError: See `runs_table`.
    """
    out.mkdir(parents=True, exist_ok=True)
    runs_arrow = runs_table(runs, extra_columns)
    return _write(runs_arrow, out / RUNS_PARQUET), _write(steps_table(steps, runs), out / STEPS_PARQUET)
