"""The codec: round trips for every kind, conversion at the boundary, strict rejection, fuzzing.

Hypothesis strategies are built from `codec.schema(cls)`, the same table the
codec runs on, so a new message kind is covered without touching this file.
"""

from __future__ import annotations

import dataclasses
import math
import tracemalloc
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pvfh_swarm.protocol import codec
from pvfh_swarm.protocol.codec import (
    MAX_ITEMS,
    MAX_PAYLOAD_BYTES,
    MAX_SCENARIO_CHARS,
    MAX_STR_CHARS,
    DecodeError,
    EncodeError,
    decode,
    encode,
)
from pvfh_swarm.protocol.messages import (
    KINDS,
    MESSAGE_TYPES,
    NO_ROBOT,
    PROTOCOL_VERSION,
    Command,
    Contact,
    Event,
    Feedback,
    Message,
    Pose,
    RunInfo,
    Tick,
)

# --------------------------------------------------------------------------- strategies


def strategy(node: codec.Node) -> st.SearchStrategy[Any]:
    """Valid Python values for one schema node."""
    if isinstance(node, codec.IntNode):
        values = st.integers(node.lo, node.hi - 1)
        return values | st.sampled_from(sorted(node.also)) if node.also else values
    if isinstance(node, codec.FloatNode):
        return st.floats(node.lo, node.hi, allow_nan=False, allow_infinity=False)
    if isinstance(node, codec.BoolNode):
        return st.booleans()
    if isinstance(node, codec.StrNode):
        if node.choices is not None:
            return st.sampled_from(sorted(node.choices))
        if node.pattern is not None:
            return st.from_regex(node.pattern, fullmatch=True)
        return st.text(max_size=min(node.max_len, 50))
    if isinstance(node, codec.BytesNode):
        return st.binary(max_size=min(node.max_len, 50))
    if isinstance(node, codec.SeqNode):
        return st.lists(strategy(node.item), max_size=min(node.max_len, 8)).map(tuple)
    if isinstance(node, codec.TupleNode):
        return st.tuples(*(strategy(item) for item in node.items))
    if isinstance(node, codec.OptionalNode):
        return st.none() | strategy(node.inner)
    if isinstance(node, codec.RecordNode):
        return st.builds(node.cls, **{name: strategy(field) for name, field in node.fields})
    raise TypeError(f"no strategy for {node!r}")


def messages(cls: type[Message]) -> st.SearchStrategy[Message]:
    """Valid messages of one kind."""
    return strategy(codec.schema(cls))


any_message = st.sampled_from(MESSAGE_TYPES).flatmap(messages)


def samples() -> list[Message]:
    """One hand-written valid message of every kind."""
    contact = Contact(x=1.0, y=2.0, bearing=0.5, d_star=0.05, nx=0.0, ny=1.0)
    return [
        contact,
        Pose(robot=3, step=7, x=1.5, y=2.5, heading=-1.0),
        Command(robot=3, step=8, heading=0.25, distance=1.2, avoid=False),
        Feedback(
            robot=3, step=7, x=1.5, y=2.5, heading=0.1, centre_x=10.0, centre_y=10.0, executed=True, contact=contact
        ),
        Tick(step=7, coverage=0.42, live=(0, 1, 3), centre_x=10.0, centre_y=10.0),
        Event(step=7, name="robot_lost", robot=NO_ROBOT, detail="", value=12.5),
        RunInfo("run-1", 42, "[field]\nsize_m = 20\n", 200, (0, 1), "pvfh", (("pvfh.sectors", "36"),)),
    ]


def wire(msg: Message) -> dict[str, Any]:
    """The unpacked map of a valid encoding, to tamper with."""
    result: dict[str, Any] = msgpack.unpackb(encode(msg))
    return result


def pack(obj: object) -> bytes:
    data: bytes = msgpack.packb(obj, use_bin_type=True)
    return data


def raw_map(*pairs: tuple[object, object]) -> bytes:
    """A msgpack map of `pairs` as given: in this order, repeats kept (up to 15 pairs)."""
    return bytes([0x80 | len(pairs)]) + b"".join(pack(key) + pack(value) for key, value in pairs)


def rejects(data: object, *fragments: str) -> str:
    """Assert `decode(data)` raises DecodeError whose message holds every fragment."""
    with pytest.raises(DecodeError) as info:
        decode(data)  # type: ignore[arg-type]
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    return message


# --------------------------------------------------------------------------- round trips


def test_every_kind_has_a_sample() -> None:
    assert {type(m) for m in samples()} == set(MESSAGE_TYPES)


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda cls: cls.KIND)
@given(data=st.data())
def test_round_trip(cls: type[Message], data: st.DataObject) -> None:
    msg = data.draw(messages(cls))
    decoded = decode(encode(msg))
    assert decoded == msg
    assert type(decoded) is cls


def test_payload_carries_version_and_kind() -> None:
    for msg in samples():
        raw = wire(msg)
        assert raw["v"] == PROTOCOL_VERSION
        assert raw["k"] == msg.KIND
        assert set(raw) == {"v", "k"} | {f.name for f in dataclasses.fields(msg)}


def test_decoded_types_are_plain_python() -> None:
    info = decode(encode(samples()[-1]))
    assert isinstance(info, RunInfo)
    assert type(info.robots) is tuple and type(info.params) is tuple and type(info.params[0]) is tuple
    raw = wire(Pose(robot=1, step=2, x=1.0, y=2.0, heading=0.0))
    raw.update(x=3, y=-4)  # ints are accepted for float fields...
    pose = decode(pack(raw))
    assert isinstance(pose, Pose)
    assert type(pose.x) is float and pose.x == 3.0 and type(pose.y) is float  # ...and become floats


def test_numpy_scalars_encode_as_python_values() -> None:
    pose = Pose(robot=np.int64(3), step=np.int32(4), x=np.float32(0.1), y=np.float64(2.5), heading=np.float16(1))  # type: ignore[arg-type]
    decoded = decode(encode(pose))
    assert decoded == Pose(robot=3, step=4, x=float(np.float32(0.1)), y=2.5, heading=1.0)
    assert isinstance(decoded, Pose) and type(decoded.robot) is int and type(decoded.x) is float
    cmd = Command(robot=np.uint8(1), step=1, heading=np.float32(0.5), distance=np.float64(1.0), avoid=np.bool_(True))  # type: ignore[arg-type]
    decoded_cmd = decode(encode(cmd))
    assert decoded_cmd == Command(robot=1, step=1, heading=0.5, distance=1.0, avoid=True)
    assert isinstance(decoded_cmd, Command) and type(decoded_cmd.avoid) is bool
    tick = Tick(step=1, coverage=np.float32(0.5), live=[np.int64(0), np.int64(2)], centre_x=0.0, centre_y=0.0)  # type: ignore[arg-type]
    assert decode(encode(tick)) == Tick(step=1, coverage=0.5, live=(0, 2), centre_x=0.0, centre_y=0.0)


# --------------------------------------------------------------------------- encode rejects


@pytest.mark.parametrize(
    ("msg", "fragment"),
    [
        (Pose(robot=1, step=1, x=math.nan, y=0.0, heading=0.0), "pose.x: non-finite"),
        (Pose(robot=-1, step=1, x=0.0, y=0.0, heading=0.0), "pose.robot: -1 out of range"),
        (Pose(robot=True, step=1, x=0.0, y=0.0, heading=0.0), "pose.robot: expected an int, got bool"),
        (Pose(robot=1, step=1, x="1", y=0.0, heading=0.0), "pose.x: expected a number, got str"),  # type: ignore[arg-type]
        (Command(robot=1, step=1, heading=0.0, distance=-0.5, avoid=False), "command.distance: -0.5 below"),
        (Command(robot=1, step=1, heading=0.0, distance=1.0, avoid=1), "command.avoid: expected a bool, got int"),  # type: ignore[arg-type]
        (Event(step=1, name="no_such_event"), "event.name: 'no_such_event' is not one of"),
        (Tick(step=1, coverage=0.5, live=(0, -2), centre_x=0.0, centre_y=0.0), "tick.live[1]: -2 out of range"),
        (Tick(step=1, coverage=0.5, live={0}, centre_x=0.0, centre_y=0.0), "tick.live: expected an array"),  # type: ignore[arg-type]
        (
            Feedback(1, 1, 0.0, 0.0, 0.0, 0.0, 0.0, True, Contact(0.0, 0.0, 0.0, math.inf, 0.0, 1.0)),
            "feedback.contact.d_star: non-finite",
        ),
        (RunInfo("bad id!", 1, "", 1, (), "pvfh"), "run_info.run_id: 'bad id!' does not match"),
        (RunInfo("r", 1, "", 1, (), "pvfh", (("a", "b", "c"),)), "run_info.params[0]: expected 2 items"),  # type: ignore[arg-type]
    ],
)
def test_encode_rejects_invalid_fields(msg: Message, fragment: str) -> None:
    with pytest.raises(EncodeError) as info:
        encode(msg)
    assert fragment in str(info.value)


def test_encode_rejects_non_messages() -> None:
    with pytest.raises(EncodeError, match="not a protocol message: dict"):
        encode({"k": "pose"})  # type: ignore[arg-type]


# --------------------------------------------------------------------------- decode rejects


def test_rejects_what_is_not_bytes_or_too_large() -> None:
    rejects("a string", "payload must be bytes, got str")
    rejects(None, "payload must be bytes, got nil")
    rejects(b"\x00" * (MAX_PAYLOAD_BYTES + 1), "over the limit")


def test_accepts_bytearray_and_memoryview() -> None:
    data = encode(samples()[1])
    assert decode(bytearray(data)) == samples()[1]
    assert decode(memoryview(data)) == samples()[1]


def test_rejects_what_is_not_msgpack() -> None:
    good = encode(samples()[1])
    rejects(b"", "not valid msgpack", "truncated")
    rejects(good[:-1], "not valid msgpack", "truncated")
    rejects(good + b"\x00", "trailing bytes")
    rejects(b"\xc1", "not valid msgpack")  # a reserved type byte
    rejects(b"\x91" * 5000, "expected a msgpack map, got array")
    rejects(b"\xdf\xff\xff\xff\xff", "truncated")  # a map claiming 4 G pairs
    rejects(b"\xa2\xff\xfe", "not valid UTF-8")
    rejects(pack({1: 2}), "missing protocol version")  # non-string map key
    rejects(pack(msgpack.ExtType(1, b"xy")), "not valid msgpack")


def test_rejects_what_is_not_a_message_map() -> None:
    rejects(pack([1, 2]), "payload: expected a msgpack map, got array")
    rejects(pack(7), "payload: expected a msgpack map, got int")
    rejects(pack({"x": 1.0, "v": 1, "k": "pose"}), "the first two keys must be 'v' and 'k'")
    rejects(pack({"v": [1], "k": "pose"}), "payload: expected the version, got array")
    rejects(pack({"k": "pose"}), "missing protocol version 'v'")
    rejects(pack({"v": 1}), "missing kind 'k'")
    rejects(pack({"v": 2, "k": "pose"}), "unsupported protocol version 2")
    rejects(pack({"v": True, "k": "pose"}), "unsupported protocol version True")
    rejects(pack({"v": 1, "k": "teleport"}), "unknown kind 'teleport'")
    rejects(pack({"v": 1, "k": b"pose"}), "unknown kind b'pose'")


def test_rejects_missing_and_unknown_fields() -> None:
    raw = wire(samples()[1])
    del raw["x"], raw["y"]
    rejects(pack(raw), "pose: missing field(s) 'x', 'y'")
    raw = wire(samples()[1])
    raw["z"] = 1.0
    rejects(pack(raw), "pose: unknown field 'z'")
    rejects(pack(raw)[:-1] + b"\x01", "pose: unknown field 'z'")  # whatever its value
    raw = wire(samples()[3])
    raw["contact"]["extra"] = 1
    rejects(pack(raw), "feedback.contact: unknown field 'extra'")
    raw = wire(samples()[3])
    raw["contact"] = [1, 2]
    rejects(pack(raw), "feedback.contact: expected a map, got array")


def test_rejects_repeated_fields() -> None:
    fields = [("y", 0.0), ("bearing", 0.0), ("d_star", 0.0), ("nx", 0.0), ("ny", 1.0)]
    rejects(raw_map(("v", 1), ("k", "contact"), ("x", 1.0), ("x", 2.0), *fields), "contact: field 'x' appears twice")
    rejects(raw_map(("v", 1), ("v", 1), ("k", "contact")), "missing kind 'k'")
    assert decode(raw_map(("k", "contact"), ("v", 1), ("x", 1.0), *fields)) == Contact(1.0, 0.0, 0.0, 0.0, 0.0, 1.0)


def test_defaulted_fields_are_still_required_on_the_wire() -> None:
    raw = wire(Event(step=1, name="run_started"))
    del raw["detail"]
    rejects(pack(raw), "event: missing field(s) 'detail'")


@pytest.mark.parametrize(
    ("index", "field", "value", "fragment"),
    [
        (1, "x", True, "pose.x: expected a number, got bool"),
        (1, "x", "1.0", "pose.x: expected a number, got str"),
        (1, "x", None, "pose.x: expected a number, got nil"),
        (1, "x", math.nan, "pose.x: non-finite float nan"),
        (1, "y", math.inf, "pose.y: non-finite float inf"),
        (1, "heading", -math.inf, "pose.heading: non-finite float -inf"),
        (1, "robot", 1.0, "pose.robot: expected an int, got float"),
        (1, "robot", False, "pose.robot: expected an int, got bool"),
        (1, "robot", -1, "pose.robot: -1 out of range [0, 2147483648)"),
        (1, "robot", 2**31, "pose.robot: 2147483648 out of range"),
        (1, "step", -5, "pose.step: -5 out of range"),
        (1, "step", 2**63, "pose.step: 9223372036854775808 out of range"),
        (2, "distance", -0.001, "command.distance: -0.001 below the minimum 0.0"),
        (2, "avoid", 1, "command.avoid: expected a bool, got int"),
        (4, "live", [0, "1"], "tick.live[1]: expected an int, got str"),
        (4, "live", "01", "tick.live: expected an array, got str"),
        (4, "live", list(range(MAX_ITEMS + 1)), "tick.live: 4097 items, over the limit of 4096"),
        (4, "live", [[0]], "tick.live[0]: expected an int, got array"),
        (3, "contact", {"x": {}}, "feedback.contact.x: expected a number, got map"),
        (5, "robot", -2, "event.robot: -2 out of range [0, 2147483648) or one of [-1]"),
        (5, "name", "made_up", "event.name: 'made_up' is not one of"),
        (5, "detail", b"bytes", "event.detail: expected a str, got bytes"),
        (5, "detail", "x" * (MAX_STR_CHARS + 1), "event.detail: string of 4097 characters, over the limit of 4096"),
        (6, "run_id", "a/b", "run_info.run_id: 'a/b' does not match"),
        (6, "run_id", "abc\n", "run_info.run_id: 'abc\\n' does not match"),
        (6, "seed", -1, "run_info.seed: -1 out of range"),
        (6, "scenario_toml", "x" * (MAX_SCENARIO_CHARS + 1), "run_info.scenario_toml: string of 524289"),
        (6, "params", [["a", "b", "c"]], "run_info.params[0]: expected 2 items, got 3"),
        (6, "params", [["a", 1]], "run_info.params[0][1]: expected a str, got int"),
        (6, "robots", [0, -1], "run_info.robots[1]: -1 out of range"),
    ],
)
def test_rejects_bad_field_values(index: int, field: str, value: object, fragment: str) -> None:
    raw = wire(samples()[index])
    raw[field] = value
    rejects(pack(raw), fragment)


def test_bytes_is_not_str_nor_str_bytes() -> None:
    raw = wire(samples()[6])
    raw["policy"] = b"pvfh"
    rejects(pack(raw), "run_info.policy: expected a str, got bytes")


def test_limits_at_the_edges_are_accepted() -> None:
    edge = Pose(robot=2**31 - 1, step=2**31 - 1, x=-1e308, y=1e308, heading=0.0)
    assert decode(encode(edge)) == edge
    assert decode(encode(Command(robot=0, step=0, heading=0.0, distance=0.0, avoid=True))).distance == 0.0  # type: ignore[union-attr]
    big = RunInfo("r" * 64, 2**64 - 1, "x" * MAX_SCENARIO_CHARS, 2**31 - 1, tuple(range(MAX_ITEMS)), "p")
    assert decode(encode(big)) == big
    assert decode(encode(Event(step=0, name="run_started", robot=NO_ROBOT))) == Event(0, "run_started")


# --------------------------------------------------------------------------- fuzzing


def decodes_or_rejects(data: bytes) -> None:
    """`decode` either returns a message that re-encodes, or raises DecodeError; nothing else."""
    try:
        msg = decode(data)
    except DecodeError as exc:
        assert str(exc)
        return
    assert type(msg) in KINDS.values()
    assert decode(encode(msg)) == msg


def same_verdict_on_both_paths(data: bytes) -> None:
    """The C fast path accepts nothing the schema reader would reject, and decodes the same."""
    fast = codec._fast_decode(data)
    if fast is None:
        return
    assert codec._decode(data) == fast


@settings(max_examples=500, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=300))
def test_fuzz_arbitrary_bytes(data: bytes) -> None:
    decodes_or_rejects(data)
    same_verdict_on_both_paths(data)


@st.composite
def mutated(draw: st.DrawFn) -> bytes:
    """A valid payload with a few bytes flipped, inserted, deleted, or cut short."""
    data = bytearray(encode(draw(any_message)))
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "insert", "delete", "truncate"]))
        at = draw(st.integers(0, max(0, len(data) - 1)))
        if op == "flip" and data:
            data[at] ^= draw(st.integers(1, 255))
        elif op == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=4))
        elif op == "delete" and data:
            del data[at]
        elif op == "truncate":
            del data[at:]
    return bytes(data)


@settings(max_examples=1000, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_fuzz_mutated_payloads(data: bytes) -> None:
    decodes_or_rejects(data)
    same_verdict_on_both_paths(data)


@settings(max_examples=300)
@given(
    st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10) | st.binary(max_size=10),
        lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
        max_leaves=20,
    )
)
def test_fuzz_well_formed_msgpack_of_any_shape(obj: object) -> None:
    if isinstance(obj, int) and not -(2**63) <= obj < 2**64:
        return  # msgpack cannot carry it
    for value in (obj, {"v": 1, "k": "pose", "x": obj}, {"v": 1, "k": "feedback", "contact": obj}):
        try:
            data = pack(value)
        except (OverflowError, TypeError, ValueError):
            continue  # a nested int msgpack cannot carry
        decodes_or_rejects(data)
        same_verdict_on_both_paths(data)


def hostile_payloads() -> list[bytes]:
    """Close to MAX_PAYLOAD_BYTES of tiny containers: what costs a naive decoder most."""
    envelope = pack({"v": 1, "k": "tick", "step": 1, "coverage": 0.5, "centre_x": 0.0, "centre_y": 0.0})
    many_arrays = b"\xdc\x10\x00" + b"\x90" * 4096  # an array of 4096 empty arrays
    count = (MAX_PAYLOAD_BYTES - len(envelope) - 16) // len(many_arrays)
    as_live = b"\x87" + envelope[1:] + pack("live") + b"\xdc" + count.to_bytes(2, "big") + many_arrays * count
    return [
        b"\x91" * (MAX_PAYLOAD_BYTES - 1) + b"\xc0",  # deep nesting
        b"\xdc" + count.to_bytes(2, "big") + many_arrays * count,  # a million objects at the top
        as_live,  # the same inside a field
        pack({"v": 1, "k": "event", "detail": "x" * (MAX_PAYLOAD_BYTES - 100)}),  # a huge string
    ]


def test_hostile_payloads_are_rejected_without_building_them() -> None:
    # decode reads by the schema, so it never materialises the million objects.
    for data in hostile_payloads():
        assert len(data) <= MAX_PAYLOAD_BYTES
        tracemalloc.start()
        try:
            rejects(data)
            _, peak_bytes = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert peak_bytes < 4 * MAX_PAYLOAD_BYTES, f"decode peaked at {peak_bytes / 1e6:.1f} MB"
