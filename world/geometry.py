"""Straight-line motion against the field's walls and obstacles (SPEC section 1).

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

from pvfh_swarm.config.scenario import FieldConfig, Obstacle, Polygon, point_in_obstacle

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]

HIT_TOLERANCE_M = 1e-9
"""Widening of every closed contact test, in metres (see the module docstring)."""

_PARALLEL_M = HIT_TOLERANCE_M / 2.0
"""An edge is skipped when |e| sin(angle to the path) is at most this. Below
HIT_TOLERANCE_M, so a skipped edge that the path crosses has both vertices within
tolerance of the path's line, and a neighbouring edge reports the hit."""

_DEN_FLOOR = 1e-290
"""Smallest denominator used: a numerator of a field below 1e9 m cannot overflow over it."""

_TIE_M = 1e-12
"""Hits this close together along a path count as the same point (first surface wins)."""

_END_SLACK = 1.0 + 1e-9
"""A hit at path length s counts when s < distance * _END_SLACK."""

_N_FEATURES = 9
"""Per-robot features: 1, x, y, ux, uy, x*ux, x*uy, y*ux, y*uy."""

_N_WALLS = 4
"""The first four edges are the field's walls."""

_N_BLOCKS = 13
"""Rows of linear forms per surface evaluated by the one matrix product in `cast`."""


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


def _ccw(points: tuple[tuple[float, float], ...]) -> list[tuple[float, float]]:
    """The polygon's vertices counter-clockwise, repeated consecutive vertices dropped."""
    pts = [p for i, p in enumerate(points) if p != points[i - 1]] or list(points)
    area2 = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1], strict=True))
    return pts if area2 > 0 else pts[::-1]


def _cross_u(vx: FloatArray, vy: FloatArray) -> FloatArray:
    """Coefficients of u x (v - p) = vy ux - vx uy - y ux + x uy, one row per point v."""
    out = np.zeros((vx.shape[0], _N_FEATURES))
    out[:, 3], out[:, 4], out[:, 6], out[:, 7] = vy, -vx, 1.0, -1.0
    return out


def _dot_u(vx: FloatArray, vy: FloatArray) -> FloatArray:
    """Coefficients of u . (v - p) = vx ux + vy uy - x ux - y uy, one row per point v."""
    out = np.zeros((vx.shape[0], _N_FEATURES))
    out[:, 3], out[:, 4], out[:, 5], out[:, 8] = vx, vy, -1.0, -1.0
    return out


def _constant(value: FloatArray | float, rows: int) -> FloatArray:
    """Coefficients of a constant, one row per surface."""
    out = np.zeros((rows, _N_FEATURES))
    out[:, 0] = value
    return out


class Geometry:
    """The field's walls and obstacles, precomputed as arrays for `cast`.

    Args:
        field: The walled field (its size and the stop margin).
        obstacles: Polygons (either orientation) and circles.
    """

    def __init__(self, field: FieldConfig, obstacles: tuple[Obstacle, ...]) -> None:
        self.field = field
        self.obstacles = obstacles
        self.stop_margin_m = float(field.stop_margin_m)
        w, h = float(field.width_m), float(field.height_m)
        # Walls clockwise around the field, so their right-hand normals point inward.
        corners = [(0.0, 0.0), (0.0, h), (w, h), (w, 0.0)]
        starts, ends = list(corners), corners[1:] + corners[:1]
        circles: list[tuple[float, float, float]] = []
        for ob in obstacles:
            if isinstance(ob, Polygon):
                pts = _ccw(ob.points)
                starts.extend(pts)
                ends.extend(pts[1:] + pts[:1])
            else:
                circles.append((ob.x_m, ob.y_m, ob.radius_m))
        a = np.array(starts, dtype=np.float64)
        b = np.array(ends, dtype=np.float64)
        e = b - a
        length = np.hypot(e[:, 0], e[:, 1])
        cir = np.array(circles, dtype=np.float64).reshape(-1, 3)
        c, r = cir[:, :2], cir[:, 2]

        self.edge_start_m: FloatArray = a
        """(E, 2) edge start points; the first four edges are the walls."""
        self.edge_end_m: FloatArray = b
        """(E, 2) edge end points."""
        self.edge_normal: FloatArray = np.stack([e[:, 1] / length, -e[:, 0] / length], axis=1)
        """(E, 2) unit normals pointing away from the solid side (into the field for walls)."""
        self.circle_centre_m: FloatArray = c.copy()
        """(C, 2) circle centres."""
        self.circle_radius_m: FloatArray = r.copy()
        """(C,) circle radii."""

        n_edges, n_circles = a.shape[0], c.shape[0]
        self._n_edges = n_edges
        self._n_surfaces = n_edges + n_circles
        # Linear forms per edge: g_a = u x (a - p), g_b = u x (b - p),
        # q = u x (a - b) = |e| sin(angle) (> 0: front-facing), S = e x (a - p) = s * q.
        g_a = _cross_u(a[:, 0], a[:, 1])
        g_b = _cross_u(b[:, 0], b[:, 1])
        q = np.zeros((n_edges, _N_FEATURES))
        q[:, 3], q[:, 4] = -e[:, 1], e[:, 0]
        s_q = np.zeros((n_edges, _N_FEATURES))
        s_q[:, 0] = e[:, 0] * a[:, 1] - e[:, 1] * a[:, 0]
        s_q[:, 1], s_q[:, 2] = e[:, 1], -e[:, 0]
        tol_e = _constant(HIT_TOLERANCE_M, n_edges)
        # S >= -tolerance * q means s >= -tolerance. S sums terms up to
        # |e| (|a| + |p|) in size, so it also gets a few dozen ulps of those:
        # a robot lying on the edge (S = 0 up to rounding) must still count.
        s_slack = _constant(64.0 * np.finfo(np.float64).eps * length * (np.abs(a).sum(axis=1) + w + h), n_edges)
        edge_blocks = [
            g_a + tol_e,
            tol_e - g_b,
            s_q + HIT_TOLERANCE_M * q + s_slack,
            q - _constant(_PARALLEL_M, n_edges),
        ]
        # A robot is inside the field, so it leaves through the first wall
        # line it meets going outward: walls need neither the vertex tests nor
        # the parallel skip (which would let a robot within tolerance of a wall
        # slip through it).
        edge_blocks[0][:_N_WALLS] = edge_blocks[1][:_N_WALLS] = _constant(1.0, _N_WALLS)
        edge_blocks[3][:_N_WALLS] = q[:_N_WALLS]
        # ... and per circle: n_b = u . (c - p) (> 0: moving toward it), g = u x (c - p).
        n_b = _dot_u(c[:, 0], c[:, 1])
        g_c = _cross_u(c[:, 0], c[:, 1])
        one_c = _constant(1.0, n_circles)
        r_c = _constant(r, n_circles)
        tol_c = _constant(HIT_TOLERANCE_M, n_circles)
        # n_b > tolerance, not > 0: a robot on a circle moving along its tangent
        # leaves it, whatever the last bit of n_b says.
        circle_blocks = [n_b - tol_c, r_c - g_c + tol_c, r_c + g_c + tol_c, one_c]
        # A robot already touching an edge or a wall (within tolerance of it)
        # and not clearly leaving it (q > -_PARALLEL_M: heading into the solid,
        # or along the edge) does not move, whatever the angle: the tests above
        # skip a (nearly) parallel edge, s = S / q is only rounding over
        # rounding there, and an end point rounded onto the surface would no
        # longer be free. proj = (p - a) . e; never for circles.
        proj = np.zeros((n_edges, _N_FEATURES))
        proj[:, 0] = -(a[:, 0] * e[:, 0] + a[:, 1] * e[:, 1])
        proj[:, 1], proj[:, 2] = e[:, 0], e[:, 1]
        near_e = _constant(HIT_TOLERANCE_M * length, n_edges) + s_slack
        contact_blocks = [
            proj + near_e,
            _constant(length * length, n_edges) + near_e - proj,
            near_e - s_q,
            near_e + s_q,
            q + _constant(_PARALLEL_M, n_edges),
        ]
        never_c = _constant(-1.0, n_circles)
        blocks = [
            # 0-3: a surface is a candidate iff all four are > 0.
            *zip(edge_blocks, circle_blocks, strict=True),
            # 4: numerator of s; a circle's, n_b - sqrt((r - g)(r + g)), is
            # finished in `cast` from 4 (r - g), 5 (r + g) and 6 (n_b).
            (s_q, r_c - g_c),
            (np.zeros((n_edges, _N_FEATURES)), r_c + g_c),
            (np.zeros((n_edges, _N_FEATURES)), n_b),
            # 7: denominator of s (q for edges, 1 for circles).
            (q, one_c),
            # 8-12: touching at the start iff all five are > 0.
            (contact_blocks[0], never_c),
            *((blk, one_c) for blk in contact_blocks[1:]),
        ]
        self._coef = np.concatenate([np.concatenate(pair) for pair in blocks])
        # Normal at hit point h: n = h * scale + offset (edges: scale 0; circles: (h - c) / r).
        table = np.zeros((3, self._n_surfaces))
        table[0:2, :n_edges] = self.edge_normal.T
        table[0:2, n_edges:] = -(c / r[:, None]).T
        table[2, n_edges:] = 1.0 / r
        self._normal_table = table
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
