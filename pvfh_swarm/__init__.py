"""pvfh-swarm: a Zenoh-distributed swarm robotics runtime reproducing p-VFH (Sakamoto & Kunii).

The Python API (docs/API.md), in a few lines::

    from pvfh_swarm import RunConfig, run

    config = RunConfig.from_scenario("sim2", robots=3, policy="pvfh", seed=2, max_steps=20)
    result = run(config)                       # in this process; run(config, Zenoh()) over Zenoh
    print(result.success, result.steps_run, result.final_coverage, result.log)

- `RunConfig`: the run record, everything one run is (`pvfh_swarm.config.record`);
- `run(config, transport=InProc() | Zenoh(...), log=..., view=...) -> RunResult`: the one runner;
- `sweep(spec, out)`: a sweep spec's runs, as a pyarrow Table (the `analysis` extra);
- `read_log(path)`: a run's MCAP log, read (its record, result and messages).

The parts live in the repository's top-level folders and import as
`pvfh_swarm.<part>` (setuptools `package-dir`, see pyproject.toml):

- `pvfh_swarm.protocol`: the wire contract (keys, messages, codec, bus);
- `pvfh_swarm.config`: scenarios, policy configs and the run record, the config layer below world and agent;
- `pvfh_swarm.world`: the world authority (geometry, coverage, engine, node);
- `pvfh_swarm.agent`: one robot (walk, policies, brain, node);
- `pvfh_swarm.orchestrator`: the runner, fault injection, the log (`.log`), the views (`.view`);
- `pvfh_swarm.analysis`: logs into tables, statistics and figures;
- `pvfh_swarm.experiments`: sweeps, the paper's experiment and calibration, run and reported;
- `pvfh_swarm.policy`: the API for policy plugins (docs/PLUGINS.md);
- `pvfh_swarm.testing`: the policy contract as `check_policy(cls)`, for a plugin's own tests;
- `pvfh_swarm.env`: the swarm as a PettingZoo environment (the `rl` extra, docs/RL.md).

The names above are imported when first used: a robot process, which imports this
package for its version, loads none of them.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pvfh_swarm.config.record import RunConfig
    from pvfh_swarm.orchestrator.log.format import RunLogFile
    from pvfh_swarm.orchestrator.runner import InProc, LogExists, Zenoh, run
    from pvfh_swarm.protocol.messages import RunResult

__all__ = ["InProc", "LogExists", "RunConfig", "RunResult", "Zenoh", "package_version", "read_log", "run", "sweep"]

_LAZY = {
    "RunConfig": "pvfh_swarm.config.record",
    "RunResult": "pvfh_swarm.protocol.messages",
    "run": "pvfh_swarm.orchestrator.runner",
    "InProc": "pvfh_swarm.orchestrator.runner",
    "Zenoh": "pvfh_swarm.orchestrator.runner",
    "LogExists": "pvfh_swarm.orchestrator.runner",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'pvfh_swarm' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(module), name)


@functools.lru_cache(maxsize=1)
def package_version() -> str:
    """The installed pvfh-swarm version ("0+unknown" when run from a tree that is not installed); read once
    a process (the package's metadata files, parsed: a millisecond a logged run otherwise)."""
    from importlib import metadata  # here, not at the top: robot processes import this package

    try:
        return metadata.version("pvfh-swarm")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def read_log(path: str) -> RunLogFile:
    """A run's MCAP log, read: `.config` (the run record), `.result`, `.messages`, `.truncated`.

    Raises:
        LogFormatError: not a run log (a ValueError); OSError: the file cannot be read.
    """
    from pvfh_swarm.orchestrator.log.format import read_run_log

    return read_run_log(path)


def sweep(spec: str, out: str, **options: Any) -> Any:
    """Run a sweep spec (a TOML file, or a shipped one: ``paper``, ``trap``) into the folder `out`.

    `options`: ``executor`` ("local" or "dask"), ``scheduler``, ``jobs``, ``runs``,
    ``max_steps``, ``inproc``, ``parts``, ``figures``, ``analyze`` (as `pvfh-experiment sweep`'s flags).
    Resumable: jobs whose logs are complete in ``out/logs`` are not run again.

    Returns:
        The runs table (``out/runs.parquet``) as a pyarrow Table; ``.to_pandas()`` gives a DataFrame.
    """
    from pvfh_swarm.experiments.cli import sweep_table

    return sweep_table(spec, out, **options)
