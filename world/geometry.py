"""Straight-line motion against the field's walls and obstacles (docs/MODEL.md).

The world moves each robot along the segment it commanded and stops it
`stop_margin_m` short of the first surface on that segment. `Geometry.cast`
(and `Geometry.move`, the same numbers in the world step's form) does this for
every robot at once with a fixed number of numpy calls: no Python loop over
robots or obstacles.

How the first hit is found. Every straight surface is an oriented edge a -> b
whose right-hand normal points away from the solid side: polygon edges run
counter-clockwise (normal out of the polygon), the four walls run clockwise
around the field (normal into the field). A robot that starts in free space can
first touch a surface only where it moves against that surface's normal, so an
edge counts only while `dot(u, normal) < 0` (it is "front-facing"); a robot
sitting exactly on a boundary can therefore move away from it. A polygon edge
the path runs (nearly) parallel to is skipped: the first point such a path
shares with it is a vertex, which the neighbouring edge reports. The walls need
neither that skip nor the vertex tests: a robot inside the field leaves it
through the first wall line it meets going outward. A robot that already
touches an edge or a wall at its start and heads into the solid or along the
surface (not clearly away from it) stays where it is: a hit at s = 0. A circle counts only while
the robot moves toward its centre (by more than the tolerance, so a robot on a
circle moving along its tangent leaves it).

Every test is a closed interval widened by `HIT_TOLERANCE_M`: a vertex within
that distance of the path's line is on it (so a path through a vertex cannot
slip between its two edges), a circle passed within it is grazed, a surface
that far behind the start still counts (and is hit at s = 0). A path that ends
on a surface (within a relative 1e-9 of its length) hits it.

All the per-robot quantities are linear in the features
(1, x, y, ux, uy, x*ux, x*uy, y*ux, y*uy) of a robot's start point and heading,
so one matrix product evaluates them for every robot and every surface; the
rest is a handful of element-wise operations. On a machine where a numpy call
costs about a microsecond, the call overhead, not the arithmetic, sets the cost.

Pure core: numpy, the standard library and `pvfh_swarm.config` only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from pvfh_swarm.config.scenario import FieldConfig, Obstacle, point_in_obstacle
from pvfh_swarm.world import kernel
from pvfh_swarm.world.surfaces import N_BLOCKS, N_FEATURES, build_surfaces

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]


_DEN_FLOOR = 1e-290
"""Smallest denominator used: a numerator of a field below 1e9 m cannot overflow over it."""

_TIE_M = 1e-12
"""Hits this close together along a path count as the same point (first surface wins)."""

_END_SLACK = 1.0 + 1e-9
"""A hit at path length s counts when s < distance * _END_SLACK."""

_N_FEATURES = N_FEATURES
_N_BLOCKS = N_BLOCKS


@dataclass(frozen=True, slots=True)
class Cast:
    """The outcome of moving N robots along their commanded segments.

    Every field is a 1-D array of shape (N,), index i for the i-th robot of the
    call. Where `hit` is False the contact fields (`hit_x_m`, `hit_y_m`,
    `d_star_m`, `bearing_rad`, `normal_x`, `normal_y`) are NaN.
    """

    end_x_m: FloatArray
    """Where the robot stops (world frame)."""
    end_y_m: FloatArray
    hit: BoolArray
    """Whether the segment touched a wall or an obstacle."""
    hit_x_m: FloatArray
    """First point of the segment on a surface."""
    hit_y_m: FloatArray
    d_star_m: FloatArray
    """Distance from the stop point to the hit point: min(s_hit, stop_margin_m)."""
    bearing_rad: FloatArray
    """Direction from the stop point to the hit point: the commanded heading."""
    normal_x: FloatArray
    """Unit surface normal at the hit point, pointing out of the solid toward the robot."""
    normal_y: FloatArray


@dataclass(frozen=True, slots=True)
class Moves:
    """The stop points of N robots and the contacts of those that hit (`Geometry.move`).

    The same numbers as `Cast`, without the NaN columns: what the world step needs.
    """

    end_m: FloatArray
    """(2, N) where each robot stops: x row, y row (world frame)."""
    hits: list[int]
    """The robots (indices into the call's arrays) whose segment touched a wall or an obstacle, ascending."""
    contacts: list[tuple[float, float, float, float, float]]
    """Their contacts, in the same order: hit x, hit y, d_star, normal x, normal y (as in `Cast`)."""


class _Paths(NamedTuple):
    """`Geometry._paths`: each (2, N) or (N,), index i for the i-th robot."""

    start: FloatArray
    u: FloatArray
    """Unit heading (cos, sin)."""
    end: FloatArray
    hit: BoolArray
    s_hit: FloatArray
    """Path length to the first hit, capped at the distance (only where `hit`)."""
    s_all: FloatArray
    """(surfaces, N) path length to each surface (inf: cannot be hit)."""
    s_min: FloatArray


class Geometry:
    """The field's walls and obstacles, precomputed as arrays for `cast`.

    Args:
        field: The walled field (its size and the stop margin).
        obstacles: Polygons (either orientation) and circles.
        compiled: Run the arithmetic after the matrix product in the compiled loops
            (`pvfh_swarm.world.kernel`, the same bits); default: where they were built.
    """

    def __init__(self, field: FieldConfig, obstacles: tuple[Obstacle, ...], compiled: bool | None = None) -> None:
        self.field = field
        self._kernel = kernel.choose(compiled)
        self.obstacles = obstacles
        self.stop_margin_m = float(field.stop_margin_m)
        s = build_surfaces(field, obstacles)
        self.edge_start_m: FloatArray = s.edge_start_m
        """(E, 2) edge start points; the first four edges are the walls."""
        self.edge_end_m: FloatArray = s.edge_end_m
        """(E, 2) edge end points."""
        self.edge_normal: FloatArray = s.edge_normal
        """(E, 2) unit normals pointing away from the solid side (into the field for walls)."""
        self.circle_centre_m: FloatArray = s.circle_centre_m
        """(C, 2) circle centres."""
        self.circle_radius_m: FloatArray = s.circle_radius_m
        """(C,) circle radii."""
        self._n_edges = s.edge_start_m.shape[0]
        self._n_surfaces = self._n_edges + s.circle_centre_m.shape[0]
        self._coef = s.coef
        self._normal_table = table = s.normal_table
        self._normal_rows: list[tuple[float, float, float]] = [(k, nx, ny) for nx, ny, k in table.T.tolist()]
        # Up to this many robots hit in a call, `move` works out their contacts
        # in plain Python: cheaper than a dozen numpy calls on every robot.
        self._few_hits = 4
        # The features of the last call's robots (row 0 stays 1), reused while
        # their number does not change.
        self._feat = np.ones((_N_FEATURES, 0))

    def is_free(self, x_m: float, y_m: float) -> bool:
        """Whether a point is free space: strictly inside the field, inside no obstacle.

        The scenario loader's rule for start positions: obstacles are tested with
        `pvfh_swarm.config.scenario.point_in_obstacle` (a point on a circle, or on most of a
        polygon's boundary, counts as free).

        Args:
            x_m: Point x, world frame.
            y_m: Point y, world frame.

        Returns:
            True if a robot may stand at (x_m, y_m).
        """
        if not (0.0 < x_m < self.field.width_m and 0.0 < y_m < self.field.height_m):
            return False
        return not any(point_in_obstacle(x_m, y_m, ob) for ob in self.obstacles)

    def cast(
        self,
        x_m: FloatArray,
        y_m: FloatArray,
        heading_rad: FloatArray,
        distance_m: FloatArray,
    ) -> Cast:
        """Move N robots along their commanded segments, stopping short of the first hit.

        Robot i travels from p = (x_m[i], y_m[i]) toward p + distance_m[i] * u,
        u = (cos h, sin h), h = heading_rad[i]. If the segment touches a wall or
        an obstacle, first at path length s_hit, the robot stops at
        p + max(0, s_hit - stop_margin_m) * u and a contact is reported;
        otherwise it stops at the segment's end. A distance of 0 never moves and
        never hits. Where several surfaces are hit at the same point (a corner,
        a vertex) the normal is that of the first in the order walls, polygon
        edges, circles. Each robot's result is independent of the others in
        the batch, up to rounding in the last bits (the matrix product).

        The caller guarantees finite inputs, distance_m >= 0, and every start in
        free space: inside the field and not inside any obstacle (a robot is
        always left there by the previous step). A start exactly on an obstacle's
        boundary is allowed: moving away from it is not a hit, moving into or
        along it is, at s_hit = 0, at any angle. (A start on a circle moving inward
        within about 1e-9 rad of its tangent is let through: the chord it cuts
        is then below rounding.) Results for a start that breaks the invariant
        are unspecified.

        Args:
            x_m: Start x of each robot, shape (N,).
            y_m: Start y of each robot, shape (N,).
            heading_rad: Commanded heading, world frame, shape (N,).
            distance_m: Commanded distance, shape (N,).

        Returns:
            The stop points and the contacts (NaN contact fields where no hit).
        """
        heading = np.asarray(heading_rad, dtype=np.float64)
        paths = self._paths(x_m, y_m, heading, distance_m)
        end, hit = paths.end, paths.hit
        if not np.count_nonzero(hit):
            nan = np.full((6, hit.shape[0]), np.nan)
            return Cast(end[0], end[1], hit, nan[0], nan[1], nan[2], nan[3], nan[4], nan[5])
        at, d_star, normal = self._contacts(paths, np.where(hit, paths.s_hit, np.nan))
        return Cast(
            end_x_m=end[0],
            end_y_m=end[1],
            hit=hit,
            hit_x_m=at[0],
            hit_y_m=at[1],
            d_star_m=d_star,
            bearing_rad=np.where(hit, heading, np.nan),
            normal_x=normal[0],
            normal_y=normal[1],
        )

    def move(
        self,
        x_m: FloatArray,
        y_m: FloatArray,
        heading_rad: FloatArray,
        distance_m: FloatArray,
    ) -> Moves:
        """`cast`, with the contacts of only the robots that hit (the world step's form).

        Args:
            x_m: Start x of each robot, shape (N,).
            y_m: Start y of each robot, shape (N,).
            heading_rad: Commanded heading, world frame, shape (N,).
            distance_m: Commanded distance, shape (N,).

        Returns:
            The stop points, and the index and contact of every robot that hit:
            bit for bit the numbers `cast` returns for them.
        """
        paths = self._paths(x_m, y_m, heading_rad, distance_m)
        hits = paths.hit.nonzero()[0]
        if not hits.shape[0]:
            return Moves(paths.end, [], [])
        if hits.shape[0] <= self._few_hits:
            return Moves(paths.end, hits.tolist(), self._few_contacts(paths, hits))
        at, d_star, normal = self._contacts(paths, paths.s_hit)
        contacts = np.concatenate((at, d_star[None], normal)).take(hits, axis=1).T.tolist()
        return Moves(paths.end, hits.tolist(), [tuple(c) for c in contacts])

    def _paths(self, x_m: FloatArray, y_m: FloatArray, heading_rad: FloatArray, distance_m: FloatArray) -> _Paths:
        """Where each robot stops and whether it hit: the part of `cast` every robot needs."""
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        heading = np.asarray(heading_rad, dtype=np.float64)
        dist = np.asarray(distance_m, dtype=np.float64)
        n = x.shape[0]
        feat = self._feat
        if feat.shape[1] != n:
            feat = self._feat = np.ones((_N_FEATURES, n))
        feat[1] = x
        feat[2] = y
        np.cos(heading, out=feat[3])
        np.sin(heading, out=feat[4])
        np.multiply(feat[1:3, None], feat[None, 3:5], out=feat[5:].reshape(2, 2, n))
        forms = (self._coef @ feat).reshape(_N_BLOCKS, self._n_surfaces, n)
        if (loops := self._kernel) is not None:
            dist = np.ascontiguousarray(dist if dist.shape == (n,) else np.broadcast_to(dist, (n,)))  # a scalar too
            return self._compiled_paths(loops, forms, feat, dist)

        ne = self._n_edges
        if ne < self._n_surfaces:
            disc = forms[4, ne:] * forms[5, ne:]
            np.maximum(disc, 0.0, out=disc)
            np.subtract(forms[6, ne:], np.sqrt(disc, out=disc), out=forms[4, ne:])
        # The floor keeps a wall met at a grazing angle from overflowing.
        s_all = np.abs(forms[7])
        np.maximum(s_all, _DEN_FLOOR, out=s_all)
        np.divide(forms[4], s_all, out=s_all)
        # Non-candidates never win; a robot touching a surface stays put.
        np.putmask(s_all, np.minimum.reduce(forms[:4]) <= 0.0, np.inf)
        np.putmask(s_all, np.minimum.reduce(forms[8:13]) > 0.0, 0.0)
        s_min = np.minimum.reduce(s_all)
        s_hit = np.maximum(s_min, 0.0)
        hit = s_hit < dist * _END_SLACK
        np.minimum(s_hit, dist, out=s_hit)
        travel = s_hit - self.stop_margin_m
        np.maximum(travel, 0.0, out=travel)
        travel = np.where(hit, travel, dist)
        start, u = feat[1:3], feat[3:5]
        end = travel * u
        end += start
        return _Paths(start, u, end, hit, s_hit, s_all, s_min)

    def _compiled_paths(self, loops: kernel.Loops, forms: FloatArray, feat: FloatArray, dist: FloatArray) -> _Paths:
        """The rest of `_paths` in the compiled loops: the same operations, one call."""
        ns, n = self._n_surfaces, feat.shape[1]
        out = np.empty((ns + 4, n))  # s_all, then s_min, s_hit and the end's two rows
        s_all, s_min, s_hit, end = out[:ns], out[ns], out[ns + 1], out[ns + 2 :]
        hit = np.empty(n, dtype=np.bool_)
        loops.paths(forms, feat, dist, ns, self._n_edges, self.stop_margin_m, s_all, s_min, s_hit, hit, end)
        return _Paths(feat[1:3], feat[3:5], end, hit, s_hit, s_all, s_min)

    def _contacts(self, paths: _Paths, s_hit: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Hit points (2, N), d_star (N,) and normals (2, N) for the path lengths `s_hit`."""
        at = s_hit * paths.u
        at += paths.start
        # Ties (a corner, a vertex) go to the first surface within _TIE_M of the
        # nearest, so the reported normal does not hang on the last bit of s.
        first = (paths.s_all <= paths.s_min + _TIE_M).argmax(axis=0)
        table = self._normal_table.take(first, axis=1)
        normal = at * table[2]
        normal += table[0:2]
        return at, np.minimum(s_hit, self.stop_margin_m), normal

    def _few_contacts(self, paths: _Paths, hits: IntArray) -> list[tuple[float, float, float, float, float]]:
        """`_contacts` of a few robots in plain Python: the same operations on the same doubles."""
        columns = paths.s_all.take(hits, axis=1).T.tolist()
        rows = np.concatenate((paths.start, paths.u, paths.s_hit[None], paths.s_min[None])).take(hits, axis=1)
        table = self._normal_rows
        margin = self.stop_margin_m
        out = []
        for (x, y, ux, uy, s, s_min), s_all in zip(rows.T.tolist(), columns, strict=True):
            tie = s_min + _TIE_M
            first = next(i for i, v in enumerate(s_all) if v <= tie)
            scale, offset_x, offset_y = table[first]
            at_x = s * ux + x
            at_y = s * uy + y
            out.append((at_x, at_y, min(s, margin), at_x * scale + offset_x, at_y * scale + offset_y))
        return out
