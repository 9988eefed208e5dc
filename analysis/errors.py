"""What the analyser refuses, and the one thing it needs installed: the ``[analysis]`` extra.

A board, or a bare ``pip install pvfh-swarm`` that runs the main job, has no
matplotlib, scipy or pyarrow. The analyser's command-line tools call
`require_analysis_extra` before importing any of them, so that their absence
is one line naming the extra (exit code 2), not a traceback. This module
imports none of them itself.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable

INSTALL_HINT = "pip install 'pvfh-swarm[analysis]'"
"""The command that installs what the analyser needs."""
STATISTICS = "scipy"
FIGURES = "matplotlib"
PARQUET = "pyarrow"
ANALYSIS_MODULES = (STATISTICS, FIGURES, PARQUET)
"""The modules the ``[analysis]`` extra brings (pyproject.toml)."""


class AnalysisError(ValueError):
    """A log that cannot be analysed at all (not an MCAP file, no run metadata)."""


class UsageError(ValueError):
    """What was asked cannot be analysed; the message names the path or what is missing."""


class MissingExtra(UsageError):
    """A module of the ``[analysis]`` extra is not installed."""


def require_analysis_extra(modules: Iterable[str] = ANALYSIS_MODULES) -> None:
    """Import each of `modules` (the parts of the extra a command will use), or say what to install.

    Args:
        modules: Top-level module names, a subset of `ANALYSIS_MODULES`.

    Raises:
        MissingExtra: naming the missing modules and `INSTALL_HINT`.
    """
    missing = []
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    if missing:
        raise MissingExtra(f"the analysis needs the [analysis] extra ({', '.join(missing)} missing): {INSTALL_HINT}")
