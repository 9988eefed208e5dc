"""Where a distributed run's CPU goes by thread, ours against `bench/skeleton.py`: the interpreter or Zenoh.

    python bench/bench_threads.py [--robots 10] [--steps 9000] [--repeats 3] [--window 2.0] [--json]

Alternately (skeleton, ours, ...), starts a long run of each (`skeleton.py N
STEPS --record`; `pvfh-orchestrate --robots N --policy pvfh` on sim2 with its
field never covered) and, once it is stepping, counts the CPU time of every
thread of every process of the run for `--window` seconds with `perf stat
--per-thread -e task-clock` (exact to the microsecond; /proc's per-thread
figures are whole clock ticks, 10 ms, too coarse for this). Threads are put in
their process's role (world, agents, recorder: as `bench_cpu.py`) and kind:
`python` (the interpreter's threads, named python*: every callback runs on
one, and a `put` runs on its caller's) or `zenoh` (Zenoh's runtime: its tx,
rx, accept, app and net workers). Each figure is CPU microseconds per
robot-step: the window's CPU over the robot-steps the run made in it, at the
run's mean stepping rate (a window well inside the stepping, checked).
Prints medians (with each kind's mean stepping rate) and the ratios ours /
skeleton of the Python and the Zenoh totals. Needs `perf` allowed to watch
this user's processes (exit 2 without).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_cpu import descendants, role_of, spawned_of
from bench_floor import SKELETON, bytecode_env

ROLES = ("world", "agents", "recorder")
KINDS = ("python", "zenoh")
MARGIN_S = 0.5
"""The least time between the window and the start or end of the stepping."""


def perf_usable() -> str | None:
    """Why `perf stat` cannot count a thread's task-clock here (None: it can)."""
    if shutil.which("perf") is None:
        return "perf is not installed"
    done = subprocess.run(["perf", "stat", "-e", "task-clock", "true"], capture_output=True, text=True)
    return None if done.returncode == 0 else f"perf stat fails: {done.stderr.strip()[-200:]}"


def argv_of(kind: str, n: int, steps: int, out: Path) -> list[str]:
    if kind == "skeleton":
        return [sys.executable, str(SKELETON), str(n), str(steps), "--record"]
    argv = [sys.executable, "-m", "pvfh_swarm.orchestrator.cli", "--robots", str(n), "--policy", "pvfh"]
    argv += ["--max-steps", str(steps), "--set", "coverage.target_ratio=1.0", "--set", "coverage.radius_m=0.001"]
    return [*argv, "--json", "--no-progress", "--out", str(out), "--run-id", f"threads-{n}", "--overwrite"]


def roles_of(kind: str, root: int) -> dict[int, str]:
    """The run's live processes by role (`bench_cpu.role_of`), those of no role left out."""
    tree = {root: "", **descendants(root)}
    spawned = spawned_of(tree)
    roles = {pid: role_of(kind, pid, cmd, root, spawned) for pid, cmd in tree.items()}
    return {pid: role for pid, role in roles.items() if role != "other"}


def stepping(kind: str, stdout: str, n: int) -> tuple[float, float, float]:
    """The run's mean rate (robot-steps/s) and when its stepping began and ended (s after its start, about)."""
    row = json.loads(stdout.strip().splitlines()[-1])
    if kind == "skeleton":
        rate = float(row["robot_steps_per_s"])
        return rate, float(row["join_s"]), float(row["join_s"]) + n * int(row["steps"]) / rate
    rate = n * row["steps_run"] / row["stepping_s"]
    return rate, float(row["join_s"]), float(row["join_s"]) + float(row["stepping_s"])


def one_run(kind: str, args: argparse.Namespace, env: dict[str, str], out: Path) -> dict[str, float]:
    """CPU us per robot-step by role and kind of one run."""
    n = args.robots
    t0 = time.monotonic()
    proc = subprocess.Popen(argv_of(kind, n, args.steps, out), env=env, cwd=out, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    try:
        while len([r for r in roles_of(kind, proc.pid).values() if r == "agents"]) < n:
            if proc.poll() is not None or time.monotonic() - t0 > 300:
                raise RuntimeError(f"{kind}: its agents never all started")
            time.sleep(0.1)
        time.sleep(args.settle)
        begin = time.monotonic() - t0
        roles = roles_of(kind, proc.pid)
        threads = {tid: roles[pid] for pid in roles for tid in os.listdir(f"/proc/{pid}/task")}
        watch = ["perf", "stat", "--per-thread", "-x", ",", "-e", "task-clock", "-p", ",".join(map(str, roles))]
        counted = subprocess.run([*watch, "--", "sleep", str(args.window)], capture_output=True, text=True)
        end = time.monotonic() - t0
        stdout, stderr = proc.communicate(timeout=1800)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if proc.returncode != 0:
        raise RuntimeError(f"{kind} failed:\n{stderr[-2000:]}")
    rate, first, last = stepping(kind, stdout, n)
    if begin < first + MARGIN_S or end > last - MARGIN_S:
        why = f"window {begin:.1f}-{end:.1f} s, stepping {first:.1f}-{last:.1f} s"
        raise RuntimeError(f"{kind}: the window is not inside the stepping ({why}): raise --steps or --settle")
    ms: dict[str, float] = {}
    for line in counted.stderr.splitlines():  # CSV: "<comm>-<tid>,<msec>,msec,task-clock,..."
        fields = line.split(",")
        if len(fields) < 4 or fields[3] != "task-clock" or not fields[1].replace(".", "", 1).isdigit():
            continue  # "<not counted>": a thread that did not run in the window
        name, tid = fields[0].rsplit("-", 1)
        if tid in threads:  # a thread started after the listing (none, in a run's steady state) is not counted
            key = f"{threads[tid]}_{'python' if name.startswith('python') else 'zenoh'}"
            ms[key] = ms.get(key, 0.0) + float(fields[1])
    robot_steps = rate * (end - begin)
    return {key: value * 1000.0 / robot_steps for key, value in ms.items()} | {"rate": rate}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--steps", type=int, default=9000, help="steps of each run (its stepping must outlast the window)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--window", type=float, default=2.0, help="seconds counted, in the middle of each run")
    ap.add_argument("--settle", type=float, default=3.0, help="seconds from the last agent's start to the window")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    problem = perf_usable()
    if problem is not None:
        print(f"error: {problem}: bench_threads.py needs perf's per-thread task-clock", file=sys.stderr)
        return 2
    env = bytecode_env()
    runs: dict[str, list[dict[str, float]]] = {"skeleton": [], "ours": []}
    with tempfile.TemporaryDirectory(prefix="bench-threads-") as tmp:
        for _ in range(args.repeats):
            for kind in runs:
                runs[kind].append(one_run(kind, args, env, Path(tmp)))
    out: dict[str, float] = {}
    n = args.robots
    for kind, rows in runs.items():
        for role in ROLES:
            for part in KINDS:
                out[f"threads_{kind}_{role}_{part}_us_{n}"] = statistics.median(
                    r.get(f"{role}_{part}", 0.0) for r in rows
                )
        out[f"threads_{kind}_robot_steps_per_s_{n}"] = statistics.median(r["rate"] for r in rows)
        for part in KINDS:
            out[f"threads_{kind}_{part}_us_{n}"] = statistics.median(
                sum(r.get(f"{role}_{part}", 0.0) for role in ROLES) for r in rows
            )
    for part in KINDS:
        out[f"threads_{part}_ratio_{n}"] = out[f"threads_ours_{part}_us_{n}"] / out[f"threads_skeleton_{part}_us_{n}"]
    if args.json:
        print(json.dumps(out))
    else:
        window = f"a {args.window} s window mid-run, median of {args.repeats}"
        print(f"# {n} robots; CPU us per robot-step by thread kind, {window}")
        for key, value in out.items():
            print(f"{key}: {value:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
