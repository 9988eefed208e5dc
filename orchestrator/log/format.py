"""The run log's own records: their names, and the run record and result the recorder writes and the analyser reads.

Beside the bus traffic (one msgpack channel per key), every MCAP log holds:

- metadata record `RUN_METADATA` (`pvfh_run`), written first: the run record
  (`RunConfig`, as JSON under `config`), how it ran (`transport`), the package and
  protocol versions, the run's `digest` (`run_digest`: what the run was, its id
  left out) and, for readers that cannot rebuild the scenario, its measure and
  target ratio;
- attachment `SCENARIO_ATTACHMENT` (`scenario.toml`): the scenario text of the run record;
- metadata record `RESULT_METADATA` (`pvfh_result`), written after every message of
  the run (the chunk in progress is finished first): the run's `RunResult` as JSON
  under `result` (the same JSON the world printed).

Logs written before the run record existed (format 2: every `RunMetadata` field as
text, the result field by field as JSON) are read too: `LoggedRun.from_record`
and `result_from_record` take both. Both readers raise `LogFormatError` naming the
record and field.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import msgspec

from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.groups import Group
from pvfh_swarm.config.overrides import override_text
from pvfh_swarm.config.record import Override, RunConfig, decode_json
from pvfh_swarm.config.scenario import file_numbers, scenario_values
from pvfh_swarm.orchestrator.log.reader import LogError, LogRecord, read_log
from pvfh_swarm.protocol.messages import PROTOCOL_VERSION
from pvfh_swarm.world.result import RunResult, result_from_json, result_json

RUN_METADATA = "pvfh_run"
"""Name of the metadata record holding the run's parameters."""
RESULT_METADATA = "pvfh_result"
"""Name of the metadata record holding the run's result, written just before the log is closed."""
SCENARIO_ATTACHMENT = "scenario.toml"
"""Attachment name of the scenario text the run was started from."""
SCENARIO_MEDIA_TYPE = "application/toml"
"""Media type of `SCENARIO_ATTACHMENT`."""
DIGEST_CHARS = 32
"""Hex digits of a run's digest (`run_digest`)."""
LOG_FORMAT = "3"
"""The format of the log's own records (`format` in both): 3 holds the run record whole."""


class LogFormatError(ValueError):
    """A metadata record that is missing a field or holds one that does not parse."""


def run_digest(config: RunConfig, package_version: str, protocol_version: int = PROTOCOL_VERSION) -> str:
    """What a run was, as a hex digest: its run record and the package and protocol versions.

    The record is taken whole (`RunConfig.to_msgpack`: the scenario, the overrides, the
    policy and its config, seed, robots, cap, faults, deadline and pace) but for its run id
    and the label of where its text was read from (`source`: a path that differs from
    machine to machine). The scenario is taken as what its file says
    (`config.scenario.scenario_values`), not its text, and so are the groups' overrides its
    ``[[groups]]`` tables gave: a run of a map file that only gained a comment, a description
    or ``20`` for ``20.0`` repeats the run before. Each override is
    taken in its one written form: of a version that kept the texts as typed, a run given
    ``walk.mu_m = 2.5`` repeats one given ``walk.mu_m=2.5``. Two runs of one digest are the
    same sample; a sweep's job whose log has another digest is stale.
    """
    written = tuple(Override(o.key, o.value, t) for o, t in zip(config.overrides, config.override_texts, strict=True))
    valued, values = _file_values(config.scenario_toml)
    text = "" if valued else config.scenario_toml  # its values stand for it
    record = msgspec.structs.replace(config, run_id="", source="", overrides=written, scenario_toml=text)
    if valued and config.mix:  # the groups' overrides are the file's [groups] tables: as its values
        record = msgspec.structs.replace(record, groups=tuple(_as_values(g) for g in config.mix))
    h = hashlib.sha256(record.to_msgpack())
    h.update(b"\0" + values)
    h.update(f"\0{package_version}\0{protocol_version}".encode())
    return h.hexdigest()[:DIGEST_CHARS]


@functools.lru_cache(maxsize=16)
def _file_values(text: str) -> tuple[bool, bytes]:
    """Whether `scenario_values` reads `text`, and its values as sorted msgpack: a scenario parsed once a
    process, not once a run (a sweep logs hundreds of runs of a few texts)."""
    values = scenario_values(text)
    return values is not None, msgspec.msgpack.encode(values, order="sorted")


def _as_values(group: Group) -> Group:
    """`group` with its overrides' numbers as floats, as `scenario_values` takes the file they came from."""
    overrides = []
    for o in group.overrides:
        try:
            value = file_numbers(o.value)
        except OverflowError:
            value = o.value
        overrides.append(Override(o.key, value, override_text(o.key, value)))
    return msgspec.structs.replace(group, overrides=tuple(overrides))


@dataclass(frozen=True, slots=True)
class LoggedRun:
    """What a log says of its run (record `RUN_METADATA`).

    Attributes:
        config: The run record.
        transport: "inproc" (one process) or "zenoh" (one process per robot).
        measure: "goal" or "coverage".
        target_ratio: Coverage ratio a coverage run aims for.
        package_version: The pvfh-swarm version that ran it ("" in old logs).
        format: The log format ("2": before the run record; "3").
        protocol_version: The wire version it ran with (format 2 did not record it: 2).
    """

    config: RunConfig
    transport: str
    measure: str
    target_ratio: float
    package_version: str = ""
    format: str = LOG_FORMAT
    protocol_version: int = PROTOCOL_VERSION

    @property
    def digest(self) -> str:
        """What the run was (`run_digest`), computed from the record and the versions it ran with."""
        return run_digest(self.config, self.package_version, self.protocol_version)

    @property
    def run_id(self) -> str:
        """The run id."""
        return self.config.run_id

    @property
    def scenario(self) -> str:
        """The scenario's name."""
        return self.config.scenario

    @property
    def scenario_source(self) -> str:
        """Where the scenario's text was read from."""
        return self.config.source

    @property
    def policy(self) -> str:
        """The run's policy."""
        return self.config.policy

    @property
    def robots(self) -> int:
        """Number of robots."""
        return self.config.robots

    @property
    def seed(self) -> int:
        """The run seed."""
        return self.config.seed

    @property
    def max_steps(self) -> int:
        """The step cap."""
        return self.config.max_steps

    @property
    def overrides(self) -> tuple[str, ...]:
        """The overrides, as their texts (`RunConfig.override_texts`: one written form, however typed)."""
        return self.config.override_texts

    def to_record(self) -> dict[str, str]:
        """The MCAP metadata record."""
        return {
            "format": LOG_FORMAT,
            "config": self.config.to_json().decode(),
            "transport": self.transport,
            "measure": self.measure,
            "target_ratio": repr(self.target_ratio),
            "package_version": self.package_version,
            "protocol_version": str(self.protocol_version),
            "digest": self.digest,
        }

    @classmethod
    def from_record(cls, record: Mapping[str, str], scenario_text: bytes | None = None) -> LoggedRun:
        """Read a record of this format, or of format 2 (whose scenario text is `scenario_text`, the attachment).

        Raises:
            LogFormatError: naming a missing or malformed field.
        """
        if "config" not in record:
            return _from_format2(record, scenario_text)
        try:
            config = decode_json(record["config"])
            return cls(
                config=config,
                transport=_field(record, "transport"),
                measure=_field(record, "measure"),
                target_ratio=float(_field(record, "target_ratio")),
                package_version=record.get("package_version", ""),
                format=record.get("format", LOG_FORMAT),
                protocol_version=int(_field(record, "protocol_version")),
            )
        except (ConfigError, ValueError) as exc:
            raise LogFormatError(f"{RUN_METADATA}: {exc}") from None


def _field(record: Mapping[str, str], name: str) -> str:
    if name not in record:
        raise LogFormatError(f"{RUN_METADATA}: field {name!r} is missing")
    return record[name]


FORMAT2_FIELDS = ("run_id", "scenario", "scenario_source", "policy", "robots", "seed", "max_steps", "measure")
"""The fields every format-2 run record has."""


def _from_format2(record: Mapping[str, str], scenario_text: bytes | None) -> LoggedRun:
    """A format-2 record (every field as text) as the run record it stood for."""
    for name in (*FORMAT2_FIELDS, "target_ratio", "transport"):
        _field(record, name)
    try:
        texts = json.loads(record.get("overrides", "[]"))
        if not isinstance(texts, list) or not all(isinstance(t, str) for t in texts):
            raise ValueError("expected a JSON list of strings")
        text = (scenario_text or b"").decode("utf-8")
        config = RunConfig(
            run_id=record["run_id"],
            scenario=record["scenario"],
            source=record["scenario_source"],
            scenario_toml=text,
            overrides=tuple(Override.parse(t) for t in texts),
            policy=record["policy"],
            seed=int(record["seed"]),
            robots=int(record["robots"]),
            max_steps=int(record["max_steps"]),
        )
        return LoggedRun(
            config=config,
            transport=record["transport"],
            measure=record["measure"],
            target_ratio=float(record["target_ratio"]),
            package_version=record.get("package_version", ""),
            format="2",
            protocol_version=2,
        )
    except (ConfigError, ValueError, UnicodeDecodeError) as exc:
        raise LogFormatError(f"{RUN_METADATA}: {exc}") from None


def result_record(result: RunResult) -> dict[str, str]:
    """The result as an MCAP metadata record."""
    return {"format": LOG_FORMAT, "result": result_json(result)}


def result_from_record(record: Mapping[str, str]) -> RunResult:
    """Read a record written by `result_record`, or a format-2 one (every field as JSON).

    Raises:
        LogFormatError: a field missing or not valid JSON of its type.
    """
    try:
        if "result" in record:
            return result_from_json(record["result"])
        return _result_format2(record)
    except (ValueError, TypeError, KeyError) as exc:
        raise LogFormatError(f"{RESULT_METADATA}: {exc}") from None


def _result_format2(record: Mapping[str, str]) -> RunResult:
    return result_from_format2_json(json.dumps({k: json.loads(v) for k, v in record.items()}))


def result_from_format2_json(text: str) -> RunResult:
    """A result as format 2 wrote it in JSON (a `run_finished` event's detail, or a result record's fields).

    Raises:
        ValueError: not such a result.
    """
    d = json.loads(text)
    if not isinstance(d, dict):
        raise ValueError("expected a JSON object")
    d.pop("extra", None)  # logs written before timings existed
    lost = d.get("robots_lost", [])
    if isinstance(lost, list):  # one entry per loss then, each robot once now
        d["losses"] = len(lost)
        d["robots_lost"] = sorted(set(lost))
    d["k"], d["v"] = "result", PROTOCOL_VERSION
    return result_from_json(json.dumps(d))


@dataclass(frozen=True)
class RunLogFile:
    """One run's MCAP log, read: its run record, its result and its messages.

    Attributes:
        path: The file.
        run: What the log says of its run (`config` is the run record).
        result: The result record, or None (the run did not end, or the log was cut before it).
        messages: Every recorded message, in log-time order (raw payloads; `protocol.codec.decode`).
        truncated: The file did not end properly and was salvaged.
    """

    path: Path
    run: LoggedRun
    result: RunResult | None
    messages: list[LogRecord]
    truncated: bool

    @property
    def config(self) -> RunConfig:
        """The run record."""
        return self.run.config


def read_run_log(path: str | os.PathLike[str]) -> RunLogFile:
    """Read a run's MCAP log (this format or format 2), salvaging a truncated one.

    Raises:
        LogFormatError: not a run log, or its run record does not parse (a damaged result
            record is read as no result).
        OSError: the file cannot be read.
    """
    try:
        log = read_log(path)
    except LogError as exc:
        raise LogFormatError(str(exc)) from None
    record = log.metadata.get(RUN_METADATA)
    if record is None:
        raise LogFormatError(f"{path}: no {RUN_METADATA!r} record: not a pvfh run log")
    run = LoggedRun.from_record(record, log.attachments.get(SCENARIO_ATTACHMENT))
    result = None
    if RESULT_METADATA in log.metadata:
        with contextlib.suppress(LogFormatError):
            result = result_from_record(log.metadata[RESULT_METADATA])
    return RunLogFile(Path(path), run, result, log.messages, log.truncated)
