"""What a learning robot observes: one float vector, the same in the environment and on a robot.

The vector (`OBS_FIELDS`, in order) holds only what the robot's own agent knows
after a step's feedback: its pose, the vector to the swarm centre it sees, how
far it actually travelled in the last step, and the contact block (flag,
bearing, distance d*, surface normal; zeros without a contact). The
environment builds it from the world's `Feedback`; a plugin policy on a robot
builds the very same vector from its `RobotState` and contact with
`RobotObserver`, so a policy trained on `pvfh_swarm.env` runs unchanged on
real robot processes. Plain numpy: a robot needs neither PettingZoo nor
gymnasium to observe.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pvfh_swarm.agent.walk import TWO_PI, RobotState
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.protocol.messages import Contact

OBS_FIELDS = (
    "x_m",
    "y_m",
    "heading_rad",
    "centre_dx_m",
    "centre_dy_m",
    "step_m",
    "contact",
    "contact_bearing_rad",
    "contact_d_star_m",
    "contact_nx",
    "contact_ny",
)
"""The observation vector's entries, in order (docs/RL.md describes each)."""
OBS_SIZE = len(OBS_FIELDS)


def observation_bounds(scenario: Scenario) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(low, high) of the observation vector on `scenario`'s field.

    The pose lies in the field; the centre may be anywhere a scenario puts it (unbounded);
    a step is at most the field's diagonal; headings and bearings are in [0, 2pi]
    (a commanded heading outside it is wrapped before it reaches the world).
    """
    w, h = scenario.field.width_m, scenario.field.height_m
    diag = math.hypot(w, h)
    low = np.array([0.0, 0.0, 0.0, -np.inf, -np.inf, 0.0, 0.0, 0.0, 0.0, -1.0, -1.0])
    high = np.array([w, h, TWO_PI, np.inf, np.inf, diag, 1.0, TWO_PI, diag, 1.0, 1.0])
    return low, high


def observe(
    x_m: float,
    y_m: float,
    heading_rad: float,
    centre_x_m: float,
    centre_y_m: float,
    step_m: float,
    contact: Contact | None,
) -> NDArray[np.float64]:
    """The observation vector (`OBS_FIELDS`) of one robot."""
    if contact is None:
        block = (0.0, 0.0, 0.0, 0.0, 0.0)
    else:
        block = (1.0, contact.bearing, contact.d_star, contact.nx, contact.ny)
    return np.array((x_m, y_m, heading_rad, centre_x_m - x_m, centre_y_m - y_m, step_m, *block), dtype=np.float64)


class RobotObserver:
    """A robot's observation vectors from its states, as a plugin policy sees them.

    It remembers the last position to know the executed step length (the world
    stops a move short at a contact), exactly as the environment does.
    """

    def __init__(self) -> None:
        self._last: tuple[float, float] | None = None

    def __call__(self, state: RobotState, contact: Contact | None) -> NDArray[np.float64]:
        """The observation of `state` (what the robot knows before it decides step `state.step`)."""
        last = self._last
        step_m = 0.0 if last is None else math.hypot(state.x_m - last[0], state.y_m - last[1])
        self._last = (state.x_m, state.y_m)
        return observe(state.x_m, state.y_m, state.heading_rad, state.centre_x_m, state.centre_y_m, step_m, contact)
