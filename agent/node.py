"""One robot as a bus node: the brain behind the run's keys, driven by bus events and timers.

Lifecycle: joining (ask the world's queryable for RunInfo until it answers,
build the brain, subscribe to its feedback and the world's events, declare its
liveliness token) -> running (each feedback -> events, then one answer, its
pose and its command, decided on the transport's callback thread: the shortest
path from feedback to command) -> stopped (the run finished, the world disappeared, it could not
join, or it was told to stop).

Feedback for the next step is taken; a repeat of the last one is answered by
repeating the last answer (the world's at-least-once delivery). Feedback for
any other step is dropped, unless the very same payload comes twice: that is
the world repeating a step this robot missed (e.g. after a burst of forged
feedback moved it on), and the robot resynchronises to it. A `run_finished` or
`run_failed` event for the step the robot is at is noted; the robot stops when
the world's token then goes away (the world withdraws it once it has published
its result), with the exit code the event says. A finishing event followed by
feedback for a later step was forged and is forgotten. The world's token going
away without one stops the robot as failed, unless it is back within
`END_GRACE_S`: the robot's session failed over to another router of a mesh
(`pvfh-agent --connect A,B`), which takes milliseconds. Before the run has
begun (no feedback yet) the robot waits for it as long as it waits to join
(`join_timeout_s`). A policy move outside
the contract (docs/PLUGINS.md) is sent as a `robot_lost` event in place of the
answer, on the same key, once, and the robot stops. What it drops is logged at most 10 lines
every 10 s (`RateLimitedLog`), so that a flood of forged payloads cannot fill a disk.

No blocking, no clock of its own: timers are the bus's, so the same node runs
over Zenoh in real time and in memory in virtual time.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable
from enum import Enum

from msgspec import UNSET

from pvfh_swarm.agent.brain import BadMoveError, RobotBrain
from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.record import RunConfig, decode_msgpack, scenario_of
from pvfh_swarm.logs import RateLimitedLog
from pvfh_swarm.protocol import codec, keys
from pvfh_swarm.protocol.bus import Bus, BusClosedError, Handle
from pvfh_swarm.protocol.codec import DecodeError, EncodeError, encode
from pvfh_swarm.protocol.messages import Answer, Event, RunInfo

_LOG = logging.getLogger("pvfh_swarm.agent")

_PLAIN_NUMBERS = (float, int)


def encode_answer(answer: Answer) -> bytes:
    """The answer's payload: without `encode`'s second decode when every value in it is plain.

    Its pose is the world's feedback as decoded, its move passed `agent.brain.move_problem`
    and its broadcast the run's size limit; those checks hold of what is encoded only for
    the exact built-in types (a float subclass may compare, or encode through its `tolist`,
    as it likes), so a move of any other type is encoded with the check.

    Raises:
        EncodeError: as `encode` does.
    """
    if (
        type(answer.move_heading) in _PLAIN_NUMBERS
        and type(answer.distance) in _PLAIN_NUMBERS
        and (answer.broadcast is UNSET or type(answer.broadcast) is bytes)
    ):
        return codec.encode_prechecked(answer)
    return encode(answer)


DEFAULT_JOIN_TIMEOUT_S = 30.0
"""How long an agent keeps asking for the world's RunInfo."""
DEFAULT_WORLD_TIMEOUT_S = 10.0
"""After joining, how long an agent waits to see the world's liveliness token."""
QUERY_TIMEOUT_S = 1.0
"""How long one RunInfo query waits for an answer."""
RETRY_S = 0.05
"""Pause between RunInfo queries that got no answer."""
END_GRACE_S = 2.0
"""After the world's token goes, how long to wait for its finishing event (they come on different
Zenoh threads, so the token's end may be seen first) before stopping as failed."""

EXIT_FINISHED, EXIT_FAILED, EXIT_NOT_JOINED = 0, 1, 2
"""Exit codes: the run finished; the world disappeared or the run failed; could not join."""


class Phase(Enum):
    """The agent's lifecycle states."""

    JOINING = "joining"
    RUNNING = "running"
    STOPPED = "stopped"


class AgentNode:
    """A robot process's node: joins a run and answers every feedback.

    Args:
        bus: The bus (a Zenoh client session, or in-memory).
        run: The run id.
        robot: This robot's id.
        policy: Policy name, or None to use the run's.
        join_timeout_s: How long to keep asking for RunInfo.
        world_timeout_s: After joining, stop if the world's token is not seen within this.
        on_stop: Called once the node has stopped (in process: close its bus, as a process's exit would).
    """

    def __init__(
        self,
        bus: Bus,
        run: str,
        robot: int,
        policy: str | None = None,
        join_timeout_s: float = DEFAULT_JOIN_TIMEOUT_S,
        world_timeout_s: float = DEFAULT_WORLD_TIMEOUT_S,
        on_stop: Callable[[], None] | None = None,
    ) -> None:
        self.bus = bus
        self.run = keys.check_run_id(run)
        self.robot = robot
        self.policy = policy
        self.join_timeout_s = join_timeout_s
        self.world_timeout_s = world_timeout_s
        self.on_stop = on_stop
        self.phase = Phase.JOINING
        self.info: RunInfo | None = None
        self.config: RunConfig | None = None
        self.brain: RobotBrain | None = None
        self.stopped = threading.Event()
        self.reason = ""
        self.exit_code = EXIT_FINISHED
        self._lock = threading.Lock()
        self._handles: list[Handle] = []
        self._join_deadline_s = 0.0
        self._world_seen = False
        self._last_step = -1
        self._last_answer: bytes | None = None
        self._stray: tuple[int, bytes] | None = None
        self._gave_up = False
        self._drop_log = RateLimitedLog(_LOG, logging.INFO, bus.now)  # a flood of forged feedback: a line an interval
        self._finishing: tuple[str, int] | None = None
        self._world_gone = False
        self._world_leaves = 0
        self._pose_key = keys.pose(self.run, robot)  # its answers: pose and command, one publication a step
        self._event_key = keys.robot_event(self.run, robot)

    # -- lifecycle ---------------------------------------------------------------

    def start(self) -> None:
        """Start joining: ask for RunInfo until it comes or `join_timeout_s` passes."""
        self._join_deadline_s = self.bus.now() + self.join_timeout_s
        self._ask()

    def stop(self, reason: str, code: int = EXIT_FINISHED) -> None:
        """Stop the node (thread-safe, also from a signal handler)."""
        with self._lock:
            self._stop(reason, code)

    def close(self) -> None:
        """Undeclare everything (the token first, so the world sees the robot leave)."""
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()

    def _stop(self, reason: str, code: int) -> None:
        if self.phase is Phase.STOPPED:
            return
        self.phase = Phase.STOPPED
        self.reason, self.exit_code = reason, code
        self._drop_log.flush()
        _LOG.info("stopping: %s", reason)
        self.stopped.set()
        if self.on_stop is not None:
            self.on_stop()

    # -- joining -------------------------------------------------------------------

    def _ask(self) -> None:
        if self.phase is not Phase.JOINING:
            return
        left = self._join_deadline_s - self.bus.now()
        with contextlib.suppress(BusClosedError):
            self.bus.query(keys.run_info(self.run), min(QUERY_TIMEOUT_S, max(0.05, left)), self._on_run_info)

    def _on_run_info(self, payload: bytes | None) -> None:
        with self._lock:
            if self.phase is not Phase.JOINING:
                return
            problem = "no world answered"
            if payload is not None:
                try:
                    info = codec.RUN_INFO.decode(payload)
                except DecodeError as exc:
                    info, problem = None, f"bad RunInfo: {exc}"
                if info is not None and info.run_id == self.run:
                    self._join(info)
                    return
                if info is not None:
                    problem = f"RunInfo of another run ({info.run_id!r})"
            if self.bus.now() + RETRY_S >= self._join_deadline_s:
                why = f"could not join run {self.run!r}: {problem} within {self.join_timeout_s} s"
                self._stop(why, EXIT_NOT_JOINED)
                return
            with contextlib.suppress(BusClosedError):
                self.bus.call_later(RETRY_S, self._ask)  # a poll interval between queries

    def _join(self, info: RunInfo) -> None:
        """Build the brain from RunInfo, subscribe, declare the token (lock held)."""
        try:
            config = decode_msgpack(info.config)
            if config.run_id != self.run:
                raise ConfigError(f"its run record is of run {config.run_id!r}")
            if not 0 <= self.robot < config.robots:
                why = f"robot {self.robot} is not one of run {self.run!r}'s robots 0..{config.robots - 1}"
                self._stop(why, EXIT_NOT_JOINED)
                return
            group = config.group_of(self.robot)  # in a mixed run, its group's policy and overrides
            policy = self.policy or config.policy_of(self.robot)
            self.brain = RobotBrain(self.robot, policy, scenario_of(config, group=group), config.seed)
        except (ConfigError, ValueError) as exc:
            self._stop(f"run {self.run!r}: unusable RunInfo: {exc}", EXIT_NOT_JOINED)
            return
        self.info, self.config = info, config
        run, bus = self.run, self.bus
        self._handles += [
            bus.subscribe(keys.contact(run, self.robot), self._on_feedback),
            bus.subscribe(keys.world_end(run), self._on_world_event),  # not every join and loss of the swarm
            bus.watch_tokens(keys.alive_world(run), self._on_world_join, self._on_world_leave),
            bus.call_later(self.world_timeout_s, self._on_world_timeout),
        ]
        self._handles.append(bus.declare_token(keys.alive_robot(run, self.robot)))
        self.phase = Phase.RUNNING
        _LOG.info("joined run %s with policy %s", run, self.brain.policy_name)

    # -- running -------------------------------------------------------------------

    def _on_feedback(self, key: str, payload: bytes) -> None:
        try:
            fb = codec.FEEDBACK.decode(payload)
        except DecodeError as exc:
            self._drop_log.log("dropped message on %s: %s", key, exc)
            return
        if fb.robot != self.robot:
            self._drop_log.log("dropped message on %s: not feedback for robot %d", key, self.robot)
            return
        with self._lock:
            if self.brain is None or self.phase is not Phase.RUNNING or self._gave_up:
                return
            if fb.step == self._last_step and self._last_answer is not None:
                self.bus.publish(self._pose_key, self._last_answer)  # the world did not get it
                return
            if self._last_step >= 0 and fb.step != self._last_step + 1:
                if self._stray != (fb.step, payload):
                    self._stray = (fb.step, payload)
                    self._drop_log.log("dropped feedback for step %d: expected step %d", fb.step, self._last_step + 1)
                    return
                _LOG.info("resynchronised to the world's repeated feedback for step %d", fb.step)
            self._stray = None
            if self._finishing is not None and fb.step > self._finishing[1]:
                _LOG.info("ignored the %s at step %d: the world goes on (it was forged)", *self._finishing)
                self._finishing = None
            self._last_step = fb.step
            try:
                reply = self.brain.on_feedback(fb)
                events, answer = [encode(e) for e in reply.events], encode_answer(reply.answer)
            except BadMoveError as exc:
                self._give_up(fb.step, str(exc))
                return
            except EncodeError as exc:  # e.g. an event name the protocol does not know: the policy's fault too
                self._give_up(fb.step, f"policy {self.brain.policy_name} made an unsendable reply: {exc}")
                return
            except Exception:  # a plugin's decide() may raise: the robot stops, loudly, and the world loses it
                _LOG.exception("policy %s raised on the feedback for step %d", self.brain.policy_name, fb.step)
                self._stop(f"policy {self.brain.policy_name} raised at step {fb.step}", EXIT_FAILED)
                return
            publish = self.bus.publish
            for ev in events:  # before the answer: the world may close the step on it
                publish(self._event_key, ev)
            self._last_answer = answer
            publish(self._pose_key, answer)

    def _give_up(self, step: int, reason: str) -> None:
        """The policy's move broke the contract: tell the world this robot is lost, once, and stop (lock held).

        The `robot_lost` Event goes in place of the answer, on the pose key (the one key the world
        listens to); the robot stops after `END_GRACE_S`, so that the world has it before the token goes.
        """
        self._gave_up = True
        _LOG.error("robot %d lost at step %d: %s", self.robot, step, reason)
        lost = Event(step=step, name="robot_lost", robot=self.robot, detail=reason[:500])
        with contextlib.suppress(BusClosedError):
            self.bus.publish(self._pose_key, encode(lost))
            self.bus.call_later(END_GRACE_S, lambda: self.stop(f"lost: {reason}", EXIT_FAILED))

    def _on_world_event(self, key: str, payload: bytes) -> None:
        try:
            ev = codec.EVENT.decode(payload)
        except DecodeError:
            return
        if ev.name not in ("run_finished", "run_failed"):
            return
        with self._lock:
            if ev.step != self._last_step:
                what = (ev.name, ev.step, self._last_step)
                self._drop_log.log("ignored %s for step %d: this robot is at step %d", *what)
                return
            self._finishing = (ev.name, ev.step)  # stop once the world's token goes too
            if self._world_gone:
                self._stop_finished()

    def _on_world_join(self, key: str) -> None:
        with self._lock:
            self._world_seen = True
            self._world_gone = False  # back: the session failed over to another router of the mesh

    def _on_world_leave(self, key: str) -> None:
        with self._lock:
            self._world_gone = True
            self._world_leaves += 1
            leaves = self._world_leaves
            if self._finishing is not None:
                self._stop_finished()
                return
            # Before its first feedback the run has not begun: nothing is lost while the world waits for its
            # swarm, and a loaded machine's session can take seconds to reopen (a soak's 150 robots over a
            # mesh: robots whose tokens went before the start never came back; the world waited out its
            # join timeout).
            grace = END_GRACE_S if self._last_step >= 0 else max(END_GRACE_S, self.join_timeout_s)
        with contextlib.suppress(BusClosedError):
            self.bus.call_later(grace, lambda: self._on_world_gone(leaves))

    def _stop_finished(self) -> None:
        """The world's end after its finishing event: stop with the exit code it says (lock held)."""
        assert self._finishing is not None
        name, step = self._finishing
        self._stop(f"the world says {name} at step {step}", EXIT_FINISHED if name == "run_finished" else EXIT_FAILED)

    def _on_world_gone(self, leaves: int) -> None:
        """The grace after the world's token went: stop, unless it came back (or went again since)."""
        with self._lock:
            if self._finishing is None and self._world_gone and leaves == self._world_leaves:
                self._stop("the world disappeared (its liveliness token is gone)", EXIT_FAILED)

    def _on_world_timeout(self) -> None:
        with self._lock:
            if not self._world_seen:
                self._stop(f"no world token seen within {self.world_timeout_s} s", EXIT_FAILED)
