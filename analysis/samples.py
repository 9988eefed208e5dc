"""One sample per run: logs of one run marked as its repeats, and package versions kept apart.

A run's digest (`orchestrator.log.format.run_digest`: its run record but the run id,
and the package and protocol versions) is what the run was: two logs of one digest
are the same sample run twice (every run lands in ``runs/`` by default), so one
counts and the others are marked `RunRow.duplicate_of` it, left out of the summary
(`analysis.summary`). A folder of runs of several package versions, or of several
wire protocol versions (whose digests differ, so a run of one record and seed
logged under both is two logs, not a repeat), has each run's version in its
variant, so that no group mixes them (unless asked).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from pvfh_swarm.analysis.tables import RunRow


def mark_samples(rows: Sequence[RunRow], mix_versions: bool = False) -> list[RunRow]:
    """Mark the repeats of a run (`duplicate_of`) and, over several versions, put each run's in its variant."""
    first: dict[str, str] = {}
    for r in sorted(rows, key=lambda r: r.failed):  # of repeats, a finished one is kept (then the first)
        if r.digest:
            first.setdefault(r.digest, r.path)
    packages = len({r.package_version for r in rows}) > 1 and not mix_versions
    protocols = len({r.protocol_version for r in rows}) > 1 and not mix_versions
    out = []
    for r in rows:
        change: dict[str, object] = {}
        if r.digest and first[r.digest] != r.path:
            change["duplicate_of"] = first[r.digest]
        if packages or protocols:
            package = f"version={r.package_version or '?'}" if packages else ""
            protocol = f"protocol={r.protocol_version or '?'}" if protocols else ""
            change["variant"] = ",".join(filter(None, [r.variant, package, protocol]))
        out.append(dataclasses.replace(r, **change) if change else r)  # type: ignore[arg-type]
    return out


__all__ = ["mark_samples"]
