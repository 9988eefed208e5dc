"""Issue 11's defects, each reproduced by a test: forged messages, dead worlds, failing logs, orphans, signals.

Real processes and real Zenoh on loopback where the defect lived between
processes (the forged `run_finished`, the forged feedback burst, the killed
orchestrator); in process where the same code decides (the log that cannot be
written, the killed world in memory).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import msgspec
import pytest
from _attack import run_attacked
from test_distributed import events

from pvfh_swarm.analysis.reading import read_run
from pvfh_swarm.config.faults import WORLD, FaultPlan, KillPlan
from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.orchestrator.log.reader import read_log
from pvfh_swarm.orchestrator.runner import InProc, Zenoh, run
from pvfh_swarm.orchestrator.runs import OnTick, failed_result
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import encode
from pvfh_swarm.protocol.messages import Event, Feedback, RunResult, Tick
from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, free_tcp_port

pytestmark = [pytest.mark.usefixtures("no_leftover_processes"), pytest.mark.timeout(240)]

NEVER = ("coverage.target_ratio=1.0",)


def spec(run_id: str, robots: int, max_steps: int, **kw: object) -> RunConfig:
    return RunConfig.from_scenario(
        "sim2",
        run_id=run_id,
        robots=robots,
        max_steps=max_steps,
        seed=3,
        overrides=NEVER,
        **kw,  # type: ignore[arg-type]
    )


def run_distributed(
    config: RunConfig, path: Path, listen: str | None = None, on_tick: OnTick | None = None
) -> RunResult:
    return run(config, Zenoh(listen=listen), path, on_tick=on_tick)


def run_logged(config: RunConfig, path: Path, on_tick: OnTick | None = None) -> RunResult:
    return run(config, InProc(), path, on_tick=on_tick)


def test_a_forged_run_finished_is_not_the_result(tmp_path: Path) -> None:
    """1: a valid-looking run_finished on the bus (success at step 5) neither ends the run nor becomes its result."""
    endpoint, run = f"tcp/127.0.0.1:{free_tcp_port()}", "forged-end"
    s = spec(run, 4, 300)  # long enough that the forged event lands mid-run
    fake = msgspec.structs.replace(
        failed_result(s, scenario_of(s), "x"), success=True, steps=5, steps_run=5, failed=None
    )

    def forge(bus: ZenohBus, tick: Tick) -> bool:
        if tick.step < 5:
            return False
        forged = encode(Event(step=tick.step, name="run_finished"))
        bus.publish(keys.world_result(run), encode(msgspec.structs.replace(fake, steps_run=tick.step)))
        bus.publish(keys.world_event(run), forged)  # what observers and the orchestrator follow
        bus.publish(keys.world_end(run), forged)  # what the agents follow
        return tick.step >= 14  # ten ticks: one forgery missed the orchestrator once in 10 runs under busy loops

    result, _ = run_attacked(s, forge, tmp_path / "f.mcap", endpoint)
    assert result.failed is None and result.steps_run == 300 and not result.success
    text = (tmp_path / "f.log").read_text()
    assert "ignored a run_finished" in text and "ignored a result" in text
    row = read_run(tmp_path / "f.mcap")[0]
    assert row.steps_run == 300 and not row.success and row.failure is None
    assert result.robots_lost == ()  # no agent took the forged event for the end


def test_a_burst_of_forged_feedback_keeps_a_robot_out_for_at_most_a_deadline(tmp_path: Path) -> None:
    """6: feedback for every future step, sent to robot 3 at once; it resynchronises to the world's repeat."""
    endpoint, run = f"tcp/127.0.0.1:{free_tcp_port()}", "forged-fb"
    # 1 s deadline, 0.5 s repeats: a robot thrown out of step is back at the repeat. 60 steps:
    # the burst lands mid-run, and a robot kept out would miss the rest within a minute.
    s = spec(run, 4, 60, step_deadline_s=1.0)

    def burst(bus: ZenohBus, tick: Tick) -> bool:
        if tick.step < 3:
            return False
        for step in range(tick.step + 1, tick.step + 400):
            fb = Feedback(
                robot=3, step=step, x=1.0, y=1.0, heading=0.0, centre_x=10.0, centre_y=10.0, executed=True, contact=None
            )
            bus.publish(keys.contact(run, 3), encode(fb))
        return True

    result, board_log = run_attacked(s, burst, tmp_path / "b.mcap", endpoint)
    assert result.failed is None and result.steps_run == 60 and result.robots_lost == ()
    text, board = (tmp_path / "b.log").read_text(), board_log.read_text()
    # The burst landed: robot 3 took forged steps, so the world dropped its answers' commands as
    # from the future, until it resynchronised to the world's repeat of the real feedback.
    assert f"dropped message on {keys.pose(run, 3)}: command for step" in text
    assert "from the future" in text and "resynchronised" in board, board[-2000:]
    # Out of step for the repeat interval (0.5 s), within the deadline: at most one miss, its.
    missed = [e for e in events(tmp_path / "b.mcap") if e.name == "deadline_missed"]
    assert result.missed_deadlines <= 1, result
    assert len(missed) == result.missed_deadlines and {e.robot for e in missed} <= {3}


def test_a_world_that_dies_at_start_fails_the_run_with_its_own_message(tmp_path: Path) -> None:
    """2: the world cannot listen (the port is taken): exit at start, its own error line, no traceback here."""
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        endpoint = f"tcp/127.0.0.1:{holder.getsockname()[1]}"
        t0 = time.monotonic()
        result = run_distributed(spec("dead-start", 2, 5), tmp_path / "d.mcap", listen=endpoint)
    assert result.failed is not None and "exited at start (code 2)" in result.failed, result.failed
    assert "cannot open the Zenoh session" in result.failed
    assert time.monotonic() - t0 < 30
    assert read_run(tmp_path / "d.mcap")[0].failure is not None


def _full_disk_at(path: Path, step: int) -> Callable[[Tick], None]:
    """An on_tick hook that, at `step`, points the log's file descriptor at /dev/full (the disk is full)."""

    def on_tick(tick: Tick) -> None:
        if tick.step != step:
            return
        for fd in os.listdir("/proc/self/fd"):
            try:
                target = os.readlink(f"/proc/self/fd/{fd}")
            except OSError:
                continue
            if target == str(path):
                full = os.open("/dev/full", os.O_WRONLY)
                os.dup2(full, int(fd))
                os.close(full)

    return on_tick


@pytest.mark.parametrize("mode", ["inproc", "zenoh"])
def test_a_log_that_cannot_be_written_ends_the_run_at_once(tmp_path: Path, mode: str) -> None:
    """7: the disk fills mid-run: the run fails with the cause, every node stops, what was written stays readable."""
    path = tmp_path / "full.mcap"
    s = spec("full", 3, 100_000)
    hook = _full_disk_at(path, 20)
    t0 = time.monotonic()
    result = run_logged(s, path, hook) if mode == "inproc" else run_distributed(s, path, on_tick=hook)
    assert result.failed is not None and "cannot be written" in result.failed and "No space left" in result.failed
    assert 20 <= result.steps_run < 1000 and time.monotonic() - t0 < 60
    log = read_log(path)
    assert log.truncated and log.messages  # the complete chunks before the failure


def test_sigkill_of_the_orchestrator_leaves_no_orphans(tmp_path: Path) -> None:
    """8: the world ends the run when the recorder's token goes; the agents follow the world."""
    run = "orphans"
    argv = [sys.executable, "-m", "pvfh_swarm.orchestrator.cli", "--robots", "3", "--max-steps", "100000"]
    argv += ["--set", NEVER[0], "--out", str(tmp_path), "--run-id", run, "--no-progress"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = tmp_path / f"{run}.log"
    deadline = time.monotonic() + 60
    while not (log.exists() and "run started" in log.read_text()) and time.monotonic() < deadline:
        time.sleep(0.05)  # polling the run's log for its start, bounded
    assert log.exists() and "run started" in log.read_text(), "the run never started"
    ours = [pid for pid in _run_processes(run) if pid != proc.pid]
    assert len(ours) == 4, ours  # the world and three agents
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 30  # the world's step deadline and linger, then the agents' notice
    while _run_processes(run) and time.monotonic() < deadline:
        time.sleep(0.1)  # polling /proc, bounded
    left = _run_processes(run)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, f"orphans: {left}"


def _run_processes(run: str) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmd = (entry / "cmdline").read_bytes().split(b"\0")
                state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            ours = f"--run-id={run}".encode() in cmd or (run.encode() in cmd and b"--run-id" in cmd)
            if ours and state != "Z" and int(entry.name) != os.getpid():  # the children get --run-id=ID
                out.append(int(entry.name))
    return out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_inproc_on_a_signal_exits_1_with_a_failed_line(tmp_path: Path, sig: signal.Signals) -> None:
    """9: --inproc stops like the distributed runtime does: exit 1, a FAILED line, a readable log."""
    argv = [sys.executable, "-m", "pvfh_swarm.orchestrator.cli", "--inproc", "--max-steps", "1000000"]
    argv += ["--set", NEVER[0], "--out", str(tmp_path), "--run-id", "sig", "--no-progress"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        mcap = tmp_path / "sig.mcap"
        while not (mcap.exists() and mcap.stat().st_size > 64 * 1024) and time.monotonic() < deadline:
            time.sleep(0.05)  # polling the log's growth (the run is under way), bounded
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, err
    assert f"FAILED (interrupted by {sig.name})" in out
    assert read_log(tmp_path / "sig.mcap").messages


def test_chaos_is_reproducible_and_the_same_in_both_modes(tmp_path: Path) -> None:
    """5: chaos kills are drawn from the seed by step: same seed, same losses, same result, in memory and over Zenoh."""
    plan = FaultPlan(chaos_rate=0.02)
    a = spec("chaos-a", 6, 60, faults=plan)
    first = run_logged(a, tmp_path / "a1.mcap")
    again = run_logged(a, tmp_path / "a2.mcap")
    over_zenoh = run_distributed(a.replace(run_id="chaos-b"), tmp_path / "b.mcap")
    assert first.robots_lost, "the seed was meant to lose robots"
    for other in (again, over_zenoh):
        assert (other.robots_lost, other.final_coverage, other.steps_run) == (
            first.robots_lost,
            first.final_coverage,
            first.steps_run,
        )
    lost = [[(e.step, e.robot) for e in events(p) if e.name == "robot_lost"] for p in tmp_path.glob("*.mcap")]
    assert lost[0] == lost[1] == lost[2]


def test_a_killed_world_is_a_failed_run_for_the_analyser(tmp_path: Path) -> None:
    """3: --kill world@5, in memory: the run fails, and pvfh-analyze counts it as failed, not as a 0% run."""
    s = spec("wk", 3, 50, faults=FaultPlan(kills=(KillPlan(WORLD, 5),)))
    result = run_logged(s, tmp_path / "wk.mcap")
    assert result.failed == "the world was killed at step 5 (--kill world@5)"
    row = read_run(tmp_path / "wk.mcap")[0]
    assert row.failed and row.failure == result.failed
    assert [e.name for e in events(tmp_path / "wk.mcap")].count("world_killed") == 1
