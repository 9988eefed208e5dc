"""Robot-to-robot messages, delivered by the world at the step boundary.

A robot broadcasts with its command for step k (`Command.broadcast`). Once the
world has resolved step k it knows where every robot is; it delivers each
broadcast, in the feedback for step k (`Feedback.inbox`), to every other live
robot within `comms.range_m` of the sender, and with `comms.line_of_sight` only
where no obstacle lies on the segment between them. Each received message says
who sent it, the bearing from the receiver to the sender (world frame, in
[0, 2pi)) and their distance. A receiver gets at most `comms.max_inbox`
messages a step, the nearest first (ties: the lower sender id); a broadcast
over `comms.max_payload` bytes is refused; both are logged as
`broadcast_dropped` events, and neither stops the step (the command itself is
executed). Without a ``[comms]`` table every broadcast is refused that way.

Pure: positions and commands in, feedback and events out, so a run's messages
are the same in process and over Zenoh, message for message.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import msgspec
import numpy as np
from msgspec import UNSET

from pvfh_swarm.config.scenario import CommsConfig
from pvfh_swarm.protocol.messages import Command, Event, Feedback, Received
from pvfh_swarm.world.geometry import Geometry

DROPPED = "broadcast_dropped"
"""The event of a refused broadcast or a message an inbox had no room for."""
TWO_PI = 2.0 * math.pi


def refuse_all(step: int, live: Sequence[int], moves: Sequence[Command | None]) -> list[Event]:
    """A run without ``[comms]``: every broadcast of the step refused, one event each."""
    return [
        Event(step=step, name=DROPPED, robot=r, detail="no [comms] table: this run has no robot-to-robot messages")
        for r, c in zip(live, moves, strict=True)
        if c is not None and c.broadcast is not UNSET
    ]


def comms_of(config: CommsConfig | None, geometry: Geometry) -> Comms | Silent:
    """The delivery of a scenario's ``[comms]`` table, or `Silent` without one."""
    return Silent() if config is None else Comms(config, geometry)


class Silent:
    """A run without ``[comms]``: nothing is delivered, every broadcast is refused (`refuse_all`)."""

    config = None

    def deliver(
        self,
        step: int,
        live: Sequence[int],
        moves: Sequence[Command | None],
        xy: tuple[Sequence[float], Sequence[float]],
        feedbacks: tuple[Feedback, ...],
    ) -> tuple[tuple[Feedback, ...], list[Event]]:
        """The feedback as it is, and an event for each broadcast (see `Comms.deliver`)."""
        return feedbacks, refuse_all(step, live, moves)


class Comms:
    """Delivers a step's broadcasts within range (and line of sight).

    Args:
        config: The scenario's ``[comms]`` table.
        geometry: The field's surfaces (for line of sight).
    """

    def __init__(self, config: CommsConfig, geometry: Geometry) -> None:
        self.config = config
        self.geometry = geometry

    def deliver(
        self,
        step: int,
        live: Sequence[int],
        moves: Sequence[Command | None],
        xy: tuple[Sequence[float], Sequence[float]],
        feedbacks: tuple[Feedback, ...],
    ) -> tuple[tuple[Feedback, ...], list[Event]]:
        """The step's feedback with each robot's inbox, and the events of what was dropped.

        Args:
            step: The step just resolved.
            live: The live robots, in the order of `moves`, `xy` and `feedbacks`.
            moves: Each one's command for the step (None: it sent none).
            xy: Their positions after the step (x list, y list).
            feedbacks: Their feedback for the step, without messages.
        """
        events: list[Event] = []
        senders: list[tuple[int, bytes]] = []
        for j, c in enumerate(moves):
            if c is None or c.broadcast is UNSET:
                continue
            if len(c.broadcast) > self.config.max_payload:
                size, most = len(c.broadcast), self.config.max_payload
                detail = f"a broadcast of {size} bytes, over comms.max_payload = {most}: refused"
                events.append(Event(step=step, name=DROPPED, robot=live[j], detail=detail, value=float(size)))
                continue
            senders.append((j, c.broadcast))
        if not senders:
            return feedbacks, events
        inbox = self._inboxes(live, senders, np.asarray(xy[0], dtype=np.float64), np.asarray(xy[1], dtype=np.float64))
        out = list(feedbacks)
        most = self.config.max_inbox
        for j in sorted(inbox):
            got = sorted(inbox[j], key=lambda m: (m.distance, m.sender))
            if len(got) > most:
                detail = f"{len(got)} messages for an inbox of comms.max_inbox = {most}: the farthest dropped"
                events.append(
                    Event(step=step, name=DROPPED, robot=live[j], detail=detail, value=float(len(got) - most))
                )
                got = got[:most]
            out[j] = msgspec.structs.replace(out[j], inbox=tuple(got))
        return tuple(out), events

    def _inboxes(
        self, live: Sequence[int], senders: list[tuple[int, bytes]], x: np.ndarray, y: np.ndarray
    ) -> dict[int, list[Received]]:
        """Per receiver (index into `live`), the messages that reach it."""
        reach = self.config.range_m
        inbox: dict[int, list[Received]] = {}
        for j, payload in senders:
            dx, dy = x - x[j], y - y[j]
            dist = np.hypot(dx, dy)
            near = dist <= reach
            near[j] = False
            idx = near.nonzero()[0]
            if not idx.shape[0]:
                continue
            if self.config.line_of_sight:
                idx = idx[self._visible(float(x[j]), float(y[j]), dx[idx], dy[idx], dist[idx])]
            sender = live[j]
            for i in idx.tolist():
                bearing = math.atan2(-float(dy[i]), -float(dx[i])) % TWO_PI  # receiver to sender
                inbox.setdefault(i, []).append(
                    Received(sender=sender, bearing=bearing, distance=float(dist[i]), payload=payload)
                )
        return inbox

    def _visible(self, sx: float, sy: float, dx: np.ndarray, dy: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """Which receivers the segment from the sender reaches without meeting a wall or an obstacle."""
        k = dist.shape[0]
        cast = self.geometry.cast(np.full(k, sx), np.full(k, sy), np.arctan2(dy, dx), dist)
        return ~cast.hit
