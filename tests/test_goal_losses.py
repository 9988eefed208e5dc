"""A goal run's result when robots are lost: who counts, when the run is over, what its log holds.

Real in-process runs (the world and agent nodes on the in-memory bus), each fixed by
its seed. The paper counts a goal run a success when every robot got to the area; a
robot lost is not counted, so the run succeeds when every robot *not lost at the end*
got there, and a robot lost after it got there stands for no other. With `--respawn`
the replacement is one of the swarm: the run is not over without it. And the result
record a log holds follows every message before it, so a log that has the record has
the run's steps, and the analyser's own reading of a log without one (from the world's
feedback and events) agrees with the world.
"""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Chunk, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from pvfh_swarm.analysis.reading import load_dataset
from pvfh_swarm.analysis.tables import SOURCE_RECOMPUTED
from pvfh_swarm.config.faults import FaultPlan, KillPlan
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.log.format import RESULT_METADATA
from pvfh_swarm.orchestrator.runner import InProc, run
from pvfh_swarm.protocol.messages import RunResult

U_TRAP_CAP = 100  # sec3's own step cap


def _run(folder: Path, scenario: str, kills: tuple[tuple[int, int], ...], respawn: bool = False,
         **change: object) -> tuple[RunResult, Path]:  # fmt: skip
    faults = FaultPlan(kills=tuple(KillPlan(r, s) for r, s in kills), respawn=respawn)
    config = RunConfig.from_scenario(scenario, run_id="g", policy="stress", seed=1, faults=faults, **change)
    done = run(config, InProc(), folder)
    assert done.log is not None
    return done, Path(done.log)


def without_result(log: Path, out: Path) -> Path:
    """A copy of `log` without its result record and the world's result message: what the analyser recomputes."""
    with log.open("rb") as f, out.open("wb") as g:
        reader = make_reader(f)
        writer = Writer(g)
        writer.start()
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages():
            if channel.topic.endswith("/world/result"):
                continue
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                sid = schemas[schema.id] if schema is not None else 0
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding, sid,
                                                               dict(channel.metadata))  # fmt: skip
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time)
        for record in reader.iter_metadata():
            if record.name != RESULT_METADATA:
                writer.add_metadata(record.name, dict(record.metadata))
        for attachment in reader.iter_attachments():
            writer.add_attachment(attachment.create_time, attachment.log_time, attachment.name,
                                  attachment.media_type, attachment.data)  # fmt: skip
        writer.finish()
    return out


def test_a_robot_lost_after_it_reached_the_area_stands_for_no_robot_that_did_not(tmp_path: Path) -> None:
    """sec3 with 2 robots: robot 0 gets there at step 38 and is killed then; robot 1 never gets there."""
    result, log = _run(tmp_path, "sec3", ((0, 38),), robots=2)
    assert (result.robot_steps, result.robots_lost) == ({0: 38}, (0,))  # the case is the one meant
    assert (result.success, result.steps, result.steps_run, result.failed) == (False, None, U_TRAP_CAP, None)
    (row,) = load_dataset([without_result(log, tmp_path / "bare.mcap")]).runs
    assert row.result_source == SOURCE_RECOMPUTED
    assert (row.steps, dict(row.robot_steps)) == (None, {0: 38})  # its goal_reached: no feedback at its kill step


def test_a_replacement_awaited_is_waited_for_before_the_run_is_over(tmp_path: Path) -> None:
    """Robot 1 is killed (and replaced) at the step robot 0 gets there: the run goes on, it does not end
    there as if the swarm were robot 0; one robot killed with --respawn is not every robot lost."""
    result, _ = _run(tmp_path / "a", "sec3", ((1, 38),), respawn=True, robots=2)
    assert result.robot_steps.get(0) == 38 and result.robots_lost == (1,)
    assert result.steps_run > 38 and result.failed is None
    alone, _ = _run(tmp_path / "b", "sim1", ((0, 10),), respawn=True)
    assert alone.failed is None and alone.steps_run > 10 and alone.losses == 1


def test_the_result_record_follows_every_message_so_a_log_cut_after_it_has_every_step(tmp_path: Path) -> None:
    result, log = _run(tmp_path, "sim1", ())
    assert result.success and result.steps is not None
    with log.open("rb") as f:
        records = list(StreamReader(f, skip_magic=False).records)
    where = next(i for i, r in enumerate(records) if isinstance(r, Metadata) and r.name == RESULT_METADATA)
    assert not [r for r in records[where:] if isinstance(r, Chunk)]
    data = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: _end_of_result_record(data)])
    assert cut.stat().st_size < len(data)
    (row,) = load_dataset([cut]).runs
    assert row.truncated and row.success and row.steps == result.steps
    table = load_dataset([cut]).steps
    assert int(table.step.max()) == result.steps_run


def _end_of_result_record(data: bytes) -> int:
    """The byte just past the result's Metadata record (opcode, 8-byte length, then its name first)."""
    name = RESULT_METADATA.encode()
    start = data.index(len(name).to_bytes(4, "little") + name) - 9  # the first: the data section's, not the index's
    assert data[start] == 0x0C  # MCAP's Metadata opcode
    return start + 9 + int.from_bytes(data[start + 1 : start + 9], "little")


def test_a_log_without_its_result_says_the_world_said_it_finished(tmp_path: Path) -> None:
    _, log = _run(tmp_path, "sim1", (), max_steps=20)
    (row,) = load_dataset([without_result(log, tmp_path / "bare.mcap")]).runs
    assert row.failed and "no result, though the world published run_finished at step 20" in str(row.failure)


def test_a_robot_that_starts_in_the_area_is_there_at_step_0_for_the_world_and_the_analyser(tmp_path: Path) -> None:
    result, log = _run(tmp_path, "sim1", (), overrides=("goal.y_m=3.0",), max_steps=20)
    assert (result.success, result.steps, result.robot_steps) == (True, 0, {0: 0})
    (row,) = load_dataset([without_result(log, tmp_path / "bare.mcap")]).runs
    assert (row.steps, dict(row.robot_steps)) == (0, {0: 0})
