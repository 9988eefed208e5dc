"""A robot's own random stream: pure Python, one per (run seed, robot id).

Robot `i` of a run seeded `s` draws from `random.Random(robot_seed(s, i))`, a
Mersenne Twister seeded with the bytes `b"pvfh-swarm/rng/v1 <s> <i>"`
(`ROBOT_SEED_FORMAT`). CPython turns a bytes seed into the integer of those
bytes followed by their SHA-512 digest and feeds all of it to MT19937's
`init_by_array`, so neighbouring seeds and ids start from unrelated states;
the Python docs guarantee that `random()` keeps producing the same sequence
for the same seed across versions ("Notes on Reproducibility"). Nothing is
global, and no numpy is needed: a robot process stays light.

Every variate is built from the stream's uniforms by inverse transform, so the
sequence a robot sees depends only on its seed and on the order of its own
draws: the same in one process and over Zenoh.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable

ROBOT_SEED_FORMAT = b"pvfh-swarm/rng/v1 %d %d"
"""The seed bytes of a robot's stream: `ROBOT_SEED_FORMAT % (run_seed, robot_id)`.

Bump the `v1` if the derivation ever changes: every result depends on it."""


def robot_seed(run_seed: int, robot_id: int) -> bytes:
    """The seed of robot `robot_id`'s stream in a run seeded `run_seed`."""
    return ROBOT_SEED_FORMAT % (run_seed, robot_id)


class RandomStream:
    """Uniform and derived variates for one robot, in a fixed order.

    Args:
        uniforms: Returns the next uniform in [0, 1) each call; normally the
            `random` method of the robot's own `random.Random` (see `for_robot`).
    """

    __slots__ = ("_next", "drawn")

    def __init__(self, uniforms: Callable[[], float]) -> None:
        self._next = uniforms
        self.drawn = 0
        """How many uniforms have been used (for tests and logs)."""

    @classmethod
    def for_robot(cls, run_seed: int, robot_id: int) -> RandomStream:
        """The stream of robot `robot_id` in a run seeded `run_seed`."""
        return cls(random.Random(robot_seed(run_seed, robot_id)).random)

    def uniform(self) -> float:
        """A uniform variate in [0, 1)."""
        u = self._next()
        self.drawn += 1
        return u

    def rayleigh(self, sigma: float) -> float:
        """A Rayleigh(sigma) variate: sigma * sqrt(-2 ln(1 - U))."""
        return sigma * math.sqrt(-2.0 * math.log1p(-self.uniform()))
