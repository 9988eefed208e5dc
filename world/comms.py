"""Robot-to-robot messages, delivered by the world at the step boundary.

A robot broadcasts with its command for step k (`Command.broadcast`, from its answer). Once the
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
CHUNK = 512
"""Receivers per block of the receivers x senders matrix (bounds memory for thousands of robots)."""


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
        out = list(feedbacks)
        most = self.config.max_inbox
        for i, got, total in self._inboxes(live, senders, np.asarray(xy[0], np.float64), np.asarray(xy[1], np.float64)):
            if total > most:
                detail = f"{total} messages for an inbox of comms.max_inbox = {most}: the farthest dropped"
                events.append(Event(step=step, name=DROPPED, robot=live[i], detail=detail, value=float(total - most)))
            out[i] = msgspec.structs.replace(out[i], inbox=got)
        return tuple(out), events

    def _inboxes(
        self, live: Sequence[int], senders: list[tuple[int, bytes]], x: np.ndarray, y: np.ndarray
    ) -> list[tuple[int, tuple[Received, ...], int]]:
        """Per receiver (index into `live`, in order) that any message reaches: its inbox, and how many reached it.

        The inbox is the nearest `max_inbox` messages, nearest first.

        A matrix of receivers x senders, `CHUNK` receivers at a time: the nearest first, ties to the
        lower sender id (the senders are in id order, and the sort is stable).
        """
        src = np.fromiter((j for j, _ in senders), np.intp, len(senders))
        out: list[tuple[int, tuple[Received, ...], int]] = []
        most = self.config.max_inbox
        for lo in range(0, x.shape[0], CHUNK):
            rows = np.arange(lo, min(lo + CHUNK, x.shape[0]))
            dx = x[src][None, :] - x[rows][:, None]  # receiver to sender
            dy = y[src][None, :] - y[rows][:, None]
            dist = np.hypot(dx, dy)
            near = (dist <= self.config.range_m) & (rows[:, None] != src[None, :])  # not to itself
            if self.config.line_of_sight and near.any():
                ri, si = near.nonzero()
                heading = np.arctan2(-dy[ri, si], -dx[ri, si])  # sender to receiver
                near[ri, si] = ~self.geometry.cast(x[src[si]], y[src[si]], heading, dist[ri, si]).hit
            ri, si = near.nonzero()
            if not ri.shape[0]:
                continue
            d = dist[ri, si]
            order = np.lexsort((si, d, ri))  # by receiver, then nearest, then lower sender
            ri, si, d = ri[order], si[order], d[order]
            counts = np.bincount(ri, minlength=rows.shape[0])
            firsts = np.cumsum(counts) - counts
            keep = np.arange(ri.shape[0]) - np.repeat(firsts, counts) < most
            ri, si, d = ri[keep], si[keep], d[keep]
            bearing = np.arctan2(dy[ri, si], dx[ri, si]) % TWO_PI
            msgs = [
                Received(sender=live[senders[c][0]], bearing=b, distance=e, payload=senders[c][1])
                for c, b, e in zip(si.tolist(), bearing.tolist(), d.tolist(), strict=True)
            ]
            at = 0
            for k in counts.nonzero()[0].tolist():
                n = min(int(counts[k]), most)
                out.append((lo + k, tuple(msgs[at : at + n]), int(counts[k])))
                at += n
        return out
