"""A spec's job list: one `Job` per (cell, seed), in a fixed order, checked against the scenarios.

The order (so that ``--shard K/M`` slices it the same way on every machine):
parts in the spec's order; inside a part, for each scenario, robot count, grid
point and policy, seeds 1..runs. Each job writes ``DIR/logs/<job.name>.mcap``; a
job whose log is complete (footer and result record present) and is of the same
run (`stale`: the log's recorded digest equals the job's, `orchestrator.log.format.run_digest`)
is skipped, so a cut sweep resumes, and shards run on several machines merge by
copying their ``logs`` folders together. A log of another digest (the scenario
file's values, the policy's config, the code changed; not a comment or the prose
of the file), or whose run was interrupted or lost to a crash of the runner, is
run again.
"""

from __future__ import annotations

import copy
import hashlib
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import msgspec
from mcap.reader import make_reader

from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.loader import SHIPPED, read_scenario_text
from pvfh_swarm.config.overrides import apply_override, load_toml, override_text
from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.experiments.spec import (
    DEFAULT_MAX_JOBS,
    GridPoint,
    SpecError,
    SweepSpec,
    Value,
    check_job_count,
)
from pvfh_swarm.orchestrator.log.format import RESULT_METADATA, RUN_METADATA, result_from_record, run_digest
from pvfh_swarm.protocol.keys import ascii_int

RUNNER_CRASHES = (
    "interrupted by ",
    "not started: ",
    "the world did not come up",
    "the world exited",
    "the world stopped without a result",
    "the log cannot be written",
)
"""How the `failed` reason of a run cut short by a signal or lost to its runner starts (such a log is run again).

A run that failed on its own terms (every robot lost, a planned kill of the world) is
its job's result and is kept.
"""


@dataclass(frozen=True, slots=True)
class Job:
    """One run of a sweep.

    Attributes:
        part: The spec part it belongs to.
        scenario: Shipped scenario name or absolute path of a scenario file.
        policy: Policy name.
        seed: Run seed.
        overrides: Scenario overrides ("section.key=value"), the grid point's.
        max_steps: Step cap (None: the scenario's).
        robots: Robot count (None: the scenario's).
    """

    part: str
    scenario: str
    policy: str
    seed: int
    overrides: tuple[str, ...] = ()
    max_steps: int | None = None
    robots: int | None = None

    @property
    def name(self) -> str:
        """File name stem of the job's log: unique per job, stable across machines."""
        variant = "-".join(_override_stem(o) for o in self.overrides) or "base"
        scen = self.scenario if self.scenario in SHIPPED else re.sub(r"[^A-Za-z0-9.]+", "_", Path(self.scenario).stem)
        robots = f"-r{self.robots}" if self.robots is not None else ""
        cap = f"-cap{self.max_steps}" if self.max_steps is not None else ""
        return f"{scen}-{self.policy}-{variant}{robots}{cap}-s{self.seed}"

    def log(self, logs: Path) -> Path:
        """Where the job's log goes in the folder `logs`."""
        return logs / f"{self.name}.mcap"

    def config(self, run_id: str = "run", step_deadline_s: float | None = None) -> RunConfig:
        """The job's run record.

        Raises:
            ConfigError: naming the field that is wrong.
        """
        config = RunConfig.from_scenario(
            self.scenario,
            run_id=run_id,
            robots=self.robots,
            policy=self.policy,
            seed=self.seed,
            max_steps=self.max_steps,
            overrides=self.overrides,
        )
        return config if step_deadline_s is None else config.replace(step_deadline_s=step_deadline_s)


_PLAIN = re.compile(r"[A-Za-z0-9_.]+=[A-Za-z0-9_.]+")


def _override_stem(override: str) -> str:
    """An override as part of a file name: ``walk.sigma_r_m=4.0`` -> ``walk.sigma_r_m_4.0``.

    An override of other characters (a sign, an exponent, a quoted string, an array) has them
    replaced by ``_`` and a hash of its exact text appended, so that values that differ only
    there (``-1.0`` and ``1.0``) make different names.
    """
    if _PLAIN.fullmatch(override):
        return override.replace("=", "_", 1)
    digest = hashlib.sha1(override.encode("utf-8")).hexdigest()[:10]
    return f"{re.sub(r'[^A-Za-z0-9.]+', '_', override)}_{digest}"


def spec_jobs(
    spec: SweepSpec,
    runs: int | None = None,
    parts: Sequence[str] | None = None,
    max_steps: int | None = None,
    max_jobs: int = DEFAULT_MAX_JOBS,
) -> list[Job]:
    """Every job of `spec`, in the fixed order (see the module docstring).

    Args:
        spec: The spec.
        runs: Seeds 1..runs per cell (None: the spec's).
        parts: Only the parts of these names (None: all).
        max_steps: Step cap of every run, over the spec's (quick tests).
        max_jobs: The most jobs allowed; the count is computed and checked before any job is built.

    Returns:
        The jobs.

    Raises:
        SpecError: the spec makes more than `max_jobs` jobs (naming the product).
    """
    check_job_count(spec, max_jobs, runs, parts)
    n = spec.runs if runs is None else runs
    out: list[Job] = []
    for part in spec.parts:
        if parts is not None and part.name not in parts:
            continue
        cap = max_steps if max_steps is not None else part.max_steps
        for scenario in part.scenarios:
            for robots in part.robots:
                for point in part.iter_points():
                    overrides = written(scenario, tuple(override_text(k, v) for k, v in point), robots, cap)
                    for policy in part.policies:
                        out += [Job(part.name, scenario, policy, s, overrides, cap, robots) for s in range(1, n + 1)]
    return out


def check_jobs(spec: SweepSpec, jobs: Sequence[Job]) -> None:
    """Check, before anything runs, that every job's scenario can be built and no two jobs share a log or a run.

    Each grid key is first tried alone on each scenario of its part, so that a key
    that is not a parameter of a scenario is named as such; then every distinct
    cell (scenario, overrides, robots, cap) is built once.

    Raises:
        SpecError: naming the grid key (or the scenario) and the scenario's own error.
    """
    for part in spec.parts:
        for scenario in part.scenarios:
            for key, value in dict.fromkeys(kv for point in part.iter_points() for kv in point):
                _check_key(spec, scenario, key, value)
    for scenario, overrides, robots, cap in dict.fromkeys(
        (j.scenario, j.overrides, j.robots, j.max_steps) for j in jobs
    ):
        try:
            build_scenario(scenario, overrides, robots, cap)
        except ConfigError as exc:
            what = f"grid point {', '.join(overrides)}" if overrides else "its own parameters"
            raise SpecError(f"spec {spec.source}: scenario {scenario!r} with {what}: {exc}") from None
    for scenario in dict.fromkeys(j.scenario for j in jobs):  # each job's policy would replace the file's groups
        if "groups" in _file_data(scenario):
            raise SpecError(f"spec {spec.source}: scenario {scenario!r} has [[groups]] (a mixed swarm), which the "
                            "sweep's policies would replace on every robot: a sweep runs one policy a job")  # fmt: skip
    seen: dict[str, Job] = {}
    for job in jobs:
        other = seen.setdefault(job.name, job)
        if other is not job:
            two = f"parts {other.part!r} and {job.part!r} make"
            who = f"part {job.part!r} makes" if other.part == job.part else two
            raise SpecError(f"spec {spec.source}: {who} job {job.name} twice (a scenario listed twice?)")
    cells = {(j.scenario, j.overrides, j.robots, j.max_steps, j.policy): replace(j, seed=1) for j in jobs}
    digest = job_digests(list(cells.values()), SAME_DEADLINE_S)  # each cell's at one seed: equal cells, equal
    same: dict[tuple[str, str, int], Job] = {}
    for job in jobs:  # a cap or size given that is the scenario's own: two names, one run (two files alike are
        # two scenarios that may part, their repeats counted once by the analysis)
        cell = cells[(job.scenario, job.overrides, job.robots, job.max_steps, job.policy)]
        other = same.setdefault((job.scenario, digest[cell.name], job.seed), job)
        if other is not job:
            raise SpecError(
                f"spec {spec.source}: jobs {other.name} (part {other.part!r}) and {job.name} (part {job.part!r}) "
                "are the same run (one scenario as its file says, robots, cap, policy and seed)"
            )


SAME_DEADLINE_S = 1.0
"""The step deadline `check_jobs` gives every job's record to compare them (any: it is the same for all)."""


def _check_key(spec: SweepSpec, scenario: str, key: str, value: Value) -> None:
    try:
        build_scenario(scenario, (override_text(key, value),), None, None)
    except ConfigError as exc:
        raise SpecError(
            f"spec {spec.source}: grid key {key!r} = {value!r} is not a valid parameter of scenario {scenario!r}: {exc}"
        ) from None


@lru_cache(maxsize=4096)
def build_scenario(scenario: str, overrides: tuple[str, ...], robots: int | None, max_steps: int | None) -> Scenario:
    """The scenario of a cell (cached: a sweep builds each cell once per process).

    Raises:
        ConfigError: naming the field that is wrong.
    """
    return scenario_of(_cell(scenario, overrides, robots, max_steps))


@lru_cache(maxsize=4096)
def _cell(scenario: str, overrides: tuple[str, ...], robots: int | None, max_steps: int | None) -> RunConfig:
    return RunConfig.from_scenario(scenario, robots=robots, max_steps=max_steps, overrides=overrides)


def written(scenario: str, overrides: tuple[str, ...], robots: int | None, max_steps: int | None) -> tuple[str, ...]:
    """A cell's overrides as its runs' records write them (`RunConfig.override_texts`: a float field's
    `2` as `2.0`), so that a job's name and grid point are its log's; as given if the cell does not
    build (`check_jobs` then names what is wrong)."""
    try:
        return _cell(scenario, overrides, robots, max_steps).override_texts
    except ConfigError:
        return overrides


def parse_shard(text: str) -> tuple[int, int]:
    """``"K/M"`` -> (K, M) with 1 <= K <= M.

    Raises:
        ValueError: naming what is wrong.
    """
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    k, n = (None, None) if m is None else (ascii_int(m.group(1)), ascii_int(m.group(2)))  # not int(): see keys
    if k is None or n is None:
        raise ValueError(f"--shard {text!r}: expected K/M, e.g. 1/4")
    if not 1 <= k <= n:
        raise ValueError(f"--shard {text!r}: need 1 <= K <= M")
    return k, n


def shard(jobs: Sequence[Job], k: int, m: int) -> list[Job]:
    """The K-th of M round-robin slices of `jobs` (1-based): jobs k-1, k-1+m, k-1+2m, ..."""
    return list(jobs[k - 1 :: m])


def job_digests(
    jobs: Sequence[Job], step_deadline_s: float, versions: Mapping[str, tuple[str, int]] | None = None
) -> dict[str, str]:
    """Each job's identity, by name: `run_digest` of the run record it runs, with this package's version.

    The record is built from the scenario file as it is now (each cell once: the seed
    is the only field its jobs do not share), so a file whose values were edited gives its jobs
    new digests (one that only gained a comment does not). `versions`, by job name: the
    (package, protocol) versions to hash instead (a log's own: whether its record is its job's).

    Raises:
        ConfigError: a scenario no longer builds.
    """
    from pvfh_swarm import package_version
    from pvfh_swarm.protocol.messages import PROTOCOL_VERSION

    version = package_version()
    cells: dict[tuple[str, tuple[str, ...], int | None, int | None, str], RunConfig] = {}
    out: dict[str, str] = {}
    for job in jobs:
        key = (job.scenario, job.overrides, job.robots, job.max_steps, job.policy)
        base = cells.get(key)
        if base is None:
            base = cells[key] = job.config(step_deadline_s=step_deadline_s)
        versioned = versions.get(job.name, (version, PROTOCOL_VERSION)) if versions else (version, PROTOCOL_VERSION)
        out[job.name] = run_digest(msgspec.structs.replace(base, seed=job.seed), *versioned)
    return out


def stale(path: Path, digest: str) -> str | None:
    """Why the log at `path` does not stand for the job of `digest` (None: it does, skip the job).

    Reads only the MCAP summary and the two metadata records, so that resuming a
    sweep of many thousand runs checks them in a moment.

    Returns:
        "no log", "incomplete" (no footer or result record, or a record that does not
        parse), "changed" (another digest, or none: written before digests),
        "interrupted" or "crashed" (the result says the run was cut by a signal or
        lost to its runner), or None.
    """
    if not path.is_file():
        return "no log"
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or not any(m.name == RESULT_METADATA for m in summary.metadata_indexes):
                return "incomplete"
            records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        result = result_from_record(records[RESULT_METADATA])
    except Exception:  # a damaged file of any kind (or record) does not stand for its job
        return "incomplete"
    if records.get(RUN_METADATA, {}).get("digest") != digest:
        return "changed"
    failed = result.failed or ""
    if failed.startswith(RUNNER_CRASHES[0]):
        return "interrupted"
    if failed.startswith(RUNNER_CRASHES[1:]):
        return "crashed"
    return None


def log_complete(path: Path) -> bool:
    """Whether `path` is a finished run log holding its result record.

    Reads only the MCAP summary at the file's end (a log cut short has none), so
    that resuming a sweep of many thousand runs checks them in a moment.
    """
    if not path.is_file():
        return False
    try:
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # a damaged file of any kind is not complete
        return False
    return summary is not None and any(m.name == RESULT_METADATA for m in summary.metadata_indexes)


@lru_cache(maxsize=256)
def _file_data(scenario: str) -> dict[str, Any]:
    text, _ = read_scenario_text(scenario)
    return load_toml(text)


def reread_scenarios() -> None:
    """Forget the scenarios this process has read and built (a sweep started again in one process sees edits)."""
    build_scenario.cache_clear()
    _cell.cache_clear()
    _file_data.cache_clear()


def _lookup(data: Any, key: str) -> Any:
    node = data
    for part in key.split("."):
        index = ascii_int(part) if isinstance(node, list) else None
        if index is not None and index < len(node):
            node = node[index]
        elif isinstance(node, dict) and part in node:
            node = node[part]
        else:
            return None
    return node


def grid_values(job: Job, keys: Sequence[str]) -> dict[str, Any]:
    """The value each of `keys` has in `job`'s scenario: the grid point's, else the file's (None if unset).

    A key the job's grid point does not set keeps the scenario file's own value,
    so that e.g. the paper's base runs show their calibrated ``walk.sigma_r_m``.
    """
    data = _file_data(job.scenario)
    if job.overrides:
        data = copy.deepcopy(data)
        for item in job.overrides:
            apply_override(data, item)
    out = {}
    for key in keys:
        value = _lookup(data, key)
        out[key] = value if isinstance(value, str | int | float | bool) else None
    return out


def grid_columns(jobs: Sequence[Job], keys: Sequence[str]) -> dict[str, list[Any]]:
    """One column per grid key over `jobs` (numbers as floats when a column mixes ints and floats)."""
    rows = [grid_values(j, keys) for j in jobs]
    columns: dict[str, list[Any]] = {}
    for key in keys:
        values = [r[key] for r in rows]
        present = [v for v in values if v is not None]
        numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in present)
        if numeric and any(isinstance(v, float) for v in present):
            values = [None if v is None else float(v) for v in values]
        elif not numeric and len({type(v) for v in present}) > 1:
            values = [None if v is None else str(v) for v in values]
        columns[key] = values
    return columns


def point_of(job: Job) -> Mapping[str, str]:
    """The job's grid point as key -> value text (as written in its overrides)."""
    return dict(item.split("=", 1) for item in job.overrides)


__all__ = [
    "GridPoint",
    "Job",
    "check_jobs",
    "grid_columns",
    "grid_values",
    "job_digests",
    "log_complete",
    "parse_shard",
    "point_of",
    "reread_scenarios",
    "shard",
    "spec_jobs",
    "stale",
]
