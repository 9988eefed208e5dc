"""Hostile input: random and malformed payloads on every key the world and an agent listen to.

Neither crashes; each logs and drops; the run's result is unchanged. Payloads
that happen to decode into a *well-formed* message a node would act on (a
plausible feedback for a robot, a world event ending the run) are spoofs, not
malformed input: keeping those off the bus is what `--secure` access control
is for (docs/SECURITY.md), so the corpus leaves them out and says so.
"""

from __future__ import annotations

import math

import msgpack
import pytest
from _attack import run_attacked
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.runner import InProc, run
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import DecodeError, decode, encode
from pvfh_swarm.protocol.messages import KINDS, PROTOCOL_VERSION, Answer, Command, Event, Feedback, Pose, Tick
from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, free_tcp_port

pytestmark = [pytest.mark.usefixtures("no_leftover_processes"), pytest.mark.timeout(300)]

wild = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.binary(max_size=20),
    st.booleans(),
    st.none(),
    st.lists(st.integers(min_value=-(2**63), max_value=2**63 - 1), max_size=5),
)
_MOVE_FIELDS = ["robot", "step", "x", "y", "heading", "move_heading", "distance", "avoid"]
field_names = st.sampled_from([*_MOVE_FIELDS, "name", "detail", "value", "contact", "live", "zzz"])


@st.composite
def mutated(draw: st.DrawFn) -> bytes:
    """A message-shaped map with random kinds, versions and field values."""
    m: dict[object, object] = {
        "v": draw(st.one_of(st.just(PROTOCOL_VERSION), wild)),
        "k": draw(st.one_of(st.sampled_from(sorted(KINDS)), st.text(max_size=8))),
    }
    m.update(draw(st.dictionaries(field_names, wild, max_size=9)))
    packed: bytes = msgpack.packb(m, use_bin_type=True)
    if draw(st.booleans()):
        packed = packed[: draw(st.integers(0, max(0, len(packed) - 1)))]
    return packed


@st.composite
def bad_valid(draw: st.DrawFn) -> bytes:
    """Real messages with one field out of its limits (unknown robot, NaN, huge numbers...)."""
    choice = draw(st.integers(0, 4))
    if choice == 0:
        return encode(_answer(robot=draw(st.integers(4, 2**31 - 1)), step=0))
    if choice == 1:
        return encode(_answer(robot=0, step=draw(st.integers(2**20, 2**31 - 1))))
    if choice == 2:
        raw = msgpack.unpackb(encode(_answer(robot=0, step=0)))
        raw[draw(st.sampled_from(["heading", "move_heading", "x"]))] = draw(st.sampled_from([math.nan, math.inf]))
        return msgpack.packb(raw)
    if choice == 3:  # protocol 3's command: not an answer
        return encode(Command(robot=0, step=1, heading=0.0, distance=1.0, avoid=False))
    return encode(Pose(robot=draw(st.integers(4, 2**31 - 1)), step=1, x=1e308, y=-1e308, heading=0.0))


def _answer(robot: int, step: int) -> Answer:
    return Answer(robot=robot, step=step, x=1.0, y=1.0, heading=0.0, move_heading=0.0, distance=1.0, avoid=False)


payloads = st.one_of(st.binary(max_size=300), mutated(), bad_valid())


def is_spoof(payload: bytes) -> bool:
    """A payload that is a well-formed message a node would act on (not malformed input)."""
    try:
        msg = decode(payload)
    except DecodeError:
        return False
    return isinstance(msg, Feedback) or (
        isinstance(msg, Event) and msg.name in ("run_finished", "run_failed", "robot_lost")
    )


@settings(
    max_examples=3,
    deadline=None,
    phases=[Phase.generate],
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(corpus=st.lists(payloads, min_size=30, max_size=60))
def test_fuzzed_run_is_unchanged(tmp_path_factory: pytest.TempPathFactory, corpus: list[bytes]) -> None:
    corpus = [p for p in corpus if not is_spoof(p)]
    tmp = tmp_path_factory.mktemp("fuzz")
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    run_id = "fuzz"
    s = RunConfig.from_scenario("sim2", run_id=run_id, policy="stress", seed=11, robots=4, max_steps=30)
    calm = run(s, InProc(), tmp / "calm.mcap")
    targets = [
        keys.pose(run_id, 0),  # world
        keys.command(run_id, 1),  # nobody's since protocol 4 (recorded only)
        keys.robot_event(run_id, 2),  # world
        keys.pose(run_id, 77),  # world, an unknown robot
        keys.contact(run_id, 0),  # agent 0
        keys.world_event(run_id),  # every agent
    ]
    sent = [0]

    def flood(bus: ZenohBus, _tick: Tick) -> bool:  # at the first tick, with the run going on
        for payload in corpus:
            for key in targets:
                bus.publish(key, payload)
                sent[0] += 1
        return True

    # Paced (0.05 s a step, which changes no outcome) so that the flood lands while the run goes on.
    r, _ = run_attacked(s.replace(step_period_s=0.05), flood, tmp / "f.mcap", endpoint)
    assert r.failed is None and r.missed_deadlines == 0
    assert (r.steps_run, r.final_coverage, r.robots_lost) == (calm.steps_run, calm.final_coverage, ())
    text = (tmp / "f.log").read_text()
    assert "Traceback" not in text
    # The flood arrived: it was sent, and the world dropped some of it on each of its own keys.
    assert sent[0] == len(corpus) * len(targets) > 0, "the flood never went out whole"
    for key in (keys.pose(run_id, 0), keys.pose(run_id, 77)):
        assert f"dropped message on {key}" in text, key
