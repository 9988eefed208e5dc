"""Fault detection: time from SIGKILL of an agent process to the world's `robot_lost`.

    python bench/bench_faults.py [--robots 10] [--kills 8] [--json]

One real distributed run; the orchestrator SIGKILLs `--kills` agents at
different steps and logs `robot_killed` at the moment it sends the signal
(orchestrator clock), the world logs `robot_lost` when the robot's liveliness
token goes; the recorder (in the orchestrator) receives both, so the gap is
measured on one clock. Prints the median and the maximum (target, issue 5/6:
median <= 50 ms on loopback).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path


def kill_detect_ms(robots: int, kills: int, out_dir: Path) -> list[float]:
    """SIGKILL-to-robot_lost gaps (ms) of one run."""
    from pvfh_swarm.analysis.logread import read_log
    from pvfh_swarm.config.run import load_run_scenario
    from pvfh_swarm.orchestrator.distributed import Faults, KillPlan, run_distributed
    from pvfh_swarm.orchestrator.runspec import RunSpec
    from pvfh_swarm.protocol.codec import DecodeError, decode
    from pvfh_swarm.protocol.messages import Event

    if kills >= robots:
        raise SystemExit("--kills must be smaller than --robots (someone has to finish the run)")
    steps = 40 * (kills + 2)
    scen = load_run_scenario("sim2", ["coverage.target_ratio=1.0"], robots, steps)
    plan = tuple(KillPlan(robot=r, step=40 * (r + 1)) for r in range(kills))
    path = out_dir / "faults.mcap"
    result = run_distributed(RunSpec("bench-faults", scen, "pvfh", 1, steps, "zenoh"), path, faults=Faults(plan))
    if result.failed:
        raise RuntimeError(result.failed)
    killed: dict[int, int] = {}
    gaps = []
    for rec in read_log(path).messages:
        try:
            msg = decode(rec.payload)
        except DecodeError:
            continue
        if isinstance(msg, Event) and msg.name == "robot_killed":
            killed[msg.robot] = rec.log_time_ns
        elif isinstance(msg, Event) and msg.name == "robot_lost" and msg.robot in killed:
            gaps.append((rec.log_time_ns - killed[msg.robot]) / 1e6)
    return gaps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--kills", type=int, default=8)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        gaps = kill_detect_ms(args.robots, args.kills, Path(tmp))
    out = {
        "kill_detect_ms": statistics.median(gaps),
        "kill_detect_ms_max": max(gaps),
        "kill_detect_samples": float(len(gaps)),
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v:.1f} ms" if "ms" in k else f"{k}: {v:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
