"""The pairwise tests as the analyser builds them, on constructed run rows, against hand values and scipy.

`analysis.stats` is checked against hand values on its own (test_analysis_stats.py);
these tests check what `analysis.summary` hands it: the 2x2 table of successes and
failures (not successes and runs), the two samples in the right order (U is the
tested group's), the steps of successful finished runs only, and the tie handling
when the tied values are split across the two samples.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import pytest
from scipy import stats

from pvfh_swarm.analysis.summary import PairwiseRow, SummaryRow, pairwise, reference_for, summarize
from pvfh_swarm.analysis.tables import SOURCE_METADATA, RunRow


def run_row(
    policy: str,
    seed: int,
    steps: int | None,
    *,
    scenario: str = "sim1",
    variant: str = "",
    failure: str | None = None,
    robots: int = 1,
    reached: int | None = None,
) -> RunRow:
    """A finished (or failed) run: success iff `steps` is given and the run did not fail."""
    success = steps is not None and failure is None
    n_reached = (robots if success else 0) if reached is None else reached
    return RunRow(
        run=seed,
        run_id=f"{scenario}-{policy}-{variant}-s{seed}",
        path=f"/logs/{policy}-{seed}.mcap",
        scenario=scenario,
        policy=policy,
        variant=variant,
        overrides=(),
        seed=seed,
        robots=robots,
        max_steps=200,
        measure="goal",
        target_ratio=0.8,
        transport="inproc",
        success=success,
        steps=steps if success else None,
        robot_steps={r: steps or 1 for r in range(n_reached)},
        final_coverage=0.5,
        steps_run=steps or 200,
        robots_lost=0,
        failure=failure,
        result_source=SOURCE_METADATA,
        truncated=False,
        bad_payloads=0,
    )


def group(policy: str, steps: Sequence[int | None], scenario: str = "sim1", variant: str = "") -> list[RunRow]:
    """One run per entry of `steps` (None: a run that did not reach the goal), seeds 0, 1, ..."""
    return [run_row(policy, seed, s, scenario=scenario, variant=variant) for seed, s in enumerate(steps)]


def pairwise_of(rows: Sequence[RunRow]) -> dict[str, PairwiseRow]:
    return {t.policy: t for t in pairwise(summarize(rows))}


def u_by_pairs(x: Sequence[float], y: Sequence[float]) -> float:
    """U of x, counted: the pairs where x is larger, ties counting one half."""
    return sum(1.0 if a > b else 0.5 if a == b else 0.0 for a in x for b in y)


# ------------------------------------------------------------------ Fisher on the success counts


def test_fisher_is_on_successes_and_failures_ten_of_ten_against_three_of_ten() -> None:
    rows = group("pvfh", [20] * 10) + group("vfh", [30, 31, 32] + [None] * 7)
    t = pairwise_of(rows)["vfh"]
    assert (t.success, t.success_reference) == ("3/10", "10/10")
    # [[3, 7], [10, 0]]: P(a) = C(13, a) C(7, 10 - a) / C(20, 10); a = 3 and a = 10 are the two
    # tables as unlikely as the one seen (286 / 184756 each), every other one is likelier.
    assert t.success_p == pytest.approx(2 * 286 / 184756)
    assert t.success_p == pytest.approx(0.0031, abs=5e-5)
    assert t.success_p == pytest.approx(stats.fisher_exact([[3, 7], [10, 0]]).pvalue)


def test_fisher_leaves_failed_runs_out_of_the_table() -> None:
    # 3 successes of 5 finished runs (5 more failed: the world did not finish them) vs 5 of 5.
    rows = group("pvfh", [20] * 5)
    rows += group("vfh", [30, 31, 32, None, None])
    rows += [run_row("vfh", 10 + i, None, failure="world lost") for i in range(5)]
    t = pairwise_of(rows)["vfh"]
    assert t.success == "3/5"
    assert t.success_p == pytest.approx(stats.fisher_exact([[3, 2], [5, 0]]).pvalue)
    # P(a) = C(8, a) C(2, 5 - a) / C(10, 5): 56, 140, 56 / 252 for a = 3, 4, 5.
    assert t.success_p == pytest.approx(112 / 252)


def test_fisher_is_the_same_either_way_round() -> None:
    rows = group("pvfh", [20, 21, None, None]) + group("vfh", [30, 31, 32, 33, 34, 35, None, None])
    t = pairwise_of(rows)["vfh"]
    assert t.success_p == pytest.approx(stats.fisher_exact([[6, 2], [2, 2]]).pvalue)
    assert t.success_p == pytest.approx(stats.fisher_exact([[2, 2], [6, 2]]).pvalue)
    assert t.success_p < 1.0


# ------------------------------------------------------------------ Mann-Whitney on the steps


def test_mann_whitney_u_is_the_tested_groups_both_directions() -> None:
    ref = [20, 22, 25, 27]
    slower = [30, 33, 35, 40, 41]
    faster = [10, 11, 12]
    rows = group("pvfh", ref) + group("vfh", slower) + group("none", faster)
    t = pairwise_of(rows)
    # Every slower step beats every reference step: U = 5 * 4; every faster one loses: U = 0.
    assert t["vfh"].u == u_by_pairs(slower, ref) == 20.0
    assert t["none"].u == u_by_pairs(faster, ref) == 0.0
    for name, x in (("vfh", slower), ("none", faster)):
        want = stats.mannwhitneyu(x, ref, alternative="two-sided", method="exact")
        assert (t[name].method, t[name].n, t[name].n_reference) == ("exact", len(x), len(ref))
        assert t[name].p_value == pytest.approx(want.pvalue)
    # Exact, no ties, the most extreme table: two of the C(9, 4) arrangements are as extreme.
    assert t["vfh"].p_value == pytest.approx(2 / math.comb(9, 4))
    assert t["none"].p_value == pytest.approx(2 / math.comb(7, 3))
    assert (t["vfh"].median, t["vfh"].median_reference) == (35.0, 23.5)


def test_mann_whitney_with_ties_only_across_the_two_samples() -> None:
    # No value repeats inside either sample; 5 and 9 are in both. The exact null
    # distribution does not hold with ties: the asymptotic test with tie correction.
    x, ref = [3, 5, 8, 9], [5, 9, 11, 12, 14]
    rows = group("vfh", x) + group("pvfh", ref)
    t = pairwise_of(rows)["vfh"]
    # Ranks 1, 2.5, 4, 5.5 | 2.5, 5.5, 7, 8, 9: U = 13 - 10 = 3.
    assert t.u == u_by_pairs(x, ref) == 3.0
    assert t.method == "normal"
    # sigma^2 = n1 n2 / 12 * ((N + 1) - sum(t^3 - t) / (N (N - 1))), two ties of 2.
    var = 4 * 5 / 12 * (10 - (6 + 6) / (9 * 8))
    z = (abs(3.0 - 10.0) - 0.5) / math.sqrt(var)
    assert t.p_value == pytest.approx(math.erfc(z / math.sqrt(2)))
    want = stats.mannwhitneyu(x, ref, alternative="two-sided", method="asymptotic", use_continuity=True)
    assert t.p_value == pytest.approx(want.pvalue)
    assert t.p_value != pytest.approx(stats.mannwhitneyu(x, ref, method="exact").pvalue)


def test_mann_whitney_takes_the_successful_finished_runs_only() -> None:
    ref = [20, 22, 25]
    rows = group("pvfh", [*ref, None]) + group("vfh", [30, None, 33])
    rows.append(run_row("vfh", 9, 5, failure="world lost"))  # failed: its steps do not count
    t = pairwise_of(rows)["vfh"]
    assert (t.n, t.n_reference) == (2, 3)
    assert t.u == u_by_pairs([30, 33], ref) == 6.0
    assert t.p_value == pytest.approx(stats.mannwhitneyu([30, 33], ref, method="exact").pvalue)


def test_no_mann_whitney_without_a_success_but_still_fisher() -> None:
    rows = group("pvfh", [20, 21, 22]) + group("vfh", [None, None, None])
    t = pairwise_of(rows)["vfh"]
    assert (t.u, t.p_value, t.method, t.n) == (None, None, "", 0)
    assert t.success_p == pytest.approx(stats.fisher_exact([[0, 3], [3, 0]]).pvalue)


def test_robots_reached_is_tested_per_run_for_a_swarm() -> None:
    ref = [run_row("pvfh", s, None, scenario="sim2", robots=7, reached=r) for s, r in enumerate([5, 6, 4, 7])]
    other = [run_row("vfh", s, None, scenario="sim2", robots=7, reached=r) for s, r in enumerate([2, 4, 3])]
    t = pairwise_of(ref + other)["vfh"]
    assert t.u_reached == u_by_pairs([2, 4, 3], [5, 6, 4, 7]) == 0.5
    want = stats.mannwhitneyu([2, 4, 3], [5, 6, 4, 7], method="asymptotic", use_continuity=True)
    assert t.p_reached == pytest.approx(want.pvalue)


def test_robots_reached_is_tested_for_a_swarm_of_two() -> None:
    ref = [run_row("pvfh", s, None, scenario="sim2", robots=2, reached=r) for s, r in enumerate([2, 2, 1])]
    other = [run_row("vfh", s, None, scenario="sim2", robots=2, reached=r) for s, r in enumerate([0, 1, 0])]
    t = pairwise_of(ref + other)["vfh"]
    assert t.u_reached == u_by_pairs([0, 1, 0], [2, 2, 1]) == 0.5
    want = stats.mannwhitneyu([0, 1, 0], [2, 2, 1], method="asymptotic", use_continuity=True)
    assert t.p_reached == pytest.approx(want.pvalue)


def test_a_swarm_with_no_finished_run_has_no_robots_reached_test() -> None:
    # Every vfh run failed: there is no per-run count to test (and no Mann-Whitney on an
    # empty sample, which would raise), and no Fisher either: its table's vfh row is empty,
    # and p = 1 (what scipy gives it) would read as "no difference" in pairwise.md.
    ref = [run_row("pvfh", s, 40, scenario="sim2", robots=7) for s in range(3)]
    failed = [run_row("vfh", s, None, scenario="sim2", robots=7, failure="join timeout") for s in range(2)]
    t = pairwise_of(ref + failed)["vfh"]
    assert stats.fisher_exact([[0, 0], [3, 0]]).pvalue == 1.0
    assert (t.u, t.u_reached, t.p_reached, t.success_p) == (None, None, None, None)
    assert t.success == "0/0"
    # the other way round: every run of the reference failed
    ref = [run_row("pvfh", s, None, scenario="sim2", robots=7, failure="join timeout") for s in range(2)]
    t = pairwise_of(ref + [run_row("vfh", s, 40, scenario="sim2", robots=7) for s in range(3)])["vfh"]
    assert (t.success_reference, t.success_p) == ("0/0", None)


def test_robots_reached_is_not_tested_for_a_single_robot() -> None:
    # One robot: the count of robots that reached the goal is the run's success (0 or 1),
    # which Fisher's test already has; the per-run count is tested for a swarm only.
    t = pairwise_of(group("pvfh", [20, 21, None]) + group("vfh", [None, 30, None]))["vfh"]
    assert (t.u_reached, t.p_reached) == (None, None)
    assert t.success_p == pytest.approx(stats.fisher_exact([[1, 2], [2, 1]]).pvalue)


def test_a_summary_or_pairwise_row_cannot_be_changed() -> None:
    # The tables, the JSON and the report are all written from the same rows: none may edit one.
    (s,) = summarize(group("pvfh", [20, 21]))
    t = pairwise_of(group("pvfh", [20, 21]) + group("vfh", [30, None]))["vfh"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.successes = 0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        t.p_value = 1.0  # type: ignore[misc]


# ------------------------------------------------------------------ the summary rows they rest on


def test_summary_counts_over_finished_runs() -> None:
    rows = [*group("pvfh", [20, 30, None, 40]), run_row("pvfh", 7, None, failure="join timeout")]
    (s,) = summarize(rows)
    assert (s.runs, s.failed_runs, s.finished, s.successes) == (5, 1, 4, 3)
    assert s.success_rate == 0.75
    assert s.steps == (20, 30, 40)
    assert s.steps_mean == 30.0 and s.steps_median == 30.0
    assert s.steps_std == pytest.approx(10.0)
    assert s.robots_reached == 3 and s.robots_total == 4


def test_final_coverage_mean_is_over_the_finished_runs() -> None:
    coverages = [0.25, 0.5, 0.9]
    runs = group("pvfh", [20, None, 30])
    finished = [dataclasses.replace(r, final_coverage=c) for r, c in zip(runs, coverages, strict=True)]
    failed = dataclasses.replace(run_row("pvfh", 9, None, failure="join timeout"), final_coverage=0.0)
    (s,) = summarize([*finished, failed])
    assert s.final_coverage_mean == pytest.approx((0.25 + 0.5 + 0.9) / 3)
    (only_failed,) = summarize([failed])
    assert only_failed.final_coverage_mean is None


def test_reference_is_pvfh_else_none_and_a_variant_tests_against_its_base() -> None:
    rows = group("pvfh", [20]) + group("vfh", [30]) + group("pvfh", [25], variant="pvfh.sectors=8")
    rows += group("stress", [9], scenario="sec3") + group("none", [12], scenario="sec3")
    summary = summarize(rows)
    by_key = {s.key: s for s in summary}

    def ref_of(s: SummaryRow) -> str | None:
        r = reference_for(s, by_key)
        return None if r is None else f"{r.policy}[{r.variant}]"

    got = {s.key: ref_of(s) for s in summary}
    assert got == {
        ("sim1", "pvfh", ""): None,
        ("sim1", "vfh", ""): "pvfh[]",
        ("sim1", "pvfh", "pvfh.sectors=8"): "pvfh[]",
        ("sec3", "none", ""): None,
        ("sec3", "stress", ""): "none[]",
    }
    assert [t.reference for t in pairwise(summary)] == ["none", "pvfh", "pvfh"]


def test_a_variant_of_another_policy_without_its_reference_is_not_tested() -> None:
    # The docstring's rule: the reference with the same variant, or (for a variant of the
    # reference itself) its base runs. vfh[x] against pvfh's base runs would mix two changes.
    x = "walk.step_max_m=2"
    rows = group("pvfh", [20]) + group("vfh", [30], variant=x) + group("backstep", [40], variant=x)
    rows += group("none", [12], scenario="sec3") + group("stress", [9], scenario="sec3", variant=x)
    rows += group("none", [14], scenario="sec3", variant=x)
    by_key = {s.key: s for s in summarize(rows)}
    got = {k: reference_for(s, by_key) for k, s in by_key.items()}
    assert {k: None if r is None else r.key for k, r in got.items()} == {
        ("sim1", "pvfh", ""): None,
        ("sim1", "vfh", x): None,
        ("sim1", "backstep", x): None,
        ("sec3", "none", ""): None,
        ("sec3", "none", x): ("sec3", "none", ""),
        ("sec3", "stress", x): ("sec3", "none", x),
    }
