"""The one-process runner: world engine and every robot's brain in one loop.

No transport at all: the loop hands each robot's feedback to its brain and the
brains' commands to the engine, in the same order and with the same messages
the distributed runtime sends over Zenoh, and gives every message to a sink
(the MCAP recorder) under the same key it would cross the bus on.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from pvfh_swarm.agent.brain import RobotBrain
from pvfh_swarm.orchestrator.foxglove import FoxgloveMirror, MessageObserver, fan_out
from pvfh_swarm.orchestrator.recorder import (
    RESULT_METADATA_NAME,
    SCENARIO_ATTACHMENT,
    SCENARIO_MEDIA_TYPE,
    McapRecorder,
)
from pvfh_swarm.orchestrator.runspec import RunSpec, Sink
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import encode
from pvfh_swarm.protocol.messages import Command, Event, Message
from pvfh_swarm.world.engine import StepOutcome, WorldEngine
from pvfh_swarm.world.result import RunResult, result_json, result_of


def _no_sink(key: str, msg: object) -> None:
    del key, msg


def run_inproc(
    spec: RunSpec,
    sink: Sink | None = None,
    on_step: Callable[[StepOutcome], None] | None = None,
) -> RunResult:
    """Run `spec` to its measure or its step cap in this process.

    Args:
        spec: The run.
        sink: Receives (key, message) for every message, in bus order.
        on_step: Called with each step's outcome (progress display).

    Returns:
        The run's result.
    """
    emit = sink or _no_sink
    run = spec.run_id
    engine = WorldEngine(spec.scenario)
    brains = {r: RobotBrain(r, spec.policy, spec.scenario, spec.seed) for r in engine.live}
    k = _RunKeys(run, engine.live)
    emit(k.world_event, Event(step=0, name="run_started", detail=spec.policy))
    outcome = engine.start()
    while True:
        for fb in outcome.feedbacks:
            emit(k.contact[fb.robot], fb)
        for ev in outcome.events:
            emit(k.world_event, ev)
        emit(k.tick, outcome.tick)
        if on_step is not None:
            on_step(outcome)
        commands: dict[int, Command] = {}
        for fb in outcome.feedbacks:
            reply = brains[fb.robot].on_feedback(fb)
            emit(k.pose[fb.robot], reply.pose)
            for ev in reply.events:
                emit(k.robot_event[fb.robot], ev)
            emit(k.command[fb.robot], reply.command)
            commands[fb.robot] = reply.command
        if engine.done:
            break
        outcome = engine.resolve(commands)
    result = result_of(spec.run_id, spec.policy, spec.seed, engine)
    emit(k.world_event, Event(step=engine.step, name="run_finished", detail=result_json(result)))
    return result


class _RunKeys:
    """Every key of a run, spelled once (by `protocol.keys`) and reused each step."""

    def __init__(self, run: str, robots: list[int]) -> None:
        self.world_event = keys.world_event(run)
        self.tick = keys.tick(run)
        self.contact = {r: keys.contact(run, r) for r in robots}
        self.pose = {r: keys.pose(run, r) for r in robots}
        self.command = {r: keys.command(run, r) for r in robots}
        self.robot_event = {r: keys.robot_event(run, r) for r in robots}


def result_metadata(result: RunResult) -> dict[str, str]:
    """The run's result as an MCAP metadata record (str -> str)."""
    return {k: json.dumps(v) for k, v in result.as_dict().items()}


def run_logged(
    spec: RunSpec,
    path: Path,
    on_step: Callable[[StepOutcome], None] | None = None,
    view: MessageObserver | None = None,
) -> RunResult:
    """`run_inproc` with every message recorded to the MCAP file `path` (and shown by `view`, if given)."""
    attachments = [(SCENARIO_ATTACHMENT, SCENARIO_MEDIA_TYPE, spec.scenario.text.encode("utf-8"))]
    with McapRecorder(path, spec.metadata(), attachments) as rec:
        write = rec.write
        clock = time.time_ns
        mirror = fan_out(FoxgloveMirror(rec, spec.scenario), view)

        def sink(key: str, msg: Message) -> None:
            now = clock()
            write(key, encode(msg), now)
            mirror.on_message(msg, now)

        result = run_inproc(spec, sink, on_step)
        rec.add_metadata(RESULT_METADATA_NAME, result_metadata(result))
    return result
