"""`InMemoryBus`: the `Bus` inside one process, in real time or in virtual time.

Every bus of one `InMemoryNetwork` sees the others. Publishing, declaring and
closing only queue the callbacks they cause, in the order they happened (one
FIFO for the whole network); a scheduler runs them, with the timers, one at a
time. So, as over Zenoh, a callback never runs inside the `publish` that caused
it, and node code that publishes while holding its own lock works the same.

Two schedulers (httpx's MockTransport is the model: same client code, another
transport):

- real time (`InMemoryNetwork()`): a worker thread runs the queue; timers fire
  on the monotonic clock. For tests of threaded code.
- virtual time (`InMemoryNetwork(virtual_time=True)`): nothing runs until the
  caller drives the network with `run(until=...)` on its own thread; when no
  callback is left to run, the clock jumps to the next timer. A whole run of
  world and agent nodes then takes as long as its computation, deadlines and
  retries included, and is deterministic: the same calls give the same
  callbacks in the same order.
"""

from __future__ import annotations

import collections
import itertools
import logging
import re
import threading
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field

from pvfh_swarm.protocol.bus import (
    Bus,
    QueryHandler,
    ReplyCallback,
    SampleCallback,
    TokenCallback,
    check_key,
    check_key_expr,
    compile_key_expr,
    is_wild,
    key_matches,
)
from pvfh_swarm.protocol.handles import Gate, Handle, HandleSet, call_logged
from pvfh_swarm.protocol.transports.scheduler import Job, ThreadedScheduler, Timer, VirtualScheduler, schedule_timer

_LOG = logging.getLogger("pvfh_swarm.protocol.bus")


@dataclass(eq=False, slots=True)
class _Entry:
    """One declaration on the network: a subscriber, token, watcher or queryable."""

    key: str
    callbacks: tuple[Callable[..., object], ...] = ()
    gate: Gate = field(default_factory=Gate)
    single_threaded: bool = False
    """On a virtual-time network nothing runs concurrently: `deliver` skips the gate's lock."""

    def job(self, what: str, index: int, *args: object) -> Job:
        """A job that calls `callbacks[index](*args)` through the gate."""
        return lambda: self.gate.call(what, self.callbacks[index], *args)

    def deliver(self, key: str, payload: bytes) -> None:
        """Give a sample to the subscriber (exceptions logged), unless it was closed meanwhile."""
        if not self.single_threaded:
            self.gate.call(self.key, self.callbacks[0], key, payload)
        elif self.gate.open:
            try:
                self.callbacks[0](key, payload)
            except Exception:
                _LOG.exception("subscriber %r raised", self.key)


class _Index:
    """Declarations by key expression: exact keys in a dict, wildcard expressions compiled once.

    Finding the declarations that match a concrete key costs one dict lookup
    and one regular-expression match per wildcard declaration (a run has a
    handful: the world's and the observer's), whatever the number of exact
    ones, so a swarm's joins cost time linear in its size.
    """

    def __init__(self) -> None:
        self.entries: dict[int, _Entry] = {}
        """Every declaration by id, in declaration order."""
        self.exact: dict[str, dict[int, _Entry]] = {}
        self.wild: dict[int, tuple[re.Pattern[str], _Entry]] = {}

    def add(self, entry_id: int, entry: _Entry) -> None:
        """Index `entry` under `entry_id` (ids only grow)."""
        self.entries[entry_id] = entry
        if is_wild(entry.key):
            self.wild[entry_id] = (compile_key_expr(entry.key), entry)
        else:
            self.exact.setdefault(entry.key, {})[entry_id] = entry

    def pop(self, entry_id: int) -> _Entry | None:
        """Remove and return the entry of `entry_id` (None if it is not there)."""
        entry = self.entries.pop(entry_id, None)
        if entry is None:
            return None
        if entry_id in self.wild:
            del self.wild[entry_id]
        else:
            same = self.exact[entry.key]
            del same[entry_id]
            if not same:
                del self.exact[entry.key]
        return entry

    def matching(self, key: str) -> list[_Entry]:
        """The entries whose expression matches the concrete `key`, in declaration order."""
        exact = self.exact.get(key)
        slashed = "/" + key
        wild = [(i, e) for i, (pattern, e) in self.wild.items() if pattern.fullmatch(slashed)]
        if not wild:
            return list(exact.values()) if exact else []
        both = sorted([*exact.items(), *wild] if exact else wild, key=lambda item: item[0])
        return [e for _, e in both]


def _keys_matched(key_expr: str, keys: Collection[str]) -> list[str]:
    """Those of the concrete `keys` that `key_expr` matches, in their order."""
    if not is_wild(key_expr):
        return [key_expr] if key_expr in keys else []
    pattern = compile_key_expr(key_expr)
    return [k for k in keys if pattern.fullmatch("/" + k)]


class InMemoryNetwork:
    """The medium that connects `InMemoryBus`es in one process.

    Args:
        virtual_time: Drive the network with `run()` on the caller's thread, on a
            virtual clock (see the module docstring); else a worker thread runs it
            in real time.
    """

    def __init__(self, virtual_time: bool = False) -> None:
        self.virtual_time = virtual_time
        self._sched: VirtualScheduler = VirtualScheduler() if virtual_time else ThreadedScheduler("in-memory-bus")
        self._lock = threading.RLock()
        self._ids = itertools.count()
        self._buses = 0
        self._subscribers = _Index()
        # The subscribers' `deliver` of every key published so far (so also the
        # keys already checked); a declaration or an undeclaration drops only
        # the keys its expression matches.
        self._matches: dict[str, tuple[Callable[[str, bytes], None], ...]] = {}
        self._tokens: dict[int, _Entry] = {}
        self._token_counts: collections.Counter[str] = collections.Counter()
        self._watchers = _Index()
        self._queryables = _Index()

    def bus(self) -> InMemoryBus:
        """A new bus attached to this network."""
        return InMemoryBus(self)

    def now(self) -> float:
        """The network's clock (seconds; virtual, from 0, on a virtual-time network)."""
        return self._sched.now()

    def run(self, until: Callable[[], bool] | None = None, max_virtual_s: float = float("inf")) -> bool:
        """Run a virtual-time network until `until()` holds, nothing is left to run, or the clock passes a bound.

        Args:
            until: The condition to stop at; None runs until nothing is left.
            max_virtual_s: Run no timer due later than this many virtual seconds from now.

        Returns:
            Whether `until()` holds at the end.

        Raises:
            RuntimeError: On a real-time network (its worker runs it).
        """
        return self._sched.run(until, max_virtual_s)

    def drain(self, timeout_s: float = 5.0) -> None:
        """Real time: wait until every callback queued so far (and every one they queue) has run.

        Raises:
            RuntimeError: On a virtual-time network (use `run()`), or called from a bus callback.
            TimeoutError: Callbacks still pending after `timeout_s`.
        """
        sched = self._sched
        if not isinstance(sched, ThreadedScheduler):
            raise RuntimeError("drain() is for a real-time network; drive a virtual one with run()")
        if sched.on_worker():
            raise RuntimeError("drain() called from a bus callback would wait for itself")
        deadline = time.monotonic() + timeout_s
        while True:
            done = threading.Event()
            sched.enqueue([done.set])
            if not done.wait(max(0.0, deadline - time.monotonic())):
                raise TimeoutError(f"bus callbacks still pending after {timeout_s} s")
            with sched.cond:
                if not sched.jobs:
                    return

    # Called by InMemoryBus; every snapshot and its enqueue happen under the
    # lock, so callbacks run in the order their events happened.

    def _attach(self) -> None:
        with self._lock:
            self._buses += 1
            self._sched.start()

    def _detach(self) -> None:
        with self._lock:
            self._buses -= 1
            if self._buses == 0:
                self._sched.stop()

    def _publish(self, key: str, payload: bytes) -> None:
        with self._lock:
            targets = self._matches.get(key)
            if targets is None:
                targets = self._matches[key] = tuple(e.deliver for e in self._subscribers.matching(key))
            if targets:
                self._sched.enqueue_calls([(deliver, key, payload) for deliver in targets])

    def _add(self, index: _Index, entry: _Entry) -> int:
        with self._lock:
            entry_id = next(self._ids)
            index.add(entry_id, entry)
            if index is self._subscribers:
                self._forget_matches(entry.key)
        return entry_id

    def _remove(self, index: _Index, entry_id: int) -> None:
        with self._lock:
            entry = index.pop(entry_id)
            if entry is not None and index is self._subscribers:
                self._forget_matches(entry.key)
        if entry is not None:
            entry.gate.shut()

    def _forget_matches(self, key_expr: str) -> None:
        """Drop the cached subscribers of the keys `key_expr` matches (lock held)."""
        for key in _keys_matched(key_expr, self._matches):
            del self._matches[key]

    def _add_token(self, key: str) -> int:
        with self._lock:
            entry_id = next(self._ids)
            self._tokens[entry_id] = _Entry(key)
            self._token_counts[key] += 1
            if self._token_counts[key] == 1:
                self._sched.enqueue(w.job(f"on_join of {w.key!r}", 0, key) for w in self._watchers.matching(key))
        return entry_id

    def _remove_token(self, entry_id: int) -> None:
        with self._lock:
            entry = self._tokens.pop(entry_id, None)
            if entry is None:
                return
            key = entry.key
            self._token_counts[key] -= 1
            if self._token_counts[key] == 0:
                del self._token_counts[key]
                self._sched.enqueue(w.job(f"on_leave of {w.key!r}", 1, key) for w in self._watchers.matching(key))

    def _add_watcher(self, entry: _Entry) -> int:
        with self._lock:
            entry_id = next(self._ids)
            self._watchers.add(entry_id, entry)
            alive = sorted(_keys_matched(entry.key, self._token_counts))
            self._sched.enqueue(entry.job(f"on_join of {entry.key!r}", 0, k) for k in alive)
        return entry_id

    def _schedule(self, delay_s: float, timer: Timer) -> None:
        with self._lock:
            self._sched.schedule(delay_s, timer)

    def _query(self, key_expr: str, timeout_s: float, on_reply: ReplyCallback) -> None:
        with self._lock:
            targets = [e for e in self._queryables.entries.values() if key_matches(key_expr, e.key)]
        answered = threading.Lock()

        def reply(payload: bytes | None) -> None:
            if answered.acquire(blocking=False):  # the first answer wins; later ones are dropped
                call_logged(f"reply callback of {key_expr!r}", on_reply, payload)

        def ask() -> None:
            got: list[bytes] = []
            for entry in targets:
                entry.gate.call(f"queryable {entry.key!r}", lambda e=entry: got.append(bytes(e.callbacks[0]())))
                if got:
                    break
            reply(got[0] if got else None)

        if not targets:
            self._sched.enqueue([lambda: reply(None)])
        elif self.virtual_time:
            self._sched.enqueue([ask])  # a handler takes no virtual time
        else:
            # Like Zenoh, the handler runs on a thread of its own and a slow one times out.
            self._schedule(timeout_s, Timer(lambda: reply(None)))
            self._sched.enqueue([lambda: threading.Thread(target=ask, name="in-memory-query", daemon=True).start()])


class InMemoryBus(Bus):
    """A `Bus` inside one process: every bus of one `InMemoryNetwork` sees the others."""

    def __init__(self, network: InMemoryNetwork | None = None) -> None:
        """Attach to `network` (a private real-time one if None)."""
        self.network = network if network is not None else InMemoryNetwork()
        self._handles = HandleSet()
        self.network._attach()

    @property
    def closed(self) -> bool:
        """Whether `close()` has been called."""
        return self._handles.closed

    def publish(self, key: str, payload: bytes) -> None:
        """See `Bus.publish`."""
        net = self.network
        if type(key) is not str or key not in net._matches:  # (a key published before was checked then)
            check_key(key)
        self._handles.check_open()
        net._publish(key, bytes(payload))

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Handle:
        """See `Bus.subscribe`."""
        check_key_expr(key_expr)
        self._handles.check_open()
        net = self.network
        entry_id = net._add(net._subscribers, _Entry(key_expr, (callback,), single_threaded=net.virtual_time))
        return self._handles.track(lambda: net._remove(net._subscribers, entry_id))

    def declare_token(self, key: str) -> Handle:
        """See `Bus.declare_token`."""
        check_key(key)
        self._handles.check_open()
        entry_id = self.network._add_token(key)
        return self._handles.track(lambda: self.network._remove_token(entry_id), token=True)

    def watch_tokens(self, key_expr: str, on_join: TokenCallback, on_leave: TokenCallback) -> Handle:
        """See `Bus.watch_tokens`."""
        check_key_expr(key_expr)
        self._handles.check_open()
        net = self.network
        entry_id = net._add_watcher(_Entry(key_expr, (on_join, on_leave)))
        return self._handles.track(lambda: net._remove(net._watchers, entry_id))

    def serve(self, key: str, handler: QueryHandler) -> Handle:
        """See `Bus.serve`."""
        check_key(key)
        self._handles.check_open()
        net = self.network
        entry_id = net._add(net._queryables, _Entry(key, (handler,)))
        return self._handles.track(lambda: net._remove(net._queryables, entry_id))

    def query(self, key: str, timeout_s: float, on_reply: ReplyCallback) -> None:
        """See `Bus.query`."""
        check_key_expr(key)
        self._handles.check_open()
        self.network._query(key, timeout_s, on_reply)

    def now(self) -> float:
        """See `Bus.now`."""
        return self.network.now()

    def call_later(self, delay_s: float, fn: Callable[[], None]) -> Handle:
        """See `Bus.call_later`."""
        return schedule_timer(self._handles, lambda timer: self.network._schedule(delay_s, timer), fn)

    def close(self) -> None:
        """See `Bus.close`."""
        if self._handles.close_all():
            self.network._detach()
