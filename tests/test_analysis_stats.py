"""The statistics against values worked out by hand (scipy.stats must agree with them)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pvfh_swarm.analysis.stats import EXACT_MW_MAX_N, bootstrap_ci, fisher_exact, group_rng, mann_whitney_u


def test_bootstrap_ci_hand_values() -> None:
    # Means of resamples of [0, 1]: 0 (1/4), 0.5 (1/2), 1 (1/4): the 2.5% and 97.5% points are 0 and 1.
    assert bootstrap_ci([0.0, 1.0], np.random.default_rng(1)) == (0.0, 1.0)
    assert bootstrap_ci([5.0, 5.0, 5.0], np.random.default_rng(1)) == (5.0, 5.0)
    assert bootstrap_ci([3.0], np.random.default_rng(1)) == (3.0, 3.0)
    assert bootstrap_ci([], np.random.default_rng(1)) is None
    x = [float(v) for v in range(1, 11)]
    a = bootstrap_ci(x, np.random.default_rng(7))
    assert a == bootstrap_ci(x, np.random.default_rng(7))  # seeded: reproducible
    assert a is not None
    # Normal theory: 5.5 +- 1.96 * s / sqrt(n) = 5.5 +- 1.78; the bootstrap is a little narrower.
    assert 3.5 < a[0] < 4.1 and 6.9 < a[1] < 7.5


def test_bootstrap_ci_is_the_percentile_interval_of_one_batch_of_resampled_means() -> None:
    # Written out: 10 000 resamples drawn at once from the group's stream, linear-interpolated quantiles.
    x = np.array([12.0, 40.0, 33.0, 18.0, 90.0, 51.0])
    idx = group_rng(("sim1", "pvfh", "")).integers(0, x.size, size=(10_000, x.size))
    low, high = np.quantile(x[idx].mean(axis=1), [0.025, 0.975])
    got = bootstrap_ci(x.tolist(), group_rng(("sim1", "pvfh", "")))
    assert got == pytest.approx((low, high), rel=1e-12)
    assert got != bootstrap_ci(x.tolist(), group_rng(("sim1", "vfh", "")))  # each group its own stream


def test_mann_whitney_exact_and_normal_against_hand_values() -> None:
    # scipy's documentation example: U = 17, exact two-sided p = 2 * 7 / C(9, 4) = 1/9.
    mw = mann_whitney_u([19, 22, 16, 29, 24], [20, 11, 17, 12])
    assert (mw.u, mw.method) == (17.0, "exact")
    assert mw.p_value == pytest.approx(14 / 126)
    assert mann_whitney_u([1, 2, 3], [4, 5, 6]).p_value == pytest.approx(0.1)  # 2 / C(6, 3)
    # With ties: ranks 1, 3, 3, 5.5 | 3, 5.5, 7.5, 7.5, 9 -> U1 = 12.5 - 10 = 2.5.
    mw = mann_whitney_u([1, 2, 2, 3], [2, 3, 4, 4, 5])
    assert (mw.u, mw.method) == (2.5, "normal")
    var = 4 * 5 / 12 * (10 - (24 + 6 + 6) / (9 * 8))
    z = (abs(2.5 - 10.0) - 0.5) / math.sqrt(var)
    assert mw.p_value == pytest.approx(math.erfc(z / math.sqrt(2)))
    assert mann_whitney_u([1, 1], [1, 1]).p_value == 1.0
    with pytest.raises(ValueError):
        mann_whitney_u([], [1.0])


def test_mann_whitney_is_exact_only_without_ties_and_for_small_samples() -> None:
    small = list(range(EXACT_MW_MAX_N))
    assert mann_whitney_u(small, [v + 0.5 for v in small]).method == "exact"
    big = list(range(EXACT_MW_MAX_N + 1))
    mw = mann_whitney_u(big, [v + 0.5 for v in big])
    assert mw.method == "normal"
    # No ties, n1 = n2 = 21: U = 210, sigma^2 = 21 * 21 * 43 / 12, continuity corrected.
    z = (abs(mw.u - 220.5) - 0.5) / math.sqrt(21 * 21 * 43 / 12)
    assert mw.p_value == pytest.approx(math.erfc(z / math.sqrt(2)))


def test_fisher_exact_hand_value() -> None:
    # [[10, 0], [6, 4]]: tables as or less likely than P(a = 10) = C(10,10) C(10,6) / C(20,16) = 210 / 4845,
    # i.e. a = 10 and a = 6 (the same probability): 2 * 210 / 4845.
    assert fisher_exact(10, 0, 6, 4) == pytest.approx(420 / 4845)
    assert fisher_exact(3, 3, 3, 3) == pytest.approx(1.0)
    assert fisher_exact(0, 0, 0, 0) == 1.0
