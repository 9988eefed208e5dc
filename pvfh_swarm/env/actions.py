"""How an environment action becomes a robot's command for the next step.

Two action kinds:

* ``"move"``: a `Box` of (heading_rad in [0, 2pi], step_m in [0, step_limit_m]),
  the move itself; the step limit is the walk's `step_max_m` unless given.
  Values outside the box are clipped into it, and the heading is wrapped into [0, 2pi).
* ``"policy_params"``: a `Box` of a built-in policy's numeric knobs (`KNOBS`,
  bounded by the policy config's ranges); each robot's own brain (the same
  `RobotBrain` as on a robot) decides the move with those knobs for this step.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from gymnasium.spaces import Box
from numpy.typing import NDArray

from pvfh_swarm.agent.brain import RobotBrain
from pvfh_swarm.agent.walk import TWO_PI, wrap_angle
from pvfh_swarm.config.fields import Range, replace_config
from pvfh_swarm.config.policies import BUILTIN_CONFIGS
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.protocol.messages import Command, Feedback

ActionKind = Literal["move", "policy_params"]
ACTION_KINDS: tuple[str, ...] = typing.get_args(ActionKind)

KNOBS: dict[str, tuple[str, ...]] = {
    "stress": ("a", "a_max", "b", "p_min", "turn_deg"),
    "vfh": ("window_m",),
    "pvfh": ("spread_deg", "decay_lambda_m"),
}
"""The built-in policies' knobs an agent may set every step: the config fields a policy reads
when it decides (fields read once, when it is built, such as sector counts, are not knobs)."""


class MoveActions:
    """Actions that are the move: (heading_rad, step_m)."""

    def __init__(self, scenario: Scenario, step_limit_m: float | None = None) -> None:
        limit = scenario.walk.step_max_m if step_limit_m is None else float(step_limit_m)
        top = scenario.command_limit_m  # the world drops a longer command: an action the robot cannot take
        if not (math.isfinite(limit) and 0.0 < limit <= top):
            raise ValueError(f"step_limit_m {step_limit_m}: expected metres in (0, {top:g}] (the field's diagonal)")
        self.low = np.array([0.0, 0.0])
        self.high = np.array([TWO_PI, limit])

    def space(self) -> Box:
        """A new action space (one per agent: each is seeded on its own)."""
        return Box(self.low, self.high, dtype=np.float64)

    def reset(self, robots: Sequence[int], scenario: Scenario, seed: int) -> None:
        """A new run: nothing to remember."""

    def command(self, fb: Feedback, action: NDArray[Any]) -> Command:
        """Robot `fb.robot`'s command for the step after `fb`'s."""
        heading, step_m = np.clip(np.asarray(action, dtype=np.float64).reshape(2), self.low, self.high).tolist()
        if not math.isfinite(heading + step_m):
            raise ValueError(f"robot_{fb.robot}: action {action!r} is not finite")
        return Command(robot=fb.robot, step=fb.step + 1, heading=wrap_angle(heading), distance=step_m, avoid=True)


def _bounds(cls: type[Any], field: str) -> tuple[float, float]:
    """A config field's range as closed bounds (an open bound moves to the next float inside)."""
    hints = typing.get_type_hints(cls, include_extras=True)
    rng = next(m for m in getattr(hints[field], "__metadata__", ()) if isinstance(m, Range))
    low = rng.ge if rng.ge is not None else np.nextafter(rng.gt, np.inf) if rng.gt is not None else -np.inf
    high = rng.le if rng.le is not None else np.nextafter(rng.lt, -np.inf) if rng.lt is not None else np.inf
    return float(low), float(high)


class PolicyParamActions:
    """Actions that are a built-in policy's knobs; the robot's brain decides the move."""

    def __init__(self, policy: str) -> None:
        if policy not in KNOBS:
            raise ValueError(
                f"action='policy_params' needs a policy with knobs: one of {', '.join(KNOBS)} (got {policy!r})"
            )
        self.policy = policy
        self.fields = KNOBS[policy]
        cls = BUILTIN_CONFIGS[policy].config
        bounds = [_bounds(cls, f) for f in self.fields]
        self.low = np.array([b[0] for b in bounds])
        self.high = np.array([b[1] for b in bounds])
        self.brains: dict[int, RobotBrain] = {}

    def space(self) -> Box:
        """A new action space (one per agent)."""
        return Box(self.low, self.high, dtype=np.float64)

    def reset(self, robots: Sequence[int], scenario: Scenario, seed: int) -> None:
        """A new run: fresh brains (policy state, random streams) for every robot."""
        self.brains = {r: RobotBrain(r, self.policy, scenario, seed) for r in robots}

    def command(self, fb: Feedback, action: NDArray[Any]) -> Command:
        """The brain's command after `fb`, decided with the knobs `action`."""
        values = np.clip(np.asarray(action, dtype=np.float64).reshape(len(self.fields)), self.low, self.high)
        if not np.all(np.isfinite(values)):
            raise ValueError(f"robot_{fb.robot}: action {action!r} is not finite")
        brain = self.brains[fb.robot]
        policy: Any = brain.policy
        policy.config = replace_config(policy.config, **dict(zip(self.fields, values.tolist(), strict=True)))
        return brain.on_feedback(fb).command


Actions = MoveActions | PolicyParamActions


def make_actions(kind: str, scenario: Scenario, policy: str, step_limit_m: float | None) -> Actions:
    """The action mapping of `kind` (``"move"`` or ``"policy_params"``).

    Raises:
        ValueError: an unknown kind, a policy without knobs, or a bad step limit.
    """
    if kind == "move":
        return MoveActions(scenario, step_limit_m)
    if kind == "policy_params":
        return PolicyParamActions(policy)
    raise ValueError(f"action {kind!r}: expected one of {', '.join(ACTION_KINDS)}")
