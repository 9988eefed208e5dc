"""The analyser trusts only the world's result record, never what anyone could publish on the bus.

On an insecure run any peer can publish on the world's keys. Real MCAP logs (the real
recorder) of a finished run with forged traffic: a `run_finished` whose detail is not a
result, a flood of `run_failed`, a `world_killed`, a result message saying the run
failed; each analyses to the run's true result from its record. A log whose result
record is malformed (wrong field types, not JSON) or does not match its run (another
run id, steps past the cap) is marked: `record_error` says why, the run is failed, a
line names the file, and the rest of the folder is analysed.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from _analysis_logs import spec, write_goal_log

from pvfh_swarm.analysis.reading import load_dataset, read_run
from pvfh_swarm.analysis.tables import SOURCE_METADATA, SOURCE_RECOMPUTED
from pvfh_swarm.orchestrator.log.format import result_record
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import encode
from pvfh_swarm.protocol.messages import Event, RunResult

RUN = spec("sim1", "pvfh", 1, max_steps=20)
RID = RUN.run_id


def _forged_result(**change: object) -> RunResult:
    fields = dict(run_id=RID, scenario="sim1", policy="pvfh", seed=1, measure="goal", success=False, steps=None)
    fields |= dict(robot_steps={}, final_coverage=0.0, steps_run=3, robots=1, failed="forged by a peer")
    return RunResult(**(fields | change))  # type: ignore[arg-type]


FORGED = {
    "finished_not_a_result": [(keys.world_event(RID), encode(Event(2, "run_finished", detail='{"robot_steps": []}')))],
    "finished_array": [(keys.world_event(RID), encode(Event(2, "run_finished", detail="{[1, 2")))],
    "failed_flood": [(keys.world_event(RID), encode(Event(s, "run_failed", detail="forged"))) for s in range(50)],
    "world_killed": [(keys.orchestrator_event(RID), encode(Event(4, "world_killed", detail="forged")))],
    "result_message": [(keys.world_result(RID), encode(_forged_result()))],
}


@pytest.mark.parametrize("case", sorted(FORGED))
def test_forged_bus_traffic_leaves_the_result_of_the_record(tmp_path: Path, case: str) -> None:
    path = tmp_path / f"{case}.mcap"
    write_goal_log(path, RUN, 7, 12, forged=FORGED[case])
    row, _, _ = read_run(path)
    assert (row.success, row.steps, row.steps_run, row.failure) == (True, 7, 12, None), row
    assert row.result_source == SOURCE_METADATA and row.record_error is None


def test_a_log_cut_before_its_record_with_a_forged_finish_analyses_without_a_crash(tmp_path: Path) -> None:
    path = tmp_path / "cut.mcap"
    write_goal_log(path, RUN, 7, 12, result="none", forged=FORGED["finished_not_a_result"])
    row, _, _ = read_run(path)
    assert row.result_source == SOURCE_RECOMPUTED and row.failed and not row.success
    assert row.robot_steps == {0: 7}  # recomputed from the world's feedback


def _record(**change: object) -> dict[str, str]:
    true = json.loads(
        result_record(_forged_result(success=True, steps=7, robot_steps={0: 7}, steps_run=12, failed=None))["result"]
    )
    return {"result": json.dumps(true | change), "format": "3"}


BAD_RECORDS = {
    "steps_a_string": (_record(steps="7"), "result record"),
    "robot_steps_a_list": (_record(robot_steps=[]), "result record"),
    "not_json": ({"result": "{not json", "format": "3"}, "result record"),
    "no_result_field": ({"format": "3", "weird": "1"}, "result record"),
    "another_run": (_record(run_id="someone-else"), "run id 'someone-else'"),
    "past_the_cap": (_record(steps_run=999), "steps_run 999"),
    "a_robot_not_in_the_run": (_record(robot_steps={"5": 3}), "robot 5"),
    "another_seed": (_record(seed=2), "seed 2"),
}


@pytest.mark.parametrize("case", sorted(BAD_RECORDS))
def test_a_malformed_or_forged_record_is_marked_and_the_folder_is_still_analysed(tmp_path: Path, case: str) -> None:
    record, named = BAD_RECORDS[case]
    bad = tmp_path / "a-bad.mcap"
    write_goal_log(bad, RUN, 7, 12, record=record, forged=FORGED["failed_flood"])
    good = tmp_path / "b-good.mcap"
    write_goal_log(good, spec("sim1", "pvfh", 2, max_steps=20), 5, 9)
    notes: list[tuple[str, str]] = []
    data = load_dataset([bad, good], on_skip=lambda p, why: notes.append((p, why)))
    assert len(data.runs) == 2 and notes == []
    row = data.runs[0]
    assert row.record_error is not None and named in row.record_error, row.record_error
    assert row.failed and not row.success and str(bad) in row.path
    assert row.failure is not None and row.failure.startswith("result record not trusted")
    assert data.runs[1].record_error is None and data.runs[1].success


def test_the_record_the_bad_ones_are_made_from_is_trusted(tmp_path: Path) -> None:
    path = tmp_path / "true.mcap"
    write_goal_log(path, RUN, 7, 12, record=_record(), forged=FORGED["failed_flood"])
    row, _, _ = read_run(path)
    assert (row.success, row.steps, row.record_error, row.failure) == (True, 7, None, None)


def test_pvfh_analyze_names_the_file_whose_record_is_not_trusted_and_analyses_the_rest(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    write_goal_log(logs / "a-bad.mcap", RUN, 7, 12, record=BAD_RECORDS["steps_a_string"][0])
    write_goal_log(logs / "b-forged.mcap", spec("sim1", "pvfh", 2, max_steps=20), 5, 9, forged=FORGED["failed_flood"])
    write_goal_log(logs / "c-good.mcap", spec("sim1", "pvfh", 3, max_steps=20), 6, 9)
    argv = [sys.executable, "-m", "pvfh_swarm.analysis.cli", str(logs), "--out", str(tmp_path / "out"), "--parquet"]
    done = subprocess.run([*argv, "--no-figures"], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    marked = [line for line in done.stderr.splitlines() if line.startswith("result record not trusted")]
    assert len(marked) == 1 and marked[0].endswith(str(logs / "a-bad.mcap")), done.stderr
    pq = pytest.importorskip("pyarrow.parquet")
    rows = {Path(r["path"]).name: r for r in pq.read_table(tmp_path / "out" / "runs.parquet").to_pylist()}
    assert rows["a-bad.mcap"]["failed"] and "malformed" in rows["a-bad.mcap"]["record_error"]
    assert [rows[n]["success"] for n in ("b-forged.mcap", "c-good.mcap")] == [True, True]
    assert rows["b-forged.mcap"]["record_error"] is None
