"""The distributed run: a world process, N agent processes, the recorder here.

Order of events: start the world (its embedded Zenoh router listens on a
loopback port), wait for its "waiting for robots" line, connect the recorder
(a Zenoh client subscribed to every key of the run, declaring its own
liveliness token, which the world waits for), start the agents (fresh
interpreters via subprocess, never a fork of a process holding a session),
follow the ticks for progress, and wait for the world's `run_finished` (or
`run_failed`) event. Then the agents exit by themselves, the recorder
finishes the MCAP file, and the world exits. Every child is killed in a
`finally`, whatever happened.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np

from pvfh_swarm.orchestrator.foxglove import FoxgloveMirror, MessageObserver, fan_out
from pvfh_swarm.orchestrator.inproc import result_metadata
from pvfh_swarm.orchestrator.recorder import (
    RESULT_METADATA_NAME,
    SCENARIO_ATTACHMENT,
    SCENARIO_MEDIA_TYPE,
    McapRecorder,
)
from pvfh_swarm.orchestrator.runspec import RunSpec
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import DecodeError, decode, encode
from pvfh_swarm.protocol.messages import Event, Tick
from pvfh_swarm.protocol.security import (
    RECORDER_USER,
    Credentials,
    client_security_config,
    generate_credentials,
    robot_user,
)
from pvfh_swarm.world.engine import StepOutcome
from pvfh_swarm.world.result import RunResult, result_from_json

WORLD_READY_LINE = "waiting for robots"
"""The world's stderr line that says its router is up and its keys are declared."""

START_TIMEOUT_S = 60.0
"""Bound on the world coming up and on all agents joining."""

EXIT_GRACE_S = 10.0
"""How long children get to exit by themselves before SIGTERM, then SIGKILL."""


WORLD = -1
"""KillPlan target meaning the world process."""

CHAOS_SPAWN_KEY = 2**31 - 1
"""spawn_key of the chaos stream: apart from every robot's (robot ids are < 2**31 - 1)."""


@dataclass
class KillPlan:
    """Fault injection: SIGKILL robot `robot` (or the world, `WORLD`) once the world reaches `step`."""

    robot: int
    step: int
    done: bool = False

    @classmethod
    def parse(cls, text: str) -> KillPlan:
        """`ROBOT@STEP` or `world@STEP`."""
        who, sep, when = text.partition("@")
        if not sep or not when.strip().isdigit():
            raise ValueError(f"--kill {text!r}: expected ROBOT@STEP or world@STEP, e.g. 3@20")
        who = who.strip()
        if who == "world":
            return cls(WORLD, int(when))
        if not who.isdigit():
            raise ValueError(f"--kill {text!r}: robot must be a non-negative integer or 'world'")
        return cls(int(who), int(when))


@dataclass(frozen=True)
class Faults:
    """What the orchestrator does to its own children during a run."""

    kills: tuple[KillPlan, ...] = ()
    chaos_rate: float = 0.0
    """Each step, each live started agent is killed with this probability."""
    respawn: bool = False
    """Start a replacement process for every killed robot."""


@dataclass
class _Watch:
    """What the recorder's callback learns (shared with the main thread)."""

    finished: threading.Event = field(default_factory=threading.Event)
    final: Event | None = None
    step: int = 0
    tick: Tick | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)


class Children:
    """Child processes of one run; `close()` leaves none behind."""

    def __init__(self, log_file: IO[str]) -> None:
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self.log_file = log_file
        self.outputs: dict[str, list[str]] = {}
        self._threads: list[threading.Thread] = []

    def start(
        self, name: str, argv: Sequence[str], on_line: Callable[[str], None] | None = None, pipe: bool = True
    ) -> subprocess.Popen[str]:
        """Start `argv` as child `name`; its output lines go to the run's log file.

        With `pipe`, its output passes through this process (prefixed with `name`,
        and `on_line` sees each line); without, the child writes to the log file
        itself (agents: their lines carry their own `[agent N]` prefix), which
        spares two threads per child when there are a hundred of them.
        """
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        out: int | IO[str] = subprocess.PIPE if pipe else self.log_file
        self.log_file.flush()
        proc = subprocess.Popen(
            list(argv),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=out,
            text=True,
            env=env,
            start_new_session=True,
        )
        self.procs[name] = proc
        if not pipe:
            return proc
        for stream, tag in ((proc.stderr, "err"), (proc.stdout, "out")):
            t = threading.Thread(
                target=self._pump, args=(name, tag, stream, on_line), daemon=True, name=f"pump-{name}-{tag}"
            )
            t.start()
            self._threads.append(t)
        return proc

    def _pump(self, name: str, tag: str, stream: IO[str] | None, on_line: Callable[[str], None] | None) -> None:
        if stream is None:
            return
        for line in stream:
            if tag == "out":
                self.outputs.setdefault(name, []).append(line)
            with contextlib.suppress(ValueError):
                self.log_file.write(f"{name}: {line}" if line.endswith("\n") else f"{name}: {line}\n")
            if on_line is not None:
                on_line(line)

    def kill(self, name: str) -> None:
        """SIGKILL child `name` (fault injection)."""
        proc = self.procs.get(name)
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGKILL)

    def wait_all(self, names: Sequence[str], timeout_s: float) -> bool:
        """Wait up to `timeout_s` for the named children to exit; True if all did."""
        deadline = time.monotonic() + timeout_s
        for n in names:
            proc = self.procs[n]
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                return False
        return True

    def close(self, grace_s: float = EXIT_GRACE_S) -> None:
        """SIGTERM every child still running, then SIGKILL after `grace_s`; reap all."""
        for proc in self.procs.values():
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for proc in self.procs.values():
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                proc.wait()
        for t in self._threads:
            t.join(timeout=2.0)
        for proc in self.procs.values():
            for stream in (proc.stdout, proc.stderr):
                if stream is not None:
                    stream.close()


@dataclass(frozen=True)
class Transport:
    """How the processes of a run reach each other."""

    listen: str | None = None
    """The world router's listen endpoint (default: a free loopback port)."""
    lease_ms: int | None = None
    """Zenoh lease for world and agents (short: a cut link is noticed fast)."""
    secure: bool = False
    """User/password authentication and per-robot access control (docs/SECURITY.md)."""
    credentials_dir: Path | None = None
    """Where --secure credentials are generated (default: OUT/<run-id>.credentials)."""


def world_argv(
    spec: RunSpec, step_deadline_s: float, listen: str, transport: Transport, creds: Credentials | None
) -> list[str]:
    """The world process's command line for `spec`."""
    argv = [
        sys.executable,
        "-m",
        "pvfh_swarm.world.cli",
        "--run-id",
        spec.run_id,
        "--scenario",
        spec.scenario.source,
        "--robots",
        str(spec.robots),
        "--seed",
        str(spec.seed),
        "--max-steps",
        str(spec.max_steps),
        "--policy",
        spec.policy,
        "--listen",
        listen,
        "--step-deadline",
        repr(step_deadline_s),
        "--wait-recorder",
    ]
    for item in spec.overrides:
        argv += ["--set", item]
    if transport.lease_ms is not None:
        argv += ["--lease-ms", str(transport.lease_ms)]
    if creds is not None:
        argv += ["--secure", "--credentials-dir", str(creds.directory)]
    return argv


def agent_argv(spec: RunSpec, robot: int, endpoint: str, transport: Transport, creds: Credentials | None) -> list[str]:
    """An agent process's command line."""
    argv = [
        sys.executable,
        "-m",
        "pvfh_swarm.agent.cli",
        "--id",
        str(robot),
        "--policy",
        spec.policy,
        "--connect",
        endpoint,
        "--run-id",
        spec.run_id,
    ]
    if transport.lease_ms is not None:
        argv += ["--lease-ms", str(transport.lease_ms)]
    if creds is not None:
        user = robot_user(robot)
        argv += ["--user", user, "--password-file", str(creds.password_file(user))]
    return argv


def connect_endpoint(listen: str) -> str:
    """The endpoint local clients use to reach a world listening on `listen`."""
    return listen.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]")


def run_distributed(
    spec: RunSpec,
    path: Path,
    step_deadline_s: float = 2.0,
    listen: str | None = None,
    on_step: Callable[[StepOutcome], None] | None = None,
    faults: Faults = Faults(),
    external_agents: int = 0,
    transport: Transport = Transport(),
    view: MessageObserver | None = None,
) -> RunResult:
    """Run `spec` with one process per robot over Zenoh, recording to `path`.

    Args:
        spec: The run.
        path: The MCAP log to write.
        step_deadline_s: The world's step deadline.
        listen: The world router's listen endpoint (default: a free loopback port).
        on_step: Progress callback (gets a StepOutcome with only the tick filled).
        faults: Fault injection: kills at given steps, chaos, respawn.
        external_agents: Robots (the highest ids) whose agents this does not start.
        transport: Endpoints, lease and security of the run's sessions.
        view: Also shown every decoded message, like the Foxglove mirror (the live view).

    Returns:
        The world's result; `failed` says why if the run did not finish.
    """
    from pvfh_swarm.protocol.zenoh_bus import ZenohBus, free_tcp_port, zenoh_config

    listen = listen or transport.listen or f"tcp/127.0.0.1:{free_tcp_port()}"
    endpoint = connect_endpoint(listen)
    run = spec.run_id
    attachments = [(SCENARIO_ATTACHMENT, SCENARIO_MEDIA_TYPE, spec.scenario.text.encode("utf-8"))]
    log_path = path.with_suffix(".log")
    watch = _Watch()
    world_ready = threading.Event()
    if not 0 <= external_agents <= spec.robots:
        raise ValueError(f"external agents {external_agents} must be in [0, {spec.robots}]")
    started_agents = list(range(spec.robots - external_agents))

    def on_world_line(line: str) -> None:
        if WORLD_READY_LINE in line:
            world_ready.set()

    with (
        open(log_path, "w", encoding="utf-8", buffering=1) as log_file,
        McapRecorder(path, spec.metadata(), attachments) as rec,
    ):
        children = Children(log_file)
        bus: ZenohBus | None = None
        stop_reason: list[str] = []
        old_handlers = _install_signal_handlers(stop_reason, watch)
        try:
            creds = None
            recorder_security: dict[str, str] = {}
            if transport.secure:
                where = transport.credentials_dir or path.with_name(f"{spec.run_id}.credentials")
                creds = generate_credentials(where, range(spec.robots))
                recorder_security = client_security_config(RECORDER_USER, creds.password_file(RECORDER_USER))
            world = children.start("world", world_argv(spec, step_deadline_s, listen, transport, creds), on_world_line)
            if not _wait(world_ready, START_TIMEOUT_S, lambda: world.poll() is not None or bool(stop_reason)):
                return _failed(spec, f"the world did not come up (exit code {world.poll()}); see {log_path}")
            bus = ZenohBus(zenoh_config("client", connect=[endpoint], extra_json5=recorder_security))
            write = rec.write
            clock = time.time_ns
            injector = _Injector(spec, faults, children, rec, lambda r: agent_argv(spec, r, endpoint, transport, creds))

            mirror = fan_out(FoxgloveMirror(rec, spec.scenario), view)

            def on_sample(key: str, payload: bytes) -> None:
                now = clock()
                write(key, payload, now)
                if key.endswith("/world/step") or key.endswith("/world/event") or key.endswith("/contact"):
                    _observe(payload, now, watch, on_step, injector, mirror)

            bus.subscribe(keys.everything(run), on_sample)
            bus.declare_token(keys.alive_recorder(run))
            for r in started_agents:
                injector.start_agent(r)
            while not watch.finished.is_set():
                if world.poll() is not None or stop_reason:
                    break
                watch.finished.wait(0.1)
            if stop_reason:
                reason = f"interrupted by {stop_reason[0]}"
                world.send_signal(signal.SIGTERM)
                children.wait_all(["world"], EXIT_GRACE_S)
                return _failed(spec, reason, watch)
            if not watch.finished.is_set():
                # The world may have exited just after publishing its final event.
                watch.finished.wait(1.0)
            final = watch.final
            if final is None:
                return _failed(spec, f"the world exited (code {world.poll()}) without a result; see {log_path}", watch)
            result = result_from_json(final.detail)
            children.wait_all([n for n in children.procs if n != "world"], EXIT_GRACE_S)
            rec.add_metadata(RESULT_METADATA_NAME, result_metadata(result))
            return result
        finally:
            if bus is not None:
                bus.close()  # the recorder's token leaves: the world stops lingering
            if not stop_reason:
                children.wait_all(list(children.procs), EXIT_GRACE_S)
            children.close()
            _restore_signal_handlers(old_handlers)


def _wait(event: threading.Event, timeout_s: float, abort: Callable[[], bool]) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if event.wait(0.05):
            return True
        if abort():
            return event.is_set()
    return False


class _Injector:
    """Starts agents and carries out the fault plan; called from the recorder's thread."""

    def __init__(
        self,
        spec: RunSpec,
        faults: Faults,
        children: Children,
        rec: McapRecorder,
        argv: Callable[[int], list[str]],
    ) -> None:
        self.spec = spec
        self.faults = faults
        self.plans = [KillPlan(k.robot, k.step) for k in faults.kills]
        self.children = children
        self.rec = rec
        self.argv = argv
        self.current: dict[int, str] = {}
        self.generation: dict[int, int] = {}
        self.rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(CHAOS_SPAWN_KEY,)))
        self.lock = threading.Lock()

    def start_agent(self, robot: int) -> None:
        """Start (or restart) robot `robot`'s process."""
        gen = self.generation.get(robot, -1) + 1
        self.generation[robot] = gen
        name = f"agent{robot}" if gen == 0 else f"agent{robot}.{gen}"
        self.current[robot] = name
        self.children.start(name, self.argv(robot), pipe=False)

    def _record(self, ev: Event) -> None:
        self.rec.write(keys.orchestrator_event(self.spec.run_id), encode(ev), time.time_ns())

    def kill(self, robot: int, step: int, why: str) -> None:
        """SIGKILL robot `robot` (or the world) and log it; respawn if asked."""
        if robot == WORLD:
            self.children.kill("world")
            self._record(Event(step=step, name="world_killed", detail=why))
            return
        name = self.current.get(robot)
        if name is None:
            return  # not one of ours (an external board)
        self.children.kill(name)
        self._record(Event(step=step, name="robot_killed", robot=robot, detail=why))
        del self.current[robot]
        if self.faults.respawn:
            self.start_agent(robot)

    def on_tick(self, tick: Tick) -> None:
        """Apply the plan for the world having reached `tick.step`."""
        with self.lock:
            for plan in self.plans:
                if not plan.done and tick.step >= plan.step:
                    plan.done = True
                    self.kill(plan.robot, tick.step, f"--kill at step {plan.step}")
            if self.faults.chaos_rate > 0.0:
                for robot in sorted(self.current):
                    if robot in tick.live and self.rng.random() < self.faults.chaos_rate:
                        self.kill(robot, tick.step, f"--chaos {self.faults.chaos_rate}")


def _observe(
    payload: bytes,
    log_time_ns: int,
    watch: _Watch,
    on_step: Callable[[StepOutcome], None] | None,
    injector: _Injector,
    mirror: MessageObserver,
) -> None:
    try:
        msg = decode(payload)
    except DecodeError:
        return
    mirror.on_message(msg, log_time_ns)
    if isinstance(msg, Tick):
        with watch.lock:
            watch.step, watch.tick = msg.step, msg
        injector.on_tick(msg)
        if on_step is not None:
            on_step(StepOutcome((), msg, ()))
    elif isinstance(msg, Event) and msg.name in ("run_finished", "run_failed"):
        try:
            result_from_json(msg.detail)
        except (ValueError, TypeError, KeyError):
            return  # not the world's result (a stray or spoofed event): ignore it
        watch.final = msg
        watch.finished.set()


def _failed(spec: RunSpec, reason: str, watch: _Watch | None = None) -> RunResult:
    step = watch.step if watch is not None else 0
    coverage = watch.tick.coverage if watch is not None and watch.tick is not None else 0.0
    return RunResult(
        run_id=spec.run_id,
        scenario=spec.scenario.name,
        policy=spec.policy,
        seed=spec.seed,
        measure=spec.scenario.measure,
        success=False,
        steps=None,
        robot_steps={},
        final_coverage=coverage,
        steps_run=step,
        robots=spec.robots,
        failed=reason,
    )


_Handlers = dict[int, object]


def _install_signal_handlers(stop_reason: list[str], watch: _Watch) -> _Handlers:
    if threading.current_thread() is not threading.main_thread():
        return {}

    def handler(signum: int, frame: object) -> None:
        del frame
        stop_reason.append(signal.Signals(signum).name)
        watch.finished.set()

    old: _Handlers = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        old[sig] = signal.signal(sig, handler)
    return old


def _restore_signal_handlers(old: _Handlers) -> None:
    for sig, h in old.items():
        signal.signal(sig, h)  # type: ignore[arg-type]
