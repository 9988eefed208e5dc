"""A 1,000-run in-process sweep of sim1 (1 robot, 200 steps) on the local executor: target under 2 minutes.

Writes a spec (sim1, policies backstep, stress, vfh, pvfh, `--runs` seeds each; 250 seeds
make the 1,000 runs) into a temporary folder and runs ``pvfh-experiment sweep SPEC --out DIR
--jobs N`` as a user would, once with the analysis and once more to time a resume:

- `sweep_s`: the whole command, jobs, analysis, runs.parquet, steps.parquet and REPORT.md
  (target < 120 s for 1,000 runs on this project's 2-core machine);
- `jobs_s`: the jobs alone (the command's own "ran N jobs in S s" line);
- `runs_per_s`: runs over `jobs_s`;
- `resume_s`: the same command again, every log already complete (nothing to run, the analysis redone);
- `runs`, `workers`: the sweep's size and the pool's.

Also prints the load average before and after (the machine may be shared).

Usage:

    python bench/bench_sweep.py [--runs 250] [--jobs N] [--json] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SPEC = """
name = "bench-sweep"
description = "sim1, one robot, 200 steps: the sweep benchmark"
runs = {runs}
inproc = true
scenarios = ["sim1"]
policies = ["backstep", "stress", "vfh", "pvfh"]
robots = [1]
max_steps = 200
"""


def command(spec: Path, out: Path, jobs: int | None) -> list[str]:
    exe = Path(sys.executable).with_name("pvfh-experiment")
    argv = [str(exe)] if exe.exists() else [sys.executable, "-m", "pvfh_swarm.experiments.cli"]
    argv += ["sweep", str(spec), "--out", str(out)]
    return argv + (["--jobs", str(jobs)] if jobs else [])


def timed(argv: list[str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, timeout=3000)
    took = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed:\n{done.stderr[-3000:]}")
    return took, done.stdout


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=250, help="seeds per policy (4 policies)")
    ap.add_argument("--jobs", type=int, default=None, help="pool size (default: the command's, the cores)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--keep", type=Path, default=None, help="run in this folder and keep it")
    args = ap.parse_args(argv)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="pvfh-bench-sweep-") as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        spec = folder / "bench.toml"
        spec.write_text(SPEC.format(runs=args.runs), encoding="utf-8")
        out = folder / "out"
        sweep_s, stdout = timed(command(spec, out, args.jobs))
        ran = re.search(r"ran (\d+) jobs in ([0-9.]+) s", stdout)
        pool = re.search(r"local process pool of (\d+)", stdout)
        resume_s, _ = timed(command(spec, out, args.jobs))
    jobs_s = float(ran.group(2)) if ran else float("nan")
    runs = int(ran.group(1)) if ran else 0
    figures = {
        "sweep_s": round(sweep_s, 2),
        "jobs_s": jobs_s,
        "runs_per_s": round(runs / jobs_s, 1) if jobs_s else float("nan"),
        "resume_s": round(resume_s, 2),
        "runs": runs,
        "workers": int(pool.group(1)) if pool else 1,
        "load_before": round(load_before[0], 2),
        "load_after": round(os.getloadavg()[0], 2),
    }
    if args.json:
        print(json.dumps(figures))
    else:
        for k, v in figures.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
