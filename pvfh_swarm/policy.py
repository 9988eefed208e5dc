"""The public API for policy authors: everything a plugin policy needs, from one module.

A plugin policy subclasses `PolicyBase`, sets `name`, may set `Config` to a
frozen dataclass (fields read from the scenario table `[<name>]`, numbers
bounded with `Annotated[float, Range(...)]`), is built as `cls(walk, config)`
and answers `decide(state, contact, rng) -> Move` from what its own robot
knows: its state, the contact it sensed in the last step (or None) and its own
random stream. It is registered under the entry-point group
`pvfh_swarm.policies` (`ENTRY_POINT_GROUP`), entry-point name = `name`.
docs/PLUGINS.md has the whole story and examples/policy-plugin/ a working one.

    from dataclasses import dataclass
    from typing import Annotated, ClassVar

    from pvfh_swarm.policy import Contact, MetropolisWalk, Move, PolicyBase, RandomStream, Range, RobotState


    @dataclass(frozen=True, slots=True)
    class StraightConfig:
        step_m: Annotated[float, Range(gt=0.0, le=10.0)] = 0.5


    class Straight(PolicyBase):
        name: ClassVar[str] = "straight"
        Config: ClassVar[type[StraightConfig]] = StraightConfig

        def __init__(self, walk: MetropolisWalk, config: StraightConfig) -> None:
            super().__init__(walk)
            self.config = config

        def decide(self, state: RobotState, contact: Contact | None, rng: RandomStream) -> Move:
            if contact is not None:
                return self.back_step(state)
            return Move(state.heading_rad, self.config.step_m, avoid=True)

`WalkConfig` builds a walk in a plugin's own tests (`MetropolisWalk(WalkConfig())`).
With a scenario's ``[comms]`` a policy may also talk: `Move(..., broadcast=b"...")` reaches
the robots in range, whose policies read it next step in `state.inbox` (each a `Message`:
`sender`, `bearing_rad`, `distance_m`, `payload`); docs/PLUGINS.md, "Talking to neighbours".
Only this module's names are the plugin API; the rest of the package may change.
"""

from __future__ import annotations

from pvfh_swarm.agent.policies.base import PolicyBase
from pvfh_swarm.agent.rng import RandomStream
from pvfh_swarm.agent.walk import TWO_PI, Message, MetropolisWalk, Move, RobotState, wrap_angle
from pvfh_swarm.config.fields import Range
from pvfh_swarm.config.policies import ENTRY_POINT_GROUP
from pvfh_swarm.config.scenario import WalkConfig
from pvfh_swarm.protocol.messages import Contact

__all__ = [
    "ENTRY_POINT_GROUP",
    "TWO_PI",
    "Contact",
    "Message",
    "MetropolisWalk",
    "Move",
    "PolicyBase",
    "RandomStream",
    "Range",
    "RobotState",
    "WalkConfig",
    "wrap_angle",
]
