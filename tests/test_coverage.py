"""world.coverage: hand-computed grids, a brute-force reference, monotone ratio."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pvfh_swarm.config.loader import load_scenario
from pvfh_swarm.config.scenario import Circle, CoverageConfig, FieldConfig, Obstacle, Polygon, point_in_obstacle
from pvfh_swarm.world.coverage import CoverageGrid, cells_across

SMALL = FieldConfig(width_m=2.0, height_m=2.0)
HALF = CoverageConfig(cell_m=0.5, radius_m=0.5)
SIM2 = load_scenario("sim2")


def grid(
    field: FieldConfig = SMALL, coverage: CoverageConfig = HALF, obstacles: tuple[Obstacle, ...] = ()
) -> CoverageGrid:
    return CoverageGrid(field, coverage, obstacles)


def mark(g: CoverageGrid, *segments: tuple[float, float, float, float]) -> None:
    cols = [np.array(c, dtype=np.float64) for c in zip(*segments, strict=True)]
    g.mark_segments(cols[0], cols[1], cols[2], cols[3])


def cells(g: CoverageGrid) -> set[tuple[int, int]]:
    """Covered cells as (i, j) = (column, row)."""
    rows, columns = np.nonzero(g.covered)
    return {(int(i), int(j)) for j, i in zip(rows, columns, strict=True)}


# ------------------------------------------------------------------ the reference


def distance2(px: float, py: float, x0: float, y0: float, x1: float, y1: float) -> float:
    """Squared point-to-segment distance, written out as the module docstring states it."""
    dx, dy = px - x0, py - y0
    sx, sy = x1 - x0, y1 - y0
    len2 = sx * sx + sy * sy
    t = (dx * sx + dy * sy) / (len2 if len2 > 0.0 else 1.0)
    t = min(max(t, 0.0), 1.0)
    ex, ey = dx - t * sx, dy - t * sy
    return ex * ex + ey * ey


def brute_force_loop(
    field: FieldConfig,
    coverage: CoverageConfig,
    obstacles: tuple[Obstacle, ...],
    segments: list[tuple[float, float, float, float]],
) -> np.ndarray:
    """Every cell, every segment, in plain Python."""
    nx = cells_across(field.width_m, coverage.cell_m)
    ny = cells_across(field.height_m, coverage.cell_m)
    out = np.zeros((ny, nx), dtype=bool)
    r2 = coverage.radius_m * coverage.radius_m
    for j in range(ny):
        for i in range(nx):
            cx, cy = (i + 0.5) * coverage.cell_m, (j + 0.5) * coverage.cell_m
            if any(point_in_obstacle(cx, cy, ob) for ob in obstacles):
                continue
            out[j, i] = any(distance2(cx, cy, *seg) <= r2 for seg in segments)
    return out


def brute_force_numpy(g: CoverageGrid, segments: list[tuple[float, float, float, float]]) -> np.ndarray:
    """Every cell at once, one segment at a time, same arithmetic (for the 80 x 80 grid)."""
    cx, cy = np.meshgrid(g.centre_x_m, g.centre_y_m)
    out = np.zeros(cx.shape, dtype=bool)
    for x0, y0, x1, y1 in segments:
        dx, dy = cx - x0, cy - y0
        sx, sy = x1 - x0, y1 - y0
        len2 = sx * sx + sy * sy
        t = np.minimum(np.maximum((dx * sx + dy * sy) / (len2 if len2 > 0.0 else 1.0), 0.0), 1.0)
        ex, ey = dx - t * sx, dy - t * sy
        out |= ex * ex + ey * ey <= g.radius_m * g.radius_m
    return out & g.free


# ------------------------------------------------------------------ hand-computed grids


def test_grid_shape_and_cell_centres() -> None:
    g = grid()
    assert (g.nx, g.ny) == (4, 4)
    assert g.centre_x_m.tolist() == [0.25, 0.75, 1.25, 1.75]
    assert g.free.shape == g.covered.shape == (4, 4)
    assert g.free_count == 16 and g.covered_count == 0 and g.ratio == 0.0


def test_a_point_on_a_cell_centre_covers_a_plus() -> None:
    g = grid()
    mark(g, (0.75, 0.75, 0.75, 0.75))
    # Centres 0.5 away (on the radius) count; the diagonal ones (0.71 away) do not.
    assert cells(g) == {(1, 1), (0, 1), (2, 1), (1, 0), (1, 2)}
    assert g.covered_count == 5 and g.ratio == pytest.approx(5 / 16)


def test_a_point_on_a_grid_corner_covers_the_four_cells_around_it() -> None:
    g = grid()
    mark(g, (1.0, 1.0, 1.0, 1.0))
    assert cells(g) == {(1, 1), (2, 1), (1, 2), (2, 2)}


def test_a_segment_covers_its_row_only() -> None:
    g = grid(coverage=CoverageConfig(cell_m=0.5, radius_m=0.3))
    mark(g, (0.25, 0.25, 1.75, 0.25))
    assert cells(g) == {(0, 0), (1, 0), (2, 0), (3, 0)}


def test_a_diagonal_segment() -> None:
    g = grid(coverage=CoverageConfig(cell_m=0.5, radius_m=0.2))
    mark(g, (0.0, 0.0, 2.0, 2.0))
    assert cells(g) == {(0, 0), (1, 1), (2, 2), (3, 3)}  # off-diagonal centres are 0.35 away


def test_obstacle_cells_are_not_free_and_never_count() -> None:
    block = Polygon(((1.0, 1.0), (2.0, 1.0), (2.0, 2.0), (1.0, 2.0)))
    g = grid(obstacles=(block,))
    assert g.free_count == 12
    assert not g.free[2:, 2:].any() and g.free[:2, :].all()
    mark(g, (0.0, 0.0, 2.0, 2.0), (0.0, 2.0, 2.0, 0.0))
    assert g.covered_count == 12 and g.ratio == 1.0
    assert not (g.covered & ~g.free).any()


def test_a_grid_with_no_free_cell_has_a_ratio_of_0() -> None:
    g = grid(obstacles=(Circle(1.0, 1.0, 5.0),))  # every centre strictly inside
    assert g.free_count == 0 and g.covered_count == 0 and g.ratio == 0.0
    mark(g, (0.0, 0.0, 2.0, 2.0))
    assert g.covered_count == 0 and g.ratio == 0.0


def test_circle_obstacle_blocks_the_centres_strictly_inside() -> None:
    g = grid(obstacles=(Circle(1.0, 1.0, 0.36),))  # the four centres around (1, 1) are 0.354 away
    assert g.free_count == 12
    g = grid(obstacles=(Circle(0.25, 0.25, 0.5),))  # centres exactly 0.5 away stay free
    assert not g.free[0, 0] and g.free[0, 1] and g.free[1, 0]


def test_a_long_segment_across_the_whole_field() -> None:
    g = CoverageGrid(SIM2.field, SIM2.coverage, SIM2.obstacles)
    segment = (0.1, 0.2, 19.9, 19.7)
    mark(g, segment, (10.0, 10.0, 10.0, 10.0))
    assert np.array_equal(g.covered, brute_force_numpy(g, [segment, (10.0, 10.0, 10.0, 10.0)]))
    assert 0 < g.covered_count < g.free_count


def test_empty_call_and_copies() -> None:
    g = grid()
    empty = np.array([], dtype=np.float64)
    g.mark_segments(empty, empty, empty, empty)
    assert g.covered_count == 0
    mark(g, (0.75, 0.75, 0.75, 0.75))
    snapshot = g.covered
    snapshot[:] = False
    assert g.covered_count == 5
    with pytest.raises(ValueError):
        g.free[0, 0] = False


def test_grid_rule_for_fields_that_are_not_a_multiple_of_the_cell() -> None:
    assert cells_across(20.0, 0.25) == 80
    assert cells_across(2.1, 0.5) == 4  # the 0.1 m strip is not part of the grid
    assert cells_across(0.3 * 3, 0.3) == 3  # 0.8999999999999999 / 0.3 is just below 3
    g = grid(field=FieldConfig(width_m=2.1, height_m=1.0))
    assert (g.nx, g.ny) == (4, 2)
    with pytest.raises(ValueError, match="does not fit"):
        grid(field=FieldConfig(width_m=0.4, height_m=2.0))


def test_a_field_one_cell_wide_or_high_is_a_grid_and_its_last_open_cell_can_be_covered() -> None:
    """One whole cell along a side is a grid (only none is refused), and one open cell is covered like many."""
    for width, height in ((0.4, 2.0), (2.0, 0.4)):
        with pytest.raises(ValueError, match="does not fit"):
            grid(field=FieldConfig(width_m=width, height_m=height))
    for width, height, shape in ((1.0, 1.0, (1, 1)), (2.0, 0.5, (4, 1)), (0.5, 2.0, (1, 4))):
        g = grid(field=FieldConfig(width_m=width, height_m=height), coverage=CoverageConfig(cell_m=width / shape[0]))
        assert (g.nx, g.ny) == shape and g.free_count == shape[0] * shape[1]
    g = grid(field=FieldConfig(width_m=1.0, height_m=1.0), coverage=CoverageConfig(cell_m=1.0, radius_m=0.5))
    mark(g, (0.5, 0.5, 0.5, 0.5))  # the one cell's centre: the window holds one open cell
    assert cells(g) == {(0, 0)} and g.ratio == 1.0
    g = grid(coverage=CoverageConfig(cell_m=0.5, radius_m=0.3))
    mark(g, *((0.25, y, 1.75, y) for y in (0.25, 0.75, 1.25)), (0.25, 1.75, 1.25, 1.75))
    assert g.covered_count == 15  # all but (3, 3): 0.5 m beyond the last segment's end, 0.5 m above row 2's
    mark(g, (1.75, 1.75, 1.75, 1.75))
    assert g.covered_count == 16 and g.ratio == 1.0


def test_segments_far_outside_the_field_cover_nothing() -> None:
    g = grid()  # 2 m x 2 m
    mark(g, (100.0, 100.0, 100.0, 103.0), (-50.0, 1.0, -50.0, 1.0), (1.0, 40.0, 4.0, 44.0), (30.0, -30.0, 31.0, -30.0))
    assert g.covered_count == 0
    mark(g, (-100.0, 1.0, 100.0, 1.0))  # across it: each row within 0.5 m of y = 1
    assert cells(g) == {(i, j) for i in range(4) for j in (1, 2)}


def test_a_band_half_a_cell_wide_still_holds_the_cell_at_the_radius() -> None:
    """Found by a search against the brute force: 0.35 m cells, r = sqrt(0.35^2 / 8), so r sqrt(2) = 0.175 m.

    The band either side of this -45 degree segment is half a cell; the cell centred at (2.975, 1.225)
    is r from the line (covered, up to rounding) and in the band only by its cell to spare for
    rounding. Twenty robots on the line make a call of band windows.
    """
    radius = math.sqrt(0.35 * 0.35 / 8)
    g = grid(field=FieldConfig(width_m=8.0, height_m=8.0), coverage=CoverageConfig(cell_m=0.35, radius_m=radius))
    segment = (-0.17499999999999982, 12 * 0.35, 12 * 0.35 - 0.175, 0.0)
    mark(g, *[segment] * 20)
    expected = brute_force_numpy(g, [segment])
    assert expected[3, 8]  # row 3, column 8
    assert np.array_equal(g.covered, expected)


def test_a_band_window_holds_the_cells_at_its_lower_edge() -> None:
    """A 45 degree segment through cell corners, r = sqrt(0.125) = 0.5 sqrt(0.5) on 0.5 m cells.

    The cells beside the diagonal are r from it (up to rounding, covered: 40 cells, not the 12
    on it), the ones below it on the lower edge of each column's band, r sqrt(2) = 0.5 m below
    the line. Twenty robots on the line make a call of over 4096 window cells: band windows.
    """
    g = grid(
        field=FieldConfig(width_m=8.0, height_m=8.0), coverage=CoverageConfig(cell_m=0.5, radius_m=math.sqrt(0.125))
    )
    segment = (1.0, 1.0, 7.0, 7.0)
    mark(g, *[segment] * 20)
    expected = brute_force_numpy(g, [segment])
    assert int(expected.sum()) == 40 and expected[2, 3] and expected[3, 2]
    assert np.array_equal(g.covered, expected)


def test_a_radius_large_against_the_field() -> None:
    """Radii of 5 and 10 m on a 20 m field of 0.25 m cells: band windows as wide as the grid.

    A 45 degree segment's band is r sqrt(2) = 7.07 m either side of its line (cells 5 m
    from it are that far across); a horizontal one with r = 10 m covers every row from
    y = 0.125 to 19.875 at the columns of its extent, a window of the whole grid's height; one
    8 m above the field, the top eight rows; one 15 m past the east wall, none.
    """
    field = FieldConfig(width_m=20.0, height_m=20.0)
    cases = (
        (5.0, (5.0, 5.0, 15.0, 15.0)),
        (10.0, (5.0, 28.0, 15.0, 28.0)),
        (10.0, (35.0, 10.0, 45.0, 10.0)),
        (10.0, (5.0, 10.0, 15.0, 10.0)),
    )
    for radius, segment in cases:
        g = grid(field=field, coverage=CoverageConfig(cell_m=0.25, radius_m=radius))
        mark(g, segment)
        assert np.array_equal(g.covered, brute_force_numpy(g, [segment]))
    assert g.covered[:, 20:60].all() and g.covered[79, 40]


def test_a_window_that_needs_its_spare_cell_for_rounding_still_holds_the_cell_at_the_radius() -> None:
    """Found by a search against the brute force: 0.3 m cells, r = 0.3 m, a 4.2 m segment ending at (5.25, 2.55).

    The cell centred at (5.55, 2.55) is 0.3 m from the end (up to rounding, on the radius), the last cell of
    the segment's box window only by the window's cell to spare for rounding in where it starts.
    """
    g = grid(field=FieldConfig(width_m=8.0, height_m=8.0), coverage=CoverageConfig(cell_m=0.3, radius_m=0.3))
    segment = (5.25 - 14 * 0.3, 2.55, 5.25, 2.55)
    mark(g, segment)
    expected = brute_force_numpy(g, [segment])
    assert expected[8, 18]  # row 8, column 18: centre (5.55, 2.55)
    assert np.array_equal(g.covered, expected)


def test_a_point_on_a_cell_edge_covers_the_cells_either_side_at_the_radius() -> None:
    """Found by a search against the brute force: 0.35 m cells, r = 0.175 m, a point on the edge between two.

    The point (14 x 0.35, 10.5 x 0.35) is r from the centres of cells (13, 10) and (14, 10), up to
    rounding (both covered). Its window is (0 + 2 r) / cell = 1 cell across, plus the cells to spare.
    """
    g = grid(field=FieldConfig(width_m=6.0, height_m=6.0), coverage=CoverageConfig(cell_m=0.35, radius_m=0.175))
    point = (14 * 0.35, 10.5 * 0.35, 14 * 0.35, 10.5 * 0.35)
    mark(g, point)
    expected = brute_force_numpy(g, [point])
    assert expected[10, 13] and expected[10, 14]
    assert np.array_equal(g.covered, expected)


def test_a_band_window_that_needs_its_spare_cell_for_rounding_still_holds_the_cell_at_the_radius() -> None:
    """Found by a search against the brute force: 0.3 m cells, r = 0.3 / sqrt(2), a 45 degree segment.

    Seven robots on one line make a call of over 4096 window cells, so each window is the band along the
    segment, r sqrt(2) (here one cell) either side of its line. The cell centred at (3.45, 7.35) is r from
    the line, on the band's edge: in the band only by its cell to spare for rounding.
    """
    g = grid(
        field=FieldConfig(width_m=8.0, height_m=8.0), coverage=CoverageConfig(cell_m=0.3, radius_m=0.3 / math.sqrt(2.0))
    )
    segment = (-0.75, 11.5 * 0.3, 5.55, 9.75)
    mark(g, *[segment] * 7)
    expected = brute_force_numpy(g, [segment])
    assert expected[24, 11]  # row 24, column 11: centre (3.45, 7.35)
    assert np.array_equal(g.covered, expected)


def test_sim2_grid() -> None:
    g = CoverageGrid(SIM2.field, SIM2.coverage, SIM2.obstacles)
    assert (g.nx, g.ny) == (80, 80)
    assert 0 < g.free_count < 80 * 80


# ------------------------------------------------------------------ properties

_SMALL_FIELDS = st.tuples(st.sampled_from([1.0, 2.0, 3.0]), st.sampled_from([1.0, 2.0, 2.5]))
_SMALL_COVERAGE = st.builds(
    CoverageConfig,
    cell_m=st.sampled_from([0.25, 0.5]),
    radius_m=st.one_of(st.sampled_from([0.25, 0.5, 0.75]), st.floats(0.05, 1.5)),
)
_SMALL_OBSTACLES = st.lists(
    st.one_of(
        st.builds(Circle, st.floats(0.0, 3.0), st.floats(0.0, 2.5), st.floats(0.1, 0.8)),
        st.builds(
            lambda x, y, w, h: Polygon(((x, y), (x + w, y), (x + w, y + h), (x, y + h))),
            st.floats(0.0, 2.5),
            st.floats(0.0, 2.0),
            st.floats(0.2, 1.0),
            st.floats(0.2, 1.0),
        ),
    ),
    max_size=3,
).map(tuple)


def _coords(limit: float) -> st.SearchStrategy[float]:
    return st.one_of(
        st.floats(-0.5, limit + 0.5),
        st.integers(0, int(limit * 8)).map(lambda k: k / 8),
    )


@st.composite
def _segments(draw: st.DrawFn, width: float, height: float, max_size: int) -> list[tuple[float, float, float, float]]:
    out = []
    for _ in range(draw(st.integers(1, max_size))):
        x0, y0 = draw(_coords(width)), draw(_coords(height))
        kind = draw(st.sampled_from(["free", "point", "horizontal", "vertical"]))
        if kind == "point":
            x1, y1 = x0, y0
        elif kind == "horizontal":
            x1, y1 = draw(_coords(width)), y0
        elif kind == "vertical":
            x1, y1 = x0, draw(_coords(height))
        else:
            x1, y1 = draw(_coords(width)), draw(_coords(height))
        out.append((x0, y0, x1, y1))
    return out


@settings(max_examples=150, deadline=None)
@given(_SMALL_FIELDS, _SMALL_COVERAGE, _SMALL_OBSTACLES, st.data())
def test_equals_a_plain_python_brute_force_on_small_grids(
    size: tuple[float, float],
    coverage: CoverageConfig,
    obstacles: tuple[Obstacle, ...],
    data: st.DataObject,
) -> None:
    field = FieldConfig(width_m=size[0], height_m=size[1])
    segments = data.draw(_segments(*size, max_size=6))
    g = CoverageGrid(field, coverage, obstacles)
    mark(g, *segments)
    expected = brute_force_loop(field, coverage, obstacles, segments)
    assert np.array_equal(g.covered, expected)
    assert g.covered_count == int(expected.sum())


@st.composite
def _sim2_segments(draw: st.DrawFn) -> list[tuple[float, float, float, float]]:
    out = []
    for _ in range(draw(st.integers(1, 12))):
        x0, y0 = draw(_coords(20.0)), draw(_coords(20.0))
        length = draw(st.one_of(st.floats(0.0, 3.0), st.floats(0.0, 22.0), st.sampled_from([0.0, 0.25, 15.0])))
        heading = draw(st.one_of(st.floats(-math.pi, math.pi), st.sampled_from([0.0, math.pi / 2, math.pi / 4])))
        out.append((x0, y0, x0 + length * math.cos(heading), y0 + length * math.sin(heading)))
    return out


@settings(max_examples=150, deadline=None)
@given(_sim2_segments())
def test_equals_a_brute_force_on_the_sim2_grid_including_long_segments(
    segments: list[tuple[float, float, float, float]],
) -> None:
    g = CoverageGrid(SIM2.field, SIM2.coverage, SIM2.obstacles)
    mark(g, *segments)
    assert np.array_equal(g.covered, brute_force_numpy(g, segments))


@settings(max_examples=150, deadline=None)
@given(
    st.sampled_from([(0.25, 1.7), (0.25, 2.3), (0.1, 0.35), (0.5, 0.2), (0.3, 0.9)]),
    st.sampled_from([(8.0, 6.0), (6.0, 8.0)]),
    st.data(),
)
def test_equals_a_brute_force_for_other_cells_and_radii(
    cell_radius: tuple[float, float], size: tuple[float, float], data: st.DataObject
) -> None:
    """Radii large against the cell, where the band across the major axis matters."""
    field = FieldConfig(width_m=size[0], height_m=size[1])
    g = CoverageGrid(field, CoverageConfig(cell_m=cell_radius[0], radius_m=cell_radius[1]), ())
    segments = data.draw(_segments(*size, max_size=6))
    mark(g, *segments)
    assert np.array_equal(g.covered, brute_force_numpy(g, segments))


@settings(max_examples=60, deadline=None)
@given(st.lists(_sim2_segments(), min_size=1, max_size=8))
def test_coverage_never_decreases_and_never_exceeds_one(
    calls: list[list[tuple[float, float, float, float]]],
) -> None:
    g = CoverageGrid(SIM2.field, SIM2.coverage, SIM2.obstacles)
    before = g.covered
    ratio = g.ratio
    for segments in calls:
        mark(g, *segments)
        now = g.covered
        assert (now | before).tolist() == now.tolist()  # nothing uncovered
        assert not (now & ~g.free).any()
        assert ratio <= g.ratio <= 1.0
        assert g.covered_count == int(now.sum()) <= g.free_count
        before, ratio = now, g.ratio


@settings(max_examples=80, deadline=None)
@given(st.lists(_sim2_segments(), min_size=1, max_size=6))
def test_marking_call_by_call_equals_one_call_and_clear_starts_over(
    calls: list[list[tuple[float, float, float, float]]],
) -> None:
    """Later calls test only the cells still open: the grid and the count stay those of one call."""
    every = [seg for segments in calls for seg in segments]
    g = CoverageGrid(SIM2.field, SIM2.coverage, SIM2.obstacles)
    for segments in calls:
        mark(g, *segments)
        mark(g, *segments[:1])  # the same segment again changes nothing
    expected = brute_force_numpy(g, every)
    assert np.array_equal(g.covered, expected)
    assert g.covered_count == int(expected.sum())
    assert g.ratio == int(expected.sum()) / g.free_count
    g.clear()
    assert g.covered_count == 0 and not g.covered.any()
    mark(g, *every)
    assert np.array_equal(g.covered, expected)
    assert g.covered_count == int(expected.sum())


@pytest.mark.parametrize("box_cells_max", [0, 10**9], ids=["band windows", "box windows"])
@settings(max_examples=100, deadline=None)
@given(segments=_sim2_segments(), other=st.data())
def test_either_window_shape_covers_the_same_cells(
    box_cells_max: int, segments: list[tuple[float, float, float, float]], other: st.DataObject
) -> None:
    """A call's windows are bounding boxes or bands along the major axis, by size: both hold every cell."""
    g = CoverageGrid(SIM2.field, SIM2.coverage, SIM2.obstacles)
    g._box_cells_max = box_cells_max
    mark(g, *segments)
    assert np.array_equal(g.covered, brute_force_numpy(g, segments))
    field = FieldConfig(width_m=8.0, height_m=6.0)
    cell, radius = other.draw(st.sampled_from([(0.25, 1.7), (0.1, 0.35), (0.5, 0.2), (0.3, 0.9)]))
    small = CoverageGrid(field, CoverageConfig(cell_m=cell, radius_m=radius), ())
    small._box_cells_max = box_cells_max
    more = other.draw(_segments(8.0, 6.0, max_size=6))
    mark(small, *more)
    assert np.array_equal(small.covered, brute_force_numpy(small, more))
