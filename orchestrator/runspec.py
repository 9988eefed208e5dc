"""What a run is: its parameters, its id, its result; shared by both modes."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata as importlib_metadata

from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.orchestrator.logformat import RunMetadata
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.messages import Message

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

    def metadata(self) -> RunMetadata:
        """The run's parameters as logged."""
        return RunMetadata(
            run_id=self.run_id,
            scenario=self.scenario.name,
            scenario_source=self.scenario.source,
            policy=self.policy,
            robots=self.robots,
            seed=self.seed,
            max_steps=self.max_steps,
            measure=self.scenario.measure,
            target_ratio=self.scenario.coverage.target_ratio,
            transport=self.transport,
            overrides=self.overrides,
            package_version=package_version(),
        )


def make_run_id(scenario: str, policy: str, seed: int, stamp: str) -> str:
    """A run id that is a valid key segment: scenario-policy-s<seed>-<stamp>."""
    raw = f"{scenario}-{policy}-s{seed}-{stamp}"
    clean = "".join(c if c.isalnum() or c in "-_" else "_" for c in raw)[:64]
    return keys.check_run_id(clean)
