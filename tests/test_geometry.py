"""world.geometry: first hit, stop margin, contact fields, and properties over every map."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pvfh_swarm.config.loader import SHIPPED, load_scenario
from pvfh_swarm.config.scenario import Circle, FieldConfig, Obstacle, Polygon, point_in_obstacle
from pvfh_swarm.world.geometry import Cast, Geometry

FIELD = FieldConfig()  # 20 m x 20 m, stop margin 0.05 m
MARGIN = FIELD.stop_margin_m
SQUARE = Polygon(((4.0, 4.0), (6.0, 4.0), (6.0, 6.0), (4.0, 6.0)))
SQUARE_CW = Polygon(tuple(reversed(SQUARE.points)))
ROCK = Circle(10.0, 10.0, 1.0)
U_TRAP = load_scenario("sim1").obstacles[0]
U_TRAP_POINTS = ((6.0, 7.0), (6.5, 7.0), (6.5, 12.0), (13.5, 12.0), (13.5, 7.0), (14.0, 7.0), (14.0, 12.5), (6.0, 12.5))
WIDE_U = Polygon(
    ((4.0, 5.0), (4.5, 5.0), (4.5, 12.0), (15.5, 12.0), (15.5, 5.0), (16.0, 5.0), (16.0, 12.5), (4.0, 12.5))
)


@dataclasses.dataclass(frozen=True)
class One:
    """Robot 0 of a cast, as Python floats."""

    end: tuple[float, float]
    hit: bool
    at: tuple[float, float]
    d_star: float
    bearing: float
    normal: tuple[float, float]


def cast_one(geo: Geometry, x: float, y: float, heading: float, distance: float) -> One:
    c = geo.cast(np.array([x]), np.array([y]), np.array([heading]), np.array([distance]))
    return _row(c, 0)


def _row(c: Cast, i: int) -> One:
    return One(
        end=(float(c.end_x_m[i]), float(c.end_y_m[i])),
        hit=bool(c.hit[i]),
        at=(float(c.hit_x_m[i]), float(c.hit_y_m[i])),
        d_star=float(c.d_star_m[i]),
        bearing=float(c.bearing_rad[i]),
        normal=(float(c.normal_x[i]), float(c.normal_y[i])),
    )


def close(a: tuple[float, float], b: tuple[float, float], tol: float = 1e-9) -> bool:
    return math.hypot(a[0] - b[0], a[1] - b[1]) <= tol


# ------------------------------------------------------------------ hand-computed cases


@pytest.mark.parametrize("square", [SQUARE, SQUARE_CW], ids=["ccw", "cw"])
def test_polygon_edge_hit_stops_short_by_the_margin(square: Polygon) -> None:
    r = cast_one(Geometry(FIELD, (square,)), 1.0, 5.0, 0.0, 5.0)
    assert r.hit
    assert close(r.at, (4.0, 5.0))
    assert close(r.end, (4.0 - MARGIN, 5.0))
    assert r.d_star == pytest.approx(MARGIN)
    assert r.bearing == 0.0
    assert close(r.normal, (-1.0, 0.0))


def test_slanted_edge_hit_point_and_normal() -> None:
    diamond = Polygon(((5.0, 4.0), (6.0, 5.0), (5.0, 6.0), (4.0, 5.0)))
    r = cast_one(Geometry(FIELD, (diamond,)), 1.0, 5.25, 0.0, 10.0)
    assert r.hit
    assert close(r.at, (4.25, 5.25))  # edge (4, 5)-(5, 6) lies on y = x + 1
    assert close(r.normal, (-math.sqrt(0.5), math.sqrt(0.5)))
    assert close(r.end, (4.25 - MARGIN, 5.25))


def test_circle_hit_head_on_and_oblique() -> None:
    geo = Geometry(FIELD, (ROCK,))
    r = cast_one(geo, 5.0, 10.0, 0.0, 10.0)
    assert r.hit and close(r.at, (9.0, 10.0)) and close(r.normal, (-1.0, 0.0))
    assert close(r.end, (9.0 - MARGIN, 10.0))
    r = cast_one(geo, 5.0, 10.5, 0.0, 10.0)
    x_hit = 10.0 - math.sqrt(1.0 - 0.25)
    assert r.hit and close(r.at, (x_hit, 10.5))
    assert close(r.normal, (x_hit - 10.0, 0.5))  # (hit - centre) / r, r = 1
    assert r.d_star == pytest.approx(MARGIN)


def test_circle_hit_along_a_diagonal() -> None:
    heading = math.atan2(-1.0, -1.0)  # toward the rock from the upper right
    r = cast_one(Geometry(FIELD, (ROCK,)), 13.0, 13.0, heading, 10.0)
    k = 10.0 + math.sqrt(0.5)
    assert r.hit and close(r.at, (k, k))
    assert close(r.normal, (math.sqrt(0.5), math.sqrt(0.5)))
    assert r.bearing == pytest.approx(heading)


@pytest.mark.parametrize(
    ("heading", "at", "normal"),
    [
        (0.0, (20.0, 7.0), (-1.0, 0.0)),
        (math.pi / 2, (3.0, 20.0), (0.0, -1.0)),
        (math.pi, (0.0, 7.0), (1.0, 0.0)),
        (-math.pi / 2, (3.0, 0.0), (0.0, 1.0)),
    ],
    ids=["east", "north", "west", "south"],
)
def test_each_wall(heading: float, at: tuple[float, float], normal: tuple[float, float]) -> None:
    r = cast_one(Geometry(FIELD, ()), 3.0, 7.0, heading, 30.0)
    assert r.hit
    assert close(r.at, at)
    assert close(r.normal, normal)
    assert r.d_star == pytest.approx(MARGIN)
    assert close(r.end, (at[0] + MARGIN * normal[0], at[1] + MARGIN * normal[1]))


def test_corner_hit_reports_a_wall_normal() -> None:
    r = cast_one(Geometry(FIELD, ()), 18.0, 18.0, math.pi / 4, 10.0)
    assert r.hit and close(r.at, (20.0, 20.0))
    assert close(r.normal, (-1.0, 0.0)) or close(r.normal, (0.0, -1.0))


@pytest.mark.parametrize("reverse", [False, True])
def test_nearest_of_several_obstacles_wins(reverse: bool) -> None:
    obstacles: tuple[Obstacle, ...] = (
        Circle(15.0, 5.0, 1.0),
        Polygon(((8.0, 3.0), (9.0, 3.0), (9.0, 7.0), (8.0, 7.0))),
        SQUARE,
    )
    if reverse:
        obstacles = obstacles[::-1]
    geo = Geometry(FIELD, obstacles)
    r = cast_one(geo, 1.0, 5.0, 0.0, 30.0)
    assert r.hit and close(r.at, (4.0, 5.0)) and close(r.normal, (-1.0, 0.0))
    r = cast_one(geo, 19.0, 5.0, math.pi, 30.0)  # from the east: the circle first
    assert r.hit and close(r.at, (16.0, 5.0)) and close(r.normal, (1.0, 0.0))
    r = cast_one(geo, 12.0, 5.0, math.pi, 30.0)  # between them, heading west: the slab
    assert r.hit and close(r.at, (9.0, 5.0)) and close(r.normal, (1.0, 0.0))


def test_hit_closer_than_the_margin_leaves_the_robot_in_place() -> None:
    r = cast_one(Geometry(FIELD, (SQUARE,)), 3.98, 5.0, 0.0, 1.0)
    assert r.hit
    assert r.end == (3.98, 5.0)
    assert r.d_star == pytest.approx(0.02)
    assert close(r.at, (4.0, 5.0))


def test_no_hit_ends_at_the_commanded_end_with_nan_contact() -> None:
    c = Geometry(FIELD, (SQUARE,)).cast(np.array([1.0]), np.array([5.0]), np.array([0.0]), np.array([2.5]))
    assert not c.hit[0]
    assert (c.end_x_m[0], c.end_y_m[0]) == (3.5, 5.0)
    for name in ("hit_x_m", "hit_y_m", "d_star_m", "bearing_rad", "normal_x", "normal_y"):
        assert math.isnan(getattr(c, name)[0]), name


def test_grazing_a_circle_tangentially_is_a_hit() -> None:
    geo = Geometry(FIELD, (ROCK,))
    r = cast_one(geo, 5.0, 11.0, 0.0, 10.0)
    assert r.hit and close(r.at, (10.0, 11.0)) and close(r.normal, (0.0, 1.0))
    assert not cast_one(geo, 5.0, 11.0 + 1e-6, 0.0, 10.0).hit
    # A tangent built with rounding (heading 0.3 rad) still touches.
    u = (math.cos(0.3), math.sin(0.3))
    n = (-u[1], u[0])
    tangent = (10.0 + n[0], 10.0 + n[1])
    start = (tangent[0] - 4.0 * u[0], tangent[1] - 4.0 * u[1])
    r = cast_one(geo, start[0], start[1], 0.3, 6.0)
    assert r.hit and close(r.at, tangent, 1e-6)
    assert abs(r.normal[0] * u[0] + r.normal[1] * u[1]) < 1e-6


def test_touching_a_vertex_from_outside_is_a_hit() -> None:
    geo = Geometry(FIELD, (SQUARE,))
    r = cast_one(geo, 2.0, 4.0, math.pi / 4, 10.0)  # y = x + 2 touches only (4, 6)
    assert r.hit and close(r.at, (4.0, 6.0))
    assert r.normal[0] * math.cos(math.pi / 4) + r.normal[1] * math.sin(math.pi / 4) < 0


def test_a_path_through_a_vertex_into_the_polygon_cannot_slip_between_edges() -> None:
    geo = Geometry(FIELD, (SQUARE,))
    r = cast_one(geo, 2.0, 2.0, math.pi / 4, 10.0)  # through the corner (4, 4)
    assert r.hit and close(r.at, (4.0, 4.0))
    assert r.normal in ((-1.0, 0.0), (0.0, -1.0))
    wedge = Polygon(((13.0, 14.0), (16.0, 14.0), (14.5, 16.5)))  # sim2's wedge D
    geo = Geometry(FIELD, (wedge,))
    r = cast_one(geo, 14.5, 19.0, -math.pi / 2, 10.0)  # straight down onto the apex, cos != 0
    assert r.hit and close(r.at, (14.5, 16.5))
    heading = math.atan2(16.5 - 10.0, 14.5 - 10.0)  # grazes the apex from the lower left
    r = cast_one(geo, 10.0, 10.0, heading, 20.0)
    assert r.hit and close(r.at, (14.5, 16.5), 1e-8)


def test_segment_ending_exactly_on_a_boundary_hits_it() -> None:
    r = cast_one(Geometry(FIELD, (SQUARE,)), 1.0, 5.0, 0.0, 3.0)
    assert r.hit and close(r.at, (4.0, 5.0)) and close(r.end, (4.0 - MARGIN, 5.0))
    r = cast_one(Geometry(FIELD, (ROCK,)), 5.0, 10.0, 0.0, 4.0)
    assert r.hit and close(r.at, (9.0, 10.0))
    r = cast_one(Geometry(FIELD, ()), 15.0, 3.0, 0.0, 5.0)
    assert r.hit and close(r.at, (20.0, 3.0))
    r = cast_one(Geometry(FIELD, (SQUARE,)), 1.0, 5.0, 0.0, 2.99)
    assert not r.hit and close(r.end, (3.99, 5.0))


def test_moving_parallel_to_a_wall_or_along_an_edge_line() -> None:
    geo = Geometry(FIELD, (SQUARE,))
    r = cast_one(geo, 1.0, 0.5, 0.0, 15.0)
    assert not r.hit and close(r.end, (16.0, 0.5))
    r = cast_one(geo, 8.0, 19.99, math.pi, 7.0)
    assert not r.hit and close(r.end, (1.0, 19.99))
    # On the line of the square's bottom edge, moving away from it (sin(pi) != 0).
    r = cast_one(geo, 3.0, 4.0, math.pi, 2.0)
    assert not r.hit and close(r.end, (1.0, 4.0))
    # ... and toward it: the path runs along the edge from its vertex (4, 4).
    r = cast_one(geo, 1.0, 4.0, 0.0, 5.0)
    assert r.hit and close(r.at, (4.0, 4.0))
    r = cast_one(geo, 9.0, 4.0, math.pi, 5.0)
    assert r.hit and close(r.at, (6.0, 4.0))


def test_a_robot_hugging_a_wall_cannot_slip_through_it() -> None:
    geo = Geometry(FIELD, ())
    r = cast_one(geo, 1.0, 2.225073858507203e-309, -1.0651037474583204e-296, 1.0)  # found by Hypothesis
    assert r.hit and r.end[1] >= 0.0 and close(r.at, (1.0, 0.0))
    r = cast_one(geo, 1.0, 1e-12, -1e-9, 5.0)  # within tolerance of it, heading in: stays
    assert r.hit and r.end == (1.0, 1e-12) and r.d_star == 0.0
    r = cast_one(geo, 1.0, 1e-6, -1e-3, 5.0)  # a micrometre off it: meets it 1 mm on
    assert r.hit and r.end == (1.0, 1e-6) and r.d_star == pytest.approx(1e-3, rel=1e-6)
    r = cast_one(geo, 1.0, 1e-12, 1e-300, 5.0)  # touching it, moving along it: stays, no overflow
    assert r.hit and r.end == (1.0, 1e-12)
    r = cast_one(geo, 1.0, 1e-6, 1e-300, 5.0)  # a micrometre off it: slides along, no overflow
    assert not r.hit and close(r.end, (6.0, 1e-6))
    r = cast_one(geo, 15.0, 19.999999999999996, math.pi, 15.0)  # 1 ulp below the top (Hypothesis)
    assert r.hit and r.end == (15.0, 19.999999999999996) and close(r.normal, (0.0, -1.0))


def test_u_trap_pocket_and_arms() -> None:
    assert isinstance(U_TRAP, Polygon) and U_TRAP.points == U_TRAP_POINTS, "sim1's U changed: update this test"
    geo = Geometry(FIELD, (U_TRAP,))
    r = cast_one(geo, 10.0, 2.5, math.pi / 2, 15.0)  # into the pocket, onto its back wall
    assert r.hit and close(r.at, (10.0, 12.0)) and close(r.normal, (0.0, -1.0))
    assert close(r.end, (10.0, 12.0 - MARGIN))
    r = cast_one(geo, 10.0, 9.0, 0.0, 15.0)  # inside the pocket: the right arm's inner face
    assert r.hit and close(r.at, (13.5, 9.0)) and close(r.normal, (-1.0, 0.0))
    r = cast_one(geo, 10.0, 9.0, math.pi, 15.0)  # ... and the left arm's
    assert r.hit and close(r.at, (6.5, 9.0)) and close(r.normal, (1.0, 0.0))
    r = cast_one(geo, 6.25, 2.0, math.pi / 2, 15.0)  # the end of the left arm
    assert r.hit and close(r.at, (6.25, 7.0)) and close(r.normal, (0.0, -1.0))
    r = cast_one(geo, 10.0, 14.0, -math.pi / 2, 15.0)  # from above: the outer back wall
    assert r.hit and close(r.at, (10.0, 12.5)) and close(r.normal, (0.0, 1.0))
    r = cast_one(geo, 2.0, 9.0, 0.0, 15.0)  # from the left: the outer face of the left arm
    assert r.hit and close(r.at, (6.0, 9.0)) and close(r.normal, (-1.0, 0.0))


def test_zero_distance_never_moves_or_hits() -> None:
    geo = Geometry(FIELD, (SQUARE,))
    r = cast_one(geo, 4.0, 5.0, 0.0, 0.0)  # on the boundary, facing into the square
    assert not r.hit and r.end == (4.0, 5.0)


def test_start_on_a_boundary_can_leave_but_not_enter() -> None:
    geo = Geometry(FIELD, (SQUARE,))
    r = cast_one(geo, 4.0, 5.0, math.pi, 1.0)
    assert not r.hit and close(r.end, (3.0, 5.0))
    r = cast_one(geo, 4.0, 5.0, 0.0, 1.0)
    assert r.hit and r.end == (4.0, 5.0) and r.d_star == 0.0 and close(r.at, (4.0, 5.0))
    geo = Geometry(FIELD, (ROCK,))
    r = cast_one(geo, 9.0, 10.0, math.pi, 1.0)
    assert not r.hit and close(r.end, (8.0, 10.0))
    r = cast_one(geo, 9.0, 10.0, 0.0, 1.0)
    assert r.hit and r.end == (9.0, 10.0) and r.d_star == 0.0
    r = cast_one(geo, 9.0, 10.0, -math.pi / 2, 1.0)  # along the tangent: leaves (found by Hypothesis)
    assert not r.hit and close(r.end, (9.0, 9.0))


def test_start_on_a_long_edge_moving_slightly_into_it_is_a_hit() -> None:
    """Found by Hypothesis: the tolerance of S = s * q must survive S's own rounding."""
    geo = Geometry(FIELD, (WIDE_U,))
    r = cast_one(geo, 5.0, 12.5, -5.960464477539063e-08, 1.0)  # on the top face, heading in
    assert r.hit and r.end == (5.0, 12.5) and r.d_star == 0.0
    r = cast_one(geo, 5.0, 12.5, 5.960464477539063e-08, 1.0)  # ... and heading out
    assert not r.hit and close(r.end, (6.0, 12.5), 1e-6)
    r = cast_one(geo, 5.0, 12.5, -4.0781315425650306e-13, 1.0)  # in, nearly parallel (Hypothesis)
    assert r.hit and r.end == (5.0, 12.5)
    r = cast_one(geo, 5.0, 12.5, 0.0, 1.0)  # exactly along the face: touching it, so stays
    assert r.hit and r.end == (5.0, 12.5) and close(r.normal, (0.0, 1.0))


@pytest.mark.parametrize("turn", [1e-12, 1e-6, 0.5])
def test_start_on_a_slanted_edge_stays_put_unless_heading_clearly_out(turn: float) -> None:
    wedge = Polygon(((13.0, 14.0), (16.0, 14.0), (14.5, 16.5)))
    geo = Geometry(FIELD, (wedge,))
    start = (15.25, 15.25)  # the middle of the edge (16, 14)-(14.5, 16.5)
    assert geo.is_free(*start)
    along = math.atan2(2.5, -1.5)
    r = cast_one(geo, *start, along + turn, 1.0)  # left of the edge's direction: into the wedge
    assert r.hit and r.end == start and r.d_star == 0.0
    assert close(r.normal, (2.5 / math.hypot(2.5, 1.5), 1.5 / math.hypot(2.5, 1.5)))
    r = cast_one(geo, *start, along - turn, 1.0)  # out of it: leaves, unless still along it
    if turn < 1e-9:
        assert r.hit and r.end == start
    else:
        assert not r.hit and geo.is_free(*r.end)


def test_empty_batch_and_frozen_result() -> None:
    empty = np.array([], dtype=np.float64)
    c = Geometry(FIELD, (SQUARE, ROCK)).cast(empty, empty, empty, empty)
    assert c.end_x_m.shape == (0,) and c.hit.shape == (0,) and c.hit.dtype == np.bool_
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.hit = c.hit  # type: ignore[misc]


def test_is_free() -> None:
    geo = Geometry(FIELD, (SQUARE, ROCK))
    assert geo.is_free(1.0, 1.0)
    assert not geo.is_free(5.0, 5.0)
    assert not geo.is_free(10.0, 10.5)
    assert geo.is_free(10.0, 11.0)  # on the circle: not strictly inside
    assert not geo.is_free(0.0, 5.0) and not geo.is_free(20.0, 5.0) and not geo.is_free(5.0, -1.0)


def test_normals_are_unit_and_precomputed_arrays_have_their_shapes() -> None:
    geo = Geometry(FIELD, (SQUARE, ROCK, U_TRAP))
    assert geo.edge_start_m.shape == (4 + 4 + 8, 2)
    assert np.allclose(np.hypot(geo.edge_normal[:, 0], geo.edge_normal[:, 1]), 1.0)
    assert geo.circle_centre_m.shape == (1, 2) and geo.circle_radius_m.tolist() == [1.0]


# ------------------------------------------------------------------ a scalar reference


def _boundary_distance(x: float, y: float, field: FieldConfig, obstacles: tuple[Obstacle, ...]) -> float:
    """Distance from (x, y) to the nearest wall or obstacle boundary."""
    best = min(x, y, field.width_m - x, field.height_m - y)
    for ob in obstacles:
        if isinstance(ob, Circle):
            best = min(best, abs(math.hypot(x - ob.x_m, y - ob.y_m) - ob.radius_m))
            continue
        pts = ob.points
        for (ax, ay), (bx, by) in zip(pts, pts[1:] + pts[:1], strict=True):
            ex, ey = bx - ax, by - ay
            t = min(max(((x - ax) * ex + (y - ay) * ey) / (ex * ex + ey * ey), 0.0), 1.0)
            best = min(best, math.hypot(x - ax - t * ex, y - ay - t * ey))
    return best


def _first_hit(x: float, y: float, h: float, field: FieldConfig, obstacles: tuple[Obstacle, ...], grow: float) -> float:
    """Path length of the first surface on the ray from (x, y), two-sided, no culling.

    Every surface is grown by `grow` metres (edges, walls included, lengthened
    at both ends; circles' radii), or shrunk for a negative `grow`. inf if none.
    """
    ux, uy = math.cos(h), math.sin(h)
    w, hh = field.width_m, field.height_m
    edges = [((0.0, 0.0), (w, 0.0)), ((w, 0.0), (w, hh)), ((w, hh), (0.0, hh)), ((0.0, hh), (0.0, 0.0))]
    best = math.inf
    for ob in obstacles:
        if isinstance(ob, Circle):
            fx, fy = x - ob.x_m, y - ob.y_m
            b = fx * ux + fy * uy
            r = ob.radius_m + grow
            disc = b * b - (fx * fx + fy * fy - r * r)
            if r > 0 and disc >= 0:
                s = -b - math.sqrt(disc)
                if s >= 0:
                    best = min(best, s)
        else:
            pts = ob.points
            edges += list(zip(pts, pts[1:] + pts[:1], strict=True))
    for (ax, ay), (bx, by) in edges:
        ex, ey = bx - ax, by - ay
        g = grow / math.hypot(ex, ey)
        den = ux * ey - uy * ex
        if den == 0.0:
            continue
        wx, wy = ax - x, ay - y
        s = (wx * ey - wy * ex) / den
        t = (wx * uy - wy * ux) / den
        if s >= 0 and -g <= t <= 1 + g:
            best = min(best, s)
    return best


# ------------------------------------------------------------------ properties

_RANDOM_CIRCLES = st.lists(
    st.builds(
        Circle,
        st.floats(1.0, 19.0),
        st.floats(1.0, 19.0),
        st.floats(0.2, 2.5),
    ),
    min_size=1,
    max_size=8,
).map(tuple)

_MAPS = st.one_of(
    st.sampled_from(SHIPPED).map(lambda name: load_scenario(name).obstacles),
    _RANDOM_CIRCLES,
)

_HEADINGS = st.one_of(
    st.floats(-2 * math.pi, 2 * math.pi, allow_subnormal=False),
    st.sampled_from([0.0, math.pi / 4, math.pi / 2, math.pi, -math.pi / 2, 3 * math.pi / 4]),
)

# Subnormal numbers are left out: a robot 5e-324 m from a wall moving 5e-324 m
# lands on it by the granularity of subnormals, not by anything `cast` decides.
_COORD = st.one_of(st.floats(0.0, 20.0, allow_subnormal=False), st.integers(0, 40).map(lambda k: k / 2))

_DISTANCES = st.one_of(st.floats(0.0, 20.0, allow_subnormal=False), st.sampled_from([0.0, 1.0, 2.5, 20.0]))


def _check_robot(
    geo: Geometry, obstacles: tuple[Obstacle, ...], c: Cast, i: int, start: tuple[float, float], h: float, d: float
) -> None:
    r = _row(c, i)
    ux, uy = math.cos(h), math.sin(h)
    ex, ey = r.end
    # Inside the field and outside every obstacle.
    assert geo.is_free(ex, ey), (start, h, d, r)
    assert not any(point_in_obstacle(ex, ey, ob) for ob in obstacles)
    # On the commanded segment.
    along = (ex - start[0]) * ux + (ey - start[1]) * uy
    across = (ex - start[0]) * uy - (ey - start[1]) * ux
    assert -1e-9 <= along <= d + 1e-9 and abs(across) <= 1e-9
    if not r.hit:
        assert close(r.end, (start[0] + d * ux, start[1] + d * uy), 1e-12)
        return
    # A contact: the hit point is on a surface, ahead by s_hit, d* and normal as specified.
    s_hit = math.hypot(r.at[0] - start[0], r.at[1] - start[1])
    assert s_hit <= d * (1 + 1e-9) + 1e-12
    assert _boundary_distance(*r.at, geo.field, obstacles) <= 1e-6
    assert r.d_star == pytest.approx(min(s_hit, MARGIN), abs=1e-9)
    assert math.hypot(r.at[0] - ex, r.at[1] - ey) == pytest.approx(r.d_star, abs=1e-9)
    assert r.bearing == h
    assert math.hypot(*r.normal) == pytest.approx(1.0, abs=1e-9)
    assert r.normal[0] * ux + r.normal[1] * uy <= 1e-9


def _same_up_to_rounding(alone: One, together: One, start: tuple[float, float], h: float, d: float) -> None:
    """One robot cast alone and in a batch: the same outcome, up to rounding.

    The batch goes through one matrix product whose last bits depend on the
    batch's size. A hit at grazing incidence (|normal . u| small) amplifies
    those bits along the path, so there only the outcome is compared, and
    only where it is not decided below rounding.
    """
    u = (math.cos(h), math.sin(h))
    if alone.hit != together.hit:
        r = alone if alone.hit else together
        s_hit = math.hypot(r.at[0] - start[0], r.at[1] - start[1])
        grazing = abs(r.normal[0] * u[0] + r.normal[1] * u[1])
        assert grazing < 1e-6 or abs(s_hit - d) < 1e-6, (alone, together)
        return
    if not alone.hit:
        assert np.allclose(alone.end, together.end, rtol=0.0, atol=1e-12)
        return
    grazing = abs(alone.normal[0] * u[0] + alone.normal[1] * u[1])
    if grazing < 1e-6:
        return
    # At a circle's exact tangent the touching point is only defined to ~sqrt(eps).
    for a, b in ((alone.end, together.end), (alone.at, together.at), (alone.normal, together.normal)):
        assert np.allclose(a, b, rtol=0.0, atol=1e-6), (alone, together)
    assert alone.d_star == pytest.approx(together.d_star, abs=1e-6)


@settings(max_examples=300, deadline=None)
@given(_MAPS, st.lists(st.tuples(_COORD, _COORD, _HEADINGS, _DISTANCES), min_size=1, max_size=6))
def test_properties_over_maps(obstacles: tuple[Obstacle, ...], robots: list[tuple[float, float, float, float]]) -> None:
    geo = Geometry(FIELD, obstacles)
    robots = [rb for rb in robots if geo.is_free(rb[0], rb[1])]
    assume(robots)
    xs, ys, hs, ds = (np.array(col, dtype=np.float64) for col in zip(*robots, strict=True))
    batch = geo.cast(xs, ys, hs, ds)
    for i, (x, y, h, d) in enumerate(robots):
        _check_robot(geo, obstacles, batch, i, (x, y), h, d)
        single = geo.cast(xs[i : i + 1], ys[i : i + 1], hs[i : i + 1], ds[i : i + 1])
        _check_robot(geo, obstacles, single, 0, (x, y), h, d)
        _same_up_to_rounding(_row(single, 0), _row(batch, i), (x, y), h, d)


@pytest.mark.parametrize("few_hits", [0, 10**9], ids=["numpy contacts", "python contacts"])
@settings(max_examples=200, deadline=None)
@given(obstacles=_MAPS, robots=st.lists(st.tuples(_COORD, _COORD, _HEADINGS, _DISTANCES), min_size=1, max_size=8))
def test_move_is_cast_without_the_nan_columns(
    few_hits: int, obstacles: tuple[Obstacle, ...], robots: list[tuple[float, float, float, float]]
) -> None:
    """Bit for bit, whichever way `move` works out the contacts."""
    geo = Geometry(FIELD, obstacles)
    geo._few_hits = few_hits
    robots = [rb for rb in robots if geo.is_free(rb[0], rb[1])]
    assume(robots)
    xs, ys, hs, ds = (np.array(col, dtype=np.float64) for col in zip(*robots, strict=True))
    cast = geo.cast(xs, ys, hs, ds)
    moves = geo.move(xs, ys, hs, ds)
    assert moves.end_m.tobytes() == np.stack([cast.end_x_m, cast.end_y_m]).tobytes()
    assert moves.hits == np.flatnonzero(cast.hit).tolist()
    fields = np.stack([cast.hit_x_m, cast.hit_y_m, cast.d_star_m, cast.normal_x, cast.normal_y])
    assert len(moves.contacts) == len(moves.hits)
    got = np.array(moves.contacts, dtype=np.float64).reshape(-1, 5).T
    assert got.tobytes() == np.ascontiguousarray(fields[:, cast.hit]).tobytes()


@settings(max_examples=300, deadline=None)
@given(_MAPS, _COORD, _COORD, _HEADINGS, _DISTANCES)
def test_first_hit_matches_a_scalar_reference(
    obstacles: tuple[Obstacle, ...], x: float, y: float, h: float, d: float
) -> None:
    """Sandwich: surfaces grown by 1e-7 m hit no later, shrunk by 1e-7 m no earlier."""
    geo = Geometry(FIELD, obstacles)
    assume(geo.is_free(x, y) and _boundary_distance(x, y, FIELD, obstacles) > 1e-6)
    r = cast_one(geo, x, y, h, d)
    early = _first_hit(x, y, h, FIELD, obstacles, 1e-7)
    late = _first_hit(x, y, h, FIELD, obstacles, -1e-7)
    if late < d - 1e-6:
        assert r.hit
    if early > d + 1e-6:
        assert not r.hit
    if r.hit:
        s_hit = math.hypot(r.at[0] - x, r.at[1] - y)
        assert early - 1e-6 <= s_hit <= late + 1e-6


_POLYGONS = [
    *(ob for name in SHIPPED for ob in load_scenario(name).obstacles if isinstance(ob, Polygon)),
    WIDE_U,
    SQUARE_CW,
    Polygon(((5.0, 4.0), (6.0, 5.0), (5.0, 6.0), (4.0, 5.0))),
]


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from(_POLYGONS),
    st.data(),
    st.floats(0.0, 1.0),
    st.sampled_from([0.0, math.pi]),
    st.one_of(
        st.floats(-1e-6, 1e-6, allow_subnormal=False),
        st.floats(-4.0, 4.0),
        st.sampled_from([0.0, 1e-12, -1e-12, -1e-15]),
    ),
    _DISTANCES,
)
def test_a_start_on_a_polygon_boundary_never_ends_inside(
    polygon: Polygon, data: st.DataObject, t: float, reverse: float, turn: float, d: float
) -> None:
    """Starts on an edge, headings along it (either way) give or take a little."""
    k = data.draw(st.integers(0, len(polygon.points) - 1))
    (ax, ay), (bx, by) = polygon.points[k], polygon.points[(k + 1) % len(polygon.points)]
    x, y = ax + t * (bx - ax), ay + t * (by - ay)
    geo = Geometry(FIELD, (polygon,))
    assume(geo.is_free(x, y))
    h = math.atan2(by - ay, bx - ax) + reverse + turn
    r = cast_one(geo, x, y, h, d)
    assert geo.is_free(*r.end), (x, y, h, d, r)


@settings(max_examples=100, deadline=None)
@given(_MAPS, st.lists(st.tuples(st.floats(-1.0, 21.0), st.floats(-1.0, 21.0)), min_size=1, max_size=50))
def test_point_in_obstacle_on_arrays_agrees_with_floats(
    obstacles: tuple[Obstacle, ...], points: list[tuple[float, float]]
) -> None:
    xs = np.array([p[0] for p in points])
    ys = np.array([p[1] for p in points])
    for ob in obstacles:
        got = point_in_obstacle(xs, ys, ob)
        assert got.tolist() == [point_in_obstacle(px, py, ob) for px, py in points]
