"""The verdict of one of the paper's claims on our runs: an ordering and the tests that decide it.

A claim orders groups (policies of one scenario's base runs). Our ordering is of the
means of steps (the paper's figure), a group that never met the measure counting as
slower than any run that did, or, in sec3, of the share of robots that reached over
each group's own finished runs. The claimed group is tested against every other
group: Mann-Whitney on the steps of two groups that both met the measure, Fisher on
successes where one never did (there are no steps to rank), Mann-Whitney on robots per
run in sec3. The claim is "supported" when every test is significant at `ALPHA` the
claim's way, "contradicted" when one is significant against it, and otherwise "same
direction", "opposite direction" or, where the claimed group ties with the best of the
others, "tied" ("..., not significant") by our ordering (the weakest test
cited). A significant test is read the way its ranks go, which can be against the
order of the means (the evidence then says so). An ordering alone never reads as a
confirmation; a group that has no finished run, or no runs, is named, not ranked.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from pvfh_swarm.analysis.stats import mann_whitney_u
from pvfh_swarm.analysis.summary import SummaryRow, success_p

ALPHA = 0.05
"""The significance level of every verdict."""

VERDICTS = (
    "supported",
    "same direction, not significant",
    "contradicted",
    "opposite direction, not significant",
    "tied, not significant",
    "not testable",
)
"""Every verdict a finding can have."""


def verdict(agrees: bool, p_value: float | None, alpha: float = ALPHA, tied: bool = False) -> str:
    """A claim's verdict from whether our ordering is the paper's and the p-value of the deciding test.

    `tied`: the claimed group ties with the best of the others, so our ordering is neither the
    paper's nor the opposite; it reads as a tie unless the test is significant (which then decides
    through `agrees`). A p-value that could not be computed (None or NaN) counts as not significant.
    """
    if tied and not _significant(p_value, alpha):
        return VERDICTS[4]
    if agrees:
        return VERDICTS[0] if _significant(p_value, alpha) else VERDICTS[1]
    return VERDICTS[2] if _significant(p_value, alpha) else VERDICTS[3]


def _significant(p_value: float | None, alpha: float = ALPHA) -> bool:
    return p_value is not None and not math.isnan(p_value) and p_value < alpha


@dataclass(frozen=True, slots=True)
class Finding:
    """One of the paper's claims, checked against our numbers.

    Attributes:
        claim: The claim, as the paper makes it.
        verdict: One of `VERDICTS`.
        evidence: Our numbers behind the verdict.
    """

    claim: str
    verdict: str
    evidence: str


@dataclass(frozen=True, slots=True)
class Test:
    """The claimed group against one other: the p-value, which way it leans (1: the claim's way, -1:
    against it, 0: even), how the evidence states it, and which way the two groups' means go (`ahead`,
    the same signs: the claimed group's mean or share the claim's way, the other's, or equal)."""

    p_value: float
    lean: int
    text: str
    ahead: int


def _lean(u: float, pairs: int, higher: bool) -> int:
    """Which way a U statistic leans: 1 if the first sample tends higher (`higher`) or lower, -1 the other way."""
    side = (u > pairs / 2) - (u < pairs / 2)  # U counts the pairs in which the first sample is larger
    return side if higher else -side


def _sign(x: float) -> int:
    return (x > 0) - (x < 0)


def step_test(a: SummaryRow, b: SummaryRow, lowest: bool) -> Test:
    """`a` against `b` on steps: Mann-Whitney if both met the measure, else Fisher on successes."""
    ma, mb = _mean_steps(a), _mean_steps(b)
    ahead = ((ma < mb) - (ma > mb)) * (1 if lowest else -1)
    if a.steps and b.steps:
        mw = mann_whitney_u(a.steps, b.steps)
        lean = _lean(mw.u, len(a.steps) * len(b.steps), not lowest)
        return Test(mw.p_value, lean, f"Mann-Whitney p = {mw.p_value:.3g}", ahead)
    p = success_p(a, b)
    assert p is not None, "both groups have finished runs"  # steps_claim ranks only those
    faster = _sign(a.successes * b.finished - b.successes * a.finished)  # a higher rate: a is faster
    return Test(p, faster if lowest else -faster, f"Fisher p = {p:.3g} on successes", ahead)


def _mean_steps(s: SummaryRow) -> float:
    """The key a group is ranked by: its mean steps, a group that never met the measure after any that did."""
    return float(s.steps_mean) if s.steps_mean is not None else math.inf


def decide(claim: str, order: int, tests: Mapping[str, Test], ours: str, left: str = "") -> Finding:
    """The finding from our ordering and the claimed group's test against each other group (in the order
    of our ranking): any test significant against the claim decides it; else the weakest one does.

    `order`: 1 if our ordering is the claim's, 0 if the claimed group ties with the best of the others,
    -1 if one of them is ahead of it."""
    against = [name for name, t in tests.items() if _significant(t.p_value) and t.lean < 0]
    name = min(against, key=lambda n: tests[n].p_value) if against else max(tests, key=lambda n: tests[n].p_value)
    t = tests[name]
    agrees = (t.lean > 0) if _significant(t.p_value) else order > 0
    sig = "significant" if _significant(t.p_value) else "not significant"
    evidence = f"{ours}; {t.text} vs {name}, {sig} at {ALPHA}"
    if t.lean and t.ahead and t.lean != t.ahead:  # the deciding pair's means one way, its test the other
        evidence += "; the test's ranks go the other way from our ordering"
    if len(tests) > 1:
        evidence += " (each: " + ", ".join(f"{n} {tests[n].p_value:.3g}" for n in tests) + ")"
    return Finding(claim, verdict(agrees, t.p_value, tied=order == 0), evidence + (f"; {left}" if left else ""))


def left_out(base: Mapping[str, SummaryRow], policies: Sequence[str]) -> str:
    """The evidence's note on the groups a claim cannot rank: no runs, or no finished run."""
    missing = [p for p in policies if p not in base]
    unfinished = [p for p in policies if p in base and not base[p].finished]
    parts = [
        f"{what}: {', '.join(names)}"
        for what, names in (("no runs", missing), ("no finished runs", unfinished))
        if names
    ]
    return "; ".join(parts)


def steps_claim(
    base: Mapping[str, SummaryRow], policy: str, policies: Sequence[str], lowest: bool, claim: str
) -> Finding:
    """The claim that `policy` needs the fewest steps (`lowest`) or the most, among `policies`' base runs."""
    have = {p: base[p] for p in policies if p in base and base[p].finished}
    left = left_out(base, policies)
    if policy not in have or len(have) < 2:
        return Finding(claim, "not testable", left)
    key = {p: _mean_steps(s) for p, s in have.items()}
    ranked = sorted(have, key=lambda p: key[p], reverse=not lowest)
    best_other = next(key[p] for p in ranked if p != policy)
    order = 0 if key[policy] == best_other else 1 if ranked[0] == policy else -1
    means = ", ".join(f"{p} {key[p]:.1f}" if key[p] < math.inf else f"{p} never (0/{have[p].finished})" for p in ranked)
    tests = {p: step_test(have[policy], have[p], lowest) for p in ranked if p != policy}
    return decide(claim, order, tests, f"ours (mean steps; never: did not meet the measure): {means}", left)


def rate_test(a: SummaryRow, b: SummaryRow) -> Test:
    """`a` against `b` on success: Fisher's exact test on (successes, failures) of their finished runs."""
    p = success_p(a, b)
    assert p is not None, "both groups have finished runs"  # success_claim ranks only those
    higher = _sign(a.successes * b.finished - b.successes * a.finished)  # a's rate against b's
    return Test(p, higher, f"Fisher p = {p:.3g}", higher)


def success_claim(base: Mapping[str, SummaryRow], policy: str, policies: Sequence[str], claim: str) -> Finding:
    """The claim that `policy` has the highest success rate among `policies`' base runs (over finished runs):
    tested against each of the others, as `decide` reads them."""
    have = {p: base[p] for p in policies if p in base and base[p].finished}
    left = left_out(base, policies)
    if policy not in have or len(have) < 2:
        return Finding(claim, "not testable", left)
    rate = {p: s.successes / s.finished for p, s in have.items()}
    ranked = sorted(have, key=lambda p: -rate[p])
    best_other = max(rate[p] for p in have if p != policy)
    order = _sign(rate[policy] - best_other)
    rates = ", ".join(f"{p} {100 * rate[p]:.0f}% ({have[p].successes}/{have[p].finished})" for p in ranked)
    tests = {p: rate_test(have[policy], have[p]) for p in ranked if p != policy}
    return decide(claim, order, tests, f"ours: {rates}", left)


def reached_claim(st: SummaryRow, no: SummaryRow, claim: str) -> Finding:
    """The claim that `st` gets more robots to the goal than `no`: the share over each one's finished runs, and
    Mann-Whitney on robots per finished run."""
    ev = f"ours: {st.policy} {st.robots_reached}/{st.robots_total}, {no.policy} "
    ev += f"{no.robots_reached}/{no.robots_total} robots"
    if not st.reached_counts or not no.reached_counts:
        unfinished = ", ".join(s.policy for s in (st, no) if not s.reached_counts)
        return Finding(claim, "not testable", f"{ev}; no finished runs: {unfinished}")
    # the shares, not the totals: a group with runs that failed has fewer finished ones
    order = _sign(st.robots_reached * no.robots_total - no.robots_reached * st.robots_total)
    mw = mann_whitney_u(st.reached_counts, no.reached_counts)
    lean = _lean(mw.u, len(st.reached_counts) * len(no.reached_counts), higher=True)
    return decide(
        claim,
        order,
        {no.policy: Test(mw.p_value, lean, f"Mann-Whitney on robots per run p = {mw.p_value:.3g}", order)},
        ev,
    )
