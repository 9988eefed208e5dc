"""MCAP recorder: every payload the observer hands it, written to disk as it arrives.

One MCAP channel per key expression (topic = the key). Bus payloads are msgpack, so a
channel created on first sight of a key has message encoding `MESSAGE_ENCODING` and no
schema (schema id 0, which MCAP allows for self-describing encodings). Channels with
another encoding and a schema (e.g. JSON with a Foxglove JSON schema) are declared up
front with `McapRecorder.add_channel` and then written with the same `write`.

Crash safety: the run's parameters (metadata record `format.RUN_METADATA`) and attachments
are written straight after the header, outside any chunk, before the first message, so
even a log cut after a few hundred bytes still says what run it was. Messages are
grouped in small chunks (`DEFAULT_CHUNK_SIZE`, no compression); the file is opened
unbuffered, so each chunk reaches the operating system as soon as the mcap writer
emits it. A SIGKILLed recorder therefore loses at most the chunk in progress;
`orchestrator.log.reader.read_log` salvages the rest. (The data is in the OS page cache, not
necessarily on the platter: a power cut can lose more; we do not fsync per chunk.)
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Self, cast

from mcap.writer import CompressionType

from pvfh_swarm.orchestrator.log.fastwriter import FastWriter
from pvfh_swarm.orchestrator.log.format import RUN_METADATA

MESSAGE_ENCODING = "msgpack"
"""Message encoding of every bus channel (as `mcap.well_known.MessageEncoding.MessagePack`)."""
PROFILE = "pvfh"
"""MCAP header profile of our logs."""
DEFAULT_CHUNK_SIZE = 32 * 1024
"""Chunk size in bytes: small, so a killed recorder loses little."""
LIBRARY = "pvfh-swarm recorder"
"""Header `library` field."""


@dataclass(frozen=True, slots=True)
class ChannelSchema:
    """A schema for a channel whose messages are not self-describing.

    Attributes:
        name: Schema name, e.g. ``"foxglove.PosesInFrame"``.
        encoding: Schema encoding, e.g. ``"jsonschema"``.
        data: The schema itself.
    """

    name: str
    encoding: str
    data: bytes


class _WriteThroughFile:
    """A binary sink whose `write` hands every byte to the OS before it returns.

    The mcap writer emits whole records (a chunk, its message indexes, a metadata
    record) in one `write` call, so nothing complete is ever left in a user-space
    buffer. Deliberately not an `io.RawIOBase`: the mcap writer would wrap one in a
    `BufferedWriter` again.
    """

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._position = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        total = len(view)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]
        self._position += total
        return total

    def tell(self) -> int:
        return self._position

    def flush(self) -> None:
        """Nothing to do: there is no user-space buffer."""

    def close(self) -> None:
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            os.close(fd)


class McapRecorder:
    """Writes bus payloads to an MCAP file, one channel per key; safe to call from many threads.

    Args:
        path: File to create (truncated if it exists).
        metadata: The run's parameters, written as metadata record `format.RUN_METADATA`.
        attachments: ``(name, media_type, data)`` triples, e.g. the scenario TOML under
            `SCENARIO_ATTACHMENT`, written right after the metadata.
        chunk_size: Chunk size in bytes; a killed recorder loses at most about this much.

    Example:
        >>> with McapRecorder(path, {"seed": "7"}) as rec:  # doctest: +SKIP
        ...     rec.write("pvfh/r1/robot/0/pose", payload, log_time_ns=time.time_ns())
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        metadata: Mapping[str, str],
        attachments: Sequence[tuple[str, str, bytes]] = (),
        chunk_size: int = DEFAULT_CHUNK_SIZE,
    ) -> None:
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be > 0 bytes, got {chunk_size}")
        self._path = Path(path)
        self._lock = threading.Lock()
        self._channels: dict[str, int] = {}
        self._channel_kinds: dict[str, tuple[str, ChannelSchema | None]] = {}
        self._schemas: dict[ChannelSchema, int] = {}
        self._messages_written = 0
        self._last_log_time_ns = 0
        self._closed = False
        self._failure: OSError | None = None
        self._file = _WriteThroughFile(self._path)
        try:
            self._writer = FastWriter(
                cast(IO[bytes], self._file),  # duck-typed: write, tell, flush, close
                chunk_size=chunk_size,
                compression=CompressionType.NONE,
            )
            self._writer.start(profile=PROFILE, library=LIBRARY)
            # Metadata and attachments are written outside chunks, directly at the
            # current file position: here, right after the header.
            self._writer.add_metadata(RUN_METADATA, _str_map(RUN_METADATA, metadata))
            now_ns = time.time_ns()
            for name, media_type, data in attachments:
                self._writer.add_attachment(
                    create_time=now_ns, log_time=now_ns, name=name, media_type=media_type, data=data
                )
        except BaseException:
            self._file.close()
            raise

    @property
    def path(self) -> Path:
        """The file being written."""
        return self._path

    @property
    def messages_written(self) -> int:
        """How many messages `write` has accepted so far."""
        return self._messages_written

    @property
    def closed(self) -> bool:
        """Whether `close` has been called."""
        return self._closed

    def add_channel(
        self,
        topic: str,
        message_encoding: str = MESSAGE_ENCODING,
        schema: ChannelSchema | None = None,
        metadata: Mapping[str, str] | None = None,
    ) -> int:
        """Declare the channel for `topic` before its first `write`, and return its id.

        Keys written without a declaration get a schemaless `MESSAGE_ENCODING` channel.
        Declaring the same topic again with the same encoding and schema is a no-op.

        Args:
            topic: The channel's topic (for bus traffic, the key expression).
            message_encoding: How payloads are encoded, e.g. ``"msgpack"`` or ``"json"``.
            schema: The payloads' schema, or None for self-describing payloads.
            metadata: Channel metadata (str -> str).

        Returns:
            The MCAP channel id.

        Raises:
            ValueError: If `topic` already has a channel with another encoding or schema.
            RuntimeError: If the recorder is closed or an earlier write failed.
            OSError: If the file cannot be written (see `write`).
        """
        with self._lock:
            self._check_open()
            if topic in self._channels:
                known = self._channel_kinds[topic]
                if known != (message_encoding, schema):
                    raise ValueError(
                        f"channel {topic!r} already exists with encoding/schema {known!r}, "
                        f"not {(message_encoding, schema)!r}"
                    )
                return self._channels[topic]
            try:
                return self._register(topic, message_encoding, schema, metadata)
            except OSError as exc:
                self._failure = exc
                raise

    def write(self, key: str, payload: bytes, log_time_ns: int) -> None:
        """Record one payload on the channel of `key`, creating a msgpack channel on first sight.

        Args:
            key: Key expression (topic) the payload arrived on.
            payload: The raw payload bytes, stored as they are.
            log_time_ns: When the recorder received it, in ns since the Unix epoch (also
                its publish time in the file).

        Raises:
            RuntimeError: If the recorder is closed or an earlier write failed.
            OSError: If the file cannot be written (e.g. disk full). The recorder then
                stops: later calls raise RuntimeError, and the file stays a truncated
                log, which `orchestrator.log.reader.read_log` salvages.
        """
        self.write_entries(((key, log_time_ns, payload),))

    def write_entries(self, entries: Iterable[tuple[str, int, bytes]]) -> None:
        """`write` for each (key, log time in ns, payload) in turn, under one hold of the lock.

        What a step record hands over (`protocol.record.Entry`): a lock taken, and a
        call made, once a record and not once a payload. A failure stops where it
        happened; the entries before it are written. Raises as `write` does.
        """
        with self._lock:
            self._check_open()
            channels, last = self._channels, self._last_log_time_ns
            batch: list[tuple[int, int, bytes]] = []
            try:
                try:
                    for key, log_time_ns, payload in entries:
                        channel_id = channels.get(key)
                        if channel_id is None:  # a channel's record goes after the messages before it
                            before, batch = batch, []
                            self._add(before)
                            channel_id = self._register(key, MESSAGE_ENCODING, None, None)
                        # Log times never go backwards in the file (the wall clock may step, and
                        # callers stamp before taking the lock), so log-time order is write order.
                        if log_time_ns > last:
                            last = log_time_ns
                        batch.append((channel_id, last, payload))
                finally:  # also when an entry (or the iterable) fails: the ones before it are written
                    self._add(batch)
            except OSError as exc:
                self._failure = exc
                raise
            finally:
                self._last_log_time_ns = last

    def add_metadata(self, name: str, mapping: Mapping[str, str]) -> None:
        """Write a metadata record now, after every message written so far, e.g. `format.RESULT_METADATA`.

        The chunk in progress is finished first (the mcap writer would keep it open and
        put the record before it), so a log holding the result record holds every message
        written before it, whatever cuts the file later. Works at any time until `close`;
        after `close` the file is finished and this raises.

        Args:
            name: Record name; readers key metadata by it.
            mapping: The values (str -> str).

        Raises:
            TypeError: If a key or value is not a str.
            RuntimeError: If the recorder is closed or an earlier write failed.
            OSError: If the file cannot be written (see `write`).
        """
        data = _str_map(name, mapping)
        with self._lock:
            self._check_open()
            try:
                self._writer.flush()  # type: ignore[no-untyped-call]  # the chunk in progress, then the record
                self._writer.add_metadata(name, data)
            except OSError as exc:
                self._failure = exc
                raise

    def close(self) -> None:
        """Finish the chunk in progress, write the summary and footer, and close the file.

        Idempotent. Later `write`, `add_channel` and `add_metadata` calls raise. After a
        write error the file is only closed, not finished: it stays a truncated log, and
        appending a summary behind a half-written record would not make it a valid one.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                if self._failure is None:
                    self._writer.finish()  # type: ignore[no-untyped-call]
            finally:
                self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # --- internals (called with the lock held) ---

    def _add(self, batch: list[tuple[int, int, bytes]]) -> None:
        """Write (channel id, log time, payload) messages in one writer call; count those written (lock held)."""
        try:
            self._writer.add_messages(batch)
        finally:
            self._messages_written += self._writer.added

    def _register(
        self,
        topic: str,
        message_encoding: str,
        schema: ChannelSchema | None,
        metadata: Mapping[str, str] | None,
    ) -> int:
        schema_id = 0
        if schema is not None:
            schema_id = self._schemas.get(schema, 0)
            if schema_id == 0:
                schema_id = self._writer.register_schema(schema.name, schema.encoding, schema.data)
                self._schemas[schema] = schema_id
        channel_id: int = self._writer.register_channel(
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=_str_map(f"channel {topic}", metadata) if metadata else {},
        )
        self._channels[topic] = channel_id
        self._channel_kinds[topic] = (message_encoding, schema)
        return channel_id

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"recorder for {self._path} is closed")
        if self._failure is not None:
            raise RuntimeError(
                f"recorder for {self._path} stopped after a write error: {self._failure}"
            ) from self._failure


def _str_map(name: str, mapping: Mapping[str, str]) -> dict[str, str]:
    """Copy `mapping`, insisting on str keys and values (MCAP metadata is str -> str)."""
    out: dict[str, str] = {}
    for key, value in mapping.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise TypeError(
                f"metadata {name!r}: keys and values must be str, got {key!r}: {value!r} "
                "(convert numbers with str() or json.dumps)"
            )
        out[key] = value
    return out
