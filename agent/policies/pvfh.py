"""`pvfh`: the paper's probabilistic VFH (Sec. IV, Algorithm 1).

n sectors (36) in the robot's local map frame, every H = 1 at start. On a
contact whose point is unknown (farther than `known_radius_m` from every
recorded point) the robot records it and updates the histogram,
H(theta) <- H(theta) - K(d*) (Eq. 4) with K(d*) = exp(d*) as printed (kernel
"paper") or exp(-d* / decay_lambda_m) (kernel "decay"), then
p = H / sum H (Eq. 5) with any p <= 0 set to 0. On a known point it performs
the avoidance behaviour (`known = "backstep"`). The next heading is drawn from
p: a sector by p, then uniform inside it. With `scope = "always"` every
exploration candidate's heading is drawn that way (so before the first contact
p-VFH is the base walk); with `"on_contact"` only the step after a contact.
If sum H reaches 0 (no sector has H > 0 left) every H resets to 1, logged.

Interpretations (docs/MODEL.md): "the corresponding histogram value" is the
sector of the contact's bearing; `spread_deg` > 0 also applies Eq. 4 to every
sector whose centre is within that angle of the bearing. The step after an
unknown contact is an avoidance move (heading from p, length d_Ray, executed
without the Metropolis test).
"""

from __future__ import annotations

import bisect
import math
from typing import ClassVar

from pvfh_swarm.agent.policies.base import PolicyBase, PolicyEvent
from pvfh_swarm.agent.policies.localmap import ContactMap
from pvfh_swarm.agent.policies.vfh import angular_distance
from pvfh_swarm.agent.rng import RandomStream
from pvfh_swarm.agent.walk import TWO_PI, MetropolisWalk, Move, RobotState, wrap_angle
from pvfh_swarm.config.policies import PvfhConfig
from pvfh_swarm.protocol.messages import Contact


class ProbabilisticVFH(PolicyBase):
    """Headings drawn from a histogram that contacts wear down."""

    name: ClassVar[str] = "pvfh"

    def __init__(self, walk: MetropolisWalk, config: PvfhConfig | None = None) -> None:
        super().__init__(walk)
        self.config = config or PvfhConfig()
        self.map = ContactMap(self.config.known_radius_m)
        self.h = [1.0] * self.config.sectors
        self.resets = 0
        self._cdf: list[float] = []
        self._update_distribution()

    # -- Eqs. 4-5 ---------------------------------------------------------

    def kernel(self, d_star_m: float) -> float:
        """K(d*) of Eq. 4."""
        if self.config.kernel == "paper":
            return math.exp(d_star_m)
        return math.exp(-d_star_m / self.config.decay_lambda_m)

    def sector_of(self, bearing_rad: float) -> int:
        """The sector containing `bearing_rad` (sector k spans [k, k+1) * 2pi/n)."""
        n = self.config.sectors
        return min(int(wrap_angle(bearing_rad) / (TWO_PI / n)), n - 1)

    def sectors_hit(self, bearing_rad: float) -> list[int]:
        """The bearing's sector, plus those within `spread_deg` of it."""
        n = self.config.sectors
        own = self.sector_of(bearing_rad)
        spread = math.radians(self.config.spread_deg)
        hit = {own}
        if spread > 0.0:
            width = TWO_PI / n
            hit.update(k for k in range(n) if angular_distance((k + 0.5) * width, bearing_rad) <= spread)
        return sorted(hit)

    def probabilities(self) -> list[float]:
        """p = H / sum H with p <= 0 set to 0 (Eq. 5), renormalised to sum 1."""
        total = sum(self.h)
        p = [max(v / total, 0.0) for v in self.h]
        s = sum(p)
        return [v / s for v in p]

    def update(self, bearing_rad: float, d_star_m: float) -> None:
        """Eq. 4 on the contacted sector(s), then Eq. 5; reset if sum H reaches 0."""
        k = self.kernel(d_star_m)
        for i in self.sectors_hit(bearing_rad):
            self.h[i] -= k
        if sum(self.h) <= 0.0 or max(self.h) <= 0.0:
            self.h = [1.0] * self.config.sectors
            self.resets += 1
            self._events.append(PolicyEvent("pvfh_reset", f"histogram reset #{self.resets}"))
        self._update_distribution()

    def _update_distribution(self) -> None:
        acc, cdf = 0.0, []
        for v in self.probabilities():
            acc += v
            cdf.append(acc)
        cdf[-1] = 1.0
        self._cdf = cdf

    # -- drawing ----------------------------------------------------------

    def sample_heading(self, rng: RandomStream) -> float:
        """A heading from p: a sector by p, then uniform inside it, from one uniform.

        The uniform's position inside the chosen sector's share of the CDF is
        reused as the position inside the sector, so with a uniform p the
        heading is exactly 2pi * U: the base walk's own draw.
        """
        u = rng.uniform()
        cdf = self._cdf
        k = bisect.bisect_right(cdf, u)  # the first sector whose cdf passes u (an empty sector never does)
        if k == len(cdf):
            return TWO_PI * u  # unreachable: cdf ends at 1.0 > u
        lo, hi = (cdf[k - 1] if k else 0.0), cdf[k]
        frac = (u - lo) / (hi - lo)
        return (k + min(max(frac, 0.0), 1.0)) * (TWO_PI / self.config.sectors)

    def decide(self, state: RobotState, contact: Contact | None, rng: RandomStream) -> Move:
        """Algorithm 1: update on unknown contacts, back step on known ones, draw from p."""
        if contact is not None:
            if self.map.record(contact.x, contact.y):
                self.update(contact.bearing, contact.d_star)
                return Move(wrap_angle(self.sample_heading(rng)), self.walk.step_length(rng), avoid=True)
            if self.config.known == "backstep":
                return self.back_step(state)
        if self.config.scope == "always":
            return self.walk.explore(state, rng, heading=self.sample_heading)
        return self.walk.explore(state, rng)
