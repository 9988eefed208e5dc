"""Cost of the world's pure step: `WorldEngine.resolve` (cast + coverage + outcome).

    python bench/bench_engine.py [--robots 10,100,500] [--steps 400,200,60] [--seeds 3]
                                 [--baseline REV] [--json]

For each robot count it runs sim2 with its 80% stop disabled (target coverage
1.0) in one process, driven by real `pvfh` brains exactly as the one-process
runner drives them, so every segment, contact and coverage mark is one a run
really makes. Only the engine's `resolve` call is timed (perf_counter_ns around
it), never the brains. Over all the steps of `--seeds` runs it prints the
median (`engine_step_us_<N>`), the 10th and 90th percentiles, and the cost per
robot (`engine_robot_us_<N>`), as `name: value unit` lines or, with `--json`,
one JSON object. Target (issue 9): `engine_step_us_10` <= 50 us.

`--baseline REV` also steps the engine as it was at git revision REV (its
world/engine.py, geometry.py and coverage.py, loaded from `git show`) with the
same commands, alternating which of the two goes first, and checks that both
give the same outcome, message for message: `baseline_engine_step_us_<N>`,
`engine_speedup_<N>` (baseline median / median).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import subprocess
import sys
import tempfile
import time
import types
from collections.abc import Sequence
from pathlib import Path

from pvfh_swarm.agent.brain import RobotBrain
from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.protocol.messages import Command
from pvfh_swarm.world.engine import WorldEngine

ROOT = Path(__file__).resolve().parent.parent
_ENGINE_MODULES = ("coverage", "geometry", "engine")


def baseline_engine(rev: str, workdir: Path) -> type[WorldEngine]:
    """`WorldEngine` as it was at git revision `rev`, imported under a private package name.

    Raises:
        ValueError: `git show` could not read a module at `rev`.
    """
    package = "_engine_baseline"
    sys.modules[package] = types.ModuleType(package)
    module = None
    for name in _ENGINE_MODULES:
        shown = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{rev}:world/{name}.py"], capture_output=True, text=True, check=False
        )
        if shown.returncode != 0:
            raise ValueError(f"--baseline {rev}: {shown.stderr.strip().splitlines()[-1]}")
        text = shown.stdout
        for other in _ENGINE_MODULES:
            text = text.replace(f"pvfh_swarm.world.{other}", f"{package}.{other}")
        path = workdir / f"{name}.py"
        path.write_text(text)
        spec = importlib.util.spec_from_file_location(f"{package}.{name}", path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
    engine: type[WorldEngine] = module.WorldEngine
    return engine


def resolve_times_ns(
    robots: int, steps: int, seed: int, baseline: type[WorldEngine] | None = None, policy: str = "pvfh"
) -> tuple[list[int], list[int]]:
    """The time of every `resolve` of one sim2 run (and of the baseline engine's), in ns.

    Raises:
        AssertionError: the baseline engine's outcome of a step differs.
    """
    config = RunConfig.from_scenario("sim2", robots=robots, max_steps=steps, overrides=["coverage.target_ratio=1.0"])
    scenario = scenario_of(config)
    engine = WorldEngine(scenario)
    other = baseline(scenario) if baseline is not None else None
    brains = {r: RobotBrain(r, policy, scenario, seed) for r in engine.live}
    clock = time.perf_counter_ns
    times: list[int] = []
    baseline_times: list[int] = []
    outcome = engine.start()
    if other is not None and repr(other.start()) != repr(outcome):
        raise AssertionError("baseline differs at step 0")
    while not engine.done:
        commands: dict[int, Command] = {}
        for fb in outcome.feedbacks:
            commands[fb.robot] = brains[fb.robot].on_feedback(fb).command
        theirs_first = other is not None and engine.step % 2 == 1
        if other is not None and theirs_first:
            start = clock()
            theirs = other.resolve(commands)
            baseline_times.append(clock() - start)
        start = clock()
        outcome = engine.resolve(commands)
        times.append(clock() - start)
        if other is not None:
            if not theirs_first:
                start = clock()
                theirs = other.resolve(commands)
                baseline_times.append(clock() - start)
            if repr(theirs) != repr(outcome):
                raise AssertionError(f"baseline differs at step {engine.step}")
    return times, baseline_times


def quantile(values: Sequence[float], q: float) -> float:
    """The q-quantile of `values` (inclusive method)."""
    return statistics.quantiles(values, n=100, method="inclusive")[round(q * 100) - 1]


def figures(robots: int, steps: int, seeds: int, baseline: type[WorldEngine] | None) -> dict[str, float]:
    """Median, p10 and p90 of the step time, the median per robot (and the baseline's), in microseconds."""
    times_us: list[float] = []
    baseline_us: list[float] = []
    for seed in range(1, seeds + 1):
        mine, theirs = resolve_times_ns(robots, steps, seed, baseline)
        times_us += [t / 1000.0 for t in mine]
        baseline_us += [t / 1000.0 for t in theirs]
    median = statistics.median(times_us)
    out = {
        f"engine_step_us_{robots}": median,
        f"engine_step_p10_us_{robots}": quantile(times_us, 0.1),
        f"engine_step_p90_us_{robots}": quantile(times_us, 0.9),
        f"engine_robot_us_{robots}": median / robots,
    }
    if baseline_us:
        out[f"baseline_engine_step_us_{robots}"] = statistics.median(baseline_us)
        out[f"engine_speedup_{robots}"] = statistics.median(baseline_us) / median
    return out


def _default_steps(robots: int) -> int:
    return 400 if robots <= 10 else 200 if robots <= 100 else 60


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--robots", default="10,100,500", help="comma-separated robot counts (default 10,100,500)")
    ap.add_argument(
        "--steps",
        help="steps per run, one value or one per robot count (default 400 up to 10 robots, 200 up to 100, else 60)",
    )
    ap.add_argument("--seeds", type=int, default=3, help="runs (seeds 1..N) per robot count (default 3)")
    ap.add_argument("--baseline", metavar="REV", help="also time the engine of this git revision, side by side")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    args = ap.parse_args(argv)
    try:
        counts = [int(n) for n in args.robots.split(",")]
        steps = [int(n) for n in args.steps.split(",")] if args.steps else [_default_steps(n) for n in counts]
    except ValueError:
        print("--robots and --steps take comma-separated integers", file=sys.stderr)
        return 2
    if len(steps) == 1:
        steps *= len(counts)
    if len(steps) != len(counts) or min(counts) < 1 or min(steps) < 2 or args.seeds < 1:
        print("--steps needs one value (>= 2) per robot count, counts >= 1 and --seeds >= 1", file=sys.stderr)
        return 2
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="engine-baseline-") as tmp:
        try:
            baseline = baseline_engine(args.baseline, Path(tmp)) if args.baseline else None
        except ValueError as err:
            print(err, file=sys.stderr)
            return 2
        for n, k in zip(counts, steps, strict=True):
            out |= figures(n, k, args.seeds, baseline)
    if args.json:
        print(json.dumps(out))
        return 0
    for name, value in out.items():
        unit = "x" if name.startswith("engine_speedup") else "us"
        print(f"{name}: {value:.1f} {unit}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
