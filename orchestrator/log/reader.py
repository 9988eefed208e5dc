"""Read a run's MCAP log, salvaging whatever a killed or cut-off recorder left on disk.

`read_log` walks the file's data section record by record and returns every metadata
record, attachment and message in it. A finished log (data section end, footer and
closing magic present) comes back with ``truncated=False``. Anything else that still
starts with the MCAP magic (recorder SIGKILLed, disk full, file copied while being
written, cut at any byte) is salvaged: the walk stops at the first incomplete or corrupt
record and keeps everything before it, i.e. the metadata and attachments (which
`orchestrator.log.recorder.McapRecorder` writes first) and every complete chunk's messages.
A chunk is kept whole or not at all, so salvaged messages are always a prefix (per
channel) of what the recorder wrote.

Why not the mcap library's reader for finished files: it reaches the same records
through the summary index, but builds a record object per message and, in log-time
order, a heap entry per message. On a 200 000-message recorder log (20 keys, 32 KiB
chunks) this walk takes about 0.6 s against its 1.7 s in file order and 3.2 s in log-time
order, and it is one code path for finished and salvaged files alike. The tests check
that both readers agree on finished files.

Payloads are returned as raw bytes with their channel's message encoding; decoding
(msgpack for bus traffic) is the caller's business.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from operator import attrgetter
from pathlib import Path

from mcap.opcode import Opcode

MAGIC = b"\x89MCAP0\r\n"
"""The 8 bytes every MCAP file starts and ends with."""

_RECORD_PREFIX = struct.Struct("<BQ")  # opcode, record length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start time, end time, uncompressed size, uncompressed crc
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, crc
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_ATTACHMENT_TIMES = struct.Struct("<QQ")  # log time, create time
_RECORD_PREFIX_SIZE = _RECORD_PREFIX.size
_MESSAGE_HEAD_SIZE = _MESSAGE_HEAD.size
_OP_MESSAGE = int(Opcode.MESSAGE)
_OP_CHANNEL = int(Opcode.CHANNEL)
_OP_SCHEMA = int(Opcode.SCHEMA)
_OP_CHUNK = int(Opcode.CHUNK)
_OP_METADATA = int(Opcode.METADATA)
_OP_ATTACHMENT = int(Opcode.ATTACHMENT)
_OP_HEADER = int(Opcode.HEADER)
_OP_DATA_END = int(Opcode.DATA_END)
_OP_FOOTER = int(Opcode.FOOTER)
_UNCHUNKED = frozenset({_OP_MESSAGE, _OP_CHANNEL, _OP_SCHEMA})
_END_OF_DATA = frozenset({_OP_DATA_END, _OP_FOOTER})

_by_log_time = attrgetter("log_time_ns")


class LogError(ValueError):
    """The file is not an MCAP log at all (empty, or does not start with the MCAP magic)."""


@dataclass(frozen=True, slots=True)
class LogRecord:
    """One recorded message.

    Attributes:
        topic: The channel's topic (for bus traffic, the key expression).
        log_time_ns: When the recorder received it, ns since the Unix epoch.
        payload: The raw payload bytes.
        encoding: The channel's message encoding, e.g. ``"msgpack"``.
    """

    topic: str
    log_time_ns: int
    payload: bytes
    encoding: str


@dataclass(frozen=True)
class Log:
    """Everything read from one MCAP file.

    Attributes:
        path: The file.
        metadata: Every metadata record, by name (a later record of the same name wins).
        attachments: Every attachment's data, by name (a later one of the same name wins).
        messages: All messages in log-time order; messages with equal log times stay in
            file order (the order of the mcap reader's ``log_time_order=True``).
        truncated: True when the file did not end properly (no data section end,
            footer or closing magic, or a corrupt record before them) and was salvaged.
        error: Why the file counts as truncated and where reading stopped, or None.
    """

    path: Path
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    messages: list[LogRecord] = field(default_factory=list)
    truncated: bool = False
    error: str | None = None


def read_log(path: str | os.PathLike[str]) -> Log:
    """Read an MCAP log, salvaging a truncated or corrupt one instead of failing.

    Args:
        path: The ``.mcap`` file.

    Returns:
        The log; ``truncated`` says whether it had to be salvaged.

    Raises:
        LogError: If the file is empty or does not start with the MCAP magic.
        OSError: If the file cannot be opened or read.
    """
    path = Path(path)
    data = path.read_bytes()
    if data[: len(MAGIC)] != MAGIC:
        what = "is empty" if not data else f"starts with {data[: len(MAGIC)]!r}"
        raise LogError(f"{path}: not an MCAP file ({what}, expected magic {MAGIC!r})")
    return _scan(path, data)


def iter_logs(paths: Iterable[str | os.PathLike[str]]) -> Iterator[Path]:
    """Yield every ``*.mcap`` file among `paths` and under the folders among them, sorted.

    Args:
        paths: Files and folders. A file is yielded whatever its suffix; a folder is
            searched recursively for ``*.mcap``.

    Yields:
        Each file once, in sorted order.

    Raises:
        FileNotFoundError: If a path does not exist.
    """
    found: set[Path] = set()
    for item in paths:
        p = Path(item)
        if p.is_dir():
            found.update(f for f in p.rglob("*.mcap") if f.is_file())
        elif p.is_file():
            found.add(p)
        else:
            raise FileNotFoundError(f"no such file or folder: {p}")
    yield from sorted(found)


class _Corrupt(Exception):
    """A record that is cut short or does not parse: the walk stops before it."""


@dataclass(slots=True)
class _Channel:
    topic: str
    encoding: str


def _scan(path: Path, data: bytes) -> Log:
    """Walk the data section of `data` (which starts with the magic), stopping at a bad record."""
    size = len(data)
    channels: dict[int, _Channel] = {}
    messages: list[LogRecord] = []
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    pos = len(MAGIC)
    error: str | None
    while True:
        if pos == size:
            error = f"file ends after the last complete record, at byte {pos}"
            break
        if pos + _RECORD_PREFIX_SIZE > size:
            error = f"record header at byte {pos} is cut off at byte {size}"
            break
        opcode, length = _RECORD_PREFIX.unpack_from(data, pos)
        body = pos + _RECORD_PREFIX_SIZE
        end = body + length
        if end > size:
            error = f"record (opcode {opcode:#04x}) at byte {pos} runs to byte {end}, file has {size}"
            break
        try:
            if opcode == _OP_CHUNK:
                _read_chunk(data, body, end, channels, messages)
            elif opcode in _UNCHUNKED:
                # Unchunked files keep these in the data section itself.
                _read_records(data, pos, end, channels, messages)
            elif opcode == _OP_METADATA:
                name, values = _read_metadata(data, body, end)
                metadata[name] = values
            elif opcode == _OP_ATTACHMENT:
                name, blob = _read_attachment(data, body, end)
                attachments[name] = blob
            elif opcode == _OP_HEADER and pos != len(MAGIC):
                raise _Corrupt("a second header")
            elif opcode in _END_OF_DATA:
                error = _check_end(data)
                break
            # Message indexes and any unknown records are skipped.
        except _Corrupt as exc:
            error = f"record (opcode {opcode:#04x}) at byte {pos} is corrupt: {exc}"
            break
        pos = end
    messages.sort(key=_by_log_time)
    return Log(
        path=path,
        metadata=metadata,
        attachments=attachments,
        messages=messages,
        truncated=error is not None,
        error=error,
    )


def _check_end(data: bytes) -> str | None:
    """None if `data` ends in a footer record and the magic, else what is wrong."""
    tail = len(data) - len(MAGIC) - _FOOTER.size
    if tail < len(MAGIC) or data[-len(MAGIC) :] != MAGIC:
        return "data section complete, but summary, footer or closing magic is cut off"
    opcode, length, _summary, _offsets, _crc = _FOOTER.unpack_from(data, tail)
    if opcode != _OP_FOOTER or length != _FOOTER.size - _RECORD_PREFIX_SIZE:
        return "data section complete, but no footer before the closing magic"
    return None


def _read_chunk(data: bytes, pos: int, end: int, channels: dict[int, _Channel], out: list[LogRecord]) -> None:
    """Append the messages of the chunk record body at ``data[pos:end]``, all or none."""
    _need(pos + _CHUNK_HEAD.size, end)
    _start, _end, uncompressed_size, crc = _CHUNK_HEAD.unpack_from(data, pos)
    compression, pos = _string(data, pos + _CHUNK_HEAD.size, end)
    _need(pos + 8, end)
    (records_size,) = _U64.unpack_from(data, pos)
    pos += 8
    records_end = pos + records_size
    _need(records_end, end)
    if compression:
        buf = _decompress(compression, memoryview(data)[pos:records_end], uncompressed_size)
        pos, records_end = 0, len(buf)
    else:
        buf = data
    if records_end - pos != uncompressed_size:
        raise _Corrupt(f"chunk holds {records_end - pos} bytes, its header says {uncompressed_size}")
    if crc != 0 and zlib.crc32(memoryview(buf)[pos:records_end]) != crc:
        raise _Corrupt("chunk CRC mismatch")
    # Parse into scratch copies so that a chunk that fails half way adds nothing.
    scratch_channels = dict(channels)
    scratch: list[LogRecord] = []
    _read_records(buf, pos, records_end, scratch_channels, scratch)
    channels.update(scratch_channels)
    out.extend(scratch)


def _read_records(buf: bytes, pos: int, end: int, channels: dict[int, _Channel], out: list[LogRecord]) -> None:
    """Append the messages among the records at ``buf[pos:end]``, learning channels on the way."""
    unpack_prefix = _RECORD_PREFIX.unpack_from
    unpack_message = _MESSAGE_HEAD.unpack_from
    prefix_size = _RECORD_PREFIX_SIZE
    head_size = _MESSAGE_HEAD_SIZE
    append = out.append
    get_channel = channels.get
    while pos < end:
        if pos + prefix_size > end:
            raise _Corrupt(f"record header at byte {pos} runs past {end}")
        opcode, length = unpack_prefix(buf, pos)
        body = pos + prefix_size
        pos = body + length
        if pos > end:
            raise _Corrupt(f"record at byte {body - prefix_size} runs past {end}")
        if opcode == _OP_MESSAGE:
            if length < head_size:
                raise _Corrupt(f"message record of {length} bytes")
            channel_id, _sequence, log_time, _publish_time = unpack_message(buf, body)
            channel = get_channel(channel_id)
            if channel is None:
                raise _Corrupt(f"message on unknown channel {channel_id}")
            append(LogRecord(channel.topic, log_time, buf[body + head_size : pos], channel.encoding))
        elif opcode == _OP_CHANNEL:
            _need(body + 4, pos)
            (channel_id,) = _U16.unpack_from(buf, body)
            topic, p = _string(buf, body + 4, pos)
            encoding, _p = _string(buf, p, pos)
            channels[channel_id] = _Channel(topic, encoding)
        # Schemas are not needed to return raw payloads; other records are skipped.


def _read_metadata(buf: bytes, pos: int, end: int) -> tuple[str, dict[str, str]]:
    name, pos = _string(buf, pos, end)
    return name, _string_map(buf, pos, end)


def _read_attachment(buf: bytes, pos: int, end: int) -> tuple[str, bytes]:
    start = pos
    _need(pos + _ATTACHMENT_TIMES.size, end)
    pos += _ATTACHMENT_TIMES.size
    name, pos = _string(buf, pos, end)
    _media_type, pos = _string(buf, pos, end)
    _need(pos + 8, end)
    (size,) = _U64.unpack_from(buf, pos)
    pos += 8
    _need(pos + size + 4, end)
    blob = buf[pos : pos + size]
    (crc,) = _U32.unpack_from(buf, pos + size)
    if crc != 0 and zlib.crc32(memoryview(buf)[start : pos + size]) != crc:
        raise _Corrupt(f"attachment {name!r} CRC mismatch")
    return name, blob


def _string_map(buf: bytes, pos: int, end: int) -> dict[str, str]:
    _need(pos + 4, end)
    (size,) = _U32.unpack_from(buf, pos)
    pos += 4
    map_end = pos + size
    _need(map_end, end)
    out: dict[str, str] = {}
    while pos < map_end:
        key, pos = _string(buf, pos, map_end)
        value, pos = _string(buf, pos, map_end)
        out[key] = value
    return out


def _string(buf: bytes, pos: int, end: int) -> tuple[str, int]:
    """The u32-length-prefixed UTF-8 string at `pos`, and the position after it."""
    _need(pos + 4, end)
    (size,) = _U32.unpack_from(buf, pos)
    pos += 4
    _need(pos + size, end)
    try:
        return str(buf[pos : pos + size], "utf-8"), pos + size
    except UnicodeDecodeError as exc:
        raise _Corrupt(f"string at byte {pos} is not UTF-8") from exc


def _need(position: int, end: int) -> None:
    if position > end:
        raise _Corrupt(f"field runs to byte {position}, past the end of its record at {end}")


def _decompress(compression: str, data: memoryview, uncompressed_size: int) -> bytes:
    """Decompress a chunk's records (zstd and lz4 need their optional packages)."""
    try:
        if compression == "zstd":
            import zstandard

            out: bytes = zstandard.ZstdDecompressor().decompress(data, max_output_size=uncompressed_size)
            return out
        if compression == "lz4":
            import lz4.frame  # type: ignore[import-untyped]

            out = lz4.frame.decompress(data)
            return out
    except ImportError as exc:
        raise _Corrupt(f"chunk compression {compression!r} needs the {exc.name} package") from exc
    except Exception as exc:  # each decompressor raises its own error type
        raise _Corrupt(f"chunk does not decompress as {compression}: {exc}") from exc
    raise _Corrupt(f"unknown chunk compression {compression!r}")
