"""Scenario files: TOML in, frozen typed config out, every field validated once.

A scenario is data: the field, obstacles, start, swarm centre, goal, coverage
grid, the exploration walk's parameters and each policy's parameter table.
`load_scenario` reads a name of a shipped scenario (`sec3`, `sim1`, `sim2`) or
a path. A bad file raises `ScenarioError`, whose message names the file, the
field, its line where it can be found, and what was expected. The format is
documented field by field in `docs/SCENARIOS.md`.

Policy tables (`[stress]`, `[vfh]`, `[pvfh]`) are kept as raw mappings here;
the agent's policy registry turns them into typed configs (and names a bad
field the same way), so this module knows nothing of policies.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal, TypeVar

SHIPPED = ("sec3", "sim1", "sim2")
POLICY_SECTIONS = ("stress", "vfh", "pvfh")

T = TypeVar("T")


class ScenarioError(ValueError):
    """A scenario (or override) that cannot be used; the message says where and why."""


# ---------------------------------------------------------------- typed sections


@dataclass(frozen=True, slots=True)
class FieldConfig:
    """The field: a walled rectangle with its origin at the lower-left corner."""

    width_m: float = 20.0
    height_m: float = 20.0
    stop_margin_m: float = 0.05
    """A robot whose step meets a surface stops this far short of the hit."""
    robot_radius_m: float = 0.0
    """0: robots are points and never collide with each other (the paper)."""


@dataclass(frozen=True, slots=True)
class CoverageConfig:
    """The coverage grid (SPEC section 1)."""

    cell_m: float = 0.25
    radius_m: float = 0.5
    target_ratio: float = 0.8
    """Coverage ratio at which a `coverage` scenario counts as done."""


@dataclass(frozen=True, slots=True)
class Waypoint:
    """From `step` on, the swarm centre is at (x_m, y_m)."""

    step: int
    x_m: float
    y_m: float


@dataclass(frozen=True, slots=True)
class CentreConfig:
    """The swarm centre (the LED marker the robots see)."""

    x_m: float = 10.0
    y_m: float = 10.0
    waypoints: tuple[Waypoint, ...] = ()

    def at(self, step: int) -> tuple[float, float]:
        """The centre in force for `step` (the last waypoint whose step <= `step`)."""
        x, y = self.x_m, self.y_m
        for wp in self.waypoints:
            if wp.step <= step:
                x, y = wp.x_m, wp.y_m
        return x, y


@dataclass(frozen=True, slots=True)
class GoalConfig:
    """The target area: a circle (`kind = "circle"`) or a rectangle (`"rect"`)."""

    kind: Literal["circle", "rect"] = "circle"
    x_m: float = 10.0
    y_m: float = 10.0
    radius_m: float = 3.0
    x_min_m: float = 0.0
    y_min_m: float = 0.0
    x_max_m: float = 0.0
    y_max_m: float = 0.0

    def contains(self, x: float, y: float) -> bool:
        """Whether the point (x, y) is inside the target area (boundary included)."""
        if self.kind == "circle":
            return math.hypot(x - self.x_m, y - self.y_m) <= self.radius_m
        return self.x_min_m <= x <= self.x_max_m and self.y_min_m <= y <= self.y_max_m


@dataclass(frozen=True, slots=True)
class StartConfig:
    """Start positions: `positions` if given, else N robots evenly on a ring."""

    x_m: float = 10.0
    y_m: float = 10.0
    radius_m: float = 1.0
    positions: tuple[tuple[float, float], ...] = ()

    def place(self, robots: int) -> list[tuple[float, float]]:
        """Start positions of robots 0..robots-1."""
        if self.positions:
            if robots > len(self.positions):
                raise ScenarioError(f"start.positions lists {len(self.positions)} positions, {robots} robots asked for")
            return list(self.positions[:robots])
        return [
            (
                self.x_m + self.radius_m * math.cos(2.0 * math.pi * i / robots),
                self.y_m + self.radius_m * math.sin(2.0 * math.pi * i / robots),
            )
            for i in range(robots)
        ]


@dataclass(frozen=True, slots=True)
class WalkConfig:
    """The Metropolis exploration walk around the swarm centre (SPEC section 2)."""

    step_sigma_m: float = 1.0
    """Rayleigh scale of a candidate step's length."""
    step_max_m: float = 3.0
    """Cap on a candidate step's length."""
    mu_m: float = 0.0
    """Mean of the normal density phi over the distance to the centre."""
    sigma_r_m: float = 4.0
    """Spread of phi; calibrated per scenario (docs/CALIBRATION.md)."""
    max_redraws: int = 10
    """A rejected candidate is redrawn up to this many times, then the robot stays."""


@dataclass(frozen=True, slots=True)
class Circle:
    """A circular obstacle."""

    x_m: float
    y_m: float
    radius_m: float


@dataclass(frozen=True, slots=True)
class Polygon:
    """A simple polygon obstacle, vertices in order (either orientation)."""

    points: tuple[tuple[float, float], ...]


Obstacle = Circle | Polygon


@dataclass(frozen=True, slots=True)
class Scenario:
    """A whole scenario, validated."""

    name: str
    robots: int
    max_steps: int
    measure: Literal["goal", "coverage"]
    description: str = ""
    field: FieldConfig = FieldConfig()
    coverage: CoverageConfig = CoverageConfig()
    centre: CentreConfig = CentreConfig()
    goal: GoalConfig = GoalConfig()
    start: StartConfig = StartConfig()
    walk: WalkConfig = WalkConfig()
    obstacles: tuple[Obstacle, ...] = ()
    policy_params: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)
    source: str = "<string>"
    text: str = ""
    """The TOML text it was read from (logged as an attachment)."""

    def with_obstacles(self, obstacles: tuple[Obstacle, ...]) -> Scenario:
        """A copy with other obstacles (e.g. none, for calibration)."""
        return dataclasses.replace(self, obstacles=obstacles)


# ---------------------------------------------------------------- validation


@dataclass(slots=True)
class _Where:
    """Where a value came from, for error messages."""

    source: str
    text: str
    path: list[str] = field(default_factory=list)

    def child(self, key: str | int) -> _Where:
        return _Where(self.source, self.text, [*self.path, str(key)])

    def name(self) -> str:
        out = ""
        for part in self.path:
            out += f"[{part}]" if part.isdigit() else (f".{part}" if out else part)
        return out or "<top level>"

    def line(self) -> int | None:
        return _find_line(self.text, self.path)

    def error(self, expected: str, got: object = dataclasses.MISSING) -> ScenarioError:
        line = self.line()
        at = f"{self.source}" + (f", line {line}" if line else "")
        got_s = "" if got is dataclasses.MISSING else f", got {got!r}"
        return ScenarioError(f"{at}: field '{self.name()}': expected {expected}{got_s}")


def _find_line(text: str, path: Sequence[str]) -> int | None:
    """Best-effort line of a dotted path in TOML text (sections, arrays of tables, keys)."""
    if not text or not path:
        return None
    lines = text.splitlines()
    start = 0
    table: list[str] = []
    index = None
    keys = list(path)
    # Walk the table headers that match a prefix of the path.
    for depth in range(len(keys), 0, -1):
        head = keys[:depth]
        if head[-1].isdigit():
            index, name = int(head[-1]), ".".join(head[:-1])
            pattern = re.compile(r"^\s*\[\[\s*" + re.escape(name) + r"\s*\]\]")
            hits = [i for i, ln in enumerate(lines) if pattern.match(ln)]
            if index < len(hits):
                start, table = hits[index], head
                break
        else:
            pattern = re.compile(r"^\s*\[\s*" + re.escape(".".join(head)) + r"\s*\]")
            hits = [i for i, ln in enumerate(lines) if pattern.match(ln)]
            if hits:
                start, table = hits[0], head
                break
    rest = keys[len(table) :]
    if not rest:
        return start + 1 if table else None
    key_pattern = re.compile(r"^\s*" + re.escape(rest[0]) + r"\s*=")
    for i in range(start + (1 if table else 0), len(lines)):
        if table and i > start and re.match(r"^\s*\[", lines[i]):
            break
        if not table and re.match(r"^\s*\[", lines[i]):
            break
        if key_pattern.match(lines[i]):
            return i + 1
    del index
    return start + 1 if table else None


def _number(value: object, where: _Where, *, integer: bool = False) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise where.error("an integer" if integer else "a number", value)
    if integer:
        if isinstance(value, float):
            raise where.error("an integer", value)
        return value
    if not math.isfinite(value):
        raise where.error("a finite number", value)
    return float(value)


def _point(value: object, where: _Where) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise where.error("a point [x, y] in metres", value)
    return (float(_number(value[0], where.child(0))), float(_number(value[1], where.child(1))))


def _convert(value: object, tp: Any, where: _Where) -> Any:
    """Convert a TOML value to the annotated type `tp`, or raise naming `where`."""
    origin = typing.get_origin(tp)
    if tp is float:
        return _number(value, where)
    if tp is int:
        return _number(value, where, integer=True)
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
    if tp == tuple[tuple[float, float], ...]:
        if not isinstance(value, list):
            raise where.error("a list of points [[x, y], ...]", value)
        return tuple(_point(v, where.child(i)) for i, v in enumerate(value))
    if tp == tuple[Waypoint, ...]:
        if not isinstance(value, list):
            raise where.error("a list of [step, x, y]", value)
        out = []
        for i, v in enumerate(value):
            w = where.child(i)
            if not isinstance(v, list) or len(v) != 3:
                raise w.error("[step, x, y]", v)
            out.append(
                Waypoint(
                    int(_number(v[0], w.child(0), integer=True)),
                    float(_number(v[1], w.child(1))),
                    float(_number(v[2], w.child(2))),
                )
            )
        return tuple(out)
    if origin in (types.UnionType, typing.Union):
        raise where.error(f"a value of type {tp}", value)
    raise TypeError(f"no TOML conversion for {tp!r} at {where.name()}")


def from_table(cls: type[T], table: object, where: _Where) -> T:
    """Build the frozen dataclass `cls` from a TOML table, naming any bad field.

    Unknown keys are errors (a typo must not silently fall back to a default).
    """
    if not isinstance(table, dict):
        raise where.error("a table", table)
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise where.child(unknown[0]).error("one of the known keys " + ", ".join(names))
    kwargs = {k: _convert(v, hints[k], where.child(k)) for k, v in table.items()}
    return cls(**kwargs)


def check_config(cls: type[T], table: Mapping[str, Any], section: str) -> T:
    """Typed config `cls` from a policy table, errors naming `section.key`.

    Used by the agent's policy registry, so policy tables get the same messages.
    """
    return from_table(cls, dict(table), _Where("<scenario>", "", [section]))


def _positive(obj: object, where: _Where, *names: str, allow_zero: bool = False) -> None:
    for n in names:
        v = getattr(obj, n)
        if v < 0 or (v == 0 and not allow_zero):
            raise where.child(n).error("a number >= 0" if allow_zero else "a number > 0", v)


# ---------------------------------------------------------------- geometry checks


def _polygon_area2(points: Sequence[tuple[float, float]]) -> float:
    return sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(points, [*points[1:], points[0]], strict=True))


def point_in_obstacle(x: float, y: float, obstacle: Obstacle) -> bool:
    """Whether (x, y) is strictly inside `obstacle` (ray casting for polygons)."""
    if isinstance(obstacle, Circle):
        return math.hypot(x - obstacle.x_m, y - obstacle.y_m) < obstacle.radius_m
    inside = False
    pts = obstacle.points
    n = len(pts)
    for i in range(n):
        (x0, y0), (x1, y1) = pts[i], pts[(i + 1) % n]
        if (y0 > y) != (y1 > y):
            xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
            if xc > x:
                inside = not inside
    return inside


def _obstacle(table: object, where: _Where) -> Obstacle:
    if not isinstance(table, dict):
        raise where.error('a table with kind = "polygon" or "circle"', table)
    kind = table.get("kind")
    rest = {k: v for k, v in table.items() if k not in ("kind", "label")}
    if "label" in table and not isinstance(table["label"], str):
        raise where.child("label").error("a string", table["label"])
    if kind == "circle":
        c = from_table(Circle, rest, where)
        _positive(c, where, "radius_m")
        return c
    if kind == "polygon":
        p = from_table(Polygon, rest, where)
        if len(p.points) < 3:
            raise where.child("points").error("at least 3 vertices", len(p.points))
        if abs(_polygon_area2(p.points)) < 1e-12:
            raise where.child("points").error("a polygon of non-zero area")
        return p
    raise where.child("kind").error('"polygon" or "circle"', kind)


# ---------------------------------------------------------------- loading


def _section(cls: type[T], data: dict[str, Any], key: str, where: _Where) -> T:
    if key not in data:
        return cls()
    return from_table(cls, data[key], where.child(key))


def parse_scenario(text: str, source: str = "<string>", overrides: Sequence[str] = ()) -> Scenario:
    """Parse and validate scenario TOML `text`; `source` names it in errors.

    Args:
        text: The TOML document.
        source: File name (or other label) used in error messages.
        overrides: "section.key=value" strings applied on top (value in TOML
            syntax; a bare word is taken as a string).

    Raises:
        ScenarioError: naming the source, field, line and what was expected.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    for item in overrides:
        apply_override(data, item)
    where = _Where(source, text)
    top = {"name", "description", "robots", "max_steps", "measure"}
    sections = {"field", "coverage", "centre", "goal", "start", "walk", "obstacles", *POLICY_SECTIONS}
    unknown = sorted(set(data) - top - sections)
    if unknown:
        raise where.child(unknown[0]).error("one of the known keys " + ", ".join(sorted(top | sections)))
    for key in ("name", "robots", "max_steps", "measure"):
        if key not in data:
            raise where.child(key).error("this key to be present")
    name = _convert(data["name"], str, where.child("name"))
    robots = int(_convert(data["robots"], int, where.child("robots")))
    if robots < 1:
        raise where.child("robots").error("an integer >= 1", robots)
    max_steps = int(_convert(data["max_steps"], int, where.child("max_steps")))
    if max_steps < 1:
        raise where.child("max_steps").error("an integer >= 1", max_steps)
    measure = _convert(data["measure"], Literal["goal", "coverage"], where.child("measure"))
    description = _convert(data.get("description", ""), str, where.child("description"))

    fld = _section(FieldConfig, data, "field", where)
    _positive(fld, where.child("field"), "width_m", "height_m", "stop_margin_m")
    _positive(fld, where.child("field"), "robot_radius_m", allow_zero=True)
    if fld.robot_radius_m != 0.0:
        raise (
            where.child("field")
            .child("robot_radius_m")
            .error("0 (robot-robot collisions are not implemented yet)", fld.robot_radius_m)
        )
    cov = _section(CoverageConfig, data, "coverage", where)
    _positive(cov, where.child("coverage"), "cell_m", "radius_m")
    if not 0.0 < cov.target_ratio <= 1.0:
        raise where.child("coverage").child("target_ratio").error("a ratio in (0, 1]", cov.target_ratio)
    centre = _section(CentreConfig, data, "centre", where)
    goal = _section(GoalConfig, data, "goal", where)
    if goal.kind == "circle":
        _positive(goal, where.child("goal"), "radius_m")
    elif not (goal.x_min_m < goal.x_max_m and goal.y_min_m < goal.y_max_m):
        raise where.child("goal").error("x_min_m < x_max_m and y_min_m < y_max_m for a rect")
    start = _section(StartConfig, data, "start", where)
    _positive(start, where.child("start"), "radius_m", allow_zero=True)
    walk = _section(WalkConfig, data, "walk", where)
    _positive(walk, where.child("walk"), "step_sigma_m", "step_max_m", "sigma_r_m")
    _positive(walk, where.child("walk"), "max_redraws", allow_zero=True)

    raw_obstacles = data.get("obstacles", [])
    if not isinstance(raw_obstacles, list):
        raise where.child("obstacles").error("an array of tables [[obstacles]]", raw_obstacles)
    obstacles = tuple(_obstacle(t, where.child("obstacles").child(i)) for i, t in enumerate(raw_obstacles))

    policy_params: dict[str, dict[str, Any]] = {}
    for sec in POLICY_SECTIONS:
        if sec in data:
            if not isinstance(data[sec], dict):
                raise where.child(sec).error("a table", data[sec])
            policy_params[sec] = dict(data[sec])

    scenario = Scenario(
        name=name,
        robots=robots,
        max_steps=max_steps,
        measure=measure,
        description=description,
        field=fld,
        coverage=cov,
        centre=centre,
        goal=goal,
        start=start,
        walk=walk,
        obstacles=obstacles,
        policy_params=policy_params,
        source=source,
        text=text,
    )
    _check_placement(scenario, scenario.robots, where)
    return scenario


def _inside_field(s: Scenario, x: float, y: float) -> bool:
    return 0.0 < x < s.field.width_m and 0.0 < y < s.field.height_m


def _check_placement(s: Scenario, robots: int, where: _Where) -> None:
    """Start positions must be in free space inside the field; centre inside the field."""
    try:
        positions = s.start.place(robots)
    except ScenarioError as exc:
        raise where.child("start").child("positions").error(str(exc)) from None
    for i, (x, y) in enumerate(positions):
        if not _inside_field(s, x, y):
            raise where.child("start").error(f"robot {i}'s start ({x:.3f}, {y:.3f}) inside the field")
        for j, ob in enumerate(s.obstacles):
            if point_in_obstacle(x, y, ob):
                raise where.child("start").error(
                    f"robot {i}'s start ({x:.3f}, {y:.3f}) outside every obstacle; it is inside obstacles[{j}]"
                )
    for wp in ((s.centre.x_m, s.centre.y_m), *((w.x_m, w.y_m) for w in s.centre.waypoints)):
        if not (0.0 <= wp[0] <= s.field.width_m and 0.0 <= wp[1] <= s.field.height_m):
            raise where.child("centre").error(f"a centre inside the field, got {wp}")


def with_robots(s: Scenario, robots: int) -> Scenario:
    """The scenario with another robot count, start placement re-checked."""
    if robots < 1:
        raise ScenarioError(f"--robots must be >= 1, got {robots}")
    out = dataclasses.replace(s, robots=robots)
    _check_placement(out, robots, _Where(s.source, s.text))
    return out


def apply_override(data: dict[str, Any], item: str) -> None:
    """Apply one "section.key=value" override to parsed TOML `data` in place."""
    if "=" not in item:
        raise ScenarioError(f"override {item!r}: expected section.key=value")
    path, raw = item.split("=", 1)
    parts = [p.strip() for p in path.strip().split(".")]
    if not all(parts):
        raise ScenarioError(f"override {item!r}: expected section.key=value")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    node = data
    for p in parts[:-1]:
        child = node.setdefault(p, {})
        if not isinstance(child, dict):
            raise ScenarioError(f"override {item!r}: '{p}' is not a table")
        node = child
    node[parts[-1]] = value


def shipped_path(name: str) -> Path:
    """Path of a shipped scenario file."""
    return Path(str(resources.files("pvfh_swarm.world") / "scenarios" / f"{name}.toml"))


def load_scenario(name_or_path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Load a shipped scenario by name, or a scenario file by path.

    Raises:
        ScenarioError: the file is missing, unreadable or invalid.
    """
    text_name = str(name_or_path)
    if text_name in SHIPPED:
        path = shipped_path(text_name)
    else:
        path = Path(text_name)
        if not path.exists():
            raise ScenarioError(
                f"scenario {text_name!r}: no such file, and not a shipped scenario ({', '.join(SHIPPED)})"
            )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from None
    return parse_scenario(text, str(path), overrides)


def scenario_for_run(text: str, source: str, overrides: Sequence[str], robots: int, max_steps: int) -> Scenario:
    """Rebuild a run's scenario from its TOML text, overrides, robot count and cap.

    This is how an agent gets the exact scenario the world runs (from RunInfo).
    """
    s = parse_scenario(text, source, overrides)
    if robots != s.robots:
        s = with_robots(s, robots)
    return dataclasses.replace(s, max_steps=max_steps)
