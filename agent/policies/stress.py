"""`stress`: the stress value-based obstacle avoidance of Sec. III-A.

After a contact the robot turns +120 deg (left, probability p_left) or -120 deg
(right, p_right) relative to the bearing of the obstacle and travels
d_m = A(N_cs) * d_Ray (Eq. 1). If that avoidance move itself meets an obstacle,
N_afs gains +1 (it was a left turn) or -1 (right), p_left -= B(N_afs) and
p_right += B(N_afs) (Eqs. 2-3), both kept in [p_min, 1 - p_min], and |N_afs| is
added to N_cs (collision stress accumulates). After `reset_after_steps`
contact-free steps every counter and p reset.
"""

from __future__ import annotations

import math
from typing import ClassVar

from pvfh_swarm.agent.policies.base import PolicyBase
from pvfh_swarm.agent.rng import RandomStream
from pvfh_swarm.agent.walk import MetropolisWalk, Move, RobotState, wrap_angle
from pvfh_swarm.config.policies import StressConfig
from pvfh_swarm.protocol.messages import Contact


class StressBased(PolicyBase):
    """Collision stress lengthens the escape; failure stress biases the turn."""

    name: ClassVar[str] = "stress"

    def __init__(self, walk: MetropolisWalk, config: StressConfig | None = None) -> None:
        super().__init__(walk)
        self.config = config or StressConfig()
        self.n_cs = 0
        self.n_afs = 0
        self.p_left = 0.5
        self.clean_steps = 0
        self.last_turn = 0
        """+1 if the last move was a left avoidance turn, -1 right, 0 not an avoidance turn."""

    @property
    def p_right(self) -> float:
        """p_right = 1 - p_left."""
        return 1.0 - self.p_left

    def amplification(self, n_cs: int) -> float:
        """A(N_cs) = min(1 + a * N_cs, a_max) (Eq. 1)."""
        return min(1.0 + self.config.a * n_cs, self.config.a_max)

    def reset(self) -> None:
        """Forget all stress: counters to 0, p_left = p_right = 0.5."""
        self.n_cs = 0
        self.n_afs = 0
        self.p_left = 0.5
        self.last_turn = 0

    def decide(self, state: RobotState, contact: Contact | None, rng: RandomStream) -> Move:
        """A +-120 deg escape after a contact, else an exploration move."""
        cfg = self.config
        if contact is None:
            self.clean_steps += 1
            if self.clean_steps >= cfg.reset_after_steps:
                self.reset()
            self.last_turn = 0
            return self.walk.explore(state, rng)
        self.clean_steps = 0
        self.n_cs += 1
        if self.last_turn != 0:
            # The avoidance move itself met an obstacle: avoidance failure stress.
            self.n_afs += self.last_turn
            p = self.p_left - cfg.b * self.n_afs
            self.p_left = min(max(p, cfg.p_min), 1.0 - cfg.p_min)
            self.n_cs += abs(self.n_afs)
        turn = 1 if rng.uniform() < self.p_left else -1
        heading = wrap_angle(contact.bearing + turn * math.radians(cfg.turn_deg))
        distance = self.amplification(self.n_cs) * self.walk.step_length(rng)
        self.last_turn = turn
        return Move(heading, distance, avoid=True)
