"""`sharecontacts`: share contact points with the robots in range, steer away from those reported.

Each step a robot broadcasts (`Move.broadcast`) the last `share` contact points it
met itself, as little-endian float32 pairs (8 bytes a point). The world delivers
them to the robots within the scenario's `comms.range_m`; each robot remembers the
last `memory` points it met or heard of (`RobotState.inbox`). On a contact it
steps back (the paper's back-step). Otherwise it takes the exploration walk's move,
redrawn up to `tries` times while its segment passes within `clearance_m` of a
remembered point; if every draw does, it heads straight away from the nearest such
point (an avoidance move of a Rayleigh step).

Everything comes from `pvfh_swarm.policy`, the plugin API; the entry point in
pyproject.toml (`sharecontacts = "pvfh_sharecontacts:ShareContacts"`) names it.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from dataclasses import dataclass
from typing import Annotated, ClassVar

from pvfh_swarm.policy import Contact, MetropolisWalk, Move, PolicyBase, RandomStream, Range, RobotState, wrap_angle

__all__ = ["ShareConfig", "ShareContacts", "pack_points", "unpack_points"]

POINT = struct.Struct("<ff")
"""One contact point on the wire: x, y (m), little-endian float32."""


def pack_points(points: list[tuple[float, float]]) -> bytes:
    """The broadcast of `points`."""
    return b"".join(POINT.pack(x, y) for x, y in points)


def unpack_points(payload: bytes) -> list[tuple[float, float]]:
    """The points of a broadcast; [] for anything that is not whole finite points (another policy's bytes)."""
    if len(payload) % POINT.size:
        return []
    points = [POINT.unpack_from(payload, i) for i in range(0, len(payload), POINT.size)]
    return [(x, y) for x, y in points if math.isfinite(x) and math.isfinite(y)]


@dataclass(frozen=True, slots=True)
class ShareConfig:
    """Parameters (scenario table `[sharecontacts]`)."""

    share: Annotated[int, Range(ge=0, le=32)] = 8
    """Own latest contact points broadcast each step (0: listen only)."""
    memory: Annotated[int, Range(ge=1, le=1024)] = 64
    """Points remembered, own and heard (the oldest forgotten first)."""
    clearance_m: Annotated[float, Range(gt=0.0, le=10.0)] = 0.5
    """An exploration move passing closer than this to a remembered point is redrawn."""
    tries: Annotated[int, Range(ge=0, le=20)] = 4
    """Redraws before heading away from the point."""


class ShareContacts(PolicyBase):
    """Back-step on a contact; explore clear of the contact points it met or heard of."""

    name: ClassVar[str] = "sharecontacts"
    Config: ClassVar[type[ShareConfig]] = ShareConfig

    def __init__(self, walk: MetropolisWalk, config: ShareConfig) -> None:
        super().__init__(walk)
        self.config = config
        self.own: deque[tuple[float, float]] = deque(maxlen=max(1, config.share))
        """The latest contact points it met itself (what it broadcasts)."""
        self.known: deque[tuple[float, float]] = deque(maxlen=config.memory)
        """Every point it remembers, own and heard of."""

    def decide(self, state: RobotState, contact: Contact | None, rng: RandomStream) -> Move:
        for message in state.inbox:
            self.known.extend(unpack_points(message.payload))
        if contact is not None:
            self.own.append((contact.x, contact.y))
            self.known.append((contact.x, contact.y))
            move = self.back_step(state)
        else:
            move = self._clear_move(state, rng)
        said = pack_points(list(self.own)) if self.config.share and self.own else None
        return Move(move.heading_rad, move.distance_m, move.avoid, broadcast=said)

    def _clear_move(self, state: RobotState, rng: RandomStream) -> Move:
        move = self.walk.explore(state, rng)
        for _ in range(self.config.tries):
            if self._in_the_way(state, move) is None:
                return move
            move = self.walk.explore(state, rng)
        point = self._in_the_way(state, move)
        if point is None:
            return move
        away = wrap_angle(math.atan2(state.y_m - point[1], state.x_m - point[0]))
        return Move(away, self.walk.step_length(rng), avoid=True)

    def _in_the_way(self, state: RobotState, move: Move) -> tuple[float, float] | None:
        """The remembered point nearest the robot among those within `clearance_m` of the move's segment."""
        if move.distance_m <= 0.0:
            return None
        ux, uy = math.cos(move.heading_rad), math.sin(move.heading_rad)
        best: tuple[float, tuple[float, float]] | None = None
        for px, py in self.known:
            dx, dy = px - state.x_m, py - state.y_m
            along = min(max(dx * ux + dy * uy, 0.0), move.distance_m)
            if math.hypot(dx - along * ux, dy - along * uy) < self.config.clearance_m:
                d = math.hypot(dx, dy)
                if best is None or d < best[0]:
                    best = (d, (px, py))
        return None if best is None else best[1]
