"""The world's step (`WorldEngine`) against cases worked out by hand.

Geometry and coverage have oracles of their own (test_geometry.py, test_coverage.py);
these check how the engine combines them: who moves and who stays, the stop point
and the contact, the coverage the travelled segments add, the swarm centre handed
on, the measure's events and when the run is done.

The map of most tests: a 10 m x 10 m field, 1 m cells, 0.5 m coverage radius, a
0.1 m stop margin, one box obstacle over x in [6, 7], y in [4, 6] (it blocks the
cells centred (6.5, 4.5) and (6.5, 5.5): 98 free cells), the goal a 1 m circle
around (5.5, 8.5). Robots start on cell centres, so a start covers its own cell
only (the neighbours' centres are 1 m away).
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from pvfh_swarm.config.loader import parse_scenario
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.protocol.messages import Command, Contact, Event
from pvfh_swarm.world.engine import WorldEngine, command_limit_m

BOX_MAP = """
name = "box"
robots = 2
max_steps = {max_steps}
measure = "goal"
[field]
width_m = 10.0
height_m = 10.0
stop_margin_m = 0.1
[coverage]
cell_m = 1.0
radius_m = 0.5
target_ratio = 0.9
[centre]
x_m = 5.0
y_m = 5.0
waypoints = [[2, 1.0, 9.0]]
[goal]
kind = "circle"
x_m = 5.5
y_m = 8.5
radius_m = 1.0
[start]
positions = [[2.5, 5.5], [5.5, 2.5]]
[[obstacles]]
kind = "polygon"
points = [[6.0, 4.0], [7.0, 4.0], [7.0, 6.0], [6.0, 6.0]]
"""

FREE = 98


def box(max_steps: int = 10) -> Scenario:
    return parse_scenario(BOX_MAP.format(max_steps=max_steps), "box.toml")


def cmd(robot: int, step: int, heading: float, distance: float) -> Command:
    return Command(robot=robot, step=step, heading=heading, distance=distance, avoid=False)


def test_start_places_the_robots_and_covers_their_cells() -> None:
    engine = WorldEngine(box())
    out = engine.start()
    assert [(f.robot, f.step, f.x, f.y, f.executed, f.contact) for f in out.feedbacks] == [
        (0, 0, 2.5, 5.5, True, None),
        (1, 0, 5.5, 2.5, True, None),
    ]
    assert out.tick.coverage == pytest.approx(2 / FREE)
    assert out.tick.live == (0, 1)
    assert (out.tick.centre_x, out.tick.centre_y) == (5.0, 5.0)  # the centre for step 1
    assert out.events == ()
    assert not engine.done


def test_a_step_stops_short_of_the_obstacle_moves_the_other_and_adds_their_cells() -> None:
    engine = WorldEngine(box())
    engine.start()
    out = engine.resolve({0: cmd(0, 1, 0.0, 5.0), 1: cmd(1, 1, math.pi / 2, 2.0)})
    f0, f1 = out.feedbacks
    # Robot 0 heads east from x = 2.5 and meets the box's face x = 6 after 3.5 m: it stops
    # 0.1 m short, the contact at (6, 5.5), d* = the margin, the normal out of the box (-1, 0).
    assert (f0.x, f0.y) == pytest.approx((5.9, 5.5))
    assert f0.executed and f0.heading == 0.0 and f0.step == 1
    assert f0.contact is not None
    assert (f0.contact.x, f0.contact.y, f0.contact.bearing) == pytest.approx((6.0, 5.5, 0.0))
    assert (f0.contact.d_star, f0.contact.nx, f0.contact.ny) == pytest.approx((0.1, -1.0, 0.0))
    # Robot 1 heads north 2 m in free space: no contact.
    assert (f1.x, f1.y) == pytest.approx((5.5, 4.5))
    assert f1.contact is None and f1.executed and f1.heading == pytest.approx(math.pi / 2)
    assert (engine.x, engine.y) == ({0: f0.x, 1: f1.x}, {0: f0.y, 1: f1.y})
    # Robot 0 passed the centres (3.5 .. 5.5, 5.5), robot 1 (5.5, 3.5) and (5.5, 4.5): 5 new cells.
    assert out.tick.coverage == pytest.approx(7 / FREE)
    assert out.tick.step == 1 and engine.step == 1
    assert out.events == ()


def test_a_robot_without_a_command_stays_keeps_its_heading_and_is_marked_not_executed() -> None:
    engine = WorldEngine(box())
    engine.start()
    engine.resolve({0: cmd(0, 1, 0.0, 5.0), 1: cmd(1, 1, math.pi / 2, 2.0)})
    # Robot 0's command is for a later step (early), robot 1's for an earlier one (stale): both stay.
    out = engine.resolve({0: cmd(0, 3, math.pi, 1.0), 1: cmd(1, 1, 0.0, 1.0)})
    f0, f1 = out.feedbacks
    assert (f0.x, f0.y, f0.executed, f0.contact, f0.heading) == (pytest.approx(5.9), 5.5, False, None, 0.0)
    assert (f1.x, f1.y, f1.executed, f1.contact) == (5.5, pytest.approx(4.5), False, None)
    assert f1.heading == pytest.approx(math.pi / 2)
    assert out.tick.coverage == pytest.approx(7 / FREE)  # staying covers nothing new
    # A zero-length command is executed but turns nobody: the heading is that of the last move.
    out = engine.resolve({1: cmd(1, 3, 1.0, 0.0)})
    assert out.feedbacks[1].executed and out.feedbacks[1].heading == pytest.approx(math.pi / 2)


def test_goal_events_per_robot_and_done_when_every_live_robot_is_in() -> None:
    engine = WorldEngine(box())
    engine.start()
    engine.resolve({0: cmd(0, 1, 0.0, 5.0), 1: cmd(1, 1, math.pi / 2, 2.0)})
    out = engine.resolve({1: cmd(1, 2, math.pi / 2, 4.0)})  # robot 1 to (5.5, 8.5): the goal's centre
    assert out.events == (Event(step=2, name="goal_reached", robot=1),)
    assert engine.goal_step == {1: 2} and not engine.done
    # Cells (5.5, 6.5 .. 8.5) are new ((5.5, 5.5) was robot 0's): 10 of 98.
    assert out.tick.coverage == pytest.approx(10 / FREE)
    out = engine.resolve({0: cmd(0, 3, math.pi / 2, 3.0), 1: cmd(1, 3, 0.0, 0.5)})
    # Robot 0 ends at (5.9, 8.5), 0.4 m from the goal's centre; robot 1, in already, reports nothing new.
    assert out.events == (Event(step=3, name="goal_reached", robot=0),)
    assert engine.goal_step == {0: 3, 1: 2}
    assert engine.done


def test_a_lost_robot_leaves_the_step_and_the_measure() -> None:
    engine = WorldEngine(box())
    engine.start()
    engine.remove(0)
    assert (engine.live, engine.lost, engine.losses) == ([1], [0], [(0, 0)])
    engine.resolve({1: cmd(1, 1, math.pi / 2, 2.0)})
    out = engine.resolve({0: cmd(0, 2, 0.0, 1.0), 1: cmd(1, 2, math.pi / 2, 4.0)})
    assert [f.robot for f in out.feedbacks] == [1]
    assert out.tick.live == (1,)
    assert engine.x[0] == 2.5  # the lost robot's command moved nothing
    assert engine.done  # every live robot is in the goal
    engine.add(0)  # it rejoins where it was last seen
    assert engine.live == [0, 1] and engine.lost == [] and not engine.done
    with pytest.raises(ValueError, match="not free space"):
        WorldEngine(box(), robots=[0]).add(1, 6.5, 5.0)


def test_is_live_answers_as_the_live_list_through_losses_and_rejoins() -> None:
    """`is_live` (a set, what the world asks of every answer) and `live` (the list) never disagree."""
    engine = WorldEngine(box(), robots=[0, 1])
    engine.start()
    seen = []
    for change in ("remove 0", "remove 0", "add 0", "add 0", "remove 1", "add 1", "remove 0"):
        verb, robot = change.split()
        getattr(engine, verb)(int(robot))
        seen.append([r for r in (0, 1, 2) if engine.is_live(r)])
        assert seen[-1] == engine.live, change
    assert seen == [[1], [1], [0, 1], [0, 1], [0], [0, 1], [1]]


def test_the_centre_handed_on_is_the_next_steps() -> None:
    engine = WorldEngine(box())
    engine.start()
    out = engine.resolve({})
    # After step 1 the robots are told the centre for step 2: the waypoint's.
    assert (out.tick.centre_x, out.tick.centre_y) == (1.0, 9.0)
    assert {(f.centre_x, f.centre_y) for f in out.feedbacks} == {(1.0, 9.0)}
    assert engine.feedback_for(0, executed=False).centre_x == 1.0


def test_the_step_cap_ends_the_run() -> None:
    engine = WorldEngine(box(max_steps=2))
    engine.start()
    engine.resolve({})
    assert not engine.done
    engine.resolve({})
    assert engine.done and engine.step == 2 and engine.goal_step == {}
    engine.resolve({})  # a step past the cap (the engine does not refuse it): the run stays over
    assert engine.done and engine.step == 3


def test_coverage_measure_fires_once_at_the_target() -> None:
    text = """
name = "cov"
robots = 1
max_steps = 50
measure = "coverage"
[field]
width_m = 4.0
height_m = 4.0
[coverage]
cell_m = 1.0
radius_m = 0.5
target_ratio = 0.25
[centre]
x_m = 2.0
y_m = 2.0
[goal]
x_m = 2.0
y_m = 2.0
radius_m = 1.0
[start]
positions = [[0.5, 0.5]]
"""
    engine = WorldEngine(parse_scenario(text, "cov.toml"))
    assert engine.start().tick.coverage == 1 / 16
    out = engine.resolve({0: cmd(0, 1, 0.0, 2.0)})  # to (2.5, 0.5): 3 cells of 16
    assert out.events == () and out.tick.coverage == 3 / 16 and not engine.done
    out = engine.resolve({0: cmd(0, 2, math.pi / 2, 1.0)})  # (2.5, 1.5): 4 of 16 = the target
    assert out.events == (Event(step=2, name="coverage_reached", value=0.25),)
    assert engine.coverage_step == 2 and engine.done
    out = engine.resolve({0: cmd(0, 3, math.pi / 2, 1.0)})
    assert out.events == ()  # once only
    assert engine.coverage_step == 2


def test_the_wall_stops_a_robot_and_the_command_limit_is_the_diagonal() -> None:
    scenario = box()
    assert command_limit_m(scenario) == pytest.approx(math.hypot(10.0, 10.0))
    engine = WorldEngine(scenario)
    engine.start()
    out = engine.resolve({1: cmd(1, 1, -math.pi / 2, 7.0)})  # south from y = 2.5: the wall y = 0
    f1 = out.feedbacks[1]
    assert (f1.x, f1.y) == pytest.approx((5.5, 0.1))
    assert f1.contact == Contact(
        x=pytest.approx(5.5),  # type: ignore[arg-type]
        y=pytest.approx(0.0, abs=1e-12),  # type: ignore[arg-type]
        bearing=pytest.approx(-math.pi / 2),  # type: ignore[arg-type]
        d_star=pytest.approx(0.1),  # type: ignore[arg-type]
        nx=pytest.approx(0.0, abs=1e-12),  # type: ignore[arg-type]
        ny=pytest.approx(1.0),  # type: ignore[arg-type]
    )


def box_with(starts: list[tuple[float, float]], radius: float = 0.0, waypoints: str = "[[2, 1.0, 9.0]]") -> Scenario:
    """The box map with two other starts, a robot radius, other centre waypoints."""
    text = BOX_MAP.format(max_steps=10)
    for old, new in (
        ("positions = [[2.5, 5.5], [5.5, 2.5]]", f"positions = {[list(p) for p in starts]}"),
        ("stop_margin_m = 0.1\n", f"stop_margin_m = 0.1\nrobot_radius_m = {radius}\n"),
        ("waypoints = [[2, 1.0, 9.0]]", f"waypoints = {waypoints}"),
    ):
        assert old in text
        text = text.replace(old, new)
    return parse_scenario(text, "box.toml")


def test_point_robots_pass_through_each_other() -> None:
    # Radius 0 (the paper's point robots): a head-on swap, each ends exactly where the other began.
    engine = WorldEngine(box_with([(2.5, 2.5), (4.5, 2.5)]))
    engine.start()
    f0, f1 = engine.resolve({0: cmd(0, 1, 0.0, 2.0), 1: cmd(1, 1, math.pi, 2.0)}).feedbacks
    assert (f0.x, f0.y, f0.contact) == (pytest.approx(4.5), pytest.approx(2.5), None)
    assert (f1.x, f1.y, f1.contact) == (pytest.approx(2.5), pytest.approx(2.5), None)
    assert engine.coverage.ratio == pytest.approx(3 / FREE)  # the two starts' cells and (3.5, 2.5)


def test_robots_with_a_body_meet_head_on_north_south_and_sense_each_other_that_way() -> None:
    # Radius 1 m, starts 5 m apart on x = 2.5, each 3 m toward the other: they close at 6 m a step and
    # stop when 2 r + margin = 2.1 m apart, after 2.9 / 6 of the step: each has gone 1.45 m.
    engine = WorldEngine(box_with([(2.5, 2.5), (2.5, 7.5)], radius=1.0))
    engine.start()
    f0, f1 = engine.resolve({0: cmd(0, 1, math.pi / 2, 3.0), 1: cmd(1, 1, 3 * math.pi / 2, 3.0)}).feedbacks
    assert (f0.x, f0.y, f1.x, f1.y) == pytest.approx((2.5, 3.95, 2.5, 6.05))
    c0, c1 = f0.contact, f1.contact
    assert c0 is not None and c1 is not None and (c0.robot, c1.robot) == (1, 0)
    # Each senses the other straight ahead: robot 0 north (pi/2), robot 1 south (3 pi/2); the hit point
    # on the circle of 2 r around the other's centre, the normal from the other toward it.
    assert (c0.bearing, c0.x, c0.y, c0.nx, c0.ny, c0.d_star) == pytest.approx((math.pi / 2, 2.5, 4.05, 0, -1, 0.1))
    assert (c1.bearing, c1.x, c1.y, c1.nx, c1.ny, c1.d_star) == pytest.approx((3 * math.pi / 2, 2.5, 5.95, 0, 1, 0.1))


def test_the_heading_is_0_until_a_robot_moves_and_then_that_of_its_last_move() -> None:
    engine = WorldEngine(box())
    assert [f.heading for f in engine.start().feedbacks] == [0.0, 0.0]
    out = engine.resolve({1: cmd(1, 1, math.pi / 2, 0.5)})  # a move shorter than a metre turns it too
    assert [f.heading for f in out.feedbacks] == [0.0, pytest.approx(math.pi / 2)]
    # A robot that joins the run new (not one of the engine's at the start) has heading 0 too.
    engine = WorldEngine(box(), robots=[0])
    engine.start()
    engine.add(1, 1.5, 1.5)
    out = engine.resolve({})
    assert [(f.robot, f.x, f.y, f.heading, f.executed) for f in out.feedbacks] == [
        (0, 2.5, 5.5, 0.0, False),
        (1, 1.5, 1.5, 0.0, False),
    ]


def test_a_half_given_position_is_no_position_to_join_at() -> None:
    # x without y: the default applies (where it was last seen), and a robot never seen has none.
    with pytest.raises(ValueError, match="robot 1 has no known pose"):
        WorldEngine(box(), robots=[0]).add(1, 3.0)


def test_coverage_past_the_target_in_one_step_reaches_it() -> None:
    text = BOX_MAP.format(max_steps=10).replace('measure = "goal"', 'measure = "coverage"')
    engine = WorldEngine(parse_scenario(text.replace("target_ratio = 0.9", "target_ratio = 0.03"), "box.toml"))
    assert engine.start().tick.coverage == pytest.approx(2 / FREE)  # 0.0204 < 0.03
    # Robot 1 north 2 m: (5.5, 3.5) and (5.5, 4.5) make 4 of 98 = 0.0408, past 0.03 in one step.
    out = engine.resolve({1: cmd(1, 1, math.pi / 2, 2.0)})
    assert out.events == (Event(step=1, name="coverage_reached", value=pytest.approx(4 / FREE)),)
    assert engine.coverage_step == 1 and engine.done


def test_the_centre_handed_on_is_the_next_steps_from_the_start_on() -> None:
    waypoints = "[[1, 1.0, 9.0], [2, 2.0, 8.0]]"
    out = WorldEngine(box_with([(2.5, 5.5), (5.5, 2.5)], waypoints=waypoints)).start()
    assert (out.tick.centre_x, out.tick.centre_y) == (1.0, 9.0)  # step 1's, not step 0's (5, 5)
    assert {(f.centre_x, f.centre_y) for f in out.feedbacks} == {(1.0, 9.0)}
    # The same when the first call is a step (start() leaves nothing the step needs).
    out = WorldEngine(box_with([(2.5, 5.5), (5.5, 2.5)], waypoints=waypoints)).resolve({})
    assert (out.tick.centre_x, out.tick.centre_y) == (2.0, 8.0)


def test_a_step_outcome_cannot_be_changed() -> None:
    out = WorldEngine(box()).start()
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.events = ()  # type: ignore[misc]
