"""Separate hosts for real: a base station and two boards as network namespaces joined by veth links.

The world runs in the base namespace listening on tcp/0.0.0.0:7447 (as on a
base station), two agents on each board connect to the base's address on
their link. Skipped, with the reason, where namespaces cannot be created.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import _netns_helpers as nh
import pytest
from _mesh import Procs

ROOT = Path(__file__).resolve().parents[1]
RUN = "netns"
PORT = 7447
LEASE_MS = 1000

_why_not = nh.netns_unavailable()
pytestmark = [
    pytest.mark.netns,
    pytest.mark.usefixtures("no_leftover_processes"),
    pytest.mark.timeout(90),
    pytest.mark.skipif(_why_not is not None, reason=f"network namespaces unavailable: {_why_not}"),
]


@pytest.fixture
def topology() -> Iterator[nh.Topology]:
    topo = nh.Topology(boards_wanted=2)
    try:
        yield topo.open()
    finally:
        topo.close()
        assert topo.leftovers() == [], "namespaces left behind"


@pytest.fixture
def procs() -> Iterator[Procs]:
    p = Procs()
    try:
        yield p
    finally:
        p.close()


def start_world(procs: Procs, topo: nh.Topology, max_steps: int) -> None:
    argv = [
        sys.executable,
        "-m",
        "pvfh_swarm.world.cli",
        "--run-id",
        RUN,
        "--scenario",
        "sim2",
        "--robots",
        "4",
        "--max-steps",
        str(max_steps),
        "--set",
        "coverage.target_ratio=0.99",  # the run goes to the cap: no early finish by coverage
        "--listen",
        f"tcp/0.0.0.0:{PORT}",
        "--lease-ms",
        str(LEASE_MS),
        "--step-deadline",
        "0.5",
        "--join-timeout",
        "30",
    ]
    procs.start("world", argv, topo.base)
    if procs.err["world"].wait(lambda line: "waiting for robots" in line, 30) is None:
        pytest.fail(f"the world did not come up: {procs.err['world'].text()}")


def start_agents(procs: Procs, topo: nh.Topology) -> None:
    """Robots 0, 1 on board 1; robots 2, 3 on board 2."""
    for board in topo.boards:
        for robot in (2 * board.index - 2, 2 * board.index - 1):
            argv = [
                sys.executable,
                "-m",
                "pvfh_swarm.agent.cli",
                "--id",
                str(robot),
                "--connect",
                f"tcp/{board.base_address}:{PORT}",
                "--run-id",
                RUN,
                "--lease-ms",
                str(LEASE_MS),
                "--join-timeout",
                "20",
            ]
            procs.start(f"agent{robot}", argv, board.netns)


def world_result(procs: Procs, timeout_s: float) -> dict[str, object]:
    world = procs.procs["world"]
    try:
        world.wait(timeout_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the world did not finish in {timeout_s} s: {procs.err['world'].text()}")
    procs.out["world"].join()
    assert world.returncode == 0, procs.err["world"].text()
    lines = [line for line in procs.out["world"].lines if line.startswith("{")]
    assert lines, procs.err["world"].text()
    result: dict[str, object] = json.loads(lines[-1])
    return result


def test_run_across_namespaces(topology: nh.Topology, procs: Procs) -> None:
    """Base station + two boards, two robots each: the run completes."""
    start_world(procs, topology, max_steps=60)
    start_agents(procs, topology)
    result = world_result(procs, 45)
    assert result["failed"] is None and result["steps_run"] == 60 and result["robots"] == 4
    assert result["robots_lost"] == []
    for robot in range(4):
        agent = procs.procs[f"agent{robot}"]
        agent.wait(15)
        assert agent.returncode == 0, procs.err[f"agent{robot}"].text()


def test_cut_board_link_loses_its_robots(topology: nh.Topology, procs: Procs) -> None:
    """Pull board 1's cable mid-run: robots 0 and 1 are lost once the lease expires; 2 and 3 finish."""
    max_steps = 400
    start_world(procs, topology, max_steps=max_steps)
    observer = [sys.executable, str(Path(nh.__file__)), "observe", "--connect", f"tcp/127.0.0.1:{PORT}"]
    procs.start("observer", [*observer, "--run-id", RUN], topology.base)
    assert procs.out["observer"].wait(lambda line: line == "observing", 20), procs.err["observer"].text()
    start_agents(procs, topology)
    cut_at = 50
    step = procs.out["observer"].wait(lambda line: line.startswith("step ") and int(line.split()[1]) >= cut_at, 40)
    assert step is not None, procs.err["world"].text()
    topology.boards[0].cut()
    lost = procs.out["observer"].wait(lambda line: line.startswith("silent "), 30)
    assert lost is not None, procs.err["world"].text()
    result = world_result(procs, 60)
    err = procs.err["world"].text()
    assert result["failed"] is None and result["steps_run"] == max_steps, err
    assert sorted(result["robots_lost"]) == [0, 1], result  # type: ignore[type-var]
    assert "robot 0 lost at step" in err and "robot 1 lost at step" in err
    assert "robot 2 lost" not in err and "robot 3 lost" not in err
    # The other board is not held up while the cut board's sessions close (a close blocks a
    # receive worker of the world's router for Zenoh's 10 s TCP linger: with too few workers
    # robots 2 and 3 missed every deadline for those 10 s).
    healthy_missed = [
        ln for ln in procs.out["observer"].lines if ln in ("event deadline_missed 2", "event deadline_missed 3")
    ]
    assert len(healthy_missed) <= 2, healthy_missed
    # Noticed by the liveliness lease, by the world's own clock (how long it had not heard from
    # the robot when its token went): not at once (no FIN/RST crossed the cut link), and well
    # before the 10 s TCP linger a close would wait. Not the test's clock: on a loaded machine
    # the observer's line may come late.
    _, robot, silent_ms, _, detail = lost.split()
    assert int(robot) in (0, 1) and detail == "liveliness", lost
    assert 0.3 * LEASE_MS <= float(silent_ms) <= 5 * LEASE_MS, lost
    for robot in (2, 3):
        agent = procs.procs[f"agent{robot}"]
        agent.wait(15)
        assert agent.returncode == 0, procs.err[f"agent{robot}"].text()
