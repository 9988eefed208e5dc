"""In-process speed on sim2: robot-steps per second of the one-process runner.

    python bench/bench_inproc.py [--repeats 5] [--steps 400] [--robots 10] [--json]

Runs sim2 with its 80% stop disabled (target coverage 1.0), so every run is
the full step count, for each policy: the bare loop (no log) and the loop with
every message encoded and written to MCAP, side by side in one run. Prints
medians as `name: value unit` lines (or one JSON object with --json).
Target (issue 2): >= 50,000 robot-steps/s on one core for the bare loop.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from pvfh_swarm.config.policies import BUILTIN_POLICIES as POLICY_NAMES
from pvfh_swarm.config.run import load_run_scenario
from pvfh_swarm.orchestrator.inproc import run_inproc, run_logged
from pvfh_swarm.orchestrator.runspec import RunSpec


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--policies", default=",".join(POLICY_NAMES))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    scen = load_run_scenario("sim2", ["coverage.target_ratio=1.0"], args.robots, args.steps)
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for policy in args.policies.split(","):
            bare, logged = [], []
            for k in range(args.repeats):
                spec = RunSpec(f"bench-{policy}-{k}", scen, policy, k + 1, args.steps, "inproc")
                t = time.perf_counter()
                r = run_inproc(spec)
                bare.append(r.steps_run * args.robots / (time.perf_counter() - t))
                t = time.perf_counter()
                r = run_logged(spec, Path(tmp) / f"{policy}-{k}.mcap")
                logged.append(r.steps_run * args.robots / (time.perf_counter() - t))
            out[f"robot_steps_per_s_{policy}"] = statistics.median(bare)
            out[f"robot_steps_per_s_{policy}_logged"] = statistics.median(logged)
    out["robot_steps_per_s_inproc"] = statistics.median(out[f"robot_steps_per_s_{p}"] for p in args.policies.split(","))
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v:.0f} robot-steps/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
