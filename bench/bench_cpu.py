"""Where the CPU goes, by process role: ours against `bench/skeleton.py`, side by side.

    python bench/bench_cpu.py [--robots 10] [--steps 1000] [--repeats 2] [--json]

Runs the skeleton (`skeleton.py N STEPS --record`) and `pvfh-orchestrate
--robots N` on sim2 (coverage stop off) alternately, and samples every process
of the run from /proc every 50 ms: a process's last sample is its CPU time
(user + system, all its threads, Zenoh's included) to within one interval.
Roles: the world (ours: `pvfh_swarm.world.cli`; the skeleton: its main
process, the router), the agents, the recorder (ours: the orchestrator process,
which records and supervises; the skeleton: its recorder child). Prints CPU
microseconds per robot-step for each role, as the difference between a long
and a short run (so start-up and shut-down cancel out), the fixed cost of a
run left over (bytecode cached, PYTHONDONTWRITEBYTECODE unset, as on a user's
machine), and the ratio of the totals.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_floor import SKELETON, bytecode_env

TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of `pid` (None once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / TICK


def descendants(root: int) -> dict[int, str]:
    """Every live process below `root` with its command line."""
    children: dict[int, list[int]] = {}
    cmds: dict[int, str] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmds[int(entry.name)] = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(entry.name))
    out, todo = {}, [root]
    while todo:
        pid = todo.pop()
        for child in children.get(pid, []):
            out[child] = cmds.get(child, "")
            todo.append(child)
    return out


def sampled(argv: list[str], env: dict[str, str]) -> tuple[int, dict[int, tuple[str, float]]]:
    """Run `argv`, sampling its process tree; its pid and each process's command line and CPU seconds."""
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    last: dict[int, tuple[str, float]] = {}
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            tree = {proc.pid: " ".join(argv), **descendants(proc.pid)}
            for pid, cmd in tree.items():
                t = cpu_s(pid)
                if t is not None:  # a zombie's command line reads empty: keep the one seen before
                    last[pid] = (cmd or last.get(pid, ("", 0.0))[0], t)
            stop.wait(0.05)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    out, err = proc.communicate(timeout=1800)
    stop.set()
    sampler.join()
    if proc.returncode != 0:
        raise RuntimeError(f"{argv[1]} failed:\n{err[-2000:]}")
    del out, err
    return proc.pid, last


def role_of(kind: str, pid: int, cmd: str, root: int, spawned: list[int]) -> str:
    """A run's process by role: world, agents, recorder, or other.

    The skeleton's main process (`root`) is the world (router and step loop); of its
    spawn children (`spawned`, ascending pids) the recorder is started first, the agents
    after it. Ours: the orchestrator process (`root`) records and supervises; the world
    and the agents are known by their entry modules.
    """
    if kind == "skeleton":
        if pid == root:
            return "world"
        return "other" if pid not in spawned else "recorder" if pid == spawned[0] else "agents"
    if pid == root:
        return "recorder"
    return "world" if "pvfh_swarm.world.cli" in cmd else "agents" if "pvfh_swarm.agent.cli" in cmd else "other"


def spawned_of(cmds: dict[int, str]) -> list[int]:
    """The pids of multiprocessing's spawn children among `cmds` (pid -> command line), ascending."""
    return sorted(pid for pid, cmd in cmds.items() if "spawn_main" in cmd)


def add(roles: dict[str, float], role: str, t: float) -> None:
    roles[role] = roles.get(role, 0.0) + t


def skeleton_cpu(n: int, steps: int, env: dict[str, str]) -> dict[str, float]:
    """CPU seconds by role (`role_of`) of one skeleton run."""
    root, last = sampled([sys.executable, str(SKELETON), str(n), str(steps), "--record"], env)
    spawned = spawned_of({pid: cmd for pid, (cmd, _) in last.items()})
    roles: dict[str, float] = {}
    for pid, (cmd, t) in last.items():
        add(roles, role_of("skeleton", pid, cmd, root, spawned), t)
    return roles


def ours_cpu(n: int, steps: int, env: dict[str, str], out: Path) -> dict[str, float]:
    """CPU seconds by role (`role_of`) of one of our runs."""
    argv = [sys.executable, "-m", "pvfh_swarm.orchestrator.cli", "--robots", str(n), "--policy", "pvfh"]
    argv += ["--max-steps", str(steps), "--set", "coverage.target_ratio=1.0", "--json", "--no-progress"]
    argv += ["--out", str(out), "--run-id", f"cpu-{n}", "--overwrite"]
    root, last = sampled(argv, env)
    roles: dict[str, float] = {}
    for pid, (cmd, t) in last.items():
        add(roles, role_of("ours", pid, cmd, root, []), t)
    return roles


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--short", type=int, default=200, help="steps of the short runs (the start-up's share)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    env = bytecode_env()
    n = args.robots
    runs: dict[tuple[str, int], list[dict[str, float]]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-cpu-") as tmp:
        for _ in range(args.repeats):
            for steps in (args.steps, args.short):
                runs.setdefault(("skeleton", steps), []).append(skeleton_cpu(n, steps, env))
                runs.setdefault(("ours", steps), []).append(ours_cpu(n, steps, env, Path(tmp)))
    out: dict[str, float] = {}
    extra = n * (args.steps - args.short)
    for name in ("skeleton", "ours"):
        for role in ("world", "agents", "recorder", "total"):

            def cpu(steps: int, role: str = role, name: str = name) -> float:
                got = runs[(name, steps)]
                return statistics.median(sum(r.values()) if role == "total" else r.get(role, 0.0) for r in got)

            suffix = "" if role == "total" else f"_{role}"
            out[f"{name}_cpu_us_per_robot_step{suffix}_{n}"] = (cpu(args.steps) - cpu(args.short)) * 1e6 / extra
            out[f"{name}_cpu_s_start{suffix}_{n}"] = cpu(args.short) - (cpu(args.steps) - cpu(args.short)) * (
                args.short / (args.steps - args.short)
            )
    out[f"cpu_ratio_{n}"] = out[f"ours_cpu_us_per_robot_step_{n}"] / out[f"skeleton_cpu_us_per_robot_step_{n}"]
    if args.json:
        print(json.dumps(out))
    else:
        print(f"# {n} robots; CPU per robot-step from {args.short}- and {args.steps}-step runs (the difference:")
        print(f"# start-up and shut-down cancel), median of {args.repeats}; cpu_s_start: what is left, the fixed cost")
        for key, value in out.items():
            print(f"{key}: {value:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
