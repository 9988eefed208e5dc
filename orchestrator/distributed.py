"""The distributed run: a world process, one process per robot, the observer here.

Order of events: start the world with the run record on its standard input
(its embedded Zenoh router listens on a loopback port, or `--listen`), connect the observer (a Zenoh client) as soon as
the router answers, and wait for the world's liveliness token: that is the
world ready (a world that exits first fails the run with its own last error
line). The observer then subscribes to the run's keys (the robots' traffic comes in the
world's step records) and declares the recorder's
token, which the world waits for; the agents start (fresh interpreters, never
a fork of a process holding a session). The run ends when the world process
exits: its result is the JSON line it printed on stdout, the channel of the
process this orchestrator started, never a bus message (a `run_finished` on
the bus that disagrees with it is logged as forged). A signal or a log that
cannot be written stops the world (SIGTERM: it fails the run and exits). Every
child is reaped in a `finally`, whatever happened.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, TYPE_CHECKING, TypeVar

import msgspec

from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.orchestrator.faults import FaultInjector
from pvfh_swarm.orchestrator.observer import Mirror, RunLog, RunObserver
from pvfh_swarm.orchestrator.processes import EXIT_GRACE_S, Children, ProcessLauncher, stop_on_signals
from pvfh_swarm.orchestrator.runs import LOOPBACK, OnTick, Zenoh, failed_result
from pvfh_swarm.orchestrator.sites import MAX_SITES, Sites, make_sites, router_users, site_name, wait_routers
from pvfh_swarm.orchestrator.view.foxglove import fan_out
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import encode
from pvfh_swarm.protocol.messages import Event
from pvfh_swarm.protocol.transports.security import (
    OBSERVERS,
    RECORDER_USER,
    Credentials,
    client_security_config,
    generate_credentials,
    robot_user,
)
from pvfh_swarm.world.node import DEFAULT_JOIN_TIMEOUT_S
from pvfh_swarm.world.result import RunResult, result_from_json

if TYPE_CHECKING:
    from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus

_LOG = logging.getLogger("pvfh_swarm.orchestrator")
T = TypeVar("T")

JOIN_S_PER_ROBOT = 0.25
"""Join time allowed per robot, for swarms too big for the world's default minute."""
START_TIMEOUT_S = 60.0
"""Bound on the world coming up."""
FINAL_WAIT_S = 30.0
"""How long the observer waits for the world's finishing event after the world printed its result (and
then for the answers it counts); it returns as soon as they are in, and says so if they are not."""
END_NEWS_WAIT_S = 1.0
"""How long an agent's exit with 0 or 1 waits for the world's end to be seen before it is reported."""
START_WINDOW = max(4, 4 * (os.cpu_count() or 1))
"""Agents started but not yet joined at any moment (see `start_agents`)."""
CONNECT_ATTEMPT_MS = 250
"""How long one attempt to reach the world's router lasts (the world is watched between attempts)."""


def world_argv(spec: RunConfig, listen: str, transport: Zenoh, creds: Credentials | None) -> list[str]:
    """The world process's command line for `spec` (the run record itself goes to its standard input)."""
    argv = [sys.executable, "-m", "pvfh_swarm.world.cli", "--run-config", "-", f"--run-id={spec.run_id}"]  # '-x' too
    argv += ["--listen", listen]
    join_s = join_timeout_s(spec.robots) if transport.join_timeout_s is None else transport.join_timeout_s
    argv += ["--wait-recorder", "--join-timeout", repr(join_s)]
    if transport.lease_ms is not None:
        argv += ["--lease-ms", str(transport.lease_ms)]
    if creds is not None:
        argv += ["--secure", "--credentials-dir", str(creds.directory)]
    return argv


def join_timeout_s(robots: int) -> float:
    """How long the world waits for a swarm to join: a minute, or 0.25 s a robot for big swarms.

    An agent's start costs about 0.1 s of CPU (interpreter, imports, session); 500
    of them on 2 cores need some 25 s, and more on a slower or busier machine.
    """
    return max(DEFAULT_JOIN_TIMEOUT_S, JOIN_S_PER_ROBOT * robots)


def agent_argv(spec: RunConfig, robot: int, endpoint: str, transport: Zenoh, creds: Credentials | None) -> list[str]:
    """An agent process's command line."""
    argv = [sys.executable, "-m", "pvfh_swarm.agent.cli", "--id", str(robot), "--connect", endpoint]
    argv += [f"--run-id={spec.run_id}"]  # one argument: an id may start with '-' (--run-id=-dash)
    if transport.lease_ms is not None:
        argv += ["--lease-ms", str(transport.lease_ms)]
    if creds is not None:
        user = robot_user(robot)
        argv += ["--user", user, "--password-file", str(creds.password_file(user))]
    return argv


def connect_endpoint(listen: str) -> str:
    """The endpoint local clients use to reach a world listening on `listen`."""
    return listen.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]")


def world_result(lines: list[str]) -> RunResult | None:
    """The result the world printed (its last JSON line on stdout), or None."""
    for line in reversed(lines):
        if line.startswith("{"):
            try:
                return result_from_json(line)
            except (ValueError, TypeError, KeyError):
                return None
    return None


def run_distributed(
    spec: RunConfig,
    path: Path,
    transport: Zenoh = LOOPBACK,
    on_tick: OnTick | None = None,
    mirror: Mirror | None = None,
) -> RunResult:
    """Run `spec` with one process per robot over Zenoh, recording to `path` (and `path`.log).

    Args:
        spec: The run.
        path: The MCAP log to write.
        transport: Endpoints, lease, security and boards (agents started elsewhere) of the run.
        on_tick: Progress callback.
        mirror: Also gets every decoded tick, feedback and world event (a live view).

    Returns:
        The world's result (with the run's timings); `failed` says why if the run did not finish.
    """
    from pvfh_swarm.protocol.transports.zenoh_bus import free_tcp_port

    if not 0 <= transport.boards <= spec.robots:
        raise ValueError(f"external agents {transport.boards} must be in [0, {spec.robots}]")
    if not 1 <= transport.sites <= min(MAX_SITES, spec.robots):
        raise ValueError(f"sites {transport.sites} must be in [1, {min(MAX_SITES, spec.robots)}]")
    started_at = time.perf_counter()
    scenario = scenario_of(spec)
    listen = transport.listen or f"tcp/127.0.0.1:{free_tcp_port()}"
    stop: list[str] = []
    with (
        open(path.with_suffix(".log"), "w", encoding="utf-8", buffering=1) as log_file,
        RunLog(spec, scenario, "zenoh", path) as runlog,
        stop_on_signals(stop),
    ):
        run = _Run(spec, scenario, path, listen, transport, runlog, Children(log_file), stop)
        try:
            result = run.execute(spec.robots - transport.boards, on_tick, mirror)
        finally:
            run.close()
        if stop and result.failed is None:  # a signal after the world's result, while the run wound down:
            # it was asked to stop, and says so (a sweep must not take the signal for a finished job)
            tick = run.observer.tick if run.observer is not None else None
            result = failed_result(spec, scenario, f"interrupted by {stop[0]}", tick)
        result = msgspec.structs.replace(result, timings=run.timings(started_at), log=str(path))
        runlog.finish(result)
    return result


class _Run:
    """One distributed run's moving parts, in the order they are needed."""

    def __init__(
        self,
        spec: RunConfig,
        scenario: Scenario,
        path: Path,
        listen: str,
        transport: Zenoh,
        runlog: RunLog,
        children: Children,
        stop: list[str],
    ) -> None:
        self.spec, self.scenario, self.path, self.listen, self.transport = spec, scenario, path, listen, transport
        self.endpoint = connect_endpoint(listen)
        self.sites: Sites | None = None
        self.runlog, self.children, self.stop = runlog, children, stop
        self.bus: ZenohBus | None = None
        self.observer: RunObserver | None = None
        self.launcher: ProcessLauncher | None = None

    def gave_up(self) -> bool:
        """Whether the world has exited or a signal came."""
        return self.children.procs["world"].poll() is not None or bool(self.stop)

    def execute(self, started: int, on_tick: OnTick | None, mirror: Mirror | None) -> RunResult:
        """Start the world, connect, start `started` agents, wait for the end; the result."""
        spec, children = self.spec, self.children
        creds, security = None, {}
        if self.transport.secure:
            where = self.transport.credentials_dir or self.path.with_name(f"{spec.run_id}.credentials")
            users = (*OBSERVERS, *router_users(self.transport.sites))
            creds = generate_credentials(where, range(spec.robots), extra_users=users)
            security = client_security_config(RECORDER_USER, creds.password_file(RECORDER_USER))
        argv = world_argv(spec, self.listen, self.transport, creds)
        world = children.start("world", argv, stdin=spec.to_json().decode())
        self._start_routers(creds)
        self.bus = _connect(self.endpoint, security, self.gave_up, spec.run_id)
        ready = threading.Event()
        if self.bus is not None:
            self.bus.watch_tokens(keys.alive_world(spec.run_id), lambda _k: ready.set(), lambda _k: None)
            _wait(ready, START_TIMEOUT_S, self.gave_up)
        if self.bus is None or not ready.is_set():
            return _not_started(spec, self.scenario, children, self.stop)
        if self.sites is not None and not wait_routers(self.bus, spec.run_id, self.sites.count, self.gave_up):
            return failed_result(spec, self.scenario, f"the site routers did not all come up{_last_error(children)}")
        observer = self.observer = RunObserver(
            spec.run_id, self.runlog, fan_out(self.runlog.mirror.on_message, mirror), robots=spec.robots
        )
        argv_of = lambda r: agent_argv(spec, r, self.connect(r), self.transport, creds)  # noqa: E731
        launcher = self.launcher = ProcessLauncher(children, argv_of, on_exit=self._report_exit)
        injector = FaultInjector(spec, launcher, observer.record)
        observer.follow(injector, on_tick)
        observer.attach(self.bus)
        start_agents(launcher, self.bus, spec.run_id, range(started), self.gave_up)
        result = None
        while not self.stop and not observer.failed.is_set():
            result = world_result(children.outputs["world"])
            if result is not None or world.poll() is not None:
                break
            observer.failed.wait(0.05)
        if self.stop or observer.failed.is_set():
            world.send_signal(signal.SIGTERM)
            self.bus.close()  # the recorder's token leaves too, or the world lingers for it
            children.wait_all(["world"], EXIT_GRACE_S)
            why = f"interrupted by {self.stop[0]}" if self.stop else str(observer.failure)
            return failed_result(spec, self.scenario, why, observer.tick)
        if result is None:
            children.wait_all(["world"], EXIT_GRACE_S)
            children.drain("world")
            result = world_result(children.outputs["world"])
        if result is None:
            if injector.world_killed is not None:  # as planned: its last words are not the cause
                return failed_result(spec, self.scenario, injector.world_killed, observer.tick)
            why = f"the world exited (code {world.poll()}) without a result{_last_error(children)}"
            return failed_result(spec, self.scenario, why, observer.tick)
        _wait_final(observer, result, children.log_file, lambda: bool(self.stop))
        _check_bus_result(observer, result, children.log_file)
        self.bus.close()  # the recorder's token leaves: the world stops lingering
        children.wait_all(self.nodes(), EXIT_GRACE_S)
        return result

    def _report_exit(self, robot: int, how: str) -> None:
        """Tell the world that robot `robot`'s agent process ended by itself (`robot_exited`): it need not
        wait out the robot's grace for a process that cannot come back. Once the run has ended, nobody.

        An agent that exits with 0 or 1 may be one that the world's end stopped (run_finished, run_failed):
        it heard the end on the same bus, and can be faster than this process, so the end is waited for
        (`END_NEWS_WAIT_S`) before the exit is taken for news (it was logged as a `robot_exited` after the end).
        """
        bus, observer = self.bus, self.observer
        if bus is None or observer is None or self.stop or bus.closed:
            return
        if observer.wait_ended(END_NEWS_WAIT_S if how in ("exit code 0", "exit code 1") else 0.0):
            return
        _LOG.info("robot %d's agent process ended (%s)", robot, how)
        event = Event(step=observer.step, name="robot_exited", robot=robot, detail=f"agent process {how}")
        bus.publish(keys.orchestrator_event(self.spec.run_id), encode(event))

    def _start_routers(self, creds: Credentials | None) -> None:
        """With sites, start each further site's router (they mesh with the world's as it comes up)."""
        if self.transport.sites <= 1:
            return
        from pvfh_swarm.protocol.transports.zenoh_bus import free_tcp_port

        self.sites = make_sites(self.endpoint, self.transport.sites, free_tcp_port)
        for site in range(1, self.sites.count):
            argv = self.sites.router_argv(site, self.spec.run_id, self.transport.lease_ms, creds)
            self.children.start(f"router-{site_name(site)}", argv)

    def connect(self, robot: int) -> str:
        """Robot `robot`'s `--connect`: the world's router, or with sites its site's first, then the others."""
        return self.endpoint if self.sites is None else self.sites.connect(robot, self.spec.robots)

    def nodes(self) -> list[str]:
        """The world's and the agents' processes: those that end by themselves (the routers are stopped last)."""
        return [name for name in self.children.procs if not name.startswith("router-")]

    def timings(self, started_at: float) -> dict[str, float]:
        """The run's join, stepping and wall seconds."""
        if self.observer is None:
            return {"join_s": 0.0, "stepping_s": 0.0, "wall_s": time.perf_counter() - started_at}
        return self.observer.timings(started_at)

    def close(self) -> None:
        """Disconnect (the recorder's token leaves: the world stops lingering) and reap every child."""
        if self.launcher is not None:
            self.launcher.close()
        if self.bus is not None:
            self.bus.close()
        if not self.stop:  # the agents follow the world by themselves; a signal means now
            self.children.wait_all(self.nodes(), EXIT_GRACE_S)
        self.children.close(grace_s=0.0 if self.stop else EXIT_GRACE_S)


def start_agents(
    launcher: ProcessLauncher, bus: ZenohBus, run: str, robots: range, gave_up: Callable[[], bool]
) -> None:
    """Start the agents a window at a time: at most `START_WINDOW` started but not yet joined.

    Started all at once, hundreds of interpreters contend for the cores and each takes far
    longer to come up (and to open its session) than it needs; within a window, the join
    time of a swarm is bounded by how fast this machine starts interpreters.
    """
    cond = threading.Condition()
    joined: set[int] = set()

    def on_join(key: str) -> None:
        robot = keys.robot_of(key)
        with cond:
            if robot is not None:
                joined.add(robot)
            cond.notify_all()

    handle = bus.watch_tokens(keys.alive_robots(run), on_join, lambda _k: None)
    try:
        for count, robot in enumerate(robots):
            deadline = time.monotonic() + START_TIMEOUT_S
            with cond:
                while (
                    count - len(joined) - launcher.exited() >= START_WINDOW
                    and time.monotonic() < deadline
                    and not gave_up()
                ):
                    cond.wait(0.05)
            if gave_up():
                return
            launcher.start_agent(robot)
    finally:
        handle.close()


def _connect(endpoint: str, security: dict[str, str], gave_up: Callable[[], bool], run: str) -> ZenohBus | None:
    """A Zenoh client of the world's router, retried while the world lives; None if it never answered.

    Its publisher of the orchestrator's events is declared at once, long before an agent may end: one
    declared at its first put can miss the world's subscription (`ZenohBus.declare_publisher`)."""
    import zenoh

    from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, zenoh_config

    conf = zenoh_config("client", connect=[endpoint], connect_timeout_ms=CONNECT_ATTEMPT_MS, extra_json5=security)
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline and not gave_up():
        try:
            bus = ZenohBus(conf)
        except zenoh.ZError:  # nothing listens there yet
            continue
        bus.declare_publisher(keys.orchestrator_event(run))
        return bus
    return None


def _wait(event: threading.Event, timeout_s: float, gave_up: Callable[[], bool]) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not event.wait(0.05):
        if gave_up():
            return


def _last_error(children: Children) -> str:
    lines = [ln for ln in children.errors.get("world", ()) if ln.strip()]
    return f": {lines[-1].removeprefix('[world] ')}" if lines else ""


def _not_started(spec: RunConfig, scenario: Scenario, children: Children, stop: list[str]) -> RunResult:
    if stop:
        return failed_result(spec, scenario, f"interrupted by {stop[0]} before the world came up")
    world = children.procs["world"]
    children.wait_all(["world"], 2.0)
    code = world.poll()
    if code is None:
        return failed_result(spec, scenario, f"the world did not come up within {START_TIMEOUT_S} s")
    return failed_result(spec, scenario, f"the world exited at start (code {code}){_last_error(children)}")


def _wait_final(observer: RunObserver, result: RunResult, log_file: IO[str], stopped: Callable[[], bool]) -> None:
    """Wait for the world's own result and finishing event on the bus, which come after every message the
    recorder must have but the answers to the final feedback, and then for those (the event counts them);
    say so in the run's log if they do not come within `FINAL_WAIT_S` each. A signal (`stopped`) ends
    the wait within a quarter of a second."""
    final = _sliced(lambda t: observer.wait_final(result, t), stopped)
    answered = final is not None and _sliced(
        lambda t: observer.wait_answers(final.step + 1, int(final.value), t), stopped
    )
    if not answered and not stopped():
        what = "result and finishing event" if final is None else "answers to its final feedback"
        line = f"orchestrator: the world's {what} did not reach the recorder within {FINAL_WAIT_S:g} s"
        _LOG.warning("%s: the log may lack the run's last messages", line)
        print(f"{line}: the log may lack the run's last messages", file=log_file, flush=True)


def _sliced(wait: Callable[[float], T], stopped: Callable[[], bool], timeout_s: float = FINAL_WAIT_S) -> T:
    """`wait(seconds)` in slices of a quarter of a second, until it gives something true, `stopped()`, or
    `timeout_s` is up; what it gave last."""
    deadline = time.monotonic() + timeout_s
    while True:
        got = wait(min(0.25, max(0.0, deadline - time.monotonic())))
        if got or stopped() or time.monotonic() >= deadline:
            return got


def _check_bus_result(observer: RunObserver, result: RunResult, log_file: IO[str]) -> None:
    """Log every result and finishing event on the bus that is not the world's own."""
    name = "run_finished" if result.failed is None else "run_failed"
    forged = [f"a result ({r.steps_run} steps)" for r in observer.results if r != result]
    forged += [f"a {e.name} (step {e.step})" for e in observer.finals if (e.name, e.step) != (name, result.steps_run)]
    for what in forged:
        line = f"orchestrator: ignored {what} on the bus: not the world's result"
        _LOG.warning("%s", line)
        print(line, file=log_file, flush=True)
