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

import numpy as np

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
        self._weights = np.array([lw - abs(j) for j in range(-(lw - 1), lw)], dtype=float)

    def density(self, x_m: float, y_m: float) -> np.ndarray:
        """The raw polar obstacle density h_k around (x, y)."""
        n, w = self.config.sectors, self.config.window_m
        a, b = 1.0, 1.0 / w
        h = np.zeros(n)
        for px, py, c in zip(self.map.xs, self.map.ys, self.map.counts, strict=True):
            d = math.hypot(px - x_m, py - y_m)
            if d > w:
                continue
            beta = wrap_angle(math.atan2(py - y_m, px - x_m))
            k = min(int(beta / (TWO_PI / n)), n - 1)
            h[k] += c * c * (a - b * d)
        return h

    def smooth(self, h: Sequence[float] | np.ndarray) -> np.ndarray:
        """h'_k = sum_{|j|<l} (l - |j|) h_{k+j} / (2l + 1), circular."""
        arr = np.asarray(h, dtype=float)
        pad = self._weights.size // 2
        wrapped = np.concatenate([arr[len(arr) - pad :], arr, arr[:pad]]) if pad else arr
        out: np.ndarray = np.convolve(wrapped, self._weights, mode="valid") / (2 * self.config.smoothing_l + 1)
        return out

    def choose_sector(self, smoothed: Sequence[float] | np.ndarray, goal_bearing_rad: float) -> int:
        """Minimum-density sector nearest to `goal_bearing_rad`; ties to the lowest index."""
        sm = np.asarray(smoothed, dtype=float)
        n = len(sm)
        centres = (np.arange(n) + 0.5) * (TWO_PI / n)
        diff = np.abs(centres - wrap_angle(goal_bearing_rad))
        dist = np.minimum(diff, TWO_PI - diff)
        dist[sm > sm.min() + TIE_TOLERANCE] = np.inf
        # the first index within the tolerance of the nearest: ties go to the lowest index
        return int(np.flatnonzero(dist <= dist.min() + TIE_TOLERANCE)[0])

    def decide(self, state: RobotState, contact: Contact | None, rng: RandomStream) -> Move:
        """Steer by the smoothed histogram after a contact, else explore."""
        if contact is None:
            return self.walk.explore(state, rng)
        self.map.record(contact.x, contact.y)
        smoothed = self.smooth(self.density(state.x_m, state.y_m))
        goal = math.atan2(state.centre_y_m - state.y_m, state.centre_x_m - state.x_m)
        k = self.choose_sector(smoothed, goal)
        heading = (k + 0.5) * TWO_PI / self.config.sectors
        return Move(wrap_angle(heading), self.walk.step_length(rng), avoid=True)
