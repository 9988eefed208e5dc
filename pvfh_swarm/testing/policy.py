"""`check_policy`: the policy contract (docs/PLUGINS.md) as one call a policy's own tests make.

The checks, each failing with a `PolicyContractError` that names the policy and the rule:

* **shape**: a `PolicyBase` subclass with a `name`, and a `Config` a scenario table can be read
  into (a frozen dataclass, every field a valid default; unknown keys refused), built as
  `cls(walk, config)`;
* **no world access, no clock**: its module and the modules beside it in its package import
  none of `FORBIDDEN_IMPORTS` (the world, the orchestrator, the transport, the log, `time`, `datetime`);
* **valid moves**: every move is a `Move` with a finite heading in [0, 2pi), a finite distance
  in [0, the field's diagonal] (numbers: ints or floats, not bools) and a bool `avoid`, its
  broadcast is None or bytes of at most `MAX_BROADCAST_BYTES` (a scenario's `comms.max_payload`
  may be smaller: the robot's brain refuses a longer one with a `broadcast_dropped` event), and
  the policy's events have names the protocol knows (in a run, a robot whose policy breaks this
  is lost at that step); checked on robots of a real run of the world engine (real contacts) and
  on random states and contacts;
* **determinism under a seed**: the same seed gives the same moves, while Python's and
  numpy's global random generators are reseeded differently in between (a policy must draw
  only from the `rng` it is handed);
* **no global state**: a robot's inputs from a run with other robots of the same policy,
  replayed to a fresh instance alone, give the same moves (nothing is shared between instances).
"""

from __future__ import annotations

import ast
import contextlib
import importlib.util
import inspect
import math
import random
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pvfh_swarm.agent.brain import BadMoveError, RobotBrain, is_number, move_problem
from pvfh_swarm.agent.policies.base import PolicyBase
from pvfh_swarm.agent.rng import RandomStream
from pvfh_swarm.agent.walk import TWO_PI, MetropolisWalk, Move, RobotState
from pvfh_swarm.config.fields import ConfigError, check_config
from pvfh_swarm.config.policies import BUILTIN_CONFIGS, PluginError, check_plugin
from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.config.scenario import Scenario, WalkConfig
from pvfh_swarm.protocol.messages import MAX_BROADCAST_BYTES, Contact, Feedback
from pvfh_swarm.world.engine import WorldEngine, command_limit_m

FORBIDDEN_IMPORTS = ("pvfh_swarm.world", "pvfh_swarm.orchestrator", "zenoh", "msgpack", "mcap", "time", "datetime")
"""What no policy module may import: the world, the orchestrator, the transport, the log, a clock."""

Inputs = list[tuple[RobotState, Contact | None]]


class PolicyContractError(AssertionError):
    """A policy broke the contract; the message names the policy and the rule."""


@dataclass(frozen=True, slots=True)
class PolicyCheck:
    """What `check_policy` checked.

    Attributes:
        name: The policy's name.
        decisions: Moves checked (all runs and seeds).
        contacts: How many of them followed a contact.
    """

    name: str
    decisions: int
    contacts: int


def check_policy(
    cls: type[Any],
    config: Any = None,
    *,
    scenario: str | Path = "sim2",
    robots: int = 3,
    steps: int = 40,
    seeds: Sequence[int] = (1, 2),
) -> PolicyCheck:
    """Check policy class `cls` against the contract (see the module docstring); raise on the first breach.

    Args:
        cls: The policy class (a plugin's, installed or not, or a built-in's).
        config: An instance of its `Config` to check it with (None: the defaults).
        scenario: The map its robots run on (a shipped scenario's name or a TOML path).
        robots: Robots in the engine run.
        steps: Steps of the engine run (and random decisions per seed).
        seeds: Run seeds; each is checked on its own.

    Returns:
        What was checked, for a test to assert it saw contacts.

    Raises:
        PolicyContractError: naming the policy and the rule it broke.
    """
    name, config_cls = _check_shape(cls)
    config = config_cls() if config is None else config
    if not isinstance(config, config_cls):
        raise _breach(cls, "config", f"{config!r} is not a {config_cls.__qualname__}")
    _check_imports(cls)
    scen = scenario_of(RunConfig.from_scenario(scenario, robots=robots, max_steps=steps))
    decisions = contacts = 0
    for seed in seeds:
        with _global_random(seed):
            inputs, moves = _engine_run(cls, config, scen, seed)
        with _global_random(seed + 1):
            again = _engine_run(cls, config, scen, seed)[1]
        for robot, robot_moves in moves.items():
            if again[robot] != robot_moves:
                raise _breach(
                    cls, "determinism", f"seed {seed}: the same run twice gave robot {robot} other moves "
                    f"{_diff(robot_moves, again[robot])}"
                )  # fmt: skip
        for robot, robot_inputs in inputs.items():
            alone = _replay(cls, config, scen, RandomStream.for_robot(seed, robot), robot_inputs)
            if alone != moves[robot]:
                raise _breach(
                    cls, "no global state", f"seed {seed}: robot {robot}'s inputs replayed to a fresh instance alone "
                    f"gave other moves than next to {len(inputs) - 1} other robots {_diff(moves[robot], alone)}"
                )  # fmt: skip
            decisions += len(robot_inputs)
            contacts += sum(c is not None for _, c in robot_inputs)
        scripted = _random_inputs(scen, seed, steps)
        first = _replay(cls, config, scen, RandomStream.for_robot(seed, 0), scripted)
        with _global_random(seed + 2):
            if _replay(cls, config, scen, RandomStream.for_robot(seed, 0), scripted) != first:
                raise _breach(cls, "determinism", f"seed {seed}: the same states and contacts gave different moves")
        decisions += len(scripted)
        contacts += sum(c is not None for _, c in scripted)
    return PolicyCheck(name, decisions, contacts)


def _breach(cls: type[Any], rule: str, detail: str) -> PolicyContractError:
    name = getattr(cls, "name", "?")
    return PolicyContractError(f"policy {name!r} ({cls.__module__}.{cls.__qualname__}): {rule}: {detail}")


def _diff(a: Sequence[Any], b: Sequence[Any]) -> str:
    """Where two move lists first differ, shortly."""
    at = next((i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), min(len(a), len(b)))
    return f"(first at decision {at}: {a[at] if at < len(a) else '-'} vs {b[at] if at < len(b) else '-'})"


def _check_shape(cls: type[Any]) -> tuple[str, type[Any]]:
    """The policy's name and config class, checked as the commands check a plugin before a run."""
    if not (isinstance(cls, type) and issubclass(cls, PolicyBase)):
        raise PolicyContractError(f"{cls!r} is not a subclass of pvfh_swarm.policy.PolicyBase")
    name = cls.name
    if not isinstance(name, str) or not name:
        raise _breach(cls, "shape", "it sets no name (a ClassVar[str], its entry point's name)")
    builtin = BUILTIN_CONFIGS.get(name)
    if builtin is not None and cls.__module__.startswith("pvfh_swarm.agent.policies."):
        config_cls: type[Any] = builtin.config
    else:
        try:
            config_cls = check_plugin(name, f"module {cls.__module__}", cls).config
        except PluginError as exc:
            raise _breach(cls, "shape", exc.problem) from None
    section = f"{name}_check"
    try:
        check_config(config_cls, {"no_such_key_of_check_policy": 1}, section)
    except ConfigError:
        pass
    else:
        raise _breach(cls, "config", "a table with an unknown key was accepted")
    if check_config(config_cls, {}, section) != config_cls():
        raise _breach(cls, "config", "an empty table does not give the defaults")
    factory: Any = cls
    try:
        factory(MetropolisWalk(WalkConfig()), config_cls())
    except Exception as exc:  # whatever its constructor raises
        raise _breach(cls, "shape", f"cannot be built as cls(walk, config): {type(exc).__name__}: {exc}") from None
    return name, config_cls


def policy_sources(cls: type[Any]) -> list[Path]:
    """The source files of `cls`'s module and of the modules beside it in its package."""
    module = sys.modules.get(cls.__module__)
    source = inspect.getsourcefile(module) if module is not None else None
    if source is None:
        spec = importlib.util.find_spec(cls.__module__)
        source = spec.origin if spec is not None else None
    if source is None:
        raise _breach(cls, "no world access", f"the source of module {cls.__module__} cannot be found")
    path = Path(source)
    if path.name == "__init__.py" or "." in cls.__module__:
        return sorted(path.parent.rglob("*.py"))
    return [path]


def _check_imports(cls: type[Any]) -> None:
    for path in policy_sources(cls):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names = [node.module]
            for n in names:
                if any(n == f or n.startswith(f + ".") for f in FORBIDDEN_IMPORTS):
                    line = getattr(node, "lineno", "?")
                    raise _breach(cls, "no world access", f"{path.name} line {line} imports {n}")


@contextlib.contextmanager
def _global_random(seed: int) -> Iterator[None]:
    """Python's (and numpy's, if loaded) global random generators reseeded for a while, then restored."""
    state = random.getstate()
    np = sys.modules.get("numpy")
    np_state = np.random.get_state() if np is not None else None
    random.seed(f"check_policy:{seed}")
    if np is not None:
        np.random.seed(seed % 2**32)
    try:
        yield
    finally:
        random.setstate(state)
        if np is not None:
            np.random.set_state(np_state)


def _valid(cls: type[Any], move: Any, limit_m: float) -> Move:
    """`move` if it keeps the contract a run holds it to (`agent.brain.move_problem`) and its broadcast is sendable."""
    problem = move_problem(move, limit_m)
    if problem is not None:
        finite = problem.startswith("heading_rad=") and is_number(move.heading_rad) and math.isfinite(move.heading_rad)
        hint = " (wrap_angle maps any finite heading into it)" if finite else ""
        raise _breach(cls, "valid moves", f"decide returned {problem}{hint}")
    b = move.broadcast
    if b is not None and not (isinstance(b, bytes) and len(b) <= MAX_BROADCAST_BYTES):
        what = f"{len(b)} bytes" if isinstance(b, bytes) else type(b).__name__
        raise _breach(cls, "valid moves", f"broadcast of {what} is not None or bytes of at most {MAX_BROADCAST_BYTES}")
    return move  # type: ignore[no-any-return]


def _engine_run(
    cls: type[Any], config: Any, scen: Scenario, seed: int
) -> tuple[dict[int, Inputs], dict[int, list[Move]]]:
    """A run of the world engine with every robot's brain on the policy: each robot's inputs and moves."""
    engine = WorldEngine(scen)
    limit = command_limit_m(scen)
    brains = {r: RobotBrain(r, cls.name, scen, seed, build=lambda walk: cls(walk, config)) for r in engine.live}
    inputs: dict[int, Inputs] = {r: [] for r in engine.live}
    moves: dict[int, list[Move]] = {r: [] for r in engine.live}
    outcome = engine.start()
    while not engine.done:
        commands = {}
        for fb in outcome.feedbacks:
            brain = brains[fb.robot]
            inputs[fb.robot].append((_state_of(fb, brain.last_move), fb.contact))
            try:
                commands[fb.robot] = brain.on_feedback(fb).command
            except BadMoveError as exc:
                if exc.move is not None:
                    _valid(cls, exc.move, limit)  # the breach, named as the random inputs name it
                raise _breach(cls, "valid moves", str(exc)) from None
            moves[fb.robot].append(_valid(cls, brain.last_move, limit))
        outcome = engine.resolve(commands)
    return inputs, moves


def _state_of(fb: Feedback, last: Move | None) -> RobotState:
    """What `RobotBrain.on_feedback` hands the policy for the step after `fb`."""
    return RobotState(
        robot=fb.robot, step=fb.step + 1, x_m=fb.x, y_m=fb.y, heading_rad=fb.heading,
        centre_x_m=fb.centre_x, centre_y_m=fb.centre_y, last_move=last, executed=fb.executed,
    )  # fmt: skip


def _replay(cls: type[Any], config: Any, scen: Scenario, rng: RandomStream, inputs: Inputs) -> list[Move]:
    """A fresh instance's moves for `inputs`, each checked."""
    policy = cls(MetropolisWalk(scen.walk), config)
    limit = command_limit_m(scen)
    out = []
    for state, contact in inputs:
        out.append(_valid(cls, policy.decide(state, contact, rng), limit))
        policy.drain_events()
    return out


def _random_inputs(scen: Scenario, seed: int, n: int) -> Inputs:
    """`n` random states and contacts on `scen`'s field (half with a contact), each state's last move the one before."""
    draw = random.Random(f"check_policy:inputs:{seed}")
    w, h = scen.field.width_m, scen.field.height_m
    out: Inputs = []
    last: Move | None = None
    for step in range(1, n + 1):
        x, y, heading = draw.uniform(0, w), draw.uniform(0, h), draw.uniform(0, TWO_PI)
        state = RobotState(0, step, x, y, heading, draw.uniform(0, w), draw.uniform(0, h), last, draw.random() < 0.9)
        contact = None
        if draw.random() < 0.5:
            bearing, normal = draw.uniform(0, TWO_PI), draw.uniform(0, TWO_PI)
            contact = Contact(x, y, bearing, draw.uniform(0.0, 0.05), math.cos(normal), math.sin(normal))
        out.append((state, contact))
        last = Move(draw.uniform(0, TWO_PI), draw.uniform(0, scen.walk.step_max_m), draw.random() < 0.5)
    return out
