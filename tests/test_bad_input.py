"""Every input the runtime cannot serve is refused before anything starts: exit 2, one line, nothing created.

The cases of issue 11 (4 and 9) that used to pass validation and end as exit 1,
exit 0 or a traceback; each is refused by `pvfh-orchestrate` itself, in process
(`commands.run`), with the flag, field or file named.
"""

from __future__ import annotations

import dataclasses
import os
import re
import socket
from pathlib import Path

import pytest

from pvfh_swarm import commands
from pvfh_swarm.orchestrator.cli import app

SELF_CROSSING = """
name = "bowtie"
robots = 1
max_steps = 5
measure = "coverage"
[start]
positions = [[2.0, 2.0]]
[[obstacles]]
kind = "polygon"
points = [[10.0, 10.0], [16.0, 14.0], [16.0, 10.0], [10.0, 13.0]]
"""

HUGE_VERTICES = SELF_CROSSING.replace(
    "[[10.0, 10.0], [16.0, 14.0], [16.0, 10.0], [10.0, 13.0]]", "[[-1e308, -1e308], [1e308, -1e308], [0.0, 1e308]]"
)
NO_OBSTACLE = SELF_CROSSING.split("[[obstacles]]")[0]


def orchestrate(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """Exit code and stderr of `pvfh-orchestrate argv` (stdout kept in `orchestrate.out`)."""
    with pytest.raises(SystemExit) as info:
        commands.run(app, "pvfh-orchestrate", argv)
    captured = capsys.readouterr()
    orchestrate.out = captured.out  # type: ignore[attr-defined]
    code = info.value.code
    return (code if isinstance(code, int) else 1), captured.err


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--set", "pvfh.sectors=-5"], "pvfh.sectors"),
        (["--set", "walk.step_max_m=1e308", "--set", "walk.step_sigma_m=1e308"], "walk.step"),
        (["--set", "field.width_m=1e9"], "field.width_m"),
        (["--set", "coverage.cell_m=1e-6"], "coverage.cell_m"),
        (["--set", "stress.p_min=0.9"], "stress.p_min"),
        (["--robots", "100000", "--inproc"], "--robots"),
        (["--robots", "100000"], "--robots"),
        (["--step-deadline", "nan"], "--step-deadline"),
        (["--step-deadline", "inf"], "--step-deadline"),
        (["--lease-ms", "99999999999"], "--lease-ms"),
        (["--chaos", "1.5"], "--chaos"),
        (["--chaos", "nan"], "--chaos"),
        (["--kill", "99@3"], "--kill"),
        (["--kill", "3@0"], "--kill"),
        (["--kill", "x@3"], "--kill"),
        (["--policy", "astar"], "--policy"),
        (["--run-id", "bad id"], "run id"),
        (["--inproc", "--secure"], "--secure"),
        (["--secure", "--insecure"], "--insecure"),
        (["--listen", "tcp/127.0.0.1"], "--listen"),
        (["--listen", "tcp/:7447"], "--listen"),
        (["--listen", "tcp/127.0.0.1:7²"], "--listen"),  # a digit to str.isdigit, not to int()
        (["--listen", "tcp/[::1:7447"], "--listen 'tcp/[::1:7447'"),  # bound as [::1]; the router then refused it
        (["--listen", "tcp/[::1]]:7447"], "--listen 'tcp/[::1]]:7447'"),
        (["--listen", "tcp/[]:7447"], "--listen 'tcp/[]:7447'"),  # bound as every address
        (["--inproc", "--sites", "2"], "--sites"),
        (["--runs", "0"], "--runs"),
        (["--kill", "1@²"], "--kill"),  # digits to str.isdigit, not to int()
        (["--kill", "²@3"], "--kill"),
        (["--kill", "1@" + "9" * 5000], "--kill"),  # more digits than int() reads: its ValueError named nothing
        (["--kill", "9" * 5000 + "@3"], "--kill"),
        (["--listen", "tcp/127.0.0.1:" + "9" * 5000], "--listen"),
        (["--policy-map", "0-" + "9" * 5000 + "=pvfh"], "--policy-map"),
        (["--policy-map", "0-²=pvfh"], "--policy-map"),
        (["--set", "obstacles.².depth_m=5"], "override 'obstacles."),
        (["--policy-map", "0-1=pvfh,2-9=astar"], "--policy-map 'astar'"),
        (["--view-wait", "-1"], "--view-wait"),
        (["--view-wait", "nan"], "--view-wait"),
        (["--view", "-1", "--max-steps", "0"], "--view"),  # the port is checked first, before the plan
        (["--view", "65536", "--max-steps", "0"], "--view"),
        (["--view", "0", "--max-steps", "0"], "--max-steps"),  # 0 (any free port) and 65535 are ports
        (["--view", "65535", "--max-steps", "0"], "--max-steps"),
        (["--external-agents", "2", "--chaos", "0.1"], "--chaos"),
        (["--robots", "0"], "--robots"),
        (["--bogus"], "--bogus"),
        (["--set", "description=" + "x" * 5000], "--set"),
        (["--set", "walk.step_max_m=" + "[" * 600 + "]" * 600], "--set 'walk.step_max_m=[[[[["),  # RecursionError
        (["--seed", "18446744073709551616"], "--seed"),
        (["--seed", "18446744073709551615", "--runs", "2"], "--seed"),
        (["--seed", "-1"], "--seed"),
        (["--step-period", "nan"], "--step-period"),
        (["--max-steps", "0"], "--max-steps"),
        (["--out", "x" * 300], "File name too long"),  # ENAMETOOLONG from Path.exists(): was a traceback
        (["--scenario", "x" * 300], "scenario 'xxx"),
        (["--set", "name=\udcff"], "--set 'name=\\udcff': not UTF-8"),  # byte 0xff: a traceback after the checks
        (["--out", "\udcff"], "--out '\\udcff': not UTF-8"),  # the run went ahead, then its result did not encode
        (["--listen", "tcp/\udcff:7447"], "--listen 'tcp/\\udcff:7447': not UTF-8"),  # TypeError from bind()
        # int() reads these: 1_0 robots ran as 10, '\u0663' (Arabic-Indic) as 3, ' +2' as 2
        (["--robots", "1_0"], "Invalid value for '--robots': '1_0' is not a valid integer"),
        (["--robots", "\u0663"], "Invalid value for '--robots'"),
        (["--runs", " +2"], "Invalid value for '--runs'"),
        (["--seed", "\uff17"], "Invalid value for '--seed'"),  # a fullwidth 7
        (["--max-steps", "1_000"], "Invalid value for '--max-steps'"),
        (["--chaos", "0_1"], "Invalid value for '--chaos': '0_1' is not a valid float"),  # float(): a rate of 1.0
        (["--step-deadline", "\u0663"], "Invalid value for '--step-deadline'"),  # float(): 3.0 s
        (["--view-wait", " 5"], "Invalid value for '--view-wait'"),
    ],
)
def test_bad_flags_exit_2_naming_the_flag_and_create_nothing(
    args: list[str], named: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "runs"
    code, err = orchestrate(["--out", str(out), "--max-steps", "3", *args], capsys)
    assert code == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and named in lines[0], err
    assert not out.exists()


@pytest.mark.parametrize(("text", "named"), [(SELF_CROSSING, "edges 0 and 2"), (HUGE_VERTICES, "points[0][0]")])
def test_bad_scenario_files_exit_2_naming_field_and_line(
    text: str, named: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = tmp_path / "mine.toml"
    scenario.write_text(text)
    code, err = orchestrate(["--scenario", str(scenario), "--out", str(tmp_path / "runs"), "--inproc"], capsys)
    assert code == 2 and "mine.toml, line 10" in err and named in err, err
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    ("text", "named"),
    [
        (SELF_CROSSING.replace("max_steps = 5", "max_steps = 1" + "0" * 5000), "mine.toml: not valid TOML: an integer"),
        (SELF_CROSSING + '"\u00b2" = 1\n', "mine.toml, line 11: field 'obstacles[0].\u00b2'"),
        (SELF_CROSSING + "z = " + "[" * 600 + "]" * 600 + "\n", "mine.toml: not valid TOML: values nested more"),
        (NO_OBSTACLE.replace("bowtie", "n" * 5000), "mine.toml: field 'name': expected a string of"),  # a traceback
    ],
)
def test_scenario_files_with_what_int_cannot_read_exit_2_naming_the_file(
    text: str, named: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A 5,001-digit number (tomllib lets int()'s ValueError through), a key '²' (str.isdigit takes it as an
    index, int() does not), arrays 600 deep (tomllib's RecursionError), a name longer than the run record holds
    (its check at the first run's record, after every other): the file named, not Python's message."""
    scenario = tmp_path / "mine.toml"
    scenario.write_text(text)
    code, err = orchestrate(["--scenario", str(scenario), "--out", str(tmp_path / "runs"), "--inproc"], capsys)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and named in lines[0], err
    assert not (tmp_path / "runs").exists()


def test_a_scenario_too_large_for_the_run_info_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "big.toml"
    scenario.write_text(SELF_CROSSING + "#" + "x" * (600 * 1024) + "\n")
    code, err = orchestrate(["--scenario", str(scenario), "--out", str(tmp_path / "runs")], capsys)
    assert code == 2 and "512 KiB" in err, err


def test_an_out_that_cannot_be_a_folder_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code, err = orchestrate(["--out", str(blocker / "runs"), "--inproc", "--max-steps", "2"], capsys)
    assert code == 2 and "is not a folder" in err, err
    code, err = orchestrate(["--out", "/proc/pvfh-runs", "--inproc", "--max-steps", "2"], capsys)
    assert code == 2 and "--out /proc/pvfh-runs" in err, err


def test_a_run_id_already_in_out_is_refused_unless_overwrite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--out", str(tmp_path), "--inproc", "--max-steps", "3", "--run-id", "again", "--no-progress"]
    assert orchestrate(argv, capsys)[0] == 0
    first = (tmp_path / "again.mcap").stat().st_mtime_ns
    code, err = orchestrate(argv, capsys)
    assert code == 2 and "again.mcap exists" in err and "--overwrite" in err, err
    assert (tmp_path / "again.mcap").stat().st_mtime_ns == first
    assert orchestrate([*argv, "--overwrite"], capsys)[0] == 0


def test_a_taken_listen_port_is_refused_naming_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        code, err = orchestrate(["--out", str(tmp_path / "r"), "--listen", f"tcp/127.0.0.1:{port}"], capsys)
    # The reason as the check words it, not the OS's ("Address already in use" would say less).
    assert code == 2 and f"--listen tcp/127.0.0.1:{port}" in err and "in use by another process" in err, err
    assert not (tmp_path / "r").exists()


def test_a_listen_port_in_time_wait_is_not_refused() -> None:
    """A port that a run's router just closed (its side closed first: TIME_WAIT) is free for the next router,
    which binds with SO_REUSEADDR as the last one did (Linux lets both such sockets share it); the check binds
    the same way, so it does not refuse the port of the run before."""
    from pvfh_swarm.orchestrator.plan import check_listen

    with socket.socket() as server:
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as a Zenoh router's listener
        server.bind(("127.0.0.1", 0))
        server.listen()
        port = server.getsockname()[1]
        with socket.create_connection(("127.0.0.1", port)) as client:
            accepted, _ = server.accept()
            accepted.close()  # the listening side closes first: its end of the connection goes to TIME_WAIT
            client.recv(1)  # the close has arrived
    with socket.socket() as plain, pytest.raises(OSError):  # the control: without SO_REUSEADDR it is taken
        plain.bind(("127.0.0.1", port))
    check_listen(f"tcp/127.0.0.1:{port}")


def test_the_result_line_names_the_real_coverage_target(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--out", str(tmp_path), "--inproc", "--set", "coverage.target_ratio=0.3", "--no-progress"]
    code, _ = orchestrate(argv, capsys)
    assert code == 0
    assert "30% coverage at step" in orchestrate.out  # type: ignore[attr-defined]


def test_listening_off_loopback_turns_security_on_unless_insecure() -> None:
    from pvfh_swarm.orchestrator.plan import Flags, prepare
    from pvfh_swarm.protocol.transports.zenoh_bus import free_tcp_port

    port = free_tcp_port()
    plan = prepare(Flags(listen=f"tcp/0.0.0.0:{port}", max_steps=2))
    assert plan.transport.secure and "--insecure" in plan.notes[0]
    assert not prepare(Flags(listen=f"tcp/0.0.0.0:{port}", insecure=True, max_steps=2)).transport.secure
    assert not prepare(Flags(listen=f"tcp/127.0.0.1:{port}", max_steps=2)).transport.secure
    assert not prepare(Flags(listen=f"tcp/localhost:{port}", max_steps=2)).transport.secure
    # --secure asked for is kept whatever the address (on loopback too), with no note
    asked = prepare(Flags(listen=f"tcp/127.0.0.1:{port}", secure=True, max_steps=2))
    assert asked.transport.secure and asked.notes == []


def test_a_taken_view_port_is_refused_before_out_is_made(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("foxglove")
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        out = tmp_path / "runs"
        code, err = orchestrate(["--out", str(out), "--inproc", "--view", str(port), "--view-wait", "0"], capsys)
    assert code == 2 and "--view" in err and not out.exists(), err


def test_a_full_disk_at_start_is_a_failed_line_not_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The log's first bytes cannot be written (ENOSPC): the run's FAILED line, exit 1, no traceback."""
    import os as os_module

    real_open = os_module.open

    def full(path: str, flags: int, mode: int = 0o777) -> int:  # the log's file is on a full disk
        return (
            real_open("/dev/full", os_module.O_WRONLY) if str(path).endswith(".mcap") else real_open(path, flags, mode)
        )

    monkeypatch.setattr("pvfh_swarm.orchestrator.runner.os.open", full)
    out = tmp_path / "runs"
    code, err = orchestrate(["--out", str(out), "--inproc", "--max-steps", "3", "--run-id", "full"], capsys)
    line = orchestrate.out.strip()  # type: ignore[attr-defined]
    assert code == 1 and "FAILED" in line and "cannot be written: No space left on device" in line, (line, err)
    assert "Traceback" not in err and not list(out.glob("*.mcap"))


def test_sites_from_one_to_the_robot_count_are_accepted(tmp_path: Path) -> None:
    from pvfh_swarm.orchestrator.plan import Flags, prepare
    from pvfh_swarm.orchestrator.runs import Zenoh

    default = prepare(Flags(robots=4, max_steps=2, out=tmp_path / "runs")).transport
    assert isinstance(default, Zenoh) and default.sites == 1  # one router, the world's
    for sites in (1, 2, 4):  # --sites is 1..min(64, robots)
        plan = prepare(Flags(robots=4, sites=sites, max_steps=2, out=tmp_path / "runs"))
        assert isinstance(plan.transport, Zenoh) and plan.transport.sites == sites
    for sites in (0, 5):
        with pytest.raises(ValueError, match=f"--sites {sites}: expected 1..4"):
            prepare(Flags(robots=4, sites=sites, max_steps=2, out=tmp_path / "runs"))
    assert not (tmp_path / "runs").exists()


def test_listen_ports_1_to_65535_are_accepted_and_0_or_65536_refused() -> None:
    from pvfh_swarm.orchestrator.plan import check_listen

    for port in (1, 65535):  # udp: the range is checked, nothing is bound
        check_listen(f"udp/127.0.0.1:{port}")
    for port in (0, 65536, 70000):
        with pytest.raises(ValueError, match=r"with a port in 1\.\.65535"):
            check_listen(f"udp/127.0.0.1:{port}")
    for bad in ("udp/:7447", "udp/127.0.0.1:port", "udp/127.0.0.1:", "udp/127.0.0.1:¹"):
        with pytest.raises(ValueError, match=rf"^--listen '{bad}': expected udp/HOST:PORT with a port in 1\.\.65535$"):
            check_listen(bad)
    with pytest.raises(ValueError, match=r"^--listen 'tcp7447': expected PROTOCOL/ADDRESS, e\.g\. tcp/"):
        check_listen("tcp7447")
    with pytest.raises(ValueError, match=r"^--listen 'unixsock-stream/x\.sock': expected a HOST:PORT endpoint \(tcp,"):
        check_listen("unixsock-stream/x.sock")  # the agents and sites are told a port to connect to


def test_runs_above_100000_and_a_seed_past_the_limit_are_refused_and_run_ids_numbered() -> None:
    from pvfh_swarm.orchestrator.plan import Flags, prepare
    from pvfh_swarm.protocol.messages import SEED_LIMIT

    with pytest.raises(ValueError, match=r"^--runs 100001: expected 1\.\.100000$"):
        prepare(Flags(runs=100_001, max_steps=2))
    assert len(prepare(Flags(runs=100_000, max_steps=2)).run_ids) == 100_000  # the most is allowed
    # runs 2 from seed s use seeds s and s + 1: the last seed allowed is SEED_LIMIT - 2
    with pytest.raises(ValueError, match=rf"expected an integer in \[0, {SEED_LIMIT - 2}\] \(with --runs\)"):
        prepare(Flags(seed=SEED_LIMIT, runs=2, max_steps=2))
    prepare(Flags(seed=SEED_LIMIT - 2, runs=2, max_steps=2))
    prepare(Flags(seed=0, max_steps=2))  # seeds start at 0
    with pytest.raises(ValueError, match=rf"^--seed -1: expected an integer in \[0, {SEED_LIMIT - 1}\]"):
        prepare(Flags(seed=-1, max_steps=2))  # (the record refuses it too, without the "(with --runs)")
    # a --run-id with --runs 2 names the runs id-0 and id-1; with one run it is the id
    assert prepare(Flags(run_id="trial", runs=2, max_steps=2)).run_ids == ("trial-0", "trial-1")
    assert prepare(Flags(run_id="trial", max_steps=2)).run_ids == ("trial",)


def test_endpoint_is_loopback_by_its_host_with_or_without_options() -> None:
    from pvfh_swarm.orchestrator.plan import endpoint_is_loopback

    assert endpoint_is_loopback("tcp/127.0.0.1:7447") and endpoint_is_loopback("tcp/[::1]:7447")
    assert endpoint_is_loopback("tcp/127.0.0.1:7447#iface=lo")  # Zenoh's options after '#' are not the host
    assert not endpoint_is_loopback("tcp/0.0.0.0:7447")
    assert not endpoint_is_loopback("tcp/example.org:7447")  # a name: not known to be loopback


def test_external_agents_from_0_to_every_robot_and_credentials_only_with_secure(tmp_path: Path) -> None:
    from pvfh_swarm.config.record import RunConfig
    from pvfh_swarm.orchestrator import plan
    from pvfh_swarm.orchestrator.plan import Flags, prepare
    from pvfh_swarm.protocol.transports.zenoh_bus import free_tcp_port

    out = tmp_path / "runs"
    assert prepare(Flags(robots=2, external_agents=2, max_steps=2, out=out)).transport.boards == 2  # all elsewhere
    for bad in (-1, 3):  # the API's Flags; the command's option refuses -1 itself
        with pytest.raises(ValueError, match=rf"^--external-agents {bad}: expected 0\.\.2 \(the robot count\)$"):
            prepare(Flags(robots=2, external_agents=bad, max_steps=2, out=out))
    creds = tmp_path / "creds"
    assert prepare(Flags(secure=True, credentials_dir=creds, max_steps=2, out=out)).transport.credentials_dir == creds
    with pytest.raises(ValueError, match=r"^--credentials-dir is only used with --secure$"):
        prepare(Flags(credentials_dir=creds, max_steps=2, out=out))
    with pytest.raises(ValueError, match=r"^--credentials-dir is only used with --secure$"):
        prepare(Flags(credentials_dir=creds, listen=f"tcp/127.0.0.1:{free_tcp_port()}", max_steps=2, out=out))
    # Off loopback --secure is on by itself, and --credentials-dir with it (checked without binding there).
    base = RunConfig.from_scenario("sim1")
    plan._check_runtime(Flags(credentials_dir=creds, listen="tcp/0.0.0.0:7447", max_steps=2, out=out), base)
    with pytest.raises(ValueError, match=r"^--credentials-dir is only used with --secure$"):
        off = Flags(credentials_dir=creds, listen="tcp/0.0.0.0:7447", insecure=True, max_steps=2, out=out)
        plan._check_runtime(off, base)
    with pytest.raises(dataclasses.FrozenInstanceError):  # a plan, once checked, is not changed
        prepare(Flags(max_steps=2, out=out)).run_ids = ("other",)  # type: ignore[misc]
    assert not out.exists() and not creds.exists()


def test_a_listen_address_that_cannot_be_bound_is_refused_with_the_reason() -> None:
    """Only EADDRINUSE is "in use by another process"; any other failure to bind is said as the OS says it."""
    from pvfh_swarm.orchestrator.plan import check_listen

    for endpoint, why in [
        ("tcp/192.0.2.1:7447", "Cannot assign requested address"),  # EADDRNOTAVAIL (99): not this machine's
        ("tcp/::1:7447", "Address family for hostname not supported"),  # an IPv6 address unbracketed: gaierror (< 0)
    ]:
        with pytest.raises(ValueError, match=rf"^--listen {re.escape(endpoint)}: cannot listen there \({why}\)$"):
            check_listen(endpoint)


def test_a_kill_of_a_robot_whose_agent_runs_elsewhere_is_refused() -> None:
    from pvfh_swarm.orchestrator.plan import Flags, prepare

    # 4 robots, 1 external agent: robot 3's (the highest id) runs elsewhere, robot 2's here.
    prepare(Flags(robots=4, external_agents=1, kill=["2@5"], max_steps=10))
    with pytest.raises(ValueError, match=r"^--kill 3@5: robot 3's agent runs elsewhere"):
        prepare(Flags(robots=4, external_agents=1, kill=["3@5"], max_steps=10))
    # 2 external agents: robots 2 and 3 run elsewhere, both refused, not only the lowest of them
    prepare(Flags(robots=4, external_agents=2, kill=["1@5"], max_steps=10))
    for robot in (2, 3):
        with pytest.raises(ValueError, match=rf"^--kill {robot}@5: robot {robot}'s agent runs elsewhere"):
            prepare(Flags(robots=4, external_agents=2, kill=[f"{robot}@5"], max_steps=10))


def test_flags_default_to_what_the_command_defaults_to() -> None:
    """`Flags` is built from the command's parameters (`Flags.of`) and directly (the API, these tests): a
    default of its own that drifted from the command's would plan another run than the command does."""
    import dataclasses
    import inspect

    from pvfh_swarm.orchestrator.cli import orchestrate as command
    from pvfh_swarm.orchestrator.plan import Flags

    params = inspect.signature(command).parameters
    for f in dataclasses.fields(Flags):
        assert f.name in params, f.name
        assert f.default == params[f.name].default, f.name
    with pytest.raises(dataclasses.FrozenInstanceError):  # as parsed: a plan is made of them, not changed after
        Flags().seed = 2  # type: ignore[misc]


def test_the_pace_is_a_tenth_of_a_second_with_view_and_none_without(tmp_path: Path) -> None:
    """The README's flag table: `--step-period` 0, or 0.1 s with `--view` (ten steps a second); a given one wins."""
    from pvfh_swarm.orchestrator.plan import Flags, prepare
    from pvfh_swarm.protocol.transports.zenoh_bus import free_tcp_port

    def pace(**flags: object) -> float:
        return prepare(Flags(max_steps=2, out=tmp_path / "runs", **flags)).base.step_period_s  # type: ignore[arg-type]

    view = free_tcp_port()
    assert (pace(), pace(view=view), pace(view=view, step_period=0.5), pace(step_period=0.25)) == (0.0, 0.1, 0.5, 0.25)


def test_a_scenario_that_is_a_folder_or_a_pipe_is_refused_saying_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A folder or a FIFO named as the scenario was 'no such file' (it is there); a FIFO is not opened (it blocks)."""
    (tmp_path / "maps.toml").mkdir()
    os.mkfifo(tmp_path / "pipe.toml")
    (tmp_path / "dangling.toml").symlink_to(tmp_path / "nowhere.toml")
    for name, says in (
        ("maps.toml", "a folder, not a file"),
        ("pipe.toml", "not a regular file (a pipe, a socket or a device)"),
        ("dangling.toml", "no such file"),
    ):
        path = str(tmp_path / name)
        code, err = orchestrate(["--scenario", path, "--out", str(tmp_path / "runs"), "--inproc"], capsys)
        assert code == 2 and err == f"error: scenario {path!r}: {says}, and not a shipped scenario (sec3, sim1, sim2)\n"
    assert not (tmp_path / "runs").exists()


LONG = "9" * 5000


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--kill", f"{LONG}@3"], f"error: --kill '{'9' * 100}'... (5002 characters): the robot must be"),
        (["--policy-map", f"0-{LONG}=pvfh"], f"error: --policy-map '0-{'9' * 98}'... (5002 characters): expected"),
        (["--run-id", LONG], f"error: run id '{'9' * 100}'... (5000 characters) must be 1-64 characters"),
        (["--scenario", LONG], f"error: scenario '{'9' * 100}'... (5000 characters): cannot read"),
        (["--policy", LONG], f"error: --policy '{'9' * 100}'... (5000 characters): expected one of"),
    ],
    ids=["kill", "policy-map", "run-id", "scenario", "policy"],
)
def test_a_long_value_is_quoted_in_part_and_its_length_said(
    args: list[str], says: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A 5,000-character value was echoed whole: one line, but one of 5,000 characters."""
    code, err = orchestrate(["--out", str(tmp_path / "runs"), "--inproc", *args], capsys)
    assert code == 2 and err.startswith(says) and len(err) < 400 and err.count("\n") == 1, err[:600]


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--join-timeout", "inf"], "--join-timeout inf: expected seconds in [0.1, 1e+06]"),
        (["--join-timeout", "nan"], "--join-timeout nan"),
        (["--join-timeout", "1e10"], "--join-timeout 10000000000.0"),
        (["--join-timeout", "0.05"], "--join-timeout 0.05"),
    ],
)
def test_the_worlds_bad_join_timeout_exits_2_before_it_opens(argv: list[str], named: str, tmp_path: Path) -> None:
    """inf or 1e10 s cannot arm a timer (the world's timer thread died of it, and the world then ignored
    SIGTERM: a process, killed at the timeout, so that a world that starts fails this test); nan compared
    as no bound at all."""
    import subprocess
    import sys

    world = [sys.executable, "-m", "pvfh_swarm.world.cli", *argv, "--robots", "1", "--listen", "tcp/127.0.0.1:1"]
    done = subprocess.run(world, capture_output=True, text=True, timeout=60, cwd=tmp_path, check=False)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and named in lines[0], done.stderr


@pytest.mark.parametrize("name", ['""', '"a|b"', '"a\\nb"', '"red\\u001b[31m"', '"\\u202eabc"'])
def test_a_scenario_name_that_would_break_a_table_or_a_terminal_is_refused(name: str) -> None:
    from pvfh_swarm.config.fields import ConfigError
    from pvfh_swarm.config.record import RunConfig

    with pytest.raises(ConfigError, match=r"field 'name': expected a name of printable characters"):
        RunConfig.from_scenario("sim1", overrides=(f"name={name}",))


def test_an_analysis_out_that_cannot_be_made_is_one_line_and_exit_2(tmp_path: Path) -> None:
    """/proc lets root pass access() and refuses the mkdir: exit 2 and one line, as the orchestrator says it."""
    import subprocess
    import sys

    from pvfh_swarm.config.record import RunConfig
    from pvfh_swarm.orchestrator.runner import InProc, run

    run(RunConfig.from_scenario("sim1", run_id="a", max_steps=5), InProc(), tmp_path / "runs")
    argv = [sys.executable, "-m", "pvfh_swarm.analysis.cli", str(tmp_path / "runs"), "--no-figures", "--out", "/proc/x"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120, check=False)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: --out /proc/x"), done.stderr


def test_an_analysis_of_no_readable_log_is_one_line_with_the_first_reason(tmp_path: Path) -> None:
    import subprocess
    import sys

    junk = tmp_path / "junk"
    junk.mkdir()
    for i in range(3):
        (junk / f"f{i}.mcap").write_text("x\n")
    argv = [sys.executable, "-m", "pvfh_swarm.analysis.cli", str(junk), "--no-figures", "--out", str(tmp_path / "o")]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120, check=False)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert lines[0].startswith(f"error: no readable run log among: {junk} (3 skipped; the first: ")
    assert "not an MCAP file" in lines[0] and not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["pvfh_swarm.orchestrator.cli", "--inproc", "--max-steps", "2", "--out", ""], "'--out'"),
        (["pvfh_swarm.analysis.cli", "", "--no-figures"], "'PATHS"),
        (["pvfh_swarm.analysis.cli", "runs", "--out", ""], "'--out'"),
        (["pvfh_swarm.experiments.cli", "paper", "--runs", "1", "--inproc", "--out", ""], "'--out'"),
        (["pvfh_swarm.experiments.cli", "sweep", "", "--out", "x"], "spec ''"),
    ],
)
def test_an_empty_path_is_refused_not_read_as_the_current_folder(argv: list[str], named: str, tmp_path: Path) -> None:
    """pathlib reads '' as '.': `--out "$DIR"` with DIR unset wrote the logs into the current folder."""
    import subprocess
    import sys

    (tmp_path / "runs").mkdir()
    done = subprocess.run([sys.executable, "-m", *argv], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert "an empty path" in lines[0] and named in lines[0], lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs"] and not any((tmp_path / "runs").iterdir())
