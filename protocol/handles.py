"""Declarations and their lifetimes, shared by every `Bus` implementation.

A `Handle` undeclares once; a `Gate` keeps a callback from running once its
handle is closed (waiting for one that is running); a `HandleSet` closes every
handle of a bus when the bus closes, tokens last.
"""

from __future__ import annotations

import itertools
import logging
import threading
from collections.abc import Callable
from types import TracebackType
from typing import Self

_LOG = logging.getLogger("pvfh_swarm.protocol.bus")


class BusClosedError(RuntimeError):
    """An operation on a bus that has been closed."""


def call_logged(what: str, fn: Callable[..., object], *args: object) -> None:
    """Call `fn(*args)`, logging (not raising) any exception it raises; `what` names it."""
    try:
        fn(*args)
    except Exception:
        _LOG.exception("%s raised", what)


class Handle:
    """A declared subscriber, token, watcher, queryable or timer; `close()` undeclares it.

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


class Gate:
    """Guards a callback so that none runs once its handle is closed.

    `call` runs the callback under a re-entrant lock; `shut` takes the same lock,
    so it waits for a running callback (unless called from inside it, on the
    same thread) and once it returns no callback starts.
    """

    __slots__ = ("_lock", "open")

    def __init__(self) -> None:
        """A gate, open."""
        self._lock = threading.RLock()
        self.open = True

    def call(self, what: str, fn: Callable[..., object], *args: object) -> None:
        """Run `fn(*args)` (exceptions logged) if the gate is still open."""
        with self._lock:
            if self.open:
                call_logged(what, fn, *args)

    def shut(self) -> None:
        """Close the gate, waiting for a callback running on another thread."""
        with self._lock:
            self.open = False


class HandleSet:
    """The handles of one bus, so that closing the bus closes them all. Thread-safe."""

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
