"""One sample per run: logs of one run marked as its repeats, and package versions kept apart.

A run's digest (`orchestrator.log.format.run_digest`: its run record but the run id,
its scenario as what the file says rather than its text, and the package and
protocol versions) is what the run was: two logs of one digest
are the same sample run twice (every run lands in ``runs/`` by default), so one
counts and the others are marked `RunRow.duplicate_of` it, left out of the summary
(`analysis.summary`). A folder of runs of several package versions, or of several
wire protocol versions (whose digests differ, so a run of one record and seed
logged under both is two logs, not a repeat), has each run's version in its
variant, so that no group mixes them (unless asked). So has a run of a scenario name
whose file said something else in another run of the folder (an edited map, a
recalibrated walk): `scenario=` and eight hex digits of what its file said
(`scenario_digest`), as its map and its numbers are another scenario's (unless asked too).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Sequence

from pvfh_swarm.analysis.tables import RunRow
from pvfh_swarm.config.scenario import scenario_values


def mark_samples(rows: Sequence[RunRow], mix_versions: bool = False) -> list[RunRow]:
    """Mark the repeats of a run (`duplicate_of`); over several versions (of the package, the protocol, a
    scenario file), put each run's in its variant."""
    first: dict[str, str] = {}
    for r in sorted(rows, key=lambda r: r.failed):  # of repeats, a finished one is kept (then the first)
        if r.digest:
            first.setdefault(r.digest, r.path)
    packages = len({r.package_version for r in rows}) > 1 and not mix_versions
    protocols = len({r.protocol_version for r in rows}) > 1 and not mix_versions
    texts: dict[str, set[str]] = {}
    for r in rows:
        texts.setdefault(r.scenario, set()).add(r.scenario_digest)
    out = []
    for r in rows:
        change: dict[str, object] = {}
        if r.digest and first[r.digest] != r.path:
            change["duplicate_of"] = first[r.digest]
        edited = len(texts[r.scenario]) > 1 and not mix_versions  # two versions of one scenario file
        if packages or protocols or edited:
            package = f"version={r.package_version or '?'}" if packages else ""
            protocol = f"protocol={r.protocol_version or '?'}" if protocols else ""
            text = f"scenario={r.scenario_digest}" if edited else ""
            change["variant"] = ",".join(filter(None, [r.variant, text, package, protocol]))
        out.append(dataclasses.replace(r, **change) if change else r)  # type: ignore[arg-type]
    return out


def scenario_digest(text: str) -> str:
    """Eight hex digits of what a scenario file says (`config.scenario.scenario_values`: its values as
    numbers, not its comments, order, layout or prose); text that is not TOML (an analysed log's record
    is checked, so only a crafted one) is hashed as it is."""
    values = scenario_values(text)
    canonical = text if values is None else json.dumps(values, sort_keys=True, default=str)
    return hashlib.sha256(canonical.encode("utf-8", "surrogatepass")).hexdigest()[:8]


__all__ = ["mark_samples", "scenario_digest"]
