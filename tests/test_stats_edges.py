"""The edges of `analysis.stats` that mutation testing found unguarded, each against a hand value.

docs/RESULTS.md says its confidence intervals are 10 000 seeded percentile-bootstrap
resamples of the mean; these tests write that out with numpy (the seed spelled as a
number, not imported) on data whose resampled means are not a handful of values,
so a different resample count or seed changes the interval.
"""

from __future__ import annotations

import dataclasses
import math
import zlib

import numpy as np
import pytest
from test_summary_pairwise import group

from pvfh_swarm.analysis.stats import bootstrap_ci, fisher_exact, group_rng, mann_whitney_u, sample_std
from pvfh_swarm.analysis.summary import summarize

SPREAD = [12.0 + 7.3 * math.sqrt(i) + 0.37 * i * i for i in range(1, 13)]
"""Twelve distinct, irregular values: their bootstrap means take thousands of values."""


def percentile_interval(
    x: list[float], seed: int, key: tuple[str, ...], resamples: int = 10_000
) -> tuple[float, float]:
    """The documented interval written out: one batch of resamples from the group's stream."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32("\x1f".join(key).encode())]))
    a = np.asarray(x)
    means = a[rng.integers(0, a.size, size=(resamples, a.size))].mean(axis=1)
    low, high = np.quantile(means, [0.025, 0.975])
    return float(low), float(high)


def test_the_default_bootstrap_is_ten_thousand_resamples() -> None:
    key = ("sim1", "pvfh", "")
    got = bootstrap_ci(SPREAD, group_rng(key))
    assert got == pytest.approx(percentile_interval(SPREAD, 20240601, key), rel=1e-12)
    assert got != pytest.approx(percentile_interval(SPREAD, 20240601, key, resamples=9_999), rel=1e-12)


def test_the_summary_interval_is_seeded_as_documented() -> None:
    steps = [round(v) for v in SPREAD]
    (row,) = summarize(group("pvfh", steps))
    want = percentile_interval([float(s) for s in steps], 20240601, ("sim1", "pvfh", ""))
    assert row.steps_ci95 == pytest.approx(want, rel=1e-12)
    assert row.steps_ci95 != pytest.approx(
        percentile_interval([float(s) for s in steps], 20240602, ("sim1", "pvfh", "")), rel=1e-12
    )


def test_sample_std_of_two_values() -> None:
    assert sample_std([1.0, 3.0]) == pytest.approx(math.sqrt(2.0))  # ddof = 1: ((1 + 1) / 1) ** 0.5
    assert sample_std([4.0]) is None


def test_an_empty_second_sample_is_refused_too() -> None:
    with pytest.raises(ValueError, match="two non-empty samples"):
        mann_whitney_u([1.0, 2.0], [])


def test_fisher_when_the_counts_sum_to_twice_the_last() -> None:
    # [[2, 0], [0, 2]]: margins 2, 2; P(a) = C(2, a) C(2, 2 - a) / C(4, 2) = 1/6, 4/6, 1/6;
    # a = 2 and a = 0 are as unlikely: p = 1/3.
    assert fisher_exact(2, 0, 0, 2) == pytest.approx(1 / 3)


def test_a_test_result_cannot_be_changed() -> None:
    mw = mann_whitney_u([1.0, 2.0], [3.0, 4.0])
    with pytest.raises(dataclasses.FrozenInstanceError):
        mw.p_value = 0.0  # type: ignore[misc]


def test_fisher_refuses_a_negative_count() -> None:
    # A count below zero is a broken table, not "no evidence": scipy refuses it, and so must the
    # shortcut for an empty table (a negative total, a total of one made with a negative count,
    # a zero product a * b, a sum of zero made with a negative count: none of these tables is empty).
    for table in ((-1, 0, 0, 0), (0, 0, -2, 0), (3, 0, 0, -1), (2, -1, 0, 0), (1, -1, 0, 0)):
        with pytest.raises(ValueError, match="nonnegative"):
            fisher_exact(*table)
    # A table with one row or column empty has a single arrangement: p = 1 (scipy's own answer).
    assert fisher_exact(5, 0, 0, 0) == 1.0 and fisher_exact(0, 0, 0, 0) == 1.0
