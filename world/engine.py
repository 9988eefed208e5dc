"""The world's step, pure: commands in, feedback, tick and events out.

The world is the authority over where robots are. One lockstep step: every
live robot has commanded (heading, distance) or not (it missed the deadline, or
it is new); the engine moves each along its straight segment with
`world.geometry`, stops it short of the first hit, reports the contact, marks
coverage along the travelled segments, and checks the scenario's measure.
No clock, no transport: `world/node.py` and the one-process runner drive it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.protocol.messages import Command, Contact, Event, Feedback, Tick
from pvfh_swarm.world.bodies import resolve_bodies
from pvfh_swarm.world.comms import comms_of
from pvfh_swarm.world.coverage import CoverageGrid
from pvfh_swarm.world.geometry import Geometry


@dataclass(frozen=True, slots=True)
class StepOutcome:
    """Everything a step produced, in the order it is published."""

    feedbacks: tuple[Feedback, ...]
    tick: Tick
    events: tuple[Event, ...]


def command_limit_m(scenario: Scenario) -> float:
    """The longest distance a command may ask for: the field's diagonal (`Scenario.command_limit_m`)."""
    return scenario.command_limit_m


class WorldEngine:
    """Field, obstacles, robot positions, coverage and the step counter."""

    def __init__(self, scenario: Scenario, robots: Iterable[int] | None = None) -> None:
        self.scenario = scenario
        ids = list(range(scenario.robots)) if robots is None else sorted(set(robots))
        starts = scenario.start.place(max(ids) + 1 if ids else 0)
        self.geometry = Geometry(scenario.field, scenario.obstacles)
        self.coverage = CoverageGrid(scenario.field, scenario.coverage, scenario.obstacles)
        self.x: dict[int, float] = {i: starts[i][0] for i in ids}
        """Each robot's position (read it: it changes through `resolve` and `add`)."""
        self.y: dict[int, float] = {i: starts[i][1] for i in ids}
        self.heading: dict[int, float] = dict.fromkeys(ids, 0.0)
        self.live: list[int] = list(ids)
        """The live robots, in id order (read it: `remove` and `add` change it; `is_live` asks of one)."""
        self._live_set: set[int] = set(ids)
        self.lost: list[int] = []
        self.losses: list[tuple[int, int]] = []
        """Every loss as (robot, step), including robots that later rejoined."""
        self.step = 0
        self.goal_step: dict[int, int] = {}
        self.coverage_step: int | None = None
        self.limit_m = command_limit_m(scenario)
        self.radius = float(scenario.field.robot_radius_m)
        """Robots' radius: 0 points (the paper), else discs that stop short of each other (`world.bodies`)."""
        self.comms = comms_of(scenario.comms, self.geometry)
        """Delivers robot-to-robot messages (a scenario's ``[comms]``; without it, refuses every broadcast)."""
        self._centre_step = -1
        self._centre_xy = scenario.centre.at(0)
        # The live robots' positions as arrays (x row, y row) for the next step,
        # and the live list they are for: rebuilt from x and y when it changed.
        self._xy = np.empty((2, 0))
        self._xy_live: list[int] | None = None

    # -- membership -----------------------------------------------------------

    def is_live(self, robot: int) -> bool:
        """Whether `robot` is live: a set's lookup, where `in live` would scan the list (a swarm's answers
        each step, 4,096 of them, made that a quadratic 0.1 s a step)."""
        return robot in self._live_set

    def remove(self, robot: int) -> None:
        """A robot is gone (its process died): it no longer moves or counts."""
        if robot in self._live_set:
            self._live_set.discard(robot)
            self.live.remove(robot)
            self.lost.append(robot)
            self.losses.append((robot, self.step))

    def add(self, robot: int, x_m: float | None = None, y_m: float | None = None) -> None:
        """A robot (re)joins at (x, y), by default where it was last seen."""
        if robot in self._live_set:
            return
        if x_m is None or y_m is None:
            if robot not in self.x:
                raise ValueError(f"robot {robot} has no known pose to rejoin at")
            x_m, y_m = self.x[robot], self.y[robot]
        if not self.geometry.is_free(x_m, y_m):
            raise ValueError(f"robot {robot} cannot join at ({x_m}, {y_m}): not free space")
        self.x[robot], self.y[robot] = x_m, y_m
        self._xy_live = None
        self.heading.setdefault(robot, 0.0)
        self.live.append(robot)
        self.live.sort()
        self._live_set.add(robot)
        if robot in self.lost:
            self.lost.remove(robot)

    # -- measure --------------------------------------------------------------

    @property
    def done(self) -> bool:
        """Whether the run is over: measure met, or the step cap reached."""
        if self.step >= self.scenario.max_steps:
            return True
        if self.scenario.measure == "coverage":
            return self.coverage_step is not None
        return bool(self.live) and all(r in self.goal_step for r in self.live)

    def _check_measure(self, movers: Iterable[int]) -> list[Event]:
        events: list[Event] = []
        goal = self.scenario.goal
        if self.scenario.measure == "goal":
            for r in movers:
                if r not in self.goal_step and goal.contains(self.x[r], self.y[r]):
                    self.goal_step[r] = self.step
                    events.append(Event(step=self.step, name="goal_reached", robot=r))
        elif self.coverage_step is None and self.coverage.ratio >= self.scenario.coverage.target_ratio:
            self.coverage_step = self.step
            events.append(Event(step=self.step, name="coverage_reached", value=self.coverage.ratio))
        return events

    # -- the step -------------------------------------------------------------

    def feedback_for(self, robot: int, executed: bool, contact: Contact | None = None) -> Feedback:
        """Robot `robot`'s feedback for the step just resolved."""
        cx, cy = self._centre()
        return Feedback(
            robot=robot,
            step=self.step,
            x=self.x[robot],
            y=self.y[robot],
            heading=self.heading[robot],
            centre_x=cx,
            centre_y=cy,
            executed=executed,
            contact=contact,
        )

    def _centre(self) -> tuple[float, float]:
        """The swarm centre for the next step (looked up once per step)."""
        if self._centre_step != self.step:
            self._centre_step = self.step
            self._centre_xy = self.scenario.centre.at(self.step + 1)
        return self._centre_xy

    def _tick(self) -> Tick:
        cx, cy = self._centre()
        return Tick(
            step=self.step,
            coverage=self.coverage.ratio,
            live=tuple(self.live),
            centre_x=cx,
            centre_y=cy,
        )

    def start(self) -> StepOutcome:
        """Step 0: every robot's start pose; coverage around the start points."""
        xs = np.array([self.x[r] for r in self.live])
        ys = np.array([self.y[r] for r in self.live])
        if len(xs):
            self.coverage.mark_segments(xs, ys, xs, ys)
        events = self._check_measure(self.live)
        feedbacks = tuple(self.feedback_for(r, True, None) for r in self.live)
        return StepOutcome(feedbacks, self._tick(), tuple(events))

    @staticmethod
    def _contacts(
        hits: Sequence[int], surfaces: Sequence[tuple[float, float, float, float, float]], moves: list[Command | None]
    ) -> list[Contact | None]:
        """Each robot's contact with a wall or an obstacle in the step (None: it met nothing)."""
        contacts: list[Contact | None] = [None] * len(moves)
        for j, (hx, hy, d_star, nx, ny) in zip(hits, surfaces, strict=True):
            cmd = moves[j]
            assert cmd is not None  # a robot that stays never hits
            contacts[j] = Contact(x=hx, y=hy, bearing=float(cmd.heading), d_star=d_star, nx=nx, ny=ny)
        return contacts

    def _bodies(
        self, x0: np.ndarray, y0: np.ndarray, end: np.ndarray, contacts: list[Contact | None], live: list[int]
    ) -> np.ndarray:
        """Robots with a body: where they stop short of each other (`world.bodies`), and those contacts."""
        bx, by, bumps = resolve_bodies(x0, y0, end[0], end[1], self.radius, self.geometry.stop_margin_m)
        for b in bumps:
            bearing = math.atan2(-b.ny, -b.nx) % (2.0 * math.pi)  # toward the other robot
            other = live[b.other]
            contacts[b.robot] = Contact(b.hit_x, b.hit_y, bearing, b.d_star, b.nx, b.ny, robot=other)
        return np.stack([bx, by])

    def resolve(self, commands: Mapping[int, Command]) -> StepOutcome:
        """Advance one step with the commands received for it.

        Args:
            commands: Robot id to its command for step `self.step + 1`. A live
                robot without one stays still (`executed` False in its
                feedback). Commands must already be validated (finite numbers,
                0 <= distance <= `command_limit_m`): the engine does not check
                them (the world's intake does). A command for another step, or
                of a robot that is not live, is ignored.

        Returns:
            Feedback for every live robot, the tick, and measure events.
        """
        self.step += 1
        step = self.step
        live = self.live
        n = len(live)
        x, y, heading = self.x, self.y, self.heading
        # A robot without a command for this step stays: heading 0, distance 0.
        moves = [c if (c := commands.get(r)) is not None and c.step == step else None for r in live]
        head = np.fromiter((0.0 if c is None else c.heading for c in moves), np.float64, n)
        dist = np.fromiter((0.0 if c is None else c.distance for c in moves), np.float64, n)
        if self._xy_live != live:
            self._xy = np.array([[x[r] for r in live], [y[r] for r in live]], dtype=np.float64).reshape(2, n)
        x0, y0 = self._xy
        stops = self.geometry.move(x0, y0, head, dist)
        contacts = self._contacts(stops.hits, stops.contacts, moves)
        end = stops.end_m if self.radius == 0.0 else self._bodies(x0, y0, stops.end_m, contacts, live)
        self.coverage.mark_segments(x0, y0, end[0], end[1])
        # A robot that stays ends exactly where it started (a zero-length move).
        self._xy, self._xy_live = end, live.copy()
        ex, ey = end.tolist()
        x.update(zip(live, ex, strict=True))
        y.update(zip(live, ey, strict=True))
        for r, cmd in zip(live, moves, strict=True):
            if cmd is not None and cmd.distance > 0.0:
                heading[r] = float(cmd.heading)
        cx, cy = self._centre()
        feedbacks = tuple(
            Feedback(
                robot=r,
                step=step,
                x=px,
                y=py,
                heading=heading[r],
                centre_x=cx,
                centre_y=cy,
                executed=cmd is not None,
                contact=contact,
            )
            for r, cmd, px, py, contact in zip(live, moves, ex, ey, contacts, strict=True)
        )
        events = self._check_measure(live)
        feedbacks, said = self.comms.deliver(step, live, moves, (ex, ey), feedbacks)  # with this step's feedback
        return StepOutcome(feedbacks, self._tick(), tuple(said + events if said else events))
