"""Logs into tables: one MCAP log -> its `RunRow` and its slice of the `LongTable`.

The log format belongs to `orchestrator.log.format`: the run's parameters are its
`RunMetadata` record, the result its result record, the scenario its attachment;
messages are matched to their exact keys (`protocol.keys`, from the run id).

Where a run's result comes from (`RunRow.result_source`): the result record, which
the orchestrator writes from the world's own result, and which is then the only thing
trusted: on an insecure bus anyone can publish events and result messages on the
world's keys, so none of them can change a run that has its record. A record that
does not parse or does not fit its run (another run id, seed or policy, more steps
than the cap, a robot the run did not have) is not trusted: `RunRow.record_error`
says why, the run is failed and its result recomputed. Only a log without a record
(the orchestrator died before writing it) falls back to the bus: the world's result
message (`world/result`, when one result for this run was published; in logs of
format 2 the detail of the final `run_finished` / `run_failed` event), else
recomputed from its messages (what can be, no more).

A run is *failed* (`RunRow.failure` says why) when its world did not finish it:

* its result has `failed` set (the world or the orchestrator said so, e.g. interrupted);
* its result record is not trusted (`record_error`);
* the run never started (no `run_started` event: an event missing is not one forged);
* without a record: the orchestrator killed the world (`world_killed` event), the
  world published `run_failed`, or the log holds no result at all (the run was
  interrupted, the world died, or the log was cut before the end).

Failed runs stay in the tables (counted per group) but are left out of success
rates and step statistics (`analysis.summary`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from pvfh_swarm.analysis.errors import AnalysisError
from pvfh_swarm.analysis.samples import mark_samples, scenario_digest
from pvfh_swarm.analysis.scan import Scan, long_table, scan_log
from pvfh_swarm.analysis.tables import SOURCE_EVENT, SOURCE_METADATA, SOURCE_RECOMPUTED, Dataset, LongTable, RunRow
from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.record import DEFAULT_STEP_DEADLINE_S, scenario_of
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.orchestrator.log.format import (
    RESULT_METADATA,
    RUN_METADATA,
    SCENARIO_ATTACHMENT,
    LogFormatError,
    LoggedRun,
    result_from_record,
)
from pvfh_swarm.orchestrator.log.reader import Log, LogError, read_log
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.messages import RunResult


def _metadata(log: Log) -> LoggedRun:
    record = log.metadata.get(RUN_METADATA)
    if record is None:
        raise AnalysisError(f"{log.path}: MCAP file without a {RUN_METADATA!r} metadata record (not a pvfh run log)")
    try:
        meta = LoggedRun.from_record(record, log.attachments.get(SCENARIO_ATTACHMENT))
        keys.check_run_id(meta.run_id)
    except (LogFormatError, keys.InvalidKey) as exc:
        raise AnalysisError(f"{log.path}: run metadata is incomplete or malformed: {exc}") from None
    return meta


def _scenarios(meta: LoggedRun) -> tuple[Scenario | None, Scenario | None]:
    """The file's scenario with the run's overrides, and that sized to the run (None if not rebuildable)."""
    if not meta.config.scenario_toml:
        return None, None
    try:
        # a plugin's table is left out if the plugin is not installed here: the maps need the field only
        base = scenario_of(meta.config, foreign_tables=True, sized=False)
    except ConfigError:
        return None, None
    try:
        return base, scenario_of(meta.config, foreign_tables=True)
    except ConfigError:
        return base, None


def _variant(meta: LoggedRun, scenario: Scenario | None) -> str:
    """The run's settings beyond its scenario file's, as a label: overrides, size, cap, faults, pace, deadline.

    Without a scenario to compare with (a log whose scenario this version cannot rebuild), size and cap are
    named whatever they are, so that such a run is never taken for one of the file's own size and cap."""
    parts = list(meta.overrides)
    if scenario is None or meta.robots != scenario.robots:
        parts.append(f"robots={meta.robots}")
    if scenario is None or meta.max_steps != scenario.max_steps:
        parts.append(f"max_steps={meta.max_steps}")
    config = meta.config
    if faults := _faults(meta):
        parts.append(faults)
    if config.step_period_s > 0:
        parts.append(f"pace={_number(config.step_period_s)}s")
    if config.step_deadline_s != DEFAULT_STEP_DEADLINE_S:
        parts.append(f"deadline={_number(config.step_deadline_s)}s")
    return ",".join(parts)


def _number(x: float) -> str:
    """`x` as a variant names it: short (`0.5`, `1e-05`), but never one label for two values (`:g` keeps six
    digits, and two paces of 0.001000001 and 0.001 s would have been one group)."""
    short = f"{x:g}"
    return short if float(short) == x else repr(x)


def _faults(meta: LoggedRun) -> str:
    """The run's fault plan as flags, "" for none: ``kill=3@20+world@50 chaos=0.1 respawn``."""
    plan = meta.config.faults
    parts = []
    if plan.kills:
        parts.append("kill=" + "+".join(k.flag() for k in plan.kills))
    if plan.chaos_rate > 0:
        parts.append(f"chaos={_number(plan.chaos_rate)}")
    if plan.respawn and plan.active:
        parts.append("respawn")
    return " ".join(parts)


def _logged_result(log: Log, scan: Scan, meta: LoggedRun) -> tuple[RunResult | None, str, str | None]:
    """The run's result as logged (record, else the bus's), where it came from, and why a record is not trusted."""
    record = log.metadata.get(RESULT_METADATA)
    if record is not None:
        try:
            result = result_from_record(record)
        except LogFormatError as exc:
            return None, SOURCE_RECOMPUTED, f"result record malformed: {exc}"
        except Exception as exc:  # any other fault of a crafted record is the file's, not the folder's
            return None, SOURCE_RECOMPUTED, f"result record malformed: {type(exc).__name__}: {exc}"
        misfit = _misfit(result, meta)
        if misfit is not None:
            return None, SOURCE_RECOMPUTED, f"result record does not fit its run: {misfit}"
        return result, SOURCE_METADATA, None
    if scan.final_result is not None and _misfit(scan.final_result, meta) is None:
        return scan.final_result, SOURCE_EVENT, None
    return None, SOURCE_RECOMPUTED, None


def _misfit(result: RunResult, meta: LoggedRun) -> str | None:
    """What in `result` cannot be of the run `meta` (None: nothing)."""
    if result.run_id != meta.run_id:
        return f"run id {result.run_id!r} is not the log's {meta.run_id!r}"
    if result.seed != meta.seed:
        return f"seed {result.seed} is not the run's {meta.seed}"
    if result.policy != meta.policy:
        return f"policy {result.policy!r} is not the run's {meta.policy!r}"
    if result.steps_run > meta.max_steps:
        return f"steps_run {result.steps_run} is past the run's cap of {meta.max_steps}"
    if result.steps is not None and result.steps > result.steps_run:
        return f"steps {result.steps} is past its steps_run {result.steps_run}"
    for robot, step in result.robot_steps.items():
        if not 0 <= robot < meta.robots or step > result.steps_run:
            return f"robot {robot} at step {step} is not of a run of {meta.robots} robots and {result.steps_run} steps"
    return None


def _failure(log: Log, result: RunResult | None, scan: Scan, source: str, record_error: str | None) -> str | None:
    """Why the world did not finish the run (see the module docstring), or None if it did."""
    if record_error is not None:
        return f"result record not trusted ({record_error})"
    if result is not None and result.failed is not None:
        return result.failed
    if source == SOURCE_METADATA:  # the record is the world's word: no event anyone published changes it
        return None if scan.started else "the run never started (no run_started event)"  # (an absence is no forgery)
    if scan.world_killed is not None:
        ev = scan.world_killed
        return f"world killed at step {ev.step}" + (f" ({ev.detail})" if ev.detail else "")
    if scan.final is not None and scan.final.name == "run_failed":
        return f"the world published run_failed at step {scan.final.step}"
    if not scan.started:
        return "the run never started (no run_started event)"
    if result is None:
        if log.truncated:
            return "log cut off before the run's end (no result, no run_finished)"
        if scan.final is not None:  # (run_failed returned above)
            return f"no result, though the world published run_finished at step {scan.final.step}"
        return "no result and no run_finished event (interrupted, or the world died)"
    return None


def _recompute(
    table: LongTable, scan: Scan, scenario: Scenario | None, meta: LoggedRun
) -> tuple[int | None, dict[int, int], float, int]:
    """A result-less log's (steps, robot_steps, final coverage, last step) from its messages.

    Goal: the first step (0: the start) at which each robot's pose is in the goal area
    (needs the scenario), or the world's `goal_reached` for it if earlier; steps is the last
    robot's when every robot not lost at the end got there. Coverage: the first tick whose
    coverage reaches the target ratio.
    """
    coverage_at = scan.coverage_at
    last_step = int(table.step.max()) if len(table) else (max(coverage_at) if coverage_at else 0)
    final_cov = coverage_at[max(coverage_at)] if coverage_at else 0.0
    robot_steps: dict[int, int] = {}
    steps: int | None = None
    if meta.measure == "coverage":
        hits = sorted(s for s, c in coverage_at.items() if c >= meta.target_ratio)
        steps = hits[0] if hits else None
    elif scenario is not None:
        goal = scenario.goal
        for s, r, x, y in zip(table.step, table.robot, table.x_m, table.y_m, strict=True):
            if int(r) not in robot_steps and goal.contains(float(x), float(y)):
                robot_steps[int(r)] = int(s)
        for r, s in scan.reached.items():
            robot_steps[r] = min(s, robot_steps.get(r, s))
        counted = [r for r in range(meta.robots) if r not in scan.lost]
        if counted and all(r in robot_steps for r in counted):
            steps = max(robot_steps[r] for r in counted)
    return steps, dict(sorted(robot_steps.items())), float(final_cov), last_step


def _parameters(meta: LoggedRun, base: Scenario | None) -> dict[str, Any]:
    """The run row's fields that come from the run record."""
    return {
        "run_id": meta.run_id,
        "scenario": meta.scenario,
        "policy": meta.policy,
        "variant": _variant(meta, base),
        "overrides": meta.overrides,
        "seed": meta.seed,
        "robots": meta.robots,
        "max_steps": meta.max_steps,
        "measure": meta.measure,
        "target_ratio": meta.target_ratio,
        "transport": meta.transport,
        "faults": _faults(meta),
        "pace_s": float(meta.config.step_period_s),
        "package_version": meta.package_version,
        "protocol_version": meta.protocol_version,
        "digest": meta.digest,
        "scenario_digest": scenario_digest(meta.config.scenario_toml),
    }


def read_run(path: str | Path, run: int = 0) -> tuple[RunRow, LongTable, Scenario | None]:
    """Read one log into its run row and its slice of the long table.

    Args:
        path: The MCAP log (finished or truncated).
        run: The run index to give it.

    Returns:
        The run row, its long-table rows and its scenario (None if not rebuildable).

    Raises:
        AnalysisError: The file is not an MCAP log or holds no (valid) run metadata.
        OSError: The file cannot be read.
    """
    try:
        log = read_log(path)
    except LogError as exc:
        raise AnalysisError(str(exc)) from None
    meta = _metadata(log)
    base, scenario = _scenarios(meta)
    scan = scan_log(log, meta)
    table = long_table(run, scan)
    result, source, record_error = _logged_result(log, scan, meta)
    failure = _failure(log, result, scan, source, record_error)
    if result is not None:
        steps, robot_steps = result.steps, dict(result.robot_steps)
        final_cov, steps_run, lost = float(result.final_coverage), int(result.steps_run), len(result.robots_lost)
        success = bool(result.success)
    else:
        steps, robot_steps, final_cov, steps_run = _recompute(table, scan, scenario, meta)
        lost, success = len(scan.lost), False
    row = RunRow(
        run=run,
        path=str(path),
        **_parameters(meta, base),
        success=success and failure is None,
        steps=steps,
        robot_steps=robot_steps,
        final_coverage=final_cov,
        steps_run=steps_run,
        robots_lost=lost,
        failure=failure,
        result_source=source,
        truncated=log.truncated,
        bad_payloads=scan.bad,
        error=log.error,
        record_error=record_error,
        groups=meta.config.mix,
    )
    return row, table, scenario


def load_dataset(
    paths: Iterable[str | Path], on_skip: Callable[[str, str], None] | None = None, mix_versions: bool = False
) -> Dataset:
    """Read every log in `paths` into one dataset; unreadable files are skipped, not fatal.

    Logs of one digest (run record but its id, its scenario as its values, and the versions) are one sample run
    more than once: the first finished one (else the first) counts, every other is
    marked `duplicate_of` it. When the logs are of more than one package version, each run's version is
    part of its variant (unless `mix_versions`), so no group mixes them.

    Args:
        paths: MCAP files (e.g. from `orchestrator.log.reader.iter_logs`).
        on_skip: Called with (path, reason) for each file skipped.
        mix_versions: Group runs of different package versions together.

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
    return Dataset(tuple(mark_samples(rows, mix_versions)), LongTable.concat(parts), scenarios, tuple(skipped))
