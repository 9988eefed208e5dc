"""Replay a finished log in Foxglove with its playback controls: play, pause, speed, seek by step.

`ReplayLog` reads a log (a truncated one too, salvaged by
`orchestrator.log.reader.read_log`) into its steps: the bus messages up to and
including each tick, decoded. `ReplayServer` serves them on a Foxglove
WebSocket server with the `playbackControl` and `time` capabilities
(foxglove-sdk 0.30): Foxglove's play, pause, speed and seek buttons send
playback control requests, which the server answers with its playback state.

The view is rebuilt from the bus messages with the same `SceneBuilder` as the
live view (not copied from the file's Foxglove channels), so it shows every
step's coverage grid, and works on any log. Time is by step: the replay's
clock puts step k at the log's first tick time plus k * `step_s` (default 0.1
s, ten steps a second at 1x, however fast the run went), so seeking to a time
shows the step at that time, and the timeline is the run's steps. A seek
rebuilds the scene from step 0 up to the step asked for (no frame is sent for
the steps between).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.record import scenario_of
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.orchestrator.log.format import RUN_METADATA, SCENARIO_ATTACHMENT, LogFormatError, LoggedRun
from pvfh_swarm.orchestrator.log.reader import read_log
from pvfh_swarm.orchestrator.log.recorder import MESSAGE_ENCODING
from pvfh_swarm.orchestrator.view.channels import MAP_TOPIC
from pvfh_swarm.orchestrator.view.live import (
    DEFAULT_HOST,
    DEFAULT_PORT,
    FoxgloveServer,
    Served,
    Subscriptions,
    load_sdk,
)
from pvfh_swarm.orchestrator.view.scene import Frame, SceneBuilder
from pvfh_swarm.protocol.codec import DecodeError, decode
from pvfh_swarm.protocol.messages import Event, Feedback, Message, Tick

REPLAY_STEP_S = 0.1
"""Replay time between two steps at 1x."""
MIN_SPEED = 0.01
"""Slowest playback speed honoured (Foxglove offers down to 0.01x)."""


class ReplayError(ValueError):
    """A log that cannot be replayed (no scenario, no step, unreadable)."""


@dataclass
class ReplayLog:
    """A finished run's log, cut into steps.

    Attributes:
        path: The file.
        run_id: The run id from the log's metadata.
        scenario: The run's scenario (attachment + overrides, robot count, step cap).
        steps: steps[k]: the (log time, message) pairs after the (k-1)-th tick up to
            and including the k-th; events after the last tick go with the last step.
        start_ns: The first tick's log time: where the replay clock starts.
        truncated: Whether the file was cut short (and salvaged).
    """

    path: Path
    run_id: str
    scenario: Scenario
    steps: list[list[tuple[int, Message]]] = field(default_factory=list)
    start_ns: int = 0
    truncated: bool = False

    @classmethod
    def load(cls, path: str | Path) -> ReplayLog:
        """Read `path`.

        Raises:
            ReplayError: not an MCAP file, no scenario attachment, a bad scenario, or no step.
            OSError: the file cannot be read.
        """
        path = Path(path)
        try:
            log = read_log(path)
        except ValueError as exc:  # LogError
            raise ReplayError(str(exc)) from None
        record = log.metadata.get(RUN_METADATA)
        blob = log.attachments.get(SCENARIO_ATTACHMENT)
        if record is None or blob is None:
            raise ReplayError(f"{path}: no {RUN_METADATA} record or {SCENARIO_ATTACHMENT} attachment: not a run log")
        try:
            meta = LoggedRun.from_record(record, blob)
            scenario = scenario_of(meta.config, foreign_tables=True)
        except (LogFormatError, ConfigError, UnicodeDecodeError) as exc:
            raise ReplayError(f"{path}: the run's scenario cannot be rebuilt: {exc}") from None
        out = cls(path, meta.run_id, scenario, truncated=log.truncated)
        pending: list[tuple[int, Message]] = []
        for rec in log.messages:
            if rec.encoding != MESSAGE_ENCODING or not rec.topic.endswith(("/contact", "/world/step", "/event")):
                continue
            try:
                msg = decode(rec.payload)
            except DecodeError:
                continue
            if not isinstance(msg, Feedback | Tick | Event):
                continue
            pending.append((rec.log_time_ns, msg))
            if isinstance(msg, Tick):
                out.steps.append(pending)
                pending = []
        if not out.steps:
            raise ReplayError(f"{path}: the log holds no step (no tick)")
        out.steps[-1].extend(pending)
        out.start_ns = next(t for t, m in out.steps[0] if isinstance(m, Tick))
        return out

    def time_of(self, index: int, step_s: float = REPLAY_STEP_S) -> int:
        """Replay time (ns) of the `index`-th step."""
        return self.start_ns + round(index * step_s * 1e9)

    def index_at(self, t_ns: int, step_s: float = REPLAY_STEP_S) -> int:
        """The step shown at replay time `t_ns` (clamped to the log's steps)."""
        k = int((t_ns - self.start_ns) // round(step_s * 1e9))
        return max(0, min(k, len(self.steps) - 1))


class ReplayServer(Served):
    """Serves a `ReplayLog` to Foxglove with playback control; see the module docstring.

    Starts paused at step 0. A client that subscribes to the map is sent the
    map and the step shown. `close` stops it.

    Args:
        log: The log.
        port: TCP port (0: any free one).
        host: Address to listen on.
        step_s: Replay time between two steps at 1x.

    Raises:
        ViewUnavailable: foxglove-sdk is missing, or the port cannot be had.
    """

    def __init__(
        self, log: ReplayLog, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, *, step_s: float = REPLAY_STEP_S
    ) -> None:
        if not step_s > 0:
            raise ValueError(f"step_s must be > 0, got {step_s}")
        load_sdk()
        from foxglove.websocket import PlaybackStatus

        self.log = log
        self.step_s = step_s

        self._status_enum = PlaybackStatus
        self._cond = threading.Condition()
        self._status: Any = PlaybackStatus.Paused
        self._speed = 1.0
        self._index = 0  # the step shown
        self._builder = self._rebuild(0)
        self._resend = False
        self._ended_sent = False
        self._stop = False
        self._anchor_wall = time.monotonic()
        self._anchor_log = log.time_of(0, step_s)
        self.subscriptions = Subscriptions(self._on_subscription)
        self._server = FoxgloveServer(
            host,
            port,
            name=f"pvfh-view {log.path.name}",
            listener=self,
            capabilities=("Time", "PlaybackControl"),
            playback_time_range=(log.time_of(0, step_s), log.time_of(len(log.steps) - 1, step_s)),
        )
        self._thread = threading.Thread(target=self._play, name="pvfh-replay", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop playing and stop the server."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._thread.join()
        self._server.stop()

    # -- server listener (SDK threads): never log from here --

    def on_subscribe(self, client: Any, channel: Any) -> None:
        """A client subscribed; to the map: send the map and the step shown."""
        self.subscriptions.on_subscribe(client, channel)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        """A client left a channel."""
        self.subscriptions.on_unsubscribe(client, channel)

    def _on_subscription(self, topic: str, subscribed: bool) -> None:
        if subscribed and topic == MAP_TOPIC:  # once per client, as Foxglove subscribes its topics together
            with self._cond:
                self._resend = True
                self._cond.notify_all()

    def on_playback_control_request(self, request: Any) -> Any:
        """Play, pause, speed and seek from Foxglove; answer with the playback state."""
        from foxglove.websocket import PlaybackCommand, PlaybackState

        status = self._status_enum
        with self._cond:
            did_seek = request.seek_time is not None
            now_log = self._now_log()
            if did_seek:
                self._index = self.log.index_at(int(request.seek_time), self.step_s)
                self._builder = self._rebuild(self._index)
                self._resend = True
                now_log = self.log.time_of(self._index, self.step_s)
                if self._status == status.Ended:
                    self._status = status.Paused
                self._ended_sent = False
            speed = float(request.playback_speed)
            self._speed = speed if speed >= MIN_SPEED else MIN_SPEED  # also refuses NaN
            if request.playback_command == PlaybackCommand.Play and self._status != status.Ended:
                self._status = status.Playing
            elif request.playback_command == PlaybackCommand.Pause:
                self._status = status.Paused
            self._anchor_wall, self._anchor_log = time.monotonic(), now_log
            self._cond.notify_all()
            return PlaybackState(
                status=self._status,
                current_time=now_log,
                playback_speed=self._speed,
                did_seek=did_seek,
                request_id=request.request_id,
            )

    # -- the player --

    def _now_log(self) -> int:
        """The replay clock (ns): the anchor plus wall time elapsed times speed while playing."""
        if self._status != self._status_enum.Playing:
            return self._anchor_log
        return self._anchor_log + round((time.monotonic() - self._anchor_wall) * self._speed * 1e9)

    def _rebuild(self, index: int) -> SceneBuilder:
        builder = SceneBuilder(self.log.scenario)
        for k in range(index + 1):
            for _, msg in self.log.steps[k]:
                builder.on_message(msg, self.log.time_of(k, self.step_s), render=False)
        return builder

    def _step_frames(self, index: int) -> list[Frame]:
        """Feed step `index` to the builder; its frames, stamped with the replay time."""
        t = self.log.time_of(index, self.step_s)
        frames: list[Frame] = []
        for _, msg in self.log.steps[index]:
            frames += self._builder.on_message(msg, t)
        return frames

    def _play(self) -> None:
        status = self._status_enum
        while True:
            send: list[Frame] = []
            state: Any = None
            clock: int | None = None
            with self._cond:
                if self._stop:
                    return
                if self._resend:
                    self._resend = False
                    b = self._builder
                    send = [b.map_frame(b.tick_time_ns), *b.step_frames()]
                    clock = self.log.time_of(self._index, self.step_s)
                elif self._status == status.Playing and self._index + 1 < len(self.log.steps):
                    due = self.log.time_of(self._index + 1, self.step_s)
                    now = self._now_log()
                    if now < due:
                        self._cond.wait((due - now) / 1e9 / self._speed)
                        continue
                    self._index += 1
                    send = self._step_frames(self._index)
                    clock = due
                elif self._status == status.Playing:
                    self._status = status.Ended
                    self._anchor_log = self.log.time_of(self._index, self.step_s)
                if self._status == status.Ended and not self._ended_sent:
                    self._ended_sent = True
                    state = self._state(self._anchor_log)
                if not send and state is None:
                    self._cond.wait()
                    continue
            # Outside the lock: the SDK may call the listener (which takes it) meanwhile.
            self._server.send(send)
            if clock is not None:
                self._server.server.broadcast_time(clock)
            if state is not None:
                self._server.server.broadcast_playback_state(state)

    def _state(self, current_ns: int) -> Any:
        from foxglove.websocket import PlaybackState

        return PlaybackState(
            status=self._status, current_time=current_ns, playback_speed=self._speed, did_seek=False, request_id=None
        )
