"""Key expressions: the only place where the bus's key strings are spelled.

Layout (`<run>` is the run id, `<id>` a robot id, 0..N-1):

    pvfh/<run>/robot/<id>/pose      agent -> world   Answer after every feedback: its pose and its next command
    pvfh/<run>/robot/<id>/contact   world -> agent   Feedback (pose, contact) after a step
    pvfh/<run>/robot/<id>/event     agent -> all     Event (e.g. pvfh_reset)
    pvfh/<run>/world/step           world -> all     Tick after every step
    pvfh/<run>/world/event          world -> all     Event (joins, losses, misses, drops, the end)
    pvfh/<run>/world/end            world -> agents  Event: run_finished / run_failed only (also on world/event)
    pvfh/<run>/world/result         world -> all     RunResult, once, just before the finishing event
    pvfh/<run>/world/record         world -> recorder StepRecord: the pose and contact payloads of a step
    pvfh/<run>/world/run            world queryable  RunInfo for joining agents
    pvfh/<run>/orchestrator/event   orchestrator     Event: robot_exited -> world; robot_killed, world_killed log only
    pvfh/<run>/alive/robot/<id>     agent token      liveliness: the robot is up
    pvfh/<run>/alive/world          world token      liveliness: the world is up
    pvfh/<run>/alive/recorder       recorder token   liveliness: the recorder is listening
    pvfh/<run>/alive/router/<name>  router token     liveliness: a mesh router (`pvfh-router`) is up

Protocol versions 2-3 had a robot publish a Pose on `pose` and a Command on `cmd`
(`pvfh/<run>/robot/<id>/cmd`); logs recorded then still hold those keys, which `parse`
still names (`Kind.COMMAND`). Nothing publishes on `cmd` since version 4.
"""

from __future__ import annotations

import functools
import re
from enum import Enum

import msgspec

ROOT = "pvfh"
MAX_RUN_ID_CHARS = 64
"""Longest run id."""
RUN_ID_PATTERN = re.compile(r"[A-Za-z0-9_-]{1,64}")
"""What a run id may be (matched in full): it becomes one chunk of every key."""


class InvalidKey(ValueError):
    """A run id or robot id that cannot be part of a key expression."""


SHOWN_CHARS = 100
"""An error line quotes at most this much of what it refuses (`shown`)."""


def shown(text: object) -> str:
    """`text` as an error line quotes it: its repr, or that of its first SHOWN_CHARS characters and its length."""
    if not isinstance(text, str) or len(text) <= SHOWN_CHARS:
        return repr(text)[: 4 * SHOWN_CHARS]
    return f"{text[:SHOWN_CHARS]!r}... ({len(text)} characters)"


def check_run_id(run: str) -> str:
    """Return `run` if it is a valid run id (1-64 of A-Z a-z 0-9 _ -), else raise."""
    if not isinstance(run, str) or not RUN_ID_PATTERN.fullmatch(run):
        raise InvalidKey(f"run id {shown(run)} must be 1-64 characters of A-Z, a-z, 0-9, '_' or '-'")
    return run


def _robot(run: str, robot: int) -> str:
    if not isinstance(robot, int) or isinstance(robot, bool) or robot < 0:
        raise InvalidKey(f"robot id {robot!r} must be an integer >= 0")
    return f"{ROOT}/{check_run_id(run)}/robot/{robot}"


def pose(run: str, robot: int) -> str:
    """Key on which robot `robot` publishes its Answer (its pose and its command), the world listens."""
    return f"{_robot(run, robot)}/pose"


def command(run: str, robot: int) -> str:
    """Key of robot `robot`'s Command in protocol versions 2-3 (in old logs); unused since version 4."""
    return f"{_robot(run, robot)}/cmd"


def contact(run: str, robot: int) -> str:
    """Key on which the world sends robot `robot` its Feedback (pose and contact)."""
    return f"{_robot(run, robot)}/contact"


def robot_event(run: str, robot: int) -> str:
    """Key on which robot `robot` publishes its Events."""
    return f"{_robot(run, robot)}/event"


def all_poses(run: str) -> str:
    """Wildcard over every robot's pose key, on which its Answers come (the world subscribes to it)."""
    return f"{ROOT}/{check_run_id(run)}/robot/*/pose"


def all_robot_events(run: str) -> str:
    """Wildcard over every robot's Event key."""
    return f"{ROOT}/{check_run_id(run)}/robot/*/event"


def tick(run: str) -> str:
    """Key of the world's per-step Tick."""
    return f"{ROOT}/{check_run_id(run)}/world/step"


def world_event(run: str) -> str:
    """Key of the world's Events."""
    return f"{ROOT}/{check_run_id(run)}/world/event"


def world_end(run: str) -> str:
    """Key of the world's finishing event alone (what agents listen to: not every join and loss)."""
    return f"{ROOT}/{check_run_id(run)}/world/end"


def world_result(run: str) -> str:
    """Key of the world's RunResult (published once, at the end)."""
    return f"{ROOT}/{check_run_id(run)}/world/result"


def world_record(run: str) -> str:
    """Key of the world's StepRecords (protocol/record.py): the robots' traffic, for the recorder."""
    return f"{ROOT}/{check_run_id(run)}/world/record"


def orchestrator_event(run: str) -> str:
    """Key of the orchestrator's own Events (fault injection), written to the log."""
    return f"{ROOT}/{check_run_id(run)}/orchestrator/event"


def run_info(run: str) -> str:
    """Key of the world's RunInfo queryable."""
    return f"{ROOT}/{check_run_id(run)}/world/run"


def alive_robot(run: str, robot: int) -> str:
    """Liveliness token key of robot `robot`."""
    if not isinstance(robot, int) or isinstance(robot, bool) or robot < 0:
        raise InvalidKey(f"robot id {robot!r} must be an integer >= 0")
    return f"{ROOT}/{check_run_id(run)}/alive/robot/{robot}"


def alive_robots(run: str) -> str:
    """Wildcard over every robot's liveliness token."""
    return f"{ROOT}/{check_run_id(run)}/alive/robot/*"


def alive_world(run: str) -> str:
    """Liveliness token key of the world."""
    return f"{ROOT}/{check_run_id(run)}/alive/world"


def alive_recorder(run: str) -> str:
    """Liveliness token key of the run's recorder (the world may wait for it)."""
    return f"{ROOT}/{check_run_id(run)}/alive/recorder"


NAME_PATTERN = re.compile(r"[A-Za-z0-9_-]{1,64}")
"""What a router's name may be (matched in full): one chunk of its token's key."""


def check_name(name: str) -> str:
    """Return `name` if it is a valid router name (1-64 of A-Z a-z 0-9 _ -), else raise."""
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise InvalidKey(f"router name {shown(name)} must be 1-64 characters of A-Z, a-z, 0-9, '_' or '-'")
    return name


def alive_router(run: str, name: str) -> str:
    """Liveliness token key of mesh router `name`."""
    return f"{ROOT}/{check_run_id(run)}/alive/router/{check_name(name)}"


def alive_routers(run: str) -> str:
    """Wildcard over every mesh router's liveliness token."""
    return f"{ROOT}/{check_run_id(run)}/alive/router/*"


def alive_all(run: str) -> str:
    """Wildcard over every liveliness token of a run."""
    return f"{ROOT}/{check_run_id(run)}/alive/**"


def everything(run: str) -> str:
    """Wildcard over every key of a run (what a live viewer subscribes to)."""
    return f"{ROOT}/{check_run_id(run)}/**"


def recorded(run: str) -> tuple[str, ...]:
    """What the recorder subscribes to: every key of a run but the robots' pose and contact keys.

    Those come to it in the world's StepRecords (protocol/record.py), not a second time from the router.
    """
    base = f"{ROOT}/{check_run_id(run)}"
    return (f"{base}/world/**", f"{base}/robot/*/event", f"{base}/orchestrator/**")


MAX_DIGITS = 4300
"""The most digits `ascii_int` reads: Python's own limit for `int(str)` (`sys.get_int_max_str_digits`)."""


def ascii_int(text: str) -> int | None:
    """`text` as a non-negative integer if it is ASCII digits only, else None.

    What `int()` takes and this does not: a sign, spaces, underscores, digits
    such as '٣' (and '²', which `str.isdigit` takes and `int()` refuses), and
    more than MAX_DIGITS digits (where `int()` raises ValueError). A user's
    text and a hostile key alike: None, never an exception.
    """
    return int(text) if text.isascii() and text.isdigit() and len(text) <= MAX_DIGITS else None


def _robot_id(part: str) -> int | None:
    """A robot id in a key, as `robot` spells it: ASCII digits without a leading zero ('7', not '007')."""
    robot = ascii_int(part)
    return robot if robot is not None and (part[0] != "0" or part == "0") else None


def robot_of(key: str) -> int | None:
    """The robot id in a `.../robot/<id>/...` or `.../alive/robot/<id>` key, else None."""
    parts = key.split("/")
    for i, part in enumerate(parts[:-1]):
        if part == "robot" and (robot := _robot_id(parts[i + 1])) is not None:
            return robot
    return None


class Kind(Enum):
    """What a concrete key of a run carries (the table in the module docstring)."""

    POSE = "pose"
    COMMAND = "cmd"
    FEEDBACK = "contact"
    ROBOT_EVENT = "robot_event"
    TICK = "step"
    WORLD_EVENT = "world_event"
    WORLD_END = "world_end"
    WORLD_RESULT = "world_result"
    WORLD_RECORD = "world_record"
    RUN_INFO = "run"
    ORCHESTRATOR_EVENT = "orchestrator_event"
    ALIVE = "alive"


class Parsed(msgspec.Struct, frozen=True):
    """A run's concrete key, taken apart."""

    run: str
    kind: Kind
    robot: int | None = None
    """The robot id, for robot keys and robot tokens."""


_ROBOT_LEAVES = {"pose": Kind.POSE, "cmd": Kind.COMMAND, "contact": Kind.FEEDBACK, "event": Kind.ROBOT_EVENT}
_WORLD_LEAVES = {
    "step": Kind.TICK,
    "event": Kind.WORLD_EVENT,
    "end": Kind.WORLD_END,
    "result": Kind.WORLD_RESULT,
    "record": Kind.WORLD_RECORD,
    "run": Kind.RUN_INFO,
}


@functools.lru_cache(maxsize=8192)
def parse(key: str) -> Parsed | None:
    """What `key` is (one of the run's keys built above), or None for any other key."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT or not RUN_ID_PATTERN.fullmatch(parts[1]):
        return None
    run, area, rest = parts[1], parts[2], parts[3:]
    if area == "robot" and len(rest) == 2 and rest[1] in _ROBOT_LEAVES and (robot := _robot_id(rest[0])) is not None:
        return Parsed(run, _ROBOT_LEAVES[rest[1]], robot)
    if area == "world" and len(rest) == 1 and rest[0] in _WORLD_LEAVES:
        return Parsed(run, _WORLD_LEAVES[rest[0]])
    if area == "orchestrator" and rest == ["event"]:
        return Parsed(run, Kind.ORCHESTRATOR_EVENT)
    if area == "alive" and rest[:1] == ["robot"] and len(rest) == 2 and (robot := _robot_id(rest[1])) is not None:
        return Parsed(run, Kind.ALIVE, robot)
    if area == "alive" and len(rest) == 1 and rest[0] in ("world", "recorder"):
        return Parsed(run, Kind.ALIVE)
    return None
