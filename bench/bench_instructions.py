"""Instructions per robot-step of the in-process loop, counted by valgrind: a figure the machine's load does not move.

    python bench/bench_instructions.py [--robots 10] [--steps 400] [--short 100] [--policy pvfh]
                                       [--baseline REV] [--json]

The machines here are shared, and a timing taken beside another session's work
can move by 2x; an instruction count does not. This runs a sim2 run in a fresh
interpreter under `valgrind --tool=callgrind` (one BLAS thread), bare
(`run_inproc`, the world and agent nodes on the in-memory bus in virtual time)
and logged (`run_logged`, as `pvfh-orchestrate --inproc` writes its MCAP log),
once with `--steps` steps and once with `--short`, and reports the difference
per robot-step, so start-up and imports cancel out:

- `instructions_per_robot_step_bare`, `instructions_per_robot_step_logged`, and
  `instructions_per_robot_step_log` (logged minus bare: what the log costs);
- with `--baseline REV`: the same for the tree of git revision REV (checked out
  in a temporary worktree, its modules imported in place of this tree's, by the
  package layout of its own pyproject.toml), as `baseline_...`, and
  `instructions_ratio_<bare|logged|log>` (this tree / the baseline).

Both trees run the same engine loops: the baseline's compiled ones are built in
its worktree, and a count of compiled against numpy loops is refused (exit 2;
`PVFH_ENGINE=numpy` counts both with numpy's).

Instructions are not time (a cache miss costs more than an add), but a change
that removes work shows in them whatever the load. Needs valgrind (exit 2
without it); each count takes about a minute.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = """
import sys
from pathlib import Path
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.inproc import run_inproc, run_logged
robots, steps, policy, log = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
never = ("coverage.target_ratio=1.0",)
spec = RunConfig.from_scenario("sim2", robots=robots, max_steps=steps, overrides=never, run_id="count", policy=policy)
run_inproc(spec) if log == "-" else run_logged(spec, Path(log))
try:
    from pvfh_swarm.world.kernel import ENGINE
except ImportError:  # a tree from before the compiled loops: numpy's
    ENGINE = "numpy"
print(f"engine: {ENGINE}")
"""


def import_tree(checkout: Path, into: Path) -> Path:
    """A folder that imports `pvfh_swarm` from `checkout` as installed: links laid out by its package-dir table."""
    layout = tomllib.loads((checkout / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    root = into / "pvfh_swarm"
    root.mkdir(parents=True)
    for entry in (checkout / layout["pvfh_swarm"]).iterdir():
        (root / entry.name).symlink_to(entry)
    for package, folder in layout.items():
        if package != "pvfh_swarm":
            (root / package.split(".", 1)[1]).symlink_to(checkout / folder)
    return into


def build_kernel(checkout: Path) -> None:
    """Build a checkout's compiled engine loops in place, if it has them (a worktree holds only its sources);
    a checkout that cannot build them runs numpy's, which `main` then refuses to compare against the compiled."""
    if (checkout / "world" / "_kernel.c").exists() and (checkout / "setup.py").exists():
        build = [sys.executable, "setup.py", "-q", "build_ext", "--inplace"]
        subprocess.run(build, cwd=checkout, capture_output=True, text=True, timeout=600, check=False)


def instructions(tree: Path | None, robots: int, steps: int, policy: str, logged: bool, work: Path) -> tuple[int, str]:
    """Instructions callgrind counts for one run in a fresh interpreter (tree: import pvfh_swarm from there),
    and the engine's loops it ran (`world.kernel.ENGINE`: compiled or numpy)."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    if tree is not None:
        env |= {"PYTHONSAFEPATH": "1", "PYTHONPATH": str(tree)}
    out, log = work / "callgrind.out", work / "count.mcap"
    log.unlink(missing_ok=True)
    argv = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable, "-c", CHILD]
    argv += [str(robots), str(steps), policy, str(log) if logged else "-"]
    done = subprocess.run(argv, env=env, cwd=work, capture_output=True, text=True, timeout=3600, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"the counted run failed:\n{done.stderr[-2000:]}")
    engine = done.stdout.rsplit("engine: ", 1)[-1].strip()
    for line in out.read_text(errors="replace").splitlines():
        if line.startswith(("summary:", "totals:")):
            return int(line.split()[1]), engine
    raise RuntimeError(f"no instruction total in {out}")


def per_robot_step(tree: Path | None, args: argparse.Namespace, work: Path) -> tuple[dict[str, float], set[str]]:
    """Instructions per robot-step, bare, logged and the log alone, for one tree; and the engines it ran."""
    robot_steps = args.robots * (args.steps - args.short)
    out: dict[str, float] = {}
    engines: set[str] = set()
    for name, logged in (("bare", False), ("logged", True)):
        long, engine = instructions(tree, args.robots, args.steps, args.policy, logged, work)
        short, _ = instructions(tree, args.robots, args.short, args.policy, logged, work)
        engines.add(engine)
        out[f"instructions_per_robot_step_{name}"] = (long - short) / robot_steps
    out["instructions_per_robot_step_log"] = (
        out["instructions_per_robot_step_logged"] - out["instructions_per_robot_step_bare"]
    )
    return out, engines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--short", type=int, default=100, help="the short run's steps, subtracted (default 100)")
    ap.add_argument("--policy", default="pvfh")
    ap.add_argument("--baseline", metavar="REV", help="also count the tree of git revision REV")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if shutil.which("valgrind") is None:
        print("bench_instructions.py: needs valgrind on PATH (apt install valgrind)", file=sys.stderr)
        return 2
    if not 0 < args.short < args.steps or args.robots < 1:
        print(f"bench_instructions.py: need 0 < --short ({args.short}) < --steps ({args.steps}) and --robots >= 1",
              file=sys.stderr)  # fmt: skip
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        out, engines = per_robot_step(None, args, work)
        if args.baseline:
            checkout = work / "baseline"
            add = ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(checkout), args.baseline]
            done = subprocess.run(add, capture_output=True, text=True, check=False)
            if done.returncode != 0:
                print(f"bench_instructions.py: --baseline {args.baseline}: {done.stderr.strip()}", file=sys.stderr)
                return 2
            try:
                build_kernel(checkout)
                base, base_engines = per_robot_step(import_tree(checkout, work / "imports"), args, work)
            finally:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(checkout)], check=False)
            if engines != base_engines:
                print(f"bench_instructions.py: this tree ran the {'/'.join(sorted(engines))} engine and "
                      f"{args.baseline} the {'/'.join(sorted(base_engines))} one: set PVFH_ENGINE "
                      "to count both alike", file=sys.stderr)  # fmt: skip
                return 2
            for key, value in base.items():
                out[f"baseline_{key}"] = value
                out[f"instructions_ratio_{key.rsplit('_', 1)[1]}"] = out[key] / value
    if args.json:
        print(json.dumps(out))
    else:
        for key, value in out.items():
            print(f"{key}: {value:,.3f}" if "ratio" in key else f"{key}: {value:,.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
