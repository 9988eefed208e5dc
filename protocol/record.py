"""The world's step record: the robots' traffic handed to the recorder as one publication a step.

The world's process already holds every payload the recorder needs most: each
robot's answers come to it on the pose keys, and it sends each robot's feedback
on the contact keys. A recorder subscribed to those keys as well would have the
world's router deliver every one of them a second time, two crossings per robot
and step. Instead the world keeps what it took in and sent, with the time of
each (nanoseconds since the epoch, its own clock), and publishes it as one
`StepRecord` on `pvfh/<run>/world/record` just before the step's events and
tick; the recorder writes each entry to the log under its own key and time, as
if it had heard it itself, and never writes the record. The log's format does
not change; what a log holds of those two keys is what the world received and
sent (a payload someone else put on a robot's contact key is not in it).

A record is msgpack: an array ``[v, [[key, time_ns, payload], ...]]``, `v` =
`RECORD_VERSION`. One holds at most `MAX_ENTRIES` entries: a world that has
more to hand over (a flood of forged answers) publishes a record early. A
recorder takes only the entries on a robot's pose or contact key of its run.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import Annotated, Final

import msgspec
from msgspec import Meta, Struct

from pvfh_swarm.protocol import keys

RECORD_VERSION: Final = 1
"""Version of the record's layout (`v`)."""
MAX_ENTRIES: Final = 4096
"""Most entries in one record; a world with more publishes the ones it has first."""
MAX_RECORD_BYTES: Final = 8 << 20
"""Largest record payload a recorder decodes."""
FLUSH_BYTES: Final = 1 << 20
"""A world whose record holds this many payload bytes publishes it before the step ends."""

MAX_KEY_CHARS: Final = 256
"""Longest key of an entry a recorder takes."""

Entry = tuple[str, int, bytes]
"""(key, the world's time in ns since the epoch, payload)."""


class StepRecord(Struct, frozen=True, forbid_unknown_fields=True, array_like=True, gc=False):
    """What the world took in on the robots' pose keys and sent on their contact keys since its last record."""

    v: int
    entries: Annotated[tuple[Entry, ...], Meta(max_length=MAX_ENTRIES)]


class RecordError(ValueError):
    """A record that is not one (it is written to the log as it came)."""


_ENCODE: Final = msgspec.msgpack.Encoder().encode
_DECODE: Final = msgspec.msgpack.Decoder(StepRecord).decode


def decode_record(payload: bytes, run: str) -> tuple[list[Entry], int]:
    """The entries of a record for `run` that are on a pose or contact key of it, and how many are not.

    An entry on any other key (a payload the world got on a key its `robot/*/pose` subscription
    matches, but which names no robot: the world refuses it too) is left out and counted.

    Raises:
        RecordError: Not a record: not msgpack of its layout, another version, too many entries.
    """
    if len(payload) > MAX_RECORD_BYTES:
        raise RecordError(f"a record of {len(payload)} bytes is over {MAX_RECORD_BYTES}")
    try:
        record = _DECODE(payload)
    except msgspec.DecodeError as exc:
        raise RecordError(f"not a step record: {exc}") from None
    if record.v != RECORD_VERSION:
        raise RecordError(f"record version {record.v}, this recorder reads {RECORD_VERSION}")
    taken = [e for e in record.entries if _robots_key(e[0], run)]
    return taken, len(record.entries) - len(taken)


@functools.lru_cache(maxsize=8192)
def _robots_key(key: str, run: str) -> bool:
    if len(key) > MAX_KEY_CHARS:
        return False
    parsed = keys.parse(key)
    return parsed is not None and parsed.run == run and parsed.kind in (keys.Kind.POSE, keys.Kind.FEEDBACK)


class RecordBuffer:
    """The world's side: entries kept until `flush` publishes them (the caller serialises calls).

    Args:
        publish: Sends one encoded record (the world's publication on its record key).
        clock: The entries' time, ns since the epoch.
    """

    def __init__(self, publish: Callable[[bytes], None], clock: Callable[[], int] = time.time_ns) -> None:
        self.publish = publish
        self.clock = clock
        self.entries: list[Entry] = []
        self.size = 0

    def add(self, key: str, payload: bytes) -> None:
        """Keep one payload taken in or sent on `key`, stamped now."""
        self.entries.append((key, self.clock(), payload))
        self.size += len(payload)
        if len(self.entries) >= MAX_ENTRIES or self.size >= FLUSH_BYTES:
            self.flush()

    def flush(self) -> None:
        """Publish what is kept, if anything."""
        if self.entries:
            entries, self.entries, self.size = self.entries, [], 0
            self.publish(_ENCODE(StepRecord(RECORD_VERSION, tuple(entries))))
