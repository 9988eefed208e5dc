"""The paper's base exploration: a Metropolis walk around the swarm centre.

The paper's base walk (the authors' earlier probabilistic exploration, ref. [5]; docs/MODEL.md): a
candidate move has a heading uniform in [0, 2pi) (or drawn by a policy) and a
length d_Ray ~ Rayleigh(step_sigma), capped at step_max. It is accepted with
probability min(1, phi(r_new) / phi(r_now)), where r is the distance to the
swarm centre and phi the normal density N(mu, sigma_r). A rejected candidate is
redrawn up to `max_redraws` times; after that the robot stays for the step.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import msgspec

from pvfh_swarm.agent.rng import RandomStream
from pvfh_swarm.config.scenario import WalkConfig

TWO_PI = 2.0 * math.pi


def wrap_angle(angle_rad: float) -> float:
    """`angle_rad` wrapped into [0, 2pi)."""
    a = math.fmod(angle_rad, TWO_PI)
    if a < 0.0:
        a += TWO_PI
    return 0.0 if a >= TWO_PI else a


class Move(msgspec.Struct, frozen=True):
    """A policy's decision for one step.

    Attributes:
        heading_rad: World-frame heading, in [0, 2pi).
        distance_m: Distance to travel, >= 0 (0 = stay).
        avoid: True for an avoidance move (executed as commanded), False for
            an exploration move (which has passed the Metropolis test).
        broadcast: Bytes for every robot within the scenario's ``comms.range_m`` (at most
            ``comms.max_payload``), delivered in their next `RobotState.inbox`; None: nothing.
            Without a ``[comms]`` table, or over the size, it is dropped with a
            ``broadcast_dropped`` event (the move itself is made).
    """

    heading_rad: float
    distance_m: float
    avoid: bool = False
    broadcast: bytes | None = None


class Message(msgspec.Struct, frozen=True):
    """A message from another robot in range, as its policy sees it (`RobotState.inbox`).

    Attributes:
        sender: The robot that broadcast it.
        bearing_rad: Direction from this robot to the sender, world frame, in [0, 2pi).
        distance_m: Distance to the sender after the step it broadcast in.
        payload: What it broadcast.
    """

    sender: int
    bearing_rad: float
    distance_m: float
    payload: bytes


class RobotState(msgspec.Struct, frozen=True):
    """What a robot knows of itself when it decides its next step.

    Attributes:
        robot: Its id.
        step: The step it is deciding for (1 = the first move).
        x_m: Its position (world frame) after the previous step.
        y_m: Its position after the previous step.
        heading_rad: Heading of its last executed move (0 at the start).
        centre_x_m: The swarm centre it sees (the LED marker).
        centre_y_m: The swarm centre it sees.
        last_move: The move it commanded for the previous step (None at the start).
        executed: Whether the world executed `last_move` (False if it missed
            the step deadline).
        inbox: The messages robots in range broadcast with their moves of the previous
            step (a scenario's ``[comms]``), nearest first; () without any.
    """

    robot: int
    step: int
    x_m: float
    y_m: float
    heading_rad: float
    centre_x_m: float
    centre_y_m: float
    last_move: Move | None = None
    executed: bool = True
    inbox: tuple[Message, ...] = ()


HeadingSampler = Callable[[RandomStream], float]


class MetropolisWalk:
    """Draws exploration moves; one per robot (it holds only its config)."""

    __slots__ = ("_inv_two_var", "config")

    def __init__(self, config: WalkConfig) -> None:
        self.config = config
        self._inv_two_var = 1.0 / (2.0 * config.sigma_r_m * config.sigma_r_m)

    def step_length(self, rng: RandomStream) -> float:
        """d_Ray: a Rayleigh(step_sigma) length capped at step_max."""
        d = rng.rayleigh(self.config.step_sigma_m)
        return d if d < self.config.step_max_m else self.config.step_max_m

    def log_acceptance(self, r_now_m: float, r_new_m: float) -> float:
        """log(phi(r_new) / phi(r_now)) for phi = N(mu, sigma_r)."""
        mu = self.config.mu_m
        return ((r_now_m - mu) ** 2 - (r_new_m - mu) ** 2) * self._inv_two_var

    def explore(self, state: RobotState, rng: RandomStream, heading: HeadingSampler | None = None) -> Move:
        """One exploration move: Metropolis-accepted candidate, or stay.

        Args:
            state: The robot's state (position and the centre it sees).
            rng: The robot's own stream.
            heading: Draws a candidate heading; uniform in [0, 2pi) if None.

        Returns:
            The accepted candidate, or a zero-length move (keeping the current
            heading) after `1 + max_redraws` rejected candidates.
        """
        cx, cy = state.centre_x_m, state.centre_y_m
        x, y = state.x_m, state.y_m
        r_now = math.hypot(x - cx, y - cy)
        for _ in range(1 + self.config.max_redraws):
            h = heading(rng) if heading is not None else TWO_PI * rng.uniform()
            d = self.step_length(rng)
            r_new = math.hypot(x + d * math.cos(h) - cx, y + d * math.sin(h) - cy)
            log_a = self.log_acceptance(r_now, r_new)
            if log_a >= 0.0 or rng.uniform() < math.exp(log_a):
                return Move(wrap_angle(h), d, avoid=False)
        return Move(state.heading_rad, 0.0, avoid=False)
