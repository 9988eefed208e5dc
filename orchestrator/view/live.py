"""The live view: a Foxglove WebSocket server (foxglove-sdk) showing a run as it goes.

`LiveView` has the shape of the recorder's other observer (`on_message(msg,
log_time_ns)`, in bus order), plus `on_payload` for raw bus payloads (the
`pvfh-view --connect` subscriber), `begin_run` and `close`. It logs the frames
of `orchestrator.view.scene` (the same bytes the log file gets) on a server of its
own (`foxglove.Context`), stamped with the step time.

Never slowing the run: `on_message` and `on_payload` only append to a queue
and return (no lock, no I/O, no decoding); a worker thread decodes, updates the
scene (every message, so the rebuilt coverage has no holes) and logs, taking
what has queued at most `FRAME_PERIOD_S` apart. Steps that wait longer than
`lag_s` (step time) behind the newest waiting one are not rendered, only
counted in `steps_dropped`: the viewer drops, the robots do not wait. Past the
worker, foxglove-sdk keeps a bounded queue per client (`message_backlog_size`)
and drops a slow client's oldest messages. With no client subscribed, the
worker keeps the state and renders nothing.

A client that subscribes late gets the map (field, obstacles, goal) again; the
rest comes with the next step. Only this module and `orchestrator.view.replay`
import foxglove-sdk (the `view` extra); `load_sdk` names the extra when it is
missing.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.orchestrator.view.channels import CHANNELS, FINAL_EVENTS, JSON_ENCODING, MAP_TOPIC, SCHEMA_ENCODING
from pvfh_swarm.orchestrator.view.scene import Frame, SceneBuilder
from pvfh_swarm.protocol.codec import DecodeError, decode
from pvfh_swarm.protocol.messages import Event, Feedback, Message, Tick

VIEW_EXTRA = "view"
"""The package extra that brings foxglove-sdk."""
DEFAULT_PORT = 8765
"""Foxglove's usual WebSocket port."""
DEFAULT_HOST = "127.0.0.1"
DEFAULT_LAG_S = 0.5
"""A worker that finds steps older than this behind the newest waiting skips them."""
FRAME_PERIOD_S = 1 / 60
"""The worker takes what has queued at most this often: a run's thread is not made to hand
over the interpreter lock at every step (Foxglove redraws at about this rate anyway)."""
DEFAULT_LINGER_S = 1.0
"""How long `close` waits for subscribed clients to receive the last frames and leave."""
STOP_TIMEOUT_S = 0.5
"""How long stopping the server may take past the linger (a client that never finished connecting
holds foxglove-sdk's stop: the process exits without it)."""
QUEUE_MAX = 1 << 18
"""Most messages waiting for the worker; past this, new ones are dropped (counted)."""
SERVER_NAME = "pvfh-swarm"


class ViewUnavailable(RuntimeError):
    """The live view cannot run: foxglove-sdk is missing, or the port cannot be had."""


def load_sdk() -> ModuleType:
    """Import foxglove-sdk, or raise ViewUnavailable naming the extra that installs it."""
    try:
        import foxglove
        import foxglove.websocket  # the server half (absent on some platforms)
    except ImportError:
        raise ViewUnavailable(
            f"the Foxglove view needs foxglove-sdk, which is not installed: pip install 'pvfh-swarm[{VIEW_EXTRA}]'"
        ) from None
    return foxglove


def app_url(ws_url: str) -> str:
    """The Foxglove web app's address that opens `ws_url` as its data source."""
    return f"https://app.foxglove.dev/?ds=foxglove-websocket&ds.url={ws_url}"


class FoxgloveServer:
    """A foxglove-sdk WebSocket server with the scene's channels, in a context of its own.

    Args:
        host: Address to listen on.
        port: TCP port (0: any free one).
        name: Server name shown by Foxglove.
        listener: The server listener (subscriptions, playback control requests).
        capabilities: Names of `foxglove.websocket.Capability` members.
        playback_time_range: (start, end) in ns for a replay (implies playback control).
        backlog: Messages kept per client before its oldest are dropped (SDK default 1024).

    Raises:
        ViewUnavailable: foxglove-sdk is missing, or the server cannot listen there.
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        name: str,
        listener: object,
        capabilities: tuple[str, ...] = (),
        playback_time_range: tuple[int, int] | None = None,
        backlog: int | None = None,
    ) -> None:
        fox = load_sdk()
        from foxglove.websocket import Capability

        self.host = host
        self._context = fox.Context()
        try:
            self._server = fox.start_server(
                name=name,
                host=host,
                port=port,
                context=self._context,
                server_listener=listener,
                capabilities=[getattr(Capability, c) for c in capabilities],
                playback_time_range=playback_time_range,
                message_backlog_size=backlog,
            )
        except (RuntimeError, OSError, ValueError, TypeError) as exc:
            raise ViewUnavailable(f"cannot serve the Foxglove view on {host}:{port}: {exc}") from None
        self._channels = {
            spec.topic: fox.Channel(
                spec.topic,
                schema=fox.Schema(name=spec.schema_name, encoding=SCHEMA_ENCODING, data=spec.schema),
                message_encoding=JSON_ENCODING,
                context=self._context,
            )
            for spec in CHANNELS
        }
        self.sdk = fox
        self._stop_lock = threading.Lock()
        self._stopper: threading.Thread | None = None
        self.stuck_stops = 0
        """Stops that did not complete within their timeout (a client stuck in its handshake)."""

    @property
    def port(self) -> int:
        """The port the server listens on."""
        port: int = self._server.port
        return port

    @property
    def ws_url(self) -> str:
        """The WebSocket address to connect to."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"ws://{host}:{self.port}"

    @property
    def url(self) -> str:
        """The Foxglove web app's address that opens this server."""
        return app_url(self.ws_url)

    @property
    def server(self) -> Any:
        """The foxglove-sdk `WebSocketServer`."""
        return self._server

    def watched(self) -> bool:
        """Whether any client is subscribed to any channel."""
        return any(ch.has_sinks() for ch in self._channels.values())

    def send(self, frames: list[Frame]) -> None:
        """Log `frames` on their channels (never blocks: the SDK drops for slow clients)."""
        for frame in frames:
            self._channels[frame.topic].log(frame.payload(), log_time=frame.log_time_ns)

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> bool:
        """Stop the server (idempotent), waiting at most `timeout_s`; whether it has stopped.

        foxglove-sdk's stop waits for every connection, and has no handshake timeout: a
        client that connected and never sent (or never finished) its WebSocket upgrade
        holds it until that client goes. So the stop runs on a daemon thread and the caller
        goes on after `timeout_s`, counted in `stuck_stops`: the process exits past it.
        """
        with self._stop_lock:
            if self._stopper is None:
                self._stopper = threading.Thread(target=self._server.stop, name="pvfh-view-stop", daemon=True)
                self._stopper.start()
        self._stopper.join(max(0.0, timeout_s))
        stopped = not self._stopper.is_alive()
        if not stopped:
            self.stuck_stops += 1
        return stopped


class Subscriptions:
    """Counts the clients' channel subscriptions; a server listener (duck-typed `ServerListener`)."""

    def __init__(self, on_change: Any = None) -> None:
        self.count = 0
        self.topics: dict[str, int] = {}
        self._cond = threading.Condition()
        self._on_change = on_change

    def on_subscribe(self, client: Any, channel: Any) -> None:
        """A client subscribed to a channel (SDK thread)."""
        with self._cond:
            self.count += 1
            self.topics[channel.topic] = self.topics.get(channel.topic, 0) + 1
            self._cond.notify_all()
        if self._on_change is not None:
            self._on_change(channel.topic, True)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        """A client unsubscribed from a channel or left (SDK thread)."""
        with self._cond:
            self.count -= 1
            self.topics[channel.topic] = self.topics.get(channel.topic, 1) - 1
            self._cond.notify_all()
        if self._on_change is not None:
            self._on_change(channel.topic, False)

    def wait(self, predicate: Any, timeout_s: float | None) -> bool:
        """Wait up to `timeout_s` (None: for ever) until `predicate(self)` holds; return whether it does."""
        with self._cond:
            return bool(self._cond.wait_for(lambda: predicate(self), timeout_s))


class Served:
    """Where a view or a replay is served: the facts of its `FoxgloveServer`."""

    _server: FoxgloveServer

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return self._server.port

    @property
    def ws_url(self) -> str:
        """The WebSocket address, e.g. ws://127.0.0.1:8765."""
        return self._server.ws_url

    @property
    def url(self) -> str:
        """The Foxglove web app's address that opens it."""
        return self._server.url


@dataclass(frozen=True, slots=True)
class _NewRun:
    scenario: Scenario | None


_STOP = object()


class LiveView(Served):
    """A Foxglove WebSocket server that shows a run live; see the module docstring.

    Args:
        scenario: The run's scenario.
        port: TCP port (0: any free one).
        host: Address to listen on (127.0.0.1: this machine only).
        lag_s: How far (in step time) behind the newest waiting step the worker may
            render; older waiting steps are skipped (0: only ever the newest).
        backlog: Messages foxglove-sdk keeps per client (None: its default, 1024).

    Raises:
        ViewUnavailable: foxglove-sdk is missing, or the port cannot be had.
    """

    def __init__(
        self,
        scenario: Scenario,
        port: int = DEFAULT_PORT,
        host: str = DEFAULT_HOST,
        *,
        lag_s: float = DEFAULT_LAG_S,
        backlog: int | None = None,
    ) -> None:
        if not lag_s >= 0:
            raise ValueError(f"lag_s must be >= 0, got {lag_s}")
        self.scenario = scenario
        self.lag_ns = round(lag_s * 1e9)
        self.subscriptions = Subscriptions(self._on_subscription)
        self._server = FoxgloveServer(host, port, name=SERVER_NAME, listener=self.subscriptions, backlog=backlog)
        self._queue: deque[tuple[object, int]] = deque()
        self._wake = threading.Event()
        self._resend_map = False
        self._builder = SceneBuilder(scenario)
        self.run_over = threading.Event()
        """Set when the worker has handled a run's final event (run_finished or run_failed)."""
        self.steps_seen = 0
        """Ticks the worker has handled."""
        self.steps_rendered = 0
        """Ticks whose frames it logged."""
        self.steps_dropped = 0
        """Ticks it did not render, while watched, because it was more than `lag_s` behind."""
        self.messages_dropped = 0
        """Messages refused because the queue held `QUEUE_MAX`."""
        self._closed = False
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._work, name="pvfh-live-view", daemon=True)
        self._thread.start()

    # -- the caller's side: O(1), never blocks --

    def on_message(self, msg: Message, log_time_ns: int) -> None:
        """Take one decoded message of the run (bus order); returns at once."""
        # A feedback only waits for its step's tick: waking the worker for each would
        # cost the caller a thread switch per robot.
        self._put(msg, log_time_ns, wake=not isinstance(msg, Feedback))

    def on_payload(self, payload: bytes, log_time_ns: int, *, wake: bool = True) -> None:
        """Take one raw bus payload (decoded by the worker; undecodable ones are skipped).

        Args:
            payload: The payload as it crossed the bus.
            log_time_ns: When it was received.
            wake: False for a payload that completes nothing (a feedback): the worker
                takes it with the next one that wakes it.
        """
        self._put(payload, log_time_ns, wake=wake)

    def begin_run(self, scenario: Scenario | None = None) -> None:
        """A new run starts (`--runs N`): forget the last one and tell clients to reset."""
        self._put(_NewRun(scenario), 0)

    def _put(self, item: object, log_time_ns: int, *, wake: bool = True) -> None:
        if len(self._queue) >= QUEUE_MAX:
            self.messages_dropped += 1
            return
        self._queue.append((item, log_time_ns))
        if wake:
            self._wake.set()

    # -- facts --

    @property
    def coverage_ratio(self) -> float:
        """The rebuilt coverage grid's ratio (covered free cells / free cells)."""
        return self._builder.coverage_ratio

    def close(self, linger_s: float = DEFAULT_LINGER_S) -> None:
        """Show what is still queued, give subscribed clients `linger_s` to leave, stop the server.

        Idempotent. Returns within `linger_s` + `STOP_TIMEOUT_S` of the last frame, whatever the
        clients do: one that never reads loses its oldest frames (foxglove-sdk's bounded
        per-client queue, `backlog`), one that never finished connecting is left to the exit.
        """
        if self._closed:
            return
        self._closed = True
        self._queue.append((_STOP, 0))
        self._closing.set()
        self._wake.set()
        self._thread.join()
        self.subscriptions.wait(lambda s: s.count <= 0, linger_s)
        self._server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the worker --

    def _on_subscription(self, topic: str, subscribed: bool) -> None:
        if subscribed and topic == MAP_TOPIC:
            self._resend_map = True
            self._wake.set()

    def _work(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            started = time.monotonic()
            batch: list[tuple[object, int]] = []
            try:
                while True:
                    batch.append(self._queue.popleft())
            except IndexError:
                pass
            stop = self._handle(batch)
            if self._resend_map:
                self._resend_map = False
                b = self._builder
                self._server.send([b.map_frame(b.tick_time_ns or time.time_ns())])
            if stop:
                return
            self._closing.wait(FRAME_PERIOD_S - (time.monotonic() - started))  # pacing, cut short by close

    def _handle(self, batch: list[tuple[object, int]]) -> bool:
        items: list[tuple[object, int]] = []
        for item, t in batch:
            if isinstance(item, bytes):
                try:
                    items.append((decode(item), t))
                except DecodeError:
                    continue
            else:
                items.append((item, t))
        ticks = [(i, t) for i, (m, t) in enumerate(items) if isinstance(m, Tick)]
        newest = ticks[-1][1] if ticks else 0
        skip = {i for i, t in ticks[:-1] if t < newest - self.lag_ns}
        watched = self._server.watched()
        stop = False
        for i, (item, t) in enumerate(items):
            if item is _STOP:
                stop = True
                continue
            if isinstance(item, _NewRun):
                self._new_run(item.scenario)
                continue
            msg: Message = item  # type: ignore[assignment]
            render = watched and i not in skip
            frames = self._builder.on_message(msg, t, render=render)
            if isinstance(msg, Tick):
                self.steps_seen += 1
                self.steps_dropped += watched and i in skip
                self.steps_rendered += render
            if frames:
                self._server.send(frames)
            if isinstance(msg, Event) and msg.name in FINAL_EVENTS:
                self.run_over.set()
        return stop

    def _new_run(self, scenario: Scenario | None) -> None:
        b = self._builder
        if scenario is not None:
            self.scenario = scenario
        if b.tick is None and not b.latest and scenario is None:
            return  # nothing shown yet: nothing to reset
        self._builder = SceneBuilder(self.scenario)
        self.run_over.clear()
        self._server.server.clear_session()
        self._resend_map = True
