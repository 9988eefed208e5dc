"""The analyser's time on a folder of logs against the bare mcap reader on the same files.

Times, as medians over `--repeats` alternating repetitions in the same process:

- `mcap_iter_s`: `mcap.reader.make_reader(f).iter_messages()` over every file, touching
  each message and doing nothing else (the floor a reader of these files pays);
- `analyze_s`: `analysis.reading.load_dataset` (read, decode and validate every feedback,
  tick and event, build the long table) plus `summarize` and `pairwise`: everything
  `pvfh-analyze` computes except writing files and drawing figures;
- `ratio`: analyze_s / mcap_iter_s (target <= 1.5);
- `messages`, `files`: the size of the folder.

Without a path it generates its own folder: `--runs` in-process runs of `sim2` with
policy pvfh (seeds 1..runs) into a temporary directory.

Usage:

    python bench/bench_analyze.py [LOG_DIR] [--runs 20] [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from mcap.reader import make_reader

from pvfh_swarm.analysis.reading import load_dataset
from pvfh_swarm.analysis.summary import pairwise, summarize
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.inproc import run_logged
from pvfh_swarm.orchestrator.log.reader import iter_logs


def generate(folder: Path, runs: int) -> None:
    """`runs` in-process sim2 pvfh runs (seeds 1..runs) logged into `folder`."""
    for seed in range(1, runs + 1):
        spec = RunConfig.from_scenario("sim2", run_id=f"bench-sim2-pvfh-s{seed}", policy="pvfh", seed=seed)
        run_logged(spec, folder / f"{spec.run_id}.mcap")


def mcap_iter(files: list[Path]) -> int:
    """Iterate every message of every file with the mcap reader; return the count."""
    n = 0
    for f in files:
        with f.open("rb") as fh:
            for _schema, _channel, _message in make_reader(fh).iter_messages():
                n += 1
    return n


def analyze(files: list[Path]) -> int:
    """What pvfh-analyze computes (without writing); return the long table's length."""
    ds = load_dataset(files)
    pairwise(summarize(ds.runs))
    return len(ds.steps)


def timed(fn: Callable[[], object]) -> float:
    """Wall time of one call of `fn`."""
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def measure(files: list[Path], repeats: int) -> dict[str, float]:
    """Medians over `repeats` alternating repetitions of both readers."""
    messages = mcap_iter(files)  # warm the page cache and imports
    analyze(files)
    base: list[float] = []
    ours: list[float] = []
    for _ in range(repeats):
        base.append(timed(lambda: mcap_iter(files)))
        ours.append(timed(lambda: analyze(files)))
    b, o = statistics.median(base), statistics.median(ours)
    return {"mcap_iter_s": b, "analyze_s": o, "ratio": o / b, "messages": float(messages), "files": float(len(files))}


def main() -> None:
    """Command line."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", nargs="?", type=Path, help="folder of logs (default: generate one)")
    parser.add_argument("--runs", type=int, default=20, help="runs to generate without a path")
    parser.add_argument("--repeats", type=int, default=5, help="repetitions per reader")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-analyze-") as tmp:
        folder = args.path
        if folder is None:
            folder = Path(tmp)
            generate(folder, args.runs)
        files = list(iter_logs([folder]))
        figures = measure(files, args.repeats)
    if args.json:
        print(json.dumps(figures))
        return
    units = {"mcap_iter_s": "s", "analyze_s": "s", "ratio": "x", "messages": "messages", "files": "files"}
    for name, value in figures.items():
        shown = f"{value:.0f}" if units[name] in ("messages", "files") else f"{value:.3f}"
        print(f"{name}: {shown} {units[name]}")


if __name__ == "__main__":
    main()
