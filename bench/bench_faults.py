"""Fault detection: time from SIGKILL of an agent process to the world's `robot_lost`.

    python bench/bench_faults.py [--robots 10] [--kills 8] [--json]

One real distributed run. This script SIGKILLs `--kills` agent processes from
outside, one every `GAP_S` seconds, noting the wall clock of each signal; the
world notices each loss by liveliness (an unplanned death, not a planned
`--kill`, which the world applies itself at its step) and logs `robot_lost`,
which the recorder stamps with the same host clock on arrival. Prints the
median and the maximum (target: median <= 50 ms on loopback).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

GAP_S = 0.3
"""Pause between kills."""
NEVER_COVERED_RADIUS_M = 0.001
"""The run's coverage radius: small enough that no run covers its field and ends before the kills."""


def _agent_pids(parent: int) -> dict[int, int]:
    """Robot id -> pid of the agent processes whose parent is `parent`."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if int(stat[1]) == parent and b"pvfh_swarm.agent.cli" in cmd:
            out[int(cmd[cmd.index(b"--id") + 1])] = int(entry.name)
    return out


def kill_detect_ms(robots: int, kills: int, out_dir: Path) -> list[float]:
    """SIGKILL-to-robot_lost gaps (ms) of one run."""
    from pvfh_swarm.config.record import RunConfig
    from pvfh_swarm.orchestrator.distributed import run_distributed
    from pvfh_swarm.orchestrator.log.reader import read_log
    from pvfh_swarm.protocol.codec import DecodeError, decode
    from pvfh_swarm.protocol.messages import Event

    if kills >= robots:
        raise SystemExit("--kills must be smaller than --robots (someone has to finish the run)")
    steps = 100_000  # the kills end it early: the script stops the run once they are done
    # Coverage must never end the run: with the target at 1.0 alone, a fast minute covered all of sim2
    # (1,938 steps) before the last kills, whose agents had then exited. A cell counts only if a path
    # passes within a millimetre of its centre, so the field is never covered; nothing else changes.
    never = ("coverage.target_ratio=1.0", f"coverage.radius_m={NEVER_COVERED_RADIUS_M}")
    spec = RunConfig.from_scenario(
        "sim2", run_id="bench-faults", robots=robots, seed=1, max_steps=steps, overrides=never
    )
    path = out_dir / "faults.mcap"
    box: list[object] = []
    runner = threading.Thread(target=lambda: box.append(run_distributed(spec, path)))
    runner.start()
    log = path.with_suffix(".log")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (log.exists() and "run started" in log.read_text()):
        time.sleep(0.05)  # polling the run's log for its start, bounded
    pids = _agent_pids(os.getpid())
    killed: dict[int, int] = {}
    for robot in range(kills):
        time.sleep(GAP_S)
        killed[robot] = time.time_ns()
        try:
            os.kill(pids[robot], signal.SIGKILL)
        except ProcessLookupError:  # it ended before its kill: no sample, and the run's log says why
            del killed[robot]
            print(
                f"robot {robot}'s agent had exited before its kill; its log:\n{log.read_text()[-3000:]}",
                file=sys.stderr,
            )
    time.sleep(GAP_S)
    for robot in range(kills, robots):  # the last agents go too: the world finds every robot lost
        with contextlib.suppress(ProcessLookupError):  # gone already once the run ended
            os.kill(pids[robot], signal.SIGKILL)
    runner.join(60)
    gaps = []
    for rec in read_log(path).messages:
        try:
            msg = decode(rec.payload)
        except DecodeError:
            continue
        if isinstance(msg, Event) and msg.name == "robot_lost" and msg.robot in killed:
            gaps.append((rec.log_time_ns - killed[msg.robot]) / 1e6)
    if len(gaps) != len(killed):
        raise SystemExit(f"{len(killed)} robots killed, {len(gaps)} robot_lost events for them in {path}")
    if len(killed) < kills:  # fewer samples than asked for is not a figure to print
        ended = box[0].steps_run if box else "?"  # type: ignore[attr-defined]
        raise SystemExit(
            f"{kills - len(killed)} of {kills} agents had exited before their kill (the run ran {ended} steps)"
        )
    return gaps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--kills", type=int, default=8)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        gaps = kill_detect_ms(args.robots, args.kills, Path(tmp))
    out = {
        "kill_detect_ms": statistics.median(gaps),
        "kill_detect_ms_max": max(gaps),
        "kill_detect_samples": float(len(gaps)),  # always --kills: fewer fails above
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v:.1f} ms" if "ms" in k else f"{k}: {v:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
