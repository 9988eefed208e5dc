"""JSON channels with Foxglove's well-known schemas, so a log opened in Foxglove shows the swarm.

Beside the msgpack channels (the bus traffic, as it crossed), the recorder
writes two JSON channels that Foxglove's 3D panel understands by schema name:

- `/foxglove/robots`, schema `foxglove.PosesInFrame`: every live robot's pose
  after each step, frame `world`;
- `/foxglove/scene`, schema `foxglove.SceneUpdate`: the field boundary,
  obstacles and goal area (once), and the swarm centre (each step).

Poses come from the world's feedback of the step (published before its tick),
so they are the authority's positions. The schemas written to the file are
compact JSON Schemas of exactly the fields written here; the names are what
Foxglove keys on. How to open a log: `docs/FOXGLOVE.md`.
"""

from __future__ import annotations

import json
import math
from typing import Any

from pvfh_swarm.config.scenario import Circle, Scenario
from pvfh_swarm.orchestrator.recorder import ChannelSchema, McapRecorder
from pvfh_swarm.protocol.messages import Feedback, Message, Tick

ROBOTS_TOPIC = "/foxglove/robots"
SCENE_TOPIC = "/foxglove/scene"
FRAME = "world"
JSON_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"

_NUM = {"type": "number"}
_VEC3 = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_QUAT = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_COLOR = {"type": "object", "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM}}

POSES_SCHEMA = ChannelSchema(
    "foxglove.PosesInFrame",
    SCHEMA_ENCODING,
    json.dumps(
        {
            "title": "foxglove.PosesInFrame",
            "type": "object",
            "properties": {
                "timestamp": _TIME,
                "frame_id": {"type": "string"},
                "poses": {"type": "array", "items": _POSE},
            },
        }
    ).encode(),
)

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
        "indices": {"type": "array", "items": {"type": "integer"}},
    },
}
_SOLID = {
    "type": "object",
    "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR, "bottom_scale": _NUM, "top_scale": _NUM},
}
SCENE_SCHEMA = ChannelSchema(
    "foxglove.SceneUpdate",
    SCHEMA_ENCODING,
    json.dumps(
        {
            "title": "foxglove.SceneUpdate",
            "type": "object",
            "properties": {
                "deletions": {"type": "array"},
                "entities": {
                    "type": "array",
                    "items": {
                        "type": "object",
                        "properties": {
                            "timestamp": _TIME,
                            "frame_id": {"type": "string"},
                            "id": {"type": "string"},
                            "lifetime": _TIME,
                            "frame_locked": {"type": "boolean"},
                            "metadata": {"type": "array"},
                            "lines": {"type": "array", "items": _LINE},
                            "cylinders": {"type": "array", "items": _SOLID},
                            "spheres": {"type": "array", "items": _SOLID},
                            "arrows": {"type": "array"},
                            "cubes": {"type": "array"},
                            "triangles": {"type": "array"},
                            "texts": {"type": "array"},
                            "models": {"type": "array"},
                        },
                    },
                },
            },
        }
    ).encode(),
)


def _time(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pose(x: float, y: float, heading: float = 0.0, z: float = 0.0) -> dict[str, Any]:
    return {
        "position": {"x": x, "y": y, "z": z},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(heading / 2.0), "w": math.cos(heading / 2.0)},
    }


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def _entity(entity_id: str, ns: int, **shapes: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "timestamp": _time(ns),
        "frame_id": FRAME,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
    }
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        out[kind] = shapes.get(kind, [])
    return out


def _loop(points: list[tuple[float, float]], color: dict[str, float], thickness: float = 0.05) -> dict[str, Any]:
    return {
        "type": 1,
        "pose": _pose(0.0, 0.0),
        "thickness": thickness,
        "scale_invariant": False,
        "points": [{"x": x, "y": y, "z": 0.0} for x, y in points],
        "color": color,
        "colors": [],
        "indices": [],
    }


def scene_entities(scenario: Scenario, ns: int) -> list[dict[str, Any]]:
    """The static scene: field boundary, obstacles, goal area."""
    w, h = scenario.field.width_m, scenario.field.height_m
    grey, dark = _color(0.6, 0.6, 0.6), _color(0.1, 0.1, 0.1)
    out = [_entity("field", ns, lines=[_loop([(0, 0), (w, 0), (w, h), (0, h)], grey)])]
    for i, ob in enumerate(scenario.obstacles):
        if isinstance(ob, Circle):
            solid = {
                "pose": _pose(ob.x_m, ob.y_m, z=0.1),
                "size": {"x": 2 * ob.radius_m, "y": 2 * ob.radius_m, "z": 0.2},
                "color": dark,
                "bottom_scale": 1.0,
                "top_scale": 1.0,
            }
            out.append(_entity(f"obstacle{i}", ns, cylinders=[solid]))
        else:
            out.append(_entity(f"obstacle{i}", ns, lines=[_loop(list(ob.points), dark, 0.1)]))
    g = scenario.goal
    if scenario.measure == "goal":
        if g.kind == "circle":
            ring = [
                (g.x_m + g.radius_m * math.cos(a), g.y_m + g.radius_m * math.sin(a))
                for a in (2 * math.pi * k / 48 for k in range(48))
            ]
        else:
            ring = [(g.x_min_m, g.y_min_m), (g.x_max_m, g.y_min_m), (g.x_max_m, g.y_max_m), (g.x_min_m, g.y_max_m)]
        out.append(_entity("goal", ns, lines=[_loop(ring, _color(0.1, 0.7, 0.2))]))
    return out


class FoxgloveMirror:
    """Writes the Foxglove channels of a run from the run's own messages.

    Call `on_message` with every decoded message in bus order (the
    recorder's thread); it keeps the latest feedback per robot and writes the
    swarm's poses and the centre when the step's tick arrives.
    """

    def __init__(self, rec: McapRecorder, scenario: Scenario) -> None:
        self.rec = rec
        self.scenario = scenario
        self._latest: dict[int, Feedback] = {}
        self._scene_written = False
        rec.add_channel(ROBOTS_TOPIC, JSON_ENCODING, POSES_SCHEMA)
        rec.add_channel(SCENE_TOPIC, JSON_ENCODING, SCENE_SCHEMA)

    def _write(self, topic: str, obj: dict[str, Any], ns: int) -> None:
        self.rec.write(topic, json.dumps(obj, separators=(",", ":")).encode(), ns)

    def on_message(self, msg: Message, log_time_ns: int) -> None:
        """Take one message of the run."""
        if isinstance(msg, Feedback):
            self._latest[msg.robot] = msg
            return
        if not isinstance(msg, Tick):
            return
        ns = log_time_ns
        if not self._scene_written:
            self._write(SCENE_TOPIC, {"deletions": [], "entities": scene_entities(self.scenario, ns)}, ns)
            self._scene_written = True
        poses = [_pose(fb.x, fb.y, fb.heading) for r, fb in sorted(self._latest.items()) if r in msg.live]
        self._write(ROBOTS_TOPIC, {"timestamp": _time(ns), "frame_id": FRAME, "poses": poses}, ns)
        centre = {
            "pose": _pose(msg.centre_x, msg.centre_y, z=0.2),
            "size": {"x": 0.4, "y": 0.4, "z": 0.4},
            "color": _color(0.1, 0.3, 1.0),
        }
        self._write(SCENE_TOPIC, {"deletions": [], "entities": [_entity("centre", ns, spheres=[centre])]}, ns)
