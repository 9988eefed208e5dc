"""Agent start: the entry module's import time, and the memory and CPU of a joined agent.

    python bench/bench_agent_start.py [--runs 10] [--agents 5] [--policy pvfh] [--json]

Bytecode is compiled once beforehand (every module the agent and zenoh import,
with PYTHONDONTWRITEBYTECODE unset), so what is timed is loading, not compiling.

- `agent_import_ms`: the cumulative time of `pvfh_swarm.agent.cli` under
  `python -X importtime -c "import pvfh_swarm.agent.cli"`, median of `--runs`
  fresh interpreters (interpreter start and `site` not included; zenoh is
  imported later, once the flags are good: `zenoh_import_ms` on its own).
- `zenoh_msgspec_import_ms`: `import zenoh, msgspec` alone (the two
  cumulatives), in fresh interpreters alternating with the entry module's;
  `agent_import_ratio`: the pairwise median of entry module / that, the
  figure issue 19 sets (<= 2).
- `agent_import_ms_without_numpy`: the same minus numpy's cumulative share in
  each run, while the wire codec still imports numpy (an estimate: modules that
  numpy happened to import first, and that others need too, are subtracted).
- `rss_mb_per_agent` (VmRSS) and `pss_mb_per_agent` (proportional share, what
  N agents really add): median over `--agents` real agent processes
  (`python -m pvfh_swarm.agent.cli`, as the orchestrator starts them), read once
  each has fetched RunInfo from a tiny world (a Zenoh router in this process
  that serves RunInfo and the world's liveliness token), built its brain,
  declared its token and is waiting for its first feedback.
- `agent_cpu_ms_to_joined` (user + system, all threads) and
  `agent_wall_ms_to_joined`: from exec to its liveliness token seen; agents are
  started one at a time, so this is a lone agent's start, not contention.

Prints `name: value unit` lines, or one JSON object with --json (notes on
stderr). Targets: agent_import_ms <= 60, rss_mb_per_agent <= 32 (issue 9),
agent_import_ratio <= 2 (issue 19).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

HEAVY = ("numpy", "typer", "click", "rich", "matplotlib", "mcap", "msgpack")
"""Reported if the entry module loads them (msgpack too: the msgspec codec will not need it)."""

TARGETS = {"agent_import_ms": 60.0, "rss_mb_per_agent": 32.0, "agent_import_ratio": 2.0}


def bytecode_env() -> dict[str, str]:
    """This environment with bytecode writing allowed (PYTHONDONTWRITEBYTECODE unset)."""
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def compile_once(env: dict[str, str]) -> None:
    """Import the agent and zenoh once so that every module they load has its .pyc written."""
    subprocess.run([sys.executable, "-c", "import pvfh_swarm.agent.cli, zenoh"], env=env, check=True, timeout=120)


def importtime_ms(statement: str, names: tuple[str, ...], env: dict[str, str]) -> dict[str, float]:
    """Cumulative import time (ms) of each of `names` in one fresh `python -X importtime -c statement`."""
    done = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", statement], env=env, capture_output=True, text=True, timeout=120
    )
    if done.returncode != 0:
        raise RuntimeError(f"{statement!r} failed:\n{done.stderr[-2000:]}")
    out: dict[str, float] = {}
    for line in done.stderr.splitlines():
        # "import time: <self us> | <cumulative us> | <indent><module>"
        if not line.startswith("import time:"):
            continue
        parts = line[len("import time:") :].split("|")
        if len(parts) != 3 or not parts[1].strip().isdigit():
            continue
        name = parts[2].strip()
        if name in names and name not in out:
            out[name] = int(parts[1]) / 1000.0
    return out


def heavy_modules_loaded(env: dict[str, str]) -> list[str]:
    """Which of HEAVY a fresh `import pvfh_swarm.agent.cli` leaves in sys.modules."""
    probe = f"import sys, pvfh_swarm.agent.cli; print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    return [m for m in done.stdout.strip().split(",") if m]


def proc_memory_mb(pid: int) -> tuple[float, float]:
    """(VmRSS, Pss) of process `pid`, in MB."""
    rss = pss = float("nan")
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss = int(line.split()[1]) / 1024.0
    rollup = Path(f"/proc/{pid}/smaps_rollup")
    if rollup.exists():
        for line in rollup.read_text().splitlines():
            if line.startswith("Pss:"):
                pss = int(line.split()[1]) / 1024.0
    return rss, pss


def proc_cpu_ms(pid: int) -> float:
    """User + system CPU time of process `pid` (all its threads), in ms."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    utime, stime = int(fields[11]), int(fields[12])  # fields 14 and 15 of proc(5), after pid and comm
    return (utime + stime) * 1000.0 / os.sysconf("SC_CLK_TCK")


def joined_agents(agents: int, policy: str, env: dict[str, str], timeout_s: float = 60.0) -> list[dict[str, float]]:
    """Start `agents` real agent processes one at a time against a tiny world; measure each once joined."""
    from pvfh_swarm.config.record import RunConfig
    from pvfh_swarm.protocol import keys
    from pvfh_swarm.protocol.codec import encode
    from pvfh_swarm.protocol.messages import NO_ROBOT, Event, Feedback, RunInfo
    from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, free_tcp_port, zenoh_config

    run = "bench-agent-start"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    config = RunConfig.from_scenario("sim2", run_id=run, robots=agents, policy=policy, max_steps=100)
    info = encode(RunInfo(run_id=run, config=config.to_msgpack()))
    joined: dict[int, threading.Event] = {i: threading.Event() for i in range(agents)}
    procs: list[subprocess.Popen[bytes]] = []
    figures: list[dict[str, float]] = []

    def on_join(key: str) -> None:
        robot = keys.robot_of(key)
        if robot in joined:
            joined[robot].set()

    answered: set[int] = set()
    all_answered = threading.Event()

    def on_command(key: str, payload: bytes) -> None:  # an answer (its pose and its command)
        robot = keys.robot_of(key)
        if robot is not None:
            answered.add(robot)
            if len(answered) == agents:
                all_answered.set()

    with ZenohBus(zenoh_config("router", listen=[endpoint])) as world:
        world.serve(keys.run_info(run), lambda: info)
        token = world.declare_token(keys.alive_world(run))
        world.watch_tokens(keys.alive_robots(run), on_join, lambda _key: None)
        world.subscribe(keys.all_poses(run), on_command)  # answers: pose and command
        try:
            for robot in range(agents):
                argv = [sys.executable, "-m", "pvfh_swarm.agent.cli", "--id", str(robot)]
                argv += ["--connect", endpoint, "--run-id", run]
                t0 = time.perf_counter()
                proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
                procs.append(proc)
                if not joined[robot].wait(timeout_s):
                    raise RuntimeError(f"agent {robot} did not join within {timeout_s} s")
                wall_ms = (time.perf_counter() - t0) * 1000.0
                cpu_ms = proc_cpu_ms(proc.pid)
                rss, pss = proc_memory_mb(proc.pid)
                figures.append({"rss": rss, "pss": pss, "cpu_ms": cpu_ms, "wall_ms": wall_ms})
            # End the run as a world does: a step, its answers, run_finished for it, the world's token withdrawn.
            for robot in range(agents):
                fb = Feedback(robot, 0, 10.0, 10.0, 0.0, 10.0, 10.0, True, None)
                world.publish(keys.contact(run, robot), encode(fb))
            if not all_answered.wait(timeout_s):
                raise RuntimeError(f"agents {sorted(set(range(agents)) - answered)} did not answer step 0")
            world.publish(keys.world_end(run), encode(Event(0, "run_finished", NO_ROBOT, "bench done")))
            time.sleep(0.2)  # the event ahead of the token's end (the agents also wait for it a while)
            token.close()
            for proc in procs:
                code = proc.wait(timeout_s)
                if code != 0:
                    err = proc.stderr.read().decode() if proc.stderr else ""
                    raise RuntimeError(f"an agent exited {code} after run_finished:\n{err[-2000:]}")
        finally:
            for proc in procs:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    return figures


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=10, help="fresh interpreters timed for the import (default 10)")
    ap.add_argument("--agents", type=int, default=5, help="agent processes measured once joined (default 5)")
    ap.add_argument("--policy", default="pvfh", help="the run's policy, whose brain each agent builds")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    def note(line: str) -> None:
        print(f"# {line}", file=sys.stderr if args.json else sys.stdout, flush=True)

    env = bytecode_env()
    compile_once(env)
    note("bytecode: compiled once beforehand (PYTHONDONTWRITEBYTECODE unset for every timed interpreter)")
    heavy = heavy_modules_loaded(env)
    note(f"heavy modules loaded by `import pvfh_swarm.agent.cli`: {', '.join(heavy) or 'none'}")

    entry, without_numpy, numpy_ms, bare = [], [], [], []
    for _ in range(args.runs):
        t = importtime_ms("import pvfh_swarm.agent.cli", ("pvfh_swarm.agent.cli", "numpy"), env)
        entry.append(t["pvfh_swarm.agent.cli"])
        numpy_ms.append(t.get("numpy", 0.0))
        without_numpy.append(entry[-1] - numpy_ms[-1])
        bare.append(sum(importtime_ms("import zenoh, msgspec", ("zenoh", "msgspec"), env).values()))
    zenoh_ms = [importtime_ms("import zenoh", ("zenoh",), env)["zenoh"] for _ in range(args.runs)]
    agents = joined_agents(args.agents, args.policy, env)

    out = {
        "agent_import_ms": statistics.median(entry),
        "agent_import_ms_without_numpy": statistics.median(without_numpy),
        "numpy_import_ms": statistics.median(numpy_ms),
        "zenoh_import_ms": statistics.median(zenoh_ms),
        "zenoh_msgspec_import_ms": statistics.median(bare),
        "agent_import_ratio": statistics.median(e / b for e, b in zip(entry, bare, strict=True)),
        "rss_mb_per_agent": statistics.median(a["rss"] for a in agents),
        "pss_mb_per_agent": statistics.median(a["pss"] for a in agents),
        "agent_cpu_ms_to_joined": statistics.median(a["cpu_ms"] for a in agents),
        "agent_wall_ms_to_joined": statistics.median(a["wall_ms"] for a in agents),
    }
    if "numpy" in heavy:
        note("agent_import_ms_without_numpy: agent_import_ms minus numpy's cumulative share (the codec's numpy)")
    for key, target in TARGETS.items():
        note(f"target {key} <= {target:g}: {'met' if out[key] <= target else 'missed'} ({out[key]:.1f})")
    if args.json:
        print(json.dumps(out))
    else:
        for key, value in out.items():
            unit = "MB" if key.endswith("_mb_per_agent") else "" if key.endswith("_ratio") else "ms"
            print(f"{key}: {value:.2f} {unit}".rstrip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
