"""`none`: no obstacle avoidance; every step is the plain exploration candidate.

The paper's "absence of the obstacle avoidance approach" (Sec. III-B).
"""

from __future__ import annotations

from typing import ClassVar

from pvfh_swarm.agent.policies.base import PolicyBase
from pvfh_swarm.agent.rng import RandomStream
from pvfh_swarm.agent.walk import MetropolisWalk, Move, RobotState
from pvfh_swarm.config.policies import NoneConfig
from pvfh_swarm.protocol.messages import Contact


class NoAvoidance(PolicyBase):
    """Ignores contacts: the robot just keeps drawing exploration moves."""

    name: ClassVar[str] = "none"

    def __init__(self, walk: MetropolisWalk, config: NoneConfig | None = None) -> None:
        super().__init__(walk)
        self.config = config or NoneConfig()

    def decide(self, state: RobotState, contact: Contact | None, rng: RandomStream) -> Move:
        """The plain exploration candidate, contact or not."""
        del contact
        return self.walk.explore(state, rng)
