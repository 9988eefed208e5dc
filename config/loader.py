"""Scenario files: TOML text in, a validated `Scenario` out, every error naming file, field and line.

`load_scenario` reads a shipped scenario by name (`SHIPPED`) or a file by
path; `parse_scenario` reads TOML text, with "section.key=value" overrides
applied on top. Everything is checked once, here: types and ranges (the
schema's `Range` annotations), obstacles (simple polygons, bounded sizes),
the coverage grid's size, start positions in free space, the centre inside
the field, and every policy table, plugins' included (`pvfh_swarm.config.policies`).
"""

from __future__ import annotations

import stat
import tomllib
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Literal, TypeVar

from pvfh_swarm.config.fields import (
    CONVERTERS,
    LABEL_RULE,
    ConfigError,
    Where,
    convert,
    from_table,
    is_label,
    number,
    point,
    replace_config,
)
from pvfh_swarm.config.overrides import TooDeep, apply_override, load_toml
from pvfh_swarm.config.scenario import (
    MAX_COORD_M,
    MAX_GRID_CELLS,
    MAX_OBSTACLES,
    MAX_ROBOTS,
    MAX_STEPS,
    MAX_VERTICES,
    CentreConfig,
    Circle,
    CommsConfig,
    CoverageConfig,
    FieldConfig,
    GoalConfig,
    Obstacle,
    Polygon,
    Scenario,
    StartConfig,
    UShape,
    WalkConfig,
    Waypoint,
    point_in_obstacle,
    polygon_area2,
    self_intersection,
)
from pvfh_swarm.protocol.keys import MAX_DIGITS, shown

if TYPE_CHECKING:
    from pathlib import Path

    from pvfh_swarm.config.groups import Group
    from pvfh_swarm.config.overrides import Override

SHIPPED = ("sec3", "sim1", "sim2")
"""The scenarios shipped with the package (`config/scenarios/<name>.toml`)."""
MAX_SCENARIO_BYTES = 512 * 1024
"""Largest scenario file (it travels whole in the RunInfo every agent fetches)."""

T = TypeVar("T")


# ---------------------------------------------------------------- field types beyond scalars


def _coord_point(value: object, where: Where) -> tuple[float, float]:
    x, y = point(value, where)
    for i, v in enumerate((x, y)):
        if abs(v) > MAX_COORD_M:
            raise where.child(i).error(f"a coordinate within +-{MAX_COORD_M:g} m", v)
    return x, y


def _points(value: object, where: Where) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, list):
        raise where.error("a list of points [[x, y], ...]", value)
    if len(value) > MAX_VERTICES:
        raise where.error(f"at most {MAX_VERTICES} points", len(value))
    return tuple(_coord_point(v, where.child(i)) for i, v in enumerate(value))


def _waypoints(value: object, where: Where) -> tuple[Waypoint, ...]:
    if not isinstance(value, list):
        raise where.error("a list of [step, x, y]", value)
    out = []
    for i, v in enumerate(value):
        w = where.child(i)
        if not isinstance(v, list) or len(v) != 3:
            raise w.error("[step, x, y]", v)
        step = int(number(v[0], w.child(0), integer=True))
        if not 0 <= step <= MAX_STEPS:
            raise w.child(0).error(f"a step in [0, {MAX_STEPS}]", step)
        x, y = _coord_point(v[1:], w)
        out.append(Waypoint(step, x, y))
    return tuple(out)


CONVERTERS[tuple[tuple[float, float], ...]] = _points
CONVERTERS[tuple[Waypoint, ...]] = _waypoints


# ---------------------------------------------------------------- obstacles


def _u_shape(rest: dict[str, Any], where: Where) -> Polygon:
    u = from_table(UShape, rest, where)
    if not u.width_m > 2.0 * u.thickness_m:
        raise where.child("width_m").error(f"more than twice thickness_m ({u.thickness_m:g} m)", u.width_m)
    if not u.depth_m > u.thickness_m:
        raise where.child("depth_m").error(f"more than thickness_m ({u.thickness_m:g} m)", u.depth_m)
    return u.polygon()


def _obstacle(table: object, where: Where) -> Obstacle:
    if not isinstance(table, dict):
        raise where.error('a table with kind = "polygon", "circle" or "u"', table)
    kind = table.get("kind")
    rest = {k: v for k, v in table.items() if k not in ("kind", "label")}
    if "label" in table and not isinstance(table["label"], str):
        raise where.child("label").error("a string", table["label"])
    if kind == "circle":
        return from_table(Circle, rest, where)
    if kind == "polygon":
        p = from_table(Polygon, rest, where)
        if len(p.points) < 3:
            raise where.child("points").error("at least 3 vertices", len(p.points))
        if abs(polygon_area2(p.points)) < 1e-12:
            raise where.child("points").error("a polygon of non-zero area")
        crossing = self_intersection(p.points)
        if crossing is not None:
            i, j = crossing
            raise where.child("points").error(f"a simple polygon; its edges {i} and {j} touch or cross")
        return p
    if kind == "u":
        return _u_shape(rest, where)
    raise where.child("kind").error('"polygon", "circle" or "u"', kind)


# ---------------------------------------------------------------- the whole file


def _section(cls: type[T], data: dict[str, Any], key: str, where: Where) -> T:
    if key not in data:
        return cls()
    return from_table(cls, data[key], where.child(key))


TOP_KEYS = ("name", "description", "robots", "max_steps", "measure")
SECTIONS = ("field", "coverage", "centre", "goal", "start", "walk", "obstacles", "groups", "comms")


def parse_scenario(
    text: str, source: str = "<string>", overrides: Sequence[str | Override] = (), foreign_tables: bool = False
) -> Scenario:
    """Parse and validate scenario TOML `text`; `source` names it in errors.

    Args:
        text: The TOML document.
        source: File name (or other label) used in error messages.
        overrides: Applied on top, in order: `Override`s (typed once, `config.record`) or
            "section.key=value" strings (value in TOML syntax; a bare word is a string).
        foreign_tables: Leave out top-level tables no built-in section and no
            installed plugin knows, instead of refusing them: the analyser reads
            a logged scenario whose plugin (and its table) is not installed here.

    Raises:
        ConfigError: naming the source, field, line and what was expected.
    """
    from pvfh_swarm.config.policies import validate_policy_tables

    data = _read_toml(text, source, overrides)
    texts = tuple(o if isinstance(o, str) else o.text for o in overrides)
    where = Where(source, text, overrides=texts, labels=_labels(data))
    plugins = _check_top_keys(data, where, foreign_tables)
    robots = _bounded_int(data, "robots", MAX_ROBOTS, where)
    max_steps = _bounded_int(data, "max_steps", MAX_STEPS, where)
    fld = _section(FieldConfig, data, "field", where)
    goal = _section(GoalConfig, data, "goal", where)
    if goal.kind == "rect" and not (goal.x_min_m < goal.x_max_m and goal.y_min_m < goal.y_max_m):
        raise where.child("goal").error("x_min_m < x_max_m and y_min_m < y_max_m for a rect")
    raw_obstacles = _obstacle_tables(data, where)
    name = convert(data["name"], str, where.child("name"))
    if not is_label(name):  # a label of every table, log name and run id
        raise where.child("name").error(LABEL_RULE, name)
    scenario = Scenario(
        name=name,
        robots=robots,
        max_steps=max_steps,
        measure=convert(data["measure"], Literal["goal", "coverage"], where.child("measure")),
        description=convert(data.get("description", ""), str, where.child("description")),
        field=fld,
        coverage=_section(CoverageConfig, data, "coverage", where),
        centre=_section(CentreConfig, data, "centre", where),
        goal=goal,
        start=_section(StartConfig, data, "start", where),
        walk=_section(WalkConfig, data, "walk", where),
        obstacles=tuple(_obstacle(t, where.child("obstacles").child(i)) for i, t in enumerate(raw_obstacles)),
        policy_params=validate_policy_tables(data, where, plugins),
        groups=() if foreign_tables else _groups(data),
        comms=_section(CommsConfig, data, "comms", where) if "comms" in data else None,
        source=source,
        text=text,
    )
    _check_grid(scenario, where)
    check_placement(scenario, scenario.robots, where)
    return scenario


def _obstacle_tables(data: dict[str, Any], where: Where) -> list[Any]:
    """The ``[[obstacles]]`` tables, at most MAX_OBSTACLES of them."""
    raw_obstacles = data.get("obstacles", [])
    if not isinstance(raw_obstacles, list):
        raise where.child("obstacles").error("an array of tables [[obstacles]]", raw_obstacles)
    if len(raw_obstacles) > MAX_OBSTACLES:
        raise where.child("obstacles").error(f"at most {MAX_OBSTACLES} obstacles", len(raw_obstacles))
    return raw_obstacles


def _groups(data: dict[str, Any]) -> tuple[Group, ...]:
    """The ``[[groups]]`` tables (a group may set ``walk`` and the tables of built-in and installed policies)."""
    from pvfh_swarm.config.groups import GROUP_KEYS, groups_from_tables
    from pvfh_swarm.config.policies import plugin_sections, policy_sections

    tables = data.get("groups")
    if tables is None:
        return ()
    rows = tables if isinstance(tables, list) else []
    named = {k for t in rows if isinstance(t, dict) for k in t if k not in GROUP_KEYS}
    return groups_from_tables(tables, ("walk", *policy_sections(), *plugin_sections(named)))


def _labels(data: dict[str, Any]) -> dict[str, str]:
    """The obstacles' labels by dotted path ("obstacles.0" -> "U-trap"), for errors to name them by."""
    obstacles = data.get("obstacles")
    if not isinstance(obstacles, list):
        return {}
    return {
        f"obstacles.{i}": t["label"]
        for i, t in enumerate(obstacles)
        if isinstance(t, dict) and isinstance(t.get("label"), str)
    }


def obstacle_name(where: Where, index: int) -> str:
    """An obstacle as errors name it: ``obstacle 'U-trap' (obstacles[0])``, or ``obstacles[0]`` unlabelled."""
    label = where.labels.get(f"obstacles.{index}")
    return f"obstacle {label!r} (obstacles[{index}])" if label else f"obstacles[{index}]"


def toml_problem(exc: ValueError) -> str:
    """What `load_toml` raised, said: tomllib's TOMLDecodeError, TooDeep, or the ValueError tomllib lets
    through from int() (a number of more than MAX_DIGITS digits), whose advice is for programmers."""
    known = isinstance(exc, tomllib.TOMLDecodeError | TooDeep)
    return str(exc) if known else f"an integer of more than {MAX_DIGITS} digits"


def _read_toml(text: str, source: str, overrides: Sequence[str | Override]) -> dict[str, Any]:
    """The TOML table of `text` (at most MAX_SCENARIO_BYTES) with the overrides applied."""
    if len(text.encode("utf-8")) > MAX_SCENARIO_BYTES:
        raise ConfigError(f"{source}: a scenario file of at most {MAX_SCENARIO_BYTES // 1024} KiB expected")
    try:
        data = load_toml(text)
    except ValueError as exc:
        raise ConfigError(f"{source}: not valid TOML: {toml_problem(exc)}") from None
    for item in overrides:
        apply_override(data, item)
    return data


def _check_top_keys(data: dict[str, Any], where: Where, foreign_tables: bool = False) -> tuple[str, ...]:
    """Refuse unknown top-level keys (`foreign_tables`: drop unknown tables) and missing required ones.

    Returns:
        The tables of installed policy plugins.
    """
    from pvfh_swarm.config.policies import plugin_sections, policy_sections

    known = {*TOP_KEYS, *SECTIONS, *policy_sections()}
    plugins = plugin_sections(set(data) - known)  # tables named after installed policy plugins
    unknown = sorted(set(data) - known - set(plugins))
    if foreign_tables:
        for key in [k for k in unknown if isinstance(data[k], dict)]:
            del data[key]
            unknown.remove(key)
    if unknown:
        known_s = ", ".join(sorted(known))
        raise where.child(unknown[0]).error(f"one of the known keys {known_s}, or an installed policy plugin's name")
    for key in ("name", "robots", "max_steps", "measure"):
        if key not in data:
            raise where.child(key).error("this key to be present")
    return plugins


def _bounded_int(data: dict[str, Any], key: str, most: int, where: Where) -> int:
    """data[key] as an integer in [1, most]."""
    value = int(convert(data[key], int, where.child(key)))
    if not 1 <= value <= most:
        raise where.child(key).error(f"an integer in [1, {most}]", value)
    return value


def _check_grid(s: Scenario, where: Where) -> None:
    cells = (s.field.width_m / s.coverage.cell_m) * (s.field.height_m / s.coverage.cell_m)
    if cells > MAX_GRID_CELLS:
        raise (
            where.child("coverage")
            .child("cell_m")
            .error(
                f"a cell that divides the {s.field.width_m:g} m x {s.field.height_m:g} m field into at most "
                f"{MAX_GRID_CELLS:,} cells (this one makes {cells:,.0f})",
                s.coverage.cell_m,
            )
        )
    if s.coverage.cell_m > min(s.field.width_m, s.field.height_m):
        raise (
            where.child("coverage").child("cell_m").error("a cell no larger than the field's sides", s.coverage.cell_m)
        )


def check_placement(s: Scenario, robots: int, where: Where) -> None:
    """Start positions of `robots` robots must be free space inside the field; the centre inside the field.

    Raises:
        ConfigError: naming the robot and the obstacle.
    """
    try:
        positions = s.start.place(robots)
    except ValueError as exc:
        raise where.child("start").child("positions").error(str(exc)) from None
    for i, (x, y) in enumerate(positions):
        if not (0.0 < x < s.field.width_m and 0.0 < y < s.field.height_m):
            raise where.child("start").error(f"robot {i}'s start ({x:.3f}, {y:.3f}) inside the field")
        for j, ob in enumerate(s.obstacles):
            if point_in_obstacle(x, y, ob):
                inside = obstacle_name(where, j)
                raise where.child("start").error(
                    f"robot {i}'s start ({x:.3f}, {y:.3f}) outside every obstacle; it is inside {inside}"
                )
    _check_spacing(positions, s.field.robot_radius_m, where)
    for wp in ((s.centre.x_m, s.centre.y_m), *((w.x_m, w.y_m) for w in s.centre.waypoints)):
        if not (0.0 <= wp[0] <= s.field.width_m and 0.0 <= wp[1] <= s.field.height_m):
            raise where.child("centre").error(f"a centre inside the field, got {wp}")


def _check_spacing(positions: Sequence[tuple[float, float]], radius: float, where: Where) -> None:
    """Robots with a body (`field.robot_radius_m` > 0) must start at least two radii apart."""
    if radius <= 0.0 or len(positions) < 2:
        return
    import numpy as np

    xy = np.asarray(positions, dtype=np.float64)
    for i in range(len(xy) - 1):
        gap = np.hypot(xy[i + 1 :, 0] - xy[i, 0], xy[i + 1 :, 1] - xy[i, 1])
        if (close := np.flatnonzero(gap < 2.0 * radius)).shape[0]:
            j = i + 1 + int(close[0])
            raise where.child("start").error(
                f"robots at least 2 * field.robot_radius_m = {2.0 * radius:g} m apart; "
                f"robots {i} and {j} start {float(gap[close[0]]):.3f} m apart"
            )


def shipped_path(name: str) -> Path:
    """Path of a shipped scenario file (package data beside this module; importlib.resources would cost
    every agent process tempfile, shutil and the compression modules at start)."""
    from pathlib import Path  # here: a robot reads no file, and pathlib costs its start ~8 ms (urllib, ...)

    return Path(__file__).with_name("scenarios") / f"{name}.toml"


def _not_a_file(path: Path) -> str:
    """Why `path`, which is not a regular file, cannot be a scenario (a FIFO would block the read for ever)."""
    try:
        mode = path.stat().st_mode
    except (OSError, ValueError):  # missing, a dangling symlink, a loop; a NUL in the name (ValueError)
        return "no such file"
    return "a folder, not a file" if stat.S_ISDIR(mode) else "not a regular file (a pipe, a socket or a device)"


def read_scenario_text(name_or_path: str | Path) -> tuple[str, str]:
    """The TOML text of a shipped scenario (by name) or a file (by path), and its source label.

    Raises:
        ConfigError: the file is missing, too large or unreadable.
    """
    from pathlib import Path

    text_name = str(name_or_path)
    if text_name in SHIPPED:
        path = shipped_path(text_name)
    else:
        path = Path(text_name)
        try:
            found = path.is_file()
        except OSError as exc:  # a name longer than the filesystem's (ENAMETOOLONG)
            raise ConfigError(f"scenario {shown(text_name)}: cannot read: {exc.strerror or exc}") from None
        if not found:
            raise ConfigError(
                f"scenario {shown(text_name)}: {_not_a_file(path)}, and not a shipped scenario ({', '.join(SHIPPED)})"
            )
    try:
        if path.stat().st_size > MAX_SCENARIO_BYTES:
            raise ConfigError(f"{path}: a scenario file of at most {MAX_SCENARIO_BYTES // 1024} KiB expected")
        return path.read_text(encoding="utf-8"), str(path)
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None


def load_scenario(name_or_path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Load a shipped scenario by name, or a scenario file by path.

    Raises:
        ConfigError: the file is missing, unreadable or invalid.
    """
    text, source = read_scenario_text(name_or_path)
    return parse_scenario(text, source, overrides)


def with_robots(s: Scenario, robots: int) -> Scenario:
    """The scenario with another robot count, start placement re-checked.

    Raises:
        ConfigError: a count out of range, or starts that do not fit.
    """
    if not 1 <= robots <= MAX_ROBOTS:
        raise ConfigError(f"--robots must be in [1, {MAX_ROBOTS}], got {robots}")
    out = replace_config(s, robots=robots)
    try:
        labels = _labels(tomllib.loads(s.text))
    except ValueError:  # TOMLDecodeError or int()'s: a scenario built by hand, not from its text
        labels = {}
    check_placement(out, robots, Where(s.source, s.text, labels=labels))
    return out
