"""Real processes of a router mesh for the tests: the world (embedding R0), `pvfh-router`s, agents, an observer.

Every process runs on loopback, or inside a network namespace when one is given
(`_netns_helpers.netns_argv`); `Procs.close()` kills and reaps every process it
started, by its own handle, and nothing else.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import _netns_helpers as nh
import pytest

ROOT = Path(__file__).resolve().parents[1]
LEASE_MS = 1000


class Procs:
    """Every process a test started (killed and reaped in `close`), with their output lines."""

    def __init__(self) -> None:
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self.out: dict[str, nh.Lines] = {}
        self.err: dict[str, nh.Lines] = {}

    def start(self, name: str, argv: Sequence[str], netns: str | None = None) -> subprocess.Popen[str]:
        proc = subprocess.Popen(
            nh.netns_argv(netns, argv) if netns else list(argv),
            cwd=ROOT,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.procs[name] = proc
        self.out[name] = nh.Lines(proc.stdout)
        self.err[name] = nh.Lines(proc.stderr)
        return proc

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()
        for proc in self.procs.values():
            proc.wait(timeout=10)
        for lines in (*self.out.values(), *self.err.values()):
            lines.join()
        for proc in self.procs.values():
            for stream in (proc.stdout, proc.stderr):
                if stream is not None:
                    stream.close()

    def last_words(self, observer: nh.Lines | None) -> str:
        """The observer's and the world's last lines, and the last line of each process that ended."""
        ended = [
            f"{name} exited {proc.returncode}: {(self.err[name].text().strip().splitlines() or [''])[-1]}"
            for name, proc in self.procs.items()
            if proc.poll() is not None
        ]
        world = self.err["world"].text()[-2500:] if "world" in self.err else ""
        seen = observer.text()[-1500:] if observer is not None else "(none)"
        return "\n".join(["[observer]", seen, "[world stderr]", world, "[ended]", *ended])

    def text(self, name: str) -> str:
        return f"[{name} stdout]\n{self.out[name].text()}\n[{name} stderr]\n{self.err[name].text()}"


def start_world(
    procs: Procs, run: str, robots: int, max_steps: int, listen: str, netns: str | None = None, *extra: str
) -> None:
    """The world for `run`, its embedded router (R0) on `listen`; returns once it waits for robots."""
    argv = [sys.executable, "-m", "pvfh_swarm.world.cli", "--run-id", run, "--scenario", "sim2"]
    argv += ["--robots", str(robots), "--max-steps", str(max_steps), "--set", "coverage.target_ratio=0.99"]
    argv += ["--listen", listen, "--lease-ms", str(LEASE_MS), "--join-timeout", "60", *extra]
    procs.start("world", argv, netns)
    if procs.err["world"].wait(lambda line: "waiting for robots" in line, 60) is None:
        pytest.fail(f"the world did not come up:\n{procs.text('world')}")


def start_router(
    procs: Procs, name: str, run: str, listen: str, connect: Sequence[str], netns: str | None = None, *extra: str
) -> str:
    """`pvfh-router NAME` on `listen`, meshed to `connect`; its Zenoh id once it is up."""
    argv = [sys.executable, "-m", "pvfh_swarm.protocol.transports.router", "--name", name, "--run-id", run]
    argv += ["--listen", listen, "--lease-ms", str(LEASE_MS), *extra]
    if connect:
        argv += ["--connect", ",".join(connect)]
    procs.start(name, argv, netns)
    up = procs.out[name].wait(lambda line: line.startswith(f"router {name} up"), 30)
    if up is None:
        pytest.fail(f"router {name} did not come up:\n{procs.text(name)}")
    match = re.search(r"\(zid ([0-9a-f]+)\)", up)
    assert match is not None, up
    return match.group(1)


def start_agent(
    procs: Procs, robot: int, run: str, connect: Sequence[str], netns: str | None = None, *extra: str
) -> None:
    argv = [sys.executable, "-m", "pvfh_swarm.agent.cli", "--id", str(robot), "--run-id", run]
    argv += ["--connect", ",".join(connect), "--lease-ms", str(LEASE_MS), "--join-timeout", "60"]
    argv += ["--connect-timeout", "30", *extra]
    procs.start(f"agent{robot}", argv, netns)


def start_observer(procs: Procs, run: str, connect: str, netns: str | None = None) -> nh.Lines:
    """A plain Zenoh client printing steps, world events and tokens (`_netns_helpers.observe`)."""
    argv = [sys.executable, str(Path(nh.__file__)), "observe", "--connect", connect, "--run-id", run]
    procs.start("observer", argv, netns)
    assert procs.out["observer"].wait(lambda line: line == "observing", 30), procs.text("observer")
    return procs.out["observer"]


def wait_step(procs: Procs, lines: nh.Lines, step: int, timeout_s: float) -> None:
    """Until `lines` (an observer's) show step `step`; else fails with what the processes last said."""
    if lines.wait(lambda line: line.startswith("step ") and int(line.split()[1]) >= step, timeout_s) is None:
        pytest.fail(f"step {step} not seen within {timeout_s} s:\n{procs.last_words(lines)}")


def world_result(procs: Procs, timeout_s: float) -> dict[str, object]:
    """The result the world printed; fails the test unless it exited 0."""
    world = procs.procs["world"]
    try:
        world.wait(timeout_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the world did not finish in {timeout_s} s:\n{procs.text('world')[-3000:]}")
    procs.out["world"].join()
    assert world.returncode == 0, f"{procs.text('world')}\n{procs.last_words(procs.out.get('observer'))}"
    lines = [line for line in procs.out["world"].lines if line.startswith("{")]
    assert lines, procs.text("world")
    result: dict[str, object] = json.loads(lines[-1])
    return result
