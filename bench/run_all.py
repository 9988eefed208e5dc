"""Run every benchmark and print one JSON object (or name: value lines): the figures of docs/PERFORMANCE.md.

    python bench/run_all.py [--json] [--quick]

Each script measures against its own baseline in the same run: distributed
throughput and join against `bench/skeleton.py` (the floor of the
architecture, runs alternating), the logged in-process run against the bare
mcap Writer, the engine against its own step count. `--quick` shrinks every
run (its figures are indicative only). Keys (issue 19's targets in brackets):

- robot_steps_per_s_N, skeleton_robot_steps_per_s_N, floor_ratio_N for N = 10, 100 [floor_ratio >= 1.0]
- join_s_100, skeleton_join_s_100, join_ratio_100 [join_ratio <= 1.5]
- join_s_500, missed_deadlines_500 [a 30-step run of 500 agents, no missed deadline]
- agent_import_ratio [<= 2: the entry module against `import zenoh, msgspec`], rss_mb_per_agent [<= 32]
- robot_steps_per_s_inproc [>= 50,000], inproc_log_ratio [<= 3]; log_split_*: what of a logged run is which part
- inproc_join_s_N, inproc_step_ms_N for N = 100 ... 4096 [4096 robots, 10 steps, in under 60 s; linear];
  inproc_mixed_join_s_N, inproc_mixed_step_ms_N for N = 100, 1024, 4096: the same, a mixed swarm
- engine_step_us_10 [<= 50], kill_detect_ms [<= 50], the codec's decode and encode times
- CPU per robot-step by process role, ours and the skeleton's, and cpu_ratio_10 (where the cost sits);
  threads_*: the same split by thread, the interpreter's or Zenoh's (needs perf: left out, said so, without it)
- footprint_*: an agent step's instructions and cache misses with the caches emptied, ours and the skeleton's
  (needs valgrind: left out, said so, without it)
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run(script: str, *args: str) -> dict[str, float]:
    """Run bench/<script> with --json and return its figures."""
    done = subprocess.run(
        [sys.executable, str(HERE / script), "--json", *args], capture_output=True, text=True, timeout=3600
    )
    if done.returncode != 0:
        raise RuntimeError(f"{script} failed:\n{done.stderr[-2000:]}")
    sys.stderr.write(done.stderr)  # its notes (e.g. bench_faults' log of an agent gone before its kill)
    data: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    print(f"# {script}: {json.dumps(data)}", file=sys.stderr, flush=True)  # a later failure loses nothing
    return data


def threads(*args: str) -> dict[str, float]:
    """bench_threads.py's figures, or none (and a note) where perf cannot count threads."""
    sys.path.insert(0, str(HERE))
    from bench_threads import perf_usable

    problem = perf_usable()
    if problem is not None:
        print(f"# bench_threads.py left out: {problem}", file=sys.stderr, flush=True)
        return {}
    return run("bench_threads.py", *args)


def footprint(*args: str) -> dict[str, float]:
    """bench_footprint.py's figures, or none (and a note) where valgrind is missing."""
    if shutil.which("valgrind") is None:
        print("# bench_footprint.py left out: valgrind is not installed", file=sys.stderr, flush=True)
        return {}
    return run("bench_footprint.py", *args)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    out: dict[str, float] = {}
    if args.quick:
        out |= run("bench_floor.py", "--robots", "10", "--steps", "200", "--repeats", "1")
        out |= run("bench_scale.py", "--robots", "100", "--steps", "30")
        out |= run("bench_inproc.py", "--repeats", "1", "--steps", "200", "--policies", "pvfh")
        out |= run("bench_log_split.py", "--repeats", "2", "--steps", "200")
        out |= run("bench_inproc_scale.py", "--robots", "100,400")
        out |= run("bench_agent_start.py", "--runs", "3", "--agents", "2")
        out |= run("bench_engine.py", "--robots", "10", "--seeds", "1")
        out |= run("bench_faults.py", "--robots", "4", "--kills", "2")
        out |= run("bench_codec.py", "--samples", "5", "--inner", "500")
        out |= run("bench_cpu.py", "--steps", "400", "--short", "100", "--repeats", "1")
        out |= threads("--repeats", "1", "--steps", "4000", "--window", "1.0", "--settle", "2.0")
        out |= footprint("--steps", "60")
    else:
        out |= run("bench_floor.py", "--robots", "10,100", "--steps", "300", "--repeats", "3")
        out |= run("bench_scale.py", "--robots", "500", "--steps", "30")
        out |= run("bench_inproc.py")
        out |= run("bench_log_split.py")
        out |= run("bench_inproc_scale.py")
        out |= run("bench_inproc_scale.py", "--mixed", "--robots", "100,1024,4096")
        out |= run("bench_agent_start.py")
        out |= run("bench_engine.py")
        out |= run("bench_faults.py")
        out |= run("bench_codec.py")
        out |= run("bench_cpu.py")
        out |= threads()
        out |= footprint()
    if args.json:  # NaN (a figure that could not be taken) as null: standard JSON
        print(json.dumps({k: None if v != v else v for k, v in out.items()}))
    else:
        for k, v in sorted(out.items()):
            print(f"{k}: {v:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
