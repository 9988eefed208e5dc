"""The edges of `world.geometry` that mutation testing found unguarded, each against a hand value.

Two bounds the property tests over the 20 m maps never reach: the edge of the
band within which a robot counts as touching a surface (a strict bound), and a
hit so far along its path that the tie allowance of 1e-12 m is below one ulp.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from test_geometry import FIELD, MARGIN, SQUARE, cast_one, close

from pvfh_swarm.config.scenario import Circle, FieldConfig, Polygon
from pvfh_swarm.world.geometry import Geometry


def test_a_robot_at_the_edge_of_a_walls_touching_band_is_not_touching_it() -> None:
    """The west wall's touching test is near - |e| x > 0 (world/surfaces.py), strictly.

    near = 1e-9 |e| (the tolerance) + 64 eps |e| (|a| + width + height) (the rounding
    slack), |e| = 20 m, a = (0, 0): at x = near / |e| the test is exactly 0, so a
    robot there heading north along the wall slides along it; one ulp nearer it
    touches the wall and, heading along it, stays.
    """
    width, height = FIELD.width_m, FIELD.height_m
    edge = height
    near = 1e-9 * edge + 64.0 * np.finfo(np.float64).eps * edge * (0.0 + width + height)
    bound = near / edge
    geo = Geometry(FIELD, ())
    r = cast_one(geo, bound, 5.0, math.pi / 2, 5.0)
    assert not r.hit and close(r.end, (bound, 10.0))
    nearer = float(np.nextafter(bound, 0.0))
    r = cast_one(geo, nearer, 5.0, math.pi / 2, 5.0)
    assert r.hit and r.end == (nearer, 5.0) and r.d_star == 0.0 and close(r.normal, (1.0, 0.0))


def test_a_wall_met_kilometres_away_is_reported_whichever_way_the_contacts_are_worked_out() -> None:
    """A 20 km field: the east wall 19 990 m on, where s_min + 1e-12 rounds to s_min (ulp 3.6e-12)."""
    field = FieldConfig(width_m=20_000.0, height_m=20.0)
    for few_hits in (0, 4):  # the numpy contacts and the plain-Python ones
        geo = Geometry(field, ())
        geo._few_hits = few_hits
        moves = geo.move(np.array([10.0]), np.array([10.0]), np.array([0.0]), np.array([30_000.0]))
        assert moves.hits == [0]
        hit_x, hit_y, d_star, normal_x, normal_y = moves.contacts[0]
        assert (hit_x, hit_y, d_star, normal_x, normal_y) == (20_000.0, 10.0, MARGIN, -1.0, 0.0)
        assert moves.end_m[:, 0].tolist() == [20_000.0 - MARGIN, 10.0]
    r = cast_one(Geometry(field, ()), 10.0, 10.0, 0.0, 30_000.0)
    assert r.hit and r.at == (20_000.0, 10.0) and r.normal == (-1.0, 0.0) and r.d_star == MARGIN


def test_a_surface_met_just_behind_the_start_is_met_at_the_start_not_before_it() -> None:
    """A robot a hair outside the square's corner (4, 4), heading 45 degrees into the square.

    It is 1.2e-9 m left of the left face (beyond that face's touching band, 1.0007e-9 m) and
    1e-10 m above the bottom face's line, within the tolerance behind it: the bottom face
    counts as met, at s = 0 (the path length is never negative), so the robot stays, d* = 0
    and the hit point is its start; and with distance 0 it neither moves nor hits.
    """
    geo = Geometry(FIELD, (SQUARE,))
    start = (4.0 - 1.2e-9, 4.0 + 1e-10)
    assert geo.is_free(*start)
    r = cast_one(geo, *start, math.pi / 4, 1.0)
    assert r.hit and r.end == start and r.at == start and r.d_star == 0.0
    assert close(r.normal, (0.0, -1.0))
    r = cast_one(geo, *start, math.pi / 4, 0.0)
    assert not r.hit and r.end == start


def test_is_free_refuses_a_point_beyond_any_wall() -> None:
    geo = Geometry(FIELD, (Polygon(((1.0, 1.0), (2.0, 1.0), (2.0, 2.0))),))
    assert geo.is_free(10.0, 10.0)
    for x, y in ((25.0, 10.0), (10.0, 25.0), (-5.0, 10.0), (10.0, -5.0), (20.0, 10.0), (10.0, 20.0), (10.0, 0.0)):
        assert not geo.is_free(x, y), (x, y)


def test_an_edge_exactly_at_the_parallel_bound_is_skipped_and_its_neighbour_reports_the_vertex() -> None:
    """A path through the square's corner (4, 4) at 2.5e-10 rad: |e| sin = 2 x 2.5e-10 = PARALLEL_M exactly.

    world/surfaces.py skips an edge when |e| sin(angle to the path) is at most PARALLEL_M, so the
    bottom face is skipped and the left face, met at the same point, reports the vertex with its
    normal (-1, 0). The start puts both faces' path lengths on the same double (1.0000000827 m), so
    a bottom face let in would win the tie as the earlier edge and report (0, -1).
    """
    heading = 2.5e-10
    assert math.sin(heading) == heading and math.cos(heading) == 1.0
    start = (2.999999917259629, 4.0 - 2.5e-10)
    r = cast_one(Geometry(FIELD, (SQUARE,)), *start, heading, 5.0)
    assert r.hit and close(r.at, (4.0, 4.0)) and r.normal == (-1.0, 0.0)
    assert close(r.end, (4.0 - MARGIN, 4.0))


def test_a_face_met_within_the_tie_of_one_touched_at_the_start_shares_the_tie() -> None:
    """A robot a hair outside the square's corner (4, 4): the left face touched, the bottom face met 6e-16 m on.

    1.0007e-9 m left of the left face it is within that face's touching band (1e-9 m plus its
    rounding slack, 7.1e-13) but beyond the bottom face's end by more than that face's band (its
    slack is 6.8e-13), so the bottom face is not touched; one ulp below its line and heading 45
    degrees into the square, it meets it 6.3e-16 m on. Both are met at the start (within 1e-12 m),
    so the tie goes to the first surface in order, the bottom face: its normal (0, -1).
    """
    geo = Geometry(FIELD, (SQUARE,))
    start = (3.9999999989993, float(np.nextafter(4.0, 0.0)))
    assert geo.is_free(*start)
    r = cast_one(geo, *start, math.pi / 4, 1.0)
    assert r.hit and r.end == start and r.d_star == 0.0
    assert r.normal == (0.0, -1.0)


def test_batches_of_any_size_in_turn_each_get_their_own_answer() -> None:
    """One robot, then nine (as many as there are features), then two: each robot east to the wall at x = 20."""
    geo = Geometry(FIELD, ())
    for n in (1, 9, 2, 9):
        ys = np.arange(1.0, n + 1.0)
        c = geo.cast(np.full(n, 1.0), ys, np.zeros(n), np.full(n, 30.0))
        assert c.hit.tolist() == [True] * n
        assert c.end_x_m.tolist() == [20.0 - MARGIN] * n and c.end_y_m.tolist() == ys.tolist()
        assert c.hit_x_m.tolist() == [20.0] * n and c.normal_x.tolist() == [-1.0] * n


def test_a_wall_just_beyond_an_obstacle_does_not_take_its_normal() -> None:
    """A rock 0.8 m short of the east wall: the rock's normal, not the wall's (ties are within 1e-12 m).

    From (10, 10.24) heading east, the rock of radius 0.4 at (19.5, 10) is met at
    x = 19.5 - sqrt(0.16 - 0.0576) = 19.18, normal ((19.18 - 19.5) / 0.4, 0.24 / 0.4) = (-0.8, 0.6).
    """
    geo = Geometry(FIELD, (Circle(19.5, 10.0, 0.4),))
    r = cast_one(geo, 10.0, 10.24, 0.0, 20.0)
    assert r.hit and close(r.at, (19.18, 10.24)) and close(r.normal, (-0.8, 0.6))
    for few_hits in (0, 4):
        geo._few_hits = few_hits
        moves = geo.move(np.array([10.0]), np.array([10.24]), np.array([0.0]), np.array([20.0]))
        assert close(moves.contacts[0][3:5], (-0.8, 0.6))


def test_moves_cannot_be_changed() -> None:
    moves = Geometry(FIELD, ()).move(np.array([1.0]), np.array([1.0]), np.array([0.0]), np.array([1.0]))
    with pytest.raises(dataclasses.FrozenInstanceError):
        moves.hits = [0]  # type: ignore[misc]
