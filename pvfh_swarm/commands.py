"""What every desktop command (typer) shares: one-line usage errors, `--version`, `--log-level`.

`run(app, prog)` runs a typer app so that a usage error (an unknown flag, a
value out of range, a missing option) prints one line, `error: ...` naming the
flag, and exits 2, as every other bad input does; typer's own boxed message is
for humans at a terminal, not for scripts reading stderr. `version_option` and
`log_level_option` are the options every command takes; `check_folder`, the
check of an output folder before anything is read or made.
"""

from __future__ import annotations

import copy
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer

from pvfh_swarm import logs, package_version
from pvfh_swarm.argv import ascii_float, not_utf8
from pvfh_swarm.protocol.keys import ascii_int


def run(app: typer.Typer, prog: str, argv: list[str] | None = None) -> NoReturn:
    """Run `app` as `prog`; usage errors (an argument that is not UTF-8 text too) become one line and exit 2."""
    args = sys.argv[1:] if argv is None else argv
    problem = not_utf8(args)
    if problem is not None:
        print(f"error: {problem} (see {prog} --help)", file=sys.stderr)
        sys.exit(2)
    command = typer.main.get_command(app)
    _read_numbers_as_ascii(command)
    _refuse_empty_paths(command)
    try:
        code: Any = command.main(args, prog_name=prog, standalone_mode=False)
    except (typer.Abort, KeyboardInterrupt):
        print("error: interrupted (SIGINT)", file=sys.stderr)
        sys.exit(130)
    except Exception as exc:
        message = getattr(exc, "format_message", None)
        if type(exc).__module__.startswith("typer") and callable(message):  # the click layer's usage errors
            # no arguments at all: the help is printed (stdout), and the error says what is missing
            what = "a command is needed" if type(exc).__name__ == "NoArgsIsHelpError" else message()
            print(f"error: {what} (see {prog} --help)", file=sys.stderr)
            sys.exit(2)
        raise
    sys.exit(code if isinstance(code, int) else 0)


def _int_of(value: object) -> int:
    """An int option's value: an int, or an optional '-' then ASCII digits (ValueError otherwise)."""
    if isinstance(value, int):
        return value
    text = str(value)
    digits = ascii_int(text[1:] if text.startswith("-") else text)
    if digits is None:
        raise ValueError(text)
    return -digits if text.startswith("-") else digits


def _float_of(value: object) -> float:
    """A float option's value: a number, or text `argv.ascii_float` reads (ValueError otherwise)."""
    if isinstance(value, int | float):
        return float(value)
    number = ascii_float(str(value))
    if number is None:
        raise ValueError(value)
    return number


_READERS: dict[type, Any] = {int: _int_of, float: _float_of}


def _params(command: Any) -> Iterator[Any]:
    """Every option and argument of `command` and of its subcommands, at any depth."""
    yield from command.params
    for sub in getattr(command, "commands", {}).values():
        yield from _params(sub)


def _read_numbers_as_ascii(command: Any) -> None:
    """Every int and float option and argument of `command` (and its subcommands) read as ASCII.

    click reads them with int() and float(), which take '٣' (an Arabic-Indic three), '1_0' and
    ' +3': a slip of the keyboard ran `--robots 1_0` as 10 robots, `--chaos 0_1` as a rate of 1.
    What int() and float() refuse stays refused.
    """
    for param in _params(command):
        kind = param.type
        reader = _READERS.get(getattr(kind, "_number_class", str))  # click's INT, FLOAT and their ranges
        if reader is not None:  # (typer vendors click: found by what their convert() calls)
            kind = copy.copy(kind)
            kind._number_class = reader
            param.type = kind


def _refuse_empty_paths(command: Any) -> None:
    """Every path option and argument of `command` (and its subcommands) refuses the empty string.

    pathlib reads '' as '.', so `--out "$DIR"` with DIR unset wrote a run's logs into the current
    folder, and `pvfh-analyze ''` read it: a slip that must be an error naming the flag.
    """
    for param in _params(command):
        kind = param.type
        if type(kind).__name__ in ("Path", "TyperPath") and hasattr(kind, "file_okay"):  # a path, as typer makes it
            kind = copy.copy(kind)
            kind.convert = _non_empty(kind, kind.convert)
            param.type = kind


def _non_empty(kind: Any, convert: Any) -> Any:
    """`convert`, failing on '' as `kind` fails (click's usage error, naming the parameter)."""

    def checked(value: Any, param: Any, ctx: Any) -> Any:
        if isinstance(value, str) and not value:
            kind.fail("an empty path ('' would be the current folder)", param, ctx)
        return convert(value, param, ctx)

    return checked


def _print_version(value: bool) -> None:
    if value:
        from pvfh_swarm.protocol.messages import PROTOCOL_VERSION

        print(f"pvfh-swarm {package_version()} (protocol {PROTOCOL_VERSION})")
        raise typer.Exit(0)


VersionOption = Annotated[
    bool,
    typer.Option("--version", callback=_print_version, is_eager=True, help="Print the version and exit."),
]
"""`--version`: prints the package and protocol versions."""
LogLevelOption = Annotated[
    str,
    typer.Option(help=f"Least severe log lines to write: {', '.join(logs.LEVELS)}.", envvar="PVFH_LOG_LEVEL"),
]
"""`--log-level` (or PVFH_LOG_LEVEL)."""


def check_log_level(level: str) -> str:
    """`level` if it is one of `logs.LEVELS`, else ValueError naming the flag."""
    if level not in logs.LEVELS:
        raise ValueError(f"--log-level {level!r}: expected one of {', '.join(logs.LEVELS)}")
    return level


def check_folder(out: Path, flag: str = "--out") -> None:
    """`out` must be (or be creatable as) a writable folder; nothing is made.

    Raises:
        ValueError: naming the flag and the folder, or the part of its path that is in the way.
    """
    probe = out
    try:
        while not probe.exists() and probe.parent != probe:
            probe = probe.parent
    except OSError as exc:  # a name longer than the filesystem's (ENAMETOOLONG)
        raise ValueError(f"{flag} {out}: {exc.strerror or exc}") from None
    if not probe.is_dir():
        raise ValueError(f"{flag} {out}: {probe} is not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {out}: {probe} is not writable")
