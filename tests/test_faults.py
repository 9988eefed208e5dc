"""Faults for real: SIGKILLed agents and worlds, respawns, a SIGTERMed orchestrator."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pvfh_swarm.config.faults import NO_FAULTS, WORLD, FaultPlan, KillPlan
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.log.reader import read_log
from pvfh_swarm.orchestrator.runner import InProc, Zenoh, run
from pvfh_swarm.protocol.codec import DecodeError, decode
from pvfh_swarm.protocol.messages import Event, RunResult

pytestmark = [pytest.mark.usefixtures("no_leftover_processes"), pytest.mark.timeout(240)]


def spec(
    run_id: str, robots: int, max_steps: int, overrides: tuple[str, ...] = (), faults: FaultPlan = NO_FAULTS
) -> RunConfig:
    return RunConfig.from_scenario(
        "sim2", run_id=run_id, robots=robots, max_steps=max_steps, overrides=overrides, seed=3, faults=faults
    )


def run_distributed(config: RunConfig, path: Path, transport: Zenoh | None = None) -> RunResult:
    return run(config, transport or Zenoh(), path)


def events(path: Path) -> list[tuple[int, Event]]:
    out = []
    for r in read_log(path).messages:
        try:
            m = decode(r.payload)
        except DecodeError:
            continue
        if isinstance(m, Event):
            out.append((r.log_time_ns, m))
    return out


def _stat(pid: int) -> list[str]:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()


def _zombie(pid: int) -> bool:
    try:
        return _stat(pid)[0] == "Z"
    except OSError:
        return True


def children_of(parent: int) -> list[int]:
    """Live processes whose parent is `parent`."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                st = _stat(int(entry.name))
            except OSError:
                continue
            if int(st[1]) == parent and st[0] != "Z":
                out.append(int(entry.name))
    return out


def test_two_kills_are_two_losses_and_the_run_finishes(tmp_path: Path) -> None:
    faults = FaultPlan(kills=(KillPlan(3, 20), KillPlan(7, 60)))
    r = run_distributed(spec("kills", 10, 100, ("coverage.target_ratio=1.0",), faults), tmp_path / "k.mcap")
    assert r.failed is None and r.steps_run == 100
    assert sorted(r.robots_lost) == [3, 7]
    evs = events(tmp_path / "k.mcap")
    killed = {m.robot: t for t, m in evs if m.name == "robot_killed"}
    lost = {m.robot: (t, m) for t, m in evs if m.name == "robot_lost"}
    assert killed.keys() == lost.keys() == {3, 7}
    for robot, (t, m) in lost.items():
        # the world applies a planned loss at its step; the orchestrator then kills the process
        kill_ms = (killed[robot] - t) / 1e6
        assert 0 <= kill_ms < 2000, f"robot {robot}: {kill_ms:.1f} ms from robot_lost to SIGKILL"
        assert m.step == {3: 20, 7: 60}[robot] and m.detail.startswith("fault injection")
    assert [m for _, m in evs if m.name == "robot_exited"] == []  # killed on purpose: not news to the world


@pytest.mark.parametrize(
    "transport",
    [Zenoh(), Zenoh(secure=True), Zenoh(sites=2, lease_ms=60_000)],
    ids=["plain", "secure", "two-sites-long-lease"],
)
def test_an_agent_killed_from_outside_is_lost_at_once(tmp_path: Path, transport: Zenoh) -> None:
    """An unplanned death (SIGKILL by someone else): the orchestrator sees its child end and tells the world
    (`robot_exited`, which the recorder's user may publish under `--secure`), which loses it at once instead
    of waiting out the token's grace (one lease: a minute in the mesh case, where robot 1 is on the second
    site's router and a lost token alone could be a failover)."""
    import threading

    s = spec("outside", 3, 3000, ("coverage.target_ratio=1.0",))  # long enough that the kill lands first
    box: list[object] = []
    path = tmp_path / "o.mcap"
    t = threading.Thread(target=lambda: box.append(run_distributed(s, path, transport)), daemon=True)
    t.start()
    deadline = time.monotonic() + 60
    victim = None
    while victim is None and time.monotonic() < deadline:
        for pid in children_of(os.getpid()):
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"pvfh_swarm.agent.cli" in cmd and cmd[cmd.index(b"--id") + 1] == b"1":
                victim = pid
        time.sleep(0.05)  # polling /proc for the process, bounded by the deadline
    assert victim is not None, "agent 1 never started"
    log = tmp_path / "o.log"
    while "run started" not in log.read_text() and time.monotonic() < deadline:
        time.sleep(0.05)  # polling a file for a condition, bounded by the deadline
    os.kill(victim, signal.SIGKILL)
    t.join(120)
    assert box and box[0].failed is None  # type: ignore[attr-defined]
    evs = [m for _, m in events(tmp_path / "o.mcap")]
    lost = [m for m in evs if m.name == "robot_lost"]
    assert [(m.robot, m.detail) for m in lost] == [(1, "exited: agent process killed by SIGKILL")]
    assert 0 <= lost[0].value < 2000
    (exited,) = [m for m in evs if m.name == "robot_exited"]  # the orchestrator's report is in the log
    assert exited.robot == 1 and exited.step <= lost[0].step


def test_respawned_robot_rejoins_at_its_last_pose(tmp_path: Path) -> None:
    # the world waits at the next step for the new process: a short run is enough
    faults = FaultPlan(kills=(KillPlan(1, 5),), respawn=True)
    r = run_distributed(spec("respawn", 3, 20, ("coverage.target_ratio=1.0",), faults), tmp_path / "r.mcap")
    assert r.failed is None
    names = [(m.name, m.robot) for _, m in events(tmp_path / "r.mcap")]
    assert ("robot_killed", 1) in names and ("robot_lost", 1) in names and ("robot_respawned", 1) in names
    assert r.robots_lost == (1,)


def test_world_death_fails_the_run_and_agents_exit(tmp_path: Path) -> None:
    t0 = time.monotonic()
    s = spec("wdeath", 3, 100_000, ("coverage.target_ratio=1.0",), FaultPlan(kills=(KillPlan(WORLD, 10),)))
    r = run_distributed(s, tmp_path / "w.mcap")
    assert r.failed is not None and r.failed.startswith("the world was killed at step 10")
    assert time.monotonic() - t0 < 60
    log = read_log(tmp_path / "w.mcap")
    assert not log.truncated and log.messages
    text = (tmp_path / "w.log").read_text()
    assert text.count("the world disappeared") == 3, text[-2000:]
    assert last_tick(tmp_path / "w.mcap") == 10 == r.steps_run


def last_tick(path: Path) -> int:
    ticks = [m.step for m in (decode(r.payload) for r in read_log(path).messages if r.topic.endswith("/world/step"))]
    return max(t for t in ticks if isinstance(t, int))


@pytest.mark.parametrize("transport", ["inproc", "zenoh"])
def test_kill_world_at_30_ends_the_log_at_step_30(tmp_path: Path, transport: str) -> None:
    """The world is told its own death: it stops dead at step 30, and the result says so truly."""
    argv = [sys.executable, "-m", "pvfh_swarm.orchestrator.cli", "--robots", "5", "--kill", "world@30"]
    argv += ["--set", "coverage.target_ratio=1.0", "--out", str(tmp_path), "--run-id", "wk", "--json"]
    done = subprocess.run(
        [*argv, *(["--inproc"] if transport == "inproc" else [])], capture_output=True, text=True, timeout=180
    )
    assert done.returncode == 1, done.stderr
    row = json.loads(done.stdout.strip().splitlines()[-1])
    assert row["failed"] == "the world was killed at step 30 (--kill world@30)" and row["steps_run"] == 30
    assert last_tick(tmp_path / "wk.mcap") == 30
    feedback_steps = [
        m.step
        for m in (decode(r.payload) for r in read_log(tmp_path / "wk.mcap").messages if r.topic.endswith("/contact"))
    ]
    assert max(feedback_steps) == 30  # no feedback for a step the world never resolved


def test_a_planned_robot_loss_lands_at_its_step_in_both_transports(tmp_path: Path) -> None:
    config = spec("rk", 4, 30, ("coverage.target_ratio=1.0",), FaultPlan(kills=(KillPlan(1, 12),)))
    for transport, name in ((InProc(), "a.mcap"), (Zenoh(), "b.mcap")):
        r = run(config, transport, tmp_path / name)
        assert r.failed is None and r.robots_lost == (1,)
        lost = [(e.step, e.robot) for _, e in events(tmp_path / name) if e.name == "robot_lost"]
        assert lost == [(12, 1)]
        poses = [decode(x.payload) for x in read_log(tmp_path / name).messages if x.topic.endswith("robot/1/pose")]
        assert max(p.step for p in poses) == 11  # type: ignore[union-attr]


def test_sigterm_to_the_orchestrator_stops_every_child_and_keeps_the_log(tmp_path: Path) -> None:
    argv = [
        sys.executable,
        "-m",
        "pvfh_swarm.orchestrator.cli",
        "--robots",
        "3",
        "--max-steps",
        "100000",
        "--set",
        "coverage.target_ratio=1.0",
        "--out",
        str(tmp_path),
        "--no-progress",
    ]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        logs: list[Path] = []
        while time.monotonic() < deadline:
            logs = list(tmp_path.glob("*.log"))
            if logs and "robot 2 joined" in logs[0].read_text():
                break
            time.sleep(0.05)  # polling a file for a condition, bounded by the deadline
        assert logs, "the run never started"
        kids = children_of(proc.pid)
        assert len(kids) == 4, kids  # the world and three agents
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, err
    assert "interrupted by SIGTERM" in out
    mcap = next(tmp_path.glob("*.mcap"))
    log = read_log(mcap)
    assert log.messages and not log.truncated
    survivors = [pid for pid in kids if Path(f"/proc/{pid}").exists() and not _zombie(pid)]
    for pid in survivors:
        os.kill(pid, signal.SIGKILL)
    assert not survivors, f"children outlived the orchestrator: {survivors}"


def test_result_json_on_stdout(tmp_path: Path) -> None:
    argv = [
        sys.executable,
        "-m",
        "pvfh_swarm.orchestrator.cli",
        "--robots",
        "2",
        "--max-steps",
        "5",
        "--json",
        "--out",
        str(tmp_path),
    ]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    row = json.loads(done.stdout.strip().splitlines()[-1])
    assert row["steps_run"] == 5 and row["robots"] == 2 and Path(row["log"]).exists()


class _Published:
    """A bus that only keeps what is published (what `_report_exit` needs of one)."""

    closed = False

    def __init__(self) -> None:
        self.sent: list[tuple[str, Event]] = []

    def publish(self, key: str, payload: bytes) -> None:
        message = decode(payload)
        assert isinstance(message, Event)
        self.sent.append((key, message))


def test_an_agent_the_worlds_end_stopped_is_no_news_even_when_it_ends_before_the_end_is_heard() -> None:
    """An agent stops on the world's end (exit 0, or 1 for run_failed) and can end before this process has
    taken the same end off the bus: it was reported as `robot_exited`, after run_finished, in the log
    (a CI run under load). A SIGKILL is news at once; an exit 0 that no end follows, after the wait."""
    import threading

    from pvfh_swarm.orchestrator.distributed import END_NEWS_WAIT_S, _Run
    from pvfh_swarm.orchestrator.observer import RunObserver
    from pvfh_swarm.protocol import keys
    from pvfh_swarm.protocol.codec import encode

    def reporter() -> tuple[_Run, _Published, RunObserver]:
        run = object.__new__(_Run)
        run.spec, run.stop = spec("exits", 3, 10), []
        run.bus, run.observer = _Published(), RunObserver("exits", robots=3)  # type: ignore[assignment]
        return run, run.bus, run.observer  # type: ignore[return-value]

    end = encode(Event(step=10, name="run_finished", value=3.0))
    run, bus, observer = reporter()
    later = threading.Timer(0.3, observer.on_sample, (keys.world_event("exits"), end))
    later.start()
    t0 = time.monotonic()
    run._report_exit(0, "exit code 0")  # the end is heard 0.3 s after the agent's exit
    later.join()
    assert bus.sent == [] and 0.25 < time.monotonic() - t0 < END_NEWS_WAIT_S
    run._report_exit(2, "killed by SIGKILL")  # after the end: nobody's news
    assert bus.sent == []

    run, bus, observer = reporter()
    t0 = time.monotonic()
    run._report_exit(1, "killed by SIGKILL")
    assert time.monotonic() - t0 < 0.5 * END_NEWS_WAIT_S  # a kill is not an end: at once
    run._report_exit(0, "exit code 0")  # no end follows: e.g. a SIGTERM mid-run
    assert time.monotonic() - t0 >= END_NEWS_WAIT_S
    assert [(k, m.name, m.robot, m.detail) for k, m in bus.sent] == [
        (keys.orchestrator_event("exits"), "robot_exited", 1, "agent process killed by SIGKILL"),
        (keys.orchestrator_event("exits"), "robot_exited", 0, "agent process exit code 0"),
    ]
