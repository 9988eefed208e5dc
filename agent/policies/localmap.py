"""A robot's own map of the contact points it has sensed (no world access)."""

from __future__ import annotations

import math


class ContactMap:
    """Contact points, each with a certainty count; points closer than
    `known_radius_m` to a recorded one are the same point (known)."""

    __slots__ = ("counts", "known_radius_m", "xs", "ys")

    def __init__(self, known_radius_m: float) -> None:
        self.known_radius_m = known_radius_m
        self.xs: list[float] = []
        self.ys: list[float] = []
        self.counts: list[int] = []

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

    def record(self, x_m: float, y_m: float) -> bool:
        """Record a contact point; True if it was new (unknown), False if known."""
        i, d = self.nearest(x_m, y_m)
        if i >= 0 and d <= self.known_radius_m:
            self.counts[i] += 1
            return False
        self.xs.append(x_m)
        self.ys.append(y_m)
        self.counts.append(1)
        return True
