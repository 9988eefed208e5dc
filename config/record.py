"""The run record: everything one run is, in one frozen, typed `RunConfig`.

A run is its scenario text, the overrides applied to it (typed once, when the
record is made), the policy, the seed, the robot count, the step cap, the
fault plan, the step deadline and the pace. The same record is what the world
process is started with (`pvfh-world --run-config FILE`), what its RunInfo
serves to joining agents, what the log holds as the run's parameters, what a
sweep job is, and what the analyser, replay and the live view read back; each
of them builds the scenario with the one `scenario_of(config)`.

`RunConfig.from_scenario` makes a record from a shipped name or a TOML path;
every value is checked there (`ConfigError` naming the flag or field), so a
record that exists is one a run can start from. Encoded with msgspec (JSON in
files and logs, msgpack on the bus); a decoded record is checked by the same
field constraints.

Pure standard library plus msgspec, which robot processes load anyway.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Annotated, Any

import msgspec
from msgspec import UNSET, Meta, Struct, UnsetType

from pvfh_swarm.config.faults import NO_FAULTS, FaultPlan
from pvfh_swarm.config.fields import ConfigError, replace_config
from pvfh_swarm.config.groups import Group, check_groups, group_of, parse_policy_map, policy_label
from pvfh_swarm.config.overrides import Override, as_floats, override_text, parse_overrides
from pvfh_swarm.config.scenario import MAX_ROBOTS, MAX_STEPS, Scenario
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.messages import MAX_ITEMS, MAX_SCENARIO_CHARS, MAX_STR_CHARS, RUN_ID_FIELD_PATTERN, SEED_LIMIT

if TYPE_CHECKING:
    from pathlib import Path

__all__ = [
    "Group",
    "Override",
    "RunConfig",
    "decode_json",
    "decode_msgpack",
    "parse_overrides",
    "read_config",
    "scenario_of",
]

DEFAULT_STEP_DEADLINE_S = 2.0
"""How long the world waits for every live agent each step, from the feedback and from each answer since (a quiet
time: a big swarm is waited for while it answers): long enough that a loaded 2-core machine never misses."""
MAX_STEP_DEADLINE_S = 3600.0
"""Longest step deadline (an hour: a robot that silent is lost anyway)."""
MAX_STEP_PERIOD_S = 60.0
"""Longest pause between two steps."""
MIN_STEP_DEADLINE_S = 0.01
"""Shortest step deadline."""

RunId = Annotated[str, Meta(pattern=RUN_ID_FIELD_PATTERN)]
Robots = Annotated[int, Meta(ge=1, le=MAX_ROBOTS)]
Steps = Annotated[int, Meta(ge=1, le=MAX_STEPS)]
Deadline = Annotated[float, Meta(ge=MIN_STEP_DEADLINE_S, le=MAX_STEP_DEADLINE_S)]
Period = Annotated[float, Meta(ge=0.0, le=MAX_STEP_PERIOD_S)]


class RunConfig(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One run, whole: what every process and every reader of its log is given.

    Attributes:
        run_id: The run id (part of every key).
        scenario: The scenario's name.
        source: Where its text was read from (a label; never read again).
        scenario_toml: The scenario file's text.
        overrides: What is applied on top of it, in order, typed.
        policy: The policy every agent runs; in a mixed run, the groups' `policy_label` (``0-4=pvfh,5-9=stress``).
        seed: The run seed; robot i draws from the stream of (seed, i).
        robots: Number of robots (ids 0..robots-1).
        max_steps: Step cap.
        faults: Robots (and the world) lost on purpose.
        step_deadline_s: How long the world waits for every live agent each step (from the last answer).
        step_period_s: The least wall time between two steps (0: as fast as the robots answer).
        groups: A mixed run's groups (`config.groups`), every robot in exactly one; unset for one
            policy (left out of the record's JSON, so a run of one policy logs what it always did).
            Read it as `mix`.
    """

    run_id: RunId
    scenario: Annotated[str, Meta(max_length=MAX_STR_CHARS)]
    source: Annotated[str, Meta(max_length=MAX_STR_CHARS)]
    scenario_toml: Annotated[str, Meta(max_length=MAX_SCENARIO_CHARS)]
    overrides: Annotated[tuple[Override, ...], Meta(max_length=MAX_ITEMS)] = ()
    policy: Annotated[str, Meta(min_length=1, max_length=MAX_STR_CHARS)] = "pvfh"
    seed: Annotated[int, Meta(ge=0)] = 1
    robots: Robots
    max_steps: Steps
    faults: FaultPlan = NO_FAULTS
    step_deadline_s: Deadline = DEFAULT_STEP_DEADLINE_S
    step_period_s: Period = 0.0
    groups: Annotated[tuple[Group, ...], Meta(max_length=MAX_ITEMS)] | UnsetType = UNSET

    def __post_init__(self) -> None:
        check_groups(self.mix, self.robots)
        if self.seed >= SEED_LIMIT:
            raise ValueError(f"seed {self.seed}: expected an integer in [0, {SEED_LIMIT - 1}]")
        for value in (self.step_deadline_s, self.step_period_s):
            if not math.isfinite(value):
                raise ValueError(f"{value}: a finite number of seconds expected")

    @classmethod
    def from_scenario(
        cls,
        scenario: str | Path = "sim2",
        *,
        run_id: str = "run",
        robots: int | None = None,
        policy: str | None = None,
        seed: int = 1,
        max_steps: int | None = None,
        overrides: Mapping[str, Any] | Iterable[str] = (),
        faults: FaultPlan = NO_FAULTS,
        step_deadline_s: float = DEFAULT_STEP_DEADLINE_S,
        step_period_s: float = 0.0,
        policy_map: str | None = None,
    ) -> RunConfig:
        """The record of a run of a shipped scenario (by name) or a scenario file (by path).

        Args:
            scenario: ``sec3``, ``sim1``, ``sim2`` or a path to a TOML file.
            run_id: The run id.
            robots: Number of robots (None: the scenario's).
            policy: A built-in policy or an installed plugin's name, for every robot (None: ``pvfh``,
                or the scenario's ``[[groups]]`` if it has them).
            seed: The run seed.
            max_steps: Step cap (None: the scenario's).
            overrides: ``{"walk.sigma_r_m": 6.0}`` or ``["walk.sigma_r_m=6.0"]``.
            faults: Robots lost on purpose.
            step_deadline_s: The world's step deadline.
            step_period_s: The least wall time between steps.
            policy_map: ``0-4=pvfh,5-9=stress``: a policy per group of robots (instead of `policy`
                and of the scenario's ``[[groups]]``).

        Raises:
            ConfigError: naming the flag, file, field or override that is wrong.
        """
        from pvfh_swarm.config.loader import read_scenario_text

        text, source = read_scenario_text(scenario)
        return cls.from_text(
            text, source, run_id=run_id, robots=robots, policy=policy, seed=seed, max_steps=max_steps,
            overrides=overrides, faults=faults, step_deadline_s=step_deadline_s, step_period_s=step_period_s,
            policy_map=policy_map,
        )  # fmt: skip

    @classmethod
    def from_text(
        cls,
        text: str,
        source: str = "<string>",
        *,
        run_id: str = "run",
        robots: int | None = None,
        policy: str | None = None,
        seed: int = 1,
        max_steps: int | None = None,
        overrides: Mapping[str, Any] | Iterable[str] = (),
        faults: FaultPlan = NO_FAULTS,
        step_deadline_s: float = DEFAULT_STEP_DEADLINE_S,
        step_period_s: float = 0.0,
        policy_map: str | None = None,
    ) -> RunConfig:
        """`from_scenario` of scenario TOML `text` (`source` labels it in errors).

        Raises:
            ConfigError: naming the flag, field or override that is wrong.
        """
        from pvfh_swarm.config.policies import check_policy_name

        keys.check_run_id(run_id)
        if policy is not None and policy_map is not None:
            raise ConfigError("--policy and --policy-map: give one")
        check_policy_name(policy or "pvfh")
        _check_args(seed, robots, max_steps, step_deadline_s, step_period_s)
        draft = cls(
            run_id=run_id,
            scenario="",
            source=source,
            scenario_toml=text,
            overrides=parse_overrides(overrides),
            policy=policy or "pvfh",
            seed=seed,
            robots=1 if robots is None else robots,
            max_steps=1 if max_steps is None else max_steps,
            faults=faults,
            step_deadline_s=float(step_deadline_s),
            step_period_s=float(step_period_s),
        )
        base = scenario_of(draft, sized=False)
        if len(base.name) > MAX_STR_CHARS:  # the record's `scenario`: refused when it is decoded (`replace`)
            most = f"expected a string of at most {MAX_STR_CHARS} characters, got {len(base.name)}"
            raise ConfigError(f"{source}: field 'name': {most}")
        config = msgspec.structs.replace(
            _floats_where_taken(draft, base),
            scenario=base.name,
            robots=base.robots if robots is None else robots,
            max_steps=base.max_steps if max_steps is None else max_steps,
        )
        faults.check_robots(config.robots)
        if config.robots != base.robots:
            scenario_of(config)  # the robot count's placement
        if policy_map is not None or (policy is None and base.groups):
            given = parse_policy_map(policy_map) if policy_map is not None else base.groups
            config = _mixed(config, given, "--policy-map" if policy_map is not None else "groups")
        return config

    @property
    def mix(self) -> tuple[Group, ...]:
        """The run's groups, () for a run of one policy."""
        return () if isinstance(self.groups, UnsetType) else self.groups

    def group_of(self, robot: int) -> Group | None:
        """`robot`'s group (None in a run of one policy)."""
        return group_of(self.mix, robot)

    def policy_of(self, robot: int) -> str:
        """The policy `robot` runs."""
        group = self.group_of(robot)
        return self.policy if group is None else group.policy

    def group_names(self) -> list[str]:
        """Each robot's group name, by id (the policy's name in a run of one policy)."""
        names = [self.policy] * self.robots
        for g in self.mix:
            for i in g.ids:
                names[i] = g.name
        return names

    def replace(self, **changes: Any) -> RunConfig:
        """A copy with `changes` (checked as a decoded record is)."""
        return decode_json(msgspec.json.encode(msgspec.structs.replace(self, **changes)))

    @property
    def override_texts(self) -> tuple[str, ...]:
        """The overrides as ``section.key=value`` texts in their one written form (`override_text`), also
        for a record of a version that kept them as typed (``walk.mu_m = 2.50``)."""
        return tuple(override_text(o.key, o.value) for o in self.overrides)

    def to_json(self) -> bytes:
        """The record as JSON (files, logs)."""
        return msgspec.json.encode(self)

    def to_msgpack(self) -> bytes:
        """The record as msgpack (the world's RunInfo)."""
        return msgspec.msgpack.encode(self)


def _floats_where_taken(config: RunConfig, base: Scenario) -> RunConfig:
    """`config` with every override whose integers its scenario takes as floats written with floats.

    ``walk.mu_m=2`` and ``walk.mu_m=2.0`` make one scenario, so they are one record (one digest: a
    repeat of one is a repeat of the other) and one variant label, ``walk.mu_m=2.0``. An override whose
    integers stay integers (``max_steps=500``, a plugin's untyped parameter) is kept as given: with
    floats its scenario would be refused or differ.
    """
    overrides, target = list(config.overrides), b""
    for i, o in enumerate(overrides):
        try:
            floats = as_floats(o.value)
            if msgspec.msgpack.encode(floats) == msgspec.msgpack.encode(o.value):
                continue  # no integer in it
        except OverflowError:  # an integer beyond a float (or msgpack): kept as given, for the scenario to judge
            continue
        target = target or _typed(base)
        trial = [*overrides[:i], Override(o.key, floats, override_text(o.key, floats)), *overrides[i + 1 :]]
        try:
            same = _typed(scenario_of(msgspec.structs.replace(config, overrides=tuple(trial)), sized=False)) == target
        except ConfigError:
            continue
        if same:
            overrides = trial
    return msgspec.structs.replace(config, overrides=tuple(overrides))


def _typed(s: Scenario) -> bytes:
    """What a scenario makes a run do, as bytes: its fields, with each policy table as its policy's typed
    config (the tables are kept as written; a policy builds its config from its table)."""
    from pvfh_swarm.config.policies import BUILTIN_CONFIGS, policy_config

    names = {spec.section: name for name, spec in BUILTIN_CONFIGS.items() if spec.section is not None}
    configs = [policy_config(names.get(sec, sec), s.policy_params) for sec in sorted(s.policy_params)]
    return msgspec.msgpack.encode((replace_config(s, policy_params={}), configs))


def _mixed(config: RunConfig, groups: tuple[Group, ...], label: str) -> RunConfig:
    """`config` with `groups` checked and in force (one group without overrides: a run of its policy)."""
    from pvfh_swarm.config.policies import check_policy_name

    check_groups(groups, config.robots, label)
    for i, g in enumerate(groups):  # a file's group is named by where it is: its index and robots
        where = label if label != "groups" else f"{config.source}: groups[{i}] (robots {g.ids_text}) policy"
        check_policy_name(g.policy, where)
        if g.overrides:
            scenario_of(config, group=g)  # its overrides apply
    if len(groups) == 1 and not groups[0].overrides:
        return msgspec.structs.replace(config, policy=groups[0].policy)
    label_text = policy_label(groups)
    if len(label_text) > MAX_STR_CHARS:
        raise ConfigError(f"{label}: {len(groups)} groups too many to name (at most {MAX_STR_CHARS} characters)")
    return msgspec.structs.replace(config, policy=label_text, groups=groups)


def _check_args(
    seed: int, robots: int | None, max_steps: int | None, step_deadline_s: float, step_period_s: float
) -> None:
    """Refuse values out of range, naming the flag they come from."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < SEED_LIMIT:
        raise ConfigError(f"--seed {seed}: expected an integer in [0, {SEED_LIMIT - 1}]")
    if robots is not None and not 1 <= robots <= MAX_ROBOTS:
        raise ConfigError(f"--robots must be in [1, {MAX_ROBOTS}], got {robots}")
    if max_steps is not None and not 1 <= max_steps <= MAX_STEPS:
        raise ConfigError(f"--max-steps must be in [1, {MAX_STEPS}], got {max_steps}")
    if not (math.isfinite(step_deadline_s) and MIN_STEP_DEADLINE_S <= step_deadline_s <= MAX_STEP_DEADLINE_S):
        raise ConfigError(
            f"--step-deadline {step_deadline_s}: expected seconds in [{MIN_STEP_DEADLINE_S:g}, {MAX_STEP_DEADLINE_S:g}]"
        )
    if not (math.isfinite(step_period_s) and 0.0 <= step_period_s <= MAX_STEP_PERIOD_S):
        raise ConfigError(f"--step-period {step_period_s}: expected seconds in [0, {MAX_STEP_PERIOD_S:g}]")


def scenario_of(
    config: RunConfig, foreign_tables: bool = False, sized: bool = True, group: Group | None = None
) -> Scenario:
    """The run's scenario: its text, the overrides, its robot count and its step cap.

    The one place a run's scenario is built, by the orchestrator, the world, every agent,
    the analyser, replay and the live view alike.

    Args:
        config: The run.
        foreign_tables: Leave out tables of policy plugins not installed here (reading a log).
        sized: Give it the run's robot count and step cap (False: the file's, with the overrides).
        group: The scenario this group's robots decide with (its overrides applied after the run's).

    The same scenario text, overrides and size give the same (frozen) Scenario object: the
    agents of an in-process run share one instead of each checking every robot's start
    again, and the runs of a sweep (other seeds, policies and run ids) parse the text once.

    Raises:
        ConfigError: naming the field or override that is wrong.
    """
    overrides = config.overrides if group is None else (*config.overrides, *group.overrides)
    size = (config.robots, config.max_steps) if sized else None
    what = (config.scenario_toml, config.source, overrides, foreign_tables, size)
    try:
        hash(what)
    except TypeError:  # an override's value is an array or a table: not cached
        return _scenario_of.__wrapped__(*what)
    return _scenario_of(*what)


@functools.lru_cache(maxsize=64)
def _scenario_of(
    text: str, source: str, overrides: tuple[Override, ...], foreign_tables: bool, size: tuple[int, int] | None
) -> Scenario:
    from pvfh_swarm.config.fields import Where
    from pvfh_swarm.config.loader import check_placement, parse_scenario

    s = parse_scenario(text, source, overrides, foreign_tables=foreign_tables)
    if size is None:
        return s
    robots, max_steps = size
    if robots != s.robots:
        s = replace_config(s, robots=robots)
        check_placement(s, robots, Where(s.source, s.text))
    if max_steps != s.max_steps:
        s = replace_config(s, max_steps=max_steps)
    return s


_JSON = msgspec.json.Decoder(RunConfig)
_MSGPACK = msgspec.msgpack.Decoder(RunConfig)


def decode_json(data: bytes | str) -> RunConfig:
    """A record from its JSON.

    Raises:
        ConfigError: not a valid run record (naming the field).
    """
    try:
        return _JSON.decode(data)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise ConfigError(f"run record: {exc}") from None


@functools.lru_cache(maxsize=4)
def decode_msgpack(data: bytes) -> RunConfig:
    """A record from its msgpack (a RunInfo's).

    The same bytes give the same (frozen) record: the agents of an in-process run
    share one, where each would otherwise hold, and check, its own copy of every
    robot's group (a mixed swarm's record names every robot: n copies of n ids).

    Raises:
        ConfigError: not a valid run record (naming the field).
    """
    try:
        return _MSGPACK.decode(data)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise ConfigError(f"run record: {exc}") from None


def read_config(path: str | Path) -> RunConfig:
    """A record from a JSON file (``-``: standard input).

    Raises:
        ConfigError: the file cannot be read or holds no valid record.
    """
    import sys
    from pathlib import Path  # here: a robot reads no file (see config.loader.shipped_path)

    try:
        data = sys.stdin.buffer.read() if str(path) == "-" else Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"--run-config {path}: cannot read: {exc.strerror or exc}") from None
    try:
        return decode_json(data)
    except ConfigError as exc:
        raise ConfigError(f"--run-config {path}: {exc}") from None
