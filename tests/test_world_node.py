"""The world node's step deadline, missed-deadline count and feedback repeats, in virtual time.

A `WorldNode`, built as the one-process runner builds it, runs on a virtual-time
`InMemoryNetwork` against hand-written robots: each holds its liveliness token,
takes its feedback and answers (or does not) as its script says, and notes the
virtual time of every feedback it gets. So when a step closes, who got a repeat
and what was counted follow from the script alone, to the microsecond, with no
wall clock: a deadline of 2 s costs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.protocol import codec, keys
from pvfh_swarm.protocol.bus import Handle
from pvfh_swarm.protocol.codec import encode
from pvfh_swarm.protocol.messages import Answer, Event, Feedback, Tick
from pvfh_swarm.protocol.transports.memory import InMemoryBus, InMemoryNetwork
from pvfh_swarm.world.node import WorldNode

RUN = "world-node-test"
DEADLINE_S = 2.0
RESEND_S = 0.5
SCENARIO = """
name = "open"
robots = 2
max_steps = {max_steps}
measure = "goal"
[field]
width_m = 20.0
height_m = 20.0
[goal]
x_m = 18.0
y_m = 18.0
radius_m = 1.0
[start]
positions = [[5.0, 5.0], [10.0, 5.0]]
"""


@dataclass
class FakeRobot:
    """A robot on its own bus: answers each feedback with a 0.5 m step east, except as scripted.

    Attributes:
        silent: Steps it never answers (it gets their feedback, repeats included, and says nothing).
        ignore_first: Steps whose first feedback it drops (it answers the repeat).
        late: Steps it answers this many virtual seconds after their first feedback (a slow machine).
        seen: (virtual time, step, executed, x) of every feedback it got.
    """

    net: InMemoryNetwork
    robot: int
    silent: set[int] = field(default_factory=set)
    ignore_first: set[int] = field(default_factory=set)
    late: dict[int, float] = field(default_factory=dict)
    seen: list[tuple[float, int, bool, float]] = field(default_factory=list)
    bus: InMemoryBus | None = None
    handles: list[Handle] = field(default_factory=list)

    def start(self) -> None:
        self.bus = self.net.bus()
        self.handles.append(self.bus.subscribe(keys.contact(RUN, self.robot), self._on_feedback))
        self.handles.append(self.bus.declare_token(keys.alive_robot(RUN, self.robot)))

    def _on_feedback(self, key: str, payload: bytes) -> None:
        assert self.bus is not None
        fb: Feedback = codec.FEEDBACK.decode(payload)
        self.seen.append((self.bus.now(), fb.step, fb.executed, fb.x))
        step = fb.step + 1
        if step in self.silent:
            return
        if step in self.ignore_first and sum(1 for s in self.seen if s[1] == fb.step) == 1:
            return
        answer = Answer(
            robot=self.robot,
            step=fb.step,
            x=fb.x,
            y=fb.y,
            heading=fb.heading,
            move_heading=0.0,
            distance=0.5,
            avoid=False,
        )
        payload, key = encode(answer), keys.pose(RUN, self.robot)
        if step in self.late:
            if sum(1 for s in self.seen if s[1] == fb.step) == 1:
                bus = self.bus
                bus.call_later(self.late[step], lambda: bus.publish(key, payload))
            return
        self.bus.publish(key, payload)

    def feedback_times(self, step: int) -> list[float]:
        return [t for t, s, _, _ in self.seen if s == step]


@dataclass
class World:
    """The world node, its robots and what an observer saw (events and ticks, with their times)."""

    net: InMemoryNetwork
    node: WorldNode
    robots: list[FakeRobot]
    events: list[Event] = field(default_factory=list)
    ticks: list[tuple[float, Tick]] = field(default_factory=list)

    def run(self) -> None:
        assert self.net.run(until=self.node.done.is_set, max_virtual_s=600.0)

    def tick_time(self, step: int) -> float:
        (t,) = [t for t, tick in self.ticks if tick.step == step]
        return t

    def named(self, name: str) -> list[Event]:
        return [e for e in self.events if e.name == name]


def world(robots: list[FakeRobot], net: InMemoryNetwork, max_steps: int = 3, record: bool = False) -> World:
    """The world as `orchestrator.inproc.run_inproc` builds it, a recorder token, and the robots started."""
    text = SCENARIO.format(max_steps=max_steps)
    config = RunConfig.from_text(text, "open.toml", run_id=RUN, policy="none", seed=7, step_deadline_s=DEADLINE_S)
    world_bus = net.bus()
    node = WorldNode(world_bus, config, wait_for=[keys.alive_recorder(RUN)], resend_after_s=RESEND_S, record=record)
    w = World(net, node, robots)
    observer = net.bus()
    observer.subscribe(keys.world_event(RUN), lambda _k, p: w.events.append(codec.EVENT.decode(p)))
    observer.subscribe(keys.tick(RUN), lambda _k, p: w.ticks.append((observer.now(), codec.TICK.decode(p))))
    observer.declare_token(keys.alive_recorder(RUN))
    node.open()
    for r in robots:
        r.start()
    return w


def test_robots_that_answer_at_once_take_no_virtual_time_and_miss_nothing() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net)
    w.run()
    assert [t for t, _ in w.ticks] == [0.0, 0.0, 0.0, 0.0]  # steps 0..3, no timer ever fired
    assert w.node.missed == 0 and w.node.resent == 0
    assert w.named("deadline_missed") == []
    result = w.node.result
    assert result is not None and result.missed_deadlines == 0 and result.steps_run == 3
    # Every robot got each step's feedback once and moved every step: 3 x 0.5 m east.
    for r in w.robots:
        assert [s for _, s, _, _ in r.seen] == [0, 1, 2, 3]
        assert all(executed for _, _, executed, _ in r.seen)
    assert w.robots[0].seen[-1][3] == pytest.approx(6.5)


def test_a_silent_robot_holds_the_step_for_exactly_the_deadline_then_stays_and_is_counted() -> None:
    net = InMemoryNetwork(virtual_time=True)
    quiet = FakeRobot(net, 1, silent={2})
    w = world([FakeRobot(net, 0), quiet], net)
    w.run()
    # Step 1 closes at once; step 2 waits for robot 1 until the deadline, then closes without it.
    assert w.tick_time(1) == 0.0
    assert w.tick_time(2) == pytest.approx(DEADLINE_S)
    assert w.tick_time(3) == pytest.approx(DEADLINE_S)  # robot 1 answers step 3's feedback at once
    (missed,) = w.named("deadline_missed")
    assert (missed.step, missed.robot, missed.value) == (2, 1, DEADLINE_S * 1000.0)
    assert w.node.missed == 1
    result = w.node.result
    assert result is not None and result.missed_deadlines == 1 and result.failed is None
    # Robot 1's step-2 feedback: not executed, still where step 1 left it; robot 0 moved.
    step2 = {r.robot: next(s for s in r.seen if s[1] == 2) for r in w.robots}
    assert step2[1][2] is False and step2[1][3] == pytest.approx(10.5)
    assert step2[0][2] is True and step2[0][3] == pytest.approx(6.0)


def test_feedback_is_repeated_to_the_silent_robot_only_every_resend_interval() -> None:
    net = InMemoryNetwork(virtual_time=True)
    quiet = FakeRobot(net, 1, silent={2})
    loud = FakeRobot(net, 0)
    w = world([loud, quiet], net)
    w.run()
    # Robot 1 gets step 1's feedback at 0, then again at 0.5, 1.0 and 1.5; at 2.0 the step closes.
    assert quiet.feedback_times(1) == pytest.approx([0.0, 0.5, 1.0, 1.5])
    assert loud.feedback_times(1) == [0.0]  # it answered: no repeat for it
    assert w.node.resent == 3
    assert [loud.feedback_times(s) for s in (2, 3)] == [[DEADLINE_S], [DEADLINE_S]]


def test_a_robot_that_answers_the_repeat_misses_nothing() -> None:
    net = InMemoryNetwork(virtual_time=True)
    slow = FakeRobot(net, 1, ignore_first={2})
    w = world([FakeRobot(net, 0), slow], net)
    w.run()
    assert slow.feedback_times(1) == pytest.approx([0.0, RESEND_S])
    assert w.tick_time(2) == pytest.approx(RESEND_S)  # closed by the answer to the repeat, not the deadline
    assert w.node.missed == 0 and w.named("deadline_missed") == []
    assert w.node.resent == 1


def test_every_step_a_robot_misses_is_counted() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0, silent={1, 3}), FakeRobot(net, 1, silent={3})], net, max_steps=4)
    w.run()
    missed = [(e.step, e.robot) for e in w.named("deadline_missed")]
    assert missed == [(1, 0), (3, 0), (3, 1)]
    assert w.node.missed == 3
    assert w.node.result is not None and w.node.result.missed_deadlines == 3
    assert [w.tick_time(s) for s in (1, 2, 3, 4)] == pytest.approx([2.0, 2.0, 4.0, 4.0])


def test_a_swarm_still_answering_is_waited_for_past_the_deadline_and_misses_nothing() -> None:
    net = InMemoryNetwork(virtual_time=True)
    # Step 2's answers come at 1.5 s and 3.0 s: the last is past one deadline from the feedback,
    # but within one deadline of the answer before it (a big swarm on a busy machine).
    w = world([FakeRobot(net, 0, late={2: 1.5}), FakeRobot(net, 1, late={2: 3.0})], net)
    w.run()
    assert w.tick_time(2) == pytest.approx(3.0)
    assert w.node.missed == 0 and w.named("deadline_missed") == []
    assert w.node.result is not None and w.node.result.missed_deadlines == 0


def test_a_silent_robot_holds_the_step_one_deadline_past_the_last_answer() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0, late={2: 1.5}), FakeRobot(net, 1, silent={2})], net)
    w.run()
    assert w.tick_time(2) == pytest.approx(1.5 + DEADLINE_S)
    assert [(e.step, e.robot) for e in w.named("deadline_missed")] == [(2, 1)]
    assert w.node.result is not None and w.node.result.missed_deadlines == 1


def test_no_repeat_goes_to_a_robot_while_the_swarm_still_answers() -> None:
    net = InMemoryNetwork(virtual_time=True)
    # Robot 1 answers at 0.8 s, past the 0.5 s repeat interval from the feedback, but within it of
    # robot 0's answer at 0.4 s: its feedback was not lost, the swarm is slow, so nothing is repeated.
    slow = FakeRobot(net, 1, late={2: 0.8})
    w = world([FakeRobot(net, 0, late={2: 0.4}), slow], net)
    w.run()
    assert slow.feedback_times(1) == [0.0]
    assert w.node.resent == 0 and w.tick_time(2) == pytest.approx(0.8)


@pytest.mark.parametrize("resend_s", [0.0, -0.5, float("nan")])
def test_a_repeat_interval_that_is_not_positive_is_refused(resend_s: float) -> None:
    config = RunConfig.from_text(SCENARIO.format(max_steps=2), "open.toml", run_id=RUN, policy="none", seed=7)
    with pytest.raises(ValueError, match="resend_after_s must be > 0 s"):
        WorldNode(InMemoryNetwork(virtual_time=True).bus(), config, resend_after_s=resend_s)
