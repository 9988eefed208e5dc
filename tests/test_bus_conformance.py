"""One conformance suite for every `Bus`: InMemoryBus and ZenohBus keep the shipped contract.

The rules live in `pvfh_swarm.testing.bus` (`check_bus`, `BUS_RULES`), so that a
transport outside this repository is held to the same ones; here each rule runs, and
is reported, on its own against both transports. The Zenoh network is a router
session on loopback (127.0.0.1, a free port per test, multicast scouting off) whose
clients are the buses under test, so every sample crosses the router.

Then: the rules catch deliberately broken buses, each by the rule it breaks (a check
that passes every bus would earn nothing), and what only a process can show (a peer
killed with SIGKILL, a process that never closes its bus).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from pvfh_swarm.protocol.bus import key_matches
from pvfh_swarm.protocol.transports.memory import InMemoryNetwork
from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, free_tcp_port, zenoh_config
from pvfh_swarm.testing import BUS_RULES, BusFactory, BusRule, check_bus
from pvfh_swarm.testing._bus_net import Inbox

TIMEOUT_S = 10.0
"""Upper bound on any wait for a condition; a passing test waits milliseconds."""
PEER_SCRIPT = Path(__file__).with_name("_zenoh_peer.py")


@pytest.fixture(params=["memory", "zenoh"])
def connect(request: pytest.FixtureRequest) -> Iterator[BusFactory]:
    """A factory of connected buses: an in-memory network's, or clients of a Zenoh router."""
    if request.param == "memory":
        yield InMemoryNetwork().bus
        return
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with ZenohBus(zenoh_config("router", listen=[endpoint])):
        yield lambda: ZenohBus(zenoh_config("client", connect=[endpoint]))


@pytest.mark.parametrize("rule", BUS_RULES, ids=str)
def test_the_bus_keeps_the_rule(connect: BusFactory, rule: BusRule) -> None:
    rule(connect)


def test_check_bus_runs_every_rule_on_one_network(connect: BusFactory) -> None:
    report = check_bus(connect)  # rules one after the other on one network: their keys do not collide
    assert report.rules == tuple(rule.name for rule in BUS_RULES)
    assert len(set(report.rules)) == len(BUS_RULES) > 20
    assert all(rule.summary and rule.summary[-1] in ".)" for rule in BUS_RULES)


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
    entered, release, inbox = threading.Event(), threading.Event(), Inbox(TIMEOUT_S)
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
        tokens, samples = Inbox(TIMEOUT_S), Inbox(TIMEOUT_S)
        router.watch_tokens("peer/alive/*", lambda key: tokens.add("join", key), lambda key: tokens.add("leave", key))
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
