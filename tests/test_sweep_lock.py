"""One writer per output: a sweep holds a lock on its --out; a second one is refused, or waits with --wait.

Real `pvfh-experiment sweep` processes into one folder: while the first runs, a second
exits 2 with one line naming the first's pid and touches nothing; a third with
``--wait`` says it waits, starts when the first ends, runs nothing (every log is
whole and of its job) and writes the same runs.parquet. No job ran twice, no log is
damaged, nothing failed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from pvfh_swarm.analysis.errors import UsageError
from pvfh_swarm.experiments.executors import RunOptions
from pvfh_swarm.experiments.jobs import job_digests, spec_jobs, stale
from pvfh_swarm.experiments.lock import LOCK_NAME, OutLocked, out_lock
from pvfh_swarm.experiments.spec import load_spec

pq = pytest.importorskip("pyarrow.parquet")

pytestmark = [pytest.mark.usefixtures("no_leftover_processes"), pytest.mark.timeout(400)]

SPEC = """
name = "locked"
runs = 5
inproc = true
scenarios = ["sim2"]
policies = ["stress"]
max_steps = 200
"""


def _cmd(spec: Path, out: Path, *more: str) -> list[str]:
    cli = [sys.executable, "-m", "pvfh_swarm.experiments.cli", "sweep", str(spec), "--out", str(out)]
    return [*cli, "--jobs", "1", "--no-figures", *more]


def _holder(out: Path) -> str:
    lock = out / LOCK_NAME
    return lock.read_text(encoding="ascii").strip() if lock.is_file() else ""


def _first_line(proc: subprocess.Popen[str], timeout_s: float) -> str:
    """The first line `proc` writes on stdout, read with a deadline (a thread: readline has none)."""
    got: list[str] = []
    reader = threading.Thread(target=lambda: got.append(proc.stdout.readline() if proc.stdout else ""), daemon=True)
    reader.start()
    reader.join(timeout_s)
    assert got, f"no line from pid {proc.pid} in {timeout_s} s"
    return got[0]


def test_a_second_sweep_into_one_out_is_refused_and_one_with_wait_starts_when_the_first_ends(tmp_path: Path) -> None:
    spec = tmp_path / "locked.toml"
    spec.write_text(SPEC, encoding="utf-8")
    out = tmp_path / "out"
    first = subprocess.Popen(_cmd(spec, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    waiter: subprocess.Popen[str] | None = None
    try:
        deadline = time.monotonic() + 120
        while _holder(out) != str(first.pid) and first.poll() is None:  # the first holds the lock
            assert time.monotonic() < deadline
            time.sleep(0.02)
        assert first.poll() is None, first.communicate()
        os.kill(first.pid, signal.SIGSTOP)  # the first holds the lock, and cannot end, until the waiter waits
        before = sorted(p.name for p in (out / "logs").iterdir()) if (out / "logs").exists() else []
        refused = subprocess.run(_cmd(spec, out), capture_output=True, text=True, timeout=120, check=False)
        assert refused.returncode == 2, refused.stderr
        lines = refused.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"error: --out {out}: another sweep (pid {first.pid})"), lines
        assert "--wait" in lines[0] and refused.stdout == ""
        waiter = subprocess.Popen(_cmd(spec, out, "--wait"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        waited = _first_line(waiter, 120)
        assert waited == f"waiting for the sweep (pid {first.pid}) writing into {out} to end\n", waited
        assert waiter.poll() is None  # it waits: it has not started, nor given up
        os.kill(first.pid, signal.SIGCONT)
        out1, err1 = first.communicate(timeout=300)
        assert first.returncode == 0, err1
        out3, err3 = waiter.communicate(timeout=300)
        assert waiter.returncode == 0, err3
    finally:
        for p in (first, waiter):
            if p is not None and p.poll() is None:
                os.kill(p.pid, signal.SIGCONT)
                p.kill()
                p.communicate()
    jobs = spec_jobs(load_spec(str(spec)))
    assert len(before) < len(jobs)  # the refusal came mid-sweep
    assert f"skipping {len(jobs)} of {len(jobs)} jobs" in out3 and "[1/" not in out3
    assert [line for line in out1.splitlines() if line.startswith("[")] != []
    logs = out / "logs"
    assert sorted(p.name for p in logs.iterdir()) == sorted(f"{j.name}.mcap" for j in jobs)  # no partial file
    digests = job_digests(jobs, RunOptions().step_deadline_s)
    assert [stale(j.log(logs), digests[j.name]) for j in jobs] == [None] * len(jobs)
    runs = pq.read_table(out / "runs.parquet").to_pylist()
    assert len(runs) == len(jobs) and not any(r["failed"] for r in runs)
    assert all(r["steps_run"] > 0 for r in runs)


def test_the_lock_is_one_holder_at_a_time_and_goes_with_its_holder(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with out_lock(out, say=lambda _line: None):
        assert _holder(out) == str(os.getpid())
        with pytest.raises(OutLocked, match=rf"another sweep \(pid {os.getpid()}\)"), out_lock(out):
            pass
    with out_lock(out):  # released on leaving
        pass
    # A holder killed outright leaves the file but not the lock.
    code = f"import fcntl, os, time; fd = os.open({str(out / LOCK_NAME)!r}, os.O_RDWR); fcntl.flock(fd, fcntl.LOCK_EX)"
    holder = subprocess.Popen(
        [sys.executable, "-c", f"{code}; print('held', flush=True); time.sleep(60)"], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "held\n"
        with pytest.raises(OutLocked), out_lock(out):
            pass
    finally:
        holder.kill()
        holder.communicate()
    with out_lock(out):
        pass
    with pytest.raises(UsageError, match=r"--out .*cannot make it"), out_lock(out / LOCK_NAME / "x"):
        pass
