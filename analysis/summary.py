"""Run rows -> the summary table (the paper's Table I, plus ours) and the pairwise tests.

* `SummaryRow`, one per (scenario, policy, variant): success rate, steps mean +-
  sample std over successful runs, a seeded bootstrap confidence interval, the
  robots that reached the goal; failed runs (`RunRow.failed`) are counted
  (`failed_runs`) and left out of every outcome number.
* `PairwiseRow`: each group against its reference on the same scenario: a
  Mann-Whitney U test of the steps and a Fisher exact test of the success counts.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pvfh_swarm.analysis.stats import BOOTSTRAP_SEED, bootstrap_ci, fisher_exact, group_rng, mann_whitney_u, sample_std
from pvfh_swarm.analysis.tables import SOURCE_RECOMPUTED, RunRow

REFERENCE_POLICY = "pvfh"
"""The policy every other one is tested against."""
FALLBACK_REFERENCE = "none"
"""The reference on a scenario without `REFERENCE_POLICY` runs (the paper's sec3: stress vs none)."""
SCENARIO_ORDER = {"sec3": 0, "sim1": 1, "sim2": 2}
POLICY_ORDER = {"none": 0, "backstep": 1, "stress": 2, "vfh": 3, "pvfh": 4}


@dataclass(frozen=True, slots=True)
class SummaryRow:
    """The paper's Table I row for one (scenario, policy, variant), plus ours.

    Every outcome number is over the group's finished runs (`runs - failed_runs`).

    Attributes:
        scenario: Scenario name.
        policy: Policy name.
        variant: Overrides, "" for the base runs.
        measure: "goal" or "coverage".
        robots: Robots per run (the largest seen).
        runs: Number of runs (logs), failed ones included.
        successes: Finished runs that met the measure.
        success_rate: successes / finished runs (None if every run failed).
        steps_mean: Mean steps over successful runs (None without one).
        steps_std: Sample std (ddof = 1) over successful runs (None with fewer than 2).
        steps_ci95: 95% percentile-bootstrap CI of the mean (None without a success).
        steps_median: Median steps over successful runs.
        steps: The successful runs' steps, by seed.
        reached_counts: Per finished run (by seed), how many robots reached the goal (goal scenarios).
        robots_reached: Robots that reached the goal, summed over finished runs (goal scenarios).
        robots_total: Robots summed over finished runs.
        reached_per_run: Per finished run (by seed), the paper's "k/N (steps...)" string.
        robots_lost: Robots lost, summed over all runs.
        failed_runs: Runs the world did not finish (see `analysis.reading`).
        truncated_logs: Logs that were cut short and salvaged.
        recomputed: Runs whose result was recomputed from the messages.
        bad_payloads: Undecodable messages skipped, summed over runs.
        final_coverage_mean: Mean final coverage ratio of the finished runs (None if none).
        duplicates: Logs of a run already counted (same run record and seed: `RunRow.duplicate_of`),
            left out of every count and statistic above.
    """

    scenario: str
    policy: str
    variant: str
    measure: str
    robots: int
    runs: int
    successes: int
    success_rate: float | None
    steps_mean: float | None
    steps_std: float | None
    steps_ci95: tuple[float, float] | None
    steps_median: float | None
    steps: tuple[int, ...]
    reached_counts: tuple[int, ...]
    robots_reached: int
    robots_total: int
    reached_per_run: tuple[str, ...]
    robots_lost: int
    failed_runs: int
    truncated_logs: int
    recomputed: int
    bad_payloads: int
    final_coverage_mean: float | None
    duplicates: int = 0

    @property
    def key(self) -> tuple[str, str, str]:
        """(scenario, policy, variant)."""
        return (self.scenario, self.policy, self.variant)

    @property
    def finished(self) -> int:
        """Runs the world finished: the denominator of the success rate."""
        return self.runs - self.failed_runs

    def as_dict(self) -> dict[str, Any]:
        """A JSON-able dict (`steps_ci95` as [low, high])."""
        d = dataclasses.asdict(self)
        d["steps_ci95"] = list(self.steps_ci95) if self.steps_ci95 is not None else None
        d["steps"] = list(self.steps)
        d["reached_counts"] = list(self.reached_counts)
        d["reached_per_run"] = list(self.reached_per_run)
        return d


@dataclass(frozen=True, slots=True)
class PairwiseRow:
    """One policy against the reference on the same scenario (and variant).

    Attributes:
        scenario: Scenario name.
        policy: The policy tested.
        variant: Its variant.
        reference: The reference group's "policy[variant]".
        n: Successful runs of `policy`.
        n_reference: Successful runs of the reference.
        median: Median steps of `policy` (None without a success).
        median_reference: Median steps of the reference.
        u: Mann-Whitney U of `policy`'s steps (None if a sample is empty).
        p_value: Its two-sided p-value (None if a sample is empty).
        method: "exact", "normal" or "" when not computed.
        success: Successes/finished runs of `policy`.
        success_reference: Successes/finished runs of the reference.
        success_p: Fisher's exact two-sided p-value on the success counts (None if a group has no finished
            run: a table with an empty row tests nothing, and its p = 1 would read as no difference).
        u_reached: Mann-Whitney U of the per-run robots-reached counts (multi-robot goal scenarios).
        p_reached: Its two-sided p-value.
    """

    scenario: str
    policy: str
    variant: str
    reference: str
    n: int
    n_reference: int
    median: float | None
    median_reference: float | None
    u: float | None
    p_value: float | None
    method: str
    success: str
    success_reference: str
    success_p: float | None
    u_reached: float | None = None
    p_reached: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """A JSON-able dict."""
        return dataclasses.asdict(self)


def sort_key(key: tuple[str, str, str]) -> tuple[int, str, int, str, str]:
    """The paper's order of (scenario, policy, variant) groups: sec3, sim1, sim2; none .. pvfh."""
    scen, pol, var = key
    return (SCENARIO_ORDER.get(scen, 9), scen, POLICY_ORDER.get(pol, 9), pol, var)


def _summary_row(key: tuple[str, str, str], every: Sequence[RunRow], seed: int) -> SummaryRow:
    rows = [r for r in every if r.duplicate_of is None] or list(every)
    done = [r for r in rows if not r.failed]
    steps = [r.steps for r in done if r.success and r.steps is not None]
    goal = rows[0].measure == "goal"
    return SummaryRow(
        scenario=key[0],
        policy=key[1],
        variant=key[2],
        measure=rows[0].measure,
        robots=max(r.robots for r in rows),
        runs=len(rows),
        successes=len(steps),
        success_rate=len(steps) / len(done) if done else None,
        steps_mean=float(np.mean(steps)) if steps else None,
        steps_std=sample_std(steps),
        steps_ci95=bootstrap_ci(steps, group_rng(key, seed)),
        steps_median=float(np.median(steps)) if steps else None,
        steps=tuple(steps),
        reached_counts=tuple(len(r.robot_steps) for r in done) if goal else (),
        robots_reached=sum(len(r.robot_steps) for r in done),
        robots_total=sum(r.robots for r in done),
        reached_per_run=tuple(r.reached for r in done) if goal else (),
        robots_lost=sum(r.robots_lost for r in rows),
        failed_runs=len(rows) - len(done),
        truncated_logs=sum(r.truncated for r in rows),
        recomputed=sum(r.result_source == SOURCE_RECOMPUTED for r in rows),
        bad_payloads=sum(r.bad_payloads for r in rows),
        final_coverage_mean=float(np.mean([r.final_coverage for r in done])) if done else None,
        duplicates=len(every) - len(rows),
    )


def summarize(runs: Sequence[RunRow], seed: int = BOOTSTRAP_SEED) -> list[SummaryRow]:
    """The summary table: one row per (scenario, policy, variant), in the paper's order.

    Args:
        runs: Run rows (e.g. `Dataset.runs`).
        seed: Base seed of the bootstrap.

    Returns:
        The summary rows.
    """
    groups: dict[tuple[str, str, str], list[RunRow]] = {}
    for r in runs:
        groups.setdefault(r.key, []).append(r)
    return [
        _summary_row(key, sorted(groups[key], key=lambda r: (r.seed, r.run_id)), seed)
        for key in sorted(groups, key=sort_key)
    ]


def label(policy: str, variant: str) -> str:
    """A group's "policy[variant]" (the policy alone for the base runs)."""
    return f"{policy}[{variant}]" if variant else policy


def reference_for(row: SummaryRow, by_key: Mapping[tuple[str, str, str], SummaryRow]) -> SummaryRow | None:
    """The group `row` is tested against.

    `REFERENCE_POLICY` with the same variant; for a variant of the reference itself, its
    base runs; on a scenario without any reference runs, `FALLBACK_REFERENCE` likewise.
    """
    has_reference = any(k[0] == row.scenario and k[1] == REFERENCE_POLICY for k in by_key)
    reference = REFERENCE_POLICY if has_reference else FALLBACK_REFERENCE
    same = by_key.get((row.scenario, reference, row.variant))
    if same is not None and same.key != row.key:
        return same
    if row.policy == reference and row.variant:
        return by_key.get((row.scenario, reference, ""))
    return None


def success_p(s: SummaryRow, ref: SummaryRow) -> float | None:
    """Fisher's p on (successes, failures) of two groups' finished runs; None if either has none."""
    if not s.finished or not ref.finished:
        return None
    return fisher_exact(s.successes, s.finished - s.successes, ref.successes, ref.finished - ref.successes)


def _pairwise_row(s: SummaryRow, ref: SummaryRow) -> PairwiseRow:
    mw = mann_whitney_u(s.steps, ref.steps) if s.steps and ref.steps else None
    multi = s.measure == "goal" and s.robots > 1 and s.reached_counts and ref.reached_counts
    mw_reached = mann_whitney_u(s.reached_counts, ref.reached_counts) if multi else None
    return PairwiseRow(
        scenario=s.scenario,
        policy=s.policy,
        variant=s.variant,
        reference=label(ref.policy, ref.variant),
        n=len(s.steps),
        n_reference=len(ref.steps),
        median=s.steps_median,
        median_reference=ref.steps_median,
        u=mw.u if mw else None,
        p_value=mw.p_value if mw else None,
        method=mw.method if mw else "",
        success=f"{s.successes}/{s.finished}",
        success_reference=f"{ref.successes}/{ref.finished}",
        success_p=success_p(s, ref),
        u_reached=mw_reached.u if mw_reached else None,
        p_reached=mw_reached.p_value if mw_reached else None,
    )


def pairwise(summary: Sequence[SummaryRow]) -> list[PairwiseRow]:
    """Mann-Whitney U (steps of successful runs) and Fisher (successes) of each group against its reference.

    Args:
        summary: The summary rows.

    Returns:
        One row per group that has a reference (see `reference_for`).
    """
    by_key = {s.key: s for s in summary}
    out: list[PairwiseRow] = []
    for s in summary:
        ref = reference_for(s, by_key)
        if ref is not None:
            out.append(_pairwise_row(s, ref))
    return out
