"""What a run is: its parameters and its id, the same for the in-process and the distributed runner."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from pvfh_swarm import package_version
from pvfh_swarm.config.faults import NO_FAULTS, FaultPlan
from pvfh_swarm.config.run import run_info
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.orchestrator.logformat import RunMetadata
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.messages import RunInfo, Tick
from pvfh_swarm.world.result import RunResult

OnTick = Callable[[Tick], None]
"""Called with every tick the recorder sees (progress display)."""
DEFAULT_STEP_DEADLINE_S = 2.0
"""Long enough that a loaded 2-core machine never misses it."""


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One run: its scenario (overrides, robots and cap applied), policy, seed and faults.

    Attributes:
        run_id: The run id (part of every key).
        scenario: The run's scenario.
        policy: The policy every agent runs.
        seed: The run seed.
        max_steps: Step cap (the scenario's, normally).
        transport: "inproc" or "zenoh" (logged).
        overrides: The "section.key=value" overrides the scenario was built with.
        faults: Robots lost on purpose.
        step_deadline_s: How long the world waits for every live agent each step.
    """

    run_id: str
    scenario: Scenario
    policy: str
    seed: int
    max_steps: int
    transport: str
    overrides: tuple[str, ...] = ()
    faults: FaultPlan = NO_FAULTS
    step_deadline_s: float = DEFAULT_STEP_DEADLINE_S

    @property
    def robots(self) -> int:
        """Number of robots."""
        return self.scenario.robots

    def run_info(self) -> RunInfo:
        """What the world serves to joining agents."""
        return run_info(self.run_id, self.scenario, self.policy, self.seed, self.overrides)

    def failed(self, reason: str, tick: Tick | None = None) -> RunResult:
        """The result of this run when it did not finish: `reason`, as far as `tick` (the last one seen)."""
        return RunResult(
            run_id=self.run_id,
            scenario=self.scenario.name,
            policy=self.policy,
            seed=self.seed,
            measure=self.scenario.measure,
            success=False,
            steps=None,
            robot_steps={},
            final_coverage=tick.coverage if tick is not None else 0.0,
            steps_run=tick.step if tick is not None else 0,
            robots=self.robots,
            failed=reason,
        )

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
