"""The scenario of a run: one builder for every process that needs it.

A run's scenario is fixed by its TOML text, the overrides on top, the robot
count and the step cap. The orchestrator and the world build it from a file
(`load_run_scenario`), an agent from the world's RunInfo and the analyser from
a log's attachment and metadata (`prepare_scenario`): the same function, so the
same scenario everywhere.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from pathlib import Path

from pvfh_swarm.config.fields import ConfigError, Where
from pvfh_swarm.config.loader import check_placement, parse_scenario, read_scenario_text
from pvfh_swarm.config.scenario import MAX_ROBOTS, MAX_STEPS, Scenario
from pvfh_swarm.protocol.messages import RunInfo


def prepare_scenario(
    text: str,
    source: str,
    overrides: Sequence[str] = (),
    robots: int | None = None,
    max_steps: int | None = None,
) -> Scenario:
    """Parse `text` with `overrides`, then set the robot count and the step cap (None: the file's).

    The same arguments give the same (frozen) Scenario object: the agents of an
    in-process run share one instead of each checking every robot's start.

    Raises:
        ConfigError: naming the field, flag or line that is wrong.
    """
    return _prepared(text, source, tuple(overrides), robots, max_steps)


@functools.lru_cache(maxsize=8)
def _prepared(
    text: str, source: str, overrides: tuple[str, ...], robots: int | None, max_steps: int | None
) -> Scenario:
    s = parse_scenario(text, source, overrides)
    if robots is not None and robots != s.robots:
        if not 1 <= robots <= MAX_ROBOTS:
            raise ConfigError(f"--robots must be in [1, {MAX_ROBOTS}], got {robots}")
        s = dataclasses.replace(s, robots=robots)
        check_placement(s, robots, Where(s.source, s.text))
    if max_steps is not None:
        if not 1 <= max_steps <= MAX_STEPS:
            raise ConfigError(f"--max-steps must be in [1, {MAX_STEPS}], got {max_steps}")
        s = dataclasses.replace(s, max_steps=max_steps)
    return s


def load_run_scenario(
    name_or_path: str | Path,
    overrides: Sequence[str] = (),
    robots: int | None = None,
    max_steps: int | None = None,
) -> Scenario:
    """`prepare_scenario` of a shipped scenario (by name) or a file (by path).

    Raises:
        ConfigError: the file is missing, unreadable or invalid, or a value is out of range.
    """
    text, source = read_scenario_text(name_or_path)
    return prepare_scenario(text, source, overrides, robots, max_steps)


def override_pairs(overrides: Sequence[str]) -> tuple[tuple[str, str], ...]:
    """ "section.key=value" strings as (section.key, value) pairs, as RunInfo carries them.

    Raises:
        ConfigError: an item without "=".
    """
    out = []
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"override {item!r}: expected section.key=value")
        out.append((key.strip(), value.strip()))
    return tuple(out)


def run_info(run_id: str, scenario: Scenario, policy: str, seed: int, overrides: Sequence[str] = ()) -> RunInfo:
    """What the world serves to joining agents: everything they need to rebuild `scenario`.

    Raises:
        ConfigError: a malformed override.
    """
    return RunInfo(
        run_id=run_id,
        seed=seed,
        scenario_toml=scenario.text,
        max_steps=scenario.max_steps,
        robots=tuple(range(scenario.robots)),
        policy=policy,
        params=override_pairs(overrides),
    )
