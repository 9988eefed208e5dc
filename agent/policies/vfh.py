"""`vfh`: the conventional, deterministic Vector Field Histogram (Borenstein & Koren 1991).

The robot keeps a local map of its own contact points. After a contact it
builds the polar obstacle density over `sectors` (72, 5 deg each) from the
points within `window_m` (3 m): each point adds m = c^2 (a - b d), c its
certainty (times sensed), d its distance, with a = 1 and b = a / window_m so
that a - b * window_m = 0. The density is smoothed with the weights
1, 2, ..., l, ..., 2, 1 over 2l - 1 sectors (l = 5), divided by 2l + 1. The
robot then heads for the centre of the minimum-density sector nearest to the
bearing of the swarm centre (ties: the lowest sector index) and travels d_Ray.
Without a contact it explores.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar

from pvfh_swarm.agent.policies.base import PolicyBase
from pvfh_swarm.agent.policies.localmap import ContactMap
from pvfh_swarm.agent.rng import RandomStream
from pvfh_swarm.agent.walk import TWO_PI, MetropolisWalk, Move, RobotState, wrap_angle
from pvfh_swarm.config.policies import VfhConfig
from pvfh_swarm.protocol.messages import Contact

TIE_TOLERANCE = 1e-12
"""Densities within this of the minimum count as the minimum."""


def angular_distance(a_rad: float, b_rad: float) -> float:
    """Smallest absolute difference between two angles, in [0, pi]."""
    d = abs(wrap_angle(a_rad) - wrap_angle(b_rad))
    return min(d, TWO_PI - d)


class ConventionalVFH(PolicyBase):
    """Deterministic steering to the free sector nearest the swarm centre."""

    name: ClassVar[str] = "vfh"

    def __init__(self, walk: MetropolisWalk, config: VfhConfig | None = None) -> None:
        super().__init__(walk)
        self.config = config or VfhConfig()
        self.map = ContactMap(self.config.known_radius_m)
        lw = self.config.smoothing_l
        self._weights = [float(lw - abs(j)) for j in range(-(lw - 1), lw)]

    def density(self, x_m: float, y_m: float) -> list[float]:
        """The raw polar obstacle density h_k around (x, y)."""
        return self._density(x_m, y_m)[0]

    def _density(self, x_m: float, y_m: float) -> tuple[list[float], set[int]]:
        """`density`, and the sectors a point fell in (every other one is 0.0)."""
        n, w = self.config.sectors, self.config.window_m
        a, b = 1.0, 1.0 / w
        h = [0.0] * n
        hit: set[int] = set()
        for px, py, c in zip(self.map.xs, self.map.ys, self.map.counts, strict=True):
            d = math.hypot(px - x_m, py - y_m)
            if d > w:
                continue
            beta = wrap_angle(math.atan2(py - y_m, px - x_m))
            k = min(int(beta / (TWO_PI / n)), n - 1)
            h[k] += c * c * (a - b * d)
            hit.add(k)
        return h, hit

    def smooth(self, h: Sequence[float]) -> list[float]:
        """h'_k = sum_{|j|<l} (l - |j|) h_{k+j} / (2l + 1), circular.

        Each h'_k is summed over j in ascending order, then divided; sectors
        with h = 0 add nothing, so only the occupied ones are visited.
        """
        return self._smooth(h, [k for k, v in enumerate(h) if v != 0.0])[0]

    def _smooth(self, h: Sequence[float], occupied: list[int]) -> tuple[list[float], set[int]]:
        """`smooth` from the occupied sectors (ascending), and the sectors it reached (every other one is 0.0)."""
        n, pad = len(h), len(self._weights) // 2
        acc = [0.0] * n
        for i, wj in enumerate(self._weights):
            j = i - pad
            for k in occupied:  # h_k feeds h'_{k-j}
                acc[(k - j) % n] += wj * h[k]
        div = float(2 * self.config.smoothing_l + 1)
        reached = {(k - i + pad) % n for k in occupied for i in range(len(self._weights))}
        for t in reached:  # 0.0 / div is 0.0: the others stay as they are
            acc[t] /= div
        return acc, reached

    def choose_sector(self, smoothed: Sequence[float], goal_bearing_rad: float) -> int:
        """Minimum-density sector nearest to `goal_bearing_rad`; ties to the lowest index.

        A sector is free if its density is within `TIE_TOLERANCE` of the
        minimum; of the free sectors whose centre is within `TIE_TOLERANCE` of
        the nearest one's distance to the goal, the lowest index wins.
        """
        return self._choose(smoothed, goal_bearing_rad, min(smoothed))

    def _choose(self, smoothed: Sequence[float], goal_bearing_rad: float, lowest: float) -> int:
        """`choose_sector`, given the lowest density (the value of `min(smoothed)`)."""
        n = len(smoothed)
        width = TWO_PI / n
        goal = wrap_angle(goal_bearing_rad)
        threshold = lowest + TIE_TOLERANCE
        g = min(int(goal / width), n - 1)
        # A sector r steps from the goal's sector g has its centre at least (r - 0.5)
        # widths from the goal, and the first free one found r0 steps away at most
        # r0 + 0.5: nothing beyond r0 + 1 steps can tie, so the search stops there.
        free: set[int] = set()
        r, last = 0, n // 2
        while r <= last:
            for k in ((g - r) % n, (g + r) % n):
                if smoothed[k] <= threshold:
                    free.add(k)
            if free and last > r + 1:
                last = r + 1
            r += 1
        dist: list[tuple[int, float]] = []
        for k in sorted(free):
            diff = abs((k + 0.5) * width - goal)
            dist.append((k, min(diff, TWO_PI - diff)))
        nearest = min(d for _, d in dist) + TIE_TOLERANCE
        return next(k for k, d in dist if d <= nearest)

    def decide(self, state: RobotState, contact: Contact | None, rng: RandomStream) -> Move:
        """Steer by the smoothed histogram after a contact, else explore."""
        if contact is None:
            return self.walk.explore(state, rng)
        self.map.record(contact.x, contact.y)
        # Only the sectors a point fell in, and those their smoothing reached, are visited
        # (a map holds a few points near the robot: most of the 72 sectors stay 0.0).
        h, hit = self._density(state.x_m, state.y_m)
        goal = math.atan2(state.centre_y_m - state.y_m, state.centre_x_m - state.x_m)
        if all(math.isfinite(h[k]) for k in hit):
            smoothed, reached = self._smooth(h, sorted(k for k in hit if h[k] != 0.0))
            lowest = min(smoothed[t] for t in reached) if reached else 0.0
            if len(reached) < len(smoothed) and lowest > 0.0:
                lowest = 0.0  # a sector nothing reached
            k = self._choose(smoothed, goal, lowest)
        else:  # a NaN (a window so small that 1 / window is inf): min's answer depends on where it sits
            k = self.choose_sector(self.smooth(h), goal)
        heading = (k + 0.5) * TWO_PI / self.config.sectors
        return Move(wrap_angle(heading), self.walk.step_length(rng), avoid=True)
