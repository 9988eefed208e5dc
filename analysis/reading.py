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

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from pvfh_swarm.analysis.errors import AnalysisError
from pvfh_swarm.analysis.samples import mark_samples, scenario_digest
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
    result_from_format2_json,
    result_from_record,
)
from pvfh_swarm.orchestrator.log.reader import Log, LogError, read_log
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import DecodeError, decode
from pvfh_swarm.protocol.messages import Event, Feedback, RunResult, Tick

_FEEDBACK, _TICK, _WORLD_EVENT, _ORCHESTRATOR_EVENT, _WORLD_RESULT = range(5)


@dataclass
class _Scan:
    """What one pass over a log's messages found."""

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
    coverage_at: dict[int, float] = field(default_factory=dict)
    started: bool = False
    final: Event | None = None
    final_result: RunResult | None = None
    world_killed: Event | None = None
    lost: set[int] = field(default_factory=set)
    bad: int = 0
    format2: bool = False
    results: list[RunResult] = field(default_factory=list)

    def add_feedback(self, fb: Feedback) -> None:
        self.step.append(fb.step)
        self.robot.append(fb.robot)
        self.x.append(fb.x)
        self.y.append(fb.y)
        self.heading.append(fb.heading)
        self.executed.append(fb.executed)
        c = fb.contact
        self.contact.append(c is not None)
        self.cx.append(math.nan if c is None else c.x)
        self.cy.append(math.nan if c is None else c.y)
        self.d_star.append(math.nan if c is None else c.d_star)

    def add_event(self, ev: Event) -> None:
        if ev.name == "run_started":
            self.started = True
        elif ev.name in ("run_finished", "run_failed"):
            self.final = ev
            if self.format2 and ev.detail.startswith("{"):  # a log of format 2: the result was the event's detail
                try:
                    self.results.append(result_from_format2_json(ev.detail))
                except Exception:  # not a result (a stray or forged event): the run's end is not known from it
                    return
        elif ev.name == "robot_lost":
            self.lost.add(ev.robot)


def _topics(meta: LoggedRun) -> dict[str, int]:
    """Each key the analysis reads, spelled by `protocol.keys`, to what it carries."""
    run = meta.run_id
    topics = {keys.contact(run, r): _FEEDBACK for r in range(meta.robots)}
    topics[keys.tick(run)] = _TICK
    topics[keys.world_event(run)] = _WORLD_EVENT
    topics[keys.orchestrator_event(run)] = _ORCHESTRATOR_EVENT
    topics[keys.world_result(run)] = _WORLD_RESULT
    return topics


def _scan(log: Log, meta: LoggedRun) -> _Scan:
    """One pass over the messages; poses and commands are skipped (the feedback holds what we need)."""
    scan = _Scan(format2=meta.format == "2")
    kinds = _topics(meta)
    for rec in log.messages:
        kind = kinds.get(rec.topic)
        if kind is None:
            continue
        try:
            msg = decode(rec.payload)
        except DecodeError:
            scan.bad += 1
            continue
        if kind == _FEEDBACK and type(msg) is Feedback:
            scan.add_feedback(msg)
        elif kind == _TICK and type(msg) is Tick:
            scan.coverage_at[msg.step] = msg.coverage
        elif kind == _WORLD_EVENT and type(msg) is Event:
            scan.add_event(msg)
        elif kind == _ORCHESTRATOR_EVENT and type(msg) is Event and msg.name == "world_killed":
            scan.world_killed = msg
        elif kind == _WORLD_RESULT and type(msg) is RunResult:
            scan.results.append(msg)
    distinct = {msgspec.json.encode(r) for r in scan.results}
    scan.final_result = scan.results[-1] if len(distinct) == 1 else None  # two different results: neither
    return scan


def _long_table(run: int, scan: _Scan) -> LongTable:
    step = np.asarray(scan.step, dtype=np.int64)
    robot = np.asarray(scan.robot, dtype=np.int64)
    coverage_at = scan.coverage_at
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
        x_m=np.asarray(scan.x, dtype=np.float64),
        y_m=np.asarray(scan.y, dtype=np.float64),
        heading_rad=np.asarray(scan.heading, dtype=np.float64),
        executed=np.asarray(scan.executed, dtype=np.bool_),
        contact=np.asarray(scan.contact, dtype=np.bool_),
        contact_x_m=np.asarray(scan.cx, dtype=np.float64),
        contact_y_m=np.asarray(scan.cy, dtype=np.float64),
        d_star_m=np.asarray(scan.d_star, dtype=np.float64),
        coverage=coverage,
    )
    if np.all(order[:-1] < order[1:]):
        return t
    return LongTable(**{name: col[order] for name, col in t.columns().items()})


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


def _logged_result(log: Log, scan: _Scan, meta: LoggedRun) -> tuple[RunResult | None, str, str | None]:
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


def _failure(log: Log, result: RunResult | None, scan: _Scan, source: str, record_error: str | None) -> str | None:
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
        return "no result and no run_finished event (interrupted, or the world died)"
    return None


def _recompute(
    table: LongTable, scan: _Scan, scenario: Scenario | None, meta: LoggedRun
) -> tuple[int | None, dict[int, int], float, int]:
    """A result-less log's (steps, robot_steps, final coverage, last step) from its messages.

    Goal: the first step >= 1 at which each robot's pose is in the goal area (needs the
    scenario); steps is the last robot's when every robot not lost got there. Coverage:
    the first tick whose coverage reaches the target ratio.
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
            if s >= 1 and int(r) not in robot_steps and goal.contains(float(x), float(y)):
                robot_steps[int(r)] = int(s)
        expected = meta.robots - len(scan.lost)
        if expected > 0 and len(robot_steps) >= expected:
            steps = max(robot_steps.values())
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
    scan = _scan(log, meta)
    table = _long_table(run, scan)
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
