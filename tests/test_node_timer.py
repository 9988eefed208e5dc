"""A node's one timer (world/timer.py), in virtual time: replaced, kept, cancelled, never two."""

from __future__ import annotations

import threading

from pvfh_swarm.protocol.transports.memory import InMemoryNetwork
from pvfh_swarm.world.timer import NodeTimer


def _timer() -> tuple[InMemoryNetwork, NodeTimer, list[tuple[str, float]]]:
    net = InMemoryNetwork(virtual_time=True)
    bus = net.bus()
    return net, NodeTimer(bus, threading.Lock()), []


def test_setting_replaces_the_pending_timer() -> None:
    net, timer, fired = _timer()
    timer.set(1.0, lambda: fired.append(("a", net.now())))
    timer.set(3.0, lambda: fired.append(("b", net.now())))
    net.run()
    assert fired == [("b", 3.0)]


def test_a_pending_timer_for_the_same_call_due_sooner_is_kept() -> None:
    net, timer, fired = _timer()

    def step() -> None:
        fired.append(("step", net.now()))

    timer.set(1.0, step)
    timer.keep_or_set(2.0, step)  # due later: the one at 1.0 stays (the call re-arms itself if it must)
    net.run()
    assert fired == [("step", 1.0)]


def test_a_pending_timer_due_later_is_replaced_by_a_sooner_one() -> None:
    net, timer, fired = _timer()

    def step() -> None:
        fired.append(("step", net.now()))

    timer.set(2.0, step)
    timer.keep_or_set(0.5, step)
    net.run()
    assert fired == [("step", 0.5)]


def test_a_pending_timer_for_another_call_is_replaced() -> None:
    net, timer, fired = _timer()
    timer.set(1.0, lambda: fired.append(("join timeout", net.now())))
    timer.keep_or_set(2.0, lambda: fired.append(("step", net.now())))
    net.run()
    assert fired == [("step", 2.0)]


def test_a_fired_or_cancelled_timer_is_set_anew() -> None:
    net, timer, fired = _timer()

    def step() -> None:
        fired.append(("step", net.now()))

    timer.set(1.0, step)
    net.run()
    timer.keep_or_set(1.0, step)  # the one before has fired: a new one
    net.run()
    timer.keep_or_set(5.0, step)
    timer.cancel()
    timer.keep_or_set(1.0, step)  # cancelled: a new one
    net.run()
    assert fired == [("step", 1.0), ("step", 2.0), ("step", 3.0)]
