"""The transport seam: a tiny `Bus` interface.

Every node (world, agent, recorder, orchestrator) talks to the others through a
`Bus`: publish/subscribe on key expressions, liveliness tokens, one query/reply
pair, and timers on the bus's own clock. `pvfh_swarm.protocol.transports.zenoh_bus.ZenohBus`
implements it over Zenoh; `pvfh_swarm.protocol.transports.memory.InMemoryBus` inside one
process, in real time (threads) or in virtual time (one thread drives every
node, and time jumps to the next timer when nothing else is left to do). The
rules below ship as checks a transport's own tests call
(`pvfh_swarm.testing.check_bus`, docs/API.md); both real-time buses keep them
(`tests/test_bus_conformance.py`).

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
- `query` never blocks: it calls `on_reply` once, with the first reply or with
  None once `timeout_s` has passed without one (or at once, with no replier).
- Timers (`call_later`) run on a bus thread, like callbacks, at or after their
  time on the bus's clock (`now()`, seconds, monotonic); closing the handle
  cancels a timer that has not started, and never waits for one that is running
  (it may be waiting for a lock the closer holds).
- Using a closed bus raises `BusClosedError`; `close()` is idempotent.
"""

from __future__ import annotations

import functools
import re
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from types import TracebackType
from typing import Self

from pvfh_swarm.protocol.handles import BusClosedError, Handle

__all__ = [
    "Bus",
    "BusClosedError",
    "Handle",
    "InvalidKeyExpr",
    "QueryHandler",
    "ReplyCallback",
    "SampleCallback",
    "TokenCallback",
    "check_key",
    "check_key_expr",
    "compile_key_expr",
    "is_wild",
    "key_matches",
    "query_wait",
]

SampleCallback = Callable[[str, bytes], None]
"""Called with the concrete key and the payload of a received sample."""
TokenCallback = Callable[[str], None]
"""Called with the concrete key of a liveliness token that joined or left."""
QueryHandler = Callable[[], bytes]
"""Returns the reply payload of a queryable."""
ReplyCallback = Callable[[bytes | None], None]
"""Called once with a query's first reply, or None if none came in time."""


class InvalidKeyExpr(ValueError):
    """A key or key expression that the bus does not accept."""


_VALID: set[str] = set()
"""Key expressions already checked (a run uses a few hundred keys, each millions of times)."""
_VALID_MAX = 65536


def check_key_expr(key_expr: str) -> str:
    """Return `key_expr` if it is a valid key expression (wildcards allowed), else raise.

    Raises:
        InvalidKeyExpr: Naming what is wrong with it.
    """
    if isinstance(key_expr, str) and key_expr in _VALID:
        return key_expr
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
    if len(_VALID) < _VALID_MAX:
        _VALID.add(key_expr)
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


def is_wild(key_expr: str) -> bool:
    """Whether `key_expr` has a wildcard chunk (else it matches exactly the key it spells)."""
    return "*" in key_expr


def compile_key_expr(key_expr: str) -> re.Pattern[str]:
    """`key_expr` as a regular expression to `fullmatch` against "/" + a concrete key.

    Compiles every time: callers that match one expression often keep the
    pattern (`key_matches` caches a few).
    """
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


_pattern = functools.lru_cache(maxsize=1024)(compile_key_expr)


def key_matches(key_expr: str, key: str) -> bool:
    """Whether the concrete `key` is matched by `key_expr` (Zenoh `*` / `**` semantics)."""
    return _pattern(key_expr).fullmatch("/" + key) is not None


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
    def query(self, key: str, timeout_s: float, on_reply: ReplyCallback) -> None:
        """Ask the queryables matching `key`; `on_reply` gets the first reply, or None after `timeout_s`."""

    @abstractmethod
    def now(self) -> float:
        """The bus's clock: monotonic seconds (virtual on a virtual-time bus)."""

    @abstractmethod
    def call_later(self, delay_s: float, fn: Callable[[], None]) -> Handle:
        """Run `fn()` on a bus thread once `delay_s` has passed on the bus's clock; close the handle to cancel."""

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


def query_wait(bus: Bus, key: str, timeout_s: float) -> bytes | None:
    """Block until `bus.query` answers: the first reply, or None.

    For code on a thread of its own (tests, tools). Never call it from a bus
    callback, nor on a virtual-time bus (nothing would run while it waits).
    """
    answered = threading.Event()
    box: list[bytes | None] = [None]

    def on_reply(payload: bytes | None) -> None:
        box[0] = payload
        answered.set()

    bus.query(key, timeout_s, on_reply)
    answered.wait(timeout_s + 5.0)
    return box[0]
