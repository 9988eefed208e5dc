"""The Foxglove channels of every log: what `orchestrator.view.scene` builds, written as JSON into the MCAP.

Beside the msgpack channels (the bus traffic, as it crossed), the recorder
writes the channels of `orchestrator.view.channels.CHANNELS` (JSON messages with
Foxglove's well-known schema names and compact JSON Schemas), so a log opened
in Foxglove shows the swarm, and looks like the live view (`--view`, which logs
the same frames, byte for byte, on a Foxglove WebSocket server). No
foxglove-sdk here: every log has these channels, with or without the `view`
extra. How to open a log: `docs/FOXGLOVE.md`.

One difference from the live view: the file holds the coverage grid every
`FILE_COVERAGE_EVERY` steps and at the last step (`finish`), not every step:
every step, it would weigh as much as the rest of the channels.
"""

from __future__ import annotations

from collections.abc import Callable

from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.orchestrator.log.recorder import ChannelSchema, McapRecorder
from pvfh_swarm.orchestrator.view.channels import (
    CHANNELS,
    JSON_ENCODING,
    MAP_TOPIC,
    ROBOTS_TOPIC,
    SCENE_TOPIC,
    SCHEMA_ENCODING,
)
from pvfh_swarm.orchestrator.view.scene import Frame, SceneBuilder
from pvfh_swarm.protocol.messages import Message

__all__ = [
    "FILE_COVERAGE_EVERY",
    "MAP_TOPIC",
    "ROBOTS_TOPIC",
    "SCENE_TOPIC",
    "FoxgloveMirror",
    "fan_out",
]

FILE_COVERAGE_EVERY = 10
"""The log holds the coverage grid at every step that is a multiple of this."""


class FoxgloveMirror:
    """Writes the Foxglove channels of a run from the run's own messages.

    Call `on_message` with every decoded message in bus order (the
    recorder's thread); the frames of a step are written when its tick
    arrives, stamped with the tick's log time.
    """

    def __init__(self, rec: McapRecorder, scenario: Scenario, *, coverage_every: int = FILE_COVERAGE_EVERY) -> None:
        self.rec = rec
        self.scenario = scenario
        self.builder = SceneBuilder(scenario, coverage_every=coverage_every)
        for spec in CHANNELS:
            rec.add_channel(spec.topic, JSON_ENCODING, ChannelSchema(spec.schema_name, SCHEMA_ENCODING, spec.schema))

    def on_message(self, msg: Message, log_time_ns: int) -> None:
        """Take one message of the run."""
        self._write(self.builder.on_message(msg, log_time_ns))

    def finish(self) -> None:
        """The run is over: write the last step's coverage grid if the file lacks it."""
        self._write(self.builder.final_frames())

    def _write(self, frames: list[Frame]) -> None:
        if frames:  # a step's frames under one hold of the recorder's lock
            self.rec.write_entries([(frame.topic, frame.log_time_ns, frame.payload()) for frame in frames])


def fan_out(*mirrors: Callable[[Message, int], None] | None) -> Callable[[Message, int], None]:
    """One callable that hands each (message, log time) to every one of `mirrors` in turn (None ones left out)."""
    present = tuple(m for m in mirrors if m is not None)
    if len(present) == 1:
        return present[0]

    def each(msg: Message, log_time_ns: int) -> None:
        for mirror in present:
            mirror(msg, log_time_ns)

    return each
