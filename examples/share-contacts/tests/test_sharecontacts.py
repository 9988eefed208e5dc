"""The sharecontacts plugin's own tests: its wire format, its moves by hand, the contract, a talking run.

Run them with the plugin installed (`pip install -e examples/share-contacts`):
`pytest examples/share-contacts/tests`.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

from pvfh_sharecontacts import ShareConfig, ShareContacts, pack_points, unpack_points

from pvfh_swarm.orchestrator.log.reader import read_log
from pvfh_swarm.policy import Contact, Message, MetropolisWalk, RandomStream, RobotState, WalkConfig
from pvfh_swarm.protocol.codec import DecodeError, decode
from pvfh_swarm.protocol.messages import Answer, Feedback
from pvfh_swarm.testing import check_policy


def state(inbox: tuple[Message, ...] = ()) -> RobotState:
    return RobotState(0, 1, 5.0, 5.0, 0.0, 10.0, 10.0, inbox=inbox)


def test_points_travel_as_float32_pairs_and_foreign_bytes_are_ignored() -> None:
    assert unpack_points(pack_points([(1.5, 2.25), (3.0, -4.0)])) == [(1.5, 2.25), (3.0, -4.0)]
    assert len(pack_points([(0.0, 0.0)] * 8)) == 64  # 8 points: well under comms.max_payload's 256
    assert unpack_points(b"hello") == [] and unpack_points(b"") == []
    assert unpack_points(pack_points([(math.nan, 1.0), (1.0, 1.0)])) == [(1.0, 1.0)]


def test_a_contact_is_shared_and_a_reported_point_is_avoided() -> None:
    walk = MetropolisWalk(WalkConfig())
    talker = ShareContacts(walk, ShareConfig())
    hit = Contact(x=6.0, y=5.0, bearing=0.0, d_star=0.05, nx=-1.0, ny=0.0)
    move = talker.decide(state(), hit, RandomStream.for_robot(1, 0))
    assert move.avoid and unpack_points(move.broadcast or b"") == [(6.0, 5.0)]  # back-step, and tell the others
    # A listener that heard of a point 1 m east, with a clearance no move can keep: it heads due west.
    listener = ShareContacts(walk, ShareConfig(clearance_m=10.0, tries=0, share=0))
    heard = Message(sender=1, bearing_rad=0.0, distance_m=1.0, payload=move.broadcast or b"")
    away = listener.decide(state((heard,)), None, RandomStream.for_robot(1, 1))
    assert away.avoid and math.isclose(away.heading_rad, math.pi) and away.broadcast is None
    assert list(listener.known) == [(6.0, 5.0)]


def test_it_keeps_the_policy_contract() -> None:
    check_policy(ShareContacts)
    check_policy(ShareContacts, ShareConfig(share=0, tries=0), scenario="sec3", seeds=(3,))


def test_a_run_with_comms_carries_the_points(tmp_path: Path) -> None:
    """The README's command, in process: the robots' commands carry points, and their feedback delivers them."""
    argv = ["--policy", "sharecontacts", "--set", "comms.range_m=3.0", "--inproc", "--max-steps", "60"]
    cli = [sys.executable, "-m", "pvfh_swarm.orchestrator.cli", *argv, "--run-id", "share", "--out", str(tmp_path)]
    done = subprocess.run(cli, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    said = heard = 0
    for rec in read_log(tmp_path / "share.mcap").messages:
        try:
            msg = decode(rec.payload)
        except DecodeError:
            continue
        if isinstance(msg, Answer) and msg.broadcast:
            said += 1
            assert unpack_points(msg.broadcast)
        elif isinstance(msg, Feedback) and msg.inbox:
            heard += len(msg.inbox)
            assert all(m.distance <= 3.0 and unpack_points(m.payload) for m in msg.inbox)
    assert said and heard
