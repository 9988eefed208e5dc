"""The summary table's order, references and per-run columns, on constructed run rows (hand values).

What mutation testing found `analysis.summary` left unguarded: the paper's order of
the groups, the fallback reference on a scenario without p-VFH runs when another
scenario has them, the recomputed-result count, the per-run "k/N (steps)" column of
goal runs only, and the JSON form of the confidence interval.
"""

from __future__ import annotations

import dataclasses

from test_summary_pairwise import group, run_row

from pvfh_swarm.analysis.summary import pairwise, summarize
from pvfh_swarm.analysis.tables import SOURCE_EVENT, SOURCE_RECOMPUTED


def test_groups_come_in_the_papers_order_then_by_name() -> None:
    rows = []
    for scen in ("sim2", "zzz", "sec3", "sim1"):
        for pol in ("wallfollow", "pvfh", "vfh", "stress", "backstep", "none"):
            rows += group(pol, [20], scenario=scen)
    order = [(s.scenario, s.policy) for s in summarize(rows)]
    policies = ["none", "backstep", "stress", "vfh", "pvfh", "wallfollow"]
    assert order == [(scen, p) for scen in ("sec3", "sim1", "sim2", "zzz") for p in policies]


def test_a_scenario_without_pvfh_tests_against_none_even_when_another_has_pvfh() -> None:
    # sim1 (which sorts before sim2) has p-VFH runs; sim2 has none: its reference is `none`.
    rows = group("pvfh", [20]) + group("vfh", [30])
    rows += group("stress", [40, 41], scenario="sim2") + group("none", [50, 51], scenario="sim2")
    refs = {(t.scenario, t.policy): t.reference for t in pairwise(summarize(rows))}
    assert refs == {("sim1", "vfh"): "pvfh", ("sim2", "stress"): "none"}


def test_recomputed_results_and_the_per_run_column_are_counted() -> None:
    rows = [
        run_row("pvfh", 0, 20),
        dataclasses.replace(run_row("pvfh", 1, None, failure="no result"), result_source=SOURCE_RECOMPUTED),
        dataclasses.replace(run_row("pvfh", 2, 25), result_source=SOURCE_EVENT),
    ]
    (s,) = summarize(rows)
    assert (s.recomputed, s.failed_runs) == (1, 1)
    assert s.reached_per_run == ("1/1 (20)", "1/1 (25)")  # the finished runs, by seed
    cover = [dataclasses.replace(r, measure="coverage") for r in group("pvfh", [30, 40], scenario="sim2")]
    (c,) = summarize(cover)
    assert c.reached_per_run == () and c.reached_counts == ()


def test_the_json_form_of_the_interval() -> None:
    (s,) = summarize(group("pvfh", [20, 30, 40]))
    d = s.as_dict()
    assert s.steps_ci95 is not None and d["steps_ci95"] == list(s.steps_ci95)
    assert d["steps"] == [20, 30, 40] and d["reached_per_run"] == ["1/1 (20)", "1/1 (30)", "1/1 (40)"]
    (none,) = summarize(group("pvfh", [None, None]))
    assert none.as_dict()["steps_ci95"] is None
