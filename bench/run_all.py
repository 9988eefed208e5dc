"""Run every benchmark and print one JSON object (or name: value lines).

    python bench/run_all.py [--json] [--quick]

Each script measures against its own baseline in the same run: the step time
against the raw Zenoh round trip, the distributed throughput against the
in-process one. `--quick` shrinks every run (well under a minute on 2 cores;
its figures are indicative only). Keys: rtt_us, step_us_<N>, step_ratio_<N>,
join_s_<N>, rss_mb_per_agent, robot_steps_per_s_<N>, robot_steps_per_s_inproc,
kill_detect_ms, and more.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run(script: str, *args: str) -> dict[str, float]:
    """Run bench/<script> with --json and return its figures."""
    done = subprocess.run(
        [sys.executable, str(HERE / script), "--json", *args], capture_output=True, text=True, timeout=3000
    )
    if done.returncode != 0:
        raise RuntimeError(f"{script} failed:\n{done.stderr[-2000:]}")
    data: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return data


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    out: dict[str, float] = {}
    if args.quick:
        out |= run("bench_step.py", "--robots", "1,10", "--steps", "100", "--rtt-count", "500")
        out |= run("bench_scale.py", "--robots", "10", "--steps", "100")
        out |= run("bench_inproc.py", "--repeats", "1", "--steps", "200", "--policies", "pvfh")
        out |= run("bench_faults.py", "--robots", "4", "--kills", "2")
    else:
        out |= run("bench_step.py", "--robots", "1,10,50,100")
        out |= run("bench_scale.py", "--robots", "10,50,100")
        out |= run("bench_inproc.py")
        out |= run("bench_faults.py")
    rss = [v for k, v in out.items() if k.startswith("rss_mb_per_agent_")]
    if rss:
        out["rss_mb_per_agent"] = max(rss)
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in sorted(out.items()):
            print(f"{k}: {v:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
