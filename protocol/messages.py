"""Messages: every payload that crosses the bus, one msgspec Struct per kind.

These classes are pure data: frozen Structs whose field types carry the wire's
limits as constraints (`Annotated[..., Meta(...)]`), so that decoding a payload
into them is the whole validation. They import nothing from the rest of the
project but `protocol.keys`, and nothing from zenoh or mcap, so the world core
and the policies can use them as their own value types. `protocol.codec` turns
them into bytes.

Each message kind is tagged: its msgpack map carries `"k": <KIND>` first, then
its fields, then `"v": PROTOCOL_VERSION` (a field every message has, keyword
only, defaulted). `Contact` is the one nested record: a map of its fields, with
no `k` or `v`.

Units: positions and distances in metres, angles in radians, all in the world
frame (origin at the field's lower-left corner, x right, y up, angles
counter-clockwise from +x). The field names follow the wire contract fixed by
the pose key (`x`, `y`, `heading`); `docs/PROTOCOL.md` lists every field with
its unit.
"""

import sys
from typing import Annotated, ClassVar, Final

from msgspec import UNSET, Meta, Struct, UnsetType

from pvfh_swarm.protocol.keys import RUN_ID_PATTERN

PROTOCOL_VERSION: Final = 4
"""Wire version carried in every payload; a payload of another version is rejected."""
OLDEST_READ_VERSION: Final = 2
"""The oldest version still read for the kinds whose fields have not changed since (pose, command,
feedback, tick, event): logs written before version 4 stay readable. `Pose` and `Command` are no
longer published since version 4 (an `Answer` carries both); RunResult is read from version 3;
RunInfo and Answer are version 4 only (an agent and a world of different versions cannot run
together: the RunInfo of the other version is refused)."""

NO_ROBOT: Final = -1
"""Robot id used by events that concern no single robot."""

# --------------------------------------------------------------------------- limits

MAX_PAYLOAD_BYTES: Final = 1 << 20
"""Largest payload the codec encodes or decodes (1 MiB), checked before decoding."""
MAX_STR_CHARS: Final = 4096
"""Length limit of a string field (characters)."""
MAX_SCENARIO_CHARS: Final = 512 * 1024
"""Length limit of `RunInfo.scenario_toml` (characters)."""
MAX_ITEMS: Final = 4096
"""Length limit of an array field (robot lists, overrides)."""
ID_LIMIT: Final = 2**31
"""Robot ids and step numbers lie in [0, ID_LIMIT)."""
MAX_BROADCAST_BYTES: Final = 1024
"""Largest payload a robot may broadcast in one step (a scenario's `comms.max_payload` is at most this)."""
MAX_INBOX: Final = 256
"""Most messages one feedback delivers (a scenario's `comms.max_inbox` is at most this)."""
SEED_LIMIT: Final = 2**64
"""Run seeds lie in [0, SEED_LIMIT): what a msgpack unsigned integer carries."""
FLOAT_MAX: Final = sys.float_info.max
"""Largest finite float: every float field lies in [-FLOAT_MAX, FLOAT_MAX], which rejects inf and NaN."""

EVENT_NAMES: Final = frozenset(
    {
        "run_started",
        "run_finished",
        "run_failed",
        "robot_joined",
        "robot_lost",
        "robot_respawned",
        "robot_killed",
        "robot_exited",
        "world_killed",
        "deadline_missed",
        "message_dropped",
        "broadcast_dropped",
        "pvfh_reset",
        "goal_reached",
        "coverage_reached",
    }
)
"""Every `Event.name` the protocol knows."""

EVENT_NAME_PATTERN: Final = r"\A(?:" + "|".join(sorted(EVENT_NAMES)) + r")\Z"
"""`EVENT_NAMES` as the regular expression the `Event.name` field is checked with."""
RUN_ID_FIELD_PATTERN: Final = rf"\A(?:{RUN_ID_PATTERN.pattern})\Z"
"""`keys.RUN_ID_PATTERN`, anchored: msgspec searches a pattern, the keys match it in full."""

# gc=False (below): a message holds only numbers, strings, tuples of them and a Contact, so it
# can never be part of a reference cycle; untracked by the garbage collector, it decodes ~10% faster.
#
# Field types: the type says what Python holds, the Meta what the wire may carry.
# A NaN fails every msgspec bound (tests/test_codec.py checks it), so the finite bounds reject it too.
Finite = Annotated[float, Meta(ge=-FLOAT_MAX, le=FLOAT_MAX)]
NonNegative = Annotated[float, Meta(ge=0.0, le=FLOAT_MAX)]
RobotId = Annotated[int, Meta(ge=0, lt=ID_LIMIT)]
EventRobotId = Annotated[int, Meta(ge=NO_ROBOT, lt=ID_LIMIT)]  # NO_ROBOT is just below 0
StepNumber = Annotated[int, Meta(ge=0, lt=ID_LIMIT)]
Seed = Annotated[int, Meta(ge=0)]  # < SEED_LIMIT is msgpack's own bound (msgspec takes no bound past int64)
Text = Annotated[str, Meta(max_length=MAX_STR_CHARS)]
ScenarioText = Annotated[str, Meta(max_length=MAX_SCENARIO_CHARS)]
EventName = Annotated[str, Meta(pattern=EVENT_NAME_PATTERN)]
RunId = Annotated[str, Meta(pattern=RUN_ID_FIELD_PATTERN)]
RobotIds = Annotated[tuple[RobotId, ...], Meta(max_length=MAX_ITEMS)]
Overrides = Annotated[tuple[tuple[Text, Text], ...], Meta(max_length=MAX_ITEMS)]
Version = Annotated[int, Meta(ge=OLDEST_READ_VERSION, le=PROTOCOL_VERSION)]
RunConfigBytes = Annotated[bytes, Meta(max_length=2 * MAX_SCENARIO_CHARS)]


class Contact(Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True, gc=False):
    """What a robot senses when its step meets an obstacle, the wall or (with a body) another robot.

    Nested in `Feedback`; on the wire a map of these fields (no kind, no version).

    Attributes:
        x: Hit point, world frame (m).
        y: Hit point, world frame (m).
        bearing: Direction from the robot's stop point to the hit point (rad).
        d_star: Distance from the stop point to the hit point (m), the paper's d*.
        nx: Unit surface normal at the hit point, pointing out of the obstacle.
        ny: Unit surface normal, y component.
        robot: The robot it met (``field.robot_radius_m`` > 0), or None for a wall or
            an obstacle; absent from the map when None, so a contact of a run of
            point robots has its six fields, as before.
    """

    KIND: ClassVar[str] = "contact"
    x: Finite
    y: Finite
    bearing: Finite
    d_star: Finite
    nx: Finite
    ny: Finite
    robot: RobotId | None = None


class Received(Struct, frozen=True, forbid_unknown_fields=True, gc=False):
    """A robot-to-robot message, as the world delivers it in the receiver's feedback.

    Nested in `Feedback.inbox`; on the wire a map of these fields (no kind, no version).

    Attributes:
        sender: The robot that broadcast it.
        bearing: Direction from the receiver to the sender, world frame (rad).
        distance: Distance between them when it was delivered (m).
        payload: What the sender broadcast.
    """

    sender: RobotId
    bearing: Finite
    distance: NonNegative
    payload: Annotated[bytes, Meta(max_length=MAX_BROADCAST_BYTES)]


class MessageBase(Struct, frozen=True, forbid_unknown_fields=True, tag_field="k", kw_only=True, gc=False):
    """What every message kind shares: the kind tag `k` and the version field `v`.

    Attributes:
        v: The protocol version, always `PROTOCOL_VERSION` (keyword only, the
            default): written into every payload and checked on decode.
    """

    KIND: ClassVar[str]
    OPTIONAL: ClassVar[tuple[str, ...]] = ()
    """Fields left out of the payload while unset (at most one per kind; the codec counts keys with it)."""
    v: Version = PROTOCOL_VERSION


def _current_only(msg: MessageBase) -> None:
    """Refuse a message of a kind that changed in this version, labelled with an older one."""
    if msg.v != PROTOCOL_VERSION:
        raise ValueError(f"unsupported protocol version {msg.v} (expected {PROTOCOL_VERSION})")


def _since(msg: MessageBase, oldest: int) -> None:
    """Refuse a message of a kind whose fields changed in version `oldest`, labelled with an older one."""
    if msg.v < oldest:
        raise ValueError(f"unsupported protocol version {msg.v} (expected {oldest} to {PROTOCOL_VERSION})")


class Pose(MessageBase, tag="pose", frozen=True):
    """A robot's pose after a step: published by the agent (key `pose`)."""

    KIND: ClassVar[str] = "pose"
    robot: RobotId
    step: StepNumber
    x: Finite
    y: Finite
    heading: Finite


class Command(MessageBase, tag="command", frozen=True):
    """A robot's move for a step: heading and distance, agent to world.

    Attributes:
        robot: Robot id.
        step: The step this command is for (1-based; step k moves the robot
            from its pose after step k-1).
        heading: Commanded heading (rad).
        distance: Commanded distance (m), >= 0; 0 means stay.
        avoid: True when the policy returned an avoidance move (executed as
            commanded, no Metropolis test), False for an exploration move.
        broadcast: Bytes for the robots in range (a scenario's ``[comms]``), delivered
            with the next feedback; unset (and absent from the payload) when none.
    """

    KIND: ClassVar[str] = "command"
    robot: RobotId
    step: StepNumber
    heading: Finite
    distance: NonNegative
    avoid: bool
    broadcast: Annotated[bytes, Meta(max_length=MAX_BROADCAST_BYTES)] | UnsetType = UNSET

    OPTIONAL: ClassVar[tuple[str, ...]] = ("broadcast",)
    """Fields left out of the payload while unset (the codec counts the map's keys with this)."""


class Answer(MessageBase, tag="answer", frozen=True):
    """A robot's answer to a step's feedback: its pose after step k and its move for step k+1 (key `pose`).

    One publication each way per robot and step (since version 4): the pose and the command of
    versions 2-3, which travelled apart on the `pose` and `cmd` keys, in one flat map.

    Attributes:
        robot: Robot id.
        step: The step the pose is after (k, the feedback's step); the move is for step k+1.
        x: Position after step k (m), as the world reported it.
        y: Position after step k (m).
        heading: Heading of the last executed move (rad), as the world reported it.
        move_heading: Commanded heading for step k+1 (rad).
        distance: Commanded distance for step k+1 (m), >= 0; 0 means stay.
        avoid: True for an avoidance move (executed as commanded, no Metropolis test).
        broadcast: Bytes for the robots in range (a scenario's ``[comms]``); unset (and absent
            from the payload) when none.
    """

    KIND: ClassVar[str] = "answer"
    robot: RobotId
    step: StepNumber
    x: Finite
    y: Finite
    heading: Finite
    move_heading: Finite
    distance: NonNegative
    avoid: bool
    broadcast: Annotated[bytes, Meta(max_length=MAX_BROADCAST_BYTES)] | UnsetType = UNSET

    OPTIONAL: ClassVar[tuple[str, ...]] = ("broadcast",)
    """Fields left out of the payload while unset (the codec counts the map's keys with this)."""

    def __post_init__(self) -> None:
        _current_only(self)

    @classmethod
    def of(cls, pose: Pose, command: Command) -> "Answer":
        """The answer that carries `pose` (after step k) and `command` (for step k+1)."""
        return cls(
            robot=pose.robot,
            step=pose.step,
            x=pose.x,
            y=pose.y,
            heading=pose.heading,
            move_heading=command.heading,
            distance=command.distance,
            avoid=command.avoid,
            broadcast=command.broadcast,
        )

    def pose(self) -> Pose:
        """The pose it carries (after step `step`)."""
        return Pose(robot=self.robot, step=self.step, x=self.x, y=self.y, heading=self.heading)

    def command(self) -> Command:
        """The command it carries (for step `step` + 1), as the world's engine takes it."""
        return Command(
            robot=self.robot,
            step=self.step + 1,
            heading=self.move_heading,
            distance=self.distance,
            avoid=self.avoid,
            broadcast=self.broadcast,
        )


class Feedback(MessageBase, tag="feedback", frozen=True):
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
        inbox: The messages of robots in range that broadcast with their command for this
            step (a scenario's ``[comms]``); unset (and absent from the payload) when none.
    """

    KIND: ClassVar[str] = "feedback"
    robot: RobotId
    step: StepNumber
    x: Finite
    y: Finite
    heading: Finite
    centre_x: Finite
    centre_y: Finite
    executed: bool
    contact: Contact | None
    inbox: Annotated[tuple[Received, ...], Meta(max_length=MAX_INBOX)] | UnsetType = UNSET

    OPTIONAL: ClassVar[tuple[str, ...]] = ("inbox",)
    """Fields left out of the payload while unset (the codec counts the map's keys with this)."""


class Tick(MessageBase, tag="tick", frozen=True):
    """World state after a step (key `world/step`): progress for observers."""

    KIND: ClassVar[str] = "tick"
    step: StepNumber
    coverage: Finite
    live: RobotIds
    centre_x: Finite
    centre_y: Finite


class Event(MessageBase, tag="event", frozen=True):
    """Something worth a line in the log: join, loss, deadline miss, reset, drop.

    Attributes:
        step: Step at which it happened (the world's current step).
        name: One of the names in `EVENT_NAMES`.
        robot: The robot concerned, or `NO_ROBOT`.
        detail: Human-readable detail (free text).
        value: A number attached to the event: for `robot_lost`, milliseconds
            from the robot's last message to the world noticing the loss; for
            `deadline_missed`, the deadline in milliseconds; for `run_finished`,
            how many answers to the final feedback the world took; else 0.
    """

    KIND: ClassVar[str] = "event"
    step: StepNumber
    name: EventName
    robot: EventRobotId = NO_ROBOT
    detail: Text = ""
    value: Finite = 0.0


class RunInfo(MessageBase, tag="run_info", frozen=True):
    """What an agent needs to join a run: served by the world (key `world/run`).

    Attributes:
        run_id: The run's id (also part of every key).
        config: The run record (`pvfh_swarm.config.record.RunConfig`) as msgpack: the scenario
            text, its typed overrides, policy, seed, robots, cap, faults, deadline and pace.
            Agents on boards need no copy of anything.
    """

    KIND: ClassVar[str] = "run_info"
    run_id: RunId
    config: RunConfigBytes

    def __post_init__(self) -> None:
        _current_only(self)


class RunResult(MessageBase, tag="result", frozen=True, eq=False):
    """How a run went, as the paper counts it: the world's, on key `world/result`, once.

    The one encoding of a result: msgpack on the bus, JSON (the same fields) on the world's
    standard output, in the log's result record and in `pvfh-orchestrate --json`. Its sizes
    are those of a run (one entry per robot at most), so no legal run exceeds them.

    Attributes:
        run_id: The run.
        scenario: Scenario name.
        policy: Policy name.
        seed: Run seed.
        measure: "goal" or "coverage".
        success: Measure met within the cap (goal: every robot reached it).
        steps: The measure's step (sim1: step of reaching the goal; sim2: step
            of 80% coverage; sec3: the last robot's), None if not met.
        robot_steps: Per robot, the step it reached the goal (goal scenarios).
        final_coverage: Coverage ratio at the end.
        steps_run: Steps actually run.
        robots: Number of robots.
        robots_lost: Robots lost during the run (each once, in id order).
        losses: How many losses there were (a respawned robot can be lost again).
        missed_deadlines: Commands that missed the step deadline.
        failed: The run could not finish (e.g. the world died); a reason.
        timings: Wall-clock seconds of the run, filled in by the orchestrator: `join_s` (start
            to the first tick), `stepping_s` (first tick to the last), `wall_s` (the whole run).
        log: The run's MCAP log, filled in by the runner.

    Equality leaves out `timings` and `log`: two runs with the same seeds are the same run
    however long they took and wherever they were logged.
    """

    KIND: ClassVar[str] = "result"
    run_id: RunId
    scenario: Text
    policy: Text
    seed: Seed
    measure: Text
    success: bool
    steps: StepNumber | None
    robot_steps: Annotated[dict[RobotId, StepNumber], Meta(max_length=MAX_ITEMS)]
    final_coverage: Finite
    steps_run: StepNumber
    robots: Annotated[int, Meta(ge=0, le=MAX_ITEMS)]
    robots_lost: RobotIds = ()
    losses: Annotated[int, Meta(ge=0)] = 0
    missed_deadlines: Annotated[int, Meta(ge=0)] = 0
    failed: Text | None = None
    timings: Annotated[dict[Text, Finite], Meta(max_length=16)] = {}
    log: Text | None = None

    def __post_init__(self) -> None:
        _since(self, 3)

    def _key(self) -> tuple[object, ...]:
        return tuple(getattr(self, f) for f in self.__struct_fields__ if f not in ("timings", "log"))

    def __eq__(self, other: object) -> bool:
        return type(other) is RunResult and self._key() == other._key()

    def __ne__(self, other: object) -> bool:  # msgspec's own would compare identities
        return not self == other

    __hash__ = None  # type: ignore[assignment]  # robot_steps is a dict


Message = Pose | Command | Answer | Feedback | Tick | Event | RunInfo | RunResult
MESSAGE_TYPES: Final[tuple[type[Message], ...]] = (Pose, Command, Answer, Feedback, Tick, Event, RunInfo, RunResult)
KINDS: Final[dict[str, type[Message]]] = {cls.KIND: cls for cls in MESSAGE_TYPES}

for _cls in MESSAGE_TYPES:
    if _cls.__struct_config__.tag != _cls.KIND:
        raise TypeError(f"{_cls.__name__}: KIND {_cls.KIND!r} differs from its wire tag {_cls.__struct_config__.tag!r}")
