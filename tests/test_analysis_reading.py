"""Logs -> run rows and long table -> summary, against values computed by hand; failed runs marked."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from _analysis_logs import spec, write_goal_log

from pvfh_swarm.analysis.export import markdown_table
from pvfh_swarm.analysis.reading import load_dataset, read_run
from pvfh_swarm.analysis.summary import pairwise, summarize
from pvfh_swarm.analysis.tables import SOURCE_EVENT, SOURCE_METADATA, SOURCE_RECOMPUTED
from pvfh_swarm.orchestrator.inproc import run_logged

BASE = "max_steps=30"  # the step cap differs from the scenario file's, so it is part of the variant
ON_CONTACT = "pvfh.scope=on_contact,max_steps=30"


@pytest.fixture
def hand_logs(tmp_path: Path) -> Path:
    """sim1 pvfh: goal at 10, 20, never, and one without a result; sim1 stress: goal at 12; one pvfh variant."""
    d = tmp_path / "hand"
    d.mkdir()
    write_goal_log(d / "a.mcap", spec("sim1", "pvfh", 1, 30), 10, 10)
    write_goal_log(d / "b.mcap", spec("sim1", "pvfh", 2, 30), 20, 20, result="event")
    write_goal_log(d / "c.mcap", spec("sim1", "pvfh", 3, 30), None, 30)
    write_goal_log(d / "d.mcap", spec("sim1", "stress", 1, 30), 12, 12, hostile=2)
    write_goal_log(d / "e.mcap", spec("sim1", "pvfh", 1, 30, ("pvfh.scope=on_contact",)), 7, 7)
    write_goal_log(d / "f.mcap", spec("sim1", "pvfh", 4, 30), 5, 9, result="none")
    return d


def test_summary_of_hand_made_logs_equals_the_hand_computed_table(hand_logs: Path) -> None:
    ds = load_dataset(sorted(hand_logs.glob("*.mcap")))
    assert not ds.skipped
    sources = {Path(r.path).name: r.result_source for r in ds.runs}
    assert sources == {
        "a.mcap": SOURCE_METADATA,
        "b.mcap": SOURCE_EVENT,
        "c.mcap": SOURCE_METADATA,
        "d.mcap": SOURCE_METADATA,
        "e.mcap": SOURCE_METADATA,
        "f.mcap": SOURCE_RECOMPUTED,
    }
    assert [Path(r.path).name for r in ds.runs if r.failed] == ["f.mcap"]
    # Long table: one row per (run, step, robot), sorted, coverage from the ticks.
    assert len(ds.steps) == 11 + 21 + 31 + 13 + 8 + 10
    first = ds.steps.of_run(0)
    assert list(first.step) == list(range(11))
    assert first.coverage[5] == pytest.approx(0.05)
    rows = {(s.policy, s.variant): s for s in summarize(ds.runs)}
    assert set(rows) == {("pvfh", BASE), ("stress", BASE), ("pvfh", ON_CONTACT)}
    p = rows[("pvfh", BASE)]
    # f has no result: counted as failed, out of the rate and the steps (its robot reached the goal at 5).
    assert (p.runs, p.failed_runs, p.finished, p.successes) == (4, 1, 3, 2)
    assert p.success_rate == pytest.approx(2 / 3)
    assert p.steps == (10, 20)
    assert p.steps_mean == pytest.approx(15.0)
    assert p.steps_std == pytest.approx(math.sqrt(50.0))  # ddof = 1
    assert p.steps_ci95 is not None
    assert 10.0 <= p.steps_ci95[0] <= 15.0 <= p.steps_ci95[1] <= 20.0
    assert (p.truncated_logs, p.recomputed, p.robots_lost) == (0, 1, 0)
    assert p.reached_per_run == ("1/1 (10)", "1/1 (20)", "0/1 (-)")
    assert (p.robots_reached, p.robots_total) == (2, 3)
    assert p.final_coverage_mean == pytest.approx((0.10 + 0.20 + 0.30) / 3)
    s = rows[("stress", BASE)]
    assert (s.runs, s.successes, s.steps_mean, s.steps_std, s.steps_ci95) == (1, 1, 12.0, None, (12.0, 12.0))
    assert s.bad_payloads == 4
    v = rows[("pvfh", ON_CONTACT)]
    assert (v.runs, v.steps) == (1, (7,))
    tests = {(t.policy, t.variant): t for t in pairwise(list(rows.values()))}
    assert tests[("stress", BASE)].reference == f"pvfh[{BASE}]"
    assert tests[("stress", BASE)].u == 1.0  # 12 beats 10, loses to 20
    assert tests[("stress", BASE)].success_reference == "2/3"  # the failed run is not a trial
    assert ("pvfh", ON_CONTACT) not in tests  # no base pvfh group without the cap override


def test_recomputed_goal_step_comes_from_the_poses(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    write_goal_log(path, spec("sim1", "pvfh", 4, 40), 17, 25, result="none")
    row, table, scen = read_run(path)
    assert scen is not None
    assert (row.result_source, row.steps, dict(row.robot_steps)) == (SOURCE_RECOMPUTED, 17, {0: 17})
    assert row.steps_run == 25 and len(table) == 26
    assert row.failed and not row.success  # no result: the run's end is not known


FAILURES = {
    "result failed": (dict(failed="interrupted by SIGINT"), "interrupted by SIGINT"),
    "run_failed event only": (dict(result="event", failed="the world stopped: no agent left"), "no agent left"),
    "world killed": (dict(result="none", world_killed_at=6), "world killed at step 6 (--kill at step 6)"),
    "never started": (dict(started=False), "never started"),
    "never started, nothing logged": (dict(started=False, result="none", steps_run=-1), "never started"),
    "interrupted, no result": (dict(result="none"), "no result and no run_finished event"),
}


@pytest.mark.parametrize("case", sorted(FAILURES))
def test_every_way_a_run_can_fail_is_marked_and_left_out_of_the_rates(case: str, tmp_path: Path) -> None:
    kwargs, reason = FAILURES[case]
    steps_run = int(kwargs.pop("steps_run", 10))
    write_goal_log(tmp_path / "ok.mcap", spec("sim1", "pvfh", 1, 30), 8, 8)
    write_goal_log(tmp_path / "bad.mcap", spec("sim1", "pvfh", 2, 30), None, steps_run, **kwargs)
    ds = load_dataset([tmp_path / "ok.mcap", tmp_path / "bad.mcap"])
    ok, bad = ds.runs
    assert ok.failure is None and ok.success
    assert bad.failed and reason in str(bad.failure) and not bad.success
    (row,) = summarize(ds.runs)
    assert (row.runs, row.failed_runs, row.successes, row.success_rate, row.steps) == (2, 1, 1, 1.0, (8,))
    assert row.reached_per_run == ("1/1 (8)",)
    table = markdown_table([row])
    assert "| failed |" in table.splitlines()[0]
    assert "| sim1 | pvfh | max_steps=30 | 2 | 1 | 1 | 100% |" in table


def test_a_cell_of_failed_runs_only_has_no_rate(tmp_path: Path) -> None:
    write_goal_log(tmp_path / "k.mcap", spec("sim1", "pvfh", 1, 30), None, 4, result="none", world_killed_at=4)
    (row,) = summarize(load_dataset([tmp_path / "k.mcap"]).runs)
    assert (row.runs, row.failed_runs, row.success_rate, row.steps_mean, row.final_coverage_mean) == (
        1,
        1,
        None,
        None,
        None,
    )
    assert "| 1 | 1 | 0 | - |" in markdown_table([row])


def test_a_run_record_that_says_finished_stands_without_the_event(tmp_path: Path) -> None:
    # The orchestrator writes the result record only once it has the world's result: no need for the event too.
    path = tmp_path / "r.mcap"
    write_goal_log(path, spec("sim1", "pvfh", 1, 30), 9, 9, result="metadata")
    row, _, _ = read_run(path)
    assert row.failure is None and row.success and row.steps == 9


def test_truncated_real_log_is_salvaged_flagged_and_failed(tmp_path: Path) -> None:
    run = spec("sim2", "pvfh", 1, 60)
    full = tmp_path / "full.mcap"
    run_logged(run, full)
    data = full.read_bytes()
    cut = tmp_path / "cut" / "half.mcap"
    cut.parent.mkdir()
    cut.write_bytes(data[: len(data) // 2])
    (tmp_path / "cut" / "whole.mcap").write_bytes(data)
    ds = load_dataset(sorted(cut.parent.glob("*.mcap")))
    assert len(ds.runs) == 2
    half = next(r for r in ds.runs if r.path.endswith("half.mcap"))
    whole = next(r for r in ds.runs if r.path.endswith("whole.mcap"))
    assert half.truncated and half.result_source == SOURCE_RECOMPUTED
    assert half.failed and "cut off" in str(half.failure)
    assert 0 < half.steps_run < 60
    assert whole.failure is None and not whole.truncated
    # The cut copy is of the same run (one digest): the whole one counts, the copy is its repeat.
    assert half.duplicate_of == whole.path and whole.duplicate_of is None
    (row,) = summarize(ds.runs)
    assert (row.runs, row.duplicates, row.failed_runs, row.truncated_logs, row.recomputed) == (1, 1, 0, 0, 0)
    assert row.success_rate == (1.0 if whole.success else 0.0)
    (alone,) = summarize([half])  # alone, the cut log is a failed run, flagged
    assert (alone.runs, alone.failed_runs, alone.truncated_logs, alone.recomputed) == (1, 1, 1, 1)
