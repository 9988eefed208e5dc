"""`ZenohBus`: the `Bus` over a real Zenoh session (zenoh-python 1.x).

The world process opens a router (`zenoh_config("router", listen=[...])`, an
embedded router in its own session); agents, the recorder and the orchestrator
open clients that connect to it (`zenoh_config("client", connect=[...])`).

Threads: Zenoh calls every callback (subscriber, token watcher, queryable) on a
Python thread of its own, one per declaration (zenoh-python's "indirect"
callbacks), never on the caller's thread. One declaration's callbacks run one
at a time; different declarations' callbacks may run concurrently. A slow
callback delays only its own declaration, but must still not block for long.
A callback may close its handle or the whole bus.

Shutdown: those callback threads are not daemons, so a process that exits with
a session open would hang; every `ZenohBus` therefore closes itself when the
interpreter shuts down (before non-daemon threads are joined). Close it
explicitly (it is a context manager) to make its tokens leave at a time of your
choosing.

Latency and loss: publishers are declared once per key and cached, with the
QoS in `DEFAULT_QOS`: batched (not express), real-time priority lane, and
congestion control BLOCK. Batching lets Zenoh put the samples queued on a link
while it is busy into one write: a lockstep step is a burst (the world's
feedback to every robot and the tick; an agent's pose, events and command), and
on a loaded 2-core machine batched runs step 1.2-1.4x faster than express ones
(10 and 100 robots, docs/PERFORMANCE.md), while an idle loopback round trip
moves by less than the run-to-run noise (`bench/bench_rtt.py`). BLOCK is
chosen because Zenoh's default, DROP, lost samples of 50-200-message bursts
through the router in our tests, and a dropped command is a missed deadline.
The price: a publisher whose peer stops reading blocks (Zenoh closes such a
link after `transport/link/tx/queue/congestion_control/block/wait_before_close`).
"""

from __future__ import annotations

import atexit
import logging
import os
import threading
import time
import weakref
from collections.abc import Callable, Mapping, Sequence
from typing import Literal

import msgspec
import zenoh

from pvfh_swarm.protocol.bus import (
    Bus,
    QueryHandler,
    ReplyCallback,
    SampleCallback,
    TokenCallback,
    check_key,
    check_key_expr,
)
from pvfh_swarm.protocol.handles import Gate, Handle, HandleSet, call_logged
from pvfh_swarm.protocol.transports.scheduler import ThreadedScheduler, schedule_timer

Mode = Literal["router", "peer", "client"]

CONNECT_RETRY_JSON5 = "{period_init_ms: 50, period_max_ms: 500, period_increase_factor: 2}"
"""How often a session retries its connect endpoints while `connect_timeout_ms` lasts."""

SWARM_PROFILE: Mapping[Mode, Mapping[str, object]] = {
    # Hundreds of agents open their sessions to the world's router within a second or two:
    # Zenoh's defaults (100 handshakes pending at once, 1000 sessions, 10 s to open or
    # accept a link) refuse or time out part of such a storm on a busy 2-core machine.
    # The values follow rmw_zenoh's router profile for large ROS 2 systems, sized to
    # the protocol's robot limit (4096) plus observers.
    "router": {
        # Shared memory is on by default in Zenoh 1.x, and each session that negotiates it takes one of
        # a few hundred counters of a segment: the 352nd client of a router is refused ("No available
        # SHM counters"). Payloads here are small msgpack maps; nothing uses shared memory.
        "transport/shared_memory/enabled": False,
        "transport/unicast/accept_pending": 8192,
        "transport/unicast/max_sessions": 8192,
        "transport/unicast/accept_timeout": 60000,
        "transport/unicast/open_timeout": 60000,
    },
    "peer": {
        "transport/shared_memory/enabled": False,
        "transport/unicast/open_timeout": 60000,
        "transport/unicast/accept_timeout": 60000,
    },
    "client": {"transport/shared_memory/enabled": False, "transport/unicast/open_timeout": 60000},
}
"""The large-swarm settings every session starts from (a config file's own values win)."""


class PublisherQos(msgspec.Struct, frozen=True):
    """The QoS every publisher of a `ZenohBus` is declared with.

    Attributes:
        express: Send each sample at once instead of letting Zenoh batch it.
        priority: Zenoh priority lane (per-priority queues; REAL_TIME is served first).
        congestion_control: BLOCK (wait for room in a full queue, never drop) or
            DROP (never wait; may drop when a queue is full).
    """

    express: bool = False
    priority: zenoh.Priority = zenoh.Priority.REAL_TIME
    congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK


DEFAULT_QOS = PublisherQos()
"""The publisher QoS of the runtime's sessions (see the module docstring and bench/bench_rtt.py)."""


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for tests and benches)."""
    import socket  # not at the top: no robot process needs it (~0.25 MB)

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


ZENOH_RUNTIME_ENV = "ZENOH_RUNTIME"
"""The environment variable Zenoh reads its runtime pools' sizes from (RON), once, at its first session."""

ROUTER_RX_WORKERS = 4
"""Worker threads of the receive pool of a process that routes for a swarm (Zenoh's default: 2).

A session whose link dies silently (a board's cable pulled, its Wi-Fi gone) is
closed by its receive task when the lease expires, and that close blocks the
worker thread for up to Zenoh's TCP linger time (10 s, fixed at build time)
while the unacknowledged bytes wait for a peer that is gone. With the default
two workers, two such sessions (one board with two robots) stop every other
link's receive for those 10 s: the healthy robots miss every deadline until
then (tests/test_netns.py). Each silent loss holds one worker: with four, up
to three sessions lost at once leave one free. Four did not measurably slow a
100-robot run (5 runs each, alternating: median ratio 0.99 to two); eight may
have (median 0.93 over 4 noisy pairs). A base station whose boards each carry
more robots sets `ZENOH_RUNTIME` itself (docs/DEPLOY.md).
"""


def prepare_router_runtime() -> None:
    """Size Zenoh's receive pool for a router (`ROUTER_RX_WORKERS`), unless `ZENOH_RUNTIME` is set already.

    Call it before the process opens its first session: Zenoh reads the variable once.
    """
    os.environ.setdefault(ZENOH_RUNTIME_ENV, f"(rx: (worker_threads: {ROUTER_RX_WORKERS}))")


def zenoh_config(
    mode: Mode,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    *,
    multicast_scouting: bool = False,
    lease_ms: int | None = None,
    connect_timeout_ms: int | None = None,
    config_file: str | os.PathLike[str] | None = None,
    extra_json5: Mapping[str, str] | None = None,
) -> zenoh.Config:
    """Build a Zenoh config.

    Args:
        mode: "router" (the world), "client" (agents and tools) or "peer".
        listen: Endpoints to listen on, e.g. "tcp/127.0.0.1:7447". None by
            default: unlike Zenoh's own default, a router does not open
            tcp/[::]:7447 unless asked.
        connect: Endpoints to connect to.
        multicast_scouting: Discover peers by UDP multicast. Off by default
            (tests use loopback only); when off, Zenoh's 500 ms scouting delay
            on `open` is also turned off.
        lease_ms: Link lease (ms): how long a silent link (e.g. a host that lost
            power) lives before its tokens leave. A killed *process* is noticed
            sooner, when the OS closes its socket. Zenoh's default is 10000.
        connect_timeout_ms: How long `open` retries the connect endpoints (every
            50-500 ms) before giving up; -1 retries forever. None keeps Zenoh's
            default, under which a client fails at once if no router listens yet.
        config_file: A Zenoh JSON5 config file. Whatever it sets wins over the
            settings above (they only fill in what it leaves unset).
        extra_json5: More settings, config path -> JSON5 value, applied last.

    Returns:
        The config, for `ZenohBus` or `zenoh.open`.

    Raises:
        ValueError: a bad mode, or a config file that cannot be read or parsed (named).
    """
    if mode not in ("router", "peer", "client"):
        raise ValueError(f"mode {mode!r} must be 'router', 'peer' or 'client'")
    conf = _read_config(config_file)
    put = _filler(conf, from_file=config_file is not None)
    put("mode", mode)
    put("listen/endpoints", list(listen))
    put("connect/endpoints", list(connect))
    put("scouting/multicast/enabled", multicast_scouting)
    for path, value in SWARM_PROFILE[mode].items():
        put(path, value)
    if conf.get_json("scouting/multicast/enabled") == "false":
        put("scouting/delay", 0)  # nothing to wait for
    if lease_ms is not None:
        put("transport/link/tx/lease", lease_ms)
    if connect_timeout_ms is not None:
        put("connect/timeout_ms", connect_timeout_ms)
        put("connect/retry", CONNECT_RETRY_JSON5, raw=True)
    for path, value in (extra_json5 or {}).items():
        conf.insert_json5(path, value)
    return conf


def _read_config(config_file: str | os.PathLike[str] | None) -> zenoh.Config:
    """The Zenoh config of `config_file` (Zenoh's defaults if None); ValueError naming the file."""
    try:
        return zenoh.Config.from_file(os.fspath(config_file)) if config_file is not None else zenoh.Config()
    except Exception as exc:  # zenoh's own error type: missing file, bad JSON5, unknown key
        raise ValueError(f"Zenoh config file {str(config_file)!r}: {exc}") from None


def _filler(conf: zenoh.Config, *, from_file: bool) -> Callable[..., None]:
    """put(path, value, raw=False): set `path` in `conf` unless a config file set it (JSON, or JSON5 if raw)."""
    unset = zenoh.Config()

    def put(path: str, value: object, *, raw: bool = False) -> None:
        if from_file and conf.get_json(path) != unset.get_json(path):
            return  # the file set it
        conf.insert_json5(path, value if raw else msgspec.json.encode(value).decode())

    return put


class ZenohBus(Bus):
    """A `Bus` over one Zenoh session, which it opens and owns.

    Args:
        config: The session's config (see `zenoh_config`).
        qos: The QoS of every publisher.

    Raises:
        zenoh.ZError: The session could not be opened (e.g. a client found no router).
    """

    def __init__(self, config: zenoh.Config, *, qos: PublisherQos = DEFAULT_QOS) -> None:
        self.qos = qos
        self.lease_s = float(msgspec.json.decode(config.get_json("transport/link/tx/lease"))) / 1000.0
        """The session's link lease (s): a flag's, a config file's or Zenoh's default."""
        self._session = zenoh.open(config)
        self._handles = HandleSet()
        self._lock = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._timers = ThreadedScheduler("zenoh-bus-timers")  # its thread starts with the first timer
        # zenoh-python's callback threads are not daemons: a process that ends with a
        # session still open never exits. So close at interpreter shutdown, in the
        # hook CPython runs *before* it joins non-daemon threads (atexit runs after).
        register = getattr(threading, "_register_atexit", atexit.register)
        register(_close_if_alive, weakref.ref(self))

    @property
    def session(self) -> zenoh.Session:
        """The underlying session (for diagnostics such as `session.info`)."""
        return self._session

    @property
    def closed(self) -> bool:
        """Whether `close()` has been called."""
        return self._handles.closed

    def declare_publisher(self, key: str) -> zenoh.Publisher:
        """Declare the publisher of `key` now, not at its first publish.

        A Zenoh publisher filters on the writer's side: it sends to the subscribers it knows of, which it
        learns from its router after its declaration (under `--secure`, only those the ACL lets it see).
        A key whose one rare message matters (the orchestrator's `robot_exited`) is declared ahead, so
        that whether that message goes out does not depend on how far the declaration has got.
        """
        with self._lock:
            self._handles.check_open()
            publisher = self._publishers.get(key)
            if publisher is None:
                publisher = self._publishers[key] = self._session.declare_publisher(
                    check_key(key),
                    express=self.qos.express,
                    priority=self.qos.priority,
                    congestion_control=self.qos.congestion_control,
                )
        return publisher

    def publish(self, key: str, payload: bytes) -> None:
        """See `Bus.publish`. The first publish on a key declares its publisher."""
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self.declare_publisher(key)
        self._handles.check_open()
        publisher.put(payload)

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Handle:
        """See `Bus.subscribe`. `callback` runs on a Zenoh thread."""
        check_key_expr(key_expr)
        self._handles.check_open()
        gate = Gate()
        what = f"subscriber {key_expr!r}"
        put = zenoh.SampleKind.PUT

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == put:
                gate.call(what, callback, str(sample.key_expr), sample.payload.to_bytes())

        subscriber = self._session.declare_subscriber(key_expr, on_sample)
        return self._handles.track(lambda: _undeclare(gate, subscriber))

    def declare_token(self, key: str) -> Handle:
        """See `Bus.declare_token`."""
        check_key(key)
        self._handles.check_open()
        token = self._session.liveliness().declare_token(key)  # undeclared if garbage-collected
        return self._handles.track(token.undeclare, token=True)

    def watch_tokens(self, key_expr: str, on_join: TokenCallback, on_leave: TokenCallback) -> Handle:
        """See `Bus.watch_tokens`. The callbacks run on a Zenoh thread."""
        check_key_expr(key_expr)
        self._handles.check_open()
        gate = Gate()
        put = zenoh.SampleKind.PUT

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == put:
                gate.call(f"on_join of {key_expr!r}", on_join, str(sample.key_expr))
            else:
                gate.call(f"on_leave of {key_expr!r}", on_leave, str(sample.key_expr))

        subscriber = self._session.liveliness().declare_subscriber(key_expr, on_sample, history=True)
        return self._handles.track(lambda: _undeclare(gate, subscriber))

    def serve(self, key: str, handler: QueryHandler) -> Handle:
        """See `Bus.serve`. `handler` runs on a Zenoh thread; if it raises, the query gets no reply."""
        check_key(key)
        self._handles.check_open()
        gate = Gate()

        def on_query(query: zenoh.Query) -> None:
            with query:  # dropping the query tells the querier that this replier is done
                gate.call(f"queryable {key!r}", lambda: query.reply(key, handler()))

        queryable = self._session.declare_queryable(key, on_query)
        return self._handles.track(lambda: _undeclare(gate, queryable))

    def query(self, key: str, timeout_s: float, on_reply: ReplyCallback) -> None:
        """See `Bus.query`. `on_reply` runs on a Zenoh thread, at the first good reply or when the query ends."""
        check_key_expr(key)
        self._handles.check_open()
        answered = threading.Lock()
        what = f"reply callback of {key!r}"

        def answer(payload: bytes | None) -> None:
            if answered.acquire(blocking=False):  # the first answer wins
                call_logged(what, on_reply, payload)

        def on_item(reply: zenoh.Reply) -> None:
            ok = reply.ok
            if ok is not None:
                answer(ok.payload.to_bytes())

        # `drop` runs once every replier has answered or the timeout has passed.
        handler = zenoh.handlers.Callback(on_item, lambda: answer(None))
        self._session.get(key, handler, timeout=max(timeout_s, 0.001), consolidation=zenoh.ConsolidationMode.NONE)

    def now(self) -> float:
        """See `Bus.now`: the monotonic clock."""
        return time.monotonic()

    def call_later(self, delay_s: float, fn: Callable[[], None]) -> Handle:
        """See `Bus.call_later`. Timers run on one thread of this bus, one at a time."""
        return schedule_timer(self._handles, lambda timer: self._timers.schedule(delay_s, timer), fn)

    def close(self) -> None:
        """See `Bus.close`: undeclares everything (tokens last), then closes the session."""
        if self._handles.close_all():
            self._timers.stop()
            with self._lock:
                self._publishers.clear()
            try:
                self._session.close()  # type: ignore[no-untyped-call]  # zenoh's stub lacks '-> None'
            except zenoh.ZError as exc:  # a router busy with a thousand peers: the session is gone all the same
                logging.getLogger("pvfh_swarm.bus").warning("closing the Zenoh session: %s", exc)


def _close_if_alive(bus: weakref.ref[ZenohBus]) -> None:
    alive = bus()
    if alive is not None:
        alive.close()


def _undeclare(gate: Gate, declared: zenoh.Subscriber[None] | zenoh.Queryable[None]) -> None:
    gate.shut()  # first, so that no callback starts while (or after) Zenoh undeclares
    declared.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub lacks '-> None'
