"""In-process run at scale: join and step time from 100 to 4,096 robots.

    python bench/bench_inproc_scale.py [--robots 100,400,1024,2048,4096] [--steps 10] [--logged] [--mixed]
                                       [--json]

One sim2 run per robot count (coverage stop off, `--steps` steps), in
process on the virtual-time in-memory bus, as `pvfh-orchestrate --inproc
--robots N --max-steps K` runs it: with `--logged` through `run_logged` to
an MCAP file (every payload and the Foxglove channels), else `run_inproc`
bare; with `--mixed` a mixed swarm (`--policy-map`: the lower half of the
robots pvfh, the upper half stress, so the run record names every robot).
Each run is a fresh interpreter, so one count's garbage and caches do
not carry into the next. Per count it prints the run's own timings:
`inproc_join_s_<N>` (start to the first step: every agent joined),
`inproc_step_ms_<N>` (stepping time per step), `inproc_robot_step_us_<N>`
(per robot-step: flat when the step grows linearly), `inproc_wall_s_<N>` (the
run, without the interpreter's start and the imports) and
`inproc_process_s_<N>` (the whole process, as a user waits for it); with
`--mixed` the same keys begin `inproc_mixed_`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_CHILD = """
import json, sys, time
from pathlib import Path
t0 = time.perf_counter()
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.inproc import run_inproc, run_logged
robots, steps, log, mixed = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4] == "1"
never = ("coverage.target_ratio=1.0",)
half = robots // 2
mix = {"policy_map": f"0-{half - 1}=pvfh,{half}-{robots - 1}=stress"} if mixed and robots > 1 else {}
spec = RunConfig.from_scenario(
    "sim2", run_id=f"scale-{robots}", robots=robots, seed=1, max_steps=steps, overrides=never, **mix
)
t = time.perf_counter()
result = run_logged(spec, Path(log)) if log else run_inproc(spec)
wall_s = time.perf_counter() - t
assert result.failed is None and result.steps_run == steps, result.failed
print(json.dumps({**result.timings, "run_s": wall_s}))
"""


def measure(robots: int, steps: int, log: str, mixed: bool = False) -> dict[str, float]:
    """The timings of one run of `robots` robots in a fresh interpreter (`mixed`: half pvfh, half stress)."""
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(robots), str(steps), log, "1" if mixed else "0"],
        capture_output=True,
        text=True,
        check=True,
    )
    timings: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return timings


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--robots", default="100,400,1024,2048,4096", help="comma-separated robot counts")
    ap.add_argument("--steps", type=int, default=10, help="steps per run (default 10)")
    ap.add_argument("--logged", action="store_true", help="log each run to MCAP as the CLI does")
    ap.add_argument("--mixed", action="store_true", help="a mixed swarm: half the robots pvfh, half stress")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    args = ap.parse_args(argv)
    try:
        counts = [int(n) for n in args.robots.split(",")]
    except ValueError:
        print("error: --robots takes comma-separated integers", file=sys.stderr)
        return 2
    if min(counts) < 1 or args.steps < 1:
        print("error: --robots and --steps must be >= 1", file=sys.stderr)
        return 2
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="inproc-scale-") as tmp:
        for n in counts:
            log = str(Path(tmp) / f"scale-{n}.mcap") if args.logged else ""
            started = time.perf_counter()
            t = measure(n, args.steps, log, args.mixed)
            pre = "inproc_mixed_" if args.mixed else "inproc_"
            out[f"{pre}join_s_{n}"] = t["join_s"]
            out[f"{pre}step_ms_{n}"] = 1000.0 * t["stepping_s"] / args.steps
            out[f"{pre}robot_step_us_{n}"] = 1e6 * t["stepping_s"] / (args.steps * n)
            out[f"{pre}wall_s_{n}"] = t["run_s"]
            out[f"{pre}process_s_{n}"] = time.perf_counter() - started
            if not args.json:
                print(" ".join(f"{k}: {out[k]:.3f}" for k in out if k.endswith(f"_{n}")), flush=True)
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
