"""The statistics of the tables, from `scipy.stats`: Mann-Whitney U, Fisher's exact test, the bootstrap CI.

Each function names the scipy method it uses, so a reader can check the call
against scipy's documentation:

* `mann_whitney_u`: `scipy.stats.mannwhitneyu`, two-sided, with the method chosen
  here rather than by scipy's "auto": ``method="exact"`` when neither sample has
  ties and both have at most `EXACT_MW_MAX_N` values (where the exact null
  distribution is valid and cheap), else ``method="asymptotic"`` (normal
  approximation with tie and continuity correction);
* `fisher_exact`: `scipy.stats.fisher_exact`, two-sided;
* `bootstrap_ci`: `scipy.stats.bootstrap`, percentile method, of the mean, with
  a generator the caller seeds (`group_rng`: one stable stream per summary group).

scipy is imported on first use, so that the command-line tools can report a
missing ``[analysis]`` extra before anything needs it.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

BOOTSTRAP_SAMPLES = 10_000
"""Bootstrap resamples per confidence interval."""
BOOTSTRAP_SEED = 20240601
"""Base seed of the bootstrap; each group mixes in a hash of its key."""
EXACT_MW_MAX_N = 20
"""Mann-Whitney p-values are exact when there are no ties and both samples are at most this big."""

METHOD_EXACT = "exact"
METHOD_NORMAL = "normal"
"""Our name for scipy's ``method="asymptotic"`` (the label the tables have always shown)."""


@dataclass(frozen=True, slots=True)
class MannWhitney:
    """A two-sided Mann-Whitney U test.

    Attributes:
        u: U of the first sample (number of pairs where it is larger, ties count 1/2).
        p_value: Two-sided p-value.
        method: `METHOD_EXACT` or `METHOD_NORMAL` (normal approximation, tie and continuity corrected).
    """

    u: float
    p_value: float
    method: str


def sample_std(values: Sequence[float]) -> float | None:
    """Sample standard deviation (ddof = 1); None for fewer than two values."""
    if len(values) < 2:
        return None
    return float(np.std(np.asarray(values, dtype=np.float64), ddof=1))


def bootstrap_ci(
    values: Sequence[float], rng: np.random.Generator, level: float = 0.95, samples: int = BOOTSTRAP_SAMPLES
) -> tuple[float, float] | None:
    """Percentile-bootstrap confidence interval of the mean (`scipy.stats.bootstrap`).

    All `samples` resamples are drawn in one batch from `rng`, so the interval
    depends only on the values and the generator's state.

    Args:
        values: The sample.
        rng: The random generator to resample with (seeded by the caller).
        level: Confidence level.
        samples: Number of bootstrap resamples.

    Returns:
        (low, high), or None for an empty sample ((x, x) for a single value, which
        scipy does not resample).
    """
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        return None
    if x.size == 1:
        return float(x[0]), float(x[0])
    from scipy import stats

    res = stats.bootstrap(
        (x,),
        np.mean,
        n_resamples=samples,
        batch=None,
        vectorized=True,
        confidence_level=level,
        alternative="two-sided",
        method="percentile",
        rng=rng,
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def group_rng(key: Sequence[str], seed: int = BOOTSTRAP_SEED) -> np.random.Generator:
    """A generator seeded from `seed` and a stable hash of the group key."""
    digest = zlib.crc32("\x1f".join(key).encode("utf-8"))
    return np.random.default_rng(np.random.SeedSequence([seed, digest]))


def mann_whitney_u(x: Sequence[float], y: Sequence[float]) -> MannWhitney:
    """Two-sided Mann-Whitney U test of `x` against `y` (`scipy.stats.mannwhitneyu`).

    Exact when neither sample has ties and both have at most `EXACT_MW_MAX_N`
    values; otherwise scipy's asymptotic method, with tie correction and
    continuity correction.

    Args:
        x: First sample (U is reported for it).
        y: Second sample.

    Returns:
        U of `x`, the p-value and the method.

    Raises:
        ValueError: If a sample is empty.
    """
    a = np.asarray(x, dtype=np.float64)
    b = np.asarray(y, dtype=np.float64)
    if a.size == 0 or b.size == 0:
        raise ValueError("Mann-Whitney U needs two non-empty samples")
    from scipy import stats

    _, counts = np.unique(np.concatenate([a, b]), return_counts=True)
    ties = bool(np.any(counts > 1))
    exact = not ties and a.size <= EXACT_MW_MAX_N and b.size <= EXACT_MW_MAX_N
    res = stats.mannwhitneyu(
        a, b, use_continuity=True, alternative="two-sided", method="exact" if exact else "asymptotic"
    )
    return MannWhitney(float(res.statistic), float(res.pvalue), METHOD_EXACT if exact else METHOD_NORMAL)


def fisher_exact(a: int, b: int, c: int, d: int) -> float:
    """Two-sided Fisher exact p-value of the 2x2 table [[a, b], [c, d]] (`scipy.stats.fisher_exact`).

    Raises:
        ValueError: a count is negative (as scipy refuses it, also for a table whose counts sum to 0).
    """
    if min(a, b, c, d) < 0:
        raise ValueError(f"Fisher's exact test needs nonnegative counts, got [[{a}, {b}], [{c}, {d}]]")
    if a + b + c + d == 0:
        return 1.0
    from scipy import stats

    return float(stats.fisher_exact([[a, b], [c, d]], alternative="two-sided").pvalue)
