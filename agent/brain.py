"""One robot's mind, free of transport: feedback in, pose and command out.

`RobotBrain.on_feedback` is the whole of what an agent does each step, both in
the one-process runner and behind Zenoh in `agent/node.py`; the equivalence of
the two modes rests on this being the only place the decision is made.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from msgspec import UNSET, Struct

from pvfh_swarm.agent.policies import PolicyBase, make_policy
from pvfh_swarm.agent.rng import RandomStream
from pvfh_swarm.agent.walk import TWO_PI, Message, MetropolisWalk, Move, RobotState
from pvfh_swarm.config.scenario import CommsConfig, Scenario
from pvfh_swarm.protocol.messages import EVENT_NAMES, MAX_STR_CHARS, Answer, Command, Event, Feedback, Pose, Received


class Reply(Struct, frozen=True):
    """What a robot sends after a step's feedback: its events, then its pose and command as one `Answer`.

    Attributes:
        answer: The pose and the command as the one message the agent publishes.
        events: The policy's events of the step, sent before the answer.
    """

    answer: Answer
    events: tuple[Event, ...]

    @property
    def pose(self) -> Pose:
        """The pose the answer carries (after the feedback's step)."""
        return self.answer.pose()

    @property
    def command(self) -> Command:
        """The command the answer carries (for the next step)."""
        return self.answer.command()


class BadMoveError(ValueError):
    """A policy's move outside the contract (docs/PLUGINS.md); the message names the policy and the value.

    Attributes:
        move: What the policy returned (None when its events were what broke the contract).
    """

    def __init__(self, message: str, move: object = None) -> None:
        super().__init__(message)
        self.move = move


def is_number(value: object) -> bool:
    """An int or a float, not a bool (which msgpack carries as true/false, not as a number).

    A plain float first, and a tuple, not `int | float`: that union is made anew at every call,
    and this runs twice a robot-step. Anything else is asked as before, `isinstance` and all (it
    also believes an object's `__class__`, which a mock or a proxy may set to bool).
    """
    return type(value) is float or (isinstance(value, (int, float)) and not isinstance(value, bool))


def move_problem(move: object, limit_m: float) -> str | None:
    """What is wrong with a policy's move, or None if it keeps the contract.

    A move is a `Move` with a finite heading in [0, 2pi) rad, a finite distance
    in [0, `limit_m`] m (the field's diagonal: the world refuses longer) and a
    bool `avoid` (docs/PLUGINS.md, "The contract"). A number is an int or a
    float (numpy's float64 is one), not a bool. A plain int or float that passes
    is in the limits of the `Answer` that carries it (`agent.node.encode_answer`).
    """
    if not isinstance(move, Move):
        return f"{type(move).__name__} {move!r:.80}, not a Move"
    heading, distance = move.heading_rad, move.distance_m
    if not is_number(heading) or not (math.isfinite(heading) and 0.0 <= heading < TWO_PI):
        return f"heading_rad={heading!r:.40}, not a finite number in [0, 2pi)"
    if not is_number(distance) or not (math.isfinite(distance) and 0.0 <= distance <= limit_m):
        return f"distance_m={distance!r:.40}, not a finite number in [0, {limit_m:.3f}] m"
    if not isinstance(move.avoid, bool):
        return f"avoid={move.avoid!r:.40}, not a bool"
    return None


class RobotBrain:
    """A robot's policy, walk, random stream and memory of its last move."""

    def __init__(
        self,
        robot: int,
        policy: str,
        scenario: Scenario,
        run_seed: int,
        build: Callable[[MetropolisWalk], PolicyBase] | None = None,
    ) -> None:
        """Robot `robot`'s brain running policy `policy` on `scenario`'s walk, drawing from (run_seed, robot).

        `build`: makes the policy on the walk instead of looking `policy` up by name (a policy
        class not installed as a plugin, as `pvfh_swarm.testing.check_policy` drives one).
        """
        self.robot = robot
        self.policy_name = policy
        self.walk = MetropolisWalk(scenario.walk)
        self.policy: PolicyBase = (
            make_policy(policy, scenario.policy_params, self.walk) if build is None else build(self.walk)
        )
        self.rng = RandomStream.for_robot(run_seed, robot)
        self.last_move: Move | None = None
        self.limit_m = scenario.command_limit_m
        self.comms: CommsConfig | None = scenario.comms

    def decide(self, state: RobotState, fb: Feedback) -> Move:
        """The policy's move for `state`, checked against the contract.

        Raises:
            BadMoveError: the move is not one (NaN, inf, out of range, not a Move), naming the policy and value.
        """
        move = self.policy.decide(state, fb.contact, self.rng)
        problem = move_problem(move, self.limit_m)
        if problem is not None:
            raise BadMoveError(f"policy {self.policy_name} returned {problem} for step {state.step}", move)
        return move

    def _event(self, step: int, name: object, detail: object) -> Event:
        """A policy's event as the robot sends it; a name the protocol does not know is the policy's error.

        Raises:
            BadMoveError: naming the policy and the name.
        """
        if not isinstance(name, str) or name not in EVENT_NAMES:
            raise BadMoveError(f"policy {self.policy_name} emitted an event named {name!r:.60}, not one of EVENT_NAMES")
        return Event(step=step, name=name, robot=self.robot, detail=str(detail)[:MAX_STR_CHARS])

    def on_feedback(self, fb: Feedback) -> Reply:
        """Decide the next step from the world's feedback on the last one.

        Raises:
            BadMoveError: the policy's move is outside the contract.
            Exception: whatever the policy's `decide` raised.
        """
        state = RobotState(
            robot=self.robot,
            step=fb.step + 1,
            x_m=fb.x,
            y_m=fb.y,
            heading_rad=fb.heading,
            centre_x_m=fb.centre_x,
            centre_y_m=fb.centre_y,
            last_move=self.last_move,
            executed=fb.executed,
            inbox=() if fb.inbox is UNSET else _inbox(fb.inbox),
        )
        move = self.decide(state, fb)
        self.last_move = move
        drained = self.policy.drain_events()  # most steps: none, and no generator made for them
        events = tuple(self._event(fb.step, e.name, e.detail) for e in drained) if drained else ()
        said = UNSET if move.broadcast is None else self._broadcast(move.broadcast)
        if isinstance(said, str):
            size = float(len(move.broadcast)) if isinstance(move.broadcast, bytes) else 0.0
            events += (Event(step=fb.step + 1, name="broadcast_dropped", robot=self.robot, detail=said, value=size),)
            said = UNSET
        answer = Answer(  # the pose after this step and the command for the next, built once
            robot=self.robot,
            step=fb.step,
            x=fb.x,
            y=fb.y,
            heading=fb.heading,
            move_heading=move.heading_rad,
            distance=move.distance_m,
            avoid=move.avoid,
            broadcast=said,
        )
        return Reply(answer=answer, events=events)

    def _broadcast(self, payload: object) -> bytes | str:
        """`payload` if the run's ``[comms]`` lets it go, else why it is dropped."""
        if self.comms is None:
            return "no [comms] table: this run has no robot-to-robot messages"
        if not isinstance(payload, bytes):
            return f"a broadcast must be bytes, got {type(payload).__name__}"
        if len(payload) > self.comms.max_payload:
            return f"a broadcast of {len(payload)} bytes, over comms.max_payload = {self.comms.max_payload}: refused"
        return payload


def _inbox(received: tuple[Received, ...]) -> tuple[Message, ...]:
    """The feedback's messages as the policy sees them."""
    return tuple(Message(m.sender, m.bearing, m.distance, m.payload) for m in received)
