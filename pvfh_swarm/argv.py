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
