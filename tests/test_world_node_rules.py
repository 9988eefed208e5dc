"""The world node's other rules, in virtual time: when a run starts, joins that never come, the
commands it drops and how it words them, a robot that says it is lost, planned losses and the
world's own planned death, a loss that leaves a lost robot's command behind.

The hand-written robots and the observer are tests/test_world_node.py's (`FakeRobot`, `World`);
the run is its two robots on an open 20 m field, 0.5 m east a step, a 2 s deadline. What each
test expects follows from the script alone, to the microsecond of virtual time.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import pytest
from test_world_grace import Flaky
from test_world_grace import world as grace_world
from test_world_node import DEADLINE_S, RESEND_S, RUN, SCENARIO, FakeRobot, World

from pvfh_swarm.config.faults import FAULT_DETAIL, NO_FAULTS, WORLD, FaultPlan, KillPlan
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.protocol import codec, keys
from pvfh_swarm.protocol.codec import encode
from pvfh_swarm.protocol.messages import Answer, Event
from pvfh_swarm.protocol.transports.memory import InMemoryBus, InMemoryNetwork
from pvfh_swarm.world.node import WorldNode


def world(
    robots: list[FakeRobot],
    net: InMemoryNetwork,
    *,
    max_steps: int = 3,
    faults: FaultPlan = NO_FAULTS,
    starts_at: dict[int, float] | None = None,
    observer_at: float | None = 0.0,
    observer_leaves_at: float | None = None,
    resend_after_s: float | None = RESEND_S,
    goal: str | None = None,
    deadline_s: float = DEADLINE_S,
    buses: list[InMemoryBus] | None = None,
    **node_args: float,
) -> World:
    """`test_world_node.world`, with robots that start late (`starts_at`), a late, leaving or absent
    observer, the node's default repeat interval (`resend_after_s` None), another `[goal]`; `buses`
    collects the buses it opens (a real-time network's must be closed)."""
    text = SCENARIO.format(max_steps=max_steps)
    if goal is not None:
        text = text.replace("x_m = 18.0\ny_m = 18.0\nradius_m = 1.0", goal)
    if len(robots) == 3:  # a third start, 5 m east of the second
        text = text.replace("robots = 2", "robots = 3").replace("[10.0, 5.0]]", "[10.0, 5.0], [15.0, 5.0]]")
    config = RunConfig.from_text(
        text, "open.toml", run_id=RUN, policy="none", seed=7, step_deadline_s=deadline_s, faults=faults
    )
    if resend_after_s is not None:
        node_args["resend_after_s"] = resend_after_s
    node = WorldNode(net.bus(), config, wait_for=[keys.alive_recorder(RUN)], **node_args)
    w = World(net, node, robots)
    observer = net.bus()
    if buses is not None:
        buses += [node.bus, observer]  # the robots' are theirs
    observer.subscribe(keys.world_event(RUN), lambda _k, p: w.events.append(codec.EVENT.decode(p)))
    observer.subscribe(keys.tick(RUN), lambda _k, p: w.ticks.append((observer.now(), codec.TICK.decode(p))))
    if observer_at is not None:
        token = []
        observer.call_later(observer_at, lambda: token.append(observer.declare_token(keys.alive_recorder(RUN))))
        if observer_leaves_at is not None:
            observer.call_later(observer_leaves_at, lambda: token.pop().close())
    node.open()
    for r in robots:
        at = (starts_at or {}).get(r.robot)
        if at is None:
            r.start()
        else:
            observer.call_later(at, r.start)
    return w


def test_the_run_starts_once_every_robot_has_joined_not_at_the_first() -> None:
    net = InMemoryNetwork(virtual_time=True)
    late = FakeRobot(net, 1)
    w = world([FakeRobot(net, 0), late], net, starts_at={1: 5.0})
    w.run()
    assert w.tick_time(0) == 5.0  # step 0's feedback goes out when robot 1 is there
    assert late.feedback_times(0) == [5.0]
    assert w.named("deadline_missed") == [] and w.node.missed == 0


def test_the_run_starts_once_the_observer_is_there_too() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net, observer_at=3.0)
    w.run()
    assert w.tick_time(0) == 3.0


def test_a_robot_that_never_joins_fails_the_run_after_the_default_60_s() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0)], net)  # robot 1 never comes
    w.run()
    result = w.node.result
    assert result is not None and result.failed == "join timeout: robots [1] did not join within 60.0 s"
    assert net.now() == 60.0 and w.ticks == []


def test_an_observer_that_never_comes_fails_the_run_naming_it() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net, observer_at=None, join_timeout_s=10.0)
    w.run()
    result = w.node.result
    recorder = keys.alive_recorder(RUN)
    assert result is not None and result.failed == f"join timeout: observers [{recorder!r}] did not join within 10.0 s"
    assert w.node.present()  # the robots still hold their tokens (the world process lingers for them)


@dataclass
class Offbeat(FakeRobot):
    """A robot that, with its answer to step `at`'s feedback, sends answers for the steps `at + d` too."""

    at: int = 2
    offsets: tuple[int, ...] = ()

    def _on_feedback(self, key: str, payload: bytes) -> None:
        fb = codec.FEEDBACK.decode(payload)
        if fb.step == self.at and self.bus is not None:
            for d in self.offsets:
                extra = Answer(
                    robot=self.robot, step=fb.step + d, x=fb.x, y=fb.y, heading=0.0, move_heading=0.0, distance=0.5,
                    avoid=False,
                )  # fmt: skip
                self.bus.publish(keys.pose(RUN, self.robot), encode(extra))
        super()._on_feedback(key, payload)


def dropped(w: World) -> list[str]:
    return [e.detail.split(": ", 1)[1] for e in w.named("message_dropped")]


def test_a_command_for_a_later_step_or_one_two_steps_old_is_dropped_and_said_to_be() -> None:
    net = InMemoryNetwork(virtual_time=True)
    # At step 2's feedback (the world waits for step 3) robot 1 also answers for steps 3 (step 4's
    # command: from the future), 0 (step 1's: stale) and 1 (step 2's: the step just resolved, ignored).
    w = world([FakeRobot(net, 0), Offbeat(net, 1, offsets=(1, -2, -1))], net)
    w.run()
    assert dropped(w) == [
        "command for step 4 is from the future (waiting for step 3)",
        "command for step 1 is stale (waiting for step 3)",
    ]
    assert w.node.dropped == 2 and w.node.missed == 0


@dataclass
class SaysLost(FakeRobot):
    """A robot that answers step `at`'s feedback with its own `robot_lost` event (a bad move)."""

    at: int = 1
    detail: str = "heading nan"

    def _on_feedback(self, key: str, payload: bytes) -> None:
        fb = codec.FEEDBACK.decode(payload)
        if fb.step != self.at or self.bus is None:
            super()._on_feedback(key, payload)
            return
        self.seen.append((self.bus.now(), fb.step, fb.executed, fb.x))
        ev = Event(step=fb.step, name="robot_lost", robot=self.robot, detail=self.detail)
        self.bus.publish(keys.pose(RUN, self.robot), encode(ev))


def test_a_robot_that_says_it_is_lost_is_lost_at_once_and_the_step_closes_without_waiting() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), SaysLost(net, 1, detail="x" * 600)], net)
    w.run()
    (lost,) = w.named("robot_lost")
    assert (lost.step, lost.robot, lost.value) == (1, 1, 0.0)  # 0 ms: it said so itself
    assert lost.detail == ("bad move: " + "x" * 600)[:500]
    # Robot 0 had answered step 1's feedback: step 2 closes at once, not at the deadline.
    assert w.tick_time(2) == 0.0 and w.node.missed == 0
    assert [t.live for _, t in w.ticks] == [(0, 1), (0, 1), (0,), (0,)]


def test_a_planned_loss_is_0_ms_and_named_a_fault() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net, faults=FaultPlan(kills=(KillPlan(1, 1),)))
    w.run()
    (lost,) = w.named("robot_lost")
    assert (lost.step, lost.robot, lost.value, lost.detail) == (1, 1, 0.0, f"{FAULT_DETAIL} at step 1")
    # Lost once step 1 is resolved: step 1's tick and feedback leave it out; without respawn no wait.
    assert [t.live for _, t in w.ticks] == [(0, 1), (0,), (0,), (0,)]
    assert [s for _, s, _, _ in w.robots[1].seen] == [0]
    assert w.tick_time(2) == 0.0


@pytest.mark.timeout(30)  # the defect this found re-armed a zero timer at one virtual instant: a hang, not a failure
def test_with_respawn_the_next_step_waits_the_join_timeout_for_the_replacement(
    caplog: pytest.LogCaptureFixture,
) -> None:
    net = InMemoryNetwork(virtual_time=True)
    plan = FaultPlan(kills=(KillPlan(1, 1),), respawn=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net, faults=plan, join_timeout_s=10.0)
    with caplog.at_level(logging.INFO, logger="pvfh_swarm.world"):
        w.run()  # no replacement comes: step 2 closes when the wait for it is over, 10 s after step 1
    assert w.tick_time(1) == 0.0 and w.tick_time(2) == 10.0
    assert "robot 1 was not respawned within 10.0 s" in caplog.messages
    assert w.node.missed == 0 and w.node.result is not None and w.node.result.failed is None


def test_the_world_halts_at_its_planned_step_not_before() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net, faults=FaultPlan(kills=(KillPlan(WORLD, 2),)))
    assert net.run(until=w.node.halted.is_set, max_virtual_s=600.0)
    flush(w)
    assert [t.step for _, t in w.ticks] == [0, 1, 2]
    assert w.node.result is None and not w.node.done.is_set()


def test_a_lost_robots_command_does_not_stand_in_for_a_live_robots() -> None:
    net = InMemoryNetwork(virtual_time=True)
    # Robot 1 answers step 1's feedback at once and its token goes at 0.5 s (grace 0: lost then);
    # robot 0 answers at 1.0 s. The step closes on robot 0's answer, not on robot 1's leftover one.
    gone = Flaky(net, 1, leave_s=0.5)
    w = world([FakeRobot(net, 0, late={2: 1.0}), gone], net)
    w.run()
    assert w.tick_time(2) == pytest.approx(1.0)
    assert w.named("deadline_missed") == [] and w.node.missed == 0
    assert w.ticks[2][1].live == (0,)  # lost when its token went: the node's default grace is 0


def test_by_default_feedback_is_repeated_after_half_a_second_and_the_first_step_too() -> None:
    net = InMemoryNetwork(virtual_time=True)
    quiet = FakeRobot(net, 1, silent={1})  # never answers step 0's feedback (the start)
    w = world([FakeRobot(net, 0), quiet], net, resend_after_s=None)  # the node's default repeat interval
    w.run()
    assert quiet.feedback_times(0) == pytest.approx([0.0, 0.5, 1.0, 1.5])
    assert w.node.resent == 3


def test_an_answer_resets_the_repeat_so_a_robot_answering_within_it_of_the_last_gets_none() -> None:
    net = InMemoryNetwork(virtual_time=True)
    # Step 2's answers at 0.1 and 0.55 s: robot 1's repeat would be due 0.5 s after robot 0's answer (0.6).
    slow = FakeRobot(net, 1, late={2: 0.55})
    w = world([FakeRobot(net, 0, late={2: 0.1}), slow], net)
    w.run()
    assert slow.feedback_times(1) == [0.0] and w.node.resent == 0
    assert w.tick_time(2) == pytest.approx(0.55)


def flush(w: World) -> None:
    """Deliver what the world published as it finished (the run stops when the result is set)."""
    w.net.run(max_virtual_s=0.0)


def test_run_finished_says_how_many_answers_to_the_final_feedback_came_and_run_started_is_step_0() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net)
    w.run()
    flush(w)
    (started,) = w.named("run_started")
    (finished,) = w.named("run_finished")
    assert (started.step, finished.step, finished.value) == (0, 3, 2.0)


def test_a_run_that_fails_counts_no_answers_even_after_its_final_feedback() -> None:
    net = InMemoryNetwork(virtual_time=True)
    # The final feedback (step 3) is out at 0; robot 0 answers it at once, robot 1 at 1 s; the
    # recorder leaves at 0.5 s: the run fails, and its end counts no answers (nothing to wait for).
    w = world([FakeRobot(net, 0), FakeRobot(net, 1, late={4: 1.0})], net, observer_leaves_at=0.5)
    w.run()
    flush(w)
    (failed,) = w.named("run_failed")
    assert failed.value == 0.0 and failed.detail.endswith("left: nobody records the run any more")


def test_a_stopped_run_fails_with_its_reason_and_the_event_carries_500_characters_of_it() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0, silent={2}), FakeRobot(net, 1)], net)
    net.bus().call_later(1.0, lambda: w.node.stop("x" * 600))
    w.run()
    flush(w)
    assert w.node.result is not None and w.node.result.failed == "x" * 600
    (failed,) = w.named("run_failed")
    assert failed.detail == "x" * 500 and failed.value == 0.0 and net.now() == 1.0


@pytest.mark.parametrize(
    "robot",
    [
        "\u00b2",  # a digit to str.isdigit, not to int()
        "9" * 5000,  # more digits than int() reads: ValueError
        "00",  # robot 0 spelled as no key of the run spells it
    ],
)
def test_a_robot_id_that_is_no_robot_of_the_key_layout_is_dropped_like_any_foreign_key(
    caplog: pytest.LogCaptureFixture, robot: str
) -> None:
    """`pvfh/RUN/robot/<id>/pose` and `pvfh/RUN/alive/robot/<id>` with such an id: an answer on the one is
    dropped as naming no robot of the run, the token on the other ignored; no traceback."""
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net)
    hostile = net.bus()
    answer = Answer(robot=0, step=0, x=5.0, y=5.0, heading=0.0, move_heading=0.0, distance=0.5, avoid=False)
    pose = keys.pose(RUN, 0).replace("/robot/0/", f"/robot/{robot}/")
    hostile.call_later(0.5, lambda: hostile.publish(pose, encode(answer)))
    hostile.call_later(0.6, lambda: hostile.declare_token(keys.alive_robot(RUN, 0).replace("/0", f"/{robot}")))
    with caplog.at_level(logging.INFO):
        w.run()
        flush(w)
    assert w.node.dropped == 1 and w.node.result is not None and w.node.result.steps_run == 3
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR or r.exc_info], caplog.text


def test_close_takes_back_the_worlds_subscriptions() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net)
    w.run()
    garbage = net.bus()
    garbage.publish(keys.pose(RUN, 0), b"not an answer")
    flush(w)
    assert w.node.dropped == 1  # still listening: the garbage is refused
    w.node.close()
    garbage.publish(keys.pose(RUN, 0), b"not an answer")
    flush(w)
    assert w.node.dropped == 1  # nobody listens any more


def test_the_log_names_the_step_an_away_robot_missed(caplog: pytest.LogCaptureFixture) -> None:
    # test_world_grace's case: robot 1 goes at 0.25 s (grace 5 s); step 4 closes at its deadline without it.
    net = InMemoryNetwork(virtual_time=True)
    w = grace_world([FakeRobot(net, 0), Flaky(net, 1, leave_s=0.25, back_s=2.5)], net, grace_s=5.0)
    with caplog.at_level(logging.INFO, logger="pvfh_swarm.world"):
        w.run()
    assert "robot 1 away since 0.250 s: missed step 4 while away" in caplog.messages
    assert "run_finished at step 10" in caplog.messages


def test_the_log_gives_a_failed_runs_reason(caplog: pytest.LogCaptureFixture) -> None:
    net = InMemoryNetwork(virtual_time=True)
    with caplog.at_level(logging.INFO, logger="pvfh_swarm.world"):
        world([FakeRobot(net, 0)], net, join_timeout_s=1.0).run()
    assert "run_failed at step 0: join timeout: robots [1] did not join within 1.0 s" in caplog.messages


def test_the_repeat_interval_is_slack_times_the_time_two_of_three_robots_took_to_answer() -> None:
    net = InMemoryNetwork(virtual_time=True)
    # Step 0's feedback is answered at 0.1, 0.2 and 0.3 s: half the swarm (2 of 3) took 0.2 s, so
    # step 1's feedback (out at 0.3) is repeated every max(0.5, min(4 x 0.2, 2 / 2)) = 0.8 s to the
    # robot that does not answer it, from the others' answers at 0.3: at 1.1 and 1.9; the step
    # closes at its deadline, 2 s after the last answer (2.3).
    quiet = FakeRobot(net, 2, late={1: 0.3}, silent={2})
    w = world([FakeRobot(net, 0, late={1: 0.1}), FakeRobot(net, 1, late={1: 0.2}), quiet], net)
    w.run()
    assert quiet.feedback_times(1) == pytest.approx([0.3, 1.1, 1.9])
    assert w.tick_time(2) == pytest.approx(2.3)


@pytest.mark.timeout(30)  # a step deadline passed during the wait must not leave the timer re-armed at once
def test_a_step_waiting_for_a_replacement_closes_when_the_wait_ends_and_counts_the_silent_robot() -> None:
    net = InMemoryNetwork(virtual_time=True)
    plan = FaultPlan(kills=(KillPlan(1, 1),), respawn=True)
    w = world([FakeRobot(net, 0, silent={2}), FakeRobot(net, 1)], net, faults=plan, join_timeout_s=10.0)
    w.run()  # robot 0 does not answer step 1's feedback either: the step closes at 10 s without it
    assert w.tick_time(2) == 10.0
    assert [(e.step, e.robot) for e in w.named("deadline_missed")] == [(2, 0)]


def test_the_engines_events_go_out_with_their_step() -> None:
    net = InMemoryNetwork(virtual_time=True)
    # The goal moved to (6, 5), radius 1.2: robot 0 starts in it (1 m from its centre), robot 1 never gets there.
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net, goal="x_m = 6.0\ny_m = 5.0\nradius_m = 1.2")
    w.run()
    flush(w)
    assert [(e.step, e.robot) for e in w.named("goal_reached")] == [(0, 0)]


def test_the_worlds_token_goes_when_the_run_ends() -> None:
    net = InMemoryNetwork(virtual_time=True)
    seen: list[str] = []
    watcher = net.bus()
    watcher.watch_tokens(keys.alive_world(RUN), lambda _k: seen.append("up"), lambda _k: seen.append("gone"))
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net)
    w.run()
    flush(w)
    assert seen == ["up", "gone"]  # the agents stop on this, not on an event (which could be forged)


@dataclass
class Twice(FakeRobot):
    """A robot that sends each answer again `again_s` later (a repeat of a command already taken)."""

    again_s: float = 1.5

    def _on_feedback(self, key: str, payload: bytes) -> None:
        assert self.bus is not None
        super()._on_feedback(key, payload)
        fb = codec.FEEDBACK.decode(payload)
        answer = Answer(
            robot=self.robot, step=fb.step, x=fb.x, y=fb.y, heading=0.0, move_heading=0.0, distance=0.5, avoid=False
        )
        bus, pose = self.bus, keys.pose(RUN, self.robot)
        bus.call_later(self.again_s, lambda: bus.publish(pose, encode(answer)))


def test_a_repeated_answer_is_not_a_new_one_and_does_not_move_the_deadline() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([Twice(net, 0), FakeRobot(net, 1, silent={2})], net)
    w.run()  # step 2: robot 0 answers at 0 and again at 1.5; the step closes 2 s after the first
    assert w.tick_time(2) == pytest.approx(DEADLINE_S)
    assert w.named("message_dropped") == []  # a repeat is no error either


def test_half_the_swarm_is_the_first_of_two_answers_timed_from_that_steps_feedback() -> None:
    net = InMemoryNetwork(virtual_time=True)
    # Step 1 closes at its deadline (2.0: robot 0 is silent); step 1's feedback goes out then, and is
    # answered 0.2 and 0.4 s later: half the swarm (1 of 2) took 0.2 s. Step 2's feedback (2.4) is
    # repeated to robot 1, which does not answer it, every max(0.5, min(4 x 0.2, 1)) = 0.8 s.
    quiet = FakeRobot(net, 1, late={2: 0.4}, silent={3})
    w = world([FakeRobot(net, 0, silent={1}, late={2: 0.2}), quiet], net)
    w.run()
    assert quiet.feedback_times(2) == pytest.approx([2.4, 3.2, 4.0])


def test_feedback_that_goes_out_late_in_the_run_is_repeated_on_time_too() -> None:
    net = InMemoryNetwork(virtual_time=True)
    # Step 1 closes at 2.0 (robot 0 silent), step 2 at once; step 2's feedback (2.0) is answered by
    # nobody: it is repeated to both every 0.5 s from when it went out, until the deadline (4.0).
    robots = [FakeRobot(net, 0, silent={1, 3}), FakeRobot(net, 1, silent={3})]
    w = world(robots, net)
    w.run()
    assert [r.feedback_times(2) for r in robots] == [pytest.approx([2.0, 2.5, 3.0, 3.5])] * 2
    assert w.node.resent == 3 + 6  # step 0's feedback to robot 0, then step 2's to both


@pytest.mark.timeout(30)  # the mutants this catches spin the step timer at one virtual instant
def test_a_repeat_interval_longer_than_the_deadline_repeats_no_sooner_during_a_respawn_wait() -> None:
    net = InMemoryNetwork(virtual_time=True)
    # A 0.4 s deadline, the default 0.5 s repeat (longer); robot 1 is lost by plan at step 1 and a
    # replacement awaited for 10 s, which holds step 2 open past its deadline; robot 0 does not
    # answer step 1's feedback (out at 0): it is repeated every 0.5 s, the first at 0.5, not at 0.4.
    plan = FaultPlan(kills=(KillPlan(1, 1),), respawn=True)
    silent = FakeRobot(net, 0, silent={2})
    robots = [silent, FakeRobot(net, 1)]
    w = world(robots, net, faults=plan, join_timeout_s=10.0, deadline_s=0.4, resend_after_s=None)
    w.run()
    assert silent.feedback_times(1)[:3] == pytest.approx([0.0, 0.5, 1.0])
    assert w.tick_time(2) == 10.0


def real_time_world(robots: list[FakeRobot], net: InMemoryNetwork, **args: object) -> tuple[World, list[InMemoryBus]]:
    buses: list[InMemoryBus] = []
    return world(robots, net, max_steps=2, buses=buses, **args), buses  # type: ignore[arg-type]


def close(w: World, buses: list[InMemoryBus]) -> None:
    w.node.close()
    for bus in [*buses, *(r.bus for r in w.robots if r.bus is not None)]:
        bus.close()


def test_on_a_real_time_bus_a_timer_that_fires_late_still_repeats_feedback() -> None:
    # Real time: a timer runs a little after it is due, never exactly at it (virtual time is exact).
    net = InMemoryNetwork()
    w, buses = real_time_world(
        [FakeRobot(net, 0), FakeRobot(net, 1, silent={2})], net, deadline_s=0.3, resend_after_s=0.05
    )
    try:
        assert w.node.done.wait(10.0)
        assert w.node.resent >= 1 and w.node.missed == 1  # repeats every 0.05 s, then the 0.3 s deadline
    finally:
        close(w, buses)


def test_on_a_real_time_bus_a_respawn_wait_ends_though_its_timer_fires_late() -> None:
    net = InMemoryNetwork()
    plan = FaultPlan(kills=(KillPlan(1, 1),), respawn=True)
    w, buses = real_time_world([FakeRobot(net, 0), FakeRobot(net, 1)], net, faults=plan, join_timeout_s=0.3)
    try:
        assert w.node.done.wait(10.0)  # no replacement comes: step 2 closes 0.3 s after step 1
        assert w.node.result is not None and w.node.result.failed is None and w.node.missed == 0
    finally:
        close(w, buses)
