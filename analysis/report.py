"""REPORT.md: our table beside the paper's Table I, the findings checked, ablation, sweep, figures.

Every verdict in the report is computed from the summary and pairwise tables here
(`findings`), never written by hand. A claim orders two groups (the one the paper
names against the one that decides it: the runner-up when ours agree, the group
that beats it when they do not) and has a test of that pair (Mann-Whitney on steps,
Fisher on successes, Mann-Whitney on robots reached per run). Its verdict is one of
`VERDICTS`: "supported" (our ordering is the paper's and the test is significant at
`ALPHA`), "same direction, not significant", "contradicted" (the opposite ordering,
significant) and "opposite direction, not significant"; "not testable" when a group
it needs has no data. An ordering alone never reads as a confirmation. Our ordering is
of the means of steps (the paper's figure) or, in sec3, of the share of robots that
reached over each group's finished runs; a significant test is read the way its ranks
go, which can be against the means (the evidence then says so). In a slowest claim,
a group that never met the measure is slower than any run that did, and is tested on
successes (Fisher); a group a ranking leaves out is named in the evidence.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from pvfh_swarm.analysis.cli import Analysis
from pvfh_swarm.analysis.export import markdown_pairwise, markdown_table
from pvfh_swarm.analysis.stats import fisher_exact, mann_whitney_u
from pvfh_swarm.analysis.summary import SummaryRow

PAPER_TABLE: Mapping[tuple[str, str], str] = {
    ("sec3", "stress"): "5/7 (13, 15, 20, 34, 34)",
    ("sec3", "none"): "1/7 (52)",
    ("sim1", "backstep"): "88.83 ± 46.30, 60%",
    ("sim1", "stress"): "74.6 ± 29.92, 50%",
    ("sim1", "vfh"): "67.83 ± 41.90, 60%",
    ("sim1", "pvfh"): "77.8 ± 49.60, 100%",
    ("sim2", "backstep"): "142.7 ± 30.74",
    ("sim2", "stress"): "154.3 ± 29.58",
    ("sim2", "vfh"): "188.2 ± 35.27",
    ("sim2", "pvfh"): "159.5 ± 37.87",
}
"""The paper's Table I (docs/MODEL.md), as printed."""

ABSTRACT_NOTE = (
    "The paper's abstract says p-VFH needed the fewest steps to 80% coverage, while its own "
    "Table I shows Back step fastest in Sim 2 (142.7 against p-VFH's 159.5). The finding rows "
    "below test both statements against our runs."
)

ALPHA = 0.05
"""The significance level of every verdict."""

VERDICTS = (
    "supported",
    "same direction, not significant",
    "contradicted",
    "opposite direction, not significant",
    "not testable",
)
"""Every verdict a finding can have."""


def verdict(agrees: bool, p_value: float | None, alpha: float = ALPHA) -> str:
    """A claim's verdict from whether our ordering is the paper's and the p-value of the deciding test.

    A p-value that could not be computed (None or NaN) counts as not significant.
    """
    significant = p_value is not None and not math.isnan(p_value) and p_value < alpha
    if agrees:
        return VERDICTS[0] if significant else VERDICTS[1]
    return VERDICTS[2] if significant else VERDICTS[3]


@dataclass(frozen=True, slots=True)
class ReportContext:
    """How the runs were made (stated at the top of the report).

    Attributes:
        runs: Runs per cell.
        transport: How they ran.
        shard: The shard this invocation ran.
        seconds: Wall time of the runs made now.
        ran: Jobs run now.
        skipped: Jobs skipped (log already complete).
        failed: Jobs that failed.
        sweep_delta_m: The sigma_r sweep's offset.
    """

    runs: int
    transport: str
    shard: str
    seconds: float
    ran: int
    skipped: int
    failed: int
    sweep_delta_m: float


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


def _fmt(x: float | None, digits: int = 1) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _rate(s: SummaryRow) -> str:
    return "-" if s.success_rate is None else f"{100 * s.success_rate:.0f}%"


def _failed(s: SummaryRow) -> str:
    return f", {s.failed_runs} failed" if s.failed_runs else ""


def _ours(s: SummaryRow) -> str:
    if s.measure == "goal" and s.robots > 1:
        best = max(s.reached_per_run, key=lambda t: int(t.split("/")[0])) if s.reached_per_run else "-"
        return f"{s.robots_reached}/{s.robots_total} robots over {s.finished} runs{_failed(s)}; best run {best}"
    if s.steps_mean is None:
        ms = "no success"
    elif s.steps_std is None:
        ms = _fmt(s.steps_mean, 2)
    else:
        ms = f"{_fmt(s.steps_mean, 2)} ± {_fmt(s.steps_std, 2)}"
    ci = f" [CI {_fmt(s.steps_ci95[0])}, {_fmt(s.steps_ci95[1])}]" if s.steps_ci95 else ""
    return f"{ms}{ci}, {_rate(s)} ({s.successes}/{s.finished}{_failed(s)})"


def _p(a: SummaryRow, b: SummaryRow, lowest: bool) -> tuple[float | None, int, str]:
    """The Mann-Whitney p-value of `a`'s steps against `b`'s, which way its ranks lean (1: `a` lower if
    `lowest`, else higher; -1: the other way; 0: even), and how the evidence states it."""
    if not a.steps or not b.steps:
        return None, 0, "p n/a"
    mw = mann_whitney_u(a.steps, b.steps)
    sig = "significant" if mw.p_value < ALPHA else "not significant"
    return (
        mw.p_value,
        _lean(mw.u, len(a.steps) * len(b.steps), not lowest),
        (f"Mann-Whitney p = {mw.p_value:.3g} vs {b.policy}, {sig} at {ALPHA}"),
    )


def _lean(u: float, pairs: int, higher: bool) -> int:
    """Which way a U statistic leans: 1 if the first sample tends higher (`higher`) or lower, -1 the other way."""
    side = (u > pairs / 2) - (u < pairs / 2)  # U counts the pairs in which the first sample is larger
    return side if higher else -side


def _decided(ordered: bool, lean: int, p_value: float | None) -> tuple[bool, str]:
    """Whether a claim agrees, and a note if our ordering and the test's ranks disagree: a significant test
    is read the way it goes (a rank test can be significant against the order of the means), else our
    ordering is."""
    significant = p_value is not None and not math.isnan(p_value) and p_value < ALPHA
    note = "; the test's ranks go the other way from our ordering" if lean and (lean > 0) != ordered else ""
    return (lean > 0 if significant else ordered), note


def _left_out(base: Mapping[str, SummaryRow], policies: Sequence[str], ranked: Sequence[str]) -> str:
    """The evidence's note on the groups a step ranking could not hold: no runs, or no run that met the measure."""
    missing = [p for p in policies if p not in base]
    empty = [f"{p} (0/{base[p].finished})" for p in policies if p in base and p not in ranked]
    parts = (
        "no runs: " + ", ".join(missing) if missing else "",
        "no successful runs: " + ", ".join(empty) if empty else "",
    )
    return "; ".join(part for part in parts if part)


def _extreme(base: Mapping[str, SummaryRow], policy: str, policies: Sequence[str], lowest: bool, claim: str) -> Finding:
    have = {p: base[p] for p in policies if p in base and base[p].steps_mean is not None}
    never = [p for p in policies if p in base and base[p].finished and not base[p].successes]
    if not lowest and never:
        return _never_met(base, policy, policies, have, never, claim)
    if policy not in have or len(have) < 2:
        return Finding(claim, "not testable", _left_out(base, policies, list(have)))
    means = {p: float(s.steps_mean) for p, s in have.items() if s.steps_mean is not None}
    ranked = sorted(means, key=lambda p: means[p], reverse=not lowest)
    ordered = ranked[0] == policy and all(means[p] != means[policy] for p in ranked[1:])
    runner = ranked[1] if ranked[0] == policy else ranked[0]
    p_value, lean, test = _p(have[policy], have[runner], lowest)
    ok, note = _decided(ordered, lean, p_value)
    left = _left_out(base, policies, ranked)
    evidence = ", ".join(f"{p} {means[p]:.1f}" for p in ranked) + f"; {test}{note}" + (f"; {left}" if left else "")
    return Finding(claim, verdict(ok, p_value), "ours (mean steps): " + evidence)


def _never_met(
    base: Mapping[str, SummaryRow],
    policy: str,
    policies: Sequence[str],
    have: Mapping[str, SummaryRow],
    never: Sequence[str],
    claim: str,
) -> Finding:
    """A slowest claim where a group never met the measure: slower than any run that did, so the
    slowest, tested against the claimed group on successes (Fisher), there being no steps to rank."""
    if policy not in base or not base[policy].finished:
        return Finding(claim, "not testable", _left_out(base, policies, list(have)) or f"no finished runs: {policy}")
    others = [p for p in never if p != policy]
    slowest_ranked = sorted(have, key=lambda p: float(have[p].steps_mean or 0.0), reverse=True)
    rival = others[0] if others else (slowest_ranked[0] if slowest_ranked else None)
    if rival is None:
        return Finding(claim, "not testable", f"no other finished group than {policy}")
    a, b = base[policy], base[rival]
    fisher_p = fisher_exact(a.successes, a.finished - a.successes, b.successes, b.finished - b.successes)
    means = ", ".join(f"{p} {float(have[p].steps_mean or 0.0):.1f}" for p in slowest_ranked)
    evidence = (
        "never met the measure (slower than any run that did): "
        + ", ".join(f"{p} (0/{base[p].finished})" for p in never)
        + (f"; ours (mean steps): {means}" if means else "")
        + f"; Fisher p = {fisher_p:.3g} vs {rival} on successes"
    )
    return Finding(claim, verdict(policy in never and not others, fisher_p), evidence)


def findings(summary: Sequence[SummaryRow]) -> list[Finding]:
    """The paper's claims (Table I, Sec. III, the abstract), each checked against `summary`'s base runs."""
    base: dict[str, dict[str, SummaryRow]] = {}
    for s in summary:
        if s.variant == "":
            base.setdefault(s.scenario, {})[s.policy] = s
    sim1, sim2, sec3 = base.get("sim1", {}), base.get("sim2", {}), base.get("sec3", {})
    out: list[Finding] = []

    claim = "p-VFH has the highest sim1 success rate (Table I: 100% against 60/50/60%)"
    rates = {p: s.success_rate for p, s in sim1.items() if s.success_rate is not None}
    if "pvfh" in rates and len(rates) > 1:
        top = rates["pvfh"]
        ok = all(top > r for p, r in rates.items() if p != "pvfh")
        # the deciding pair: p-VFH against the best other policy (by rate, then by name for a tie)
        rival = max((p for p in rates if p != "pvfh"), key=lambda p: (rates[p], p))
        pv, ri = sim1["pvfh"], sim1[rival]
        fisher_p = fisher_exact(pv.successes, pv.finished - pv.successes, ri.successes, ri.finished - ri.successes)
        ev = ", ".join(f"{p} {100 * r:.0f}% ({sim1[p].successes}/{sim1[p].finished})" for p, r in rates.items())
        ev += f"; Fisher p = {fisher_p:.3g} vs {rival}"
        out.append(Finding(claim, verdict(ok, fisher_p), "ours: " + ev))
    else:
        out.append(Finding(claim, "not testable", "no finished sim1 runs of p-VFH and another policy"))

    four = ("backstep", "stress", "vfh", "pvfh")
    out.append(_extreme(sim1, "vfh", four, True, "VFH needs the fewest steps in sim1 (Table I: 67.83)"))
    out.append(_extreme(sim2, "backstep", four, True, "Back step is fastest in sim2 (Table I: 142.7)"))
    out.append(_extreme(sim2, "vfh", four, False, "VFH is slowest in sim2 (Table I: 188.2)"))
    out.append(_extreme(sim2, "pvfh", four, True, "p-VFH needs the fewest steps to 80% coverage (abstract)"))

    claim = "stress beats none in sec3 (5/7 robots against 1/7)"
    if "stress" in sec3 and "none" in sec3:
        st, no = sec3["stress"], sec3["none"]
        # the share of robots that reached, over each group's own finished runs (not the totals: a group
        # with runs that failed has fewer), as the test compares robots per finished run
        ordered = st.robots_reached * no.robots_total > no.robots_reached * st.robots_total
        ev = f"ours: stress {st.robots_reached}/{st.robots_total}, none {no.robots_reached}/{no.robots_total} robots"
        ok, p_value = ordered, None
        if st.reached_counts and no.reached_counts:
            mw = mann_whitney_u(st.reached_counts, no.reached_counts)
            lean = _lean(mw.u, len(st.reached_counts) * len(no.reached_counts), higher=True)
            ok, note = _decided(ordered, lean, mw.p_value)
            p_value = mw.p_value
            ev += f"; Mann-Whitney on robots per run p = {p_value:.3g}{note}"
        out.append(Finding(claim, verdict(ok, p_value), ev))
    else:
        out.append(Finding(claim, "not testable", "no sec3 runs of both stress and none"))
    return out


def _reading(variant: str) -> tuple[str, str]:
    parts = dict(p.split("=", 1) for p in variant.split(",") if "=" in p)
    return parts.get("pvfh.scope", "always"), parts.get("pvfh.kernel", "paper")


def ablation_md(summary: Sequence[SummaryRow]) -> str:
    """The p-VFH readings of docs/MODEL.md on sim1 and sim2 as a Markdown table."""
    lines = [
        "| scenario | pvfh.scope | pvfh.kernel | runs | success rate | steps mean ± std | 95% CI | p vs default |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for scen in ("sim1", "sim2"):
        rows = [
            s
            for s in summary
            if s.scenario == scen
            and s.policy == "pvfh"
            and all(p.startswith("pvfh.") for p in s.variant.split(",") if p)
        ]
        default = next((s for s in rows if s.variant == ""), None)
        for s in sorted(rows, key=lambda r: _reading(r.variant)):
            scope, kernel = _reading(s.variant)
            ci = f"[{_fmt(s.steps_ci95[0])}, {_fmt(s.steps_ci95[1])}]" if s.steps_ci95 else "-"
            p = "-"
            if default is not None and s is not default and s.steps and default.steps:
                p = f"{mann_whitney_u(s.steps, default.steps).p_value:.3g}"
            lines.append(
                f"| {scen} | {scope} | {kernel} | {s.runs} | {_rate(s)} | "
                f"{_fmt(s.steps_mean, 2)} ± {_fmt(s.steps_std, 2)} | {ci} | {p} |"
            )
    return "\n".join(lines) + "\n"


def _sigma(variant: str) -> float | None:
    for p in variant.split(","):
        if p.startswith("walk.sigma_r_m="):
            try:
                return float(p.split("=", 1)[1])
            except ValueError:
                return None
    return None


def sweep_md(summary: Sequence[SummaryRow], calibrated: Mapping[str, float]) -> str:
    """Success rate (and robots reached for sec3) against walk.sigma_r_m as a Markdown table."""
    lines = [
        "| scenario | policy | sigma_r (m) | runs | success rate | robots reached | steps mean |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for scen in ("sim1", "sec3"):
        cells: list[tuple[str, float, SummaryRow]] = []
        for s in summary:
            if s.scenario != scen:
                continue
            sig = calibrated.get(scen) if s.variant == "" else _sigma(s.variant)
            only_sigma = s.variant == "" or s.variant.count("=") == 1
            if sig is not None and only_sigma:
                cells.append((s.policy, sig, s))
        for policy, sig, s in sorted(cells, key=lambda c: (c[0], c[1])):
            mark = " (calibrated)" if s.variant == "" else ""
            reached = f"{s.robots_reached}/{s.robots_total}" if s.robots > 1 else "-"
            lines.append(
                f"| {scen} | {policy} | {sig:g}{mark} | {s.runs} | {_rate(s)} | {reached} | {_fmt(s.steps_mean)} |"
            )
    return "\n".join(lines) + "\n"


def _table_i(summary: Sequence[SummaryRow]) -> list[str]:
    by_key = {(s.scenario, s.policy): s for s in summary if s.variant == ""}
    lines = ["| scenario | policy | paper | ours |", "| --- | --- | --- | --- |"]
    for (scen, pol), paper in PAPER_TABLE.items():
        s = by_key.get((scen, pol))
        lines.append(f"| {scen} | {pol} | {paper} | {_ours(s) if s else 'not run'} |")
    return lines


def _header(analysis: Analysis, ctx: ReportContext) -> list[str]:
    runs = analysis.dataset.runs
    transports = sorted({r.transport for r in runs})
    return [
        "# p-VFH reproduction: results",
        "",
        f"{len(runs)} run logs analysed ({', '.join(transports)}); {ctx.runs} runs per cell, seeds 1..{ctx.runs}. "
        f"This invocation (shard {ctx.shard}, {ctx.transport}) ran {ctx.ran} jobs in {ctx.seconds:.0f} s, "
        f"skipped {ctx.skipped} already complete, {ctx.failed} failed. "
        f"Truncated logs: {sum(r.truncated for r in runs)}; results recomputed from messages: "
        f"{sum(r.result_source == 'recomputed' for r in runs)}; files skipped: {len(analysis.dataset.skipped)}; "
        f"repeated runs (the same run record and seed as another log, counted once): "
        f"{sum(r.duplicate_of is not None for r in runs)}.",
        "",
        "Steps are over successful runs (as the paper counts them), mean ± sample std (ddof = 1), "
        "with a 95% percentile-bootstrap CI of the mean (10 000 resamples, seeded).",
        "",
    ]


def write_report(analysis: Analysis, out: Path, ctx: ReportContext) -> Path:
    """Write ``out/REPORT.md`` from the analysis tables.

    Args:
        analysis: What `analysis.cli.analyze` returned for the experiment's logs.
        out: The folder (figures are already there).
        ctx: How the runs were made.

    Returns:
        The report's path.
    """
    from pvfh_swarm.config.loader import load_scenario

    summary = analysis.summary
    calibrated = {name: load_scenario(name).walk.sigma_r_m for name in ("sim1", "sec3")}
    lines = [*_header(analysis, ctx), "## Table I: the paper beside our runs", "", *_table_i(summary)]
    lines += ["", "## The paper's findings, checked", ""]
    lines += [f"- **{f.claim}**: {f.verdict}. {f.evidence}." for f in findings(summary)]
    lines += ["", f"Note: {ABSTRACT_NOTE}", ""]
    lines += [
        "## Ablation: the two readings the paper leaves open (p-VFH)",
        "",
        "`pvfh.scope`: `always` draws every exploration heading from p, `on_contact` only the step after a "
        "contact; `pvfh.kernel`: Eq. 4 as printed, exp(+d*) (`paper`), or exp(-d*/lambda) (`decay`).",
        "",
        ablation_md(summary),
        f"## Sensitivity: success against `walk.sigma_r_m` (calibrated ± {ctx.sweep_delta_m:g} m)",
        "",
        sweep_md(summary, calibrated),
        "## Pairwise tests",
        "",
        markdown_pairwise(analysis.pairwise),
        "## Every group",
        "",
        markdown_table(summary),
        "## Figures",
        "",
    ]
    for fig in sorted(p for p in analysis.files if p.suffix == ".png"):
        rel = fig.relative_to(out) if fig.is_relative_to(out) else fig
        lines += [f"![{fig.stem}]({rel})", ""]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
