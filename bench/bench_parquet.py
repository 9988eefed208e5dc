"""Loading ``runs.parquet`` of a large sweep: 10,000 runs into polars in well under the 1 s target.

Builds `--runs` synthetic run rows (sim1/sim2/sec3 x five policies x three variants,
seeds 1..; a tenth of them failed, every field filled as `analysis.reading` fills it)
and `--steps` long-table rows per run, writes both through
`analysis.parquet.write_parquet` (the writer `pvfh-analyze --parquet` uses, with two
extra per-run columns as a sweep adds them), then times, as medians over `--repeats`:

- `runs_load_polars_s`: ``polars.read_parquet(runs.parquet)`` (target < 1 s at 10,000 runs);
- `runs_load_pandas_s`: ``pandas.read_parquet(runs.parquet)`` (if pandas is installed);
- `steps_load_polars_s`: ``polars.read_parquet(steps.parquet)``;
- `write_s`: the write of both files (once);
- `runs_mb`, `steps_mb`: the file sizes; `runs`, `steps_rows`: the table sizes.

Usage:

    python bench/bench_parquet.py [--runs 10000] [--steps 100] [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import polars as pl

from pvfh_swarm.analysis.parquet import write_parquet
from pvfh_swarm.analysis.tables import SOURCE_METADATA, SOURCE_RECOMPUTED, LongTable, RunRow

SCENARIOS = ("sim1", "sim2", "sec3")
POLICIES = ("none", "backstep", "stress", "vfh", "pvfh")
VARIANTS = ((), ("pvfh.scope=on_contact",), ("walk.sigma_r_m=4.0",))


def synthetic_runs(n: int, rng: np.random.Generator) -> list[RunRow]:
    """`n` run rows with the spread of values a sweep produces."""
    rows = []
    for i in range(n):
        scen, policy, overrides = SCENARIOS[i % 3], POLICIES[(i // 3) % 5], VARIANTS[(i // 15) % 3]
        failed = i % 10 == 9
        success = not failed and bool(rng.random() < 0.6)
        robots = 7 if scen == "sec3" else (10 if scen == "sim2" else 1)
        reached = {r: int(rng.integers(5, 300)) for r in range(robots) if success or rng.random() < 0.3}
        rows.append(
            RunRow(
                run=i,
                run_id=f"{scen}-{policy}-s{i + 1}-bench",
                path=f"/data/sweep/logs/{scen}-{policy}-s{i + 1}.mcap",
                scenario=scen,
                policy=policy,
                variant=",".join(overrides),
                overrides=overrides,
                seed=i // 45 + 1,
                robots=robots,
                max_steps=300,
                measure="coverage" if scen == "sim2" else "goal",
                target_ratio=0.8,
                transport="inproc",
                success=success,
                steps=int(rng.integers(10, 300)) if success else None,
                robot_steps=reached,
                final_coverage=float(rng.random()),
                steps_run=300,
                robots_lost=int(rng.integers(0, 2)),
                failure="world killed at step 120 (--kill at step 120)" if failed else None,
                result_source=SOURCE_RECOMPUTED if failed else SOURCE_METADATA,
                truncated=False,
                bad_payloads=0,
            )
        )
    return rows


def synthetic_steps(runs: int, steps: int, rng: np.random.Generator) -> LongTable:
    """A one-robot long table of `steps` + 1 rows per run."""
    n = runs * (steps + 1)
    run = np.repeat(np.arange(runs, dtype=np.int64), steps + 1)
    step = np.tile(np.arange(steps + 1, dtype=np.int64), runs)
    contact = rng.random(n) < 0.1
    hit = np.where(contact, rng.random(n) * 20.0, np.nan)
    return LongTable(
        run=run,
        step=step,
        robot=np.zeros(n, dtype=np.int64),
        x_m=rng.random(n) * 20.0,
        y_m=rng.random(n) * 20.0,
        heading_rad=rng.random(n) * 6.28,
        executed=np.ones(n, dtype=np.bool_),
        contact=contact,
        contact_x_m=hit,
        contact_y_m=hit,
        d_star_m=np.where(contact, rng.random(n), np.nan),
        coverage=np.minimum(step / steps, 1.0),
    )


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of `repeats` calls of `fn`."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def measure(runs: int, steps: int, repeats: int, folder: Path) -> dict[str, float]:
    """Write the synthetic tables into `folder` and time reading them back."""
    rng = np.random.default_rng(1)
    rows = synthetic_runs(runs, rng)
    table = synthetic_steps(runs, steps, rng)
    extra = {"spec": ["bench"] * runs, "obstacles.0.depth_m": [3.0 + (i % 3) for i in range(runs)]}
    t0 = time.perf_counter()
    runs_path, steps_path = write_parquet(rows, table, folder, extra)
    out = {"write_s": time.perf_counter() - t0}
    loaded = pl.read_parquet(runs_path)
    assert loaded.height == runs and loaded["failed"].sum() == runs // 10
    out["runs_load_polars_s"] = median_time(lambda: pl.read_parquet(runs_path), repeats)
    try:
        import pandas as pd
    except ImportError:
        pass
    else:
        out["runs_load_pandas_s"] = median_time(lambda: pd.read_parquet(runs_path), repeats)
    out["steps_load_polars_s"] = median_time(lambda: pl.read_parquet(steps_path), repeats)
    out["runs"] = float(runs)
    out["steps_rows"] = float(len(table))
    out["runs_mb"] = runs_path.stat().st_size / 1e6
    out["steps_mb"] = steps_path.stat().st_size / 1e6
    return out


def main() -> None:
    """Command line."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=10_000, help="run rows to write")
    parser.add_argument("--steps", type=int, default=100, help="long-table rows per run (one robot)")
    parser.add_argument("--repeats", type=int, default=5, help="loads per timing")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-parquet-") as tmp:
        figures = measure(args.runs, args.steps, args.repeats, Path(tmp))
    if args.json:
        print(json.dumps(figures))
        return
    for name, value in figures.items():
        if name.endswith("_s"):
            print(f"{name}: {value:.4f} s")
        elif name.endswith("_mb"):
            print(f"{name}: {value:.2f} MB")
        else:
            print(f"{name}: {value:.0f} rows")


if __name__ == "__main__":
    main()
