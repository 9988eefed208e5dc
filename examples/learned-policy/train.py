"""Train the `learned` policy on pvfh_swarm.env by random search (numpy only) and write its weights.

    python examples/learned-policy/train.py --iterations 20 --out weights.txt

Each candidate is scored by its episodes' return on the PettingZoo environment
(the shared coverage gain, summed over the steps). Every robot draws its noise
from its own random stream of the run seed, as it does on a robot, so the last
line printed (the weights' episode at --eval-seed) is what
`pvfh-orchestrate --policy learned --set "learned.weights=$(cat weights.txt)"`
with the same scenario, robots, steps and seed gives, over Zenoh.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from pvfh_learned import N_WEIGHTS, act, format_weights

from pvfh_swarm.env import parallel_env
from pvfh_swarm.policy import RandomStream


def episode(weights: list[float], seed: int, args: argparse.Namespace) -> tuple[float, dict[str, object]]:
    """One episode of `weights` at run seed `seed`: its return and the run's result (as a dict)."""
    env = parallel_env(args.scenario, robots=args.robots, max_steps=args.max_steps)
    step_max_m = env.scenario.walk.step_max_m
    streams = {agent: RandomStream.for_robot(seed, i) for i, agent in enumerate(env.possible_agents)}
    observations, _ = env.reset(seed=seed)
    ret = 0.0
    while env.agents:
        actions = {
            agent: np.array(act(weights, observations[agent].tolist(), streams[agent].uniform(), step_max_m))
            for agent in env.agents
        }
        observations, rewards, _, _, _ = env.step(actions)
        ret += sum(rewards.values()) / len(rewards)  # the shared coverage gain: the same for every robot
    result = env.result()
    return ret, {"seed": seed, "final_coverage": result.final_coverage, "steps_run": result.steps_run}


def score(weights: np.ndarray, args: argparse.Namespace) -> float:
    """The mean return over the training seeds."""
    return float(np.mean([episode(weights.tolist(), s, args)[0] for s in args.train_seeds]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="where to write the weights")
    parser.add_argument("--iterations", type=int, default=20, help="random-search iterations (default 20)")
    parser.add_argument("--sigma", type=float, default=0.5, help="perturbation scale (default 0.5)")
    parser.add_argument("--scenario", default="sim2")
    parser.add_argument("--robots", type=int, default=3)
    parser.add_argument("--max-steps", type=int, default=40)
    parser.add_argument("--train-seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--eval-seed", type=int, default=7)
    parser.add_argument("--search-seed", type=int, default=0, help="seeds the search's own perturbations")
    args = parser.parse_args()
    if args.iterations < 0 or not args.sigma > 0:
        parser.error("--iterations must be >= 0 and --sigma > 0")
    search = np.random.default_rng(args.search_seed)
    best = np.zeros(N_WEIGHTS)
    best_score = score(best, args)
    print(f"start: return {best_score:.4f}")
    for i in range(args.iterations):
        candidate = best + args.sigma * search.standard_normal(N_WEIGHTS)
        s = score(candidate, args)
        if s > best_score:
            best, best_score = candidate, s
        print(f"iteration {i + 1}: return {s:.4f} (best {best_score:.4f})")
    args.out.write_text(format_weights(best.tolist()) + "\n")
    _, evaluation = episode(best.tolist(), args.eval_seed, args)
    print(json.dumps(evaluation))


if __name__ == "__main__":
    main()
