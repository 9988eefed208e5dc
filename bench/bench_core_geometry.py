"""Cost of the world's two pure cores: `Geometry.cast` and `CoverageGrid.mark_segments`.

On a shipped scenario (default `sim2`: 8 obstacles, an 80 x 80 coverage grid)
it times, as medians (and minima) over many repetitions:

- `cast_10_us`, `cast_100_us`: one `cast` for 10 / 100 robots at free start
  points, headings uniform, distances Rayleigh(1 m) capped at 3 m (the walk's
  candidate steps); `move_10_us`, `move_100_us`: the same through `move`, the
  form the world step uses;
- `coverage_10_us`: `mark_segments` on those 10 robots' travelled segments;
  every coverage figure marks an empty grid (cleared, untimed, before each
  call: only open cells are tested, so a grid already covered there is cheaper);
- `coverage_10x3m_us`, `coverage_100x3m_us`: ten / a hundred 3 m segments (the
  longest walk step), `coverage_10x15m_us`: ten 15 m ones (a long policy move);
- `numpy_add_10_us`: one `a + b` on 10 floats, the cost of a single numpy call
  on this machine, to scale the others by (both cores are a few tens of calls).

Usage:

    python bench/bench_core_geometry.py
    python bench/bench_core_geometry.py --scenario sim1 --samples 400 --json
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from collections.abc import Callable, Sequence
from functools import partial

import numpy as np
from numpy.typing import NDArray

from pvfh_swarm.config.loader import load_scenario
from pvfh_swarm.world.coverage import CoverageGrid
from pvfh_swarm.world.geometry import Geometry

FloatArray = NDArray[np.float64]


def timing_us(
    call: Callable[[], object], samples: int, inner: int, setup: Callable[[], object] | None = None
) -> tuple[float, float]:
    """Median and minimum over `samples` of the mean time of `inner` calls, in us.

    Without `setup` the calls run back to back; with it, `setup` runs (untimed)
    before each call and only the call itself is timed.
    """
    clock = time.perf_counter_ns
    for _ in range(inner):
        if setup is not None:
            setup()
        call()
    times = []
    for _ in range(samples):
        if setup is None:
            start = clock()
            for _ in range(inner):
                call()
            elapsed = clock() - start
        else:
            elapsed = 0
            for _ in range(inner):
                setup()
                start = clock()
                call()
                elapsed += clock() - start
        times.append(elapsed / inner / 1000.0)
    return statistics.median(times), min(times)


def free_starts(geo: Geometry, n: int, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """`n` start points drawn uniformly over the field's free space."""
    xs: list[float] = []
    ys: list[float] = []
    while len(xs) < n:
        x = float(rng.uniform(0.0, geo.field.width_m))
        y = float(rng.uniform(0.0, geo.field.height_m))
        if geo.is_free(x, y):
            xs.append(x)
            ys.append(y)
    return np.array(xs), np.array(ys)


def segments(
    geo: Geometry, n: int, length_m: float, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """`n` segments of `length_m` from free points, random headings, cut at the first hit."""
    x0, y0 = free_starts(geo, n, rng)
    cast = geo.cast(x0, y0, rng.uniform(-math.pi, math.pi, n), np.full(n, length_m))
    return x0, y0, cast.end_x_m, cast.end_y_m


def run(scenario_name: str, samples: int, inner: int, seed: int) -> dict[str, tuple[float, float]]:
    """All the figures, by name: (median, minimum) in microseconds."""
    scenario = load_scenario(scenario_name)
    geo = Geometry(scenario.field, scenario.obstacles)
    grid = CoverageGrid(scenario.field, scenario.coverage, scenario.obstacles)
    rng = np.random.default_rng(seed)
    out: dict[str, tuple[float, float]] = {}

    a = rng.uniform(size=10)
    b = rng.uniform(size=10)
    out["numpy_add_10_us"] = timing_us(lambda: a + b, samples, inner)

    walk_steps = {}
    for n in (10, 100):
        x, y = free_starts(geo, n, rng)
        heading = rng.uniform(-math.pi, math.pi, n)
        distance = np.minimum(rng.rayleigh(1.0, n), 3.0)
        walk_steps[n] = (x, y, heading, distance)
        out[f"cast_{n}_us"] = timing_us(partial(geo.cast, x, y, heading, distance), samples, inner)
        out[f"move_{n}_us"] = timing_us(partial(geo.move, x, y, heading, distance), samples, inner)

    x, y, heading, distance = walk_steps[10]
    step = geo.cast(x, y, heading, distance)
    travelled = partial(grid.mark_segments, x, y, step.end_x_m, step.end_y_m)
    out["coverage_10_us"] = timing_us(travelled, samples, inner, grid.clear)
    for name, n, length in (("10x3m", 10, 3.0), ("100x3m", 100, 3.0), ("10x15m", 10, 15.0)):
        out[f"coverage_{name}_us"] = timing_us(
            partial(grid.mark_segments, *segments(geo, n, length, rng)), samples, inner, grid.clear
        )
    return out


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--scenario", default="sim2", help="shipped scenario name or path (default sim2)")
    parser.add_argument("--samples", type=int, default=200, help="timed samples per figure (default 200)")
    parser.add_argument("--inner", type=int, default=20, help="calls per sample (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the inputs (default 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    args = parser.parse_args(argv)
    figures = run(args.scenario, args.samples, args.inner, args.seed)
    if args.json:
        medians = {name: median for name, (median, _) in figures.items()}
        minima = {f"{name}_min": low for name, (_, low) in figures.items()}
        print(json.dumps({"scenario": args.scenario, **medians, **minima}))
        return
    for name, (median, low) in figures.items():
        print(f"{name}: {median:.1f} us  (min {low:.1f})")


if __name__ == "__main__":
    main()
