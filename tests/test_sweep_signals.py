"""SIGINT or SIGTERM mid-sweep stops it promptly, leaving only whole logs; the same command then resumes it.

Each case runs `pvfh-experiment sweep` as a real process (with its pool's worker processes,
or the world and robot processes of distributed runs), signals it once two logs are in
place, and checks: exit 130 (143 for SIGTERM) with one `error:` line, every log in place
whole and of a run that was not interrupted, no partial file, no process of the sweep
left; then the same command again gives the runs.parquet of a sweep never interrupted.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from pvfh_swarm.experiments.executors import RunOptions
from pvfh_swarm.experiments.jobs import job_digests, spec_jobs, stale
from pvfh_swarm.experiments.spec import load_spec

pq = pytest.importorskip("pyarrow.parquet")

pytestmark = [pytest.mark.usefixtures("no_leftover_processes"), pytest.mark.timeout(420)]

SPECS = {
    "inproc": """
name = "cut"
runs = 6
inproc = true
scenarios = ["sim2"]
policies = ["stress", "pvfh"]
max_steps = 250
""",
    "zenoh": """
name = "cutz"
runs = 4
inproc = false
scenarios = ["sim1"]
policies = ["stress"]
max_steps = 25
""",
}
TAG = "PVFH_TEST_SWEEP_TAG"


def _spec(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / f"{kind}.toml"
    path.write_text(SPECS[kind], encoding="utf-8")
    return path


def _cmd(spec: Path, out: Path, jobs: int) -> list[str]:
    cli = [sys.executable, "-m", "pvfh_swarm.experiments.cli", "sweep", str(spec), "--out", str(out)]
    return [*cli, "--jobs", str(jobs), "--no-figures"]


def _tagged(tag: str) -> list[int]:
    """Processes (any descendant, whoever reaped it) started with the test's tag in their environment."""
    mark = f"{TAG}={tag}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        try:
            if entry.name.isdigit() and mark in (entry / "environ").read_bytes().split(b"\0"):
                found.append(int(entry.name))
        except OSError:
            continue
    return found


def _sweep(spec: Path, out: Path, jobs: int, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(_cmd(spec, out, jobs), env=env, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    return done


def _runs(out: Path) -> list[dict[str, object]]:
    rows: list[dict[str, object]] = pq.read_table(out / "runs.parquet").drop(["path"]).to_pylist()
    return rows


Rows = list[dict[str, object]]


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], Rows]:
    """A spec's runs.parquet from a sweep never interrupted (each computed once, when first asked)."""
    cache: dict[str, Rows] = {}

    def rows(kind: str) -> Rows:
        if kind not in cache:
            folder = tmp_path_factory.mktemp(f"ref-{kind}")
            _sweep(_spec(folder, kind), folder / "out", 2 if kind == "inproc" else 1, dict(os.environ))
            cache[kind] = _runs(folder / "out")
        return cache[kind]

    return rows


def _recording(logs: Path, min_bytes: int) -> bool:
    sizes = []
    for p in logs.glob(".*.partial"):
        with contextlib.suppress(FileNotFoundError):  # renamed into place meanwhile
            sizes.append(p.stat().st_size)
    return any(size >= min_bytes for size in sizes)


def _interrupt(
    cmd: list[str], env: dict[str, str], logs: Path, sig: signal.Signals, group: bool, min_bytes: int, settle_s: float
) -> tuple[int, str, float]:
    """Start `cmd`, signal it (its process group, as Ctrl-C does, or it alone) once two logs are there.

    The signal goes `settle_s` after a next run's partial log holds `min_bytes`: into a run, not between two.
    """
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 240
        while len(list(logs.glob("*.mcap"))) < 2 and proc.poll() is None:
            assert time.monotonic() < deadline, "no two logs within 240 s"
            time.sleep(0.02)  # polling the folder, bounded by the deadline
        while not _recording(logs, min_bytes) and proc.poll() is None:  # and a next run under way
            assert time.monotonic() < deadline, "no run under way within 240 s"
            time.sleep(0.005)
        time.sleep(settle_s)
        assert proc.poll() is None, proc.communicate()[1]
        t0 = time.monotonic()
        if group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        _, err = proc.communicate(timeout=90)
        return proc.returncode, err, time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.mark.parametrize(
    ("kind", "jobs", "sig", "group"),
    [
        ("inproc", 2, signal.SIGINT, True),  # the local pool, Ctrl-C to the process group
        ("inproc", 2, signal.SIGTERM, False),  # the local pool, SIGTERM to the sweep alone
        ("inproc", 1, signal.SIGINT, True),  # the serial executor
        ("zenoh", 1, signal.SIGINT, True),  # the serial executor, each run a world and robot processes
    ],
    ids=["pool-sigint", "pool-sigterm", "serial-sigint", "serial-zenoh-sigint"],
)
def test_a_signal_mid_sweep_leaves_only_whole_logs_and_the_resumed_sweep_equals_an_uninterrupted_one(
    tmp_path: Path,
    reference: Callable[[str], Rows],
    kind: str,
    jobs: int,
    sig: signal.Signals,
    group: bool,
) -> None:
    spec = _spec(tmp_path, kind)
    out = tmp_path / "out"
    tag = secrets.token_hex(8)
    env = dict(os.environ, **{TAG: tag})
    all_jobs = spec_jobs(load_spec(str(spec)))
    # A distributed run's partial log past 20,000 bytes has had a 32 KiB chunk of its steps written (its
    # header, run record and scenario are a few KB): the signal lands while it steps. (A fixed 1 s into
    # the run missed it once the step record made these 25-step runs shorter than that.)
    when = (20_000, 0.0) if kind == "zenoh" else (100_000, 0.0)
    code, err, stopped_s = _interrupt(_cmd(spec, out, jobs), env, out / "logs", sig, group, *when)
    assert code == 128 + sig.value, err
    assert err.strip().splitlines()[-1].startswith(f"error: interrupted ({sig.name}); the logs in"), err
    assert "Traceback" not in err, err
    assert stopped_s < 30.0
    deadline = time.monotonic() + 10.0
    while _tagged(tag) and time.monotonic() < deadline:
        time.sleep(0.05)  # a reaped worker's entry leaves /proc a moment later
    assert _tagged(tag) == [], "a process of the sweep outlived it"
    logs = out / "logs"
    assert [p.name for p in logs.iterdir() if p.name.startswith(".")] == []  # no partial file
    present = sorted(logs.glob("*.mcap"))
    assert 2 <= len(present) < len(all_jobs), "the signal did not land mid-sweep"
    digests = job_digests(all_jobs, RunOptions().step_deadline_s)
    by_name = {j.log(logs): j.name for j in all_jobs}
    assert [stale(p, digests[by_name[p]]) for p in present] == [None] * len(present)
    assert not (out / "runs.parquet").exists()
    resumed = _sweep(spec, out, jobs, env)
    assert f"skipping {len(present)} of {len(all_jobs)} jobs" in resumed.stdout
    assert _runs(out) == reference(kind)
