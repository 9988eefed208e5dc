"""The coverage grid (SPEC section 1): which free cells a robot's path has passed near.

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

`mark_segments` looks only at cells near each segment. Along the segment's
major axis (x if it runs at least as much along x as along y, else y) it takes
the cells whose centres lie within the radius of the segment's extent; in each
such column (or row) it takes the cells within r * sqrt(2), across, of the
segment's line at that column's centre (clamped to the segment's extent), which
holds every cell within r of the segment. The windows of one call are padded to
a common size and tested at once, each candidate with the exact test, so a
window only has to hold every cell that can be covered; the work grows with a
segment's length, not its bounding box.

Pure core: numpy, the standard library and `pvfh_swarm.config`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pvfh_swarm.config.scenario import CoverageConfig, FieldConfig, Obstacle, point_in_obstacle

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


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


class CoverageGrid:
    """Free and covered cells of the field, marked from path segments.

    Args:
        field: The field (its width and height).
        coverage: Cell side and coverage radius.
        obstacles: Obstacles whose cells are not free.

    Raises:
        ValueError: the field holds no whole cell along one of its sides.
    """

    def __init__(self, field: FieldConfig, coverage: CoverageConfig, obstacles: tuple[Obstacle, ...]) -> None:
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
        self._side = 2 * n_max + 2
        self._centre_m: FloatArray = (np.arange(self._side, dtype=np.float64) + 0.5) * self.cell_m
        self.centre_x_m: FloatArray = self._centre_m[: self.nx].copy()
        """(nx,) x of each column's cell centres."""
        self.centre_y_m: FloatArray = self._centre_m[: self.ny].copy()
        """(ny,) y of each row's cell centres."""
        gx, gy = np.meshgrid(self.centre_x_m, self.centre_y_m)
        blocked = np.zeros((self.ny, self.nx), dtype=np.bool_)
        for ob in obstacles:
            blocked |= point_in_obstacle(gx, gy, ob)
        free = np.zeros((self._side, self._side), dtype=np.bool_)
        free[: self.ny, : self.nx] = ~blocked
        self._free_flat = free.ravel()
        self._free = free[: self.ny, : self.nx]
        self._free.flags.writeable = False
        self._free_count = int(np.count_nonzero(free))
        self._covered_all = np.zeros((self._side, self._side), dtype=np.bool_)
        self._covered_flat = self._covered_all.ravel()
        self._r2 = self.radius_m * self.radius_m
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

    @property
    def free(self) -> BoolArray:
        """(ny, nx) read-only view: True where the cell's centre is in free space."""
        return self._free

    @property
    def covered(self) -> BoolArray:
        """(ny, nx) copy: True where a free cell has been covered (never a blocked cell)."""
        return self._covered_all[: self.ny, : self.nx].copy()

    @property
    def free_count(self) -> int:
        """Number of free cells."""
        return self._free_count

    @property
    def covered_count(self) -> int:
        """Number of covered (free) cells."""
        return int(np.count_nonzero(self._covered_flat))

    @property
    def ratio(self) -> float:
        """Covered free cells / free cells (0 when no cell is free)."""
        if self._free_count == 0:
            return 0.0
        return self.covered_count / self._free_count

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
        x0 = np.asarray(x0_m, dtype=np.float64)
        y0 = np.asarray(y0_m, dtype=np.float64)
        if x0.shape[0] == 0:
            return
        sx = np.asarray(x1_m, dtype=np.float64) - x0
        sy = np.asarray(y1_m, dtype=np.float64) - y0
        # Work in (major a, minor b) axes per segment; the distance below is
        # symmetric in x and y, so swapping them changes no bit of it.
        swap = np.abs(sy) > np.abs(sx)
        a0 = np.where(swap, y0, x0)[:, None]
        b0 = np.where(swap, x0, y0)[:, None]
        sa = np.where(swap, sy, sx)[:, None]
        sb = np.where(swap, sx, sy)[:, None]
        side = self._side
        stride_a = np.where(swap, side, 1)[:, None]
        len2 = sa * sa + sb * sb
        inv_cell = 1.0 / self.cell_m
        top = float(self._n_max - 1)

        # Major window: cells whose centres are within r of [lo_a, hi_a].
        a1 = a0 + sa
        lo_a = np.minimum(a0, a1)
        hi_a = np.maximum(a0, a1)
        first_a = np.minimum(np.maximum(np.floor(lo_a * inv_cell - self._major_offset), 0.0), top)
        span = float(np.abs(sa).max()) + 2.0 * self.radius_m
        width_a = min(math.ceil(span * inv_cell) + 2, self._n_max + 2)  # as for the minor width
        ia = first_a.astype(np.intp) + self._major_range[:width_a]
        ca = self._centre_m[ia]
        # Minor window: around the segment's line at the clamped column centre.
        slope = sb / np.where(sa != 0.0, sa, 1.0)
        line_b = b0 + (np.minimum(np.maximum(ca, lo_a), hi_a) - a0) * slope
        first_b = np.minimum(np.maximum(np.floor(line_b * inv_cell - self._minor_offset), 0.0), top)
        first_ib = first_b.astype(np.intp)
        ib = first_ib[:, :, None] + self._minor_range

        # Exact distance, operation for operation as in the module docstring.
        da = (ca - a0)[:, :, None]
        db = self._centre_m[ib] - b0[:, :, None]
        dot = (da * sa[:, :, None]) + db * sb[:, :, None]
        t = np.minimum(np.maximum(dot / np.where(len2 > 0.0, len2, 1.0)[:, :, None], 0.0), 1.0)
        ea = da - t * sa[:, :, None]
        eb = db - t * sb[:, :, None]
        near = ea * ea + eb * eb <= self._r2
        stride_b = side + 1 - stride_a
        flat = (ia * stride_a + first_ib * stride_b)[:, :, None] + self._minor_range * stride_b[:, :, None]
        cells = flat[near]
        self._covered_flat[cells[self._free_flat[cells]]] = True
