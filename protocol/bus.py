"""The transport seam: a tiny `Bus` interface and its in-process twin.

Every process adapter (world, agent, recorder, orchestrator) talks to the others
through a `Bus`: publish/subscribe on key expressions, liveliness tokens, and one
query/reply pair. `protocol.zenoh_bus.ZenohBus` implements it over Zenoh;
`InMemoryBus` implements it inside one process, for tests and for single-process
runs. Both pass the same conformance suite (`tests/test_bus_conformance.py`).

Semantics shared by every implementation:

- Keys are Zenoh key expressions: chunks separated by `/`; in expressions, a
  `*` chunk matches exactly one chunk and a `**` chunk matches zero or more
  (`a/**` matches `a`). Publish, token and serve keys must be concrete (no
  wildcard). `$*`, `@` chunks, `#` and `?` are rejected with `InvalidKeyExpr`.
- A publish reaches every matching subscriber on every bus of the network,
  including the publisher's own bus; samples from one publisher arrive in the
  order they were published.
- Callbacks run on a bus thread, never on the thread that published or
  declared (so a node may publish while holding a lock its callbacks take).
  One declaration's callbacks run one at a time; they must not block for
  long. An exception in a callback is logged and swallowed; it never reaches
  the publisher.
- After `Handle.close()` returns, its callback is not running and will not be
  called again: close waits for a running callback (unless called from inside
  it), so do not close a handle while holding a lock its callback needs.
- `watch_tokens` first reports the tokens alive at declaration, then later
  joins and leaves. Tokens are aggregated by key: a key joins when its first
  token appears and leaves when its last one goes (undeclared, its bus closed,
  or its process gone).
- Using a closed bus raises `BusClosedError`; `close()` is idempotent.
"""

from __future__ import annotations

import collections
import functools
import itertools
import logging
import queue
import re
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Self

_LOG = logging.getLogger(__name__)

SampleCallback = Callable[[str, bytes], None]
"""Called with the concrete key and the payload of a received sample."""
TokenCallback = Callable[[str], None]
"""Called with the concrete key of a liveliness token that joined or left."""
QueryHandler = Callable[[], bytes]
"""Returns the reply payload of a queryable."""


class InvalidKeyExpr(ValueError):
    """A key or key expression that the bus does not accept."""


class BusClosedError(RuntimeError):
    """An operation on a bus that has been closed."""


def check_key_expr(key_expr: str) -> str:
    """Return `key_expr` if it is a valid key expression (wildcards allowed), else raise.

    Raises:
        InvalidKeyExpr: Naming what is wrong with it.
    """
    if not isinstance(key_expr, str) or not key_expr:
        raise InvalidKeyExpr(f"key expression {key_expr!r} must be a non-empty string")
    chunks = key_expr.split("/")
    for i, chunk in enumerate(chunks):
        if not chunk:
            raise InvalidKeyExpr(f"key expression {key_expr!r} has an empty chunk")
        if any(c in chunk for c in "#?$"):
            raise InvalidKeyExpr(f"key expression {key_expr!r}: '#', '?' and '$' are not allowed")
        if chunk.startswith("@"):
            raise InvalidKeyExpr(f"key expression {key_expr!r}: verbatim '@' chunks are not supported")
        if "*" in chunk and chunk not in ("*", "**"):
            raise InvalidKeyExpr(f"key expression {key_expr!r}: '*' must be a whole chunk, '*' or '**'")
        if chunk == "**" and i + 1 < len(chunks) and chunks[i + 1] in ("*", "**"):
            # Zenoh only accepts the canonical form of such runs.
            raise InvalidKeyExpr(f"key expression {key_expr!r}: write '*/**' for '**/*' and '**' for '**/**'")
    return key_expr


def check_key(key: str) -> str:
    """Return `key` if it is a valid concrete key (no wildcards), else raise.

    Raises:
        InvalidKeyExpr: Naming what is wrong with it.
    """
    check_key_expr(key)
    if "*" in key:
        raise InvalidKeyExpr(f"key {key!r} must be concrete (no '*')")
    return key


@functools.lru_cache(maxsize=1024)
def _pattern(key_expr: str) -> re.Pattern[str]:
    # Matched against "/" + key so that every chunk, `**`'s zero or more
    # included, is a run of "/chunk" pieces.
    parts = []
    for chunk in check_key_expr(key_expr).split("/"):
        if chunk == "**":
            parts.append("(?:/[^/]+)*")
        elif chunk == "*":
            parts.append("/[^/]+")
        else:
            parts.append("/" + re.escape(chunk))
    return re.compile("".join(parts))


def key_matches(key_expr: str, key: str) -> bool:
    """Whether the concrete `key` is matched by `key_expr` (Zenoh `*` / `**` semantics)."""
    return _pattern(key_expr).fullmatch("/" + key) is not None


def call_logged(what: str, fn: Callable[..., object], *args: object) -> None:
    """Call `fn(*args)`, logging (not raising) any exception it raises; `what` names it."""
    try:
        fn(*args)
    except Exception:
        _LOG.exception("%s raised", what)


class Handle:
    """A declared subscriber, token, watcher or queryable; `close()` undeclares it.

    Thread-safe and idempotent. Also a context manager.
    """

    __slots__ = ("_close", "_closed", "_lock")

    def __init__(self, close: Callable[[], None]) -> None:
        """Wrap `close`, which runs at most once, on the first `close()`."""
        self._close = close
        self._closed = False
        self._lock = threading.Lock()

    @property
    def closed(self) -> bool:
        """Whether `close()` has been called."""
        return self._closed

    def close(self) -> None:
        """Undeclare; later calls do nothing."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class Bus(ABC):
    """A connection to the bus: pub/sub, liveliness tokens and query/reply.

    Thread-safe. A context manager that closes itself on exit. See the module
    docstring for the semantics every implementation guarantees.
    """

    @abstractmethod
    def publish(self, key: str, payload: bytes) -> None:
        """Send `payload` to every subscriber whose key expression matches `key`.

        Raises:
            InvalidKeyExpr: `key` is not a concrete key.
            BusClosedError: The bus is closed.
        """

    @abstractmethod
    def subscribe(self, key_expr: str, callback: SampleCallback) -> Handle:
        """Call `callback(key, payload)` for every sample published on a key matching `key_expr`."""

    @abstractmethod
    def declare_token(self, key: str) -> Handle:
        """Declare a liveliness token on the concrete `key`, alive until closed or the bus goes."""

    @abstractmethod
    def watch_tokens(self, key_expr: str, on_join: TokenCallback, on_leave: TokenCallback) -> Handle:
        """Report tokens matching `key_expr`: those alive now, then every later join and leave."""

    @abstractmethod
    def serve(self, key: str, handler: QueryHandler) -> Handle:
        """Answer queries on the concrete `key` with `handler()` (called on a bus thread)."""

    @abstractmethod
    def query(self, key: str, timeout_s: float) -> bytes | None:
        """Return the first reply of a queryable matching `key`, or None on timeout or no replier."""

    @abstractmethod
    def close(self) -> None:
        """Close every handle of this bus (its tokens leave) and disconnect. Idempotent."""

    @property
    @abstractmethod
    def closed(self) -> bool:
        """Whether `close()` has been called."""

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class Gate:
    """Guards a callback so that none runs once its handle is closed.

    `call` runs the callback under a re-entrant lock; `shut` takes the same lock,
    so it waits for a running callback (unless called from inside it, on the
    same thread) and once it returns no callback starts.
    """

    __slots__ = ("_lock", "_open")

    def __init__(self) -> None:
        """A gate, open."""
        self._lock = threading.RLock()
        self._open = True

    def call(self, what: str, fn: Callable[..., object], *args: object) -> None:
        """Run `fn(*args)` (exceptions logged) if the gate is still open."""
        with self._lock:
            if self._open:
                call_logged(what, fn, *args)

    def shut(self) -> None:
        """Close the gate, waiting for a callback running on another thread."""
        with self._lock:
            self._open = False


class HandleSet:
    """The handles of one bus, so that closing the bus closes them all.

    Thread-safe; shared by the `Bus` implementations.
    """

    def __init__(self) -> None:
        """An empty, open set."""
        self._lock = threading.Lock()
        self._handles: dict[int, tuple[bool, Handle]] = {}
        self._ids = itertools.count()
        self._closed = False

    @property
    def closed(self) -> bool:
        """Whether `close_all()` has been called."""
        return self._closed

    def check_open(self) -> None:
        """Raise `BusClosedError` if the set is closed."""
        if self._closed:
            raise BusClosedError("the bus is closed")

    def track(self, undeclare: Callable[[], None], *, token: bool = False) -> Handle:
        """A `Handle` that runs `undeclare` once, on its own close or on `close_all`.

        If the set is already closed, `undeclare` runs now and BusClosedError is raised.
        """
        with self._lock:
            closed = self._closed
            if not closed:
                handle_id = next(self._ids)

                def close() -> None:
                    with self._lock:
                        self._handles.pop(handle_id, None)
                    undeclare()

                handle = Handle(close)
                self._handles[handle_id] = (token, handle)
        if closed:  # lost a race with close_all: do not leak the declaration
            undeclare()
            raise BusClosedError("the bus is closed")
        return handle

    def close_all(self) -> bool:
        """Close every handle, tokens last; return False if already closed."""
        with self._lock:
            if self._closed:
                return False
            self._closed = True
            entries = sorted(self._handles.values(), key=lambda entry: entry[0])
        for _, handle in entries:
            handle.close()
        return True


# --------------------------------------------------------------------------- in memory


@dataclass(eq=False, slots=True)
class _Entry:
    """One declaration on the network: a subscriber, token, watcher or queryable."""

    key: str
    callbacks: tuple[Callable[..., object], ...] = ()
    gate: Gate = field(default_factory=Gate)

    def job(self, what: str, index: int, *args: object) -> Callable[[], None]:
        """A job that calls `callbacks[index](*args)` through the gate."""
        return lambda: self.gate.call(what, self.callbacks[index], *args)


class _Worker:
    """The thread that runs a network's callbacks, in the order they were queued."""

    def __init__(self) -> None:
        self.queue: queue.SimpleQueue[Callable[[], None] | None] = queue.SimpleQueue()
        self.thread = threading.Thread(target=self._run, name="in-memory-bus", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while (job := self.queue.get()) is not None:
            job()


class InMemoryNetwork:
    """The medium that connects `InMemoryBus`es in one process.

    Callbacks run on one worker thread per network, in the order their events
    happened (one FIFO for the whole network): like Zenoh, `publish` returns at
    once and callbacks never run on the publisher's thread, so node code that
    publishes while holding its own lock works the same in memory and over
    Zenoh. `drain()` waits until every queued callback has run, for tests that
    want "published means delivered". The worker starts with the first bus and
    stops when the last one closes.
    """

    def __init__(self) -> None:
        """An empty network."""
        self._lock = threading.Lock()
        self._ids = itertools.count()
        self._buses = 0
        self._worker: _Worker | None = None
        self._subscribers: dict[int, _Entry] = {}
        self._tokens: dict[int, _Entry] = {}
        self._token_counts: collections.Counter[str] = collections.Counter()
        self._watchers: dict[int, _Entry] = {}
        self._queryables: dict[int, _Entry] = {}

    def bus(self) -> InMemoryBus:
        """A new bus attached to this network."""
        return InMemoryBus(self)

    def drain(self, timeout_s: float = 5.0) -> None:
        """Wait until every callback queued so far, and every one they queue, has run.

        Raises:
            RuntimeError: Called from a callback (it would wait for itself).
            TimeoutError: Callbacks still pending after `timeout_s`.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                worker = self._worker
            if worker is None:
                return
            if threading.current_thread() is worker.thread:
                raise RuntimeError("drain() called from a bus callback would wait for itself")
            done = threading.Event()
            worker.queue.put(done.set)
            if not done.wait(max(0.0, deadline - time.monotonic())):
                raise TimeoutError(f"bus callbacks still pending after {timeout_s} s")
            if worker.queue.empty():
                return

    # Called by InMemoryBus; every snapshot and its enqueue happen under the
    # lock, so the worker sees events in the order they happened.

    def _attach(self) -> None:
        with self._lock:
            self._buses += 1
            if self._worker is None:
                self._worker = _Worker()

    def _detach(self) -> None:
        with self._lock:
            self._buses -= 1
            if self._buses == 0 and self._worker is not None:
                self._worker.queue.put(None)  # stops after the jobs already queued
                self._worker = None

    def _enqueue(self, jobs: Iterable[Callable[[], None]]) -> None:
        if self._worker is not None:
            for job in jobs:
                self._worker.queue.put(job)

    def _publish(self, key: str, payload: bytes) -> None:
        with self._lock:
            self._enqueue(
                e.job(f"subscriber {e.key!r}", 0, key, payload)
                for e in self._subscribers.values()
                if key_matches(e.key, key)
            )

    def _add(self, table: dict[int, _Entry], entry: _Entry) -> int:
        with self._lock:
            entry_id = next(self._ids)
            table[entry_id] = entry
        return entry_id

    def _remove(self, table: dict[int, _Entry], entry_id: int) -> None:
        with self._lock:
            entry = table.pop(entry_id, None)
        if entry is not None:
            entry.gate.shut()

    def _add_token(self, key: str) -> int:
        with self._lock:
            entry_id = next(self._ids)
            self._tokens[entry_id] = _Entry(key)
            self._token_counts[key] += 1
            if self._token_counts[key] == 1:
                self._enqueue(
                    w.job(f"on_join of {w.key!r}", 0, key) for w in self._watchers.values() if key_matches(w.key, key)
                )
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
                self._enqueue(
                    w.job(f"on_leave of {w.key!r}", 1, key) for w in self._watchers.values() if key_matches(w.key, key)
                )

    def _add_watcher(self, entry: _Entry) -> int:
        with self._lock:
            entry_id = next(self._ids)
            self._watchers[entry_id] = entry
            alive = sorted(k for k in self._token_counts if key_matches(entry.key, k))
            self._enqueue(entry.job(f"on_join of {entry.key!r}", 0, k) for k in alive)
        return entry_id

    def _query(self, key_expr: str, timeout_s: float) -> bytes | None:
        with self._lock:
            targets = [e for e in self._queryables.values() if key_matches(key_expr, e.key)]
        if not targets:
            return None
        replies: list[bytes] = []
        done = threading.Event()

        def ask() -> None:
            # Like Zenoh, handlers run on a thread of the bus, not on the querier's
            # (which may be the worker itself, inside a callback).
            for entry in targets:
                entry.gate.call(f"queryable {entry.key!r}", lambda e=entry: replies.append(bytes(e.callbacks[0]())))
                if replies:
                    break
            done.set()

        threading.Thread(target=ask, name="in-memory-queryable", daemon=True).start()
        done.wait(max(0.0, timeout_s))
        return replies[0] if replies else None


class InMemoryBus(Bus):
    """A `Bus` inside one process: every bus of one `InMemoryNetwork` sees the others.

    Callbacks run on the network's worker thread (see `InMemoryNetwork`); query
    handlers run on a short-lived thread so that `query` honours its timeout.
    """

    def __init__(self, network: InMemoryNetwork | None = None) -> None:
        """Attach to `network` (a private one if None)."""
        self.network = network if network is not None else InMemoryNetwork()
        self._handles = HandleSet()
        self.network._attach()

    @property
    def closed(self) -> bool:
        """Whether `close()` has been called."""
        return self._handles.closed

    def publish(self, key: str, payload: bytes) -> None:
        """See `Bus.publish`."""
        check_key(key)
        self._handles.check_open()
        self.network._publish(key, bytes(payload))

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Handle:
        """See `Bus.subscribe`."""
        check_key_expr(key_expr)
        self._handles.check_open()
        net = self.network
        entry_id = net._add(net._subscribers, _Entry(key_expr, (callback,)))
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

    def query(self, key: str, timeout_s: float) -> bytes | None:
        """See `Bus.query`."""
        check_key_expr(key)
        self._handles.check_open()
        return self.network._query(key, timeout_s)

    def close(self) -> None:
        """See `Bus.close`."""
        if self._handles.close_all():
            self.network._detach()
