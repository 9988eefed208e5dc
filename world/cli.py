"""`pvfh-world`: the world authority process (embedded Zenoh router by default).

Thin: read the run record (`--run-config FILE`, or `-` for standard input, as
the orchestrator gives it) or make it from the run flags (`pvfh_swarm.runflags`,
shared with `pvfh-orchestrate`), open the bus, run `WorldNode`, print the
result as one JSON line on stdout (the orchestrator that started this process
takes the result from there, never from the bus). Exit 0 when the run
finished, 1 when it failed (robots never joined, every robot lost, the
recorder left, stopped by a signal), 2 on bad input, 3 when it halted at its
planned death (`--kill world@STEP`) and nobody killed it within `HALT_GRACE_S`.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from pvfh_swarm import commands, logs, runflags
from pvfh_swarm.argv import check_endpoints
from pvfh_swarm.config.record import RunConfig, read_config, scenario_of
from pvfh_swarm.protocol import keys
from pvfh_swarm.world.node import DEFAULT_JOIN_TIMEOUT_S, WorldNode
from pvfh_swarm.world.result import result_json

if TYPE_CHECKING:
    from pvfh_swarm.protocol.transports.zenoh_bus import Mode, ZenohBus

app = typer.Typer(add_completion=False, help=__doc__)

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
_LOG = logging.getLogger("pvfh_swarm.world")
LINGER_S = 5.0
"""After the run, how long the world waits for agents and observers to leave before closing."""
HALT_GRACE_S = 10.0
"""A world halted by its own fault plan (`--kill world@STEP`) exits by itself after this, if nobody killed it."""
EXIT_HALTED = 3
"""Exit code of a world that halted at its planned death and was not killed."""


# The command's own options; those that define a run are `pvfh_swarm.runflags`'s, shared with pvfh-orchestrate.
_RunConfig = Annotated[
    str | None,
    typer.Option(help="The run record as JSON (a file, or - for standard input); replaces every run flag."),
]
_RunId = Annotated[str, typer.Option(help="Run id (part of every key).", envvar="PVFH_RUN_ID")]
_Listen = Annotated[list[str] | None, typer.Option(help=f"Endpoint to listen on (default {DEFAULT_LISTEN}).")]
_Connect = Annotated[list[str] | None, typer.Option(help="Router endpoint to connect to instead.")]
_Config = Annotated[str | None, typer.Option(help="Zenoh JSON5 config file (overrides defaults).")]
_JoinTimeout = Annotated[float, typer.Option(help="Seconds to wait for every robot to join (0.1 .. 1e6).")]

MAX_JOIN_TIMEOUT_S = 1e6
"""The longest join wait the world takes (some 12 days): a timer must be armable (`threading.TIMEOUT_MAX`)."""
_WaitRecorder = Annotated[
    bool,
    typer.Option(
        help="Also wait for the recorder's liveliness token, and hand it the robots' pose and contact"
        " payloads as one record a step (on world/record)."
    ),
]


@app.command()
def world(
    run_config: _RunConfig = None,
    run_id: _RunId = "run",
    scenario: runflags.Scenario = "sim2",
    param: runflags.Param = None,
    robots: runflags.Robots = None,
    seed: runflags.Seed = 1,
    max_steps: runflags.MaxSteps = None,
    policy: runflags.Policy = None,
    policy_map: runflags.PolicyMap = None,
    step_deadline: runflags.StepDeadline = 2.0,
    step_period: runflags.StepPeriod = None,
    kill: runflags.Kill = None,
    chaos: runflags.Chaos = 0.0,
    respawn: runflags.Respawn = False,
    listen: _Listen = None,
    connect: _Connect = None,
    config: _Config = None,
    join_timeout: _JoinTimeout = DEFAULT_JOIN_TIMEOUT_S,
    wait_recorder: _WaitRecorder = False,
    lease_ms: runflags.LeaseMs = None,
    secure: runflags.Secure = False,
    credentials_dir: runflags.CredentialsDir = None,
    log_level: commands.LogLevelOption = "info",
    version: commands.VersionOption = False,
) -> None:
    """Run the world authority for one run."""
    try:
        logs.configure("world", commands.check_log_level(log_level))
        runflags.check_lease_ms(lease_ms)
        if not 0.1 <= join_timeout <= MAX_JOIN_TIMEOUT_S:  # nan too; a timer of inf or 1e10 s cannot be armed
            raise ValueError(f"--join-timeout {join_timeout}: expected seconds in [0.1, {MAX_JOIN_TIMEOUT_S:g}]")
        check_endpoints("--listen", listen or [], listen=True)
        check_endpoints("--connect", connect or [], listen=False)
        if run_config is not None:
            record = read_config(run_config)
            if run_id not in ("run", record.run_id):  # the id is on the command line too, for ps and the tests
                raise ValueError(f"--run-id {run_id}: the run record is of run {record.run_id!r}")
        else:
            record = runflags.run_config(
                scenario=scenario, robots=robots, policy=policy, seed=seed, max_steps=max_steps, param=param,
                kill=kill, chaos=chaos, respawn=respawn, step_deadline=step_deadline, step_period=step_period,
                run_id=run_id, policy_map=policy_map,
            )  # fmt: skip
        scen = scenario_of(record)
    except ValueError as exc:  # ConfigError, InvalidKey
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(2) from None
    bus = _open_bus(record, listen, connect, config, lease_ms, secure, credentials_dir)
    wait_for = [keys.alive_recorder(record.run_id)] if wait_recorder else []
    # a robot whose token goes has one lease to come back (through another router) before it is lost
    node = WorldNode(bus, record, join_timeout, wait_for, scenario=scen, grace_s=bus.lease_s, record=wait_recorder)
    about = f"{record.scenario}, {record.robots} robots, policy {record.policy}, seed {record.seed}"
    raise typer.Exit(_serve(node, bus, about))


def _serve(node: WorldNode, bus: ZenohBus, about: str) -> int:
    """Run the world until its run ends; print the result as one JSON line; its exit code (0 finished, 1 failed)."""
    _stop_on_signals(node)
    try:
        node.open()
        _LOG.info("run %s: %s; waiting for robots", node.run, about)
        while not node.done.wait(0.5):  # a timed wait, so that signals are handled promptly
            if node.halted.is_set():
                return _halted(node)
        result = node.result
        assert result is not None
        print(result_json(result), flush=True)
        linger(node)
    finally:
        node.close()
        bus.close()
    return 0 if result.failed is None else 1


def _halted(node: WorldNode) -> int:
    """Wait, halted at the planned step, to be killed as the plan says; exit by itself if nobody does."""
    node.done.wait(HALT_GRACE_S)
    _LOG.warning(
        "halted at step %d by --kill world@STEP and not killed within %s s: exiting", node.engine.step, HALT_GRACE_S
    )
    return EXIT_HALTED


def _open_bus(
    info: RunConfig,
    listen: list[str] | None,
    connect: list[str] | None,
    config: str | None,
    lease_ms: int | None,
    secure: bool,
    credentials_dir: Path | None,
) -> ZenohBus:
    """The world's Zenoh session (a router unless it connects to one), or exit 2 naming what was wrong."""
    from pvfh_swarm.protocol.transports.security import CredentialError, load_credentials, router_security_config
    from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, prepare_router_runtime, zenoh_config

    mode: Mode = "peer" if connect else "router"
    if mode == "router":
        prepare_router_runtime()
    try:
        extra = {}
        if secure:
            if credentials_dir is None:
                raise CredentialError("--secure needs --credentials-dir (the orchestrator generates one)")
            creds = load_credentials(credentials_dir)
            extra = router_security_config(info.run_id, range(info.robots), creds.dictionary_file)
        elif credentials_dir is not None:
            raise CredentialError("--credentials-dir is only used with --secure")
        conf = zenoh_config(
            mode,
            listen=list(listen or ([] if connect else [DEFAULT_LISTEN])),
            connect=list(connect or []),
            lease_ms=lease_ms,
            config_file=config,
            extra_json5=extra,
        )
    except (OSError, ValueError) as exc:  # bad credentials or config file (CredentialError is a ValueError)
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(2) from None
    try:
        return ZenohBus(conf)
    except Exception as exc:  # zenoh raises its own error type for bad endpoints/ports in use
        print(
            f"error: cannot open the Zenoh session ({mode}, listen={listen}, connect={connect}): {exc}", file=sys.stderr
        )
        raise typer.Exit(2) from None


def _stop_on_signals(node: WorldNode) -> None:
    """SIGTERM and SIGINT stop the run (the world still logs and prints its failed result)."""

    def on_signal(signum: int, frame: object) -> None:
        del frame
        _LOG.info("signal %s: stopping", signal.Signals(signum).name)
        node.stop(f"stopped by {signal.Signals(signum).name}")

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)


def linger(node: WorldNode) -> None:
    """Give agents and the recorder a bounded moment to take the final event and leave."""
    done = threading.Event()
    deadline = time.monotonic() + LINGER_S
    while time.monotonic() < deadline and not done.is_set():
        if not node.present():
            return
        done.wait(0.02)


def main() -> None:
    """Console-script entry point."""
    commands.run(app, "pvfh-world")


if __name__ == "__main__":
    main()
