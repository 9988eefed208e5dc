"""The distributed runtime for real: a world process, agent processes, Zenoh on loopback.

The equivalence tests are the proof that the distributed runtime is the model:
the same scenario, policy and seed give the same trajectories and step counts
over Zenoh as in one process, with no deadline missed.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

import msgpack
import pytest
from _attack import run_attacked

from pvfh_swarm.config.faults import FaultPlan, KillPlan
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator import runner
from pvfh_swarm.orchestrator.log.reader import read_log
from pvfh_swarm.orchestrator.observer import RunObserver
from pvfh_swarm.orchestrator.runner import InProc, Zenoh
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import DecodeError, decode, encode
from pvfh_swarm.protocol.messages import (
    PROTOCOL_VERSION,
    Answer,
    Command,
    Event,
    Feedback,
    Message,
    Pose,
    RunResult,
    Tick,
)
from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, free_tcp_port, zenoh_config

pytestmark = [pytest.mark.usefixtures("no_leftover_processes"), pytest.mark.timeout(240)]


def spec(scenario: str, policy: str, seed: int, run_id: str, **kw: object) -> RunConfig:
    """A run of a shipped scenario (the tests' run records are `RunConfig.from_scenario`'s)."""
    return RunConfig.from_scenario(scenario, run_id=run_id, policy=policy, seed=seed, **kw)  # type: ignore[arg-type]


def answer(robot: int, step: int, distance: float = 1.0) -> Answer:
    """Robot `robot`'s answer to the feedback of `step`: a pose and a move for step + 1."""
    return Answer(robot=robot, step=step, x=1.0, y=1.0, heading=0.0, move_heading=0.0, distance=distance, avoid=False)


def decoded(path: Path) -> Iterator[tuple[str, Message]]:
    """Every decodable message of a log (hostile payloads are recorded too, and skipped)."""
    log = read_log(path)
    assert not log.truncated, log.error
    for rec in log.messages:
        try:
            yield rec.topic, decode(rec.payload)
        except DecodeError:
            continue


def trajectories(path: Path) -> dict[str, list[object]]:
    """Per key, the decoded answer/feedback/tick sequence of a log."""
    out: dict[str, list[object]] = defaultdict(list)
    for topic, msg in decoded(path):
        if isinstance(msg, Answer | Feedback | Tick):
            # keys differ only by run id: normalise it away
            out[topic.split("/", 2)[2]].append(msg)
    return out


def events(path: Path) -> list[Event]:
    return [m for _, m in decoded(path) if isinstance(m, Event)]


@pytest.mark.parametrize(
    ("scenario", "policy", "seed", "max_steps"),
    [("sim2", "pvfh", 3, 80), ("sim1", "vfh", 4, None), ("sec3", "stress", 5, 60)],
)
def test_distributed_run_equals_inproc_run(
    tmp_path: Path, scenario: str, policy: str, seed: int, max_steps: int | None
) -> None:
    """One run record, both transports, through the one runner: the same run, message for message."""
    config = spec(scenario, policy, seed, "eq", max_steps=max_steps)
    ra = runner.run(config, InProc(), tmp_path / "a.mcap")
    rb = runner.run(config, Zenoh(), tmp_path / "b.mcap")
    assert ra == rb
    assert rb.failed is None
    assert rb.missed_deadlines == 0
    assert not [e for e in events(tmp_path / "b.mcap") if e.name == "deadline_missed"]
    assert (ra.steps, ra.steps_run, ra.success, ra.robot_steps) == (rb.steps, rb.steps_run, rb.success, rb.robot_steps)
    assert ra.final_coverage == rb.final_coverage
    ta, tb = trajectories(tmp_path / "a.mcap"), trajectories(tmp_path / "b.mcap")
    assert ta.keys() == tb.keys()
    for key in ta:
        # message for message; a repeated feedback (at-least-once delivery) may
        # appear twice in the distributed log, so compare the distinct sequence
        dedup = [m for i, m in enumerate(tb[key]) if i == 0 or m != tb[key][i - 1]]
        assert ta[key] == dedup, key


def test_malformed_payloads_are_dropped_and_the_run_is_unchanged(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    run = "hostile"
    b = spec("sim2", "pvfh", 7, run, max_steps=40)
    ra = runner.run(b, InProc(), tmp_path / "a.mcap")
    garbage = [
        b"",
        b"\xc1",  # never valid msgpack
        b"\x93\x01\x02",  # truncated array
        msgpack.packb({"v": PROTOCOL_VERSION, "k": "answer"}),  # missing fields
        msgpack.packb({"v": 99, "k": "answer", "robot": 0}),  # unknown version
        msgpack.packb({"v": PROTOCOL_VERSION, "k": "teleport", "robot": 0}),  # unknown kind
        encode(answer(1, 1)),  # robot 1's answer on robot 0's keys
        encode(Pose(robot=0, step=1, x=1.0, y=1.0, heading=0.0)),  # a pose alone (protocol 3)
        encode(Command(robot=0, step=2, heading=0.0, distance=1.0, avoid=False)),  # a command alone (protocol 3)
        encode(answer(0, 10**6)),  # far future
        encode(answer(0, 0, distance=1e9)),  # too far
        msgpack.packb({**msgpack.unpackb(encode(answer(0, 0))), "move_heading": float("nan")}),
        b"\x00" * 2_000_000,  # over the size limit
    ]
    targets = [keys.command(run, 0), keys.pose(run, 0), keys.robot_event(run, 0), keys.pose(run, 999)]
    sent = [0]

    def inject(bus: ZenohBus, _tick: Tick) -> bool:  # at the first tick, with the run going on
        for _ in range(3):
            for key in targets:
                for g in garbage:
                    bus.publish(key, g)
                    sent[0] += 1
        return True

    # its last robot started by the injector once it is on the bus: a 40-step run cannot be over before it
    rb, _ = run_attacked(b, inject, tmp_path / "b.mcap", endpoint)
    assert sent[0] == 3 * len(targets) * len(garbage), "the garbage never went out whole"
    assert rb.failed is None and rb.missed_deadlines == 0
    drops = [e for e in events(tmp_path / "b.mcap") if e.name == "message_dropped"]
    assert drops, "no message_dropped event"
    log_text = (tmp_path / "b.log").read_text()
    assert "dropped message on" in log_text
    assert (ra.steps_run, ra.final_coverage) == (rb.steps_run, rb.final_coverage)


@pytest.mark.parametrize("respawn", [False, True])
def test_planned_losses_are_the_same_in_both_modes(tmp_path: Path, respawn: bool) -> None:
    """A killed (and respawned) robot: same losses at the same steps, same messages, over Zenoh as in memory."""
    plan = FaultPlan(kills=(KillPlan(robot=2, step=10),), respawn=respawn)
    a = spec("sim2", "pvfh", 2, "ki", robots=4, max_steps=40, overrides=["coverage.target_ratio=1.0"], faults=plan)
    ra = runner.run(a, InProc(), tmp_path / "a.mcap")
    rb = runner.run(a, Zenoh(), tmp_path / "b.mcap")
    assert rb.failed is None and ra.failed is None
    assert ra.robots_lost == rb.robots_lost == (2,)
    assert (ra.final_coverage, ra.steps_run) == (rb.final_coverage, rb.steps_run)
    for path in (tmp_path / "a.mcap", tmp_path / "b.mcap"):
        evs = events(path)
        assert [(e.step, e.robot) for e in evs if e.name == "robot_lost"] == [(10, 2)]
        assert [(e.step, e.robot) for e in evs if e.name == "robot_killed"] == [(10, 2)]
        assert [(e.step, e.robot) for e in evs if e.name == "robot_respawned"] == ([(10, 2)] if respawn else [])
    ta, tb = trajectories(tmp_path / "a.mcap"), trajectories(tmp_path / "b.mcap")
    assert ta.keys() == tb.keys()
    for key in ta:
        dedup = [m for i, m in enumerate(tb[key]) if i == 0 or m != tb[key][i - 1]]
        assert ta[key] == dedup, key
    last = max(p.step for p in ta["robot/2/pose"])  # type: ignore[attr-defined]
    assert last == (40 if respawn else 9)


def test_late_joiner_is_waited_for(tmp_path: Path) -> None:
    """The world waits, through liveliness, for an agent that starts late (here: by hand)."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    run = "late"
    b = spec("sim1", "pvfh", 1, run, max_steps=5)
    procs: list[subprocess.Popen[bytes]] = []

    def start_late() -> None:
        with ZenohBus(zenoh_config("client", connect=[endpoint], connect_timeout_ms=30_000)) as bus:
            world_up = threading.Event()
            bus.watch_tokens(keys.alive_world(run), lambda _k: world_up.set(), lambda _k: None)
            if not world_up.wait(60):
                return
        time.sleep(1.0)  # deliberately late: the world must wait, not start without it
        argv = [sys.executable, "-m", "pvfh_swarm.agent.cli", "--id", "0", "--connect", endpoint, "--run-id", run]
        procs.append(subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))

    t = threading.Thread(target=start_late, daemon=True)
    t.start()
    try:
        rb = runner.run(b, Zenoh(listen=endpoint, boards=1), tmp_path / "b.mcap")
        t.join(30)
        assert procs, "the late agent was never started"
        assert procs[0].wait(30) == 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert rb.failed is None and rb.steps_run >= 1
    joined = [e for e in events(tmp_path / "b.mcap") if e.name == "robot_joined"]
    assert [e.robot for e in joined] == [0]


def test_the_observer_waits_for_final_answers_the_finishing_event_overtook() -> None:
    # the world's router runs the world's callback on the last answer (which
    # publishes run_finished) before it forwards that answer to the recorder
    run = "overtaken"
    got: list[str] = []
    observer = RunObserver(run, lambda key, _p, _ns: got.append(key), robots=2)
    end = Event(step=7, name="run_finished", value=2.0)
    result = RunResult(
        run_id=run, scenario="sim2", policy="pvfh", seed=1, measure="coverage", success=False, steps=None,
        robot_steps={}, final_coverage=0.1, steps_run=7, robots=2,
    )  # fmt: skip
    observer.on_sample(keys.pose(run, 0), encode(answer(0, 7)))
    observer.on_sample(keys.world_result(run), encode(result))
    observer.on_sample(keys.world_event(run), encode(end))
    assert observer.wait_final(result, 1.0) == end
    assert not observer.wait_answers(8, 2, 0.05)  # robot 1's answer is still on its way
    late = encode(answer(1, 7))
    timer = threading.Timer(0.1, observer.on_sample, (keys.pose(run, 1), late))
    timer.start()
    try:
        assert observer.wait_answers(8, 2, 10.0)
    finally:
        timer.join()
    assert got[-1] == keys.pose(run, 1)
    # an answer for a robot outside the run is recorded, never counted; a protocol-3 command neither
    observer.on_sample(keys.pose(run, 5), encode(answer(5, 7)))
    observer.on_sample(keys.command(run, 0), encode(Command(robot=0, step=9, heading=0.0, distance=1.0, avoid=False)))
    assert not observer.wait_answers(8, 3, 0.05)
    assert observer.wait_answers(8, 2, 0.05)


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(240)
def test_a_signal_while_the_run_winds_down_reports_it_interrupted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a SIGINT after the world printed its result used to be swallowed (the run reported success),
    # so a sweep interrupted then went on and exited 0
    import os
    import signal

    from pvfh_swarm.orchestrator import distributed

    close = distributed._Run.close

    def close_after_a_signal(self: distributed._Run) -> None:
        os.kill(os.getpid(), signal.SIGINT)  # caught by the run's own handler: it only notes it
        close(self)

    monkeypatch.setattr(distributed._Run, "close", close_after_a_signal)
    config = RunConfig.from_scenario("sim2", run_id="wind-down", robots=2, max_steps=3)
    result = runner.run(config, Zenoh(), tmp_path)
    assert result.failed == "interrupted by SIGINT"
    import pvfh_swarm

    logged = pvfh_swarm.read_log(str(tmp_path / "wind-down.mcap"))
    assert logged.result is not None and logged.result.failed == "interrupted by SIGINT"
