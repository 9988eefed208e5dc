"""What a run is: its parameters, its id, its result; shared by both modes."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import metadata as importlib_metadata

from pvfh_swarm.agent.policies import POLICY_NAMES, policy_config
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.messages import Message
from pvfh_swarm.world.scenario import Scenario, ScenarioError, load_scenario, with_robots

Sink = Callable[[str, Message], None]
"""Where a run's messages go: (key, message); the recorder, or nothing."""


def package_version() -> str:
    """The installed pvfh-swarm version."""
    try:
        return importlib_metadata.version("pvfh-swarm")
    except importlib_metadata.PackageNotFoundError:
        return "0+unknown"


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One run's parameters (what goes into the log's metadata)."""

    run_id: str
    scenario: Scenario
    policy: str
    seed: int
    max_steps: int
    transport: str
    overrides: tuple[str, ...] = ()

    @property
    def robots(self) -> int:
        """Number of robots."""
        return self.scenario.robots

    def metadata(self) -> dict[str, str]:
        """The MCAP metadata record: every parameter as a string."""
        return {
            "run_id": self.run_id,
            "scenario": self.scenario.name,
            "scenario_source": self.scenario.source,
            "policy": self.policy,
            "robots": str(self.robots),
            "seed": str(self.seed),
            "max_steps": str(self.max_steps),
            "measure": self.scenario.measure,
            "target_ratio": repr(self.scenario.coverage.target_ratio),
            "transport": self.transport,
            "overrides": json.dumps(list(self.overrides)),
            "package_version": package_version(),
        }


def prepare_scenario(
    scenario: str, robots: int | None, max_steps: int | None, overrides: Sequence[str] = ()
) -> Scenario:
    """Load a scenario, apply overrides, robot count and step cap, validate all.

    Raises:
        ScenarioError: naming what was wrong.
    """
    s = load_scenario(scenario, overrides)
    if robots is not None:
        s = with_robots(s, robots)
    if max_steps is not None:
        if max_steps < 1:
            raise ScenarioError(f"--max-steps must be >= 1, got {max_steps}")
        s = dataclasses.replace(s, max_steps=max_steps)
    for name in POLICY_NAMES:
        try:
            policy_config(name, s.policy_params)
        except ValueError as exc:
            raise ScenarioError(f"{s.source}: {exc}") from None
    return s


def make_run_id(scenario: str, policy: str, seed: int, stamp: str) -> str:
    """A run id that is a valid key segment: scenario-policy-s<seed>-<stamp>."""
    raw = f"{scenario}-{policy}-s{seed}-{stamp}"
    clean = "".join(c if c.isalnum() or c in "-_" else "_" for c in raw)[:64]
    return keys.check_run_id(clean)


def finite(*values: float) -> bool:
    """Whether every value is a finite float."""
    return all(math.isfinite(v) for v in values)
