"""Scale: time until N agent processes have joined, their memory, and distributed throughput.

    python bench/bench_scale.py [--robots 10,50,100] [--steps 400] [--json]

For each N, one real distributed `sim2` run with N robots (its 80% stop off,
so it runs `--steps` steps): `join_s_N` is the time from starting the run
(world and agent processes spawned fresh) to the world's first tick (every
agent joined); `rss_mb_per_agent_N` the median resident memory of the agent
processes, read from /proc while the run goes; `robot_steps_per_s_N` the
robots times steps over the stepping time (first tick to last). Targets
(issue 6): 100 agents joined within 15 s, >= 10,000 robot-steps/s at 100
robots, <= 60 MB per agent; issue 9: 500 agents complete a 30-step run with no
missed deadline (`--robots 500 --steps 30`).

Runs with bytecode caching on (PYTHONDONTWRITEBYTECODE unset for the agents,
the project compiled once beforehand), as on a user's machine.
"""

from __future__ import annotations

import argparse
import compileall
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path


def agent_rss_mb(run_id: str) -> list[float]:
    """Resident memory (MB) of every live agent process of run `run_id`."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
            ours = f"--run-id={run_id}".encode() in cmd or run_id.encode() in cmd  # the orchestrator gives --run-id=ID
            if b"pvfh_swarm.agent.cli" not in cmd or not ours:
                continue
            for line in (entry / "status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    out.append(int(line.split()[1]) / 1024.0)
        except OSError:
            continue
    return out


def scale_run(robots: int, steps: int, out_dir: Path) -> dict[str, float]:
    """One distributed run of `robots` agents; its join time, memory and throughput."""
    from pvfh_swarm.config.record import RunConfig
    from pvfh_swarm.orchestrator.distributed import run_distributed
    from pvfh_swarm.protocol.messages import Tick

    never = ("coverage.target_ratio=1.0",)
    run_id = f"bench-scale-{robots}"
    spec = RunConfig.from_scenario("sim2", run_id=run_id, robots=robots, seed=1, max_steps=steps, overrides=never)
    first: list[float] = []
    last: list[float] = []
    rss: list[float] = []
    sampler: list[threading.Thread] = []

    def on_tick(tick: Tick) -> None:
        now = time.perf_counter()
        if not first:
            first.append(now)
        last[:] = [now]
        if tick.step >= min(20, steps - 1) and not sampler:  # a tick may be skipped under load: >=, not ==
            sampler.append(threading.Thread(target=lambda: rss.extend(agent_rss_mb(run_id)), daemon=True))
            sampler[0].start()

    t0 = time.perf_counter()
    result = run_distributed(spec, out_dir / f"scale-{robots}.mcap", on_tick=on_tick)
    if result.failed or not first:
        raise RuntimeError(f"{robots} robots: run failed: {result.failed}")
    for thread in sampler:
        thread.join(30.0)  # the /proc sampling started during the run
    stepping = last[0] - first[0]
    return {
        f"join_s_{robots}": first[0] - t0,
        f"rss_mb_per_agent_{robots}": statistics.median(rss) if rss else float("nan"),
        f"robot_steps_per_s_{robots}": robots * result.steps_run / stepping if stepping > 0 else float("nan"),
        f"missed_deadlines_{robots}": float(result.missed_deadlines),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", default="10,50,100")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)  # the agents inherit it
    root = Path(__file__).resolve().parent.parent
    for part in ("pvfh_swarm", "protocol", "config", "world", "agent", "orchestrator"):
        compileall.compile_dir(str(root / part), quiet=1)
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in args.robots.split(",")):
            out.update(scale_run(n, args.steps, Path(tmp)))
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            unit = "s" if k.startswith("join") else "MB" if k.startswith("rss") else "robot-steps/s"
            print(f"{k}: {v:.2f} {unit}" if not k.startswith("missed") else f"{k}: {v:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
