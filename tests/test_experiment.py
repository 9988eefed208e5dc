"""pvfh-experiment's plumbing: the paper's job list from its spec, shards, resuming, the local executors."""

from __future__ import annotations

import multiprocessing
import os
import signal
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pvfh_swarm.config.loader import load_scenario
from pvfh_swarm.experiments.cli import app
from pvfh_swarm.experiments.executors import LocalExecutor, Outcome, RunOptions, SerialExecutor
from pvfh_swarm.experiments.jobs import Job, check_jobs, log_complete, parse_shard, shard, spec_jobs
from pvfh_swarm.experiments.resume import run_jobs
from pvfh_swarm.experiments.spec import load_spec
from pvfh_swarm.experiments.sweep import PAPER_SIGMA_DELTA_M

SIM = ("backstep", "stress", "vfh", "pvfh")
SEC3 = ("stress", "none")
ABLATION = (("pvfh.scope=on_contact",), ("pvfh.kernel=decay",), ("pvfh.scope=on_contact", "pvfh.kernel=decay"))


def the_paper_job_list(runs: int) -> list[tuple[str, str, str, int, tuple[str, ...]]]:
    """The job list `pvfh-experiment paper` ran before it was a spec, written out as it was built."""
    cells: list[tuple[str, str, str, tuple[str, ...]]] = [("main", "sec3", p, ()) for p in SEC3]
    cells += [("main", s, p, ()) for s in ("sim1", "sim2") for p in SIM]
    cells += [("ablation", s, "pvfh", o) for s in ("sim1", "sim2") for o in ABLATION]
    for scen, policies in (("sim1", SIM), ("sec3", SEC3)):
        calibrated = load_scenario(scen).walk.sigma_r_m
        for v in (calibrated - PAPER_SIGMA_DELTA_M, calibrated + PAPER_SIGMA_DELTA_M):
            cells += [("sweep", scen, p, (f"walk.sigma_r_m={v!r}",)) for p in policies]
    return [(part, s, p, seed, o) for part, s, p, o in cells for seed in range(1, runs + 1)]


def test_the_paper_spec_makes_the_papers_job_list_in_its_order() -> None:
    spec = load_spec("paper")
    jobs = spec_jobs(spec, 10)
    assert [(j.part, j.scenario, j.policy, j.seed, j.overrides) for j in jobs] == the_paper_job_list(10)
    assert all(j.max_steps is None and j.robots is None for j in jobs)
    assert jobs[0].name == "sec3-stress-base-s1"
    assert jobs[-1].name == "sec3-none-walk.sigma_r_m_4.0-s10"
    assert "sim1-pvfh-pvfh.scope_on_contact-pvfh.kernel_decay-s3" in {j.name for j in jobs}
    check_jobs(spec, jobs)
    assert not spec.inproc and spec.report.kind == "paper" and spec.runs == 10


def test_shards_partition_the_job_list() -> None:
    jobs = spec_jobs(load_spec("paper"), 3)
    names = [j.name for j in jobs]
    assert len(set(names)) == len(names)
    assert parse_shard("2/3") == (2, 3)
    for bad in ("4/3", "0/3", "1-3", "x"):
        with pytest.raises(ValueError, match="--shard"):
            parse_shard(bad)
    parts = [shard(jobs, k, 3) for k in (1, 2, 3)]
    assert sorted(j.name for p in parts for j in p) == sorted(names)
    assert shard(jobs, 2, 3) == jobs[1::3]


def test_a_complete_log_is_skipped_on_resume_and_a_cut_one_is_run_again(tmp_path: Path) -> None:
    job = Job("main", "sim1", "pvfh", 1, max_steps=15)
    lines: list[str] = []
    first = run_jobs([job], tmp_path, SerialExecutor(), say=lines.append)
    assert (first.ran, first.skipped, first.failed) == (1, 0, 0) and log_complete(job.log(tmp_path))
    assert [p.name for p in tmp_path.iterdir()] == [f"{job.name}.mcap"]  # no partial file left
    cut = Job("main", "sim1", "pvfh", 2, max_steps=15)
    data = job.log(tmp_path).read_bytes()
    cut.log(tmp_path).write_bytes(data[: len(data) // 2])  # a log whose writer died mid-run
    assert not log_complete(cut.log(tmp_path))
    again = run_jobs([job, cut], tmp_path, SerialExecutor(), say=lines.append)
    assert (again.ran, again.skipped) == (1, 1) and log_complete(cut.log(tmp_path))
    assert any("skipping 1 of 2" in line for line in lines)


def test_the_paper_dry_run_lists_its_jobs_and_a_bad_part_exits_2(tmp_path: Path) -> None:
    runner = CliRunner()
    done = runner.invoke(app, ["paper", "--runs", "2", "--dry-run", "--shard", "1/2", "--out", str(tmp_path / "x")])
    assert done.exit_code == 0, done.output
    listed = [line.split() for line in done.stdout.splitlines() if line.startswith(("main ", "ablation ", "sweep "))]
    expected = shard(spec_jobs(load_spec("paper"), 2), 1, 2)
    assert listed == [[j.part, j.name] for j in expected]
    bad = runner.invoke(app, ["paper", "--parts", "main,extra", "--out", str(tmp_path / "y")])
    assert bad.exit_code == 2 and "--parts" in bad.output and not (tmp_path / "y").exists()


def test_the_paper_specs_sigma_sweep_is_the_calibrated_value_plus_minus_one_metre() -> None:
    spec = load_spec("paper")
    sweep = {
        s: [v for point in p.points for _, v in point] for p in spec.parts if p.name == "sweep" for s in p.scenarios
    }
    for scen, values in sweep.items():
        calibrated = load_scenario(scen).walk.sigma_r_m
        assert values == [calibrated - PAPER_SIGMA_DELTA_M, calibrated + PAPER_SIGMA_DELTA_M]


def _results(outcomes: list[Outcome]) -> dict[str, tuple[bool, int | None, float, int]]:
    out = {}
    for o in outcomes:
        assert o.result is not None, o.error
        out[o.job.name] = (o.result.success, o.result.steps, o.result.final_coverage, o.result.steps_run)
    return out


@pytest.mark.timeout(180)
def test_the_process_pool_gives_the_serial_results_even_when_its_workers_are_killed(tmp_path: Path) -> None:
    jobs = [Job("t", "sim1", p, s, ("obstacles.0.depth_m=3.0",), 40) for p in ("stress", "pvfh") for s in range(1, 7)]
    serial = _results(list(SerialExecutor().run(jobs, tmp_path / "serial", RunOptions())))
    outcomes: list[Outcome] = []
    killed: list[int] = []
    for out in LocalExecutor(2).run(jobs, tmp_path / "pool", RunOptions()):
        outcomes.append(out)
        if not killed:  # once the first job is back, kill every worker: the others are mid-job
            for child in multiprocessing.active_children():
                assert child.pid is not None
                os.kill(child.pid, signal.SIGKILL)
                killed.append(child.pid)
    assert len(killed) == 2 and sorted(o.job.name for o in outcomes) == sorted(j.name for j in jobs)
    assert _results(outcomes) == serial
    assert all(log_complete(j.log(tmp_path / "pool")) for j in jobs)
    # Every worker is gone (the spawn start method's resource tracker stays until this process exits).
    assert multiprocessing.active_children() == []
    assert not [p for p in (tmp_path / "pool").iterdir() if p.name.startswith(".")]
