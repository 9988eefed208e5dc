"""A robot's own map of the contact points it has sensed (no world access)."""

from __future__ import annotations

import math

MIN_GRID_RADIUS_M = 1e-6
"""The least `known_radius_m` whose map keeps its cell index (a smaller one is searched whole)."""


class ContactMap:
    """Contact points, each with a certainty count; points closer than
    `known_radius_m` to a recorded one are the same point (known).

    `record` looks only at the points in the 3x3 cells of side 2 *
    `known_radius_m` around the contact (a point within the radius is never
    farther than one cell away, rounding included), so a contact costs the
    same however many points the map holds; it answers what a search of
    every point would (the nearest, the lowest index of equals).
    """

    __slots__ = ("_cell_m", "_cells", "_radius_m", "counts", "xs", "ys")

    def __init__(self, known_radius_m: float) -> None:
        self._radius_m = known_radius_m
        self.xs: list[float] = []
        self.ys: list[float] = []
        self.counts: list[int] = []
        self._cell_m = 2.0 * known_radius_m if known_radius_m >= MIN_GRID_RADIUS_M else 0.0
        self._cells: dict[tuple[int, int], list[int]] = {}
        """Cell -> the indices of the points in it, in the order recorded."""

    @property
    def known_radius_m(self) -> float:
        """The radius within which a contact is a recorded point (fixed: the cells are sized by it)."""
        return self._radius_m

    def __len__(self) -> int:
        return len(self.xs)

    def nearest(self, x_m: float, y_m: float) -> tuple[int, float]:
        """Index of and distance to the nearest recorded point ((-1, inf) if none)."""
        best, best_d = -1, math.inf
        for i, (px, py) in enumerate(zip(self.xs, self.ys, strict=True)):
            d = math.hypot(px - x_m, py - y_m)
            if d < best_d:
                best, best_d = i, d
        return best, best_d

    def _cell(self, x_m: float, y_m: float) -> tuple[int, int] | None:
        """The cell of a point (None: no index, or a coordinate, or its cell number, that is not finite)."""
        size = self._cell_m
        if not size:
            return None
        qx, qy = x_m / size, y_m / size  # inf for a coordinate near the float's limit and a small radius
        if not (math.isfinite(qx) and math.isfinite(qy)):
            return None
        return math.floor(qx), math.floor(qy)

    def _nearby(self, x_m: float, y_m: float, cell: tuple[int, int] | None) -> tuple[int, float]:
        """`nearest` whenever it is within the known radius, from the cells around the point's `cell` alone."""
        if cell is None:
            return self.nearest(x_m, y_m)
        cx, cy = cell
        xs, ys, cells = self.xs, self.ys, self._cells
        best, best_d = -1, math.inf
        for gx in (cx - 1, cx, cx + 1):
            for gy in (cy - 1, cy, cy + 1):
                for i in cells.get((gx, gy), ()):
                    d = math.hypot(xs[i] - x_m, ys[i] - y_m)
                    if d < best_d or (d == best_d and i < best):
                        best, best_d = i, d
        return best, best_d

    def record(self, x_m: float, y_m: float) -> bool:
        """Record a contact point; True if it was new (unknown), False if known."""
        cell = self._cell(x_m, y_m)
        i, d = self._nearby(x_m, y_m, cell)
        if i >= 0 and d <= self._radius_m:
            self.counts[i] += 1
            return False
        if cell is not None:
            self._cells.setdefault(cell, []).append(len(self.xs))
        self.xs.append(x_m)
        self.ys.append(y_m)
        self.counts.append(1)
        return True
