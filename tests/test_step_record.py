"""The world's step record: the robots' traffic handed to the recorder once, logged as if heard.

The world publishes what came in on the robots' pose keys and went out on their
contact keys as one StepRecord before each publication of its own; the
observer writes every entry under its own key and the world's time and never
the record itself. Checked here: the record's codec and its refusals, the
world's records against what its robots sent and got (in virtual time, with a
forged answer among them), the log's order, and the observer's side.
"""

from __future__ import annotations

from collections.abc import Sequence

import msgspec
import pytest
from test_world_node import RUN, FakeRobot, world

from pvfh_swarm.orchestrator.observer import RunObserver
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import encode
from pvfh_swarm.protocol.messages import Answer, Feedback, Tick
from pvfh_swarm.protocol.record import (
    FLUSH_BYTES,
    MAX_ENTRIES,
    RECORD_VERSION,
    RecordBuffer,
    RecordError,
    decode_record,
)
from pvfh_swarm.protocol.transports.memory import InMemoryNetwork


def _clock(start: int = 1_000) -> object:
    now = [start]

    def tick() -> int:
        now[0] += 1
        return now[0]

    return tick


def test_a_record_round_trips_its_entries_in_order_with_their_times() -> None:
    sent: list[bytes] = []
    buf = RecordBuffer(sent.append, clock=_clock())  # type: ignore[arg-type]
    buf.add(keys.pose(RUN, 0), b"a0")
    buf.add(keys.contact(RUN, 1), b"f1")
    assert sent == []  # nothing goes before the flush
    buf.flush()
    buf.flush()  # nothing kept: nothing published
    (payload,) = sent
    assert decode_record(payload, RUN) == ([(keys.pose(RUN, 0), 1001, b"a0"), (keys.contact(RUN, 1), 1002, b"f1")], 0)
    assert msgspec.msgpack.decode(payload)[0] == RECORD_VERSION == 1


def test_a_full_record_goes_before_the_step_ends() -> None:
    sent: list[bytes] = []
    buf = RecordBuffer(sent.append)
    for i in range(MAX_ENTRIES + 1):
        buf.add(keys.pose(RUN, i), b"x")
    assert [len(decode_record(p, RUN)[0]) for p in sent] == [MAX_ENTRIES]
    buf.add(keys.pose(RUN, 0), b"y" * FLUSH_BYTES)  # one big payload: out at once, with the one kept
    assert [len(decode_record(p, RUN)[0]) for p in sent] == [MAX_ENTRIES, 2]


@pytest.mark.parametrize(
    ("record", "why"),
    [
        ([2, [[keys.pose(RUN, 0), 1, b"a"]]], "record version 2"),
        ([1, [[keys.pose(RUN, 0), "soon", b"a"]]], "not a step record"),
        ([1, [[keys.pose(RUN, 0), 1, b"a"]] * (MAX_ENTRIES + 1)], "not a step record"),
        ([1, [[keys.pose(RUN, 0), 1, b"a"]], "extra"], "not a step record"),
    ],
)
def test_a_record_that_is_not_one_is_refused(record: list[object], why: str) -> None:
    with pytest.raises(RecordError, match=why):
        decode_record(msgspec.msgpack.encode(record), RUN)


@pytest.mark.parametrize(
    "key",
    [
        keys.pose("other-run", 0),
        keys.tick(RUN),
        keys.robot_event(RUN, 0),
        f"pvfh/{RUN}/robot/abc/pose",  # what the world's robot/*/pose subscription also hears
        f"pvfh/{RUN}/robot/{'9' * 300}/pose",
    ],
)
def test_an_entry_on_no_robots_pose_or_contact_key_is_left_out_and_counted(key: str) -> None:
    good = [keys.pose(RUN, 0), 1, b"a"]
    payload = msgspec.msgpack.encode([1, [good, [key, 2, b"forged"], good]])
    assert decode_record(payload, RUN) == ([tuple(good), tuple(good)], 1)


def test_garbage_is_refused() -> None:
    with pytest.raises(RecordError, match="not a step record"):
        decode_record(b"\xc1 not msgpack", RUN)


def _records(net: InMemoryNetwork) -> tuple[list[list[tuple[str, int, bytes]]], list[tuple[str, bytes]]]:
    """Every record the world publishes (decoded), and the world's own publications, in bus order."""
    records: list[list[tuple[str, int, bytes]]] = []
    order: list[tuple[str, bytes]] = []
    bus = net.bus()

    def on_world(key: str, payload: bytes) -> None:
        if key == keys.world_record(RUN):
            entries, refused = decode_record(payload, RUN)
            assert refused == 0
            records.append(list(entries))
            order.extend((k, p) for k, _, p in entries)
        else:
            order.append((key, payload))

    bus.subscribe(f"pvfh/{RUN}/world/**", on_world)
    return records, order


def _heard(net: InMemoryNetwork) -> list[tuple[str, bytes]]:
    """Everything on the robots' pose and contact keys, as a recorder subscribed to them would hear it."""
    heard: list[tuple[str, bytes]] = []
    bus = net.bus()
    for pattern in (f"pvfh/{RUN}/robot/*/pose", f"pvfh/{RUN}/robot/*/contact"):
        bus.subscribe(pattern, lambda k, p: heard.append((k, p)))
    return heard


def test_the_world_records_every_answer_it_took_and_feedback_it_sent_a_forged_one_too() -> None:
    net = InMemoryNetwork(virtual_time=True)
    records, order = _records(net)
    heard = _heard(net)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1, silent={2})], net, max_steps=3, record=True)
    forger = net.bus()
    forged = encode(Answer(robot=0, step=99, x=0.0, y=0.0, heading=0.0, move_heading=0.0, distance=0.1, avoid=False))
    forger.call_later(0.1, lambda: forger.publish(keys.pose(RUN, 0), forged))
    w.run()
    net.run(max_virtual_s=0.0)
    entries = [(k, p) for rec in records for k, _, p in rec]
    assert sorted(entries) == sorted(heard)  # the same payloads, each once
    assert (keys.pose(RUN, 0), forged) in entries  # refused by the world, recorded all the same
    assert sum(k == keys.contact(RUN, 1) for k, _ in entries) > 4  # robot 1's repeats (silent at step 2)
    # In bus order, each tick comes after its step's feedback to both robots and before any later step's.
    ticks = [i for i, (k, _) in enumerate(order) if k == keys.tick(RUN)]
    assert len(ticks) == 4
    for step, at in enumerate(ticks):
        assert msgspec.msgpack.decode(order[at][1])["step"] == step
        fed = [(k, msgspec.msgpack.decode(p)["step"]) for k, p in order[:at] if k.endswith("/contact")]
        assert {(keys.contact(RUN, r), step) for r in (0, 1)} <= set(fed)
        assert max(s for _, s in fed) == step
    times = [t for rec in records for _, t, _ in rec]
    assert times == sorted(times)


def test_a_world_without_a_recorder_records_nothing() -> None:
    net = InMemoryNetwork(virtual_time=True)
    records, _ = _records(net)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net, max_steps=2)
    w.run()
    assert records == []


def test_the_observer_writes_each_entry_under_its_key_and_time_and_never_the_record() -> None:
    written: list[tuple[str, bytes, int]] = []
    seen: list[object] = []
    observer = RunObserver(RUN, lambda k, p, t: written.append((k, p, t)), lambda m, t: seen.append((m, t)), robots=2)
    answer = encode(Answer(robot=1, step=4, x=1.0, y=2.0, heading=0.0, move_heading=0.5, distance=1.0, avoid=False))
    feedback = Feedback(
        robot=0, step=4, x=1.0, y=1.0, heading=0.0, centre_x=2.0, centre_y=2.0, executed=True, contact=None
    )
    fb = encode(feedback)
    sent: list[bytes] = []
    buf = RecordBuffer(sent.append, clock=_clock(5_000))  # type: ignore[arg-type]
    buf.add(keys.pose(RUN, 1), answer)
    buf.add(keys.contact(RUN, 0), fb)
    buf.flush()
    observer.on_sample(keys.world_record(RUN), sent[0])
    assert written == [(keys.pose(RUN, 1), answer, 5001), (keys.contact(RUN, 0), fb, 5002)]
    assert observer.wait_answers(5, 1, timeout_s=0.0)  # robot 1's answer carries its command for step 5
    assert seen == [(feedback, 5002)]  # the mirror (the Foxglove channels) gets it at the world's time too


class _Sink:
    """A sink as the RunLog is one: payloads one at a time, a record's entries at once."""

    def __init__(self, fail: bool = False) -> None:
        self.calls: list[object] = []
        self.fail = fail

    def write(self, key: str, payload: bytes, log_time_ns: int) -> None:
        self.calls.append((key, payload, log_time_ns))

    def write_entries(self, entries: Sequence[tuple[str, int, bytes]]) -> None:
        if self.fail:
            raise OSError(28, "No space left on device")
        self.calls.append(list(entries))


def test_a_sink_gets_a_records_entries_in_one_call_and_the_rest_one_by_one() -> None:
    sink, seen = _Sink(), []
    observer = RunObserver(RUN, sink, lambda m, t: seen.append(m), robots=2)
    feedback = Feedback(0, 4, 1.0, 1.0, 0.0, centre_x=2.0, centre_y=2.0, executed=True, contact=None)
    answer = encode(Answer(robot=1, step=4, x=1.0, y=2.0, heading=0.0, move_heading=0.5, distance=1.0, avoid=False))
    sent: list[bytes] = []
    buf = RecordBuffer(sent.append, clock=_clock(5_000))  # type: ignore[arg-type]
    buf.add(keys.pose(RUN, 1), answer)
    buf.add(keys.contact(RUN, 0), encode(feedback))
    buf.flush()
    observer.on_sample(keys.world_record(RUN), sent[0])
    tick = encode(Tick(step=4, coverage=0.1, live=(0, 1), centre_x=2.0, centre_y=2.0))
    observer.on_sample(keys.tick(RUN), tick)
    entries = [(keys.pose(RUN, 1), 5001, answer), (keys.contact(RUN, 0), 5002, encode(feedback))]
    assert sink.calls[0] == entries and sink.calls[1][:2] == (keys.tick(RUN), tick)  # type: ignore[index]
    assert seen[0] == feedback and observer.tick is not None and observer.wait_answers(5, 1, timeout_s=0.0)


def test_a_sink_that_cannot_write_a_record_fails_the_run_once() -> None:
    observer = RunObserver(RUN, _Sink(fail=True), robots=1)
    sent: list[bytes] = []
    buf = RecordBuffer(sent.append, clock=_clock(1))  # type: ignore[arg-type]
    buf.add(keys.pose(RUN, 0), b"\x80")
    buf.flush()
    observer.on_sample(keys.world_record(RUN), sent[0])
    observer.on_sample(keys.world_record(RUN), sent[0])
    assert observer.failed.is_set() and observer.failure is not None and "No space left" in observer.failure


def test_the_observer_writes_a_record_it_cannot_read_as_it_came() -> None:
    written: list[tuple[str, bytes, int]] = []
    observer = RunObserver(RUN, lambda k, p, t: written.append((k, p, t)))
    bad = msgspec.msgpack.encode([1, [[keys.tick(RUN), 1, b"forged tick"]], "and more"])
    observer.on_sample(keys.world_record(RUN), bad)
    assert [(k, p) for k, p, _ in written] == [(keys.world_record(RUN), bad)]
    assert observer.tick is None  # its entry was not taken as a tick


def test_a_flood_of_records_it_cannot_take_whole_costs_a_few_log_lines(caplog: pytest.LogCaptureFixture) -> None:
    observer = RunObserver(RUN, lambda k, p, t: None)
    forged = msgspec.msgpack.encode([1, [[f"pvfh/{RUN}/robot/abc/pose", 1, b"x"]]])
    with caplog.at_level("WARNING", logger="pvfh_swarm.orchestrator"):
        for _ in range(1000):
            observer.on_sample(keys.world_record(RUN), forged)
    assert 1 <= len(caplog.records) <= 10


def test_a_record_whose_every_entry_is_refused_writes_nothing_not_even_an_empty_batch() -> None:
    """A forged record of keys no robot has, after the log closed: nothing to write, so no failure."""

    class Closed(_Sink):
        def write_entries(self, entries: Sequence[tuple[str, int, bytes]]) -> None:
            raise RuntimeError("recorder is closed")

    observer = RunObserver(RUN, Closed(), robots=1)
    forged = msgspec.msgpack.encode([1, [[f"pvfh/{RUN}/robot/abc/pose", 1, b"x"]]])
    observer.on_sample(keys.world_record(RUN), forged)
    assert observer.failure is None and not observer.failed.is_set()
