"""pvfh-experiment's plumbing: the job list, its shards, and resuming a cut sweep."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from pvfh_swarm.analysis.experiment import Job, log_complete, paper_jobs, parse_shard, run_jobs, shard


def test_shards_partition_the_job_list() -> None:
    jobs = paper_jobs(3)
    names = [j.name for j in jobs]
    assert len(set(names)) == len(names)
    assert parse_shard("2/3") == (2, 3)
    with pytest.raises(ValueError):
        parse_shard("4/3")
    parts = [shard(jobs, k, 3) for k in (1, 2, 3)]
    assert sorted(j.name for p in parts for j in p) == sorted(names)
    assert shard(jobs, 2, 3) == shard(paper_jobs(3), 2, 3)
    cells = {(j.scenario, j.policy) for j in jobs if j.part == "main"}
    assert cells == {("sec3", "stress"), ("sec3", "none")} | {
        (s, p) for s in ("sim1", "sim2") for p in ("backstep", "stress", "vfh", "pvfh")
    }


def test_a_complete_log_is_skipped_on_resume(tmp_path: Path) -> None:
    job = Job("main", "sim1", "pvfh", 1, max_steps=15)
    lines: list[str] = []
    first = run_jobs([job], tmp_path, inproc=True, say=lines.append)
    assert (first.ran, first.skipped) == (1, 0) and log_complete(tmp_path / f"{job.name}.mcap")
    again = run_jobs([job, dataclasses.replace(job, seed=2)], tmp_path, inproc=True, say=lines.append)
    assert (again.ran, again.skipped) == (1, 1)
    assert any("skipping 1 of 2" in line for line in lines)
