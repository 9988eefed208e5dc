"""The world authority as a bus node: the engine's step loop in lockstep over a `Bus`.

Lifecycle: joining (serving RunInfo, waiting for the expected robots'
liveliness tokens) -> running (one lockstep step after another) -> stopping
(publishing the result, closing). Each step: feedback goes to every live
robot on its `contact` key; the node then waits until every live robot's
command for the next step has arrived, or the step deadline passes (a robot
that misses it stays still for that step, logged as `deadline_missed`). A
robot whose liveliness token goes away is removed (`robot_lost`). Every
incoming payload is validated; anything malformed, of the wrong kind, for
the wrong robot or out of range is dropped with a logged reason.

Wall-clock time lives only here (deadlines, loss timing); the engine is pure.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from enum import Enum

from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.bus import Bus, Handle
from pvfh_swarm.protocol.codec import DecodeError, decode, encode
from pvfh_swarm.protocol.messages import Command, Event, Message, Pose, RunInfo
from pvfh_swarm.world.engine import StepOutcome, WorldEngine
from pvfh_swarm.world.result import RunResult, result_json, result_of

MAX_DROP_EVENTS_PER_STEP = 20
"""Dropped-message events published per step; more are only counted (no amplification)."""

DEFAULT_RESEND_AFTER_S = 0.5
"""A robot that has not answered a step's feedback after this gets it again."""

DEFAULT_JOIN_TIMEOUT_S = 60.0
"""How long the world waits for every expected robot to join."""


class Phase(Enum):
    """The world's lifecycle states."""

    JOINING = "joining"
    RUNNING = "running"
    STOPPING = "stopping"
    DONE = "done"


def stderr_log(line: str) -> None:
    """Default log sink: one line on stderr."""
    print(f"[world] {line}", file=sys.stderr, flush=True)


@dataclass
class _StepState:
    """What has arrived for the step being waited on (guarded by the node's lock)."""

    step: int = 0
    commands: dict[int, Command] = field(default_factory=dict)


class WorldNode:
    """Runs one run of a scenario as the authority on a bus.

    Args:
        bus: The bus (a Zenoh session in the world process, or in-memory).
        run_info: The run (id, seed, scenario text, cap, expected robot ids, policy).
        scenario: The scenario parsed from `run_info` (with overrides applied).
        step_deadline_s: How long a step waits for every live robot's command.
        join_timeout_s: How long to wait for every expected robot to join.
        wait_for: Extra liveliness keys to wait for before starting (e.g. the recorder).
        resend_after_s: Repeat a step's feedback to robots that have not answered after this.
        log: Where log lines go.
        on_step: Called with each step's outcome (after it is published).
    """

    def __init__(
        self,
        bus: Bus,
        run_info: RunInfo,
        scenario: Scenario,
        step_deadline_s: float = 2.0,
        join_timeout_s: float = DEFAULT_JOIN_TIMEOUT_S,
        wait_for: Iterable[str] = (),
        resend_after_s: float = DEFAULT_RESEND_AFTER_S,
        log: Callable[[str], None] = stderr_log,
        on_step: Callable[[StepOutcome], None] | None = None,
    ) -> None:
        self.bus = bus
        self.info = run_info
        self.run = run_info.run_id
        self.scenario = scenario
        self.engine = WorldEngine(scenario, run_info.robots)
        self.expected = frozenset(run_info.robots)
        self.step_deadline_s = step_deadline_s
        self.join_timeout_s = join_timeout_s
        self.wait_for = set(wait_for)
        self.log = log
        self.on_step = on_step
        self.phase = Phase.JOINING
        self.missed = 0
        self.dropped = 0
        self.resent = 0
        self.resend_after_s = resend_after_s
        self._sent_feedback: dict[int, bytes] = {}
        self._finished = False
        self._failed: str | None = None
        self._deadline = 0.0
        self._resend_at = 0.0
        self._drops_this_step = 0
        self._lock = threading.Condition()
        self._joined: set[int] = set()
        self._left: set[int] = set()
        self._rejoined: set[int] = set()
        self._present_extra: set[str] = set()
        self._last_seen_ns: dict[int, int] = {}
        self._pending = _StepState()
        self._handles: list[Handle] = []
        self._stop = threading.Event()
        self.result: RunResult | None = None

    # -- bus callbacks (run on transport threads) ------------------------------

    def _drop(self, key: str, reason: str) -> None:
        with self._lock:
            self.dropped += 1
            self._drops_this_step += 1
            publish = self._drops_this_step <= MAX_DROP_EVENTS_PER_STEP
        self.log(f"dropped message on {key}: {reason}")
        if publish:
            self._event(Event(step=self.engine.step, name="message_dropped", detail=f"{key}: {reason}"[:500]))

    def _decode(self, key: str, payload: bytes, kind: type[Message]) -> Message | None:
        try:
            msg = decode(payload)
        except DecodeError as exc:
            self._drop(key, str(exc))
            return None
        if not isinstance(msg, kind):
            self._drop(key, f"expected a {kind.KIND} message, got {msg.KIND}")
            return None
        robot = keys.robot_of(key)
        if robot is None or robot not in self.expected:
            self._drop(key, f"robot id in key {robot!r} is not one of this run's robots")
            return None
        if getattr(msg, "robot", robot) != robot:
            self._drop(key, f"message robot {getattr(msg, 'robot', None)} does not match the key's robot {robot}")
            return None
        with self._lock:
            self._last_seen_ns[robot] = time.monotonic_ns()
        return msg

    def _on_command(self, key: str, payload: bytes) -> None:
        msg = self._decode(key, payload, Command)
        if not isinstance(msg, Command):
            return
        if not (0.0 <= msg.distance <= self.engine.limit_m) or not math.isfinite(msg.heading):
            self._drop(key, f"distance {msg.distance} outside [0, {self.engine.limit_m:.3f}] m")
            return
        with self._lock:
            if self.phase is not Phase.RUNNING:
                return  # the answers to the final feedback: nothing to do with them
            if msg.step == self._pending.step:
                if msg.robot not in self._pending.commands:
                    self._pending.commands[msg.robot] = msg
                    if len(self._pending.commands) >= len(self.engine.live):
                        # The set may be complete: step right here, on the transport's thread,
                        # rather than waking the step loop (a thread hand-off per step).
                        self._step_if_complete()
                return  # a repeat of a command already taken is not an error
            pending = self._pending.step
            if msg.step == pending - 1:
                return  # a late repeat for the step just resolved
        why = "stale" if msg.step < pending else "from the future"
        self._drop(key, f"command for step {msg.step} is {why} (waiting for step {pending})")

    def _on_pose(self, key: str, payload: bytes) -> None:
        self._decode(key, payload, Pose)

    def _on_robot_event(self, key: str, payload: bytes) -> None:
        self._decode(key, payload, Event)

    def _on_join(self, key: str) -> None:
        robot = keys.robot_of(key)
        with self._lock:
            if key in self.wait_for:
                self._present_extra.add(key)
                self._lock.notify_all()
                return
            if robot is None or robot not in self.expected:
                self.log(f"ignoring liveliness token {key}: not one of this run's robots")
                return
            self._joined.add(robot)
            self._left.discard(robot)
            self._last_seen_ns[robot] = time.monotonic_ns()
            if self.phase is Phase.RUNNING and robot not in self.engine.live:
                self._rejoined.add(robot)
            self._lock.notify_all()
        self.log(f"robot {robot} joined")
        self._event(Event(step=self.engine.step, name="robot_joined", robot=robot))

    def _on_leave(self, key: str) -> None:
        if key in self.wait_for:
            with self._lock:
                self._present_extra.discard(key)
            return
        robot = keys.robot_of(key)
        if robot is None or robot not in self.expected:
            return
        with self._lock:
            self._left.add(robot)
            self._joined.discard(robot)
            self._lock.notify_all()

    # -- publishing ------------------------------------------------------------

    def _event(self, ev: Event) -> None:
        self.bus.publish(keys.world_event(self.run), encode(ev))

    def _publish(self, outcome: StepOutcome) -> None:
        sent = {}
        for fb in outcome.feedbacks:
            payload = encode(fb)
            sent[fb.robot] = payload
            self.bus.publish(keys.contact(self.run, fb.robot), payload)
        self._sent_feedback = sent
        for ev in outcome.events:
            self._event(ev)
        self.bus.publish(keys.tick(self.run), encode(outcome.tick))
        if self.on_step is not None:
            self.on_step(outcome)

    # -- lifecycle -------------------------------------------------------------

    def open(self) -> None:
        """Serve RunInfo, listen on the run's keys, declare the world's token."""
        run, bus = self.run, self.bus
        info = encode(self.info)
        self._handles += [
            bus.serve(keys.run_info(run), lambda: info),
            bus.subscribe(keys.all_commands(run), self._on_command),
            bus.subscribe(keys.all_poses(run), self._on_pose),
            bus.subscribe(keys.all_robot_events(run), self._on_robot_event),
            bus.watch_tokens(keys.alive_robots(run), self._on_join, self._on_leave),
        ]
        for extra in self.wait_for:
            self._handles.append(bus.watch_tokens(extra, self._on_join, self._on_leave))
        self._handles.append(bus.declare_token(keys.alive_world(run)))

    def present(self) -> bool:
        """Whether any robot or awaited observer still holds its liveliness token."""
        with self._lock:
            return bool(self._joined) or bool(self._present_extra)

    def stop(self) -> None:
        """Ask a running `run()` to stop after the current step (thread-safe)."""
        self._stop.set()
        with self._lock:
            self._lock.notify_all()

    def close(self) -> None:
        """Undeclare everything this node declared (the bus stays open)."""
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()

    def wait_joined(self) -> bool:
        """Wait until every expected robot (and `wait_for` key) is present."""
        deadline = time.monotonic() + self.join_timeout_s
        with self._lock:
            while not (self._joined >= self.expected and self._present_extra >= self.wait_for):
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    missing = sorted(self.expected - self._joined)
                    self.log(f"join timeout: robots {missing} did not join within {self.join_timeout_s} s")
                    return False
                self._lock.wait(left)
        return True

    def _resend(self, robots: list[int]) -> None:
        """Publish this step's feedback again to robots that have not answered.

        Delivery is at least once: a feedback (or the command answering it)
        lost on the way, e.g. before a new subscriber's declaration reached
        the router, is repeated every `resend_after_s` until the deadline. An
        agent answers a repeated feedback by repeating its command.
        """
        for r in robots:
            payload = self._sent_feedback.get(r)
            if payload is not None:
                self.resent += 1
                self.bus.publish(keys.contact(self.run, r), payload)

    def _apply_membership(self) -> None:
        """Remove robots whose token left; re-admit lost robots that came back.

        Called with the lock held. A robot that rejoins (a respawned process)
        continues from its last pose with whatever memory its new process has;
        it gets the current step's feedback at once so it can answer this step.
        """
        now = time.monotonic_ns()
        for robot in sorted(self._left):
            if robot in self.engine.live:
                self.engine.remove(robot)
                silent_ms = (now - self._last_seen_ns.get(robot, now)) / 1e6
                self.log(f"robot {robot} lost at step {self.engine.step} ({silent_ms:.1f} ms after its last message)")
                self._event(
                    Event(step=self.engine.step, name="robot_lost", robot=robot, value=silent_ms, detail="liveliness")
                )
        self._left.clear()
        for robot in sorted(self._rejoined):
            if robot in self.engine.live or robot not in self.engine.x:
                continue
            self.engine.add(robot)
            self.log(f"robot {robot} rejoined at step {self.engine.step}")
            self._event(Event(step=self.engine.step, name="robot_respawned", robot=robot))
            payload = encode(self.engine.feedback_for(robot, executed=False))
            self._sent_feedback[robot] = payload
            self.bus.publish(keys.contact(self.run, robot), payload)
        self._rejoined.clear()

    # -- the step loop ------------------------------------------------------------
    #
    # Whoever completes a step's set of commands resolves it, under the lock: the
    # transport thread that delivered the last command (the fast path), or the
    # step loop in `run_loop` when the deadline passes, a robot is lost, or the
    # run is stopped. Either way `_advance` does the same thing.

    def _complete(self) -> bool:
        return all(r in self._pending.commands for r in self.engine.live)

    def _step_if_complete(self) -> None:
        """Resolve the pending step if every live robot has answered (lock held)."""
        if self.phase is Phase.RUNNING and not self._finished:
            self._apply_membership()
            if self._complete():
                self._advance()

    def _advance(self) -> None:
        """Close the pending step: resolve it (or finish the run) and publish (lock held)."""
        engine = self.engine
        commands = self._pending.commands
        missing = [r for r in engine.live if r not in commands]
        self._drops_this_step = 0
        if engine.done:
            self._finished = True  # the answers to the final feedback are in (or timed out)
            self._lock.notify_all()
            return
        if not engine.live:
            self._failed, self._finished = "every robot was lost", True
            self._lock.notify_all()
            return
        for r in missing:
            self.missed += 1
            self._event(
                Event(step=engine.step + 1, name="deadline_missed", robot=r, value=self.step_deadline_s * 1000.0)
            )
        self._pending = _StepState(step=engine.step + 2)
        outcome = engine.resolve(commands)
        self._publish(outcome)
        now = time.monotonic()
        self._deadline = now + self.step_deadline_s
        self._resend_at = now + self.resend_after_s
        self._lock.notify_all()

    def run_loop(self) -> RunResult:
        """Run the scenario to its measure or cap; publish and return the result.

        The last step's feedback is answered too (every robot publishes its
        final pose) before `run_finished` is published, as in the one-process
        runner, so the log holds the same messages in both modes.
        """
        engine = self.engine
        self._event(Event(step=0, name="run_started", detail=self.info.policy))
        with self._lock:
            self.phase = Phase.RUNNING
            self._pending = _StepState(step=1)
            self._apply_membership()
            outcome = engine.start()
            self._publish(outcome)
            now = time.monotonic()
            self._deadline = now + self.step_deadline_s
            self._resend_at = now + self.resend_after_s
            while not self._finished:
                self._apply_membership()
                if self._stop.is_set():
                    self._failed = "stopped"
                    break
                now = time.monotonic()
                if self._complete() or now >= self._deadline:
                    self._advance()
                    continue
                if now >= self._resend_at:
                    self._resend([r for r in engine.live if r not in self._pending.commands])
                    self._resend_at = now + self.resend_after_s
                self._lock.wait(min(self._deadline, self._resend_at) - now)
            self.phase = Phase.STOPPING
        failed = self._failed
        result = result_of(self.run, self.info.policy, self.info.seed, engine, self.missed, failed)
        self.result = result
        name = "run_finished" if failed is None else "run_failed"
        self._event(Event(step=engine.step, name=name, detail=result_json(result)))
        self.log(f"{name} at step {engine.step}")
        self.phase = Phase.DONE
        return result
