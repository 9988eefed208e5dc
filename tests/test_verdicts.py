"""The report's verdicts on the paper's claims, on constructed summaries either side of alpha.

Each claim is built four ways: our ordering the paper's or the opposite, and the
deciding test significant or not. The p-values come from scipy (an independent
oracle), so a verdict that ignored the test, or read an ordering alone as a
confirmation, fails here.
"""

from __future__ import annotations

import dataclasses
import statistics
from pathlib import Path

import pytest
import scipy.stats
from _analysis_logs import summary_rows

from pvfh_swarm.analysis.report import ALPHA, VERDICTS, Finding, findings, verdict
from pvfh_swarm.analysis.summary import SummaryRow


def row(
    scenario: str, policy: str, *, steps: tuple[int, ...] = (), runs: int = 10, reached: tuple[int, ...] = ()
) -> SummaryRow:
    """A base-run summary row: `steps` of its successful runs, or robots `reached` per run (goal scenarios)."""
    goal = bool(reached)
    return SummaryRow(
        scenario=scenario, policy=policy, variant="", measure="goal" if goal else "coverage",
        robots=7 if goal else 10, runs=runs, successes=len(steps), success_rate=len(steps) / runs,
        steps_mean=statistics.fmean(steps) if steps else None,
        steps_std=statistics.stdev(steps) if len(steps) > 1 else None,
        steps_ci95=None, steps_median=statistics.median(steps) if steps else None, steps=steps,
        reached_counts=reached, robots_reached=sum(reached), robots_total=7 * len(reached),
        reached_per_run=(), robots_lost=0, failed_runs=0, truncated_logs=0, recomputed=0,
        bad_payloads=0, final_coverage_mean=None,
    )  # fmt: skip


def finding(summary: list[SummaryRow], starts: str) -> Finding:
    (f,) = [f for f in findings(summary) if f.claim.startswith(starts)]
    return f


FAST = tuple(range(100, 110))  # ten runs, clearly below SLOW
SLOW = tuple(range(200, 210))
SLOWEST = tuple(range(300, 310))
NEAR = tuple(range(101, 111))  # overlaps FAST almost entirely
EVEN = (99, *range(101, 109), 110)  # FAST's mean, 104.5, from other values


def mw_p(a: tuple[int, ...], b: tuple[int, ...]) -> float:
    """scipy's two-sided p-value, by the method docs/RESULTS.md states: exact without ties, else asymptotic."""
    ties = len(set(a) | set(b)) < len(a) + len(b)
    method = "asymptotic" if ties else "exact"
    return float(scipy.stats.mannwhitneyu(a, b, alternative="two-sided", method=method).pvalue)


def test_verdict_table() -> None:
    assert verdict(True, ALPHA / 2) == "supported"
    assert verdict(True, ALPHA) == "same direction, not significant"  # p < alpha, strictly
    assert verdict(False, ALPHA / 2) == "contradicted"
    assert verdict(False, 0.9) == "opposite direction, not significant"
    assert verdict(True, None) == "same direction, not significant"
    assert verdict(True, float("nan")) == "same direction, not significant"
    assert verdict(False, 0.9, tied=True) == "tied, not significant"
    assert verdict(True, ALPHA / 2, tied=True) == "supported"  # a significant test decides a tie
    assert verdict(False, ALPHA / 2, tied=True) == "contradicted"
    assert set(VERDICTS) >= {verdict(a, p, tied=t) for a in (True, False) for p in (0.01, 0.5) for t in (True, False)}


@pytest.mark.parametrize(
    ("pvfh", "stress", "expected"),
    [
        (FAST, SLOW, "supported"),
        (FAST, NEAR, "same direction, not significant"),
        (SLOW, FAST, "contradicted"),
        (NEAR, FAST, "opposite direction, not significant"),
        (FAST, EVEN, "tied, not significant"),
    ],
)
def test_fewest_steps_claim(pvfh: tuple[int, ...], stress: tuple[int, ...], expected: str) -> None:
    summary = [
        row("sim2", "pvfh", steps=pvfh),
        row("sim2", "stress", steps=stress),
        row("sim2", "backstep", steps=SLOWEST),
    ]
    f = finding(summary, "p-VFH needs the fewest steps")
    assert f.verdict == expected
    p = mw_p(pvfh, stress)
    assert (p < ALPHA) == (expected in ("supported", "contradicted"))
    assert f"p = {p:.3g} vs stress" in f.evidence


def test_the_readme_case_p_equal_1_is_not_a_confirmation() -> None:
    # the case the old report called "confirmed": the means ordered as the paper says, p = 1
    pvfh, stress = (200, 212, 220, 224), (195, 215, 221, 229)
    assert statistics.fmean(pvfh) < statistics.fmean(stress)
    summary = [row("sim2", "pvfh", steps=pvfh), row("sim2", "stress", steps=stress)]
    assert finding(summary, "p-VFH needs the fewest steps").verdict == "same direction, not significant"


@pytest.mark.parametrize(
    ("pvfh_ok", "rival_ok", "expected"),
    [
        (10, 3, "supported"),  # Fisher p = 0.0031
        (6, 4, "same direction, not significant"),
        (1, 9, "contradicted"),
        (4, 5, "opposite direction, not significant"),
        (5, 5, "tied, not significant"),  # Fisher p = 1; the old verdict: "opposite direction"
    ],
)
def test_sim1_success_claim_uses_fisher_on_successes_and_failures(pvfh_ok: int, rival_ok: int, expected: str) -> None:
    summary = [
        row("sim1", "pvfh", steps=(100,) * pvfh_ok),
        row("sim1", "stress", steps=(100,) * rival_ok),
        row("sim1", "vfh", steps=(100,) * min(rival_ok, 2)),
    ]
    f = finding(summary, "p-VFH has the highest sim1 success rate")
    assert f.verdict == expected
    p = scipy.stats.fisher_exact([[pvfh_ok, 10 - pvfh_ok], [rival_ok, 10 - rival_ok]]).pvalue
    assert f"Fisher p = {p:.3g} vs stress" in f.evidence


@pytest.mark.parametrize(
    ("stress", "none", "expected"),
    [
        ((3, 4, 3, 4, 3, 4, 3, 4, 3, 4), (0, 1, 0, 1, 0, 0, 1, 0, 0, 1), "supported"),
        ((1, 2, 1, 0, 2, 1, 1, 0, 1, 2), (1, 1, 0, 1, 2, 1, 0, 1, 1, 1), "same direction, not significant"),
        ((0, 1, 0, 1, 0, 0, 1, 0, 0, 1), (3, 4, 3, 4, 3, 4, 3, 4, 3, 4), "contradicted"),
        ((1, 1, 0, 1, 2, 1, 0, 1, 1, 1), (1, 2, 1, 0, 2, 1, 1, 0, 1, 2), "opposite direction, not significant"),
        ((1, 2, 1, 0, 2, 1, 1, 0, 1, 2), (2, 1, 0, 1, 1, 2, 1, 1, 2, 0), "tied, not significant"),  # 11/70 each
    ],
)
def test_sec3_claim(stress: tuple[int, ...], none: tuple[int, ...], expected: str) -> None:
    summary = [row("sec3", "stress", reached=stress), row("sec3", "none", reached=none)]
    f = finding(summary, "stress beats none in sec3")
    assert f.verdict == expected
    p = mw_p(stress, none)
    assert f"p = {p:.3g}" in f.evidence


def test_slowest_claim_is_decided_against_the_runner_up() -> None:
    summary = [row("sim2", "vfh", steps=SLOW), row("sim2", "pvfh", steps=FAST), row("sim2", "stress", steps=NEAR)]
    f = finding(summary, "VFH is slowest in sim2")
    assert f.verdict == "supported"
    assert f"p = {mw_p(SLOW, NEAR):.3g} vs stress" in f.evidence


def test_missing_groups_are_not_testable() -> None:
    assert {f.verdict for f in findings([])} == {"not testable"}


def test_a_rank_test_significant_against_the_means_is_read_the_way_it_goes() -> None:
    # vfh's mean (34.5) is below pvfh's (41.6, one run near the cap), but 9 of pvfh's 10 runs beat every vfh
    # run: the Mann-Whitney p is significant for pvfh, so the claim that vfh needs fewest is contradicted.
    vfh, pvfh = tuple(range(30, 40)), (*range(10, 19), 290)
    assert statistics.fmean(vfh) < statistics.fmean(pvfh)
    f = finding([row("sim1", "vfh", steps=vfh), row("sim1", "pvfh", steps=pvfh)], "VFH needs the fewest steps")
    assert mw_p(vfh, pvfh) < ALPHA and f.verdict == "contradicted", f
    assert "the test's ranks go the other way from our ordering" in f.evidence
    # the same runs, claimed for pvfh: its mean is not the lowest, its ranks are, significantly
    summary = [row("sim2", "vfh", steps=vfh), row("sim2", "pvfh", steps=pvfh)]
    assert finding(summary, "p-VFH needs the fewest steps").verdict == "supported"
    # ranks exactly even (p = 1): no note, our ordering decides
    even = finding([row("sim2", "pvfh", steps=(1, 4)), row("sim2", "stress", steps=(3, 3))], "p-VFH needs")
    assert even.verdict == "same direction, not significant" and "other way" not in even.evidence, even


def test_a_tie_of_the_means_is_decided_by_a_significant_test_and_reads_as_a_tie_without_one() -> None:
    # the same mean, 54.5; p-VFH's ranks lower (nine runs of 5 steps), significantly: the test decides
    pvfh, stress = (5,) * 9 + (500,), (54, 55) * 5
    assert statistics.fmean(pvfh) == statistics.fmean(stress) and mw_p(pvfh, stress) < ALPHA
    f = finding([row("sim2", "pvfh", steps=pvfh), row("sim2", "stress", steps=stress)], "p-VFH needs the fewest")
    assert f.verdict == "supported" and "other way" not in f.evidence, f
    # tied with the runner-up, ahead of the third: neither the claim's ordering nor the opposite
    summary = [row("sim2", "pvfh", steps=FAST), row("sim2", "stress", steps=EVEN), row("sim2", "vfh", steps=SLOW)]
    f = finding(summary, "p-VFH needs the fewest")
    assert f.verdict == "tied, not significant" and f"p = {mw_p(FAST, EVEN):.3g} vs stress" in f.evidence, f
    # tied with stress, ahead of vfh by the means, and vfh's ranks significantly lower: the note is the pair's
    pvfh, stress, vfh = (50,) * 9 + (95,), (54, 55) * 5, (40,) * 9 + (600,)
    assert statistics.fmean(pvfh) == statistics.fmean(stress) < statistics.fmean(vfh) and mw_p(pvfh, vfh) < ALPHA
    summary = [row("sim2", "pvfh", steps=pvfh), row("sim2", "stress", steps=stress), row("sim2", "vfh", steps=vfh)]
    f = finding(summary, "p-VFH needs the fewest")
    assert f.verdict == "contradicted" and f"p = {mw_p(pvfh, vfh):.3g} vs vfh" in f.evidence, f
    assert "the test's ranks go the other way from our ordering" in f.evidence, f
    # behind backstep by the means (whose ranks are significantly above p-VFH's, so no test is against the
    # claim), ahead of stress, whose test is the weakest and goes the means' way: no note (it was given when
    # the note compared the test with the whole ordering)
    pvfh, backstep, stress = (5,) * 9 + (500,), (50,) * 10, (5,) * 9 + (600,)
    assert statistics.fmean(backstep) < statistics.fmean(pvfh) < statistics.fmean(stress)
    assert mw_p(pvfh, backstep) < ALPHA < mw_p(pvfh, stress)
    summary = [
        row("sim2", "pvfh", steps=pvfh),
        row("sim2", "backstep", steps=backstep),
        row("sim2", "stress", steps=stress),
    ]
    f = finding(summary, "p-VFH needs the fewest")
    assert (
        f.verdict == "opposite direction, not significant" and f"p = {mw_p(pvfh, stress):.3g} vs stress" in f.evidence
    )
    assert "other way" not in f.evidence, f


def test_sec3_compares_robots_per_finished_run_not_totals_over_different_numbers_of_runs() -> None:
    # none: 2 finished runs of 3/7 (8 failed); stress: 10 finished runs of 1/7. More robots in total for
    # stress (10 against 6), a far smaller share (14% against 43%), and the test significant for none.
    stress = row("sec3", "stress", reached=(1,) * 10)
    none = dataclasses.replace(row("sec3", "none", reached=(3, 3)), failed_runs=8)
    f = finding([stress, none], "stress beats none in sec3")
    assert mw_p((1,) * 10, (3, 3)) < ALPHA and f.verdict == "contradicted", f
    # not significant: the order is our share, 11/70 (16%) against 3/14 (21%), not the totals 11 against 3
    stress = row("sec3", "stress", reached=(1,) * 9 + (2,))
    none = dataclasses.replace(row("sec3", "none", reached=(1, 2)), failed_runs=8)
    f = finding([stress, none], "stress beats none in sec3")
    assert mw_p((1,) * 9 + (2,), (1, 2)) >= ALPHA and f.verdict == "opposite direction, not significant", f


def fisher_p(a: int, b: int, n: int = 10) -> float:
    """scipy's two-sided Fisher p of a/n against b/n successes."""
    return float(scipy.stats.fisher_exact([[a, n - a], [b, n - b]]).pvalue)


def test_a_group_that_never_met_the_measure_is_slower_than_any_that_did() -> None:
    never = row("sim2", "stress", steps=())
    summary = [row("sim2", "backstep", steps=FAST), never, row("sim2", "vfh", steps=SLOWEST)]
    f = finding([*summary, row("sim2", "pvfh", steps=SLOW)], "VFH is slowest in sim2")
    assert f.verdict == "contradicted" and f"Fisher p = {fisher_p(10, 0):.3g} on successes vs stress" in f.evidence, f
    assert "stress never (0/10)" in f.evidence
    summary = [row("sim2", "backstep", steps=FAST), row("sim2", "vfh", steps=()), row("sim2", "pvfh", steps=SLOW)]
    assert finding(summary, "VFH is slowest in sim2").verdict == "supported"  # vfh never did, on 0/10 vs 10/10
    # a fewest-steps claim of a group that never met the measure: it is the slowest, tested on successes
    fastest = finding([*summary, dataclasses.replace(never, policy="stress")], "VFH needs the fewest steps")
    assert fastest.verdict == "not testable"  # (sim1's claim: these are sim2 rows)
    sim1 = [dataclasses.replace(r, scenario="sim1") for r in summary]
    f = finding(sim1, "VFH needs the fewest steps in sim1")
    assert f.verdict == "contradicted" and f"Fisher p = {fisher_p(0, 10):.3g} on successes" in f.evidence, f


def test_the_deciding_rival_is_any_group_whose_test_goes_against_the_claim() -> None:
    # stress is the runner-up by means, and backstep beats it; but pvfh's ranks beat backstep's significantly
    backstep, stress, pvfh = tuple(range(10, 20)), tuple(range(30, 40)), (5,) * 9 + (500,)
    assert statistics.fmean(backstep) < statistics.fmean(stress) < statistics.fmean(pvfh)
    summary = [
        row("sim2", "backstep", steps=backstep),
        row("sim2", "stress", steps=stress),
        row("sim2", "pvfh", steps=pvfh),
    ]
    f = finding(summary, "Back step is fastest in sim2")
    assert f.verdict == "contradicted" and f"p = {mw_p(backstep, pvfh):.3g} vs pvfh" in f.evidence, f
    # supported only when every test is significant the claim's way: the weakest is cited
    summary = [row("sim2", "backstep", steps=FAST), row("sim2", "stress", steps=NEAR), row("sim2", "pvfh", steps=SLOW)]
    f = finding(summary, "Back step is fastest in sim2")
    assert f.verdict == "same direction, not significant" and f"p = {mw_p(FAST, NEAR):.3g} vs stress" in f.evidence


def test_the_slowest_of_a_never_met_claim_is_tested_against_the_group_nearest_it() -> None:
    # vfh never met it; backstep did 9 times in 10 (mean 278), stress once (mean 100): stress decides (p = 1)
    def rate(policy: str, successes: int, at: int) -> SummaryRow:
        return dataclasses.replace(row("sim2", policy, steps=(at,) * successes), runs=10, success_rate=successes / 10)

    summary = [rate("backstep", 9, 278), rate("stress", 1, 100), rate("pvfh", 2, 150), row("sim2", "vfh", steps=())]
    f = finding(summary, "VFH is slowest in sim2")
    assert f.verdict == "same direction, not significant", f
    assert f"Fisher p = {fisher_p(0, 1):.3g} on successes vs stress" in f.evidence
    # two groups that never did: tied slowest, so not the claimed group alone, nor behind another
    summary = [row("sim2", "backstep", steps=FAST), row("sim2", "stress", steps=()), row("sim2", "vfh", steps=())]
    f = finding(summary, "VFH is slowest in sim2")
    assert f.verdict == "tied, not significant" and "stress never (0/10), vfh never (0/10)" in f.evidence


def test_a_group_with_no_finished_run_is_named_and_not_ranked() -> None:
    failed = dataclasses.replace(row("sim2", "vfh", steps=()), failed_runs=10, success_rate=None)
    summary = [row("sim2", "backstep", steps=FAST), row("sim2", "stress", steps=SLOW), failed]
    f = finding(summary, "Back step is fastest in sim2")
    assert f.verdict == "supported" and "no finished runs: vfh" in f.evidence and "vfh never" not in f.evidence, f
    assert finding(summary, "VFH is slowest in sim2").verdict == "not testable"
    # sec3 with every run of one group failed: nothing to test, either way round
    stress = row("sec3", "stress", reached=(1,) * 10)
    none = dataclasses.replace(row("sec3", "none"), measure="goal", robots=7, failed_runs=10, success_rate=None)
    for pair in ([stress, none], [none, stress]):
        f = finding(pair, "stress beats none in sec3")
        assert f.verdict == "not testable" and "no finished runs: none" in f.evidence, f


def test_the_findings_in_results_md_are_the_report_of_its_committed_table() -> None:
    # docs/RESULTS.md is generated; its findings must be what this analyser says of docs/results/table.json
    docs = Path(__file__).resolve().parent.parent / "docs"
    rows = summary_rows(docs / "results" / "table.json")
    text = (docs / "RESULTS.md").read_text(encoding="utf-8")
    got = findings(rows)
    assert len(got) == 6
    for f in got:
        assert f"- **{f.claim}**: {f.verdict}. {f.evidence}." in text, f


def test_claims_on_a_folder_of_two_versions_of_a_scenario_say_why_they_are_not_tested() -> None:
    # every run of sim2 carries its file's version (analysis.samples): none is the base, and "no runs" was a lie
    summary = [
        dataclasses.replace(row("sim2", p, steps=FAST), variant=v)
        for p in ("backstep", "stress", "vfh", "pvfh")
        for v in ("scenario=aaaa0000", "scenario=bbbb1111")
    ]
    sim2 = [f for f in findings(summary) if "sim2" in f.claim or "abstract" in f.claim]
    assert len(sim2) == 3 and all(f.verdict == "not testable" for f in sim2)
    why = "its runs are of 2 versions, kept apart (scenario=aaaa0000; scenario=bbbb1111): analyse one version's logs"
    assert all(f.evidence.startswith(why) for f in sim2), sim2
    assert all("versions" not in f.evidence for f in findings(summary) if f not in sim2)  # sim1, sec3: no runs


def test_sim1_success_claim_is_decided_by_its_weakest_test_not_by_the_highest_rate() -> None:
    """pvfh 10/10 against stress 4/10, backstep 4/10 and vfh 0/1 (9 of vfh's runs failed): vfh has the lowest
    rate but, over one finished run, the weakest test (Fisher p = 0.0909): no "supported" on the runner-up alone."""
    vfh = dataclasses.replace(row("sim1", "vfh", runs=10), failed_runs=9)
    summary = [
        row("sim1", "pvfh", steps=(100,) * 10),
        row("sim1", "stress", steps=(100,) * 4),
        row("sim1", "backstep", steps=(100,) * 4),
        vfh,
        row("sim1", "none", steps=()),  # not one of Table I's four: not ranked
    ]
    f = finding(summary, "p-VFH has the highest sim1 success rate")
    p_vfh = scipy.stats.fisher_exact([[10, 0], [0, 1]]).pvalue
    p_stress = scipy.stats.fisher_exact([[10, 0], [4, 6]]).pvalue
    assert p_stress < ALPHA < p_vfh
    assert f.verdict == "same direction, not significant"
    assert f"Fisher p = {p_vfh:.3g} vs vfh" in f.evidence and f"stress {p_stress:.3g}" in f.evidence
    assert "none" not in f.evidence.split(";")[0]


def test_the_ablation_table_holds_only_the_readings_it_names() -> None:
    """A row is labelled by its scope and kernel: a pvfh run of another variant would carry the default's label."""
    from pvfh_swarm.analysis.report import ablation_md

    def variant(text: str, wins: int) -> SummaryRow:
        return dataclasses.replace(row("sim1", "pvfh", steps=(100,) * wins), variant=text)

    table = ablation_md([variant("", 3), variant("pvfh.spread_deg=90.0", 4), variant("pvfh.scope=on_contact", 5)])
    rows = [line for line in table.splitlines() if line.startswith("| sim1")]
    assert [r.split(" | ")[1:5] for r in rows] == [
        ["always", "paper", "10", "30%"], ["on_contact", "paper", "10", "50%"]]  # fmt: skip
