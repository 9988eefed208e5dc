"""The engine's compiled loops (`pvfh_swarm.world._kernel`, world/_kernel.c), where they were built.

`Geometry` and `CoverageGrid` run their element-wise arithmetic in them when they are there and in
numpy otherwise: the same IEEE double operations in the same order either way, so the same bits
(tests/test_kernel.py holds the two to it). The package builds them where a C compiler is at hand
and goes on without them where not (setup.py).

`PVFH_ENGINE` chooses: `auto` (unset or empty: the compiled loops if built), `numpy`, or `compiled` (an
error where they were not built). Read once, at import: a value that is none of these, or `compiled`
where they were not built, ends the process there (exit 2, one line on stderr).
"""

from __future__ import annotations

import os
import sys
from typing import Any, Final, Protocol

ENGINE_ENV: Final = "PVFH_ENGINE"
ENGINE_CHOICES: Final = ("auto", "numpy", "compiled")


class Loops(Protocol):
    """What world/_kernel.c defines (its signatures: world/_kernel.pyi)."""

    def paths(self, *args: Any) -> None:
        """`Geometry._paths` after its matrix product."""

    def cover(self, *args: Any) -> int:
        """`CoverageGrid.mark_segments`; the number of cells it covered."""


def load(choice: str | None = None) -> Loops | None:
    """The compiled loops for `choice` (default: `$PVFH_ENGINE`, else `auto`), or None for numpy.

    Raises:
        ImportError: `compiled` was asked for and the module was not built.
        ValueError: `choice` is none of `ENGINE_CHOICES`.
    """
    choice = (os.environ.get(ENGINE_ENV) or "auto") if choice is None else choice  # set but empty: unset
    if choice not in ENGINE_CHOICES:
        raise ValueError(f"{ENGINE_ENV}={choice!r}: expected one of {', '.join(ENGINE_CHOICES)}")
    if choice == "numpy":
        return None
    try:
        from pvfh_swarm.world import _kernel
    except ImportError:
        if choice == "compiled":
            raise ImportError(f"{ENGINE_ENV}=compiled: pvfh_swarm.world._kernel was not built") from None
        return None
    return _kernel


def _at_import() -> Loops | None:
    """`load()` for the environment's choice; a bad one ends the process in one line (exit 2)."""
    try:
        return load()
    except (ValueError, ImportError) as exc:
        print(f"pvfh-swarm: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


KERNEL: Final = _at_import()
"""The loops the engine runs: the compiled module, or None (numpy)."""


def choose(compiled: bool | None) -> Loops | None:
    """The loops for an engine part's `compiled` argument: None means `KERNEL`, True the compiled, False numpy."""
    return KERNEL if compiled is None else load("compiled" if compiled else "numpy")


ENGINE: Final = "numpy" if KERNEL is None else "compiled"
"""Which of the two that is, for reports."""
