"""Robots with a body (`field.robot_radius_m` r > 0): simultaneous moves that never overlap.

Each robot is a disc of radius r. After the obstacles have cut each commanded
segment (`Geometry.move`), every robot travels its segment over the step at
constant speed, all at once. Whenever two robots come within 2r + stop margin of each other
(centre to centre), every one of the two still moving stops there, and a stopped robot
is from then on a still disc the others may hit; the rest go on. Contacts are
found in time order (the earliest first, ties together), so the outcome depends
only on where the robots are and where they go, never on the order of their
commands; each stop stops at least one robot, so there are at most N of them.
No two robots ever come closer than 2r: at every instant of the step, since a
pair is checked along both paths. A robot stopped by another gets a contact
naming it (`Bump.other`), with the hit point on the circle of radius 2r around
the other's centre (the robot, a point, against the other's body grown by its
own), d* the gap left (the stop margin) and the normal pointing from the other
to it; one that was standing still and was hit gets none (it sensed no move of
its own stopped). Against walls and obstacles a robot is still its centre, as
in the paper. (A robot rejoining where another now stands starts inside it: such a
pair may only move apart, the approaching one stopping at once.)

Pure numpy: positions in, positions out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CHUNK = 512
"""Rows of the pairwise near-or-far test at a time (bounds memory for thousands of robots)."""


@dataclass(frozen=True, slots=True)
class Bump:
    """A robot stopped by another.

    Attributes:
        robot: Its index (into the step's robots).
        other: The index of the robot it met.
        hit_x, hit_y: The hit point (on the circle of radius 2r around the other's centre).
        nx, ny: Unit normal from the other's centre toward this robot.
        d_star: Gap from its stop point to the hit point (m).
    """

    robot: int
    other: int
    hit_x: float
    hit_y: float
    nx: float
    ny: float
    d_star: float


def _near_pairs(x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray, reach: float) -> np.ndarray:
    """Pairs (i < j, at least one moving) whose paths' bounding circles come within `reach`: shape (2, K)."""
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    half = np.hypot(x1 - x0, y1 - y0) / 2
    moving = half > 0.0
    n = x0.shape[0]
    out: list[np.ndarray] = []
    for lo in range(0, n, CHUNK):
        rows = slice(lo, min(n, lo + CHUNK))
        gap = np.hypot(cx[rows, None] - cx[None, :], cy[rows, None] - cy[None, :])
        near = gap <= reach + half[rows, None] + half[None, :]
        near &= moving[rows, None] | moving[None, :]
        near &= np.arange(lo, rows.stop)[:, None] < np.arange(n)[None, :]
        i, j = near.nonzero()
        out.append(np.stack([i + lo, j]))
    return np.concatenate(out, axis=1) if out else np.zeros((2, 0), dtype=np.intp)


def resolve_bodies(
    x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray, radius: float, margin: float
) -> tuple[np.ndarray, np.ndarray, list[Bump]]:
    """Where robots of radius `radius` going from (x0, y0) to (x1, y1) stop, and who bumped whom.

    Args:
        x0, y0: Starts (every pair at least 2 * radius apart).
        x1, y1: Ends after the obstacles.
        radius: The robots' radius r > 0.
        margin: How far short of touching a robot stops (the field's stop margin, > 0).

    Returns:
        The stop points (x, y) and the bumps, in robot order.
    """
    reach = 2.0 * radius + margin
    pairs = _near_pairs(x0, y0, x1, y1, reach)
    if not pairs.shape[1]:
        return x1, y1, []
    px, py = x0.copy(), y0.copy()
    vx, vy = x1 - x0, y1 - y0
    active = (vx != 0.0) | (vy != 0.0)
    left = 1.0  # the part of the step still to go
    hits: dict[int, int] = {}
    i, j = pairs
    while left > 0.0:
        live = active[i] | active[j]
        if not live.any():
            break
        i, j = i[live], j[live]
        dx, dy = px[i] - px[j], py[i] - py[j]
        wx = np.where(active[i], vx[i], 0.0) - np.where(active[j], vx[j], 0.0)
        wy = np.where(active[i], vy[i], 0.0) - np.where(active[j], vy[j], 0.0)
        a = wx * wx + wy * wy
        b = 2.0 * (dx * wx + dy * wy)
        c = dx * dx + dy * dy - reach * reach
        disc = b * b - 4.0 * a * c
        closing = (b < 0.0) & (a > 0.0) & (disc >= 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(c <= 0.0, 0.0, 2.0 * c / (-b + np.sqrt(np.maximum(disc, 0.0))))
        u = np.where(closing, np.maximum(u, 0.0), np.inf)
        first = float(u.min())
        step = min(first, left)
        px = np.where(active, px + vx * step, px)
        py = np.where(active, py + vy * step, py)
        left -= step
        if first > step or not np.isfinite(first):
            break
        now = u <= first
        for a_, b_ in zip(i[now].tolist(), j[now].tolist(), strict=True):
            for me, other in ((a_, b_), (b_, a_)):
                if active[me]:
                    hits.setdefault(me, other)
        active[list(hits)] = False
    px, py = np.where(active, x1, px), np.where(active, y1, py)  # those that went all the way: exactly there
    return px, py, [_bump(me, other, px, py, radius) for me, other in sorted(hits.items())]


def _bump(me: int, other: int, px: np.ndarray, py: np.ndarray, radius: float) -> Bump:
    dx, dy = float(px[me] - px[other]), float(py[me] - py[other])
    gap = float(np.hypot(dx, dy))
    nx, ny = dx / gap, dy / gap
    hx, hy = float(px[other]) + 2.0 * radius * nx, float(py[other]) + 2.0 * radius * ny
    return Bump(me, other, hx, hy, nx, ny, max(0.0, gap - 2.0 * radius))
