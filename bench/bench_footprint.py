"""An agent step's memory footprint with the caches emptied, ours against the skeleton's agent, under callgrind.

    python bench/bench_footprint.py [--steps 300] [--json]

In a distributed run, 12 processes share 2 cores: by the time an agent gets
its next feedback the others have been through the caches, and its step runs
from memory ("Where the floor gap sits, thread by thread" in
docs/PERFORMANCE.md). This replays one robot's feedbacks of a real sim2 run
in one interpreter and, before each, empties the simulated caches (8 MiB
written, twice the last level, and a JSON round trip through the
interpreter, for the instruction side); then runs one agent step:

- `ours`: the typed decode of the Feedback, the pvfh brain's `on_feedback`,
  the encode of its Answer (what `AgentNode._on_feedback` does between the
  transport's hand-off and its `put`);
- `skeleton`: `bench/skeleton.py`'s agent body (a msgpack decode, two draws,
  two msgpack encodes) without its puts.

Each runs under `valgrind --tool=callgrind --cache-sim=yes` with fixed
simulated caches (I1 and D1 32 KiB, LL 4 MiB), which simulates the caches
all along but counts only inside the step (run through `operator.call`,
which nothing else calls, counted with `--toggle-collect`; the first
`WARM_STEPS` steps are run directly, not counted). Each figure is per agent step: instructions, first-level misses
and last-level misses (the ones that go to memory). A count, not a time: the
machine's load does not move it. Prints both and the ratios ours / skeleton.
Needs valgrind (exit 2 without); a minute or two a run, two runs.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent

CACHES = ("--I1=32768,8,64", "--D1=32768,8,64", "--LL=4194304,16,64")
"""The simulated caches: fixed, so the counts do not depend on the machine's."""
EVICT_BYTES = 8 << 20
"""What is written before each step: twice the simulated last level."""
COUNTED = "_operator_call"
"""The C function of `operator.call`, inside which alone callgrind counts (`--toggle-collect`)."""
WARM_STEPS = 20
"""Steps run before the counted ones (a first call's specialisation and lazy set-up)."""
FIGURES = {
    "instructions": ("Ir",),
    "l1_misses": ("I1mr", "D1mr", "D1mw"),
    "ll_misses": ("ILmr", "DLmr", "DLmw"),
}
"""Each figure printed, as the sum of these callgrind events."""


def child(what: str, steps: int) -> None:
    """The replayed workload (run under callgrind): `steps` agent steps of `what`, each after emptying the caches."""
    import gc
    import operator
    import random

    import msgpack

    from pvfh_swarm.agent.brain import RobotBrain
    from pvfh_swarm.agent.node import encode_answer
    from pvfh_swarm.config.record import RunConfig, scenario_of
    from pvfh_swarm.protocol import codec
    from pvfh_swarm.world.engine import WorldEngine

    overrides = ("coverage.target_ratio=1.0", "coverage.radius_m=0.001")  # no stop: `steps` feedbacks
    config = RunConfig.from_scenario("sim2", run_id="footprint", robots=10, policy="pvfh", seed=1,
                                     max_steps=steps, overrides=overrides)  # fmt: skip
    scenario = scenario_of(config)
    engine = WorldEngine(scenario, range(config.robots))
    brains = {r: RobotBrain(r, "pvfh", scenario, config.seed) for r in range(config.robots)}
    outcome, ours_in = engine.start(), []
    while not engine.done:  # robot 0's feedbacks, as the world sent them
        ours_in.append(codec.encode(next(fb for fb in outcome.feedbacks if fb.robot == 0)))
        outcome = engine.resolve({fb.robot: brains[fb.robot].on_feedback(fb).command for fb in outcome.feedbacks})
    brain = RobotBrain(0, "pvfh", scenario, config.seed)
    rng = random.Random(0)
    skeleton_in = [
        msgpack.packb({"v": 1, "k": "feedback", "robot": 0, "step": k, "x": 1.5, "y": 2.5, "heading": 0.5,
                       "centre_x": 10.0, "centre_y": 10.0, "executed": True, "contact": None})
        for k in range(len(ours_in))
    ]  # fmt: skip

    def ours(payload: bytes) -> None:
        encode_answer(brain.on_feedback(codec.FEEDBACK.decode(payload)).answer)  # as the node sends it

    def skeleton(payload: bytes) -> None:  # skeleton.py's on_fb, its puts left out
        d = msgpack.unpackb(payload)
        msgpack.packb({"v": 1, "k": "pose", "robot": 0, "step": d["step"], "x": d["x"], "y": d["y"],
                       "heading": d["heading"]})  # fmt: skip
        msgpack.packb({"v": 1, "k": "command", "robot": 0, "step": d["step"] + 1, "heading": rng.uniform(0, 6.283),
                       "distance": rng.uniform(0, 3), "avoid": False})  # fmt: skip

    step, payloads = (ours, ours_in) if what == "ours" else (skeleton, skeleton_in)
    buffer, other = bytearray(EVICT_BYTES), [{"a": i, "b": str(i)} for i in range(2000)]
    zeros = bytes(len(buffer) // 64)
    gc.collect()
    gc.disable()  # a collection's walk of every object would land in some runs' steps and not others'
    for k, payload in enumerate(payloads):
        buffer[::64] = zeros  # a byte of every line
        json.loads(json.dumps(other))
        if k < WARM_STEPS:
            step(payload)  # first calls: specialisation, lazy set-up (not counted)
        else:
            operator.call(step, payload)  # callgrind counts inside operator.call only: nothing else calls it


def counts(what: str, steps: int, env: dict[str, str], tmp: Path) -> dict[str, int]:
    """Callgrind's totals, inside the counted steps, of one child run."""
    out = tmp / f"cg.{what}"
    argv = [
        "valgrind",
        "--tool=callgrind",
        "--cache-sim=yes",
        *CACHES,
        "--collect-atstart=no",
        f"--toggle-collect={COUNTED}",
    ]
    argv += [f"--callgrind-out-file={out}", sys.executable, str(Path(__file__).resolve()), "--child", what, str(steps)]
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=1800)
    if done.returncode != 0:
        raise RuntimeError(f"callgrind run failed:\n{done.stderr[-2000:]}")
    events: list[str] = []
    for line in out.read_text().splitlines():
        if line.startswith("events:"):
            events = line.split()[1:]
        elif line.startswith(("summary:", "totals:")):
            return dict(zip(events, map(int, line.split()[1:]), strict=True))
    raise RuntimeError(f"no totals in {out}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=300, help=f"steps replayed (the first {WARM_STEPS} not counted)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--child", nargs=2, metavar=("WHAT", "STEPS"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(args.child[0], int(args.child[1]))
        return 0
    if shutil.which("valgrind") is None:
        print("error: valgrind is not installed: bench_footprint.py counts under callgrind", file=sys.stderr)
        return 2
    if args.steps <= WARM_STEPS:
        print(f"error: --steps {args.steps} must be more than the {WARM_STEPS} warm-up steps", file=sys.stderr)
        return 2
    sys.path.insert(0, str(HERE))
    from bench_floor import bytecode_env  # the parent's only: a child imports nothing it would compile

    # no run compiles what another reads compiled; no BLAS thread spinning a count of its own
    env = bytecode_env() | {"PYTHONHASHSEED": "0", "OPENBLAS_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory(prefix="bench-footprint-") as tmp:
        runs = {what: counts(what, args.steps, env, Path(tmp)) for what in ("ours", "skeleton")}
    counted = args.steps - WARM_STEPS
    out: dict[str, float] = {}
    for name, events in FIGURES.items():
        for what, got in runs.items():
            out[f"footprint_{what}_{name}_per_step"] = sum(got[e] for e in events) / counted
        out[f"footprint_{name}_ratio"] = (
            out[f"footprint_ours_{name}_per_step"] / out[f"footprint_skeleton_{name}_per_step"]
        )
    if args.json:
        print(json.dumps(out))
    else:
        print(f"# an agent step, the caches emptied before it; per step, {counted} steps counted")
        for key, value in out.items():
            print(f"{key}: {value:.2f}" if key.endswith("ratio") else f"{key}: {value:,.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
