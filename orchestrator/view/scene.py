"""What Foxglove shows of a run: typed Foxglove messages built from the run's own messages.

One builder for every view of a run: the recorder writes its output into the
MCAP file (`orchestrator.view.foxglove`), the live view (`orchestrator.view.live`) and
the replay (`orchestrator.view.replay`) log it on a Foxglove WebSocket server. Each
output is a `Frame`: a topic, a log time and a plain dict in the JSON form of a
Foxglove well-known schema, serialised by `Frame.payload` to the same bytes for
the file and the server. Why JSON and not the SDK's protobuf-typed channels:
the file side must work without foxglove-sdk (it is an extra), and one
encoding means one code path and byte-identical messages live and on disk.

Topics (frame `world`, 1 unit = 1 m, the field in the z = 0 plane):

| topic | schema | when |
| --- | --- | --- |
| `/foxglove/map` | `foxglove.SceneUpdate` | once: field boundary, obstacles, goal area |
| `/foxglove/robots` | `foxglove.PosesInFrame` | each step: every live robot's pose and heading |
| `/foxglove/scene` | `foxglove.SceneUpdate` | each step: swarm centre, the step's contacts |
| `/foxglove/coverage` | `foxglove.Grid` | each step (every `coverage_every`-th): covered cells |
| `/foxglove/log` | `foxglove.Log` | each event (joins, losses, deadline misses, ...) |
| `/pvfh/tick` | `pvfh.Tick` | each step: step, coverage ratio, live robots, centre |

Every frame of a step is stamped with the step time: the log time of the
step's tick (when the recorder, or the viewer, received it).

Coverage: the bus carries only the ratio (in the tick), so the grid is rebuilt
here from the world's feedback, with the world's own `CoverageGrid`: a robot's
consecutive positions are the segments it travelled, its first position a
point. Fed every message of a run, the rebuilt ratio equals the world's. The
grid shown has at most `MAX_GRID_SIDE` cells a side; a finer coverage grid is
shown pooled (each shown cell: the covered fraction of the cells it holds).
The channels themselves (topics, schemas, log levels, the layout) are in
`orchestrator.view.channels`.

Pure: numpy and the standard library, nothing of foxglove-sdk, zenoh or mcap.
"""

from __future__ import annotations

import base64
import math
from typing import Any

import msgspec
import numpy as np

from pvfh_swarm.config.scenario import Circle, Scenario
from pvfh_swarm.orchestrator.view.channels import (
    COVERAGE_TOPIC,
    FINAL_EVENTS,
    LOG_TOPIC,
    MAP_TOPIC,
    ROBOTS_TOPIC,
    SCENE_TOPIC,
    TICK_TOPIC,
    event_level,
)
from pvfh_swarm.protocol.messages import NO_ROBOT, Event, Feedback, Message, Tick
from pvfh_swarm.world.coverage import CoverageGrid

FRAME_ID = "world"
"""The one coordinate frame: the world frame of docs/PROTOCOL.md."""

MAX_GRID_SIDE = 256
"""Most cells a side of the coverage grid shown (a finer grid is pooled)."""
COVERED = 255
"""Value of a fully covered cell in the grid's `covered` field (0: not covered)."""

_JSON = msgspec.json.Encoder().encode


class Frame(msgspec.Struct, frozen=True):
    """One Foxglove message to log: topic, log time (ns since the epoch) and the message.

    A msgspec Struct, not a dataclass: a run makes three or four a step, and a frozen
    dataclass takes six times as long to make.
    """

    topic: str
    log_time_ns: int
    message: dict[str, Any]

    def payload(self) -> bytes:
        """The message as compact JSON bytes (what the file and the server carry; msgspec: 7x json's speed)."""
        return _JSON(self.message)


# -- message pieces ---------------------------------------------------------------


def _time(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


POSITION_DIGITS = 4
"""Decimals kept of a position shown (0.1 mm): the bus messages in the log keep every digit."""
ORIENTATION_DIGITS = 6
"""Decimals kept of a quaternion component shown."""


_POSITION = (10.0**POSITION_DIGITS, f".{POSITION_DIGITS}f")
_ORIENTATION = (10.0**ORIENTATION_DIGITS, f".{ORIENTATION_DIGITS}f")
_EXACT = 2.0**51
"""Below this, a scaled value's nearest integer k and k +- 0.5 are doubles exactly (`_rounded`)."""


def _rounded(value: float, scale: float, fmt: str) -> float:
    """`value` to `fmt`'s decimals: `float(format(value, fmt))` (`round(value, digits)`) to the bit.

    That formatting is correctly rounded: k / 10**digits for k the integer nearest to the exact
    product value * `scale` (`scale` = 10**digits), parsed back. The product as computed, t, is
    that real rounded to a double, and rounding is monotonic: while |t| < 2**51, so that
    k +- 0.5 are doubles, t lies between them too, so `round(t)` is k unless t is exactly on one
    of them; and k / `scale`, one correctly rounded division of two exact doubles, is the double
    nearest to that decimal. At a third of the formatting's cost. A t on a tie, a large value,
    NaN or an infinity is formatted; a zero keeps its sign, as the formatting keeps it. For a
    Python float (what the decoded messages hold): numpy's float32 would multiply in float32.
    """
    t = value * scale
    if -_EXACT < t < _EXACT:
        k = round(t)
        if -0.5 < t - k < 0.5:  # exact: t and k are within 0.5 of each other, below 2**51
            return k / scale if k else math.copysign(0.0, value)
    return float(format(value, fmt))


def _pose(x: float, y: float, heading: float = 0.0, z: float = 0.0) -> dict[str, Any]:
    # Rounded: 17-digit floats would make up half of every frame, for nothing Foxglove can show;
    # a robot's pose is most of a log's Foxglove frames.
    (p, pf), (q, qf), half = _POSITION, _ORIENTATION, heading / 2.0
    return {
        "position": {"x": _rounded(x, p, pf), "y": _rounded(y, p, pf), "z": _rounded(z, p, pf) if z else z},
        "orientation": {"x": 0.0, "y": 0.0, "z": _rounded(math.sin(half), q, qf), "w": _rounded(math.cos(half), q, qf)},
    }


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


GREY = _color(0.6, 0.6, 0.6)
DARK = _color(0.1, 0.1, 0.1)
GOAL_GREEN = _color(0.1, 0.7, 0.2)
CENTRE_BLUE = _color(0.1, 0.3, 1.0)
CONTACT_RED = _color(0.9, 0.1, 0.1)
# The constant parts of the shapes sent every step, shared like the colours (a frame's dicts are only encoded).
_CENTRE_SIZE = {"x": 0.4, "y": 0.4, "z": 0.4}
_DOT_SIZE = {"x": 0.15, "y": 0.15, "z": 0.15}
_ARROW = {"shaft_length": 0.3, "shaft_diameter": 0.03, "head_length": 0.1, "head_diameter": 0.08, "color": CONTACT_RED}
"""A contact's arrow but its pose."""


_ENTITY: dict[str, Any] = {
    "timestamp": None,
    "frame_id": FRAME_ID,
    "id": "",
    "lifetime": {"sec": 0, "nsec": 0},
    "frame_locked": False,
    "metadata": (),
    "arrows": (),
    "cubes": (),
    "spheres": (),
    "cylinders": (),
    "lines": (),
    "triangles": (),
    "texts": (),
    "models": (),
}
"""A SceneEntity's fields in their order, with no shapes (tuples: shared by every entity, never changed)."""


def _entity(entity_id: str, stamp: dict[str, int], **shapes: list[dict[str, Any]]) -> dict[str, Any]:
    # Each key of `shapes` replaces the template's in place: the same keys in the same order.
    return {**_ENTITY, "timestamp": stamp, "id": entity_id, **shapes}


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


def map_entities(scenario: Scenario, ns: int) -> list[dict[str, Any]]:
    """The static scene: field boundary (`field`), obstacles (`obstacle<i>`), goal area (`goal`)."""
    w, h = scenario.field.width_m, scenario.field.height_m
    stamp = _time(ns)
    out = [_entity("field", stamp, lines=[_loop([(0, 0), (w, 0), (w, h), (0, h)], GREY)])]
    for i, ob in enumerate(scenario.obstacles):
        if isinstance(ob, Circle):
            solid = {
                "pose": _pose(ob.x_m, ob.y_m, z=0.1),
                "size": {"x": 2 * ob.radius_m, "y": 2 * ob.radius_m, "z": 0.2},
                "color": DARK,
                "bottom_scale": 1.0,
                "top_scale": 1.0,
            }
            out.append(_entity(f"obstacle{i}", stamp, cylinders=[solid]))
        else:
            out.append(_entity(f"obstacle{i}", stamp, lines=[_loop(list(ob.points), DARK, 0.1)]))
    g = scenario.goal
    if scenario.measure == "goal":
        if g.kind == "circle":
            ring = [
                (g.x_m + g.radius_m * math.cos(a), g.y_m + g.radius_m * math.sin(a))
                for a in (2 * math.pi * k / 48 for k in range(48))
            ]
        else:
            ring = [(g.x_min_m, g.y_min_m), (g.x_max_m, g.y_min_m), (g.x_max_m, g.y_max_m), (g.x_min_m, g.y_max_m)]
        out.append(_entity("goal", stamp, lines=[_loop(ring, GOAL_GREEN)]))
    return out


def _contact_shapes(contacts: list[Feedback]) -> dict[str, list[dict[str, Any]]]:
    """A red dot at each hit point and an arrow along the surface normal."""
    dots: list[dict[str, Any]] = []
    arrows: list[dict[str, Any]] = []
    for fb in contacts:
        c = fb.contact
        assert c is not None
        dots.append({"pose": _pose(c.x, c.y, z=0.05), "size": _DOT_SIZE, "color": CONTACT_RED})
        arrows.append({"pose": _pose(c.x, c.y, heading=math.atan2(c.ny, c.nx), z=0.05), **_ARROW})
    return {"spheres": dots, "arrows": arrows}


def grid_cells(covered: np.ndarray, max_side: int = MAX_GRID_SIDE) -> tuple[np.ndarray, int]:
    """The coverage grid as shown: uint8 cells (rows = y) and the pooling factor.

    Args:
        covered: (ny, nx) bool, True where a free cell is covered.
        max_side: Most cells a side of the result.

    Returns:
        (cells, factor): cells (ceil(ny / factor), ceil(nx / factor)) uint8,
        `COVERED` times the covered fraction of the factor x factor cells each
        holds (cells past the field's edge count as not covered).
    """
    ny, nx = covered.shape
    factor = max(1, math.ceil(max(ny, nx) / max_side))
    if factor == 1:
        return covered.astype(np.uint8) * np.uint8(COVERED), 1
    rows, cols = math.ceil(ny / factor), math.ceil(nx / factor)
    padded = np.zeros((rows * factor, cols * factor), dtype=np.float64)
    padded[:ny, :nx] = covered
    fraction = padded.reshape(rows, factor, cols, factor).mean(axis=(1, 3))
    return np.rint(fraction * COVERED).astype(np.uint8), factor


class SceneBuilder:
    """Turns a run's messages, in bus order, into Foxglove frames.

    Call `on_message` with every decoded message of the run (the order the
    recorder sees them: a step's feedbacks, then its tick). It keeps the
    latest feedback per robot and the coverage grid, and returns the frames
    to log: a Log frame for each event; the step's frames when its tick
    arrives (and `render` is true).

    Args:
        scenario: The run's scenario (field, obstacles, goal, coverage grid).
        coverage_every: Send the coverage grid at every step that is a
            multiple of this, after the run's final event, and in
            `final_frames`; 1: every step.
        max_grid_side: Most cells a side of the grid shown.
    """

    def __init__(self, scenario: Scenario, *, coverage_every: int = 1, max_grid_side: int = MAX_GRID_SIDE) -> None:
        if coverage_every < 1:
            raise ValueError(f"coverage_every must be >= 1, got {coverage_every}")
        self.scenario = scenario
        self.coverage_every = coverage_every
        self.max_grid_side = max_grid_side
        self.grid = CoverageGrid(scenario.field, scenario.coverage, scenario.obstacles)
        self.latest: dict[int, Feedback] = {}
        """The latest feedback of each robot seen."""
        self.tick: Tick | None = None
        """The latest tick seen."""
        self.tick_time_ns = 0
        """Its log time: the step time."""
        self.map_sent = False
        self._contacts: list[Feedback] = []
        self._step_contacts: list[Feedback] = []
        self._segments: list[tuple[float, float, float, float]] = []
        self._grid_sent_step: int | None = None
        self.last_time_ns = 0
        """The latest log time of any message seen."""

    @property
    def coverage_ratio(self) -> float:
        """The rebuilt grid's covered free cells / free cells."""
        self._mark()
        return self.grid.ratio

    def on_message(self, msg: Message, log_time_ns: int, *, render: bool = True) -> list[Frame]:
        """Take one message of the run; return the frames to log now.

        Args:
            msg: The message.
            log_time_ns: When it was received (ns since the epoch).
            render: Whether a tick yields its step's frames (False: only the
                state is updated, as when a viewer that fell behind skips a step).
        """
        if log_time_ns > self.last_time_ns:
            self.last_time_ns = log_time_ns
        if isinstance(msg, Feedback):
            latest = self.latest
            prev = latest.get(msg.robot)
            x, y = msg.x, msg.y
            self._segments.append((x, y, x, y) if prev is None else (prev.x, prev.y, x, y))
            latest[msg.robot] = msg
            if msg.contact is not None:
                self._contacts.append(msg)
            return []
        if isinstance(msg, Tick):
            # the segments are marked when the grid is read (one call for many steps: numpy's cost is per call)
            self.tick, self.tick_time_ns = msg, log_time_ns
            self._step_contacts = [fb for fb in self._contacts if fb.step == msg.step]
            self._contacts = []
            return self.step_frames() if render else []
        if isinstance(msg, Event):
            frames = [self._log_frame(msg, log_time_ns)]
            if msg.name in FINAL_EVENTS and self.tick is not None and self._grid_sent_step != self.tick.step and render:
                frames.append(self._grid_frame(log_time_ns))
            return frames
        return []

    def _mark(self) -> None:
        if not self._segments:
            return
        seg = np.array(self._segments, dtype=np.float64)
        self._segments = []
        self.grid.mark_segments(seg[:, 0], seg[:, 1], seg[:, 2], seg[:, 3])

    # -- rendering (reads the state, changes nothing but what was sent) --

    def map_frame(self, log_time_ns: int) -> Frame:
        """The static scene (field, obstacles, goal)."""
        self.map_sent = True
        return Frame(MAP_TOPIC, log_time_ns, {"deletions": [], "entities": map_entities(self.scenario, log_time_ns)})

    def step_frames(self) -> list[Frame]:
        """The frames of the latest step (the map first if it was never sent); none before a tick."""
        tick, ns = self.tick, self.tick_time_ns
        if tick is None:
            return []
        frames = [] if self.map_sent else [self.map_frame(ns)]
        live = set(tick.live)  # a tuple: `in` it for every robot would be quadratic in the swarm
        poses = [_pose(fb.x, fb.y, fb.heading) for r, fb in sorted(self.latest.items()) if r in live]
        stamp = _time(ns)  # one dict in the step's messages (they are only encoded)
        frames.append(Frame(ROBOTS_TOPIC, ns, {"timestamp": stamp, "frame_id": FRAME_ID, "poses": poses}))
        centre = {
            "pose": _pose(tick.centre_x, tick.centre_y, z=0.2),
            "size": _CENTRE_SIZE,
            "color": CENTRE_BLUE,
        }
        entities = [
            _entity("centre", stamp, spheres=[centre]),
            _entity("contacts", stamp, **_contact_shapes(self._step_contacts)),
        ]
        frames.append(Frame(SCENE_TOPIC, ns, {"deletions": [], "entities": entities}))
        if tick.step % self.coverage_every == 0:
            frames.append(self._grid_frame(ns))
        tick_msg = {
            "step": tick.step,
            "coverage": tick.coverage,
            "live": list(tick.live),
            "centre_x": tick.centre_x,
            "centre_y": tick.centre_y,
        }
        frames.append(Frame(TICK_TOPIC, ns, tick_msg))
        return frames

    def final_frames(self) -> list[Frame]:
        """What the run's end adds: the last step's coverage grid, if it was not sent (`coverage_every` > 1)."""
        if self.tick is None or self._grid_sent_step == self.tick.step:
            return []
        return [self._grid_frame(self.last_time_ns)]

    def _grid_frame(self, ns: int) -> Frame:
        self._mark()
        cells, factor = grid_cells(self.grid.covered, self.max_grid_side)
        cols = cells.shape[1]
        size = self.grid.cell_m * factor
        self._grid_sent_step = None if self.tick is None else self.tick.step
        grid = {
            "timestamp": _time(ns),
            "frame_id": FRAME_ID,
            "pose": _pose(0.0, 0.0, z=-0.01),  # just under the map's lines
            "column_count": cols,
            "cell_size": {"x": size, "y": size},
            "row_stride": cols,
            "cell_stride": 1,
            "fields": [{"name": "covered", "offset": 0, "type": 1}],  # 1: UINT8
            "data": base64.b64encode(cells.tobytes()).decode("ascii"),
        }
        return Frame(COVERAGE_TOPIC, ns, grid)

    def _log_frame(self, ev: Event, ns: int) -> Frame:
        who = f"robot {ev.robot}" if ev.robot != NO_ROBOT else "world"
        text = f"step {ev.step}: {ev.name}" + (f" ({who})" if ev.robot != NO_ROBOT else "")
        if ev.detail:
            text += f": {ev.detail}"
        log = {
            "timestamp": _time(ns),
            "level": event_level(ev.name),
            "message": text,
            "name": who,
            "file": "",
            "line": 0,
        }
        return Frame(LOG_TOPIC, ns, log)


def decode_grid(message: dict[str, Any]) -> np.ndarray:
    """The cells of a `/foxglove/coverage` message as a (rows, columns) uint8 array (rows = y)."""
    data = np.frombuffer(base64.b64decode(message["data"]), dtype=np.uint8)
    cols = int(message["column_count"])
    return data.reshape(-1, cols)
