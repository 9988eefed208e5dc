"""Scenario overrides (``section.key=value``), typed once: what `--set` and a group's tables give.

Pure standard library plus msgspec, which robot processes load anyway.
"""

from __future__ import annotations

import copy
import re
import tomllib
from collections.abc import Iterable, Mapping
from typing import Annotated, Any

import msgspec
from msgspec import Meta, Struct

from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.protocol.keys import ascii_int
from pvfh_swarm.protocol.messages import MAX_STR_CHARS

MAX_DEPTH = 32
"""Most levels of tables and arrays a TOML document may nest (a scenario's point is 5: the file, obstacles,
an obstacle, its points, the point); deeper ones would take Python's recursion limit (tomllib's, or the
checks' after it) and end in a RecursionError."""


class TooDeep(ValueError):
    """A TOML document nested more than MAX_DEPTH levels."""


def load_toml(text: str) -> dict[str, Any]:
    """`tomllib.loads(text)`, refusing a document nested more than MAX_DEPTH levels.

    Raises:
        TooDeep: nested too deep.
        ValueError: tomllib's TOMLDecodeError, or int()'s ValueError it lets through.
    """
    too_deep = TooDeep(f"values nested more than {MAX_DEPTH} deep")
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise too_deep from None
    level: list[Any] = [data]
    for _ in range(MAX_DEPTH):
        level = [v for c in level for v in (c.values() if isinstance(c, dict) else c) if isinstance(v, dict | list)]
    if level:
        raise too_deep
    return data


OverrideValue = str | int | float | bool | list[Any] | dict[str, Any]
"""A TOML value an override may set (no dates: they do not round-trip through JSON)."""


class Override(Struct, frozen=True, forbid_unknown_fields=True):
    """One scenario override, parsed once: the key's path, its typed value and its text (`override_text`).

    Attributes:
        key: The dotted path, e.g. ``pvfh.scope`` or ``obstacles.0.depth_m``.
        value: The TOML value (a bare word is a string).
        text: ``key=value`` in the one form every override is written in (`override_text`): a run's
            variant label, and what its record says it was given.
    """

    key: Annotated[str, Meta(min_length=1, max_length=MAX_STR_CHARS)]
    value: OverrideValue
    text: Annotated[str, Meta(max_length=MAX_STR_CHARS)]

    @property
    def path(self) -> list[str]:
        """The key split at its dots."""
        return [p.strip() for p in self.key.split(".")]

    @classmethod
    def parse(cls, item: str) -> Override:
        """``section.key=value`` (value in TOML syntax; a bare word is a string) as an Override.

        Raises:
            ConfigError: naming the override.
        """
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        path, raw = item.split("=", 1)
        parts = [p.strip() for p in path.strip().split(".")]
        if not all(parts):
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        if len(item) > MAX_STR_CHARS:
            raise ConfigError(f"--set {item[:40]!r}...: an override of at most {MAX_STR_CHARS} characters expected")
        try:
            value: Any = load_toml(f"v = {raw.strip()}")["v"]
        except TooDeep as exc:
            raise ConfigError(f"--set {item[:40]!r}...: {exc}") from None
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        if not _plain(value):
            raise ConfigError(f"--set {item!r}: dates and times are not scenario values")
        key = ".".join(parts)
        return cls(key, value, override_text(key, value))


def _plain(value: object) -> bool:
    """Whether a TOML value is made of strings, numbers, booleans, arrays and tables only."""
    if isinstance(value, list):
        return all(_plain(v) for v in value)
    if isinstance(value, dict):
        return all(_plain(v) for v in value.values())
    return isinstance(value, str | int | float | bool)


def parse_overrides(overrides: Mapping[str, Any] | Iterable[str | Override]) -> tuple[Override, ...]:
    """Overrides given as a mapping (``{"pvfh.scope": "always"}``) or as ``key=value`` texts, typed once.

    Raises:
        ConfigError: naming the override.
    """
    if isinstance(overrides, Mapping):
        out = []
        for key, value in overrides.items():
            if not _plain(value) or not str(key).strip():
                raise ConfigError(f"override {key!r}: a string, number, boolean, array or table expected")
            out.append(Override(str(key).strip(), value, override_text(str(key).strip(), value)))
        return tuple(out)
    return tuple(o if isinstance(o, Override) else Override.parse(o) for o in overrides)


_BARE = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")
"""A string (or a table's key) written without quotes: TOML reads it as nothing but that string."""
_WORDS = ("true", "false", "inf", "nan")


def override_text(key: str, value: Any) -> str:
    """`key=value` as every override is written (its `Override.text`), however it was given: floats keep
    their repr (``4.0``), a string is bare where TOML reads it as nothing else (as ``--set`` reads a bare
    word) and quoted otherwise, arrays and tables in TOML's inline syntax. So ``walk.mu_m = 2.50``,
    ``walk.mu_m=2.5`` and ``{"walk.mu_m": 2.5}`` are one text, and one variant of a table."""
    return f"{key}={_toml(value)}"


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value if _BARE.fullmatch(value) and value not in _WORDS else _string(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_quoted(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_key(k)} = {_quoted(v)}" for k, v in value.items()) + "}"
    return repr(value)


def _quoted(value: Any) -> str:
    """A value inside an array or a table: a string is always quoted there (TOML has no bare one)."""
    return _string(value) if isinstance(value, str) else _toml(value)


def _key(key: str) -> str:
    return key if _BARE.fullmatch(key) else _string(key)


def _string(value: str) -> str:
    """A TOML basic string: JSON's escapes, and DEL escaped too (TOML refuses it bare, JSON does not)."""
    return msgspec.json.encode(value).decode().replace("\x7f", "\\u007f")


def as_floats(value: Any) -> Any:
    """`value` with its integers (not booleans) as floats, through arrays and tables."""
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        return float(value)
    if isinstance(value, list):
        return [as_floats(v) for v in value]
    if isinstance(value, dict):
        return {k: as_floats(v) for k, v in value.items()}
    return value


def _index(item: str, name: str, items: list[Any], part: str) -> int:
    """`part` as an index into the array `items` (named `name`), or an error naming the override."""
    index = ascii_int(part)
    if index is None or index >= len(items):
        raise ConfigError(
            f"override {item!r}: '{name}' is an array of {len(items)} entries; expected an index below {len(items)}"
        )
    return index


def apply_override(data: dict[str, Any], override: str | Override) -> None:
    """Apply one override (an `Override`, or its "section.key=value" text) to parsed TOML `data` in place.

    A part of the path that meets an array is an index into it:
    ``obstacles.0.depth_m=7.0`` sets `depth_m` of the first ``[[obstacles]]`` table.

    Raises:
        ConfigError: not of the form section.key=value, a path through a non-table, or
            an index that is not one of the array's.
    """
    parsed = override if isinstance(override, Override) else Override.parse(override)
    item, parts, value = parsed.text, parsed.path, copy.deepcopy(parsed.value)
    node: dict[str, Any] | list[Any] = data
    name = "<top level>"
    for p in parts[:-1]:
        child = node[_index(item, name, node, p)] if isinstance(node, list) else node.setdefault(p, {})
        if not isinstance(child, dict | list):
            raise ConfigError(f"override {item!r}: '{p}' is not a table")
        node, name = child, p
    if isinstance(node, list):
        node[_index(item, name, node, parts[-1])] = value
    else:
        node[parts[-1]] = value
