"""Sweep specs: a TOML file that names scenarios x robots x grid points x policies x seeds.

A spec is one *part*, or a list of them (``[[parts]]``), each with the keys of
`PART_KEYS`; a part key given at the top level is the default of every part.
A part's cells are every combination of its scenarios, robot counts, grid
points and policies; every cell runs seeds 1..runs. A grid point is a set of
scenario overrides, written as ``--set`` takes them: the product of ``[grid]``
(key -> list of values), or an explicit list ``points = [{key = value, ...}, ...]``
for designs that are not a full product (the paper's ablation). The format is
documented in docs/EXPERIMENTS.md.

Everything is checked here, before anything runs: unknown keys, wrong types,
empty lists, duplicates; `experiments.jobs` then checks every grid key against
every scenario of its part. Every error is a `SpecError` whose one line names
the spec file and the key.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from pvfh_swarm.agent.policies import check_policy
from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.loader import SHIPPED, toml_problem
from pvfh_swarm.config.overrides import load_toml

Scalar = str | int | float | bool
"""A grid value: what a TOML override value can be (arrays of these too)."""
Value = Scalar | tuple[Scalar, ...]
GridPoint = tuple[tuple[str, Value], ...]
"""One grid point: (key, value) pairs in the spec's order."""
GridAxes = tuple[tuple[str, tuple[Value, ...]], ...]
"""A ``[grid]`` table: (key, values) pairs in the spec's order."""

DEFAULT_MAX_JOBS = 100_000
"""The most jobs a spec may make unless the caller raises the limit (`check_job_count`)."""

TOP_KEYS = ("name", "description", "runs", "inproc", "parts", "report")
PART_KEYS = ("name", "scenarios", "policies", "robots", "max_steps", "grid", "points")
REPORT_KEYS = ("kind", "phase_map", "reference")
REPORT_KINDS = ("sweep", "paper")
SHIPPED_SPECS = ("paper", "trap")
"""The specs shipped in experiments/ (`pvfh-experiment sweep NAME` finds them by name)."""
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*(\.([A-Za-z_][A-Za-z0-9_-]*|[0-9]+))+")


class SpecError(ValueError):
    """A spec that cannot be run; the one-line message names the file and the key."""


@dataclass(frozen=True, slots=True)
class Part:
    """One factorial block of a spec.

    Attributes:
        name: The part's name (a column of runs.parquet, a word of each progress line).
        scenarios: Shipped scenario names or absolute paths of scenario files.
        policies: Policy names.
        robots: Robot counts (None: each scenario's own).
        max_steps: Step cap (None: each scenario's).
        axes: The ``[grid]``: (key, values) in order; its points are their product, built only
            when asked for (`points`), so that a spec's size is known before (`count`).
        listed: The explicit ``points = [...]``, when the part gives them instead of a grid.
    """

    name: str
    scenarios: tuple[str, ...]
    policies: tuple[str, ...]
    robots: tuple[int | None, ...] = (None,)
    max_steps: int | None = None
    axes: GridAxes = ()
    listed: tuple[GridPoint, ...] = ()

    @property
    def n_points(self) -> int:
        """How many grid points the part has (1 when it has no grid), without building them."""
        return len(self.listed) if self.listed else math.prod(len(values) for _, values in self.axes)

    def iter_points(self) -> Iterator[GridPoint]:
        """The grid points in order: the first key varies slowest (one empty point without a grid)."""
        if self.listed:
            yield from self.listed
            return
        keys = [k for k, _ in self.axes]
        for combo in itertools.product(*(values for _, values in self.axes)):
            yield tuple(zip(keys, combo, strict=True))

    @property
    def points(self) -> tuple[GridPoint, ...]:
        """Every grid point, in order (`iter_points`)."""
        return tuple(self.iter_points())

    def count(self, runs: int) -> int:
        """Jobs of the part with `runs` seeds per cell."""
        return len(self.scenarios) * len(self.robots) * self.n_points * len(self.policies) * runs

    def product_text(self, runs: int) -> str:
        """How the part's job count comes about, e.g. ``2 scenarios x 1 robot count x 1,000,000 grid points
        (1,000 x 1,000) x 5 policies x 10 seeds``."""
        grid = f" ({' x '.join(f'{len(v):,}' for _, v in self.axes)})" if len(self.axes) > 1 else ""
        factors = (
            _counted(len(self.scenarios), "scenario"),
            _counted(len(self.robots), "robot count"),
            _counted(self.n_points, "grid point") + grid,
            _counted(len(self.policies), "policy", "policies"),
            _counted(runs, "seed"),
        )
        return " x ".join(factors)

    @property
    def keys(self) -> tuple[str, ...]:
        """The grid keys this part sets, in order of first appearance."""
        if not self.listed:
            return tuple(k for k, _ in self.axes)
        return tuple(dict.fromkeys(k for point in self.listed for k, _ in point))


def _counted(n: int, one: str, many: str = "") -> str:
    return f"{n:,} {one if n == 1 else many or one + 's'}"


@dataclass(frozen=True, slots=True)
class ReportSpec:
    """What REPORT.md shows beyond the tables (the spec's ``[report]`` table).

    Attributes:
        kind: "sweep" (plots against every grid key) or "paper" (the paper's Table I report).
        phase_map: Two grid keys (x, y): a map of success rate over them per policy.
        reference: A policy tested against every other one at each point of the phase map.
    """

    kind: Literal["sweep", "paper"] = "sweep"
    phase_map: tuple[str, str] | None = None
    reference: str | None = None


@dataclass(frozen=True, slots=True)
class SweepSpec:
    """A whole spec, checked.

    Attributes:
        name: The spec's name (a column of runs.parquet).
        description: Free text.
        runs: Seeds 1..runs for every cell.
        inproc: Run in one process (True) or one process per robot over Zenoh.
        parts: The parts, in order.
        report: What REPORT.md shows.
        source: The file it was read from.
    """

    name: str
    description: str
    runs: int
    inproc: bool
    parts: tuple[Part, ...]
    report: ReportSpec = ReportSpec()
    source: str = "<string>"

    @property
    def keys(self) -> tuple[str, ...]:
        """Every grid key of every part, in order of first appearance."""
        return tuple(dict.fromkeys(k for part in self.parts for k in part.keys))


def _where(source: str, path: str) -> str:
    return f"spec {source}: {path}"


def _int(value: object, source: str, path: str, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise SpecError(f"{_where(source, path)}: expected an integer >= {low}, got {value!r}")
    return value


def _scalar(value: object, source: str, path: str) -> Value:
    if isinstance(value, list):
        return tuple(_scalar(v, source, f"{path}[{i}]") for i, v in enumerate(value))  # type: ignore[misc]
    if isinstance(value, float) and not math.isfinite(value):
        raise SpecError(f"{_where(source, path)}: expected a finite number, got {value!r}")
    if not isinstance(value, str | int | float | bool):
        raise SpecError(f"{_where(source, path)}: expected a string, number, boolean or array, got {value!r}")
    return value


def _list(value: object, source: str, path: str) -> list[Any]:
    if not isinstance(value, list):
        raise SpecError(f"{_where(source, path)}: expected a list, got {value!r}")
    if not value:
        raise SpecError(f"{_where(source, path)}: expected a non-empty list, got []")
    seen: set[Any] = set()  # a set: a list of 10^5 values is checked in linear time, not quadratic
    for v in value:
        h = _hashable(v)
        if h in seen:
            raise SpecError(f"{_where(source, path)}: {v!r} is listed twice")
        seen.add(h)
    return value


def _hashable(value: Any) -> Any:
    """`value` with its lists (and tables) as tuples, equal where the TOML values are equal."""
    if isinstance(value, list):
        return tuple(_hashable(v) for v in value)
    if isinstance(value, dict):
        return tuple((k, _hashable(v)) for k, v in value.items())
    return value


def _strings(value: object, source: str, path: str) -> tuple[str, ...]:
    items = _list(value, source, path)
    for i, v in enumerate(items):
        if not isinstance(v, str) or not v:
            raise SpecError(f"{_where(source, path)}[{i}]: expected a non-empty string, got {v!r}")
    return tuple(items)


def _grid_key(key: object, source: str, path: str) -> str:
    if not isinstance(key, str) or not _KEY.fullmatch(key):
        raise SpecError(
            f"{_where(source, path)}: {key!r} is not a scenario parameter (section.key, e.g. walk.sigma_r_m)"
        )
    return key


def _grid(value: object, source: str, path: str) -> GridAxes:
    if not isinstance(value, dict) or not value:
        raise SpecError(f"{_where(source, path)}: expected a table of key = [values, ...], got {value!r}")
    axes: list[tuple[str, tuple[Value, ...]]] = []
    for key, values in value.items():
        k = _grid_key(key, source, f"{path}.{key!r}")
        vals = tuple(
            _scalar(v, source, f"{path}.{key!r}[{i}]") for i, v in enumerate(_list(values, source, f"{path}.{key!r}"))
        )
        axes.append((k, vals))
    return tuple(axes)


def _points(value: object, source: str, path: str) -> tuple[GridPoint, ...]:
    out: list[GridPoint] = []
    for i, table in enumerate(_list(value, source, path)):
        if not isinstance(table, dict) or not table:
            raise SpecError(f"{_where(source, f'{path}[{i}]')}: expected a table {{key = value, ...}}, got {table!r}")
        out.append(
            tuple(
                (_grid_key(k, source, f"{path}[{i}].{k!r}"), _scalar(v, source, f"{path}[{i}].{k!r}"))
                for k, v in table.items()
            )
        )
    return tuple(out)


def _scenario(ref: str, base: Path | None) -> str:
    """A shipped name as it is; a path made absolute (relative to the spec's folder)."""
    try:  # a NUL byte (ValueError), a symlink loop, an unknown ~user (RuntimeError): as given, for the check to name
        path = Path(ref).expanduser()
        return ref if ref in SHIPPED else str((path if path.is_absolute() or base is None else base / path).resolve())
    except (ValueError, RuntimeError):
        return ref


def _part(table: Mapping[str, Any], defaults: Mapping[str, Any], source: str, path: str, base: Path | None) -> Part:
    if "grid" in table or "points" in table:
        defaults = {k: v for k, v in defaults.items() if k not in ("grid", "points")}
    merged = {**defaults, **table}
    unknown = sorted(set(table) - set(PART_KEYS))
    if unknown:
        raise SpecError(
            f"{_where(source, f'{path}{unknown[0]}')}: unknown key (expected one of {', '.join(PART_KEYS)})"
        )
    for key in ("scenarios", "policies"):
        if key not in merged:
            raise SpecError(f"{_where(source, path + key)}: missing (a list of {key})")
    if "grid" in merged and "points" in merged:
        raise SpecError(f"{_where(source, path + 'points')}: give either grid or points, not both")
    policies = _strings(merged["policies"], source, path + "policies")
    for i, policy in enumerate(policies):
        try:
            check_policy(policy, "policy")
        except ConfigError as exc:
            raise SpecError(f"{_where(source, f'{path}policies[{i}]')}: {exc}") from None
    robots = merged.get("robots")
    axes = _grid(merged["grid"], source, path + "grid") if "grid" in merged else ()
    listed = _points(merged["points"], source, path + "points") if "points" in merged else ()
    name = merged.get("name", "")
    if not isinstance(name, str) or not name:
        raise SpecError(f"{_where(source, path + 'name')}: expected a non-empty string, got {name!r}")
    max_steps = merged.get("max_steps")
    return Part(
        name=name,
        scenarios=tuple(_scenario(s, base) for s in _strings(merged["scenarios"], source, path + "scenarios")),
        policies=policies,
        robots=(None,)
        if robots is None
        else tuple(_int(r, source, f"{path}robots[{i}]") for i, r in enumerate(_list(robots, source, path + "robots"))),
        max_steps=None if max_steps is None else _int(max_steps, source, path + "max_steps"),
        axes=axes,
        listed=listed,
    )


def _report(value: object, keys: Sequence[str], policies: Sequence[str], source: str) -> ReportSpec:
    if not isinstance(value, dict):
        raise SpecError(f"{_where(source, 'report')}: expected a table, got {value!r}")
    unknown = sorted(set(value) - set(REPORT_KEYS))
    if unknown:
        raise SpecError(
            f"{_where(source, 'report.' + unknown[0])}: unknown key (expected one of {', '.join(REPORT_KEYS)})"
        )
    kind = value.get("kind", "sweep")
    if kind not in REPORT_KINDS:
        raise SpecError(f"{_where(source, 'report.kind')}: expected one of {', '.join(REPORT_KINDS)}, got {kind!r}")
    phase = value.get("phase_map")
    if phase is not None:
        if not isinstance(phase, list) or len(phase) != 2 or phase[0] == phase[1]:
            raise SpecError(
                f"{_where(source, 'report.phase_map')}: expected two different grid keys [x, y], got {phase!r}"
            )
        for k in phase:
            if k not in keys:
                raise SpecError(f"{_where(source, 'report.phase_map')}: {k!r} is not a grid key of this spec")
    reference = value.get("reference")
    if reference is not None and reference not in policies:
        raise SpecError(f"{_where(source, 'report.reference')}: {reference!r} is not a policy of this spec")
    return ReportSpec(kind, None if phase is None else (phase[0], phase[1]), reference)


def parse_spec(text: str, source: str = "<string>", base: Path | None = None) -> SweepSpec:
    """Parse and check a spec's TOML `text`.

    Args:
        text: The TOML document.
        source: The file it came from, for error messages.
        base: The folder relative scenario paths are taken from (the spec file's).

    Returns:
        The spec.

    Raises:
        SpecError: naming the key that is wrong.
    """
    try:
        data = load_toml(text)
    except ValueError as exc:  # TOMLDecodeError, TooDeep, or int()'s own, which tomllib lets through
        raise SpecError(f"spec {source}: not valid TOML: {toml_problem(exc)}") from None
    unknown = sorted(set(data) - set(TOP_KEYS) - set(PART_KEYS))
    if unknown:
        known = ", ".join((*TOP_KEYS, *PART_KEYS[1:]))
        raise SpecError(f"{_where(source, unknown[0])}: unknown key (expected one of {known})")
    name = data.get("name")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
        raise SpecError(f"{_where(source, 'name')}: expected a name of letters, digits, '_', '.', '-', got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise SpecError(f"{_where(source, 'description')}: expected a string, got {description!r}")
    runs = _int(data.get("runs"), source, "runs")
    inproc = data.get("inproc", False)
    if not isinstance(inproc, bool):
        raise SpecError(f"{_where(source, 'inproc')}: expected true or false, got {inproc!r}")
    defaults = {**{k: v for k, v in data.items() if k in PART_KEYS}, "name": name}
    if "parts" in data:
        tables = data["parts"]
        if not isinstance(tables, list) or not tables or not all(isinstance(t, dict) for t in tables):
            raise SpecError(f"{_where(source, 'parts')}: expected a non-empty array of tables [[parts]]")
        parts = tuple(_part(t, defaults, source, f"parts[{i}].", base) for i, t in enumerate(tables))
    else:
        parts = (_part({}, defaults, source, "", base),)
    keys = tuple(dict.fromkeys(k for p in parts for k in p.keys))
    policies = tuple(dict.fromkeys(pol for p in parts for pol in p.policies))
    report = _report(data.get("report", {}), keys, policies, source)
    return SweepSpec(name, description, runs, inproc, parts, report, source)


def job_count(spec: SweepSpec, runs: int | None = None, parts: Sequence[str] | None = None) -> int:
    """How many jobs `spec` makes (seeds 1..`runs`, only `parts` if given), computed, not built."""
    n = spec.runs if runs is None else runs
    return sum(p.count(n) for p in spec.parts if parts is None or p.name in parts)


def check_job_count(
    spec: SweepSpec, max_jobs: int = DEFAULT_MAX_JOBS, runs: int | None = None, parts: Sequence[str] | None = None
) -> int:
    """The job count of `spec` (`job_count`), refused above `max_jobs` before any job is built.

    Raises:
        SpecError: naming the count, each part's product and the limit.
    """
    total = job_count(spec, runs, parts)
    if total <= max_jobs:
        return total
    n = spec.runs if runs is None else runs
    chosen = [p for p in spec.parts if parts is None or p.name in parts]
    products = "; ".join(f"part {p.name!r}: {p.product_text(n)} = {p.count(n):,}" for p in chosen)
    raise SpecError(
        f"spec {spec.source}: {total:,} jobs ({products}), over the limit of {max_jobs:,} jobs (--max-jobs raises it)"
    )


def shipped_spec_path(name: str) -> Path:
    """Path of a spec shipped in experiments/."""
    return Path(str(resources.files("pvfh_swarm.experiments") / f"{name}.toml"))


def load_spec(name_or_path: str | Path) -> SweepSpec:
    """A shipped spec by name (`SHIPPED_SPECS`), or a spec file by path.

    Raises:
        SpecError: the file is missing, unreadable or not a valid spec.
    """
    ref = str(name_or_path)
    if not ref:  # Path('') is the current folder
        raise SpecError(f"spec '': an empty path (a spec file, or one of {', '.join(SHIPPED_SPECS)})")
    path = shipped_spec_path(ref) if ref in SHIPPED_SPECS else Path(ref)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"spec {ref}: cannot read: {exc}") from None
    return parse_spec(text, str(path), path.parent)
