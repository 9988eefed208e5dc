"""A robot's own random stream: uniforms drawn in blocks from its own Generator.

Each robot owns one `RandomStream`, seeded from
`SeedSequence(run_seed, spawn_key=(robot_id,))`; nothing is global. Drawing one
number at a time from a numpy Generator costs about a microsecond of call
overhead, so the stream draws a block of uniforms at once and hands them out as
Python floats. Every other variate is built from those uniforms by inverse
transform, so the sequence a robot sees depends only on its seed and on the
order of its own draws: the same in one process and over Zenoh.
"""

from __future__ import annotations

import math

import numpy as np

BLOCK = 512
"""Uniforms drawn from the Generator at a time."""


def robot_seed_sequence(run_seed: int, robot_id: int) -> np.random.SeedSequence:
    """The seed sequence of robot `robot_id` in a run seeded `run_seed`."""
    return np.random.SeedSequence(run_seed, spawn_key=(robot_id,))


class RandomStream:
    """Uniform and derived variates for one robot, in a fixed order."""

    __slots__ = ("_buf", "_gen", "_i", "drawn")

    def __init__(self, generator: np.random.Generator) -> None:
        self._gen = generator
        self._buf: list[float] = []
        self._i = 0
        self.drawn = 0
        """How many uniforms have been used (for tests and logs)."""

    @classmethod
    def for_robot(cls, run_seed: int, robot_id: int) -> RandomStream:
        """The stream of robot `robot_id` in a run seeded `run_seed`."""
        return cls(np.random.default_rng(robot_seed_sequence(run_seed, robot_id)))

    def uniform(self) -> float:
        """A uniform variate in [0, 1)."""
        if self._i >= len(self._buf):
            self._buf = self._gen.random(BLOCK).tolist()
            self._i = 0
        u = self._buf[self._i]
        self._i += 1
        self.drawn += 1
        return u

    def rayleigh(self, sigma: float) -> float:
        """A Rayleigh(sigma) variate: sigma * sqrt(-2 ln(1 - U))."""
        return sigma * math.sqrt(-2.0 * math.log1p(-self.uniform()))
