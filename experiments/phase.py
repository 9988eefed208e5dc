"""Phase maps: success rate over two grid keys per policy, and where a reference policy beats every other.

A *series* is a policy with the rest of its grid point (every key but the map's
two), e.g. ``pvfh[pvfh.spread_deg=45.0, pvfh.scope=always]``; each series has a
cell per (x, y) point of the map. `reference_tests` compares, at every point,
each series of the reference policy with each series of every other policy:
Fisher's exact test on the success counts (two-sided, `analysis.stats.fisher_exact`),
all p-values of the study corrected together by Holm's step-down method. A
reference series *beats every other policy* at a point when its success rate is
higher than every other series' there and each of those differences is
significant after the correction.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pvfh_swarm.analysis.stats import fisher_exact
from pvfh_swarm.experiments.tables import (
    Cell,
    SweepRun,
    fmt_rate,
    fmt_value,
    group,
    policy_order,
    series_name,
    value_order,
)

ALPHA = 0.05
"""Family-wise error rate of the reference tests."""

Point = tuple[Any, Any]
"""(x value, y value) of a map."""


@dataclass(frozen=True, slots=True)
class Series:
    """One line of the map: a policy (and the rest of its grid point) on a scenario."""

    scenario: str
    policy: str
    name: str


@dataclass(frozen=True, slots=True)
class PhaseMap:
    """Success over two grid keys.

    Attributes:
        x_key: The horizontal grid key.
        y_key: The vertical grid key.
        xs: Its values, sorted.
        ys: Its values, sorted.
        cells: Per series, per (x, y), the pooled runs.
    """

    x_key: str
    y_key: str
    xs: tuple[Any, ...]
    ys: tuple[Any, ...]
    cells: Mapping[Series, Mapping[Point, Cell]]

    @property
    def series(self) -> list[Series]:
        """The series in the paper's policy order."""
        return sorted(self.cells, key=lambda s: (*policy_order((s.scenario, s.policy)), s.name))


def phase_map(runs: Sequence[SweepRun], x_key: str, y_key: str) -> PhaseMap:
    """The map of `runs` over (x_key, y_key); runs without both values are left out."""
    keyed = [r for r in runs if r.values.get(x_key) is not None and r.values.get(y_key) is not None]
    cells = group(
        keyed,
        lambda r: (
            Series(r.scenario, r.policy, series_name(r.policy, r.point, (x_key, y_key))),
            (r.values[x_key], r.values[y_key]),
        ),
    )
    by_series: dict[Series, dict[Point, Cell]] = {}
    for (series, point), cell in cells.items():
        by_series.setdefault(series, {})[point] = cell
    xs = tuple(sorted({r.values[x_key] for r in keyed}, key=value_order))
    ys = tuple(sorted({r.values[y_key] for r in keyed}, key=value_order))
    return PhaseMap(x_key, y_key, xs, ys, by_series)


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values, in the order given (each in [0, 1])."""
    m = len(p_values)
    order = sorted(range(m), key=lambda i: p_values[i])
    adjusted = [1.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p_values[i]))
        adjusted[i] = running
    return adjusted


@dataclass(frozen=True, slots=True)
class Test:
    """A reference series against another series at one point of the map.

    Attributes:
        point: (x, y).
        reference: The reference series.
        other: The series it is compared with.
        p_value: Fisher's exact two-sided p-value.
        p_holm: Holm-adjusted over every test of the study.
        higher: The reference's success rate is the higher one.
    """

    point: Point
    reference: Series
    other: Series
    p_value: float
    p_holm: float
    higher: bool

    @property
    def significant(self) -> bool:
        """Higher and significant after the correction."""
        return self.higher and self.p_holm < ALPHA

    @property
    def significant_alone(self) -> bool:
        """Higher and significant as a test on its own (no correction)."""
        return self.higher and self.p_value < ALPHA


def reference_tests(pm: PhaseMap, reference: str) -> list[Test]:
    """Every reference series against every series of another policy, at every point both have."""
    raw: list[tuple[Point, Series, Series, float, bool]] = []
    for ref in pm.series:
        if ref.policy != reference:
            continue
        for other in pm.series:
            if other.policy == reference or other.scenario != ref.scenario:
                continue
            for point, a in pm.cells[ref].items():
                b = pm.cells[other].get(point)
                if b is None or not a.finished or not b.finished:
                    continue
                p = fisher_exact(a.successes, a.finished - a.successes, b.successes, b.finished - b.successes)
                raw.append((point, ref, other, p, (a.rate or 0.0) > (b.rate or 0.0)))
    adjusted = holm([t[3] for t in raw])
    return [Test(pt, r, o, p, q, hi) for (pt, r, o, p, hi), q in zip(raw, adjusted, strict=True)]


def winners(pm: PhaseMap, tests: Sequence[Test], corrected: bool = True) -> dict[tuple[str, Point], list[Series]]:
    """Per (scenario, point), the reference series that beat every other series there.

    Args:
        pm: The map.
        tests: Its `reference_tests`.
        corrected: Each difference significant after Holm's correction (True), or on its own.
    """
    by: dict[tuple[Series, Point], list[Test]] = {}
    for t in tests:
        by.setdefault((t.reference, t.point), []).append(t)
    out: dict[tuple[str, Point], list[Series]] = {}
    for (ref, point), ts in by.items():
        others = {s for s in pm.series if s.policy != ref.policy and s.scenario == ref.scenario}
        if {t.other for t in ts} == others and all(t.significant if corrected else t.significant_alone for t in ts):
            out.setdefault((ref.scenario, point), []).append(ref)
    return out


def rates_md(pm: PhaseMap) -> str:
    """Success rate of every series at every point: one row per point, one column per series."""
    series = pm.series
    head = f"| scenario | {pm.y_key} | {pm.x_key} | " + " | ".join(s.name for s in series) + " |"
    lines = [head, "| --- | ---: | ---: | " + " | ".join("---:" for _ in series) + " |"]
    for scen in dict.fromkeys(s.scenario for s in series):
        for y in pm.ys:
            for x in pm.xs:
                row = [
                    fmt_rate(pm.cells[s][(x, y)]) if (x, y) in pm.cells[s] and s.scenario == scen else "-"
                    for s in series
                ]
                lines.append(f"| {scen} | {fmt_value(y)} | {fmt_value(x)} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def verdict_md(pm: PhaseMap, tests: Sequence[Test], reference: str) -> str:
    """The plain statement and the per-point table of the reference tests."""
    won, alone = winners(pm, tests), winners(pm, tests, corrected=False)
    points = [
        (scen, (x, y))
        for scen in dict.fromkeys(t.scenario for t in pm.series)
        for y in pm.ys
        for x in pm.xs
        if any((x, y) in pm.cells[s] for s in pm.series if s.scenario == scen)
    ]

    def name(p: Point) -> str:
        return f"{pm.y_key} = {fmt_value(p[1])}, {pm.x_key} = {fmt_value(p[0])}"

    where = [name(p) for (s, p) in points if (s, p) in won]
    uncorrected = [name(p) for (s, p) in points if (s, p) in alone]
    top = sum(1 for s, p in points if _leader(pm, s, p) == reference)
    family = (
        f"Fisher's exact test on successes (two-sided), {len(tests)} comparisons "
        f"(each {reference} setting against each other policy at each point), Holm-corrected together, "
        f"family-wise alpha = {ALPHA}"
    )
    if where:
        head = (
            f"**{reference} beats every other policy significantly at {len(where)} of {len(points)} points**: "
            + "; ".join(where)
            + "."
        )
    else:
        head = (
            f"**Nowhere: at none of the {len(points)} points does {reference} beat every other policy significantly.**"
        )
    plain = (
        f"Without the correction (each comparison at alpha = {ALPHA} on its own) it would be "
        + (f"{len(uncorrected)} point(s): " + "; ".join(uncorrected) if uncorrected else "none")
        + f". A {reference} setting has the highest success rate of all at {top} of {len(points)} points."
    )
    lines = [head, "", f"Test: {family}. {plain}", "", _points_table(pm, tests, reference, points, won)]
    return "\n".join(lines)


def _leader(pm: PhaseMap, scenario: str, point: Point) -> str | None:
    """The policy of the series with the highest success rate at `point` (None on a tie between policies)."""
    rates = [
        (pm.cells[s][point].rate or 0.0, s.policy) for s in pm.series if s.scenario == scenario and point in pm.cells[s]
    ]
    best = max(r for r, _ in rates)
    policies = {p for r, p in rates if r == best}
    return policies.pop() if len(policies) == 1 else None


def _points_table(
    pm: PhaseMap, tests: Sequence[Test], reference: str, points: Sequence[tuple[str, Point]], won: Mapping[Any, Any]
) -> str:
    lines = [
        f"| scenario | {pm.y_key} | {pm.x_key} | best other policy | best {reference} setting | "
        f"largest Holm p of it against the others | beats every other |",
        "| --- | ---: | ---: | --- | --- | ---: | --- |",
    ]
    for scen, point in points:
        here = [s for s in pm.series if s.scenario == scen and point in pm.cells[s]]
        others = [s for s in here if s.policy != reference]
        refs = [s for s in here if s.policy == reference]
        if not others or not refs:
            continue
        best_o = max(others, key=lambda s: (pm.cells[s][point].rate or 0.0, s.name))
        best_r = max(refs, key=lambda s: (pm.cells[s][point].rate or 0.0, s.name))
        worst_p = max((t.p_holm for t in tests if t.point == point and t.reference == best_r), default=1.0)
        beat = ", ".join(s.name for s in won.get((scen, point), [])) or "no"
        other_rate, ref_rate = fmt_rate(pm.cells[best_o][point]), fmt_rate(pm.cells[best_r][point])
        lines.append(
            f"| {scen} | {fmt_value(point[1])} | {fmt_value(point[0])} | {best_o.name} {other_rate} | "
            f"{best_r.name} {ref_rate} | {worst_p:.3g} | {beat} |"
        )
    return "\n".join(lines) + "\n"


def plot_phase_map(pm: PhaseMap, tests: Sequence[Test], stem: Path) -> list[Path]:
    """One heat map of success rate per series (x: `x_key`, y: `y_key`); a star where the reference wins."""
    from pvfh_swarm.experiments.plots import heat_maps

    won = winners(pm, tests)
    marks = {(s, p) for (scen, p), refs in won.items() for s in refs}
    return heat_maps(pm, marks, stem)
