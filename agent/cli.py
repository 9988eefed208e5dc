"""`pvfh-agent`: one robot process, a Zenoh client of the world's router.

Exit 0 when the run finished, 1 when the world disappeared or the run failed,
2 when it could not join (bad flags, no world, unusable RunInfo).
"""

from __future__ import annotations

import signal
import sys
from typing import Annotated

import typer

from pvfh_swarm import logs
from pvfh_swarm.agent.node import DEFAULT_JOIN_TIMEOUT_S, AgentNode
from pvfh_swarm.config.policies import check_policy_name
from pvfh_swarm.protocol import keys

app = typer.Typer(add_completion=False, help=__doc__)


@app.command()
def agent(
    id: Annotated[int, typer.Option("--id", help="This robot's id (0..N-1).", min=0)],
    policy: Annotated[str | None, typer.Option(help="Policy (default: the run's).")] = None,
    connect: Annotated[list[str] | None, typer.Option(help="World router endpoint.")] = None,
    run_id: Annotated[str, typer.Option(help="Run id to join.")] = "run",
    config: Annotated[str | None, typer.Option(help="Zenoh JSON5 config file (overrides defaults).")] = None,
    join_timeout: Annotated[float, typer.Option(help="Seconds to keep asking for the world.", min=0.1)] = (
        DEFAULT_JOIN_TIMEOUT_S
    ),
    lease_ms: Annotated[int | None, typer.Option(help="Zenoh transport lease (ms).")] = None,
    user: Annotated[str | None, typer.Option(help="Zenoh user name (a --secure world), e.g. robot3.")] = None,
    password_file: Annotated[str | None, typer.Option(help="File holding the user's password (mode 0600).")] = None,
) -> None:
    """Run one robot."""
    from pvfh_swarm.protocol.security import CredentialError, client_security_config
    from pvfh_swarm.protocol.zenoh_bus import ZenohBus, zenoh_config

    logs.configure(f"agent {id}")
    try:
        keys.check_run_id(run_id)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(2) from None
    try:
        if policy is not None:
            check_policy_name(policy)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(2) from None
    endpoints = list(connect or ["tcp/127.0.0.1:7447"])
    try:
        if (user is None) != (password_file is None):
            raise CredentialError("--user and --password-file go together")
        extra = client_security_config(user, password_file) if user and password_file else {}
        conf = zenoh_config("client", connect=endpoints, lease_ms=lease_ms, config_file=config, extra_json5=extra)
    except (OSError, ValueError) as exc:  # bad credentials or config file (CredentialError is a ValueError)
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(2) from None
    try:
        bus = ZenohBus(conf)
    except Exception as exc:  # zenoh's own error type: no router reachable, bad endpoint
        print(f"error: cannot connect to the world at {endpoints}: {exc}", file=sys.stderr)
        raise typer.Exit(2) from None
    node = AgentNode(bus, run_id, id, policy, join_timeout_s=join_timeout)

    def on_signal(signum: int, frame: object) -> None:
        del frame
        node.stop(f"signal {signal.Signals(signum).name}", 0)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        node.start()
        while not node.stopped.wait(0.5):  # a timed wait, so that signals are handled promptly
            pass
        if node.exit_code == 2:
            print(f"error: {node.reason}", file=sys.stderr)
    finally:
        node.close()
        bus.close()
    raise typer.Exit(node.exit_code)


def main() -> None:
    """Console-script entry point."""
    app(prog_name="pvfh-agent")


if __name__ == "__main__":
    main()
