"""The run log's own records: their names, and the typed run metadata the recorder writes and the analyser reads.

Beside the bus traffic (one msgpack channel per key), every MCAP log holds:

- metadata record `RUN_METADATA` (`pvfh_run`): the run's parameters, a `RunMetadata`, written first;
- attachment `SCENARIO_ATTACHMENT` (`scenario.toml`): the scenario file the run was started from;
- metadata record `RESULT_METADATA` (`pvfh_result`): the run's `RunResult`, written last.

MCAP metadata maps str to str. `RunMetadata.to_record` writes every field as text
by its type (ints and floats in Python's repr, tuples as JSON lists) and
`RunMetadata.from_record` reads it back by the same types, so the two sides
cannot drift; a result record holds every `RunResult` field as JSON. Both
readers raise `LogFormatError` naming the record and field.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Self

from pvfh_swarm.world.result import RunResult, result_from_json

RUN_METADATA = "pvfh_run"
"""Name of the metadata record holding the run's parameters."""
RESULT_METADATA = "pvfh_result"
"""Name of the metadata record holding the run's result, written just before the log is closed."""
SCENARIO_ATTACHMENT = "scenario.toml"
"""Attachment name of the scenario file the run was started from."""
SCENARIO_MEDIA_TYPE = "application/toml"
"""Media type of `SCENARIO_ATTACHMENT`."""


class LogFormatError(ValueError):
    """A metadata record that is missing a field or holds one that does not parse."""


@dataclass(frozen=True, slots=True)
class RunMetadata:
    """A run's parameters, as logged (record `RUN_METADATA`).

    Attributes:
        run_id: The run id (part of every key).
        scenario: The scenario's name.
        scenario_source: Where its file was read from.
        policy: The run's policy.
        robots: Number of robots.
        seed: Run seed.
        max_steps: Step cap.
        measure: "goal" or "coverage".
        target_ratio: Coverage ratio a coverage run aims for.
        transport: "inproc" (one process) or "zenoh" (one process per robot).
        overrides: The "section.key=value" overrides applied to the file.
        package_version: The pvfh-swarm version that ran it.
    """

    run_id: str
    scenario: str
    scenario_source: str
    policy: str
    robots: int
    seed: int
    max_steps: int
    measure: str
    target_ratio: float
    transport: str
    overrides: tuple[str, ...] = ()
    package_version: str = ""

    def to_record(self) -> dict[str, str]:
        """The MCAP metadata record: every field as text."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            out[f.name] = json.dumps(list(value)) if isinstance(value, tuple) else str(value)
        return out

    @classmethod
    def from_record(cls, record: Mapping[str, str]) -> Self:
        """Read a record written by `to_record` (older logs without `package_version` or `overrides` too).

        Raises:
            LogFormatError: naming a missing or malformed field.
        """
        hints = typing.get_type_hints(cls)
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name not in record:
                if f.default is not dataclasses.MISSING:
                    continue
                raise LogFormatError(f"{RUN_METADATA}: field {f.name!r} is missing")
            text = record[f.name]
            try:
                kwargs[f.name] = _parse(text, hints[f.name])
            except (ValueError, TypeError) as exc:
                raise LogFormatError(f"{RUN_METADATA}: field {f.name!r}: cannot read {text!r}: {exc}") from None
        return cls(**kwargs)


def _parse(text: str, tp: Any) -> Any:
    if tp is str:
        return text
    if tp is int:
        return int(text)
    if tp is float:
        return float(text)
    if tp == tuple[str, ...]:
        items = json.loads(text)
        if not isinstance(items, list) or not all(isinstance(i, str) for i in items):
            raise ValueError("expected a JSON list of strings")
        return tuple(items)
    raise TypeError(f"no reader for {tp!r}")


def result_record(result: RunResult) -> dict[str, str]:
    """The result as an MCAP metadata record: every field as JSON."""
    return {k: json.dumps(v) for k, v in result.as_dict().items()}


def result_from_record(record: Mapping[str, str]) -> RunResult:
    """Read a record written by `result_record`.

    Raises:
        LogFormatError: a field missing or not valid JSON of its type.
    """
    try:
        return result_from_json(json.dumps({k: json.loads(v) for k, v in record.items()}))
    except (ValueError, TypeError, KeyError) as exc:
        raise LogFormatError(f"{RESULT_METADATA}: {exc!r}") from None
