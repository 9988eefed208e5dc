"""In-process speed on sim2: the bare loop, and the logged loop against the bare MCAP writer.

    python bench/bench_inproc.py [--repeats 5] [--steps 400] [--robots 10] [--policies ...] [--json]

sim2 with its 80% stop disabled (target coverage 1.0), so every run is the
full step count (a run that ends short of it stops the script). Three
figures, measured side by side in one process, medians of `--repeats` runs
each, alternating (bare, logged, the Writer), a round of every policy at a
time, so that each policy's runs share the machine's minutes:

- `robot_steps_per_s_inproc`: the in-process runner (the real world and agent
  nodes on the in-memory bus in virtual time) without a log, per policy and
  the median over policies (target: >= 50,000);
- `robot_steps_per_s_inproc_logged`: the same run logged to MCAP as
  `pvfh-orchestrate --inproc` does it (every bus payload and the Foxglove
  channels);
- `inproc_log_ratio`: the logged run's time over the time the bare
  `mcap.writer.Writer` (same chunk size, no compression) takes to write the very
  messages that run's log holds (target: <= 3).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from pvfh_swarm.config.policies import BUILTIN_POLICIES as POLICY_NAMES
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.inproc import run_inproc, run_logged
from pvfh_swarm.orchestrator.log.recorder import DEFAULT_CHUNK_SIZE


def messages_of(path: Path) -> list[tuple[str, str, bytes]]:
    """(topic, encoding, payload) of every message of a log, in order."""
    with path.open("rb") as f:
        reader = make_reader(f)
        return [(ch.topic, ch.message_encoding, m.data) for _, ch, m in reader.iter_messages(log_time_order=False)]


def bare_writer_s(messages: list[tuple[str, str, bytes]], path: Path) -> float:
    """Seconds the bare mcap Writer takes to write `messages` (one channel per topic) to `path`."""
    t = time.perf_counter()
    with path.open("wb") as f:
        w = Writer(f, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.NONE)
        w.start(profile="bench")
        channels: dict[str, int] = {}
        for i, (topic, encoding, data) in enumerate(messages):
            cid = channels.get(topic)
            if cid is None:
                cid = channels[topic] = w.register_channel(topic=topic, message_encoding=encoding, schema_id=0)
            w.add_message(cid, log_time=i, data=data, publish_time=i)
        w.finish()  # type: ignore[no-untyped-call]
    return time.perf_counter() - t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--policies", default=",".join(POLICY_NAMES))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    never = ("coverage.target_ratio=1.0",)
    base = RunConfig.from_scenario("sim2", robots=args.robots, max_steps=args.steps, overrides=never)
    robot_steps = args.robots * args.steps
    policies = args.policies.split(",")
    bare: dict[str, list[float]] = {p: [] for p in policies}
    logged: dict[str, list[float]] = {p: [] for p in policies}
    ratio: dict[str, list[float]] = {p: [] for p in policies}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):  # a round of every policy at a time: each sees the same minutes
            for policy in policies:
                spec = base.replace(run_id=f"bench-{policy}-{k}", policy=policy, seed=k + 1)
                t = time.perf_counter()
                ran = run_inproc(spec)
                bare[policy].append(time.perf_counter() - t)
                log = Path(tmp) / f"{spec.run_id}.mcap"
                t = time.perf_counter()
                ran_logged = run_logged(spec, log)
                logged[policy].append(time.perf_counter() - t)
                for result in (ran, ran_logged):  # a rate is of robots x steps: a run cut short would inflate it
                    if result.failed is not None or result.steps_run != args.steps:
                        raise SystemExit(
                            f"{spec.run_id}: ran {result.steps_run} of {args.steps} steps ({result.failed})"
                        )
                ratio[policy].append(logged[policy][-1] / bare_writer_s(messages_of(log), Path(tmp) / "bare.mcap"))
    out: dict[str, float] = {}
    for policy in policies:
        out[f"robot_steps_per_s_inproc_{policy}"] = robot_steps / statistics.median(bare[policy])
        out[f"robot_steps_per_s_inproc_logged_{policy}"] = robot_steps / statistics.median(logged[policy])
        out[f"inproc_log_ratio_{policy}"] = statistics.median(ratio[policy])
    bare_rates = [out[f"robot_steps_per_s_inproc_{p}"] for p in policies]
    logged_rates = [out[f"robot_steps_per_s_inproc_logged_{p}"] for p in policies]
    ratios = [out[f"inproc_log_ratio_{p}"] for p in policies]
    out["robot_steps_per_s_inproc"] = statistics.median(bare_rates)
    out["robot_steps_per_s_inproc_logged"] = statistics.median(logged_rates)
    out["inproc_log_ratio"] = statistics.median(ratios)
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v:.2f}" + ("" if "ratio" in k else " robot-steps/s"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
