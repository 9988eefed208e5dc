"""`learned`: a linear map from a robot's observation to its move, with weights learned on `pvfh_swarm.env`.

`act(weights, obs, u, step_max_m)` is the whole policy, shared by the training
loop (`train.py`, on the PettingZoo environment) and the robot (`Learned`, a
plugin policy): the heading is the direction of `W @ features(obs)` turned by
noise (one uniform `u`, spread by a learned amount), the step a learned share of
the walk's longest. The observation is built from the robot's own state and
contact by `RobotObserver`, the very vector the environment hands an agent, and
`u` comes from the robot's own random stream: the same weights, seed and map
give the same run in the environment and on robot processes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

from pvfh_swarm.env.observation import OBS_FIELDS, RobotObserver
from pvfh_swarm.policy import Contact, MetropolisWalk, Move, PolicyBase, RandomStream, RobotState, wrap_angle

__all__ = ["N_WEIGHTS", "Learned", "LearnedConfig", "act", "features", "format_weights", "parse_weights"]

_AT = {name: i for i, name in enumerate(OBS_FIELDS)}
N_FEATURES = 7
N_WEIGHTS = 2 * N_FEATURES + 2
"""The heading's 2 x 7 matrix, then the noise's and the step's logits."""


def features(obs: Sequence[float]) -> list[float]:
    """What the linear map reads: the heading's direction, the direction to the centre, the contact's normal."""
    dx, dy = obs[_AT["centre_dx_m"]], obs[_AT["centre_dy_m"]]
    r = math.hypot(dx, dy) or 1.0
    hit = obs[_AT["contact"]]
    heading = obs[_AT["heading_rad"]]
    nx, ny = hit * obs[_AT["contact_nx"]], hit * obs[_AT["contact_ny"]]
    return [math.cos(heading), math.sin(heading), dx / r, dy / r, nx, ny, hit]


def _sigmoid(z: float) -> float:
    return 1.0 / (1.0 + math.exp(-max(-60.0, min(60.0, z))))


def act(weights: Sequence[float], obs: Sequence[float], u: float, step_max_m: float) -> tuple[float, float]:
    """(heading_rad in [0, 2pi), step_m in [0, step_max_m]) for observation `obs` and uniform `u` in [0, 1)."""
    f = features(obs)
    vx = sum(w * x for w, x in zip(weights[:N_FEATURES], f, strict=True))
    vy = sum(w * x for w, x in zip(weights[N_FEATURES : 2 * N_FEATURES], f, strict=True))
    spread = _sigmoid(weights[-2]) * math.pi
    heading = wrap_angle(math.atan2(vy, vx) + spread * (2.0 * u - 1.0))
    return heading, step_max_m * _sigmoid(weights[-1])


def format_weights(weights: Sequence[float]) -> str:
    """The weights as `--set learned.weights=` takes them: comma-separated, each exact (repr)."""
    return ",".join(repr(float(w)) for w in weights)


def parse_weights(text: str) -> list[float]:
    """`format_weights`' text back (empty: all zeros, a uniform walk of half the longest step).

    Raises:
        ValueError: not `N_WEIGHTS` finite numbers.
    """
    if not text.strip():
        return [0.0] * N_WEIGHTS
    weights = [float(part) for part in text.split(",")]
    if len(weights) != N_WEIGHTS or not all(math.isfinite(w) for w in weights):
        raise ValueError(f"learned.weights: expected {N_WEIGHTS} finite numbers, comma-separated, got {text[:80]!r}")
    return weights


@dataclass(frozen=True, slots=True)
class LearnedConfig:
    """The scenario table `[learned]`."""

    weights: str = ""
    """`N_WEIGHTS` numbers, comma-separated (what `train.py` writes); empty: all zeros."""


class Learned(PolicyBase):
    """The learned linear policy on a robot: its observation from its own state and contact, `act` decides."""

    name: ClassVar[str] = "learned"
    Config: ClassVar[type[LearnedConfig]] = LearnedConfig

    def __init__(self, walk: MetropolisWalk, config: LearnedConfig) -> None:
        super().__init__(walk)
        self.config = config
        self.weights = parse_weights(config.weights)
        self.observe = RobotObserver()

    def decide(self, state: RobotState, contact: Contact | None, rng: RandomStream) -> Move:
        obs = self.observe(state, contact).tolist()
        heading, step_m = act(self.weights, obs, rng.uniform(), self.walk.config.step_max_m)
        return Move(heading, step_m, avoid=True)  # executed as commanded: no Metropolis test
