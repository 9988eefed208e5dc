"""`pvfh_swarm.testing.check_bus` catches broken buses, each by the rule it breaks.

Each broken bus is an InMemoryBus behind a wrapper that breaks one promise of the
contract and keeps the others, so `check_bus` must get past every rule before the
broken one and stop there, naming it. (Both real buses keep every rule:
tests/test_bus_conformance.py.)
"""

from __future__ import annotations

import contextlib
import queue
import re
import subprocess
import sys
import threading
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import pytest

from pvfh_swarm.protocol.bus import (
    Bus,
    BusClosedError,
    Handle,
    QueryHandler,
    ReplyCallback,
    SampleCallback,
    TokenCallback,
    check_key,
    check_key_expr,
    key_matches,
)
from pvfh_swarm.protocol.handles import call_logged
from pvfh_swarm.protocol.transports.memory import InMemoryBus, InMemoryNetwork
from pvfh_swarm.testing import BUS_RULES, BusContractError, BusFactory, check_bus


class Wrapped(Bus):
    """An InMemoryBus, passed through; `shared` is one dict for every bus of the network."""

    def __init__(self, inner: InMemoryBus, shared: dict[str, object]) -> None:
        self.inner = inner
        self.shared = shared

    def publish(self, key: str, payload: bytes) -> None:
        self.inner.publish(key, payload)

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Handle:
        return self.inner.subscribe(key_expr, callback)

    def declare_token(self, key: str) -> Handle:
        return self.inner.declare_token(key)

    def watch_tokens(self, key_expr: str, on_join: TokenCallback, on_leave: TokenCallback) -> Handle:
        return self.inner.watch_tokens(key_expr, on_join, on_leave)

    def serve(self, key: str, handler: QueryHandler) -> Handle:
        return self.inner.serve(key, handler)

    def query(self, key: str, timeout_s: float, on_reply: ReplyCallback) -> None:
        self.inner.query(key, timeout_s, on_reply)

    def now(self) -> float:
        return self.inner.now()

    def call_later(self, delay_s: float, fn: Callable[[], None]) -> Handle:
        return self.inner.call_later(delay_s, fn)

    def close(self) -> None:
        self.inner.close()

    @property
    def closed(self) -> bool:
        return self.inner.closed


class Inline(Wrapped):
    """Delivers samples inside `publish`, on the publishing thread (a synchronous bus)."""

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Handle:
        check_key_expr(key_expr)
        subscribers = self.shared.setdefault("subscribers", [])
        assert isinstance(subscribers, list)
        entry = (key_expr, callback)
        subscribers.append(entry)
        return Handle(lambda: subscribers.remove(entry))

    def publish(self, key: str, payload: bytes) -> None:
        self.inner.publish(key, payload)  # checks the key and that the bus is open
        subscribers = self.shared.setdefault("subscribers", [])
        assert isinstance(subscribers, list)
        for key_expr, callback in list(subscribers):
            if key_matches(key_expr, key):
                call_logged("inline subscriber", callback, key, payload)


class ExpressionNotKey(Wrapped):
    """Hands callbacks the subscriber's key expression instead of the sample's key."""

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Handle:
        return self.inner.subscribe(key_expr, lambda key, payload: callback(key_expr, payload))


class Impatient(Wrapped):
    """Runs each callback on a thread of its own and waits 50 ms for it: a slow one overlaps the next."""

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Handle:
        def deliver(key: str, payload: bytes) -> None:
            thread = threading.Thread(target=call_logged, args=("subscriber", callback, key, payload), daemon=True)
            thread.start()
            thread.join(0.05)

        return self.inner.subscribe(key_expr, deliver)


class LeakyClose(Wrapped):
    """A subscriber's handle says closed but the callback goes on being called."""

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Handle:
        self.inner.subscribe(key_expr, callback)
        return Handle(lambda: None)


class OwnDispatcher(Wrapped):
    """Runs a subscriber's callbacks on a thread of its own, in order, but close() does not wait for it."""

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Handle:
        samples: queue.SimpleQueue[tuple[str, bytes] | None] = queue.SimpleQueue()
        is_open = threading.Event()
        is_open.set()

        def dispatch() -> None:
            while (sample := samples.get()) is not None:
                if is_open.is_set():
                    call_logged("subscriber", callback, *sample)

        threading.Thread(target=dispatch, daemon=True).start()
        inner = self.inner.subscribe(key_expr, lambda key, payload: samples.put((key, payload)))

        def close() -> None:
            is_open.clear()
            inner.close()
            samples.put(None)

        return Handle(close)


class GivesUpOnError(Wrapped):
    """Stops delivering to a subscriber once its callback raised."""

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Handle:
        failed = threading.Event()

        def deliver(key: str, payload: bytes) -> None:
            if failed.is_set():
                return
            try:
                callback(key, payload)
            except Exception:
                failed.set()
                raise

        return self.inner.subscribe(key_expr, deliver)


class NoHistory(Wrapped):
    """`watch_tokens` reports later joins only, not the tokens already alive."""

    def alive(self) -> Counter[str]:
        alive = self.shared.setdefault("alive", Counter())
        assert isinstance(alive, Counter)
        return alive

    def declare_token(self, key: str) -> Handle:
        handle = self.inner.declare_token(key)
        self.alive()[key] += 1
        return handle

    def watch_tokens(self, key_expr: str, on_join: TokenCallback, on_leave: TokenCallback) -> Handle:
        before = {key for key, count in self.alive().items() if count > 0}
        return self.inner.watch_tokens(key_expr, lambda key: None if key in before else on_join(key), on_leave)


class NoLeaves(Wrapped):
    """`watch_tokens` never reports a token leaving."""

    def watch_tokens(self, key_expr: str, on_join: TokenCallback, on_leave: TokenCallback) -> Handle:
        return self.inner.watch_tokens(key_expr, on_join, lambda key: None)


class NoQueries(Wrapped):
    """Cannot serve queries at all (after checking the key)."""

    def serve(self, key: str, handler: QueryHandler) -> Handle:
        check_key(key)
        raise NotImplementedError("serve")


class AnswersTwice(Wrapped):
    """Calls `on_reply` with the reply, then again with None at the timeout."""

    def query(self, key: str, timeout_s: float, on_reply: ReplyCallback) -> None:
        self.inner.query(key, timeout_s, on_reply)
        self.inner.call_later(timeout_s, lambda: on_reply(None))


class EarlyTimers(Wrapped):
    """Timers fire at half their delay."""

    def call_later(self, delay_s: float, fn: Callable[[], None]) -> Handle:
        return self.inner.call_later(delay_s / 2, fn)


class Uncancellable(Wrapped):
    """Closing a timer's handle does not cancel it."""

    def call_later(self, delay_s: float, fn: Callable[[], None]) -> Handle:
        self.inner.call_later(delay_s, fn)
        return Handle(lambda: None)


class ClosedButQuiet(Wrapped):
    """A publish on a closed bus is dropped silently instead of raising."""

    def publish(self, key: str, payload: bytes) -> None:
        check_key(key)
        with contextlib.suppress(BusClosedError):
            self.inner.publish(key, payload)


BROKEN: dict[type[Wrapped], str] = {
    Inline: "callbacks_never_run_on_the_publishing_thread",
    ExpressionNotKey: "publish_reaches_matching_subscribers",
    Impatient: "callbacks_of_one_subscriber_run_one_at_a_time",
    LeakyClose: "no_delivery_after_handle_close",
    OwnDispatcher: "handle_close_waits_for_a_running_callback",
    GivesUpOnError: "a_raising_callback_does_not_stop_delivery",
    NoHistory: "tokens_alive_before_watching_are_reported",
    NoLeaves: "token_join_and_leave_on_close",
    NoQueries: "query_gets_the_served_reply",
    AnswersTwice: "query_answers_exactly_once_on_a_bus_thread",
    EarlyTimers: "timers_fire_in_order_after_their_delay",
    Uncancellable: "a_cancelled_timer_never_fires",
    ClosedButQuiet: "close_is_idempotent_and_final",
}


def broken(cls: type[Wrapped]) -> BusFactory:
    """A factory of `cls` buses on one in-memory network."""
    network, shared = InMemoryNetwork(), dict[str, object]()
    return lambda: cls(network.bus(), shared)


@pytest.mark.parametrize("cls", BROKEN, ids=lambda cls: cls.__name__)
def test_check_bus_names_the_rule_a_broken_bus_breaks(cls: type[Wrapped]) -> None:
    with pytest.raises(BusContractError) as caught:
        check_bus(broken(cls), timeout_s=2.0)
    assert caught.value.rule == BROKEN[cls], str(caught.value)
    assert str(caught.value).startswith(f"bus contract, rule {BROKEN[cls]!r}: ")
    assert BROKEN[cls] in [rule.name for rule in BUS_RULES]
    if cls is NoQueries:  # a bus call that raises where the contract says it must not is a breach too
        assert caught.value.detail == "a bus call raised NotImplementedError('serve')"


def test_a_rule_runs_on_its_own() -> None:
    (rule,) = [rule for rule in BUS_RULES if rule.name == "callbacks_never_run_on_the_publishing_thread"]
    with pytest.raises(BusContractError, match="ran on the publishing thread"):
        rule(broken(Inline), timeout_s=2.0)
    rule(InMemoryNetwork().bus)  # the real one keeps it
    assert str(rule) == rule.name and rule.summary.startswith("Callbacks run on a bus thread")


def test_a_factory_that_gives_no_bus_is_refused() -> None:
    with pytest.raises(BusContractError, match=r"connect\(\) returned object, not a pvfh_swarm.protocol.bus.Bus"):
        check_bus(object)  # type: ignore[arg-type]

    def fails() -> Bus:
        raise ConnectionRefusedError("no router")

    with pytest.raises(BusContractError, match=r"connect\(\) raised ConnectionRefusedError"):
        BUS_RULES[0](fails)


def test_the_shipped_checks_do_not_import_pytest() -> None:
    code = "import sys, pvfh_swarm.testing; assert 'pytest' not in sys.modules, 'pytest imported'"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_the_api_doc_lists_every_rule_in_order() -> None:
    text = (Path(__file__).resolve().parents[1] / "docs" / "API.md").read_text()
    section = text[text.index("pvfh_swarm.testing.check_bus(connect)") :]
    listed = section[section.index("The rules, in order:") : section.index("In this repository")]
    names = [name for name in re.findall(r"`([a-z_]+)`", listed) if name in {rule.name for rule in BUS_RULES}]
    assert names == [rule.name for rule in BUS_RULES]
    assert f"{ {13: 'thirteen'}.get(len(BROKEN)) } broken buses" in section
