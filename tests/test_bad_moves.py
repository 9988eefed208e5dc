"""A policy's bad move is a loss with a reason: NaN, inf or beyond the limit loses the robot at that step, once.

A plugin (built and pip-installed into a folder only these commands see) answers like the walk until
step 4, then robot 0 returns a bad move. Before, the agent raised `EncodeError` outside the policy's
`try`: the robot missed every deadline (2 s a step over Zenoh, a traceback each), and was never lost.
"""

from __future__ import annotations

import json
import logging
import math
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_distributed import decoded
from test_plugins import _install

from pvfh_swarm.agent.brain import BadMoveError, RobotBrain, is_number, move_problem
from pvfh_swarm.agent.node import encode_answer
from pvfh_swarm.agent.walk import Move
from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.orchestrator.view.channels import LOG_WARNING, event_level
from pvfh_swarm.protocol import codec, keys
from pvfh_swarm.protocol.codec import EncodeError, encode
from pvfh_swarm.protocol.messages import Answer, Event, Feedback
from pvfh_swarm.protocol.transports.memory import InMemoryNetwork
from pvfh_swarm.world.node import WorldNode

BAD_AT_STEP = 4
_SIM2 = scenario_of(RunConfig.from_scenario("sim2", robots=4))
MODULE = f"""
import math
from dataclasses import dataclass
from typing import ClassVar, Literal

from pvfh_swarm.policy import Move, PolicyBase

BAD = {{"nan_heading": (math.nan, 1.0), "inf_distance": (1.0, math.inf), "far": (1.0, 1e9), "back": (1.0, -1.0)}}


@dataclass(frozen=True, slots=True)
class BadConfig:
    what: Literal["nan_heading", "inf_distance", "far", "back", "bad_event"] = "nan_heading"


class Bad(PolicyBase):
    name: ClassVar[str] = "badmove"
    Config: ClassVar[type[BadConfig]] = BadConfig

    def __init__(self, walk, config):
        super().__init__(walk)
        self.config = config

    def decide(self, state, contact, rng):
        self.bad = state.robot == 0 and state.step >= {BAD_AT_STEP}
        if self.bad and self.config.what in BAD:
            return Move(*BAD[self.config.what], avoid=True)
        return self.walk.explore(state, rng)

    def drain_events(self):  # an event the protocol does not know: the reply cannot be sent
        return [Unknown()] if self.bad and self.config.what == "bad_event" else []


class Unknown:
    name = "no_such_event"
    detail = ""
"""


@pytest.fixture(scope="module")
def bad_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    site = _install(
        tmp_path_factory.mktemp("bad"),
        "pvfh-badmove",
        {"pvfh_badmove/__init__.py": MODULE},
        {"badmove": "pvfh_badmove:Bad"},
    )
    return {**os.environ, "PYTHONPATH": str(site), "COLUMNS": "400"}


@pytest.mark.parametrize(
    ("move", "named"),
    [
        (Move(math.nan, 1.0), "heading_rad=nan"),
        (Move(-0.1, 1.0), "heading_rad=-0.1"),
        (Move(7.0, 1.0), "heading_rad=7.0"),
        (Move(1.0, math.inf), "distance_m=inf"),
        (Move(1.0, -1.0), "distance_m=-1.0"),
        (Move(1.0, 1e9), "distance_m=1000000000.0, not a finite number in [0, 56.569] m"),
        (Move(1.0, 1.0, avoid=1), "avoid=1, not a bool"),  # type: ignore[arg-type]
        (Move(True, 1.0), "heading_rad=True, not a finite number"),  # msgpack's true, not a number
        (Move(1.0, False), "distance_m=False, not a finite number"),
        ((1.0, 2.0), "tuple (1.0, 2.0), not a Move"),
    ],
)
def test_a_move_outside_the_contract_is_named(move: object, named: str) -> None:
    problem = move_problem(move, math.hypot(40.0, 40.0))
    assert problem is not None and named in problem
    assert move_problem(Move(0.0, 0.0), 1.0) is None and move_problem(Move(6.28, 1.0), 1.0) is None


class _FloatClaimingBool(float):
    """A float whose `__class__` says bool (as a mock's or a proxy's may): `isinstance` believes it."""

    @property  # type: ignore[misc]
    def __class__(self) -> type:  # type: ignore[override]
        return bool


def test_what_a_number_is_does_not_depend_on_how_fast_it_is_asked() -> None:
    """`is_number` is `isinstance(v, int | float) and not isinstance(v, bool)` for every kind of value."""
    from unittest import mock

    class IntSub(int):
        pass

    values: list[object] = [1.5, -0.0, math.nan, 3, True, False, IntSub(2), np.float64(1.0), np.float32(1.0)]
    values += [np.int64(2), np.bool_(True), "1.0", None, b"1", complex(1, 0), _FloatClaimingBool(1.5)]
    values += [mock.Mock(spec=bool), mock.MagicMock(spec=float), mock.Mock()]
    for value in values:
        assert is_number(value) == (isinstance(value, int | float) and not isinstance(value, bool)), value
    assert move_problem(Move(_FloatClaimingBool(1.5), 0.1), 28.0) is not None


_NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=0.0, max_value=7.0),
    st.integers(min_value=-3, max_value=8),
    st.booleans(),
    st.floats(min_value=0.0, max_value=7.0).map(np.float64),
    st.floats(min_value=0.0, max_value=7.0).map(np.float32),
)


@settings(max_examples=400, deadline=None)
@given(
    heading=_NUMBERS,
    distance=_NUMBERS,
    avoid=st.one_of(st.booleans(), st.integers(0, 1)),
    at=st.tuples(st.floats(-1e300, 1e300), st.floats(-1e300, 1e300), st.floats(-1e300, 1e300)),
    step=st.integers(0, 2**31 - 2),
)
def test_an_answer_sent_without_the_self_check_is_one_the_world_decodes(
    heading: object, distance: object, avoid: object, at: tuple[float, float, float], step: int
) -> None:
    """The agent sends its answer with `encode_prechecked`: whatever the brain lets through must decode."""
    brain = RobotBrain(3, "none", _SIM2, 1)
    brain.policy.decide = lambda state, contact, rng: Move(heading, distance, avoid=avoid)  # type: ignore[arg-type, method-assign]
    x, y, h = at
    sent = Feedback(robot=3, step=step, x=x, y=y, heading=h, centre_x=y, centre_y=x, executed=True, contact=None)
    fb = codec.FEEDBACK.decode(encode(sent))  # what the node hands the brain: the feedback as decoded
    try:
        reply = brain.on_feedback(fb)
    except BadMoveError:
        return
    payload = encode_answer(reply.answer)  # as the node sends it
    assert codec.ANSWER.decode(payload) == reply.answer  # the world's check of it
    assert encode(reply.answer) == payload  # and encode's own check passes on the same bytes


class _LyingFloat(float):
    """A float that encodes as NaN (msgspec encodes a float subclass through its `tolist`)."""

    def tolist(self) -> float:
        return math.nan


class _BelowZero(float):
    """A float subclass that tells a range check it is in range."""

    def __ge__(self, other: object) -> bool:
        return True

    def __le__(self, other: object) -> bool:
        return True

    def tolist(self) -> float:
        return float(self)


class _LongBytes(bytes):
    """One byte long to `len`, 2,000 to the encoder."""

    def tolist(self) -> bytes:
        return b"x" * 2000


@pytest.mark.parametrize(
    "answer",
    [
        Answer(robot=0, step=1, x=0.0, y=0.0, heading=0.0, move_heading=1.0, distance=_LyingFloat(2.0), avoid=True),
        Answer(robot=0, step=1, x=0.0, y=0.0, heading=0.0, move_heading=_LyingFloat(1.0), distance=1.0, avoid=True),
        Answer(robot=0, step=1, x=0.0, y=0.0, heading=0.0, move_heading=1.0, distance=_BelowZero(-1.0), avoid=True),
        Answer(
            robot=0, step=1, x=0.0, y=0.0, heading=0.0, move_heading=1.0, distance=1.0, avoid=True,
            broadcast=_LongBytes(b"a"),
        ),
    ],
    ids=["distance-encodes-nan", "heading-encodes-nan", "distance-lies-to-the-check", "broadcast-lies-to-len"],
)  # fmt: skip
def test_a_value_that_is_not_a_plain_one_is_sent_only_after_encodes_own_check(answer: Answer) -> None:
    """What the contract's check cannot vouch for (a subclass that lies) fails at the sender, as before."""
    with pytest.raises(EncodeError):
        encode_answer(answer)


def test_the_brain_raises_naming_the_policy_the_value_and_the_step(make_config: Callable[..., RunConfig]) -> None:
    brain = RobotBrain(0, "pvfh", scenario_of(make_config("sim1")), 1)
    brain.policy.decide = lambda state, contact, rng: Move(math.nan, 1.0)  # type: ignore[method-assign]
    fb = Feedback(
        robot=0, step=2, x=10.0, y=10.0, heading=0.0, centre_x=10.0, centre_y=10.0, executed=True, contact=None
    )
    with pytest.raises(BadMoveError, match=r"policy pvfh returned heading_rad=nan, .* for step 3"):
        brain.on_feedback(fb)


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.parametrize("what", ["nan_heading", "inf_distance", "far", "back"])
@pytest.mark.parametrize("transport", ["inproc", "zenoh"])
def test_a_bad_move_loses_the_robot_at_that_step_once_naming_policy_and_value(
    tmp_path: Path, bad_env: dict[str, str], what: str, transport: str
) -> None:
    argv = [sys.executable, "-m", "pvfh_swarm.orchestrator.cli", "--scenario", "sim2", "--robots", "3"]
    argv += ["--policy", "badmove", "--set", f"badmove.what={what}", "--max-steps", "12", "--json"]
    argv += [
        "--out",
        str(tmp_path),
        "--run-id",
        f"bad-{what.replace('_', '-')}",
        *(["--inproc"] * (transport == "inproc")),
    ]
    # Bounded: before, every step after the bad move waited out the 2 s deadline over Zenoh.
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120, env=bad_env, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    row = json.loads(done.stdout.strip().splitlines()[-1])
    assert (row["steps_run"], row["robots_lost"], row["missed_deadlines"], row["failed"]) == (12, [0], 0, None)
    world = keys.world_event(row["run_id"])
    evs = [(t, m) for t, m in decoded(Path(row["log"])) if isinstance(m, Event)]
    lost = [m for t, m in evs if t == world and m.name == "robot_lost"]
    assert [(m.robot, m.step) for m in lost] == [(0, BAD_AT_STEP - 1)], lost
    detail = lost[0].detail
    value = {"nan_heading": "heading_rad=nan", "inf_distance": "distance_m=inf", "far": "distance_m=1000000000.0"}
    assert detail.startswith("bad move: policy badmove returned ") and value.get(what, "distance_m=-1.0") in detail
    assert not [m for t, m in evs if t == world and m.name == "deadline_missed"]
    log_text = Path(row["log"]).with_suffix(".log").read_text() if transport == "zenoh" else done.stderr
    assert log_text.count("Traceback") == 0 and log_text.count("EncodeError") == 0


def test_the_world_refuses_an_out_of_range_command_visibly_and_a_flood_is_one_line_per_interval(
    caplog: pytest.LogCaptureFixture, make_config: Callable[..., RunConfig]
) -> None:
    """A command of 1e9 m (an agent without the check, or a hostile one): a warning and an event, never silent."""
    net = InMemoryNetwork(virtual_time=True)
    world_bus, hostile = net.bus(), net.bus()
    world = WorldNode(world_bus, make_config("sim2", robots=2, run_id="far"))
    seen: list[Event] = []
    hostile.subscribe(keys.world_event("far"), lambda key, payload: seen.append(codec.EVENT.decode(payload)))
    world.open()
    far = encode(Answer(robot=0, step=0, x=1.0, y=1.0, heading=0.0, move_heading=0.0, distance=1e9, avoid=False))
    with caplog.at_level(logging.INFO, logger="pvfh_swarm.world"):
        for _ in range(1000):
            hostile.publish(keys.pose("far", 0), far)
        net.run(max_virtual_s=0.1)
    dropped = [e for e in seen if e.name == "message_dropped"]
    assert dropped and "command distance 1000000000.0 m outside [0, " in dropped[0].detail
    assert event_level("message_dropped") == LOG_WARNING
    lines = [r for r in caplog.records if "dropped message" in r.getMessage()]
    assert lines and all(r.levelno == logging.WARNING for r in lines)
    assert len(lines) <= 10 and world.dropped == 1000  # all counted, ten written in this interval
    world.close()
    world_bus.close()
    hostile.close()


@pytest.mark.usefixtures("no_leftover_processes")
def test_a_reply_that_cannot_be_sent_is_a_loss_naming_the_policy(tmp_path: Path, bad_env: dict[str, str]) -> None:
    """A policy event of a name the protocol refuses: before, an EncodeError outside the policy's try."""
    argv = [sys.executable, "-m", "pvfh_swarm.orchestrator.cli", "--scenario", "sim2", "--robots", "3", "--inproc"]
    argv += ["--policy", "badmove", "--set", "badmove.what=bad_event", "--max-steps", "8", "--json"]
    done = subprocess.run([*argv, "--out", str(tmp_path)], capture_output=True, text=True, timeout=120, env=bad_env)
    assert done.returncode == 0, done.stderr[-3000:]
    row = json.loads(done.stdout.strip().splitlines()[-1])
    assert (row["robots_lost"], row["missed_deadlines"]) == ([0], 0)
    world = keys.world_event(row["run_id"])
    lost = [m for t, m in decoded(Path(row["log"])) if t == world and isinstance(m, Event) and m.name == "robot_lost"]
    assert [(m.robot, m.step) for m in lost] == [(0, BAD_AT_STEP - 1)]
    assert lost[0].detail == "bad move: policy badmove emitted an event named 'no_such_event', not one of EVENT_NAMES"
