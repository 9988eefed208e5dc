"""A small Foxglove WebSocket client for the tests, written from the protocol spec.

The spec (foxglove/ws-protocol docs/spec.md, and foxglove-sdk's protocol
module for the playback additions) in what we use:

- Text messages are JSON objects with an `op`: the server sends `serverInfo`
  (name, capabilities, sessionId; dataStartTime/dataEndTime with playback
  control) and `advertise` (channels: id, topic, encoding, schemaName, schema,
  schemaEncoding); the client sends `subscribe` ({id, channelId} pairs).
- Binary messages start with a one-byte opcode; integers are little-endian.
  Server to client: 0x01 Message Data (uint32 subscription id, uint64 receive
  timestamp ns, payload), 0x02 Time (uint64 ns), 0x05 Playback State (uint8
  status, uint64 current time ns, float32 speed, uint8 did_seek, uint32
  request id length, request id). Client to server: 0x03 Playback Control
  Request (uint8 command 0 play / 1 pause, float32 speed, uint8 had_seek,
  uint64 seek time ns, uint32 request id length, request id).
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

SUBPROTOCOL = "foxglove.sdk.v1"
LEGACY_SUBPROTOCOL = "foxglove.websocket.v1"

OP_MESSAGE_DATA = 0x01
OP_TIME = 0x02
OP_PLAYBACK_STATE = 0x05
OP_PLAYBACK_CONTROL = 0x03

PLAYING, PAUSED, BUFFERING, ENDED = 0, 1, 2, 3
PLAY, PAUSE = 0, 1


@dataclass(frozen=True)
class Received:
    """One Message Data frame, resolved to its channel."""

    topic: str
    schema_name: str
    log_time_ns: int
    payload: bytes

    def json(self) -> Any:
        return json.loads(self.payload)


@dataclass(frozen=True)
class PlaybackState:
    status: int
    current_time_ns: int
    speed: float
    did_seek: bool
    request_id: str


@dataclass
class FoxgloveClient:
    """A connected client; `pump` reads frames into the lists below."""

    ws: ClientConnection
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    subscriptions: dict[int, int] = field(default_factory=dict)
    messages: list[Received] = field(default_factory=list)
    times: list[int] = field(default_factory=list)
    states: list[PlaybackState] = field(default_factory=list)
    closed: bool = False

    @classmethod
    def open(cls, url: str, subprotocols: Iterable[str] = (SUBPROTOCOL, LEGACY_SUBPROTOCOL)) -> FoxgloveClient:
        ws = connect(
            url, subprotocols=[Subprotocol(p) for p in subprotocols], open_timeout=20, close_timeout=1, max_size=None
        )
        return cls(ws.__enter__())  # websockets >= 17.1 wants its context entered

    @property
    def subprotocol(self) -> str | None:
        return self.ws.subprotocol

    def close(self) -> None:
        self.ws.__exit__(None, None, None)

    def pump(self, timeout_s: float) -> bool:
        """Read and handle one frame within `timeout_s`; False on timeout or when the server closed."""
        if self.closed:
            return False
        try:
            frame = self.ws.recv(timeout=timeout_s)
        except TimeoutError:
            return False
        except Exception:  # the server closed the connection
            self.closed = True
            return False
        if isinstance(frame, str):
            self._text(json.loads(frame))
        else:
            self._binary(frame)
        return True

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Pump frames until `predicate()` holds or `timeout_s` passes (or the server closes)."""
        deadline = time.monotonic() + timeout_s
        while not predicate():
            left = deadline - time.monotonic()
            if left <= 0 or (not self.pump(min(left, 1.0)) and self.closed):
                return predicate()
        return True

    def _text(self, msg: dict[str, Any]) -> None:
        op = msg["op"]
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            for ch in msg["channels"]:
                self.channels[ch["id"]] = ch
        elif op == "unadvertise":
            for cid in msg["channelIds"]:
                self.channels.pop(cid, None)

    def _binary(self, data: bytes) -> None:
        op = data[0]
        if op == OP_MESSAGE_DATA:
            sub_id, t_ns = struct.unpack_from("<IQ", data, 1)
            ch = self.channels[self.subscriptions[sub_id]]
            self.messages.append(Received(ch["topic"], ch["schemaName"], t_ns, bytes(data[13:])))
        elif op == OP_TIME:
            (t_ns,) = struct.unpack_from("<Q", data, 1)
            self.times.append(t_ns)
        elif op == OP_PLAYBACK_STATE:
            status, t_ns, speed, did_seek, n = struct.unpack_from("<BQfBI", data, 1)
            rid = bytes(data[1 + 18 : 1 + 18 + n]).decode()
            self.states.append(PlaybackState(status, t_ns, speed, bool(did_seek), rid))
        else:
            raise AssertionError(f"unknown binary opcode {op:#x}")

    def topic_ids(self) -> dict[str, int]:
        return {ch["topic"]: cid for cid, ch in self.channels.items()}

    def subscribe(self, topics: Iterable[str]) -> None:
        """Subscribe to `topics` (in this order), one subscription id per channel."""
        ids = self.topic_ids()
        subs = []
        for topic in topics:
            sub_id = len(self.subscriptions) + 1
            self.subscriptions[sub_id] = ids[topic]
            subs.append({"id": sub_id, "channelId": ids[topic]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def playback(self, command: int, speed: float, seek_ns: int | None = None, request_id: str = "r") -> None:
        rid = request_id.encode()
        head = struct.pack("<BfBQI", command, speed, seek_ns is not None, seek_ns or 0, len(rid))
        self.ws.send(bytes([OP_PLAYBACK_CONTROL]) + head + rid)

    def on(self, topic: str) -> list[Received]:
        return [m for m in self.messages if m.topic == topic]
