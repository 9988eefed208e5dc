"""The surfaces of the field as linear forms: what `Geometry.cast` evaluates with one matrix product.

Every straight surface is an oriented edge a -> b whose right-hand normal
points away from the solid side (polygon edges counter-clockwise, the four
walls clockwise around the field); every circle is a centre and a radius.
Each test `Geometry.cast` makes of a robot's path against a surface (is the
surface in front, is a vertex on the path's line, the numerator and the
denominator of the path length to it, is the robot already touching it) is
linear in the features (1, x, y, ux, uy, x*ux, x*uy, y*ux, y*uy) of the robot's
start and heading, so it is one row of coefficients here; `build_surfaces`
stacks the rows of every surface into the one matrix the product uses. The
module docstring of `pvfh_swarm.world.geometry` says what each test means.

Pure core: numpy, the standard library and `pvfh_swarm.config` only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pvfh_swarm.config.scenario import FieldConfig, Obstacle, Polygon

FloatArray = NDArray[np.float64]

HIT_TOLERANCE_M = 1e-9
"""Widening of every closed contact test, in metres (see `pvfh_swarm.world.geometry`)."""

PARALLEL_M = HIT_TOLERANCE_M / 2.0
"""An edge is skipped when |e| sin(angle to the path) is at most this. Below
HIT_TOLERANCE_M, so a skipped edge that the path crosses has both vertices within
tolerance of the path's line, and a neighbouring edge reports the hit."""

N_FEATURES = 9
"""Per-robot features: 1, x, y, ux, uy, x*ux, x*uy, y*ux, y*uy."""

N_WALLS = 4
"""The first four edges are the field's walls."""

N_BLOCKS = 13
"""Rows of linear forms per surface evaluated by the one matrix product in `cast`."""


@dataclass(frozen=True, slots=True)
class Surfaces:
    """The field's walls, polygon edges and circles, and their linear forms."""

    edge_start_m: FloatArray
    """(E, 2) edge start points; the first four edges are the walls."""
    edge_end_m: FloatArray
    """(E, 2) edge end points."""
    edge_normal: FloatArray
    """(E, 2) unit normals pointing away from the solid side (into the field for walls)."""
    circle_centre_m: FloatArray
    """(C, 2) circle centres."""
    circle_radius_m: FloatArray
    """(C,) circle radii."""
    coef: FloatArray
    """(N_BLOCKS * (E + C), N_FEATURES): every test of every surface, block by block."""
    normal_table: FloatArray
    """(3, E + C): the normal at hit point h is h * scale + offset (rows x, y, scale)."""


def _ccw(points: tuple[tuple[float, float], ...]) -> list[tuple[float, float]]:
    """The polygon's vertices counter-clockwise, repeated consecutive vertices dropped."""
    pts = [p for i, p in enumerate(points) if p != points[i - 1]] or list(points)
    area2 = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1], strict=True))
    return pts if area2 > 0 else pts[::-1]


def _cross_u(vx: FloatArray, vy: FloatArray) -> FloatArray:
    """Coefficients of u x (v - p) = vy ux - vx uy - y ux + x uy, one row per point v."""
    out = np.zeros((vx.shape[0], N_FEATURES))
    out[:, 3], out[:, 4], out[:, 6], out[:, 7] = vy, -vx, 1.0, -1.0
    return out


def _dot_u(vx: FloatArray, vy: FloatArray) -> FloatArray:
    """Coefficients of u . (v - p) = vx ux + vy uy - x ux - y uy, one row per point v."""
    out = np.zeros((vx.shape[0], N_FEATURES))
    out[:, 3], out[:, 4], out[:, 5], out[:, 8] = vx, vy, -1.0, -1.0
    return out


def _constant(value: FloatArray | float, rows: int) -> FloatArray:
    """Coefficients of a constant, one row per surface."""
    out = np.zeros((rows, N_FEATURES))
    out[:, 0] = value
    return out


def _outline(
    field: FieldConfig, obstacles: tuple[Obstacle, ...]
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Edge starts and ends (walls first, clockwise; polygons counter-clockwise), circle centres and radii."""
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
    cir = np.array(circles, dtype=np.float64).reshape(-1, 3)
    return np.array(starts, dtype=np.float64), np.array(ends, dtype=np.float64), cir[:, :2], cir[:, 2]


def _edge_forms(a: FloatArray, b: FloatArray, w: float, h: float) -> dict[str, FloatArray]:
    """Each edge's linear forms: the candidate tests, the path length's numerator `s_q` and denominator `q`."""
    e = b - a
    length = np.hypot(e[:, 0], e[:, 1])
    n_edges = a.shape[0]
    # Linear forms per edge: g_a = u x (a - p), g_b = u x (b - p),
    # q = u x (a - b) = |e| sin(angle) (> 0: front-facing), S = e x (a - p) = s * q.
    g_a = _cross_u(a[:, 0], a[:, 1])
    g_b = _cross_u(b[:, 0], b[:, 1])
    q = np.zeros((n_edges, N_FEATURES))
    q[:, 3], q[:, 4] = -e[:, 1], e[:, 0]
    s_q = np.zeros((n_edges, N_FEATURES))
    s_q[:, 0] = e[:, 0] * a[:, 1] - e[:, 1] * a[:, 0]
    s_q[:, 1], s_q[:, 2] = e[:, 1], -e[:, 0]
    tol_e = _constant(HIT_TOLERANCE_M, n_edges)
    # S >= -tolerance * q means s >= -tolerance. S sums terms up to
    # |e| (|a| + |p|) in size, so it also gets a few dozen ulps of those:
    # a robot lying on the edge (S = 0 up to rounding) must still count.
    s_slack = _constant(64.0 * np.finfo(np.float64).eps * length * (np.abs(a).sum(axis=1) + w + h), n_edges)
    candidate = [
        g_a + tol_e,
        tol_e - g_b,
        s_q + HIT_TOLERANCE_M * q + s_slack,
        q - _constant(PARALLEL_M, n_edges),
    ]
    # A robot is inside the field, so it leaves through the first wall
    # line it meets going outward: walls need neither the vertex tests nor
    # the parallel skip (which would let a robot within tolerance of a wall
    # slip through it).
    candidate[0][:N_WALLS] = candidate[1][:N_WALLS] = _constant(1.0, N_WALLS)
    candidate[3][:N_WALLS] = q[:N_WALLS]
    return {"c0": candidate[0], "c1": candidate[1], "c2": candidate[2], "c3": candidate[3], "s_q": s_q, "q": q,
            "e": e, "length": length, "s_slack": s_slack}  # fmt: skip


def _contact_forms(a: FloatArray, forms: dict[str, FloatArray]) -> list[FloatArray]:
    """Each edge's "touching it at the start" tests (all five > 0).

    A robot already touching an edge or a wall (within tolerance of it) and not
    clearly leaving it (q > -PARALLEL_M: heading into the solid, or along the
    edge) does not move, whatever the angle: the candidate tests skip a (nearly)
    parallel edge, s = S / q is only rounding over rounding there, and an end
    point rounded onto the surface would no longer be free. proj = (p - a) . e;
    never for circles.
    """
    e, length, s_q, q = forms["e"], forms["length"], forms["s_q"], forms["q"]
    n_edges = a.shape[0]
    proj = np.zeros((n_edges, N_FEATURES))
    proj[:, 0] = -(a[:, 0] * e[:, 0] + a[:, 1] * e[:, 1])
    proj[:, 1], proj[:, 2] = e[:, 0], e[:, 1]
    near_e = _constant(HIT_TOLERANCE_M * length, n_edges) + forms["s_slack"]
    return [
        proj + near_e,
        _constant(length * length, n_edges) + near_e - proj,
        near_e - s_q,
        near_e + s_q,
        q + _constant(PARALLEL_M, n_edges),
    ]


def build_surfaces(field: FieldConfig, obstacles: tuple[Obstacle, ...]) -> Surfaces:
    """The field's surfaces and the coefficients of every test `Geometry.cast` makes against them."""
    a, b, c, r = _outline(field, obstacles)
    forms = _edge_forms(a, b, float(field.width_m), float(field.height_m))
    e, length, s_q, q = forms["e"], forms["length"], forms["s_q"], forms["q"]
    edge_normal = np.stack([e[:, 1] / length, -e[:, 0] / length], axis=1)
    n_edges, n_circles = a.shape[0], c.shape[0]
    # ... and per circle: n_b = u . (c - p) (> 0: moving toward it), g = u x (c - p).
    n_b = _dot_u(c[:, 0], c[:, 1])
    g_c = _cross_u(c[:, 0], c[:, 1])
    one_c = _constant(1.0, n_circles)
    r_c = _constant(r, n_circles)
    tol_c = _constant(HIT_TOLERANCE_M, n_circles)
    # n_b > tolerance, not > 0: a robot on a circle moving along its tangent
    # leaves it, whatever the last bit of n_b says.
    circle_blocks = [n_b - tol_c, r_c - g_c + tol_c, r_c + g_c + tol_c, one_c]
    contact = _contact_forms(a, forms)
    blocks = [
        # 0-3: a surface is a candidate iff all four are > 0.
        *zip([forms["c0"], forms["c1"], forms["c2"], forms["c3"]], circle_blocks, strict=True),
        # 4: numerator of s; a circle's, n_b - sqrt((r - g)(r + g)), is
        # finished in `cast` from 4 (r - g), 5 (r + g) and 6 (n_b).
        (s_q, r_c - g_c),
        (np.zeros((n_edges, N_FEATURES)), r_c + g_c),
        (np.zeros((n_edges, N_FEATURES)), n_b),
        # 7: denominator of s (q for edges, 1 for circles).
        (q, one_c),
        # 8-12: touching at the start iff all five are > 0.
        (contact[0], _constant(-1.0, n_circles)),
        *((blk, one_c) for blk in contact[1:]),
    ]
    # Normal at hit point h: n = h * scale + offset (edges: scale 0; circles: (h - c) / r).
    table = np.zeros((3, n_edges + n_circles))
    table[0:2, :n_edges] = edge_normal.T
    table[0:2, n_edges:] = -(c / r[:, None]).T
    table[2, n_edges:] = 1.0 / r
    coef = np.concatenate([np.concatenate(pair) for pair in blocks])
    return Surfaces(a, b, edge_normal, c.copy(), r.copy(), coef, table)
