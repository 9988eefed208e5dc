"""One pass over a run log's messages: what the analyser reads of them (`Scan`) and the long table.

Messages are matched to their exact keys (`protocol.keys`, from the run id): each
robot's feedback (its pose after each step, its contact), the ticks (coverage), the
world's events and result messages, the orchestrator's `world_killed`. Poses and
commands are skipped: the feedback holds what the tables need. A payload that does not
decode is counted (`Scan.bad`), never read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import msgspec
import numpy as np

from pvfh_swarm.analysis.tables import LongTable
from pvfh_swarm.orchestrator.log.format import LoggedRun, result_from_format2_json
from pvfh_swarm.orchestrator.log.reader import Log
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import DecodeError, decode
from pvfh_swarm.protocol.messages import Event, Feedback, RunResult, Tick

_FEEDBACK, _TICK, _WORLD_EVENT, _ORCHESTRATOR_EVENT, _WORLD_RESULT = range(5)


@dataclass
class Scan:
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
    reached: dict[int, int] = field(default_factory=dict)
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
        elif ev.name == "robot_respawned":
            self.lost.discard(ev.robot)  # lost at the end: only those that did not come back
        elif ev.name == "goal_reached":
            self.reached.setdefault(ev.robot, ev.step)  # (the step a robot got there and was lost has no feedback)


def _topics(meta: LoggedRun) -> dict[str, int]:
    """Each key the analysis reads, spelled by `protocol.keys`, to what it carries."""
    run = meta.run_id
    topics = {keys.contact(run, r): _FEEDBACK for r in range(meta.robots)}
    topics[keys.tick(run)] = _TICK
    topics[keys.world_event(run)] = _WORLD_EVENT
    topics[keys.orchestrator_event(run)] = _ORCHESTRATOR_EVENT
    topics[keys.world_result(run)] = _WORLD_RESULT
    return topics


def scan_log(log: Log, meta: LoggedRun) -> Scan:
    """One pass over the messages; poses and commands are skipped (the feedback holds what we need)."""
    scan = Scan(format2=meta.format == "2")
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


def long_table(run: int, scan: Scan) -> LongTable:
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


__all__ = ["Scan", "long_table", "scan_log"]
