"""Fault injection's hands: what the orchestrator does to its own children when the plan says so.

The plan (`pvfh_swarm.config.faults.FaultPlan`) is the run's: the world applies
each planned loss at its step and says so (`robot_lost`, detail starting with
`FAULT_DETAIL`); the injector then kills that robot's agent (SIGKILL of its
process, or closing its in-memory bus), logs `robot_killed`, and with
`respawn` starts a replacement, which the world waits for at the next step.
A `robot_lost` that the plan does not contain (a forged one) kills nothing.
`world@STEP`: the world, told its own plan, stops dead at that step (no
feedback after its tick), and the injector kills it on seeing that tick, so the
log's last tick is exactly STEP. The same
injector drives processes (`ProcessLauncher`) and in-memory nodes
(`MemoryLauncher`).
"""

from __future__ import annotations

import logging
import threading
from typing import Protocol

from pvfh_swarm.config.faults import FAULT_DETAIL
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.messages import Event, Message, Tick

_LOG = logging.getLogger("pvfh_swarm.orchestrator")


class Launcher(Protocol):
    """Starts and kills a run's nodes (processes or in-memory)."""

    def start_agent(self, robot: int) -> None:
        """Start (or restart) robot `robot`'s agent."""

    def kill_agent(self, robot: int) -> bool:
        """Kill robot `robot`'s agent at once; False if it is not one of ours (e.g. on a board)."""

    def kill_world(self) -> None:
        """Kill the world at once."""


class Record(Protocol):
    """Writes one of the orchestrator's own messages to the run's log."""

    def __call__(self, key: str, message: Message) -> None: ...


class FaultInjector:
    """Carries out a run's fault plan on its nodes; called from the observer's thread."""

    def __init__(self, spec: RunConfig, launcher: Launcher, record: Record) -> None:
        self.spec = spec
        self.launcher = launcher
        self.record = record
        self._world_step = spec.faults.world_kill_step()
        self.world_killed: str | None = None
        """Why the world was killed on purpose, once it was."""
        self._killed: set[tuple[int, int]] = set()
        self._lock = threading.Lock()

    def on_tick(self, tick: Tick) -> None:
        """Kill the world once it has reached its planned step."""
        with self._lock:
            if self._world_step is not None and tick.step >= self._world_step:
                planned, self._world_step = self._world_step, None
                self.world_killed = f"the world was killed at step {tick.step} (--kill world@{planned})"
                self.launcher.kill_world()
                self.record(self._key, Event(step=tick.step, name="world_killed", detail=f"--kill world@{planned}"))

    def on_event(self, ev: Event) -> None:
        """Kill (and maybe respawn) the agent of a robot the world lost by plan."""
        if ev.name != "robot_lost" or not ev.detail.startswith(FAULT_DETAIL):
            return
        faults = self.spec.faults
        with self._lock:
            if (ev.robot, ev.step) in self._killed or ev.robot not in faults.losses_at(
                self.spec.seed, ev.step, [ev.robot]
            ):
                return  # a repeat, or not in the plan: nothing to do
            self._killed.add((ev.robot, ev.step))
            if not self.launcher.kill_agent(ev.robot):
                return
            why = f"--chaos {faults.chaos_rate}" if faults.chaos_rate else "--kill"
            self.record(
                self._key, Event(step=ev.step, name="robot_killed", robot=ev.robot, detail=f"{why} at step {ev.step}")
            )
            _LOG.info("killed robot %d at step %d (%s)", ev.robot, ev.step, why)
            if faults.respawn:
                self.launcher.start_agent(ev.robot)

    @property
    def _key(self) -> str:
        return keys.orchestrator_event(self.spec.run_id)
