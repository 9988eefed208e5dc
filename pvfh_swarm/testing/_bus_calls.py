"""The bus rules of query/serve, timers and closing (see `pvfh_swarm.testing.bus`).

Each rule takes a `Net` and raises `Breach` with what it observed. A rule's docstring's
first line is its summary in `BUS_RULES`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import cast

from pvfh_swarm.protocol.bus import BusClosedError, query_wait
from pvfh_swarm.testing._bus_net import Net, expect, expect_raises

SLACK_S = 2.0
"""How late a query that must time out may answer (a loaded machine), past its timeout."""

# --------------------------------------------------------------------------- query/serve


def query_gets_the_served_reply(net: Net) -> None:
    """A query gets the reply of the queryable on its key, from another bus, by a wildcard, and on its own bus."""
    key = net.key("svc/info")
    net.a.serve(key, lambda: b"hello")
    expect(net.until(lambda: query_wait(net.b, key, 0.5) == b"hello"), "a query never got the served reply")
    expect(query_wait(net.b, net.key("svc/*"), 1.0) == b"hello", "a query by a wildcard got no reply")
    expect(query_wait(net.a, key, 1.0) == b"hello", "a query on the serving bus itself got no reply")


def query_without_replier_answers_none(net: Net) -> None:
    """A query with no queryable answers None, without waiting much past its timeout."""
    start = time.monotonic()
    reply = query_wait(net.b, net.key("svc/nobody"), 0.3)
    elapsed = time.monotonic() - start
    expect(reply is None, f"a query with no queryable got {reply!r}")
    expect(elapsed < 0.3 + SLACK_S, f"a query with no queryable (timeout 0.3 s) answered after {elapsed:.2f} s")


def query_times_out_on_a_slow_replier(net: Net) -> None:
    """A query answers None at its timeout when the handler is slower, and `query` itself never blocks."""
    entered, release = threading.Event(), threading.Event()

    def slow() -> bytes:
        entered.set()
        release.wait(net.timeout_s)
        return b"late"

    key = net.key("svc/slow")
    net.a.serve(key, slow)
    try:
        timings: list[tuple[float, float, bytes | None]] = []

        def timed_query() -> bool:
            start = time.monotonic()
            box: list[bytes | None] = []
            answered = threading.Event()

            def on_reply(payload: bytes | None) -> None:
                box.append(payload)
                answered.set()

            net.b.query(key, 0.3, on_reply)
            returned = time.monotonic() - start
            answered.wait(0.3 + SLACK_S)
            timings.append((returned, time.monotonic() - start, box[0] if box else b"<no answer>"))
            return entered.is_set()

        expect(net.until(timed_query), "the slow handler was never called")
        returned, answered_after, _ = timings[-1]
        expect(returned < 0.3, f"query() blocked for {returned:.2f} s, its timeout (it must return at once)")
        replies = {reply for _, _, reply in timings}
        expect(replies == {None}, f"queries (timeout 0.3 s) to a slow handler got {replies}, want only None")
        expect(0.2 <= answered_after < 0.3 + SLACK_S, f"a query (timeout 0.3 s) answered after {answered_after:.2f} s")
    finally:
        release.set()


def a_raising_handler_gives_no_reply(net: Net) -> None:
    """A handler that raises gives no reply: the query answers None."""
    calls = net.inbox()

    def broken() -> bytes:
        calls.add("called")
        raise RuntimeError("handler failure (raised on purpose by pvfh_swarm.testing.bus)")

    key = net.key("svc/broken")
    net.a.serve(key, broken)
    replies: list[bytes | None] = []

    def asked() -> bool:
        replies.append(query_wait(net.b, key, 0.3))
        return bool(calls.snapshot())

    expect(net.until(asked), "the handler was never called")
    expect(replies[-1] is None, f"a query to a raising handler got {replies[-1]!r}, want None")


def closed_queryable_does_not_reply(net: Net) -> None:
    """Once a queryable's handle is closed, queries get no reply from it."""
    key = net.key("svc/gone")
    handle = net.a.serve(key, lambda: b"here")
    expect(net.until(lambda: query_wait(net.b, key, 0.5) == b"here"), "a query never got the served reply")
    handle.close()
    reply = query_wait(net.b, key, 0.3)
    expect(reply is None, f"a closed queryable replied {reply!r}")


def query_answers_exactly_once_on_a_bus_thread(net: Net) -> None:
    """`on_reply` is called exactly once (one answer even from two queryables), on a bus thread."""
    key = net.key("svc/once")
    net.a.serve(key, lambda: b"one")
    net.b.serve(key, lambda: b"two")
    expect(net.until(lambda: query_wait(net.b, key, 0.5) is not None), "a query never got a reply")
    answers = net.inbox()
    net.b.query(key, 0.5, lambda payload: answers.add(payload, threading.get_ident()))
    expect(answers.wait_for(lambda items: len(items) >= 1), "on_reply was never called")
    expect(not answers.wait_for(lambda items: len(items) > 1, 1.0), f"on_reply called twice: {answers.snapshot()}")
    payload, thread = answers.snapshot()[0]
    expect(payload in (b"one", b"two"), f"a query got {payload!r}, want b'one' or b'two'")
    expect(thread != threading.get_ident(), "on_reply ran on the querying thread, inside query()")


# --------------------------------------------------------------------------- timers


def timers_fire_in_order_after_their_delay(net: Net) -> None:
    """Timers fire in the order of their time, at or after it on the bus's clock, on a bus thread."""
    fired, start = net.inbox(), net.a.now()

    def timer(delay: float) -> Callable[[], None]:
        return lambda: fired.add(delay, net.a.now() - start, threading.get_ident())

    for delay in (0.15, 0.05, 0.1):
        net.a.call_later(delay, timer(delay))
    expect(fired.wait_for(lambda items: len(items) == 3), f"of 3 timers {len(fired.snapshot())} fired")
    calls = [cast(tuple[float, float, int], item) for item in fired.snapshot()]
    order = [delay for delay, _, _ in calls]
    expect(order == [0.05, 0.1, 0.15], f"timers of 0.15, 0.05 and 0.1 s fired in the order {order}")
    early = [(delay, round(elapsed, 4)) for delay, elapsed, _ in calls if elapsed < delay]
    expect(not early, f"timers fired before their delay on the bus's clock (delay, elapsed): {early}")
    expect(all(thread != threading.get_ident() for _, _, thread in calls), "a timer ran inside call_later()")


def a_cancelled_timer_never_fires(net: Net) -> None:
    """Closing a timer's handle before it fires cancels it; a fired timer's handle is closed."""
    fired = net.inbox()
    kept = net.a.call_later(0.1, lambda: fired.add("kept"))
    dropped = net.a.call_later(0.05, lambda: fired.add("dropped"))
    dropped.close()
    expect(fired.wait_contains(("kept",)), "a timer never fired")
    expect(fired.snapshot() == [("kept",)], f"a cancelled timer fired: {fired.snapshot()}")
    expect(kept.closed, "a fired timer's handle is not closed")


def closing_the_bus_cancels_its_timers(net: Net) -> None:
    """Closing a bus cancels its timers; `call_later` on a closed bus raises `BusClosedError`."""
    bus, fired = net.bus(), net.inbox()
    bus.call_later(0.05, lambda: fired.add("late"))
    net.close(bus)
    net.a.call_later(0.2, lambda: fired.add("marker"))
    expect(fired.wait_contains(("marker",)), "a timer never fired")
    expect(("late",) not in fired.snapshot(), "a timer of a closed bus fired")
    expect_raises(BusClosedError, "call_later on a closed bus", lambda: bus.call_later(0.1, lambda: None))


# --------------------------------------------------------------------------- close


def close_is_idempotent_and_final(net: Net) -> None:
    """`close()` is idempotent, closes the bus's handles, and any later use raises `BusClosedError`."""
    bus = net.bus()
    key, nothing = net.key("z/k"), lambda *args: None
    sub = bus.subscribe(key, nothing)
    token = bus.declare_token(net.key("z/alive"))
    expect(not bus.closed, "a bus says it is closed before close()")
    net.close(bus)
    net.close(bus)
    expect(bus.closed, "a closed bus says it is not closed")
    sub.close()  # handles of a closed bus close quietly
    token.close()
    expect(sub.closed and token.closed, "a closed bus's handles say they are not closed")
    expect_raises(BusClosedError, "publish on a closed bus", lambda: bus.publish(key, b"x"))
    expect_raises(BusClosedError, "subscribe on a closed bus", lambda: bus.subscribe(key, nothing))
    expect_raises(BusClosedError, "declare_token on a closed bus", lambda: bus.declare_token(net.key("z/alive")))
    expect_raises(BusClosedError, "watch_tokens on a closed bus", lambda: bus.watch_tokens(key, nothing, nothing))
    expect_raises(BusClosedError, "serve on a closed bus", lambda: bus.serve(net.key("z/q"), lambda: b""))
    expect_raises(BusClosedError, "query on a closed bus", lambda: bus.query(net.key("z/q"), 0.1, nothing))


def a_callback_may_close_its_own_bus(net: Net) -> None:
    """A callback may close its own bus (close does not wait for the callback it is called from)."""
    bus, closed, key = net.bus(), threading.Event(), net.key("cc/k")

    def close_everything(key: str, payload: bytes) -> None:
        bus.close()
        closed.set()

    bus.subscribe(key, close_everything)
    deadline = time.monotonic() + net.timeout_s
    while not closed.wait(0.01):
        expect(time.monotonic() < deadline, "a callback that closes its own bus never returned from close()")
        net.a.publish(key, b"x")
    expect(bus.closed, "a bus closed by its callback says it is not closed")


def bus_is_a_context_manager(net: Net) -> None:
    """A bus is a context manager that closes itself on exit."""
    with net.bus() as bus:
        bus.publish(net.key("ctx/k"), b"x")
    expect(bus.closed, "a bus is not closed after its with block")
    expect_raises(BusClosedError, "publish after the with block", lambda: bus.publish(net.key("ctx/k"), b"x"))


QUERY_RULES = (
    query_gets_the_served_reply,
    query_without_replier_answers_none,
    query_times_out_on_a_slow_replier,
    a_raising_handler_gives_no_reply,
    closed_queryable_does_not_reply,
    query_answers_exactly_once_on_a_bus_thread,
)
TIMER_RULES = (
    timers_fire_in_order_after_their_delay,
    a_cancelled_timer_never_fires,
    closing_the_bus_cancels_its_timers,
)
CLOSE_RULES = (close_is_idempotent_and_final, a_callback_may_close_its_own_bus, bus_is_a_context_manager)
