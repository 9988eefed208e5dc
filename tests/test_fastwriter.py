"""The recorder's `FastWriter` writes the very bytes `mcap`'s stock Writer writes, by its shorter message path."""

from __future__ import annotations

import io
import random

import mcap
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from pvfh_swarm.orchestrator.log.fastwriter import CHECKED_MCAP, FastWriter


def _write(cls: type[Writer], ops: list[tuple], chunk_size: int, *, batched: bool = False, **options: object) -> bytes:
    """`ops` written by a `cls` Writer; `batched`: each run of messages in one `add_messages` call."""
    out = io.BytesIO()
    w = cls(out, chunk_size=chunk_size, **({"compression": CompressionType.NONE} | options))  # type: ignore[arg-type]
    w.start(profile="pvfh", library="test")
    schema = w.register_schema("s", "jsonschema", b"{}")
    channels = [w.register_channel(topic=f"t{i}", message_encoding="msgpack", schema_id=0) for i in range(3)]
    channels.append(w.register_channel(topic="json", message_encoding="json", schema_id=schema))
    batch: list[tuple[int, int, bytes]] = []
    for op in ops:
        if op[0] != "message" and batch:
            w.add_messages(batch)  # type: ignore[attr-defined]
            assert w.added == len(batch)  # type: ignore[attr-defined]
            batch = []
        if op[0] == "message":
            _, ch, log_time, data, publish_time, sequence = op
            if batched:
                batch.append((channels[ch], log_time, data))
            else:
                w.add_message(channels[ch], log_time, data, publish_time, sequence)
        elif op[0] == "channel":
            channels.append(w.register_channel(topic=op[1], message_encoding="msgpack", schema_id=0))
        elif op[0] == "metadata":
            w.add_metadata(op[1], {"k": op[1]})
        else:
            w.add_attachment(create_time=op[1], log_time=op[1], name="a", media_type="text/plain", data=b"x" * op[1])
    if batch:
        w.add_messages(batch)  # type: ignore[attr-defined]
    w.finish()  # type: ignore[no-untyped-call]
    return out.getvalue()


def _ops(seed: int, n: int) -> list[tuple]:
    """Messages of every size on four channels, log times that go back, repeat and start at 0; some metadata."""
    rng = random.Random(seed)
    ops: list[tuple] = []
    t = 0
    for _ in range(n):
        roll = rng.random()
        if roll < 0.02:
            ops.append(("metadata", f"m{len(ops)}"))
        elif roll < 0.03:
            ops.append(("attachment", rng.randrange(50)))
        else:
            t = max(0, t + rng.choice((-3, 0, 0, 1, 5, 1000)))
            data = rng.randbytes(rng.choice((0, 1, 100, 131, 3000, 40_000)))
            ops.append(("message", rng.randrange(4), t, data, t + rng.randrange(2), rng.randrange(3)))
    return ops


@pytest.mark.parametrize(("seed", "chunk_size"), [(1, 32 * 1024), (2, 1024), (3, 1), (4, 1 << 20)])
def test_the_fast_writer_writes_the_stock_writers_bytes(seed: int, chunk_size: int) -> None:
    ops = _ops(seed, 600)
    fast = _write(FastWriter, ops, chunk_size)
    assert fast == _write(Writer, ops, chunk_size)
    messages = [(m.channel_id, m.log_time, m.data) for _, _, m in make_reader(io.BytesIO(fast)).iter_messages()]
    assert len(messages) == sum(op[0] == "message" for op in ops)


def _recorder_ops(seed: int, n: int) -> list[tuple]:
    """What a recorder writes: publish time = log time, sequence 0; times that go back; a channel now and then."""
    rng = random.Random(seed)
    ops: list[tuple] = []
    t, channels = 10, 4
    for _ in range(n):
        roll = rng.random()
        if roll < 0.01:
            ops.append(("channel", f"late{channels}"))
            channels += 1
        elif roll < 0.02:
            ops.append(("metadata", f"m{len(ops)}"))
        else:
            t = max(0, t + rng.choice((-3, 0, 0, 1, 5, 1000)))
            data = rng.randbytes(rng.choice((0, 1, 90, 131, 3000, 40_000)))
            ops.append(("message", rng.randrange(channels), t, data, t, 0))
    return ops


@pytest.mark.parametrize(("seed", "chunk_size"), [(1, 32 * 1024), (2, 1024), (3, 1), (4, 1 << 20), (5, 200)])
def test_a_batch_of_messages_is_the_stock_writers_bytes(seed: int, chunk_size: int) -> None:
    """`add_messages` (chunks finished inside a batch, several in one, a batch that starts one) is a loop of adds."""
    ops = _recorder_ops(seed, 800)
    stock = _write(Writer, ops, chunk_size)
    assert _write(FastWriter, ops, chunk_size, batched=True) == stock
    assert _write(FastWriter, ops, chunk_size) == stock


@pytest.mark.parametrize(
    "options",
    [
        {"enable_crcs": False},
        {"index_types": IndexType.NONE},
        {"index_types": IndexType.ALL & ~IndexType.MESSAGE},
        {"enable_data_crcs": True},
        {"compression": CompressionType.ZSTD},
        {"compression": CompressionType.LZ4},
    ],
)
def test_the_writers_options_give_the_stock_writers_bytes(options: dict[str, object]) -> None:
    """The chunks' own path (uncompressed, no data-section CRC) and the stock one it leaves the rest to."""
    ops = _recorder_ops(6, 600)
    fast = FastWriter(io.BytesIO(), **({"compression": CompressionType.NONE} | options))  # type: ignore[arg-type]
    compressed = options.get("compression", CompressionType.NONE) != CompressionType.NONE
    assert fast.fast_chunks == (fast.fast and not compressed and "enable_data_crcs" not in options)
    stock = _write(Writer, ops, 4096, **options)
    assert _write(FastWriter, ops, 4096, batched=True, **options) == stock
    assert _write(FastWriter, ops, 4096, **options) == stock


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.ZSTD])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_paths_may_change_between_messages(seed: int, compression: CompressionType) -> None:
    """`fast` switched at random inside chunks, and the stock `add_message` called: still the stock bytes."""
    rng = random.Random(seed)
    ops = [op for op in _recorder_ops(seed, 500) if op[0] == "message"]
    files, chunk_size = [], rng.choice((1, 700, 4096))
    for cls in (Writer, FastWriter):
        out = io.BytesIO()
        w = cls(out, chunk_size=chunk_size, compression=compression)
        w.start(profile="p", library="l")
        channels = [w.register_channel(topic=f"t{i}", message_encoding="msgpack", schema_id=0) for i in range(12)]
        pick = random.Random(seed * 7)
        for _, ch, t, data, _, _ in ops:
            channel = channels[ch % len(channels)]
            if cls is Writer:
                w.add_message(channel, t, data, t)
                continue
            roll = pick.random()
            if roll < 0.3:
                w.fast = not w.fast  # type: ignore[attr-defined]
            if roll > 0.9:
                Writer.add_message(w, channel, t, data, t)
            elif roll > 0.6:
                w.add_messages([(channel, t, data)])  # type: ignore[attr-defined]
            else:
                w.add_message(channel, t, data, t)
        w.finish()  # type: ignore[no-untyped-call]
        files.append(out.getvalue())
    assert files[0] == files[1]


def test_a_batch_holding_other_than_bytes_fails_as_the_loop_of_adds_would() -> None:
    """A payload that is not bytes (here a str, which the buffer refuses half-written): the same file as the loop."""
    messages = [(1, t, b"x" * 10) for t in range(5)] + [(1, 5, "not bytes")] + [(1, t, b"y") for t in range(6, 9)]
    files = []
    for batched in (False, True):
        out = io.BytesIO()
        w = FastWriter(out, chunk_size=1 << 20, compression=CompressionType.NONE)
        w.start(profile="p", library="l")
        w.register_channel(topic="t", message_encoding="msgpack", schema_id=0)
        with pytest.raises(TypeError):
            if batched:
                w.add_messages(messages)  # type: ignore[arg-type]
            else:
                for ch, t, data in messages:
                    w.add_message(ch, t, data, t)  # type: ignore[arg-type]
        w.finish()  # type: ignore[no-untyped-call]
        files.append(out.getvalue())
    assert files[0] == files[1]


class _FailingFile(io.BytesIO):
    """A file whose writes fail once `fail_after` bytes are in it."""

    def __init__(self, fail_after: int) -> None:
        super().__init__()
        self.fail_after = fail_after

    def write(self, data: bytes) -> int:  # type: ignore[override]
        if self.tell() + len(data) > self.fail_after:
            raise OSError(28, "No space left on device")
        return super().write(data)


@pytest.mark.parametrize("fast", [True, False])
def test_a_batch_that_fails_says_how_many_of_its_messages_were_added(fast: bool) -> None:
    """As many as a loop of `add_message` calls returns from before one raises."""
    messages = [(1, t, bytes(100)) for t in range(200)]
    counted: list[int] = []
    for batched in (False, True):
        w = FastWriter(_FailingFile(3000), chunk_size=1000, compression=CompressionType.NONE)
        w.fast = w.fast and fast
        w.start(profile="p", library="l")
        w.register_channel(topic="t", message_encoding="msgpack", schema_id=0)
        added = 0
        with pytest.raises(OSError, match="No space left"):
            if batched:
                try:
                    w.add_messages(messages)
                finally:
                    added = w.added
            else:
                for ch, t, data in messages:
                    w.add_message(ch, t, data, t)
                    added += 1
        counted.append(added)
    assert counted[0] == counted[1] and 0 < counted[0] < len(messages)


def test_the_fast_path_is_taken_exactly_with_the_checked_mcap_releases() -> None:
    """Another release takes the stock path (correct, slower) until the tests above are run against it."""
    checked = str(mcap.__version__).startswith(CHECKED_MCAP)
    assert FastWriter(io.BytesIO(), compression=CompressionType.NONE).fast == checked


def test_a_writer_without_chunks_takes_the_stock_path_and_writes_its_bytes() -> None:
    ops = _ops(5, 100)
    out_fast, out_stock = io.BytesIO(), io.BytesIO()
    for cls, out in ((FastWriter, out_fast), (Writer, out_stock)):
        w = cls(out, use_chunking=False, compression=CompressionType.NONE)
        w.start(profile="p", library="l")
        ch = w.register_channel(topic="t", message_encoding="msgpack", schema_id=0)
        for op in ops:
            if op[0] == "message":
                w.add_message(ch, op[2], op[3], op[4], op[5])
        w.finish()  # type: ignore[no-untyped-call]
    assert out_fast.getvalue() == out_stock.getvalue()
    assert not FastWriter(io.BytesIO(), use_chunking=False, compression=CompressionType.NONE).fast
