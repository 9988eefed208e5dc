"""The documented flags and environment variables reach what they set, through the commands themselves.

Each test runs a console script (`pvfh-orchestrate`, `pvfh-agent`) as a user would
and checks the flag's effect where it lands, against an oracle that does not go
through the same plumbing: run k of ``--runs`` against a one-run command with seed
+ k, ``--step-deadline`` against the deadline the world logs with every missed
step (a robot that never answers, joined from this test over Zenoh), the log
level against the lines on stderr, the ``PVFH_*`` variables against a run the
agent joins with nothing but them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from test_distributed import events

from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, free_tcp_port, zenoh_config

COMPARED = ("success", "steps", "robot_steps", "final_coverage", "steps_run", "missed_deadlines")
"""The outcome fields of a result row (the rest are ids, paths and timings)."""


def command(name: str) -> list[str]:
    """The console script `name` of this environment (or its module, if the script is not installed)."""
    exe = Path(sys.executable).with_name(name)
    module = {
        "pvfh-orchestrate": "orchestrator", "pvfh-agent": "agent", "pvfh-world": "world",
        "pvfh-experiment": "experiments", "pvfh-view": "orchestrator.view",
    }[name]  # fmt: skip
    module = f"pvfh_swarm.{module}.cli"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", module]


def run(
    argv: list[str], env: dict[str, str] | None = None, timeout_s: float = 170.0
) -> subprocess.CompletedProcess[str]:
    full_env = {k: v for k, v in os.environ.items() if not k.startswith("PVFH_")}
    full_env.update(env or {})
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s, env=full_env, check=False)


def stop(*procs: subprocess.Popen[bytes]) -> None:
    """Kill (by its pid) each of `procs` still running, and reap it."""
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait()


def orchestrate(tmp_path: Path, *flags: str, env: dict[str, str] | None = None) -> list[dict[str, Any]]:
    done = run([*command("pvfh-orchestrate"), "--out", str(tmp_path), "--json", "--no-progress", *flags], env)
    assert done.returncode == 0, done.stderr[-3000:]
    return [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]


def outcome(row: dict[str, Any]) -> dict[str, Any]:
    return {k: row[k] for k in COMPARED}


QUICK = ("--inproc", "--scenario", "sim2", "--robots", "3", "--max-steps", "15", "--policy", "pvfh")


@pytest.mark.timeout(200)
def test_runs_k_uses_seed_plus_k(tmp_path: Path) -> None:
    rows = orchestrate(tmp_path / "a", *QUICK, "--runs", "3", "--seed", "5")
    assert [r["seed"] for r in rows] == [5, 6, 7]
    assert len({r["run_id"] for r in rows}) == 3 and len({r["log"] for r in rows}) == 3
    # Run 2 of the three is the run a one-run command makes with seed 7, outcome for outcome,
    # and the seeds make a difference (else this comparison would prove nothing).
    (alone,) = orchestrate(tmp_path / "b", *QUICK, "--seed", "7")
    assert outcome(rows[2]) == outcome(alone)
    assert len({json.dumps(outcome(r), sort_keys=True) for r in rows}) == 3


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(200)
def test_step_deadline_reaches_the_world(tmp_path: Path) -> None:
    # sim1's one robot is external and joins from here: it holds its token and never answers,
    # so the world closes every step at its deadline and logs the deadline it waited.
    endpoint, run_id, steps = f"tcp/127.0.0.1:{free_tcp_port()}", "deadline", 3
    argv = [*command("pvfh-orchestrate"), "--scenario", "sim1", "--max-steps", str(steps), "--external-agents", "1"]
    argv += ["--listen", endpoint, "--run-id", run_id, "--step-deadline", "0.35", "--out", str(tmp_path)]
    env = {k: v for k, v in os.environ.items() if not k.startswith("PVFH_")}
    proc = subprocess.Popen([*argv, "--json", "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    try:
        conf = zenoh_config("client", connect=[endpoint], connect_timeout_ms=60_000)
        with ZenohBus(conf) as bus:
            bus.declare_token(keys.alive_robot(run_id, 0))
            out, err = proc.communicate(timeout=150)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err.decode()[-3000:]
    row = json.loads(out.decode().strip().splitlines()[-1])
    assert (row["failed"], row["steps_run"], row["missed_deadlines"]) == (None, steps, steps)
    missed = [e for e in events(Path(row["log"])) if e.name == "deadline_missed"]
    assert [(e.step, e.robot, e.value) for e in missed] == [(s, 0, 350.0) for s in range(1, steps + 1)]


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("flags", "env", "shown"),
    [
        ((), {}, False),  # the default, warning: no info lines
        (("--log-level", "info"), {}, True),
        ((), {"PVFH_LOG_LEVEL": "info"}, True),
        (("--log-level", "warning"), {"PVFH_LOG_LEVEL": "debug"}, False),  # the flag wins
    ],
)
def test_log_level_by_flag_and_environment(
    tmp_path: Path, flags: tuple[str, ...], env: dict[str, str], shown: bool
) -> None:
    argv = [*command("pvfh-orchestrate"), *QUICK, "--max-steps", "2", "--out", str(tmp_path), "--no-progress", *flags]
    done = run(argv, env)
    assert done.returncode == 0, done.stderr[-3000:]
    # The world node logs its start at info, in this process's log ("[orchestrator] ...").
    assert ("[orchestrator] run started with robots [0, 1, 2]" in done.stderr) is shown, done.stderr[-2000:]


def test_a_bad_log_level_from_the_environment_is_refused() -> None:
    done = run([*command("pvfh-orchestrate"), *QUICK], {"PVFH_LOG_LEVEL": "loud"}, timeout_s=60)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "error: --log-level 'loud': expected one of debug, info, warning, error"
    ]


def test_the_agent_refuses_a_bad_log_level_from_the_environment() -> None:
    done = run([*command("pvfh-agent"), "--id", "0", "--connect-timeout", "0"], {"PVFH_LOG_LEVEL": "loud"}, 60)
    assert done.returncode == 2 and done.stderr.startswith("error: PVFH_LOG_LEVEL: 'loud'"), done.stderr[-2000:]
    assert len(done.stderr.splitlines()) == 1


@pytest.mark.usefixtures("no_leftover_processes")
def test_an_empty_variable_is_an_unset_one_for_every_command(tmp_path: Path) -> None:
    """`PVFH_LOG_LEVEL= cmd` clears it, as click reads an empty variable: the agent refused '' as a level and
    a run id, and the router came up for run '' (a key no run has); the orchestrator ran at its default."""
    empty = {"PVFH_LOG_LEVEL": "", "PVFH_RUN_ID": "", "PVFH_CONNECT": ""}
    nobody = f"tcp/127.0.0.1:{free_tcp_port()}"
    done = run([*command("pvfh-agent"), "--id", "0", "--connect", nobody, "--connect-timeout", "0"], empty, 60)
    assert done.returncode == 2 and done.stderr.startswith(f"error: cannot connect to the world at ['{nobody}']")
    argv = [*command("pvfh-orchestrate"), *QUICK, "--max-steps", "2", "--out", str(tmp_path), "--no-progress"]
    done = run(argv, empty)
    assert done.returncode == 0 and "[orchestrator] run started" not in done.stderr, done.stderr[-2000:]
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = [sys.executable, "-m", "pvfh_swarm.protocol.transports.router", "--listen", endpoint]
    env = {**{k: v for k, v in os.environ.items() if not k.startswith("PVFH_")}, **empty}
    proc = subprocess.Popen(router, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout is not None and proc.stdout.readline().startswith("router router up ("), proc.stderr
        with ZenohBus(zenoh_config("client", connect=[endpoint])) as bus:
            seen: list[str] = []
            handle = bus.watch_tokens(keys.alive_routers("run"), seen.append, lambda _k: None)
            deadline = time.monotonic() + 30
            while not seen and time.monotonic() < deadline:
                time.sleep(0.05)
            handle.close()
        assert seen == [keys.alive_router("run", "router")]  # the default run's, not run ''
    finally:
        proc.terminate()
        proc.communicate(timeout=30)


def test_the_agent_takes_its_endpoint_and_run_id_from_the_environment() -> None:
    nobody = f"tcp/127.0.0.1:{free_tcp_port()}"  # nothing listens there
    argv = [*command("pvfh-agent"), "--id", "0", "--connect-timeout", "0"]
    done = run(argv, {"PVFH_CONNECT": f" {nobody} ,"}, 60)
    assert done.returncode == 2 and f"error: cannot connect to the world at ['{nobody}']" in done.stderr
    done = run([*argv, "--connect", nobody], {"PVFH_RUN_ID": "no spaces allowed"}, 60)
    assert done.returncode == 2 and "no spaces allowed" in done.stderr and done.stderr.startswith("error: ")


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.parametrize(
    ("argv", "env", "says"),
    [
        (["pvfh-agent", "--id", "0"], {"PVFH_CONNECT": "tcp/127.0.0.1:65536"}, "PVFH_CONNECT 'tcp/127.0.0.1:65536'"),
        (["pvfh-world", "--connect", "tcp/127.0.0.1:99999"], {}, "--connect 'tcp/127.0.0.1:99999': expected tcp/"),
        (["pvfh-world", "--listen", "udp/127.0.0.1"], {}, "--listen 'udp/127.0.0.1': expected udp/HOST:PORT"),
        (["pvfh-world", "--lease-ms", "3600001"], {}, "--lease-ms 3600001: expected milliseconds in [100, 3600000]"),
    ],
    ids=["agent-env-port", "world-connect-port", "world-listen-no-port", "world-lease"],
)
def test_an_endpoint_zenoh_cannot_reach_is_refused_naming_it(argv: list[str], env: dict[str, str], says: str) -> None:
    """A port out of 1..65535 to connect to: the agent tried it for its whole connect timeout, the world for ever."""
    done = run([*command(argv[0]), *argv[1:]], env, 60)
    assert done.returncode == 2 and done.stderr.startswith(f"error: {says}"), done.stderr[-2000:]
    assert len(done.stderr.splitlines()) == 1 and done.stdout == ""


@pytest.mark.parametrize(
    "argv",
    [
        ["pvfh-world", "--robots", "1_0"],
        ["pvfh-world", "--seed", "\u0663"],
        ["pvfh-world", "--step-deadline", "0_5"],
        ["pvfh-experiment", "sweep", "trap", "--dry-run", "--jobs", "\u0663"],
        ["pvfh-experiment", "sweep", "trap", "--dry-run", "--runs", "1_0"],
        ["pvfh-view", "--port", " +9000", "runs/none"],
    ],
    ids=["world-robots", "world-seed", "world-deadline", "experiment-jobs", "experiment-runs", "view-port"],
)
def test_every_desktop_command_reads_numbers_as_ascii(argv: list[str]) -> None:
    """click reads a number with int() or float(), which take '1_0' as 10, '\u0663' (Arabic-Indic) as 3, ' +9000'."""
    done = run([*command(argv[0]), *argv[1:]], {}, 60)
    flag = next(a for a in argv if a.startswith("--") and a != "--dry-run")
    assert done.returncode == 2, done.stderr[-2000:]
    assert done.stderr.startswith(f"error: Invalid value for '{flag}': "), done.stderr[-2000:]
    assert len(done.stderr.splitlines()) == 1 and done.stdout == ""


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(200)
def test_the_agent_refuses_a_pvfh_connect_that_is_not_utf8() -> None:
    """A byte the locale cannot decode (0xff) in PVFH_CONNECT: named, not the codec's message."""
    argv = [*command("pvfh-agent"), "--id", "0", "--connect-timeout", "0"]
    done = run(argv, {"PVFH_CONNECT": "tcp/\udcff:7447"}, 60)
    assert done.returncode == 2 and done.stderr.startswith("error: PVFH_CONNECT 'tcp/\\udcff:7447': not UTF-8")
    assert len(done.stderr.splitlines()) == 1, done.stderr


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(200)
def test_an_agent_joins_a_run_with_nothing_but_the_environment(tmp_path: Path) -> None:
    endpoint, run_id = f"tcp/127.0.0.1:{free_tcp_port()}", "envjoin"
    argv = [*command("pvfh-orchestrate"), "--scenario", "sim1", "--max-steps", "3", "--external-agents", "1"]
    argv += ["--listen", endpoint, "--run-id", run_id, "--out", str(tmp_path), "--json", "--no-progress"]
    base = {k: v for k, v in os.environ.items() if not k.startswith("PVFH_")}
    world = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=base)
    env = {**base, "PVFH_CONNECT": endpoint, "PVFH_RUN_ID": run_id, "PVFH_LOG_LEVEL": "debug"}
    agent = subprocess.Popen(
        [*command("pvfh-agent"), "--id", "0", "--connect-timeout", "60"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    try:
        out, err = world.communicate(timeout=150)
        _, agent_err = agent.communicate(timeout=60)
    finally:
        stop(world, agent)
    assert world.returncode == 0, err.decode()[-3000:]
    row = json.loads(out.decode().strip().splitlines()[-1])
    assert (row["failed"], row["steps_run"], row["missed_deadlines"]) == (None, 3, 0)
    assert f"joined run {run_id}" in agent_err.decode()


def test_an_infinite_connect_timeout_means_forever() -> None:
    from pvfh_swarm.agent.cli import FOREVER_S, connect_timeout_ms

    assert [connect_timeout_ms(s) for s in (0.0, 5.0, 0.0004, FOREVER_S * 0.999)] == [0, 5000, 0, 999_000_000_000]
    assert [connect_timeout_ms(s) for s in (float("inf"), 1e300, FOREVER_S)] == [-1, -1, -1]


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(200)
@pytest.mark.parametrize("timeout", ["inf", "1e300"])
def test_agents_with_a_connect_timeout_of_inf_wait_for_the_world_and_join(timeout: str) -> None:
    """`--connect-timeout inf` (which the help says retries forever) and 1e300 (capped to forever).

    Before: inf raised OverflowError and 1e300 a Zenoh traceback, before any session opened.
    """
    endpoint, run_id = f"tcp/127.0.0.1:{free_tcp_port()}", "forever"
    base = {k: v for k, v in os.environ.items() if not k.startswith("PVFH_")}
    agent_argv = [*command("pvfh-agent"), "--connect", endpoint, "--run-id", run_id, "--connect-timeout", timeout]
    agents = [
        subprocess.Popen([*agent_argv, "--id", str(r)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=base)
        for r in range(2)
    ]
    world_argv = [sys.executable, "-m", "pvfh_swarm.world.cli", "--run-id", run_id, "--robots", "2"]
    world_argv += ["--max-steps", "3", "--listen", endpoint]
    world = None
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            agents[0].wait(timeout=2.0)  # no router yet: still trying, no traceback
        assert agents[1].poll() is None
        world = subprocess.Popen(world_argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=base)
        out, err = world.communicate(timeout=120)
        agent_errs = [a.communicate(timeout=60)[1].decode() for a in agents]
    finally:
        stop(*agents, *([world] if world is not None else []))
    assert world.returncode == 0, err.decode()[-3000:]
    assert json.loads(out.decode().strip().splitlines()[-1])["steps_run"] == 3
    for a, text in zip(agents, agent_errs, strict=True):
        assert a.returncode == 0 and "Traceback" not in text and f"joined run {run_id}" in text, text[-2000:]


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(120)
def test_each_result_line_goes_out_when_its_run_ends_and_python_m_is_the_command(tmp_path: Path) -> None:
    """With --runs 2 into a pipe, run 0's line comes while run 1 (20 steps paced at 0.05 s) still runs, JSON or
    text; `python -m pvfh_swarm.orchestrator.cli` is the same command (the text one runs that way)."""
    flags = ["--inproc", "--robots", "3", "--max-steps", "20", "--step-period", "0.05", "--runs", "2", "--no-progress"]
    argvs = {
        "json": [*command("pvfh-orchestrate"), *flags, "--out", str(tmp_path / "j"), "--json"],
        "text": [sys.executable, "-m", "pvfh_swarm.orchestrator.cli", *flags, "--out", str(tmp_path / "t")],
    }
    # PYTHONUNBUFFERED (set in some shells and CI) would flush every line whatever the command does
    env = {k: v for k, v in os.environ.items() if not k.startswith("PVFH_") and k != "PYTHONUNBUFFERED"}
    lines: dict[str, list[tuple[float, str]]] = {kind: [] for kind in argvs}

    def read(kind: str, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines[kind].append((time.monotonic(), line))

    procs = {
        k: subprocess.Popen(a, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        for k, a in argvs.items()
    }
    readers = [threading.Thread(target=read, args=item, daemon=True) for item in procs.items()]
    try:
        for reader in readers:
            reader.start()
        for proc in procs.values():
            assert proc.wait(60) == 0, proc.communicate()[1][-3000:]
        for reader in readers:
            reader.join(10)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
    for kind, got in lines.items():
        assert len(got) == 2, (kind, got)
        assert all(line.startswith("{") if kind == "json" else "  [log " in line for _, line in got), got
        assert got[1][0] - got[0][0] >= 0.5, (kind, got)  # run 1 takes at least 20 x 0.05 s after run 0's line


def test_python_m_refuses_bad_input_as_the_console_script_does() -> None:
    done = run([sys.executable, "-m", "pvfh_swarm.orchestrator.cli", "--robots", "0"], timeout_s=60)
    assert done.returncode == 2 and done.stderr.splitlines() == [done.stderr.strip()] != [""], done.stderr
    assert done.stderr.startswith("error: ") and "--robots" in done.stderr, done.stderr


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(200)
def test_a_world_halted_by_its_own_plan_and_not_killed_exits_3() -> None:
    """README's exit codes: `pvfh-world --kill world@STEP` halts at that step for whoever planned it to kill
    it (the orchestrator); nobody does here, so after `HALT_GRACE_S` it exits by itself with 3."""
    from pvfh_swarm.world.cli import EXIT_HALTED, HALT_GRACE_S

    endpoint, run_id = f"tcp/127.0.0.1:{free_tcp_port()}", "halted"
    base = {k: v for k, v in os.environ.items() if not k.startswith("PVFH_")}
    world_argv = [sys.executable, "-m", "pvfh_swarm.world.cli", "--run-id", run_id, "--robots", "1"]
    world_argv += ["--max-steps", "50", "--kill", "world@2", "--listen", endpoint]
    agent_argv = [*command("pvfh-agent"), "--id", "0", "--connect", endpoint, "--run-id", run_id]
    agent_argv += ["--connect-timeout", "60"]
    world = subprocess.Popen(world_argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=base)
    agent = subprocess.Popen(agent_argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=base)
    try:
        _, err = world.communicate(timeout=120)
    finally:
        stop(world, agent)
    text = err.decode()
    assert world.returncode == EXIT_HALTED == 3, text[-3000:]
    assert f"halted at step 2 by --kill world@STEP and not killed within {HALT_GRACE_S} s" in text, text[-3000:]
