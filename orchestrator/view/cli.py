"""`pvfh-view`: watch a run in Foxglove, live from the bus or replayed from its log.

    pvfh-view LOG.mcap [--port P]                       replay, with Foxglove's playback controls
    pvfh-view --connect ENDPOINT --run-id RUN [--port P] join a run already going

Live: one more Zenoh client on the run's bus, listening like the recorder
(for a --secure run, with the viewer's credentials, which may listen and
send nothing: --user viewer --password-file <credentials>/viewer.password).
It asks the world
for the run's RunInfo (the scenario), then serves what it hears until the run
finishes or the world leaves. A viewer that joins late shows the coverage of
what it saw (the tick's ratio is the world's). Replay: until interrupted.

Exit codes: 0 done (or interrupted), 1 the run could not be reached, 2 bad
input (flags, file, credentials) or the `view` extra missing.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from pvfh_swarm import commands, logs
from pvfh_swarm.argv import check_endpoints
from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.record import decode_msgpack, scenario_of
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.orchestrator.view.channels import layout_path
from pvfh_swarm.orchestrator.view.live import DEFAULT_HOST, DEFAULT_PORT, ViewUnavailable, load_sdk
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.bus import Bus, query_wait
from pvfh_swarm.protocol.codec import DecodeError, decode
from pvfh_swarm.protocol.messages import RunInfo

if TYPE_CHECKING:
    from zenoh import Config as ZenohConfig

    from pvfh_swarm.orchestrator.view.live import LiveView

MAX_TIMEOUT_S = 1e6
"""The longest --timeout taken (some 12 days)."""

app = typer.Typer(add_completion=False, help=__doc__)

VIEWED_SUFFIXES = ("/contact", "/world/step", "/event")
"""Keys the live view needs: feedback (poses, contacts), ticks, events."""
DEFAULT_TIMEOUT_S = 30.0


def _fail(code: int, text: str) -> typer.Exit:
    print(f"error: {text}", file=sys.stderr)
    return typer.Exit(code)


def _announce(what: str, url: str, ws_url: str) -> None:
    print(f"Foxglove {what}: {url}", file=sys.stderr)
    print(f"  (WebSocket {ws_url}; layout {layout_path()})", file=sys.stderr, flush=True)


def _stop_on_signals(stop: threading.Event) -> None:
    def handler(signum: int, frame: object) -> None:
        del signum, frame
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


@app.command()
def view(
    log: Annotated[Path | None, typer.Argument(help="A finished run's MCAP log to replay.")] = None,
    connect: Annotated[str | None, typer.Option(help="Router endpoint of a run going on, e.g. tcp/10.0.0.5:7447.")] = (
        None
    ),
    run_id: Annotated[str | None, typer.Option(help="With --connect: the run id.")] = None,
    port: Annotated[int, typer.Option(help="Foxglove WebSocket port (0: any free one).", min=0, max=65535)] = (
        DEFAULT_PORT
    ),
    host: Annotated[str, typer.Option(help="Address the Foxglove server listens on.")] = DEFAULT_HOST,
    config: Annotated[str | None, typer.Option(help="With --connect: Zenoh JSON5 config file.")] = None,
    user: Annotated[str | None, typer.Option(help="With --connect to a --secure run: user, e.g. recorder.")] = None,
    password_file: Annotated[str | None, typer.Option(help="The user's password file (mode 0600).")] = None,
    timeout: Annotated[float, typer.Option(help="Seconds to keep trying to reach the world (0.1 .. 1e6).")] = (
        DEFAULT_TIMEOUT_S
    ),
    log_level: commands.LogLevelOption = "warning",
    version: commands.VersionOption = False,
) -> None:
    """Serve a run to Foxglove: replay LOG (play, pause, seek by step), or --connect to a run going on.

    Prints the URL to open in Foxglove and the path of the shipped layout (docs/FOXGLOVE.md).
    Exit 0 when done or interrupted, 1 when the run cannot be reached, 2 on bad input.
    """
    try:
        logs.configure("view", commands.check_log_level(log_level))
    except ValueError as exc:
        raise _fail(2, str(exc)) from None
    if (log is None) == (connect is None):
        raise _fail(2, "give either a LOG.mcap to replay or --connect ENDPOINT --run-id RUN")
    if log is not None and (run_id or config or user or password_file):
        raise _fail(2, "--run-id, --config, --user and --password-file go with --connect")
    if not 0.1 <= timeout <= MAX_TIMEOUT_S:  # nan too; a Zenoh connect timeout is milliseconds in 64 bits
        raise _fail(2, f"--timeout {timeout}: expected seconds in [0.1, {MAX_TIMEOUT_S:g}]")
    try:
        check_endpoints("--connect", [connect] if connect is not None else [], listen=False)
    except ValueError as exc:
        raise _fail(2, str(exc)) from None
    try:
        load_sdk()
    except ViewUnavailable as exc:
        raise _fail(2, str(exc)) from None
    if log is not None:
        _replay(log, port, host)
    else:
        assert connect is not None
        if run_id is None:
            raise _fail(2, "--connect needs --run-id")
        _live(connect, run_id, port, host, config, user, password_file, timeout)


def _replay(path: Path, port: int, host: str) -> None:
    from pvfh_swarm.orchestrator.view.replay import ReplayError, ReplayLog, ReplayServer

    try:
        if path.exists() and not path.is_file():  # a named pipe: opening it would wait for a writer
            raise ReplayError(f"{path}: not a file (a run's MCAP log is one)")
        log = ReplayLog.load(path)
    except ReplayError as exc:
        raise _fail(2, str(exc)) from None  # it names the file
    except OSError as exc:  # as pvfh-analyze says it: the path, then the reason in words
        raise _fail(2, f"{path}: {(exc.strerror or str(exc)).lower()}") from None
    try:
        server = ReplayServer(log, port, host)
    except ViewUnavailable as exc:
        raise _fail(2, f"--port {port}: {exc}") from None
    note = " (truncated log, salvaged)" if log.truncated else ""
    print(f"replaying run {log.run_id}: {len(log.steps)} steps{note}", file=sys.stderr)
    _announce("replay", server.url, server.ws_url)
    stop = threading.Event()
    _stop_on_signals(stop)
    try:
        stop.wait()
    finally:
        server.close()


def fetch_run_info(bus: Bus, run: str, timeout_s: float, stop: threading.Event) -> RunInfo | None:
    """Ask the world's queryable for RunInfo until it answers, `timeout_s` passes or `stop` is set."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stop.is_set():
        reply = query_wait(bus, keys.run_info(run), min(1.0, max(0.05, deadline - time.monotonic())))
        if reply is None:
            stop.wait(0.05)  # a poll interval between queries
            continue
        try:
            msg = decode(reply)
        except DecodeError:
            continue
        if isinstance(msg, RunInfo) and msg.run_id == run:
            return msg
    return None


def info_scenario(info: RunInfo) -> Scenario:
    """The run's scenario, built from its run record as its agents build it."""
    return scenario_of(decode_msgpack(info.config), foreign_tables=True)


def _live(
    endpoint: str,
    run: str,
    port: int,
    host: str,
    config: str | None,
    user: str | None,
    password_file: str | None,
    timeout_s: float,
) -> None:
    from pvfh_swarm.orchestrator.view.live import LiveView
    from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus

    conf = _client_config(endpoint, run, config, user, password_file, timeout_s)
    stop = threading.Event()
    _stop_on_signals(stop)
    try:
        bus = ZenohBus(conf)
    except Exception as exc:  # zenoh's own error type: no router reachable, bad endpoint
        raise _fail(1, f"cannot connect to {endpoint}: {exc}") from None
    view = None
    try:
        info = fetch_run_info(bus, run, timeout_s, stop)
        if info is None:
            if stop.is_set():
                return
            raise _fail(1, f"no world answered for run {run!r} at {endpoint} within {timeout_s} s")
        try:
            scenario = info_scenario(info)
        except (ConfigError, ValueError) as exc:
            raise _fail(1, f"run {run!r}: unusable RunInfo: {exc}") from None
        try:
            view = LiveView(scenario, port, host)
        except ViewUnavailable as exc:
            raise _fail(2, f"--port {port}: {exc}") from None
        world_gone = threading.Event()
        bus.subscribe(keys.everything(run), _forward_to(view))
        bus.watch_tokens(keys.alive_world(run), lambda key: None, lambda key: world_gone.set())
        print(f"watching run {run} ({scenario.name}, {scenario.robots} robots) at {endpoint}", file=sys.stderr)
        _announce("live view", view.url, view.ws_url)
        while not (stop.is_set() or world_gone.is_set() or view.run_over.is_set()):
            stop.wait(0.1)
        print(
            "run finished" if view.run_over.is_set() else "world left" if world_gone.is_set() else "stopped",
            file=sys.stderr,
        )
    finally:
        bus.close()
        if view is not None:
            view.close()


def _client_config(
    endpoint: str, run: str, config: str | None, user: str | None, password_file: str | None, timeout_s: float
) -> ZenohConfig:
    """The viewer's Zenoh client configuration, or exit 2 naming the bad flag or file."""
    from pvfh_swarm.protocol.transports.security import client_security_config
    from pvfh_swarm.protocol.transports.zenoh_bus import zenoh_config

    try:
        keys.check_run_id(run)
        if password_file is not None and user is None:
            raise ValueError("--password-file needs --user (the viewer's: --user viewer)")
        if user is not None and password_file is None:
            raise ValueError("--user needs --password-file")
        extra = client_security_config(user, password_file) if user and password_file else {}
        return zenoh_config(
            "client",
            connect=[endpoint],
            connect_timeout_ms=round(timeout_s * 1000),  # the world may still be starting
            config_file=config,
            extra_json5=extra,
        )
    except (OSError, ValueError) as exc:  # bad run id, credentials or config file
        raise _fail(2, str(exc)) from None


def _forward_to(view: LiveView) -> Callable[[str, bytes], None]:
    """A bus callback handing the run's viewed messages to the live view's worker."""
    on_payload, clock = view.on_payload, time.time_ns

    def on_sample(key: str, payload: bytes) -> None:
        # Zenoh's thread: hand over and return; the view's worker decodes.
        if key.endswith(VIEWED_SUFFIXES):
            on_payload(payload, clock(), wake=not key.endswith("/contact"))

    return on_sample


def main() -> None:
    """Console-script entry point."""
    commands.run(app, "pvfh-view")


if __name__ == "__main__":
    main()
