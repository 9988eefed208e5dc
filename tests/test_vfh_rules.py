"""The conventional VFH (agent/policies/vfh.py) at the edges of its rules, by hand values.

test_policies.py checks the density, the smoothing and the sector search over
random inputs; these check what mutation testing found no test to look at: the
angle between two bearings across 0, the last sector of the density (a bearing
just below 2 pi included), a point outside the window before one inside, a
density of exactly 1, the minimum-density sector at any scale of density, ties
from the last sector or on a sector's edge, and the swarm centre's bearing
taken from the robot (not from the origin).
"""

from __future__ import annotations

import math

import pytest

from pvfh_swarm.agent.policies.vfh import ConventionalVFH, angular_distance
from pvfh_swarm.agent.rng import RandomStream
from pvfh_swarm.agent.walk import MetropolisWalk, RobotState
from pvfh_swarm.config.policies import VfhConfig
from pvfh_swarm.config.scenario import WalkConfig
from pvfh_swarm.protocol.messages import Contact

WALK = MetropolisWalk(WalkConfig(step_sigma_m=1.0, step_max_m=3.0, mu_m=0.0, sigma_r_m=4.0, max_redraws=10))


def one_uniform(u: float) -> RandomStream:
    queue = [u]
    return RandomStream(lambda: queue.pop())


def test_vfh_angular_distance_is_the_short_way_round() -> None:
    deg = math.radians
    assert angular_distance(deg(350.0), deg(10.0)) == pytest.approx(deg(20.0))  # across 0, not 340
    assert angular_distance(deg(10.0), deg(350.0)) == pytest.approx(deg(20.0))
    assert angular_distance(deg(-10.0), deg(10.0)) == pytest.approx(deg(20.0))
    assert angular_distance(deg(30.0), deg(270.0)) == pytest.approx(deg(120.0))
    assert angular_distance(0.0, math.pi) == pytest.approx(math.pi)
    assert angular_distance(4 * math.pi + 0.3, 0.1) == pytest.approx(0.2)


def test_vfh_density_of_a_point_in_the_last_sector() -> None:
    pol = ConventionalVFH(WALK, VfhConfig(sectors=72, window_m=3.0))
    pol.map.record(5.0 + 1.5 * math.cos(math.radians(357.5)), 5.0 + 1.5 * math.sin(math.radians(357.5)))
    h = pol.density(5.0, 5.0)  # 357.5 deg is sector 71 ([355, 360)), m = 1 - 1.5/3
    assert h[71] == pytest.approx(0.5) and sum(h) == pytest.approx(0.5)


def test_vfh_density_skips_a_point_outside_the_window_and_goes_on() -> None:
    pol = ConventionalVFH(WALK, VfhConfig(sectors=72, window_m=3.0))
    pol.map.record(5.0, 9.0)  # 4 m north: outside the window, recorded first
    pol.map.record(5.0, 3.5)  # 1.5 m south: sector 54 ([270, 275) deg), m = 1 - 1.5/3
    h = pol.density(5.0, 5.0)
    assert h[54] == pytest.approx(0.5) and sum(h) == pytest.approx(0.5)


def test_vfh_smoothing_of_a_density_of_exactly_one() -> None:
    pol = ConventionalVFH(WALK, VfhConfig(sectors=12, smoothing_l=3))
    h = [0.0] * 12
    h[5] = 1.0
    # weights 1, 2, 3, 2, 1 over sectors 3..7, divided by 2l + 1 = 7
    assert pol.smooth(h) == pytest.approx([0.0] * 3 + [1 / 7, 2 / 7, 3 / 7, 2 / 7, 1 / 7] + [0.0] * 4)


def test_vfh_density_of_a_bearing_just_below_2pi_is_the_last_sectors() -> None:
    # From the origin, a point 1 m east and 1e-15 m south has the bearing 2 pi - 8.9e-16,
    # the largest float below 2 pi: sector 11 of 12, though its quotient by the width rounds to 12.0.
    pol = ConventionalVFH(WALK, VfhConfig(sectors=12, window_m=3.0))
    pol.map.record(1.0, -1e-15)
    h = pol.density(0.0, 0.0)
    assert h[11] == pytest.approx(1.0 - 1.0 / 3.0) and sum(h) == pytest.approx(h[11])


def test_vfh_minimum_density_sector_is_free_at_any_scale() -> None:
    # Densities of 2e4 and 3e4 (a robot boxed in by points sensed a hundred times):
    # the sectors at the minimum are free; of 0 and 2, sector 0's centre (45 deg) is
    # nearer to a goal at 80 deg than sector 2's (225 deg).
    pol = ConventionalVFH(WALK, VfhConfig(sectors=4))
    assert pol.choose_sector([2e4, 3e4, 2e4, 3e4], math.radians(80.0)) == 0
    assert pol.choose_sector([3e4, 3e4, 2e4, 3e4], math.radians(80.0)) == 2


def test_vfh_ties_go_to_the_lowest_index_from_any_goal_sector() -> None:
    pol = ConventionalVFH(WALK, VfhConfig(sectors=4))  # centres 45, 135, 225, 315 deg
    # Goal 180 deg (the edge of sectors 1 and 2, both blocked): the free sectors 0 and 3
    # are both 135 deg away, so 0 wins, though 3 is one step from the goal's sector 2, 0 two.
    assert pol.choose_sector([0.0, 1.0, 1.0, 0.0], math.radians(180.0)) == 0
    # Goal 315 deg (the centre of the last sector, blocked): sectors 0 and 2 are both 90 deg away.
    assert pol.choose_sector([0.0, 0.0, 0.0, 1.0], math.radians(315.0)) == 0


def test_vfh_goal_is_the_bearing_of_the_swarm_centre_from_the_robot() -> None:
    pol = ConventionalVFH(WALK)
    # The robot at (5, 5), the centre at (4, 2): the goal bearing is atan2(-3, -1) = 251.6 deg,
    # in sector 50 ([250, 255) deg). A contact due east (bearing 0, sector 0) blocks sectors
    # 68..4 after smoothing, so sector 50 is free: heading its centre, 252.5 deg.
    c = Contact(x=5.05, y=5.0, bearing=0.0, d_star=0.05, nx=-1.0, ny=0.0)
    s = RobotState(robot=0, step=1, x_m=5.0, y_m=5.0, heading_rad=0.0, centre_x_m=4.0, centre_y_m=2.0, last_move=None)
    u = 1.0 - math.exp(-0.5)  # Rayleigh(1) length 1
    move = pol.decide(s, c, one_uniform(u))
    assert math.degrees(move.heading_rad) == pytest.approx(252.5)
    assert move.distance_m == pytest.approx(1.0) and move.avoid
