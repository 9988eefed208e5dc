"""`pvfh-router`: a Zenoh router with the swarm profile, for one site of a mesh.

One router per host or site (a base station, a rover carrying several robots,
a node of a cluster), the routers meshed by listing each other in
`--connect`: Zenoh routers link-state route between them, so a robot on any
router reaches the world on any other. A router that dies costs only the
robots behind it, and only until they fail over (`pvfh-agent --connect A,B`).

The router is the world's embedded one without the world: the same session
profile (`SWARM_PROFILE["router"]`: 8192 sessions and pending handshakes,
60 s to open or accept a link, shared memory off), the same receive threads
(`ROUTER_RX_WORKERS`), and with `--secure` the same credentials and
access-control list (`security.router_security_config`, read from the run's
credentials directory): a robot's rights are the same whichever router it
reaches. It declares a liveliness token of its own,
`pvfh/<run>/alive/router/<name>`, and prints one line `router NAME up (zid
ZID): listen [...] connect [...]` on stdout once it is up. It runs until SIGTERM or SIGINT
(exit 0); bad flags, a config or credentials that cannot be used, or an
endpoint it cannot listen on: exit 2 with one line `error: ...`.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from pvfh_swarm.argv import (
    EXIT_USAGE,
    MAX_LEASE_MS,
    MIN_LEASE_MS,
    UsageParser,
    VersionAction,
    check_endpoints,
    lease_ms,
)
from pvfh_swarm.protocol import keys

if TYPE_CHECKING:
    import zenoh

EXIT_STOPPED = 0
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
DEFAULT_NAME = "router"


def split_endpoints(values: Sequence[str] | None) -> list[str]:
    """Endpoints given as repeated flags and/or comma-separated lists, in order, empty items dropped."""
    return [e.strip() for value in values or () for e in value.split(",") if e.strip()]


def router_config(
    listen: Sequence[str],
    connect: Sequence[str] = (),
    *,
    lease_ms: int | None = None,
    config_file: str | os.PathLike[str] | None = None,
    security: dict[str, str] | None = None,
) -> zenoh.Config:
    """The Zenoh config of a mesh router: the swarm profile, `listen`, the other routers in `connect`.

    Routers mesh when each lists (some of) the others in `connect/endpoints`; the
    connect is retried for ever (a site's router may come up before or after the
    others, and one that died may come back).
    """
    from pvfh_swarm.protocol.transports.zenoh_bus import zenoh_config

    conf = zenoh_config(
        "router",
        listen=list(listen),
        connect=list(connect),
        lease_ms=lease_ms,
        connect_timeout_ms=-1 if connect else None,
        config_file=config_file,
        extra_json5=security,
    )
    return conf


def router_user(name: str) -> str:
    """The user name a secure router authenticates to the others with (`router-<name>`)."""
    from pvfh_swarm.protocol.transports.security import ROUTER_USER_PREFIX, check_user

    return check_user(f"{ROUTER_USER_PREFIX}{name}")


def secure_settings(run: str, name: str, credentials_dir: Path) -> dict[str, str]:
    """A secure router's settings: the run's ACL and dictionary (as the world's), and its own credentials.

    The robots are those with a password in `credentials_dir` (`robot<id>.password`).

    Raises:
        CredentialError: the dictionary or this router's password file is missing or not private.
    """
    from pvfh_swarm.protocol.transports.security import (
        CredentialError,
        client_security_config,
        load_credentials,
        robot_user,
        router_security_config,
        router_zid,
    )

    creds = load_credentials(credentials_dir)
    user = router_user(name)
    if user not in creds.users:
        raise CredentialError(f"{credentials_dir}: no {user}.password (the credentials of router {name!r})")
    ids = [keys.ascii_int(u[5:]) for u in creds.users if u.startswith("robot")]
    robots = [r for r in ids if r is not None and robot_user(r) in creds.users]  # robot<id> exactly (no robot007)
    settings = router_security_config(run, robots, creds.dictionary_file)
    settings.update(client_security_config(user, creds.password_file(user)))
    settings["id"] = json.dumps(router_zid(run, name))  # how the routers it does not log in to know it
    return settings


class Router:
    """A mesh router's session and its liveliness token; `close()` (or the context) ends both."""

    def __init__(self, config: zenoh.Config, run: str, name: str) -> None:
        import zenoh

        from pvfh_swarm.protocol.transports.zenoh_bus import prepare_router_runtime

        prepare_router_runtime()
        self.name = name
        self.session = zenoh.open(config)
        self._token = self.session.liveliness().declare_token(keys.alive_router(run, name))

    def close(self) -> None:
        """Withdraw the token and close the session (the robots behind it fail over or are lost)."""
        self._token.undeclare()  # type: ignore[no-untyped-call]
        self.session.close()  # type: ignore[no-untyped-call]

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def build_parser() -> argparse.ArgumentParser:
    """The flags of `pvfh-router`."""
    ap = UsageParser(prog="pvfh-router", description=(__doc__ or "").split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--name", default=DEFAULT_NAME, help="This router's name, e.g. its site (default: %(default)s).")
    ap.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"Endpoint to listen on, repeatable or comma-separated (default: {DEFAULT_LISTEN}).",
    )
    ap.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="Another router of the mesh, repeatable or comma-separated (retried until it answers).",
    )
    ap.add_argument(
        "--run-id",
        default=os.environ.get("PVFH_RUN_ID") or "run",  # set but empty: unset, as click reads it
        help="Run id of its liveliness token and, with --secure, of its ACL (default: $PVFH_RUN_ID or run).",
    )
    ap.add_argument("--config", metavar="FILE", help="Zenoh JSON5 config file (wins over the flags).")
    ap.add_argument(
        "--lease-ms", type=lease_ms, metavar="MS", help=f"Zenoh transport lease (ms, {MIN_LEASE_MS}..{MAX_LEASE_MS})."
    )
    ap.add_argument("--secure", action="store_true", help="User/password authentication and the run's ACL.")
    ap.add_argument("--credentials-dir", type=Path, metavar="DIR", help="With --secure: the run's credentials.")
    ap.add_argument("--version", action=VersionAction, help="Print the version and the protocol version, then exit.")
    return ap


def open_router(args: argparse.Namespace) -> Router:
    """The router the parsed flags ask for; ValueError (naming the flag or file) if they cannot be served."""
    keys.check_run_id(args.run_id)
    keys.check_name(args.name)
    if args.secure != (args.credentials_dir is not None):
        raise ValueError("--secure and --credentials-dir go together")
    listen = check_endpoints("--listen", split_endpoints(args.listen), listen=True) or [DEFAULT_LISTEN]
    connect = check_endpoints("--connect", split_endpoints(args.connect), listen=False)
    security = secure_settings(args.run_id, args.name, args.credentials_dir) if args.secure else None
    conf = router_config(listen, connect, lease_ms=args.lease_ms, config_file=args.config, security=security)
    try:
        return Router(conf, args.run_id, args.name)
    except Exception as exc:  # zenoh's own error: a port in use, an endpoint it cannot parse
        raise ValueError(f"cannot open router {args.name!r} (listen {listen}, connect {connect}): {exc}") from None


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point: run the router until a signal."""
    args = build_parser().parse_args(argv)
    try:
        router = open_router(args)
    except (OSError, ValueError) as exc:  # InvalidKey, CredentialError and bad config files are ValueErrors
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        del signum, frame
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    with router:
        listen = split_endpoints(args.listen) or [DEFAULT_LISTEN]
        zid = router.session.info.zid()
        print(f"router {args.name} up (zid {zid}): listen {listen} connect {split_endpoints(args.connect)}", flush=True)
        while not stop.wait(0.5):  # a timed wait, so that signals are handled promptly
            pass
    return EXIT_STOPPED


if __name__ == "__main__":
    sys.exit(main())
