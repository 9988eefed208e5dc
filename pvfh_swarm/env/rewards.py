"""Rewards: what one step was worth to each robot, pluggable.

A reward is any callable taking a `StepView` (the engine after the step, the
step's outcome, the coverage before it) and returning a reward per robot id.
Two come built in:

* ``"coverage"``: the shared coverage gain, the same to every robot (the
  ratio of free cells newly covered in the step); the default on coverage scenarios.
* ``"goal"``: 1 to a robot in the step it first enters the goal area, else 0;
  the default on goal scenarios.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from pvfh_swarm.world.engine import StepOutcome, WorldEngine


@dataclass(frozen=True, slots=True)
class StepView:
    """What a reward function sees of one step.

    Attributes:
        engine: The world engine after the step (positions, coverage, goal steps).
        outcome: The step's feedback, tick and events.
        coverage_before: The coverage ratio before the step.
        robots: The robots that get a reward for this step (live before it).
    """

    engine: WorldEngine
    outcome: StepOutcome
    coverage_before: float
    robots: Sequence[int]


Reward = Callable[[StepView], Mapping[int, float]]
"""A reward function: robot id to its reward for the step (a robot left out gets 0)."""


def coverage_gain(view: StepView) -> dict[int, float]:
    """The step's coverage gain, shared: every robot gets the same."""
    gain = view.outcome.tick.coverage - view.coverage_before
    return dict.fromkeys(view.robots, gain)


def goal_reached(view: StepView) -> dict[int, float]:
    """1 to each robot that entered the goal area in this step."""
    out = dict.fromkeys(view.robots, 0.0)
    for ev in view.outcome.events:
        if ev.name == "goal_reached" and ev.robot in out:
            out[ev.robot] = 1.0
    return out


REWARDS: dict[str, Reward] = {"coverage": coverage_gain, "goal": goal_reached}
"""The built-in rewards by name."""


def reward_for(reward: str | Reward | None, measure: str) -> Reward:
    """The reward function `reward` names (None: the scenario measure's own).

    Raises:
        ValueError: an unknown name.
    """
    if reward is None:
        return REWARDS[measure]
    if callable(reward):
        return reward
    if reward not in REWARDS:
        raise ValueError(f"reward {reward!r}: expected one of {', '.join(REWARDS)} or a function")
    return REWARDS[reward]
