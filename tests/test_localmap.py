"""A robot's contact map: its cell index answers what a search of every recorded point would."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pvfh_swarm.agent.policies.localmap import MIN_GRID_RADIUS_M, ContactMap


class ScanMap:
    """The map as it was before its cell index: every point searched at every contact."""

    def __init__(self, known_radius_m: float) -> None:
        self.known_radius_m = known_radius_m
        self.xs: list[float] = []
        self.ys: list[float] = []
        self.counts: list[int] = []

    def record(self, x_m: float, y_m: float) -> bool:
        best, best_d = -1, math.inf
        for i, (px, py) in enumerate(zip(self.xs, self.ys, strict=True)):
            d = math.hypot(px - x_m, py - y_m)
            if d < best_d:
                best, best_d = i, d
        if best >= 0 and best_d <= self.known_radius_m:
            self.counts[best] += 1
            return False
        self.xs.append(x_m)
        self.ys.append(y_m)
        self.counts.append(1)
        return True


def same_as_scan(radius: float, points: list[tuple[float, float]]) -> None:
    grid, scan = ContactMap(radius), ScanMap(radius)
    for k, (x, y) in enumerate(points):
        assert grid.record(x, y) == scan.record(x, y), f"contact {k} at ({x!r}, {y!r}), radius {radius!r}"
    assert (grid.xs, grid.ys, grid.counts) == (scan.xs, scan.ys, scan.counts)
    assert len(grid) == len(scan.xs)


def on_cell_edges(radius: float) -> st.SearchStrategy[float]:
    """Coordinates at and just beside the edges of the map's cells (side 2 * radius), either sign."""
    side = 2.0 * radius
    edge = st.integers(-6, 6).map(lambda k: k * side)
    nudged = st.tuples(edge, st.sampled_from((-1, 1)), st.integers(0, 3)).map(
        lambda t: t[0] + t[1] * t[2] * radius / 2.0
    )
    return st.one_of(edge, nudged, edge.map(lambda v: math.nextafter(v, math.inf)), edge.map(lambda v: -v))


RADII = (0.0, MIN_GRID_RADIUS_M / 10, MIN_GRID_RADIUS_M, 0.3, 1.0, 250.0)


@settings(max_examples=150, deadline=None)
@given(
    radius=st.sampled_from(RADII),
    points=st.lists(st.tuples(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0)), max_size=60),
)
def test_random_contacts_are_recorded_as_a_search_of_every_point_records_them(
    radius: float, points: list[tuple[float, float]]
) -> None:
    same_as_scan(radius, points)


@settings(max_examples=150, deadline=None)
@given(data=st.data(), radius=st.sampled_from((0.3, 1.0, MIN_GRID_RADIUS_M)))
def test_contacts_on_and_beside_the_cell_edges_are_recorded_alike(data: st.DataObject, radius: float) -> None:
    """Points a radius apart across a cell's edge, either side of zero: the index must look one cell over."""
    coord = on_cell_edges(radius)
    points = data.draw(st.lists(st.tuples(coord, coord), min_size=1, max_size=40))
    same_as_scan(radius, points)


def test_a_contact_as_near_two_points_counts_for_the_first_recorded_as_a_search_does() -> None:
    """Two points in neighbouring cells (side 1 m) and a contact 0.375 m from each (exact binary fractions):
    the point recorded first takes the count, though its cell is looked at after the other's."""
    grid = ContactMap(0.5)
    assert grid.record(0.625, 0.0) and grid.record(-0.125, 0.0)  # 0.75 m apart: two points, cells 0 and -1
    assert not grid.record(0.25, 0.0)
    assert grid.counts == [2, 1]
    same_as_scan(0.5, [(0.625, 0.0), (-0.125, 0.0), (0.25, 0.0)])


@pytest.mark.parametrize("x", [math.inf, -math.inf, math.nan])
def test_a_coordinate_that_is_not_finite_is_recorded_as_the_search_records_it(x: float) -> None:
    same_as_scan(0.3, [(0.0, 0.0), (x, 0.0), (0.0, x), (0.1, 0.0), (x, x)])


def test_far_coordinates_and_a_radius_as_large_as_the_field_stay_alike() -> None:
    same_as_scan(0.3, [(1e6, -1e6), (1e6 + 0.2, -1e6), (-1e6, 1e6), (1e6 - 0.3, -1e6 + 1e-9)])
    same_as_scan(250.0, [(0.0, 0.0), (400.0, 0.0), (-499.0, 10.0), (260.0, 0.0)])


@pytest.mark.parametrize(
    ("radius", "points"),
    [
        (MIN_GRID_RADIUS_M, [(1e303, 0.0), (1e303, 0.0), (0.0, 0.0), (-1e303, 1.0)]),
        (0.3, [(1.7e308, 0.0), (0.0, -1.7e308), (1.7e308, 0.0), (0.1, 0.1), (0.0, -1.7e308)]),
    ],
)
def test_a_coordinate_whose_cell_number_overflows_is_recorded_as_the_search_records_it(
    radius: float, points: list[tuple[float, float]]
) -> None:
    """A finite coordinate over the cell side times the largest float (found by review): no OverflowError."""
    same_as_scan(radius, points)
