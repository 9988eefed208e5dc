"""What the lean commands (a robot's `pvfh-agent`, a site's `pvfh-router`) share of argparse.

Both run on boards and start often, so they use argparse rather than the desktop commands'
typer (`pvfh_swarm.commands`); this keeps their usage errors and `--version` alike: one
`error:` line naming the flag, exit 2. Both kinds refuse an argument that is not UTF-8
text (`not_utf8`) before parsing it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

EXIT_USAGE = 2
"""The exit code of a usage error."""

FOREVER_S = 1e9
"""A wait of this or more (~31 years; `inf` too) is for ever: `pvfh-agent --connect-timeout`,
`pvfh-orchestrate --view-wait` (a lock's timeout must fit the platform's time_t)."""
MIN_LEASE_MS = 100
"""The shortest Zenoh lease a command takes (`--lease-ms`): a shorter one drops healthy links."""
MAX_LEASE_MS = 3_600_000
"""The longest (an hour): a link silent for longer is not coming back, and a lost robot must be seen."""
HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
"""The Zenoh link protocols whose address is HOST:PORT (others, e.g. unixsock-stream/PATH, Zenoh checks)."""


def not_utf8(args: Sequence[str]) -> str | None:
    """What is wrong with the first of `args` that is not UTF-8 text, None when each is.

    Bytes the locale cannot decode reach Python as lone surrogates (PEP 383); no run record,
    key, log or Zenoh config can hold them, and each would fail later, mid-run or with a
    codec's message that names no flag.
    """
    for i, arg in enumerate(args):
        try:
            arg.encode("utf-8")
        except UnicodeEncodeError:
            flag = f"{args[i - 1]} " if i and args[i - 1].startswith("-") and not arg.startswith("-") else ""
            return f"{flag}{arg!r}: not UTF-8 text (a byte the locale cannot decode)"
    return None


def ascii_float(text: str) -> float | None:
    """`text` as a float if it is ASCII without spaces or underscores, else None.

    float() also takes '٣' (an Arabic-Indic three) as 3.0, '0_1' as 1.0 and ' 2 ' as 2.0: a typo
    must not become another value. 'inf', 'nan' and exponents are float()'s own (each flag's
    range says which it takes).
    """
    if not text.isascii() or "_" in text or text != text.strip():
        return None
    try:
        return float(text)
    except ValueError:
        return None


def lease_ms(text: str) -> int:
    """An argparse type for `--lease-ms`: ASCII digits, milliseconds in [MIN_LEASE_MS, MAX_LEASE_MS]."""
    from pvfh_swarm.protocol.keys import ascii_int

    value = ascii_int(text)
    if value is None or not MIN_LEASE_MS <= value <= MAX_LEASE_MS:
        raise argparse.ArgumentTypeError(f"{text[:40]!r} must be milliseconds in [{MIN_LEASE_MS}, {MAX_LEASE_MS}]")
    return value


def endpoint_problem(endpoint: str, *, listen: bool) -> str | None:
    """What is wrong with a Zenoh endpoint, or None if nothing this side of Zenoh can tell.

    An endpoint is PROTOCOL/ADDRESS (then `?metadata`, `#config`); for tcp, udp, tls, quic
    and ws the address is HOST:PORT (an IPv6 host in brackets), the port 1..65535, or 0 to
    listen on any free one. Zenoh refuses a bad port only when it listens: to connect, it
    retries it for ever (a router) or until its timeout (an agent), naming no flag.
    """
    proto, sep, address = endpoint.split("#", 1)[0].split("?", 1)[0].partition("/")
    if not sep or not proto or not address:
        return "expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"
    if proto not in HOST_PORT_PROTOCOLS:
        return None
    from pvfh_swarm.protocol.keys import ascii_int

    host, colon, digits = address.rpartition(":")
    port, low = ascii_int(digits), 0 if listen else 1
    inner = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not colon or not inner or "[" in inner or "]" in inner or port is None or not low <= port <= 65535:
        return f"expected {proto}/HOST:PORT with a port in {low}..65535"
    return None


def check_endpoints(flag: str, endpoints: Sequence[str], *, listen: bool) -> list[str]:
    """`endpoints` if each is usable (`endpoint_problem`), else ValueError naming `flag` and the endpoint."""
    for endpoint in endpoints:
        problem = endpoint_problem(endpoint, listen=listen)
        if problem is not None:
            raise ValueError(f"{flag} {endpoint[:200]!r}: {problem}")
    return list(endpoints)


class UsageParser(argparse.ArgumentParser):
    """argparse, with every usage error on one line (naming the flag) and exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"error: {message} (see {self.prog} --help)\n")

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
        """argparse's, after refusing an argument that is not UTF-8 text (`not_utf8`)."""
        problem = not_utf8(sys.argv[1:] if args is None else list(args))
        if problem is not None:
            self.error(problem)
        return super().parse_known_args(args, namespace)


class VersionAction(argparse.Action):
    """`--version`: the package and protocol versions, looked up only when asked (importlib.metadata is not free)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *args: object) -> NoReturn:
        from pvfh_swarm import package_version
        from pvfh_swarm.protocol.messages import PROTOCOL_VERSION

        print(f"{parser.prog} {package_version()} (protocol {PROTOCOL_VERSION})")
        parser.exit(0)
