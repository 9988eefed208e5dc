"""One conformance suite for every `Bus`: InMemoryBus and ZenohBus must behave alike.

The Zenoh variant runs a router session and two client sessions on loopback
(127.0.0.1, a free port per test, multicast scouting off), so every sample
crosses the router. Nothing here sleeps to "wait for discovery": each test
waits on a condition (a received sample, a reported token, a reply) with a
bounded timeout. A route exists only once a subscriber's declaration has
propagated, so tests first probe it (publish until the subscriber sees one).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import pytest
import zenoh

from pvfh_swarm.protocol.bus import Bus, BusClosedError, InvalidKeyExpr, key_matches, query_wait
from pvfh_swarm.protocol.transports.memory import InMemoryNetwork
from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, free_tcp_port, zenoh_config

TIMEOUT_S = 10.0
"""Upper bound on any wait for a condition; a passing test waits milliseconds."""
PROBE = b"probe"
PEER_SCRIPT = Path(__file__).with_name("_zenoh_peer.py")


class Inbox:
    """Collects callback arguments from bus threads; waits on conditions about them."""

    def __init__(self) -> None:
        self.items: list[tuple[object, ...]] = []
        self._cond = threading.Condition()

    def add(self, *args: object) -> None:
        with self._cond:
            self.items.append(args)
            self._cond.notify_all()

    def snapshot(self) -> list[tuple[object, ...]]:
        with self._cond:
            return list(self.items)

    def clear(self) -> None:
        with self._cond:
            self.items.clear()

    def wait_for(self, predicate: Callable[[list[tuple[object, ...]]], bool], timeout_s: float = TIMEOUT_S) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: predicate(self.items), timeout_s)

    def wait_contains(self, item: tuple[object, ...], timeout_s: float = TIMEOUT_S) -> bool:
        return self.wait_for(lambda items: item in items, timeout_s)


def wait_until(predicate: Callable[[], bool], timeout_s: float = TIMEOUT_S) -> bool:
    """Poll `predicate` (each call itself waits, e.g. a query) until true or the deadline."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
    return False


def probe(publisher: Bus, key: str, *inboxes: Inbox) -> None:
    """Publish PROBE on `key` until every inbox got one (the routes exist), then clear them."""

    def probed(items: list[tuple[object, ...]]) -> bool:
        return any(len(item) > 1 and item[1] == PROBE for item in items)

    deadline = time.monotonic() + TIMEOUT_S
    while pending := [inbox for inbox in inboxes if not probed(inbox.snapshot())]:
        assert time.monotonic() < deadline, f"no route from the publisher to subscribers of {key!r}"
        publisher.publish(key, PROBE)
        pending[0].wait_for(probed, 0.01)
    for inbox in inboxes:
        inbox.clear()


@dataclass
class Net:
    """Buses under test: `a` and `b` (Zenoh: two clients of `hub`, the router)."""

    kind: str
    hub: Bus
    a: Bus
    b: Bus
    new_bus: Callable[[], Bus]
    extra: list[Bus] = field(default_factory=list)

    def bus(self) -> Bus:
        """One more bus on the same network, closed at teardown."""
        bus = self.new_bus()
        self.extra.append(bus)
        return bus


@pytest.fixture(params=["memory", "zenoh"])
def net(request: pytest.FixtureRequest) -> Iterator[Net]:
    if request.param == "memory":
        network = InMemoryNetwork()
        built = Net("memory", network.bus(), network.bus(), network.bus(), network.bus)
    else:
        endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        hub = ZenohBus(zenoh_config("router", listen=[endpoint]))

        def client() -> Bus:
            return ZenohBus(zenoh_config("client", connect=[endpoint]))

        built = Net("zenoh", hub, client(), client(), client)
    try:
        yield built
    finally:
        for bus in [*built.extra, built.b, built.a, built.hub]:
            bus.close()


# --------------------------------------------------------------------------- pub/sub


def test_publish_reaches_matching_subscribers(net: Net) -> None:
    exact, one, many, own = Inbox(), Inbox(), Inbox(), Inbox()
    net.b.subscribe("t/a/x", exact.add)
    net.b.subscribe("t/*/x", one.add)
    net.b.subscribe("t/**", many.add)
    net.a.subscribe("t/a/x", own.add)  # the publisher's own bus sees its samples too
    probe(net.a, "t/a/x", exact, one, many, own)

    for key in ["t/a/x", "t/b/x", "t/a/b/x", "t", "t/a", "u/a/x", "tt/a/x"]:
        net.a.publish(key, key.encode())
    net.a.publish("t/a/x", b"end")
    for inbox in (exact, one, many, own):
        assert inbox.wait_contains(("t/a/x", b"end")), f"{net.kind}: marker not delivered: {inbox.snapshot()}"

    def keys_before_end(inbox: Inbox) -> list[object]:  # late probes may still trickle in
        return [key for key, payload in inbox.snapshot() if payload not in (b"end", PROBE)]

    assert keys_before_end(exact) == ["t/a/x"]
    assert keys_before_end(one) == ["t/a/x", "t/b/x"]
    assert keys_before_end(many) == ["t/a/x", "t/b/x", "t/a/b/x", "t", "t/a"]  # `**` matches zero chunks
    assert keys_before_end(own) == ["t/a/x"]
    assert [payload for _, payload in many.snapshot() if payload not in (b"end", PROBE)] == [
        key.encode() for key in ["t/a/x", "t/b/x", "t/a/b/x", "t", "t/a"]
    ]


def test_samples_from_one_publisher_arrive_in_order(net: Net) -> None:
    inbox = Inbox()
    net.b.subscribe("seq/*", inbox.add)
    probe(net.a, "seq/0", inbox)
    count = 300
    for i in range(count):
        net.a.publish(f"seq/{i % 3}", i.to_bytes(4, "little"))  # across several keys
    last = (f"seq/{(count - 1) % 3}", (count - 1).to_bytes(4, "little"))
    assert inbox.wait_contains(last), f"got {len(inbox.snapshot())} of {count}"
    received = [int.from_bytes(cast(bytes, p), "little") for _, p in inbox.snapshot() if p != PROBE]
    assert received == list(range(count))


def test_callbacks_never_run_on_the_publishing_thread(net: Net) -> None:
    inbox, lock = Inbox(), threading.Lock()

    def record(key: str, payload: bytes) -> None:
        with lock:  # a synchronous bus would deadlock here: the publisher holds it
            inbox.add(key, payload, threading.get_ident())

    net.a.subscribe("th/k", record)  # the publisher's own bus: the tempting place to call back inline
    probe(net.a, "th/k", inbox)
    with lock:
        net.a.publish("th/k", b"locked")
        assert not inbox.wait_contains(("th/k", b"locked", threading.get_ident()), 0.0)
    assert inbox.wait_for(lambda items: any(item[1] == b"locked" for item in items))
    assert all(item[2] != threading.get_ident() for item in inbox.snapshot())


def test_no_delivery_after_handle_close(net: Net) -> None:
    closed, kept = Inbox(), Inbox()
    handle = net.b.subscribe("c/k", closed.add)
    net.b.subscribe("c/k", kept.add)
    probe(net.a, "c/k", closed, kept)
    handle.close()
    handle.close()  # idempotent
    net.a.publish("c/k", b"after")
    assert kept.wait_contains(("c/k", b"after"))  # same route, so `closed` would have had it by now
    assert closed.snapshot() == []


def test_a_raising_callback_does_not_stop_delivery(net: Net) -> None:
    inbox = Inbox()

    def explode(key: str, payload: bytes) -> None:
        inbox.add(key, payload)
        if payload != b"end":  # the last one returns: the test ends after the others' errors were logged
            raise RuntimeError("callback failure (expected by the test)")

    net.b.subscribe("boom", explode)
    probe(net.a, "boom", inbox)
    net.a.publish("boom", b"1")
    net.a.publish("boom", b"2")
    net.a.publish("boom", b"end")
    assert inbox.wait_contains(("boom", b"end"))
    assert ("boom", b"2") in inbox.snapshot()


def test_invalid_keys_are_rejected(net: Net) -> None:
    with pytest.raises(InvalidKeyExpr):
        net.a.publish("k/*", b"")  # publish keys are concrete
    with pytest.raises(InvalidKeyExpr):
        net.a.subscribe("k//x", lambda key, payload: None)
    with pytest.raises(InvalidKeyExpr):
        net.a.declare_token("k/**")
    with pytest.raises(InvalidKeyExpr):
        net.a.subscribe("k/**/**", lambda key, payload: None)  # Zenoh wants the canonical '**'


# --------------------------------------------------------------------------- liveliness


def watch(bus: Bus, key_expr: str) -> Inbox:
    """Watch tokens; the inbox gets ("join", key) and ("leave", key)."""
    inbox = Inbox()
    bus.watch_tokens(key_expr, lambda key: inbox.add("join", key), lambda key: inbox.add("leave", key))
    return inbox


def test_tokens_alive_before_watching_are_reported(net: Net) -> None:
    net.a.declare_token("alive/a")
    net.a.declare_token("other/a")
    first = watch(net.b, "alive/*")
    assert first.wait_contains(("join", "alive/a"))  # now the token is known network-wide
    late = watch(net.b, "alive/*")
    assert late.wait_contains(("join", "alive/a")), f"{net.kind}: no history"
    from_hub = watch(net.hub, "alive/**")
    assert from_hub.wait_contains(("join", "alive/a"))
    assert ("join", "other/a") not in first.snapshot() + late.snapshot() + from_hub.snapshot()


def test_token_join_and_leave_on_close(net: Net) -> None:
    inbox = watch(net.b, "alive/*")
    token = net.a.declare_token("alive/late")
    assert inbox.wait_contains(("join", "alive/late"))
    token.close()
    token.close()  # idempotent
    assert inbox.wait_contains(("leave", "alive/late"))
    assert inbox.snapshot() == [("join", "alive/late"), ("leave", "alive/late")]


def test_tokens_leave_when_their_bus_closes(net: Net) -> None:
    inbox = watch(net.b, "alive/*")
    other = net.bus()
    other.declare_token("alive/c1")
    other.declare_token("alive/c2")
    assert inbox.wait_for(lambda items: {("join", "alive/c1"), ("join", "alive/c2")} <= set(items))
    other.close()
    assert inbox.wait_for(lambda items: {("leave", "alive/c1"), ("leave", "alive/c2")} <= set(items))


def test_closed_watcher_reports_nothing(net: Net) -> None:
    closed, kept = Inbox(), watch(net.b, "alive/*")
    handle = net.b.watch_tokens("alive/*", lambda key: closed.add("join", key), lambda key: None)
    net.a.declare_token("alive/x")
    assert closed.wait_contains(("join", "alive/x")) and kept.wait_contains(("join", "alive/x"))
    handle.close()
    net.a.declare_token("alive/y")
    assert kept.wait_contains(("join", "alive/y"))  # same route: `closed` would have had it by now
    assert ("join", "alive/y") not in closed.snapshot()


# --------------------------------------------------------------------------- query/serve


def test_query_gets_the_served_reply(net: Net) -> None:
    net.a.serve("svc/info", lambda: b"hello")
    assert wait_until(lambda: query_wait(net.b, "svc/info", 0.5) == b"hello")
    assert query_wait(net.b, "svc/*", 1.0) == b"hello"
    assert query_wait(net.a, "svc/info", 1.0) == b"hello"  # the serving bus itself


def test_query_without_replier_returns_none(net: Net) -> None:
    start = time.monotonic()
    assert query_wait(net.b, "svc/nobody", 0.3) is None
    assert time.monotonic() - start < 0.3 + 2.0


def test_query_times_out_on_a_slow_replier(net: Net) -> None:
    entered, release = threading.Event(), threading.Event()

    def slow() -> bytes:
        entered.set()
        release.wait(TIMEOUT_S)
        return b"late"

    net.a.serve("svc/slow", slow)
    try:
        timings: list[float] = []

        def timed_query() -> bool:
            start = time.monotonic()
            assert query_wait(net.b, "svc/slow", 0.3) is None
            timings.append(time.monotonic() - start)
            return entered.is_set()

        assert wait_until(timed_query), "the slow handler was never reached"
        assert 0.2 <= timings[-1] < 0.3 + 2.0, f"query returned after {timings[-1]:.3f} s"
    finally:
        release.set()


def test_a_raising_handler_gives_no_reply(net: Net) -> None:
    calls = Inbox()

    def broken() -> bytes:
        calls.add("called")
        raise RuntimeError("handler failure (expected by the test)")

    net.a.serve("svc/broken", broken)
    assert wait_until(lambda: query_wait(net.b, "svc/broken", 0.3) is None and bool(calls.snapshot()))


def test_closed_queryable_does_not_reply(net: Net) -> None:
    handle = net.a.serve("svc/gone", lambda: b"here")
    assert wait_until(lambda: query_wait(net.b, "svc/gone", 0.5) == b"here")
    handle.close()
    assert query_wait(net.b, "svc/gone", 0.3) is None


def test_query_answers_exactly_once_on_a_bus_thread(net: Net) -> None:
    net.a.serve("svc/once", lambda: b"one")
    net.b.serve("svc/once", lambda: b"two")  # two repliers: still one answer
    assert wait_until(lambda: query_wait(net.b, "svc/once", 0.5) is not None)
    answers = Inbox()
    net.b.query("svc/once", 0.5, lambda payload: answers.add(payload, threading.get_ident()))
    assert answers.wait_for(lambda items: len(items) >= 1)
    assert not answers.wait_for(lambda items: len(items) > 1, 1.0)  # the timeout passes: no second call
    assert answers.snapshot()[0][0] in (b"one", b"two")
    assert answers.snapshot()[0][1] != threading.get_ident()


# --------------------------------------------------------------------------- timers


def test_timers_fire_in_order_after_their_delay(net: Net) -> None:
    fired = Inbox()
    start = net.a.now()
    for delay in (0.15, 0.05, 0.1):
        net.a.call_later(delay, lambda d=delay: fired.add(d, net.a.now() - start, threading.get_ident()))
    assert fired.wait_for(lambda items: len(items) == 3)
    assert [item[0] for item in fired.snapshot()] == [0.05, 0.1, 0.15]
    assert all(cast(float, elapsed) >= delay for delay, elapsed, _ in fired.snapshot())
    assert all(item[2] != threading.get_ident() for item in fired.snapshot())


def test_a_cancelled_timer_never_fires(net: Net) -> None:
    fired = Inbox()
    kept = net.a.call_later(0.1, lambda: fired.add("kept"))
    dropped = net.a.call_later(0.05, lambda: fired.add("dropped"))
    dropped.close()
    assert fired.wait_contains(("kept",))
    assert fired.snapshot() == [("kept",)] and kept.closed  # a fired timer's handle closes itself


def test_closing_the_bus_cancels_its_timers(net: Net) -> None:
    bus, fired = net.bus(), Inbox()
    bus.call_later(0.05, lambda: fired.add("late"))
    bus.close()
    net.a.call_later(0.2, lambda: fired.add("marker"))
    assert fired.wait_contains(("marker",))
    assert ("late",) not in fired.snapshot()
    with pytest.raises(BusClosedError):
        bus.call_later(0.1, lambda: None)


# --------------------------------------------------------------------------- close


def test_close_is_idempotent_and_final(net: Net) -> None:
    bus = net.bus()
    sub = bus.subscribe("z/k", lambda key, payload: None)
    token = bus.declare_token("z/alive")
    bus.close()
    bus.close()
    sub.close()  # handles of a closed bus close quietly
    token.close()
    assert sub.closed and token.closed
    with pytest.raises(BusClosedError):
        bus.publish("z/k", b"x")
    with pytest.raises(BusClosedError):
        bus.subscribe("z/k", lambda key, payload: None)
    with pytest.raises(BusClosedError):
        bus.declare_token("z/alive")
    with pytest.raises(BusClosedError):
        bus.query("z/q", 0.1, lambda payload: None)


def test_a_callback_may_close_its_own_bus(net: Net) -> None:
    bus, closed = net.bus(), threading.Event()

    def close_everything(key: str, payload: bytes) -> None:
        bus.close()
        closed.set()

    bus.subscribe("cc/k", close_everything)
    deadline = time.monotonic() + TIMEOUT_S
    while not closed.wait(0.01):
        assert time.monotonic() < deadline, "the callback never ran"
        net.a.publish("cc/k", b"x")
    assert bus.closed


def test_bus_is_a_context_manager(net: Net) -> None:
    with net.bus() as bus:
        bus.publish("ctx/k", b"x")
    with pytest.raises(BusClosedError):
        bus.publish("ctx/k", b"x")


# --------------------------------------------------------------------------- semantics


def test_in_memory_drain_waits_for_every_callback() -> None:
    network = InMemoryNetwork()
    with network.bus() as a, network.bus() as b:
        got: list[bytes] = []

        def echo(key: str, payload: bytes) -> None:
            got.append(payload)
            b.publish("d/echo", payload)

        b.subscribe("d/k", echo)
        echoes: list[bytes] = []
        a.subscribe("d/echo", lambda key, payload: echoes.append(payload))
        for i in range(50):
            a.publish("d/k", bytes([i]))
        network.drain()  # includes what the callbacks published
        assert got == echoes == [bytes([i]) for i in range(50)]
    network.drain()  # no bus left: nothing to wait for


def test_in_memory_callbacks_stay_one_at_a_time_when_a_network_is_reused() -> None:
    """The last bus closing stops the worker; a bus attaching before it went must not start a second one."""
    network = InMemoryNetwork()
    entered, release, inbox = threading.Event(), threading.Event(), Inbox()
    first = network.bus()
    first.call_later(0.0, lambda: (entered.set(), release.wait(TIMEOUT_S)))
    assert entered.wait(TIMEOUT_S)
    first.close()  # the network's last bus: its worker stops once the running timer returns
    try:
        with network.bus() as second:  # attaches while that worker is still busy
            second.subscribe("one/k", inbox.add)
            second.publish("one/k", b"x")
            assert not inbox.wait_contains(("one/k", b"x"), 0.2), "a second worker ran a callback beside the first"
            release.set()
            assert inbox.wait_contains(("one/k", b"x"))
    finally:
        release.set()


@pytest.mark.parametrize(
    ("key_expr", "key"),
    [
        ("a/b", "a/b"),
        ("a/b", "a/c"),
        ("a/*", "a/b"),
        ("a/*", "a"),
        ("a/*", "a/b/c"),
        ("a/**", "a"),
        ("a/**", "a/b/c"),
        ("a/**", "ab"),
        ("**", "a/b"),
        ("**/c", "c"),
        ("**/c", "a/b/c"),
        ("a/*/c/**", "a/b/c"),
        ("a/*/c/**", "a/b/d/c"),
        ("*/**", "a"),
        ("a/**/b/**/c", "a/b/x/c"),
        ("a/**/b/**/c", "a/x/c"),
        ("pvfh/r1/robot/*/cmd", "pvfh/r1/robot/12/cmd"),
        ("pvfh/r1/**", "pvfh/r1/alive/robot/3"),
        ("a.b/*", "a.b/c"),
        ("a.b/*", "aXb/c"),
    ],
)
def test_in_memory_matching_agrees_with_zenoh(key_expr: str, key: str) -> None:
    assert key_matches(key_expr, key) == zenoh.KeyExpr(key_expr).includes(key)


def test_zenoh_config_defaults_and_file(tmp_path: Path) -> None:
    conf = zenoh_config("router", listen=["tcp/127.0.0.1:7999"], lease_ms=3000, connect_timeout_ms=500)
    assert json.loads(conf.get_json("mode")) == "router"
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7999"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 3000
    assert json.loads(conf.get_json("connect/timeout_ms")) == 500
    assert json.loads(zenoh_config("client").get_json("listen/endpoints")) == []  # not Zenoh's tcp/[::]:7447

    config_file = tmp_path / "zenoh.json5"
    config_file.write_text('{ mode: "peer", scouting: { multicast: { enabled: true } } }')
    conf = zenoh_config("router", listen=["tcp/127.0.0.1:7999"], config_file=config_file)
    assert json.loads(conf.get_json("mode")) == "peer"  # the file wins...
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is True
    assert conf.get_json("scouting/delay") == "null"
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7999"]  # ...and we fill in the rest
    extra = zenoh_config("client", extra_json5={"transport/link/tx/lease": "1234"})
    assert json.loads(extra.get_json("transport/link/tx/lease")) == 1234


# --------------------------------------------------------------------------- a real peer process


@pytest.fixture
def spawn() -> Iterator[Callable[[list[str]], subprocess.Popen[bytes]]]:
    """Start subprocesses that are killed at teardown, even when the test fails."""
    children: list[subprocess.Popen[bytes]] = []

    def start(args: list[str]) -> subprocess.Popen[bytes]:
        child = subprocess.Popen([sys.executable, *args], stdin=subprocess.DEVNULL)
        children.append(child)
        return child

    try:
        yield start
    finally:
        for child in children:
            if child.poll() is None:
                child.kill()
            child.wait(TIMEOUT_S)


def test_sigkilled_peer_token_leaves(spawn: Callable[[list[str]], subprocess.Popen[bytes]]) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with ZenohBus(zenoh_config("router", listen=[endpoint])) as router:
        tokens, samples = watch(router, "peer/alive/*"), Inbox()
        router.subscribe("peer/hello", samples.add)
        peer = spawn([str(PEER_SCRIPT), f"--connect={endpoint}", "--token=peer/alive/1", "--key=peer/hello"])
        assert tokens.wait_contains(("join", "peer/alive/1")), "the peer's token never appeared"
        assert samples.wait_for(lambda items: bool(items)), "no sample from the peer"

        peer.send_signal(signal.SIGKILL)
        killed_ns = time.perf_counter_ns()
        left = tokens.wait_contains(("leave", "peer/alive/1"))
        elapsed_ms = (time.perf_counter_ns() - killed_ns) / 1e6
        assert left, f"token still alive {elapsed_ms:.0f} ms after SIGKILL"
        assert elapsed_ms < 2000, f"token left {elapsed_ms:.1f} ms after SIGKILL (want < 2000 ms)"
        print(f"token left {elapsed_ms:.1f} ms after SIGKILL")


EXIT_WITHOUT_CLOSE = """
from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, free_tcp_port, zenoh_config
bus = ZenohBus(zenoh_config("router", listen=[f"tcp/127.0.0.1:{free_tcp_port()}"]))
bus.subscribe("x", lambda key, payload: None)  # starts one of zenoh-python's non-daemon threads
bus.declare_token("alive/x")
"""


def test_a_process_that_never_closes_its_bus_still_exits(
    spawn: Callable[[list[str]], subprocess.Popen[bytes]],
) -> None:
    child = spawn(["-c", EXIT_WITHOUT_CLOSE])
    try:
        code = child.wait(TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the process did not exit within {TIMEOUT_S} s (zenoh callback threads)")
    assert code == 0
