"""The log's own records: the run metadata and the result read back exactly as written."""

from __future__ import annotations

import pytest

from pvfh_swarm.config.run import load_run_scenario
from pvfh_swarm.orchestrator.inproc import run_inproc
from pvfh_swarm.orchestrator.logformat import LogFormatError, RunMetadata, result_from_record, result_record
from pvfh_swarm.orchestrator.runspec import RunSpec


def _spec() -> RunSpec:
    scen = load_run_scenario("sim1", ["pvfh.scope=on_contact"], max_steps=20)
    return RunSpec("r1", scen, "pvfh", 7, 20, "inproc", ("pvfh.scope=on_contact",))


def test_run_metadata_round_trips_through_its_text_record() -> None:
    meta = _spec().metadata()
    record = meta.to_record()
    assert all(isinstance(v, str) for v in record.values())
    assert record["robots"] == "1" and record["overrides"] == '["pvfh.scope=on_contact"]'
    assert RunMetadata.from_record(record) == meta


def test_a_record_from_an_older_log_without_optional_fields_still_reads() -> None:
    record = _spec().metadata().to_record()
    del record["package_version"], record["overrides"]
    meta = RunMetadata.from_record(record)
    assert meta.overrides == () and meta.package_version == ""


@pytest.mark.parametrize(("field", "value"), [("seed", "seven"), ("overrides", "[1]"), ("target_ratio", "x")])
def test_a_malformed_field_is_named(field: str, value: str) -> None:
    record = _spec().metadata().to_record()
    record[field] = value
    with pytest.raises(LogFormatError, match=f"field {field!r}"):
        RunMetadata.from_record(record)
    del record[field]
    if field != "overrides":
        with pytest.raises(LogFormatError, match=f"field {field!r} is missing"):
            RunMetadata.from_record(record)


def test_the_result_record_round_trips() -> None:
    result = run_inproc(_spec())
    assert result_from_record(result_record(result)) == result
    with pytest.raises(LogFormatError):
        result_from_record({"success": "true"})
