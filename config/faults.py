"""Fault injection as data: which robots a run loses on purpose, at which steps.

A `FaultPlan` holds `--kill ROBOT@STEP` entries (ROBOT may be `world`), a
`--chaos RATE` and `--respawn`. Planned losses are part of the run's
definition, so they are reproducible: the world applies them itself at their
step (robot r killed at step s gets no feedback for step s and counts as lost
from then on), and the orchestrator kills the robot's process when the world
says so; a respawned robot rejoins at the next step (the world waits for it).
Chaos draws come from the run seed, the step and the robot id alone
(`chaos_draw`), never from timing: same seed, same losses, same result.
Unplanned losses (a process that dies, a cut link) are noticed by liveliness
whenever they happen.
"""

from __future__ import annotations

import random
from collections.abc import Iterable
from typing import Annotated

from msgspec import Meta, Struct

from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.protocol.keys import ascii_int, shown

WORLD = -1
"""KillPlan target meaning the world process."""
MAX_KILLS = 4096
"""Most `--kill` entries one run takes."""
FAULT_DETAIL = "fault injection"
"""Prefix of the detail of a `robot_lost` event the world applied from the plan."""


class KillPlan(Struct, frozen=True, forbid_unknown_fields=True):
    """Kill robot `robot` (or the world, `WORLD`) once the world has resolved step `step`."""

    robot: Annotated[int, Meta(ge=WORLD, lt=2**31)]
    step: Annotated[int, Meta(ge=1, lt=2**31)]

    @classmethod
    def parse(cls, text: str) -> KillPlan:
        """`ROBOT@STEP` or `world@STEP`, e.g. `3@20`.

        Raises:
            ConfigError: naming the flag value.
        """
        who, sep, when = text.partition("@")
        step, robot = ascii_int(when.strip()), ascii_int(who.strip())
        if not sep or step is None or step < 1:
            raise ConfigError(f"--kill {shown(text)}: expected ROBOT@STEP or world@STEP with STEP >= 1, e.g. 3@20")
        if who.strip() == "world":
            return cls(WORLD, step)
        if robot is None:
            raise ConfigError(f"--kill {shown(text)}: the robot must be a robot id (0, 1, ...) or 'world'")
        return cls(robot, step)

    def flag(self) -> str:
        """The `--kill` value that parses back into this plan."""
        return f"{'world' if self.robot == WORLD else self.robot}@{self.step}"


def chaos_draw(seed: int, step: int, robot: int) -> float:
    """The uniform in [0, 1) that decides whether chaos kills `robot` at `step` of a run seeded `seed`."""
    return random.Random(f"pvfh-chaos:{seed}:{step}:{robot}").random()


class FaultPlan(Struct, frozen=True, forbid_unknown_fields=True):
    """What a run loses on purpose.

    Attributes:
        kills: `--kill` entries.
        chaos_rate: Each step, each live robot is lost with this probability (seeded).
        respawn: A replacement process rejoins every robot lost on purpose, at the next step.
    """

    kills: Annotated[tuple[KillPlan, ...], Meta(max_length=MAX_KILLS)] = ()
    chaos_rate: float = 0.0
    respawn: bool = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.chaos_rate <= 1.0:  # also refuses NaN
            raise ConfigError(f"--chaos {self.chaos_rate}: expected a probability in [0, 1]")

    @property
    def active(self) -> bool:
        """Whether the plan does anything."""
        return bool(self.kills) or self.chaos_rate > 0.0

    def check_robots(self, robots: int) -> None:
        """Every planned robot must be one of the run's.

        Raises:
            ConfigError: naming the `--kill` entry.
        """
        for plan in self.kills:
            if plan.robot != WORLD and plan.robot >= robots:
                raise ConfigError(f"--kill {plan.flag()}: no robot {plan.robot} (ids 0..{robots - 1})")

    def world_kill_step(self) -> int | None:
        """The first step at which the world is killed, if planned."""
        steps = [p.step for p in self.kills if p.robot == WORLD]
        return min(steps) if steps else None

    def losses_at(self, seed: int, step: int, live: Iterable[int]) -> list[int]:
        """The live robots lost on purpose once step `step` is resolved, in id order."""
        out = []
        for robot in sorted(live):
            planned = any(p.robot == robot and p.step == step for p in self.kills)
            if planned or (self.chaos_rate > 0.0 and chaos_draw(seed, step, robot) < self.chaos_rate):
                out.append(robot)
        return out

    def argv(self) -> list[str]:
        """The flags that give this plan to another process (`pvfh-world`)."""
        out = [f"--kill={p.flag()}" for p in self.kills if p.robot != WORLD]
        if self.chaos_rate:
            out.append(f"--chaos={self.chaos_rate!r}")
        if self.respawn:
            out.append("--respawn")
        return out


NO_FAULTS = FaultPlan()
"""The plan of a run without fault injection."""
