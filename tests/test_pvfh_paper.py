"""p-VFH (the paper's Sec. IV, Algorithm 1) by hand values: Eq. 4 with a spread, the scope, the reset.

test_policies.py checks Eqs. 4-5 on one sector and the contract; these check the
parts only the golden trap-study regression used to catch: the update applied to
every sector of the spread cone, exploration headings drawn from p under
``scope = "always"`` (and not under ``"on_contact"``), and the reset once sum H
reaches 0 (docs/MODEL.md: "If sum H reaches 0, every H resets to 1 and the reset is logged").

The uniforms are scripted, so each heading is worked out by hand: with p
concentrated on sector k of n, a uniform u falls in k's share of the CDF and the
heading is (k + (u - lo) / (hi - lo)) * 2 pi / n.
"""

from __future__ import annotations

import math

import pytest

from pvfh_swarm.agent.policies.pvfh import ProbabilisticVFH
from pvfh_swarm.agent.rng import RandomStream
from pvfh_swarm.agent.walk import MetropolisWalk, Move, RobotState
from pvfh_swarm.config.policies import PvfhConfig
from pvfh_swarm.config.scenario import WalkConfig
from pvfh_swarm.protocol.messages import Contact

# sigma_r so wide that every candidate passes the Metropolis test with the uniform 0.0
WIDE = MetropolisWalk(WalkConfig(step_sigma_m=1.0, step_max_m=3.0, mu_m=0.0, sigma_r_m=1e5, max_redraws=0))
K_PAPER = math.exp(0.05)
"""Eq. 4's K(d*) = exp(d*) at d* = 0.05 m (the stop margin): a little over 1."""


def scripted(*values: float) -> RandomStream:
    queue = list(values)

    def next_uniform() -> float:
        if not queue:
            raise AssertionError("the test's scripted uniforms ran out")
        return queue.pop(0)

    return RandomStream(next_uniform)


def u_len(d: float) -> float:
    """The uniform the Rayleigh(1) inverse transform maps to length d."""
    return 1.0 - math.exp(-(d * d) / 2.0)


def at(x: float = 5.0, y: float = 5.0, last: Move | None = None) -> RobotState:
    return RobotState(robot=0, step=3, x_m=x, y_m=y, heading_rad=0.25, centre_x_m=10.0, centre_y_m=10.0, last_move=last)


def hit(bearing_deg: float, x: float, y: float = 5.0, d_star: float = 0.05) -> Contact:
    return Contact(x=x, y=y, bearing=math.radians(bearing_deg), d_star=d_star, nx=-1.0, ny=0.0)


def only_sector_open(scope: str, k: int = 2) -> ProbabilisticVFH:
    """n = 4 with K = 1 (decay kernel, d* = 0): every sector but k used up, e.g. H = [0, 0, 1, 0]."""
    pol = ProbabilisticVFH(WIDE, PvfhConfig(sectors=4, kernel="decay", scope=scope))  # type: ignore[arg-type]
    for other in sorted({0, 1, 2, 3} - {k}):
        pol.update(other * math.pi / 2 + 0.1, 0.0)
    assert pol.h == [1.0 if i == k else 0.0 for i in range(4)] and pol.resets == 0
    return pol


# ------------------------------------------------------------------ Eq. 4 over the spread cone


def test_eq4_with_a_spread_wears_down_every_sector_of_the_cone() -> None:
    pol = ProbabilisticVFH(WIDE, PvfhConfig(sectors=36, spread_deg=12.0))
    pol.update(math.radians(45.0), 0.05)  # sector 4 (40-50 deg); centres 35 and 55 deg are 10 deg away
    want = [1.0] * 36
    for k in (3, 4, 5):
        want[k] = 1.0 - K_PAPER
    assert pol.h == pytest.approx(want)
    # Eq. 5: p = H / sum H, the three negative ones set to 0, renormalised over the 33 others.
    p = pol.probabilities()
    assert [p[k] for k in (3, 4, 5)] == [0.0, 0.0, 0.0]
    assert p[0] == pytest.approx(1.0 / 33.0)


def test_eq4_without_a_spread_wears_down_one_sector_and_a_narrow_cone_the_same() -> None:
    for spread in (0.0, 4.0):
        pol = ProbabilisticVFH(WIDE, PvfhConfig(sectors=36, spread_deg=spread))
        pol.update(math.radians(45.0), 0.05)
        assert [k for k, v in enumerate(pol.h) if v != 1.0] == [4], spread


def test_eq4_cone_includes_a_sector_whose_centre_is_exactly_spread_away() -> None:
    # n = 4 (90 deg sectors), K = 1: a bearing of 45 deg (sector 0's centre) with a 90 deg
    # spread reaches the centres at 135 and 315 deg exactly ("within" includes the bound),
    # not 225 deg (180 away).
    pol = ProbabilisticVFH(WIDE, PvfhConfig(sectors=4, spread_deg=90.0, kernel="decay"))
    assert pol.sectors_hit(math.pi / 4) == [0, 1, 3]
    pol.update(math.pi / 4, 0.0)
    assert pol.h == [0.0, 0.0, 1.0, 0.0]
    # A bearing on the edge between sectors 3 and 0 is 45 deg from both their centres.
    edge = ProbabilisticVFH(WIDE, PvfhConfig(sectors=4, spread_deg=45.0))
    assert edge.sectors_hit(0.0) == [0, 3]


def test_eq4_a_bearing_just_below_2pi_wears_down_the_last_sector() -> None:
    # Sector k spans [k, k+1) * 2 pi / n: the largest float below 2 pi is in sector n - 1,
    # though with n = 12 its quotient by the width rounds up to 12.0.
    below = math.nextafter(2.0 * math.pi, 0.0)
    for n in (3, 12, 36):
        pol = ProbabilisticVFH(WIDE, PvfhConfig(sectors=n, kernel="decay"))
        assert pol.sector_of(below) == n - 1
        pol.update(below, 0.0)
        assert [k for k, v in enumerate(pol.h) if v != 1.0] == [n - 1], n


def test_an_unknown_contact_updates_the_cone_and_avoids_along_p() -> None:
    pol = ProbabilisticVFH(WIDE, PvfhConfig(sectors=36, spread_deg=12.0))
    move = pol.decide(at(), hit(45.0, x=6.0), scripted(0.0, u_len(1.5)))
    assert [k for k, v in enumerate(pol.h) if v != 1.0] == [3, 4, 5]
    # u = 0 falls in sector 0 (p = 1/33), at its start: heading 0; avoidance moves skip Metropolis.
    assert move == Move(0.0, pytest.approx(1.5), avoid=True)
    # u = 0.1 -> 3.3 shares of 1/33 in: sectors 0..2 take 3, then 3..5 (p = 0) are skipped,
    # so it lands 0.3 into sector 6: (6 + 0.3) * 10 deg.
    assert pol.sample_heading(scripted(0.1)) == pytest.approx(math.radians(63.0))


def test_eq5_p_is_the_ratios_of_h_however_small_its_values() -> None:
    # Eq. 5 by hand: H = [1, 3, 0, -1] * 1e-200, sum 3e-200: H / sum H = [1/3, 1, 0, -1/3];
    # the negative one set to 0 and renormalised: [1/4, 3/4, 0, 0], as at any scale.
    pol = ProbabilisticVFH(WIDE, PvfhConfig(sectors=4))
    pol.h = [1e-200, 3e-200, 0.0, -1e-200]
    assert pol.probabilities() == pytest.approx([0.25, 0.75, 0.0, 0.0])


def test_a_heading_can_be_drawn_from_the_last_sector_alone() -> None:
    pol = only_sector_open("always", k=3)
    # The CDF is [0, 0, 0, 1]: u = 0.5 is half way into sector 3: (3 + 0.5) * 90 deg.
    assert pol.sample_heading(scripted(0.5)) == pytest.approx(math.radians(315.0))


# ------------------------------------------------------------------ the scope


def test_scope_always_draws_exploration_headings_from_p() -> None:
    pol = only_sector_open("always")
    move = pol.decide(at(), None, scripted(0.25, u_len(1.0), 0.0))
    # The whole CDF is sector 2's: u = 0.25 is a quarter into it: (2 + 0.25) * 90 deg.
    assert move.heading_rad == pytest.approx(math.radians(202.5))
    assert (move.distance_m, move.avoid) == (pytest.approx(1.0), False)


def test_scope_on_contact_explores_with_the_base_walks_uniform_heading() -> None:
    pol = only_sector_open("on_contact")
    move = pol.decide(at(), None, scripted(0.25, u_len(1.0), 0.0))
    assert move.heading_rad == pytest.approx(math.radians(90.0))  # 2 pi u, the histogram unused
    # ... but the step after an unknown contact is drawn from p under either scope.
    avoid = pol.decide(at(), hit(10.0, x=6.0), scripted(0.5, u_len(1.0)))
    assert avoid.avoid and avoid.heading_rad == pytest.approx(math.radians(225.0))


def test_a_known_contact_with_known_explore_neither_updates_nor_backsteps() -> None:
    pol = ProbabilisticVFH(WIDE, PvfhConfig(sectors=4, known="explore", scope="on_contact"))
    pol.decide(at(), hit(10.0, x=6.0), scripted(0.0, u_len(1.0)))
    before = list(pol.h)
    move = pol.decide(at(last=Move(1.0, 2.0, avoid=True)), hit(10.0, x=6.1), scripted(0.5, u_len(1.0), 0.0))
    assert pol.h == before
    assert move == Move(pytest.approx(math.pi), pytest.approx(1.0), avoid=False)  # explored: 2 pi * 0.5


# ------------------------------------------------------------------ the reset


def test_reset_once_sum_h_reaches_exactly_zero() -> None:
    pol = ProbabilisticVFH(WIDE, PvfhConfig(sectors=2, kernel="decay"))
    pol.update(0.1, 0.0)  # K = exp(0) = 1: H = [0, 1], sum 1: no reset
    assert (pol.h, pol.resets, pol.probabilities()) == ([0.0, 1.0], 0, [0.0, 1.0])
    pol.update(math.pi + 0.1, 0.0)  # H = [0, 0]: sum H = 0
    assert (pol.h, pol.resets) == ([1.0, 1.0], 1)
    assert pol.probabilities() == [0.5, 0.5]
    assert [(e.name, e.detail) for e in pol.drain_events()] == [("pvfh_reset", "histogram reset #1")]


def test_reset_once_sum_h_reaches_exactly_zero_with_a_sector_still_open() -> None:
    pol = ProbabilisticVFH(WIDE, PvfhConfig(sectors=2, kernel="decay"))
    pol.update(0.1, 0.0)
    pol.update(0.2, 0.0)  # K = 1 twice on sector 0: H = [-1, 1], sum H = 0 though H1 = 1
    assert (pol.h, pol.resets) == ([1.0, 1.0], 1)


def test_reset_when_the_sum_goes_below_zero_with_a_sector_still_open() -> None:
    pol = ProbabilisticVFH(WIDE, PvfhConfig(sectors=3))
    pol.update(0.1, 0.05)
    pol.update(0.2, 0.05)  # sector 0 twice: H0 = 1 - 2 K = -1.10, sum H = 0.90 > 0: no reset
    assert pol.resets == 0
    assert pol.h[0] == pytest.approx(1.0 - 2.0 * K_PAPER)
    assert pol.probabilities() == pytest.approx([0.0, 0.5, 0.5])
    pol.update(2.2, 0.05)  # sector 1: H1 = 1 - K; sum H = 3 - 3 K < 0 although H2 = 1
    assert (pol.h, pol.resets) == ([1.0, 1.0, 1.0], 1)
    assert pol.probabilities() == pytest.approx([1 / 3, 1 / 3, 1 / 3])
    pol.update(0.1, 0.05)
    pol.update(2.2, 0.05)  # one each, sum H = 3 - 2 K > 0: a second reset needs more
    assert pol.resets == 1
    assert [e.detail for e in pol.drain_events()] == ["histogram reset #1"]


def _scanned_heading(cdf: list[float], sectors: int, u: float) -> float:
    """The heading draw as it was first written: a scan of the CDF for the first sector past u."""
    lo = 0.0
    for k, hi in enumerate(cdf):
        if u < hi:
            return (k + min(max((u - lo) / (hi - lo), 0.0), 1.0)) * (2 * math.pi / sectors)
        lo = hi
    raise AssertionError("the cdf ends at 1.0")


def test_the_heading_draw_finds_its_sector_as_a_scan_would_bit_for_bit() -> None:
    """Sectors are found by bisection: the same sector, and the same float, as the scan, with empty
    sectors (a flat stretch of the CDF) and draws landing exactly on a sector's bound."""
    import random

    rng = random.Random(5)
    for _ in range(300):
        sectors = rng.choice((2, 4, 36, 72))
        pol = ProbabilisticVFH(WIDE, PvfhConfig(sectors=sectors))
        pol.h = [0.0 if rng.random() < 0.3 else rng.random() for _ in range(sectors)]
        pol.h[rng.randrange(sectors)] = 1.0  # one sector at least can be drawn
        pol._update_distribution()
        draws = [rng.random() for _ in range(20)] + [0.0, *pol._cdf[:-1]]
        for u in (u for u in draws if u < 1.0):  # (a sum of the sectors may round to 1.0 before the last)
            assert pol.sample_heading(RandomStream(iter([u]).__next__)) == _scanned_heading(pol._cdf, sectors, u)
