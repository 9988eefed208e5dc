"""A swarm over a router mesh against the same swarm on one router: join time, throughput, memory, router CPU.

    nice -n 10 python bench/bench_mesh_scale.py [--robots 50,200] [--sites 3] [--steps 30] [--json]

For each N, two real distributed `sim2` runs of `--steps` steps (the 80% stop
off) with N agent processes: one with `--sites 1` (every agent on the world's
embedded router R0) and one with `--sites S` (a `pvfh-router` per further site,
meshed, the robots spread over them; `orchestrator/sites.py`). Per run:

- `join_s`: from starting the run to the world's first tick (every agent joined);
- `robot_steps_per_s`: robots x steps over the stepping time (first tick to last);
- `pss_mb_per_agent`: median PSS of the agent processes (`/proc/PID/smaps_rollup`),
  sampled once, at the first tick (every agent joined);
- `cpu_ms_per_robot_step_<router>`: CPU time (user + system, `/proc/PID/stat`) each
  router process spent from the first tick to the last it was seen up at, over the
  robot-steps in between; `r0` is the world process (the world and its embedded router together),
  `site<k>` the `pvfh-router` of site k;
- `missed_deadlines`, and `repeats`: feedback the world sent more than once (counted
  in the run's MCAP log), which must stay near 0 as the swarm grows: the world
  repeats a step's feedback no sooner than 4 x the time half the swarm took to
  answer the last step (`world.node.RESEND_SLACK`), counted anew from each answer.
  `missed_deadlines` must be 0: the deadline too is counted anew from each answer.

A 1,000-robot run (issue 22) is `nice -n 10 python bench/bench_mesh_scale.py
--robots 1000 --steps 30`: about 17 GB of PSS; decide before running it on a
shared machine.
"""

from __future__ import annotations

import argparse
import collections
import compileall
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

_TICKS_PER_S = os.sysconf("SC_CLK_TCK")


def _cmdline(pid: str) -> list[bytes]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return []


def run_processes(run_id: str) -> dict[str, list[int]]:
    """The run's processes by role: `agent` (every agent), `r0` (the world) and each site router's name."""
    out: dict[str, list[int]] = collections.defaultdict(list)
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        cmd = _cmdline(entry.name)
        if f"--run-id={run_id}".encode() not in cmd and run_id.encode() not in cmd:  # the orchestrator's, the tests'
            continue
        if b"pvfh_swarm.agent.cli" in cmd:
            out["agent"].append(int(entry.name))
        elif b"pvfh_swarm.world.cli" in cmd:
            out["r0"].append(int(entry.name))
        elif b"--name" in cmd and any(b"router" in part for part in cmd):
            out[cmd[cmd.index(b"--name") + 1].decode()].append(int(entry.name))
    return out


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of `pid` so far (NaN once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / _TICKS_PER_S


def pss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def repeats(path: Path) -> int:
    """Feedback payloads the log holds more than once per (robot, step): the world's repeats."""
    from pvfh_swarm.orchestrator.log.reader import read_log
    from pvfh_swarm.protocol.codec import DecodeError, decode
    from pvfh_swarm.protocol.messages import Feedback

    seen: collections.Counter[tuple[int, int]] = collections.Counter()
    for rec in read_log(path).messages:
        try:
            msg = decode(rec.payload)
        except DecodeError:
            continue
        if isinstance(msg, Feedback):
            seen[(msg.robot, msg.step)] += 1
    return sum(n - 1 for n in seen.values())


def mesh_run(robots: int, sites: int, steps: int, out_dir: Path) -> dict[str, float]:
    """One distributed run of `robots` agents over `sites` routers; its figures, keyed `<name>_<robots>_s<sites>`."""
    from pvfh_swarm.config.record import RunConfig
    from pvfh_swarm.orchestrator.distributed import run_distributed
    from pvfh_swarm.orchestrator.runs import Zenoh
    from pvfh_swarm.protocol.messages import Tick

    never = ("coverage.target_ratio=1.0",)
    run_id = f"bench-mesh-{robots}-s{sites}"
    spec = RunConfig.from_scenario("sim2", run_id=run_id, robots=robots, seed=1, max_steps=steps, overrides=never)
    ticks: list[tuple[float, int]] = []
    routers: dict[str, list[int]] = {}
    cpu: list[tuple[int, dict[str, float]]] = []
    """(step, CPU s of each router) at each tick once the routers are known, while they all are up."""
    pss: list[float] = []
    lock = threading.Lock()
    threads: list[threading.Thread] = []

    def sample_cpu(step: int) -> None:
        with lock:
            now = {k: sum(cpu_s(p) for p in v) for k, v in routers.items()}
            if routers and all(x == x for x in now.values()):  # not NaN: every router still up
                cpu.append((step, now))

    def first_sample() -> None:
        procs = run_processes(run_id)
        with lock:
            routers.update({k: v for k, v in procs.items() if k != "agent"})
        sample_cpu(ticks[0][1])
        found = [pss_mb(p) for p in procs.get("agent", [])]  # every agent has joined: its steady footprint
        pss.extend(x for x in found if x is not None)

    def on_tick(tick: Tick) -> None:
        now = time.perf_counter()
        ticks.append((now, tick.step))
        if len(ticks) == 1:
            threads.append(threading.Thread(target=first_sample, daemon=True))
            threads[-1].start()
        else:
            sample_cpu(tick.step)

    path = out_dir / f"{run_id}.mcap"
    t0 = time.perf_counter()
    result = run_distributed(spec, path, transport=Zenoh(sites=sites), on_tick=on_tick)
    for thread in threads:
        thread.join(60.0)
    if result.failed or len(ticks) < 2:
        raise RuntimeError(f"{robots} robots over {sites} sites: run failed: {result.failed}")
    (first_t, first_step), (last_t, last_step) = ticks[0], ticks[-1]
    robot_steps = robots * (last_step - first_step)
    tag = f"{robots}_s{sites}"
    out = {
        f"join_s_{tag}": first_t - t0,
        f"robot_steps_per_s_{tag}": robot_steps / (last_t - first_t) if last_t > first_t else float("nan"),
        f"pss_mb_per_agent_{tag}": statistics.median(pss) if pss else float("nan"),
        f"missed_deadlines_{tag}": float(result.missed_deadlines),
        f"repeats_{tag}": float(repeats(path)),
    }
    if len(cpu) >= 2 and cpu[-1][0] > cpu[0][0]:
        (step0, cpu0), (step1, cpu1) = cpu[0], cpu[-1]
        for name in sorted(cpu0):
            spent = cpu1[name] - cpu0[name]
            out[f"cpu_ms_per_robot_step_{name}_{tag}"] = 1000.0 * spent / (robots * (step1 - step0))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", default="50,200", help="comma-separated swarm sizes (default 50,200)")
    ap.add_argument("--sites", type=int, default=3, help="sites of the mesh run (default 3; 1 is always run too)")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    sizes = [int(x) for x in args.robots.split(",")]
    if args.sites < 2 or any(n < args.sites for n in sizes) or args.steps < 2:
        print("error: --sites must be >= 2, every --robots >= --sites, --steps >= 2", file=sys.stderr)
        return 2
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)  # the agents inherit it
    root = Path(__file__).resolve().parent.parent
    for part in ("pvfh_swarm", "protocol", "config", "world", "agent", "orchestrator"):
        compileall.compile_dir(str(root / part), quiet=1)
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            for sites in (1, args.sites):
                out.update(mesh_run(n, sites, args.steps, Path(tmp)))
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            unit = {"join": "s", "robot": "robot-steps/s", "pss": "MB", "cpu": "ms"}.get(k.split("_")[0], "")
            print(f"{k}: {v:.3f} {unit}".rstrip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
