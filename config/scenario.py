"""The scenario schema: frozen, typed sections with units in their names and their valid ranges.

A scenario is data: the field, obstacles, start, swarm centre, goal, coverage
grid, the exploration walk's parameters and each policy's parameter table
(kept raw here; `pvfh_swarm.config.policies` types them). Each number field
carries its range as `Annotated[..., Range(...)]`, which the loader
(`pvfh_swarm.config.loader`) checks with the one validator of
`pvfh_swarm.config.fields`. The format is documented field by field in
`docs/SCENARIOS.md`.

Standard library plus the wire's limits: world and robot processes alike load this.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Annotated, Any, Literal

import msgspec
from msgspec import Struct

from pvfh_swarm.config.fields import Range
from pvfh_swarm.protocol.messages import MAX_BROADCAST_BYTES, MAX_INBOX, MAX_ITEMS

if TYPE_CHECKING:
    from pvfh_swarm.config.groups import Group

MAX_LENGTH_M = 100_000.0
"""Largest length any field takes (field sides, step lengths, radii): 100 km."""
MAX_COORD_M = 1_000_000.0
"""Largest absolute coordinate of a vertex or a point (1000 km): far from overflow."""
MAX_GRID_CELLS = 4_000_000
"""Most coverage cells a field may hold (the grid costs ~20 bytes per cell)."""
MAX_ROBOTS = MAX_ITEMS
"""Most robots a run may have (what a RunInfo's robot list carries: the protocol's array limit)."""
MAX_STEPS = 2**31 - 1
"""Largest step cap (steps travel as integers below 2**31)."""
MAX_OBSTACLES = 1024
"""Most obstacles a scenario may list."""
MAX_VERTICES = 1024
"""Most vertices a polygon may have."""

Length = Annotated[float, Range(gt=0.0, le=MAX_LENGTH_M)]
"""A positive length in metres."""
Distance = Annotated[float, Range(ge=0.0, le=MAX_LENGTH_M)]
"""A non-negative length in metres."""
Coord = Annotated[float, Range(ge=-MAX_COORD_M, le=MAX_COORD_M)]
"""A coordinate in metres, world frame."""
Step = Annotated[int, Range(ge=0, le=MAX_STEPS)]
"""A step number."""


class FieldConfig(Struct, frozen=True):
    """The field: a walled rectangle with its origin at the lower-left corner."""

    width_m: Length = 20.0
    height_m: Length = 20.0
    stop_margin_m: Length = 0.05
    """A robot whose step meets a surface stops this far short of the hit."""
    robot_radius_m: Distance = 0.0
    """0: robots are points and never collide with each other (the paper); > 0: discs that stop short of each other."""


class CoverageConfig(Struct, frozen=True):
    """The coverage grid (docs/MODEL.md)."""

    cell_m: Length = 0.25
    radius_m: Length = 0.5
    target_ratio: Annotated[float, Range(gt=0.0, le=1.0)] = 0.8
    """Coverage ratio at which a `coverage` scenario counts as done."""


class Waypoint(Struct, frozen=True):
    """From `step` on, the swarm centre is at (x_m, y_m)."""

    step: Step
    x_m: Coord
    y_m: Coord


class CentreConfig(Struct, frozen=True):
    """The swarm centre (the LED marker the robots see)."""

    x_m: Coord = 10.0
    y_m: Coord = 10.0
    waypoints: tuple[Waypoint, ...] = ()

    def at(self, step: int) -> tuple[float, float]:
        """The centre in force for `step` (the last waypoint whose step <= `step`)."""
        x, y = self.x_m, self.y_m
        for wp in self.waypoints:
            if wp.step <= step:
                x, y = wp.x_m, wp.y_m
        return x, y


class GoalConfig(Struct, frozen=True):
    """The target area: a circle (`kind = "circle"`) or a rectangle (`"rect"`)."""

    kind: Literal["circle", "rect"] = "circle"
    x_m: Coord = 10.0
    y_m: Coord = 10.0
    radius_m: Length = 3.0
    x_min_m: Coord = 0.0
    y_min_m: Coord = 0.0
    x_max_m: Coord = 0.0
    y_max_m: Coord = 0.0

    def contains(self, x: float, y: float) -> bool:
        """Whether the point (x, y) is inside the target area (boundary included)."""
        if self.kind == "circle":
            return math.hypot(x - self.x_m, y - self.y_m) <= self.radius_m
        return self.x_min_m <= x <= self.x_max_m and self.y_min_m <= y <= self.y_max_m


class StartConfig(Struct, frozen=True):
    """Start positions: `positions` if given, else N robots evenly on a ring."""

    x_m: Coord = 10.0
    y_m: Coord = 10.0
    radius_m: Distance = 1.0
    positions: tuple[tuple[float, float], ...] = ()

    def place(self, robots: int) -> list[tuple[float, float]]:
        """Start positions of robots 0..robots-1."""
        if self.positions:
            if robots > len(self.positions):
                raise ValueError(f"start.positions lists {len(self.positions)} positions, {robots} robots asked for")
            return list(self.positions[:robots])
        return [
            (
                self.x_m + self.radius_m * math.cos(2.0 * math.pi * i / robots),
                self.y_m + self.radius_m * math.sin(2.0 * math.pi * i / robots),
            )
            for i in range(robots)
        ]


class WalkConfig(Struct, frozen=True):
    """The Metropolis exploration walk around the swarm centre (docs/MODEL.md)."""

    step_sigma_m: Length = 1.0
    """Rayleigh scale of a candidate step's length."""
    step_max_m: Length = 3.0
    """Cap on a candidate step's length."""
    mu_m: Distance = 0.0
    """Mean of the normal density phi over the distance to the centre."""
    sigma_r_m: Length = 4.0
    """Spread of phi; calibrated per scenario (docs/CALIBRATION.md)."""
    max_redraws: Annotated[int, Range(ge=0, le=1000)] = 10
    """A rejected candidate is redrawn up to this many times, then the robot stays."""


class CommsConfig(Struct, frozen=True):
    """Robot-to-robot messages (table ``[comms]``; without it robots cannot broadcast).

    A robot's broadcast (`Move.broadcast`) goes with its command for a step; once the
    world has resolved the step it delivers it, with the next feedback, to every other
    live robot within `range_m` of the sender (positions after the step).
    """

    range_m: Distance = 2.0
    """Greatest sender-receiver distance at which a message arrives (0: only at the same point)."""
    line_of_sight: bool = False
    """True: an obstacle between sender and receiver blocks the message."""
    max_payload: Annotated[int, Range(ge=1, le=MAX_BROADCAST_BYTES)] = 256
    """Largest broadcast, bytes; a longer one is refused (`broadcast_dropped`)."""
    max_inbox: Annotated[int, Range(ge=1, le=MAX_INBOX)] = 16
    """Most messages a robot receives per step: the nearest (ties: lower sender id); the rest are dropped."""


class Circle(Struct, frozen=True):
    """A circular obstacle."""

    x_m: Coord
    y_m: Coord
    radius_m: Length


class Polygon(Struct, frozen=True):
    """A simple polygon obstacle, vertices in order (either orientation)."""

    points: tuple[tuple[float, float], ...]


_QUARTER_TURNS = {0.0: (1.0, 0.0), 90.0: (0.0, 1.0), 180.0: (-1.0, 0.0), 270.0: (0.0, -1.0)}
"""Exact unit vectors of the axis directions, so that an axis-aligned U has exactly the vertices written out."""


class UShape(Struct, frozen=True):
    """A U-shaped obstacle (TOML ``kind = "u"``): two arms and a closed end, one wall thickness.

    The loader expands it into the `Polygon` the world handles (`polygon`); it is
    never part of a `Scenario` itself. Looking into the U through its opening,
    the arms run `depth_m` from the opening to the back of the closed end, and
    the U is `width_m` wide across the outer faces of its arms.

    Attributes:
        x_m: The anchor point, world frame (see `anchor`).
        y_m: The anchor point, world frame.
        width_m: Outer width across both arms.
        depth_m: Outer depth, from the opening to the back of the closed end.
        thickness_m: Wall thickness of the arms and the closed end.
        opening_deg: The direction the opening faces, degrees counter-clockwise
            from +x (270: open toward -y). Multiples of 90 are exact.
        anchor: ``"opening"``: (x_m, y_m) is the middle of the opening (the line
            across the arms' ends); ``"centre"``: the centre of the U's outer rectangle.
    """

    x_m: Coord
    y_m: Coord
    width_m: Length
    depth_m: Length
    thickness_m: Length
    opening_deg: Annotated[float, Range(ge=0.0, lt=360.0)] = 270.0
    anchor: Literal["opening", "centre"] = "opening"

    def polygon(self) -> Polygon:
        """The U as a simple polygon of 8 vertices.

        The order: the outer then the inner end of the left arm (left as seen
        looking in through the opening), the inner corners of the closed end,
        the inner then the outer end of the right arm, the outer corners of the
        closed end. Needs ``width_m > 2 * thickness_m`` and ``depth_m > thickness_m``
        (the loader checks it).
        """
        fx, fy = _QUARTER_TURNS.get(self.opening_deg) or (
            math.cos(math.radians(self.opening_deg)),
            math.sin(math.radians(self.opening_deg)),
        )
        lx, ly = -fy, fx  # across the opening, left to right looking in
        nx, ny = -fx, -fy  # into the U, from the opening to the closed end
        half, t, d = self.width_m / 2.0, self.thickness_m, self.depth_m
        v0 = -d / 2.0 if self.anchor == "centre" else 0.0
        local = (
            (-half, v0),
            (-half + t, v0),
            (-half + t, v0 + d - t),
            (half - t, v0 + d - t),
            (half - t, v0),
            (half, v0),
            (half, v0 + d),
            (-half, v0 + d),
        )
        return Polygon(tuple((self.x_m + u * lx + v * nx, self.y_m + u * ly + v * ny) for u, v in local))


Obstacle = Circle | Polygon


class Scenario(Struct, frozen=True):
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
    policy_params: Mapping[str, Mapping[str, Any]] = msgspec.field(default_factory=dict)
    groups: tuple[Group, ...] = ()
    """The ``[[groups]]`` tables: a policy per group of robots (the run record resolves them)."""
    comms: CommsConfig | None = None
    """Robot-to-robot messages (``[comms]``), None when the file has no such table: robots cannot broadcast."""
    source: str = "<string>"
    text: str = ""
    """The TOML text it was read from (logged as an attachment)."""

    def with_obstacles(self, obstacles: tuple[Obstacle, ...]) -> Scenario:
        """A copy with other obstacles (e.g. none, for calibration)."""
        return msgspec.structs.replace(self, obstacles=obstacles)

    @property
    def command_limit_m(self) -> float:
        """The longest move a robot may command: the field's diagonal (the world refuses longer ones)."""
        return math.hypot(self.field.width_m, self.field.height_m)


def point_in_obstacle(x: Any, y: Any, obstacle: Obstacle) -> Any:
    """Whether (x, y) is strictly inside `obstacle`: for floats, or elementwise for numpy arrays.

    Circles: distance to the centre below the radius. Polygons: ray casting
    toward +x (an edge counts when it straddles the point's height and crosses
    the ray right of it). The one definition of "inside" of the project: the
    loader checks start positions with it and the world's coverage grid finds
    its blocked cells with it, on arrays, so the two agree on every point.
    Written with operators only, so it needs no numpy.
    """
    if isinstance(obstacle, Circle):
        dx, dy = x - obstacle.x_m, y - obstacle.y_m
        return dx * dx + dy * dy < obstacle.radius_m * obstacle.radius_m
    inside = (x != x) & False  # False, or an all-False array of x's shape
    pts = obstacle.points
    n = len(pts)
    for i in range(n):
        (x0, y0), (x1, y1) = pts[i], pts[(i + 1) % n]
        if y0 == y1:
            continue  # never straddles the ray's height
        straddles = (y0 > y) != (y1 > y)
        xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside = inside ^ (straddles & (xc > x))
    return inside


def polygon_area2(points: tuple[tuple[float, float], ...]) -> float:
    """Twice the signed area of a polygon (> 0 counter-clockwise)."""
    return sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(points, [*points[1:], points[0]], strict=True))


def _segments_cross(
    a: tuple[float, float], b: tuple[float, float], c: tuple[float, float], d: tuple[float, float]
) -> bool:
    """Whether the closed segments ab and cd share a point."""

    def orient(p: tuple[float, float], q: tuple[float, float], r: tuple[float, float]) -> float:
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    def on(p: tuple[float, float], q: tuple[float, float], r: tuple[float, float]) -> bool:
        return min(p[0], q[0]) <= r[0] <= max(p[0], q[0]) and min(p[1], q[1]) <= r[1] <= max(p[1], q[1])

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    if ((o1 > 0) != (o2 > 0)) and o1 != 0 and o2 != 0 and ((o3 > 0) != (o4 > 0)) and o3 != 0 and o4 != 0:
        return True
    return (
        (o1 == 0 and on(a, b, c)) or (o2 == 0 and on(a, b, d)) or (o3 == 0 and on(c, d, a)) or (o4 == 0 and on(c, d, b))
    )


def self_intersection(points: tuple[tuple[float, float], ...]) -> tuple[int, int] | None:
    """The first pair of non-adjacent edges (i, j) of a polygon that touch, or None if it is simple.

    Edge i runs from vertex i to vertex i + 1. Adjacent edges share their common
    vertex and are not compared (but a repeated vertex makes them overlap, found
    as a zero-length edge touching its neighbours' neighbours).
    """
    n = len(points)
    for i in range(n):
        a, b = points[i], points[(i + 1) % n]
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # the closing edge is adjacent to the first
            if _segments_cross(a, b, points[j], points[(j + 1) % n]):
                return i, j
    return None


PROSE_KEYS = ("description", "obstacles.label")
"""Scenario keys that name or describe and change nothing a run does, left out of `scenario_values`: the
file's `description` and each obstacle's `label` (a plugin's table may have keys of those names that do)."""


def scenario_values(text: str) -> Any:
    """What a scenario file says, as one value: its TOML tables and values, every number a float (`20` and
    `20.0`, `-0.0` and `0.0` are one value), without its comments, order, layout or prose (`PROSE_KEYS`);
    None for text that is not TOML, or holds an integer beyond a float (only a crafted log's record). Two
    texts of one value make one run.
    """
    from pvfh_swarm.config.overrides import load_toml

    try:
        data = load_toml(text)
        obstacles = data.get("obstacles")
        if isinstance(obstacles, list):
            data["obstacles"] = [
                {k: v for k, v in o.items() if k != "label"} if isinstance(o, dict) else o for o in obstacles
            ]
        return file_numbers({k: v for k, v in data.items() if k != "description"})
    except (ValueError, OverflowError):  # tomllib's TOMLDecodeError, TooDeep; an integer too big for a float
        return None


def file_numbers(value: Any) -> Any:
    """`value` with every number a float as `scenario_values` takes it (bool stays bool), through tables and arrays."""
    if isinstance(value, dict):
        return {k: file_numbers(v) for k, v in value.items()}
    if isinstance(value, list):
        return [file_numbers(v) for v in value]
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value) + 0.0  # + 0.0: -0.0 is 0.0
    return value
