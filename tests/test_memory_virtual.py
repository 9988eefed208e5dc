"""The in-memory network in virtual time: one thread drives every node; the clock jumps to the next timer."""

from __future__ import annotations

import pytest

from pvfh_swarm.protocol.handles import Handle
from pvfh_swarm.protocol.transports.memory import InMemoryNetwork


def test_nothing_runs_until_the_network_is_driven_and_then_in_order() -> None:
    net = InMemoryNetwork(virtual_time=True)
    a, b = net.bus(), net.bus()
    got: list[tuple[str, bytes]] = []
    b.subscribe("v/*", lambda key, payload: got.append((key, payload)))
    a.publish("v/1", b"x")
    a.publish("v/2", b"y")
    assert got == []  # publish only queues
    assert net.run() is False  # nothing left (no condition given)
    assert got == [("v/1", b"x"), ("v/2", b"y")]


def test_the_clock_jumps_to_the_next_timer_only_when_nothing_else_is_left() -> None:
    net = InMemoryNetwork(virtual_time=True)
    bus = net.bus()
    trace: list[tuple[str, float]] = []

    def ping(key: str, payload: bytes) -> None:
        trace.append((payload.decode(), bus.now()))
        if payload == b"0":
            bus.call_later(2.0, lambda: trace.append(("deadline", bus.now())))
            bus.publish("p/k", b"1")  # queued work runs before the clock moves

    bus.subscribe("p/k", ping)
    cancelled = bus.call_later(1.0, lambda: trace.append(("cancelled", bus.now())))
    cancelled.close()
    bus.publish("p/k", b"0")
    net.run()
    assert trace == [("0", 0.0), ("1", 0.0), ("deadline", 2.0)]
    assert net.now() == 2.0  # the cancelled timer did not move the clock


def test_run_stops_at_the_condition_and_at_the_time_bound() -> None:
    net = InMemoryNetwork(virtual_time=True)
    bus = net.bus()
    ticks: list[float] = []

    def tick() -> None:
        ticks.append(bus.now())
        bus.call_later(1.0, tick)

    bus.call_later(1.0, tick)
    assert net.run(until=lambda: len(ticks) >= 3)
    assert ticks == [1.0, 2.0, 3.0]
    assert not net.run(until=lambda: len(ticks) >= 100, max_virtual_s=2.5)
    assert ticks == [1.0, 2.0, 3.0, 4.0, 5.0]


def test_query_token_and_close_in_virtual_time() -> None:
    net = InMemoryNetwork(virtual_time=True)
    server, client = net.bus(), net.bus()
    server.serve("q/info", lambda: b"hello")
    replies: list[bytes | None] = []
    client.query("q/info", 1.0, replies.append)
    client.query("q/nobody", 1.0, replies.append)
    events: list[tuple[str, str]] = []
    client.watch_tokens("alive/*", lambda k: events.append(("join", k)), lambda k: events.append(("leave", k)))
    server.declare_token("alive/server")
    net.run()
    assert replies == [b"hello", None]
    server.close()
    net.run()
    assert events == [("join", "alive/server"), ("leave", "alive/server")]


def test_the_same_program_gives_the_same_trace() -> None:
    def program() -> list[object]:
        net = InMemoryNetwork(virtual_time=True)
        buses = [net.bus() for _ in range(4)]
        trace: list[object] = []
        for i, bus in enumerate(buses):
            bus.subscribe("all/**", lambda key, payload, i=i: trace.append((i, key, payload)))
            bus.call_later(0.5 * i, lambda i=i: buses[i].publish(f"all/{i}", bytes([i])))
        net.run()
        return trace

    assert program() == program()


def test_a_real_time_network_is_not_driven_by_run() -> None:
    net = InMemoryNetwork()
    with net.bus(), pytest.raises(RuntimeError, match="virtual"):
        net.run()


def test_exact_and_wildcard_subscribers_get_a_key_in_declaration_order_as_they_come_and_go() -> None:
    net = InMemoryNetwork(virtual_time=True)
    bus = net.bus()
    got: list[str] = []

    def sub(key_expr: str, name: str) -> Handle:
        return bus.subscribe(key_expr, lambda key, _payload: got.append(f"{name}:{key}"))

    def publish(*keys: str) -> list[str]:
        got.clear()
        for key in keys:
            bus.publish(key, b"")
        net.run()
        return list(got)

    wild = sub("r/*/pose", "w1")
    exact = sub("r/1/pose", "e1")
    assert publish("r/1/pose", "r/2/pose") == ["w1:r/1/pose", "e1:r/1/pose", "w1:r/2/pose"]
    every = sub("r/**", "w2")  # joins keys already published
    other = sub("r/2/pose", "e2")
    assert publish("r/1/pose", "r/2/pose") == [
        *("w1:r/1/pose", "e1:r/1/pose", "w2:r/1/pose"),
        *("w1:r/2/pose", "w2:r/2/pose", "e2:r/2/pose"),
    ]
    wild.close()
    exact.close()
    assert publish("r/1/pose", "r/2/pose", "r") == ["w2:r/1/pose", "w2:r/2/pose", "e2:r/2/pose", "w2:r"]
    every.close()
    other.close()
    assert publish("r/1/pose", "r/2/pose") == []


def test_token_watchers_exact_and_wildcard_hear_joins_in_declaration_order() -> None:
    net = InMemoryNetwork(virtual_time=True)
    bus = net.bus()
    got: list[str] = []

    def watch(key_expr: str, name: str) -> Handle:
        return bus.watch_tokens(key_expr, lambda k: got.append(f"{name}+{k}"), lambda k: got.append(f"{name}-{k}"))

    early = bus.declare_token("a/1")
    watch("a/1", "e")
    watch("a/*", "w")
    net.run()
    assert got == ["e+a/1", "w+a/1"]  # the tokens alive at declaration
    got.clear()
    watch("a/2", "f")
    late = bus.declare_token("a/2")
    early.close()
    late.close()
    net.run()
    assert got == ["w+a/2", "f+a/2", "e-a/1", "w-a/1", "w-a/2", "f-a/2"]
