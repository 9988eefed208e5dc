"""Cost of the world's pure step: `WorldEngine.resolve` (cast + coverage + outcome).

    python bench/bench_engine.py [--robots 10,100,500] [--steps 400,200,60] [--seeds 3] [--json]

For each robot count it runs sim2 with its 80% stop disabled (target coverage
1.0) in one process, driven by real `pvfh` brains exactly as the one-process
runner drives them, so every segment, contact and coverage mark is one a run
really makes. Only the engine's `resolve` call is timed (perf_counter_ns around
it), never the brains. Over all the steps of `--seeds` runs it prints the
median (`engine_step_us_<N>`), the 10th and 90th percentiles, and the cost per
robot (`engine_robot_us_<N>`), as `name: value unit` lines or, with `--json`,
one JSON object. Target (issue 9): `engine_step_us_10` <= 50 us.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Sequence

from pvfh_swarm.agent.brain import RobotBrain
from pvfh_swarm.config.run import load_run_scenario
from pvfh_swarm.protocol.messages import Command
from pvfh_swarm.world.engine import WorldEngine


def resolve_times_ns(robots: int, steps: int, seed: int, policy: str = "pvfh") -> list[int]:
    """The time of every `resolve` of one sim2 run of `robots` robots and `steps` steps, in ns."""
    scenario = load_run_scenario("sim2", ["coverage.target_ratio=1.0"], robots, steps)
    engine = WorldEngine(scenario)
    brains = {r: RobotBrain(r, policy, scenario, seed) for r in engine.live}
    clock = time.perf_counter_ns
    times: list[int] = []
    outcome = engine.start()
    while not engine.done:
        commands: dict[int, Command] = {}
        for fb in outcome.feedbacks:
            commands[fb.robot] = brains[fb.robot].on_feedback(fb).command
        start = clock()
        outcome = engine.resolve(commands)
        times.append(clock() - start)
    return times


def quantile(values: Sequence[float], q: float) -> float:
    """The q-quantile of `values` (inclusive method)."""
    return statistics.quantiles(values, n=100, method="inclusive")[round(q * 100) - 1]


def figures(robots: int, steps: int, seeds: int) -> dict[str, float]:
    """Median, p10 and p90 of the step time, and the median per robot, in microseconds."""
    times_us = [t / 1000.0 for seed in range(1, seeds + 1) for t in resolve_times_ns(robots, steps, seed)]
    median = statistics.median(times_us)
    return {
        f"engine_step_us_{robots}": median,
        f"engine_step_p10_us_{robots}": quantile(times_us, 0.1),
        f"engine_step_p90_us_{robots}": quantile(times_us, 0.9),
        f"engine_robot_us_{robots}": median / robots,
    }


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--robots", default="10,100,500", help="comma-separated robot counts (default 10,100,500)")
    ap.add_argument("--steps", default="400,200,60", help="steps per run, one per robot count (default 400,200,60)")
    ap.add_argument("--seeds", type=int, default=3, help="runs (seeds 1..N) per robot count (default 3)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    args = ap.parse_args(argv)
    counts = [int(n) for n in args.robots.split(",")]
    steps = [int(n) for n in args.steps.split(",")]
    if len(steps) == 1:
        steps *= len(counts)
    if len(steps) != len(counts) or min(counts) < 1 or min(steps) < 2 or args.seeds < 1:
        ap.error("--steps needs one value (>= 2) per robot count, counts >= 1 and --seeds >= 1")
    out: dict[str, float] = {}
    for n, k in zip(counts, steps, strict=True):
        out |= figures(n, k, args.seeds)
    if args.json:
        print(json.dumps(out))
        return
    for name, value in out.items():
        print(f"{name}: {value:.1f} us")


if __name__ == "__main__":
    main()
