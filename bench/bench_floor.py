"""The runtime against the floor of its own architecture, side by side: `bench/skeleton.py`.

    python bench/bench_floor.py [--robots 10,100] [--steps 300] [--repeats 3] [--python PY] [--json]

For each N, alternately (skeleton, ours, skeleton, ours, ...): the skeleton
(one router process, N spawned agent processes, msgpack feedback in, pose and
command out, every message recorded to MCAP: `skeleton.py N STEPS --record`)
and `pvfh-orchestrate --robots N --policy pvfh` on sim2 with the coverage stop
off, for the same number of steps. Throughput is robot-steps per second of
stepping (ours: the result's `stepping_s`, first tick to last; the skeleton:
the sum of its step times); join is start to first step (ours: `join_s`; the
skeleton: its `join_s`). Prints medians and the ratios ours / skeleton.

Both run under one interpreter, `--python` (default: this one), so in one
environment: a developer's venv (an editable install, the dev extras) makes
every interpreter's start dearer than a board's core install does, for both
alike (`site` runs the editable install's import finder), and it brings
`typing_extensions`, which msgspec imports where it is installed (into our
world and recorder; our agents hide it, `agent/lean_imports.py`). `--python` of a
venv with the package installed as a user installs it (`pip install .
msgpack`) measures that.

Both run with bytecode caching on (PYTHONDONTWRITEBYTECODE unset, sources
compiled once beforehand), as on a user's machine: this environment sets it,
which would make every one of our agents compile the project at start.
"""

from __future__ import annotations

import argparse
import compileall
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SKELETON = HERE / "skeleton.py"


def bytecode_env() -> dict[str, str]:
    """This environment with bytecode caching on, the project compiled once."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    for part in ("pvfh_swarm", "protocol", "config", "world", "agent", "orchestrator"):
        compileall.compile_dir(str(ROOT / part), quiet=1)
    return env


def skeleton(n: int, steps: int, env: dict[str, str], path: Path, python: str = sys.executable) -> dict[str, float]:
    """One skeleton run: its robot-steps/s and join time."""
    done = subprocess.run(
        [python, str(path), str(n), str(steps), "--record"],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    if done.returncode != 0:
        raise RuntimeError(f"skeleton failed:\n{done.stderr[-2000:]}")
    data = json.loads(done.stdout.strip().splitlines()[-1])
    return {"robot_steps_per_s": float(data["robot_steps_per_s"]), "join_s": float(data["join_s"])}


def ours(n: int, steps: int, env: dict[str, str], out: Path, python: str = sys.executable) -> dict[str, float]:
    """One run of ours: its robot-steps/s of stepping, join time and missed deadlines."""
    argv = [python, "-m", "pvfh_swarm.orchestrator.cli", "--robots", str(n), "--policy", "pvfh"]
    argv += ["--max-steps", str(steps), "--set", "coverage.target_ratio=1.0", "--json", "--no-progress"]
    argv += ["--out", str(out), "--run-id", f"floor-{n}", "--overwrite"]
    # from `out`: in the checkout, `-m` would find its pvfh_swarm/ folder before an installed package
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=900, cwd=out)
    if done.returncode != 0:
        raise RuntimeError(f"pvfh-orchestrate failed:\n{done.stderr[-2000:]}")
    row = json.loads(done.stdout.strip().splitlines()[-1])
    rate = n * row["steps_run"] / row["stepping_s"]
    return {"robot_steps_per_s": rate, "join_s": row["join_s"], "missed": float(row["missed_deadlines"])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", default="10,100")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skeleton", type=Path, default=SKELETON)
    ap.add_argument("--python", default=sys.executable, help="the interpreter of both (default: this one)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    env = bytecode_env()
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in args.robots.split(",")):
            sk, us = [], []
            for _ in range(args.repeats):
                sk.append(skeleton(n, args.steps, env, args.skeleton, args.python))
                us.append(ours(n, args.steps, env, Path(tmp), args.python))
            ours_rate = statistics.median(r["robot_steps_per_s"] for r in us)
            skel_rate = statistics.median(r["robot_steps_per_s"] for r in sk)
            out[f"robot_steps_per_s_{n}"] = ours_rate
            out[f"skeleton_robot_steps_per_s_{n}"] = skel_rate
            out[f"floor_ratio_{n}"] = ours_rate / skel_rate
            out[f"join_s_{n}"] = statistics.median(r["join_s"] for r in us)
            out[f"skeleton_join_s_{n}"] = statistics.median(r["join_s"] for r in sk)
            out[f"join_ratio_{n}"] = out[f"join_s_{n}"] / out[f"skeleton_join_s_{n}"]
            out[f"missed_deadlines_{n}"] = max(r["missed"] for r in us)
    if args.json:
        print(json.dumps(out))
    else:
        print("# bytecode cached (PYTHONDONTWRITEBYTECODE unset); runs alternate skeleton / ours; medians")
        for k, v in out.items():
            unit = " robot-steps/s" if "per_s" in k else (" s" if k.startswith(("join_s", "skeleton_join")) else "")
            print(f"{k}: {v:.3f}{unit}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
