"""The paper's equations (1)-(5), the walk and the policy contract, by hand-computed values.

The contract checks (valid moves, determinism under a seed, no world access)
run over every policy: the built-ins and every installed plugin (the test
environment has examples/policy-plugin, see conftest.py).
"""

from __future__ import annotations

import ast
import importlib.util
import itertools
import math
import random
from pathlib import Path

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from pvfh_swarm.agent.policies import POLICY_NAMES, REGISTRY, make_policy
from pvfh_swarm.agent.policies.backstep import BackStep
from pvfh_swarm.agent.policies.pvfh import ProbabilisticVFH
from pvfh_swarm.agent.policies.stress import StressBased
from pvfh_swarm.agent.policies.vfh import ConventionalVFH
from pvfh_swarm.agent.rng import RandomStream, robot_seed
from pvfh_swarm.agent.walk import TWO_PI, MetropolisWalk, Move, RobotState, wrap_angle
from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.policies import PvfhConfig, StressConfig, VfhConfig, installed_plugins, policy_config
from pvfh_swarm.config.scenario import WalkConfig
from pvfh_swarm.protocol.messages import Contact
from pvfh_swarm.testing import FORBIDDEN_IMPORTS

ROOT = Path(__file__).resolve().parents[1]
PLUGINS = installed_plugins()
"""The installed policy plugins (entry points, not loaded), read once at collection."""
ALL_POLICIES = (*POLICY_NAMES, *(e.name for e in PLUGINS))
"""Every policy the contract checks cover: the built-ins, then the plugins."""


class _Scripted:
    """A stand-in uniform source that hands out scripted uniforms, one per call."""

    def __init__(self, values: list[float]) -> None:
        self.values = list(values)

    def __call__(self) -> float:
        if not self.values:
            raise AssertionError("the test's scripted uniforms ran out")
        return self.values.pop(0)


def scripted(*values: float) -> RandomStream:
    return RandomStream(_Scripted(list(values)))


def u_for_rayleigh(d: float, sigma: float = 1.0) -> float:
    """The uniform that the inverse transform maps to Rayleigh length d."""
    return 1.0 - math.exp(-(d * d) / (2 * sigma * sigma))


WALK = MetropolisWalk(WalkConfig(step_sigma_m=1.0, step_max_m=3.0, mu_m=0.0, sigma_r_m=4.0, max_redraws=10))


def state(x: float = 5.0, y: float = 5.0, last: Move | None = None, cx: float = 10.0, cy: float = 10.0) -> RobotState:
    return RobotState(robot=0, step=1, x_m=x, y_m=y, heading_rad=0.0, centre_x_m=cx, centre_y_m=cy, last_move=last)


def contact(bearing: float, d_star: float = 0.05, x: float = 6.0, y: float = 5.0) -> Contact:
    return Contact(x=x, y=y, bearing=bearing, d_star=d_star, nx=-1.0, ny=0.0)


# ------------------------------------------------------------------ random stream and walk


def test_rayleigh_is_the_inverse_transform() -> None:
    rng = scripted(0.5)
    assert rng.rayleigh(2.0) == pytest.approx(2.0 * math.sqrt(2.0 * math.log(2.0)))


def test_step_length_is_capped() -> None:
    assert WALK.step_length(scripted(u_for_rayleigh(5.0))) == 3.0
    assert WALK.step_length(scripted(u_for_rayleigh(1.25))) == pytest.approx(1.25)


def test_metropolis_ratio_is_phi_new_over_phi_now() -> None:
    walk = MetropolisWalk(WalkConfig(mu_m=1.0, sigma_r_m=2.0))
    phi = lambda r: math.exp(-((r - 1.0) ** 2) / (2 * 4.0))  # noqa: E731
    assert math.exp(walk.log_acceptance(5.0, 3.0)) == pytest.approx(phi(3.0) / phi(5.0))
    assert math.exp(walk.log_acceptance(3.0, 5.0)) == pytest.approx(phi(5.0) / phi(3.0))


def test_walk_accepts_a_move_toward_the_centre_without_drawing_a_test() -> None:
    # heading 0 from (5, 10) toward centre (10, 10): r shrinks, accepted outright.
    rng = scripted(0.0, u_for_rayleigh(1.0))
    move = WALK.explore(state(5.0, 10.0), rng)
    assert move == Move(0.0, pytest.approx(1.0), avoid=False)
    assert rng.drawn == 2


def test_walk_rejects_then_stays_after_max_redraws() -> None:
    # Every candidate heads away (heading pi) by 3 m, and every test uniform is 0.999.
    cfg = WalkConfig(sigma_r_m=1.0, max_redraws=2)
    walk = MetropolisWalk(cfg)
    a = math.exp(walk.log_acceptance(5.0, 8.0))
    assert a < 0.999
    rng = scripted(*([0.5, u_for_rayleigh(3.0), 0.999] * 3))
    move = walk.explore(state(5.0, 10.0), rng)
    assert move.distance_m == 0.0 and not move.avoid
    assert rng.drawn == 9  # 1 + max_redraws candidates, three uniforms each


def test_walk_accepts_an_outward_move_with_probability_ratio() -> None:
    walk = MetropolisWalk(WalkConfig(sigma_r_m=4.0))
    a = math.exp(walk.log_acceptance(5.0, 6.0))
    accepted = walk.explore(state(5.0, 10.0), scripted(0.5, u_for_rayleigh(1.0), a * 0.99))
    assert accepted.distance_m == pytest.approx(1.0)
    rejected_then_stay = MetropolisWalk(WalkConfig(sigma_r_m=4.0, max_redraws=0))
    move = rejected_then_stay.explore(state(5.0, 10.0), scripted(0.5, u_for_rayleigh(1.0), a * 1.01))
    assert move.distance_m == 0.0


def test_streams_are_deterministic_and_differ_by_robot() -> None:
    a = [RandomStream.for_robot(7, 3).uniform() for _ in range(3)]
    b = RandomStream.for_robot(7, 3)
    assert a[0] == b.uniform()
    s0 = RandomStream.for_robot(7, 0)
    s1 = RandomStream.for_robot(7, 1)
    assert [s0.uniform() for _ in range(5)] != [s1.uniform() for _ in range(5)]
    other_seed = RandomStream.for_robot(8, 3)
    assert other_seed.uniform() != a[0]


def test_stream_is_the_documented_derivation() -> None:
    # MODEL.md: robot i of a run seeded s draws random.Random(b"pvfh-swarm/rng/v1 s i").random().
    assert robot_seed(7, 3) == b"pvfh-swarm/rng/v1 7 3"
    reference = random.Random(b"pvfh-swarm/rng/v1 7 3")
    stream = RandomStream.for_robot(7, 3)
    assert [stream.uniform() for _ in range(100)] == [reference.random() for _ in range(100)]
    assert stream.drawn == 100
    stream.rayleigh(1.0)  # a derived variate uses exactly one uniform
    assert stream.drawn == 101


STAT_SEEDS = (0, 1, 7, 12345, 2**31 - 2)
"""Fixed seeds: the statistical checks below are deterministic and cannot flake."""
STAT_DRAWS = 4000


def _draws(seed: int, robot: int, n: int = STAT_DRAWS) -> list[float]:
    stream = RandomStream.for_robot(seed, robot)
    return [stream.uniform() for _ in range(n)]


@pytest.mark.parametrize("seed", STAT_SEEDS)
def test_streams_are_uniform(seed: int) -> None:
    for robot in (0, 1, 499):
        u = _draws(seed, robot)
        assert all(0.0 <= x < 1.0 for x in u)
        assert stats.kstest(u, "uniform").pvalue > 1e-3, (seed, robot)


@pytest.mark.parametrize("seed", STAT_SEEDS)
def test_streams_of_neighbouring_robots_and_seeds_are_uncorrelated(seed: int) -> None:
    # Under independence r ~ N(0, 1/n): 5 sigma is a loose bound that a shared or
    # shifted stream (r near 1, or a lag) would fail at once.
    bound = 5.0 / math.sqrt(STAT_DRAWS)
    streams = {(s, i): _draws(s, i) for s in (seed, seed + 1) for i in (0, 1)}
    for (ka, a), (kb, b) in itertools.combinations(streams.items(), 2):
        assert abs(stats.pearsonr(a, b).statistic) < bound, (ka, kb)
        for lag in (1, 2):  # one stream is not the other shifted by a draw or two
            assert abs(stats.pearsonr(a[lag:], b[:-lag]).statistic) < bound, (ka, kb, lag)
            assert abs(stats.pearsonr(a[:-lag], b[lag:]).statistic) < bound, (ka, kb, lag)


def test_first_draws_across_robots_and_seeds_are_uniform() -> None:
    # What a swarm uses at step 1: robot i's first uniform, over the robots of one
    # seed and over neighbouring seeds of one robot. Neither may follow the id.
    over_robots = [RandomStream.for_robot(3, i).uniform() for i in range(2000)]
    over_seeds = [RandomStream.for_robot(s, 0).uniform() for s in range(2000)]
    for first in (over_robots, over_seeds):
        assert stats.kstest(first, "uniform").pvalue > 1e-3
        assert abs(stats.spearmanr(range(len(first)), first).statistic) < 5.0 / math.sqrt(len(first))


# ------------------------------------------------------------------ back step


def test_backstep_reverses_the_contacted_step() -> None:
    pol = BackStep(WALK)
    last = Move(0.25, 1.7)
    move = pol.decide(state(last=last), contact(0.25), scripted())
    assert move == Move(pytest.approx(0.25 + math.pi), 1.7, avoid=True)


# ------------------------------------------------------------------ stress (Eqs. 1-3)


def test_eq1_amplification_and_cap() -> None:
    pol = StressBased(WALK, StressConfig(a=0.5, a_max=5.0))
    assert [pol.amplification(n) for n in (0, 1, 3, 8, 20)] == [1.0, 1.5, 2.5, 5.0, 5.0]


def test_stress_first_contact_turns_120_and_scales_distance() -> None:
    pol = StressBased(WALK)
    # u = 0.3 < p_left = 0.5 -> left turn; Rayleigh length 1.0; N_cs = 1 -> A = 1.5.
    move = pol.decide(state(last=Move(1.0, 1.0)), contact(1.0), scripted(0.3, u_for_rayleigh(1.0)))
    assert move.heading_rad == pytest.approx(wrap_angle(1.0 + math.radians(120)))
    assert move.distance_m == pytest.approx(1.5)
    assert move.avoid and pol.n_cs == 1 and pol.last_turn == 1
    pol2 = StressBased(WALK)
    move2 = pol2.decide(state(), contact(1.0), scripted(0.7, u_for_rayleigh(1.0)))
    assert move2.heading_rad == pytest.approx(wrap_angle(1.0 - math.radians(120)))
    assert pol2.last_turn == -1


def test_eqs2_3_failure_stress_shifts_probabilities() -> None:
    pol = StressBased(WALK)
    pol.decide(state(), contact(1.0), scripted(0.3, u_for_rayleigh(1.0)))  # left turn
    # The left avoidance move met an obstacle again: N_afs = +1, p_left = 0.5 - 0.1.
    pol.decide(state(), contact(2.0), scripted(0.1, u_for_rayleigh(1.0)))
    assert pol.n_afs == 1
    assert pol.p_left == pytest.approx(0.4) and pol.p_right == pytest.approx(0.6)
    # N_cs: 1 (first) + 1 (second) + |N_afs| = 3.
    assert pol.n_cs == 3
    # Another left failure: N_afs = 2, p_left = 0.4 - 0.2 = 0.2; N_cs = 3 + 1 + 2.
    pol.decide(state(), contact(2.0), scripted(0.9, u_for_rayleigh(1.0)))  # this one turns right
    assert pol.n_afs == 2 and pol.p_left == pytest.approx(0.2) and pol.n_cs == 6
    # A right failure: N_afs = 1, p_left = 0.2 - 0.1 = 0.1.
    pol.decide(state(), contact(2.0), scripted(0.9, u_for_rayleigh(1.0)))
    assert pol.n_afs == 1 and pol.p_left == pytest.approx(0.1)
    assert pol.p_left + pol.p_right == pytest.approx(1.0)


def test_stress_probabilities_are_clamped() -> None:
    pol = StressBased(WALK, StressConfig(b=0.3, p_min=0.05))
    for _ in range(6):  # always turns left (u = 0) and always fails again
        pol.decide(state(), contact(1.0), scripted(0.0, u_for_rayleigh(1.0)))
    assert pol.p_left == pytest.approx(0.05)
    assert pol.p_right == pytest.approx(0.95)
    pol = StressBased(WALK, StressConfig(b=0.3, p_min=0.05))
    for _ in range(6):  # always right
        pol.decide(state(), contact(1.0), scripted(0.999, u_for_rayleigh(1.0)))
    assert pol.p_left == pytest.approx(0.95)


def test_stress_resets_after_three_contact_free_steps() -> None:
    pol = StressBased(WALK)
    pol.decide(state(), contact(1.0), scripted(0.3, u_for_rayleigh(1.0)))
    pol.decide(state(), contact(1.0), scripted(0.3, u_for_rayleigh(1.0)))
    assert pol.n_cs > 0 and pol.p_left != 0.5
    explore = [0.0, u_for_rayleigh(1.0), 0.0]  # a heading, a length, an acceptance uniform
    for i in range(3):
        pol.decide(state(5.0, 10.0), None, scripted(*explore))
        if i < 2:
            assert pol.n_cs > 0
    assert (pol.n_cs, pol.n_afs, pol.p_left) == (0, 0, 0.5)


def test_stress_distance_is_the_amplification_times_the_rayleigh_length() -> None:
    # Eq. 1, d_m = A(N_cs) * d_Ray, with a length of 2 m (at 1 m a product and a quotient agree).
    move = StressBased(WALK).decide(state(), contact(1.0), scripted(0.3, u_for_rayleigh(2.0)))
    assert move.distance_m == pytest.approx(1.5 * 2.0)


def test_stress_turns_left_on_the_lower_p_left_of_the_unit_interval() -> None:
    # P(u < p_left) = p_left for u uniform on [0, 1): u = p_left itself falls to the right turn.
    move = StressBased(WALK).decide(state(), contact(1.0), scripted(0.5, u_for_rayleigh(1.0)))
    assert move.heading_rad == pytest.approx(wrap_angle(1.0 - math.radians(120)))


def test_a_contact_after_an_exploration_step_is_no_avoidance_failure() -> None:
    # Eqs. 2-3 count a failure only when the avoidance move itself meets an obstacle: after a
    # contact-free exploration step (one: no reset yet), the next contact is a first contact again.
    for first_u in (0.3, 0.7):  # a left, then a right avoidance turn
        pol = StressBased(WALK)
        pol.decide(state(), contact(1.0), scripted(first_u, u_for_rayleigh(1.0)))
        pol.decide(state(5.0, 10.0), None, scripted(0.0, u_for_rayleigh(1.0), 0.0))
        pol.decide(state(), contact(2.0), scripted(0.3, u_for_rayleigh(1.0)))
        assert (pol.n_afs, pol.p_left, pol.n_cs) == (0, 0.5, 2), first_u


# ------------------------------------------------------------------ VFH


def test_vfh_density_magnitude_and_sector() -> None:
    pol = ConventionalVFH(WALK, VfhConfig(sectors=72, window_m=3.0))
    pol.map.record(6.5, 5.0)  # 1.5 m east of (5, 5): sector 0, m = 1^2 (1 - 1.5/3) = 0.5
    pol.map.record(5.0, 9.0)  # 4 m north: outside the window
    h = pol.density(5.0, 5.0)
    assert h[0] == pytest.approx(0.5) and sum(h) == pytest.approx(0.5)
    pol.map.record(6.5, 5.1)  # within known radius: certainty 2 -> c^2 = 4
    assert pol.density(5.0, 5.0)[0] == pytest.approx(4 * 0.5)


def test_vfh_smoothing_weights() -> None:
    pol = ConventionalVFH(WALK, VfhConfig(sectors=12, smoothing_l=3))
    h = [0.0] * 12
    h[5] = 7.0
    out = pol.smooth(h)
    # weights 1, 2, 3, 2, 1 over sectors 3..7, divided by 2l + 1 = 7
    assert out[3:8] == pytest.approx([1.0, 2.0, 3.0, 2.0, 1.0])
    assert out[2] == 0.0 and out[8] == 0.0


def test_vfh_heads_for_the_free_sector_nearest_the_centre() -> None:
    pol = ConventionalVFH(WALK)
    # Centre due north; the contact is due north (bearing pi/2) at 0.05 m.
    c = Contact(x=5.0, y=5.05, bearing=math.pi / 2, d_star=0.05, nx=0.0, ny=-1.0)
    move = pol.decide(state(5.0, 5.0, cx=5.0, cy=15.0), c, scripted(u_for_rayleigh(1.0)))
    # The contact falls in sector 18 ([90, 95) deg); smoothing blocks sectors 14..22,
    # so the free sectors nearest to 90 deg are 13 (67.5 deg centre) and 23 (117.5 deg):
    # equally near, the tie goes to the lower index.
    assert math.degrees(move.heading_rad) == pytest.approx(67.5)
    assert move.distance_m == pytest.approx(1.0) and move.avoid
    # Deterministic: the same inputs give the same move.
    pol2 = ConventionalVFH(WALK)
    assert pol2.decide(state(5.0, 5.0, cx=5.0, cy=15.0), c, scripted(u_for_rayleigh(1.0))) == move


def _nearest_free_by_brute_force(smoothed: list[float], goal: float) -> int:
    """The rule of `choose_sector`, written out over every sector."""
    n = len(smoothed)
    free = [k for k, v in enumerate(smoothed) if v <= min(smoothed) + 1e-12]
    dist = {
        k: min(abs((k + 0.5) * TWO_PI / n - wrap_angle(goal)), TWO_PI - abs((k + 0.5) * TWO_PI / n - wrap_angle(goal)))
        for k in free
    }
    return min(k for k in free if dist[k] <= min(dist.values()) + 1e-12)


@settings(max_examples=400, deadline=None)
@given(
    smoothed=st.lists(st.sampled_from([0.0, 0.0, 0.5, 1.0]), min_size=1, max_size=80),
    goal=st.one_of(st.floats(-10.0, 10.0), st.integers(-400, 400)),
)
def test_vfh_sector_search_matches_the_rule_over_every_sector(smoothed: list[float], goal: float | int) -> None:
    # Many ties (few distinct densities); an int goal is that many half sectors:
    # goals on the sectors' edges and centres, where neighbours tie on distance.
    goal_rad = goal * math.pi / len(smoothed) if isinstance(goal, int) else goal
    pol = ConventionalVFH(WALK, VfhConfig(sectors=len(smoothed)))
    assert pol.choose_sector(smoothed, goal_rad) == _nearest_free_by_brute_force(smoothed, goal_rad)


@settings(max_examples=300, deadline=None)
@given(
    points=st.lists(
        st.tuples(st.floats(0.0, 7.0), st.floats(-math.pi, math.pi), st.integers(1, 4)), min_size=0, max_size=12
    ),
    sectors=st.sampled_from([3, 8, 36, 72, 360]),
    lw=st.integers(1, 12),
    window=st.sampled_from([0.5, 3.0, 5.0]),
    goal=st.floats(-10.0, 10.0),
    seed=st.integers(0, 2**16),
)
def test_vfh_decides_as_its_density_smoothing_and_search_say(
    points: list[tuple[float, float, int]], sectors: int, lw: int, window: float, goal: float, seed: int
) -> None:
    """`decide` visits only the sectors a point reached; it must steer as the three public steps, bit for bit."""
    pol = ConventionalVFH(WALK, VfhConfig(sectors=sectors, smoothing_l=lw, window_m=window))
    x, y = 10.0, 10.0
    for r, angle, count in points:  # some on the window's edge exactly (r = window), some beyond it
        px, py = x + r * math.cos(angle), y + r * math.sin(angle)
        for _ in range(count):
            pol.map.record(px, py)
    contact = Contact(x=x + 0.1, y=y, bearing=0.0, d_star=0.1, nx=-1.0, ny=0.0)
    state = RobotState(robot=0, step=3, x_m=x, y_m=y, heading_rad=0.0, centre_x_m=x + goal, centre_y_m=y - goal)
    move = pol.decide(state, contact, RandomStream(random.Random(seed).random))
    smoothed = pol.smooth(pol.density(x, y))  # the map as decide left it (the contact recorded)
    k = pol.choose_sector(smoothed, math.atan2(state.centre_y_m - y, state.centre_x_m - x))
    assert move.heading_rad == wrap_angle((k + 0.5) * TWO_PI / sectors)
    assert move.distance_m == WALK.step_length(RandomStream(random.Random(seed).random))


def test_vfh_decides_as_its_public_steps_when_a_density_is_not_a_number() -> None:
    """A window so small that 1 / window is inf: a point on the robot makes a NaN, wherever -0.0 puts it."""
    pol = ConventionalVFH(WALK, msgspec.convert({"window_m": 1e-310}, VfhConfig))
    state = RobotState(robot=0, step=1, x_m=0.0, y_m=0.0, heading_rad=0.0, centre_x_m=1.0, centre_y_m=0.0)
    contact = Contact(x=-0.0, y=0.0, bearing=0.0, d_star=0.0, nx=1.0, ny=0.0)
    move = pol.decide(state, contact, RandomStream(random.Random(1).random))
    assert any(math.isnan(v) for v in pol.density(0.0, 0.0))
    k = pol.choose_sector(pol.smooth(pol.density(0.0, 0.0)), 0.0)
    assert move.heading_rad == wrap_angle((k + 0.5) * TWO_PI / pol.config.sectors)


@settings(max_examples=200, deadline=None)
@given(
    h=st.lists(st.one_of(st.just(0.0), st.floats(0.0, 9.0)), min_size=1, max_size=80),
    lw=st.integers(1, 12),
)
def test_vfh_smoothing_is_the_circular_sum(h: list[float], lw: int) -> None:
    pol = ConventionalVFH(WALK, VfhConfig(sectors=len(h), smoothing_l=lw))
    n = len(h)
    expected = []
    for k in range(n):
        acc = 0.0
        for j in range(-(lw - 1), lw):
            acc += (lw - abs(j)) * h[(k + j) % n]
        expected.append(acc / (2 * lw + 1))
    assert pol.smooth(h) == expected  # bit for bit: the same sum in the same order


# ------------------------------------------------------------------ p-VFH (Eqs. 4-5)


def test_eq4_eq5_unknown_contact_updates_one_sector() -> None:
    pol = ProbabilisticVFH(WALK, PvfhConfig(sectors=36))
    c = contact(math.radians(47.0), d_star=0.05)  # sector 4 ([40, 50) deg)
    pol.decide(state(), c, scripted(0.5, u_for_rayleigh(1.0)))
    expected = 1.0 - math.exp(0.05)
    assert pol.h[4] == pytest.approx(expected)
    assert all(v == 1.0 for i, v in enumerate(pol.h) if i != 4)
    p = pol.probabilities()
    total = 35.0 + expected
    assert p[4] == 0.0  # H/sum H <= 0 -> 0
    assert p[0] == pytest.approx((1.0 / total) / (35.0 / total))
    assert sum(p) == pytest.approx(1.0)


def test_eq4_decay_kernel_and_partial_update() -> None:
    pol = ProbabilisticVFH(WALK, PvfhConfig(sectors=4, kernel="decay", decay_lambda_m=0.5))
    pol.update(0.1, 0.2)  # sector 0, K = exp(-0.2 / 0.5)
    k = math.exp(-0.4)
    assert pol.h == pytest.approx([1.0 - k, 1.0, 1.0, 1.0])
    total = 4.0 - k
    assert pol.probabilities() == pytest.approx([(1.0 - k) / total, 1 / total, 1 / total, 1 / total])


def test_pvfh_spread_updates_the_cone() -> None:
    pol = ProbabilisticVFH(WALK, PvfhConfig(sectors=36, spread_deg=15.0))
    assert pol.sectors_hit(math.radians(45.0)) == [3, 4, 5]  # centres 35, 45, 55 deg


def test_pvfh_known_contact_backsteps_without_update() -> None:
    pol = ProbabilisticVFH(WALK)
    pol.decide(state(), contact(0.0, x=6.0, y=5.0), scripted(0.5, u_for_rayleigh(1.0)))
    before = list(pol.h)
    last = Move(0.0, 1.2, avoid=True)
    move = pol.decide(state(last=last), contact(0.0, x=6.1, y=5.1), scripted())
    assert move == Move(pytest.approx(math.pi), 1.2, avoid=True)
    assert pol.h == before


def test_pvfh_heading_is_drawn_from_p() -> None:
    pol = ProbabilisticVFH(WALK, PvfhConfig(sectors=4))
    pol.h = [0.0, 0.0, 2.0, 0.0]  # only sector 2 ([pi, 3pi/2)) is open
    pol.update(0.1, -50.0)  # a negligible update (exp(-50)) to refresh the distribution
    for u in (0.0, 0.3, 0.99):
        h = pol.sample_heading(scripted(u))
        assert math.pi <= h <= 1.5 * math.pi
    uniform = ProbabilisticVFH(WALK, PvfhConfig(sectors=36))
    for u in (0.0, 0.123, 0.5, 0.987):
        assert uniform.sample_heading(scripted(u)) == pytest.approx(TWO_PI * u, abs=1e-12)


def test_pvfh_resets_when_every_h_is_used_up() -> None:
    pol = ProbabilisticVFH(WALK, PvfhConfig(sectors=2))
    pol.update(0.1, 0.05)  # sector 0 -> 1 - e^0.05 < 0
    assert pol.resets == 0
    pol.update(math.pi + 0.1, 0.05)  # sector 1 too: sum H < 0 -> reset
    assert pol.resets == 1 and pol.h == [1.0, 1.0]
    events = pol.drain_events()
    assert [e.name for e in events] == ["pvfh_reset"]
    assert pol.drain_events() == []


def test_pvfh_before_any_contact_is_the_base_walk() -> None:
    from pvfh_swarm.agent.policies.none import NoAvoidance

    a = ProbabilisticVFH(WALK)
    b = NoAvoidance(WALK)
    ra, rb = RandomStream.for_robot(3, 0), RandomStream.for_robot(3, 0)
    for i in range(200):
        s = state(3.0 + (i % 7), 4.0 + (i % 5))
        ma, mb = a.decide(s, None, ra), b.decide(s, None, rb)
        assert ma.distance_m == mb.distance_m
        assert ma.heading_rad == pytest.approx(mb.heading_rad, abs=1e-12)


# ------------------------------------------------------------------ registry and contract


def test_every_policy_module_is_registered() -> None:
    helpers = {"__init__", "base", "localmap"}
    modules = {p.stem for p in (ROOT / "agent" / "policies").glob("*.py")} - helpers
    registered = {cls.__module__.rsplit(".", 1)[1] for cls in REGISTRY.values()}
    assert modules == registered
    assert set(POLICY_NAMES) == {"none", "backstep", "stress", "vfh", "pvfh"}


FORBIDDEN_IN_POLICIES = FORBIDDEN_IMPORTS
"""What no policy module may import: the world, the transport, the log, a clock (the list `check_policy` holds)."""


def _plugin_sources(module: str) -> list[Path]:
    """The source files of a plugin's module (every .py of its package), found without importing it."""
    spec = importlib.util.find_spec(module.split(".", 1)[0])
    assert spec is not None and spec.origin is not None, f"cannot find plugin module {module}"
    origin = Path(spec.origin)
    return sorted(origin.parent.rglob("*.py")) if origin.name == "__init__.py" else [origin]


POLICY_SOURCES = [
    *((p.name, p) for p in sorted((ROOT / "agent" / "policies").glob("*.py"))),
    *((f"{e.name}:{p.name}", p) for e in PLUGINS for p in _plugin_sources(e.value.split(":", 1)[0])),
]
"""(label, file) of every policy module, built-in and plugin."""


@pytest.mark.parametrize(("label", "path"), POLICY_SOURCES, ids=[label for label, _ in POLICY_SOURCES])
def test_policies_never_import_the_world_or_the_transport(label: str, path: Path) -> None:
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        for n in names:
            assert not any(n == f or n.startswith(f + ".") for f in FORBIDDEN_IN_POLICIES), f"{label} imports {n}"


def test_policy_tables_are_validated_naming_the_field() -> None:
    with pytest.raises(ConfigError, match=r"pvfh\.scope"):
        policy_config("pvfh", {"pvfh": {"scope": "sometimes"}})
    with pytest.raises(ConfigError, match=r"stress\.bogus"):
        policy_config("stress", {"stress": {"bogus": 1}})
    with pytest.raises(ValueError, match="expected one of none, backstep"):
        policy_config("astar", {})


contacts = st.one_of(
    st.none(),
    st.builds(
        Contact,
        x=st.floats(0, 20),
        y=st.floats(0, 20),
        bearing=st.floats(-10, 10),
        d_star=st.floats(0, 0.05),
        nx=st.just(1.0),
        ny=st.just(0.0),
    ),
)


@pytest.mark.parametrize("name", ALL_POLICIES)
@settings(max_examples=60, deadline=None)
@given(
    seq=st.lists(st.tuples(st.floats(0.1, 19.9), st.floats(0.1, 19.9), contacts), min_size=1, max_size=12),
    seed=st.integers(0, 2**32 - 1),
)
def test_policy_contract_valid_and_deterministic(
    name: str, seq: list[tuple[float, float, Contact | None]], seed: int
) -> None:
    def play() -> list[Move]:
        pol = make_policy(name, {}, WALK)
        rng = RandomStream.for_robot(seed, 0)
        moves: list[Move] = []
        last = None
        for x, y, c in seq:
            m = pol.decide(state(x, y, last=last), c, rng)
            moves.append(m)
            last = m
        return moves

    first = play()
    for m in first:
        assert math.isfinite(m.heading_rad) and 0.0 <= m.heading_rad < TWO_PI
        assert math.isfinite(m.distance_m) and m.distance_m >= 0.0
    assert play() == first
