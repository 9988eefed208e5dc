"""`mcap`'s Writer with a faster message path: the same bytes, a fifth of the Python per message.

`mcap.writer.Writer.add_message` spends some 25 Python calls on one message: a
`Message` dataclass, the statistics, the chunk's index entry, then the record
written field by field (a `struct.pack` per field, a length placeholder sought
back and patched). A recorder writes two messages per robot and step, so that
path was most of a log's cost (docs/PERFORMANCE.md). `FastWriter.add_message`
does the same bookkeeping on the Writer's own state and writes the record with
one `struct.pack` of its fixed fields (and a chunk's message indexes with one
per index, not two per message): the file is byte for byte the one the
stock Writer makes (`tests/test_fastwriter.py` checks it against the stock
Writer, so an `mcap` release that changes what a message writes fails there).
`FastWriter.add_messages` takes a batch (a step record's entries, a step's
Foxglove frames) and reads the Writer's state once for it, not once a message.
A full chunk is finished by a short path too (uncompressed, without a
data-section CRC, as the recorder writes): the chunk record packed once and
written with one call, its message indexes (kept flat) packed one a channel.

It relies on the Writer's private state (the statistics, the chunk builder and
its `BytesIO`), so it is taken only with the `mcap` releases it was checked
against (`CHECKED_MCAP`) and a chunked Writer; any other takes the stock path,
slower and the same.
"""

from __future__ import annotations

import io
import itertools
import struct
import zlib
from collections.abc import Sequence
from typing import Any

import mcap
from mcap.data_stream import RecordBuilder
from mcap.records import ChunkIndex, MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

CHECKED_MCAP = ("1.6.",)
"""Version prefixes of the `mcap` releases whose Writer internals the fast path was checked against."""

_MESSAGE = struct.Struct("<BQHIQQ")
"""A Message record's opcode, length and fixed fields: channel id, sequence, log and publish time."""
_MESSAGE_OPCODE = 0x05
_MESSAGE_FIXED = 2 + 4 + 8 + 8
"""Bytes of a Message record's content before its data."""
_INDEX = struct.Struct("<BQHI")
"""A Message Index record's opcode, length, channel id and the byte length of its entries."""
_INDEX_OPCODE = 0x07
_CHUNK = struct.Struct("<BQQQQIIQ")
"""An uncompressed Chunk record's opcode, length, times, size, CRC, empty compression name and data length."""
_CHUNK_OPCODE = 0x06


class _Entries(list):  # type: ignore[type-arg]
    """A message index's entries kept flat: log time, offset, log time, offset, ...

    `append` takes the stock (log time, offset) pair, so the stock Writer's own path (`fast`
    switched off, or its `add_message` called) adds to it as it adds to its list of pairs.
    """

    __slots__ = ()

    def append(self, pair: tuple[int, int]) -> None:
        self.extend(pair)


class _MessageIndex(MessageIndex):
    """A chunk's index of one channel, its entries flat (`_Entries`) and written with one `struct.pack`.

    A pair made and unpacked again for each message cost more than its index's write.
    """

    def write(self, stream: RecordBuilder) -> None:
        stream.write(self.packed())

    def packed(self) -> bytes:
        """The Message Index record."""
        flat = self.records
        size = 8 * len(flat)
        return _INDEX.pack(_INDEX_OPCODE, 2 + 4 + size, self.channel_id, size) + struct.pack(f"<{len(flat)}Q", *flat)


class _Indices(dict):  # type: ignore[type-arg]
    """A chunk's indexes by channel, each one ours: an index the stock path puts in is taken over, flat.

    The stock chunk builder makes a `MessageIndex` of pairs for a channel it meets first (its
    `add_message`, when `fast` is off or called directly); this makes it a `_MessageIndex`, so the
    short paths, which add flat entries, never meet one of pairs.
    """

    __slots__ = ()

    def __setitem__(self, channel_id: int, index: MessageIndex) -> None:
        if type(index) is not _MessageIndex:
            index = _MessageIndex(channel_id, _Entries(itertools.chain.from_iterable(index.records)))
        super().__setitem__(channel_id, index)


_PUT = dict.__setitem__
"""How the short paths put their own (flat) indexes into a chunk's `_Indices`, which need no taking over."""


class FastWriter(Writer):
    """An `mcap.writer.Writer` whose `add_message` is the stock one's bytes by a shorter path."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        chunk = getattr(self, "_Writer__chunk_builder", None)
        buffer = getattr(getattr(chunk, "record_writer", None), "_buffer", None)
        fast = (
            str(getattr(mcap, "__version__", "")).startswith(CHECKED_MCAP)
            and hasattr(self, "_Writer__statistics")
            and hasattr(self, "_Writer__chunk_size")
            and callable(getattr(self, "_Writer__finalize_chunk", None))
            and type(buffer) is io.BytesIO
            and isinstance(getattr(chunk, "message_indices", None), dict)
        )
        self.fast = fast
        """Whether `add_message` takes the short path (False: the stock one; either may add to a chunk)."""
        if fast and chunk is not None:
            chunk.message_indices = _Indices(chunk.message_indices)
        self.fast_chunks = (
            fast
            and getattr(self, "_Writer__compression", None) == CompressionType.NONE
            and getattr(self, "_Writer__enable_data_crcs", True) is False
            and isinstance(getattr(self, "_Writer__enable_crcs", None), bool)
            and isinstance(getattr(self, "_Writer__chunk_indices", None), list)
            and isinstance(getattr(self, "_Writer__index_types", None), IndexType)
            and callable(getattr(self, "_Writer__flush", None))
        )
        """Whether a chunk is finished by the short path too (uncompressed, no data-section CRC)."""
        self.added = 0
        """How many messages of the last `add_messages` batch were added (all, unless it raised)."""

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """See `mcap.writer.Writer.add_message`: the same record, index entry and statistics."""
        if not self.fast:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        stats = self._Writer__statistics  # type: ignore[attr-defined]
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        chunk = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        buffer: io.BytesIO = chunk.record_writer._buffer
        offset = buffer.tell()
        index = chunk.message_indices.get(channel_id)
        if index is None:  # ours: put in past `_Indices`' check
            _PUT(chunk.message_indices, channel_id, index := _MessageIndex(channel_id, _Entries()))
        index.records += (log_time, offset)  # type: ignore[arg-type]  # flat: `_Entries`
        chunk.num_messages += 1
        size = len(data)
        fixed = _MESSAGE.pack(_MESSAGE_OPCODE, _MESSAGE_FIXED + size, channel_id, sequence, log_time, publish_time)
        buffer.write(fixed)
        buffer.write(data)
        if offset + _MESSAGE.size + size > self._Writer__chunk_size:  # type: ignore[attr-defined]
            self._Writer__finalize_chunk()  # type: ignore[attr-defined]

    def add_messages(self, messages: Sequence[tuple[int, int, bytes]]) -> None:
        """`add_message(channel_id, log_time, data, log_time)` for each (channel_id, log_time, data) in turn.

        The same file as one `add_message` call each, sequence 0 and the publish time the log
        time (what a recorder writes), with the Writer's state read once a batch, not once a
        message. If finishing a chunk raises, the messages before the one that filled it stay
        added, and `added` says how many of the batch that is (as a loop of `add_message` calls
        would have returned).
        """
        self.added = 0
        # Not bytes (a bytearray, a memoryview, a mistake): each its own call, whatever that does with it.
        if not self.fast or not all(type(m[2]) is bytes for m in messages):
            for channel_id, log_time, data in messages:
                self.add_message(channel_id, log_time, data, log_time)
                self.added += 1
            return
        if not messages:
            return
        stats = self._Writer__statistics  # type: ignore[attr-defined]
        limit = self._Writer__chunk_size  # type: ignore[attr-defined]
        counts = stats.channel_message_counts
        pack, fixed_size, n = _MESSAGE.pack, _MESSAGE.size, len(messages)
        done = 0
        while done < n:  # a segment of the batch a chunk: finishing one starts the next
            chunk = self._Writer__chunk_builder  # type: ignore[attr-defined]
            buffer: io.BytesIO = chunk.record_writer._buffer
            write, indices = buffer.write, chunk.message_indices
            fresh, start, end = chunk.num_messages == 0, chunk.message_start_time, chunk.message_end_time
            offset, stop = buffer.tell(), n
            for i in range(done, n):
                channel_id, log_time, data = messages[i]
                if fresh or log_time < start:
                    start, fresh = log_time, False
                if log_time > end:
                    end = log_time
                index = indices.get(channel_id)
                if index is None:
                    _PUT(indices, channel_id, index := _MessageIndex(channel_id, _Entries()))
                index.records += (log_time, offset)  # type: ignore[arg-type]  # flat: `_Entries`
                counts[channel_id] += 1
                size = len(data)
                write(pack(_MESSAGE_OPCODE, _MESSAGE_FIXED + size, channel_id, 0, log_time, log_time))
                write(data)
                offset += fixed_size + size
                if offset > limit:
                    stop = i + 1
                    break
            chunk.num_messages += stop - done
            chunk.message_start_time, chunk.message_end_time = start, end
            # the chunk's times span this segment: the file's are the chunks' outermost
            if stats.message_count == 0 or start < stats.message_start_time:
                stats.message_start_time = start
            if end > stats.message_end_time:
                stats.message_end_time = end
            stats.message_count += stop - done
            done = stop
            if offset > limit:
                self.added = stop - 1  # the message that filled the chunk is in no file until it is finished
                self._Writer__finalize_chunk()  # type: ignore[attr-defined]
            self.added = stop

    def _Writer__finalize_chunk(self) -> None:  # the stock Writer's own calls of `__finalize_chunk` land here
        """The stock `__finalize_chunk`'s records, uncompressed: the chunk in one write, its indexes in another.

        The stock one writes the chunk field by field into a record builder (a length
        placeholder patched, the data copied twice) and each channel's message index by way of
        a `MessageIndex` method: a third of the time a recorder spends writing. Here each
        record is packed once; the same bytes, the same two writes, the same chunk index and
        statistics, whichever path added the chunk's messages (`_Indices`).
        """
        if not self.fast_chunks:
            super()._Writer__finalize_chunk()  # type: ignore[misc]
            return
        chunk = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if not chunk or chunk.num_messages == 0:
            return
        self._Writer__statistics.chunk_count += 1  # type: ignore[attr-defined]
        data = chunk.end()
        size = len(data)
        crc = zlib.crc32(data) if self._Writer__enable_crcs else 0  # type: ignore[attr-defined]
        self._Writer__flush()  # type: ignore[attr-defined]  # whatever the record builder holds goes first
        stream = self._Writer__stream  # type: ignore[attr-defined]
        start, begin, end = stream.tell(), chunk.message_start_time, chunk.message_end_time
        header = _CHUNK.pack(_CHUNK_OPCODE, _CHUNK.size - 9 + size, begin, end, size, crc, 0, size)
        stream.write(b"".join((header, data)))
        length = _CHUNK.size + size
        offsets: dict[int, int] = {}
        parts: list[bytes] = []
        if self._Writer__index_types & IndexType.MESSAGE:  # type: ignore[attr-defined]
            at = start + length
            for channel_id, index in chunk.message_indices.items():
                offsets[channel_id] = at
                parts.append(record := index.packed())
                at += len(record)
        indexes = b"".join(parts)
        stream.write(indexes)  # empty without message indexes, as the stock one writes it
        self._Writer__chunk_indices.append(  # type: ignore[attr-defined]
            ChunkIndex(
                message_start_time=begin,
                message_end_time=end,
                chunk_start_offset=start,
                chunk_length=length,
                message_index_offsets=offsets,
                message_index_length=len(indexes),
                compression="",
                compressed_size=size,
                uncompressed_size=size,
            )
        )
        chunk.reset()
