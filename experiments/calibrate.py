"""Calibrate a scenario's `walk.sigma_r_m` by the model's policy-blind rule.

docs/MODEL.md: on the scenario's field with the obstacles removed, the plain
walk (policy `none`) must reach the scenario's goal within its step cap in at
least 95% of 100 seeded runs; `sim1` and `sec3` take the largest such sigma_r
on a 0.5 m grid (the weakest pull that still navigates), `sim2` the smallest
(the strongest pull that still covers). No policy comparison is looked at.

    python -m pvfh_swarm.experiments.calibrate sim1 sim2 sec3 [--runs 100] [--json]

Prints a table of success rate against sigma_r and the chosen value; the
chosen values are frozen into the shipped scenario files and recorded in
`docs/CALIBRATION.md`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.inproc import run_inproc

GRID_STEP_M = 0.5
GRID_MAX_M = 20.0
REQUIRED_RATE = 0.95
SEEDS = range(1, 101)
RULE = {"sim1": "largest", "sec3": "largest", "sim2": "smallest"}


@dataclass(frozen=True)
class Point:
    """Success rate of the plain walk at one sigma_r."""

    sigma_r_m: float
    successes: int
    runs: int

    @property
    def rate(self) -> float:
        """Fraction of runs that reached the goal."""
        return self.successes / self.runs


def success_rate(scenario: str, sigma_r_m: float, seeds: range) -> Point:
    """Run the plain walk without obstacles at `sigma_r_m` over `seeds`."""
    base = RunConfig.from_scenario(
        scenario, run_id=f"cal-{scenario}", policy="none", overrides={"walk.sigma_r_m": sigma_r_m, "obstacles": []}
    )
    wins = 0
    for seed in seeds:
        wins += run_inproc(base.replace(seed=seed)).success
    return Point(sigma_r_m, wins, len(seeds))


def grid() -> list[float]:
    """The sigma_r grid: 0.5, 1.0, ..., GRID_MAX_M."""
    n = round(GRID_MAX_M / GRID_STEP_M)
    return [GRID_STEP_M * (i + 1) for i in range(n)]


def calibrate(scenario: str, seeds: range = SEEDS, workers: int = 0) -> tuple[float | None, list[Point]]:
    """Scan the grid; return the chosen sigma_r (None if no grid value passes) and the scan."""
    rule = RULE.get(scenario, "largest")
    values = grid()
    workers = workers or (os.cpu_count() or 1)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        points = list(pool.map(success_rate, [scenario] * len(values), values, [seeds] * len(values)))
    passing = [p.sigma_r_m for p in points if p.rate >= REQUIRED_RATE]
    if not passing:
        return None, points
    return (max(passing) if rule == "largest" else min(passing)), points


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(
        prog="python -m pvfh_swarm.experiments.calibrate", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("scenarios", nargs="+")
    ap.add_argument("--runs", type=int, default=len(SEEDS), help="seeded runs per grid value (seeds 1..N)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out = {}
    for name in args.scenarios:
        chosen, points = calibrate(name, range(1, args.runs + 1))
        out[name] = {
            "rule": RULE.get(name, "largest"),
            "chosen_sigma_r_m": chosen,
            "scan": [(p.sigma_r_m, p.successes, p.runs) for p in points],
        }
        if not args.json:
            print(f"{name}: rule = {RULE.get(name, 'largest')} sigma_r with >= {REQUIRED_RATE:.0%} success")
            for p in points:
                mark = " <- chosen" if p.sigma_r_m == chosen else ""
                print(f"  sigma_r {p.sigma_r_m:5.1f} m: {p.successes:3d}/{p.runs} reach the goal{mark}")
            print(f"  chosen: {chosen}")
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
