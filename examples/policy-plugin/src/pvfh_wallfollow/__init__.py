"""`wallfollow`: after a contact, follow the obstacle's wall for a few steps (an example policy plugin).

The contact's surface normal n points out of the obstacle, so the wall runs
along n turned by 90 deg. With `wall = "right"` the robot heads along
n - 90 deg (the obstacle, at -n, is then on its right), with `"left"` along
n + 90 deg; either way tilted `away_deg` towards n, off the wall. It takes
`follow_steps` steps of `step_m` on that heading (avoidance moves, executed as
commanded), then returns to the exploration walk. A contact while following
starts again from the new wall.

Everything comes from `pvfh_swarm.policy`, the plugin API; the entry point in
pyproject.toml (`wallfollow = "pvfh_wallfollow:WallFollower"`) makes it a
policy named `wallfollow`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, ClassVar, Literal

from pvfh_swarm.policy import Contact, MetropolisWalk, Move, PolicyBase, RandomStream, Range, RobotState, wrap_angle

__all__ = ["WallFollowConfig", "WallFollower"]


@dataclass(frozen=True, slots=True)
class WallFollowConfig:
    """Parameters of the wall follower (scenario table `[wallfollow]`)."""

    wall: Literal["left", "right"] = "right"
    """Which side of the robot the wall is kept on."""
    follow_steps: Annotated[int, Range(ge=1, le=100)] = 3
    """Steps along the wall after a contact, the contact step included."""
    step_m: Annotated[float, Range(gt=0.0, le=10.0)] = 0.5
    """Length of each wall-following step."""
    away_deg: Annotated[float, Range(ge=0.0, le=90.0)] = 20.0
    """Tilt away from the wall, so that the robot drifts off it rather than into it."""


class WallFollower(PolicyBase):
    """Along the wall for a few steps after a contact; the exploration walk otherwise."""

    name: ClassVar[str] = "wallfollow"
    Config: ClassVar[type[WallFollowConfig]] = WallFollowConfig

    def __init__(self, walk: MetropolisWalk, config: WallFollowConfig) -> None:
        super().__init__(walk)
        self.config = config
        self.heading_rad = 0.0
        """The heading along the wall being followed."""
        self.steps_left = 0
        """Wall-following steps still to take."""

    def along_wall(self, contact: Contact) -> float:
        """The heading along the contacted wall, tilted away from it."""
        side = -1.0 if self.config.wall == "right" else 1.0
        normal = math.atan2(contact.ny, contact.nx)
        return wrap_angle(normal + side * math.radians(90.0 - self.config.away_deg))

    def decide(self, state: RobotState, contact: Contact | None, rng: RandomStream) -> Move:
        """Start or continue following a wall, else an exploration move."""
        if contact is not None:
            self.heading_rad = self.along_wall(contact)
            self.steps_left = self.config.follow_steps - 1
            return Move(self.heading_rad, self.config.step_m, avoid=True)
        if self.steps_left > 0:
            self.steps_left -= 1
            return Move(self.heading_rad, self.config.step_m, avoid=True)
        return self.walk.explore(state, rng)
