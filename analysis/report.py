"""REPORT.md: our table beside the paper's Table I, the findings checked, ablation, sweep, figures.

Every verdict in the report is computed from the summary and pairwise tables here
(`findings`), never written by hand, by the rules of `analysis.claims`: the claimed
group's ordering among the others and its test against each (Mann-Whitney on steps,
Fisher on successes, Mann-Whitney on robots reached per run), read into one of
`VERDICTS`. An ordering alone never reads as a confirmation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from pvfh_swarm.analysis.claims import (
    ALPHA,
    VERDICTS,
    Finding,
    reached_claim,
    steps_claim,
    success_claim,
    verdict,
)
from pvfh_swarm.analysis.cli import Analysis
from pvfh_swarm.analysis.export import markdown_pairwise, markdown_table
from pvfh_swarm.analysis.stats import mann_whitney_u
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
        stale: The sweep's logs left out as stale (not of their job as the spec is now).
    """

    runs: int
    transport: str
    shard: str
    seconds: float
    ran: int
    skipped: int
    failed: int
    sweep_delta_m: float
    stale: int = 0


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


def findings(summary: Sequence[SummaryRow]) -> list[Finding]:
    """The paper's claims (Table I, Sec. III, the abstract), each checked against `summary`'s base runs."""
    base: dict[str, dict[str, SummaryRow]] = {}
    for s in summary:
        if s.variant == "":
            base.setdefault(s.scenario, {})[s.policy] = s
    sim1, sim2, sec3 = base.get("sim1", {}), base.get("sim2", {}), base.get("sec3", {})
    out: list[Finding] = []

    four = ("backstep", "stress", "vfh", "pvfh")
    claim = "p-VFH has the highest sim1 success rate (Table I: 100% against 60/50/60%)"
    out.append(success_claim(sim1, "pvfh", four, claim))
    out.append(steps_claim(sim1, "vfh", four, True, "VFH needs the fewest steps in sim1 (Table I: 67.83)"))
    out.append(steps_claim(sim2, "backstep", four, True, "Back step is fastest in sim2 (Table I: 142.7)"))
    out.append(steps_claim(sim2, "vfh", four, False, "VFH is slowest in sim2 (Table I: 188.2)"))
    out.append(steps_claim(sim2, "pvfh", four, True, "p-VFH needs the fewest steps to 80% coverage (abstract)"))

    claim = "stress beats none in sec3 (5/7 robots against 1/7)"
    if "stress" in sec3 and "none" in sec3:
        out.append(reached_claim(sec3["stress"], sec3["none"], claim))
    else:
        out.append(Finding(claim, "not testable", "no sec3 runs of both stress and none"))
    apart = _versions_apart(summary, base)
    return [
        Finding(f.claim, "not testable", apart[scen]) if scen in apart else f
        for f, scen in zip(out, SCENARIOS, strict=True)
    ]


SCENARIOS = ("sim1", "sim1", "sim2", "sim2", "sim2", "sec3")
"""The scenario of each of `findings`' claims, in order."""

VERSION_TAGS = ("scenario=", "version=", "protocol=")
"""The parts of a variant that only say which version of the scenario file or package a run is of."""


def _versions_apart(summary: Sequence[SummaryRow], base: Mapping[str, Mapping[str, SummaryRow]]) -> dict[str, str]:
    """Per scenario with no base runs but runs of several versions kept apart (`analysis.samples`), why its
    claims are not testable: the folder mixes versions, and no one of them is the base."""
    tagged: dict[str, set[str]] = {}
    for s in summary:
        if s.variant and all(part.startswith(VERSION_TAGS) for part in s.variant.split(",")):
            tagged.setdefault(s.scenario, set()).add(s.variant)
    return {
        scen: f"its runs are of {len(variants)} versions, kept apart ({'; '.join(sorted(variants))}): analyse one "
        "version's logs, or give --mix-versions to pool them"
        for scen, variants in tagged.items()
        if scen not in base
    }


READINGS = ("pvfh.scope", "pvfh.kernel")
"""The keys of the ablation table's readings: a run of any other variant (`pvfh.spread_deg=90`) is no row of it."""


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
            and all(p.split("=", 1)[0] in READINGS for p in s.variant.split(",") if p)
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
        f"{sum(r.duplicate_of is not None for r in runs)}."
        + (f" **{ctx.stale} stale logs left out** (of an older spec or version: rerun them)." if ctx.stale else ""),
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


__all__ = ["ALPHA", "VERDICTS", "Finding", "ReportContext", "findings", "verdict", "write_report"]
