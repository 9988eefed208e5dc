"""Authentication and access control (`protocol.transports.security`) over real Zenoh sessions.

The router is a real Zenoh router (the world's, in-process here or a `pvfh-world`
process), the clients real Zenoh clients on 127.0.0.1. Negative cases never
rest on a bare sleep: the forbidden message is sent first, then an allowed one
on the same link; once the allowed one has arrived, the forbidden one would
have arrived before it (one link, one priority lane, in order).
"""

from __future__ import annotations

import json
import os
import re
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.bus import query_wait
from pvfh_swarm.protocol.codec import encode
from pvfh_swarm.protocol.messages import Answer
from pvfh_swarm.protocol.transports import security
from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, free_tcp_port, zenoh_config

pytestmark = [pytest.mark.usefixtures("no_leftover_processes"), pytest.mark.timeout(120)]

RUN = "sec"
ROBOTS = (0, 1)
WAIT_S = 10.0
ROOT = Path(__file__).resolve().parents[1]


class Inbox:
    """What a subscriber or token watcher got, with a bounded wait on a condition."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self._cond = threading.Condition()

    def add(self, key: str, payload: bytes = b"") -> None:
        with self._cond:
            self.items.append((key, payload))
            self._cond.notify_all()

    def wait_for(self, what: Callable[[list[tuple[str, bytes]]], bool], timeout_s: float = WAIT_S) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not what(self.items):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def keys(self) -> list[str]:
        with self._cond:
            return [k for k, _ in self.items]


def has(key: str, payload: bytes | None = None) -> Callable[[list[tuple[str, bytes]]], bool]:
    return lambda items: any(k == key and (payload is None or p == payload) for k, p in items)


def until_heard(send: Callable[[bytes], None], inbox: Inbox, key: str) -> None:
    """Send probes on `key` until `inbox` gets one (instead of sleeping a while and hoping).

    Once a probe has crossed, the sender knows of the receiver's subscription and of
    every declaration made before it on the same links (writer-side filtering would
    otherwise drop a message before it reaches the ACL, and a negative test would
    pass without testing anything).
    """
    for i in range(200):
        probe = b"probe-%d" % i
        send(probe)
        if inbox.wait_for(has(key, probe), 0.1):
            return
    raise AssertionError(f"no probe on {key} arrived in 200 tries")


def probes(items: list[tuple[str, bytes]]) -> list[tuple[str, bytes]]:
    return [(k, p) for k, p in items if not p.startswith(b"probe-")]


class SecureRouter:
    """A router with the run's auth dictionary and ACL (what `pvfh-world --secure` opens)."""

    def __init__(self, tmp: Path, *, acl: bool = True) -> None:
        self.creds = security.generate_credentials(tmp / "creds", ROBOTS)
        self.endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        extra = security.router_security_config(RUN, ROBOTS, self.creds.dictionary_file)
        if not acl:
            extra["access_control"] = json.dumps({"enabled": False})
        self.bus = ZenohBus(zenoh_config("router", listen=[self.endpoint], extra_json5=extra))
        self.clients: list[ZenohBus] = []

    def client(self, user: str, password: str | None = None) -> ZenohBus:
        """A client logged in as `user` (with its own password unless `password` is given)."""
        if password is None:
            extra = security.client_security_config(user, self.creds.password_file(user))
        else:
            extra = {
                "transport/auth/usrpwd/user": json.dumps(user),
                "transport/auth/usrpwd/password": json.dumps(password),
            }
        bus = ZenohBus(zenoh_config("client", connect=[self.endpoint], extra_json5=extra))
        self.clients.append(bus)
        return bus

    def close(self) -> None:
        for c in self.clients:
            c.close()
        self.bus.close()


@pytest.fixture
def router(tmp_path: Path) -> Iterator[SecureRouter]:
    r = SecureRouter(tmp_path)
    try:
        yield r
    finally:
        r.close()


# -- files ----------------------------------------------------------------------------


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_generated_credentials_are_private_and_stable(tmp_path: Path) -> None:
    creds = security.generate_credentials(tmp_path / "c", [0, 1, 2])
    assert mode(creds.directory) == 0o700
    assert set(creds.users) == {"robot0", "robot1", "robot2", security.RECORDER_USER, security.VIEWER_USER}
    files = [creds.dictionary_file, *creds.users.values(), *(creds.client_config_file(u) for u in creds.users)]
    for f in files:
        assert mode(f) == 0o600, f
    lines = creds.dictionary_file.read_text().splitlines()
    assert len(lines) == 5
    pw = {u: security.read_password(p) for u, p in creds.users.items()}
    assert len(set(pw.values())) == 5 and all(len(p) >= 32 for p in pw.values())
    assert f"robot1:{pw['robot1']}" in lines
    # Again, with one more robot: existing passwords are kept (an operator may have handed them out).
    again = security.generate_credentials(tmp_path / "c", [0, 1, 2, 3])
    assert {u: security.read_password(p) for u, p in again.users.items() if u in pw} == pw
    assert len(again.dictionary_file.read_text().splitlines()) == 6
    loaded = security.load_credentials(tmp_path / "c")
    assert set(loaded.users) == set(again.users)
    # The client config is a valid Zenoh config holding the credentials.
    conf = zenoh.Config.from_file(str(creds.client_config_file("robot2")))
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "robot2"


def test_password_file_readable_by_others_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "board.password"
    p.write_text("s3cret-pass\n")
    os.chmod(p, 0o644)
    with pytest.raises(security.CredentialError, match="chmod 600"):
        security.read_password(p)
    with pytest.raises(security.CredentialError, match="chmod 600"):
        security.client_security_config("robot3", p)
    os.chmod(p, 0o600)
    assert security.read_password(p) == "s3cret-pass"
    p.write_text("a:b\n")
    with pytest.raises(security.CredentialError):
        security.read_password(p)


def test_a_password_file_not_utf8_or_out_of_reach_is_refused_naming_it(tmp_path: Path) -> None:
    """Bytes that are not UTF-8 (UnicodeDecodeError: 'utf-8' codec can't decode byte 0xff, no file named) and
    a symlink loop (a bare OSError) are CredentialErrors naming the file, as the agent prints them."""
    p = tmp_path / "board.password"
    p.write_bytes(b"\xff\xfe\n")
    os.chmod(p, 0o600)
    with pytest.raises(security.CredentialError, match=f"^{re.escape(str(p))}: a password may .* is UTF-8 text$"):
        security.read_password(p)
    loop = tmp_path / "loop.password"
    loop.symlink_to(loop)
    with pytest.raises(security.CredentialError, match=f"^{re.escape(str(loop))}: Too many levels of symbolic links$"):
        security.read_password(loop)


def test_access_control_is_default_deny_and_consistent() -> None:
    acl = security.access_control(RUN, [0, 1, 2])
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}  # type: ignore[attr-defined]
    subjects = {s["id"]: s for s in acl["subjects"]}  # type: ignore[attr-defined]
    assert len(rules) == len(acl["rules"])  # type: ignore[arg-type]  # unique ids
    for policy in acl["policies"]:  # type: ignore[attr-defined]
        assert set(policy["rules"]) <= set(rules) and set(policy["subjects"]) <= set(subjects)
    assert all(r["permission"] == "allow" for r in rules.values())
    # Robot 1's ingress puts are exactly its own two keys (protocol 4: its answers on pose, no cmd).
    assert rules["robot1-put"]["key_exprs"] == [keys.pose(RUN, 1), keys.robot_event(RUN, 1)]
    assert rules["robot1-token"]["key_exprs"] == [keys.alive_robot(RUN, 1)]
    # The settings render as one JSON5 document Zenoh accepts.
    text = security.settings_json5({"access_control": json.dumps(acl)})
    conf = zenoh.Config.from_json5(text)
    assert json.loads(conf.get_json("access_control/enabled")) is True


# -- authentication --------------------------------------------------------------------


def test_right_credentials_connect(router: SecureRouter) -> None:
    bus = router.client("robot0")
    assert bus.session.info.routers_zid()


@pytest.mark.parametrize(
    ("user", "password"),
    [("robot0", "wrong-password"), ("intruder", "whatever"), ("robot0", "")],
    ids=["wrong-password", "unknown-user", "empty-password"],
)
def test_bad_credentials_are_refused(router: SecureRouter, user: str, password: str) -> None:
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        router.client(user, password)


def test_no_credentials_are_refused(router: SecureRouter) -> None:
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        ZenohBus(zenoh_config("client", connect=[router.endpoint]))


def test_other_users_password_is_refused(router: SecureRouter) -> None:
    other = security.read_password(router.creds.password_file("robot1"))
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        router.client("robot0", other)


# -- access control --------------------------------------------------------------------


def test_robot_cannot_publish_on_another_robots_keys(router: SecureRouter) -> None:
    got = Inbox()
    router.bus.subscribe(keys.everything(RUN), got.add)
    robot0 = router.client("robot0")
    until_heard(lambda p: robot0.publish(keys.pose(RUN, 0), p), got, keys.pose(RUN, 0))
    forbidden = [
        keys.pose(RUN, 1),
        keys.command(RUN, 1),
        keys.command(RUN, 0),  # its own of protocol 3: nothing puts there since 4
        keys.robot_event(RUN, 1),
        keys.contact(RUN, 0),  # only the world sends feedback
        keys.world_event(RUN),
        keys.tick(RUN),
        keys.orchestrator_event(RUN),  # only the recorder's user says that a robot's process ended
    ]
    for round_ in range(3):
        for key in forbidden:
            robot0.publish(key, b"spoof")
        robot0.publish(keys.pose(RUN, 0), b"own-%d" % round_)
        assert got.wait_for(has(keys.pose(RUN, 0), b"own-%d" % round_)), got.keys()
    robot0.publish(keys.robot_event(RUN, 0), b"ev")
    assert got.wait_for(has(keys.robot_event(RUN, 0), b"ev")), got.keys()
    assert not [k for k, p in got.items if p == b"spoof"], got.items


def test_control_without_acl_the_spoof_is_delivered(tmp_path: Path) -> None:
    """The method above does detect a spoof: with auth but no ACL, robot 0 can write robot 1's pose."""
    router = SecureRouter(tmp_path, acl=False)
    try:
        got = Inbox()
        router.bus.subscribe(keys.everything(RUN), got.add)
        robot0 = router.client("robot0")
        until_heard(lambda p: robot0.publish(keys.pose(RUN, 0), p), got, keys.pose(RUN, 0))
        robot0.publish(keys.pose(RUN, 1), b"spoof")
        robot0.publish(keys.pose(RUN, 0), b"own")
        assert got.wait_for(has(keys.pose(RUN, 0), b"own"))
        assert probes(got.items)[0] == (keys.pose(RUN, 1), b"spoof")
    finally:
        router.close()


def test_robot_cannot_declare_another_robots_token(router: SecureRouter) -> None:
    joined = Inbox()
    router.bus.watch_tokens(keys.alive_all(RUN), joined.add, lambda key: None)
    robot0 = router.client("robot0")
    robot0.declare_token(keys.alive_robot(RUN, 1))
    robot0.declare_token(keys.alive_world(RUN))
    robot0.declare_token(keys.alive_recorder(RUN))
    robot0.declare_token(keys.alive_robot(RUN, 0))
    assert joined.wait_for(has(keys.alive_robot(RUN, 0)))
    # Tokens travel in declaration order on the one link: the forbidden ones came first.
    assert joined.keys() == [keys.alive_robot(RUN, 0)]


def test_robot_cannot_eavesdrop_on_another_robot(router: SecureRouter) -> None:
    robot0 = router.client("robot0")
    got = Inbox()
    robot0.subscribe(keys.contact(RUN, 1), got.add)
    robot0.subscribe(keys.all_poses(RUN), got.add)
    robot0.subscribe(keys.contact(RUN, 0), got.add)
    # The declarations reach the router: the last one has once a probe for it arrives.
    until_heard(lambda p: router.bus.publish(keys.contact(RUN, 0), p), got, keys.contact(RUN, 0))
    for i in range(3):
        router.bus.publish(keys.contact(RUN, 1), b"for-1")
        router.bus.publish(keys.pose(RUN, 1), b"pose-1")
        router.bus.publish(keys.contact(RUN, 0), b"for-0-%d" % i)
        assert got.wait_for(has(keys.contact(RUN, 0), b"for-0-%d" % i)), got.items
    assert [k for k, _ in probes(got.items)] == [keys.contact(RUN, 0)] * 3
    assert {k for k, _ in got.items} == {keys.contact(RUN, 0)}


def _outbox_probe(router: SecureRouter) -> tuple[ZenohBus, ZenohBus, Inbox, Inbox]:
    """Robot 1 talking on its own outbox (its pose key: its answers) as the world hears it; robot 0 listening in."""
    world = Inbox()
    router.bus.subscribe(keys.all_poses(RUN), world.add)
    robot0, robot1 = router.client("robot0"), router.client("robot1")
    eaves = Inbox()
    robot0.subscribe(keys.pose(RUN, 1), eaves.add)  # another robot's outbox: hear it out of range
    robot0.subscribe(keys.all_poses(RUN), eaves.add)
    robot0.subscribe(keys.contact(RUN, 0), eaves.add)  # its own inbox (its feedback), declared last
    until_heard(lambda p: router.bus.publish(keys.contact(RUN, 0), p), eaves, keys.contact(RUN, 0))
    until_heard(lambda p: robot1.publish(keys.pose(RUN, 1), p), world, keys.pose(RUN, 1))
    return robot0, robot1, world, eaves


def _said(robot: int, payload: bytes) -> bytes:
    move = {"move_heading": 0.0, "distance": 0.0, "avoid": True, "broadcast": payload}
    return encode(Answer(robot=robot, step=0, x=1.0, y=1.0, heading=0.0, **move))


def test_robot_puts_only_its_own_outbox_and_hears_only_its_own_inbox(router: SecureRouter) -> None:
    """Robot-to-robot messages ride in a robot's answer (docs/SECURITY.md): robot 1's credentials cannot put a
    broadcast on robot 0's pose key (speak as robot 0), and robot 0's cannot subscribe to robot 1's (hear it
    whatever the range); messages reach a robot only in its own feedback, from the world."""
    _, robot1, world, eaves = _outbox_probe(router)
    for i in range(3):
        robot1.publish(keys.pose(RUN, 0), _said(0, b"spoof"))  # robot 0's outbox
        robot1.publish(keys.pose(RUN, 1), _said(1, b"mine-%d" % i))
        assert world.wait_for(has(keys.pose(RUN, 1), _said(1, b"mine-%d" % i))), world.keys()
        router.bus.publish(keys.contact(RUN, 0), b"after-%d" % i)  # the world's own feedback to robot 0, later
        assert eaves.wait_for(has(keys.contact(RUN, 0), b"after-%d" % i)), eaves.items
    assert not [k for k, _ in world.items if k == keys.pose(RUN, 0)], world.items
    assert {k for k, _ in eaves.items} == {keys.contact(RUN, 0)}, eaves.items


def test_control_without_acl_a_robot_hears_anothers_outbox(tmp_path: Path) -> None:
    """The method above does detect eavesdropping and spoofing: with auth but no ACL, both get through."""
    router = SecureRouter(tmp_path, acl=False)
    try:
        _, robot1, world, eaves = _outbox_probe(router)
        robot1.publish(keys.pose(RUN, 0), _said(0, b"spoof"))
        robot1.publish(keys.pose(RUN, 1), _said(1, b"mine"))
        assert world.wait_for(has(keys.pose(RUN, 1), _said(1, b"mine")))
        assert world.wait_for(has(keys.pose(RUN, 0), _said(0, b"spoof")))
        assert eaves.wait_for(has(keys.pose(RUN, 1), _said(1, b"mine")))
    finally:
        router.close()


def test_robot_gets_what_an_agent_needs(router: SecureRouter) -> None:
    router.bus.serve(keys.run_info(RUN), lambda: b"run-info")
    router.bus.declare_token(keys.alive_world(RUN))
    robot1 = router.client("robot1")
    world = Inbox()
    robot1.watch_tokens(keys.alive_world(RUN), world.add, lambda key: None)
    assert query_wait(robot1, keys.run_info(RUN), WAIT_S) == b"run-info"
    assert world.wait_for(has(keys.alive_world(RUN)))
    got = Inbox()
    robot1.subscribe(keys.world_event(RUN), got.add)
    until_heard(lambda p: router.bus.publish(keys.world_event(RUN), p), got, keys.world_event(RUN))
    router.bus.publish(keys.world_event(RUN), b"ev")
    assert got.wait_for(has(keys.world_event(RUN), b"ev"))
    # Another run's keys are not its business.
    other, later = Inbox(), Inbox()
    robot1.subscribe("pvfh/other/world/event", other.add)
    robot1.subscribe(keys.world_event(RUN), later.add)  # declared after it: heard, so is the other
    until_heard(lambda p: router.bus.publish(keys.world_event(RUN), p), later, keys.world_event(RUN))
    router.bus.publish("pvfh/other/world/event", b"x")
    router.bus.publish(keys.world_event(RUN), b"ev2")
    assert got.wait_for(has(keys.world_event(RUN), b"ev2"))
    assert other.items == []


def test_recorder_hears_everything_but_cannot_publish(router: SecureRouter) -> None:
    recorder = router.client(security.RECORDER_USER)
    rec = Inbox()
    recorder.subscribe(keys.everything(RUN), rec.add)
    world_side = Inbox()
    router.bus.subscribe(keys.everything(RUN), world_side.add)
    robot0 = router.client("robot0")
    # The router's subscription reaches the recorder before the router's later probe does.
    until_heard(lambda p: router.bus.publish(keys.tick(RUN), p), rec, keys.tick(RUN))
    until_heard(lambda p: robot0.publish(keys.pose(RUN, 0), p), world_side, keys.pose(RUN, 0))
    recorder.publish(keys.command(RUN, 0), b"recorder-spoof")
    recorder.publish(keys.world_event(RUN), b"recorder-spoof")
    robot0.publish(keys.pose(RUN, 0), b"p")
    router.bus.publish(keys.tick(RUN), b"t")
    assert rec.wait_for(has(keys.pose(RUN, 0), b"p")) and rec.wait_for(has(keys.tick(RUN), b"t"))
    recorder.publish(keys.pose(RUN, 0), b"recorder-spoof")
    recorder.declare_token(keys.alive_recorder(RUN))  # allowed: its own token, after the spoofs
    tokens = Inbox()
    router.bus.watch_tokens(keys.alive_recorder(RUN), tokens.add, lambda key: None)
    assert tokens.wait_for(has(keys.alive_recorder(RUN)))
    assert not [k for k, p in world_side.items if p == b"recorder-spoof"]


def test_viewer_hears_everything_and_says_nothing(router: SecureRouter) -> None:
    """The viewer's password goes to a viewing machine: with it one may listen, never drop a robot.

    A `robot_exited` on `orchestrator/event` loses that robot at once, and the world
    waits for the recorder's token; the viewer's user may do neither, nor put
    anything else, and the recorder's `robot_exited`, sent after the viewer's, arrives:
    the world side was listening. (A client learns only of the subscriptions the ACL
    lets it see, the world's exact one on `orchestrator/event` for the recorder, none
    for the viewer, and sends a put only towards those: the ingress rules behind that
    are held by `test_only_the_recorder_among_observers_may_send`.)
    """
    viewer = router.client(security.VIEWER_USER)
    heard = Inbox()
    viewer.subscribe(keys.everything(RUN), heard.add)
    world_side = Inbox()
    router.bus.subscribe(keys.everything(RUN), world_side.add)
    router.bus.subscribe(keys.orchestrator_event(RUN), lambda key, payload: None)  # as the world does
    until_heard(lambda p: router.bus.publish(keys.tick(RUN), p), heard, keys.tick(RUN))
    robot0 = router.client("robot0")
    until_heard(lambda p: robot0.publish(keys.pose(RUN, 0), p), world_side, keys.pose(RUN, 0))
    assert heard.wait_for(has(keys.pose(RUN, 0)))
    recorder = router.client(security.RECORDER_USER)
    until_heard(lambda p: recorder.publish(keys.orchestrator_event(RUN), p), world_side, keys.orchestrator_event(RUN))
    spoofed = [keys.orchestrator_event(RUN), keys.world_event(RUN), keys.pose(RUN, 0), keys.tick(RUN)]
    for key in spoofed:
        viewer.publish(key, b"viewer-spoof")
        viewer.session.put(key, b"viewer-spoof")
    viewer.declare_token(keys.alive_recorder(RUN))
    viewer.declare_token(f"{keys.ROOT}/{RUN}/alive/{security.VIEWER_USER}")
    recorder.session.put(keys.orchestrator_event(RUN), b"after")
    assert world_side.wait_for(has(keys.orchestrator_event(RUN), b"after"))
    tokens = Inbox()
    router.bus.watch_tokens(keys.everything(RUN), tokens.add, lambda key: None)
    robot0.declare_token(keys.alive_robot(RUN, 0))
    assert tokens.wait_for(has(keys.alive_robot(RUN, 0)))
    assert not [k for k, p in world_side.items if p == b"viewer-spoof"]
    assert tokens.keys() == [keys.alive_robot(RUN, 0)]


def test_only_the_recorder_among_observers_may_send() -> None:
    """Rule by rule: the viewer's ingress is listening only; the recorder's adds its token and its events."""
    rules = {r["id"]: r for r in security.access_control(RUN, [0])["rules"]}  # type: ignore[attr-defined]
    ingress = {
        user: {m for r in rules.values() if r["id"].startswith(f"{user}-") and r["flows"] == ["ingress"]
               for m in r["messages"]}
        for user in security.OBSERVERS
    }  # fmt: skip
    listening = {"declare_subscriber", "declare_liveliness_subscriber", "query", "liveliness_query"}
    assert ingress[security.VIEWER_USER] == listening
    assert ingress[security.RECORDER_USER] == listening | {"put", "liveliness_token"}
    assert rules["recorder-put"]["key_exprs"] == [keys.orchestrator_event(RUN)]


# -- processes --------------------------------------------------------------------------


def start(argv: list[str]) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        argv, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def stop_all(procs: list[subprocess.Popen[str]]) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=10)


def secure_world(tmp: Path, robots: int, *extra: str) -> tuple[list[str], security.Credentials, str]:
    """The argv of a `pvfh-world` whose router enforces the run's credentials and ACL (via --config)."""
    creds = security.generate_credentials(tmp / "creds", range(robots))
    conf = tmp / "world.json5"
    conf.write_text(security.settings_json5(security.router_security_config(RUN, range(robots), creds.dictionary_file)))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    argv = [
        sys.executable,
        "-m",
        "pvfh_swarm.world.cli",
        "--run-id",
        RUN,
        "--robots",
        str(robots),
        "--listen",
        endpoint,
    ]
    return [*argv, "--config", str(conf), *extra], creds, endpoint


def agent_argv(robot: int, endpoint: str, config: Path, *more: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "pvfh_swarm.agent.cli",
        "--id",
        str(robot),
        "--connect",
        endpoint,
        "--run-id",
        RUN,
        "--config",
        str(config),
        "--join-timeout",
        "20",
        *more,
    ]


def wait_line(proc: subprocess.Popen[str], needle: str, timeout_s: float = 30.0) -> None:
    """Read `proc`'s stderr until a line contains `needle` (bounded by a watchdog kill)."""
    timer = threading.Timer(timeout_s, proc.kill)
    timer.start()
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            if needle in line:
                return
        raise AssertionError(f"{needle!r} never appeared (exit {proc.poll()})")
    finally:
        timer.cancel()


def test_secure_run_with_agent_processes(tmp_path: Path) -> None:
    """A whole run through an authenticating, access-controlled world; the robots are processes."""
    argv, creds, endpoint = secure_world(tmp_path, 2, "--max-steps", "40")
    procs = [start(argv)]
    try:
        wait_line(procs[0], "waiting for robots")
        for r in range(2):
            procs.append(start(agent_argv(r, endpoint, creds.client_config_file(security.robot_user(r)))))
        out, err = procs[0].communicate(timeout=60)
        assert procs[0].returncode == 0, err
        result = json.loads(out.strip().splitlines()[-1])
        assert result["steps_run"] == 40 and result["failed"] is None and result["missed_deadlines"] == 0
        assert "dropped" not in err
        for p in procs[1:]:
            p.wait(timeout=20)
            assert p.returncode == 0
    finally:
        stop_all(procs)


def test_agent_process_with_wrong_password_cannot_join(tmp_path: Path) -> None:
    argv, _, endpoint = secure_world(tmp_path, 1, "--join-timeout", "30")
    bad = tmp_path / "bad.json5"
    bad.write_text(security.client_config_json5("robot0", "not-the-password"))
    procs = [start(argv)]
    try:
        wait_line(procs[0], "waiting for robots")
        procs.append(start(agent_argv(0, endpoint, bad, "--connect-timeout", "1")))  # refused: no retry helps
        _, err = procs[1].communicate(timeout=30)
        assert procs[1].returncode == 2 and "cannot connect" in err
        # Zenoh's own message is "Timeout!": the agent says which user tried and that it may have been refused.
        assert "as user robot0 (no router answered, or it refused the password)" in err, err
        assert procs[0].poll() is None  # the world still waits
    finally:
        stop_all(procs)


def test_agent_process_impersonating_another_robot_never_joins(tmp_path: Path) -> None:
    """Robot 0's credentials with `--id 1`: the world never sees robot 1; robot 0's own agent joins.

    The impostor says why and exits 2 before it opens a session (before, it joined a session whose
    every message the router dropped, and exited 1 after ~89 s with no reason, past its --join-timeout).
    """
    # The world fails the run once robot 1 has not joined within its timeout; robot 0's agent must join
    # before that, which took over 3 s in a fresh-clone CI run beside the busy-loop soak: 15 s.
    argv, creds, endpoint = secure_world(tmp_path, 2, "--join-timeout", "15", "--max-steps", "5")
    robot0_conf = creds.client_config_file("robot0")
    procs = [start(argv)]
    try:
        wait_line(procs[0], "waiting for robots")
        procs.append(start(agent_argv(1, endpoint, robot0_conf, "--join-timeout", "2")))  # the impostor
        procs.append(start(agent_argv(0, endpoint, robot0_conf)))
        _, err = procs[0].communicate(timeout=40)
        assert procs[0].returncode == 1, err
        assert "robot 0 joined" in err
        assert "robot 1 joined" not in err
        assert "robots [1] did not join" in err
        _, impostor = procs[1].communicate(timeout=10)
        assert procs[1].returncode == 2, impostor
        assert impostor.strip().splitlines() == [
            "error: --id 1 with the credentials of user 'robot0': a secure world lets only user 'robot1' run "
            "robot 1 (give that robot's --user/--password-file or --config)"
        ]
    finally:
        stop_all(procs)


@pytest.mark.parametrize("name", ["base-station", "board", "base-station-secure", "board-secure"])
def test_deploy_configs_are_valid_zenoh_configs(name: str) -> None:
    conf = zenoh.Config.from_file(str(ROOT / "deploy" / f"{name}.json5"))
    mode_ = json.loads(conf.get_json("mode"))
    assert mode_ == ("router" if name.startswith("base") else "client")
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    if name.endswith("secure"):
        scheme = conf.get_json("listen/endpoints" if mode_ == "router" else "connect/endpoints")
        assert json.loads(scheme)[0].startswith("tls/")


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(180)
def test_orchestrated_secure_run_equals_the_open_run(tmp_path: Path) -> None:
    """`--secure` end to end: generated credentials, ACL on the router, same result as without."""
    from pvfh_swarm.config.record import RunConfig
    from pvfh_swarm.orchestrator.runner import InProc, Zenoh, run

    s = RunConfig.from_scenario("sim2", run_id="secured", seed=4, robots=3, max_steps=25)
    open_run = run(s, InProc(), tmp_path / "o.mcap")
    secure = run(s, Zenoh(secure=True), tmp_path / "s.mcap")
    assert secure == open_run
    assert secure.failed is None and secure.missed_deadlines == 0
    assert (secure.steps_run, secure.final_coverage) == (open_run.steps_run, open_run.final_coverage)
    creds = tmp_path / "secured.credentials"
    assert (creds.stat().st_mode & 0o077) == 0
    assert all((p.stat().st_mode & 0o077) == 0 for p in creds.iterdir())
