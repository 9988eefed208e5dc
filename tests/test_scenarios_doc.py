"""docs/SCENARIOS.md's policy tables give each key's default and range as config/policies.py has them.

The tables are the user's reference for `--set stress.a=...`: a default or a
bound that drifted from the Struct would be a value refused (or taken) where the
page says otherwise.
"""

from __future__ import annotations

import typing
from pathlib import Path

import msgspec
import pytest

from pvfh_swarm.config import policies
from pvfh_swarm.config.fields import Range

DOC = Path(__file__).resolve().parents[1] / "docs" / "SCENARIOS.md"
TABLES = {"stress": policies.StressConfig, "vfh": policies.VfhConfig, "pvfh": policies.PvfhConfig}


def number(x: float) -> str:
    return f"{x:,.0f}" if float(x).is_integer() else f"{x:g}"


def range_text(cls: type, name: str) -> str:
    """How the table writes the range of field `name`: `0 .. 1,000`, `> 0, <= 100,000`, or the choices."""
    hint = typing.get_type_hints(cls, include_extras=True)[name]
    if typing.get_origin(hint) is typing.Literal:
        return ", ".join(f'`"{c}"`' for c in typing.get_args(hint))
    bound = next(m for m in hint.__metadata__ if isinstance(m, Range))
    low = f"{number(bound.ge)} .. " if bound.ge is not None else f"> {number(bound.gt)}, <= "  # type: ignore[arg-type]
    return low + number(bound.le)  # type: ignore[arg-type]


def default_text(value: object) -> str:
    return f'`"{value}"`' if isinstance(value, str) else str(value)


def doc_rows(table: str) -> dict[str, list[str]]:
    """key -> its row's cells (default, range, short name, meaning) in the section of `[table]`."""
    section = DOC.read_text(encoding="utf-8").split(f"## `[{table}]`", 1)[1].split("\n## ", 1)[0]
    rows = [line.strip("|").split(" | ") for line in section.splitlines() if line.startswith("| `")]
    return {cells[0].strip().strip("`"): [c.strip() for c in cells[1:]] for cells in rows}


@pytest.mark.parametrize("table", sorted(TABLES))
def test_the_policy_tables_hold_every_key_its_default_and_its_range(table: str) -> None:
    cls = TABLES[table]
    rows = doc_rows(table)
    fields = msgspec.structs.fields(cls)
    assert sorted(rows) == sorted(f.name for f in fields)
    for f in fields:
        default, bounds = rows[f.name][:2]
        assert (default, bounds) == (default_text(f.default), range_text(cls, f.name)), f"[{table}] {f.name}"
