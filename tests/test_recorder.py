"""The MCAP recorder and the log reader, on real files: round trip, truncation, SIGKILL."""

from __future__ import annotations

import errno
import queue
import struct
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import msgpack
import pytest
from mcap.reader import make_reader

from pvfh_swarm.orchestrator.log.format import RESULT_METADATA, RUN_METADATA, SCENARIO_ATTACHMENT, SCENARIO_MEDIA_TYPE
from pvfh_swarm.orchestrator.log.reader import MAGIC, Log, LogError, LogRecord, iter_logs, read_log
from pvfh_swarm.orchestrator.log.recorder import (
    DEFAULT_CHUNK_SIZE,
    MESSAGE_ENCODING,
    PROFILE,
    ChannelSchema,
    McapRecorder,
)

SCENARIO = b'[world]\nname = "test"\nseed = 7\n'
RUN_META_VALUES = {"run": "r1", "seed": "7", "robots": "4"}
KILL_WRITER = Path(__file__).with_name("_kill_writer.py")
MESSAGE_RECORD_OVERHEAD = 9 + 22  # record prefix + channel id, sequence, log and publish time


def _by_topic(messages: list[LogRecord]) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = defaultdict(list)
    for m in messages:
        out[m.topic].append(m.payload)
    return dict(out)


def _mcap_messages(path: Path) -> list[LogRecord]:
    """The official reader's view of `path`, in log-time order."""
    with path.open("rb") as f:
        return [
            LogRecord(channel.topic, message.log_time, message.data, channel.message_encoding)
            for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True)
        ]


# --- round trip ---


def test_round_trip_from_many_threads(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    threads_n, per_thread = 4, 1500
    shared = "pvfh/r1/world/event"
    barrier = threading.Barrier(threads_n)
    errors: list[BaseException] = []

    def worker(recorder: McapRecorder, robot: int) -> None:
        try:
            own = (f"pvfh/r1/robot/{robot}/pose", f"pvfh/r1/robot/{robot}/cmd")
            barrier.wait()
            for i in range(per_thread):
                key = shared if i % 10 == 0 else own[i % 2]
                payload = msgpack.packb({"robot": robot, "i": i})
                # A monotonic clock per thread keeps per-key log times in write order.
                recorder.write(key, payload, log_time_ns=time.monotonic_ns())
        except BaseException as exc:  # surfaced in the main thread below
            errors.append(exc)

    with McapRecorder(path, RUN_META_VALUES, [(SCENARIO_ATTACHMENT, SCENARIO_MEDIA_TYPE, SCENARIO)]) as recorder:
        threads = [threading.Thread(target=worker, args=(recorder, r)) for r in range(threads_n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        recorder.add_metadata(RESULT_METADATA, {"coverage": "0.5"})
        assert recorder.messages_written == threads_n * per_thread
        assert recorder.path == path
    assert not errors
    assert recorder.closed

    log = read_log(path)
    assert not log.truncated and log.error is None
    assert log.path == path
    assert log.metadata == {RUN_METADATA: RUN_META_VALUES, RESULT_METADATA: {"coverage": "0.5"}}
    assert log.attachments == {SCENARIO_ATTACHMENT: SCENARIO}
    assert len(log.messages) == threads_n * per_thread
    assert {m.encoding for m in log.messages} == {MESSAGE_ENCODING}
    times = [m.log_time_ns for m in log.messages]
    assert times == sorted(times)
    # Per key, the payloads come back in the order each thread wrote them.
    for topic, payloads in _by_topic(log.messages).items():
        decoded = [msgpack.unpackb(p) for p in payloads]
        robots = {d["robot"] for d in decoded}
        assert robots == (set(range(threads_n)) if topic == shared else {int(topic.split("/")[3])})
        for robot in robots:
            mine = [d["i"] for d in decoded if d["robot"] == robot]
            assert mine == sorted(mine), topic

    # The official reader agrees, message for message.
    assert _mcap_messages(path) == log.messages
    with path.open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == PROFILE
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == threads_n * per_thread
        topics = {c.topic for c in summary.channels.values()}
        assert len(topics) == len(summary.channels) == 2 * threads_n + 1  # no duplicate channels
        assert {c.message_encoding for c in summary.channels.values()} == {MESSAGE_ENCODING}
        assert {c.schema_id for c in summary.channels.values()} == {0}
        assert {m.name: m.metadata for m in reader.iter_metadata()} == log.metadata
        assert [(a.name, a.media_type, a.data) for a in reader.iter_attachments()] == [
            (SCENARIO_ATTACHMENT, SCENARIO_MEDIA_TYPE, SCENARIO)
        ]


def test_declared_channel_with_schema(tmp_path: Path) -> None:
    path = tmp_path / "json.mcap"
    schema = ChannelSchema("foxglove.Log", "jsonschema", b'{"type": "object"}')
    with McapRecorder(path, RUN_META_VALUES) as recorder:
        first = recorder.add_channel("/foxglove/log", "json", schema)
        assert recorder.add_channel("/foxglove/log", "json", schema) == first
        recorder.add_channel("/foxglove/log2", "json", schema)
        with pytest.raises(ValueError, match="already exists"):
            recorder.add_channel("/foxglove/log", MESSAGE_ENCODING)
        recorder.write("/foxglove/log", b'{"message": "hi"}', log_time_ns=1)
        recorder.write("pvfh/r1/world/step", msgpack.packb({"step": 0}), log_time_ns=2)

    log = read_log(path)
    assert [(m.topic, m.encoding) for m in log.messages] == [
        ("/foxglove/log", "json"),
        ("pvfh/r1/world/step", MESSAGE_ENCODING),
    ]
    with path.open("rb") as f:
        found = {
            channel.topic: (channel.message_encoding, s and (s.name, s.encoding, s.data))
            for s, channel, _message in make_reader(f).iter_messages()
        }
    assert found == {
        "/foxglove/log": ("json", (schema.name, schema.encoding, schema.data)),
        "pvfh/r1/world/step": (MESSAGE_ENCODING, None),
    }
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.schemas) == 1  # one schema shared by both channels


def test_closed_recorder_refuses_and_close_is_idempotent(tmp_path: Path) -> None:
    recorder = McapRecorder(tmp_path / "c.mcap", RUN_META_VALUES)
    recorder.write("pvfh/r1/world/step", b"\x80", log_time_ns=1)
    recorder.close()
    recorder.close()
    with pytest.raises(RuntimeError, match="closed"):
        recorder.write("pvfh/r1/world/step", b"\x80", log_time_ns=2)
    with pytest.raises(RuntimeError, match="closed"):
        recorder.add_metadata(RESULT_METADATA, {})
    assert len(read_log(tmp_path / "c.mcap").messages) == 1


def test_write_entries_writes_the_file_that_one_write_each_writes(tmp_path: Path) -> None:
    """A step record's entries in one call: the same bytes, a time that went back held, a new key's channel made."""
    entries = [
        (f"pvfh/r1/robot/{i % 4}/{'pose' if i % 2 else 'contact'}", 1000 + 3 * i, bytes([i % 256]) * (i % 50))
        for i in range(600)
    ]
    entries[300] = (entries[300][0], 17, entries[300][2])  # the world's clock stepped back: held at the last time
    entries.append(("pvfh/r1/robot/99/pose", 5, b"\x91\x01"))
    one, many = tmp_path / "one.mcap", tmp_path / "many.mcap"
    with McapRecorder(one, RUN_META_VALUES, chunk_size=2048) as rec:
        rec.write("pvfh/r1/world/tick", b"\x80", log_time_ns=999)
        for key, at_ns, payload in entries:
            rec.write(key, payload, log_time_ns=at_ns)
        assert rec.messages_written == len(entries) + 1
    with McapRecorder(many, RUN_META_VALUES, chunk_size=2048) as rec:
        rec.write("pvfh/r1/world/tick", b"\x80", log_time_ns=999)
        rec.write_entries(entries[:250])
        rec.write_entries(entries[250:])
        assert rec.messages_written == len(entries) + 1
    assert one.read_bytes() == many.read_bytes()
    times = [m.log_time_ns for m in read_log(many).messages]
    assert times == sorted(times) and times[301] == times[300]


def test_an_entry_that_fails_leaves_the_ones_before_it_written(tmp_path: Path) -> None:
    """Whatever fails (a malformed entry, the iterable itself), the entries before it are in the file."""
    key = "pvfh/r1/robot/0/pose"

    def failing() -> Iterator[tuple[str, int, bytes]]:
        yield (key, 1, b"a")
        yield ("pvfh/r1/robot/1/pose", 2, b"b")  # a new channel: the batch before it written first
        raise LookupError("the record ran out")

    for name, entries, error in (
        ("malformed", [(key, 1, b"a"), (key, 2, b"b"), (key, 3, b"c", "extra")], ValueError),
        ("iterable", failing(), LookupError),
    ):
        path = tmp_path / f"{name}.mcap"
        with McapRecorder(path, RUN_META_VALUES) as rec:
            with pytest.raises(error):
                rec.write_entries(entries)  # type: ignore[arg-type]
            assert rec.messages_written == 2
            rec.write(key, b"d", log_time_ns=9)  # not a write failure: the recorder goes on
        assert [m.payload for m in read_log(path).messages] == [b"a", b"b", b"d"]


def test_write_entries_refuses_once_closed(tmp_path: Path) -> None:
    recorder = McapRecorder(tmp_path / "c.mcap", RUN_META_VALUES)
    recorder.close()
    with pytest.raises(RuntimeError, match="closed"):
        recorder.write_entries([("pvfh/r1/robot/0/pose", 1, b"\x80")])


def test_metadata_must_be_str_to_str(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match="seed"):
        McapRecorder(tmp_path / "m.mcap", {"seed": 7})  # type: ignore[dict-item]


def test_open_file_is_readable_up_to_the_last_complete_chunk(tmp_path: Path) -> None:
    """Metadata and attachments are on disk at once, and each chunk as soon as it is cut."""
    path = tmp_path / "live.mcap"
    chunk_size = 4096
    recorder = McapRecorder(
        path, RUN_META_VALUES, [(SCENARIO_ATTACHMENT, SCENARIO_MEDIA_TYPE, SCENARIO)], chunk_size=chunk_size
    )
    try:
        early = read_log(path)
        assert early.truncated and early.messages == []
        assert early.metadata == {RUN_METADATA: RUN_META_VALUES}
        assert early.attachments == {SCENARIO_ATTACHMENT: SCENARIO}
        payload = b"\x91" + bytes(40)
        n = 1000
        for i in range(n):
            recorder.write(f"pvfh/r1/robot/{i % 3}/pose", payload, log_time_ns=i)
        live = read_log(path)
        per_chunk = chunk_size // (MESSAGE_RECORD_OVERHEAD + len(payload)) + 1
        assert n - per_chunk <= len(live.messages) < n
        assert [m.log_time_ns for m in live.messages] == list(range(len(live.messages)))
    finally:
        recorder.close()
    assert len(read_log(path).messages) == n


def test_write_error_stops_the_recorder_and_leaves_a_salvageable_log(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "full-disk.mcap"
    recorder = McapRecorder(path, RUN_META_VALUES, chunk_size=1024)
    for i in range(100):
        recorder.write("pvfh/r1/world/step", bytes(20), log_time_ns=i)
    on_disk = len(read_log(path).messages)
    assert on_disk > 0

    def disk_full(data: bytes) -> int:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(recorder._file, "write", disk_full)
    with pytest.raises(OSError, match="No space"):
        for i in range(100, 200):
            recorder.write("pvfh/r1/world/step", bytes(20), log_time_ns=i)
    with pytest.raises(RuntimeError, match="write error"):
        recorder.write("pvfh/r1/world/step", bytes(20), log_time_ns=200)
    recorder.close()  # closes the file without trying to finish it
    log = read_log(path)
    assert log.truncated and log.metadata == {RUN_METADATA: RUN_META_VALUES}
    assert [m.log_time_ns for m in log.messages] == list(range(on_disk))


# --- truncation and corruption ---


@pytest.fixture(scope="module")
def finished_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Log]:
    """A finished log of 3000 messages on 4 keys in ~4 KiB chunks, log time = write index."""
    path = tmp_path_factory.mktemp("trunc") / "full.mcap"
    with McapRecorder(
        path, RUN_META_VALUES, [(SCENARIO_ATTACHMENT, SCENARIO_MEDIA_TYPE, SCENARIO)], chunk_size=4096
    ) as recorder:
        for i in range(3000):
            key = f"pvfh/r1/robot/{i % 4}/pose"
            recorder.write(key, msgpack.packb({"seq": i // 4, "x": i * 0.5}), log_time_ns=i)
        recorder.add_metadata(RESULT_METADATA, {"steps": "750"})
    log = read_log(path)
    assert not log.truncated and len(log.messages) == 3000
    return path, log


def _layout(path: Path) -> tuple[list[tuple[int, int, int]], dict[str, int], dict[str, int], int]:
    """Chunk (start, end offset, last log time), metadata/attachment end offsets, summary start."""
    data = path.read_bytes()
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = sorted(
        (c.chunk_start_offset, c.chunk_start_offset + c.chunk_length, c.message_end_time) for c in summary.chunk_indexes
    )
    metadata_ends = {m.name: m.offset + m.length for m in summary.metadata_indexes}
    attachment_ends = {a.name: a.offset + a.length for a in summary.attachment_indexes}
    # Footer: opcode, length, summary start, summary offset start, crc; then the magic.
    _op, _len, summary_start, _offsets, _crc = struct.unpack_from("<BQQQI", data, len(data) - 8 - 29)
    return chunks, metadata_ends, attachment_ends, summary_start


def _cut_offsets(path: Path) -> list[int]:
    size = path.stat().st_size
    chunks, metadata_ends, attachment_ends, summary_start = _layout(path)
    cuts = {size * k // 40 for k in range(41)}  # every 2.5 %
    cuts.update(range(len(MAGIC), len(MAGIC) + 12))  # in and just after the header
    for end in [e for _s, e, _t in chunks] + list(metadata_ends.values()) + list(attachment_ends.values()):
        cuts.update(end + d for d in (-1, 0, 1, 9, 10))
    for start, _e, _t in chunks:
        cuts.update(start + d for d in (-1, 0, 1, 9, 10, 60, 61))  # before and in the chunk header
    cuts.update((summary_start - 13, summary_start - 1, summary_start, summary_start + 1))
    cuts.update((size - 9, size - 8, size - 7, size - 1, size))
    return sorted(c for c in cuts if len(MAGIC) <= c <= size)


def test_truncated_at_any_offset_yields_the_complete_chunks(tmp_path: Path, finished_log: tuple[Path, Log]) -> None:
    path, full = finished_log
    data = path.read_bytes()
    chunks, metadata_ends, attachment_ends, summary_start = _layout(path)
    assert len(chunks) >= 10
    offsets = _cut_offsets(path)
    assert len(offsets) > 100
    for cut in offsets:
        cut_path = tmp_path / f"cut{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        log = read_log(cut_path)
        context = f"cut at {cut} of {len(data)}: {log.error}"
        if cut == len(data):
            assert not log.truncated, context
        else:
            assert log.truncated and log.error, context
        # Exactly the messages of the chunks that ended before the cut: a prefix.
        last_time = max((t for _s, end, t in chunks if end <= cut), default=-1)
        assert log.messages == full.messages[: last_time + 1], context
        for name, end in metadata_ends.items():
            assert (name in log.metadata) == (cut >= end), context
        for name, end in attachment_ends.items():
            assert (log.attachments.get(name) == SCENARIO) == (cut >= end), context
        if cut >= summary_start:
            assert log.messages == full.messages, context
        cut_path.unlink()


@pytest.mark.parametrize("content", [b"", MAGIC[:1], MAGIC[:7], b"not an mcap file at all"])
def test_not_an_mcap_file_raises_log_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(LogError, match=r"bad\.mcap"):
        read_log(path)


def test_corrupt_chunk_stops_the_salvage_before_it(tmp_path: Path, finished_log: tuple[Path, Log]) -> None:
    path, full = finished_log
    chunks, _meta, _att, _summary = _layout(path)
    data = bytearray(path.read_bytes())
    fourth_start = chunks[3][0]
    data[fourth_start + 200] ^= 0xFF  # inside the fourth chunk's records (CRC mismatch)
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(data))
    log = read_log(bad)
    assert log.truncated and log.error is not None and "CRC" in log.error
    assert log.messages == full.messages[: chunks[2][2] + 1]


def test_garbage_record_length_is_corruption_not_a_crash(tmp_path: Path, finished_log: tuple[Path, Log]) -> None:
    path, full = finished_log
    chunks, _meta, _att, _summary = _layout(path)
    data = bytearray(path.read_bytes())
    # Claim the second chunk is 2**60 bytes long.
    second_start = chunks[1][0]
    assert data[second_start] == 0x06  # a chunk record: opcode, then its u64 length
    data[second_start + 1 : second_start + 9] = (2**60).to_bytes(8, "little")
    bad = tmp_path / "length.mcap"
    bad.write_bytes(bytes(data))
    log = read_log(bad)
    assert log.truncated
    assert log.messages == full.messages[: chunks[0][2] + 1]


# --- SIGKILL ---


def _lines(stream: IO[str], out: queue.Queue[str | None]) -> None:
    for line in iter(stream.readline, ""):
        out.put(line)
    out.put(None)


def _wait_for_count(lines: queue.Queue[str | None], target: int, timeout_s: float) -> int:
    deadline = time.monotonic() + timeout_s
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise AssertionError(f"writer did not report {target} messages within {timeout_s} s")
        line = lines.get(timeout=remaining)
        if line is None:
            raise AssertionError("writer exited before it was killed")
        count = int(line)
        if count >= target:
            return count


@pytest.fixture
def kill_writer(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], Path]]:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, str(KILL_WRITER), str(path), "200"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        yield proc, path
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        assert proc.stdout is not None and proc.stderr is not None
        proc.stdout.close()
        proc.stderr.close()


def test_sigkilled_writer_leaves_every_complete_chunk(
    kill_writer: tuple[subprocess.Popen[str], Path],
) -> None:
    proc, path = kill_writer
    lines: queue.Queue[str | None] = queue.Queue()
    reader = threading.Thread(target=_lines, args=(proc.stdout, lines), daemon=True)
    reader.start()
    # Payloads are ~30 bytes, so a chunk holds a few hundred messages: wait for many chunks.
    seen = _wait_for_count(lines, 6000, timeout_s=30.0)
    proc.kill()
    assert proc.wait(timeout=10) == -9

    log = read_log(path)
    assert log.truncated and log.error
    assert log.metadata == {RUN_METADATA: {"run": "kill", "seed": "3"}}
    assert log.attachments == {SCENARIO_ATTACHMENT: b'[world]\nname = "kill"\n'}
    min_record = MESSAGE_RECORD_OVERHEAD + len(msgpack.packb({"key": "pvfh/kill/world/step", "seq": 0}))
    per_chunk = DEFAULT_CHUNK_SIZE // min_record + 1
    assert len(log.messages) >= seen - per_chunk > 0
    # A consistent prefix: log times 0..n-1, and per key the sequence numbers 0..k-1.
    assert [m.log_time_ns for m in log.messages] == list(range(len(log.messages)))
    for topic, payloads in _by_topic(log.messages).items():
        decoded = [msgpack.unpackb(p) for p in payloads]
        assert [d["seq"] for d in decoded] == list(range(len(decoded)))
        assert {d["key"] for d in decoded} == {topic}


# --- finding logs ---


def test_iter_logs_finds_mcap_files_sorted(tmp_path: Path) -> None:
    (tmp_path / "b").mkdir()
    (tmp_path / "a" / "deep").mkdir(parents=True)
    for name in ("b/2.mcap", "a/deep/1.mcap", "a/0.mcap", "a/notes.txt"):
        (tmp_path / name).write_bytes(MAGIC)
    single = tmp_path / "single.log"
    single.write_bytes(MAGIC)
    found = list(iter_logs([tmp_path / "b", tmp_path / "a", single, tmp_path / "a" / "0.mcap"]))
    assert found == sorted([tmp_path / "a/0.mcap", tmp_path / "a/deep/1.mcap", tmp_path / "b/2.mcap", single])
    with pytest.raises(FileNotFoundError, match="missing"):
        list(iter_logs([tmp_path / "missing"]))
