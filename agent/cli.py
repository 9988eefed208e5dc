"""`pvfh-agent`: one robot process, a Zenoh client of the world's router (or of its site's, in a mesh).

Exit 0 when the run finished, 1 when the world disappeared or the run failed,
2 when it could not join (bad flags, no world, unusable RunInfo).

A robot's own entry point: argparse, not the desktop commands' typer, and
zenoh imported only once the flags are good, so that a board starts in tens
of milliseconds and `--help` or a bad flag costs no transport at all.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
from collections.abc import Callable, Sequence
from typing import Any

from pvfh_swarm.agent import lean_imports  # noqa: F401  # isort: skip  (before msgspec: its docstring)

import msgspec

from pvfh_swarm import logs
from pvfh_swarm.agent.node import DEFAULT_JOIN_TIMEOUT_S, EXIT_NOT_JOINED, AgentNode
from pvfh_swarm.agent.policies import check_policy
from pvfh_swarm.argv import (
    EXIT_USAGE,
    FOREVER_S,
    MAX_LEASE_MS,
    MIN_LEASE_MS,
    UsageParser,
    VersionAction,
    ascii_float,
    check_endpoints,
    lease_ms,
    not_utf8,
)
from pvfh_swarm.protocol import keys

_LOG = logging.getLogger("pvfh_swarm.agent")

EXIT_FINISHED, EXIT_FAILED = 0, 1
"""0: the run finished; 1: the world disappeared or the run failed; 2: bad flags or could not join."""

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
DEFAULT_CONNECT_TIMEOUT_S = 5.0
"""How long an agent keeps trying to open its session (a router busy with a swarm's start, or not up yet)."""


def _number(kind: type[int] | type[float], what: str, low: float) -> Callable[[str], Any]:
    """An argparse type: an int as `keys.ascii_int` reads it, a float as `argv.ascii_float` does (int() and
    float() take '٣', '1_0', ' +1'), finite or +inf, and >= `low`."""

    def parse(text: str) -> float:
        value = keys.ascii_int(text) if kind is int else ascii_float(text)
        if value is None:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
        if math.isnan(value) or value < low:
            raise argparse.ArgumentTypeError(f"{text!r} must be >= {low}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    """The flags of `pvfh-agent`."""
    doc = (__doc__ or "").split("\n\n")
    ap = UsageParser(
        prog="pvfh-agent",
        description=doc[0],
        epilog=doc[1],
        allow_abbrev=False,
    )
    ap.add_argument("--id", type=_number(int, "an integer", 0), required=True, help="This robot's id (0..N-1).")
    ap.add_argument("--policy", help="Policy, a built-in or an installed plugin (default: the run's).")
    ap.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="Router endpoints, tried in order (the local router first), comma-separated or repeated; the session "
        f"fails over to the next when its router goes (default: $PVFH_CONNECT, or {DEFAULT_CONNECT}).",
    )
    ap.add_argument(
        "--run-id",
        default=os.environ.get("PVFH_RUN_ID") or "run",  # set but empty: unset, as click reads it
        help="Run id to join (default: $PVFH_RUN_ID or run).",
    )
    ap.add_argument("--config", metavar="FILE", help="Zenoh JSON5 config file (overrides defaults).")
    ap.add_argument(
        "--join-timeout",
        type=_number(float, "a number", 0.1),
        default=DEFAULT_JOIN_TIMEOUT_S,
        metavar="SECONDS",
        help="Seconds to keep asking for the world, and before the run begins to wait for its token to come back"
        " (default: %(default)s).",
    )
    ap.add_argument(
        "--connect-timeout",
        type=_number(float, "a number", 0.0),
        default=DEFAULT_CONNECT_TIMEOUT_S,
        metavar="SECONDS",
        help="Seconds to keep trying to reach the world's router; inf (or 1e9 and more) retries forever "
        "(default: %(default)s).",
    )
    ap.add_argument(
        "--lease-ms", type=lease_ms, metavar="MS", help=f"Zenoh transport lease (ms, {MIN_LEASE_MS}..{MAX_LEASE_MS})."
    )
    ap.add_argument("--user", help="Zenoh user name (a --secure world), e.g. robot3.")
    ap.add_argument("--password-file", metavar="FILE", help="File holding the user's password (mode 0600).")
    ap.add_argument(
        "--log-level",
        choices=logs.LEVELS,
        default=os.environ.get("PVFH_LOG_LEVEL") or "info",  # set but empty: unset, as click reads it
        help="Least severe log lines to write (default: $PVFH_LOG_LEVEL or info).",
    )
    ap.add_argument("--version", action=VersionAction, help="Print the version and the protocol version, then exit.")
    return ap


def connect_timeout_ms(seconds: float) -> int:
    """`--connect-timeout` as Zenoh's `connect/timeout_ms`: -1 (forever) from `FOREVER_S` on, `inf` included."""
    return -1 if seconds >= FOREVER_S else round(seconds * 1000)


def connect_endpoints(flags: Sequence[str] | None, env: str) -> list[str]:
    """The endpoints to try, in order: `--connect` (each comma-separated), else `PVFH_CONNECT`, else the default.

    A Zenoh client opens its session to the first endpoint that answers and, when that
    router goes, reopens it to the first of the list that answers then: list the local
    router (the site's) first and the other sites' routers after it.

    Raises:
        ValueError: `PVFH_CONNECT` (used) is not UTF-8 text (the flags are checked as parsed), or an
            endpoint is not PROTOCOL/ADDRESS or has a port out of 1..65535 (`argv.endpoint_problem`).
    """
    if not flags and not_utf8([env]) is not None:
        raise ValueError(f"PVFH_CONNECT {env!r}: not UTF-8 text (a byte the locale cannot decode)")
    given = [e.strip() for value in (flags or [env]) for e in value.split(",") if e.strip()]
    return check_endpoints("--connect" if flags else "PVFH_CONNECT", given, listen=False) or [DEFAULT_CONNECT]


def run(args: argparse.Namespace) -> int:
    """Join the run with the parsed flags, answer every feedback until it ends; the exit code."""
    if args.log_level not in logs.LEVELS:  # argparse checks a flag's choices, not a default from the environment
        print(f"error: PVFH_LOG_LEVEL: {args.log_level!r} is not one of {', '.join(logs.LEVELS)}", file=sys.stderr)
        return EXIT_USAGE
    logs.configure(f"agent {args.id}", args.log_level)
    try:
        keys.check_run_id(args.run_id)
        if args.policy is not None:
            check_policy(args.policy, scan=False)  # a built-in name reads no entry points
    except ValueError as exc:  # InvalidKey and ConfigError are ValueErrors; both name the flag or id
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if (args.user is None) != (args.password_file is None):
        print("error: --user and --password-file go together", file=sys.stderr)
        return EXIT_USAGE
    from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus

    try:
        endpoints = connect_endpoints(args.connect, os.environ.get("PVFH_CONNECT", ""))
        conf = _session_config(args, endpoints)
    except (OSError, ValueError) as exc:  # bad credentials or config file (CredentialError is a ValueError)
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        bus = ZenohBus(conf)
    except Exception as exc:  # zenoh's own error type: no router reachable, bad endpoint, refused login
        # Zenoh says "Timeout!" both when no router answers and when the router refuses the login.
        user = _user_of(conf)
        who = "" if user is None else f" as user {user} (no router answered, or it refused the password)"
        print(f"error: cannot connect to the world at {endpoints}{who}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    _LOG.info("session open through router %s", ", ".join(str(z) for z in bus.session.info.routers_zid()))
    return _serve(bus, args)


def _serve(bus: Any, args: argparse.Namespace) -> int:
    """Run the agent node on the open session until it stops (or a signal stops it); its exit code."""
    node = AgentNode(bus, args.run_id, args.id, args.policy, join_timeout_s=args.join_timeout)

    def on_signal(signum: int, frame: object) -> None:
        del frame
        node.stop(f"signal {signal.Signals(signum).name}", EXIT_FINISHED)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        node.start()
        while not node.stopped.wait(0.5):  # a timed wait, so that signals are handled promptly
            pass
        if node.exit_code == EXIT_NOT_JOINED:
            print(f"error: {node.reason}", file=sys.stderr)
    finally:
        node.close()
        bus.close()
    return node.exit_code


def _session_config(args: argparse.Namespace, endpoints: list[str]) -> Any:
    """The agent's Zenoh client config from its flags.

    Raises:
        ValueError: a bad config file, bad credentials, or another robot's credentials.
        OSError: a password file that cannot be read.
    """
    from pvfh_swarm.protocol.transports.zenoh_bus import zenoh_config

    extra: dict[str, str] = {}
    if args.user and args.password_file:
        # only a --secure world's robots load the credential code (hmac: OpenSSL, ~3 MB)
        from pvfh_swarm.protocol.transports.security import client_security_config

        extra = client_security_config(args.user, args.password_file)
    conf = zenoh_config(
        "client",
        connect=endpoints,
        lease_ms=args.lease_ms,
        # a busy router (hundreds of boards starting at once), or a world not up yet: keep trying a while
        connect_timeout_ms=connect_timeout_ms(args.connect_timeout),
        config_file=args.config,
        extra_json5=extra,
    )
    user = _user_of(conf)
    if user is not None and user != f"robot{args.id}":
        # A secure world's access control lets user robot<i> use robot i's keys only (docs/SECURITY.md):
        # the session would open, the router would drop its every message, and it would wait for nothing.
        raise ValueError(
            f"--id {args.id} with the credentials of user {user!r}: a secure world lets only user "
            f"'robot{args.id}' run robot {args.id} (give that robot's --user/--password-file or --config)"
        )
    return conf


def _user_of(conf: Any) -> str | None:
    """The user name a Zenoh config logs in with (`transport/auth/usrpwd/user`), or None."""
    user = msgspec.json.decode(conf.get_json("transport/auth/usrpwd/user"))
    return user if isinstance(user, str) and user else None


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point: parse the flags and run one robot."""
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
