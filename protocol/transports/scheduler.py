"""Callback queues and timers: run one at a time, in order, in real or in virtual time.

A scheduler holds a FIFO of jobs and a heap of timers. `ThreadedScheduler`
runs them on a worker thread of its own on the monotonic clock (the real-time
in-memory network, and every `ZenohBus`'s timers); `VirtualScheduler` runs
them on the thread that calls `run`, and when no job is left its clock jumps to
the next timer. A timer is a `Timer`: cancelling it before it runs means it
never does.
"""

from __future__ import annotations

import collections
import heapq
import itertools
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from pvfh_swarm.protocol.handles import Gate, Handle, HandleSet

Job = Callable[[], None]
UNTIL_EVERY = 64
"""How many queued calls a virtual-time `run` makes between two looks at its condition."""
Call = tuple[Callable[[Any, Any], None], Any, Any]
"""A queued call `fn(a, b)`: a sample delivery (a bound `deliver`, key, payload) or a plain job."""


def _job(job: Job, _: None) -> None:
    job()


class Timer:
    """One scheduled call; `cancel()` keeps it from starting.

    Unlike closing a subscription, cancelling never waits for a call that is
    already running: a node cancels its timers while holding its own lock, which
    the running call may be waiting for. Code whose timer may be cancelled while it
    runs checks, under its lock, that the timer is still the one it wants.
    """

    __slots__ = ("fn", "gate")

    def __init__(self, fn: Callable[[], None]) -> None:
        self.fn = fn
        self.gate = Gate()

    def cancel(self) -> None:
        """Cancel: once this returns, the call will not start (one already running goes on)."""
        self.gate.open = False

    def fire(self) -> None:
        """Run the call (once, unless cancelled)."""
        self.gate.call("timer", self.fn)
        self.gate.shut()


class VirtualScheduler:
    """Jobs and timers run by `run()` on the caller's thread, on a virtual clock that starts at 0."""

    def __init__(self) -> None:
        self.jobs: collections.deque[Call] = collections.deque()
        self.timers: list[tuple[float, int, Timer]] = []
        self.seq = itertools.count()
        self.clock_s = 0.0

    def now(self) -> float:
        """The clock, in seconds."""
        return self.clock_s

    def enqueue(self, jobs: Iterable[Job]) -> None:
        """Queue jobs, in order, behind those already queued."""
        self.jobs.extend((_job, job, None) for job in jobs)

    def enqueue_calls(self, calls: Iterable[Call]) -> None:
        """Queue calls `fn(a, b)` (the cheap form for sample deliveries), in order."""
        self.jobs.extend(calls)

    def schedule(self, delay_s: float, timer: Timer) -> None:
        """Run `timer` once `delay_s` has passed on the clock."""
        heapq.heappush(self.timers, (self.now() + max(0.0, delay_s), next(self.seq), timer))

    def _next_timer(self) -> tuple[float, Timer] | None:
        while self.timers and not self.timers[0][2].gate.open:
            heapq.heappop(self.timers)  # cancelled
        return (self.timers[0][0], self.timers[0][2]) if self.timers else None

    def run(self, until: Callable[[], bool] | None = None, max_s: float = float("inf")) -> bool:
        """Run jobs, then timers, until `until()` holds, nothing is left, or the next timer is past `max_s`.

        Returns:
            Whether `until()` holds at the end.
        """
        jobs = self.jobs
        end = self.clock_s + max_s
        while True:
            if until is not None and until():
                return True
            # `until` is looked at every UNTIL_EVERY calls, not before each: a few calls more once it holds.
            for _ in range(UNTIL_EVERY):
                if not jobs:
                    break
                fn, a, b = jobs.popleft()
                fn(a, b)
            if jobs:
                continue
            nxt = self._next_timer()
            if nxt is None or nxt[0] > end:
                return until is not None and until()
            heapq.heappop(self.timers)
            self.clock_s = max(self.clock_s, nxt[0])
            nxt[1].fire()

    def start(self) -> None:
        """Nothing to start: the caller runs it."""

    def stop(self) -> None:
        """Nothing to stop."""


class ThreadedScheduler(VirtualScheduler):
    """Jobs and timers run on a worker thread of its own, on the monotonic clock."""

    def __init__(self, name: str = "bus-scheduler") -> None:
        super().__init__()
        self.name = name
        self.cond = threading.Condition()
        self.worker: threading.Thread | None = None
        self.stopping = False

    def now(self) -> float:
        """The monotonic clock, in seconds."""
        return time.monotonic()

    def enqueue(self, jobs: Iterable[Job]) -> None:
        """Queue jobs and wake the worker."""
        with self.cond:
            self.jobs.extend((_job, job, None) for job in jobs)
            self.cond.notify()

    def enqueue_calls(self, calls: Iterable[Call]) -> None:
        """Queue calls `fn(a, b)` and wake the worker."""
        with self.cond:
            self.jobs.extend(calls)
            self.cond.notify()

    def schedule(self, delay_s: float, timer: Timer) -> None:
        """Run `timer` once `delay_s` has passed, and wake the worker."""
        with self.cond:
            super().schedule(delay_s, timer)
            self.cond.notify()
        self.start()

    def start(self) -> None:
        """Start the worker thread, or keep the one that is stopping (never two: jobs run one at a time)."""
        with self.cond:
            self.stopping = False
            if self.worker is None:
                self.worker = threading.Thread(target=self._work, name=self.name, daemon=True)
                self.worker.start()

    def stop(self) -> None:
        """Stop the worker once the jobs already queued have run (timers not yet due are dropped).

        The worker goes only once it has run them: a `start()` before that keeps it.
        """
        with self.cond:
            self.stopping = True
            self.cond.notify()

    def on_worker(self) -> bool:
        """Whether the calling thread is the worker."""
        return threading.current_thread() is self.worker

    def _work(self) -> None:
        while True:
            with self.cond:
                call = self._take()
                if call is None:  # decided under the lock, so a later start() makes a new worker
                    self.worker = None
                    return
            fn, a, b = call
            fn(a, b)

    def _take(self) -> Call | None:
        while True:
            if self.jobs:
                return self.jobs.popleft()
            if self.stopping:
                return None
            nxt = self._next_timer()
            wait_s = None if nxt is None else nxt[0] - time.monotonic()
            if nxt is not None and wait_s is not None and wait_s <= 0:
                heapq.heappop(self.timers)
                return (_job, nxt[1].fire, None)
            self.cond.wait(wait_s)

    def run(self, until: Callable[[], bool] | None = None, max_s: float = float("inf")) -> bool:
        """Not for a threaded scheduler: its worker runs it."""
        raise RuntimeError("run() drives a virtual-time scheduler; this one has its own worker thread")


def schedule_timer(handles: HandleSet, schedule: Callable[[Timer], None], fn: Callable[[], None]) -> Handle:
    """A timer for `fn`, tracked in `handles` until it has run or is cancelled; `schedule` queues it."""
    box: list[Handle] = []

    def fire() -> None:
        try:
            fn()
        finally:
            box[0].close()  # fired: no longer one of the bus's live declarations

    timer = Timer(fire)
    box.append(handles.track(timer.cancel))
    schedule(timer)
    return box[0]
