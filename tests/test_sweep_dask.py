"""The Dask executor on a real cluster: a scheduler and two workers, separate processes on loopback.

Same seeds, same results: the sweep's runs.parquet from the cluster equals the local
executor's, also when one worker is SIGKILLed mid-sweep (its jobs go to the other
worker and each log is written once), and when the workers write into a shared folder.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pvfh_swarm.experiments.cli import app
from pvfh_swarm.experiments.executors import DaskExecutor, RunOptions
from pvfh_swarm.experiments.jobs import log_complete, spec_jobs
from pvfh_swarm.experiments.resume import run_jobs
from pvfh_swarm.experiments.spec import load_spec
from pvfh_swarm.experiments.sweep import SweepContext, analyze_sweep

distributed = pytest.importorskip("distributed")
pl = pytest.importorskip("polars")

SPEC = """
name = "dask-test"
runs = 4
inproc = true
scenarios = ["sim1"]
policies = ["stress", "pvfh"]
max_steps = 60
grid = { "obstacles.0.depth_m" = [3.0, 5.5] }
"""
START_TIMEOUT_S = 90.0
SCHEDULER = (sys.executable, "-m", "distributed.cli.dask_scheduler")
WORKER = (sys.executable, "-m", "distributed.cli.dask_worker")


@dataclass
class Cluster:
    address: str
    scheduler: subprocess.Popen[bytes]
    workers: list[subprocess.Popen[bytes]]


def _wait(condition: object, what: str, timeout_s: float = START_TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} within {timeout_s:.0f} s")
        time.sleep(0.05)  # polling a condition, bounded by the deadline


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[Cluster]:
    """`dask scheduler` and two `dask worker`s (one thread each, no nanny), killed by pid at the end."""
    file = tmp_path / "scheduler.json"
    common = ["--no-dashboard"]
    procs: list[subprocess.Popen[bytes]] = []
    log = (tmp_path / "cluster.log").open("wb")
    # The scheduler's scratch space in the test's folder: killed by pid, it cannot remove its own
    # (it was left in /tmp/dask-scratch-space after every run of the suite).
    scratch = {**os.environ, "DASK_TEMPORARY_DIRECTORY": str(tmp_path / "scheduler")}
    try:
        scheduler = subprocess.Popen(
            [*SCHEDULER, "--host", "127.0.0.1", "--port", "0", "--scheduler-file", str(file), *common],
            stdout=log,
            stderr=log,
            env=scratch,
        )
        procs.append(scheduler)
        _wait(lambda: file.is_file() and file.stat().st_size > 0, "the scheduler's file")
        address = json.loads(file.read_text())["address"]
        temp = tmp_path / "tmp"  # the workers' temp folder: a job's files must not be left there (below)
        temp.mkdir()
        for i in (1, 2):
            flags = ["--host", "127.0.0.1", "--nthreads", "1", "--no-nanny", "--name", f"w{i}", *common]
            argv = [*WORKER, address, *flags, "--local-directory", str(tmp_path / f"w{i}")]
            env = {**os.environ, "TMPDIR": str(temp)}
            procs.append(subprocess.Popen(argv, stdout=log, stderr=log, env=env))
        with distributed.Client(address, timeout=START_TIMEOUT_S, set_as_default=False) as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT_S)
        yield Cluster(address, scheduler, procs[1:])
    finally:
        for p in reversed(procs):
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, signal.SIGKILL)
            p.wait(timeout=30)
        log.close()


def _runs(out: Path) -> pl.DataFrame:
    return pl.read_parquet(out / "runs.parquet").drop("path").sort("run")


def _local(tmp_path: Path, spec: Path) -> Path:
    out = tmp_path / "local"
    done = CliRunner().invoke(app, ["sweep", str(spec), "--out", str(out), "--jobs", "1", "--no-figures"])
    assert done.exit_code == 0, done.output
    return out


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(300)
def test_a_dask_sweep_with_a_worker_killed_mid_sweep_equals_the_local_one(tmp_path: Path, cluster: Cluster) -> None:
    spec_file = tmp_path / "spec.toml"
    spec_file.write_text(SPEC)
    spec = load_spec(spec_file)
    jobs = spec_jobs(spec)
    out = tmp_path / "dask"
    killed: list[tuple[str, int]] = []
    lines: list[str] = []
    with distributed.Client(cluster.address, set_as_default=False) as watcher:

        def say(line: str) -> None:
            lines.append(line)
            if killed or not line.startswith("[1/"):
                return
            info = watcher.scheduler_info()["workers"]
            busy = {addr: keys for addr, keys in watcher.processing().items() if keys}
            assert busy, "no worker holds a job: nothing to kill mid-job"
            addr = next(iter(busy))
            worker = cluster.workers[int(str(info[addr]["name"]).removeprefix("w")) - 1]
            os.kill(worker.pid, signal.SIGKILL)  # that worker's jobs are mid-run or queued on it
            killed.append((addr, len(busy[addr])))

        stats = run_jobs(jobs, out / "logs", DaskExecutor(cluster.address), RunOptions(inproc=True), say=say)
    assert killed and killed[0][1] >= 1
    assert (stats.ran, stats.failed) == (len(jobs), 0)
    names = [line.split()[2] for line in lines if line.startswith("[")]
    assert sorted(names) == sorted(j.name for j in jobs)  # each job reported once: none lost, none twice
    assert sorted(p.name for p in (out / "logs").iterdir()) == sorted(f"{j.name}.mcap" for j in jobs)
    assert all(log_complete(j.log(out / "logs")) for j in jobs)
    ctx = SweepContext(spec.runs, "in-process", "1/1", "dask", stats)
    analyze_sweep(spec, jobs, out, ctx, figures=False)
    local = _local(tmp_path, spec_file)
    assert _runs(out).equals(_runs(local))
    assert _runs(out).height == len(jobs) and _runs(out)["obstacles.0.depth_m"].unique().sort().to_list() == [3.0, 5.5]
    assert cluster.workers[0].poll() is not None or cluster.workers[1].poll() is not None
    # The killed worker's job folder is in its local directory, not left in the temp folder for good.
    assert not list((tmp_path / "tmp").glob("pvfh-job-*"))


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(300)
def test_the_sweep_command_on_dask_with_a_shared_logs_folder(tmp_path: Path, cluster: Cluster) -> None:
    spec_file = tmp_path / "spec.toml"
    spec_file.write_text(SPEC.replace("runs = 4", "runs = 2"))
    out = tmp_path / "shared"
    args = ["sweep", str(spec_file), "--out", str(out), "--no-figures", "--executor", "dask"]
    done = CliRunner().invoke(app, [*args, "--scheduler", cluster.address, "--shared-logs"])
    assert done.exit_code == 0, done.output
    assert "on Dask cluster at tcp://127.0.0.1:" in done.stdout and "(shared logs folder)" in done.stdout
    assert _runs(out).equals(_runs(_local(tmp_path, spec_file)))
    again = CliRunner().invoke(app, [*args, "--scheduler", cluster.address, "--shared-logs"])
    assert again.exit_code == 0 and "skipping 8 of 8 jobs" in again.stdout


def _sigint_after_two_logs(cmd: list[str], logs: Path) -> tuple[int, str, float]:
    """Start `cmd` in a session of its own and SIGINT it (as Ctrl-C does) once two logs are in place.

    The logs come back from the workers one by one: when two are there, the others are under way.
    """
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _wait(lambda: len(list(logs.glob("*.mcap"))) >= 2 or proc.poll() is not None, "two logs", 240)
        assert proc.poll() is None, proc.communicate()[1]
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=90)
        return proc.returncode, err, time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


SLOW_SPEC = """
name = "dask-cut"
runs = 6
inproc = true
scenarios = ["sim2"]
policies = ["stress", "pvfh"]
max_steps = 250
"""


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(400)
def test_sigint_mid_dask_sweep_stops_it_and_the_resumed_sweep_equals_the_local_one(
    tmp_path: Path, cluster: Cluster
) -> None:
    from pvfh_swarm.experiments.jobs import job_digests, stale

    spec_file = tmp_path / "spec.toml"
    spec_file.write_text(SLOW_SPEC)
    out = tmp_path / "dask"
    cli = [sys.executable, "-m", "pvfh_swarm.experiments.cli", "sweep", str(spec_file), "--out", str(out)]
    cmd = [*cli, "--no-figures", "--executor", "dask", "--scheduler", cluster.address]
    jobs = spec_jobs(load_spec(spec_file))
    code, err, stopped_s = _sigint_after_two_logs(cmd, out / "logs")
    assert code == 130, err
    assert err.strip().splitlines()[-1].startswith("error: interrupted (SIGINT); the logs in"), err
    assert "Traceback" not in err and stopped_s < 30.0
    logs = out / "logs"
    assert [p.name for p in logs.iterdir() if p.name.startswith(".")] == []  # no partial file
    present = sorted(logs.glob("*.mcap"))
    assert 2 <= len(present) < len(jobs), "the signal did not land mid-sweep"
    digests = job_digests(jobs, RunOptions().step_deadline_s)
    by_path = {j.log(logs): j.name for j in jobs}
    assert [stale(p, digests[by_path[p]]) for p in present] == [None] * len(present)
    assert not (out / "runs.parquet").exists()
    assert all(w.poll() is None for w in cluster.workers)  # the cluster is left as it was
    resumed = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert resumed.returncode == 0, resumed.stderr
    assert f"skipping {len(present)} of {len(jobs)} jobs" in resumed.stdout
    assert _runs(out).equals(_runs(_local(tmp_path, spec_file)))
