"""`backstep` (Sec. V): after a contact, go back the way you came.

"When the robot encounters an obstacle, it moves in the opposite direction of
the movement direction at that step. After that, it returns to normal
exploration behavior."
"""

from __future__ import annotations

from typing import ClassVar

from pvfh_swarm.agent.policies.base import PolicyBase
from pvfh_swarm.agent.rng import RandomStream
from pvfh_swarm.agent.walk import MetropolisWalk, Move, RobotState
from pvfh_swarm.config.policies import BackstepConfig
from pvfh_swarm.protocol.messages import Contact


class BackStep(PolicyBase):
    """theta + pi, same distance, after a contact; exploration otherwise."""

    name: ClassVar[str] = "backstep"

    def __init__(self, walk: MetropolisWalk, config: BackstepConfig | None = None) -> None:
        super().__init__(walk)
        self.config = config or BackstepConfig()

    def decide(self, state: RobotState, contact: Contact | None, rng: RandomStream) -> Move:
        """Back step after a contact, else an exploration move."""
        if contact is not None:
            return self.back_step(state)
        return self.walk.explore(state, rng)
