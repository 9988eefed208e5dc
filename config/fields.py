"""TOML tables into frozen config classes: one validator for every config section.

A config class is a frozen msgspec Struct (the built-in sections and policies:
created in C, which keeps a robot process's start short) or a frozen dataclass
(a plugin's `Config`, docs/PLUGINS.md); `config_fields` and `replace_config` take
either. `from_table(cls, table, where)` builds `cls` from a parsed TOML table, field by
field from the class's type hints. Unknown keys are errors (a typo must never
fall back to a default), numbers must be finite, and a field annotated
`Annotated[T, Range(...)]` must lie in its range. Every error is a
`ConfigError` naming the source, the dotted field and, where it can be found,
the line of the TOML text: `mine.toml, line 13: field 'walk.sigma_r_m':
expected a number > 0, got -1.0`.

Pure standard library: robot processes load this too.
"""

from __future__ import annotations

import math
import re
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any, Literal, TypeVar

import msgspec

from pvfh_swarm.protocol.keys import ascii_int

T = TypeVar("T")


_NOTHING: Any = object()
"""`Where.error`'s "no value found" (None is a value one can find)."""


class ConfigError(ValueError):
    """A config (scenario file, override or policy table) that cannot be used; says where and why."""


LABEL_RULE = "a name of printable characters, not empty and without '|'"
"""What `is_label` asks of a scenario's or a group's name, as its error says it."""


def is_label(name: str) -> bool:
    """Whether `name` can label table rows, log names and run ids (`LABEL_RULE`): no newline or escape, no `|`."""
    return bool(name) and name.isprintable() and "|" not in name


class Range(msgspec.Struct, frozen=True):
    """Bounds of a number field, used as `Annotated[float, Range(gt=0.0)]`.

    Attributes:
        ge: Smallest allowed value (inclusive).
        gt: The value must be greater than this.
        le: Largest allowed value (inclusive).
        lt: The value must be less than this.
    """

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None

    def check(self, value: float) -> str | None:
        """None if `value` is in range, else what was expected ("a number > 0")."""
        bounds = (
            (">=", self.ge, self.ge is None or value >= self.ge),
            (">", self.gt, self.gt is None or value > self.gt),
            ("<=", self.le, self.le is None or value <= self.le),
            ("<", self.lt, self.lt is None or value < self.lt),
        )
        if all(ok for _, _, ok in bounds):
            return None
        return "a number " + " and ".join(f"{op} {bound:g}" for op, bound, _ in bounds if bound is not None)


class Where(msgspec.Struct):
    """Where a value came from (source, TOML text, dotted path), for error messages.

    Attributes:
        source: The file (or other label) the text came from.
        text: The TOML text, to find an error's line in.
        path: The dotted path of the value, one part a key or an array index.
        overrides: The "section.key=value" overrides applied on top of `text`: an error in a
            value one of them set names the override, not the file.
        labels: Labels of array entries by dotted path (``"obstacles.0" -> "U-trap"``), named
            in errors beside the index.
    """

    source: str
    text: str
    path: list[str] = msgspec.field(default_factory=list)
    overrides: tuple[str, ...] = ()
    labels: Mapping[str, str] = msgspec.field(default_factory=dict)

    def child(self, key: str | int) -> Where:
        """The location of `key` inside this one."""
        return Where(self.source, self.text, [*self.path, str(key)], self.overrides, self.labels)

    def name(self) -> str:
        """The dotted field name, e.g. `obstacles[1].points[2][1]`."""
        out = ""
        for part in self.path:
            out += f"[{part}]" if ascii_int(part) is not None else (f".{part}" if out else part)
        return out or "<top level>"

    def override(self) -> str | None:
        """The last override that set this value, a table holding it or a value inside it (None: the file's)."""
        for item in reversed(self.overrides):
            parts = [p.strip() for p in item.split("=", 1)[0].split(".")]
            n = min(len(parts), len(self.path))
            if n and parts[:n] == self.path[:n]:
                return item
        return None

    def label(self) -> str:
        """The label of the innermost labelled entry holding this value (e.g. an obstacle's), or ""."""
        for depth in range(len(self.path), 0, -1):
            found = self.labels.get(".".join(self.path[:depth]))
            if found is not None:
                return found
        return ""

    def error(self, expected: str, got: object = _NOTHING) -> ConfigError:
        """A ConfigError saying what was expected here (and what was found)."""
        item = self.override()
        if item is not None:
            at = f"override {item!r} (over {self.source})"
        else:
            line = find_line(self.text, self.path)
            at = f"{self.source}" + (f", line {line}" if line else "")
        label = self.label()
        labelled = f" (obstacle {label!r})" if label and self.path[0] == "obstacles" else ""
        got_s = "" if got is _NOTHING else f", got {got!r}"
        return ConfigError(f"{at}: field '{self.name()}'{labelled}: expected {expected}{got_s}")


def find_line(text: str, path: Sequence[str]) -> int | None:
    """Best-effort line of a dotted path in TOML text (sections, arrays of tables, keys)."""
    if not text or not path:
        return None
    lines = text.splitlines()
    start = 0
    table: list[str] = []
    keys = list(path)
    for depth in range(len(keys), 0, -1):  # the longest table header matching a prefix of the path
        head = keys[:depth]
        index = ascii_int(head[-1])  # a user's key may be '²' (isdigit, and not int)
        if index is not None:
            pattern = re.compile(r"^\s*\[\[\s*" + _dotted(head[:-1]) + r"\s*\]\]")
            hits = [i for i, ln in enumerate(lines) if pattern.match(ln)]
            if index < len(hits):
                start, table = hits[index], head
                break
        else:
            pattern = re.compile(r"^\s*\[\s*" + _dotted(head) + r"\s*\]")
            hits = [i for i, ln in enumerate(lines) if pattern.match(ln)]
            if hits:
                start, table = hits[0], head
                break
    rest = keys[len(table) :]
    if not rest:
        return start + 1 if table else None
    key_pattern = re.compile(r"^\s*" + _key(rest[0]) + r"\s*=")
    depth, open_string = 0, ""  # in a multi-line array or string: its lines are neither headers nor keys
    for i in range(start + (1 if table else 0), len(lines)):
        if depth == 0 and not open_string:
            if re.match(r"^\s*\[", lines[i]) and (not table or i > start):
                break
            if key_pattern.match(lines[i]):
                return i + 1
        depth, open_string = _after(lines[i], depth, open_string)
    return start + 1 if table else None


def _after(line: str, depth: int, open_string: str) -> tuple[int, str]:
    """The open `[` of arrays and the open multi-line string's quotes (or "") after a line of TOML, from
    those before it: brackets count outside strings and comments (best effort, for `find_line`)."""
    i, n = 0, len(line)
    while i < n:
        if open_string:
            end = line.find(open_string, i)
            if end < 0:
                return depth, open_string
            i, open_string = end + 3, ""
        elif line.startswith(('"""', "'''"), i):
            i, open_string = i + 3, line[i : i + 3]
        elif line[i] in "\"'":
            quote, i = line[i], i + 1
            while i < n and line[i] != quote:
                i += 2 if quote == '"' and line[i] == "\\" else 1
            i += 1
        elif line[i] == "#":
            break
        else:
            depth += (line[i] == "[") - (line[i] == "]")
            i += 1
    return max(depth, 0), open_string


def _key(name: str) -> str:
    """A regular expression for the TOML key `name` as written: bare, "quoted" or 'literal'."""
    bare = re.escape(name)
    return f"(?:{bare}|\"{bare}\"|'{bare}')"


def _dotted(names: Sequence[str]) -> str:
    """A regular expression for the dotted TOML key `names` (each part as `_key` writes it)."""
    return r"\s*\.\s*".join(_key(name) for name in names)


def number(value: object, where: Where, *, integer: bool = False) -> float | int:
    """`value` as a finite float (or an int if `integer`), else a ConfigError at `where`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise where.error("an integer" if integer else "a number", value)
    if integer:
        if isinstance(value, float):
            raise where.error("an integer", value)
        return value
    if not math.isfinite(value):
        raise where.error("a finite number", value)
    return float(value)


def point(value: object, where: Where) -> tuple[float, float]:
    """`value` as a point [x, y] of finite numbers."""
    if not isinstance(value, list) or len(value) != 2:
        raise where.error("a point [x, y] in metres", value)
    return (float(number(value[0], where.child(0))), float(number(value[1], where.child(1))))


Converter = typing.Callable[[object, Where], Any]
CONVERTERS: dict[Any, Converter] = {}
"""Conversions for field types beyond the scalars (registered by the modules that define them)."""


def convert(value: object, tp: Any, where: Where) -> Any:
    """Convert a TOML value to the annotated type `tp`, or raise naming `where`."""
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        base, *extras = typing.get_args(tp)
        out = convert(value, base, where)
        for extra in extras:
            if isinstance(extra, Range) and (expected := extra.check(out)) is not None:
                raise where.error(expected, out)
        return out
    if tp is float:
        return number(value, where)
    if tp is int:
        return number(value, where, integer=True)
    if tp is bool:
        if not isinstance(value, bool):
            raise where.error("true or false", value)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise where.error("a string", value)
        return value
    if origin is Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise where.error("one of " + ", ".join(repr(a) for a in allowed), value)
        return value
    if tp in CONVERTERS:
        return CONVERTERS[tp](value, where)
    if origin in (types.UnionType, typing.Union):
        raise where.error(f"a value of type {tp}", value)
    raise TypeError(f"no TOML conversion for {tp!r} at {where.name()}")


def config_fields(cls: type[Any]) -> list[tuple[str, bool]]:
    """(name, whether it has a default) of each field of config class `cls`, in order."""
    names: tuple[str, ...] | None = getattr(cls, "__struct_fields__", None)
    if names is not None:  # a msgspec Struct: its defaults are those of its last fields
        required = len(names) - len(cls.__struct_defaults__)
        return [(name, i >= required) for i, name in enumerate(names)]
    import dataclasses  # a plugin's Config (the built-in ones are Structs: a robot never imports it)

    missing = dataclasses.MISSING
    return [(f.name, f.default is not missing or f.default_factory is not missing) for f in dataclasses.fields(cls)]


def replace_config(config: T, **changes: Any) -> T:
    """A copy of config object `config` (a Struct or a dataclass) with `changes`."""
    if hasattr(config, "__struct_fields__"):
        return msgspec.structs.replace(config, **changes)  # type: ignore[type-var]
    import dataclasses

    return dataclasses.replace(config, **changes)  # type: ignore[type-var]


_HINTS: dict[type[Any], dict[str, Any]] = {}


def _hints(cls: type[Any]) -> dict[str, Any]:
    """`cls`'s type hints, extras kept, evaluated once a class: every brain of a swarm builds its policy's
    config from a table, and evaluating a class's string annotations takes longer than the build."""
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = typing.get_type_hints(cls, include_extras=True)
    return hints


def from_table(cls: type[T], table: object, where: Where) -> T:
    """Build the frozen config class `cls` from a TOML table, naming any bad field.

    Fields are converted by their type hints (`convert`); keys the class does not
    have are errors.
    """
    if not isinstance(table, dict):
        raise where.error("a table", table)
    hints = _hints(cls)
    fields = config_fields(cls)
    names = [name for name, _ in fields]
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise where.child(unknown[0]).error("one of the known keys " + ", ".join(names))
    for name, has_default in fields:
        if name not in table and not has_default:
            raise where.child(name).error("this key to be present")
    kwargs = {k: convert(v, hints[k], where.child(k)) for k, v in table.items()}
    return cls(**kwargs)


def check_config(cls: type[T], table: Mapping[str, Any], section: str, where: Where | None = None) -> T:
    """Typed config `cls` from a policy's table, errors naming `section.key` (and its line if `where` has text)."""
    base = where if where is not None else Where("<scenario>", "")
    return from_table(cls, dict(table), base.child(section))
