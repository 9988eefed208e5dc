"""The one interface every obstacle-avoidance policy implements.

A policy sees only its robot's own state, the contact the robot sensed in the
last step (or None) and the robot's own random stream; it never sees the
world's map. It returns the next `Move`. Policies are small classes with a
typed, frozen config whose defaults are docs/MODEL.md's.
"""

from __future__ import annotations

import math
from typing import ClassVar, Protocol

import msgspec

from pvfh_swarm.agent.rng import RandomStream
from pvfh_swarm.agent.walk import MetropolisWalk, Move, RobotState, wrap_angle
from pvfh_swarm.protocol.messages import Contact


class PolicyEvent(msgspec.Struct, frozen=True):
    """Something a policy wants logged (e.g. p-VFH's histogram reset)."""

    name: str
    detail: str = ""


class Policy(Protocol):
    """An obstacle-avoidance policy on top of the exploration walk."""

    name: ClassVar[str]

    def decide(self, state: RobotState, contact: Contact | None, rng: RandomStream) -> Move:
        """The next move, given the robot's state and last step's contact."""
        ...

    def drain_events(self) -> list[PolicyEvent]:
        """Events since the last call (and forget them)."""
        ...


class PolicyBase:
    """Shared plumbing: the walk, an event list, the back-step move."""

    name: ClassVar[str] = ""

    def __init__(self, walk: MetropolisWalk) -> None:
        self.walk = walk
        self._events: list[PolicyEvent] = []

    def decide(self, state: RobotState, contact: Contact | None, rng: RandomStream) -> Move:
        """The next move; every policy overrides this."""
        raise NotImplementedError

    def drain_events(self) -> list[PolicyEvent]:
        """Events since the last call (and forget them)."""
        out, self._events = self._events, []
        return out

    @staticmethod
    def back_step(state: RobotState) -> Move:
        """Opposite to the contacted step's heading (theta + pi), same distance."""
        last = state.last_move
        if last is None:
            return Move(wrap_angle(state.heading_rad + math.pi), 0.0, avoid=True)
        return Move(wrap_angle(last.heading_rad + math.pi), last.distance_m, avoid=True)
