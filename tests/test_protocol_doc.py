"""docs/PROTOCOL.md's table of limits names every field the messages constrain.

An encoder written from the table alone must not meet a limit it was never told of:
every bound of every message field (`msgspec.inspect` of the Structs in
`protocol/messages.py`, nested ones too) is checked to be named in the table, but the
ones its first rows state for every field of a kind (a float's finite range, a
string's 4096 characters) and the version `v`, which has its own row.
"""

from __future__ import annotations

import re
from pathlib import Path

import msgspec.inspect as mi

from pvfh_swarm.protocol import messages

DOC = Path(__file__).resolve().parents[1] / "docs" / "PROTOCOL.md"
BOUNDS = ("ge", "gt", "le", "lt", "min_length", "max_length", "pattern")


def bounds(t: mi.Type, path: str) -> list[tuple[str, dict[str, object]]]:
    """(field path, its bounds) for every bound below `path` (`kind.field`, `kind.field.sub`, `kind.field[].sub`)."""
    if isinstance(t, mi.StructType):
        return [b for f in t.fields for b in bounds(f.type, f"{path}.{f.encode_name}")]
    if isinstance(t, mi.UnionType):
        return [b for u in t.types for b in bounds(u, path)]
    out: list[tuple[str, dict[str, object]]] = []
    own = {b: getattr(t, b) for b in BOUNDS if getattr(t, b, None) is not None}
    if own:
        out.append((path, own))
    for part, suffix in (("item_type", "[]"), ("key_type", ""), ("value_type", "")):
        inner = getattr(t, part, None)
        if isinstance(inner, mi.Type):
            out += bounds(inner, path + suffix)
    return out


def generic(path: str, own: dict[str, object]) -> bool:
    """Stated for every field of its kind by the table's first rows (or, `v`, by a row of its own)."""
    finite = own == {"ge": -messages.FLOAT_MAX, "le": messages.FLOAT_MAX}
    text = own == {"max_length": messages.MAX_STR_CHARS}
    return finite or text or path.split(".", 1)[1] == "v"


def documented_names() -> set[str]:
    """Every backticked name in the fields column of the limits table."""
    text = DOC.read_text(encoding="utf-8")
    table = text.split("| limit | fields |", 1)[1].split("\n\n", 1)[0]
    names: set[str] = set()
    for row in table.splitlines()[2:]:
        fields = row.rsplit(" | ", 1)[-1]
        names |= set(re.findall(r"`([^`]+)`", fields))
    return names


def accepted(path: str) -> set[str]:
    """How the table may name the field at `path`: in full, or a top-level field by its name alone."""
    kind, rest = path.split(".", 1)
    names = {path, path.removesuffix("[]")}
    if "." not in rest:
        field = rest.removesuffix("[]")
        names |= {field, f"{kind}.{field}"}
    return names


def test_every_constrained_field_is_in_the_limits_table() -> None:
    found = [b for cls in messages.MESSAGE_TYPES for b in bounds(mi.type_info(cls), cls.KIND)]
    assert any(path == "feedback.inbox[].distance" for path, _ in found)  # nested fields are walked
    named = documented_names()
    missing = [f"{path} {own}" for path, own in found if not generic(path, own) and not accepted(path) & named]
    assert not missing, f"docs/PROTOCOL.md's limits table does not name: {missing}"


def test_the_walk_finds_a_field_left_out_of_the_table() -> None:
    named = documented_names() - {"result.timings"}
    found = bounds(mi.type_info(messages.RunResult), "result")
    assert [path for path, own in found if not generic(path, own) and not accepted(path) & named] == ["result.timings"]
