"""Wire codec: message dataclasses to msgpack bytes and back, validated strictly.

A payload is a msgpack map `{"v": PROTOCOL_VERSION, "k": <KIND>, <field>: <value>, ...}`
holding every field of the message, the envelope keys "v" and "k" first (so a
decoder knows the schema before it reads any field). A nested message
(`Feedback.contact`) is a map of its fields without "v"/"k", or nil. Tuples
travel as arrays.

The codec is table-driven: `schema(cls)` compiles a message class's fields and
type hints, plus the per-field limits in `LIMITS`, into a tree of `Node`s that
both encodes and decodes. Adding a message kind needs no change here unless a
field needs a limit tighter than the defaults.

Conversion at the boundary (STYLE principle 3): `encode` accepts numpy scalars
(np.float32, np.int64, np.bool_, ...) and lists for tuple fields; `decode`
returns plain Python values (tuples, floats even when the wire carries an int).
Both check the same limits, so a message that encodes also decodes, and a bad
message fails at the sender with `EncodeError` rather than at the receiver.

`decode` never raises anything but `DecodeError`, whose message names what was
wrong. It reads the payload in one pass guided by the schema, with msgpack's
streaming `Unpacker`: a container is only opened where the schema expects one,
its length is checked before its items are read, and strings are capped by
`MAX_PAYLOAD_BYTES`. So a hostile payload costs at most what a valid message
of the same kind could (no million-item nests, no deep recursion).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import re
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Final, TypeGuard, Union

import msgpack
import numpy as np

from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.messages import EVENT_NAMES, KINDS, NO_ROBOT, PROTOCOL_VERSION, Message

MAX_PAYLOAD_BYTES: Final = 1 << 20
"""Largest payload `decode` accepts (1 MiB)."""
MAX_STR_CHARS: Final = 4096
"""Default length limit of a string field."""
MAX_SCENARIO_CHARS: Final = 512 * 1024
"""Length limit of `RunInfo.scenario_toml`."""
MAX_ITEMS: Final = 4096
"""Default length limit of a tuple field."""
MAX_MAP_ITEMS: Final = 64
"""Largest msgpack map `decode` opens (a message's fields plus its envelope)."""
ID_LIMIT: Final = 2**31
"""Robot ids and step numbers lie in [0, ID_LIMIT)."""

VERSION_KEY: Final = "v"
KIND_KEY: Final = "k"

_INT_MIN: Final = -(2**63)
_INT_END: Final = 2**64  # msgpack carries integers in [-2**63, 2**64)


class DecodeError(ValueError):
    """A payload that is not a valid message; the message says what is wrong."""


class EncodeError(ValueError):
    """A message that cannot be encoded; the message says which field is wrong."""


class _Invalid(Exception):
    """Raised by nodes; turned into DecodeError or EncodeError naming the field.

    The field path is collected while the exception unwinds (`within`), so the
    common, valid case never builds path strings.
    """

    def __init__(self, problem: str) -> None:
        super().__init__(problem)
        self.problem = problem
        self.path: list[str] = []

    def within(self, part: str) -> _Invalid:
        """Prefix the path with `part` (a field name, or "[i]" for an item) and return self."""
        self.path.append(part)
        return self

    def render(self, root: str) -> str:
        """The message: "<root>.<field>[<i>]...: <problem>"."""
        path = "".join(p if p.startswith("[") else f".{p}" for p in reversed(self.path))
        return f"{root}{path}: {self.problem}"


# --------------------------------------------------------------------------- limits


@dataclass(frozen=True, slots=True)
class Limits:
    """Constraints on one field, on top of what its type implies.

    Attributes:
        lo: Smallest allowed number (inclusive).
        hi: For ints, the exclusive upper bound; for floats, the inclusive one.
        also: Extra allowed int values outside [lo, hi) (e.g. `NO_ROBOT`).
        max_len: Longest allowed string (characters) or tuple (items).
        choices: The only allowed strings.
        pattern: A regular expression a string must match in full.
        item: Limits of each item of a `tuple[X, ...]` field.
    """

    lo: float | None = None
    hi: float | None = None
    also: frozenset[int] = frozenset()
    max_len: int | None = None
    choices: frozenset[str] | None = None
    pattern: re.Pattern[str] | None = None
    item: Limits | None = None


_ROBOT_ID = Limits(lo=0, hi=ID_LIMIT)
_STEP = Limits(lo=0, hi=ID_LIMIT)

LIMITS: Mapping[str, Limits] = {
    # By field name, for every kind; "kind.field" overrides for one kind.
    "robot": _ROBOT_ID,
    "step": _STEP,
    "max_steps": _STEP,
    "seed": Limits(lo=0, hi=_INT_END),
    "distance": Limits(lo=0.0),
    "live": Limits(max_len=MAX_ITEMS, item=_ROBOT_ID),
    "robots": Limits(max_len=MAX_ITEMS, item=_ROBOT_ID),
    "run_id": Limits(pattern=keys.RUN_ID_PATTERN),
    "scenario_toml": Limits(max_len=MAX_SCENARIO_CHARS),
    "event.robot": Limits(lo=0, hi=ID_LIMIT, also=frozenset({NO_ROBOT})),
    "event.name": Limits(choices=EVENT_NAMES),
}
"""Per-field limits used by `schema`; fields not listed get the type's defaults."""


# --------------------------------------------------------------------------- reader

_CONTAINER_NAMES: Final[dict[int, str]] = {
    **{byte: "map" for byte in (*range(0x80, 0x90), 0xDE, 0xDF)},  # fixmap, map 16, map 32
    **{byte: "array" for byte in (*range(0x90, 0xA0), 0xDC, 0xDD)},  # fixarray, array 16, array 32
}
"""msgpack's container type bytes: everything else is one self-contained scalar."""
_NIL: Final = 0xC0


class _Reader:
    """A payload being read by the schema: peek at the next type byte, read a header or a scalar."""

    __slots__ = ("data", "unpacker")

    def __init__(self, data: bytes) -> None:
        self.data = data
        # Containers are opened by the schema, never by `unpack`; the container
        # limits below are a second line of defence.
        self.unpacker = msgpack.Unpacker(
            raw=False,
            strict_map_key=True,
            max_buffer_size=MAX_PAYLOAD_BYTES,
            max_str_len=MAX_PAYLOAD_BYTES,
            max_bin_len=MAX_PAYLOAD_BYTES,
            max_array_len=MAX_ITEMS,
            max_map_len=MAX_MAP_ITEMS,
            max_ext_len=0,
        )
        self.unpacker.feed(data)

    def peek(self) -> int:
        """The type byte of the next object."""
        at: int = self.unpacker.tell()
        if at >= len(self.data):
            raise msgpack.OutOfData
        return self.data[at]

    def scalar(self, expected: str) -> Any:
        """The next object, which must not be a container (`expected` names what should be here)."""
        container = _CONTAINER_NAMES.get(self.peek())
        if container is not None:
            raise _Invalid(f"expected {expected}, got {container}")
        return self.unpacker.unpack()

    def header(self, container: str, expected: str) -> int:
        """The item count of the next object, which must be a `container` ("array" or "map")."""
        found = _CONTAINER_NAMES.get(self.peek())
        if found != container:
            got = found or _type_name(self.unpacker.unpack())
            raise _Invalid(f"expected {expected}, got {got}")
        count: int = self.unpacker.read_array_header() if container == "array" else self.unpacker.read_map_header()
        return count

    def at_end(self) -> bool:
        """Whether every byte has been read."""
        at: int = self.unpacker.tell()
        return at == len(self.data)


# --------------------------------------------------------------------------- nodes


def _type_name(value: object) -> str:
    return "nil" if value is None else type(value).__name__


def _is_array(value: object) -> TypeGuard[list[Any] | tuple[Any, ...]]:
    return isinstance(value, list | tuple)


class Node:
    """One type of the schema tree: converts a value to its wire form, and reads it back.

    Both methods raise `_Invalid`; the codec turns that into `EncodeError` or
    `DecodeError` with the field path.
    """

    expected: ClassVar[str] = "a value"
    """What the node wants, for error messages ("a number", "an array", ...)."""
    scalar: ClassVar[bool] = True
    """Whether the node reads one msgpack scalar (and so implements `from_wire`)."""

    def to_wire(self, value: Any) -> Any:
        """The msgpack-ready form of the Python `value`."""
        raise NotImplementedError

    def read(self, reader: _Reader) -> Any:
        """Read and check the next object of a payload; return its Python value."""
        return self.from_wire(reader.scalar(self.expected))

    def from_wire(self, value: Any) -> Any:
        """Check an unpacked scalar; return its Python value."""
        raise NotImplementedError

    def from_value(self, value: Any) -> Any:
        """Check a value unpacked whole by the fast path (maps as pair lists, arrays as tuples)."""
        return self.from_wire(value)


@dataclass(frozen=True, slots=True)
class IntNode(Node):
    """An `int` in [lo, hi) or in `also`; bools are not ints."""

    expected: ClassVar[str] = "an int"
    lo: int = _INT_MIN
    hi: int = _INT_END
    also: frozenset[int] = frozenset()

    def _check(self, value: int) -> int:
        if not self.lo <= value < self.hi and value not in self.also:
            extra = f" or one of {sorted(self.also)}" if self.also else ""
            raise _Invalid(f"{value} out of range [{self.lo}, {self.hi}){extra}")
        return value

    def to_wire(self, value: Any) -> Any:
        """See `Node.to_wire`; accepts numpy integers."""
        if type(value) is not int:
            if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
                raise _Invalid(f"expected an int, got {_type_name(value)}")
            value = int(value)
        return self._check(value)

    def from_wire(self, value: Any) -> Any:
        """See `Node.from_wire`."""
        if type(value) is not int:
            raise _Invalid(f"expected an int, got {_type_name(value)}")
        return self._check(value)


@dataclass(frozen=True, slots=True)
class FloatNode(Node):
    """A finite `float` in [lo, hi]; ints are accepted and converted, bools are not."""

    expected: ClassVar[str] = "a number"
    lo: float | None = None
    hi: float | None = None

    def _check(self, value: Any) -> float:
        if type(value) is not float:
            if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
                raise _Invalid(f"expected a number, got {_type_name(value)}")
            value = float(value)
        if not math.isfinite(value):
            raise _Invalid(f"non-finite float {value}")
        if self.lo is not None and value < self.lo:
            raise _Invalid(f"{value} below the minimum {self.lo}")
        if self.hi is not None and value > self.hi:
            raise _Invalid(f"{value} above the maximum {self.hi}")
        return value  # type: ignore[no-any-return]

    def to_wire(self, value: Any) -> Any:
        """See `Node.to_wire`; accepts numpy floats and ints."""
        return self._check(value)

    def from_wire(self, value: Any) -> Any:
        """See `Node.from_wire`; an int becomes a float."""
        if type(value) is not float and type(value) is not int:
            raise _Invalid(f"expected a number, got {_type_name(value)}")
        return self._check(value)


@dataclass(frozen=True, slots=True)
class BoolNode(Node):
    """A `bool` (np.bool_ accepted when encoding); ints are not bools."""

    expected: ClassVar[str] = "a bool"

    def to_wire(self, value: Any) -> Any:
        """See `Node.to_wire`."""
        if type(value) is not bool:
            if not isinstance(value, np.bool_):
                raise _Invalid(f"expected a bool, got {_type_name(value)}")
            value = bool(value)
        return value

    def from_wire(self, value: Any) -> Any:
        """See `Node.from_wire`."""
        if type(value) is not bool:
            raise _Invalid(f"expected a bool, got {_type_name(value)}")
        return value


@dataclass(frozen=True, slots=True)
class StrNode(Node):
    """A `str` of at most `max_len` characters, optionally from `choices` or matching `pattern`."""

    expected: ClassVar[str] = "a str"
    max_len: int = MAX_STR_CHARS
    choices: frozenset[str] | None = None
    pattern: re.Pattern[str] | None = None

    def _check(self, value: Any) -> str:
        if type(value) is not str:
            if not isinstance(value, str):
                raise _Invalid(f"expected a str, got {_type_name(value)}")
            value = str.__str__(value)  # a str subclass (an enum) travels as its plain value
        if len(value) > self.max_len:
            raise _Invalid(f"string of {len(value)} characters, over the limit of {self.max_len}")
        if self.choices is not None and value not in self.choices:
            raise _Invalid(f"{value!r} is not one of {sorted(self.choices)}")
        if self.pattern is not None and not self.pattern.fullmatch(value):
            raise _Invalid(f"{value!r} does not match {self.pattern.pattern!r}")
        return value  # type: ignore[no-any-return]

    def to_wire(self, value: Any) -> Any:
        """See `Node.to_wire`."""
        return self._check(value)

    def from_wire(self, value: Any) -> Any:
        """See `Node.from_wire`."""
        return self._check(value)


@dataclass(frozen=True, slots=True)
class BytesNode(Node):
    """A `bytes` of at most `max_len` bytes (bytearray/memoryview accepted when encoding)."""

    expected: ClassVar[str] = "bytes"
    max_len: int = MAX_PAYLOAD_BYTES

    def _check(self, value: bytes) -> bytes:
        if len(value) > self.max_len:
            raise _Invalid(f"{len(value)} bytes, over the limit of {self.max_len}")
        return value

    def to_wire(self, value: Any) -> Any:
        """See `Node.to_wire`."""
        if not isinstance(value, bytes | bytearray | memoryview):
            raise _Invalid(f"expected bytes, got {_type_name(value)}")
        return self._check(bytes(value))

    def from_wire(self, value: Any) -> Any:
        """See `Node.from_wire`."""
        if type(value) is not bytes:
            raise _Invalid(f"expected bytes, got {_type_name(value)}")
        return self._check(value)


@dataclass(frozen=True, slots=True)
class SeqNode(Node):
    """A `tuple[X, ...]` of at most `max_len` items; an array on the wire."""

    expected: ClassVar[str] = "an array"
    scalar: ClassVar[bool] = False
    item: Node
    max_len: int = MAX_ITEMS

    def _check_len(self, count: int) -> None:
        if count > self.max_len:
            raise _Invalid(f"{count} items, over the limit of {self.max_len}")

    def to_wire(self, value: Any) -> Any:
        """See `Node.to_wire`; accepts a tuple or a list."""
        if not _is_array(value):
            raise _Invalid(f"expected an array, got {_type_name(value)}")
        self._check_len(len(value))
        out = []
        for i, item in enumerate(value):
            try:
                out.append(self.item.to_wire(item))
            except _Invalid as exc:
                raise exc.within(f"[{i}]") from None
        return out

    def from_value(self, value: Any) -> Any:
        """See `Node.from_value`."""
        if type(value) is not tuple:
            raise _Invalid(f"expected {self.expected}")
        self._check_len(len(value))
        return tuple(self.item.from_value(v) for v in value)

    def read(self, reader: _Reader) -> Any:
        """See `Node.read`."""
        count = reader.header("array", self.expected)
        self._check_len(count)
        out = []
        for i in range(count):
            try:
                out.append(self.item.read(reader))
            except _Invalid as exc:
                raise exc.within(f"[{i}]") from None
        return tuple(out)


@dataclass(frozen=True, slots=True)
class TupleNode(Node):
    """A fixed-length `tuple[X, Y, ...]`; an array on the wire."""

    expected: ClassVar[str] = "an array"
    scalar: ClassVar[bool] = False
    items: tuple[Node, ...]

    def _check_len(self, count: int) -> None:
        if count != len(self.items):
            raise _Invalid(f"expected {len(self.items)} items, got {count}")

    def to_wire(self, value: Any) -> Any:
        """See `Node.to_wire`; accepts a tuple or a list."""
        if not _is_array(value):
            raise _Invalid(f"expected an array, got {_type_name(value)}")
        self._check_len(len(value))
        out = []
        for i, (node, item) in enumerate(zip(self.items, value, strict=True)):
            try:
                out.append(node.to_wire(item))
            except _Invalid as exc:
                raise exc.within(f"[{i}]") from None
        return out

    def from_value(self, value: Any) -> Any:
        """See `Node.from_value`."""
        if type(value) is not tuple:
            raise _Invalid(f"expected {self.expected}")
        self._check_len(len(value))
        return tuple(node.from_value(v) for node, v in zip(self.items, value, strict=True))

    def read(self, reader: _Reader) -> Any:
        """See `Node.read`."""
        self._check_len(reader.header("array", self.expected))
        out = []
        for i, node in enumerate(self.items):
            try:
                out.append(node.read(reader))
            except _Invalid as exc:
                raise exc.within(f"[{i}]") from None
        return tuple(out)


@dataclass(frozen=True, slots=True)
class OptionalNode(Node):
    """`X | None`; nil on the wire."""

    scalar: ClassVar[bool] = False
    inner: Node

    def to_wire(self, value: Any) -> Any:
        """See `Node.to_wire`."""
        return None if value is None else self.inner.to_wire(value)

    def from_value(self, value: Any) -> Any:
        """See `Node.from_value`."""
        return None if value is None else self.inner.from_value(value)

    def read(self, reader: _Reader) -> Any:
        """See `Node.read`."""
        if reader.peek() == _NIL:
            return reader.unpacker.unpack()
        return self.inner.read(reader)


@dataclass(frozen=True, slots=True)
class RecordNode(Node):
    """A message dataclass: a map of all its fields (version and kind belong to the envelope).

    Attributes:
        cls: The dataclass.
        fields: (name, node) of every field, in the dataclass's order.
    """

    expected: ClassVar[str] = "a map"
    scalar: ClassVar[bool] = False
    cls: type[Any]
    fields: tuple[tuple[str, Node], ...]
    _nodes: dict[str, Node] = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_nodes", dict(self.fields))

    def to_wire(self, value: Any) -> Any:
        """See `Node.to_wire`."""
        if type(value) is not self.cls:
            raise _Invalid(f"expected a {self.cls.__name__}, got {_type_name(value)}")
        out = {}
        for name, node in self.fields:
            try:
                out[name] = node.to_wire(getattr(value, name))
            except _Invalid as exc:
                raise exc.within(name) from None
        return out

    def from_value(self, value: Any) -> Any:
        """See `Node.from_value`: a map arrives as a list of (key, value) pairs."""
        if type(value) is not list:
            raise _Invalid(f"expected {self.expected}")
        return self.from_pairs(value)

    def from_pairs(self, pairs: list[tuple[Any, Any]]) -> Any:
        """Build the record from exactly its fields' (name, value) pairs."""
        nodes = self._nodes
        values: dict[str, Any] = {}
        for name, value in pairs:
            node = nodes.get(name) if type(name) is str else None
            if node is None or name in values:
                raise _Invalid(f"unknown or repeated field {name!r}")
            values[name] = node.from_value(value)
        if len(values) != len(self.fields):
            raise _Invalid("missing fields")
        return self.cls(**values)

    def read(self, reader: _Reader) -> Any:
        """See `Node.read`."""
        return self.read_fields(reader, reader.header("map", self.expected))

    def read_fields(self, reader: _Reader, count: int) -> Any:
        """Read `count` key/value pairs, which must be exactly the record's fields."""
        # The hot path of `decode`: scalar fields are read inline (same checks as `_Reader.scalar`).
        data, unpack, tell, nodes = reader.data, reader.unpacker.unpack, reader.unpacker.tell, self._nodes
        values: dict[str, Any] = {}
        for _ in range(count):
            if data[tell()] in _CONTAINER_NAMES:
                raise _Invalid(f"expected a field name, got {_CONTAINER_NAMES[data[tell()]]}")
            name = unpack()
            node = nodes.get(name) if type(name) is str else None
            if node is None:
                raise _Invalid(f"unknown field {name!r}")
            if name in values:
                raise _Invalid(f"field {name!r} appears twice")
            try:
                if node.scalar:
                    container = _CONTAINER_NAMES.get(data[tell()])
                    if container is not None:
                        raise _Invalid(f"expected {node.expected}, got {container}")
                    values[name] = node.from_wire(unpack())
                else:
                    values[name] = node.read(reader)
            except _Invalid as exc:
                raise exc.within(name) from None
        if len(values) != len(self.fields):
            missing = [repr(name) for name, _ in self.fields if name not in values]
            raise _Invalid(f"missing field(s) {', '.join(missing)}")
        return self.cls(**values)


# --------------------------------------------------------------------------- schema


def _node(hint: Any, limits: Limits, where: str) -> Node:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (Union, types.UnionType):
        others = [a for a in args if a is not type(None)]
        if len(others) != 1 or len(args) != 2:
            raise TypeError(f"{where}: only `X | None` unions are supported, not {hint}")
        return OptionalNode(_node(others[0], limits, where))
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return SeqNode(_node(args[0], limits.item or Limits(), where), limits.max_len or MAX_ITEMS)
        return TupleNode(tuple(_node(a, Limits(), where) for a in args))
    if hint is bool:
        return BoolNode()
    if hint is int:
        lo = _INT_MIN if limits.lo is None else int(limits.lo)
        hi = _INT_END if limits.hi is None else int(limits.hi)
        return IntNode(lo, hi, limits.also)
    if hint is float:
        return FloatNode(limits.lo, limits.hi)
    if hint is str:
        return StrNode(limits.max_len or MAX_STR_CHARS, limits.choices, limits.pattern)
    if hint is bytes:
        return BytesNode(limits.max_len or MAX_PAYLOAD_BYTES)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return schema(hint)
    raise TypeError(f"{where}: the codec has no wire form for {hint!r}")


_SCHEMAS: dict[type[Any], RecordNode] = {}


def schema(cls: type[Any]) -> RecordNode:
    """The compiled schema of a message dataclass, from its fields, type hints and `LIMITS`."""
    cached = _SCHEMAS.get(cls)
    if cached is not None:
        return cached
    hints = typing.get_type_hints(cls)
    kind = getattr(cls, "KIND", cls.__name__)
    if len(dataclasses.fields(cls)) + 2 > MAX_MAP_ITEMS:
        raise TypeError(f"{cls.__name__}: more than {MAX_MAP_ITEMS - 2} fields")
    fields = []
    for f in dataclasses.fields(cls):
        if f.name in (VERSION_KEY, KIND_KEY):
            raise TypeError(f"{cls.__name__}.{f.name}: field names {VERSION_KEY!r}, {KIND_KEY!r} are reserved")
        limits = LIMITS.get(f"{kind}.{f.name}") or LIMITS.get(f.name) or Limits()
        fields.append((f.name, _node(hints[f.name], limits, f"{cls.__name__}.{f.name}")))
    node = _SCHEMAS[cls] = RecordNode(cls, tuple(fields))
    return node


_RECORDS: Final[dict[str, RecordNode]] = {kind: schema(cls) for kind, cls in KINDS.items()}


# --------------------------------------------------------------------------- encode / decode


def encode(msg: Message) -> bytes:
    """Encode a message as a versioned msgpack map.

    Raises:
        EncodeError: `msg` is not a message, or a field is invalid (wrong type,
            non-finite, out of range, too long); the error names the field.
    """
    kind = getattr(type(msg), "KIND", None)
    record = _RECORDS.get(kind) if isinstance(kind, str) else None
    if record is None or type(msg) is not record.cls:
        raise EncodeError(f"not a protocol message: {_type_name(msg)}")
    try:
        fields = record.to_wire(msg)
    except _Invalid as exc:
        raise EncodeError(exc.render(record.cls.KIND)) from None
    packed: bytes = msgpack.packb({VERSION_KEY: PROTOCOL_VERSION, KIND_KEY: kind, **fields}, use_bin_type=True)
    if len(packed) > MAX_PAYLOAD_BYTES:
        raise EncodeError(f"{kind}: encoded size {len(packed)} bytes, over the limit of {MAX_PAYLOAD_BYTES}")
    return packed


FAST_PATH_BYTES: Final = 4096
"""Payloads up to this size are first unpacked whole by msgpack's C unpacker and then
checked (a payload this small cannot cost much memory or time, whatever it holds);
anything the fast path does not accept outright goes through the one-pass schema
reader, which accepts exactly the same payloads and names the problem."""


def _fast_decode(data: bytes) -> Message | None:
    """The message in a small, valid payload, or None (then the schema reader decides)."""
    try:
        obj = msgpack.unpackb(
            data,
            raw=False,
            use_list=False,
            object_pairs_hook=list,
            strict_map_key=True,
            max_str_len=FAST_PATH_BYTES,
            max_bin_len=FAST_PATH_BYTES,
            max_array_len=MAX_ITEMS,
            max_map_len=MAX_MAP_ITEMS,
            max_ext_len=0,
        )
        if type(obj) is not list or len(obj) < 2:
            return None
        (k0, v0), (k1, v1) = obj[0], obj[1]
        if k0 == VERSION_KEY and k1 == KIND_KEY:
            version, kind = v0, v1
        elif k0 == KIND_KEY and k1 == VERSION_KEY:
            version, kind = v1, v0
        else:
            return None
        if type(version) is not int or version != PROTOCOL_VERSION or type(kind) is not str:
            return None
        record = _RECORDS.get(kind)
        if record is None:
            return None
        msg: Message = record.from_pairs(list(obj[2:]))
        return msg
    except Exception:  # anything odd: the schema reader gives the precise verdict
        return None


def _decode(data: bytes) -> Message:
    reader = _Reader(data)
    count = reader.header("map", "a msgpack map")
    envelope: dict[str, Any] = {}
    while len(envelope) < 2 and len(envelope) < count:
        key = reader.scalar("a key")
        if key not in (VERSION_KEY, KIND_KEY) or key in envelope:
            break  # a field before the envelope is complete, or a repeated key
        envelope[key] = reader.scalar(f"the {'version' if key == VERSION_KEY else 'kind'}")
    if VERSION_KEY not in envelope:
        raise DecodeError(f"missing protocol version {VERSION_KEY!r} (the first two keys must be 'v' and 'k')")
    version = envelope[VERSION_KEY]
    if type(version) is not int or version != PROTOCOL_VERSION:
        raise DecodeError(f"unsupported protocol version {version!r} (expected {PROTOCOL_VERSION})")
    if KIND_KEY not in envelope:
        raise DecodeError(f"missing kind {KIND_KEY!r} (the first two keys must be 'v' and 'k')")
    kind = envelope[KIND_KEY]
    record = _RECORDS.get(kind) if type(kind) is str else None
    if record is None:
        raise DecodeError(f"unknown kind {kind!r}")
    try:
        msg: Message = record.read_fields(reader, count - 2)
    except _Invalid as exc:
        raise DecodeError(exc.render(kind)) from None
    if not reader.at_end():
        raise DecodeError("not valid msgpack: trailing bytes after the message")
    return msg


def decode(data: bytes | bytearray | memoryview) -> Message:
    """Decode and validate a payload made by `encode`.

    Raises:
        DecodeError: The payload is not bytes, too large, not msgpack, not a
            message map, of another version or an unknown kind, or a field is
            missing, unknown, repeated, of the wrong type or out of its limits.
            The error message says which.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise DecodeError(f"payload must be bytes, got {_type_name(data)}")
    size = memoryview(data).nbytes
    if size > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"payload of {size} bytes, over the limit of {MAX_PAYLOAD_BYTES}")
    raw = bytes(data)
    if size <= FAST_PATH_BYTES:
        fast = _fast_decode(raw)
        if fast is not None:
            return fast
    try:
        return _decode(raw)
    except DecodeError:
        raise
    except _Invalid as exc:
        raise DecodeError(exc.render("payload")) from None
    except (msgpack.OutOfData, IndexError):  # IndexError: the reader peeked past the end
        raise DecodeError("not valid msgpack: truncated") from None
    except UnicodeDecodeError:
        raise DecodeError("not valid msgpack: a string is not valid UTF-8") from None
    except Exception as exc:  # msgpack's exceptions are not fully documented: none may escape
        raise DecodeError(f"not valid msgpack: {exc or type(exc).__name__}") from None


__all__ = [
    "MAX_ITEMS",
    "MAX_PAYLOAD_BYTES",
    "MAX_SCENARIO_CHARS",
    "MAX_STR_CHARS",
    "DecodeError",
    "EncodeError",
    "Limits",
    "Node",
    "decode",
    "encode",
    "schema",
]
