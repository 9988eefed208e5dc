"""The orchestrator's side of a run: its log, and the observer that records the bus into it.

`RunLog` is a run's MCAP file: the run's metadata and scenario first, every
payload that crosses the bus as it arrives, the Foxglove channels, the result
last. `RunObserver` is the bus client that fills it: it subscribes to every
key of the run but the robots' pose and contact keys, whose payloads the world
hands it in one StepRecord a step (protocol/record.py; each entry written under
its own key and the world's time, as if heard), and declares the recorder's
token (the world starts only once it listens, and fails the run if it goes).
It writes every payload as it came
and decodes only what it acts on: ticks (progress, fault injection, the
Foxglove mirror), feedback (the mirror) and the world's events (fault
injection, and the finishing event, kept to be checked against the world's own
result); of the answers (a robot's pose and its next command, on its pose key) it
keeps each robot's last payload, decoded only at the end to wait for the answers the
world closed the run on. A write that fails
ends the run: the observer reports it once, and the runner stops everything.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol, Self

from pvfh_swarm import package_version
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.logs import RateLimitedLog
from pvfh_swarm.orchestrator.log.format import (
    RESULT_METADATA,
    SCENARIO_ATTACHMENT,
    SCENARIO_MEDIA_TYPE,
    LoggedRun,
    result_record,
)
from pvfh_swarm.orchestrator.log.recorder import McapRecorder
from pvfh_swarm.orchestrator.runs import OnTick
from pvfh_swarm.orchestrator.view.foxglove import FoxgloveMirror
from pvfh_swarm.protocol import codec, keys
from pvfh_swarm.protocol.bus import Bus, Handle
from pvfh_swarm.protocol.codec import DecodeError, TypedDecoder, encode
from pvfh_swarm.protocol.messages import Event, Message, RunResult, Tick
from pvfh_swarm.protocol.record import Entry, RecordError, decode_record

_LOG = logging.getLogger("pvfh_swarm.orchestrator")

Write = Callable[[str, bytes, int], None]
"""Where payloads go: (key, payload, log time in ns since the epoch)."""
Mirror = Callable[[Message, int], None]
"""Gets decoded ticks, feedback and world events with their log time (the Foxglove channels, a live view)."""


class Sink(Protocol):
    """Where payloads go, one at a time or a step record's entries at once (a `RunLog`, a `McapRecorder`)."""

    def write(self, key: str, payload: bytes, log_time_ns: int) -> None: ...

    def write_entries(self, entries: Sequence[Entry]) -> None: ...


class Follower(Protocol):
    """What reacts to a run's ticks and world events (the fault injector)."""

    def on_tick(self, tick: Tick) -> None: ...

    def on_event(self, ev: Event) -> None: ...


_FOLLOWED: dict[keys.Kind, TypedDecoder[Any]] = {
    keys.Kind.TICK: codec.TICK,
    keys.Kind.FEEDBACK: codec.FEEDBACK,
    keys.Kind.WORLD_EVENT: codec.EVENT,
    keys.Kind.WORLD_RESULT: codec.RESULT,
}
"""The keys the observer decodes, each with its one decoder; everything else is only recorded."""


def _command_step(payload: bytes) -> int | None:
    """The step of the command in an answer (its pose's step + 1), None for anything else."""
    try:
        return codec.ANSWER.decode(payload).step + 1
    except DecodeError:
        return None


class RunLog:
    """A run's MCAP log: metadata and scenario first, then what `write` gets, the result on `finish`.

    Raises:
        OSError: The file cannot be created.
    """

    def __init__(self, config: RunConfig, scenario: Scenario, transport: str, path: Path) -> None:
        logged = LoggedRun(config, transport, scenario.measure, scenario.coverage.target_ratio, package_version())
        attachments = [(SCENARIO_ATTACHMENT, SCENARIO_MEDIA_TYPE, config.scenario_toml.encode("utf-8"))]
        self.path = path
        self.recorder = McapRecorder(path, logged.to_record(), attachments)
        self.mirror = FoxgloveMirror(self.recorder, scenario)

    def write(self, key: str, payload: bytes, log_time_ns: int) -> None:
        """Record one payload (OSError or RuntimeError once the file cannot be written)."""
        self.recorder.write(key, payload, log_time_ns)

    def write_entries(self, entries: Sequence[Entry]) -> None:
        """Record a step record's entries, each under its key and time (see `McapRecorder.write_entries`)."""
        self.recorder.write_entries(entries)

    def finish(self, result: RunResult) -> None:
        """Write the result record (a log that already failed stays as it is: readable up to the failure)."""
        with contextlib.suppress(OSError, RuntimeError):
            self.mirror.finish()
            self.recorder.add_metadata(RESULT_METADATA, result_record(result))

    def close(self) -> None:
        """Finish the file as far as it can be finished."""
        with contextlib.suppress(OSError, RuntimeError):
            self.recorder.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class RunObserver:
    """Records every payload of a run and follows its ticks and events.

    Args:
        run: The run id.
        write: Where payloads go (None: nowhere); a `Sink` takes a step record's
            entries in one call.
        mirror: Gets every decoded tick, feedback and world event (the Foxglove channels).
        robots: The run's robot ids are `range(robots)`: each one's last answer is
            kept (undecoded) for `wait_answers`; 0 keeps none.
    """

    def __init__(
        self, run: str, write: Write | Sink | None = None, mirror: Mirror | None = None, robots: int = 0
    ) -> None:
        self.run = run
        self.robots = robots
        self.write: Write | None
        self.write_entries: Callable[[Sequence[Entry]], None] | None = None
        if write is None or callable(write):
            self.write = write
        else:
            self.write, self.write_entries = write.write, write.write_entries
        self.mirror = mirror
        self.follower: Follower | None = None
        self.on_tick: OnTick | None = None
        self.tick: Tick | None = None
        self.first_tick_at: float | None = None
        """time.perf_counter() when the first tick arrived."""
        self.last_tick_at: float | None = None
        """time.perf_counter() when the last tick arrived."""
        self.finals: list[Event] = []
        """Every run_finished/run_failed seen on the bus."""
        self.results: list[RunResult] = []
        """Every RunResult seen on the bus (checked against the world's own result)."""
        self.failure: str | None = None
        """Why the log could not be written, once it could not."""
        self.failed = threading.Event()
        self._lock = threading.Lock()
        self._final_seen = threading.Condition(self._lock)
        self._answers: dict[int, bytes] = {}
        """Each robot's last payload on its pose key (its answer), as it came."""
        self._awaiting_answers = False
        self._record_log = RateLimitedLog(_LOG, logging.WARNING, time.monotonic)
        """Step records not taken whole (a forger's flood costs a few lines an interval, not one a record)."""

    def follow(self, follower: Follower | None, on_tick: OnTick | None = None) -> None:
        """Hand ticks and world events to `follower`, and ticks to `on_tick` too (progress)."""
        self.follower, self.on_tick = follower, on_tick

    def attach(self, bus: Bus) -> list[Handle]:
        """Subscribe to the run's keys (all of them if it records or mirrors) and declare the recorder's token."""
        run = self.run
        if self.write is not None or self.mirror is not None:
            handles = [bus.subscribe(key, self.on_sample) for key in keys.recorded(run)]
        else:  # only what progress and fault injection follow
            handles = [
                bus.subscribe(keys.tick(run), self.on_sample),
                bus.subscribe(keys.world_event(run), self.on_sample),
            ]
        return [*handles, bus.declare_token(keys.alive_recorder(run))]

    @property
    def step(self) -> int:
        """The last step the world announced."""
        return self.tick.step if self.tick is not None else 0

    def timings(self, started_at: float) -> dict[str, float]:
        """`join_s`, `stepping_s` and `wall_s` of a run that started at `started_at` (perf_counter) and ends now."""
        now = time.perf_counter()
        first = self.first_tick_at if self.first_tick_at is not None else now
        last = self.last_tick_at if self.last_tick_at is not None else now
        return {"join_s": first - started_at, "stepping_s": last - first, "wall_s": now - started_at}

    def wait_ended(self, timeout_s: float) -> bool:
        """Wait up to `timeout_s` until the world's result or finishing event has been seen; whether it has."""
        with self._lock:
            return self._final_seen.wait_for(lambda: bool(self.finals or self.results), timeout_s)

    def wait_final(self, result: RunResult, timeout_s: float) -> Event | None:
        """Wait until the world's own `result` and then its finishing event have been recorded; that event."""

        def final() -> Event | None:
            if not any(r == result for r in self.results):
                return None
            name = "run_finished" if result.failed is None else "run_failed"
            return next((e for e in self.finals if e.name == name and e.step == result.steps_run), None)

        with self._lock:
            self._final_seen.wait_for(lambda: final() is not None, timeout_s)
            return final()

    def wait_answers(self, step: int, count: int, timeout_s: float) -> bool:
        """Wait until `count` robots' last recorded answers carry commands for `step`.

        The world closes a run on the answers to its final feedback, and its
        finishing event can reach this observer before the last of them does:
        the world's router hands an answer to the world's own callback (which
        publishes the event) before it forwards the same answer to this
        client. The world's event says how many answers it took (its `value`).
        """

        def arrived() -> bool:
            return sum(1 for p in list(self._answers.values()) if _command_step(p) == step) >= count

        with self._lock:
            self._awaiting_answers = True
            try:
                return self._final_seen.wait_for(arrived, timeout_s)
            finally:
                self._awaiting_answers = False

    def record(self, key: str, message: Message) -> None:
        """Write one message of the orchestrator's own (e.g. a `robot_killed` event) to the log."""
        self._write(key, encode(message), time.time_ns())

    def _write(self, key: str, payload: bytes, now: int) -> None:
        if self.write is None or self.failure is not None:
            return
        try:
            self.write(key, payload, now)
        except (OSError, RuntimeError) as exc:
            self._fail(f"the log cannot be written: {exc}")

    def _write_all(self, entries: list[Entry]) -> None:
        """A step record's entries, in one call when the sink takes them so (one lock, not one a payload)."""
        if not entries:  # every entry refused: nothing to write (and no closed recorder to trip over)
            return
        if self.write_entries is None:
            for key, at_ns, payload in entries:
                self._write(key, payload, at_ns)
        elif self.failure is None:
            try:
                self.write_entries(entries)
            except (OSError, RuntimeError) as exc:
                self._fail(f"the log cannot be written: {exc}")

    def _fail(self, reason: str) -> None:
        with self._lock:
            if self.failure is None:
                self.failure = reason
                _LOG.error("%s", reason)
                self.failed.set()

    def on_sample(self, key: str, payload: bytes) -> None:
        """One payload from the bus (called on a bus thread); a world's StepRecord, entry by entry."""
        parsed = keys.parse(key)
        if parsed is not None and parsed.kind is keys.Kind.WORLD_RECORD:
            try:
                entries, refused = decode_record(payload, self.run)
            except RecordError as exc:
                self._record_log.log("%s: recorded as it came", exc)
                self._write(key, payload, time.time_ns())
                return
            if refused:
                what = "a step record held %d entries on no robot's pose or contact key: left out"
                self._record_log.log(what, refused)
            # All written first, then followed: no entry (a pose or a feedback) makes the mirror write.
            self._write_all(entries)
            for entry_key, at_ns, entry in entries:
                self._follow(entry, at_ns, keys.parse(entry_key))
            return
        now = time.time_ns()
        self._write(key, payload, now)
        self._follow(payload, now, parsed)

    def _follow(self, payload: bytes, now: int, parsed: keys.Parsed | None) -> None:
        if parsed is None:
            return
        if parsed.kind is keys.Kind.POSE:
            robot = parsed.robot
            if robot is not None and 0 <= robot < self.robots:
                self._answers[robot] = payload
                if self._awaiting_answers:
                    with self._lock:
                        self._final_seen.notify_all()
            return
        decoder = _FOLLOWED.get(parsed.kind)
        if decoder is None:
            return
        try:
            msg = decoder.decode(payload)
        except DecodeError:
            return  # recorded as it came; the world drops it too
        if self.mirror is not None and self.failure is None:
            try:
                self.mirror(msg, now)
            except (OSError, RuntimeError) as exc:
                self._fail(f"the log cannot be written: {exc}")
        if isinstance(msg, Tick):
            self.tick = msg
            self.last_tick_at = time.perf_counter()
            if self.first_tick_at is None:
                self.first_tick_at = self.last_tick_at
            if self.follower is not None:
                self.follower.on_tick(msg)
            if self.on_tick is not None:
                self.on_tick(msg)
        elif isinstance(msg, RunResult):
            with self._lock:
                self.results.append(msg)
                self._final_seen.notify_all()
        elif isinstance(msg, Event):
            if msg.name in ("run_finished", "run_failed"):
                with self._lock:
                    self.finals.append(msg)
                    self._final_seen.notify_all()
            if self.follower is not None:
                self.follower.on_event(msg)
