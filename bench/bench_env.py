"""The PettingZoo environment's step throughput against the bare in-process loop (issue 21's target: >= 0.8x).

    python bench/bench_env.py [--repeats 5] [--steps 400] [--robots 10] [--policies pvfh,...] [--json]

sim2 with its 80% stop disabled (target coverage 1.0), so every run is the full
step count. Measured side by side in one process, alternating, medians of
`--repeats` runs each, per policy:

- the bare loop: `WorldEngine` and one `RobotBrain` per robot, each step's
  feedback straight into the brains and their commands straight into the engine
  (what every in-process run computes, without a bus);
- the environment: `pvfh_swarm.env.SwarmEnv` stepped with the same brains'
  moves as its actions (the observations, rewards, terminations and infos built
  every step), the same run step for step (tests/test_env.py);
- the in-process runner (`run_inproc`, no log): the real world and agent nodes
  on the in-memory bus, for reference.

Keys: `env_robot_steps_per_s`, `bare_loop_robot_steps_per_s`,
`inproc_robot_steps_per_s` (medians over policies) and `env_bare_ratio` (the
environment's throughput over the bare loop's; per policy with a suffix).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from pvfh_swarm.agent.brain import RobotBrain
from pvfh_swarm.config.policies import BUILTIN_POLICIES
from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.env import SwarmEnv
from pvfh_swarm.orchestrator.inproc import run_inproc
from pvfh_swarm.world.engine import WorldEngine, command_limit_m


def bare_loop_s(config: RunConfig) -> float:
    """Seconds of the engine-and-brains loop of `config`."""
    scenario = scenario_of(config)
    t = time.perf_counter()
    engine = WorldEngine(scenario, range(config.robots))
    brains = {r: RobotBrain(r, config.policy, scenario, config.seed) for r in range(config.robots)}
    outcome = engine.start()
    while not engine.done:
        outcome = engine.resolve({fb.robot: brains[fb.robot].on_feedback(fb).command for fb in outcome.feedbacks})
    return time.perf_counter() - t


def env_s(config: RunConfig) -> float:
    """Seconds of the environment's run of `config`, the brains' moves its actions."""
    t = time.perf_counter()
    env = SwarmEnv(config, step_limit_m=command_limit_m(scenario_of(config)))
    brains = {r: RobotBrain(r, config.policy, env.scenario, config.seed) for r in range(config.robots)}
    _, infos = env.reset(seed=config.seed)
    while env.agents:
        actions = {}
        for agent, info in infos.items():
            fb = info["feedback"]
            cmd = brains[fb.robot].on_feedback(fb).command
            actions[agent] = np.array((cmd.heading, cmd.distance))
        _, _, _, _, infos = env.step(actions)
    return time.perf_counter() - t


def inproc_s(config: RunConfig) -> float:
    t = time.perf_counter()
    run_inproc(config)
    return time.perf_counter() - t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--policies", default=",".join(BUILTIN_POLICIES))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    robot_steps = args.robots * args.steps
    out: dict[str, float] = {}
    rates: dict[str, list[float]] = {"env": [], "bare_loop": [], "inproc": []}
    for policy in args.policies.split(","):
        times: dict[str, list[float]] = {k: [] for k in rates}
        for k in range(args.repeats):
            config = RunConfig.from_scenario(
                "sim2", run_id=f"bench-env-{k}", robots=args.robots, policy=policy, seed=k + 1,
                max_steps=args.steps, overrides=("coverage.target_ratio=1.0",),
            )  # fmt: skip
            times["bare_loop"].append(bare_loop_s(config))
            times["env"].append(env_s(config))
            times["inproc"].append(inproc_s(config))
        for kind, ts in times.items():
            rate = robot_steps / statistics.median(ts)
            rates[kind].append(rate)
            out[f"{kind}_robot_steps_per_s_{policy}"] = round(rate)
        out[f"env_bare_ratio_{policy}"] = round(
            out[f"env_robot_steps_per_s_{policy}"] / out[f"bare_loop_robot_steps_per_s_{policy}"], 3
        )
    for kind, rs in rates.items():
        out[f"{kind}_robot_steps_per_s"] = round(statistics.median(rs))
    out["env_bare_ratio"] = round(statistics.median(r for k, r in out.items() if k.startswith("env_bare_ratio_")), 3)
    if args.json:
        print(json.dumps(out))
    else:
        for key, value in out.items():
            print(f"{key}: {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
