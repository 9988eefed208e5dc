"""The swarm as a PettingZoo environment for reinforcement learning (the `rl` extra; docs/RL.md).

    from pvfh_swarm.env import parallel_env

    env = parallel_env(scenario="sim2", robots=10, max_steps=500)
    observations, infos = env.reset(seed=1)
    while env.agents:
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)

`parallel_env` builds a `SwarmEnv` (`pvfh_swarm.env.parallel`) on the same
world engine and run record as ``pvfh-orchestrate --inproc``. The
observation vector is `pvfh_swarm.env.observation` (numpy only: a robot's
plugin policy imports it without PettingZoo); the action kinds are in
`pvfh_swarm.env.actions`, the rewards in `pvfh_swarm.env.rewards`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pvfh_swarm.config.faults import NO_FAULTS, FaultPlan

if TYPE_CHECKING:
    from pvfh_swarm.env.parallel import SwarmEnv
    from pvfh_swarm.env.rewards import Reward

__all__ = ["SwarmEnv", "parallel_env"]


def parallel_env(
    scenario: str | Path = "sim2",
    *,
    robots: int | None = None,
    max_steps: int | None = None,
    reward: str | Reward | None = None,
    render_mode: str | None = None,
    action: str = "move",
    policy: str = "pvfh",
    seed: int = 1,
    overrides: Mapping[str, Any] | Iterable[str] = (),
    faults: FaultPlan = NO_FAULTS,
    step_limit_m: float | None = None,
) -> SwarmEnv:
    """A `SwarmEnv` of the run `RunConfig.from_scenario(scenario, ...)` would make.

    Args:
        scenario: A shipped scenario's name or a TOML path.
        robots: Number of robots (None: the scenario's).
        max_steps: Step cap (None: the scenario's); reaching it truncates the run.
        reward: ``"coverage"``, ``"goal"``, a `Reward` function or None (the scenario measure's).
        render_mode: None or ``"rgb_array"`` (the trajectory figure; needs the analysis extra).
        action: ``"move"`` (heading, step length) or ``"policy_params"`` (`policy`'s knobs).
        policy: The policy of the run record; with ``"policy_params"``, the brain the knobs tune.
        seed: The run seed (``reset(seed=...)`` replaces it).
        overrides: Scenario overrides, as ``--set`` takes them.
        faults: Robots lost on purpose (`--kill ROBOT@STEP`, `--chaos`).
        step_limit_m: The longest move of a ``"move"`` action (default: the walk's step_max_m).

    Raises:
        ConfigError: a bad scenario, override or count (named); ValueError: a bad env option.
    """
    from pvfh_swarm.config.record import RunConfig
    from pvfh_swarm.env.parallel import SwarmEnv

    config = RunConfig.from_scenario(
        scenario, run_id="env", robots=robots, policy=policy, seed=seed, max_steps=max_steps,
        overrides=overrides, faults=faults,
    )  # fmt: skip
    return SwarmEnv(config, reward=reward, render_mode=render_mode, action=action, step_limit_m=step_limit_m)


def __getattr__(name: str) -> Any:
    if name == "SwarmEnv":
        from pvfh_swarm.env.parallel import SwarmEnv

        return SwarmEnv
    raise AttributeError(f"module 'pvfh_swarm.env' has no attribute {name!r}")
