"""The analysis pipeline: logs -> long table -> summary -> tests -> figures, and its CLIs."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pvfh_swarm.analysis.cli import analyze
from pvfh_swarm.analysis.cli import app as analyze_app
from pvfh_swarm.analysis.experiment import Job, log_complete, paper_jobs, parse_shard, shard
from pvfh_swarm.analysis.table import (
    SOURCE_EVENT,
    SOURCE_METADATA,
    SOURCE_RECOMPUTED,
    bootstrap_ci,
    fisher_exact,
    load_dataset,
    mann_whitney_u,
    pairwise,
    read_run,
    summarize,
)
from pvfh_swarm.config.run import load_run_scenario
from pvfh_swarm.orchestrator.inproc import run_logged
from pvfh_swarm.orchestrator.logformat import RESULT_METADATA, SCENARIO_ATTACHMENT, SCENARIO_MEDIA_TYPE, result_record
from pvfh_swarm.orchestrator.recorder import McapRecorder
from pvfh_swarm.orchestrator.runspec import RunSpec
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import encode
from pvfh_swarm.protocol.messages import Event, Feedback, Tick
from pvfh_swarm.world.result import RunResult, result_json

# ---------------------------------------------------------------- hand-made logs


def _spec(
    scenario: str, policy: str, seed: int, max_steps: int | None = None, overrides: tuple[str, ...] = ()
) -> RunSpec:
    s = load_run_scenario(scenario, overrides, None, max_steps)
    return RunSpec(f"{scenario}-{policy}-s{seed}-hand", s, policy, seed, s.max_steps, "inproc", overrides)


def write_goal_log(
    path: Path,
    spec: RunSpec,
    goal_step: int | None,
    steps_run: int,
    result: str = "metadata",
    hostile: int = 0,
) -> None:
    """A one-robot goal run: the robot sits at the start until `goal_step`, then in the goal area.

    `result`: "metadata" (result record and run_finished event), "event" (only the event)
    or "none" (neither: the analysis must recompute it).
    """
    scen = spec.scenario
    sx, sy = scen.start.place(scen.robots)[0]
    gx, gy = scen.goal.x_m, scen.goal.y_m
    attachments = [(SCENARIO_ATTACHMENT, SCENARIO_MEDIA_TYPE, scen.text.encode())]
    run = spec.run_id
    with McapRecorder(path, spec.metadata().to_record(), attachments) as rec:
        t = 1

        def put(key: str, payload: bytes) -> None:
            nonlocal t
            rec.write(key, payload, t)
            t += 1

        put(keys.world_event(run), encode(Event(step=0, name="run_started", detail=spec.policy)))
        for step in range(steps_run + 1):
            inside = goal_step is not None and step >= goal_step
            x, y = (gx, gy) if inside else (sx, sy)
            fb = Feedback(0, step, x, y, 0.0, gx, gy, True, None)
            put(keys.contact(run, 0), encode(fb))
            put(keys.tick(run), encode(Tick(step, 0.01 * step, (0,), gx, gy)))
        for _ in range(hostile):
            put(keys.contact(run, 0), b"\x81\xa1v\xcd\xff\xff")  # wrong version
            put(keys.tick(run), b"\xc1\xc1\xc1")  # not msgpack at all
        res = RunResult(
            run_id=run,
            scenario=scen.name,
            policy=spec.policy,
            seed=spec.seed,
            measure=scen.measure,
            success=goal_step is not None,
            steps=goal_step,
            robot_steps={0: goal_step} if goal_step is not None else {},
            final_coverage=0.01 * steps_run,
            steps_run=steps_run,
            robots=1,
        )
        if result in ("metadata", "event"):
            put(keys.world_event(run), encode(Event(step=steps_run, name="run_finished", detail=result_json(res))))
        if result == "metadata":
            rec.add_metadata(RESULT_METADATA, result_record(res))


@pytest.fixture
def hand_logs(tmp_path: Path) -> Path:
    """sim1 pvfh: goal at 10, 20, never (cap 30); sim1 stress: goal at 12; one pvfh variant run."""
    d = tmp_path / "hand"
    d.mkdir()
    write_goal_log(d / "a.mcap", _spec("sim1", "pvfh", 1, 30), 10, 10)
    write_goal_log(d / "b.mcap", _spec("sim1", "pvfh", 2, 30), 20, 20, result="event")
    write_goal_log(d / "c.mcap", _spec("sim1", "pvfh", 3, 30), None, 30, result="none")
    write_goal_log(d / "d.mcap", _spec("sim1", "stress", 1, 30), 12, 12, hostile=2)
    write_goal_log(d / "e.mcap", _spec("sim1", "pvfh", 1, 30, ("pvfh.scope=on_contact",)), 7, 7)
    return d


def test_summary_of_hand_made_logs_equals_the_hand_computed_table(hand_logs: Path) -> None:
    ds = load_dataset(sorted(hand_logs.glob("*.mcap")))
    assert not ds.skipped
    sources = {Path(r.path).name: r.result_source for r in ds.runs}
    assert sources == {
        "a.mcap": SOURCE_METADATA,
        "b.mcap": SOURCE_EVENT,
        "c.mcap": SOURCE_RECOMPUTED,
        "d.mcap": SOURCE_METADATA,
        "e.mcap": SOURCE_METADATA,
    }
    # Long table: one row per (run, step, robot), sorted, coverage from the ticks.
    assert len(ds.steps) == 11 + 21 + 31 + 13 + 8
    first = ds.steps.of_run(0)
    assert list(first.step) == list(range(11))
    assert first.coverage[5] == pytest.approx(0.05)
    # The step cap differs from the scenario file's, so it is part of the variant.
    base, on_contact = "max_steps=30", "pvfh.scope=on_contact,max_steps=30"
    rows = {(s.policy, s.variant): s for s in summarize(ds.runs)}
    assert set(rows) == {("pvfh", base), ("stress", base), ("pvfh", on_contact)}
    p = rows[("pvfh", base)]
    assert (p.runs, p.successes, p.success_rate) == (3, 2, pytest.approx(2 / 3))
    assert p.steps == (10, 20)
    assert p.steps_mean == pytest.approx(15.0)
    assert p.steps_std == pytest.approx(math.sqrt(50.0))  # ddof = 1
    assert p.steps_ci95 is not None
    assert 10.0 <= p.steps_ci95[0] <= 15.0 <= p.steps_ci95[1] <= 20.0
    assert (p.truncated_logs, p.recomputed, p.robots_lost) == (0, 1, 0)
    assert p.reached_per_run == ("1/1 (10)", "1/1 (20)", "0/1 (-)")
    s = rows[("stress", base)]
    assert (s.runs, s.successes, s.steps_mean, s.steps_std, s.steps_ci95) == (1, 1, 12.0, None, (12.0, 12.0))
    assert s.bad_payloads == 4
    v = rows[("pvfh", on_contact)]
    assert (v.runs, v.steps) == (1, (7,))
    tests = {(t.policy, t.variant): t for t in pairwise(list(rows.values()))}
    assert tests[("stress", base)].reference == f"pvfh[{base}]"
    assert tests[("stress", base)].u == 1.0  # 12 beats 10, loses to 20
    assert ("pvfh", on_contact) not in tests  # no base pvfh group without the cap override


def test_recomputed_goal_step_comes_from_the_poses(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    write_goal_log(path, _spec("sim1", "pvfh", 4, 40), 17, 25, result="none")
    row, table, scen = read_run(path)
    assert scen is not None
    assert (row.result_source, row.success, row.steps, dict(row.robot_steps)) == (SOURCE_RECOMPUTED, True, 17, {0: 17})
    assert row.steps_run == 25 and len(table) == 26


def test_truncated_real_log_still_counts_and_is_flagged(tmp_path: Path) -> None:
    spec = _spec("sim2", "pvfh", 1, 60)
    full = tmp_path / "full.mcap"
    run_logged(spec, full)
    data = full.read_bytes()
    cut = tmp_path / "cut" / "half.mcap"
    cut.parent.mkdir()
    cut.write_bytes(data[: len(data) // 2])
    shutil_copy = tmp_path / "cut" / "whole.mcap"
    shutil_copy.write_bytes(data)
    ds = load_dataset(sorted(cut.parent.glob("*.mcap")))
    assert len(ds.runs) == 2
    half = next(r for r in ds.runs if r.path.endswith("half.mcap"))
    assert half.truncated and half.result_source == SOURCE_RECOMPUTED
    assert 0 < half.steps_run < 60
    (row,) = summarize(ds.runs)
    assert (row.runs, row.truncated_logs, row.recomputed) == (2, 1, 1)


# ---------------------------------------------------------------- statistics


def test_bootstrap_ci_hand_values() -> None:
    # Means of resamples of [0, 1]: 0 (1/4), 0.5 (1/2), 1 (1/4): the 2.5% and 97.5% points are 0 and 1.
    assert bootstrap_ci([0.0, 1.0], np.random.default_rng(1)) == (0.0, 1.0)
    assert bootstrap_ci([5.0, 5.0, 5.0], np.random.default_rng(1)) == (5.0, 5.0)
    assert bootstrap_ci([3.0], np.random.default_rng(1)) == (3.0, 3.0)
    assert bootstrap_ci([], np.random.default_rng(1)) is None
    x = [float(v) for v in range(1, 11)]
    a = bootstrap_ci(x, np.random.default_rng(7))
    assert a == bootstrap_ci(x, np.random.default_rng(7))  # seeded: reproducible
    assert a is not None
    # Normal theory: 5.5 +- 1.96 * s / sqrt(n) = 5.5 +- 1.78; the bootstrap is a little narrower.
    assert 3.5 < a[0] < 4.1 and 6.9 < a[1] < 7.5


def test_mann_whitney_exact_and_normal_against_hand_values() -> None:
    # scipy's documentation example: U = 17, exact two-sided p = 2 * 7 / C(9, 4) = 1/9.
    mw = mann_whitney_u([19, 22, 16, 29, 24], [20, 11, 17, 12])
    assert (mw.u, mw.method) == (17.0, "exact")
    assert mw.p_value == pytest.approx(14 / 126)
    assert mann_whitney_u([1, 2, 3], [4, 5, 6]).p_value == pytest.approx(0.1)  # 2 / C(6, 3)
    # With ties: ranks 1, 3, 3, 5.5 | 3, 5.5, 7.5, 7.5, 9 -> U1 = 12.5 - 10 = 2.5.
    mw = mann_whitney_u([1, 2, 2, 3], [2, 3, 4, 4, 5])
    assert (mw.u, mw.method) == (2.5, "normal")
    var = 4 * 5 / 12 * (10 - (24 + 6 + 6) / (9 * 8))
    z = (abs(2.5 - 10.0) - 0.5) / math.sqrt(var)
    assert mw.p_value == pytest.approx(math.erfc(z / math.sqrt(2)))
    assert mann_whitney_u([1, 1], [1, 1]).p_value == 1.0


def test_fisher_exact_hand_value() -> None:
    # [[10, 0], [6, 4]]: P(a = 10) = C(10,10) C(10,6) / C(20,16) = 210 / 4845, doubled by symmetry-free sum.
    assert fisher_exact(10, 0, 6, 4) == pytest.approx(0.0866873065)
    assert fisher_exact(3, 3, 3, 3) == pytest.approx(1.0)


# ---------------------------------------------------------------- figures and CLI


EXPECTED_FIGURES = [
    f"fig_{kind}_{scen}.{ext}"
    for kind in ("trajectories", "coverage_map", "coverage")
    for scen in ("sim1", "sim2")
    for ext in ("png", "svg")
] + ["fig_steps.png", "fig_steps.svg"]


def test_every_figure_is_produced_for_a_small_real_sweep(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    for scen, cap in (("sim1", 40), ("sim2", 25)):
        for policy in ("pvfh", "stress"):
            for seed in (1, 2):
                spec = _spec(scen, policy, seed, cap)
                run_logged(spec, logs / f"{spec.run_id}.mcap")
    out = tmp_path / "out"
    result = analyze([logs], out)
    assert len(result.dataset.runs) == 8
    for name in [*EXPECTED_FIGURES, "table.md", "table.csv", "table.json", "pairwise.md", "pairwise.json"]:
        f = out / name
        assert f.is_file() and f.stat().st_size > 0, name
    rows = json.loads((out / "table.json").read_text())
    for key in ("scenario", "policy", "runs", "successes", "success_rate", "steps_mean", "steps_std"):
        assert all(key in r for r in rows)
    assert all(r["steps_ci95"] is None or len(r["steps_ci95"]) == 2 for r in rows)
    assert {"robots_lost", "truncated_logs"} <= set(rows[0])


def test_cli_errors_exit_2_with_a_message(tmp_path: Path) -> None:
    runner = CliRunner()
    empty = tmp_path / "empty"
    empty.mkdir()
    res = runner.invoke(analyze_app, [str(empty), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "no MCAP files" in res.output and str(empty) in res.output
    junk = tmp_path / "notes.txt"
    junk.write_text("not a log")
    res = runner.invoke(analyze_app, [str(junk), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "not an MCAP file" in res.output and str(junk) in res.output
    res = runner.invoke(analyze_app, [str(tmp_path / "missing"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "no such file" in res.output


def test_cli_skips_a_corrupt_file_among_good_ones(hand_logs: Path, tmp_path: Path) -> None:
    (hand_logs / "zz-corrupt.mcap").write_bytes(b"garbage, not an mcap file")
    res = CliRunner().invoke(analyze_app, [str(hand_logs), "--out", str(tmp_path / "o"), "--no-figures"])
    assert res.exit_code == 0, res.output
    assert "skipped" in res.output and "zz-corrupt.mcap" in res.output
    assert "| sim1 | pvfh |" in res.output
    rows = json.loads((tmp_path / "o" / "table.json").read_text())
    assert sum(r["runs"] for r in rows) == 5


# ---------------------------------------------------------------- experiment plumbing


def test_shards_partition_the_job_list() -> None:
    jobs = paper_jobs(3)
    names = [j.name for j in jobs]
    assert len(set(names)) == len(names)
    assert parse_shard("2/3") == (2, 3)
    with pytest.raises(ValueError):
        parse_shard("4/3")
    parts = [shard(jobs, k, 3) for k in (1, 2, 3)]
    assert sorted(j.name for p in parts for j in p) == sorted(names)
    assert shard(jobs, 2, 3) == shard(paper_jobs(3), 2, 3)
    cells = {(j.scenario, j.policy) for j in jobs if j.part == "main"}
    assert cells == {("sec3", "stress"), ("sec3", "none")} | {
        (s, p) for s in ("sim1", "sim2") for p in ("backstep", "stress", "vfh", "pvfh")
    }


def test_a_complete_log_is_skipped_on_resume(tmp_path: Path) -> None:
    from pvfh_swarm.analysis.experiment import run_jobs

    job = Job("main", "sim1", "pvfh", 1, max_steps=15)
    lines: list[str] = []
    first = run_jobs([job], tmp_path, inproc=True, say=lines.append)
    assert (first.ran, first.skipped) == (1, 0) and log_complete(tmp_path / f"{job.name}.mcap")
    again = run_jobs([job, dataclasses.replace(job, seed=2)], tmp_path, inproc=True, say=lines.append)
    assert (again.ran, again.skipped) == (1, 1)
    assert any("skipping 1 of 2" in line for line in lines)
