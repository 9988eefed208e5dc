"""Lockstep step time of the distributed runtime against the raw Zenoh round trip.

    python bench/bench_step.py [--robots 10] [--steps 400] [--rtt-count 2000] [--json]

In one run: (1) the raw Zenoh ping-pong between two processes on this machine
(`bench/bench_rtt.py`, the floor), then (2) a real distributed `sim2` run, one
process per robot, its 80% stop disabled so it runs every step, from which the
step time is the interval between consecutive `Tick`s as the recorder received
them (steps 0-10 are warm-up and left out). Prints medians and 99th
percentiles, and the ratio step / RTT (issue 3 target: <= 3 with 10 agents).
`--robots` takes a comma list (e.g. 1,10,50,100) for the scale table.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
WARMUP_STEPS = 10


def raw_rtt_us(count: int) -> dict[str, float]:
    """Median and p99 raw Zenoh RTT from bench_rtt.py, in microseconds."""
    out = subprocess.run(
        [sys.executable, str(HERE / "bench_rtt.py"), "--count", str(count), "--json"],
        check=True,
        capture_output=True,
        text=True,
        timeout=300,
    )
    data = json.loads(out.stdout.strip().splitlines()[-1])
    return {"rtt_us": float(data["rtt_us_median"]), "rtt_us_p99": float(data["rtt_us_p99"])}


def percentile(values: list[float], q: float) -> float:
    """The q-quantile (0..1) by nearest rank."""
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


def step_times_us(robots: int, steps: int, out_dir: Path) -> tuple[list[float], int, float]:
    """Tick intervals (us), missed deadlines and wall time of one distributed run."""
    import time

    from pvfh_swarm.config.record import RunConfig
    from pvfh_swarm.orchestrator.distributed import run_distributed
    from pvfh_swarm.orchestrator.log.reader import read_log
    from pvfh_swarm.protocol.codec import decode
    from pvfh_swarm.protocol.messages import Tick

    never = ("coverage.target_ratio=1.0",)
    spec = RunConfig.from_scenario(
        "sim2", run_id=f"bench-step-{robots}", robots=robots, seed=1, max_steps=steps, overrides=never
    )
    path = out_dir / f"step-{robots}.mcap"
    t = time.perf_counter()
    result = run_distributed(spec, path)
    wall = time.perf_counter() - t
    if result.failed:
        raise RuntimeError(f"run failed: {result.failed}")
    ticks = [(r.log_time_ns, decode(r.payload)) for r in read_log(path).messages if r.topic.endswith("/world/step")]
    times = [t for t, m in ticks if isinstance(m, Tick) and m.step >= WARMUP_STEPS]
    return [(b - a) / 1e3 for a, b in itertools.pairwise(times)], result.missed_deadlines, wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", default="10", help="comma list of agent counts")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--rtt-count", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out: dict[str, float] = raw_rtt_us(args.rtt_count)
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in args.robots.split(",")):
            dt, missed, wall = step_times_us(n, args.steps, Path(tmp))
            out[f"step_us_{n}"] = statistics.median(dt)
            out[f"step_us_p99_{n}"] = percentile(dt, 0.99)
            out[f"step_ratio_{n}"] = out[f"step_us_{n}"] / out["rtt_us"]
            out[f"robot_steps_per_s_{n}"] = n * 1e6 / statistics.median(dt)
            out[f"missed_deadlines_{n}"] = float(missed)
            out[f"run_wall_s_{n}"] = wall
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            unit = "us" if "_us" in k else ("x" if "ratio" in k else ("s" if k.endswith("_s") or "_s_" in k else ""))
            if k.startswith("robot_steps_per_s"):
                unit = "robot-steps/s"
            print(f"{k}: {v:.1f} {unit}".rstrip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
