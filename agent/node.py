"""One robot as a bus node: the brain behind the run's keys.

Lifecycle: joining (fetch RunInfo from the world's queryable, build the brain,
subscribe to its feedback and the world's events, declare its liveliness
token) -> running (each feedback -> pose, events, command) -> stopping (the
run finished, the world disappeared, or a signal). The decision is made on
the transport's callback thread, the shortest path from feedback to command.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from enum import Enum

from pvfh_swarm.agent.brain import RobotBrain
from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.run import prepare_scenario
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.bus import Bus, Handle
from pvfh_swarm.protocol.codec import DecodeError, decode, encode
from pvfh_swarm.protocol.messages import Event, Feedback, RunInfo

DEFAULT_JOIN_TIMEOUT_S = 30.0
"""How long an agent keeps asking for the world's RunInfo."""


class Phase(Enum):
    """The agent's lifecycle states."""

    JOINING = "joining"
    RUNNING = "running"
    STOPPING = "stopping"


class JoinError(RuntimeError):
    """The agent could not join: no world answered, or its RunInfo is unusable."""


def stderr_log(robot: int) -> Callable[[str], None]:
    """A log sink writing `[agent N] ...` lines on stderr."""

    def log(line: str) -> None:
        print(f"[agent {robot}] {line}", file=sys.stderr, flush=True)

    return log


def fetch_run_info(bus: Bus, run: str, timeout_s: float, stop: threading.Event | None = None) -> RunInfo:
    """Ask the world's queryable for RunInfo until it answers or `timeout_s` passes."""
    deadline = time.monotonic() + timeout_s
    last_error = "no world answered"
    while time.monotonic() < deadline and not (stop and stop.is_set()):
        reply = bus.query(keys.run_info(run), timeout_s=min(1.0, max(0.05, deadline - time.monotonic())))
        if reply is not None:
            try:
                msg = decode(reply)
            except DecodeError as exc:
                last_error = f"bad RunInfo: {exc}"
                continue
            if isinstance(msg, RunInfo) and msg.run_id == run:
                return msg
            last_error = f"unexpected reply of kind {msg.KIND}"
        else:
            time.sleep(0.05)  # a poll interval between queries, not a wait for an event
    raise JoinError(f"could not join run {run!r}: {last_error} within {timeout_s} s")


class AgentNode:
    """A robot process's node: joins a run and answers every feedback.

    Args:
        bus: The bus (a Zenoh client session, or in-memory).
        run: The run id.
        robot: This robot's id.
        policy: Policy name, or None to use the run's.
        log: Where log lines go.
    """

    def __init__(
        self, bus: Bus, run: str, robot: int, policy: str | None = None, log: Callable[[str], None] | None = None
    ) -> None:
        self.bus = bus
        self.run = keys.check_run_id(run)
        self.robot = robot
        self.policy = policy
        self.log = log or stderr_log(robot)
        self.phase = Phase.JOINING
        self.brain: RobotBrain | None = None
        self.scenario: Scenario | None = None
        self.stopped = threading.Event()
        self.reason = ""
        self.exit_code = 0
        self._lock = threading.Lock()
        self._last_step = -1
        self._last_command: bytes | None = None
        self._handles: list[Handle] = []
        self._world_seen = threading.Event()

    def join(self, timeout_s: float = DEFAULT_JOIN_TIMEOUT_S) -> RunInfo:
        """Fetch RunInfo, build the brain, subscribe, declare the liveliness token."""
        info = fetch_run_info(self.bus, self.run, timeout_s, self.stopped)
        if self.robot not in info.robots:
            raise JoinError(f"robot {self.robot} is not one of run {self.run!r}'s robots {list(info.robots)}")
        try:
            self.scenario = prepare_scenario(
                info.scenario_toml, "<run info>", [f"{k}={v}" for k, v in info.params], len(info.robots), info.max_steps
            )
            self.brain = RobotBrain(self.robot, self.policy or info.policy, self.scenario, info.seed)
        except (ConfigError, ValueError) as exc:
            raise JoinError(f"run {self.run!r}: unusable RunInfo: {exc}") from None
        run, bus = self.run, self.bus
        self._handles += [
            bus.subscribe(keys.contact(run, self.robot), self._on_feedback),
            bus.subscribe(keys.world_event(run), self._on_world_event),
            bus.watch_tokens(keys.alive_world(run), self._on_world_join, self._on_world_leave),
        ]
        self._handles.append(bus.declare_token(keys.alive_robot(run, self.robot)))
        self.phase = Phase.RUNNING
        self.log(f"joined run {run} with policy {self.brain.policy_name}")
        return info

    def _on_feedback(self, key: str, payload: bytes) -> None:
        try:
            fb = decode(payload)
        except DecodeError as exc:
            self.log(f"dropped message on {key}: {exc}")
            return
        if not isinstance(fb, Feedback) or fb.robot != self.robot:
            self.log(f"dropped message on {key}: not feedback for robot {self.robot}")
            return
        with self._lock:
            if self.brain is None or self.phase is not Phase.RUNNING:
                return
            if fb.step == self._last_step and self._last_command is not None:
                # The world repeats a feedback when our command did not reach it.
                self.bus.publish(keys.command(self.run, self.robot), self._last_command)
                return
            if self._last_step >= 0 and fb.step != self._last_step + 1:
                # Only the next step (or a repeat, above) is accepted once running: a
                # stray or hostile feedback for another step must not derail the robot.
                self.log(f"dropped feedback for step {fb.step}: expected step {self._last_step + 1}")
                return
            self._last_step = fb.step
            reply = self.brain.on_feedback(fb)
            self.bus.publish(keys.pose(self.run, self.robot), encode(reply.pose))
            for ev in reply.events:
                self.bus.publish(keys.robot_event(self.run, self.robot), encode(ev))
            self._last_command = encode(reply.command)
            self.bus.publish(keys.command(self.run, self.robot), self._last_command)

    def _on_world_event(self, key: str, payload: bytes) -> None:
        try:
            ev = decode(payload)
        except DecodeError as exc:
            self.log(f"dropped message on {key}: {exc}")
            return
        if isinstance(ev, Event) and ev.name in ("run_finished", "run_failed"):
            self._finish(f"the world says {ev.name} at step {ev.step}", 0 if ev.name == "run_finished" else 1)

    def _on_world_join(self, key: str) -> None:
        del key
        self._world_seen.set()

    def _on_world_leave(self, key: str) -> None:
        del key
        self._finish("the world disappeared (its liveliness token is gone)", 1)

    def _finish(self, reason: str, code: int) -> None:
        with self._lock:
            if self.stopped.is_set():
                return
            self.phase = Phase.STOPPING
            self.reason, self.exit_code = reason, code
        self.stopped.set()

    def stop(self, reason: str, code: int = 0) -> None:
        """Stop the node (thread-safe), e.g. from a signal handler."""
        self._finish(reason, code)

    def wait(self, world_timeout_s: float = 10.0) -> int:
        """Block until the node stops; return its exit code.

        Args:
            world_timeout_s: If the world's token is never seen within this, stop.
        """
        if not self._world_seen.wait(world_timeout_s) and not self.stopped.is_set():
            self._finish(f"no world token seen within {world_timeout_s} s", 1)
        self.stopped.wait()
        return self.exit_code

    def close(self) -> None:
        """Undeclare everything (token first, so the world sees the robot leave)."""
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()
