"""A robot whose liveliness token goes and comes back: the world's grace, in virtual time.

The semantics (docs/PROTOCOL.md, "Membership"): a live robot whose token goes is
away; if its token is back within the world's grace (`grace_s`, one Zenoh lease
in the world process) and no step closed without its command meanwhile, it was
never lost (`robot_joined`, detail `reconnected`, and its feedback repeated at
once); otherwise it is lost (`robot_lost`, detail `liveliness`), when the grace
ends or when a step closes without it, whichever comes first, and a token that
comes back after that rejoins (`robot_respawned`) only with `respawn`.

The world runs on a virtual-time in-memory network against the hand-written
robots of tests/test_world_node.py, paced (a step every `PERIOD_S`) so that a
token can go between two steps. Each `Flaky` robot drops its token at `leave_s`,
hears nothing until `back_s` (as through a dead router), and declares it again.
"""

from __future__ import annotations

from dataclasses import dataclass

import pytest
from test_world_node import RUN, SCENARIO, FakeRobot, World

from pvfh_swarm.config.faults import NO_FAULTS, FaultPlan
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.protocol import codec, keys
from pvfh_swarm.protocol.messages import Event
from pvfh_swarm.protocol.transports.memory import InMemoryNetwork
from pvfh_swarm.world.node import WorldNode

PERIOD_S = 0.1
DEADLINE_S = 2.0
GRACE_S = 1.0


@dataclass
class Flaky(FakeRobot):
    """A robot whose token goes at `leave_s` and is declared again at `back_s` (None: never back)."""

    leave_s: float = 0.0
    back_s: float | None = None
    away: bool = False

    def start(self) -> None:
        super().start()
        assert self.bus is not None
        self.bus.call_later(self.leave_s, self._leave)
        if self.back_s is not None:
            self.bus.call_later(self.back_s, self._back)

    def _leave(self) -> None:
        self.away = True
        self.handles.pop().close()  # the token (declared last)

    def _back(self) -> None:
        assert self.bus is not None
        self.away = False
        self.handles.append(self.bus.declare_token(keys.alive_robot(RUN, self.robot)))

    def _on_feedback(self, key: str, payload: bytes) -> None:
        if not self.away:  # while its router is dead, nothing reaches it
            super()._on_feedback(key, payload)


def world(
    robots: list[FakeRobot], net: InMemoryNetwork, grace_s: float, max_steps: int = 10, faults: FaultPlan = NO_FAULTS
) -> World:
    text = SCENARIO.format(max_steps=max_steps)
    config = RunConfig.from_text(
        text, "open.toml", run_id=RUN, policy="none", seed=7, step_deadline_s=DEADLINE_S, step_period_s=PERIOD_S,
        faults=faults,
    )  # fmt: skip
    node = WorldNode(net.bus(), config, wait_for=[keys.alive_recorder(RUN)], grace_s=grace_s)
    w = World(net, node, robots)
    observer = net.bus()
    observer.subscribe(keys.world_event(RUN), lambda _k, p: w.events.append(codec.EVENT.decode(p)))
    observer.subscribe(keys.tick(RUN), lambda _k, p: w.ticks.append((observer.now(), codec.TICK.decode(p))))
    observer.declare_token(keys.alive_recorder(RUN))
    node.open()
    for r in robots:
        r.start()
    return w


def test_back_within_the_grace_missing_no_step_is_not_lost() -> None:
    net = InMemoryNetwork(virtual_time=True)
    # Robot 1 answered step 3's feedback (t=0.2) and goes at 0.25; step 4's feedback (0.3) never
    # reaches it; its token is back at 0.45, well within the grace and the deadline.
    flaky = Flaky(net, 1, leave_s=0.25, back_s=0.45)
    w = world([FakeRobot(net, 0), flaky], net, GRACE_S)
    w.run()
    result = w.node.result
    assert result is not None and result.failed is None and result.steps_run == 10
    assert result.robots_lost == () and result.losses == 0 and result.missed_deadlines == 0
    assert w.named("robot_lost") == [] and w.named("robot_respawned") == [] and w.named("deadline_missed") == []
    (back,) = [e for e in w.named("robot_joined") if e.detail == "reconnected"]
    assert back.robot == 1 and back.step == 3 and back.value == pytest.approx(200.0)
    # The feedback it missed is repeated the moment its token is back, not at the next resend.
    assert flaky.feedback_times(3) == pytest.approx([0.45])
    assert w.tick_time(4) == pytest.approx(0.45)
    assert [s for _, s, _, _ in flaky.seen] == [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10]


def test_not_back_within_the_grace_is_lost_when_the_grace_ends() -> None:
    net = InMemoryNetwork(virtual_time=True)
    flaky = Flaky(net, 1, leave_s=0.25, back_s=1.5)  # grace 1 s: lost at 1.25, before the 2 s deadline
    w = world([FakeRobot(net, 0), flaky], net, GRACE_S)
    w.run()
    (lost,) = w.named("robot_lost")
    assert (lost.robot, lost.step, lost.detail) == (1, 3, "liveliness")
    assert w.tick_time(4) == pytest.approx(0.25 + GRACE_S)  # step 4 waited for it until the grace ended
    result = w.node.result
    assert result is not None and result.failed is None and result.steps_run == 10
    assert result.robots_lost == (1,) and result.missed_deadlines == 0
    # Back at 1.5, after its loss, without --respawn: it stays lost and gets no more feedback.
    assert w.named("robot_respawned") == []
    assert [s for _, s, _, _ in flaky.seen] == [0, 1, 2]


def test_a_step_closing_without_it_while_away_loses_it_at_that_step() -> None:
    net = InMemoryNetwork(virtual_time=True)
    flaky = Flaky(net, 1, leave_s=0.25, back_s=2.5)  # grace 5 s: the 2 s deadline of step 4 comes first
    w = world([FakeRobot(net, 0), flaky], net, grace_s=5.0)
    w.run()
    (lost,) = w.named("robot_lost")
    assert (lost.robot, lost.step, lost.detail) == (1, 3, "liveliness")
    assert w.tick_time(4) == pytest.approx(0.3 + DEADLINE_S)
    assert w.named("deadline_missed") == []  # lost, not counted as a miss
    result = w.node.result
    assert result is not None and result.robots_lost == (1,) and result.missed_deadlines == 0


def test_with_respawn_a_robot_back_after_its_loss_rejoins() -> None:
    net = InMemoryNetwork(virtual_time=True)
    flaky = Flaky(net, 1, leave_s=0.25, back_s=1.5)
    w = world([FakeRobot(net, 0), flaky], net, GRACE_S, faults=FaultPlan(respawn=True))
    w.run()
    assert [(e.name, e.robot) for e in w.events if e.name in ("robot_lost", "robot_respawned")] == [
        ("robot_lost", 1),
        ("robot_respawned", 1),
    ]
    result = w.node.result
    assert result is not None and result.failed is None and result.robots_lost == (1,) and result.losses == 1
    assert flaky.seen[-1][1] == 10  # it went on to the end


def test_without_grace_a_token_going_between_two_paced_steps_loses_only_that_robot() -> None:
    """Grace 0 (the in-process runtime): lost at once; the step waiting for its pace is not closed early."""
    net = InMemoryNetwork(virtual_time=True)
    steady = FakeRobot(net, 0)
    w = world([steady, Flaky(net, 1, leave_s=0.25)], net, grace_s=0.0)
    w.run()
    (lost,) = w.named("robot_lost")
    assert (lost.robot, lost.step) == (1, 3)
    assert w.named("deadline_missed") == []  # robot 0 is not charged for a step closed before its feedback
    assert [t for t, _ in w.ticks] == pytest.approx([PERIOD_S * k for k in range(11)])  # every step at its pace
    result = w.node.result
    assert result is not None and result.missed_deadlines == 0 and result.steps_run == 10
    assert [s for _, s, _, _ in steady.seen] == list(range(11))


@dataclass
class Slow(FakeRobot):
    """A robot that takes `delay_s` to answer each feedback (as on a busy machine)."""

    delay_s: float = 0.3

    def _on_feedback(self, key: str, payload: bytes) -> None:
        assert self.bus is not None
        self.bus.call_later(self.delay_s, lambda: FakeRobot._on_feedback(self, key, payload))


def test_the_repeat_waits_longer_for_a_swarm_that_answers_slowly() -> None:
    """Half the swarm took 0.3 s to answer: a silent robot's feedback is repeated after min(4 x 0.3, deadline / 2)
    = 1.0 s, not every 0.5 s (which would only load a busy machine further)."""
    net = InMemoryNetwork(virtual_time=True)
    quiet = Slow(net, 1, silent={3})
    w = world([Slow(net, 0), quiet], net, GRACE_S, max_steps=4)
    w.node.step_period_s = 0.0  # unpaced: each step goes out when the last answer is in
    w.run()
    # Feedback 2 goes out at 0.6 (two steps of 0.3); robot 0 answers it at 0.9, robot 1 does not; its
    # repeat comes 1.0 s after that last answer, at 1.9 (it sees it 0.3 s late), then the deadline,
    # 2 s after the last answer (2.9), closes the step.
    assert quiet.feedback_times(2) == pytest.approx([0.9, 2.2])
    assert w.node.resent == 1
    assert [(e.step, e.robot) for e in w.named("deadline_missed")] == [(3, 1)]


def test_a_planned_loss_of_an_away_robot_is_its_one_loss() -> None:
    """Robot 1 answered step 0's feedback and went; the plan kills it at step 1 (which robot 0, answering
    0.3 s late, closes): lost once, by the plan, not again when its grace ends."""
    from pvfh_swarm.config.faults import KillPlan

    net = InMemoryNetwork(virtual_time=True)
    slow = Slow(net, 0)
    w = world([slow, Flaky(net, 1, leave_s=0.05)], net, GRACE_S, max_steps=5, faults=FaultPlan(kills=(KillPlan(1, 1),)))
    w.node.step_period_s = 0.0
    w.run()
    lost = w.named("robot_lost")
    assert [(e.robot, e.step) for e in lost] == [(1, 1)] and lost[0].detail.startswith("fault injection"), lost
    result = w.node.result
    assert result is not None and result.failed is None and result.losses == 1 and result.steps_run == 5


def _exited(net: InMemoryNetwork, robot: int, at_s: float, name: str = "robot_exited") -> None:
    """The orchestrator's session says, at `at_s`, that robot `robot`'s agent process ended."""
    orchestrator = net.bus()
    ev = Event(step=0, name=name, robot=robot, detail="agent process killed by SIGKILL")
    orchestrator.call_later(at_s, lambda: orchestrator.publish(keys.orchestrator_event(RUN), codec.encode(ev)))


def test_an_ended_process_is_lost_at_once_not_after_its_grace() -> None:
    net = InMemoryNetwork(virtual_time=True)
    flaky = Flaky(net, 1, leave_s=0.25)  # its token goes at 0.25 and never comes back
    w = world([FakeRobot(net, 0), flaky], net, grace_s=5.0)
    _exited(net, 1, 0.27)  # the orchestrator saw its child end: no failover can bring it back
    w.run()
    (lost,) = w.named("robot_lost")
    assert (lost.robot, lost.step) == (1, 3)
    assert lost.detail == "exited: agent process killed by SIGKILL"
    assert lost.value == pytest.approx(50.0)  # silent since its step-3 command at 0.2, as a token loss says
    assert w.tick_time(4) == pytest.approx(0.4)  # at its pace, as if nobody had gone: not after the grace (5.25)
    result = w.node.result
    assert result is not None and result.failed is None and result.robots_lost == (1,)
    assert result.missed_deadlines == 0


def test_an_ended_process_whose_token_is_still_there_is_lost_too() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net, grace_s=5.0)
    _exited(net, 1, 0.25)  # the report came before the token's deletion (the router has not seen the close yet)
    w.run()
    (lost,) = w.named("robot_lost")
    assert (lost.robot, lost.step, lost.detail) == (1, 3, "exited: agent process killed by SIGKILL")


def test_other_orchestrator_events_and_garbage_lose_nobody() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net, grace_s=5.0)
    _exited(net, 1, 0.25, name="robot_killed")  # the log's, not a report of an end
    rogue = net.bus()
    rogue.call_later(0.26, lambda: rogue.publish(keys.orchestrator_event(RUN), b"\xc1garbage"))
    _exited(net, 7, 0.27)  # not one of the run's robots
    w.run()
    assert w.named("robot_lost") == []
    result = w.node.result
    assert result is not None and result.failed is None and result.steps_run == 10 and result.robots_lost == ()
