"""Python's cyclic garbage collector around an in-process run: held off while the swarm joins, then
kept from scanning what the join built.

A join builds every robot's node, brain, policy and handles: some hundred thousand objects for a swarm
of 4,096, which the collector's full passes, triggered as the heap grows, would scan again and again
(seven of them in such a join, about half its time: docs/PERFORMANCE.md, "In-process at scale"). So a
run holds the collector off from its start to its first step, then freezes what is alive
(`gc.freeze`: the collector leaves it alone) and lets it run again for what the steps allocate, which
is what it has to collect. When the last run in the process ends, the frozen objects go back to the
collector and its state is what it was before the first run began: runs in several threads at once
(a sweep's executor) share one count, so no run leaves the collector off for another.
"""

from __future__ import annotations

import gc
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

_LOCK = threading.Lock()
_runs = 0
"""In-process runs going on in this process."""
_joining = 0
"""Those of them not yet past their join."""
_was_enabled = True
"""Whether the collector was on when the first of them began."""


@contextmanager
def held_for_the_join() -> Iterator[Callable[[], None]]:
    """The collector off for a run; the function yielded says the swarm has joined (freeze, collector on).

    The function may be called any number of times (the first counts). On leaving, the run's share is
    undone: the collector back as it was before the first run, the frozen objects unfrozen, once no run
    is left.
    """
    global _runs, _joining, _was_enabled
    with _LOCK:
        if _runs == 0:
            _was_enabled = gc.isenabled()
        _runs += 1
        _joining += 1
        gc.disable()
    joined = False

    def on_joined() -> None:
        global _joining
        nonlocal joined
        with _LOCK:
            if joined:
                return
            joined = True
            _joining -= 1
            gc.freeze()
            if _joining == 0 and _was_enabled:
                gc.enable()

    try:
        yield on_joined
    finally:
        on_joined()
        with _LOCK:
            _runs -= 1
            if _runs == 0:
                gc.unfreeze()
                if _was_enabled:
                    gc.enable()
                else:
                    gc.disable()
