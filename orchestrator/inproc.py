"""The in-process run: the real world and agent nodes on an in-memory bus in virtual time.

The same `WorldNode` and `AgentNode`s as in a distributed run, each on its own
`InMemoryBus` of one virtual-time `InMemoryNetwork`, and the same observer
recording every payload under the key it crossed. Only the transport differs:
deadlines, repeats, losses, `--kill`, `--chaos` and `--respawn` behave as over
Zenoh, and a two-second deadline costs no time. The network is driven on the
calling thread until the world publishes its result (or dies, or the log
fails, or a signal stops the run).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

import msgspec

from pvfh_swarm.agent.node import AgentNode
from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.orchestrator import collector
from pvfh_swarm.orchestrator.faults import FaultInjector
from pvfh_swarm.orchestrator.observer import Mirror, RunLog, RunObserver, Sink, Write
from pvfh_swarm.orchestrator.processes import stop_on_signals
from pvfh_swarm.orchestrator.runs import OnTick, failed_result
from pvfh_swarm.orchestrator.view.foxglove import fan_out
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.messages import Tick
from pvfh_swarm.protocol.transports.memory import InMemoryBus, InMemoryNetwork
from pvfh_swarm.world.node import WorldNode
from pvfh_swarm.world.result import RunResult


class MemoryLauncher:
    """Starts and kills a run's nodes on an in-memory network (see `faults.Launcher`)."""

    def __init__(self, net: InMemoryNetwork, spec: RunConfig, world_bus: InMemoryBus) -> None:
        self.net = net
        self.spec = spec
        self.world_bus = world_bus
        self.agents: dict[int, tuple[InMemoryBus, AgentNode]] = {}
        self.buses: list[InMemoryBus] = []

    def start_agent(self, robot: int) -> None:
        """A fresh agent node for `robot` on a bus of its own."""
        bus = self.net.bus()
        self.buses.append(bus)
        node = AgentNode(bus, self.spec.run_id, robot, on_stop=bus.close)  # the run's policy; closes as a process exits
        self.agents[robot] = (bus, node)
        node.start()

    def kill_agent(self, robot: int) -> bool:
        """Close the agent's bus: its token leaves, as when a process dies."""
        entry = self.agents.pop(robot, None)
        if entry is None:
            return False
        entry[0].close()
        return True

    def kill_world(self) -> None:
        """Close the world's bus: it stops at once, without a result."""
        self.world_bus.close()

    def close(self) -> None:
        """Close every bus started here."""
        for bus in self.buses:
            bus.close()


def run_inproc(
    spec: RunConfig,
    write: Write | Sink | None = None,
    on_tick: OnTick | None = None,
    mirror: Mirror | None = None,
    scenario: Scenario | None = None,
) -> RunResult:
    """Run `spec` to its measure or its step cap in this process.

    Args:
        spec: The run.
        write: Gets (key, payload, log time) for every payload, in bus order (a `Sink`,
            such as the `RunLog`, a step record's entries in one call).
        on_tick: Called with each tick (progress display).
        mirror: Gets every decoded tick, feedback and world event (the Foxglove channels).
        scenario: `scenario_of(spec)`, if the caller has it already.

    Returns:
        The world's result; `failed` says why if the run did not finish.
    """
    started_at = time.perf_counter()
    scen = scenario if scenario is not None else scenario_of(spec)
    net = InMemoryNetwork(virtual_time=True)
    world_bus = net.bus()
    recording = write is not None or mirror is not None  # the observer then takes the robots' traffic from the world
    world = WorldNode(world_bus, spec, wait_for=[keys.alive_recorder(spec.run_id)], scenario=scen, record=recording)
    launcher = MemoryLauncher(net, spec, world_bus)
    observer = RunObserver(spec.run_id, write, mirror)
    injector = FaultInjector(spec, launcher, observer.record)
    ticks = _FirstTick(_paced(spec.step_period_s, on_tick) if spec.step_period_s > 0 else on_tick)
    observer.follow(injector, ticks)
    observer_bus = net.bus()
    stop: list[str] = []
    try:
        with stop_on_signals(stop), collector.held_for_the_join() as ticks.joined:
            observer.attach(observer_bus)
            world.open()
            for robot in range(spec.robots):
                launcher.start_agent(robot)
            net.run(until=lambda: world.done.is_set() or observer.failed.is_set() or bool(stop))
            if world.done.is_set():  # what the world published last (its record, result, end) still on its way
                net.run(max_virtual_s=0.0)
    finally:
        launcher.close()
        observer_bus.close()
        world_bus.close()
    if stop:
        result = failed_result(spec, scen, f"interrupted by {stop[0]}", observer.tick)
    elif observer.failure is not None:
        result = failed_result(spec, scen, observer.failure, observer.tick)
    elif world.result is None:
        why = injector.world_killed or f"the world stopped without a result at step {observer.step}"
        result = failed_result(spec, scen, why, observer.tick)
    else:
        result = world.result
    return msgspec.structs.replace(result, timings=observer.timings(started_at))


def run_logged(spec: RunConfig, path: Path, on_tick: OnTick | None = None, view: Mirror | None = None) -> RunResult:
    """`run_inproc` with every message recorded to the MCAP file `path`, the result written last.

    `view` also gets what the log's Foxglove channels are made of (the live view).
    """
    scenario = scenario_of(spec)
    with RunLog(spec, scenario, "inproc", path) as log:
        result = run_inproc(spec, log, on_tick, fan_out(log.mirror.on_message, view), scenario)
        result = msgspec.structs.replace(result, log=str(path))
        log.finish(result)
    return result


class _FirstTick:
    """The observer's on_tick: at the first tick, `joined()` (the collector's: the swarm has joined, once),
    then every tick to `ticked`."""

    def __init__(self, ticked: OnTick | None) -> None:
        self.ticked = ticked
        self.joined: Callable[[], None] | None = None

    def __call__(self, tick: Tick) -> None:
        if self.joined is not None:
            joined, self.joined = self.joined, None
            joined()
        if self.ticked is not None:
            self.ticked(tick)


def _paced(period_s: float, on_tick: OnTick | None) -> OnTick:
    """An on_tick that holds the (virtual-time) run so that steps come at most every `period_s` of wall time."""
    last = [-math.inf]

    def paced(tick: Tick) -> None:
        wait_s = last[0] + period_s - time.perf_counter()
        if wait_s > 0:
            time.sleep(wait_s)  # the in-process run has no clock of its own to wait on: it is this thread
        last[0] = time.perf_counter()
        if on_tick is not None:
            on_tick(tick)

    return paced
