"""The log's own records: the run record and the result read back exactly as written, old logs too."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import msgspec
import numpy as np
import pytest

from pvfh_swarm.analysis.reading import read_run
from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.orchestrator.inproc import run_inproc
from pvfh_swarm.orchestrator.log.format import (
    RUN_METADATA,
    LogFormatError,
    LoggedRun,
    read_run_log,
    result_from_record,
    result_record,
)
from pvfh_swarm.orchestrator.log.reader import read_log
from pvfh_swarm.orchestrator.runner import InProc, run
from pvfh_swarm.protocol.messages import PROTOCOL_VERSION

DATA = Path(__file__).parent / "data"
"""Logs committed as earlier versions wrote them, to be read for good: format 2 (before the run record) and
protocol 3 (`old-protocol-v3.mcap`: a robot's pose and its command as two messages on two keys)."""


def _config() -> RunConfig:
    return RunConfig.from_scenario("sim1", run_id="r1", seed=7, max_steps=20, overrides=["pvfh.scope=on_contact"])


def _logged() -> LoggedRun:
    return LoggedRun(_config(), "inproc", "goal", 0.8, "1.2.3")


def test_the_run_record_round_trips_through_its_text_record() -> None:
    record = _logged().to_record()
    assert all(isinstance(v, str) for v in record.values())
    assert record["format"] == "3" and record["protocol_version"] == str(PROTOCOL_VERSION)
    back = LoggedRun.from_record(record)
    assert back == _logged() and back.config == _config()
    assert back.overrides == ("pvfh.scope=on_contact",) and back.robots == 1 and back.seed == 7


@pytest.mark.parametrize(("field", "value"), [("config", '{"run_id": 3}'), ("target_ratio", "x")])
def test_a_malformed_field_is_named(field: str, value: str) -> None:
    record = _logged().to_record()
    record[field] = value
    with pytest.raises(LogFormatError, match=RUN_METADATA):
        LoggedRun.from_record(record)
    record = _logged().to_record()
    del record["transport"]
    with pytest.raises(LogFormatError, match="field 'transport' is missing"):
        LoggedRun.from_record(record)


def test_the_result_record_round_trips() -> None:
    result = run_inproc(_config())
    assert result_from_record(result_record(result)) == result
    with pytest.raises(LogFormatError):
        result_from_record({"success": "true"})
    with pytest.raises(LogFormatError):
        result_from_record({"result": '{"k": "result", "v": 3, "run_id": "bad id"}'})


def test_a_result_of_600_robots_reaching_the_goal_fits() -> None:
    """No field of a result has a limit a legal run can reach (one entry per robot at most)."""
    result = run_inproc(_config())
    big = msgspec.structs.replace(result, robots=4096, robot_steps={r: 2**31 - 1 for r in range(4096)})
    assert result_from_record(result_record(big)) == big


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("old-format-v2.mcap", {"steps_run": 12, "final_coverage": 0.08863941018766756, "failure": None}),
        (
            "old-format-v2-killed.mcap",
            {"steps_run": 9, "final_coverage": 0.023337595907928388, "failure": "the world was killed at step 9"},
        ),
    ],
)
def test_a_log_of_the_previous_format_reads(name: str, expected: dict[str, object]) -> None:
    """Logs written before the run record (committed as written) read into the same rows as then."""
    log = read_run_log(DATA / name)
    assert log.run.format == "2" and log.run.protocol_version == 2 and not log.truncated and log.result is not None
    assert log.config.scenario_toml == read_log(DATA / name).attachments["scenario.toml"].decode()
    scenario_of(log.config)  # the run record it stood for rebuilds its scenario
    row = read_run(DATA / name)[0]
    assert row.steps_run == expected["steps_run"] and row.final_coverage == expected["final_coverage"]
    failure = expected["failure"]
    assert row.failure == failure if failure is None else str(row.failure).startswith(str(failure))
    if name == "old-format-v2.mcap":
        assert row.variant == "pvfh.spread_deg=30,robots=3,max_steps=12" and row.seed == 4
        assert json.loads(json.dumps(row.overrides)) == ["pvfh.spread_deg=30"]


def test_a_log_of_protocol_3_reads_as_then_and_as_the_same_run_logged_now(tmp_path: Path) -> None:
    """A log of protocol 3 (a robot's pose on `pose`, its command on `cmd`; committed as written) reads into
    the row the analyser of protocol 3 gave (but its digest: the one it recorded hashed the scenario's text,
    today's its values), and into the rows and long table of the same run logged now, when one answer a
    robot and step carries both (protocol 4)."""
    old = DATA / "old-protocol-v3.mcap"
    log = read_run_log(old)
    assert log.run.format == "3" and log.run.protocol_version == 3 and log.result is not None
    assert read_log(old).metadata[RUN_METADATA]["digest"] == "54e575c316c8e4dffa827a54d8420561"
    assert log.run.digest == "4b27ee11c0de124e63a5558e0ec4879f"  # what the run was, as run_digest says it now
    leaves = {m.topic.rsplit("/", 1)[1] for m in read_log(old).messages}
    assert {"pose", "cmd"} <= leaves  # the old wire, as it was
    row, table, _ = read_run(old)
    assert (row.steps_run, row.final_coverage, row.robots_lost, row.failure) == (12, 0.05596514745308311, 1, None)
    now = tmp_path / "now.mcap"
    run(log.config.replace(run_id="now"), InProc(), now)
    assert "cmd" not in {m.topic.rsplit("/", 1)[1] for m in read_log(now).messages}
    new_row, new_table, _ = read_run(now)
    assert read_run_log(now).run.protocol_version == PROTOCOL_VERSION and new_row.digest != row.digest
    same = {"run_id": "now", "path": str(now), "digest": new_row.digest, "protocol_version": PROTOCOL_VERSION}
    assert dataclasses.replace(row, **same) == new_row  # type: ignore[arg-type]
    for name, column in table.columns().items():
        np.testing.assert_array_equal(column, new_table.columns()[name], err_msg=name)
