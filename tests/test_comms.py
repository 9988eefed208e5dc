"""Robot-to-robot messages: broadcast with a move, delivered by the world in range with the next feedback.

Three robots at fixed poses in a line, 1.5 m apart (0 -- 1 -- 2), range 2 m: neighbours hear
each other, 0 and 2 (3 m) never do, and with line of sight a wall between 0 and 1 cuts them
off. First the world's own delivery (the engine, no plugin), then whole runs of a policy that
talks: a real plugin distribution (`chatter`), built and pip-installed here into a folder of
its own, put on this process's path and on the agent processes' PYTHONPATH. It stays still
and broadcasts its id, the step and whom it heard, so its broadcasts show what its policy saw
in `RobotState.inbox`. The same runs in process and over Zenoh (agent processes; one of them
through the secure router) carry the same messages, message for message.
"""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path

import msgspec
import pytest

from pvfh_swarm.agent.brain import RobotBrain
from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.policies import ENTRY_POINT_GROUP, installed_plugins
from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.orchestrator import runner
from pvfh_swarm.orchestrator.log.reader import read_log
from pvfh_swarm.orchestrator.runner import InProc, Zenoh
from pvfh_swarm.policy import Move
from pvfh_swarm.protocol.codec import DecodeError, decode
from pvfh_swarm.protocol.messages import Answer, Command, Event, Feedback
from pvfh_swarm.world.engine import WorldEngine

pytestmark = [pytest.mark.usefixtures("no_leftover_processes"), pytest.mark.timeout(400)]

CHATTER = '''
from dataclasses import dataclass
from typing import Annotated, ClassVar

from pvfh_swarm.policy import Move, PolicyBase, Range


@dataclass(frozen=True, slots=True)
class ChatterConfig:
    pad: Annotated[int, Range(ge=0, le=4096)] = 0
    pad_every: Annotated[int, Range(ge=1, le=100)] = 1


class Chatter(PolicyBase):
    """Stays where it is; broadcasts "<id>:<step>:<who it heard>", padded with `pad` bytes every `pad_every` steps."""

    name: ClassVar[str] = "chatter"
    Config: ClassVar[type[ChatterConfig]] = ChatterConfig

    def __init__(self, walk, config):
        super().__init__(walk)
        self.config = config

    def decide(self, state, contact, rng):
        heard = "+".join(
            f"{m.sender}@{m.distance_m:.2f}@{m.bearing_rad:.2f}={m.payload[:1].decode()}" for m in state.inbox
        )
        text = f"{state.robot}:{state.step}:{heard}".encode()
        if state.step % self.config.pad_every == 0:
            text += b"." * self.config.pad
        return Move(0.0, 0.0, avoid=True, broadcast=text)
'''

SCENARIO = """
name = "talk"
robots = 3
max_steps = 6
measure = "coverage"

[start]
positions = [[5.0, 5.0], [6.5, 5.0], [8.0, 5.0]]
"""
COMMS = "\n[comms]\nrange_m = 2.0\n"
LOS = COMMS + "line_of_sight = true\n"
WALL = """
[[obstacles]]
kind = "polygon"
points = [[5.7, 4.0], [5.8, 4.0], [5.8, 6.0], [5.7, 6.0]]
"""


def record(text: str, run_id: str = "talk", policy: str = "pvfh", overrides: tuple[str, ...] = ()) -> RunConfig:
    return RunConfig.from_text(text, run_id=run_id, policy=policy, overrides=overrides)


def say(step: int, payloads: dict[int, bytes | None], distance: float = 0.0) -> dict[int, Command]:
    """Every robot's command for `step`: stay (or go `distance` along +y), broadcasting its payload (None: nothing)."""
    return {
        r: Command(
            robot=r,
            step=step,
            heading=math.pi / 2,
            distance=distance,
            avoid=True,
            broadcast=msgspec.UNSET if p is None else p,
        )
        for r, p in payloads.items()
    }


def inboxes(feedbacks: tuple[Feedback, ...]) -> dict[int, list[tuple[int, bytes]]]:
    return {fb.robot: [(m.sender, m.payload) for m in (fb.inbox or ())] for fb in feedbacks}


# -- the world's delivery ------------------------------------------------------------------


def test_in_range_robots_get_it_with_the_feedback_of_that_step() -> None:
    engine = WorldEngine(scenario_of(record(SCENARIO + COMMS)))
    assert engine.start().feedbacks[0].inbox is msgspec.UNSET
    out = engine.resolve(say(1, {0: b"from-0", 1: None, 2: None}))
    assert inboxes(out.feedbacks) == {0: [], 1: [(0, b"from-0")], 2: []}  # 1.5 m: heard; 3 m: not
    fb = {f.robot: f for f in out.feedbacks}
    assert fb[0].inbox is msgspec.UNSET and fb[2].inbox is msgspec.UNSET  # nothing for them: no field at all
    (m,) = fb[1].inbox  # type: ignore[misc]
    assert (m.sender, m.distance, m.bearing) == (0, 1.5, math.pi)  # robot 0 lies to the west of robot 1
    assert out.events == ()
    # Everyone talks: 1 hears both (the nearest first; ties: the lower id), 0 and 2 only 1.
    out = engine.resolve(say(2, {0: b"a", 1: b"b", 2: b"c"}))
    assert inboxes(out.feedbacks) == {0: [(1, b"b")], 1: [(0, b"a"), (2, b"c")], 2: [(1, b"b")]}
    assert [m.bearing for m in {f.robot: f for f in out.feedbacks}[0].inbox] == [0.0]  # type: ignore[union-attr]
    # Range is measured after the step: robot 2 walks 1 m north (3.2 m from 0, 1.8 m from 1).
    cmds = say(3, {0: b"a", 1: None, 2: b"c"})
    cmds[2] = msgspec.structs.replace(cmds[2], distance=1.0)
    out = engine.resolve(cmds)
    got = {f.robot: f for f in out.feedbacks}
    assert inboxes(out.feedbacks) == {0: [], 1: [(0, b"a"), (2, b"c")], 2: []}
    assert math.isclose(got[1].inbox[1].distance, math.hypot(1.5, 1.0))  # type: ignore[index]
    # A robot that sent no command for the step (it missed the deadline) says nothing, but still hears.
    out = engine.resolve({1: say(4, {1: b"b"})[1]})
    assert inboxes(out.feedbacks) == {0: [(1, b"b")], 1: [], 2: [(1, b"b")]}


def test_a_wall_between_them_blocks_with_line_of_sight_only() -> None:
    walled = WorldEngine(scenario_of(record(SCENARIO + LOS + WALL)))
    walled.start()
    out = walled.resolve(say(1, {0: b"a", 1: b"b", 2: b"c"}))
    assert inboxes(out.feedbacks) == {0: [], 1: [(2, b"c")], 2: [(1, b"b")]}  # the wall cuts 0 -- 1 both ways
    open_ = WorldEngine(scenario_of(record(SCENARIO + COMMS + WALL)))
    open_.start()
    out = open_.resolve(say(1, {0: b"a", 1: b"b", 2: b"c"}))
    assert inboxes(out.feedbacks) == {0: [(1, b"b")], 1: [(0, b"a"), (2, b"c")], 2: [(1, b"b")]}


def test_oversize_broadcasts_and_inbox_floods_are_refused_with_an_event() -> None:
    engine = WorldEngine(scenario_of(record(SCENARIO + COMMS + "max_payload = 4\nmax_inbox = 1\n")))
    engine.start()
    out = engine.resolve(say(1, {0: b"12345", 1: b"1234", 2: b"ok"}, distance=0.5))
    assert inboxes(out.feedbacks) == {0: [(1, b"1234")], 1: [(2, b"ok")], 2: [(1, b"1234")]}
    (drop,) = out.events
    assert (drop.step, drop.name, drop.robot, drop.value) == (1, "broadcast_dropped", 0, 5.0)
    assert "over comms.max_payload = 4" in drop.detail
    assert all(f.executed and math.isclose(f.y, 5.5) for f in out.feedbacks)  # the moves were made all the same
    out = engine.resolve(say(2, {0: b"a", 1: b"b", 2: b"c"}))
    assert inboxes(out.feedbacks) == {0: [(1, b"b")], 1: [(0, b"a")], 2: [(1, b"b")]}  # 0 and 2 tie: 0 kept
    (flood,) = out.events
    assert (flood.name, flood.robot, flood.value) == ("broadcast_dropped", 1, 1.0)
    assert "comms.max_inbox = 1" in flood.detail


def test_without_a_comms_table_nothing_is_delivered() -> None:
    engine = WorldEngine(scenario_of(record(SCENARIO)))
    assert engine.comms.config is None
    engine.start()
    out = engine.resolve(say(1, {0: b"a", 1: b"b", 2: None}))
    assert all(f.inbox is msgspec.UNSET for f in out.feedbacks)
    assert [(e.name, e.robot) for e in out.events] == [("broadcast_dropped", 0), ("broadcast_dropped", 1)]
    # The robot's own brain does not even send it: a policy's broadcast goes only where [comms] is.
    brain = RobotBrain(0, "pvfh", scenario_of(record(SCENARIO)), 1)
    brain.policy.decide = lambda state, contact, rng: Move(0.0, 0.0, broadcast=b"x")  # type: ignore[method-assign]
    reply = brain.on_feedback(WorldEngine(scenario_of(record(SCENARIO))).start().feedbacks[0])
    assert reply.command.broadcast is msgspec.UNSET
    assert [(e.name, e.step) for e in reply.events] == [("broadcast_dropped", 1)]


@pytest.mark.parametrize(
    ("table", "fragment"),
    [
        ("range_m = -1.0", "comms.range_m"),
        ("max_payload = 0", "comms.max_payload"),
        ("max_payload = 1025", "comms.max_payload"),
        ("max_inbox = 257", "comms.max_inbox"),
        ("line_of_sight = 1", "comms.line_of_sight"),
        ("radius = 2.0", "comms.radius"),
    ],
)
def test_a_bad_comms_table_is_refused_naming_the_field(table: str, fragment: str) -> None:
    with pytest.raises(ConfigError, match=fragment.replace(".", r"\.")):
        scenario_of(record(SCENARIO + "\n[comms]\n" + table + "\n"))


def test_the_comms_table_is_part_of_the_run_record() -> None:
    """A sweep sets it by override: `--set comms.range_m=1` gives a table even to a scenario without one."""
    s = scenario_of(record(SCENARIO, overrides=("comms.range_m=1.0",)))
    assert s.comms is not None and (s.comms.range_m, s.comms.line_of_sight, s.comms.max_payload) == (1.0, False, 256)
    engine = WorldEngine(s)
    engine.start()
    assert inboxes(engine.resolve(say(1, {0: b"a", 1: None, 2: None})).feedbacks) == {0: [], 1: [], 2: []}


# -- whole runs: in process and over Zenoh ---------------------------------------------------


def _install(root: Path) -> Path:
    """Build the chatter distribution and pip-install it (offline) into a folder of its own."""
    project = root / "pvfh-chatter"
    (project / "pvfh_chatter").mkdir(parents=True)
    (project / "pvfh_chatter" / "__init__.py").write_text(textwrap.dedent(CHATTER))
    (project / "pyproject.toml").write_text(
        textwrap.dedent(
            f"""
            [build-system]
            requires = ["setuptools>=70.1"]
            build-backend = "setuptools.build_meta"
            [project]
            name = "pvfh-chatter"
            version = "0.1.0"
            [tool.setuptools]
            packages = ["pvfh_chatter"]
            [project.entry-points."{ENTRY_POINT_GROUP}"]
            chatter = "pvfh_chatter:Chatter"
            """
        )
    )
    site = root / "site"
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target", str(site)]
    done = subprocess.run([*pip, str(project)], capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return site


@pytest.fixture(scope="module")
def chatter_site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _install(tmp_path_factory.mktemp("chatter"))


@pytest.fixture
def chatter(chatter_site: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """The chatter plugin importable here and in every process started from here."""
    monkeypatch.syspath_prepend(str(chatter_site))
    monkeypatch.setenv("PYTHONPATH", str(chatter_site))
    installed_plugins.cache_clear()
    yield
    installed_plugins.cache_clear()


class Talk:
    """What a run's log says was said: per robot its distinct feedback and commands, and the dropped broadcasts."""

    def __init__(self, path: Path) -> None:
        log = read_log(path)
        assert not log.truncated, log.error
        self.feedback: dict[int, list[Feedback]] = defaultdict(list)
        self.commands: dict[int, list[Command]] = defaultdict(list)
        drops: list[Event] = []
        for rec in log.messages:
            try:
                msg = decode(rec.payload)
            except DecodeError:
                continue
            if isinstance(msg, Feedback):
                self._add(self.feedback[msg.robot], msg)
            elif isinstance(msg, Answer):
                self._add(self.commands[msg.robot], msg.command())
            elif isinstance(msg, Event) and msg.name == "broadcast_dropped":
                drops.append(msg)
        self.drops = sorted(drops, key=lambda e: (e.step, e.robot, e.detail))

    @staticmethod
    def _add(seq: list, msg: Feedback | Command) -> None:  # type: ignore[type-arg]
        if not seq or seq[-1] != msg:  # a repeat (resent feedback, or the command answering it) is one message
            seq.append(msg)

    def heard(self, robot: int) -> list[list[int]]:
        """Per step from 1 on, the senders robot `robot` heard in that step's feedback."""
        return [[m.sender for m in (fb.inbox or ())] for fb in self.feedback[robot] if fb.step > 0]

    def same_as(self, other: Talk) -> None:
        assert dict(self.feedback) == dict(other.feedback)
        assert dict(self.commands) == dict(other.commands)
        assert self.drops == other.drops


VARIANTS = {
    # range 2 m: neighbours 1.5 m apart hear each other; 0 and 2 (3 m) never
    "open": (SCENARIO + COMMS, (), [[1]] * 6, [[0, 2]] * 6, [[1]] * 6),
    # line of sight, a wall between 0 and 1
    "walled": (SCENARIO + LOS + WALL, (), [[]] * 6, [[2]] * 6, [[1]] * 6),
    # an inbox of 1 (robot 1 keeps robot 0's, the lower id, and drops 2's), and at steps 3 and 6 every broadcast
    # is padded over max_payload (its robot's brain refuses it): nobody hears anything in those steps
    "limits": (
        SCENARIO + COMMS + "max_inbox = 1\nmax_payload = 64\n",
        ("chatter.pad=100", "chatter.pad_every=3"),
        [[1], [1], [], [1], [1], []],
        [[0], [0], [], [0], [0], []],
        [[1], [1], [], [1], [1], []],
    ),
}


def check_variant(name: str, talk: Talk) -> None:
    _, _, *expected = VARIANTS[name]
    assert [talk.heard(r) for r in range(3)] == expected
    # The policies saw their inbox: robot 1's broadcast for step k names whom it heard in step k-1's feedback.
    sent = [c for c in talk.commands[1] if c.broadcast is not msgspec.UNSET]
    assert len(sent) >= 4
    for cmd in sent:
        heard = bytes(cmd.broadcast).split(b":", 2)[2]  # type: ignore[arg-type]
        assert [int(part.split(b"@")[0]) for part in heard.split(b"+") if part] == (
            expected[1][cmd.step - 2] if cmd.step >= 2 else []
        ), cmd
    if name == "open":
        fb = talk.feedback[1][2]  # step 2: robot 0's broadcast for step 2, from the west, 1.5 m
        assert [(m.sender, m.distance, m.bearing, m.payload) for m in fb.inbox] == [  # type: ignore[union-attr]
            (0, 1.5, math.pi, b"0:2:1@1.50@0.00=1"),
            (2, 1.5, 0.0, b"2:2:1@1.50@3.14=1"),
        ]
    drops = [(e.step, e.robot, e.value) for e in talk.drops]
    if name == "limits":
        assert sorted((k, r) for k, r, size in drops if size > 100) == [(k, r) for k in (3, 6) for r in range(3)]
        assert sorted((k, r, n) for k, r, n in drops if n <= 100) == [(k, 1, 1.0) for k in (1, 2, 4, 5)]
    else:
        assert drops == []


@pytest.mark.usefixtures("chatter")
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_a_talking_swarm_in_process_and_over_zenoh_message_for_message(tmp_path: Path, variant: str) -> None:
    text, overrides, *_ = VARIANTS[variant]
    config = record(text, run_id=f"talk-{variant}", policy="chatter", overrides=overrides)
    inproc = runner.run(config, InProc(), tmp_path / "inproc.mcap")
    local = Talk(tmp_path / "inproc.mcap")
    check_variant(variant, local)
    zenoh = runner.run(config, Zenoh(), tmp_path / "zenoh.mcap")
    assert zenoh == inproc and zenoh.failed is None and zenoh.missed_deadlines == 0
    Talk(tmp_path / "zenoh.mcap").same_as(local)


@pytest.mark.usefixtures("chatter")
def test_a_talking_swarm_through_the_secure_router(tmp_path: Path) -> None:
    """Credentials and the ACL (docs/SECURITY.md): each robot puts only its own outbox (its command) and hears
    only its own feedback, and that is all a talking swarm needs: the secure run says what the open one says."""
    config = record(SCENARIO + COMMS, run_id="talk-secure", policy="chatter")
    inproc = runner.run(config, InProc(), tmp_path / "inproc.mcap")
    secure = runner.run(config, Zenoh(secure=True), tmp_path / "secure.mcap")
    assert secure == inproc and secure.failed is None and secure.missed_deadlines == 0
    talk = Talk(tmp_path / "secure.mcap")
    talk.same_as(Talk(tmp_path / "inproc.mcap"))
    check_variant("open", talk)


def test_no_comms_table_no_change(make_config: Callable[..., RunConfig], tmp_path: Path) -> None:
    """Off by default: a shipped scenario's feedback and commands carry no field of it."""
    config = make_config("sim2", robots=3, max_steps=5)
    assert scenario_of(config).comms is None
    runner.run(config, InProc(), tmp_path / "plain.mcap")
    talk = Talk(tmp_path / "plain.mcap")
    assert all(fb.inbox is msgspec.UNSET for fbs in talk.feedback.values() for fb in fbs)
    assert all(c.broadcast is msgspec.UNSET for cs in talk.commands.values() for c in cs)
