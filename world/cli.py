"""`pvfh-world`: the world authority process (embedded Zenoh router by default).

Thin: parse flags, load the scenario, open the bus, run `WorldNode`, print the
result as one JSON line on stdout (the orchestrator that started this process
takes the result from there, never from the bus). Exit 0 when the run
finished, 1 when it failed (robots never joined, every robot lost, the
recorder left, stopped by a signal), 2 on bad input.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from typing import TYPE_CHECKING, Annotated

import typer

from pvfh_swarm import commands, logs
from pvfh_swarm.config.faults import FaultPlan, KillPlan
from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.policies import check_policy_name
from pvfh_swarm.config.run import load_run_scenario, run_info
from pvfh_swarm.protocol import keys
from pvfh_swarm.world.node import DEFAULT_JOIN_TIMEOUT_S, WorldNode
from pvfh_swarm.world.result import result_json

if TYPE_CHECKING:
    from pvfh_swarm.protocol.messages import RunInfo
    from pvfh_swarm.protocol.zenoh_bus import Mode, ZenohBus

app = typer.Typer(add_completion=False, help=__doc__)

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
_LOG = logging.getLogger("pvfh_swarm.world")
LINGER_S = 5.0
"""After the run, how long the world waits for agents and observers to leave before closing."""


# The command's options, one alias each, so that its signature reads as a list of names.
_RunId = Annotated[str, typer.Option(help="Run id (part of every key).", envvar="PVFH_RUN_ID")]
_Scenario = Annotated[str, typer.Option(help="Shipped scenario name or TOML path.")]
_Param = Annotated[list[str] | None, typer.Option("--set", help="Scenario override section.key=value.")]
_Robots = Annotated[int | None, typer.Option(help="Number of robots (ids 0..N-1).", min=1)]
_Seed = Annotated[int, typer.Option(help="Run seed.", min=0)]
_MaxSteps = Annotated[int | None, typer.Option(help="Step cap (default: the scenario's).", min=1)]
_Policy = Annotated[str, typer.Option(help="Policy agents use unless told their own.")]
_Listen = Annotated[list[str] | None, typer.Option(help=f"Endpoint to listen on (default {DEFAULT_LISTEN}).")]
_Connect = Annotated[list[str] | None, typer.Option(help="Router endpoint to connect to instead.")]
_Config = Annotated[str | None, typer.Option(help="Zenoh JSON5 config file (overrides defaults).")]
_StepDeadline = Annotated[float, typer.Option(help="Seconds to wait for every command each step.", min=0.01)]
_StepPeriod = Annotated[
    float, typer.Option(help="Least seconds between two steps (0: as fast as the robots answer).", min=0.0)
]
_JoinTimeout = Annotated[float, typer.Option(help="Seconds to wait for every robot to join.", min=0.1)]
_WaitRecorder = Annotated[bool, typer.Option(help="Also wait for the recorder's liveliness token.")]
_LeaseMs = Annotated[int | None, typer.Option(help="Zenoh transport lease (ms); short detects cut links fast.")]
_Secure = Annotated[bool, typer.Option(help="User/password authentication and per-robot access control on the router.")]
_CredentialsDir = Annotated[
    str | None, typer.Option(help="With --secure: folder of credentials (router.dict, <user>.password).")
]
_Kill = Annotated[list[str] | None, typer.Option(help="Planned loss ROBOT@STEP (the orchestrator kills the process).")]
_Chaos = Annotated[float, typer.Option(help="Each step, lose each live robot with this probability (seeded).")]
_Respawn = Annotated[bool, typer.Option(help="Wait at the next step for a replacement of each planned loss.")]


@app.command()
def world(
    run_id: _RunId = "run",
    scenario: _Scenario = "sim2",
    param: _Param = None,
    robots: _Robots = None,
    seed: _Seed = 1,
    max_steps: _MaxSteps = None,
    policy: _Policy = "pvfh",
    listen: _Listen = None,
    connect: _Connect = None,
    config: _Config = None,
    step_deadline: _StepDeadline = 2.0,
    step_period: _StepPeriod = 0.0,
    join_timeout: _JoinTimeout = DEFAULT_JOIN_TIMEOUT_S,
    wait_recorder: _WaitRecorder = False,
    lease_ms: _LeaseMs = None,
    secure: _Secure = False,
    credentials_dir: _CredentialsDir = None,
    kill: _Kill = None,
    chaos: _Chaos = 0.0,
    respawn: _Respawn = False,
    log_level: commands.LogLevelOption = "info",
    version: commands.VersionOption = False,
) -> None:
    """Run the world authority for one run."""
    try:
        logs.configure("world", commands.check_log_level(log_level))
        keys.check_run_id(run_id)
        check_policy_name(policy)
        faults = FaultPlan(tuple(KillPlan.parse(k) for k in kill or ()), chaos, respawn)
        overrides = tuple(param or ())
        scen = load_run_scenario(scenario, overrides, robots, max_steps)
        faults.check_robots(scen.robots)
        info = run_info(run_id, scen, policy, seed, overrides)
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(2) from None
    bus = _open_bus(info, listen, connect, config, lease_ms, secure, credentials_dir)
    node = WorldNode(
        bus,
        info,
        scen,
        step_deadline_s=step_deadline,
        join_timeout_s=join_timeout,
        wait_for=[keys.alive_recorder(run_id)] if wait_recorder else [],
        faults=faults,
        step_period_s=step_period,
    )
    about = f"{scen.name}, {scen.robots} robots, policy {policy}, seed {seed}"
    raise typer.Exit(_serve(node, bus, about))


def _serve(node: WorldNode, bus: ZenohBus, about: str) -> int:
    """Run the world until its run ends; print the result as one JSON line; its exit code (0 finished, 1 failed)."""
    _stop_on_signals(node)
    try:
        node.open()
        _LOG.info("run %s: %s; waiting for robots", node.info.run_id, about)
        while not node.done.wait(0.5):  # a timed wait, so that signals are handled promptly
            pass
        result = node.result
        assert result is not None
        print(result_json(result), flush=True)
        linger(node)
    finally:
        node.close()
        bus.close()
    return 0 if result.failed is None else 1


def _open_bus(
    info: RunInfo,
    listen: list[str] | None,
    connect: list[str] | None,
    config: str | None,
    lease_ms: int | None,
    secure: bool,
    credentials_dir: str | None,
) -> ZenohBus:
    """The world's Zenoh session (a router unless it connects to one), or exit 2 naming what was wrong."""
    from pvfh_swarm.protocol.security import CredentialError, load_credentials, router_security_config
    from pvfh_swarm.protocol.zenoh_bus import ZenohBus, prepare_router_runtime, zenoh_config

    mode: Mode = "peer" if connect else "router"
    if mode == "router":
        prepare_router_runtime()
    try:
        extra = {}
        if secure:
            if credentials_dir is None:
                raise CredentialError("--secure needs --credentials-dir (the orchestrator generates one)")
            creds = load_credentials(credentials_dir)
            extra = router_security_config(info.run_id, info.robots, creds.dictionary_file)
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
