"""A sweep job is what it ran: an edited scenario reruns exactly its jobs; interrupted or crashed runs run again.

The job's identity is the digest of its run record and the versions, recorded in its log;
a resumed sweep compares it and the log's result, and says how many jobs it reruns and why.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from _analysis_logs import spec as hand_spec
from _analysis_logs import write_goal_log

from pvfh_swarm import package_version
from pvfh_swarm.config.loader import read_scenario_text
from pvfh_swarm.experiments.cli import SweepOptions, run_spec
from pvfh_swarm.experiments.executors import RunOptions, SerialExecutor
from pvfh_swarm.experiments.jobs import Job, job_digests, stale
from pvfh_swarm.experiments.resume import run_jobs
from pvfh_swarm.experiments.spec import load_spec
from pvfh_swarm.orchestrator.log.format import read_run_log, run_digest

SPEC = """
name = "edit"
runs = 2
inproc = true
scenarios = ["a.toml", "b.toml"]
policies = ["stress", "pvfh"]
max_steps = 12
"""


def _folder(tmp_path: Path) -> Path:
    text, _ = read_scenario_text("sim1")
    for name in ("a", "b"):
        (tmp_path / f"{name}.toml").write_text(text, encoding="utf-8")
    (tmp_path / "edit.toml").write_text(SPEC, encoding="utf-8")
    return tmp_path / "edit.toml"


def _sweep(spec: Path, out: Path) -> list[str]:
    lines: list[str] = []
    run_spec(load_spec(str(spec)), SweepOptions(out=out, jobs=1, analyze=False), say=lines.append)
    return lines


def _ran(lines: list[str]) -> list[str]:
    return sorted(line.split()[2] for line in lines if line.startswith("["))


def test_editing_a_scenario_file_a_spec_names_reruns_exactly_its_jobs(tmp_path: Path) -> None:
    spec = _folder(tmp_path)
    out = tmp_path / "out"
    first = _sweep(spec, out)
    assert len(_ran(first)) == 8
    logs = {p.name: p.stat().st_mtime_ns for p in (out / "logs").glob("*.mcap")}
    again = _sweep(spec, out)
    assert _ran(again) == [] and any("skipping 8 of 8 jobs" in line for line in again)
    b = tmp_path / "b.toml"  # a comment and prose change no run: nothing runs again
    b.write_text("# a comment\n" + b.read_text(encoding="utf-8").replace('description = "', 'description = "new: '))
    assert _ran(_sweep(spec, out)) == []
    a = tmp_path / "a.toml"
    a.write_text(a.read_text(encoding="utf-8").replace("radius_m = 3.0", "radius_m = 4.0"), encoding="utf-8")
    edited = _sweep(spec, out)
    assert _ran(edited) == sorted(f"a-{p}-base-cap12-s{s}" for p in ("pvfh", "stress") for s in (1, 2))
    assert any(line.startswith("rerunning 4 of 8 jobs") and "4 changed" in line for line in edited), edited
    for name, mtime in logs.items():  # b's logs were left alone, a's are the new runs
        path = out / "logs" / name
        assert (path.stat().st_mtime_ns == mtime) is name.startswith("b-")
        if name.startswith("a-"):
            assert "radius_m = 4.0" in read_run_log(path).config.scenario_toml
    assert _ran(_sweep(spec, out)) == []


def test_a_log_of_another_record_or_version_is_stale_and_its_own_is_not(tmp_path: Path) -> None:
    job = Job("p", "sim1", "pvfh", 3, max_steps=10)
    stats = run_jobs([job], tmp_path, SerialExecutor(), RunOptions())
    assert stats.ran == 1
    digest = job_digests([job], RunOptions().step_deadline_s)[job.name]
    assert stale(job.log(tmp_path), digest) is None
    assert read_run_log(job.log(tmp_path)).run.digest == digest  # the recorded digest is the job's
    config = job.config(step_deadline_s=RunOptions().step_deadline_s)
    assert run_digest(config, package_version()) == digest
    assert run_digest(config, package_version() + ".1") != digest  # another version
    for change in ({"seed": 4}, {"max_steps": 11}, {"policy": "stress"}, {"step_period_s": 0.01}):
        assert run_digest(config.replace(**change), package_version()) != digest, change
    # Neither its run id nor where its text was read from (a path per machine) is what it ran.
    assert run_digest(config.replace(run_id="other", source="/elsewhere/sim1.toml"), package_version()) == digest
    assert stale(job.log(tmp_path), "0" * 32) == "changed"
    assert stale(tmp_path / "none.mcap", digest) == "no log"


@pytest.mark.parametrize(
    ("failed", "why"),
    [
        (None, None),
        ("interrupted by SIGINT", "interrupted"),
        ("interrupted by SIGTERM before the world came up", "interrupted"),
        ("the world exited (code -9) without a result", "crashed"),
        ("the world did not come up within 60.0 s", "crashed"),
        ("the log cannot be written: disk full", "crashed"),
        ("every robot was lost by step 4", None),  # a run that failed on its own terms is its job's result
        ("the world was killed at step 3 (--kill world@3)", None),
    ],
)
def test_interrupted_and_crashed_runs_run_again_and_runs_that_failed_on_their_own_terms_do_not(
    tmp_path: Path, failed: str | None, why: str | None
) -> None:
    run = hand_spec("sim1", "pvfh", 1, max_steps=20)
    path = tmp_path / "x.mcap"
    write_goal_log(path, run, None if failed else 5, 5, failed=failed)
    assert stale(path, run_digest(run, "test")) == why
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 40])  # the footer and summary cut off
    assert stale(path, run_digest(run, "test")) == "incomplete"


def test_a_resumed_sweep_says_how_many_jobs_it_reruns_and_why(tmp_path: Path) -> None:
    jobs = [Job("p", "sim1", "stress", s, max_steps=8) for s in (1, 2, 3, 4)]
    run_jobs(jobs, tmp_path, SerialExecutor())
    stale_run = hand_spec("sim1", "stress", 1, max_steps=8)
    write_goal_log(jobs[0].log(tmp_path), stale_run, 3, 3)  # another record (its version is "test")
    cut = jobs[1].log(tmp_path).read_bytes()
    jobs[1].log(tmp_path).write_bytes(cut[: len(cut) // 2])
    lines: list[str] = []
    stats = run_jobs(jobs, tmp_path, SerialExecutor(), say=lines.append)
    assert (stats.ran, stats.skipped, dict(stats.reran)) == (2, 2, {"changed": 1, "incomplete": 1})
    assert any(
        line.startswith("rerunning 2 of 4 jobs") and "1 changed" in line and "1 incomplete" in line for line in lines
    )
