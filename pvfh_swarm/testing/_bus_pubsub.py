"""The bus rules of publish/subscribe and liveliness tokens (see `pvfh_swarm.testing.bus`).

Each rule takes a `Net` and raises `Breach` with what it observed. A rule's docstring's
first line is its summary in `BUS_RULES`.
"""

from __future__ import annotations

import threading
from typing import cast

from pvfh_swarm.protocol.bus import InvalidKeyExpr
from pvfh_swarm.testing._bus_net import PROBE, Breach, Net, expect, expect_raises

# --------------------------------------------------------------------------- pub/sub


def publish_reaches_matching_subscribers(net: Net) -> None:
    """A publish reaches every matching subscriber (`*`: one chunk, `**`: zero or more), its own bus's too.

    Each gets the concrete key (str) and the payload (bytes).
    """
    k = net.key
    exprs = {"exact": k("t/a/x"), "one": k("t/*/x"), "many": k("t/**"), "own": k("t/a/x")}
    inboxes = {name: net.inbox() for name in exprs}
    for name in ("exact", "one", "many"):
        net.b.subscribe(exprs[name], inboxes[name].add)
    net.a.subscribe(exprs["own"], inboxes["own"].add)  # the publisher's own bus sees its samples too
    net.probe(net.a, k("t/a/x"), *inboxes.values())

    keys = ["t/a/x", "t/b/x", "t/a/b/x", "t", "t/a", "u/a/x", "tt/a/x"]
    for key in keys:
        net.a.publish(k(key), key.encode())
    net.a.publish(k("t/a/x"), b"end")
    for name, inbox in inboxes.items():
        where = "on the publisher's own bus" if name == "own" else "on another bus"
        expect(inbox.wait_contains((k("t/a/x"), b"end")), f"a subscriber of {exprs[name]!r} {where} never got a sample")

    want = {"exact": ["t/a/x"], "one": ["t/a/x", "t/b/x"], "many": ["t/a/x", "t/b/x", "t/a/b/x", "t", "t/a"]}
    want["own"] = want["exact"]
    for name, inbox in inboxes.items():
        got = [item for item in inbox.snapshot() if item[1] not in (b"end", PROBE)]  # late probes may trickle in
        wrong = [item for item in got if type(item[0]) is not str or not isinstance(item[1], bytes)]
        expect(not wrong, f"a sample came as {wrong[:1]}, not (str key, bytes payload)")
        expect(
            got == [(k(key), key.encode()) for key in want[name]],
            f"a subscriber of {exprs[name]!r} got {[item[0] for item in got]}, want {[k(key) for key in want[name]]}",
        )


def samples_from_one_publisher_arrive_in_order(net: Net) -> None:
    """Samples from one publisher arrive in the order they were published, across keys."""
    inbox = net.inbox()
    net.b.subscribe(net.key("seq/*"), inbox.add)
    net.probe(net.a, net.key("seq/0"), inbox)
    count = 300
    for i in range(count):
        net.a.publish(net.key(f"seq/{i % 3}"), i.to_bytes(4, "little"))
    last = (net.key(f"seq/{(count - 1) % 3}"), (count - 1).to_bytes(4, "little"))
    expect(inbox.wait_contains(last), f"the last of {count} samples never came (got {len(inbox.snapshot())})")
    received = [int.from_bytes(cast(bytes, p), "little") for _, p in inbox.snapshot() if p != PROBE]
    wrong = next((i for i, n in enumerate(received) if n != i), len(received))
    expect(
        received == list(range(count)),
        f"{count} samples arrived as {received[max(0, wrong - 2) : wrong + 3]} at {wrong} (of {len(received)}), "
        "not in the order published",
    )


def callbacks_never_run_on_the_publishing_thread(net: Net) -> None:
    """Callbacks run on a bus thread, never inside `publish` (which does not wait for them either).

    So a node may publish while holding a lock its callback takes.
    """
    inbox, lock, me = net.inbox(), threading.Lock(), threading.get_ident()

    def record(key: str, payload: bytes) -> None:
        if threading.get_ident() == me:  # inline: the lock below would deadlock the caller
            inbox.add(key, payload, "inline")
            return
        got = lock.acquire(timeout=net.timeout_s)
        inbox.add(key, payload, "thread" if got else "blocked")
        if got:
            lock.release()

    key = net.key("th/k")
    net.a.subscribe(key, record)  # the publisher's own bus: the tempting place to call back inline
    net.probe(net.a, key, inbox)
    with lock:
        net.a.publish(key, b"locked")
    expect(inbox.wait_for(lambda items: any(item[1] == b"locked" for item in items)), "the sample never came")
    how = {item[2] for item in inbox.snapshot()}
    expect("inline" not in how, "a callback ran on the publishing thread, inside publish()")
    expect("blocked" not in how, "publish() waited for the callback to finish (it could not take the caller's lock)")


def callbacks_of_one_subscriber_run_one_at_a_time(net: Net) -> None:
    """One subscriber's callbacks run one at a time: a sample waits while its callback is still running."""
    inbox, lock, release = net.inbox(), threading.Lock(), threading.Event()
    running = [0, 0]  # now, most at once

    def slow(key: str, payload: bytes) -> None:
        with lock:
            running[0] += 1
            running[1] = max(running)
        inbox.add(key, payload)
        if payload == b"first":
            release.wait(net.timeout_s)
        with lock:
            running[0] -= 1

    key = net.key("one/k")
    net.b.subscribe(key, slow)
    net.probe(net.a, key, inbox)
    try:
        net.a.publish(key, b"first")
        expect(inbox.wait_contains((key, b"first")), "a sample never came")
        net.a.publish(key, b"second")
        overlapped = inbox.wait_contains((key, b"second"), min(0.2, net.timeout_s))  # the chance to break it
    finally:
        release.set()
    expect(inbox.wait_contains((key, b"second")), "the sample after a slow callback never came")
    expect(not overlapped and running[1] == 1, "a subscriber's callback was called again while it was still running")


def no_delivery_after_handle_close(net: Net) -> None:
    """Once a subscriber's `Handle.close()` returns, its callback is not called again; close is idempotent."""
    closed, kept = net.inbox(), net.inbox()
    key = net.key("c/k")
    handle = net.b.subscribe(key, closed.add)
    net.b.subscribe(key, kept.add)
    net.probe(net.a, key, closed, kept)
    handle.close()
    handle.close()
    expect(handle.closed, "a closed handle says it is not closed")
    net.a.publish(key, b"after")
    expect(kept.wait_contains((key, b"after")), "a subscriber still open never got the sample")
    expect(closed.snapshot() == [], f"a closed subscriber was called: {closed.snapshot()}")  # same route: by now


def handle_close_waits_for_a_running_callback(net: Net) -> None:
    """A subscriber's `Handle.close()` waits for its callback if that is running on another thread."""
    inbox, entered, release = net.inbox(), threading.Event(), threading.Event()

    def slow(key: str, payload: bytes) -> None:
        inbox.add(key, payload)
        if payload == b"slow":
            entered.set()
            release.wait(net.timeout_s)

    key = net.key("cw/k")
    handle = net.b.subscribe(key, slow)
    net.probe(net.a, key, inbox)
    closer = threading.Thread(target=handle.close, name="bus-check-closer", daemon=True)
    try:
        net.a.publish(key, b"slow")
        expect(entered.wait(net.timeout_s), "a sample never came")
        closer.start()
        closer.join(min(0.2, net.timeout_s))  # the chance to return too early
        early = not closer.is_alive()
    finally:
        release.set()
    closer.join(net.timeout_s)
    expect(not closer.is_alive(), "a subscriber's close() never returned after its callback did")
    expect(not early, "a subscriber's close() returned while its callback was still running")


def a_raising_callback_does_not_stop_delivery(net: Net) -> None:
    """An exception in a callback is swallowed: neither the publisher sees it nor does delivery stop."""
    inbox = net.inbox()

    def explode(key: str, payload: bytes) -> None:
        inbox.add(key, payload)
        if payload != b"end":
            raise RuntimeError("callback failure (raised on purpose by pvfh_swarm.testing.bus)")

    key = net.key("boom")
    net.b.subscribe(key, explode)
    net.probe(net.a, key, inbox)
    for payload in (b"1", b"2", b"end"):
        try:
            net.a.publish(key, payload)
        except RuntimeError as exc:
            raise Breach(f"the callback's exception reached the publisher: {exc!r}") from exc
    expect(inbox.wait_contains((key, b"end")), "delivery stopped after a callback raised")
    expect((key, b"2") in inbox.snapshot(), "a sample was lost after a callback raised")


def invalid_keys_are_rejected(net: Net) -> None:
    """Bad keys raise `InvalidKeyExpr`: a wildcard where a key must be concrete, an empty chunk, `**/**`, `#`."""
    nothing = lambda *args: None  # noqa: E731
    k = net.key
    expect_raises(InvalidKeyExpr, "publish('k/*')", lambda: net.a.publish(k("k/*"), b""))
    expect_raises(InvalidKeyExpr, "subscribe('k//x')", lambda: net.a.subscribe(k("k//x"), nothing))
    expect_raises(InvalidKeyExpr, "declare_token('k/**')", lambda: net.a.declare_token(k("k/**")))
    expect_raises(InvalidKeyExpr, "serve('k/*')", lambda: net.a.serve(k("k/*"), lambda: b""))
    expect_raises(InvalidKeyExpr, "subscribe('k/**/**')", lambda: net.a.subscribe(k("k/**/**"), nothing))
    expect_raises(InvalidKeyExpr, "publish('k/#')", lambda: net.a.publish(k("k/#"), b""))


# --------------------------------------------------------------------------- liveliness


def tokens_alive_before_watching_are_reported(net: Net) -> None:
    """`watch_tokens` first reports the matching tokens alive when it is declared, on any bus, and no others."""
    k = net.key
    net.a.declare_token(k("alive/a"))
    net.a.declare_token(k("other/a"))
    first = net.watch(net.b, k("alive/*"))
    expect(first.wait_contains(("join", k("alive/a"))), "a watcher never reported a token alive on another bus")
    late = net.watch(net.b, k("alive/*"))
    expect(late.wait_contains(("join", k("alive/a"))), "a second watcher did not report a token alive before it")
    third = net.watch(net.bus(), k("alive/**"))
    expect(third.wait_contains(("join", k("alive/a"))), "a watcher on a third bus never reported the token")
    seen = first.snapshot() + late.snapshot() + third.snapshot()
    expect(("join", k("other/a")) not in seen, "a watcher reported a token that does not match its expression")


def token_join_and_leave_on_close(net: Net) -> None:
    """A token joins once when declared and leaves once when its handle is closed (close is idempotent)."""
    key = net.key("alive/late")
    inbox = net.watch(net.b, net.key("alive/*"))
    token = net.a.declare_token(key)
    expect(inbox.wait_contains(("join", key)), "a declared token was never reported")
    token.close()
    token.close()
    expect(inbox.wait_contains(("leave", key)), "a closed token never left")
    expect(inbox.snapshot() == [("join", key), ("leave", key)], f"reported {inbox.snapshot()}, want join then leave")


def tokens_leave_when_their_bus_closes(net: Net) -> None:
    """Every token of a bus leaves when that bus closes."""
    k = net.key
    inbox = net.watch(net.b, k("alive/*"))
    other = net.bus()
    other.declare_token(k("alive/c1"))
    other.declare_token(k("alive/c2"))
    joined = {("join", k("alive/c1")), ("join", k("alive/c2"))}
    expect(inbox.wait_for(lambda items: joined <= set(items)), f"tokens not reported: {inbox.snapshot()}")
    net.close(other)
    left = {("leave", k("alive/c1")), ("leave", k("alive/c2"))}
    expect(inbox.wait_for(lambda items: left <= set(items)), f"a closed bus's tokens did not leave: {inbox.snapshot()}")


def tokens_are_aggregated_by_key(net: Net) -> None:
    """Tokens are aggregated by key: a key joins with its first token and leaves with its last."""
    key = net.key("alive/shared")
    inbox = net.watch(net.b, net.key("alive/*"))
    first = net.a.declare_token(key)
    expect(inbox.wait_contains(("join", key)), "a declared token was never reported")
    other = net.bus()
    second = other.declare_token(key)
    # one session's declarations arrive in order: once a token declared after `second` on the same bus
    # is reported, `second` is known to the network (two buses' declarations are not ordered)
    ready = net.key("alive/ready")
    other.declare_token(ready)
    expect(inbox.wait_contains(("join", ready)), "a declared token was never reported")
    first.close()
    marker = net.key("alive/marker")
    net.a.declare_token(marker)
    expect(inbox.wait_contains(("join", marker)), "a declared token was never reported")
    expect(("leave", key) not in inbox.snapshot(), "a key left while another bus still held a token on it")
    second.close()
    expect(inbox.wait_contains(("leave", key)), "a key did not leave when its last token closed")
    reports = [item for item in inbox.snapshot() if item[1] == key]
    expect(reports == [("join", key), ("leave", key)], f"reported {reports} for one key, want one join, one leave")


def closed_watcher_reports_nothing(net: Net) -> None:
    """After a watcher's handle is closed it reports nothing more."""
    k = net.key
    closed, kept = net.inbox(), net.watch(net.b, k("alive/*"))
    handle = net.b.watch_tokens(k("alive/*"), lambda key: closed.add("join", key), lambda key: None)
    net.a.declare_token(k("alive/x"))
    expect(closed.wait_contains(("join", k("alive/x"))), "a watcher never reported a declared token")
    expect(kept.wait_contains(("join", k("alive/x"))), "a watcher never reported a declared token")
    handle.close()
    net.a.declare_token(k("alive/y"))
    expect(kept.wait_contains(("join", k("alive/y"))), "a watcher still open never reported a declared token")
    expect(("join", k("alive/y")) not in closed.snapshot(), "a closed watcher reported a token")


PUBSUB_RULES = (
    publish_reaches_matching_subscribers,
    samples_from_one_publisher_arrive_in_order,
    callbacks_never_run_on_the_publishing_thread,
    callbacks_of_one_subscriber_run_one_at_a_time,
    no_delivery_after_handle_close,
    handle_close_waits_for_a_running_callback,
    a_raising_callback_does_not_stop_delivery,
    invalid_keys_are_rejected,
)
TOKEN_RULES = (
    tokens_alive_before_watching_are_reported,
    token_join_and_leave_on_close,
    tokens_leave_when_their_bus_closes,
    tokens_are_aggregated_by_key,
    closed_watcher_reports_nothing,
)
