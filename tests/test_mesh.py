"""A Zenoh router mesh on loopback: `pvfh-router`s meshed with the world's embedded router, agents failing over.

Real processes, real sessions: the world embeds R0; R1 and R2 are `pvfh-router`s
meshed with it; the agents connect with `--connect R1,R2`. SIGKILL of R1 mid-run
(by its pid: only processes this test started): the agents' sessions reopen
through R2 within milliseconds and the run goes on to its end.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import _mesh as m
import pytest

from pvfh_swarm.protocol.transports.zenoh_bus import free_tcp_port

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("no_leftover_processes"), pytest.mark.timeout(150)]


@pytest.fixture
def procs() -> Iterator[m.Procs]:
    p = m.Procs()
    try:
        yield p
    finally:
        p.close()


def test_agents_fail_over_to_the_second_router(procs: m.Procs) -> None:
    run, max_steps, kill_at = "mesh-failover", 60, 20
    p0, p1, p2 = (f"tcp/127.0.0.1:{free_tcp_port()}" for _ in range(3))
    m.start_world(procs, run, 3, max_steps, p0, None, "--step-period", "0.1", "--step-deadline", "1.0")
    r1 = m.start_router(procs, "r1", run, p1, [p0])
    m.start_router(procs, "r2", run, p2, [p0, p1])
    observer = m.start_observer(procs, run, p0)
    # Robots 0 and 1 have R1 as their local router, R2 next; robot 2 is on R0 (the world's), and
    # keeps the run going while the others fail over (a world whose every robot is lost fails).
    for robot, connect in ((0, [p1, p2]), (1, [p1, p2]), (2, [p0])):
        m.start_agent(procs, robot, run, connect)
    for robot in (0, 1):  # the local router first: both opened their sessions through R1
        line = procs.err[f"agent{robot}"].wait(lambda ln: "session open through router" in ln, 60)
        assert line is not None and r1 in line, procs.text(f"agent{robot}")
    assert observer.wait(lambda ln: ln == f"token join pvfh/{run}/alive/router/r2", 10), observer.text()
    m.wait_step(procs, observer, kill_at, 60)
    seen = len(observer.lines)
    procs.procs["r1"].kill()
    result = m.world_result(procs, 90)
    assert result["failed"] is None and result["steps_run"] == max_steps, result
    # Back within the world's grace (one lease, 1 s here) and no step missed meanwhile: never lost.
    assert result["robots_lost"] == [] and result["losses"] == 0, result
    assert observer.wait(lambda ln: ln == "event run_finished -1", 30, seen), observer.text()
    # Up to the run's end: the world's token, or its finishing event (seen on another subscription, so
    # possibly after the robots' tokens left at their exit: a soak of this file beside two busy loops).
    ends = ("event run_finished -1", f"token leave pvfh/{run}/alive/world")
    during = observer.lines[seen : next(i for i, ln in enumerate(observer.lines) if i >= seen and ln in ends)]
    world_log = procs.err["world"].text()
    for robot in (0, 1):
        # Its token leaves with R1 and comes back through R2; or, when the session's new route through
        # R2 reaches the world before the loss of R1's does (a loaded machine), it never leaves at all.
        key = f"pvfh/{run}/alive/robot/{robot}"
        moves = [ln for ln in during if ln in (f"token leave {key}", f"token join {key}")]
        its = f"{observer.text()[-1500:]}\n{procs.text(f'agent{robot}')[-2000:]}"
        assert moves in ([], [f"token leave {key}", f"token join {key}"]), its
        assert bool(moves) == (f"robot {robot} reconnected at step" in world_log), world_log[-3000:]
    for robot in (0, 1, 2):  # they went on to the end of the run (0 and 1 through R2)
        agent = procs.procs[f"agent{robot}"]
        agent.wait(20)
        assert agent.returncode == 0, procs.text(f"agent{robot}")
        assert "run_finished" in procs.err[f"agent{robot}"].text()
    # Both answered the steps after R1 went (through R2: the only router they list that is left).
    assert sum(ln.startswith("event deadline_missed") for ln in during) <= 4, during


def test_connect_list_order_flags_then_environment() -> None:
    from pvfh_swarm.agent.cli import DEFAULT_CONNECT, connect_endpoints

    assert connect_endpoints(["tcp/a:1,tcp/b:2", "tcp/c:3"], "tcp/x:9") == ["tcp/a:1", "tcp/b:2", "tcp/c:3"]
    assert connect_endpoints(None, " tcp/a:1 , ,tcp/b:2") == ["tcp/a:1", "tcp/b:2"]
    assert connect_endpoints(None, "") == [DEFAULT_CONNECT]


def test_router_bad_flags_exit_2_with_one_line() -> None:
    import subprocess

    argv = [sys.executable, "-m", "pvfh_swarm.protocol.transports.router"]
    for bad, says in (
        (["--name", "a b"], "router name"),
        (["--run-id", "x/y"], "run id"),
        (["--secure"], "--secure and --credentials-dir go together"),
        (["--lease-ms", "0"], "--lease-ms"),
        (["--lease-ms", "\u00b2"], "--lease-ms: '\u00b2' must be milliseconds in [100, 3600000]"),
        (["--lease-ms", "3600001"], "--lease-ms: '3600001' must be milliseconds"),  # was taken
        (["--listen", "tcp/127.0.0.1:notaport"], "--listen 'tcp/127.0.0.1:notaport': expected tcp/HOST:PORT"),
        (["--listen", "tcp/127.0.0.1:70000"], "with a port in 0..65535"),
        # A port Zenoh cannot connect to: the router came up and retried it for ever.
        (["--listen", "tcp/127.0.0.1:0", "--connect", "tcp/127.0.0.1:99999"], "--connect 'tcp/127.0.0.1:99999'"),
        (["--connect", "[::1]:7447"], "--connect '[::1]:7447': expected PROTOCOL/ADDRESS"),
        (["--listen", "tcp/\udcff:7447"], "--listen 'tcp/\\udcff:7447': not UTF-8"),  # was the codec's message
    ):
        proc = subprocess.run([*argv, *bad], capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2, (bad, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and says in lines[0], (bad, proc.stderr)


def test_a_secure_routers_robots_are_the_robot_ids_of_ascii_digits(tmp_path: Path) -> None:
    """A password file `robot\u00b2.password` (a digit to str.isdigit, not to int()) is no robot's: no crash."""
    from pvfh_swarm.protocol.transports.router import secure_settings
    from pvfh_swarm.protocol.transports.security import RECORDER_USER, generate_credentials

    creds_dir = tmp_path / "creds"
    generate_credentials(creds_dir, range(2), extra_users=(RECORDER_USER, "router-r1"))
    odd = creds_dir / "robot\u00b2.password"
    odd.write_text("secret\n")
    odd.chmod(0o600)
    settings = secure_settings("mesh-odd", "r1", creds_dir)
    assert "robot1" in settings["access_control"] and "robot\u00b2" not in settings["access_control"]


def test_a_secure_router_refuses_a_dictionary_that_is_not_utf8_naming_it(tmp_path: Path) -> None:
    """A byte 0xff in router.dict: the codec's "'utf-8' codec can't decode byte 0xff" named no file and no flag."""
    import subprocess

    from pvfh_swarm.protocol.transports.security import RECORDER_USER, generate_credentials

    creds = generate_credentials(tmp_path / "creds", range(2), extra_users=(RECORDER_USER, "router-r1"))
    creds.dictionary_file.write_bytes(b"robot0:\xff\xfe\n")
    argv = [sys.executable, "-m", "pvfh_swarm.protocol.transports.router", "--name", "r1", "--run-id", "mesh-dict"]
    argv += ["--secure", "--credentials-dir", str(creds.directory), "--listen", "tcp/127.0.0.1:0"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stdout == ""
    assert (
        proc.stderr == f"error: {creds.dictionary_file}: not UTF-8 text (byte 7); a dictionary is user:password lines\n"
    )


def test_secure_mesh_same_rights_whichever_router(procs: m.Procs, tmp_path: Path) -> None:
    """--secure on the world and on a `pvfh-router`: robots on R1 join and finish; the ACL of R1 is the world's."""
    import zenoh

    from pvfh_swarm.protocol import keys
    from pvfh_swarm.protocol.transports.security import RECORDER_USER, client_security_config, generate_credentials
    from pvfh_swarm.protocol.transports.zenoh_bus import zenoh_config

    run, creds_dir = "mesh-secure", tmp_path / "creds"
    creds = generate_credentials(creds_dir, range(2), extra_users=(RECORDER_USER, "router-r1"))
    p0, p1 = (f"tcp/127.0.0.1:{free_tcp_port()}" for _ in range(2))
    secure = ["--secure", "--credentials-dir", str(creds_dir)]
    m.start_world(procs, run, 2, 20, p0, None, "--step-period", "0.05", *secure)
    m.start_router(procs, "r1", run, p1, [p0], None, *secure)

    def session(user: str, endpoint: str) -> zenoh.Session:
        extra = client_security_config(user, creds.password_file(user))
        return zenoh.open(zenoh_config("client", connect=[endpoint], connect_timeout_ms=10_000, extra_json5=extra))

    got: list[tuple[str, bytes]] = []
    arrived = threading.Condition()

    def on_pose(sample: zenoh.Sample) -> None:
        with arrived:
            got.append((str(sample.key_expr), sample.payload.to_bytes()))
            arrived.notify_all()

    def wait_for(payload: bytes, timeout_s: float) -> bool:
        with arrived:
            return arrived.wait_for(lambda: any(p == payload for _, p in got), timeout_s)

    with session(RECORDER_USER, p0) as recorder, session("robot0", p1) as robot0:
        recorder.declare_subscriber(keys.all_poses(run), on_pose)
        # Probes on robot 0's own key until one crosses (not a sleep and a hope): then the
        # subscription has reached R1 through the mesh, and a pose of robot 1 that does not
        # arrive was dropped by R1's ACL, not sent before there was a route.
        for i in range(300):
            robot0.put(keys.pose(run, 0), b"probe-%d" % i)
            if wait_for(b"probe-%d" % i, 0.1):
                break
        else:
            pytest.fail("no probe of robot 0 crossed the mesh in 30 s")
        robot0.put(keys.pose(run, 1), b"forbidden")  # robot 1's key from robot 0: R1 must drop it
        robot0.put(keys.pose(run, 0), b"after")  # sent after it on the same session and route
        assert wait_for(b"after", 10), got
    assert {k for k, _ in got} == {keys.pose(run, 0)} and all(p != b"forbidden" for _, p in got), got
    for robot in (0, 1):
        user = f"robot{robot}"
        m.start_agent(procs, robot, run, [p1], None, "--user", user, "--password-file", str(creds.password_file(user)))
    result = m.world_result(procs, 90)
    assert result["failed"] is None and result["steps_run"] == 20 and result["robots_lost"] == [], result
