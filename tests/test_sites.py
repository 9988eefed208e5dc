"""`--sites N`: the world's router and a `pvfh-router` per further site, meshed on loopback, the robots spread.

The run is the same run (message for message) as `--inproc`; each site's agents
open their sessions through their own site's router; bad `--sites` values are
refused before anything starts.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from test_distributed import trajectories

from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator import runner
from pvfh_swarm.orchestrator.runner import InProc, Zenoh
from pvfh_swarm.orchestrator.sites import Sites, site_of

pytestmark = [pytest.mark.usefixtures("no_leftover_processes"), pytest.mark.timeout(240)]


def test_robots_are_spread_in_blocks_and_fail_over_to_the_next_site() -> None:
    assert [site_of(r, 7, 3) for r in range(7)] == [0, 0, 0, 1, 1, 2, 2]
    sites = Sites(("tcp/w:1", "tcp/s1:2", "tcp/s2:3"))
    assert sites.connect(0, 6) == "tcp/w:1,tcp/s1:2,tcp/s2:3"
    assert sites.connect(5, 6) == "tcp/s2:3,tcp/w:1,tcp/s1:2"
    argv = sites.router_argv(2, "r", 1000, None)
    assert argv[argv.index("--connect") + 1] == "tcp/w:1,tcp/s1:2" and argv[argv.index("--listen") + 1] == "tcp/s2:3"


@pytest.mark.slow
@pytest.mark.parametrize("secure", [False, True], ids=["insecure", "secure"])
def test_three_sites_run_equals_inproc(tmp_path: Path, secure: bool) -> None:
    config = RunConfig.from_scenario("sim2", run_id="sites", policy="pvfh", seed=2, robots=6, max_steps=30)
    ra = runner.run(config, InProc(), tmp_path / "a.mcap")
    rb = runner.run(config, Zenoh(sites=3, secure=secure), tmp_path / "b.mcap")
    assert rb.failed is None and rb.missed_deadlines == 0
    assert ra == rb
    ta, tb = trajectories(tmp_path / "a.mcap"), trajectories(tmp_path / "b.mcap")
    assert ta.keys() == tb.keys()
    for key in ta:  # a repeated feedback (at-least-once) may appear twice in the distributed log
        assert ta[key] == [m for i, m in enumerate(tb[key]) if i == 0 or m != tb[key][i - 1]], key
    text = (tmp_path / "b.log").read_text()
    zids = dict(re.findall(r"router (site\d) up \(zid ([0-9a-f]+)\)", text))
    assert sorted(zids) == ["site1", "site2"], text[-3000:]
    through = dict(re.findall(r"\[agent (\d+)\] session open through router ([0-9a-f]+)", text))
    assert {through[str(r)] for r in (2, 3)} == {zids["site1"]}, through
    assert {through[str(r)] for r in (4, 5)} == {zids["site2"]}, through
    assert not {through[str(r)] for r in (0, 1)} & set(zids.values())  # the world's own router


@pytest.mark.slow
def test_orchestrate_sites_command(tmp_path: Path) -> None:
    """`pvfh-orchestrate --sites 3` as the README gives it (with fewer robots: the machine is shared)."""
    exe = Path(sys.executable).with_name("pvfh-orchestrate")
    argv = [str(exe), "--sites", "3", "--robots", "9", "--max-steps", "20", "--out", str(tmp_path), "--json"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=200)
    assert done.returncode == 0, done.stderr[-3000:]
    row = json.loads(done.stdout.strip().splitlines()[-1])
    assert row["failed"] is None and row["steps_run"] == 20 and row["robots"] == 9 and row["missed_deadlines"] == 0


@pytest.mark.parametrize(
    ("flags", "says"),
    [
        (["--sites", "0"], "--sites 0: expected 1..6"),
        (["--sites", "7"], "--sites 7: expected 1..6"),
        (["--sites", "2", "--inproc"], "--sites: need the distributed runtime"),
    ],
)
def test_bad_sites_refused_before_anything_starts(tmp_path: Path, flags: list[str], says: str) -> None:
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "pvfh_swarm.orchestrator.cli", "--robots", "6", "--out", str(out), *flags]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and says in lines[0], done.stderr
    assert not out.exists()
