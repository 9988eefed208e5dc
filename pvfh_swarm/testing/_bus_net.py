"""What the bus rules run on: a network of buses from the caller's factory, and an inbox to wait on.

Private to `pvfh_swarm.testing.bus`: the rules (`_bus_pubsub`, `_bus_calls`) take a `Net`
and report a breach by raising `Breach`, which `BusRule` turns into a `BusContractError`
naming the rule.
"""

from __future__ import annotations

import itertools
import os
import threading
import time
from collections.abc import Callable

from pvfh_swarm.protocol.bus import Bus

BusFactory = Callable[[], Bus]
"""Connects one more bus to the network under test; every bus it returns sees the others."""
TIMEOUT_S = 10.0
"""The default upper bound on any wait for a condition; a conforming bus meets each in milliseconds."""
PROBE = b"probe"
"""The payload `Net.probe` publishes until a route exists."""

_RUNS = itertools.count()


class Breach(Exception):
    """Raised by a rule's body; `BusRule` adds the rule's name."""


def expect(condition: object, detail: str) -> None:
    """Raise `Breach(detail)` unless `condition` holds (not `assert`: `python -O` must not skip the checks)."""
    if not condition:
        raise Breach(detail)


def expect_raises(error: type[BaseException], what: str, fn: Callable[[], object]) -> None:
    """Raise `Breach` unless `fn()` raises `error`; `what` names the call."""
    try:
        fn()
    except error:
        return
    except Exception as exc:
        raise Breach(f"{what} raised {exc!r}, not {error.__name__}") from exc
    raise Breach(f"{what} did not raise {error.__name__}")


Item = tuple[object, ...]


class Inbox:
    """Collects callback arguments from bus threads; waits on conditions about them."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self.items: list[Item] = []
        self._cond = threading.Condition()

    def add(self, *args: object) -> None:
        """Record one call (usable as any callback)."""
        with self._cond:
            self.items.append(args)
            self._cond.notify_all()

    def snapshot(self) -> list[Item]:
        """The calls so far."""
        with self._cond:
            return list(self.items)

    def clear(self) -> None:
        """Forget the calls so far."""
        with self._cond:
            self.items.clear()

    def wait_for(self, predicate: Callable[[list[Item]], bool], timeout_s: float | None = None) -> bool:
        """Wait until `predicate(calls)` holds; False if it still does not after `timeout_s` (default: the net's)."""
        limit = self.timeout_s if timeout_s is None else timeout_s
        with self._cond:
            return self._cond.wait_for(lambda: predicate(self.items), limit)

    def wait_contains(self, item: Item, timeout_s: float | None = None) -> bool:
        """Wait until `item` was recorded."""
        return self.wait_for(lambda items: item in items, timeout_s)


class Net:
    """The buses one rule runs on: `a` and `b`, and more from `bus()`, all closed by `close_all()`.

    Every key a rule uses is under a prefix of its own (`key()`), so that rules run one
    after the other on one network do not see each other's samples or tokens.
    """

    def __init__(self, connect: BusFactory, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self.prefix = f"bus-check/{os.getpid()}-{next(_RUNS)}"
        self._connect = connect
        self._buses: list[Bus] = []
        self.a = self.bus()
        try:
            self.b = self.bus()
        except BaseException:
            self.close_all()
            raise

    def key(self, key: str) -> str:
        """`key` under this run's prefix."""
        return f"{self.prefix}/{key}"

    def inbox(self) -> Inbox:
        """An inbox that waits up to this net's timeout."""
        return Inbox(self.timeout_s)

    def bus(self) -> Bus:
        """One more bus on the network (closed by `close_all`)."""
        try:
            bus = self._connect()
        except Exception as exc:
            raise Breach(f"connect() raised {exc!r}") from exc
        expect(isinstance(bus, Bus), f"connect() returned {type(bus).__name__}, not a pvfh_swarm.protocol.bus.Bus")
        self._buses.append(bus)
        return bus

    def close(self, bus: Bus) -> None:
        """`bus.close()`, which must return within the timeout (it runs on a thread of its own)."""
        errors: list[BaseException] = []

        def close() -> None:
            try:
                bus.close()
            except BaseException as exc:
                errors.append(exc)

        thread = threading.Thread(target=close, name="bus-check-close", daemon=True)
        thread.start()
        thread.join(self.timeout_s)
        expect(not thread.is_alive(), f"close() did not return within {self.timeout_s} s")
        if errors:
            raise Breach(f"close() raised {errors[0]!r}") from errors[0]

    def close_all(self) -> None:
        """Close every bus this net made, the last made first."""
        for bus in reversed(self._buses):
            self.close(bus)

    def probe(self, publisher: Bus, key: str, *inboxes: Inbox) -> None:
        """Publish PROBE on `key` until every inbox got one (the routes exist), then clear them.

        A route exists once a subscriber's declaration has propagated: no rule sleeps to
        "wait for discovery", it waits for this.
        """

        def probed(items: list[Item]) -> bool:
            return any(len(item) > 1 and item[1] == PROBE for item in items)

        deadline = time.monotonic() + self.timeout_s
        while pending := [inbox for inbox in inboxes if not probed(inbox.snapshot())]:
            expect(time.monotonic() < deadline, f"no sample on {key!r} reached its subscribers in {self.timeout_s} s")
            publisher.publish(key, PROBE)
            pending[0].wait_for(probed, 0.01)
        for inbox in inboxes:
            inbox.clear()

    def until(self, predicate: Callable[[], bool]) -> bool:
        """Call `predicate` (each call itself waits, e.g. a query) until it holds or the timeout passes."""
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
        return False

    def watch(self, bus: Bus, key_expr: str) -> Inbox:
        """Watch tokens on `bus`; the inbox gets ("join", key) and ("leave", key)."""
        inbox = self.inbox()
        bus.watch_tokens(key_expr, lambda key: inbox.add("join", key), lambda key: inbox.add("leave", key))
        return inbox
