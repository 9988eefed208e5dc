"""What the world takes from a robot's pose key: its answer's command, or the robot's own word that it is lost.

Every payload is checked before the world acts on it: it must decode as an `Answer` (the robot's
pose and its command for the next step, protocol version 4; the command is what the world takes)
or as a `robot_lost` `Event`: an agent whose policy made a move outside the contract says so in place of
its command, docs/PLUGINS.md), the robot in its key must be one of the run's, the message's robot
that one, and the command's distance at most the world's limit (the field's diagonal). Anything else
is refused, never silently: counted, published as a `message_dropped` event (a warning in the
live view and the log; at most `MAX_DROP_EVENTS_PER_STEP` a step) and logged at warning level,
at most a few lines an interval (`RateLimitedLog`) so that a flood cannot fill a disk.

Not thread-safe on its own: the world node calls it under its lock.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from pvfh_swarm.logs import RateLimitedLog
from pvfh_swarm.protocol import codec, keys
from pvfh_swarm.protocol.bus import Bus
from pvfh_swarm.protocol.codec import DecodeError
from pvfh_swarm.protocol.messages import Command, Event

_LOG = logging.getLogger("pvfh_swarm.world")

MAX_DROP_EVENTS_PER_STEP = 20
"""Dropped-message events published per step; more are only counted (no amplification)."""


class Intake:
    """The checks on what arrives on the robots' pose keys, and the count of what they refused.

    Args:
        bus: The world's bus (its clock, for the log's intervals and the robots' last-seen times).
        expected: The run's robot ids.
        limit_m: The longest distance a command may ask for.
        publish_event: Publishes one world event (a `message_dropped`).
    """

    def __init__(
        self, bus: Bus, expected: frozenset[int], limit_m: float, publish_event: Callable[[Event], None]
    ) -> None:
        self.bus = bus
        self.expected = expected
        self.limit_m = limit_m
        self.publish_event = publish_event
        self.dropped = 0
        """Payloads refused since the start."""
        self.drops_this_step = 0
        """Payloads refused since the last step was resolved (`new_step` resets it)."""
        self.last_seen_s: dict[int, float] = {}
        """When each robot's last valid message came (bus time)."""
        self._log = RateLimitedLog(_LOG, logging.WARNING, bus.now)

    def new_step(self) -> None:
        """A step was resolved: up to `MAX_DROP_EVENTS_PER_STEP` events again."""
        self.drops_this_step = 0

    def flush(self) -> None:
        """Log how many drop lines were left out since the last one (the run is over)."""
        self._log.flush()

    def drop(self, key: str, reason: str, step: int) -> None:
        """Count, log and publish a refused message (`step`: the world's current step)."""
        self.dropped += 1
        self.drops_this_step += 1
        self._log.log("dropped message on %s: %s", key, reason)
        if self.drops_this_step <= MAX_DROP_EVENTS_PER_STEP:
            self.publish_event(Event(step=step, name="message_dropped", detail=f"{key}: {reason}"[:500]))

    def take(self, key: str, payload: bytes, step: int) -> Command | Event | None:
        """The command in the answer in `payload`, or a robot's `robot_lost` Event; None if it was refused (dropped)."""
        try:
            msg: Command | Event = codec.ANSWER.decode(payload).command()
        except DecodeError as exc:
            try:  # only a payload that is no answer is tried as the robot's own loss
                msg = codec.EVENT.decode(payload)
            except DecodeError:
                self.drop(key, str(exc), step)
                return None
        if not self._from_its_robot(key, msg, step):
            return None
        if isinstance(msg, Event) and msg.name != "robot_lost":
            self.drop(key, f"event {msg.name!r} on a pose key (only robot_lost)", step)
            return None
        if isinstance(msg, Command) and not msg.distance <= self.limit_m:
            self.drop(key, f"command distance {msg.distance!r} m outside [0, {self.limit_m:.3f}] m", step)
            return None
        return msg

    def _from_its_robot(self, key: str, msg: Command | Event, step: int) -> bool:
        """Whether the key names one of the run's robots and `msg` is that robot's (else dropped)."""
        parsed = keys.parse(key)  # cached: a run has few keys
        robot = parsed.robot if parsed is not None else None
        if robot is None or robot not in self.expected:
            self.drop(key, f"robot id in key {robot!r} is not one of this run's robots", step)
            return False
        if msg.robot != robot:
            self.drop(key, f"message robot {msg.robot} does not match the key's robot {robot}", step)
            return False
        self.last_seen_s[robot] = self.bus.now()
        return True
