"""The Foxglove channels of a run: topics, JSON Schemas, log levels and the shipped layout.

What `orchestrator.view.scene` builds is published on these channels, by the
recorder into the MCAP file (`orchestrator.view.foxglove`) and by the live view and
the replay on a Foxglove WebSocket server (`orchestrator.view.live`,
`orchestrator.view.replay`); the topic table is in `orchestrator.view.scene`. Each
schema is a compact JSON Schema of exactly the fields written; Foxglove keys
on the schema name (`foxglove.SceneUpdate`, ...), so the panels render them as
the well-known types.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

MAP_TOPIC = "/foxglove/map"
ROBOTS_TOPIC = "/foxglove/robots"
SCENE_TOPIC = "/foxglove/scene"
COVERAGE_TOPIC = "/foxglove/coverage"
LOG_TOPIC = "/foxglove/log"
TICK_TOPIC = "/pvfh/tick"

JSON_ENCODING = "json"
"""Message encoding of every Foxglove channel."""
SCHEMA_ENCODING = "jsonschema"
"""Schema encoding of every Foxglove channel."""

LAYOUT_FILE = "layouts/pvfh-swarm.json"
"""The shipped Foxglove layout (package data of `pvfh_swarm.orchestrator.view`)."""

# -- JSON Schemas: compact, exactly the fields written here; Foxglove keys on the name --

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_VEC2 = {"type": "object", "properties": {"x": _NUM, "y": _NUM}}
_VEC3 = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_QUAT = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_TIME = {"type": "object", "properties": {"sec": _INT, "nsec": _INT}}
_COLOR = {"type": "object", "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM}}
_LINE = {
    "type": "object",
    "properties": {
        "type": {"type": "integer", "description": "0 line strip, 1 line loop, 2 line list"},
        "pose": _POSE,
        "thickness": _NUM,
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": _VEC3},
        "color": _COLOR,
        "colors": {"type": "array", "items": _COLOR},
        "indices": {"type": "array", "items": _INT},
    },
}
_SOLID = {
    "type": "object",
    "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR, "bottom_scale": _NUM, "top_scale": _NUM},
}
_ARROW = {
    "type": "object",
    "properties": {
        "pose": _POSE,
        "shaft_length": _NUM,
        "shaft_diameter": _NUM,
        "head_length": _NUM,
        "head_diameter": _NUM,
        "color": _COLOR,
    },
}
_ENTITY = {
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": _STR,
        "id": _STR,
        "lifetime": _TIME,
        "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array"},
        "arrows": {"type": "array", "items": _ARROW},
        "cubes": {"type": "array"},
        "spheres": {"type": "array", "items": _SOLID},
        "cylinders": {"type": "array", "items": _SOLID},
        "lines": {"type": "array", "items": _LINE},
        "triangles": {"type": "array"},
        "texts": {"type": "array"},
        "models": {"type": "array"},
    },
}


@dataclass(frozen=True, slots=True)
class ChannelSpec:
    """One Foxglove channel: its topic, schema name and JSON Schema (JSON-encoded messages)."""

    topic: str
    schema_name: str
    schema: bytes


def _schema(title: str, properties: dict[str, Any]) -> bytes:
    return json.dumps({"title": title, "type": "object", "properties": properties}).encode()


_SCENE_UPDATE = _schema(
    "foxglove.SceneUpdate", {"deletions": {"type": "array"}, "entities": {"type": "array", "items": _ENTITY}}
)

CHANNELS: tuple[ChannelSpec, ...] = (
    ChannelSpec(MAP_TOPIC, "foxglove.SceneUpdate", _SCENE_UPDATE),
    ChannelSpec(
        ROBOTS_TOPIC,
        "foxglove.PosesInFrame",
        _schema(
            "foxglove.PosesInFrame",
            {"timestamp": _TIME, "frame_id": _STR, "poses": {"type": "array", "items": _POSE}},
        ),
    ),
    ChannelSpec(SCENE_TOPIC, "foxglove.SceneUpdate", _SCENE_UPDATE),
    ChannelSpec(
        COVERAGE_TOPIC,
        "foxglove.Grid",
        _schema(
            "foxglove.Grid",
            {
                "timestamp": _TIME,
                "frame_id": _STR,
                "pose": _POSE,
                "column_count": _INT,
                "cell_size": _VEC2,
                "row_stride": _INT,
                "cell_stride": _INT,
                "fields": {
                    "type": "array",
                    "items": {"type": "object", "properties": {"name": _STR, "offset": _INT, "type": _INT}},
                },
                # Foxglove turns a JSON string into bytes only where the schema says base64.
                "data": {"type": "string", "contentEncoding": "base64"},
            },
        ),
    ),
    ChannelSpec(
        LOG_TOPIC,
        "foxglove.Log",
        _schema(
            "foxglove.Log",
            {"timestamp": _TIME, "level": _INT, "message": _STR, "name": _STR, "file": _STR, "line": _INT},
        ),
    ),
    ChannelSpec(
        TICK_TOPIC,
        "pvfh.Tick",
        _schema(
            "pvfh.Tick",
            {
                "step": _INT,
                "coverage": {"type": "number", "description": "covered free cells / free cells (the world's)"},
                "live": {"type": "array", "items": _INT},
                "centre_x": {"type": "number", "description": "swarm centre for the next step (m)"},
                "centre_y": _NUM,
            },
        ),
    ),
)
"""Every Foxglove channel, in the order they are declared."""

CHANNEL_BY_TOPIC = {c.topic: c for c in CHANNELS}

# foxglove.LogLevel values
LOG_INFO = 2
LOG_WARNING = 3
LOG_ERROR = 4
_EVENT_LEVEL = {
    "deadline_missed": LOG_WARNING,
    "message_dropped": LOG_WARNING,
    "robot_lost": LOG_WARNING,
    "robot_killed": LOG_WARNING,
    "robot_exited": LOG_WARNING,
    "world_killed": LOG_ERROR,
    "run_failed": LOG_ERROR,
}
FINAL_EVENTS = frozenset({"run_finished", "run_failed"})
"""Events after which a run sends nothing more."""


def event_level(name: str) -> int:
    """The foxglove.LogLevel an event of the run is shown at (info unless it tells of a loss or failure)."""
    return _EVENT_LEVEL.get(name, LOG_INFO)


def layout_path() -> Path:
    """Where the shipped Foxglove layout file is (import it in Foxglove: docs/FOXGLOVE.md)."""
    return Path(str(resources.files("pvfh_swarm.orchestrator.view").joinpath(LAYOUT_FILE)))
