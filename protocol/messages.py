"""Message dataclasses: every payload that crosses the bus, one class per kind.

These classes are pure data. They import nothing from the rest of the project
and nothing from zenoh, msgpack or mcap, so the world core and the policies can
use them as their own value types. `protocol.codec` turns them into bytes.

Units: positions and distances in metres, angles in radians, all in the world
frame (origin at the field's lower-left corner, x right, y up, angles
counter-clockwise from +x). The field names follow the wire contract fixed by
the pose key (`x`, `y`, `heading`); `docs/PROTOCOL.md` lists every field with
its unit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

PROTOCOL_VERSION = 1
"""Wire version carried in every payload; a payload of another version is rejected."""

NO_ROBOT = -1
"""Robot id used by events that concern no single robot."""


@dataclass(frozen=True, slots=True)
class Contact:
    """What a robot senses when its step meets an obstacle or the wall.

    Attributes:
        x: Hit point, world frame (m).
        y: Hit point, world frame (m).
        bearing: Direction from the robot's stop point to the hit point (rad).
        d_star: Distance from the stop point to the hit point (m), the paper's d*.
        nx: Unit surface normal at the hit point, pointing out of the obstacle.
        ny: Unit surface normal, y component.
    """

    KIND: ClassVar[str] = "contact"
    x: float
    y: float
    bearing: float
    d_star: float
    nx: float
    ny: float


@dataclass(frozen=True, slots=True)
class Pose:
    """A robot's pose after a step: published by the agent (key `pose`)."""

    KIND: ClassVar[str] = "pose"
    robot: int
    step: int
    x: float
    y: float
    heading: float


@dataclass(frozen=True, slots=True)
class Command:
    """A robot's move for a step: heading and distance, agent to world.

    Attributes:
        robot: Robot id.
        step: The step this command is for (1-based; step k moves the robot
            from its pose after step k-1).
        heading: Commanded heading (rad).
        distance: Commanded distance (m), >= 0; 0 means stay.
        avoid: True when the policy returned an avoidance move (executed as
            commanded, no Metropolis test), False for an exploration move.
    """

    KIND: ClassVar[str] = "command"
    robot: int
    step: int
    heading: float
    distance: float
    avoid: bool


@dataclass(frozen=True, slots=True)
class Feedback:
    """The world's answer to one robot after a step (key `contact`).

    Step 0 carries the start pose. After step k it carries where the robot
    ended, whether its command was executed (False when it missed the
    deadline) and the contact it sensed, if any.

    Attributes:
        robot: Robot id.
        step: The step just resolved (0 = start).
        x: Position after the step (m).
        y: Position after the step (m).
        heading: Heading of the executed move (rad); the previous one if it stayed.
        centre_x: Swarm centre (the LED marker) for the next step (m).
        centre_y: Swarm centre for the next step (m).
        executed: Whether the robot's command for this step was applied.
        contact: The contact sensed during the step, or None.
    """

    KIND: ClassVar[str] = "feedback"
    robot: int
    step: int
    x: float
    y: float
    heading: float
    centre_x: float
    centre_y: float
    executed: bool
    contact: Contact | None


@dataclass(frozen=True, slots=True)
class Tick:
    """World state after a step (key `world/step`): progress for observers."""

    KIND: ClassVar[str] = "tick"
    step: int
    coverage: float
    live: tuple[int, ...]
    centre_x: float
    centre_y: float


@dataclass(frozen=True, slots=True)
class Event:
    """Something worth a line in the log: join, loss, deadline miss, reset, drop.

    Attributes:
        step: Step at which it happened (the world's current step).
        name: One of the names in `EVENT_NAMES`.
        robot: The robot concerned, or `NO_ROBOT`.
        detail: Human-readable detail (free text).
        value: A number attached to the event: for `robot_lost`, milliseconds
            from the robot's last message to the world noticing the loss; for
            `deadline_missed`, the deadline in milliseconds; else 0.
    """

    KIND: ClassVar[str] = "event"
    step: int
    name: str
    robot: int = NO_ROBOT
    detail: str = ""
    value: float = 0.0


EVENT_NAMES = frozenset(
    {
        "run_started",
        "run_finished",
        "run_failed",
        "robot_joined",
        "robot_lost",
        "robot_respawned",
        "robot_killed",
        "world_killed",
        "deadline_missed",
        "message_dropped",
        "pvfh_reset",
        "goal_reached",
        "coverage_reached",
    }
)


@dataclass(frozen=True, slots=True)
class RunInfo:
    """What an agent needs to join a run: served by the world (key `world/run`).

    Attributes:
        run_id: The run's id (also part of every key).
        seed: The run seed; robot i draws from SeedSequence(seed, spawn_key=(i,)).
        scenario_toml: The full scenario file, so agents on boards need no copy.
        max_steps: Step cap for this run.
        robots: Ids of the robots the world expects.
        policy: The policy the run was started with (an agent may be given its own).
        params: Scenario overrides as ("section.key", "toml value") pairs, applied
            by world and agents alike on top of `scenario_toml`.
    """

    KIND: ClassVar[str] = "run_info"
    run_id: str
    seed: int
    scenario_toml: str
    max_steps: int
    robots: tuple[int, ...]
    policy: str
    params: tuple[tuple[str, str], ...] = field(default=())


Message = Contact | Pose | Command | Feedback | Tick | Event | RunInfo
MESSAGE_TYPES: tuple[type[Message], ...] = (Contact, Pose, Command, Feedback, Tick, Event, RunInfo)
KINDS: dict[str, type[Message]] = {cls.KIND: cls for cls in MESSAGE_TYPES}
