"""Wire codec: messages to msgpack bytes and back, validated by msgspec against their types.

A payload is a msgpack map `{"k": <KIND>, <field>: <value>, ..., "v": PROTOCOL_VERSION}`
holding every field of the message, defaulted ones included. A nested `Contact`
(`Feedback.contact`) is a map of its fields without "k"/"v", or nil. Tuples
travel as arrays. Any msgpack reader can read a payload; `msgspec` reads it
straight into the message Struct, and the field constraints of
`protocol.messages` are the validation.

On top of what msgspec checks, the top-level map must hold each key exactly once (msgspec
would fill in a missing defaulted field, and lets a repeated key win over the first): the
map's length, read from its header, must be the kind's field count plus one. So `v` and every
defaulted field are required on the wire, except in the one case docs/PROTOCOL.md names (a
repeated key standing in for a missing defaulted one), but a kind's `OPTIONAL` field, absent while unset.

Conversion at the boundary (STYLE principle 3): `encode` accepts numpy scalars and arrays
(anything with `.tolist()`, so numpy itself is never imported) and lists for tuple fields;
decoding returns plain Python values (tuples, floats even where the wire carries an int).
`encode` decodes what it wrote with the kind's typed decoder, so a message that encodes also
decodes, and a bad message fails at the sender with `EncodeError` rather than at the receiver
(`encode_prechecked` skips that decode, for a message built only from values checked already).

Decoding never raises anything but `DecodeError`, whose message names the field
(`"feedback.contact.d_star: expected a finite float"`). The payload's size is checked before
it is read; msgspec checks an array's length before its items and never builds what the type
does not expect, so a hostile payload costs no more than a valid one of the same size.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any, Final, Generic, TypeVar

import msgspec
from msgspec import UNSET

from pvfh_swarm.protocol.messages import (
    EVENT_NAME_PATTERN,
    FLOAT_MAX,
    KINDS,
    MAX_ITEMS,
    MAX_PAYLOAD_BYTES,
    MAX_SCENARIO_CHARS,
    MAX_STR_CHARS,
    MESSAGE_TYPES,
    PROTOCOL_VERSION,
    RUN_ID_FIELD_PATTERN,
    Answer,
    Command,
    Event,
    Feedback,
    Message,
    Pose,
    RunInfo,
    RunResult,
    Tick,
)
from pvfh_swarm.protocol.wire import map_len, top_level_keys

VERSION_KEY: Final = "v"
KIND_KEY: Final = "k"

M = TypeVar("M", Pose, Command, Answer, Feedback, Tick, Event, RunInfo, RunResult)
Payload = bytes | bytearray | memoryview


class DecodeError(ValueError):
    """A payload that is not a valid message; the message names the field or says what is wrong."""


class EncodeError(ValueError):
    """A message that cannot be encoded (or would not decode); the message names the field."""


# --------------------------------------------------------------------------- encode


def _to_builtin(obj: Any) -> Any:
    """msgspec's hook for what it cannot encode: numpy scalars and arrays, duck-typed."""
    to_python = getattr(obj, "tolist", None)  # numpy: scalar.tolist() is .item(); array.tolist() a list
    if callable(to_python):
        return to_python()
    raise TypeError(f"cannot encode a {type(obj).__name__}")


# One encoder and one decoder per kind, shared by every thread (msgspec's are thread-safe since 0.16).
_ENCODER: Final = msgspec.msgpack.Encoder(enc_hook=_to_builtin)


def _unencodable(value: Any, where: str) -> str:
    """Name the first field of `value` msgspec cannot encode (called once encoding failed)."""
    if isinstance(value, msgspec.Struct):
        for name in value.__struct_fields__:
            found = _unencodable(getattr(value, name), f"{where}.{name}")
            if found:
                return found
        return ""
    if isinstance(value, list | tuple):
        for i, item in enumerate(value):
            found = _unencodable(item, f"{where}[{i}]")
            if found:
                return found
        return ""
    try:
        _ENCODER.encode(value)
    except (msgspec.MsgspecError, TypeError, ValueError, OverflowError, RecursionError) as exc:
        return f"{where}: {exc}"
    return ""


def encode(msg: Message) -> bytes:
    """Encode a message as a msgpack map: its kind, every field, its version.

    Raises:
        EncodeError: `msg` is not a message, or a field is invalid (wrong type,
            non-finite, out of range, too long) or cannot be encoded; the error
            names the field.
    """
    check = _DECODERS.get(type(msg))
    if check is None:
        raise EncodeError(f"not a protocol message: {_type_name(msg)}")
    data = _encoded(msg)
    check.check_limits(data)
    return data


def encode_prechecked(msg: Message) -> bytes:
    """`encode` without its self-check: for a message whose maker checked every field against its limits.

    `encode` decodes what it wrote to find a field out of its limits (a NaN, a negative
    distance) at the sender; a message built only from values checked already does not need
    it. The agent's `Answer` is one (`agent.node.encode_answer`, when the policy's values are
    of the exact built-in types): its pose is the world's feedback as decoded, its move passed
    `agent.brain.move_problem`, its broadcast the run's ``[comms]`` size. That second decode
    was an eighth of the instructions of an agent's step (docs/PERFORMANCE.md). A field out
    of its limits here is not caught at the sender: the receiver's decoder refuses the payload.

    Raises:
        EncodeError: `msg` is not a message, a field cannot be encoded (named), or the
            payload is over `MAX_PAYLOAD_BYTES`.
    """
    if type(msg) not in _DECODERS:
        raise EncodeError(f"not a protocol message: {_type_name(msg)}")
    return _encoded(msg)


def _encoded(msg: Message) -> bytes:
    """The payload of a message (its kind known to be one), its size checked."""
    try:
        data = _ENCODER.encode(msg)
    except (msgspec.MsgspecError, TypeError, ValueError, OverflowError, RecursionError) as exc:
        raise EncodeError(_unencodable(msg, msg.KIND) or f"{msg.KIND}: {exc}") from None
    if len(data) > MAX_PAYLOAD_BYTES:
        raise EncodeError(f"{msg.KIND}: encoded size {len(data)} bytes, over the limit of {MAX_PAYLOAD_BYTES}")
    return data


# --------------------------------------------------------------------------- decode


def _type_name(value: object) -> str:
    return "nil" if value is None else type(value).__name__


def _field_count(cls: type[Message]) -> int:
    """Keys of the kind's map: the tag and every field (the version included)."""
    return 1 + len(cls.__struct_fields__)


def _too_large(size: int) -> DecodeError:
    return DecodeError(f"payload of {size} bytes, over the limit of {MAX_PAYLOAD_BYTES}")


def _as_bytes(payload: object) -> bytes:
    """A bytes-like payload other than `bytes` as bytes (its size checked before it is copied)."""
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise DecodeError(f"payload must be bytes, got {_type_name(payload)}")
    size = memoryview(payload).nbytes
    if size > MAX_PAYLOAD_BYTES:
        raise _too_large(size)
    return bytes(payload)


class TypedDecoder(Generic[M]):
    """Decodes payloads of one message kind only (what arrives on that kind's key).

    Anything else, a valid message of another kind included, is a `DecodeError`
    naming the kind that was expected.

    Attributes:
        cls: The message class decoded.
    """

    __slots__ = ("_count", "_decode", "_header", "_optional", "cls")

    def __init__(self, cls: type[M]) -> None:
        self.cls: type[M] = cls
        self._decode: Callable[[bytes], M] = msgspec.msgpack.Decoder(cls).decode
        self._count = _field_count(cls)
        self._header = 0x80 | self._count  # the fixmap byte `encode` writes (< 16 keys; else `_map_len` decides)
        self._optional: str | None = cls.OPTIONAL[0] if cls.OPTIONAL else None

    def decode(self, payload: Payload) -> M:
        """The message in `payload`.

        Raises:
            DecodeError: The payload is not bytes, over `MAX_PAYLOAD_BYTES`, not
                msgpack, not a map of this kind, or a field is missing, unknown,
                repeated, of the wrong type or out of its limits. The message
                names the field.
        """
        data = payload if type(payload) is bytes else _as_bytes(payload)
        if len(data) > MAX_PAYLOAD_BYTES:
            raise _too_large(len(data))
        try:
            msg = self._decode(data)
        except (msgspec.MsgspecError, RecursionError) as exc:
            raise DecodeError(_explain(exc, data, self.cls)) from None
        header = self._header  # `_unset` inlined: this runs for every sample a node takes
        if self._optional is not None and getattr(msg, self._optional) is UNSET:
            header -= 1
        if data[0] != header and not _counted(data, msg, self._count):
            raise DecodeError(_miscounted(data, self.cls))
        return msg

    def check_limits(self, data: bytes) -> None:
        """What `encode` checks its own payload with: every field in its limits (a decode, its result dropped).

        Not the key count `decode` checks as well: msgspec's encoder never repeats a key.

        Raises:
            EncodeError: A field is out of its limits (named).
        """
        try:
            self._decode(data)
        except (msgspec.MsgspecError, RecursionError) as exc:
            raise EncodeError(_explain(exc, data, self.cls)) from None

    def __repr__(self) -> str:
        return f"TypedDecoder({self.cls.__name__})"


_DECODERS: Final[dict[type[Any], TypedDecoder[Any]]] = {cls: TypedDecoder(cls) for cls in MESSAGE_TYPES}


def decoder(cls: type[M]) -> TypedDecoder[M]:
    """The typed decoder of message kind `cls` (one per kind, shared).

    Raises:
        TypeError: `cls` is not a message kind.
    """
    found = _DECODERS.get(cls)
    if found is None:
        raise TypeError(f"not a message kind: {cls!r}")
    return found


POSE: Final = decoder(Pose)
COMMAND: Final = decoder(Command)
ANSWER: Final = decoder(Answer)
FEEDBACK: Final = decoder(Feedback)
TICK: Final = decoder(Tick)
EVENT: Final = decoder(Event)
RUN_INFO: Final = decoder(RunInfo)
RESULT: Final = decoder(RunResult)

_ANY: Final = msgspec.msgpack.Decoder(Message).decode
_HEADERS: Final[dict[type[Any], int]] = {cls: 0x80 | _field_count(cls) for cls in MESSAGE_TYPES}


def decode(payload: Payload) -> Message:
    """Decode and validate a payload of any message kind.

    Raises:
        DecodeError: The payload is not bytes, too large, not msgpack, not a
            message map, of another version or an unknown kind, or a field is
            missing, unknown, repeated, of the wrong type or out of its limits.
            The message names the field.
    """
    data = payload if type(payload) is bytes else _as_bytes(payload)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise _too_large(len(data))
    try:
        msg = _ANY(data)
    except (msgspec.MsgspecError, RecursionError) as exc:
        raise DecodeError(_explain(exc, data, None)) from None
    cls = type(msg)
    if data[0] != _HEADERS[cls] - _unset(msg) and not _counted(data, msg, _field_count(cls)):
        raise DecodeError(_miscounted(data, cls))
    return msg


def _unset(msg: Message) -> int:
    """1 if `msg`'s optional field is unset (absent from its map: one key fewer), else 0."""
    return int(bool(msg.OPTIONAL) and getattr(msg, msg.OPTIONAL[0]) is UNSET)


def _counted(data: bytes, msg: Message, count: int) -> bool:
    """Whether the map in `data` has `count` keys less `_unset(msg)` (any more: a key repeated in its place)."""
    return map_len(data) == count - _unset(msg)


# --------------------------------------------------------------------------- error messages
# Everything below runs only for a payload that is already rejected (or miscounted).


class _Envelope(msgspec.Struct):
    """The kind and version of a payload, whatever else it holds (to name a rejected one)."""

    k: msgspec.Raw = msgspec.Raw()
    v: msgspec.Raw = msgspec.Raw()


_PEEK: Final = msgspec.msgpack.Decoder(_Envelope)
_UNTYPED: Final = msgspec.msgpack.Decoder()
_AT = re.compile(r" - at (`key` in )?`\$([^`]*)`$")
_REWRITES: Final = (
    (f"`float` >= {-FLOAT_MAX!r}", "a finite float"),
    (f"`float` <= {FLOAT_MAX!r}", "a finite float"),
    (f"`str` matching regex {EVENT_NAME_PATTERN!r}", "an event name (one of EVENT_NAMES)"),
    (f"`str` matching regex {RUN_ID_FIELD_PATTERN!r}", "a run id (1-64 of A-Z a-z 0-9 _ -)"),
    ("`object | null`", "a map or nil"),
    ("`object`", "a map"),
    ("`null`", "nil"),
    ("`None`", "nil"),
)
"""msgspec's wording -> ours (msgspec speaks JSON: an object is a map)."""


def _peek(raw: msgspec.Raw) -> Any:
    try:
        return _UNTYPED.decode(raw) if len(raw) else None
    except (msgspec.MsgspecError, RecursionError):
        return None


def _envelope(data: bytes) -> tuple[Any, Any]:
    """The payload's "k" and "v" values, or None for each that cannot be read."""
    try:
        env = _PEEK.decode(data)
    except (msgspec.MsgspecError, RecursionError):
        return None, None
    return _peek(env.k), _peek(env.v)


def _brief(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _explain(exc: Exception, data: bytes, expected: type[Message] | None) -> str:
    """A readable DecodeError message from msgspec's, rooted at the kind: "feedback.step: expected int >= 0"."""
    if isinstance(exc, RecursionError):
        return "not valid msgpack: nested too deeply"
    text = str(exc)
    if not isinstance(exc, msgspec.ValidationError):
        text = text.removeprefix("MessagePack data is malformed: ").replace("Input data was truncated", "truncated")
        return f"not valid msgpack: {text[:1].lower()}{text[1:]}"
    kind, version = _envelope(data)
    known = kind if isinstance(kind, str) and kind in KINDS else "payload"
    root = expected.KIND if expected is not None else known
    at = _AT.search(text)
    problem, path, in_key = (text[: at.start()], at.group(2), at.group(1)) if at else (text, "", None)
    if path == "." + KIND_KEY and problem.startswith("Invalid value"):
        if expected:
            return f"{root}: expected kind {expected.KIND!r}, got {_brief(kind)}"
        return f"payload: unknown kind {_brief(kind)}"
    if path == "." + VERSION_KEY:
        return f"{root}: unsupported protocol version {_brief(version)} (expected {PROTOCOL_VERSION})"
    missing = re.fullmatch(r"Object missing required field `(.*)`", problem)
    if missing and missing.group(1) == KIND_KEY:
        return f"{root}: missing kind {KIND_KEY!r}"
    if missing and not path and root in KINDS:
        return _miscounted(data, KINDS[root])  # list every missing field, not just the first
    if missing:
        return f"{root}{path}: missing field(s) {missing.group(1)!r}"
    unknown = re.fullmatch(r"Object contains unknown field `(.*)`", problem)
    if unknown:
        return f"{root}{path}: unknown field {unknown.group(1)!r}"
    for theirs, ours in _REWRITES:
        problem = problem.replace(theirs, ours)
    problem = problem.replace("`", "")
    return f"{root}{path}{' (a key)' if in_key else ''}: {problem[:1].lower()}{problem[1:]}"


def _miscounted(data: bytes, cls: type[Message]) -> str:
    """Why the map in `data` does not hold each of `cls`'s keys exactly once."""
    try:
        keys = top_level_keys(data)
    except (IndexError, KeyError, ValueError, msgspec.MsgspecError):
        return f"{cls.KIND}: the map does not hold each field exactly once"
    seen: set[Any] = set()
    repeated = []
    for key in keys:
        if key in seen and key not in repeated:
            repeated.append(key)
        seen.add(key)
    if repeated:
        return f"{cls.KIND}: field {', '.join(map(repr, repeated))} appears twice"
    missing = [name for name in (KIND_KEY, *cls.__struct_fields__) if name not in seen and name not in cls.OPTIONAL]
    if not missing:
        return f"{cls.KIND}: the map does not hold each field exactly once"
    if missing == [VERSION_KEY]:
        return f"{cls.KIND}: missing protocol version {VERSION_KEY!r}"
    if missing == [KIND_KEY]:
        return f"{cls.KIND}: missing kind {KIND_KEY!r}"
    return f"{cls.KIND}: missing field(s) {', '.join(map(repr, missing))}"


__all__ = [
    "ANSWER",
    "COMMAND",
    "EVENT",
    "FEEDBACK",
    "MAX_ITEMS",
    "MAX_PAYLOAD_BYTES",
    "MAX_SCENARIO_CHARS",
    "MAX_STR_CHARS",
    "POSE",
    "RUN_INFO",
    "TICK",
    "DecodeError",
    "EncodeError",
    "TypedDecoder",
    "decode",
    "decoder",
    "encode",
]
