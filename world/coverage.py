"""The coverage grid (docs/MODEL.md): which free cells a robot's path has passed near.

The field is cut into square cells of side `coverage.cell_m`, cell (i, j)
(column i, row j) centred at ((i + 0.5) * cell, (j + 0.5) * cell). A cell is
free when its centre is not inside any obstacle, as
`pvfh_swarm.config.scenario.point_in_obstacle` decides (on the whole grid at once). A free cell becomes covered once
some marked segment s0 -> s1 passes within `coverage.radius_m` of its centre c:
with d = c - s0, s = s1 - s0, t = clamp((d . s) / (s . s), 0, 1) (t = 0 for a
point), e = d - t s, the cell is covered iff e . e <= radius^2. That is the
exact arithmetic, in this order, so a brute-force loop written the same way
agrees with the grid bit for bit.

Grid rule: nx = the number of whole cells that fit across the width (a strip
narrower than a cell along the right edge is not part of the grid), ny likewise
for the height. A width that is a multiple of the cell up to 1e-9 relative
rounding counts as exact.

`mark_segments` looks only at cells near each segment, and among those only at
the cells still open (free and not yet covered: no other cell can change). A
segment's window is one of two shapes, chosen per call by size. Its bounding
box grown by the radius: few numpy calls, used while a call's windows hold at
most 4096 cells (walk steps of up to some fifteen robots). Otherwise a band
along the segment's major axis (x if it runs at least as much along x as along
y, else y): the cells whose centres lie within the radius of the segment's
extent along that axis and, in each such column (or row), the cells within
r * sqrt(2), across, of the segment's line at that column's centre (clamped to
the segment's extent); its work grows with a segment's length, not its
bounding box. Either holds every cell within r of the segment, with a cell to
spare for rounding in where it starts. The windows of one call are padded to a
common size, their open cells gathered and each tested with the exact test (in
the x-y frame whatever the window), so a window only has to hold every cell
that can be covered.

Pure core: numpy, the standard library and `pvfh_swarm.config`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from pvfh_swarm.config.scenario import CoverageConfig, FieldConfig, Obstacle, point_in_obstacle
from pvfh_swarm.world import kernel

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]


def cells_across(length_m: float, cell_m: float) -> int:
    """Number of whole cells along one side of the field (the grid rule).

    Args:
        length_m: The field's width or height.
        cell_m: The cell's side.

    Returns:
        floor(length / cell), a ratio within 1e-9 (relative) below an integer
        counting as that integer.
    """
    return math.floor(length_m / cell_m * (1.0 + 1e-9))


def _free_cells(centre_x_m: FloatArray, centre_y_m: FloatArray, obstacles: tuple[Obstacle, ...]) -> BoolArray:
    """(ny, nx): True where a cell's centre is in no obstacle."""
    gx, gy = np.meshgrid(centre_x_m, centre_y_m)
    blocked = np.zeros(gx.shape, dtype=np.bool_)
    for ob in obstacles:
        blocked |= point_in_obstacle(gx, gy, ob)
    return ~blocked


class CoverageGrid:
    """Free and covered cells of the field, marked from path segments.

    Args:
        field: The field (its width and height).
        coverage: Cell side and coverage radius.
        obstacles: Obstacles whose cells are not free.
        compiled: Mark segments in the compiled loops (`pvfh_swarm.world.kernel`: the same
            exact test on the same doubles); default: where they were built.

    Raises:
        ValueError: the field holds no whole cell along one of its sides.
    """

    def __init__(
        self,
        field: FieldConfig,
        coverage: CoverageConfig,
        obstacles: tuple[Obstacle, ...],
        compiled: bool | None = None,
    ) -> None:
        self._kernel = kernel.choose(compiled)
        self.cell_m = float(coverage.cell_m)
        self.radius_m = float(coverage.radius_m)
        self.nx = cells_across(field.width_m, self.cell_m)
        self.ny = cells_across(field.height_m, self.cell_m)
        if self.nx < 1 or self.ny < 1:
            raise ValueError(
                f"coverage cell {self.cell_m} m does not fit in the field {field.width_m} m x {field.height_m} m"
            )
        # Windows start inside the grid but may run past its far edges, so the
        # cells live in a square array with a blocked margin at least as wide
        # as the widest window (which never needs more than n_max + 2 cells).
        n_max = max(self.nx, self.ny)
        self._n_max = n_max
        side = 2 * n_max + 2
        self._side = side
        self._centre_m: FloatArray = (np.arange(side, dtype=np.float64) + 0.5) * self.cell_m
        self.centre_x_m: FloatArray = self._centre_m[: self.nx].copy()
        """(nx,) x of each column's cell centres."""
        self.centre_y_m: FloatArray = self._centre_m[: self.ny].copy()
        """(ny,) y of each row's cell centres."""
        self._flat_centre: FloatArray | None = None
        """`_flat_centre_m`, once the numpy code has asked for it (the compiled loops never do)."""
        free = np.zeros((side, side), dtype=np.bool_)
        free[: self.ny, : self.nx] = _free_cells(self.centre_x_m, self.centre_y_m, obstacles)
        self._free_all = free
        self._free = free[: self.ny, : self.nx]
        self._free.flags.writeable = False
        self._free_count = int(np.count_nonzero(free))
        # Free cells not yet covered; covered = free and not open.
        self._open = free.copy()
        self._open_flat = self._open.ravel()
        self._open_count = self._free_count
        self._counted = True
        self._r2 = self.radius_m * self.radius_m
        self._windows(n_max)

    def _windows(self, n_max: int) -> None:
        """The numpy code's window shapes (`mark_segments`), for a grid of at most `n_max` cells a side."""
        # Half-width, across the major axis, of the band that holds every cell
        # within r of a segment whose slope against that axis is at most 1.
        band_m = self.radius_m * math.sqrt(2.0)
        # ceil(2 band / cell) + 1 cells hold every centre in a band of that
        # width; one more absorbs rounding in where the window starts.
        self._minor_width = min(math.ceil(2.0 * band_m / self.cell_m) + 2, n_max + 2)
        self._minor_offset = band_m / self.cell_m + 0.5
        self._major_offset = self.radius_m / self.cell_m + 0.5
        self._minor_range = np.arange(self._minor_width)
        self._major_range = np.arange(n_max + 2)
        # Offset of cell (row j, column i) of a box window from its corner,
        # by window width.
        self._box_offsets: dict[int, IntArray] = {}
        # Up to this many window cells in a call, a segment's window is its
        # bounding box (a few numpy calls); beyond, the band along its major
        # axis (more calls, fewer cells: long segments, many robots). A box
        # holds about twice the cells of a band, which costs more than the
        # calls it saves once a call's windows are large and mostly open.
        self._box_cells_max = 4096

    @property
    def free(self) -> BoolArray:
        """(ny, nx) read-only view: True where the cell's centre is in free space."""
        return self._free

    @property
    def covered(self) -> BoolArray:
        """(ny, nx) copy: True where a free cell has been covered (never a blocked cell)."""
        return self._free & ~self._open[: self.ny, : self.nx]

    @property
    def free_count(self) -> int:
        """Number of free cells."""
        return self._free_count

    @property
    def covered_count(self) -> int:
        """Number of covered (free) cells."""
        if not self._counted:
            self._open_count = int(np.count_nonzero(self._open_flat[: self.ny * self._side]))  # the grid's rows
            self._counted = True
        return self._free_count - self._open_count

    @property
    def ratio(self) -> float:
        """Covered free cells / free cells (0 when no cell is free)."""
        if self._free_count == 0:
            return 0.0
        return self.covered_count / self._free_count

    def clear(self) -> None:
        """Uncover every cell (the grid as built)."""
        np.copyto(self._open, self._free_all)
        self._open_count = self._free_count
        self._counted = True

    def mark_segments(self, x0_m: FloatArray, y0_m: FloatArray, x1_m: FloatArray, y1_m: FloatArray) -> None:
        """Cover every free cell whose centre is within the radius of any segment.

        Segments may run anywhere (also outside the field, where they cover
        nothing) and be of any length; the work grows with their length.

        Args:
            x0_m: Segment start x, shape (N,).
            y0_m: Segment start y, shape (N,).
            x1_m: Segment end x, shape (N,); equal to the start for a point.
            y1_m: Segment end y, shape (N,).
        """
        n = np.shape(x0_m)[0]
        if n == 0:
            return
        if (loops := self._kernel) is not None:
            self._cover_compiled(loops, x0_m, y0_m, x1_m, y1_m)
            return
        # One row each: start x, start y, then end x, end y (replaced by the
        # step sx, sy), then len2 for the exact test.
        rows = np.empty((5, n))
        np.concatenate((x0_m, y0_m, x1_m, y1_m), out=rows[:4].reshape(-1))
        start, end = rows[0:2], rows[2:4]
        low = np.minimum(start, end)
        step = np.subtract(end, start, out=end)
        size = np.abs(step)
        # Cells across each axis that hold every centre within r of the
        # segments' extents: ceil(extent / cell) + 1, plus one for rounding
        # in where a window starts (as for the minor width).
        inv_cell = 1.0 / self.cell_m
        wx, wy = (
            min(math.ceil((extent + 2.0 * self.radius_m) * inv_cell) + 2, self._n_max + 2)
            for extent in np.maximum.reduce(size, axis=1).tolist()
        )
        if n * wx * wy <= self._box_cells_max:
            window = self._box_window(low, inv_cell, wx, wy)
        else:
            window = self._band_window(start, step, size, inv_cell, max(wx, wy))

        def per_segment() -> FloatArray:
            len2 = step * step
            np.add(len2[0], len2[1], out=rows[4])
            np.putmask(rows[4], rows[4] == 0.0, 1.0)  # a point: t = 0 / 1
            return rows

        self._cover(window, per_segment)

    def _cover_compiled(
        self, loops: kernel.Loops, x0_m: FloatArray, y0_m: FloatArray, x1_m: FloatArray, y1_m: FloatArray
    ) -> None:
        """`mark_segments` in the compiled loops: each segment's box, the same exact test, in one call."""
        ends = (np.ascontiguousarray(v, dtype=np.float64) for v in (x0_m, y0_m, x1_m, y1_m))
        cleared = loops.cover(
            self._open_flat, self._side, self.nx, self.ny, self._centre_m, *ends, self.cell_m, self.radius_m, self._r2
        )
        self._open_count -= cleared  # counted exactly: a cell is cleared once (stale until recounted if not _counted)

    def _box_window(self, low: FloatArray, inv_cell: float, wx: int, wy: int) -> IntArray:
        """Flat indices of the cells within r of each segment's bounding box: (n, wy, wx).

        Args:
            low: (2, n) the lower left corner of each segment's bounding box.
        """
        # (Clamping before the cast to int floors as floor-then-clamp would.)
        first = low * inv_cell
        first -= self._major_offset
        np.maximum(first, 0.0, out=first)
        np.minimum(first, float(self._n_max - 1), out=first)
        ix, iy = first.astype(np.intp)
        corner = iy * self._side
        corner += ix
        offsets = self._box_offsets.get(wx)
        if offsets is None:
            # Contiguous, so the sum below runs as one loop per segment.
            offsets = self._box_offsets[wx] = (self._major_range[:, None] * self._side + self._major_range[:wx]).copy()
        window: IntArray = corner[:, None, None] + offsets[:wy]
        return window

    def _band_window(
        self, start: FloatArray, step: FloatArray, size: FloatArray, inv_cell: float, width_a: int
    ) -> IntArray:
        """Flat indices of the cells in each segment's band along its major axis: (n, minor width, width_a)."""
        # The window runs along each segment's major axis a (x if it runs at
        # least as much along x as along y, else y); b is the minor axis.
        swap = size[1] > size[0]
        a0, b0 = np.where(swap, start[::-1], start)
        sa, sb = np.where(swap, step[::-1], step)
        top = float(self._n_max - 1)

        # Major window: cells whose centres are within r of [lo_a, hi_a].
        # (Clamping before the cast to int floors as floor-then-clamp would.)
        a1 = a0 + sa
        lo_a = np.minimum(a0, a1)[:, None]
        hi_a = np.maximum(a0, a1)[:, None]
        first_a = np.maximum(lo_a * inv_cell - self._major_offset, 0.0)
        ia = np.minimum(first_a, top, out=first_a).astype(np.intp) + self._major_range[:width_a]
        ca = self._centre_m.take(ia)
        # Minor window: around the segment's line at the clamped column centre.
        slope = (sb / np.where(sa != 0.0, sa, 1.0))[:, None]
        line_b = b0[:, None] + (np.minimum(np.maximum(ca, lo_a), hi_a) - a0[:, None]) * slope
        first_b = np.maximum(line_b * inv_cell - self._minor_offset, 0.0, out=line_b)
        first_ib = np.minimum(first_b, top, out=first_b).astype(np.intp)
        # Flat index (row * side + column) of every window cell.
        stride_a = np.where(swap, self._side, 1)[:, None]
        stride_b = self._side + 1 - stride_a
        corner = ia * stride_a
        corner += first_ib * stride_b
        # (n, minor width, width_a): the long axis last, for numpy's inner loop.
        window: IntArray = corner[:, None, :] + (stride_b * self._minor_range)[:, :, None]
        return window

    @property
    def _flat_centre_m(self) -> FloatArray:
        """(2, side * side) the centre of every cell of the square array by flat index (row * side + column),
        so the exact test gathers its centres in the x-y frame whichever axis a segment's window runs along."""
        if self._flat_centre is None:
            flat = np.arange(self._side * self._side)
            self._flat_centre = np.stack([self._centre_m[flat % self._side], self._centre_m[flat // self._side]])
        return self._flat_centre

    def _cover(self, window: IntArray, per_segment: Callable[[], FloatArray]) -> None:
        """Run the exact test on the open cells of each segment's window and cover those within r.

        Args:
            window: (n, ...) flat indices of every segment's window cells.
            per_segment: Gives the (5, n) start x, start y, sx, sy and
                len2 (1 for a point) of the segments, if any cell is open.
        """
        # Only cells still open (free, not yet covered) can change: test those.
        candidate = self._open_flat.take(window.reshape(-1)).nonzero()[0]
        if candidate.shape[0] == 0:
            return
        cells = window.take(candidate)
        seg = candidate // window[0].size
        # Exact distance in the x-y frame, operation for operation as in the
        # module docstring (the a-b frame would change no bit: each sum is of
        # the same two terms), one column per candidate cell.
        per_seg = per_segment().take(seg, axis=1)
        d = self._flat_centre_m.take(cells, axis=1)
        d -= per_seg[0:2]
        s_seg = per_seg[2:4]
        ds = d * s_seg
        t = ds[0] + ds[1]
        t /= per_seg[4]
        np.maximum(t, 0.0, out=t)
        np.minimum(t, 1.0, out=t)
        d -= t * s_seg
        d *= d
        near = cells[d[0] + d[1] <= self._r2]
        if near.shape[0] == 0:
            return
        self._open_flat[near] = False
        self._counted = False  # counted when read: windows overlap, a cell may be here twice
