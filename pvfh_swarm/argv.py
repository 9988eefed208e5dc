"""What the lean commands (a robot's `pvfh-agent`, a site's `pvfh-router`) share of argparse.

Both run on boards and start often, so they use argparse rather than the desktop commands'
typer (`pvfh_swarm.commands`); this keeps their usage errors and `--version` alike: one
`error:` line naming the flag, exit 2.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any, NoReturn

EXIT_USAGE = 2
"""The exit code of a usage error."""


class UsageParser(argparse.ArgumentParser):
    """argparse, with every usage error on one line (naming the flag) and exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"error: {message} (see {self.prog} --help)\n")


class VersionAction(argparse.Action):
    """`--version`: the package and protocol versions, looked up only when asked (importlib.metadata is not free)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *args: object) -> NoReturn:
        from pvfh_swarm import package_version
        from pvfh_swarm.protocol.messages import PROTOCOL_VERSION

        print(f"{parser.prog} {package_version()} (protocol {PROTOCOL_VERSION})")
        parser.exit(0)
