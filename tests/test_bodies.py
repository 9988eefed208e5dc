"""Robots with a body (`field.robot_radius_m` > 0): the world resolves simultaneous moves so no two overlap.

Hand cases (head on, a mover against a robot standing still, a chain), the outcome the same
whatever the robots' ids and the order of their commands, and a property test over random
swarms and maps: no two robots of radius r ever closer than 2r, none inside an obstacle or
out of the field. Radius 0 (the default) is the paper's point robots: bench/hash_inproc.py
--check shows every fingerprinted run unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.loader import parse_scenario
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.config.scenario import Scenario, point_in_obstacle
from pvfh_swarm.orchestrator import runner
from pvfh_swarm.orchestrator.log.reader import read_log
from pvfh_swarm.orchestrator.runner import InProc, Zenoh
from pvfh_swarm.protocol.codec import decode
from pvfh_swarm.protocol.messages import Command, Feedback
from pvfh_swarm.world.engine import WorldEngine

MARGIN = 0.05  # the field's default stop margin


def scenario(starts: list[tuple[float, float]], radius: float, obstacles: str = "") -> Scenario:
    text = f"""
name = "bodies"
robots = {len(starts)}
max_steps = 50
measure = "coverage"

[field]
robot_radius_m = {radius}

[start]
positions = {[list(p) for p in starts]}
{obstacles}
"""
    return parse_scenario(text)


def step(engine: WorldEngine, moves: dict[int, tuple[float, float]]) -> dict[int, Feedback]:
    k = engine.step + 1
    cmds = {
        r: Command(robot=r, step=k, heading=h % (2 * math.pi), distance=d, avoid=True) for r, (h, d) in moves.items()
    }
    return {fb.robot: fb for fb in engine.resolve(cmds).feedbacks}


def test_head_on_both_stop_short_of_each_other_and_name_each_other() -> None:
    engine = WorldEngine(scenario([(5.0, 5.0), (7.0, 5.0)], 0.2))
    engine.start()
    fb = step(engine, {0: (0.0, 1.5), 1: (math.pi, 1.5)})
    assert math.isclose(fb[1].x - fb[0].x, 0.4 + MARGIN) and math.isclose(fb[0].x, 6.0 - 0.225)
    c0, c1 = fb[0].contact, fb[1].contact
    assert c0 is not None and c1 is not None
    assert (c0.robot, c1.robot) == (1, 0)
    assert math.isclose(c0.bearing, 0.0, abs_tol=1e-12) and math.isclose(c1.bearing, math.pi)
    assert (c0.nx, c0.ny) == (-1.0, 0.0) and math.isclose(c0.d_star, MARGIN)
    assert math.isclose(c0.x, fb[1].x - 0.4)  # on the circle of 2r around the other's centre
    # A contact with a wall or an obstacle names no robot.
    fb = step(engine, {0: (math.pi, 10.0)})
    assert fb[0].contact is not None and fb[0].contact.robot is None


def test_a_mover_stops_at_a_robot_standing_still_which_senses_nothing() -> None:
    engine = WorldEngine(scenario([(5.0, 5.0), (6.0, 5.0), (5.0, 8.0)], 0.25))
    engine.start()
    fb = step(engine, {0: (0.0, 3.0), 2: (-math.pi / 2, 0.5)})
    assert math.isclose(fb[0].x, 6.0 - 0.5 - MARGIN) and fb[0].contact is not None and fb[0].contact.robot == 1
    assert (fb[1].x, fb[1].y, fb[1].contact) == (6.0, 5.0, None)
    assert (fb[2].x, fb[2].y, fb[2].contact) == (5.0, 7.5, None)  # far from both: its whole move


def test_crossing_paths_do_not_pass_through_each_other() -> None:
    """Ends far apart, paths crossing at the same time: the pair is checked along the way, not only at the end."""
    engine = WorldEngine(scenario([(4.0, 5.0), (5.0, 4.0)], 0.1))
    engine.start()
    fb = step(engine, {0: (0.0, 2.0), 1: (math.pi / 2, 2.0)})
    assert fb[0].contact is not None and fb[1].contact is not None
    assert math.hypot(fb[0].x - fb[1].x, fb[0].y - fb[1].y) >= 0.2
    assert fb[0].x < 5.0 and fb[1].y < 5.0


def test_the_outcome_does_not_depend_on_ids_or_command_order() -> None:
    rng = np.random.default_rng(7)
    starts = [(2.0 + 1.2 * (i % 5), 2.0 + 1.2 * (i // 5)) for i in range(15)]
    moves = [(float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(0, 2.0))) for _ in starts]
    perm = list(rng.permutation(len(starts)))
    a = WorldEngine(scenario(starts, 0.3))
    b = WorldEngine(scenario([starts[p] for p in perm], 0.3))  # robot i of b is robot perm[i] of a
    a.start()
    b.start()
    fa = step(a, dict(reversed(list(enumerate(moves)))))
    fb = step(b, {i: moves[p] for i, p in enumerate(perm)})
    assert any(f.contact is not None for f in fa.values())
    for i, p in enumerate(perm):
        assert (fb[i].x, fb[i].y) == pytest.approx((fa[p].x, fa[p].y), abs=1e-12)
        ca, cb = fa[p].contact, fb[i].contact
        assert (ca is None) == (cb is None)
        if ca is not None and cb is not None and ca.robot is not None:
            assert perm[cb.robot] == ca.robot  # type: ignore[index]


def test_starts_closer_than_two_radii_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"robots 0 and 1 start 0\.500 m apart"):
        scenario([(5.0, 5.0), (5.5, 5.0)], 0.3)
    scenario([(5.0, 5.0), (5.7, 5.0)], 0.3)


@st.composite
def swarms(draw: st.DrawFn) -> tuple[Scenario, list[list[tuple[float, float]]]]:
    radius = draw(st.floats(0.02, 0.6))
    n = draw(st.integers(2, 14))
    circles = draw(st.lists(st.tuples(st.floats(2, 18), st.floats(2, 18), st.floats(0.3, 2.5)), max_size=4))
    obstacles = "".join(
        f'\n[[obstacles]]\nkind = "circle"\nx_m = {x}\ny_m = {y}\nradius_m = {r}\n' for x, y, r in circles
    )
    starts = draw(st.lists(st.tuples(st.floats(0.7, 19.3), st.floats(0.7, 19.3)), min_size=n, max_size=n))
    try:
        s = scenario(starts, radius, obstacles)
    except ConfigError:
        assume(False)
    steps = draw(
        st.lists(
            st.lists(st.tuples(st.floats(0, 2 * math.pi, exclude_max=True), st.floats(0, 4.0)), min_size=n, max_size=n),
            min_size=1,
            max_size=6,
        )
    )
    return s, steps  # type: ignore[return-value]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(swarm=swarms())
def test_no_two_robots_ever_overlap_and_none_enters_an_obstacle(swarm: tuple[Scenario, list]) -> None:  # type: ignore[type-arg]
    s, steps = swarm
    r = s.field.robot_radius_m
    engine = WorldEngine(s)
    engine.start()
    for moves in steps:
        fb = step(engine, dict(enumerate(moves)))
        xy = np.array([[fb[i].x, fb[i].y] for i in range(s.robots)])
        gaps = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
        np.fill_diagonal(gaps, np.inf)
        assert gaps.min() >= 2 * r, (gaps.min(), 2 * r)
        for i, (x, y) in enumerate(xy):
            assert 0.0 < x < s.field.width_m and 0.0 < y < s.field.height_m
            assert not any(point_in_obstacle(x, y, ob) for ob in s.obstacles), (i, x, y)
            c = fb[i].contact
            if c is not None and c.robot is not None:
                gap = math.hypot(x - fb[c.robot].x, y - fb[c.robot].y)  # stopped within the margin (or started there)
                assert 2 * r <= gap <= 2 * r + MARGIN + 1e-9 and math.isclose(c.d_star, gap - 2 * r, abs_tol=1e-12)


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(300)
def test_a_run_of_robots_with_a_body_in_process_and_over_zenoh(
    make_config: Callable[..., RunConfig], tmp_path: Path
) -> None:
    """The radius is a field of the run record; robot contacts (with `contact.robot`) cross the wire alike."""
    config = make_config("sim2", robots=8, seed=2, max_steps=40, overrides=["field.robot_radius_m=0.3"])
    inproc = runner.run(config, InProc(), tmp_path / "i.mcap")
    zenoh = runner.run(config, Zenoh(), tmp_path / "z.mcap")
    assert zenoh == inproc and zenoh.failed is None and zenoh.missed_deadlines == 0

    def feedback(path: Path) -> list[Feedback]:
        msgs = [decode(r.payload) for r in read_log(path).messages if r.topic.endswith("/contact")]
        return sorted({m for m in msgs if isinstance(m, Feedback)}, key=lambda f: (f.step, f.robot))

    local = feedback(tmp_path / "i.mcap")
    assert local == feedback(tmp_path / "z.mcap")
    bumps = [f for f in local if f.contact is not None and f.contact.robot is not None]
    assert bumps  # robots met
    for step in {f.step for f in local}:
        xy = np.array([[f.x, f.y] for f in local if f.step == step])
        gaps = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
        np.fill_diagonal(gaps, np.inf)
        assert gaps.min() >= 0.6


def test_a_robot_rejoining_inside_another_may_only_move_away_from_it() -> None:
    engine = WorldEngine(scenario([(5.0, 5.0), (8.0, 5.0)], 0.25))
    engine.start()
    engine.remove(1)
    engine.add(1, 5.3, 5.0)  # where robot 0 now stands (0.3 m < 2r)
    fb = step(engine, {0: (0.0, 1.0), 1: (math.pi, 1.0)})  # both toward each other: neither moves
    assert (fb[0].x, fb[1].x) == (5.0, 5.3) and fb[0].contact is not None and fb[0].contact.robot == 1
    fb = step(engine, {1: (0.0, 1.0)})  # away: it goes
    assert fb[1].x == pytest.approx(6.3) and fb[1].contact is None
