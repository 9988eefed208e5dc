"""Where a logged in-process run's time goes: the same run with one more part of the log at a time.

    python bench/bench_log_split.py [--repeats 15] [--steps 400] [--robots 10] [--policy none] [--json]

One sim2 run (coverage stop off), timed whole, in turn:

- `bare`: `run_inproc` without a log;
- `record`: the world hands its step records to an observer that writes nowhere
  (the records kept, encoded, published, decoded, each entry followed);
- `writes`: and every bus payload written to an MCAP file (`McapRecorder`);
- `mirror`: and every tick, feedback and event handed to a mirror that does nothing;
- `scene`: and the Foxglove scene built (`SceneBuilder`), its frames not written;
- `logged`: `run_logged` as `pvfh-orchestrate --inproc` runs it (the frames as JSON
  in the file, the run's metadata and result);
- `writer`: the bare `mcap` Writer writing that log's messages (`bench_inproc.py`'s
  baseline of `inproc_log_ratio`).

The variants alternate, `--repeats` rounds; it prints each one's median
(`log_split_<variant>_ms`) and each part's cost, a variant's median minus the one
before it (`log_split_<variant>_part_ms`).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from bench_inproc import bare_writer_s, messages_of

from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.orchestrator.inproc import run_inproc, run_logged
from pvfh_swarm.orchestrator.log.recorder import McapRecorder
from pvfh_swarm.orchestrator.view.scene import SceneBuilder
from pvfh_swarm.world.result import RunResult

LAYERS = ("bare", "record", "writes", "mirror", "scene", "logged")
"""The variants, each the one before it with one more part of the log."""


def variants(spec: RunConfig, tmp: Path) -> dict[str, Callable[[], RunResult]]:
    """Each variant of the run, a callable that runs it once."""
    scenario = scenario_of(spec)

    def recorded(mirror: Callable[[], Callable[..., object] | None]) -> Callable[[], RunResult]:
        def run() -> RunResult:
            with McapRecorder(tmp / "split.mcap", {}) as rec:
                return run_inproc(spec, rec, None, mirror(), scenario)  # type: ignore[arg-type]

        return run

    return {
        "bare": lambda: run_inproc(spec, scenario=scenario),
        "record": lambda: run_inproc(spec, lambda _k, _p, _t: None, scenario=scenario),
        "writes": recorded(lambda: None),
        "mirror": recorded(lambda: lambda _m, _t: None),
        "scene": recorded(lambda: SceneBuilder(scenario, coverage_every=10).on_message),
        "logged": lambda: run_logged(spec, tmp / "logged.mcap"),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--policy", default="none")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        print("error: --repeats must be >= 1", file=sys.stderr)
        return 2
    never = ("coverage.target_ratio=1.0",)
    spec = RunConfig.from_scenario(
        "sim2", run_id="split", robots=args.robots, max_steps=args.steps, policy=args.policy, overrides=never
    )
    times: dict[str, list[float]] = {name: [] for name in (*LAYERS, "writer")}
    with tempfile.TemporaryDirectory() as tmp:
        runs = variants(spec, Path(tmp))
        for name in LAYERS:  # once each first: imports, caches
            runs[name]()
        messages = messages_of(Path(tmp) / "logged.mcap")
        for _ in range(args.repeats):
            for name in LAYERS:
                t = time.perf_counter()
                result = runs[name]()
                times[name].append(time.perf_counter() - t)
                if result.failed is not None or result.steps_run != args.steps:
                    raise SystemExit(f"{name}: ran {result.steps_run} of {args.steps} steps ({result.failed})")
            times["writer"].append(bare_writer_s(messages, Path(tmp) / "bare.mcap"))
    out: dict[str, float] = {}
    before = 0.0
    for name, values in times.items():
        median_ms = 1e3 * statistics.median(values)
        out[f"log_split_{name}_ms"] = median_ms
        if name in LAYERS[1:]:
            out[f"log_split_{name}_part_ms"] = median_ms - before
        before = median_ms
    out["log_split_messages"] = float(len(messages))
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
