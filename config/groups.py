"""Mixed swarms: which robots run which policy, with which overrides of their walk and policy tables.

A run's groups come from ``--policy-map 0-4=pvfh,5-9=stress`` (`parse_policy_map`)
or, without it, from the scenario's ``[[groups]]`` tables (`groups_from_tables`):
each names its robots (``ids``), its ``policy`` and, as tables of its own, the
``walk`` and policy-table values its robots use instead of the scenario's. The
run record (`RunConfig.groups`) holds them resolved: every robot of the run in
exactly one group. A run without groups is one policy for every robot, as before.

Pure standard library plus msgspec, which robot processes load anyway.
"""

from __future__ import annotations

import bisect
import itertools
from collections.abc import Iterable, Mapping
from typing import Annotated, Any

from msgspec import Meta, Struct

from pvfh_swarm.config.fields import LABEL_RULE, ConfigError, is_label
from pvfh_swarm.config.overrides import Override, parse_overrides
from pvfh_swarm.protocol.keys import ascii_int, shown
from pvfh_swarm.protocol.messages import MAX_ITEMS, MAX_STR_CHARS

MAX_GROUPS = 256
"""Most groups a run may have."""
GROUP_KEYS = ("name", "ids", "policy")
"""The keys of a ``[[groups]]`` table besides its override tables."""


class Group(Struct, frozen=True, forbid_unknown_fields=True):
    """Robots that run one policy with the same overrides.

    Attributes:
        name: The group's name (default: its policy's); the analyser's ``group`` column.
        ids: Its robots, ascending.
        policy: The policy they run (a built-in or an installed plugin).
        overrides: Applied after the run's own to the scenario these robots decide with
            (``walk.*`` and policy tables only).
    """

    name: Annotated[str, Meta(min_length=1, max_length=MAX_STR_CHARS)]
    ids: Annotated[tuple[int, ...], Meta(min_length=1, max_length=MAX_ITEMS)]
    policy: Annotated[str, Meta(min_length=1, max_length=MAX_STR_CHARS)]
    overrides: Annotated[tuple[Override, ...], Meta(max_length=MAX_ITEMS)] = ()

    @property
    def ids_text(self) -> str:
        """The ids as ranges: ``0-4,7``."""
        return ids_text(self.ids)


def ids_text(ids: Iterable[int]) -> str:
    """Ascending ids as ranges (``0-4,7``)."""
    out: list[str] = []
    run: list[int] = []
    for i in sorted(ids):
        if run and i == run[-1] + 1:
            run.append(i)
            continue
        if run:
            out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
        run = [i]
    if run:
        out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
    return ",".join(out)


def parse_ids(value: object, what: str) -> tuple[int, ...]:
    """Robot ids from ``"0-4"``, ``"0-4,7"``, ``3`` or ``[0, 1, 2]``, ascending (`what` names them in errors).

    Raises:
        ConfigError: not ids, or a range that runs backwards.
    """
    if isinstance(value, int) and not isinstance(value, bool):
        value = [value]
    if isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        ids = list(value)
    elif isinstance(value, str):
        ids = []
        for part in value.split(","):
            lo, sep, hi = part.strip().partition("-")
            a, b = ascii_int(lo.strip()), ascii_int(hi.strip()) if sep else ascii_int(lo.strip())
            if a is None or b is None:
                raise ConfigError(f"{what} {shown(value)}: expected robot ids like 0-4 or 0-4,7")
            if b < a or b - a >= MAX_ITEMS:
                what = f"{what} {shown(value)}: the range {shown(part.strip())}"
                raise ConfigError(f"{what} runs backwards or is too long")
            ids += range(a, b + 1)
    else:
        raise ConfigError(f'{what} {shown(value)}: expected robot ids like "0-4" or an array of integers')
    if not ids or min(ids) < 0 or len(set(ids)) != len(ids) or len(ids) > MAX_ITEMS:
        raise ConfigError(f"{what} {shown(value)}: expected distinct non-negative robot ids")
    return tuple(sorted(ids))


def parse_policy_map(text: str) -> tuple[Group, ...]:
    """``0-4=pvfh,5-9=stress`` as groups, one per policy (a policy named twice is one group), by lowest id.

    The order they are written in is not the run's: ``5-9=stress,0-4=pvfh`` is the same
    run, with the same label and record.

    Raises:
        ConfigError: naming the flag and the part that is wrong.
    """
    by_policy: dict[str, list[int]] = {}
    for item in text.split(","):
        ids, sep, policy = item.partition("=")
        if not sep or not ids.strip() or not policy.strip():
            raise ConfigError(f"--policy-map {shown(text)}: expected IDS=POLICY,..., e.g. 0-4=pvfh,5-9=stress")
        by_policy.setdefault(policy.strip(), []).extend(parse_ids(ids.strip(), "--policy-map"))
    return tuple(sorted((Group(p, tuple(sorted(ids)), p) for p, ids in by_policy.items()), key=_lowest))


def _lowest(group: Group) -> int:
    return min(group.ids, default=-1)


def groups_from_tables(tables: object, override_tables: Iterable[str]) -> tuple[Group, ...]:
    """The scenario's ``[[groups]]`` tables as groups (`override_tables`: the tables a group may set).

    Raises:
        ConfigError: naming ``groups[i]`` and the key that is wrong.
    """
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise ConfigError("groups: expected an array of tables [[groups]]")
    allowed = set(override_tables)
    out = []
    for i, table in enumerate(tables):
        where = f"groups[{i}]"
        policy = table.get("policy")
        if not isinstance(policy, str) or not policy:
            raise ConfigError(f"{where}.policy: expected a policy name")
        name = table.get("name", policy)
        if not isinstance(name, str) or not is_label(name):
            raise ConfigError(f"{where}.name: expected {LABEL_RULE}")
        if "ids" not in table:
            raise ConfigError(f'{where}.ids: expected robot ids like "0-4" or an array of integers')
        overrides: dict[str, Any] = {}
        for key, value in table.items():
            if key in GROUP_KEYS:
                continue
            if key not in allowed or not isinstance(value, dict):
                tables = ", ".join(sorted(allowed))
                raise ConfigError(f"{where}.{key}: expected one of {', '.join(GROUP_KEYS)} or a table of {tables}")
            if key not in ("walk", policy):  # another policy's table: nothing of these robots would read it
                raise ConfigError(f"{where}.{key}: the group runs {policy!r}; it may set [walk] and its own policy's")
            overrides.update(_flat(key, value))
        out.append(Group(name, parse_ids(table["ids"], f"{where}.ids"), policy, parse_overrides(overrides)))
    return tuple(sorted(out, key=_lowest))  # (the order of the tables is not the run's, as for --policy-map)


def _flat(prefix: str, table: Mapping[str, Any]) -> dict[str, Any]:
    """A table's values under dotted keys (``walk.sigma_r_m``)."""
    return {f"{prefix}.{k}": v for k, v in table.items()}


def check_groups(groups: tuple[Group, ...], robots: int, label: str = "groups") -> None:
    """Every robot 0..robots-1 in exactly one group, each group's ids ascending, names distinct, at most MAX_GROUPS.

    Raises:
        ConfigError: naming `label` and the robots or the group that are wrong.
    """
    if len(groups) > MAX_GROUPS:
        raise ConfigError(f"{label}: at most {MAX_GROUPS} groups, got {len(groups)}")
    names = [g.name for g in groups]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(f"{label}: two groups named {twice[0]!r} (give each a name of its own)")
    seen: dict[int, str] = {}
    for g in groups:
        wrong = next(((a, b) for a, b in itertools.pairwise(g.ids) if a >= b), None)
        if wrong is not None:
            raise ConfigError(f"{label}: group {g.name!r} lists robot {wrong[1]} after robot {wrong[0]} (ids ascend)")
        for i in g.ids:
            if i >= robots:
                raise ConfigError(f"{label}: group {g.name!r} has robot {i}, the run's robots are 0..{robots - 1}")
            if i in seen:
                raise ConfigError(f"{label}: robot {i} is in groups {seen[i]!r} and {g.name!r}")
            seen[i] = g.name
    if groups and len(seen) < robots:  # (each id is below `robots` and in `seen` once: so one is missing)
        missing = [i for i in range(robots) if i not in seen]
        which = f"robot{'s' if len(missing) > 1 else ''} {ids_text(missing)}"
        raise ConfigError(f"{label}: {which} in no group (every robot needs one)")


def policy_label(groups: tuple[Group, ...]) -> str:
    """A mixed run's policy as results and tables show it: ``0-4=pvfh,5-9=stress``
    (a group named apart from its policy: ``5-9=calm(pvfh)``)."""
    parts = [f"{g.ids_text}={g.policy if g.name == g.policy else f'{g.name}({g.policy})'}" for g in groups]
    return ",".join(parts)


def group_of(groups: tuple[Group, ...], robot: int) -> Group | None:
    """`robot`'s group, None in a run without groups (a binary search of each group's ascending ids)."""
    for g in groups:
        at = bisect.bisect_left(g.ids, robot)
        if at < len(g.ids) and g.ids[at] == robot:
            return g
    return None
