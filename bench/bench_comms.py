"""Cost of robot-to-robot messages and of robots with a body in the world's step.

    python bench/bench_comms.py [--robots 100] [--steps 200] [--seeds 2] [--payload 64] [--json]

Steps sim2 (its 80% stop disabled, the start ring of radius 5 m) with `--robots` robots driven by real `pvfh` brains,
as bench/bench_engine.py does, and feeds the same commands each step to one engine per
variant, in turn (the order rotating each step), timing only their `resolve`:

- `off`: no `[comms]`, radius 0 (what every run without the features does);
- `comms2`: `[comms]` range 2 m, every robot broadcasting `--payload` bytes each step;
- `comms_all`: range 40 m (every robot hears every other; the inbox capped at 16);
- `body`: `field.robot_radius_m = 0.1`, no comms.

Prints the median step time of each (`comms_step_us_<variant>`) and the extra cost
over `off` (`comms_extra_us_<variant>`), as `name: value unit` lines or one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import msgspec

from pvfh_swarm.agent.brain import RobotBrain
from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.protocol.messages import Command
from pvfh_swarm.world.engine import WorldEngine

VARIANTS = {
    "off": (),
    "comms2": ("comms.range_m=2.0",),
    "comms_all": ("comms.range_m=40.0", "comms.max_inbox=16"),
    "body": ("field.robot_radius_m=0.1",),
}


def step_times(robots: int, steps: int, seed: int, payload: int) -> dict[str, list[int]]:
    """Per variant, the time of every `resolve` of one run, in ns."""
    base = ["coverage.target_ratio=1.0", "start.radius_m=5.0"]  # 0.31 m apart: room for a body of 0.1 m
    configs = {
        name: RunConfig.from_scenario("sim2", robots=robots, max_steps=steps, overrides=[*base, *extra])
        for name, extra in VARIANTS.items()
    }
    engines = {name: WorldEngine(scenario_of(c)) for name, c in configs.items()}
    driver = scenario_of(configs["off"])
    brains = {r: RobotBrain(r, "pvfh", driver, seed) for r in engines["off"].live}
    outcomes = {name: e.start() for name, e in engines.items()}
    said = bytes(payload)
    times: dict[str, list[int]] = {name: [] for name in VARIANTS}
    names = list(VARIANTS)
    clock = time.perf_counter_ns
    for k in range(steps):
        commands = {fb.robot: brains[fb.robot].on_feedback(fb).command for fb in outcomes["off"].feedbacks}
        loud: dict[int, Command] = {r: msgspec.structs.replace(c, broadcast=said) for r, c in commands.items()}
        for name in names[k % len(names) :] + names[: k % len(names)]:
            cmds = loud if name.startswith("comms") else commands
            start = clock()
            outcomes[name] = engines[name].resolve(cmds)
            times[name].append(clock() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=100)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--payload", type=int, default=64)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    all_times: dict[str, list[int]] = {name: [] for name in VARIANTS}
    for seed in range(1, args.seeds + 1):
        for name, ts in step_times(args.robots, args.steps, seed, args.payload).items():
            all_times[name] += ts
    med = {name: statistics.median(ts) / 1000.0 for name, ts in all_times.items()}
    out = {f"comms_step_us_{n}": v for n, v in med.items()}
    out |= {f"comms_extra_us_{n}": v - med["off"] for n, v in med.items() if n != "off"}
    if args.json:
        print(json.dumps(out))
    else:
        for key, value in out.items():
            print(f"{key}: {value:.1f} us")


if __name__ == "__main__":
    main()
