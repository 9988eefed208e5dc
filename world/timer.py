"""A node's one timer: setting it replaces the last; it runs under the node's lock unless replaced."""

from __future__ import annotations

import threading
from collections.abc import Callable

from pvfh_swarm.protocol.bus import Bus, Handle


class NodeTimer:
    """The one pending timer of a node (the world's join timeout, step timer or pace), on the bus's clock.

    Args:
        bus: Whose `call_later` runs it.
        lock: The node's lock: the timer's call runs holding it; `set`, `keep_or_set` and
            `cancel` are called holding it.
    """

    def __init__(self, bus: Bus, lock: threading.Lock) -> None:
        self.bus = bus
        self.lock = lock
        self.handle: Handle | None = None
        self.due_s = 0.0
        self.fn: Callable[[], None] | None = None

    def set(self, delay_s: float, fn: Callable[[], None]) -> None:
        """Run `fn` after `delay_s`, in place of the timer pending (cancelled)."""
        self.cancel()
        box: list[Handle] = []

        def fire() -> None:
            with self.lock:
                if self.handle is box[0]:  # not replaced while it waited for the lock
                    self.handle = None
                    fn()

        box.append(self.bus.call_later(delay_s, fire))
        self.handle, self.due_s, self.fn = box[0], self.bus.now() + delay_s, fn

    def keep_or_set(self, delay_s: float, fn: Callable[[], None]) -> None:
        """`set`, unless a timer for `fn` due no later is pending: `fn` must then find nothing due and re-arm.

        The world's step timer: kept from step to step, it makes and cancels no timer a step (and
        wakes no timer thread) on the step's critical path.
        """
        if self.handle is None or self.fn != fn or self.due_s > self.bus.now() + delay_s:
            self.set(delay_s, fn)

    def cancel(self) -> None:
        """Cancel the pending timer, if any (never waits: a firing one may be waiting for the lock)."""
        if self.handle is not None:
            self.handle.close()
            self.handle = None
