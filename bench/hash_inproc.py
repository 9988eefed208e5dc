"""Fingerprints of in-process runs: a sha256 of every (key, payload) a run's bus carried, and of its result.

    python bench/hash_inproc.py [--save FILE | --check FILE] [--seeds 2]

Runs sim1, sim2 and sec3 under every built-in policy, seeds 1..`--seeds`
(30 runs by default), plus a few bigger swarms (sim2 with 100 and 400 robots)
and two runs that lose robots on purpose (a kill with respawn, chaos), each in process on the virtual-time
in-memory bus. For every run it hashes the sequence of (key, payload) the
observer records, in bus order, and the result (its timings left out: they are
wall time). `--save` writes the fingerprints as JSON; `--check` compares them
with a saved file and exits 1 naming every run that differs. Used to show that
a change to the bus, the scheduler or the engine leaves the physics and the
messages byte for byte as they were.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
from pathlib import Path

from pvfh_swarm.config.faults import FaultPlan, KillPlan
from pvfh_swarm.config.policies import BUILTIN_POLICIES
from pvfh_swarm.config.run import load_run_scenario
from pvfh_swarm.orchestrator.inproc import run_inproc
from pvfh_swarm.orchestrator.runspec import RunSpec

_SCENARIOS = ("sim1", "sim2", "sec3")
_MAX_STEPS = 200
"""A cap that keeps the 30 runs to well under a minute while every policy meets walls and obstacles."""


def fingerprint(spec: RunSpec) -> str:
    """sha256 (hex) of a run's (key, payload) sequence, then its result without timings."""
    digest = hashlib.sha256()

    def write(key: str, payload: bytes, _log_ns: int) -> None:
        digest.update(len(key).to_bytes(4, "little") + key.encode())
        digest.update(len(payload).to_bytes(4, "little") + payload)

    result = run_inproc(spec, write)
    digest.update(repr(dataclasses.replace(result, timings={})).encode())
    return digest.hexdigest()


def specs(seeds: int) -> list[RunSpec]:
    """Every run fingerprinted, in a fixed order with fixed run ids."""
    out = []
    for name in _SCENARIOS:
        for policy in BUILTIN_POLICIES:
            for seed in range(1, seeds + 1):
                scenario = load_run_scenario(name, (), None, _MAX_STEPS)
                out.append(RunSpec(f"h-{name}-{policy}-{seed}", scenario, policy, seed, _MAX_STEPS, "inproc"))
    for robots, steps in ((100, 40), (400, 12)):
        scenario = load_run_scenario("sim2", (), robots, steps)
        out.append(RunSpec(f"h-sim2-{robots}", scenario, "pvfh", 3, steps, "inproc"))
    scenario = load_run_scenario("sim2", (), None, 60)
    kills = FaultPlan(kills=(KillPlan.parse("3@20"),), respawn=True)
    out.append(RunSpec("h-sim2-respawn", scenario, "pvfh", 1, 60, "inproc", faults=kills))
    chaos = FaultPlan(chaos_rate=0.02)
    out.append(RunSpec("h-sim2-chaos", scenario, "bug", 2, 60, "inproc", faults=chaos))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    group = ap.add_mutually_exclusive_group()
    group.add_argument("--save", type=Path, help="write the fingerprints to this JSON file")
    group.add_argument("--check", type=Path, help="compare the fingerprints with this JSON file")
    ap.add_argument("--seeds", type=int, default=2, help="seeds per scenario and policy (default 2)")
    args = ap.parse_args(argv)
    got = {spec.run_id: fingerprint(spec) for spec in specs(args.seeds)}
    if args.save is not None:
        args.save.write_text(json.dumps(got, indent=1) + "\n")
    if args.check is None:
        print(json.dumps(got, indent=1))
        return 0
    want = json.loads(args.check.read_text())
    differ = sorted(k for k in want.keys() | got.keys() if want.get(k) != got.get(k))
    for run_id in differ:
        print(f"differs: {run_id}")
    print(f"{len(got) - len(differ)} of {len(want)} runs hash as saved")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
