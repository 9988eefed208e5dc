"""The codec: round trips for every kind, conversion at the boundary, strict rejection, fuzzing.

Hypothesis strategies are built from `msgspec.inspect.type_info(cls)`, the
very field constraints the codec decodes with, so a new message kind or a new
limit is covered without touching this file. Hostile payloads are built by
hand with `msgpack` (a second, independent msgpack implementation).
"""

from __future__ import annotations

import math
import tracemalloc
from typing import Annotated, Any

import msgpack
import msgspec
import msgspec.inspect as mi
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
    EVENT_NAMES,
    FLOAT_MAX,
    KINDS,
    MAX_BROADCAST_BYTES,
    MAX_INBOX,
    MESSAGE_TYPES,
    NO_ROBOT,
    OLDEST_READ_VERSION,
    PROTOCOL_VERSION,
    Answer,
    Command,
    Contact,
    Event,
    Feedback,
    Message,
    Pose,
    Received,
    RunInfo,
    RunResult,
    Tick,
)

V = PROTOCOL_VERSION

# --------------------------------------------------------------------------- strategies


def strategy(t: mi.Type) -> st.SearchStrategy[Any]:
    """Valid Python values for one msgspec type, within its constraints."""
    if isinstance(t, mi.IntType):
        lo = -(2**63) if t.ge is None else t.ge
        hi = 2**64 - 1 if t.lt is None and t.le is None else (t.le if t.le is not None else t.lt - 1)
        return st.integers(lo, hi)
    if isinstance(t, mi.FloatType):
        return st.floats(t.ge, t.le, allow_nan=False, allow_infinity=False)
    if isinstance(t, mi.BoolType):
        return st.booleans()
    if isinstance(t, mi.StrType):
        cap = min(t.max_length or MAX_STR_CHARS, 50)
        if t.pattern is not None:
            return st.from_regex(t.pattern).filter(lambda s: len(s) <= (t.max_length or MAX_STR_CHARS))
        return st.text(max_size=cap)
    if isinstance(t, mi.VarTupleType):
        return st.lists(strategy(t.item_type), max_size=min(t.max_length or MAX_ITEMS, 8)).map(tuple)
    if isinstance(t, mi.TupleType):
        return st.tuples(*(strategy(item) for item in t.item_types))
    if isinstance(t, mi.UnionType):
        return st.one_of(*(strategy(member) for member in t.types))
    if isinstance(t, mi.NoneType):
        return st.none()
    if isinstance(t, mi.BytesType):
        return st.binary(max_size=min(t.max_length or MAX_ITEMS, 64))
    if isinstance(t, mi.DictType):
        cap = min(t.max_length or MAX_ITEMS, 8)
        return st.dictionaries(strategy(t.key_type), strategy(t.value_type), max_size=cap)
    if isinstance(t, mi.StructType):  # written at the current version (older ones are only read)
        fields = {f.name: strategy(f.type) if f.name != "v" else st.just(PROTOCOL_VERSION) for f in t.fields}
        for name in getattr(t.cls, "OPTIONAL", ()):  # left out of the payload while unset (inspect drops UNSET)
            fields[name] = st.one_of(st.just(msgspec.UNSET), fields[name])
        return st.builds(t.cls, **fields)
    raise TypeError(f"no strategy for {t!r}")


def messages(cls: type[Message]) -> st.SearchStrategy[Message]:
    """Valid messages of one kind."""
    return strategy(mi.type_info(cls))


any_message = st.sampled_from(MESSAGE_TYPES).flatmap(messages)


def samples() -> list[Message]:
    """One hand-written valid message of every kind."""
    contact = Contact(x=1.0, y=2.0, bearing=0.5, d_star=0.05, nx=0.0, ny=1.0)
    return [
        Pose(robot=3, step=7, x=1.5, y=2.5, heading=-1.0),
        Command(robot=3, step=8, heading=0.25, distance=1.2, avoid=False),
        Answer(robot=3, step=7, x=1.5, y=2.5, heading=-1.0, move_heading=0.25, distance=1.2, avoid=False),
        Feedback(
            robot=3, step=7, x=1.5, y=2.5, heading=0.1, centre_x=10.0, centre_y=10.0, executed=True, contact=contact
        ),
        Tick(step=7, coverage=0.42, live=(0, 1, 3), centre_x=10.0, centre_y=10.0),
        Event(step=7, name="robot_lost", robot=NO_ROBOT, detail="", value=12.5),
        RunInfo(run_id="run-1", config=b"\x81\xa6run_id\xa5run-1"),
        RunResult(
            run_id="run-1",
            scenario="sim1",
            policy="pvfh",
            seed=42,
            measure="goal",
            success=True,
            steps=33,
            robot_steps={0: 33, 2: 31},
            final_coverage=0.25,
            steps_run=33,
            robots=3,
            robots_lost=(1,),
            losses=1,
            timings={"wall_s": 1.5},
        ),
    ]


POSE, COMMAND, ANSWER, FEEDBACK, TICK, EVENT, RUN_INFO, RESULT = range(8)  # indexes into samples()


def fields_of(cls: type[msgspec.Struct]) -> tuple[str, ...]:
    """The fields a payload of `cls` carries with its optional ones (`OPTIONAL`) unset."""
    optional = getattr(cls, "OPTIONAL", ())
    return tuple(f for f in cls.__struct_fields__ if f not in optional)


def wire(msg: Message) -> dict[str, Any]:
    """The unpacked map of a valid encoding, to tamper with."""
    result: dict[str, Any] = msgpack.unpackb(encode(msg), strict_map_key=False)
    return result


def pack(obj: object) -> bytes:
    data: bytes = msgpack.packb(obj, use_bin_type=True)
    return data


def raw_map(*pairs: tuple[object, object], header: bytes | None = None) -> bytes:
    """A msgpack map of `pairs` as given: in this order, repeats kept (a fixmap, or after `header`)."""
    start = header if header is not None else bytes([0x80 | len(pairs)])
    return start + b"".join(pack(key) + pack(value) for key, value in pairs)


def rejects(data: object, *fragments: str) -> str:
    """Assert `decode(data)` raises DecodeError whose message holds every fragment."""
    with pytest.raises(DecodeError) as info:
        decode(data)  # type: ignore[arg-type]
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    return message


# --------------------------------------------------------------------------- the types


def test_every_kind_has_a_sample() -> None:
    assert [type(m) for m in samples()] == list(MESSAGE_TYPES)


def test_kinds_are_the_wire_tags() -> None:
    assert set(KINDS) == {"pose", "command", "answer", "feedback", "tick", "event", "run_info", "result"}
    for kind, cls in KINDS.items():
        config = cls.__struct_config__
        assert (cls.KIND, config.tag, config.tag_field) == (kind, kind, "k")
        assert config.frozen and config.forbid_unknown_fields
    assert Contact.__struct_config__.tag is None and Contact.__struct_config__.forbid_unknown_fields
    assert Contact not in MESSAGE_TYPES


def test_an_answer_is_a_pose_and_the_next_command() -> None:
    """An answer carries the pose after step k and the command for step k+1, field for field (version 4)."""
    pose, cmd, answer = samples()[POSE], samples()[COMMAND], samples()[ANSWER]
    assert Answer.of(pose, cmd) == answer and answer.pose() == pose and answer.command() == cmd
    said = msgspec.structs.replace(cmd, broadcast=b"hi")
    assert Answer.of(pose, said).broadcast == b"hi" and Answer.of(pose, said).command() == said
    decoded = codec.ANSWER.decode(encode(answer))
    assert decoded.command() == cmd and decoded.pose() == pose


def test_messages_are_frozen_values() -> None:
    pose = samples()[POSE]
    with pytest.raises(AttributeError):
        pose.x = 2.0  # type: ignore[misc]
    assert msgspec.structs.replace(pose, x=2.0) == Pose(robot=3, step=7, x=2.0, y=2.5, heading=-1.0)
    assert pose.v == PROTOCOL_VERSION and pose.KIND == "pose"
    assert len({pose, Pose(robot=3, step=7, x=1.5, y=2.5, heading=-1.0)}) == 1  # hashable, equal by value


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda cls: cls.KIND)
@given(data=st.data())
def test_round_trip(cls: type[Message], data: st.DataObject) -> None:
    msg = data.draw(messages(cls))
    payload = encode(msg)
    decoded = decode(payload)
    assert decoded == msg
    assert type(decoded) is cls
    assert codec.decoder(cls).decode(payload) == msg
    assert codec.encode_prechecked(msg) == payload


def test_encode_prechecked_refuses_what_cannot_be_encoded_but_leaves_the_limits_to_the_receiver() -> None:
    """What its caller vouches for (every field in its limits) is the one thing it does not check."""
    with pytest.raises(EncodeError, match="not a protocol message: dict"):
        codec.encode_prechecked({"k": "pose"})  # type: ignore[arg-type]
    with pytest.raises(EncodeError, match=r"pose\.x: cannot encode a object"):
        codec.encode_prechecked(Pose(robot=1, step=1, x=object(), y=0.0, heading=0.0))  # type: ignore[arg-type]
    wide = RunInfo(run_id="r", config=b"x" * (2 * MAX_SCENARIO_CHARS))
    with pytest.raises(EncodeError, match="over the limit of 1048576"):
        codec.encode_prechecked(wide)
    out_of_limits = Command(robot=1, step=1, heading=0.0, distance=-0.5, avoid=False)
    payload = codec.encode_prechecked(out_of_limits)
    with pytest.raises(DecodeError, match=r"command.distance: expected float >= 0.0"):
        codec.COMMAND.decode(payload)


def test_payload_is_a_plain_msgpack_map() -> None:
    # Any msgpack reader gets a dict: the kind first, every field, the version last.
    for msg in samples():
        raw = wire(msg)
        assert list(raw) == ["k", *fields_of(type(msg))]
        assert fields_of(type(msg))[-1] == "v"
        assert raw["v"] == PROTOCOL_VERSION and raw["k"] == msg.KIND
    contact = wire(samples()[FEEDBACK])["contact"]
    assert contact == {"x": 1.0, "y": 2.0, "bearing": 0.5, "d_star": 0.05, "nx": 0.0, "ny": 1.0}
    assert wire(msgspec.structs.replace(samples()[FEEDBACK], contact=None))["contact"] is None


def test_optional_fields_travel_only_when_set() -> None:
    """`command.broadcast` and `feedback.inbox` (robot-to-robot messages): absent while unset, so a run
    without ``[comms]`` writes the bytes it wrote before they existed; set, each is one more key before `v`."""
    cmd, fb = samples()[COMMAND], samples()[FEEDBACK]
    assert Command.OPTIONAL == ("broadcast",) and Feedback.OPTIONAL == ("inbox",)
    assert cmd.broadcast is msgspec.UNSET and fb.inbox is msgspec.UNSET
    before = pack({"k": "command", "robot": 3, "step": 8, "heading": 0.25, "distance": 1.2, "avoid": False, "v": V})
    assert encode(cmd) == before  # the payload of a command as version 3 always wrote it (but for `v`)
    answer = samples()[ANSWER]
    assert Answer.OPTIONAL == ("broadcast",) and answer.broadcast is msgspec.UNSET
    assert list(wire(answer)) == ["k", "robot", "step", "x", "y", "heading", "move_heading", "distance", "avoid", "v"]
    loud = msgspec.structs.replace(answer, broadcast=b"\x00hi")
    assert list(wire(loud))[-2:] == ["broadcast", "v"] and codec.ANSWER.decode(encode(loud)) == loud
    said = msgspec.structs.replace(cmd, broadcast=b"\x00hi")
    assert list(wire(said)) == ["k", "robot", "step", "heading", "distance", "avoid", "broadcast", "v"]
    assert wire(said)["broadcast"] == b"\x00hi" and decode(encode(said)) == said
    assert codec.COMMAND.decode(encode(said)) == said
    heard = (Received(sender=1, bearing=3.0, distance=1.5, payload=b"a"), Received(2, 0.5, 2.0, b""))
    got = msgspec.structs.replace(fb, inbox=heard)
    assert list(wire(got))[-2:] == ["inbox", "v"]
    assert wire(got)["inbox"][0] == {"sender": 1, "bearing": 3.0, "distance": 1.5, "payload": b"a"}
    assert decode(encode(got)) == got and codec.FEEDBACK.decode(encode(got)) == got
    assert decode(encode(msgspec.structs.replace(fb, inbox=()))).inbox == ()  # set but empty: travels
    # Absent is allowed only for the optional field: any other missing key is still refused.
    raw = wire(said)
    del raw["broadcast"], raw["v"]
    rejects(pack(raw), "command: missing protocol version 'v'")
    raw = wire(cmd)
    del raw["avoid"]
    rejects(pack(raw), "command: missing field(s) 'avoid'")
    raw = wire(said)
    del raw["v"]
    rejects(pack(raw), "command: missing protocol version 'v'")
    # Their limits: bytes of at most MAX_BROADCAST_BYTES, at most MAX_INBOX messages of four fields each.
    raw = wire(said)
    raw["broadcast"] = b"x" * (MAX_BROADCAST_BYTES + 1)
    rejects(pack(raw), "command.broadcast: expected bytes of length <= 1024")
    raw["broadcast"] = "text"
    rejects(pack(raw), "command.broadcast: expected bytes, got str")
    raw = wire(got)
    raw["inbox"] = raw["inbox"] * (MAX_INBOX // 2 + 1)
    rejects(pack(raw), "feedback.inbox: expected array of length <= 256")
    raw = wire(got)
    raw["inbox"][1]["distance"] = -1.0
    rejects(pack(raw), "feedback.inbox[1].distance: expected float >= 0.0")
    raw = wire(got)
    raw["inbox"][0]["k"] = "received"
    rejects(pack(raw), "feedback.inbox[0]: unknown field 'k'")
    with pytest.raises(EncodeError):
        encode(msgspec.structs.replace(cmd, broadcast=b"x" * (MAX_BROADCAST_BYTES + 1)))


def test_a_payload_from_another_writer_decodes() -> None:
    # msgpack-python's own map of the fields, in another order, with a map 16 header: the same message.
    for msg in samples():
        raw = wire(msg)
        pairs = list(reversed(raw.items()))
        data = raw_map(*pairs, header=b"\xde" + len(pairs).to_bytes(2, "big"))
        assert decode(data) == msg
        assert codec.decoder(type(msg)).decode(data) == msg


def test_decoded_types_are_plain_python() -> None:
    info = decode(encode(samples()[RUN_INFO]))
    assert isinstance(info, RunInfo) and type(info.config) is bytes
    result = decode(encode(samples()[RESULT]))
    assert isinstance(result, RunResult) and type(result.robots_lost) is tuple and result.robot_steps == {0: 33, 2: 31}
    raw = wire(Pose(robot=1, step=2, x=1.0, y=2.0, heading=0.0))
    raw.update(x=3, y=-4)  # ints are accepted for float fields...
    pose = decode(pack(raw))
    assert isinstance(pose, Pose)
    assert type(pose.x) is float and pose.x == 3.0 and type(pose.y) is float  # ...and become floats
    raw["heading"] = np.float32(0.5).item()
    assert decode(pack(raw)) == Pose(robot=1, step=2, x=3.0, y=-4.0, heading=0.5)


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
    array_tick = Tick(step=1, coverage=0.5, live=np.arange(3), centre_x=0.0, centre_y=0.0)  # type: ignore[arg-type]
    assert decode(encode(array_tick)) == Tick(step=1, coverage=0.5, live=(0, 1, 2), centre_x=0.0, centre_y=0.0)


def test_the_protocol_imports_neither_numpy_nor_msgpack() -> None:
    import subprocess
    import sys

    probe = (
        "import sys; import pvfh_swarm.protocol.codec, pvfh_swarm.protocol.keys, pvfh_swarm.protocol.bus; "
        "print(sorted(m for m in ('numpy', 'msgpack') if m in sys.modules))"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True)
    assert done.stdout.strip() == "[]"


# --------------------------------------------------------------------------- encode rejects


@pytest.mark.parametrize(
    ("msg", "fragment"),
    [
        (Pose(robot=1, step=1, x=math.nan, y=0.0, heading=0.0), "pose.x: expected a finite float"),
        (Pose(robot=1, step=1, x=0.0, y=math.inf, heading=0.0), "pose.y: expected a finite float"),
        (Pose(robot=-1, step=1, x=0.0, y=0.0, heading=0.0), "pose.robot: expected int >= 0"),
        (Pose(robot=True, step=1, x=0.0, y=0.0, heading=0.0), "pose.robot: expected int, got bool"),
        (Pose(robot=1.0, step=1, x=0.0, y=0.0, heading=0.0), "pose.robot: expected int, got float"),  # type: ignore[arg-type]
        (Pose(robot=np.float64(1), step=1, x=0.0, y=0.0, heading=0.0), "pose.robot: expected int, got float"),  # type: ignore[arg-type]
        (Pose(robot=1, step=1, x="1", y=0.0, heading=0.0), "pose.x: expected float, got str"),  # type: ignore[arg-type]
        (Pose(robot=1, step=1, x=object(), y=0.0, heading=0.0), "pose.x: cannot encode a object"),  # type: ignore[arg-type]
        (Command(robot=1, step=1, heading=0.0, distance=-0.5, avoid=False), "command.distance: expected float >= 0.0"),
        (Command(robot=1, step=1, heading=0.0, distance=math.nan, avoid=False), "command.distance: expected float"),
        (Command(robot=1, step=1, heading=0.0, distance=1.0, avoid=1), "command.avoid: expected bool, got int"),  # type: ignore[arg-type]
        (Event(step=1, name="no_such_event"), "event.name: expected an event name (one of EVENT_NAMES)"),
        (Event(step=1, name="run_started", robot=-2), "event.robot: expected int >= -1"),
        (Tick(step=1, coverage=0.5, live=(0, -2), centre_x=0.0, centre_y=0.0), "tick.live[1]: expected int >= 0"),
        (Tick(step=1, coverage=0.5, live=5, centre_x=0.0, centre_y=0.0), "tick.live: expected array, got int"),  # type: ignore[arg-type]
        (Tick(step=2**31, coverage=0.5, live=(), centre_x=0.0, centre_y=0.0), "tick.step: expected int <= 2147483647"),
        (
            Feedback(1, 1, 0.0, 0.0, 0.0, 0.0, 0.0, True, Contact(0.0, 0.0, 0.0, math.inf, 0.0, 1.0)),
            "feedback.contact.d_star: expected a finite float",
        ),
        (Feedback(1, 1, 0.0, 0.0, 0.0, 0.0, 0.0, True, (1, 2)), "feedback.contact: expected a map or nil, got array"),  # type: ignore[arg-type]
        (RunInfo(run_id="bad id!", config=b""), "run_info.run_id: expected a run id"),
        (RunInfo(run_id="r", config="text"), "run_info.config: expected bytes, got str"),  # type: ignore[arg-type]
        (Pose(robot=1, step=1, x=0.0, y=0.0, heading=0.0, v=1), "pose: unsupported protocol version 1"),  # type: ignore[arg-type]
    ],
)
def test_encode_rejects_invalid_fields(msg: Message, fragment: str) -> None:
    with pytest.raises(EncodeError) as info:
        encode(msg)
    assert fragment in str(info.value)


def test_encode_rejects_non_messages_and_oversize_payloads() -> None:
    with pytest.raises(EncodeError, match="not a protocol message: dict"):
        encode({"k": "pose"})  # type: ignore[arg-type]
    with pytest.raises(EncodeError, match="not a protocol message: Contact"):
        encode(Contact(0.0, 0.0, 0.0, 0.0, 0.0, 1.0))  # type: ignore[arg-type]
    wide = RunInfo(run_id="r", config=b"x" * (2 * MAX_SCENARIO_CHARS))  # within the field's limit, over the payload's
    with pytest.raises(EncodeError, match=r"run_info: encoded size \d+ bytes, over the limit of 1048576"):
        encode(wide)


# --------------------------------------------------------------------------- decode rejects


def test_rejects_what_is_not_bytes_or_too_large() -> None:
    rejects("a string", "payload must be bytes, got str")
    rejects(None, "payload must be bytes, got nil")
    rejects(b"\x00" * (MAX_PAYLOAD_BYTES + 1), "payload of 1048577 bytes, over the limit of 1048576")
    with pytest.raises(DecodeError, match="over the limit"):
        codec.FEEDBACK.decode(bytearray(MAX_PAYLOAD_BYTES + 1))


def test_accepts_bytearray_and_memoryview() -> None:
    data = encode(samples()[POSE])
    assert decode(bytearray(data)) == samples()[POSE]
    assert decode(memoryview(data)) == samples()[POSE]
    assert codec.POSE.decode(memoryview(data)) == samples()[POSE]


def test_rejects_what_is_not_msgpack() -> None:
    good = encode(samples()[POSE])
    rejects(b"", "not valid msgpack", "truncated")
    rejects(good[:-1], "not valid msgpack", "truncated")
    rejects(good + b"\x00", "not valid msgpack", "trailing characters")
    rejects(b"\xc1", "not valid msgpack", "invalid opcode")  # a reserved type byte
    rejects(b"\x91" * 5000, "payload: expected a map, got array")
    rejects(b"\xdf\xff\xff\xff\xff", "truncated")  # a map claiming 4 G pairs
    raw = wire(samples()[EVENT])
    raw["detail"] = "@@"
    rejects(pack(raw).replace(b"\xa2@@", b"\xa2\xff\xfe"), "not valid msgpack", "UTF-8")
    rejects(pack({1: 2}), "payload (a key): expected str, got int")  # non-string map key
    rejects(pack(msgpack.ExtType(1, b"xy")), "payload: expected a map, got ext")


def test_rejects_what_is_not_a_message_map() -> None:
    rejects(pack([1, 2]), "payload: expected a map, got array")
    rejects(pack(7), "payload: expected a map, got int")
    rejects(pack("pose"), "payload: expected a map, got str")
    rejects(pack({"v": V}), "payload: missing kind 'k'")
    rejects(pack({"k": "teleport", "v": V}), "payload: unknown kind 'teleport'")
    rejects(pack({"k": "contact", "v": V}), "payload: unknown kind 'contact'")  # nested only, since version 2
    rejects(pack({"k": b"pose", "v": V}), "payload.k: expected str, got bytes")
    rejects(pack({"k": ["pose"], "v": V}), "payload.k: expected str, got array")


def test_rejects_other_versions() -> None:
    raw = wire(samples()[POSE])
    del raw["v"]
    rejects(pack(raw), "pose: missing protocol version 'v'")
    for version in (1, 5, 0, -1, True, "3", 3.0, None, [3]):
        raw["v"] = version
        rejects(pack(raw), f"pose: unsupported protocol version {version!r} (expected {PROTOCOL_VERSION})")
    assert OLDEST_READ_VERSION == 2
    for old_version in (2, 3):  # the kinds unchanged since version 2 read as it wrote them (old logs)
        for index in (POSE, COMMAND, FEEDBACK, TICK, EVENT):
            raw = wire(samples()[index])
            raw["v"] = old_version
            assert decode(pack(raw)) == msgspec.structs.replace(samples()[index], v=old_version)
    result = wire(samples()[RESULT])
    result["v"] = 3  # changed in version 3, read from then on (old logs)
    assert decode(pack(result)) == msgspec.structs.replace(samples()[RESULT], v=3)
    result["v"] = 2
    rejects(pack(result), "result: unsupported protocol version 2 (expected 3 to 4)")
    for index in (RUN_INFO, ANSWER):  # this version only: an agent and a world of two versions do not run together
        for old_version in (2, 3):
            new = wire(samples()[index])
            new["v"] = old_version
            rejects(pack(new), f"unsupported protocol version {old_version} (expected {PROTOCOL_VERSION})")
    # A payload exactly as version 1 wrote it: the envelope first, then the fields.
    old = pack({"v": 1, "k": "pose", "robot": 3, "step": 7, "x": 1.5, "y": 2.5, "heading": -1.0})
    rejects(old, f"pose: unsupported protocol version 1 (expected {PROTOCOL_VERSION})")
    with pytest.raises(DecodeError, match="unsupported protocol version 1"):
        codec.POSE.decode(old)


def test_rejects_missing_and_unknown_fields() -> None:
    raw = wire(samples()[POSE])
    del raw["x"], raw["y"]
    rejects(pack(raw), "pose: missing field(s) 'x', 'y'")
    raw = wire(samples()[POSE])
    raw["z"] = 1.0
    rejects(pack(raw), "pose: unknown field 'z'")
    raw = wire(samples()[POSE])
    raw["z"] = [[[[]]]]
    rejects(pack(raw), "pose: unknown field 'z'")  # whatever its value
    raw = wire(samples()[FEEDBACK])
    raw["contact"]["extra"] = 1
    rejects(pack(raw), "feedback.contact: unknown field 'extra'")
    raw = wire(samples()[FEEDBACK])
    del raw["contact"]["ny"]
    rejects(pack(raw), "feedback.contact: missing field(s) 'ny'")
    raw = wire(samples()[FEEDBACK])
    raw["contact"] = [1, 2]
    rejects(pack(raw), "feedback.contact: expected a map or nil, got array")
    raw = wire(samples()[FEEDBACK])
    raw["contact"]["k"] = "contact"
    rejects(pack(raw), "feedback.contact: unknown field 'k'")  # a nested contact carries no kind...
    raw = wire(samples()[FEEDBACK])
    raw["contact"]["v"] = V
    rejects(pack(raw), "feedback.contact: unknown field 'v'")  # ...and no version


def test_rejects_repeated_fields() -> None:
    pose = list(wire(samples()[POSE]).items())
    rejects(raw_map(*pose, ("x", 2.0)), "pose: field 'x' appears twice")
    rejects(raw_map(("x", 2.0), *pose), "pose: field 'x' appears twice")
    rejects(raw_map(*pose, ("v", V)), "pose: field 'v' appears twice")
    rejects(raw_map(("k", "pose"), *pose), "pose: field 'k' appears twice")
    # One field twice, another missing: the map has the right length but still not each field once.
    without_y = [(key, value) for key, value in pose if key != "y"]
    rejects(raw_map(*without_y, ("x", 2.0)), "pose: field 'x' appears twice")


@pytest.mark.parametrize("repeated", ["x", "k", "v", "step"])
def test_a_key_repeated_in_place_of_the_absent_optional_field_is_refused(repeated: str) -> None:
    """A feedback without `inbox` has one key fewer than its fields: a map of all of them repeats one."""
    feedback = list(wire(samples()[FEEDBACK]).items())
    assert "inbox" not in dict(feedback)
    again = (repeated, dict(feedback)[repeated])
    for data in (raw_map(*feedback, again), raw_map(again, *feedback)):
        rejects(data, f"feedback: field {repeated!r} appears twice")
        with pytest.raises(DecodeError, match=f"field '{repeated}' appears twice"):
            codec.FEEDBACK.decode(data)
    answer = [(key, value) for key, value in wire(samples()[ANSWER]).items() if key != "broadcast"]
    with pytest.raises(DecodeError, match="field 'x' appears twice"):
        codec.ANSWER.decode(raw_map(*answer, ("x", 9.0)))


def test_what_the_map_length_check_does_not_see() -> None:
    # Documented in docs/PROTOCOL.md: a repeated key is caught by the length of the top-level map
    # only. Inside the nested contact, msgspec (like msgpack-python's dict) keeps the last value;
    # and a top-level map that repeats one key in place of a defaulted field has the right length,
    # so the default is taken. Either way the result is a well-formed message.
    contact = list(wire(samples()[FEEDBACK])["contact"].items())
    raw = wire(samples()[FEEDBACK])
    raw["contact"] = "@"
    fb = decode(pack(raw).replace(b"\xa1@", raw_map(*contact, ("x", 9.0))))
    assert isinstance(fb, Feedback) and fb.contact is not None and fb.contact.x == 9.0
    event = [(key, value) for key, value in wire(samples()[EVENT]).items() if key != "value"]
    assert decode(raw_map(*event, ("detail", "again"))) == Event(step=7, name="robot_lost", detail="again")


def test_defaulted_fields_are_still_required_on_the_wire() -> None:
    for name in ("robot", "detail", "value"):
        raw = wire(Event(step=1, name="run_started"))
        del raw[name]
        rejects(pack(raw), f"event: missing field(s) {name!r}")
        with pytest.raises(DecodeError, match=f"event: missing field\\(s\\) '{name}'"):
            codec.EVENT.decode(pack(raw))
    raw = wire(samples()[RUN_INFO])
    del raw["config"]
    rejects(pack(raw), "run_info: missing field(s) 'config'")


@pytest.mark.parametrize(
    ("index", "field", "value", "fragment"),
    [
        (POSE, "x", True, "pose.x: expected float, got bool"),
        (POSE, "x", "1.0", "pose.x: expected float, got str"),
        (POSE, "x", None, "pose.x: expected float, got nil"),
        (POSE, "x", [1.0], "pose.x: expected float, got array"),
        (POSE, "x", math.nan, "pose.x: expected a finite float"),
        (POSE, "y", math.inf, "pose.y: expected a finite float"),
        (POSE, "heading", -math.inf, "pose.heading: expected a finite float"),
        (POSE, "robot", 1.0, "pose.robot: expected int, got float"),
        (POSE, "robot", False, "pose.robot: expected int, got bool"),
        (POSE, "robot", -1, "pose.robot: expected int >= 0"),
        (POSE, "robot", 2**31, "pose.robot: expected int <= 2147483647"),
        (POSE, "step", -5, "pose.step: expected int >= 0"),
        (POSE, "step", 2**63, "pose.step: expected int <= 2147483647"),
        (POSE, "step", 2**64 - 1, "pose.step: expected int <= 2147483647"),
        (COMMAND, "distance", -0.001, "command.distance: expected float >= 0.0"),
        (COMMAND, "distance", math.nan, "command.distance: expected float >= 0.0"),
        (COMMAND, "distance", math.inf, "command.distance: expected a finite float"),
        (COMMAND, "avoid", 1, "command.avoid: expected bool, got int"),
        (COMMAND, "avoid", None, "command.avoid: expected bool, got nil"),
        (ANSWER, "x", math.nan, "answer.x: expected a finite float"),
        (ANSWER, "heading", math.inf, "answer.heading: expected a finite float"),
        (ANSWER, "move_heading", math.nan, "answer.move_heading: expected a finite float"),
        (ANSWER, "move_heading", "0", "answer.move_heading: expected float, got str"),
        (ANSWER, "distance", -0.001, "answer.distance: expected float >= 0.0"),
        (ANSWER, "distance", math.inf, "answer.distance: expected a finite float"),
        (ANSWER, "avoid", 1, "answer.avoid: expected bool, got int"),
        (ANSWER, "robot", -1, "answer.robot: expected int >= 0"),
        (ANSWER, "step", 2**31, "answer.step: expected int <= 2147483647"),
        (ANSWER, "broadcast", "text", "answer.broadcast: expected bytes, got str"),
        (ANSWER, "broadcast", b"x" * (MAX_BROADCAST_BYTES + 1), "answer.broadcast: expected bytes of length <= 1024"),
        (FEEDBACK, "executed", "yes", "feedback.executed: expected bool, got str"),
        (FEEDBACK, "contact", {"x": {}}, "feedback.contact.x: expected float, got a map"),
        (FEEDBACK, "contact", 0, "feedback.contact: expected a map or nil, got int"),
        (TICK, "live", [0, "1"], "tick.live[1]: expected int, got str"),
        (TICK, "live", "01", "tick.live: expected array, got str"),
        (TICK, "live", list(range(MAX_ITEMS + 1)), "tick.live: expected array of length <= 4096"),
        (TICK, "live", [[0]], "tick.live[0]: expected int, got array"),
        (TICK, "live", [2**31], "tick.live[0]: expected int <= 2147483647"),
        (TICK, "coverage", math.nan, "tick.coverage: expected a finite float"),
        (EVENT, "robot", -2, "event.robot: expected int >= -1"),
        (EVENT, "robot", 2**31, "event.robot: expected int <= 2147483647"),
        (EVENT, "name", "made_up", "event.name: expected an event name (one of EVENT_NAMES)"),
        (EVENT, "name", "robot_lost\n", "event.name: expected an event name"),
        (EVENT, "name", "xrobot_lost", "event.name: expected an event name"),
        (EVENT, "name", 7, "event.name: expected str, got int"),
        (EVENT, "detail", b"bytes", "event.detail: expected str, got bytes"),
        (EVENT, "detail", "x" * (MAX_STR_CHARS + 1), "event.detail: expected str of length <= 4096"),
        (EVENT, "value", math.nan, "event.value: expected a finite float"),
        (RUN_INFO, "run_id", "a/b", "run_info.run_id: expected a run id (1-64 of A-Z a-z 0-9 _ -)"),
        (RUN_INFO, "run_id", "abc\n", "run_info.run_id: expected a run id"),
        (RUN_INFO, "run_id", "", "run_info.run_id: expected a run id"),
        (RUN_INFO, "run_id", "r" * 65, "run_info.run_id: expected a run id"),
        (RUN_INFO, "config", "text", "run_info.config: expected bytes, got str"),
        (RESULT, "seed", -1, "result.seed: expected int >= 0"),
        (RESULT, "steps", -1, "result.steps: expected int >= 0"),
        (RESULT, "robot_steps", {"a": 1}, "result.robot_steps"),
        (RESULT, "robot_steps", {i: 1 for i in range(MAX_ITEMS + 1)}, "result.robot_steps: expected a map of length"),
        (RESULT, "final_coverage", math.nan, "result.final_coverage: expected a finite float"),
        (RESULT, "failed", "x" * (MAX_STR_CHARS + 1), "result.failed: expected str of length"),
        (RESULT, "robots_lost", [0, -1], "result.robots_lost[1]: expected int >= 0"),
    ],
)
def test_rejects_bad_field_values(index: int, field: str, value: object, fragment: str) -> None:
    raw = wire(samples()[index])
    raw[field] = value
    rejects(pack(raw), fragment)
    with pytest.raises(DecodeError) as info:
        codec.decoder(type(samples()[index])).decode(pack(raw))
    assert fragment in str(info.value)


def float_fields(t: mi.Type, path: str) -> list[str]:
    """Every float field reachable from `t`, as paths like "contact.d_star"."""
    if isinstance(t, mi.FloatType):
        return [path]
    if isinstance(t, mi.UnionType):
        return [p for member in t.types for p in float_fields(member, path)]
    if isinstance(t, mi.StructType):
        return [p for f in t.fields for p in float_fields(f.type, f"{path}.{f.name}".lstrip("."))]
    return []


FLOAT_FIELDS = [(i, path) for i, msg in enumerate(samples()) for path in float_fields(mi.type_info(type(msg)), "")]


@pytest.mark.parametrize("value", [math.nan, -math.nan, math.inf, -math.inf], ids=["nan", "-nan", "inf", "-inf"])
@pytest.mark.parametrize(("index", "path"), FLOAT_FIELDS, ids=[f"{samples()[i].KIND}.{p}" for i, p in FLOAT_FIELDS])
def test_every_float_field_rejects_non_finite(index: int, path: str, value: float) -> None:
    msg = samples()[index]
    where = f"{msg.KIND}.{path}: expected"
    raw = wire(msg)
    if path.startswith("contact."):
        assert isinstance(msg, Feedback) and msg.contact is not None
        raw["contact"][path.removeprefix("contact.")] = value
        bad: Message = msgspec.structs.replace(
            msg, contact=msgspec.structs.replace(msg.contact, **{path.removeprefix("contact."): value})
        )
    else:
        raw[path] = value
        bad = msgspec.structs.replace(msg, **{path: value})
    rejects(pack(raw), where)
    with pytest.raises(EncodeError, match=where):
        encode(bad)


def test_msgspec_rejects_nan_against_any_bound() -> None:
    # The assumption behind `Finite`: a NaN fails a `ge`/`le` check (msgspec tests `not x >= lo`), it is
    # not let through because every comparison with NaN is false. Checked on msgspec itself.
    nan = msgspec.msgpack.encode(math.nan)
    for meta in (msgspec.Meta(ge=0.0), msgspec.Meta(le=0.0), msgspec.Meta(ge=-FLOAT_MAX, le=FLOAT_MAX)):
        with pytest.raises(msgspec.ValidationError):
            msgspec.msgpack.decode(nan, type=Annotated[float, meta])
    assert math.isnan(msgspec.msgpack.decode(nan, type=float))  # without a bound, NaN would pass


def test_limits_at_the_edges_are_accepted() -> None:
    edge = Pose(robot=2**31 - 1, step=2**31 - 1, x=-FLOAT_MAX, y=FLOAT_MAX, heading=-0.0)
    assert decode(encode(edge)) == edge
    assert decode(encode(Command(robot=0, step=0, heading=0.0, distance=0.0, avoid=True))).distance == 0.0  # type: ignore[union-attr]
    big = RunInfo(run_id="r" * 64, config=b"x" * MAX_SCENARIO_CHARS)
    assert decode(encode(big)) == big
    most = msgspec.structs.replace(
        samples()[RESULT], seed=2**64 - 1, robots=MAX_ITEMS, robot_steps={r: 2**31 - 1 for r in range(MAX_ITEMS)}
    )
    assert decode(encode(most)) == most
    assert decode(encode(Event(step=0, name="run_started", robot=NO_ROBOT))) == Event(0, "run_started")
    for name in EVENT_NAMES:
        assert decode(encode(Event(step=0, name=name))) == Event(0, name)
    long_strings = Event(step=0, name="message_dropped", detail="é" * MAX_STR_CHARS)  # characters, not bytes
    assert decode(encode(long_strings)) == long_strings


# --------------------------------------------------------------------------- typed decoders


def test_one_typed_decoder_per_kind() -> None:
    constants = [
        codec.POSE,
        codec.COMMAND,
        codec.ANSWER,
        codec.FEEDBACK,
        codec.TICK,
        codec.EVENT,
        codec.RUN_INFO,
        codec.RESULT,
    ]
    for cls, constant in zip(MESSAGE_TYPES, constants, strict=True):
        assert codec.decoder(cls) is constant and constant.cls is cls
    with pytest.raises(TypeError, match="not a message kind"):
        codec.decoder(Contact)  # type: ignore[type-var]


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda cls: cls.KIND)
def test_typed_decoders_refuse_other_kinds(cls: type[Message]) -> None:
    typed = codec.decoder(cls)
    for msg in samples():
        if type(msg) is cls:
            assert typed.decode(encode(msg)) == msg
            continue
        with pytest.raises(DecodeError) as info:
            typed.decode(encode(msg))
        assert str(info.value) == f"{cls.KIND}: expected kind {cls.KIND!r}, got {msg.KIND!r}"


def test_typed_decoders_require_the_kind() -> None:
    # msgspec alone would decode a map without its tag into the one Struct it was asked for.
    raw = wire(samples()[FEEDBACK])
    del raw["k"]
    with pytest.raises(DecodeError, match="feedback: missing kind 'k'"):
        codec.FEEDBACK.decode(pack(raw))
    with pytest.raises(DecodeError, match="feedback: expected a map, got array"):
        codec.FEEDBACK.decode(pack([1]))
    with pytest.raises(DecodeError, match="payload must be bytes, got str"):
        codec.FEEDBACK.decode("feedback")  # type: ignore[arg-type]


# --------------------------------------------------------------------------- fuzzing


def decodes_or_rejects(data: bytes) -> None:
    """`decode` either returns a message that re-encodes, or raises DecodeError; nothing else.

    The typed decoders agree: the decoded kind's accepts the payload, every other one refuses it.
    """
    try:
        msg = decode(data)
    except DecodeError as exc:
        assert str(exc)
        for cls in MESSAGE_TYPES:
            with pytest.raises(DecodeError):
                codec.decoder(cls).decode(data)
        return
    assert type(msg) in KINDS.values()
    assert decode(encode(msg)) == msg
    for cls in MESSAGE_TYPES:
        if cls is type(msg):
            assert codec.decoder(cls).decode(data) == msg
        else:
            with pytest.raises(DecodeError):
                codec.decoder(cls).decode(data)


@settings(max_examples=500, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=300))
def test_fuzz_arbitrary_bytes(data: bytes) -> None:
    decodes_or_rejects(data)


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
    for value in (obj, {"v": V, "k": "pose", "x": obj}, {"v": V, "k": "feedback", "contact": obj}):
        try:
            data = pack(value)
        except (OverflowError, TypeError, ValueError):
            continue  # a nested int msgpack cannot carry
        decodes_or_rejects(data)


def hostile_payloads() -> list[bytes]:
    """Close to MAX_PAYLOAD_BYTES of tiny containers or items: what costs a naive decoder most."""
    envelope = pack({"k": "tick", "step": 1, "coverage": 0.5, "centre_x": 0.0, "centre_y": 0.0, "v": V})
    many_arrays = b"\xdc\x10\x00" + b"\x90" * 4096  # an array of 4096 empty arrays
    count = (MAX_PAYLOAD_BYTES - len(envelope) - 16) // len(many_arrays)
    as_live = b"\x87" + envelope[1:] + pack("live") + b"\xdc" + count.to_bytes(2, "big") + many_arrays * count
    flat = MAX_PAYLOAD_BYTES - len(envelope) - 16
    flat_live = b"\x87" + envelope[1:] + pack("live") + b"\xdd" + flat.to_bytes(4, "big") + b"\x01" * flat
    unknown = b"\x87" + envelope[1:] + pack("zzz") + b"\xdd" + flat.to_bytes(4, "big") + b"\x90" * flat
    return [
        b"\x91" * (MAX_PAYLOAD_BYTES - 1) + b"\xc0",  # deep nesting
        b"\x81\xa1k" + b"\x91" * (MAX_PAYLOAD_BYTES - 4) + b"\xc0",  # deep nesting as the kind
        b"\xdc" + count.to_bytes(2, "big") + many_arrays * count,  # a million objects at the top
        as_live,  # the same inside a field
        flat_live,  # a million ints where 4096 may be
        unknown,  # a million empty arrays in an unknown field
        pack({"k": "event", "detail": "x" * (MAX_PAYLOAD_BYTES - 100), "v": V}),  # a huge string
    ]


def test_hostile_payloads_are_rejected_without_building_them() -> None:
    # msgspec checks the type and an array's length before it reads any item.
    for data in hostile_payloads():
        assert len(data) <= MAX_PAYLOAD_BYTES
        for read in (decode, codec.TICK.decode):
            tracemalloc.start()
            try:
                with pytest.raises(DecodeError) as info:
                    read(data)
                _, peak_bytes = tracemalloc.get_traced_memory()
            finally:
                tracemalloc.stop()
            assert str(info.value)
            assert peak_bytes < 4 * MAX_PAYLOAD_BYTES, f"decode peaked at {peak_bytes / 1e6:.1f} MB"
