"""Fingerprints of in-process runs: a sha256 of every (key, payload) a run's bus carried, and of its result.

    python bench/hash_inproc.py [--save FILE | --check FILE] [--seeds 2] [--results | --physics]

Runs sim1, sim2 and sec3 under every built-in policy, seeds 1..`--seeds`
(30 runs by default), plus a few bigger swarms (sim2 with 100 and 400 robots)
and two runs that lose robots on purpose (a kill with respawn, chaos), each in process on the virtual-time
in-memory bus. For every run it hashes the sequence of (key, payload) the
observer records, in bus order, and the result (its timings left out: they are
wall time). `--save` writes the fingerprints as JSON; `--check` compares them
with a saved file and exits 1 naming every run that differs. Used to show that
a change to the bus, the scheduler or the engine leaves the physics and the
messages byte for byte as they were.

Across a protocol version the payloads differ byte for byte (each carries `v`).
`--results` compares the results' measures only; `--physics` every message's
content: the world's payloads (feedback, ticks, world events, the result) in bus
order and each robot's poses, commands and events in its own order, all read as
plain msgpack maps without `v`, a version-4 `answer` split into the pose and the
command that versions 2-3 sent apart. It imports nothing of the protocol's
messages, so the same script fingerprints an older tree's runs (run it with that
tree's venv).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import msgpack
import msgspec

from pvfh_swarm.config.faults import FaultPlan, KillPlan
from pvfh_swarm.config.policies import BUILTIN_POLICIES
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.inproc import run_inproc

_SCENARIOS = ("sim1", "sim2", "sec3")
_MAX_STEPS = 200
"""A cap that keeps the 30 runs to well under a minute while every policy meets walls and obstacles."""


RESULT_FIELDS = ("success", "steps", "robot_steps", "final_coverage", "steps_run", "robots_lost")
"""What `--results` keeps of a result: the measures, which a change to the wire format leaves alone."""


_POSE_FIELDS = ("robot", "step", "x", "y", "heading")
_ANSWER_MOVE = {"move_heading": "heading", "distance": "distance", "avoid": "avoid", "broadcast": "broadcast"}


def _contents(payload: bytes) -> list[dict[str, Any]]:
    """A payload as wire-version-free maps (no `v`, no wall-time `timings`); an answer as its pose and command."""
    try:
        raw = msgpack.unpackb(payload, strict_map_key=False)
    except Exception:
        return [{"undecodable": payload}]
    if not isinstance(raw, dict):
        return [{"not_a_map": raw}]
    raw = {k: v for k, v in raw.items() if k not in ("v", "timings")}
    if raw.get("k") != "answer":
        return [raw]
    pose = {"k": "pose", **{f: raw[f] for f in _POSE_FIELDS}}
    command = {"k": "command", "robot": raw["robot"], "step": raw["step"] + 1}
    command.update({new: raw[old] for old, new in _ANSWER_MOVE.items() if old in raw})
    return [pose, command]


def physics(config: RunConfig) -> str:
    """sha256 (hex) of what a run's messages say, whatever the wire version (see the module's doc)."""
    world: list[Any] = []
    robots: dict[str, list[Any]] = defaultdict(list)

    def write(key: str, payload: bytes, _log_ns: int) -> None:
        where = key.split("/", 2)[2]  # the key without its run id
        if not where.startswith("robot/") or where.endswith("/contact"):
            world.append((where, _contents(payload)))
            return
        for msg in _contents(payload):
            robots[f"{where.split('/')[1]}/{msg.get('k')}"].append(msg)

    result = run_inproc(config, write)
    said = {f: getattr(result, f) for f in result.__struct_fields__ if f not in ("v", "timings")}
    text = repr((world, sorted(robots.items()), said))
    return hashlib.sha256(text.encode()).hexdigest()


def fingerprint(config: RunConfig, results_only: bool = False) -> str:
    """sha256 (hex) of a run's (key, payload) sequence, then its result without timings.

    With `results_only`, of the result's measures alone (RESULT_FIELDS, as canonical JSON): comparable
    across a protocol version, whose payloads differ byte for byte while the physics does not.
    """
    digest = hashlib.sha256()

    def write(key: str, payload: bytes, _log_ns: int) -> None:
        digest.update(len(key).to_bytes(4, "little") + key.encode())
        digest.update(len(payload).to_bytes(4, "little") + payload)

    result = run_inproc(config, None if results_only else write)
    if results_only:
        measures = {f: getattr(result, f) for f in RESULT_FIELDS}
        measures["robot_steps"] = {str(k): v for k, v in sorted(dict(measures["robot_steps"]).items())}
        measures["robots_lost"] = sorted(set(measures["robots_lost"]))
        return hashlib.sha256(json.dumps(measures, sort_keys=True).encode()).hexdigest()
    digest.update(repr(msgspec.structs.replace(result, timings={})).encode())
    return digest.hexdigest()


def configs(seeds: int) -> list[RunConfig]:
    """Every run fingerprinted, in a fixed order with fixed run ids."""
    out = []
    for name in _SCENARIOS:
        for policy in BUILTIN_POLICIES:
            for seed in range(1, seeds + 1):
                run_id = f"h-{name}-{policy}-{seed}"
                out.append(RunConfig.from_scenario(name, run_id=run_id, policy=policy, seed=seed, max_steps=_MAX_STEPS))
    for robots, steps in ((100, 40), (400, 12)):
        out.append(RunConfig.from_scenario("sim2", run_id=f"h-sim2-{robots}", robots=robots, seed=3, max_steps=steps))
    kills = FaultPlan(kills=(KillPlan.parse("3@20"),), respawn=True)
    out.append(RunConfig.from_scenario("sim2", run_id="h-sim2-respawn", seed=1, max_steps=60, faults=kills))
    chaos = FaultPlan(chaos_rate=0.02)
    out.append(
        RunConfig.from_scenario("sim2", run_id="h-sim2-chaos", policy="wallfollow", seed=2, max_steps=60, faults=chaos)
    )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    group = ap.add_mutually_exclusive_group()
    group.add_argument("--save", type=Path, help="write the fingerprints to this JSON file")
    group.add_argument("--check", type=Path, help="compare the fingerprints with this JSON file")
    ap.add_argument("--seeds", type=int, default=2, help="seeds per scenario and policy (default 2)")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--results", action="store_true", help="hash the results' measures only (across wire versions)")
    mode.add_argument("--physics", action="store_true", help="hash what the messages say (across wire versions)")
    args = ap.parse_args(argv)
    runs = configs(args.seeds)
    if args.physics:
        got = {config.run_id: physics(config) for config in runs}
    else:
        got = {config.run_id: fingerprint(config, args.results) for config in runs}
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
