"""Zenoh round trip between two processes: the floor the runtime is compared against.

A child process opens a Zenoh *router* (as the world does) and echoes every
sample it receives on `bench/rtt/ping` back on `bench/rtt/pong`. This process
opens a *client* session connected to it over TCP loopback (as an agent does),
publishes pings of `--payload-bytes` (default 100, about one encoded Command or
Feedback) and times each until its pong arrives. Both legs are real Zenoh
pub/sub through the router's TCP link.

`--layer raw` (default) uses the zenoh API directly: no codec, no `Bus`.
`--layer bus` does the same through `protocol.transports.zenoh_bus.ZenohBus`, to show what
the wrapper adds. Both use `zenoh_config`, the config the runtime uses.

Two ways of waiting (`--wait`):

- `callback` (default): the pong callback records the RTT and publishes the
  next ping itself, with no hand-off to another Python thread: the floor.
- `event`: the main thread publishes, then blocks on a `threading.Event` that
  the pong callback sets: one more thread wake-up per round trip, which is what
  a node whose logic runs off the callback thread pays.

Usage:

    python bench/bench_rtt.py                       # 2000 pings, the runtime's QoS
    python bench/bench_rtt.py --count 5000 --json
    python bench/bench_rtt.py --express             # each sample sent at once, unbatched
    python bench/bench_rtt.py --priority data --congestion drop   # with batching: Zenoh's defaults
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Protocol

import zenoh

from pvfh_swarm.protocol.transports.zenoh_bus import DEFAULT_QOS, PublisherQos, ZenohBus, free_tcp_port, zenoh_config

PING_KEY = "bench/rtt/ping"
PONG_KEY = "bench/rtt/pong"
READY_TOKEN = "bench/rtt/ponger"
"""Liveliness token the ponger declares once it echoes."""

STARTUP_TIMEOUT_S = 15.0
REPLY_TIMEOUT_S = 2.0
WARMUP_PINGS = 200
PROBE_SEQ = 1 << 62
"""Sequence number of the probes sent until the route exists (never timed)."""

PRIORITIES = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "data": zenoh.Priority.DATA,
}
CONGESTION = {"drop": zenoh.CongestionControl.DROP, "block": zenoh.CongestionControl.BLOCK}


@dataclass(frozen=True, slots=True)
class Settings:
    """What both sides use: layer, publisher QoS, callback threading, extra config.

    Attributes:
        layer: "raw" (zenoh API) or "bus" (`ZenohBus`).
        express: Publish without batching.
        priority: A key of PRIORITIES.
        congestion: A key of CONGESTION.
        direct: Run raw callbacks on Zenoh's network thread (`indirect=False`)
            instead of zenoh-python's per-callback Python thread.
        config: Extra Zenoh config (path, JSON5 value) for both sessions.
    """

    layer: str = "raw"
    express: bool = DEFAULT_QOS.express
    priority: str = "real_time"
    congestion: str = "block"
    direct: bool = False
    config: tuple[tuple[str, str], ...] = ()

    @property
    def qos(self) -> PublisherQos:
        """The publisher QoS."""
        return PublisherQos(self.express, PRIORITIES[self.priority], CONGESTION[self.congestion])

    def zenoh_config(self, mode: str, endpoint: str) -> zenoh.Config:
        """The session config of the router (listens) or the client (connects, retrying)."""
        if mode == "router":
            return zenoh_config("router", listen=[endpoint], extra_json5=dict(self.config))
        return zenoh_config("client", connect=[endpoint], connect_timeout_ms=10_000, extra_json5=dict(self.config))

    def args(self) -> list[str]:
        """These settings as command-line arguments (to pass to the ponger)."""
        return [
            f"--layer={self.layer}",
            "--express" if self.express else "--no-express",
            f"--priority={self.priority}",
            f"--congestion={self.congestion}",
            "--direct" if self.direct else "--no-direct",
            *(f"--config={key}={value}" for key, value in self.config),
        ]


class Ends(Protocol):
    """One side's session, reduced to what a ping or a pong needs."""

    def publish(self, key: str, payload: bytes) -> None: ...
    def subscribe(self, key: str, callback: Callable[[bytes], None]) -> None: ...
    def declare_token(self, key: str) -> None: ...
    def on_token(self, key: str, callback: Callable[[], None]) -> None: ...
    def close(self) -> None: ...


class RawEnds:
    """Ends over the zenoh API: cached publishers with `settings.qos`."""

    def __init__(self, settings: Settings, mode: str, endpoint: str) -> None:
        self.settings = settings
        self.session = zenoh.open(settings.zenoh_config(mode, endpoint))
        self.publishers: dict[str, zenoh.Publisher] = {}
        self.keep: list[object] = []  # tokens are undeclared when garbage-collected

    def publish(self, key: str, payload: bytes) -> None:
        publisher = self.publishers.get(key)
        if publisher is None:
            qos = self.settings.qos
            publisher = self.publishers[key] = self.session.declare_publisher(
                key, express=qos.express, priority=qos.priority, congestion_control=qos.congestion_control
            )
        publisher.put(payload)

    def subscribe(self, key: str, callback: Callable[[bytes], None]) -> None:
        handler: zenoh.handlers.Callback[zenoh.Sample] = zenoh.handlers.Callback(
            lambda sample: callback(sample.payload.to_bytes()), indirect=not self.settings.direct
        )
        self.session.declare_subscriber(key, handler)

    def declare_token(self, key: str) -> None:
        self.keep.append(self.session.liveliness().declare_token(key))

    def on_token(self, key: str, callback: Callable[[], None]) -> None:
        self.session.liveliness().declare_subscriber(key, lambda _sample: callback(), history=True)

    def close(self) -> None:
        self.session.close()  # type: ignore[no-untyped-call]


class BusEnds:
    """Ends over `ZenohBus`."""

    def __init__(self, settings: Settings, mode: str, endpoint: str) -> None:
        self.bus = ZenohBus(settings.zenoh_config(mode, endpoint), qos=settings.qos)

    def publish(self, key: str, payload: bytes) -> None:
        self.bus.publish(key, payload)

    def subscribe(self, key: str, callback: Callable[[bytes], None]) -> None:
        self.bus.subscribe(key, lambda _key, payload: callback(payload))

    def declare_token(self, key: str) -> None:
        self.bus.declare_token(key)

    def on_token(self, key: str, callback: Callable[[], None]) -> None:
        self.bus.watch_tokens(key, lambda _key: callback(), lambda _key: None)

    def close(self) -> None:
        self.bus.close()


def open_ends(settings: Settings, mode: str, endpoint: str) -> Ends:
    """The session for `settings.layer`."""
    return RawEnds(settings, mode, endpoint) if settings.layer == "raw" else BusEnds(settings, mode, endpoint)


@dataclass(frozen=True, slots=True)
class Result:
    """RTT statistics in microseconds."""

    count: int
    lost: int
    payload_bytes: int
    wait: str
    settings: Settings
    rtt_us_median: float
    rtt_us_p99: float
    rtt_us_min: float
    rtt_us_mean: float


def run_ponger(endpoint: str, settings: Settings) -> None:
    """Router + echo: republish every ping as a pong until stdin closes."""
    ends = open_ends(settings, "router", endpoint)
    try:
        ends.subscribe(PING_KEY, lambda payload: ends.publish(PONG_KEY, payload))
        ends.declare_token(READY_TOKEN)
        sys.stdin.read()  # the parent closes our stdin, or kills us, when done
    finally:
        ends.close()


def percentile(sorted_values: Sequence[float], q: float) -> float:
    """Nearest-rank percentile of an ascending sequence (q in (0, 1])."""
    return sorted_values[max(0, math.ceil(q * len(sorted_values)) - 1)]


class Pinger:
    """Sends numbered pings and times their pongs (see the module docstring for `wait`)."""

    def __init__(self, ends: Ends, count: int, payload_bytes: int, wait: str) -> None:
        self.ends = ends
        self.total = WARMUP_PINGS + count
        self.filler = b"x" * max(0, payload_bytes - 8)
        self.wait = wait
        self.rtts_ns: list[int] = []
        self.lost = 0
        self.lock = threading.Lock()
        self.seq = -1
        self.t0_ns = 0
        self.t1_ns = 0
        self.pong = threading.Event()
        self.done = threading.Event()

    def send(self, seq: int) -> None:
        self.seq, self.t0_ns = seq, time.perf_counter_ns()
        self.ends.publish(PING_KEY, seq.to_bytes(8, "little") + self.filler)

    def on_pong(self, payload: bytes) -> None:
        t1_ns = time.perf_counter_ns()
        seq = int.from_bytes(payload[:8], "little")
        if self.wait == "event" or seq == PROBE_SEQ:
            if seq == self.seq:
                self.t1_ns = t1_ns
                self.pong.set()
            return
        with self.lock:
            if seq != self.seq:
                return  # the late pong of a ping already given up on
            if seq >= WARMUP_PINGS:
                self.rtts_ns.append(t1_ns - self.t0_ns)
            if seq + 1 < self.total:
                self.send(seq + 1)
            else:
                self.done.set()

    def connect(self) -> None:
        """Wait for the ponger, then probe until the ping -> pong route exists."""
        ready = threading.Event()
        self.ends.on_token(READY_TOKEN, ready.set)
        if not ready.wait(STARTUP_TIMEOUT_S):
            raise RuntimeError(f"ponger not ready within {STARTUP_TIMEOUT_S} s")
        self.ends.subscribe(PONG_KEY, self.on_pong)
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        self.send(PROBE_SEQ)
        while not self.pong.wait(0.05):
            if time.monotonic() > deadline:
                raise RuntimeError("no pong within the startup timeout")
            self.send(PROBE_SEQ)
        self.pong.clear()

    def run(self) -> None:
        """Time every ping; a ping without a pong within REPLY_TIMEOUT_S counts as lost."""
        if self.wait == "callback":
            with self.lock:
                self.send(0)
            while not self.done.wait(REPLY_TIMEOUT_S):
                with self.lock:
                    self.lost += 1
                    if self.seq + 1 >= self.total:
                        break
                    self.send(self.seq + 1)
            return
        for seq in range(self.total):
            self.pong.clear()
            self.send(seq)
            if not self.pong.wait(REPLY_TIMEOUT_S):
                self.lost += 1
            elif seq >= WARMUP_PINGS:
                self.rtts_ns.append(self.t1_ns - self.t0_ns)


def measure(endpoint: str, settings: Settings, count: int, payload_bytes: int, wait: str) -> Result:
    """Connect as a client and time `count` round trips (after WARMUP_PINGS untimed ones)."""
    ends = open_ends(settings, "client", endpoint)
    try:
        pinger = Pinger(ends, count, payload_bytes, wait)
        pinger.connect()
        pinger.run()
    finally:
        ends.close()
    rtts_us = sorted(ns / 1000.0 for ns in pinger.rtts_ns)
    if not rtts_us:
        raise RuntimeError("every ping was lost")
    return Result(
        count=len(rtts_us),
        lost=pinger.lost,
        payload_bytes=8 + len(pinger.filler),
        wait=wait,
        settings=settings,
        rtt_us_median=statistics.median(rtts_us),
        rtt_us_p99=percentile(rtts_us, 0.99),
        rtt_us_min=rtts_us[0],
        rtt_us_mean=statistics.fmean(rtts_us),
    )


def main(count: int, payload_bytes: int, wait: str, settings: Settings, as_json: bool) -> Result:
    """Start the router+ponger child, measure from here, print and return the result."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    child = subprocess.Popen(
        [sys.executable, os.path.abspath(__file__), "--role=ponger", f"--endpoint={endpoint}", *settings.args()],
        stdin=subprocess.PIPE,
    )
    try:
        result = measure(endpoint, settings, count, payload_bytes, wait)
    finally:
        child.kill()
        child.wait()
        if child.stdin is not None:
            child.stdin.close()
    if as_json:
        print(json.dumps(asdict(result)))
        return result
    s = settings
    print(
        f"settings: layer={s.layer} express={s.express} priority={s.priority} congestion={s.congestion} "
        f"direct={s.direct} wait={wait} payload={result.payload_bytes} B config={dict(s.config)}"
    )
    print(f"count: {result.count} (lost {result.lost})")
    print(f"rtt_us_median: {result.rtt_us_median:.1f} us")
    print(f"rtt_us_p99: {result.rtt_us_p99:.1f} us")
    print(f"rtt_us_min: {result.rtt_us_min:.1f} us")
    return result


if __name__ == "__main__":
    defaults = Settings()
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--count", type=int, default=2000, help="timed pings (after the warm-up)")
    parser.add_argument("--payload-bytes", type=int, default=100, help="ping payload size")
    parser.add_argument("--wait", choices=("callback", "event"), default="callback")
    parser.add_argument("--layer", choices=("raw", "bus"), default=defaults.layer)
    parser.add_argument("--express", action=argparse.BooleanOptionalAction, default=defaults.express)
    parser.add_argument("--priority", choices=sorted(PRIORITIES), default=defaults.priority)
    parser.add_argument("--congestion", choices=sorted(CONGESTION), default=defaults.congestion)
    parser.add_argument("--direct", action=argparse.BooleanOptionalAction, default=defaults.direct)
    parser.add_argument("--config", action="append", default=[], metavar="PATH=JSON5", help="extra Zenoh config")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--role", choices=("pinger", "ponger"), default="pinger", help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", default="", help=argparse.SUPPRESS)
    args = parser.parse_args()
    chosen = Settings(
        layer=args.layer,
        express=args.express,
        priority=args.priority,
        congestion=args.congestion,
        direct=args.direct,
        config=tuple((path, value) for path, value in (item.split("=", 1) for item in args.config)),
    )
    if args.role == "ponger":
        run_ponger(args.endpoint, chosen)
    else:
        main(args.count, args.payload_bytes, args.wait, chosen, args.json)
